// rocketsled.sled: the per-step forces of a rocket sled as one MuJoCo engine plugin (passive force).
//
// Per step it applies, all in SI units:
//   * slipper-rail contact by the Adams IMPACT law with Adams contact friction, evaluated at the
//     front and rear edge of every slipper shoe, against the rail top (shoe) and the rail-head
//     underside (hook, after the vertical clearance), and in "gap" guidance against both rail-head
//     sides (after the lateral clearance). The rail position and slope come from a cubic Hermite
//     table of each rail's own profile, read at each contact point's own track position.
//     The stiff law is sub-cycled: each slipper's heave (slide dof) and its pin hinge dof (roll in
//     the reference layout) are integrated up to `substeps` times per MuJoCo step with everything
//     else frozen; the contact forces averaged over the step are applied, and `advance` moves the two
//     dofs onto the sub-stepped path (REFERENCE §2: explicit damping c = 1e7 N·s/m on a 25 kg
//     slipper needs dt <= 2e-6 otherwise).
//   * optionally (contact_model 1) the 000 paper's elastic-deformation revise method: IMPACT against
//     the rail's base level plus the revised additional force at nodes along each shoe;
//   * the planar slider-rail pair as a stiff bilateral guide (lateral in "planar" guidance, roll and
//     yaw always), because MuJoCo has no planar equality;
//   * the slipper compliance along the pin-slider cylindrical pair (spring-damper), coupled to the
//     driver sled's modal coordinates;
//   * the push-only driver-product dampers and the product-sled stop;
//   * rocket thrust (piecewise cubic = the Akima spline) with the optional constant-mass equivalent
//     correction, and aerodynamic drag per sled;
//   * modal forces Phi^T F on the driver sled's modal coordinates (mean axes).
// Outputs (forces, penetrations, gaps, states) are written to the plugin state every step.
// The numpy twin of this file is rocketsled_mb/contact.py (test oracle); keep the two in step.

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

#define NPT 2            // contact points per shoe: rear and front edge
#define SLIDER_OUT 22    // outputs per slipper, see the layout in rocketsled_mb/contact.py
#define GLOBAL_OUT 12    // global outputs
#define MAXSLIDER 16
#define SUBSTEP_LAMBDA 0.2  // dt*(c/m + omega) per sub-step

static const double ZERO3[3] = {0, 0, 0};

typedef struct {
  int nmode;
  int *mode_dof;        // (nmode) dof address of each modal coordinate
} Modes;

typedef struct {
  int body, slide_jnt, slide_dof, pin_jnt, pin_dof, yaw_jnt, rail, sled;
  double px[NPT], pz;    // contact point x offsets and shoe-bottom z in the slider body frame
  double mass;
  double *phi;           // (3 * nmode) modal shape at the pin node, sled frame, or NULL
  double corr_s, corr_h; // position corrections of the slide and pin dofs for `advance` (scratch)
} Slider;

typedef struct {
  int body_a, body_b;    // body_b < 0: ground (stop)
  double pa[3], pb[3];   // local points (pb: world x of the ground stop in pb[0])
  double k, c, gap;
  double *phi_a;         // (3 * nmode) on the driver sled, or NULL
} Bumper;

typedef struct {
  int body;
  double point[3];
  double kq;             // F = kq * v^2 (cd-area form) if ntab == 0
  int ntab;
  double *vtab, *ftab;
  double *phi;
} Drag;

typedef struct {
  // contact law
  double k, e, c, dmax, mus, mud, vs, vd, vclear, lclear;
  int guidance;          // 0 planar, 1 gap
  int substeps;
  double dt;
  double klat, clat, kroll, croll, kyaw, cyaw;
  double kc, cc;         // slipper compliance
  double grav;
  // track
  int ntrack;
  double x0, dx, rail_y[2], rail_z[2];
  double *z[2], *dz[2], *y[2], *dy[2];
  // sliders
  int nslider;
  Slider sl[MAXSLIDER];
  int sled_body[2];
  // bumpers: 0,1 = Damper-L/R, 2 = stop
  int nbumper;
  Bumper bu[3];
  // thrust
  int thrust_body;
  double thrust_point[3], thrust_axis[3];
  int npiece;
  double *breaks, *coef;
  double eq_mass, eq_prop, eq_rate, eq_t0, eq_t1;  // eq_mass <= 0: no correction
  double *thrust_phi;
  // drag
  int ndrag;
  Drag dr[2];
  Modes modes;
  // elastic-deformation revise method (000 paper): contact_model 1
  int revise;            // 0 IMPACT against the irregular rail; 1 IMPACT against the base level + revise nodes
  int revise_theoretical;// 1: use the theoretical deformation unrevised (for comparison)
  int rnodes;
  double rk, rc;         // per node stiffness [N/m] and damping [N s/m]
  int ncurve;
  double *cv, *cd;       // impact velocity [m/s] -> deformation [m] table
  double *zb[2], *dzb[2];// the rails' base level (their long waves, followed by the shoes) on the track grid
} Sled;

static const char* ATTRS[] = {
  "k", "e", "c", "dmax", "mu_static", "mu_dynamic", "v_stiction", "v_friction",
  "vertical_clearance", "lateral_clearance", "guidance", "substeps",
  "guide_lateral", "guide_roll", "guide_yaw",
  "compliance", "gravity",
  "track_x0", "track_dx", "rail_y", "rail_z", "z_left", "dz_left", "z_right", "dz_right",
  "y_left", "dy_left", "y_right", "dy_right",
  "sliders", "slider_rail", "slider_sled", "point_x", "shoe_z", "sleds",
  "bumpers", "thrust", "thrust_breaks", "thrust_coef", "thrust_equivalent",
  "drag", "drag_table", "modes", "phi_sliders", "phi_thrust", "phi_bumpers", "phi_drag",
  "contact_model", "revise", "revise_curve", "zb_left", "dzb_left", "zb_right", "dzb_right",
};
#define NATTR ((int)(sizeof(ATTRS) / sizeof(ATTRS[0])))

// ---------------------------------------------------------------- config parsing

static const char* cfg(const mjModel* m, int inst, const char* key) {
  const char* s = mj_getPluginConfig(m, inst, key);
  return s ? s : "";
}

// parse all numbers of a string into a new array; returns the count
static int parse_numbers(const char* s, double** out) {
  int cap = 16, n = 0;
  double* a = (double*)malloc(sizeof(double) * cap);
  const char* p = s;
  char* end;
  while (*p) {
    double v = strtod(p, &end);
    if (end == p) { p++; continue; }
    if (n == cap) { cap *= 2; a = (double*)realloc(a, sizeof(double) * cap); }
    a[n++] = v;
    p = end;
  }
  *out = a;
  return n;
}

