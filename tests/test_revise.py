"""The elastic-deformation revise method (000 paper): rocketsled_mb.revise, the plugin's revise block, the
scenario and the tools.

- each step of the method against hand-worked numbers;
- the impact-velocity -> deformation FE against the 1D bar's closed form (and a heavy top mass against
  the quasi-static spring), and the committed models/revise_curve.csv against make_curve;
- the plugin's per-slipper revise_force / revise_deformation against the numpy method at random states
  (nodes placed independently, from the shoe's edge sites), and contact.ReferenceLaw against the plugin;
- a smooth rail: no additional force, no vertical vibration (the revise model is then the IMPACT model);
- the revision lowers the low-speed vertical response and matters less at high speed (the paper's
  argument), with the numbers printed;
- tools/compare_contact_models.py and `rocketsled run` on the revise scenario, shortened.
"""
from __future__ import annotations

import csv
import functools
import importlib.util
import json
import math
import tomllib

import mujoco
import numpy as np
import pytest

from conftest import MODELS, REFERENCE, ROOT
from rocketsled_mb import track, api, contact, model as mdl, revise as rv, signals

REVISE = MODELS / "paper_sled_revise.toml"
SLIDER_OUT = len(contact.SLIDER_FIELDS)
I_FREV = [n for n, _ in contact.SLIDER_FIELDS].index("revise_force")
I_DREV = [n for n, _ in contact.SLIDER_FIELDS].index("revise_deformation")

# a hand-made curve: 0.1 µm at 10 mm/s, 1 µm at 50 mm/s, 3 µm at 100 mm/s
CV = np.array([0.01, 0.05, 0.10])
CD = np.array([1e-7, 1e-6, 3e-6])


# ------------------------------------------------------------------------------------------------
# 1. the method's steps against hand-worked numbers
# ------------------------------------------------------------------------------------------------

def test_theoretical_deformation_hand_values():
    g = [0.5e-3, -20e-6, 3e-3, 0.5e-3, 0.5e-3, 0.0]
    r = [2e-3, 1e-3, 1e-3, -1e-3, 0.5e-3, 0.0]
    # 2 - 0.5 mm; a shoe pressed into the base level counts as gap 0; rail clear of the gap; rail below
    # the base level; intrusion exactly 0; nothing at all
    np.testing.assert_allclose(rv.theoretical_deformation(g, r), [1.5e-3, 1e-3, 0, 0, 0, 0], rtol=1e-15, atol=0)


def test_impact_velocity_hand_values():
    # |2e-3 * 100| + |0.05| = 0.25; signs do not matter; at rest 0
    np.testing.assert_allclose(rv.impact_velocity([2e-3, -2e-3, 2e-3, 0], [100, 100, 100, 0], [0.05, 0.05, -0.05, 0]),
                               [0.25, 0.25, 0.25, 0.0], rtol=1e-15)


def test_real_deformation_from_the_curve_hand_values():
    v = [0.0, 0.005, 0.01, 0.03, 0.05, 0.075, 0.10, 0.20]
    want = [0.0, 0.5e-7,                     # below the first point: linear through the origin
            1e-7, 1e-7 + 0.5 * 9e-7, 1e-6,   # the table
            1e-6 + 0.5 * 2e-6, 3e-6,
            3e-6 + 2e-6 / 0.05 * 0.10]       # above the last point: its last segment extended -> 7 µm
    np.testing.assert_allclose(rv.real_deformation(v, CV, CD), want, rtol=1e-12, atol=0)


