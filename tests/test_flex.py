"""The flexible driver sled inside MuJoCo (reference scenario: 8 free-free modes, Adams damping).

References are independent of the code under test: a dense generalised eigensolution of the FE
(K, M), the Adams damping rule written out here, a direct sparse solve of the inertia-relief
problem (bordered system), rigid-body fields built by hand, and resultants summed from the run's
channels in the world frame. MuJoCo numbers are measured on the compiled model (free vibration,
settled static response, full runs with the plugin).
"""
from __future__ import annotations

import argparse
import csv
import inspect
import json
import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from conftest import REFERENCE, parse_raw
from test_modal import _rigid_fields_by_hand as rigid_fields_by_hand
from rocketsled_mb import flex, flexout, modal, scenario
from rocketsled_mb.errors import InputError
from rocketsled_mb.simulate import Simulation, quat_to_mat


PLUGIN_MAX_MODES = 64   # sled.c: `int mids[64]` (more mode joints: the plugin's init fails)


def adams_by_hand(f_hz: float) -> float:
    """REFERENCE §5: 1 % below 100 Hz, 10 % below 1 kHz, 100 % above."""
    return 0.01 if f_hz < 100.0 else (0.10 if f_hz < 1000.0 else 1.0)




@pytest.fixture(scope="module")
def ref():
    return scenario.load(REFERENCE)


@pytest.fixture(scope="module")
def basis(ref):
    return flex.driver_modes(ref)


@pytest.fixture(scope="module")
def cb_basis():
    return flex.driver_modes(scenario.load(REFERENCE, ["flex.craig_bampton=true"]))


# ------------------------------------------------------------------------------------------------
# 1. Free vibration in MuJoCo vs eigsh, damping recovered

def test_free_vibration_estimator_on_closed_form_decays():
    """The measurement itself, on exact decays: e^{-ζωt}cos(ω_d t) (log decrement) and an overdamped one (Prony)."""
    dt = 1e-5
    t = np.arange(0, 0.2, dt)
    for f, z in ((123.4, 0.01), (456.0, 0.1)):
        w = 2 * math.pi * f
        wd = w * math.sqrt(1 - z * z)
        q = np.exp(-z * w * t) * np.cos(wd * t + 0.3)
        m = flexout.measure_free_vibration(q, dt)
        assert m["method"].startswith("zero crossings")
        assert m["freq_hz"] == pytest.approx(f, rel=1e-5)
        assert m["damping_ratio"] == pytest.approx(z, rel=1e-4)
    w, z = 2 * math.pi * 1500.0, 1.5
    s1, s2 = -w * (z - math.sqrt(z * z - 1)), -w * (z + math.sqrt(z * z - 1))
    q = (s2 * np.exp(s1 * t[:2000]) - s1 * np.exp(s2 * t[:2000])) / (s2 - s1)
    m = flexout.measure_free_vibration(q, dt)
    assert m["method"].startswith("Prony")
    assert m["freq_hz"] == pytest.approx(1500.0, rel=1e-6) and m["damping_ratio"] == pytest.approx(z, rel=1e-6)