static int numbers_into(const mjModel* m, int inst, const char* key, double* dst, int want) {
  double* a;
  int n = parse_numbers(cfg(m, inst, key), &a);
  if (n != want) {
    mju_warning("rocketsled.sled: attribute '%s' has %d numbers, expected %d", key, n, want);
    free(a);
    return -1;
  }
  memcpy(dst, a, sizeof(double) * want);
  free(a);
  return 0;
}

// split a whitespace list of names into ids of the given object type
static int name_ids(const mjModel* m, const char* s, int type, int* ids, int maxn) {
  int n = 0;
  char buf[256];
  const char* p = s;
  while (*p && n < maxn) {
    while (*p == ' ' || *p == '\t' || *p == '\n') p++;
    if (!*p) break;
    int len = 0;
    while (p[len] && p[len] != ' ' && p[len] != '\t' && p[len] != '\n' && len < 255) len++;
    memcpy(buf, p, len);
    buf[len] = 0;
    ids[n] = mj_name2id(m, type, buf);
    if (ids[n] < 0) {
      mju_warning("rocketsled.sled: no element named '%s'", buf);
      return -1;
    }
    n++;
    p += len;
  }
  return n;
}

static void sled_free(Sled* s) {
  if (!s) return;
  for (int r = 0; r < 2; r++) { free(s->z[r]); free(s->dz[r]); free(s->y[r]); free(s->dy[r]); }
  for (int i = 0; i < s->nslider; i++) free(s->sl[i].phi);
  for (int i = 0; i < s->nbumper; i++) free(s->bu[i].phi_a);
  for (int i = 0; i < s->ndrag; i++) { free(s->dr[i].vtab); free(s->dr[i].ftab); free(s->dr[i].phi); }
  free(s->breaks); free(s->coef); free(s->thrust_phi); free(s->modes.mode_dof);
  free(s->cv); free(s->cd);
  for (int r = 0; r < 2; r++) { free(s->zb[r]); free(s->dzb[r]); }
  free(s);
}