def test_revised_deformation_is_the_curve_below_its_velocity_and_the_theory_above():
    theo = 1e-6                                  # 1 µm of intrusion: the curve reaches it at 50 mm/s
    real_slow = float(rv.real_deformation(0.02, CV, CD))     # 20 mm/s: 0.325 µm
    real_fast = float(rv.real_deformation(0.10, CV, CD))     # 100 mm/s: 3 µm
    assert real_slow == pytest.approx(3.25e-7, rel=1e-12) and real_fast == pytest.approx(3e-6, rel=1e-12)
    assert rv.revised_deformation(theo, real_slow) == pytest.approx(3.25e-7, rel=1e-12)    # the curve's
    assert rv.revised_deformation(theo, real_fast) == pytest.approx(1e-6, rel=1e-12)       # the theoretical
    assert rv.revised_deformation(theo, real_slow, mode="theoretical") == pytest.approx(1e-6, rel=1e-12)
    assert rv.revised_deformation(0.0, real_fast) == 0.0 and rv.revised_deformation(-1e-6, real_fast) == 0.0
    # the whole chain: gap 0.2 mm, irregularity 0.201 mm (1 µm in), slope 1e-4
    slow = rv.deformation(0.2e-3, 0.201e-3, 1e-4, 100.0, 0.01, CV, CD)      # v_i = 0.01 + 0.01 = 0.02 m/s
    fast = rv.deformation(0.2e-3, 0.201e-3, 1e-4, 900.0, 0.01, CV, CD)      # v_i = 0.09 + 0.01 = 0.10 m/s
    assert slow == pytest.approx(3.25e-7, rel=1e-9) and fast == pytest.approx(1e-6, rel=1e-9)
    clear = rv.deformation(3e-3, 1e-3, 1e-2, 900.0, 1.0, CV, CD)            # rail clear of the gap
    assert clear == 0.0
    with pytest.raises(ValueError):
        rv.revised_deformation(1e-6, 1e-6, mode="sideways")


def test_node_force_hand_values():
    k_n, c_n = rv.per_node(2.283e8, 60), rv.per_node(6e4, 60)
    assert k_n == pytest.approx(951250.0, rel=1e-15) and c_n == pytest.approx(250.0, rel=1e-15)
    # δ = 1 µm, slope 1e-3 at 100 m/s, rising at 0.02 m/s: rate 0.1 - 0.02 = 0.08 m/s
    f = rv.node_force([1e-6, 0.0, -1e-6, 1e-6], [1e-3, 1e-3, 1e-3, -1e-2], [100, 100, 100, 100], [0.02, 0.02, 0.02, 0.0],
                      k_n, c_n)
    np.testing.assert_allclose(f, [0.95125 + 20.0, 0.0, 0.0, 0.0], rtol=1e-12, atol=0)  # last: 0.95 - 250 < 0 -> 0
    # no force where the rail is clear of the gap, however fast the node moves
    d = rv.deformation(3e-3, 1e-3, 1e-2, 300.0, -2.0, CV, CD)
    assert rv.node_force(d, 1e-2, 300.0, -2.0, k_n, c_n) == 0.0
    # friction: -μd·F above the friction transition, -μ(v) inside the stiction band
    assert rv.node_friction(100.0, 50.0, 0.5, 0.3, 0.1, 1.0) == pytest.approx(-30.0, rel=1e-15)
    assert rv.node_friction(100.0, 0.0, 0.5, 0.3, 0.1, 1.0) == 0.0
    np.testing.assert_allclose(rv.node_fractions(4), [0.125, 0.375, 0.625, 0.875], rtol=1e-15)


# ------------------------------------------------------------------------------------------------
# 2. the impact-velocity -> deformation curve
# ------------------------------------------------------------------------------------------------

