"""The contact law and the native plugin `rocketsled.sled`, each against an independent reference.

- the law's functions against hand-worked numbers;
- the plugin against its numpy twin (contact.ReferenceLaw, which applies forces through MuJoCo's own
  mj_applyFT / mj_objectVelocity) at random states of the reference model;
- one slipper dropped onto the rail (1 and 2 dof) against scipy's Radau on equations derived here
  by hand (Lagrange), with the time-step convergence;
- thrust, tabulated drag and the stop against hand-worked numbers;
- friction (sliding: deceleration μd·g; stiction band: the Adams STEP curve), gap guidance
  (rail-head side contact after the lateral clearance), and mujoco.batch determinism.
A strict xfail records where the plugin is not (yet) what the reference says: the drop at the
scenario's dt = 1e-5 s is not within 0.5 % of Radau (it is at dt <= 2.5e-7 s, tested).
"""
from __future__ import annotations

import functools
import math

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from conftest import REFERENCE
from rocketsled_mb import api, contact, model as mdl, native

G = 9.81
# the paper's contact numbers read in Adams' mm units (REFERENCE §2)
K_MM, E_MM, C_MM, DMAX = 1e8 * 1000.0**2.2, 2.2, 1e7, 1e-4
MU_S, MU_D, V_S, V_D = 0.5, 0.3, 0.1, 1.0


# ------------------------------------------------------------------------------------------------
# 1. the law's functions against hand-worked numbers
# ------------------------------------------------------------------------------------------------

def test_step_hand_values():
    assert contact.step(-1.0, 0.0, 2.0, 1.0, 10.0) == 2.0            # below x0: h0
    assert contact.step(3.0, 0.0, 2.0, 1.0, 10.0) == 10.0            # above x1: h1
    assert contact.step(0.5, 0.0, 0.0, 1.0, 10.0) == pytest.approx(5.0, rel=1e-15)       # 10·0.25·2
    assert contact.step(0.25, 0.0, 0.0, 1.0, 1.0) == pytest.approx(0.15625, rel=1e-15)   # 0.0625·2.5
    assert contact.step(0.75, 0.0, 1.0, 1.0, 0.0) == pytest.approx(0.15625, rel=1e-15)   # falling: 1 - 0.84375


def test_impact_force_hand_values():
    k, e, c, d = K_MM, E_MM, C_MM, DMAX
    assert k == pytest.approx(10**14.6, rel=1e-12)                   # 1e8 N/mm^2.2 = 3.98e14 N/m^2.2
    # 10 µm, no rate: k·δ^e = 10^14.6 · 10^-11 = 10^3.6 = 3981.07 N
    assert contact.impact_force(1e-5, 0.0, k, e, c, d) == pytest.approx(10**3.6, rel=1e-12)
    # half of dmax: damping STEP = c/2; 5e-5^2.2 = 5^2.2·1e-11
    spring = 10**14.6 * 5**2.2 * 1e-11
    assert contact.impact_force(5e-5, 0.01, k, e, c, d) == pytest.approx(spring + 0.5e7 * 0.01, rel=1e-12)
    # damping is zero at first touch and full from dmax on
    assert contact.impact_force(1e-9, 10.0, k, e, c, d) == pytest.approx(k * 1e-9**2.2 + c * 1e-10 * (3 - 2e-5) * 10.0, rel=1e-12)
    assert contact.impact_force(2e-4, 0.1, k, e, c, d) == pytest.approx(k * 2e-4**2.2 + c * 0.1, rel=1e-12)
    # max(0, ·): a fast-opening contact does not pull
    assert contact.impact_force(5e-5, -1.0, k, e, c, d) == 0.0
    # out of contact nothing, whatever the rate; continuous at first touch
    assert contact.impact_force(0.0, -5.0, k, e, c, d) == 0.0
    assert contact.impact_force(-1e-3, 5.0, k, e, c, d) == 0.0
    assert contact.impact_force(1e-12, 0.0, k, e, c, d) < 1e-11
    # vectorised like the scalars
    got = contact.impact_force(np.array([-1e-5, 1e-5, 2e-4]), np.array([1.0, 0.0, 0.1]), k, e, c, d)
    np.testing.assert_allclose(got, [0.0, 10**3.6, k * 2e-4**2.2 + c * 0.1], rtol=1e-12)


def test_friction_coefficient_hand_values():
    mu = functools.partial(contact.friction_coefficient, mu_static=MU_S, mu_dynamic=MU_D, v_stiction=V_S, v_friction=V_D)
    assert mu(0.0) == 0.0                                             # no true sticking
    assert mu(0.05) == pytest.approx(0.34375, rel=1e-14)              # STEP(0.05,-0.1,-0.5,0.1,0.5): Δ=0.75
    assert mu(-0.05) == pytest.approx(-0.34375, rel=1e-14)            # odd in v
    assert mu(0.55) == pytest.approx(0.4, rel=1e-14)                  # mid-way vs..vd: Δ=0.5
    assert mu(V_D) == pytest.approx(MU_D, rel=1e-14)
    assert mu(7.0) == MU_D and mu(-7.0) == -MU_D
    # continuous at vs and vd, from both sides
    for v, target in ((V_S, MU_S), (V_D, MU_D)):
        for x in (v * (1 - 1e-9), v, v * (1 + 1e-9)):
            assert mu(x) == pytest.approx(target, abs=1e-7)
            assert mu(-x) == pytest.approx(-target, abs=1e-7)
    # the friction force -μ·N opposes the slip
    assert mu(0.3) > 0 and mu(-0.3) < 0