static Sled* sled_parse(const mjModel* m, int inst) {
  Sled* s = (Sled*)calloc(1, sizeof(Sled));
  double v[16];
  int bad = 0;
#define NUM(key, dst) do { if (numbers_into(m, inst, key, v, 1)) bad = 1; else dst = v[0]; } while (0)
  NUM("k", s->k); NUM("e", s->e); NUM("c", s->c); NUM("dmax", s->dmax);
  NUM("mu_static", s->mus); NUM("mu_dynamic", s->mud);
  NUM("v_stiction", s->vs); NUM("v_friction", s->vd);
  NUM("vertical_clearance", s->vclear); NUM("lateral_clearance", s->lclear);
  double g; NUM("guidance", g); s->guidance = (int)g;
  double ns; NUM("substeps", ns); s->substeps = (int)ns;
  if (numbers_into(m, inst, "guide_lateral", v, 2)) bad = 1; else { s->klat = v[0]; s->clat = v[1]; }
  if (numbers_into(m, inst, "guide_roll", v, 2)) bad = 1; else { s->kroll = v[0]; s->croll = v[1]; }
  if (numbers_into(m, inst, "guide_yaw", v, 2)) bad = 1; else { s->kyaw = v[0]; s->cyaw = v[1]; }
  if (numbers_into(m, inst, "compliance", v, 2)) bad = 1; else { s->kc = v[0]; s->cc = v[1]; }
  NUM("gravity", s->grav);
  {
    const char* cm = cfg(m, inst, "contact_model");
    s->revise = (*cm && atoi(cm) == 1);
    if (s->revise) {
      if (numbers_into(m, inst, "revise", v, 4)) { sled_free(s); return NULL; }
      s->rk = v[0]; s->rc = v[1]; s->rnodes = (int)v[2]; s->revise_theoretical = (int)v[3];
      double* a;
      int cnt = parse_numbers(cfg(m, inst, "revise_curve"), &a);
      if (cnt < 4 || cnt % 2 || s->rnodes < 1) {
        mju_warning("rocketsled.sled: revise_curve needs >= 2 (velocity, deformation) pairs, revise >= 1 node");
        free(a); sled_free(s);
        return NULL;
      }
      s->ncurve = cnt / 2;
      s->cv = (double*)malloc(sizeof(double) * s->ncurve);
      s->cd = (double*)malloc(sizeof(double) * s->ncurve);
      for (int i = 0; i < s->ncurve; i++) { s->cv[i] = a[2 * i]; s->cd[i] = a[2 * i + 1]; }
      free(a);
    }
  }
  s->dt = m->opt.timestep;
  NUM("track_x0", s->x0); NUM("track_dx", s->dx);
  if (numbers_into(m, inst, "rail_y", s->rail_y, 2)) bad = 1;
  if (numbers_into(m, inst, "rail_z", s->rail_z, 2)) bad = 1;
  if (bad) { sled_free(s); return NULL; }

  const char* tk[2][4] = {{"z_left", "dz_left", "y_left", "dy_left"},
                          {"z_right", "dz_right", "y_right", "dy_right"}};
  int n0 = -1;
  for (int r = 0; r < 2; r++) {
    double** dst[4] = {&s->z[r], &s->dz[r], &s->y[r], &s->dy[r]};
    for (int q = 0; q < 4; q++) {
      int n = parse_numbers(cfg(m, inst, tk[r][q]), dst[q]);
      if (n0 < 0) n0 = n;
      if (n != n0 || n < 2) {
        mju_warning("rocketsled.sled: track table '%s' has %d points, expected %d (>= 2)", tk[r][q], n, n0);
        sled_free(s);
        return NULL;
      }
    }
  }
  s->ntrack = n0;
  if (s->revise) {
    const char* bk[2][2] = {{"zb_left", "dzb_left"}, {"zb_right", "dzb_right"}};
    for (int r = 0; r < 2; r++) {
      int n1 = parse_numbers(cfg(m, inst, bk[r][0]), &s->zb[r]);
      int n2 = parse_numbers(cfg(m, inst, bk[r][1]), &s->dzb[r]);
      if (n1 != s->ntrack || n2 != s->ntrack) {
        mju_warning("rocketsled.sled: base-level tables have %d/%d points, expected %d", n1, n2, s->ntrack);
        sled_free(s);
        return NULL;
      }
    }
  }

  // sliders
  int ids[MAXSLIDER * 4];
  int n = name_ids(m, cfg(m, inst, "sliders"), mjOBJ_BODY, ids, MAXSLIDER);
  if (n <= 0) { sled_free(s); return NULL; }
  s->nslider = n;
  double *rails, *sleds, px[NPT], pz;
  if (parse_numbers(cfg(m, inst, "slider_rail"), &rails) != n ||
      parse_numbers(cfg(m, inst, "slider_sled"), &sleds) != n ||
      numbers_into(m, inst, "point_x", px, NPT) || numbers_into(m, inst, "shoe_z", &pz, 1)) {
    mju_warning("rocketsled.sled: slider_rail/slider_sled/point_x/shoe_z do not match 'sliders'");
    sled_free(s);
    return NULL;
  }
  for (int i = 0; i < n; i++) {
    Slider* sl = &s->sl[i];
    sl->body = ids[i];
    sl->rail = (int)rails[i];
    sl->sled = (int)sleds[i];
    memcpy(sl->px, px, sizeof(px));
    sl->pz = pz;
    sl->mass = m->body_mass[sl->body];
    // the slider's own joints: slide (compliance) then yaw hinge; its parent's hinge is the pin
    int ja = m->body_jntadr[sl->body], jn = m->body_jntnum[sl->body];
    int pin = m->body_parentid[sl->body];
    if (jn != 2 || m->jnt_type[ja] != mjJNT_SLIDE || m->jnt_type[ja + 1] != mjJNT_HINGE ||
        m->body_jntnum[pin] != 1 || m->jnt_type[m->body_jntadr[pin]] != mjJNT_HINGE) {
      mju_warning("rocketsled.sled: slider %d does not have the pin-hinge / slide+hinge layout", i);
      free(rails); free(sleds); sled_free(s);
      return NULL;
    }
    sl->slide_jnt = ja;
    sl->slide_dof = m->jnt_dofadr[ja];
    sl->yaw_jnt = ja + 1;
    sl->pin_jnt = m->body_jntadr[pin];
    sl->pin_dof = m->jnt_dofadr[sl->pin_jnt];
  }
  free(rails); free(sleds);
  if (name_ids(m, cfg(m, inst, "sleds"), mjOBJ_BODY, s->sled_body, 2) != 2) { sled_free(s); return NULL; }

  // modes
  const char* ms = cfg(m, inst, "modes");
  int nm = 0, maxm = 1;
  for (const char* q = ms; *q; q++) maxm += (*q == ' ');
  int* mids = (int*)calloc(maxm, sizeof(int));
  if (*ms) {
    nm = name_ids(m, ms, mjOBJ_JOINT, mids, maxm);
    if (nm < 0) { free(mids); sled_free(s); return NULL; }
  }
  s->modes.nmode = nm;
  s->modes.mode_dof = (int*)calloc(nm > 0 ? nm : 1, sizeof(int));
  for (int j = 0; j < nm; j++) s->modes.mode_dof[j] = m->jnt_dofadr[mids[j]];
  free(mids);
  if (nm > 0) {
    double* a;
    int cnt = parse_numbers(cfg(m, inst, "phi_sliders"), &a);
    int ndrv = 0;
    for (int i = 0; i < n; i++) ndrv += (s->sl[i].sled == 0);
    if (cnt != 3 * nm * ndrv) {
      mju_warning("rocketsled.sled: phi_sliders has %d numbers, expected %d", cnt, 3 * nm * ndrv);
      free(a); sled_free(s);
      return NULL;
    }
    int k = 0;
    for (int i = 0; i < n; i++) {
      if (s->sl[i].sled != 0) continue;
      s->sl[i].phi = (double*)malloc(sizeof(double) * 3 * nm);
      memcpy(s->sl[i].phi, a + 3 * nm * k, sizeof(double) * 3 * nm);
      k++;
    }
    free(a);
  }

  // bumpers: "bodyA bodyB|ground ax ay az bx by bz k c gap" per bumper, ';' separated
  {
    const char* b = cfg(m, inst, "bumpers");
    char line[1024];
    while (*b && s->nbumper < 3) {
      int len = 0;
      while (b[len] && b[len] != ';' && len < 1023) len++;
      memcpy(line, b, len);
      line[len] = 0;
      b += len + (b[len] == ';');
      char na[256], nb[256];
      Bumper* bu = &s->bu[s->nbumper];
      int got = sscanf(line, "%255s %255s %lf %lf %lf %lf %lf %lf %lf %lf %lf", na, nb, bu->pa, bu->pa + 1,
                       bu->pa + 2, bu->pb, bu->pb + 1, bu->pb + 2, &bu->k, &bu->c, &bu->gap);
      if (got != 11) continue;
      bu->body_a = mj_name2id(m, mjOBJ_BODY, na);
      bu->body_b = strcmp(nb, "ground") ? mj_name2id(m, mjOBJ_BODY, nb) : -1;
      if (bu->body_a < 0 || (strcmp(nb, "ground") && bu->body_b < 0)) {
        mju_warning("rocketsled.sled: bumper bodies '%s' '%s' not found", na, nb);
        sled_free(s);
        return NULL;
      }
      s->nbumper++;
    }
    if (nm > 0) {
      double* a;
      // shapes only for bumpers acting on the (flexible) driver sled, in bumper order
      int ndrv = 0;
      for (int i = 0; i < s->nbumper; i++) ndrv += (s->bu[i].body_a == s->sled_body[0]);
      int cnt = parse_numbers(cfg(m, inst, "phi_bumpers"), &a);
      if (cnt != 3 * nm * ndrv) {
        mju_warning("rocketsled.sled: phi_bumpers has %d numbers, expected %d", cnt, 3 * nm * ndrv);
        free(a); sled_free(s);
        return NULL;
      }
      for (int i = 0, k = 0; i < s->nbumper; i++) {
        if (s->bu[i].body_a != s->sled_body[0]) continue;
        s->bu[i].phi_a = (double*)malloc(sizeof(double) * 3 * nm);
        memcpy(s->bu[i].phi_a, a + 3 * nm * k, sizeof(double) * 3 * nm);
        k++;
      }
      free(a);
    }
  }

  // thrust: "body px py pz ax ay az"
  {
    char nb[256];
    double* p = s->thrust_point;
    double* ax = s->thrust_axis;
    if (sscanf(cfg(m, inst, "thrust"), "%255s %lf %lf %lf %lf %lf %lf", nb, p, p + 1, p + 2, ax, ax + 1, ax + 2) != 7 ||
        (s->thrust_body = mj_name2id(m, mjOBJ_BODY, nb)) < 0) {
      mju_warning("rocketsled.sled: bad 'thrust' attribute");
      sled_free(s);
      return NULL;
    }
    int nb_ = parse_numbers(cfg(m, inst, "thrust_breaks"), &s->breaks);
    int nc = parse_numbers(cfg(m, inst, "thrust_coef"), &s->coef);
    if (nb_ < 2 || nc != 4 * (nb_ - 1)) {
      mju_warning("rocketsled.sled: thrust_breaks/thrust_coef sizes %d/%d do not match", nb_, nc);
      sled_free(s);
      return NULL;
    }
    s->npiece = nb_ - 1;
    if (numbers_into(m, inst, "thrust_equivalent", v, 5)) { sled_free(s); return NULL; }
    s->eq_mass = v[0]; s->eq_prop = v[1]; s->eq_rate = v[2]; s->eq_t0 = v[3]; s->eq_t1 = v[4];
    if (nm > 0) {
      if (parse_numbers(cfg(m, inst, "phi_thrust"), &s->thrust_phi) != 3 * nm) {
        mju_warning("rocketsled.sled: phi_thrust size mismatch");
        sled_free(s);
        return NULL;
      }
    }
  }

  // drag: "body px py pz kq" per sled, ';' separated; drag_table: "v0 f0 v1 f1 ...;..." (empty: kq form)
  {
    const char* b = cfg(m, inst, "drag");
    const char* t = cfg(m, inst, "drag_table");
    char line[1024];
    double* phis = NULL;
    if (nm > 0) {
      int cnt = parse_numbers(cfg(m, inst, "phi_drag"), &phis);
      if (cnt != 3 * nm) {
        mju_warning("rocketsled.sled: phi_drag size mismatch");
        free(phis); sled_free(s);
        return NULL;
      }
    }
    while (*b && s->ndrag < 2) {
      int len = 0;
      while (b[len] && b[len] != ';' && len < 1023) len++;
      memcpy(line, b, len);
      line[len] = 0;
      b += len + (b[len] == ';');
      char nb[256];
      Drag* dr = &s->dr[s->ndrag];
      if (sscanf(line, "%255s %lf %lf %lf %lf", nb, dr->point, dr->point + 1, dr->point + 2, &dr->kq) != 5) continue;
      dr->body = mj_name2id(m, mjOBJ_BODY, nb);
      if (dr->body < 0) { free(phis); sled_free(s); return NULL; }
      // table segment for this sled
      int len2 = 0;
      while (t[len2] && t[len2] != ';') len2++;
      char* seg = (char*)malloc(len2 + 1);
      memcpy(seg, t, len2);
      seg[len2] = 0;
      t += len2 + (t[len2] == ';');
      double* a;
      int cnt = parse_numbers(seg, &a);
      free(seg);
      dr->ntab = cnt / 2;
      if (dr->ntab >= 2) {
        dr->vtab = (double*)malloc(sizeof(double) * dr->ntab);
        dr->ftab = (double*)malloc(sizeof(double) * dr->ntab);
        for (int i = 0; i < dr->ntab; i++) { dr->vtab[i] = a[2 * i]; dr->ftab[i] = a[2 * i + 1]; }
      } else {
        dr->ntab = 0;
      }
      free(a);
      if (phis && s->ndrag == 0) {
        dr->phi = (double*)malloc(sizeof(double) * 3 * nm);
        memcpy(dr->phi, phis, sizeof(double) * 3 * nm);
      }
      s->ndrag++;
    }
    free(phis);
  }
  return s;
#undef NUM
}