def test_block_fe_with_nu_zero_is_the_bar_of_the_closed_form():
    """ν = 0, uniform bottom contact: the 2D block moves as a 1D bar. Its stroke (bottom minus top averaged
    displacement) peaks at v·H/c at t = H/c and the bar leaves the wall at 2H/c; the FE converges to it."""
    v, H = 0.05, 0.10
    bar, tb = float(rv.bar_stroke(v, H)), H / rv.wave_speed()
    assert bar == pytest.approx(0.05 * 0.1 / math.sqrt(2e11 / 7850), rel=1e-12)     # 0.9906 µm
    err = {}
    for nz in (20, 80):
        r = rv.BlockFE(0.30, H, 0.12, nu=0.0, nx=2, nz=nz).impact(v)
        err[nz] = r.stroke / bar - 1
        assert r.t_peak == pytest.approx(tb, rel=0.04) and r.t_contact == pytest.approx(2 * tb, rel=0.04)
    print(f"\nbar v·H/c = {bar * 1e6:.4f} µm; FE error nz=20 {err[20]:+.2%}, nz=80 {err[80]:+.2%}")
    assert abs(err[80]) < 0.01 and abs(err[80]) < 0.5 * abs(err[20])
    # the x size and mesh do not matter with ν = 0
    r = rv.BlockFE(0.30, H, 0.12, nu=0.0, nx=12, nz=80).impact(v)
    assert r.stroke / bar - 1 == pytest.approx(err[80], abs=1e-9)
    # a heavy top mass M: the block is a spring k = EA/H under it, stroke -> v·√((M + m/3)/k)
    m = rv.STEEL_RHO * 0.30 * H * 0.12
    k = rv.STEEL_E_PA * 0.30 * 0.12 / H
    heavy = rv.BlockFE(0.30, H, 0.12, nu=0.0, nx=2, nz=20, top_mass=50 * m).impact(v)
    assert heavy.stroke == pytest.approx(v * math.sqrt(51 * m / k + m / (3 * k)), rel=0.02)


def test_curve_is_linear_in_speed_and_near_the_uniaxial_strain_bar(tmp_path):
    """ν = 0.3, plane strain: the stroke is linear in the speed (linear elasticity, rigid wall) and, the block
    being 3 heights long, its middle is held laterally by inertia over the 2H/c impact: close to the
    uniaxial-strain bar v·H/c_p, c_p = √(E(1-ν)/((1+ν)(1-2ν)ρ)) (c/c_p = 0.862)."""
    out = rv.make_curve((0.01, 0.05, 0.2), tmp_path / "curve.csv", nx=60, nz=20, png=tmp_path / "curve.png")
    rows = [ln for ln in (tmp_path / "curve.csv").read_text().splitlines() if not ln.startswith("#")]
    assert rows[0] == "velocity_mps,deformation_m"
    tab = np.array([[float(x) for x in ln.split(",")] for ln in rows[1:]])
    np.testing.assert_allclose(tab[:, 0], [0.01, 0.05, 0.2])
    per_speed = tab[:, 1] / tab[:, 0]
    np.testing.assert_allclose(per_speed, per_speed[0], rtol=1e-5)
    nu = rv.STEEL_NU
    uniaxial = math.sqrt((1 + nu) * (1 - 2 * nu) / (1 - nu))
    assert out["ratio_to_bar"][1] == pytest.approx(uniaxial, rel=0.03)
    assert (tmp_path / "curve.png").stat().st_size > 10_000


def test_committed_curve_is_the_reference_slipper_made_by_make_curve():
    s = api.load(REVISE)
    v, d = mdl.revise_curve(s)
    assert v.size >= 6 and v[0] <= 0.01 and v[-1] >= 1.0 and np.any(np.isclose(v, 0.05))
    fe = rv.BlockFE(**rv.slipper_block(s))      # the make_curve default mesh
    for vi in (0.05, 1.0):
        assert fe.impact(vi).stroke == pytest.approx(float(np.interp(vi, v, d)), rel=1e-5)
    print(f"\nmodels/revise_curve.csv: {np.interp(0.05, v, d) * 1e6:.4f} µm at 50 mm/s "
          f"({np.interp(0.05, v, d) / rv.bar_stroke(0.05, s.slipper.height):.4f} of v·H/c)")