@pytest.mark.parametrize("damping", ["adams", "scenario"])
def test_mujoco_free_vibration_matches_eigsh_within_1pct_and_damping_recovered(ref, basis, damping):
    """Each kept mode released alone in the compiled model (plugin deleted, gravity off).

    Damping: Adams' default (flex.damping = "adams", the rule written out above) and the scenario's
    own flex.damping. Tolerances: frequency 1 % (MuJoCo's Euler step with implicit damping lowers it
    by about ζωh/4 < 1e-3 here); damping ratio 1 % of the set value.
    """
    assert ref.flex.enabled and basis.n_modes == 8 == ref.flex.n_modes
    if damping == "adams":
        ref = scenario.load(REFERENCE, ["flex.damping='adams'"])
        basis = flex.driver_modes(ref)
        expected = [adams_by_hand(f) for f in basis.freq_hz]
    else:
        expected = [adams_by_hand(f) for f in basis.freq_hz] if ref.flex.damping == "adams" \
            else [float(ref.flex.damping)] * basis.n_modes
    # eigsh (the basis) against a dense generalised eigensolution of the same K, M
    fe = basis.fe
    lam = scipy.linalg.eigh(fe.K.toarray(), fe.M.toarray(), eigvals_only=True, subset_by_index=[0, 6 + 8 - 1])
    assert np.abs(lam[:6]).max() < 1e-6 * lam[6]
    assert basis.freq_hz == pytest.approx(np.sqrt(lam[6:]) / (2 * math.pi), rel=1e-8)

    rows = flexout.modes_table(ref, basis, details=True)
    assert [r["index"] for r in rows] == list(range(1, 9))
    print(f"\ndamping {damping} ({ref.flex.damping})\n"
          "mode  FE [Hz]    MuJoCo [Hz]  err [%]    zeta set    zeta measured  err [%]")
    for r, f_fe, z_ref in zip(rows, basis.freq_hz, expected):
        ef = (r["mujoco_hz"] - f_fe) / f_fe
        ez = (r["damping_ratio"] - z_ref) / z_ref
        print(f"{r['index']:>4}  {f_fe:9.4f}  {r['mujoco_hz']:11.4f}  {100 * ef:+8.4f}  {z_ref:9.3f}  "
              f"{r['damping_ratio']:13.6f}  {100 * ez:+7.3f}   ({r['method']})")
        assert r["fe_hz"] == f_fe
        assert abs(ef) < 0.01
        assert abs(ez) < 0.01
        assert r["others_moved"] == 0.0   # the release moved nothing else: the modal joint is alone


# ------------------------------------------------------------------------------------------------
# 2. Quasi-static inertia relief: force at the thrust node, free sled

def inertia_relief_direct(fe, F: np.ndarray):
    """Bordered sparse solve [K Mψ; ψᵀM 0][u; a] = [F; 0]: K u = F − Mψa, ψᵀMu = 0 (u relative to mean axes)."""
    MP = fe.M @ rigid_fields_by_hand(fe)
    A = sp.bmat([[fe.K, sp.csr_matrix(MP)], [sp.csr_matrix(MP.T), None]], format="csc")
    sol = spla.spsolve(A, np.concatenate([F, np.zeros(6)]))
    u, a = sol[:-6], sol[-6:]
    assert np.linalg.norm(fe.K @ u + MP @ a - F) < 1e-9 * np.linalg.norm(F)
    return u, a


def mujoco_static(s, b, node: str, f_sled: np.ndarray, t_ramp=0.1, t_hold=0.02):
    """Translation of `node` = Σ Φ q after a C2 ramp (6τ⁵−15τ⁴+10τ³ over t_ramp) to f_sled and a hold.

    Plugin deleted, gravity off: the modal generalised force Φ_nodeᵀ F goes on the mode joints by
    qfrc_applied; the same force at the node acts on the free driver body by xfrc_applied (force at
    the com plus its moment), so the sled is free in all rigid dofs. The smooth ramp leaves a dynamic
    residual of order 60/(ωT)³ < 1e-3 of the static modal response; damping takes off the rest.
    """
    m, qpos0, _ = flexout.free_vibration_model(s, b)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    mujoco.mj_forward(m, d)
    names = [f"driver/mode_{j + 1:02d}" for j in range(b.n_modes)]
    dofs = np.array([m.joint(n).dofadr[0] for n in names])
    qadr = np.array([m.joint(n).qposadr[0] for n in names])
    P = b.node_phi(node)[:3]
    Q = P.T @ f_sled
    body = m.body("driver").id
    point = np.asarray(b.fe.nodes[b.fe.named[node]], float)
    n = int(round((t_ramp + t_hold) / m.opt.timestep))
    for _ in range(n):
        tau = min(d.time / t_ramp, 1.0)
        r = tau ** 3 * (10 - 15 * tau + 6 * tau * tau)
        d.qfrc_applied[dofs] = r * Q
        Rm = d.xmat[body].reshape(3, 3)
        Fw = Rm @ f_sled
        p = d.xpos[body] + Rm @ point
        d.xfrc_applied[body, :3] = r * Fw
        d.xfrc_applied[body, 3:] = r * np.cross(p - d.xipos[body], Fw)
        mujoco.mj_step(m, d)
    q = d.qpos[qadr].copy()
    assert np.all(np.isfinite(q))
    x_moved = d.xpos[body][0] - 0.0
    return P @ q, q, Q / b.omega ** 2, x_moved


