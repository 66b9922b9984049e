"""The slipper-rail contact law (Adams IMPACT + Adams friction), as readable numpy.

The law runs natively in the plugin `rocketsled.sled` (csrc/sled.c); this module is its reference:
the public functions below are the test oracle, and `SLIDER_FIELDS` / `GLOBAL_FIELDS` name the
plugin's per-step outputs (its plugin state). SI units throughout.
"""
from __future__ import annotations

import ctypes
import math
import os

import numpy as np

# per-slipper outputs in the plugin state, in order (SLIDER_OUT = 22 in sled.c)
SLIDER_FIELDS = (
    ("normal_top", "N"), ("normal_hook", "N"), ("normal_side", "N"), ("friction", "N"), ("guide_lateral", "N"),
    ("spring", "N"), ("penetration", "m"), ("gap_top", "m"), ("gap_hook", "m"), ("gap_side", "m"),
    ("state", "-"), ("top_rear", "N"), ("top_front", "N"), ("hook_rear", "N"), ("hook_front", "N"),
    ("side_rear", "N"), ("side_front", "N"), ("roll", "rad"), ("yaw", "rad"), ("substeps", "-"),
    ("revise_force", "N"), ("revise_deformation", "m"),
)
GLOBAL_FIELDS = (
    ("thrust", "N"), ("drag_driver", "N"), ("drag_product", "N"), ("damper_l", "N"), ("damper_r", "N"),
    ("stop", "N"), ("offtrack", "-"), ("spare1", "-"), ("spare2", "-"), ("spare3", "-"), ("spare4", "-"),
    ("spare5", "-"),
)
STATE_TOP, STATE_HOOK, STATE_SIDE = 1, 2, 4


def step(x, x0, h0, x1, h1):
    """Adams STEP: h0 for x <= x0, h1 for x >= x1, cubic h0 + (h1-h0)·Δ²(3-2Δ) between (any shape)."""
    x = np.asarray(x, dtype=float)
    d = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d)


def impact_force(penetration, rate, k, exponent, damping, dmax):
    """Adams IMPACT normal force [N] from penetration δ [m] (> 0 in contact) and its rate δ̇ [m/s].

    F = max(0, k·δ^e + STEP(δ, 0, 0, dmax, c)·δ̇) for δ > 0, else 0. Damping is zero at first touch
    and full at penetration dmax; the max() keeps the contact from pulling. k in N/m^e, c in N·s/m.
    """
    d = np.asarray(penetration, dtype=float)
    r = np.asarray(rate, dtype=float)
    inside = d > 0
    dp = np.where(inside, d, 0.0)
    f = k * dp**exponent + step(dp, 0.0, 0.0, dmax, damping) * r
    return np.where(inside, np.maximum(f, 0.0), 0.0)


def friction_coefficient(slip_speed, mu_static, mu_dynamic, v_stiction, v_friction):
    """Adams contact friction coefficient, signed like the slip speed [m/s]; friction force = -μ·N.

    |v| < vs: STEP(v, -vs, -μs, vs, μs); vs <= |v| <= vd: STEP(|v|, vs, μs, vd, μd)·sign(v); above: μd·sign(v).
    No true sticking: μ passes through 0 at v = 0.
    """
    v = np.asarray(slip_speed, dtype=float)
    a = np.abs(v)
    sgn = np.where(v > 0, 1.0, -1.0)
    low = step(v, -v_stiction, -mu_static, v_stiction, mu_static)
    mid = step(a, v_stiction, mu_static, v_friction, mu_dynamic) * sgn
    return np.where(a < v_stiction, low, np.where(a <= v_friction, mid, mu_dynamic * sgn))


def static_penetration(load, k, exponent, points=2):
    """Penetration [m] at which `points` contact points share a static normal load [N]."""
    return (np.asarray(load, dtype=float) / points / k) ** (1.0 / exponent)


# ------------------------------------------------------------------------------------------------
# The numpy twin of the native plugin: everything `sled_compute` (csrc/sled.c) does in one step.
# ------------------------------------------------------------------------------------------------
#
# It reads the same plugin config strings, computes the same forces from a compiled MjModel and an
# MjData whose position stage is done (inside a passive callback, or after mj_forward), and returns
# the generalised force the plugin adds to qfrc_passive together with the plugin-state outputs
# (SLIDER_FIELDS per slipper, then GLOBAL_FIELDS). It uses MuJoCo's own API (mj_objectVelocity,
# mj_applyFT) where the plugin walks kinematics itself, so it is an independent check of the
# plugin's bookkeeping, and the same law: it is the oracle of tests/test_contact.py and the
# "python law" of tools/bench.py.

PLUGIN_NAME = "rocketsled.sled"
N_POINTS = 2             # contact points per shoe: rear and front edge (NPT in sled.c)
SUBSTEP_LAMBDA = 0.2     # dt·(c/m + ω) per contact sub-step (SUBSTEP_LAMBDA in sled.c)
GUIDANCE = {0: "planar", 1: "gap"}