# ------------------------------------------------------------------------------------------------
# 3. the plugin's revise block against the numpy method, and the twin against the plugin
# ------------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _revise_model(mode: str):
    s = api.load(REVISE, overrides=[f"contact.revise_mode='{mode}'"])
    basis = None
    if s.flex.enabled:
        from rocketsled_mb import flex
        basis = flex.driver_modes(s)
    built = mdl.build(s, basis)
    return s, built, built.spec.compile()


def _random_state(m, d, built, s, rng, x, v, offset_um, scale=1.0):
    """Rest state moved to track position x at speed v, perturbed; each shoe's bottom put `offset_um` [µm]
    (per shoe) below the highest point of the irregularity under it where that is above the base level (else
    on the base level): the highest nodes then intrude by about offset_um."""
    mujoco.mj_resetDataKeyframe(m, d, m.key("rest").id)
    d.qpos[:] += rng.normal(size=m.nq) * 2e-6 * scale
    d.qvel[:] += rng.normal(size=m.nv) * 0.05 * scale
    for sled in mdl.SLEDS:
        j = m.joint(f"{sled}/free")
        d.qpos[j.qposadr[0]] += x
        d.qvel[j.dofadr[0]] += v
    mujoco.mj_kinematics(m, d)
    w = rv.node_fractions(s.contact.revise_nodes)
    for i, sled_c in enumerate(_sliders()):
        rear, front = d.site_xpos[m.site(f"{sled_c}/rear").id], d.site_xpos[m.site(f"{sled_c}/front").id]
        rail = "left" if sled_c.endswith(("_lf", "_lb")) else "right"
        r, _ = built.profile.evaluate(rail, "z", rear[0] + (front[0] - rear[0]) * w)
        target = max(float(r.max()), 0.0) - offset_um[i] * 1e-6
        sled, corner = sled_c.split("/")[0], sled_c.split("_")[-1]
        d.qpos[m.joint(f"{sled}/pins_{corner}/slide").qposadr[0]] += target - 0.5 * (rear[2] + front[2])


def _sliders():
    return [f"{sl}/slider_{c}" for sl in mdl.SLEDS for c in mdl.CORNERS]


def _base_profile(built, s):
    """The rails' base level the revise model measures the irregularity from (model.base_level), as a profile."""
    prof = built.profile
    zl, dzl = mdl.base_level(prof.z_left, prof.dx, s.contact.revise_base_wavelength)
    zr, dzr = mdl.base_level(prof.z_right, prof.dx, s.contact.revise_base_wavelength)
    zero = np.zeros_like(zl)
    return track.RailProfile(x0=prof.x0, dx=prof.dx, z_left=zl, z_right=zr, y_left=zero, y_right=zero,
                             dz_left=dzl, dz_right=dzr, dy_left=zero, dy_right=zero)


def _numpy_method(m, d, built, s):
    """The revise method on every shoe from MuJoCo site kinematics: [(ShoeRevise, theoretical, real) per slipper]."""
    c = s.contact
    base = _base_profile(built, s)

    def above_base(rail, x):
        r, dr = built.profile.evaluate(rail, "z", x)
        zb, dzb = base.evaluate(rail, "z", x)
        return r - zb, dr - dzb
    k_n, c_n = rv.per_node(c.revise_stiffness, c.revise_nodes), rv.per_node(c.revise_damping, c.revise_nodes)
    cv, cd = mdl.revise_curve(s)
    out = []
    vel = np.zeros(6)
    for name in _sliders():
        ps, vs = [], []
        for edge in ("rear", "front"):
            sid = m.site(f"{name}/{edge}").id
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, sid, vel, 0)
            ps.append(d.site_xpos[sid].copy())
            vs.append(vel[3:].copy())
        rail = "left" if name.endswith(("_lf", "_lb")) else "right"
        shoe = rv.shoe_revise(ps[0], ps[1], vs[0], vs[1], lambda x, rail=rail: base.evaluate(rail, "z", x)[0],
                              lambda x, rail=rail: above_base(rail, x),
                              c.revise_nodes, k_n, c_n, cv, cd, mode=c.revise_mode,
                              friction=(c.mu_static, c.mu_dynamic, c.v_stiction, c.v_friction))
        w = rv.node_fractions(c.revise_nodes)[:, None]
        p = ps[0] + (ps[1] - ps[0]) * w
        v = vs[0] + (vs[1] - vs[0]) * w
        r, dr = above_base(rail, p[:, 0])
        theo = rv.theoretical_deformation(p[:, 2] - base.evaluate(rail, "z", p[:, 0])[0], r)
        real = rv.real_deformation(rv.impact_velocity(dr, v[:, 0], v[:, 2]), cv, cd)
        out.append((shoe, theo, real))
    return out