// ---------------------------------------------------------------- the law

static inline double step3(double x, double x0, double h0, double x1, double h1) {
  if (x <= x0) return h0;
  if (x >= x1) return h1;
  double d = (x - x0) / (x1 - x0);
  return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d);
}

// Adams IMPACT in penetration form: delta > 0 is penetration, rate its time derivative.
static inline double impact(double delta, double rate, double k, double e, double c, double dmax) {
  if (delta <= 0.0) return 0.0;
  double f = k * pow(delta, e) + step3(delta, 0.0, 0.0, dmax, c) * rate;
  return f > 0.0 ? f : 0.0;
}

// Adams contact friction: signed coefficient (odd in v), friction force = -mu(v) * N.
static inline double friction_mu(double v, double mus, double mud, double vs, double vd) {
  double a = fabs(v);
  if (a < vs) return step3(v, -vs, -mus, vs, mus);
  double sgn = v > 0 ? 1.0 : -1.0;
  if (a <= vd) return step3(a, vs, mus, vd, mud) * sgn;
  return mud * sgn;
}

// cubic Hermite on the uniform track grid: value, slope and (if dd) curvature; returns 0 inside,
// 1 if x left the table (clamped)
static inline int rail_eval2(const Sled* s, const double* val, const double* slope, double x,
                             double* out, double* dout, double* dd) {
  double u = (x - s->x0) / s->dx;
  int off = 0;
  int i = (int)floor(u);
  if (i < 0) { i = 0; u = 0; off = 1; }
  if (i > s->ntrack - 2) { i = s->ntrack - 2; u = s->ntrack - 1; off = 1; }
  double t = u - i, t2 = t * t, t3 = t2 * t;
  double h = s->dx;
  double z0 = val[i], z1 = val[i + 1], m0 = slope[i] * h, m1 = slope[i + 1] * h;
  *out = (2 * t3 - 3 * t2 + 1) * z0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * z1 + (t3 - t2) * m1;
  *dout = ((6 * t2 - 6 * t) * z0 + (3 * t2 - 4 * t + 1) * m0 + (-6 * t2 + 6 * t) * z1 + (3 * t2 - 2 * t) * m1) / h;
  if (dd) *dd = ((12 * t - 6) * z0 + (6 * t - 4) * m0 + (6 - 12 * t) * z1 + (6 * t - 2) * m1) / (h * h);
  return off;
}

static inline int rail_eval(const Sled* s, const double* val, const double* slope, double x, double* out, double* dout) {
  return rail_eval2(s, val, slope, x, out, dout, NULL);
}

static inline void cross3(const double a[3], const double b[3], double r[3]) {
  r[0] = a[1] * b[2] - a[2] * b[1];
  r[1] = a[2] * b[0] - a[0] * b[2];
  r[2] = a[0] * b[1] - a[1] * b[0];
}

// Generalised force of a wrench (force F and torque T, world frame, force acting at point p) on a
// body: the transpose of the body Jacobian walked along the dof chain (what mj_applyFT computes,
// without its scratch allocation; this runs ~20 times per step).
static void apply_wrench(const mjModel* m, mjData* d, int body, const double F[3], const double T[3],
                         const double p[3]) {
  const double* c = d->subtree_com + 3 * m->body_rootid[body];
  double r[3] = {p[0] - c[0], p[1] - c[1], p[2] - c[2]}, tau[3];
  cross3(r, F, tau);
  tau[0] += T[0]; tau[1] += T[1]; tau[2] += T[2];
  int b = m->body_weldid[body];
  if (m->body_dofnum[b] == 0) return;  // welded to the world
  for (int i = m->body_dofadr[b] + m->body_dofnum[b] - 1; i >= 0; i = m->dof_parentid[i]) {
    const double* cd = d->cdof + 6 * i;
    d->qfrc_passive[i] += cd[0] * tau[0] + cd[1] * tau[1] + cd[2] * tau[2] + cd[3] * F[0] + cd[4] * F[1] + cd[5] * F[2];
  }
}