def test_quasi_static_inertia_relief_deflection_at_thrust_node(ref, basis, cb_basis):
    """Load case: 100 kN along thrust.axis at the thrust node, nothing else, sled free (inertia relief).

    Reference: direct sparse solve of K u = F − Mψa with ψᵀMu = 0 on the full FE. MuJoCo: settled
    Σ Φ q at the node. Error = |u_MuJoCo − u_ref| / |u_ref| (translations). Asserted: < 2 % with the
    Craig–Bampton basis (interface = pins + thrust); the free-free counts are printed (and the
    free-free set that reaches 2 %, found on the dense FE spectrum, is checked in MuJoCo too).
    """
    fe = basis.fe
    i = fe.named["thrust"]
    f_sled = 1.0e5 * np.asarray(ref.thrust.axis, float) / np.linalg.norm(ref.thrust.axis)
    F = np.zeros(fe.K.shape[0])
    F[6 * i:6 * i + 3] = f_sled
    u, a = inertia_relief_direct(fe, F)
    u_ref = u[6 * i:6 * i + 3]
    M_fe = float(rigid_fields_by_hand(fe)[:, 0] @ (fe.M @ rigid_fields_by_hand(fe)[:, 0]))
    # rigid part (fields about the origin: translation a[:3] + rotation a[3:] x r): Newton at the com
    a_com = a[:3] + np.cross(a[3:], basis.com_m)
    assert a_com == pytest.approx(f_sled / M_fe, rel=1e-9, abs=1e-9 * np.linalg.norm(f_sled) / M_fe)
    assert u_ref[0] > 0

    def err(x):
        return float(np.linalg.norm(x - u_ref) / np.linalg.norm(u_ref))

    # free-free convergence on the dense spectrum (independent of eigsh): cumulative Σ φφᵀF/ω²
    w2, V = scipy.linalg.eigh(fe.K.toarray(), fe.M.toarray())
    Ve, we = V[:, 6:], w2[6:]
    contrib = Ve[6 * i:6 * i + 3] * ((Ve.T @ F) / we)[None, :]
    ff_err = np.linalg.norm(np.cumsum(contrib, axis=1) - u_ref[:, None], axis=0) / np.linalg.norm(u_ref)
    assert ff_err[-1] < 1e-6      # all elastic modes: the modal and direct solutions agree
    above = np.nonzero(ff_err >= 0.02)[0]
    ff_needed = int(above[-1]) + 2 if len(above) else 1

    # Craig-Bampton: 6 DOFs x 5 interface nodes + k fixed-interface modes - 6 rigid
    iface = [f"pin_{c}" for c in flex.CORNERS] + ["thrust"]
    cb_err = {}
    for k in range(0, 9):
        b = modal.solve_modes(fe, n_modes=k, craig_bampton=True, interface=iface)
        cb_err[b.n_modes] = err(b.node_phi("thrust")[:3] @ ((b.phi.T @ F) / b.omega ** 2))
    cb_needed = min(n for n, e in cb_err.items() if e < 0.02)

    # the largest free-free set MuJoCo can take: the plugin reads at most PLUGIN_MAX_MODES mode joints
    n_ff_mj = min(ff_needed, PLUGIN_MAX_MODES)
    rows = []
    for label, s, b in (("free-free (reference)", ref, basis),
                        ("Craig-Bampton", scenario.load(REFERENCE, ["flex.craig_bampton=true"]), cb_basis),
                        (f"free-free x{n_ff_mj}", ref, modal.solve_modes(fe, n_modes=n_ff_mj))):
        u_mj, q, q_static, x_moved = mujoco_static(s, b, "thrust", f_sled)
        fe_trunc = err(b.node_phi("thrust")[:3] @ q_static)
        settle = float(np.abs(q - q_static).max() / np.abs(q_static).max())
        rows.append((label, b.n_modes, err(u_mj), fe_trunc, settle))
        assert x_moved > 0.1      # the sled was free and accelerated (rigid dofs not held)
        assert settle < 1e-3      # quasi-static: the modes settled on Φᵀ F / ω²
        assert abs(err(u_mj) - fe_trunc) < 1e-3
    print(f"\nquasi-static 100 kN at the thrust node, |u_ref| = {np.linalg.norm(u_ref) * 1e3:.4f} mm "
          f"(ux {u_ref[0] * 1e3:+.4f} mm, uz {u_ref[2] * 1e3:+.4f} mm)")
    for label, n, e_mj, e_fe, settle in rows:
        print(f"  {label:<22} {n:4d} modes: MuJoCo error {100 * e_mj:7.3f} %  (modal truncation on the FE "
              f"{100 * e_fe:7.3f} %, unsettled {settle:.1e})")
    print(f"  free-free modes needed for 2 %: {ff_needed} (error with 8: {100 * ff_err[7]:.1f} %, "
          f"with 32: {100 * ff_err[31]:.1f} %)")
    print("  Craig-Bampton error by size: " + ", ".join(f"{n}: {100 * e:.3f} %" for n, e in cb_err.items())
          + f" -> {cb_needed} modes needed")
    label, n_cb, e_cb, _, _ = rows[1]
    assert n_cb == cb_basis.n_modes == 32
    assert e_cb < 0.02
    if ff_needed <= PLUGIN_MAX_MODES:
        assert rows[2][2] < 0.02        # the free-free set found sufficient is sufficient in MuJoCo too
    else:
        print(f"  ({ff_needed} free-free modes exceed the plugin's {PLUGIN_MAX_MODES}: "
              f"the best free-free MuJoCo model reaches {100 * rows[2][2]:.1f} %)")
    assert ff_needed > n_cb             # Craig-Bampton needs far fewer modes for a point load at its interface