def _cases(rng, n, profile):
    """n random (track position, speed, per-shoe offsets [µm]), at places where a rail rises above the base level."""
    k = 0
    while k < n:
        x = rng.uniform(30.0, 380.0)
        z = [profile.evaluate(rail, "z", x + dx)[0] for rail in ("left", "right") for dx in (0.0, 2.4, 3.4, 5.4)]
        if max(z) <= 0.0:
            continue
        k += 1
        v = rng.choice([rng.uniform(0.0, 5.0), rng.uniform(5.0, 300.0)])
        # per shoe: mostly a few µm into the irregularity (theoretical ~ real), some deep, some clear above it
        off = rng.choice([-200.0, 3.0, 10.0, 30.0, 300.0], size=8, p=[0.1, 0.3, 0.3, 0.2, 0.1]) * rng.uniform(0.2, 1.5, 8)
        yield x, v, off


@pytest.mark.parametrize("mode", ["revised", "theoretical"])
def test_plugin_revise_force_is_the_numpy_method_at_random_states(mode):
    s, built, m = _revise_model(mode)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(4000 + len(mode))
    seen = {"force": 0, "curve": 0, "theory": 0, "clear": 0}
    for x, v, off in _cases(rng, 32, built.profile):
        _random_state(m, d, built, s, rng, x, v, off)
        mujoco.mj_forward(m, d)
        st = d.plugin_state.reshape(-1)[: 8 * SLIDER_OUT].reshape(8, SLIDER_OUT)
        for i, (shoe, theo, real) in enumerate(_numpy_method(m, d, built, s)):
            assert st[i, I_FREV] == pytest.approx(shoe.normal, rel=1e-9, abs=1e-9), (x, v, i)
            assert st[i, I_DREV] == pytest.approx(shoe.deformation_max, rel=1e-9, abs=1e-15), (x, v, i)
            carrying = shoe.f_node > 0
            seen["force"] += carrying.any()
            seen["clear"] += not (theo > 0).any()
            seen["curve"] += (carrying & (real < theo)).sum()
            seen["theory"] += (carrying & (theo <= real)).sum()
    print(f"\n{mode}: {seen}")
    assert seen["force"] >= 40 and seen["clear"] >= 5
    if mode == "revised":
        assert seen["curve"] >= 100 and seen["theory"] >= 50   # both branches of the revision exercised