// world position and velocity of a body-local point
static void point_state(const mjModel* m, const mjData* d, int body, const double local[3], double p[3], double v[3]) {
  const double* R = d->xmat + 9 * body;
  const double* x = d->xpos + 3 * body;
  for (int r = 0; r < 3; r++) p[r] = x[r] + R[3 * r] * local[0] + R[3 * r + 1] * local[1] + R[3 * r + 2] * local[2];
  double vel[6];
  mj_objectVelocity(m, d, mjOBJ_BODY, body, vel, 0);  // [rot lin] at the body frame origin, world frame
  double rr[3] = {p[0] - x[0], p[1] - x[1], p[2] - x[2]}, w[3];
  cross3(vel, rr, w);
  for (int r = 0; r < 3; r++) v[r] = vel[3 + r] + w[r];
}

// world vector -> frame of body (R^T v)
static inline void to_local(const double* R, const double v[3], double out[3]) {
  for (int c = 0; c < 3; c++) out[c] = R[c] * v[0] + R[3 + c] * v[1] + R[6 + c] * v[2];
}

// modal deflection (and rate) of the driver sled along a sled-frame direction at a node
static inline void modal_disp(const Sled* s, const mjData* d, const double* phi, int comp, double* u, double* du) {
  *u = 0; *du = 0;
  for (int j = 0; j < s->modes.nmode; j++) {
    int dof = s->modes.mode_dof[j];
    *u += phi[3 * j + comp] * d->qpos[dof];  // mode joints are slide joints: qpos adr == dof adr checked in init
    *du += phi[3 * j + comp] * d->qvel[dof];
  }
}

// modal generalised force of a force F (world) at a node of the driver sled: Phi^T (R^T F)
static inline void modal_force(const Sled* s, mjData* d, const double* phi, const double F[3]) {
  if (!phi || s->modes.nmode == 0) return;
  double fl[3];
  to_local(d->xmat + 9 * s->sled_body[0], F, fl);
  for (int j = 0; j < s->modes.nmode; j++)
    d->qfrc_passive[s->modes.mode_dof[j]] += phi[3 * j] * fl[0] + phi[3 * j + 1] * fl[1] + phi[3 * j + 2] * fl[2];
}

static double thrust_at(const Sled* s, double t) {
  if (t < s->breaks[0] || t > s->breaks[s->npiece]) return 0.0;
  int lo = 0, hi = s->npiece - 1;
  while (lo < hi) {  // last piece with breaks[i] <= t
    int mid = (lo + hi + 1) / 2;
    if (s->breaks[mid] <= t) lo = mid; else hi = mid - 1;
  }
  double tau = t - s->breaks[lo];
  const double* c = s->coef + 4 * lo;
  double f = ((c[0] * tau + c[1]) * tau + c[2]) * tau + c[3];
  if (s->eq_mass > 0 && t >= s->eq_t0) {
    double burnt = s->eq_rate * ((t < s->eq_t1 ? t : s->eq_t1) - s->eq_t0);
    f *= s->eq_mass / (s->eq_mass + s->eq_prop - burnt);
  }
  return f > 0 ? f : 0.0;
}

static double drag_at(const Drag* dr, double v) {
  double a = fabs(v);
  if (dr->ntab == 0) return dr->kq * a * a;
  // same extension as loads.DragLaw: linear from (0, 0) below the table, v^2 above it
  if (a <= dr->vtab[0]) return dr->vtab[0] > 0 ? dr->ftab[0] * a / dr->vtab[0] : dr->ftab[0];
  double vl = dr->vtab[dr->ntab - 1];
  if (a >= vl) return dr->ftab[dr->ntab - 1] * (a / vl) * (a / vl);
  int i = 0;
  while (dr->vtab[i + 1] < a) i++;
  double w = (a - dr->vtab[i]) / (dr->vtab[i + 1] - dr->vtab[i]);
  return dr->ftab[i] + w * (dr->ftab[i + 1] - dr->ftab[i]);
}

// Number of contact sub-steps for one slipper this step: enough that the stiffest law seen at the
// step start (penetration predicted over the step) is resolved, at most `substeps`.
static int substep_count(const Sled* s, double pen_pred, double mass) {
  if (s->substeps <= 1 || pen_pred <= 0.0) return 1;
  double ceff = step3(pen_pred, 0.0, 0.0, s->dmax, s->c);
  double kt = s->e * s->k * pow(pen_pred, s->e - 1.0);
  double lam = s->dt * (NPT * ceff / mass + sqrt(NPT * kt / mass));
  int n = (int)ceil(lam / SUBSTEP_LAMBDA);
  if (n < 1) n = 1;
  if (n > s->substeps) n = s->substeps;
  return n;
}

// Revised additional deformation of one contact node [m] (000 paper): gap g of the node above the
// rail's base level, irregularity r and its slope dr there, node velocity (vx forward, vz vertical).
// Theoretical: the irregularity intruding into the gap; real: from the impact velocity -> deformation
// curve, impact velocity = |slope * forward speed| + |vertical speed|; revised = the smaller.
static double revise_deformation(const Sled* s, double g, double r, double dr, double vx, double vz) {
  double theo = r - (g > 0 ? g : 0);
  if (theo <= 0) return 0.0;
  if (s->revise_theoretical) return theo;
  double vi = fabs(dr * vx) + fabs(vz), real;
  if (vi <= s->cv[0]) real = s->cd[0] * (s->cv[0] > 0 ? vi / s->cv[0] : 1.0);
  else if (vi >= s->cv[s->ncurve - 1]) {
    // beyond the table: extend the last segment linearly
    int j = s->ncurve - 2;
    real = s->cd[j + 1] + (s->cd[j + 1] - s->cd[j]) / (s->cv[j + 1] - s->cv[j]) * (vi - s->cv[j + 1]);
  } else {
    int j = 0;
    while (s->cv[j + 1] < vi) j++;
    real = s->cd[j] + (s->cd[j + 1] - s->cd[j]) * (vi - s->cv[j]) / (s->cv[j + 1] - s->cv[j]);
  }
  return theo < real ? theo : real;
}