def substep_count(pen_pred, mass, *, substeps, dt, k, exponent, damping, dmax, points=N_POINTS) -> int:
    """Contact sub-steps for one slipper this step: dt·(n·c_eff/m + √(n·k_t/m)) / SUBSTEP_LAMBDA, rounded up.

    The stiffness k_t = e·k·δ^(e-1) and damping c_eff = STEP(δ, 0, 0, dmax, c) are those of the deepest
    penetration predicted over the step (`pen_pred`, from the step-start state) on `points` points at
    once, `mass` the slide dof's diagonal inertia; 1 when out of contact or sub-cycling is off,
    at most `substeps`.
    """
    if substeps <= 1 or pen_pred <= 0.0:
        return 1
    ceff = float(step(pen_pred, 0.0, 0.0, dmax, damping))
    kt = exponent * k * pen_pred ** (exponent - 1.0)
    lam = dt * (points * ceff / mass + math.sqrt(points * kt / mass))
    return int(min(max(math.ceil(lam / SUBSTEP_LAMBDA), 1), substeps))


def _mujoco_library() -> ctypes.CDLL:
    import mujoco
    root = os.path.dirname(mujoco.__file__)
    libs = sorted(f for f in os.listdir(root) if f.startswith("libmujoco.so"))
    if not libs:
        raise RuntimeError(f"no libmujoco.so in {root}")
    return ctypes.CDLL(os.path.join(root, libs[-1]))   # already loaded by `import mujoco`: same handle


class _MjpPluginHead(ctypes.Structure):
    # the leading fields of mjpPlugin (mujoco/mjplugin.h)
    _fields_ = [("name", ctypes.c_char_p), ("nattribute", ctypes.c_int),
                ("attributes", ctypes.POINTER(ctypes.c_char_p))]


def plugin_attribute_names(model, instance: int = 0) -> tuple[str, ...]:
    """Attribute names of a plugin instance's plugin, in its registered order (from MuJoCo's registry)."""
    lib = _mujoco_library()
    lib.mjp_getPluginAtSlot.restype = ctypes.POINTER(_MjpPluginHead)
    lib.mjp_getPluginAtSlot.argtypes = [ctypes.c_int]
    p = lib.mjp_getPluginAtSlot(int(model.plugin[instance]))
    if not p:
        raise RuntimeError(f"plugin instance {instance}: no plugin registered at slot {model.plugin[instance]}")
    head = p.contents
    return tuple(head.attributes[i].decode() for i in range(head.nattribute))


def plugin_config(model, instance: int = 0) -> dict[str, str]:
    """The config strings of a compiled plugin instance (what mj_getPluginConfig returns, as a dict).

    MjModel.plugin_attr holds the values of every attribute of the instance's plugin, in the plugin's
    attribute order, each terminated by a NUL byte.
    """
    names = plugin_attribute_names(model, instance)
    start = int(model.plugin_attradr[instance])
    end = int(model.plugin_attradr[instance + 1]) if instance + 1 < model.nplugin else len(model.plugin_attr)
    values = bytes(np.asarray(model.plugin_attr[start:end], dtype=np.uint8)).split(b"\0")
    return {name: values[i].decode() for i, name in enumerate(names)}


def _numbers(text: str) -> np.ndarray:
    return np.array([float(w) for w in text.replace(";", " ").split()], dtype=float)


def _segments(text: str) -> list[str]:
    return text.split(";") if text else []


def _rot(R, v):
    """R @ v over leading axes, summed in the plugin's order (R[..., r, 0]·v0 + R[..., r, 1]·v1 + ...)."""
    return R[..., 0] * v[..., None, 0] + R[..., 1] * v[..., None, 1] + R[..., 2] * v[..., None, 2]


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