def _assert_twin_matches(m, d, law, what=""):
    mujoco.mj_forward(m, d)
    ref_q = d.qfrc_passive - d.qfrc_spring - d.qfrc_damper
    ref_out = d.plugin_state.copy()
    q, out = law.qfrc(m, d)
    np.testing.assert_allclose(q, ref_q, rtol=1e-9, atol=1e-13 * np.abs(ref_q).max(), err_msg=f"qfrc {what}")
    units = np.array([u for _, u in contact.SLIDER_FIELDS] * len(law.slider_names) + [u for _, u in contact.GLOBAL_FIELDS])
    force = units == "N"
    atol = np.where(force, 1e-13 * max(np.abs(ref_out[force]).max(), 1.0), np.where(units == "-", 0.0, 1e-16))
    bad = np.abs(out - ref_out) > 1e-9 * np.abs(ref_out) + atol
    assert not bad.any(), (what, [(int(i) // SLIDER_OUT, out[i], ref_out[i]) for i in np.flatnonzero(bad)])
    return ref_out


@pytest.mark.parametrize("mode", ["revised", "theoretical"])
def test_twin_matches_plugin_in_revise_mode(mode):
    s, built, m = _revise_model(mode)
    law = contact.ReferenceLaw(m)
    assert law.revise and law.rnodes == s.contact.revise_nodes and law.revise_theoretical == (mode == "theoretical")
    d = mujoco.MjData(m)
    rng = np.random.default_rng(77 + len(mode))
    active = 0
    for k, (x, v, off) in enumerate(_cases(rng, 24, built.profile)):
        _random_state(m, d, built, s, rng, x, v, off, scale=1.0 + 2.0 * (k % 2))
        d.time = rng.uniform(0.0, 1.9)
        out = _assert_twin_matches(m, d, law, what=f"{mode} case {k}")
        active += int((out[: 8 * SLIDER_OUT].reshape(8, SLIDER_OUT)[:, I_FREV] > 0).sum())
    assert active >= 20
    # a few steps as the passive callback of the model without the plugin: the same trajectory
    spec = mdl.build(s, built.modal).spec
    twin = contact.ReferenceLaw.from_spec(spec)
    spec.delete(spec.plugin("sled"))
    m_bare = spec.compile()
    d_bare = mujoco.MjData(m_bare)
    d_bare.qpos[:], d_bare.qvel[:], d_bare.time = d.qpos, d.qvel, d.time
    ref = []
    for _ in range(3):
        mujoco.mj_step(m, d)
        ref.append((d.plugin_state.copy(), d.qpos.copy()))
    try:
        twin.install()
        for out_ref, qpos_ref in ref:
            mujoco.mj_step(m_bare, d_bare)
            twin.advance(m_bare, d_bare)
            np.testing.assert_allclose(twin.outputs, out_ref, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(d_bare.qpos, qpos_ref, rtol=0, atol=1e-12)
    finally:
        contact.ReferenceLaw.uninstall()


# ------------------------------------------------------------------------------------------------
# 4. runs: smooth rail, low vs high speed
# ------------------------------------------------------------------------------------------------

def _vertical(result, cfc=60):
    s = result.scenario
    return signals.cfc_filter(result[f"accel.{s.reference_accelerometer}.vertical"], s.run.output_rate, cfc)


def test_smooth_rail_revise_adds_no_force_and_no_vibration():
    """spectrum 'none': no node ever sees an intrusion, and the revise model is the IMPACT model exactly."""
    rev = api.run(api.load(REVISE, ["track.spectrum='none'"]), duration=0.3)
    imp = api.run(api.load(REFERENCE, ["track.spectrum='none'"]), duration=0.3)
    assert rev.error is None and imp.error is None
    for name in _sliders():
        assert np.all(rev[f"{name}.revise_force"] == 0.0) and np.all(rev[f"{name}.revise_deformation"] == 0.0)
    peak = float(np.abs(_vertical(rev)).max())
    print(f"\nsmooth rail, revise: vertical CFC60 peak {peak:.3f} g (the thrust onset)")
    assert peak < 3.0
    np.testing.assert_array_equal(rev["accel.ref.vertical"], imp["accel.ref.vertical"])


# The irregularity of the speed probes is limited to short wavelengths (1.524-6 m): the method measures the
# irregularity from the rails' flat base level, and the class-5 realisation's long waves (tens of mm over the
# run) would intrude into the shoes as if they were roughness; unrevised, that pins the shoes against the hook
# with MN forces and brakes the sled to a stop (tools/compare_contact_models.py --theoretical).
PROBE = ["track.fade_in='2 m'", "track.band=['1.524 m', '6 m']"]
SEEDS = (1, 2, 3)
LOW, HIGH = 50.0, 900.0


@functools.lru_cache(maxsize=None)
def _probe(seed: int, speed: float, mode: str):
    """Steady-speed probe (sleds started at `speed`, 0.2 s, second half judged): (vertical CFC60 RMS [g], result)."""
    s = api.load(REVISE, [f"contact.revise_mode='{mode}'", f"track.seed={seed}", *PROBE])
    r = rv.run_at_speed(s, speed, 0.2, modal_basis=_basis())
    assert r.error is None, r.error
    y = _vertical(r)[r.time > 0.1]
    return float(np.sqrt(np.mean(y * y))), r


def _ratios(speed):
    return [_probe(seed, speed, "revised")[0] / _probe(seed, speed, "theoretical")[0] for seed in SEEDS]


def test_revision_lowers_the_low_speed_vertical_response():
    """The 000 paper: at low speed the impact velocity cannot cause the theoretical deformation, so the revised
    response is below the unrevised ('theoretical') one. Revised vs theoretical at 50 and 900 m/s, 3 track seeds."""
    lines = []
    for v in (LOW, HIGH):
        for seed in SEEDS:
            a, b = _probe(seed, v, "revised")[0], _probe(seed, v, "theoretical")[0]
            lines.append(f"seed {seed} {v:4.0f} m/s: vertical CFC60 RMS revised {a:.3f} g, theoretical {b:.3f} g, ratio {a / b:.3f}")
    lo, hi = _ratios(LOW), _ratios(HIGH)
    print("\n" + "\n".join(lines) + f"\nmedian ratio revised/theoretical {np.median(lo):.3f} at {LOW:.0f} m/s, "
          f"{np.median(hi):.3f} at {HIGH:.0f} m/s")
    assert np.median(lo) < 0.35 and max(lo) < 0.5
    assert all(h > l for h, l in zip(hi, lo))          # the revision takes less off at high speed


def _node_revision(result, n_samples=60):
    """Over the second half of a run: for every intruding node (δ_t > 0), min(δ_t, δ_r)/δ_t; and the share of
    intruding nodes whose impact velocity reaches the theoretical deformation (δ_r >= δ_t)."""
    s = result.scenario
    built = mdl.build(s, _basis())          # the probe's own track
    m = built.spec.compile()
    d = mujoco.MjData(m)
    idx = np.flatnonzero(result.time > 0.1)
    factors = []
    for i in idx[:: max(1, len(idx) // n_samples)]:
        d.qpos[:], d.qvel[:], d.time = result.raw["qpos"][i], result.raw["qvel"][i], result.time[i]
        mujoco.mj_forward(m, d)
        for _, theo, real in _numpy_method(m, d, built, s):
            k = theo > 0
            factors.append(np.minimum(theo[k], real[k]) / theo[k])
    f = np.concatenate(factors)
    return float(f.mean()), float(np.mean(f >= 1.0)), f.size


def test_revised_deformation_approaches_the_theoretical_with_speed():
    """The paper's argument at the nodes: the real (impact-velocity) deformation grows with the speed, so the
    revision takes less and less off. Along the unrevised trajectories (seed 1) at 50, 300 and 900 m/s."""
    out = {}
    for v in (LOW, 300.0, HIGH):
        out[v] = _node_revision(_probe(1, v, "theoretical")[1])
    print("\n" + "\n".join(f"{v:4.0f} m/s: mean min(δ_t, δ_r)/δ_t = {a:.4f}, δ_r >= δ_t at {b:.2%} of {n} intruding "
                           f"node samples" for v, (a, b, n) in out.items()))
    means = [out[v][0] for v in (LOW, 300.0, HIGH)]
    assert all(n > 1000 for _, _, n in out.values())
    assert means[0] < means[1] < means[2] and means[2] > 3 * means[0]
    assert means[0] < 0.05     # at low speed the revised deformation is a few % of the theoretical one


@pytest.mark.xfail(strict=True, reason="not reached with the FE drop curve of models/revise_curve.csv (0.845 µm at "
                   "50 mm/s for a 0.1 m steel block on a rigid rail): the real deformation stays a few % of the "
                   "theoretical one up to 900 m/s, and the revised vertical response 0.3-0.5 of the unrevised")
def test_revised_and_unrevised_responses_converge_at_high_speed():
    """The paper's claim at the response level: at high speed the revised and unrevised vertical responses agree."""
    hi = _ratios(HIGH)
    print(f"\nratio revised/theoretical at {HIGH:.0f} m/s: {np.round(hi, 3)}")
    assert np.median(hi) > 0.7


@functools.lru_cache(maxsize=None)
def _basis():
    s = api.load(REVISE)
    if not s.flex.enabled:
        return None
    from rocketsled_mb import flex
    return flex.driver_modes(s)


# ------------------------------------------------------------------------------------------------
# 5. scenario file, tools, CLI
# ------------------------------------------------------------------------------------------------

def test_revise_scenario_is_the_reference_but_its_contact_section():
    ref, rev = tomllib.loads(REFERENCE.read_text()), tomllib.loads(REVISE.read_text())
    for key in set(ref) | set(rev):
        if key not in ("contact", "name", "description"):
            assert ref.get(key) == rev.get(key), key
    assert {k: v for k, v in rev["contact"].items() if k in ref["contact"] and k != "model"} == \
           {k: v for k, v in ref["contact"].items() if k != "model"}
    s = api.load(REVISE)
    c = s.contact
    assert c.model == "revise" and c.revise_nodes == 60 and c.revise_mode == "revised"
    assert c.revise_stiffness == pytest.approx(2.283e8, rel=1e-12)      # 2.283e5 N/mm
    lines = REVISE.read_text().split("\n[contact]\n")[1].split("\n[")[0].strip().splitlines()
    for ln in lines:
        assert "# paper" in ln or "# assumed" in ln, ln


def _load_tool(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_compare_script_runs_shortened_and_writes_its_table(tmp_path):
    tool = _load_tool("compare_contact_models")
    assert tool.main(["--duration", "0.3", "--out", str(tmp_path), "--window", "0.15"]) == 0
    with (tmp_path / "compare_contact_models.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {"impact", "revise", "revise_to_impact"} <= set(rows[0])
    peaks = [r for r in rows if r["section"] == "peak"]
    rms = [r for r in rows if r["section"] == "rms" and r["axis"] == "vertical"]
    srs = [r for r in rows if r["section"] == "srs"]
    assert len(peaks) == 6 and len(rms) == 2 and len(srs) >= 10 and len([r for r in rows if r["section"] == "run"]) == 5
    assert all(float(r["impact"]) > 0 and float(r["revise"]) > 0 for r in peaks + rms if r["axis"] != "lateral")
    md = (tmp_path / "compare_contact_models.md").read_text()
    assert "Differs most" in md and "| RMS CFC60 | g | vertical |" in md and "| final speed | m/s |" in md
    for png in ("accel_overlay.png", "srs_overlay.png", "rms_windows.png"):
        assert (tmp_path / png).stat().st_size > 10_000


def test_cli_runs_the_revise_scenario(tmp_path, capsys):
    from rocketsled_mb import cli
    out = tmp_path / "run"
    assert cli.main(["run", str(REVISE), "--duration", "0.1", "--no-record", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["contact_model"] == "revise" and summary["error"] is None
    assert summary["duration_s"] == pytest.approx(0.1, abs=1e-4)
    ts = (out / "timeseries.csv").read_text().splitlines()[0]
    assert "driver/slider_lf.revise_force [N]" in ts
    assert "paper_sled_revise" in capsys.readouterr().out