# ------------------------------------------------------------------------------------------------
# 3. Mean axes in MuJoCo: a uniform acceleration field excites no mode

def _mean_axis_scenario(raw, ignition="10 s"):
    raw["track"]["spectrum"] = "none"
    raw["contact"]["mu_static"] = 0.0
    raw["contact"]["mu_dynamic"] = 0.0
    raw["environment"]["air_density"] = "1e-12 kg/m^3"
    raw["coupling"]["gap"] = "1 m"
    raw["thrust"]["motors"][0]["ignition"] = ignition
    raw["run"]["duration"] = "0.04 s"
    return parse_raw(raw)


class _Pushed(Simulation):
    """Simulation whose driver tree feels a uniform field along x: m_i·a on every body, at its com.

    Set again on every reset (Simulation.run starts from the rest keyframe, which clears xfrc_applied).
    """

    def __init__(self, s, b, accel_x):
        self._accel_x = accel_x
        super().__init__(s, b)

    def reset(self):
        super().reset()
        m, d = self.model, self.data
        root = m.body("driver").id
        self.tree = [k for k in range(m.nbody) if m.body_rootid[k] == root]
        for k in self.tree:
            d.xfrc_applied[k, :] = 0.0
            d.xfrc_applied[k, 0] = m.body_mass[k] * self._accel_x


def _run_modes(s, b, accel_x=0.0):
    sim = _Pushed(s, b, accel_x)
    m = sim.model
    tree = sim.tree
    r = sim.run()
    assert r.error is None
    q = np.column_stack([r[f"driver.mode_{j + 1:02d}"] for j in range(b.n_modes)])
    return r, q, float(sum(m.body_mass[k] for k in tree))