class ReferenceLaw:
    """Numpy twin of rocketsled.sled, configured from the same plugin config strings of a compiled model.

    ReferenceLaw(model) reads the config of plugin instance `instance` of `model`; pass `config`
    (the dict given to spec.add_plugin) to configure it for a model compiled without the plugin
    (see `from_spec`). `qfrc(m, d)` is one evaluation; `install()` makes it the mjcb_passive callback.
    """

    def __init__(self, model, instance: int = 0, config: dict | None = None, rail_in_substeps: str = "linearised"):
        import mujoco
        self._mj = mujoco
        if rail_in_substeps not in ("linearised", "exact"):
            raise ValueError(f"rail_in_substeps={rail_in_substeps!r}: 'linearised' (as the plugin) or 'exact'")
        # within a step the plugin reads the rail as its step-start height and slope, linearised in the
        # point's travel ('linearised'); 'exact' evaluates the Hermite table at every sub-step instead
        self.rail_in_substeps = rail_in_substeps
        cfg = dict(config) if config is not None else plugin_config(model, instance)
        self.config = cfg

        def num(key):
            return float(_numbers(cfg[key])[0])

        def pair(key):
            a = _numbers(cfg[key])
            return float(a[0]), float(a[1])

        # contact law
        self.k, self.e, self.c, self.dmax = num("k"), num("e"), num("c"), num("dmax")
        self.mus, self.mud, self.vs, self.vd = num("mu_static"), num("mu_dynamic"), num("v_stiction"), num("v_friction")
        self.vclear, self.lclear = num("vertical_clearance"), num("lateral_clearance")
        self.guidance = int(num("guidance"))
        self.substeps = int(num("substeps"))
        self.klat, self.clat = pair("guide_lateral")
        self.kroll, self.croll = pair("guide_roll")
        self.kyaw, self.cyaw = pair("guide_yaw")
        self.kc, self.cc = pair("compliance")
        self.grav = num("gravity")

        # track: cubic Hermite tables on a uniform grid, [rail] x [node]
        self.x0, self.dx = num("track_x0"), num("track_dx")
        self.rail_y, self.rail_z = _numbers(cfg["rail_y"]), _numbers(cfg["rail_z"])
        self.tz = np.stack([_numbers(cfg["z_left"]), _numbers(cfg["z_right"])])
        self.tdz = np.stack([_numbers(cfg["dz_left"]), _numbers(cfg["dz_right"])])
        self.ty = np.stack([_numbers(cfg["y_left"]), _numbers(cfg["y_right"])])
        self.tdy = np.stack([_numbers(cfg["dy_left"]), _numbers(cfg["dy_right"])])
        self.ntrack = self.tz.shape[1]

        # sliders: the slider body has slide (compliance) + yaw hinge, its parent (the pin) one hinge
        names = cfg["sliders"].split()
        self.slider_names = names
        self.body = np.array([model.body(n).id for n in names])
        self.rail = _numbers(cfg["slider_rail"]).astype(int)
        self.sled = _numbers(cfg["slider_sled"]).astype(int)
        self.px = _numbers(cfg["point_x"])
        self.pz = num("shoe_z")
        self.mass = model.body_mass[self.body].copy()
        ja = model.body_jntadr[self.body]
        pin = model.body_parentid[self.body]
        ok = ((model.body_jntnum[self.body] == 2) & (model.jnt_type[ja] == mujoco.mjtJoint.mjJNT_SLIDE)
              & (model.jnt_type[ja + 1] == mujoco.mjtJoint.mjJNT_HINGE) & (model.body_jntnum[pin] == 1)
              & (model.jnt_type[model.body_jntadr[pin]] == mujoco.mjtJoint.mjJNT_HINGE))
        if not ok.all():
            raise ValueError(f"sliders {[n for n, o in zip(names, ok) if not o]} lack the pin-hinge / slide+hinge layout")
        self.slide_jnt, self.yaw_jnt, self.pin_jnt = ja, ja + 1, model.body_jntadr[pin]
        self.slide_dof, self.pin_dof = model.jnt_dofadr[ja], model.jnt_dofadr[self.pin_jnt]
        self.slide_qadr = model.jnt_qposadr[ja]
        self.sled_body = [model.body(n).id for n in cfg["sleds"].split()]

        # modes of the driver sled (slide joints whose qpos and dof addresses coincide)
        mode_names = cfg.get("modes", "").split()
        self.mode_dof = np.array([model.joint(n).dofadr[0] for n in mode_names], dtype=int)
        nm = self.nmode = len(mode_names)
        drv = self.sled == 0
        self.phi = np.zeros((len(names), nm, 3))   # (slider, mode, xyz) at the pin node; zero off the driver
        self.has_phi = drv & (nm > 0)
        if nm:
            self.phi[drv] = _numbers(cfg["phi_sliders"]).reshape(int(drv.sum()), nm, 3)

        # bumpers "bodyA bodyB|ground ax ay az bx by bz k c gap"; shapes for those on the driver sled
        self.bumpers = []
        for seg in _segments(cfg.get("bumpers", ""))[:3]:
            w = seg.split()
            if len(w) != 11:
                continue
            v = [float(x) for x in w[2:]]
            self.bumpers.append(dict(body_a=model.body(w[0]).id, body_b=-1 if w[1] == "ground" else model.body(w[1]).id,
                                     pa=np.array(v[0:3]), pb=np.array(v[3:6]), k=v[6], c=v[7], gap=v[8], phi=None))
        if nm:
            phis = _numbers(cfg["phi_bumpers"]).reshape(-1, nm, 3)
            on_driver = [b for b in self.bumpers if b["body_a"] == self.sled_body[0]]
            if len(on_driver) != len(phis):
                raise ValueError(f"phi_bumpers has {len(phis)} shapes for {len(on_driver)} bumpers on the driver sled")
            for b, ph in zip(on_driver, phis):
                b["phi"] = ph

        # thrust "body px py pz ax ay az": piecewise cubic in (t - break), optional constant-mass correction
        w = cfg["thrust"].split()
        self.thrust_body = model.body(w[0]).id
        self.thrust_point = np.array([float(x) for x in w[1:4]])
        self.thrust_axis = np.array([float(x) for x in w[4:7]])
        self.breaks = _numbers(cfg["thrust_breaks"])
        self.coef = _numbers(cfg["thrust_coef"]).reshape(-1, 4)
        self.eq_mass, self.eq_prop, self.eq_rate, self.eq_t0, self.eq_t1 = _numbers(cfg["thrust_equivalent"])
        self.thrust_phi = _numbers(cfg["phi_thrust"]).reshape(nm, 3) if nm else None

        # drag per sled "body px py pz kq"; drag_table "v0 f0 v1 f1 ..." per sled ('' = kq·v² form)
        tables = _segments(cfg.get("drag_table", ""))
        self.drags = []
        for i, seg in enumerate(_segments(cfg.get("drag", ""))[:2]):
            w = seg.split()
            if len(w) != 5:
                continue
            tab = _numbers(tables[i]) if i < len(tables) else np.zeros(0)
            tab = tab[: 2 * (len(tab) // 2)].reshape(-1, 2)
            phi = _numbers(cfg["phi_drag"]).reshape(nm, 3) if (nm and not self.drags) else None
            self.drags.append(dict(body=model.body(w[0]).id, point=np.array([float(x) for x in w[1:4]]),
                                   kq=float(w[4]), table=tab if len(tab) >= 2 else None, phi=phi))
        # elastic-deformation revise method (000 paper), contact_model 1: the shoe edges meet the rail's
        # base level by IMPACT and the irregularity acts through `revise_nodes` nodes per shoe
        cm = cfg.get("contact_model", "").strip()
        self.revise = bool(cm) and int(float(cm.split()[0])) == 1
        if self.revise:
            rv = _numbers(cfg["revise"])
            self.rk, self.rc, self.rnodes, self.revise_theoretical = float(rv[0]), float(rv[1]), int(rv[2]), int(rv[3])
            self.tzb = np.stack([_numbers(cfg["zb_left"]), _numbers(cfg["zb_right"])])
            self.tdzb = np.stack([_numbers(cfg["dzb_left"]), _numbers(cfg["dzb_right"])])
            cv = _numbers(cfg["revise_curve"]).reshape(-1, 2)
            self.curve_v, self.curve_d = cv[:, 0].copy(), cv[:, 1].copy()
        self.outputs = None   # outputs of the last installed-callback evaluation

    @classmethod
    def from_spec(cls, spec, model=None, name: str = "sled", **kw) -> "ReferenceLaw":
        """Configured from the `config` of the spec's plugin instance `name`; `model` defaults to spec.compile().

        For a model without the plugin: law = ReferenceLaw.from_spec(spec) before deleting the instance,
        or ReferenceLaw(model_without, config=config) with the config dict itself.
        """
        config = dict(spec.plugin(name).config)
        return cls(model if model is not None else spec.compile(), config=config, **kw)

    # ---------------------------------------------------------------- law pieces

    def _rail(self, table, slope, rail, x):
        """Cubic Hermite value and slope of rails `rail` at track positions x; off = left the table."""
        u = (x - self.x0) / self.dx
        i = np.floor(u)
        lo, hi = i < 0, i > self.ntrack - 2
        off = lo | hi
        i = np.where(lo, 0, np.where(hi, self.ntrack - 2, i)).astype(int)
        u = np.where(lo, 0.0, np.where(hi, float(self.ntrack - 1), u))
        t = u - i
        t2, t3 = t * t, t * t * t
        h = self.dx
        z0, z1 = table[rail, i], table[rail, i + 1]
        m0, m1 = slope[rail, i] * h, slope[rail, i + 1] * h
        val = (2 * t3 - 3 * t2 + 1) * z0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * z1 + (t3 - t2) * m1
        der = ((6 * t2 - 6 * t) * z0 + (3 * t2 - 4 * t + 1) * m0 + (-6 * t2 + 6 * t) * z1 + (3 * t2 - 2 * t) * m1) / h
        self._curv = ((12 * t - 6) * z0 + (6 * t - 4) * m0 + (6 - 12 * t) * z1 + (6 * t - 2) * m1) / (h * h)
        return val, der, off

    def _impact(self, delta, rate):
        return impact_force(delta, rate, self.k, self.e, self.c, self.dmax)

    def _mu(self, v):
        return friction_coefficient(v, self.mus, self.mud, self.vs, self.vd)

    def _velocity(self, m, d, body):
        """[ω, v] of a body at its origin, world frame (mj_objectVelocity)."""
        res = np.zeros(6)
        self._mj.mj_objectVelocity(m, d, self._mj.mjtObj.mjOBJ_BODY, int(body), res, 0)
        return res

    def _point_state(self, m, d, body, local):
        R = d.xmat[body].reshape(3, 3)
        x = d.xpos[body]
        p = x + _rot(R, np.asarray(local, float))
        vel = self._velocity(m, d, body)
        return p, vel[3:] + _cross(vel[:3], p - x)

    def _apply(self, m, d, q, force, torque, point, body):
        self._mj.mj_applyFT(m, d, np.asarray(force, float), np.asarray(torque, float),
                            np.asarray(point, float), int(body), q)

    def _modal_force(self, d, q, phi, F):
        """Φᵀ(Rᵀ F) on the modal coordinates for a world force F at a driver-sled node."""
        if phi is None or self.nmode == 0:
            return
        R = d.xmat[self.sled_body[0]].reshape(3, 3)
        fl = R.T @ F
        q[self.mode_dof] += phi[:, 0] * fl[0] + phi[:, 1] * fl[1] + phi[:, 2] * fl[2]

    def _modal_disp(self, d, phi, comp):
        """Deflection and its rate of the driver sled along sled axis `comp` at the node(s) of phi (..., mode, 3)."""
        if self.nmode == 0:
            z = np.zeros(phi.shape[:-2])
            return z, z.copy()
        return phi[..., comp] @ d.qpos[self.mode_dof], phi[..., comp] @ d.qvel[self.mode_dof]

    def thrust(self, t: float) -> float:
        """Thrust [N] at time t: the piecewise cubic (zero outside its breaks), constant-mass corrected."""
        b = self.breaks
        if t < b[0] or t > b[-1]:
            return 0.0
        lo = int(np.clip(np.searchsorted(b[:-1], t, side="right") - 1, 0, len(b) - 2))
        tau = t - b[lo]
        c = self.coef[lo]
        f = ((c[0] * tau + c[1]) * tau + c[2]) * tau + c[3]
        if self.eq_mass > 0 and t >= self.eq_t0:
            burnt = self.eq_rate * (min(t, self.eq_t1) - self.eq_t0)
            f *= self.eq_mass / (self.eq_mass + self.eq_prop - burnt)
        return max(f, 0.0)

    @staticmethod
    def drag(dr: dict, v: float) -> float:
        """Drag magnitude [N] at speed v: kq·v², or the table (linear from 0 below it, ∝ v² above it)."""
        a = abs(v)
        tab = dr["table"]
        if tab is None:
            return dr["kq"] * a * a
        vt, ft = tab[:, 0], tab[:, 1]
        if a <= vt[0]:
            return ft[0] * a / vt[0] if vt[0] > 0 else ft[0]
        if a >= vt[-1]:
            return ft[-1] * (a / vt[-1]) * (a / vt[-1])
        return float(np.interp(a, vt, ft))

    # ---------------------------------------------------------------- one step

    def _sliders(self, m, d, q, out):
        """Compliance, sub-cycled contact and guide of every slipper (vectorised over slipper and point)."""
        ns, K = len(self.body), N_POINTS
        dt = float(m.opt.timestep)   # as the plugin: the step in force now
        R = d.xmat[self.body].reshape(ns, 3, 3)
        xb = d.xpos[self.body]
        offtrack = np.zeros(ns, bool)

        # compliance along the slide axis, against the (modally deflected) pin point
        u, du = self._modal_disp(d, self.phi, 2)
        sq, sv = d.qpos[self.slide_qadr], d.qvel[self.slide_dof]
        fspring = -self.kc * (sq - u) - self.cc * (sv - du)
        np.add.at(q, self.slide_dof, fspring)
        if self.nmode:   # reaction on the sled at the pin node, along the sled's z
            q[self.mode_dof] -= (self.phi[:, :, 2] * fspring[:, None]).sum(axis=0)

        # contact points at the step start, and the parts of their velocity not due to slide and pin
        vel = np.stack([self._velocity(m, d, b) for b in self.body])        # (ns, 6) [ω v]
        loc = np.stack([self.px, np.zeros(K), np.full(K, self.pz)], axis=-1)  # (K, 3)
        p0 = xb[:, None, :] + _rot(R[:, None], np.broadcast_to(loc, (ns, K, 3)))
        v0 = vel[:, None, 3:] + _cross(vel[:, None, :3], p0 - xb[:, None, :])
        Js = d.xaxis[self.slide_jnt]                                         # (ns, 3)
        axh, anh = d.xaxis[self.pin_jnt], d.xanchor[self.pin_jnt]
        Jh = _cross(axh[:, None, :], p0 - anh[:, None, :])                   # (ns, K, 3)
        s_dot0, h_dot0 = d.qvel[self.slide_dof], d.qvel[self.pin_dof]
        vo = v0 - Js[:, None, :] * s_dot0[:, None, None] - Jh * h_dot0[:, None, None]
        rail = np.broadcast_to(self.rail[:, None], (ns, K))
        yc, zc = self.rail_y[rail], self.rail_z[rail]

        # revise: the shoe edges meet the rail's base level (its long waves); the rest acts via the nodes
        tz, tdz = (self.tzb, self.tdzb) if self.revise else (self.tz, self.tdz)
        zr, dzr, off = self._rail(tz, tdz, rail, p0[..., 0])
        ddzr0 = self._curv
        offtrack |= off.any(axis=1)
        linear = self.rail_in_substeps == "linearised"
        zr0, dzr0 = zr + zc, dzr
        dtop = zr + zc - p0[..., 2]
        rtop = dzr * v0[..., 0] - v0[..., 2]
        dhook = -dtop - self.vclear
        pred = [dtop, dtop + rtop * dt, dhook, dhook - rtop * dt]
        if self.guidance == 1:
            yr, dyr, off = self._rail(self.ty, self.tdy, rail, p0[..., 0])
            ddyr0 = self._curv
            offtrack |= off.any(axis=1)
            yr0, dyr0 = yr + yc, dyr
            e = p0[..., 1] - (yc + yr)
            re = v0[..., 1] - dyr * v0[..., 0]
            pl, pr = e - 0.5 * self.lclear, -e - 0.5 * self.lclear
            pred += [pl, pl + re * dt, pr, pr - re * dt]
        pen_pred = np.maximum(0.0, np.max(np.stack(pred), axis=0).max(axis=1))
        Mss = d.M[m.M_rowadr[self.slide_dof] + m.M_rownnz[self.slide_dof] - 1]   # diagonal inertia of the dofs
        Mhh = d.M[m.M_rowadr[self.pin_dof] + m.M_rownnz[self.pin_dof] - 1]
        N = np.array([substep_count(p, M, substeps=self.substeps, dt=dt, k=self.k, exponent=self.e,
                                    damping=self.c, dmax=self.dmax) for p, M in zip(pen_pred, Mss)])
        h = dt / N
        grav_s = -self.mass * self.grav * Js[:, 2]

        # sub-cycle: slide and pin dof of each slipper integrated alone (symplectic Euler), the rest frozen
        ds, dh, vs, vh = np.zeros(ns), np.zeros(ns), s_dot0.copy(), h_dot0.copy()
        Fsum = np.zeros((ns, K, 3))
        ntop, nhook, nside, ffric = (np.zeros((ns, K)) for _ in range(4))
        zero = np.zeros((ns, K))
        for n in range(int(N.max())):
            act = n < N                                   # slipper i runs N[i] sub-steps
            tau = (n * h)[:, None, None]
            p = p0 + vo * tau + Js[:, None, :] * ds[:, None, None] + Jh * dh[:, None, None]
            v = vo + Js[:, None, :] * vs[:, None, None] + Jh * vh[:, None, None]
            if linear:   # step-start height and slope, extrapolated along the point's travel
                dxk = p[..., 0] - p0[..., 0]
                zr, dzr = zr0 + (dzr0 + 0.5 * ddzr0 * dxk) * dxk, dzr0 + ddzr0 * dxk
            else:
                zr, dzr, _ = self._rail(tz, tdz, rail, p[..., 0])
                zr = zr + zc
            dtop_n, rtop_n = zr - p[..., 2], dzr * v[..., 0] - v[..., 2]
            dhook_n = -dtop_n - self.vclear
            ft, fh = self._impact(dtop_n, rtop_n), self._impact(dhook_n, -rtop_n)
            Fy, fside = zero, zero
            if self.guidance == 1:
                if linear:
                    yr, dyr = yr0 + (dyr0 + 0.5 * ddyr0 * dxk) * dxk, dyr0 + ddyr0 * dxk
                    e = p[..., 1] - yr
                else:
                    yr, dyr, _ = self._rail(self.ty, self.tdy, rail, p[..., 0])
                    e = p[..., 1] - (yc + yr)
                re = v[..., 1] - dyr * v[..., 0]
                fl = self._impact(e - 0.5 * self.lclear, re)
                fr = self._impact(-e - 0.5 * self.lclear, -re)
                Fy, fside = fr - fl, fl + fr
                if n == 0:
                    gap_side = (0.5 * self.lclear - np.abs(e)).min(axis=1)
                    pen_side = (np.abs(e) - 0.5 * self.lclear).max(axis=1)
            fx = -self._mu(v[..., 0]) * (ft + fh + fside)
            F = np.stack([fx, Fy, ft - fh], axis=-1)
            a = act[:, None]
            Fsum += np.where(a[..., None], F, 0.0)
            ntop += np.where(a, ft, 0.0)
            nhook += np.where(a, fh, 0.0)
            nside += np.where(a, fside, 0.0)
            ffric += np.where(a, fx, 0.0)
            JsF = _dot(Js[:, None, :], F)
            JhF = _dot(Jh, F)
            Qs = grav_s - self.kc * (sq + ds - u) - self.cc * (vs - du) + JsF[:, 0] + JsF[:, 1]
            Qh = 0.0 + JhF[:, 0] + JhF[:, 1]
            if n == 0:
                pen_max = np.maximum(dtop_n, dhook_n).max(axis=1)
                if self.guidance == 1:
                    pen_max = np.maximum(pen_max, pen_side)
                gap_top, gap_hook = (-dtop_n).min(axis=1), (-dhook_n).min(axis=1)
            vs = np.where(act, vs + h * Qs / Mss, vs)
            vh = np.where(act, vh + h * Qh / Mhh, vh)
            ds = np.where(act, ds + h * vs, ds)
            dh = np.where(act, dh + h * vh, dh)
        # the plugin's advance moves the two dofs onto the sub-step path (see sled.c: corr_s, corr_h)
        self._corr = (ds - dt * vs, dh - dt * vh)

        # revise method (000 paper): additional force of the irregularity at the shoe's contact nodes
        Frev, Trev, frev, drev = np.zeros((ns, 3)), np.zeros((ns, 3)), np.zeros(ns), np.zeros(ns)
        if self.revise:
            Frev, Trev, frev, drev, off = self._revise(R, xb, vel)
            offtrack |= off

        # planar pair: lateral guide (planar guidance), roll and yaw held against the rail's direction
        rc = R[:, :, 2] * self.pz
        pc = xb + rc
        vc = vel[:, 3:] + _cross(vel[:, :3], rc)
        if self.guidance == 0:
            # planar guidance follows the track centreline's alignment (the mean of both rails)
            y0, dy0, off0 = self._rail(self.ty, self.tdy, np.zeros(ns, int), pc[:, 0])
            y1, dy1, off1 = self._rail(self.ty, self.tdy, np.ones(ns, int), pc[:, 0])
            yr, dyr, off = 0.5 * (y0 + y1), 0.5 * (dy0 + dy1), off0 | off1
        else:
            yr, dyr, off = self._rail(self.ty, self.tdy, self.rail, pc[:, 0])
        offtrack |= off
        fg = np.zeros(ns)
        if self.guidance == 0:
            e = pc[:, 1] - (self.rail_y[self.rail] + yr)
            fg = -self.klat * e - self.clat * (vc[:, 1] - dyr * vc[:, 0])
        roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
        yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0]) - np.arctan(dyr)
        Fgv = np.stack([np.zeros(ns), fg, np.zeros(ns)], axis=-1)
        Fcon = Fsum / N[:, None, None]                                   # step-averaged contact force per point
        Ftot = Fgv + Fcon.sum(axis=1) + Frev
        Ttot = (np.stack([-self.kroll * roll - self.croll * vel[:, 0], np.zeros(ns),
                          -self.kyaw * yaw - self.cyaw * vel[:, 2]], axis=-1)
                + _cross(rc, Fgv) + _cross(p0 - xb[:, None, :], Fcon).sum(axis=1) + Trev)
        for i in range(ns):
            self._apply(m, d, q, Ftot[i], Ttot[i], xb[i], self.body[i])
            if self.has_phi[i]:   # transmitted through the pin (slider inertia neglected)
                Fc = Fcon[i].sum(axis=0) + Frev[i]
                self._modal_force(d, q, self.phi[i], np.array([Fc[0], Fc[1] + fg[i], 0.0]))

        # outputs (SLIDER_FIELDS)
        nt, nh, nsd = ntop.sum(axis=1), nhook.sum(axis=1), nside.sum(axis=1)
        o = out[: ns * len(SLIDER_FIELDS)].reshape(ns, len(SLIDER_FIELDS))
        o[:, 0], o[:, 1], o[:, 2], o[:, 3] = nt / N, nh / N, nsd / N, ffric.sum(axis=1) / N
        o[:, 4], o[:, 5] = fg, fspring
        o[:, 6], o[:, 7], o[:, 8] = pen_max, gap_top, gap_hook
        o[:, 9] = gap_side if self.guidance == 1 else 0.0
        o[:, 10] = (nt > 0) * STATE_TOP + (nh > 0) * STATE_HOOK + (nsd > 0) * STATE_SIDE
        o[:, 11:13], o[:, 13:15], o[:, 15:17] = ntop / N[:, None], nhook / N[:, None], nside / N[:, None]
        o[:, 17], o[:, 18], o[:, 19] = roll, yaw, N
        o[:, 20], o[:, 21] = frev, drev
        return bool(offtrack.any())

    def _revise(self, R, xb, vel):
        """The revise block of every slipper (rocketsled_mb.revise, steps 1-5) at `rnodes` nodes per shoe, evenly
        spaced between the shoe's edge points at the shoe bottom, from the step-start state.

        Returns the total force and torque about the slider origin (ns, 3) each, Σ node normal force and the
        largest deformation of a force-carrying node (ns,) each, and the off-track flags.
        """
        from rocketsled_mb import revise as rv
        ns, n = len(self.body), self.rnodes
        lx = self.px[0] + (self.px[-1] - self.px[0]) * rv.node_fractions(n)
        loc = np.stack([lx, np.zeros(n), np.full(n, self.pz)], axis=-1)           # (n, 3)
        rr = _rot(R[:, None], np.broadcast_to(loc, (ns, n, 3)))                 # (ns, n, 3)
        p = xb[:, None, :] + rr
        v = vel[:, None, 3:] + _cross(np.broadcast_to(vel[:, None, :3], rr.shape), rr)
        vx, vz = v[..., 0], v[..., 2]
        rail = np.broadcast_to(self.rail[:, None], (ns, n))
        ir, dir_, off = self._rail(self.tz, self.tdz, rail, p[..., 0])
        zb, dzb, _ = self._rail(self.tzb, self.tdzb, rail, p[..., 0])
        ir, dir_ = ir - zb, dir_ - dzb          # irregularity above the base level, and its slope
        mode = "theoretical" if self.revise_theoretical else "revised"
        delta = rv.deformation(p[..., 2] - self.rail_z[rail] - zb, ir, dir_, vx, vz, self.curve_v, self.curve_d, mode)
        f = rv.node_force(delta, dir_, vx, vz, self.rk, self.rc)
        fx = -self._mu(vx) * f
        F = np.stack([fx, np.zeros_like(f), f], axis=-1)
        carrying = f > 0
        return (F.sum(axis=1), _cross(rr, F).sum(axis=1), f.sum(axis=1),
                np.where(carrying, delta, 0.0).max(axis=1), off.any(axis=1))

    def _bumper(self, m, d, q, bu) -> float:
        """Push-only spring-damper along x between two bodies (or a body and the ground stop)."""
        pa, va = self._point_state(m, d, bu["body_a"], bu["pa"])
        if bu["body_b"] >= 0:
            pb, vb = self._point_state(m, d, bu["body_b"], bu["pb"])
        else:
            pb, vb = np.array([bu["pb"][0], 0.0, 0.0]), np.zeros(3)
        u = du = 0.0
        if bu["phi"] is not None:
            u, du = self._modal_disp(d, bu["phi"], 0)
        delta = (pa[0] + u) - pb[0] - bu["gap"]
        rate = (va[0] + du) - vb[0]
        if delta <= 0:
            return 0.0
        f = bu["k"] * delta + bu["c"] * rate
        if f <= 0:
            return 0.0
        Fa = np.array([-f, 0.0, 0.0])
        self._apply(m, d, q, Fa, np.zeros(3), pa, bu["body_a"])
        if bu["body_b"] >= 0:
            self._apply(m, d, q, -Fa, np.zeros(3), pb, bu["body_b"])
        self._modal_force(d, q, bu["phi"], Fa)
        return float(f)

    def qfrc(self, m, d) -> tuple[np.ndarray, np.ndarray]:
        """(nv,) generalised force the plugin adds to qfrc_passive, and its plugin-state outputs."""
        q = np.zeros(m.nv)
        ns = len(self.body)
        out = np.zeros(ns * len(SLIDER_FIELDS) + len(GLOBAL_FIELDS))
        offtrack = self._sliders(m, d, q, out)
        g = out[ns * len(SLIDER_FIELDS):]
        for b, bu in enumerate(self.bumpers):
            g[3 + b] = self._bumper(m, d, q, bu)
        # thrust along the rocket axis at the nozzle-axis point
        f = self.thrust(float(d.time))
        R = d.xmat[self.thrust_body].reshape(3, 3)
        F = f * _rot(R, self.thrust_axis)
        p, _ = self._point_state(m, d, self.thrust_body, self.thrust_point)
        self._apply(m, d, q, F, np.zeros(3), p, self.thrust_body)
        self._modal_force(d, q, self.thrust_phi, F)
        g[0] = f
        # drag against each sled's motion along the track
        for i, dr in enumerate(self.drags):
            p, v = self._point_state(m, d, dr["body"], dr["point"])
            fd = self.drag(dr, v[0])
            Fd = np.array([-fd if v[0] > 0 else (fd if v[0] < 0 else 0.0), 0.0, 0.0])
            self._apply(m, d, q, Fd, np.zeros(3), p, dr["body"])
            self._modal_force(d, q, dr["phi"], Fd)
            g[1 + i] = fd
        g[6] = float(offtrack)
        return q, out

    def advance(self, m, d) -> None:
        """What the plugin's `advance` callback does after MuJoCo's integration: put each slipper's slide
        and pin dof on its sub-stepped path. A passive callback has no such hook: call this after
        every mj_step when the law runs as a callback."""
        cs, ch = self._corr
        d.qpos[m.jnt_qposadr[self.slide_jnt]] += cs
        d.qpos[m.jnt_qposadr[self.pin_jnt]] += ch

    def install(self, m=None):
        """Make this law MuJoCo's passive callback (adds qfrc to d.qfrc_passive; outputs in .outputs).

        For a model compiled without the plugin instance; undo with ReferenceLaw.uninstall().
        Returns the callback.
        """
        def passive(model, data):
            qf, self.outputs = self.qfrc(model, data)
            data.qfrc_passive += qf

        self._callback = passive
        self._mj.set_mjcb_passive(passive)
        return passive

    @staticmethod
    def uninstall():
        import mujoco
        mujoco.set_mjcb_passive(None)