def test_substep_count_rule():
    kw = dict(substeps=10, dt=1e-5, k=K_MM, exponent=E_MM, damping=C_MM, dmax=DMAX)
    assert contact.substep_count(0.0, 25.0, **kw) == 1                # out of contact
    assert contact.substep_count(1e-4, 25.0, **{**kw, "substeps": 1}) == 1
    # δ = 1e-5: c_eff = c·0.028 = 2.8e5, k_t = 2.2·k·δ^1.2 = 8.76e8; λ = 1e-5·(22400 + 8370) = 0.308 -> 2
    ceff = C_MM * 0.1**2 * (3 - 0.2)
    lam = 1e-5 * (2 * ceff / 25 + math.sqrt(2 * 2.2 * K_MM * 1e-5**1.2 / 25))
    assert contact.substep_count(1e-5, 25.0, **kw) == math.ceil(lam / 0.2) == 2
    assert contact.substep_count(1e-3, 25.0, **kw) == 10              # capped


# ------------------------------------------------------------------------------------------------
# 2. the plugin against its numpy twin at random states of the reference model
# ------------------------------------------------------------------------------------------------

def build_reference(overrides: tuple = ()):
    """A fresh Built of the reference scenario with overrides (flexible driver sled if the scenario says so)."""
    s = api.load(REFERENCE, overrides=list(overrides))
    basis = None
    if s.flex.enabled:
        from rocketsled_mb import flex
        basis = flex.driver_modes(s)
    return mdl.build(s, basis)


@functools.lru_cache(maxsize=None)
def reference_model(overrides: tuple = ()):
    """(built, model) of the reference scenario with overrides, cached."""
    built = build_reference(overrides)
    return built, built.spec.compile()


def plugin_qfrc(d) -> np.ndarray:
    """The plugin's generalised force: qfrc_passive less MuJoCo's own springs and dampers (modal joints only)."""
    return d.qfrc_passive - d.qfrc_spring - d.qfrc_damper


def make_state(m, d, built, law, rng, *, scale=1.0, dz=0.0, dy=0.0, x=0.0, v=0.0, t=0.0, on_rail=False):
    """A random state near the rest keyframe: perturbed qpos/qvel, sleds moved by (x, dy, dz) at speed v."""
    mujoco.mj_resetDataKeyframe(m, d, m.key("rest").id)
    d.qpos[:] += rng.normal(size=m.nq) * 2e-5 * scale
    d.qvel[:] += rng.normal(size=m.nv) * 0.05 * scale
    prof = built.profile
    for sled in mdl.SLEDS:
        j = m.joint(f"{sled}/free")
        d.qpos[j.qposadr[0]] += x
        d.qpos[j.qposadr[0] + 1] += dy
        d.qpos[j.qposadr[0] + 2] += dz
        d.qvel[j.dofadr[0]] += v
    if on_rail:   # follow the irregular rail: each shoe at its rail's height, each sled on the centreline
        mujoco.mj_kinematics(m, d)
        for sled in mdl.SLEDS:
            xs = d.xpos[m.body(sled).id][0]
            j = m.joint(f"{sled}/free")
            d.qpos[j.qposadr[0] + 1] += 0.5 * (np.interp(xs, prof.x, prof.y_left) + np.interp(xs, prof.x, prof.y_right))
        for i, name in enumerate(law.slider_names):
            xs = d.xpos[m.body(name).id][0]
            d.qpos[law.slide_qadr[i]] += np.interp(xs, prof.x, prof.z_left if law.rail[i] == 0 else prof.z_right)
    d.time = t


def assert_twin_matches(m, d, law, what=""):
    """Plugin (after mj_forward) and twin agree: generalised force and outputs to 1e-9 relative."""
    mujoco.mj_forward(m, d)
    ref_q, ref_out = plugin_qfrc(d), d.plugin_state.copy()
    q, out = law.qfrc(m, d)
    scale = np.abs(ref_q).max()
    np.testing.assert_allclose(q, ref_q, rtol=1e-9, atol=1e-13 * scale, err_msg=f"qfrc {what}")
    nf = len(contact.SLIDER_FIELDS)
    ns = len(law.slider_names)
    units = np.array([u for _, u in contact.SLIDER_FIELDS] * ns + [u for _, u in contact.GLOBAL_FIELDS])
    force = units == "N"
    fscale = max(np.abs(ref_out[force]).max(), 1.0)
    atol = np.where(force, 1e-13 * fscale, np.where(units == "-", 0.0, 1e-16))
    bad = np.abs(out - ref_out) > 1e-9 * np.abs(ref_out) + atol
    assert not bad.any(), (what, [(int(i) // nf, contact.SLIDER_FIELDS[int(i) % nf][0] if i < ns * nf else
                                   contact.GLOBAL_FIELDS[int(i) - ns * nf][0], out[i], ref_out[i]) for i in np.flatnonzero(bad)])
    return ref_out


def test_plugin_config_reads_back_from_the_compiled_model():
    built, m = reference_model()
    cfg = contact.plugin_config(m, 0)
    spec_cfg = dict(built.spec.plugin("sled").config)
    assert set(spec_cfg) <= set(cfg)
    assert all(cfg[k] == v for k, v in spec_cfg.items())
    assert all(cfg[k] == "" for k in set(cfg) - set(spec_cfg))