def test_mean_axes_uniform_acceleration_excites_no_mode_in_mujoco(raw_reference, basis):
    """Full reference model with the plugin; the driver sled accelerated by a uniform field.

    Which plugin forces act at FE nodes, and how this load case keeps each one at its baseline:
    thrust (node 'thrust') is off (ignition after the run); the dampers (damper_l/r) stay open (1 m
    gap, product sled far); drag (cop) is nil (air density 1e-12); at the pins the slipper springs
    (z), friction (x) and the planar guide (y) carry the modal coupling: the rail is perfectly smooth
    (spectrum 'none') and frictionless, and the field acts on every body of the driver tree (sled,
    rocket, pins, slippers: m_i·a at each com, like gravity along x), so no joint, spring or guide
    force changes. What is left is the uniform body force itself, whose modal force Φᵀ(Mψa) is zero
    by mean axes. A baseline run without the field is subtracted (whatever the rest state does, e.g.
    the contacts settling, is common to both runs). Bound: max |Δq| < 1e-6 of the static modal response to the
    same total force at the thrust node, Φᵀ F/ω². Control: the same field on the FE side, and the
    thrust itself (a point load) with the same bookkeeping, which must excite the modes.
    """
    fe = basis.fe
    accel = 20.0
    s_off = _mean_axis_scenario(raw_reference)
    r0, q0, m_tree = _run_modes(s_off, basis)
    r1, q1, _ = _run_modes(s_off, basis, accel)
    # the field did accelerate the sled (v = a t) and the nodal loads stayed at baseline
    assert r1["driver.speed"][-1] - r0["driver.speed"][-1] == pytest.approx(accel * r1.time[-1], rel=1e-3)
    for c in flex.CORNERS:
        assert np.abs(r1[f"driver/slider_{c}.friction"]).max() == 0.0
    assert np.abs(r1["loads.thrust"]).max() == 0 and np.abs(r1["loads.damper_l"]).max() == 0

    i = fe.named["thrust"]
    F = np.zeros(fe.K.shape[0])
    F[6 * i] = m_tree * accel
    q_static = (basis.phi.T @ F) / basis.omega ** 2
    ref_q = np.abs(q_static).max()
    residual = float(np.abs(q1 - q0).max() / ref_q)
    # FE side of the same property: the inertial load of the uniform acceleration has no modal force
    inertial = -(fe.M @ rigid_fields_by_hand(fe)[:, 0]) * accel
    fe_residual = float(np.abs(basis.phi.T @ inertial).max() / np.abs(basis.phi.T @ F).max())

    s_thrust = _mean_axis_scenario(tomllib.loads(REFERENCE.read_text()), ignition="0 s")
    r2, q2, _ = _run_modes(s_thrust, basis)
    control = float(np.abs(q2 - q0).max() / ref_q)
    print(f"\nmean axes: max|Δq| / max|Φᵀ F/ω²| = {residual:.2e} in MuJoCo (FE: |Φᵀ M ψ a| / |Φᵀ F| = "
          f"{fe_residual:.1e}); thrust control {control:.2f} (peak thrust {r2['loads.thrust'].max() / 1e3:.0f} kN)")
    assert residual < 1e-6
    assert fe_residual < 1e-6
    assert control > 1e-2


# ------------------------------------------------------------------------------------------------
# 4. Load export round trip on a short reference run

@pytest.fixture(scope="module")
def short_run(ref, basis):
    s = scenario.replace(ref, **{"run.duration": 0.1})
    sim = Simulation(s, basis)
    return sim, sim.run()


def test_load_export_sums_to_resultant_on_the_sled(short_run, tmp_path):
    sim, res = short_run
    assert res.error is None
    out = flexout.write_flex_outputs(sim, res, tmp_path, k=4)
    assert len(out["instants_s"]) == 4 and len(out["apdl"]) == 4 and len(out["ply"]) == 4
    json.dumps(out)   # plain JSON types: the run summary embeds this dict
    assert all(Path(p).exists() for p in out["ply"] + out["glb"] + out["apdl"] + [out["png"], out["csv"], out["summary"]])
    assert out["scale"] > 1
    assert f"multiplied by {out['scale']:g}" in json.loads(Path(out["summary"]).read_text())["deflection_note"]
    # the instants are the largest strain energies at >= 0.0125 s spacing
    names = [f"driver.mode_{j + 1:02d}" for j in range(sim.built.modal.n_modes)]
    q = np.column_stack([res[n] for n in names])
    energy = 0.5 * (q ** 2) @ (2 * np.pi * sim.built.modal.freq_hz) ** 2
    idx = np.array(out["indices"])
    assert energy[idx].max() == pytest.approx(energy.max())

    # resultant on the driver sled, summed here in the world frame from the channels
    qa = sim.free_adr["driver"][0]
    R = quat_to_mat(res.raw["qpos"][:, qa + 3:qa + 7])
    T = len(res.time)
    Fw = np.zeros((T, 3))
    for c in flex.CORNERS:
        b = f"driver/slider_{c}"
        Fw[:, 0] += res[f"{b}.friction"]
        Fw[:, 1] += res[f"{b}.guide_lateral"]
        Fw -= res[f"{b}.spring"][:, None] * R[:, :, 2]    # the spring pushes the sled along its z
    axis = np.asarray(sim.scenario.thrust.axis, float)
    Fw += res["loads.thrust"][:, None] * (R @ (axis / np.linalg.norm(axis)))
    Fw[:, 0] -= res["loads.damper_l"] + res["loads.damper_r"]
    Fw[:, 0] -= np.sign(res["driver.speed"]) * res["loads.drag_driver"]
    F_sled = np.einsum("nji,nj->ni", R, Fw)
    assert np.abs(res["loads.damper_l"][idx]).max() > 0 or np.abs(res["loads.thrust"][idx]).max() > 0

    with open(out["csv"]) as fh:
        rows = list(csv.DictReader(fh))
    times = sorted({float(r["time_s"]) for r in rows})
    assert times == pytest.approx(res.time[idx], abs=1e-9)
    for k, t in zip(idx, times):
        got = np.sum([[float(r["fx_N"]), float(r["fy_N"]), float(r["fz_N"])] for r in rows
                      if float(r["time_s"]) == t], axis=0)
        assert np.linalg.norm(got - F_sled[k]) < 1e-7 * np.linalg.norm(F_sled[k])
    # APDL files: the F lines sum to the same resultant, ACEL as documented (+g on z)
    for k, p in zip(idx, out["apdl"]):
        lines = Path(p).read_text().splitlines()
        tot = np.zeros(3)
        for ln in lines:
            if ln.startswith("F,"):
                _, node, lab, val = ln.split("!")[0].strip().split(",")
                tot["FX FY FZ".split().index(lab)] += float(val)
        assert np.linalg.norm(tot - F_sled[k]) < 1e-7 * np.linalg.norm(F_sled[k])
        acel = np.array([float(x) for x in next(ln for ln in lines if ln.startswith("ACEL,")).split(",")[1:]])
        # balance: FE mass x ACEL against the nodal loads; the pins' and slippers' 120 kg are not in
        # the FE, so the imbalance is a few % (IRLF absorbs it)
        M_fe = sim.built.modal.total_mass_kg
        imbalance = np.linalg.norm(tot - M_fe * acel) / np.linalg.norm(tot)
        print(f"t = {res.time[k]:.4f} s: resultant {np.round(F_sled[k] / 1e3, 2)} kN, "
              f"ACEL {np.round(acel, 2)} m/s², imbalance {100 * imbalance:.1f} %")
        assert imbalance < 0.15