// Slipper i: compliance, sub-cycled contact, guide. Writes SLIDER_OUT outputs.
static int slider_forces(const mjModel* m, mjData* d, const Sled* s, Slider* sl, double* out) {
  const double* R = d->xmat + 9 * sl->body;
  const double* xb = d->xpos + 3 * sl->body;
  int offtrack = 0;

  // --- compliance along the slide axis, against the (modally deflected) pin point
  double u = 0, du = 0;
  if (sl->phi) modal_disp(s, d, sl->phi, 2, &u, &du);
  double sq = d->qpos[m->jnt_qposadr[sl->slide_jnt]], sv = d->qvel[sl->slide_dof];
  double fspring = -s->kc * (sq - u) - s->cc * (sv - du);   // on the slider, along the slide axis
  d->qfrc_passive[sl->slide_dof] += fspring;
  if (sl->phi) {
    // reaction on the sled at the pin node, along the sled's z: Q_q = Phi_z^T (-fspring)
    for (int j = 0; j < s->modes.nmode; j++) d->qfrc_passive[s->modes.mode_dof[j]] -= sl->phi[3 * j + 2] * fspring;
  }

  // --- contact points at step start
  double vel[6];
  mj_objectVelocity(m, d, mjOBJ_BODY, sl->body, vel, 0);  // [rot lin] at the body origin, world frame
  double p0[NPT][3], Jh[NPT][3], vo[NPT][3];
  const double* Js = d->xaxis + 3 * sl->slide_jnt;
  const double* axh = d->xaxis + 3 * sl->pin_jnt;
  const double* anh = d->xanchor + 3 * sl->pin_jnt;
  double s_dot0 = d->qvel[sl->slide_dof], h_dot0 = d->qvel[sl->pin_dof];
  const int r = sl->rail;
  const double yc = s->rail_y[r], zc = s->rail_z[r];
  double pen_pred = 0.0;
  double zr0[NPT], dzr0[NPT], ddzr0[NPT], yr0[NPT] = {0}, dyr0[NPT] = {0}, ddyr0[NPT] = {0};
  for (int k = 0; k < NPT; k++) {
    double loc[3] = {sl->px[k], 0.0, sl->pz}, rr[3], w[3], v0[3];
    for (int c = 0; c < 3; c++) p0[k][c] = xb[c] + R[3 * c] * loc[0] + R[3 * c + 1] * loc[1] + R[3 * c + 2] * loc[2];
    for (int c = 0; c < 3; c++) rr[c] = p0[k][c] - xb[c];
    cross3(vel, rr, w);
    for (int c = 0; c < 3; c++) v0[c] = vel[3 + c] + w[c];
    for (int c = 0; c < 3; c++) rr[c] = p0[k][c] - anh[c];
    cross3(axh, rr, Jh[k]);
    for (int c = 0; c < 3; c++) vo[k][c] = v0[c] - Js[c] * s_dot0 - Jh[k][c] * h_dot0;
    double zr, dzr;
    // revise: the shoe edges meet the rail's base level (its long waves); the rest acts via the nodes
    if (s->revise) offtrack |= rail_eval2(s, s->zb[r], s->dzb[r], p0[k][0], &zr, &dzr, &ddzr0[k]);
    else offtrack |= rail_eval2(s, s->z[r], s->dz[r], p0[k][0], &zr, &dzr, &ddzr0[k]);
    zr0[k] = zr + zc;
    dzr0[k] = dzr;
    double dtop = zr + zc - p0[k][2], rtop = dzr * v0[0] - v0[2];
    double dhook = -dtop - s->vclear;
    double pt = fmax(dtop, dtop + rtop * s->dt), ph = fmax(dhook, dhook - rtop * s->dt);
    pen_pred = fmax(pen_pred, fmax(pt, ph));
    if (s->guidance == 1) {
      double yr, dyr;
      offtrack |= rail_eval2(s, s->y[r], s->dy[r], p0[k][0], &yr, &dyr, &ddyr0[k]);
      yr0[k] = yr + yc;
      dyr0[k] = dyr;
      double e = p0[k][1] - (yc + yr), re = v0[1] - dyr * v0[0];
      double pl = e - 0.5 * s->lclear, pr = -e - 0.5 * s->lclear;
      pen_pred = fmax(pen_pred, fmax(fmax(pl, pl + re * s->dt), fmax(pr, pr - re * s->dt)));
    }
  }
  double Mss = d->M[m->M_rowadr[sl->slide_dof] + m->M_rownnz[sl->slide_dof] - 1];
  double Mhh = d->M[m->M_rowadr[sl->pin_dof] + m->M_rownnz[sl->pin_dof] - 1];
  const int N = substep_count(s, pen_pred, Mss);
  const double h = s->dt / N;
  double grav_s = -sl->mass * s->grav * Js[2];

  double ds = 0, dh = 0, vs_ = s_dot0, vh = h_dot0;
  double Fsum[NPT][3] = {{0}}, ntop[NPT] = {0}, nhook[NPT] = {0}, nside[NPT] = {0}, ffric[NPT] = {0};
  double pen_max = -1e30, gap_top = 1e30, gap_hook = 1e30, gap_side = 1e30;
  for (int n = 0; n < N; n++) {
    double tau = n * h;
    double Qs = grav_s - s->kc * (sq + ds - u) - s->cc * (vs_ - du), Qh = 0;
    for (int k = 0; k < NPT; k++) {
      double p[3], v[3];
      for (int c = 0; c < 3; c++) {
        p[c] = p0[k][c] + vo[k][c] * tau + Js[c] * ds + Jh[k][c] * dh;
        v[c] = vo[k][c] + Js[c] * vs_ + Jh[k][c] * vh;
      }
      // within one step a point moves < 5 mm along the rail (< 1/10 of a grid cell): height and slope
      // there from the step-start Hermite value, slope and curvature (Taylor to second order; the
      // first-order version misses the slope change, ~1-2 % of the damping force at 230 m/s)
      double dxk = p[0] - p0[k][0];
      double zr = zr0[k] + (dzr0[k] + 0.5 * ddzr0[k] * dxk) * dxk, dzr = dzr0[k] + ddzr0[k] * dxk;
      double dtop = zr - p[2], rtop = dzr * v[0] - v[2];
      double dhook = -dtop - s->vclear, rhook = -rtop;
      double ft = impact(dtop, rtop, s->k, s->e, s->c, s->dmax);
      double fh = impact(dhook, rhook, s->k, s->e, s->c, s->dmax);
      double F[3] = {0, 0, ft - fh};
      double fside = 0;
      if (s->guidance == 1) {
        double yr = yr0[k] + (dyr0[k] + 0.5 * ddyr0[k] * dxk) * dxk, dyr = dyr0[k] + ddyr0[k] * dxk;
        double e = p[1] - yr, re = v[1] - dyr * v[0];
        double fl = impact(e - 0.5 * s->lclear, re, s->k, s->e, s->c, s->dmax);
        double fr = impact(-e - 0.5 * s->lclear, -re, s->k, s->e, s->c, s->dmax);
        F[1] = fr - fl;
        fside = fl + fr;
        if (n == 0) {
          gap_side = fmin(gap_side, 0.5 * s->lclear - fabs(e));
          pen_max = fmax(pen_max, fabs(e) - 0.5 * s->lclear);
        }
      }
      double fx = -friction_mu(v[0], s->mus, s->mud, s->vs, s->vd) * (ft + fh + fside);
      F[0] = fx;
      for (int c = 0; c < 3; c++) Fsum[k][c] += F[c];
      ntop[k] += ft; nhook[k] += fh; nside[k] += fside; ffric[k] += fx;
      Qs += Js[0] * F[0] + Js[1] * F[1] + Js[2] * F[2];
      Qh += Jh[k][0] * F[0] + Jh[k][1] * F[1] + Jh[k][2] * F[2];
      if (n == 0) {
        pen_max = fmax(pen_max, fmax(dtop, dhook));
        gap_top = fmin(gap_top, -dtop);
        gap_hook = fmin(gap_hook, -dhook);
      }
    }
    vs_ += h * Qs / Mss;
    vh += h * Qh / Mhh;
    ds += h * vs_;
    dh += h * vh;
  }
  // MuJoCo's semi-implicit step will move the two dofs by dt * (new velocity); the sub-cycled path
  // moved them by ds, dh. `advance` adds the difference, so the slipper follows the sub-step
  // trajectory (0 when N = 1) while the velocities stay MuJoCo's coupled ones.
  sl->corr_s = ds - s->dt * vs_;
  sl->corr_h = dh - s->dt * vh;

  // --- revise method (000 paper): additional force of the irregularity at the shoe's contact nodes
  double frev = 0, drev = 0, Frev[3] = {0, 0, 0}, Trev[3] = {0, 0, 0};
  if (s->revise) {
    for (int i = 0; i < s->rnodes; i++) {
      double lx = sl->px[0] + (sl->px[NPT - 1] - sl->px[0]) * (i + 0.5) / s->rnodes;
      double rr[3] = {R[0] * lx + R[2] * sl->pz, R[3] * lx + R[5] * sl->pz, R[6] * lx + R[8] * sl->pz}, w[3];
      double p[3] = {xb[0] + rr[0], xb[1] + rr[1], xb[2] + rr[2]};
      cross3(vel, rr, w);
      double vx = vel[3] + w[0], vz = vel[5] + w[2];
      double ir, dir, zb, dzb;
      offtrack |= rail_eval(s, s->z[r], s->dz[r], p[0], &ir, &dir);
      rail_eval(s, s->zb[r], s->dzb[r], p[0], &zb, &dzb);
      ir -= zb;     // irregularity above the base level, and its slope
      dir -= dzb;
      double delta = revise_deformation(s, p[2] - zc - zb, ir, dir, vx, vz);
      if (delta <= 0) continue;
      double f = s->rk * delta + s->rc * (dir * vx - vz);
      if (f <= 0) continue;
      double fx = -friction_mu(vx, s->mus, s->mud, s->vs, s->vd) * f;
      double F[3] = {fx, 0, f}, t[3];
      cross3(rr, F, t);
      for (int c = 0; c < 3; c++) { Frev[c] += F[c]; Trev[c] += t[c]; }
      frev += f;
      drev = fmax(drev, delta);
    }
  }

  // --- planar pair: the slider stays in its rail's vertical-longitudinal plane
  double pc[3], vc[3], rc[3] = {R[2] * sl->pz, R[5] * sl->pz, R[8] * sl->pz}, wc[3];
  for (int c = 0; c < 3; c++) pc[c] = xb[c] + rc[c];
  cross3(vel, rc, wc);
  for (int c = 0; c < 3; c++) vc[c] = vel[3 + c] + wc[c];
  double yr = 0, dyr = 0;
  if (s->guidance == 0) {
    // The planar pair guides along the track centreline's alignment (mean of both rails): each
    // rail's own alignment would change the gauge, which a rigid sled held by bilateral guides
    // cannot follow (the paper's planar pair has no alignment; gap guidance uses each rail's own).
    double y2, dy2;
    offtrack |= rail_eval(s, s->y[0], s->dy[0], pc[0], &yr, &dyr);
    offtrack |= rail_eval(s, s->y[1], s->dy[1], pc[0], &y2, &dy2);
    yr = 0.5 * (yr + y2);
    dyr = 0.5 * (dyr + dy2);
  } else {
    offtrack |= rail_eval(s, s->y[r], s->dy[r], pc[0], &yr, &dyr);
  }
  double fg = 0;
  if (s->guidance == 0) {
    double e = pc[1] - (yc + yr), re = vc[1] - dyr * vc[0];
    fg = -s->klat * e - s->clat * re;
  }
  double roll = atan2(R[7], R[8]);               // rotation about x
  double yaw = atan2(R[3], R[0]) - atan(dyr);    // about z, relative to the rail's direction
  // total force and torque about the slider origin: one Jacobian product per slider
  double Ftot[3] = {0, fg, 0};
  double Ttot[3] = {-s->kroll * roll - s->croll * vel[0], 0, -s->kyaw * yaw - s->cyaw * vel[2]};
  double tg[3], fgv[3] = {0, fg, 0};
  cross3(rc, fgv, tg);
  for (int c = 0; c < 3; c++) Ttot[c] += tg[c];
  double Fcon[3] = {Frev[0], Frev[1], Frev[2]};
  for (int c = 0; c < 3; c++) { Ftot[c] += Frev[c]; Ttot[c] += Trev[c]; }
  for (int k = 0; k < NPT; k++) {
    double F[3] = {Fsum[k][0] / N, Fsum[k][1] / N, Fsum[k][2] / N}, rr[3], t[3];
    for (int c = 0; c < 3; c++) rr[c] = p0[k][c] - xb[c];
    cross3(rr, F, t);
    for (int c = 0; c < 3; c++) { Ftot[c] += F[c]; Ttot[c] += t[c]; Fcon[c] += F[c]; }
  }
  apply_wrench(m, d, sl->body, Ftot, Ttot, xb);
  if (sl->phi) {
    // the rail's x/y forces on the slipper; its and its pin's inertia are lumped at the pin node of the FE
    double Fxy[3] = {Fcon[0], Fcon[1] + fg, 0};
    modal_force(s, d, sl->phi, Fxy);
  }

  // --- outputs
  double nt = 0, nh = 0, nsd = 0, fr = 0;
  for (int k = 0; k < NPT; k++) { nt += ntop[k]; nh += nhook[k]; nsd += nside[k]; fr += ffric[k]; }
  out[0] = nt / N; out[1] = nh / N; out[2] = nsd / N; out[3] = fr / N;
  out[4] = fg; out[5] = fspring;
  out[6] = pen_max; out[7] = gap_top; out[8] = gap_hook; out[9] = (s->guidance == 1) ? gap_side : 0.0;
  out[10] = (nt > 0 ? 1 : 0) | (nh > 0 ? 2 : 0) | (nsd > 0 ? 4 : 0);
  for (int k = 0; k < NPT; k++) {
    out[11 + k] = ntop[k] / N;
    out[13 + k] = nhook[k] / N;
    out[15 + k] = nside[k] / N;
  }
  out[17] = roll; out[18] = yaw; out[19] = N;
  out[20] = frev; out[21] = drev;
  return offtrack;
}