def test_twin_matches_plugin_at_random_states():
    """25 states: near rest, deep contact (> dmax), hook contact, thrust/drag/damper loads, gap guidance,
    one sub-step only, and on the irregular rail at speed; sub-stepping active in most."""
    rng = np.random.default_rng(20261213)
    n_sub = {1: 0, 10: 0}
    cases = []
    built, m = reference_model()
    cases += [(built, m, dict(scale=1.0, v=rng.uniform(0, 50), t=rng.uniform(0, 1.5))) for _ in range(6)]
    cases += [(built, m, dict(dz=-rng.uniform(1e-4, 4e-4), v=rng.uniform(0, 20))) for _ in range(3)]        # deep
    cases += [(built, m, dict(dz=3.0e-3 + rng.uniform(1e-5, 6e-5), v=rng.uniform(0, 20))) for _ in range(3)]  # hook
    cases += [(built, m, dict(scale=0.2, x=rng.uniform(40, 300), v=rng.uniform(100, 280), t=rng.uniform(0.5, 1.9),
                              on_rail=True)) for _ in range(4)]                                              # irregular rail
    cases += [(built, m, dict(scale=0.5, v=1.0, t=0.0, dz=-1e-5))]   # dampers engaged (driver moved forward below)
    bg, mg = reference_model(("contact.guidance=gap",))
    cases += [(bg, mg, dict(dy=s * rng.uniform(1.55e-3, 1.8e-3), v=rng.uniform(0, 200), x=rng.uniform(0, 200),
                            on_rail=True)) for s in (1, -1, 1, -1, 1)]
    b1, m1 = reference_model(("run.substeps=1",))
    cases += [(b1, m1, dict(dz=-rng.uniform(0, 2e-4), v=rng.uniform(0, 100))) for _ in range(3)]
    assert len(cases) >= 25
    laws, seen_side, seen_hook, seen_deep = {}, 0, 0, 0
    for i, (b, mm, kw) in enumerate(cases):
        law = laws.setdefault(id(mm), contact.ReferenceLaw(mm))
        d = mujoco.MjData(mm)
        make_state(mm, d, b, law, rng, **kw)
        if i == 16:   # close the damper gap: driver front face onto the product's
            j = mm.joint("driver/free")
            d.qpos[j.qposadr[0]] += 6e-4
        out = assert_twin_matches(mm, d, law, what=f"case {i} {kw}")
        sl = out[: len(law.slider_names) * len(contact.SLIDER_FIELDS)].reshape(len(law.slider_names), -1)
        n_sub[1 if sl[:, 19].max() == 1 else 10] += 1
        seen_side += (sl[:, 2] > 0).any()
        seen_hook += (sl[:, 1] > 0).any()
        seen_deep += (sl[:, 6] > DMAX).any()
        if i == 16:
            assert out[-12 + 3] > 0 and out[-12 + 4] > 0, "the dampers should push in case 16"
    assert seen_side >= 4 and seen_hook >= 3 and seen_deep >= 3 and n_sub[10] >= 15


def test_twin_installed_as_passive_callback_replaces_the_plugin():
    """Model compiled without the plugin + ReferenceLaw as mjcb_passive = the model with the plugin (the bench's
    'python_law'). The callback is global, so the plugin run goes first."""
    built, m = reference_model()
    spec = build_reference().spec          # (MjSpec.copy() drops plugin instances in MuJoCo 4.0.1)
    law = contact.ReferenceLaw.from_spec(spec)
    spec.delete(spec.plugin("sled"))
    m_bare = spec.compile()
    assert m_bare.nplugin == 0 and m_bare.nv == m.nv
    d, d_bare = mujoco.MjData(m), mujoco.MjData(m_bare)
    make_state(m, d, built, law, np.random.default_rng(3), v=30.0, t=0.4)
    d_bare.qpos[:], d_bare.qvel[:], d_bare.time = d.qpos, d.qvel, d.time
    ref = []
    for _ in range(5):
        mujoco.mj_step(m, d)
        ref.append((plugin_qfrc(d).copy(), d.plugin_state.copy(), d.qpos.copy()))
    try:
        law.install()
        for q_ref, out_ref, qpos_ref in ref:
            mujoco.mj_step(m_bare, d_bare)
            law.advance(m_bare, d_bare)
            np.testing.assert_allclose(plugin_qfrc(d_bare), q_ref, rtol=1e-9, atol=1e-12 * np.abs(q_ref).max())
            np.testing.assert_allclose(law.outputs, out_ref, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(d_bare.qpos, qpos_ref, rtol=0, atol=1e-12)
    finally:
        contact.ReferenceLaw.uninstall()


def test_plugin_rail_within_a_step_is_the_exact_rail():
    """The plugin against the twin evaluating the Hermite rail at every sub-step (the law as documented: 'read at each
    contact point's own track position'): per-slipper normal force within 0.1 % on the irregular rail at speed."""
    built, m = reference_model()
    exact = contact.ReferenceLaw(m, rail_in_substeps="exact")
    rng = np.random.default_rng(7)
    d = mujoco.MjData(m)
    worst = 0.0
    for _ in range(8):
        make_state(m, d, built, exact, rng, scale=0.2, x=rng.uniform(40, 300), v=rng.uniform(150, 280), on_rail=True)
        mujoco.mj_forward(m, d)
        nf = len(contact.SLIDER_FIELDS)
        plugin = d.plugin_state[:8 * nf].reshape(8, nf)[:, 0]
        ref = exact.qfrc(m, d)[1][:8 * nf].reshape(8, nf)[:, 0]
        loaded = ref > 1e-2 * ref.max()
        worst = max(worst, float(np.max(np.abs(plugin[loaded] / ref[loaded] - 1))))
    assert worst < 1e-3, worst


# ------------------------------------------------------------------------------------------------
# 3. single-slipper models
# ------------------------------------------------------------------------------------------------

MS, MP = 25.0, 5.0                          # slipper and pin mass [kg]
A, PZ, ZC, H = 0.15, -0.05, -0.15, 0.2      # half shoe length, shoe bottom in the slider frame, slider below pin, pin height
IS = (MS * (0.12**2 + 0.1**2) / 12, MS * (0.3**2 + 0.1**2) / 12, MS * (0.3**2 + 0.12**2) / 12)
IP = (0.01, 0.01, 0.01)


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(v))