# ------------------------------------------------------------------------------------------------
# 5. CLI and bad input

def _cli(argv):
    """`rocketsled ARGV` through the real CLI if it has the modes command, else through add_modes_parser."""
    from rocketsled_mb import cli
    if "add_modes_parser" in inspect.getsource(cli):
        return cli.main(argv)
    p = argparse.ArgumentParser(prog="rocketsled")
    sub = p.add_subparsers(dest="command", required=True)
    flexout.add_modes_parser(sub)
    args = p.parse_args(argv)
    return args.func(args)


def test_cli_modes_json(capsys):
    rc = _cli(["modes", str(REFERENCE), "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out)
    assert list(doc) == ["modes"] and len(doc["modes"]) == 8
    for j, r in enumerate(doc["modes"]):
        assert list(r) == ["index", "fe_hz", "mujoco_hz", "damping_ratio", "shape"]
        assert r["index"] == j + 1 and r["shape"] in modal.SHAPES
        assert abs(r["mujoco_hz"] - r["fe_hz"]) < 0.01 * r["fe_hz"]
    assert [r["fe_hz"] for r in doc["modes"]] == sorted(r["fe_hz"] for r in doc["modes"])
    rc = _cli(["modes", str(REFERENCE), "--set", "flex.n_modes=3"])
    text = capsys.readouterr().out
    assert rc == 0 and "MuJoCo [Hz]" in text and len([ln for ln in text.splitlines() if ln[:4].strip().isdigit()]) == 3


@pytest.mark.parametrize("override, field", [
    (["flex.rail_section=['0.5 m', '0.6 m', '40 mm']"], "driver.mass"),
    (["flex.n_modes=5000"], "flex.n_modes"),
    (["flex.damping='abc'"], "flex.damping"),
])
def test_bad_flex_input_raises_input_error(override, field, capsys):
    s = scenario.load(REFERENCE, override)
    with pytest.raises(InputError) as e:
        flexout.modes_table(s)
    assert e.value.field == field
    assert field in str(e.value)
    with pytest.raises(InputError) as e:
        Simulation(s)
    assert e.value.field == field
    # through the command line: one readable line naming the field, exit status 2
    argv = ["modes", str(REFERENCE), "--set", override[0]]
    from rocketsled_mb import cli
    if "add_modes_parser" in inspect.getsource(cli):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert field in err and len(err.strip().splitlines()) == 1
    else:
        with pytest.raises(InputError):
            _cli(argv)