// push-only spring-damper along x between two bodies (or a body and the ground)
static double bumper_force(const mjModel* m, mjData* d, const Sled* s, const Bumper* bu) {
  double pa[3], va[3], pb[3] = {bu->pb[0], 0, 0}, vb[3] = {0, 0, 0};
  point_state(m, d, bu->body_a, bu->pa, pa, va);
  if (bu->body_b >= 0) point_state(m, d, bu->body_b, bu->pb, pb, vb);
  double u = 0, du = 0;
  if (bu->phi_a) modal_disp(s, d, bu->phi_a, 0, &u, &du);
  // compression: A closes on B beyond the gap (gap counted from the points' rest separation)
  double delta = (pa[0] + u) - pb[0] - bu->gap;
  double rate = (va[0] + du) - vb[0];
  if (delta <= 0) return 0.0;
  double f = bu->k * delta + bu->c * rate;
  if (f <= 0) return 0.0;
  double Fa[3] = {-f, 0, 0}, Fb[3] = {f, 0, 0};
  apply_wrench(m, d, bu->body_a, Fa, ZERO3, pa);
  if (bu->body_b >= 0) apply_wrench(m, d, bu->body_b, Fb, ZERO3, pb);
  if (bu->phi_a) modal_force(s, d, bu->phi_a, Fa);
  return f;
}