def slipper_model(*, dt=1e-5, substeps=10, pin_axis=(0, 1, 0), carriage=(), guidance=0, compliance=(0.0, 0.0),
                  carriage_mass=1e-3, lclear=3e-3, vclear=3e-3, cfg=None) -> mujoco.MjModel:
    """One slipper on a flat rail at y = 0, z = 0, in the joint layout the plugin requires.

    world [-> carriage: slide joints along `carriage` axes (0 x, 1 y)] -> pin (hinge `pin_axis` at height H,
    the plugin's "pitch" dof) -> slider (slide z = heave, hinge z = yaw). With compliance (0, 0) the slide is
    free, so the shoe falls on the rail under its own weight; the pin is held by the world (or the carriage),
    so only the slider's weight and inertia load the contact. Sites at the shoe's rear/front bottom edges.
    The plugin needs two 'sled' bodies, a thrust body and piecewise thrust: pin/slider and zero thrust
    (`cfg` replaces config entries).
    """
    native.load_plugin()
    sp = mujoco.MjSpec()
    sp.compiler.degree = False
    sp.option.timestep = dt
    sp.option.gravity = [0, 0, -G]
    sp.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    sp.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    parent = sp.worldbody
    if carriage:
        cb = parent.add_body(name="carriage", mass=carriage_mass, ipos=[0, 0, 0], inertia=[1e-4] * 3)
        cb.explicitinertial = True
        for ax in carriage:
            cb.add_joint(name=f"carriage_{'xyz'[ax]}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=np.eye(3)[ax].tolist())
        parent = cb
    pin = parent.add_body(name="pin", pos=[0, 0, H], mass=MP, ipos=[0, 0, 0], inertia=list(IP))
    pin.explicitinertial = True
    pin.add_joint(name="pin", type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(pin_axis))
    sl = pin.add_body(name="slider", pos=[0, 0, ZC], mass=MS, ipos=[0, 0, 0], inertia=list(IS))
    sl.explicitinertial = True
    sl.add_joint(name="slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    sl.add_joint(name="yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    for name, px in (("rear", -A), ("front", A)):
        sl.add_site(name=name, pos=[px, 0, PZ])
    flat = _fmt(np.zeros(401))
    cfg = {"k": _fmt(K_MM), "e": _fmt(E_MM), "c": _fmt(C_MM), "dmax": _fmt(DMAX), "mu_static": _fmt(MU_S),
           "mu_dynamic": _fmt(MU_D), "v_stiction": _fmt(V_S), "v_friction": _fmt(V_D),
           "vertical_clearance": _fmt(vclear), "lateral_clearance": _fmt(lclear), "guidance": str(guidance),
           "substeps": str(substeps), "guide_lateral": _fmt([1e9, 7e5]), "guide_roll": _fmt([1e8, 3e3]),
           "guide_yaw": _fmt([1e7, 2e3]), "compliance": _fmt(compliance), "gravity": _fmt(G),
           "track_x0": _fmt(-10.0), "track_dx": _fmt(0.05), "rail_y": _fmt([0, 0]), "rail_z": _fmt([0, 0]),
           **{f"{q}_{r}": flat for q in ("z", "dz", "y", "dy") for r in ("left", "right")},
           "sliders": "slider", "slider_rail": "0", "slider_sled": "1", "point_x": _fmt([-A, A]), "shoe_z": _fmt(PZ),
           "sleds": "pin slider", "bumpers": "", "thrust": "pin 0 0 0 1 0 0", "thrust_breaks": "0 1",
           "thrust_coef": "0 0 0 0", "thrust_equivalent": "0 0 0 0 0", "drag": "", "drag_table": "",
           **(cfg or {})}
    sp.activate_plugin(contact.PLUGIN_NAME)
    sp.add_plugin(name="sled", plugin_name=contact.PLUGIN_NAME, active=True).config = cfg
    return sp.compile()


# --- the drop: equations of motion derived by hand (Lagrange) for the pin-hinge + free-slide slipper

def shoe_points(theta, s):
    """Per point (rear, front): world x, z and their partial derivatives by s and θ.

    The slider origin is anchor + Ry(θ)·(0, 0, ZC + s); a shoe point at (px, 0, PZ) in the slider frame is at
    x = px cos θ + ℓ sin θ, z = H − px sin θ + ℓ cos θ with ℓ = ZC + s + PZ.
    """
    ell = ZC + s + PZ
    c, si = math.cos(theta), math.sin(theta)
    return [(px * c + ell * si, H - px * si + ell * c, si, -px * si + ell * c, c, -px * c - ell * si) for px in (-A, A)]


def drop_rhs(t, y):
    """T = ½ m (ṡ² + ℓ²θ̇²) + ½ I0 θ̇² (ℓ = ZC + s: the slide axis passes through the hinge axis, so no coupling),
    V = m g ℓ cos θ; contact forces at the shoe points by the IMPACT law on the rail top (and the hook), friction
    −μ(v_x)·N along x."""
    s, th, sd, thd = y
    ell = ZC + s
    inertia = IP[1] + IS[1] + MS * ell * ell
    qs, qt = -MS * G * math.cos(th), MS * G * ell * math.sin(th)
    for (x, z, dxs, dxt, dzs, dzt) in shoe_points(th, s):
        vx, vz = dxs * sd + dxt * thd, dzs * sd + dzt * thd
        ft = _impact(-z, -vz)
        fh = _impact(z - 3e-3, vz)
        fx = -_mu(vx) * (ft + fh)
        qs += dxs * fx + dzs * (ft - fh)
        qt += dxt * fx + dzt * (ft - fh)
    return [sd, thd, qs / MS + ell * thd * thd, (qt - 2 * MS * ell * sd * thd) / inertia]


def _step3(x, x0, h0, x1, h1):
    if x <= x0:
        return h0
    if x >= x1:
        return h1
    u = (x - x0) / (x1 - x0)
    return h0 + (h1 - h0) * u * u * (3 - 2 * u)


def _impact(delta, rate):
    if delta <= 0:
        return 0.0
    return max(0.0, K_MM * delta**E_MM + _step3(delta, 0.0, 0.0, DMAX, C_MM) * rate)


def _mu(v):
    if abs(v) < V_S:
        return _step3(v, -V_S, -MU_S, V_S, MU_S)
    return math.copysign(_step3(abs(v), V_S, MU_S, V_D, MU_D), v)


def _normal(state):
    s, th, sd, thd = state
    return sum(_impact(-z, -(dzs * sd + dzt * thd)) for (_, z, _, _, dzs, dzt) in shoe_points(th, s))


def _penetration(s, th):
    return -min(p[1] for p in shoe_points(th, s))


def drop_initial(dof, v0):
    """(s, θ, ṡ, θ̇) with the lowest shoe edge touching the rail at t = 0, falling at v0; 2 dof: tilted 5e-5 rad."""
    th = 0.0 if dof == 1 else 5e-5
    s0 = -min(p[1] for p in shoe_points(th, 0.0)) / math.cos(th)
    return (s0, th, -v0, 0.0)


@functools.lru_cache(maxsize=None)
def drop_reference(dof, v0):
    """Radau (rtol 1e-10) from first touch to release: peak total normal force, contact duration, rebound ṡ, θ̇."""
    def release(t, y):
        return _penetration(y[0], y[1])
    release.terminal, release.direction = True, -1
    sol = solve_ivp(drop_rhs, (0, 0.02), drop_initial(dof, v0), method="Radau", rtol=1e-10,
                    atol=[1e-15, 1e-15, 1e-12, 1e-12], events=[release], dense_output=True)
    assert sol.status == 1, "no release within 20 ms"
    tr = float(sol.t_events[0][0])
    tt = np.linspace(0, tr, 2001)
    f = np.array([_normal(sol.sol(t)) for t in tt])
    i = int(f.argmax())
    r = minimize_scalar(lambda t: -_normal(sol.sol(t)), bounds=(tt[max(i - 1, 0)], tt[min(i + 1, len(tt) - 1)]),
                        method="bounded", options={"xatol": 1e-13})
    ye = sol.y_events[0][0]
    return dict(peak=-r.fun, duration=tr, rebound=ye[2], pitch_rate=ye[3])


def drop_simulated(dof, v0, dt, substeps=10):
    """The plugin's drop at step dt: the same metrics from the sampled states (release and velocities linearly
    interpolated between the bracketing steps, the force peak by a parabola through the three highest samples)."""
    m = slipper_model(dt=dt, substeps=substeps, pin_axis=(0, 1, 0))
    d = mujoco.MjData(m)
    qs, qp = m.joint("slide").qposadr[0], m.joint("pin").qposadr[0]
    vs, vp = m.joint("slide").dofadr[0], m.joint("pin").dofadr[0]
    s0, th0, sd0, thd0 = drop_initial(dof, v0)
    d.qpos[qs], d.qpos[qp], d.qvel[vs], d.qvel[vp] = s0, th0, sd0, thd0
    n = int(drop_reference(dof, v0)["duration"] * 1.3 / dt) + 10
    X = np.empty((n + 1, 4))
    X[0] = (s0, th0, sd0, thd0)
    for k in range(n):
        mujoco.mj_step(m, d)
        X[k + 1] = d.qpos[qs], d.qpos[qp], d.qvel[vs], d.qvel[vp]
    pen = np.array([_penetration(x[0], x[1]) for x in X])
    out = np.flatnonzero((pen[1:] <= 0) & (pen[:-1] > 0))
    assert len(out), "no release in the simulated window"
    j = out[0]                       # last sample in contact
    w = pen[j] / (pen[j] - pen[j + 1])
    f = np.array([_normal(x) for x in X[: j + 2]])
    i = int(f.argmax())
    peak = f[i]
    if 0 < i < len(f) - 1 and f[i - 1] - 2 * f[i] + f[i + 1] < 0:
        peak = f[i] - 0.125 * (f[i + 1] - f[i - 1]) ** 2 / (f[i - 1] - 2 * f[i] + f[i + 1])
    return dict(peak=peak, duration=(j + w) * dt, rebound=X[j, 2] + w * (X[j + 1, 2] - X[j, 2]),
                pitch_rate=X[j, 3] + w * (X[j + 1, 3] - X[j, 3]), theta_max=np.abs(X[:, 1]).max())


def drop_errors(dof, v0, dt, substeps=10):
    ref, sim = drop_reference(dof, v0), drop_simulated(dof, v0, dt, substeps)
    keys = ("peak", "duration", "rebound") + (("pitch_rate",) if dof == 2 else ())
    return {k: sim[k] / ref[k] - 1 for k in keys}, sim


DROP_DT = 5e-7


@pytest.mark.parametrize("dof", [1, 2])
@pytest.mark.parametrize("v0", [0.1, 0.5, 2.0])
def test_drop_matches_radau_and_converges(dof, v0):
    """Peak force, contact duration and rebound velocity (2 dof: also the pitch rate at release) within 0.5 % of
    Radau at dt/4 = 1.25e-7 s, and each error shrinking by ≥ 1/1.5 per halving of dt (first order: ½) down to
    a 0.05 % floor. MuJoCo integrates the slide and pin dofs by semi-implicit Euler at dt with the plugin's
    step-averaged force: the sub-cycling keeps the stiff damped contact stable, the step stays first order."""
    errs = [drop_errors(dof, v0, DROP_DT / 2**i)[0] for i in range(3)]
    for key in errs[0]:
        e = [abs(x[key]) for x in errs]
        assert e[2] < 5e-3, (key, e)
        for a, b in zip(e, e[1:]):
            assert b <= max(a / 1.5, 5e-4), (key, e)
    if dof == 1:   # the level shoe does not pitch
        assert drop_simulated(dof, v0, DROP_DT)["theta_max"] == 0.0


@pytest.mark.xfail(strict=True, reason="at the scenario's dt = 1e-5 s (up to 10 sub-steps, the slipper's position "
                   "corrected to the sub-step path in the plugin's advance) the drop is not within 0.5 %: contact duration "
                   "and rebound are (< 0.8 %), the step-averaged peak force is +5/+9/-0.1 % (1 dof; 0.1/0.5/2 m/s) and "
                   "+4/+4/-7 % (2 dof); before the position correction it was -23/-34 % at 2 m/s")
def test_drop_at_the_scenario_timestep_within_half_a_percent():
    worst = max(abs(e) for dof in (1, 2) for v0 in (0.1, 0.5, 2.0) for e in drop_errors(dof, v0, 1e-5)[0].values())
    assert worst < 5e-3


def test_drop_at_the_scenario_timestep_subcycling_gets_the_rebound():
    """What dt = 1e-5 s with 10 sub-steps does get right: the rebound velocity within 2 % in every case (c·dt/m = 4
    for one point at full damping, past the explicit limit 2). Without sub-cycling the 2 m/s drop bounces off:
    rebound > 5x Radau's, contact < 1/3 as long."""
    for dof in (1, 2):
        for v0 in (0.1, 0.5, 2.0):
            e, _ = drop_errors(dof, v0, 1e-5)
            assert abs(e["rebound"]) < 0.02, (dof, v0, e)
            assert abs(e["peak"]) < 0.4 and abs(e["duration"]) < 0.2, (dof, v0, e)
            if v0 == 2.0:
                e1, _ = drop_errors(dof, v0, 1e-5, substeps=1)
                assert e1["rebound"] > 4.0 and e1["duration"] < -0.6, (dof, e1)


def test_thrust_drag_table_and_stop_against_hand_values():
    """Thrust (piecewise cubic, constant-mass correction), tabulated drag (linear below, v² above the table), the
    ground stop and the off-track flag on a slipper carriage: plugin outputs and force on the carriage equal
    hand-worked numbers, and the twin equals the plugin."""
    cfg = {"thrust": "carriage 0 0 0 1 0 0", "thrust_breaks": "0 1 2",
           "thrust_coef": "0 0 100 0  0 -50 0 100",            # 100·τ on [0, 1], 100 − 50·τ² on [1, 2]
           "thrust_equivalent": "1000 100 50 0 2",             # M, propellant, burn rate, t0, t1
           "drag": "carriage 0 0 0 0", "drag_table": "2 10 10 100 20 400",
           "bumpers": "carriage ground 0 0 0 5 0 0 1000 10 0"}  # stop at x = 5 m: 1000 N/m, 10 N·s/m
    m = slipper_model(substeps=1, pin_axis=(1, 0, 0), carriage=(0,), cfg=cfg)
    d = mujoco.MjData(m)
    law = contact.ReferenceLaw(m)
    jx = m.joint("carriage_x")
    d.qpos[m.joint("slide").qposadr[0]] = -((MS * G / 2 / K_MM) ** (1 / E_MM))
    g0 = len(contact.SLIDER_FIELDS)
    cases = [  # (t, x, v, thrust, drag, stop)
        (0.0, 0.0, 1.0, 0.0, 5.0, 0.0),
        (0.5, 0.0, 5.0, 50 * 1000 / 1075, 10 + 3 / 8 * 90, 0.0),
        (1.5, 5.01, 5.0, 87.5 * 1000 / 1025, 43.75, 1000 * 0.01 + 10 * 5.0),
        (1.5, 5.01, -1.0, 87.5 * 1000 / 1025, 5.0, 1000 * 0.01 - 10 * 1.0),
        (1.9, 5.001, -5.0, (100 - 50 * 0.81) * 1000 / 1005, 43.75, 0.0),   # stop opening faster than it is pressed
        (2.5, 0.0, 30.0, 0.0, 400 * 1.5**2, 0.0),
    ]
    for t, x, v, thrust, drag, stop in cases:
        d.time, d.qpos[jx.qposadr[0]], d.qvel[jx.dofadr[0]] = t, x, v
        out = assert_twin_matches(m, d, law, what=f"t={t} x={x} v={v}")
        g = out[g0:]
        assert g[0] == pytest.approx(thrust, rel=1e-12, abs=1e-12)
        assert g[1] == pytest.approx(drag, rel=1e-12)
        assert g[3] == pytest.approx(stop, rel=1e-12, abs=1e-12)
        assert g[6] == 0
        friction = out[3]
        assert friction == pytest.approx(-_mu(v) * MS * G, rel=1e-9)
        assert plugin_qfrc(d)[jx.dofadr[0]] == pytest.approx(thrust - math.copysign(drag, v) - stop + friction, rel=1e-9)
    d.qpos[jx.qposadr[0]] = 9.9            # the front shoe edge leaves the 20 m rail table
    assert assert_twin_matches(m, d, law)[g0 + 6] == 1


# ------------------------------------------------------------------------------------------------
# 4. friction
# ------------------------------------------------------------------------------------------------

def test_whole_sled_sliding_on_a_smooth_rail_decelerates_at_mu_d_g():
    """Reference sleds on a smooth rail, no thrust (ignition after the window), no drag (cd 1e-9), launched at 10 m/s:
    the system's speed falls at μd·g within 1 % (all weight on the slippers, |v| > v_friction throughout)."""
    raw_over = ("track.spectrum=none", "drag.driver.cd=1e-9", "drag.product.cd=1e-9")   # drag < 1e-6 N
    s = api.load(REFERENCE, overrides=list(raw_over))
    import dataclasses
    motors = tuple(dataclasses.replace(mo, ignition=50.0) for mo in s.thrust.motors)
    s = dataclasses.replace(s, thrust=dataclasses.replace(s.thrust, motors=motors))
    from rocketsled_mb.simulate import Simulation
    sim = Simulation(s)
    m, d = sim.model, sim.data
    sleds = [m.body(n).id for n in mdl.SLEDS]
    mass = m.body_subtreemass[sleds]
    for n in mdl.SLEDS:
        d.qvel[m.joint(f"{n}/free").dofadr[0]] = 10.0
    tt, vv = [], []
    for _ in range(250):
        mujoco.mj_step(m, d, nstep=100)
        mujoco.mj_subtreeVel(m, d)
        tt.append(d.time)
        vv.append(float(mass @ d.subtree_linvel[sleds, 0] / mass.sum()))
    tt, vv = np.array(tt), np.array(vv)
    assert vv.min() > V_D and abs(d.plugin_state[-12]) == 0.0          # sliding regime, no thrust
    sel = tt >= 0.05
    decel = -np.polyfit(tt[sel], vv[sel], 1)[0]
    assert decel == pytest.approx(MU_D * G, rel=0.01), decel / (MU_D * G)
    nf = len(contact.SLIDER_FIELDS)
    ps = d.plugin_state[:8 * nf].reshape(8, nf)
    np.testing.assert_allclose(ps[:, 3], -MU_D * (ps[:, 0] + ps[:, 1] + ps[:, 2]), rtol=1e-12, atol=1e-9)


def test_slipper_friction_follows_the_adams_curve_from_sliding_into_stiction():
    """A resting slipper on an x-carriage launched at 1.5 m/s: the carriage's deceleration is μ(v)·m_s·g / M with μ
    the Adams curve (independent STEP here) at every step, through μd above v_friction, the STEP to μs and the
    stiction band |v| < v_stiction, where μ → 0 with v (no true sticking)."""
    m = slipper_model(dt=1e-5, substeps=1, pin_axis=(1, 0, 0), carriage=(0,))
    d = mujoco.MjData(m)
    delta = (MS * G / 2 / K_MM) ** (1 / E_MM)           # static penetration on two points
    d.qpos[m.joint("slide").qposadr[0]] = -delta
    vx = m.joint("carriage_x").dofadr[0]
    d.qvel[vx] = 1.5
    total = m.body_subtreemass[m.body("carriage").id]
    v, a = [], []
    for _ in range(80000):
        v0 = d.qvel[vx]
        mujoco.mj_step(m, d)
        v.append(v0)
        a.append((d.qvel[vx] - v0) / m.opt.timestep)
        if v0 < 0.2 * V_S:
            break
    v, a = np.array(v), np.array(a)
    expect = -np.array([_mu(x) for x in v]) * MS * G / total
    assert v.max() > V_D and v.min() < 0.5 * V_S
    np.testing.assert_allclose(a, expect, rtol=1e-6, atol=1e-9)
    sliding = v > V_D
    assert np.allclose(a[sliding], -MU_D * MS * G / total, rtol=1e-6)
    stiction = v < V_S
    assert stiction.sum() > 100 and (np.abs(a[stiction]) < MU_S * MS * G / total).all()


# ------------------------------------------------------------------------------------------------
# 5. gap guidance
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("substeps", [1, 10])
def test_gap_guidance_side_contact_after_the_lateral_clearance(substeps):
    """A resting slipper on a y-carriage pushed sideways at 5 cm/s: no side force while |e| < clearance/2, then the
    rail-head side pushes back with the IMPACT law at the side penetration measured from MuJoCo's site kinematics
    (exactly in steps run as one sub-step; with more, the step average lies between the law at the step's two
    ends within 1 % of the peak), the carriage gets minus that force, and the slipper rebounds."""
    lclear = 3e-3
    m = slipper_model(dt=1e-5, substeps=substeps, pin_axis=(1, 0, 0), carriage=(1,), guidance=1, lclear=lclear)
    d = mujoco.MjData(m)
    d.qpos[m.joint("slide").qposadr[0]] = -((MS * G / 2 / K_MM) ** (1 / E_MM))
    vy = m.joint("carriage_y").dofadr[0]
    d.qvel[vy] = 0.05
    sites = [m.site("rear").id, m.site("front").id]
    res = np.zeros(6)
    pens, laws, sides, nsub = [], [], [], []
    for _ in range(6000):
        mujoco.mj_forward(m, d)                       # outputs for the step starting at this state
        y = d.site_xpos[sites, 1]
        rate = []
        for sid in sites:
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, sid, res, 0)
            rate.append(res[4])
        pen = y - 0.5 * lclear                        # into the left rail-head side (+y)
        out = d.plugin_state
        pens.append(pen)
        laws.append(contact.impact_force(pen, np.array(rate), K_MM, E_MM, C_MM, DMAX))
        sides.append(out[15:17].copy())
        nsub.append(out[19])
        assert out[9] == pytest.approx(0.5 * lclear - np.abs(y).max(), abs=1e-15)          # gap_side output
        assert plugin_qfrc(d)[vy] == pytest.approx(-out[2], rel=1e-12, abs=1e-9)            # pushes the carriage back
        if d.qvel[vy] < 0 and (pen < 0).all():
            break
        mujoco.mj_step(m, d)
    pens, laws, sides, nsub = map(np.array, (pens, laws, sides, nsub))
    free = (pens <= 0).all(axis=1)
    assert free.sum() > 2000 and (sides[free] == 0).all()
    hit = ~free
    assert hit.sum() > 20 and 0 < pens.max() < DMAX and d.qvel[vy] < 0
    one = hit & (nsub == 1)
    np.testing.assert_allclose(sides[one], laws[one], rtol=1e-9, atol=1e-9)
    if substeps == 1:
        assert one.sum() == hit.sum()
    else:
        more = np.flatnonzero(hit[:-1] & (nsub[:-1] > 1))
        assert len(more) > 0
        lo = np.minimum(laws[more], laws[more + 1]) - 0.01 * laws.max()
        hi = np.maximum(laws[more], laws[more + 1]) + 0.01 * laws.max()
        assert ((sides[more] >= lo) & (sides[more] <= hi)).all()


# ------------------------------------------------------------------------------------------------
# 6. mujoco.batch on two threads
# ------------------------------------------------------------------------------------------------

def test_batch_on_two_threads_is_bit_identical_to_serial_runs():
    """mujoco.batch.Batch(model, nsim, nthread=2) (as REFERENCE §7) stepping 4 perturbed reference states equals one
    MjData per state stepped serially: qpos, qvel, plugin outputs bit for bit."""
    from mujoco import batch as mjbatch
    built, m = reference_model()
    law = contact.ReferenceLaw(m)
    rng = np.random.default_rng(11)
    nsim, nstep = 4, 150
    states = []
    d = mujoco.MjData(m)
    for i in range(nsim):
        make_state(m, d, built, law, rng, dz=-1e-4 * i, v=20.0 * i, t=0.1 * i)
        states.append((d.qpos.copy(), d.qvel.copy(), d.time))
    b = mjbatch.Batch(m, nsim=nsim, nthread=2)
    assert b.nthread == 2
    b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE.value)
    qpos, qvel, tim = b.bind("qpos"), b.bind("qvel"), b.bind("time")
    for i, (q, v, t) in enumerate(states):
        qpos[i], qvel[i], tim[i] = q, v, t
    b.step(nstep=nstep)
    pst = b.bind("plugin_state")
    for i, (q, v, t) in enumerate(states):
        ds = mujoco.MjData(m)
        ds.qpos[:], ds.qvel[:], ds.time = q, v, t
        mujoco.mj_step(m, ds, nstep=nstep)
        assert np.array_equal(ds.qpos, qpos[i]) and np.array_equal(ds.qvel, qvel[i]), i
        assert np.array_equal(ds.plugin_state, pst[i]), i
    assert not np.array_equal(qpos[0], qpos[1])