// ---------------------------------------------------------------- plugin callbacks

static int sled_nstate(const mjModel* m, int inst) {
  // number of sliders = words in the 'sliders' attribute
  const char* p = cfg(m, inst, "sliders");
  int n = 0, inword = 0;
  for (; *p; p++) {
    int ws = (*p == ' ' || *p == '\t' || *p == '\n');
    if (!ws && !inword) n++;
    inword = !ws;
  }
  return n * SLIDER_OUT + GLOBAL_OUT;
}

static int sled_init(const mjModel* m, mjData* d, int inst) {
  Sled* s = sled_parse(m, inst);
  if (!s) return -1;
  for (int j = 0; j < s->modes.nmode; j++) {
    int dof = s->modes.mode_dof[j];
    if (m->dof_jntid[dof] < 0 || m->jnt_qposadr[m->dof_jntid[dof]] != m->jnt_dofadr[m->dof_jntid[dof]]) {
      // mode joints come before any free/ball joint in the tree so that qpos and qvel addresses agree
      mju_warning("rocketsled.sled: modal joint %d has qpos address != dof address", j);
      sled_free(s);
      return -1;
    }
  }
  d->plugin_data[inst] = (uintptr_t)s;
  return 0;
}

static void sled_destroy(mjData* d, int inst) {
  sled_free((Sled*)d->plugin_data[inst]);
  d->plugin_data[inst] = 0;
}

static void sled_reset(const mjModel* m, mjtNum* state, void* data, int inst) {
  memset(state, 0, sizeof(mjtNum) * m->plugin_statenum[inst]);
}

static void sled_copy(mjData* dest, const mjModel* m, const mjData* src, int inst) {
  // parsed tables are immutable: re-parse for the copy so each mjData owns its own
  if (dest->plugin_data[inst]) sled_free((Sled*)dest->plugin_data[inst]);
  dest->plugin_data[inst] = (uintptr_t)sled_parse(m, inst);
}

static void sled_advance(const mjModel* m, mjData* d, int inst) {
  Sled* s = (Sled*)d->plugin_data[inst];
  if (!s) return;
  for (int i = 0; i < s->nslider; i++) {
    Slider* sl = &s->sl[i];
    d->qpos[m->jnt_qposadr[sl->slide_jnt]] += sl->corr_s;
    d->qpos[m->jnt_qposadr[sl->pin_jnt]] += sl->corr_h;
    sl->corr_s = sl->corr_h = 0;
  }
}

static void sled_compute(const mjModel* m, mjData* d, int inst, int capability) {
  Sled* s = (Sled*)d->plugin_data[inst];
  if (!s) return;
  s->dt = m->opt.timestep;  // the model's step may be changed after init
  mjtNum* st = d->plugin_state + m->plugin_stateadr[inst];
  int offtrack = 0;
  for (int i = 0; i < s->nslider; i++) offtrack |= slider_forces(m, d, s, &s->sl[i], st + SLIDER_OUT * i);
  mjtNum* g = st + SLIDER_OUT * s->nslider;
  memset(g, 0, sizeof(mjtNum) * GLOBAL_OUT);
  for (int b = 0; b < s->nbumper; b++) g[3 + b] = bumper_force(m, d, s, &s->bu[b]);

  // thrust along the rocket axis at the nozzle-axis point
  double f = thrust_at(s, d->time);
  const double* R = d->xmat + 9 * s->thrust_body;
  double F[3], p[3], v[3];
  for (int r = 0; r < 3; r++) F[r] = f * (R[3 * r] * s->thrust_axis[0] + R[3 * r + 1] * s->thrust_axis[1] + R[3 * r + 2] * s->thrust_axis[2]);
  point_state(m, d, s->thrust_body, s->thrust_point, p, v);
  apply_wrench(m, d, s->thrust_body, F, ZERO3, p);
  modal_force(s, d, s->thrust_phi, F);
  g[0] = f;

  // drag against each sled's motion along the track
  for (int i = 0; i < s->ndrag; i++) {
    Drag* dr = &s->dr[i];
    point_state(m, d, dr->body, dr->point, p, v);
    double fd = drag_at(dr, v[0]);
    double Fd[3] = {v[0] > 0 ? -fd : (v[0] < 0 ? fd : 0), 0, 0};
    apply_wrench(m, d, dr->body, Fd, ZERO3, p);
    modal_force(s, d, dr->phi, Fd);
    g[1 + i] = fd;
  }
  g[6] = offtrack;
}

mjPLUGIN_LIB_INIT(rocketsled_sled) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = "rocketsled.sled";
  plugin.capabilityflags |= mjPLUGIN_PASSIVE;
  plugin.nattribute = NATTR;
  plugin.attributes = ATTRS;
  plugin.nstate = sled_nstate;
  plugin.init = sled_init;
  plugin.destroy = sled_destroy;
  plugin.copy = sled_copy;
  plugin.reset = sled_reset;
  plugin.compute = sled_compute;
  plugin.advance = sled_advance;
  mjp_registerPlugin(&plugin);
}
