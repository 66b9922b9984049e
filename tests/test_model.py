"""The generated model: the paper's pairs, their constrained and free directions, warnings, MJCF."""
import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from conftest import MODELS, REFERENCE, parse_raw
from rocketsled_mb import model as mdl, scenario

PAPER_PAIRS = {  # Table 2 of the 001 paper: 26 pairs
    **{f"D-Pin-{c}": "revolute" for c in ("LF", "LB", "RF", "RB")},
    **{f"P-Pin-{c}": "revolute" for c in ("LF", "LB", "RF", "RB")},
    **{f"PinS_D_{c}": "cylindrical" for c in ("LF", "LB", "RF", "RB")},
    **{f"PinS_P_{c}": "cylindrical" for c in ("LF", "LB", "RF", "RB")},
    "S-D-LF/B": "planar", "S-D-RF/B": "planar",
    **{f"S-P-{c}": "planar" for c in ("LF", "LB", "RF", "RB")},
    "Damper-L": "contact", "Damper-R": "contact",
    "Fixed-P-T": "fixed", "Fixed-D-R": "fixed",
}


def test_joint_map_has_all_26_pairs_of_table_2():
    jm = json.loads((MODELS / "paper_sled.joints.json").read_text())
    by_name = {p["paper_name"]: p for p in jm["pairs"]}
    assert len(PAPER_PAIRS) == 26
    for name, typ in PAPER_PAIRS.items():
        assert name in by_name, name
        assert by_name[name]["type"] == typ, name
        for key in ("body1", "body2", "mujoco_elements", "axis_sled_frame", "free", "constrained", "why"):
            assert key in by_name[name]


def test_committed_mjcf_is_what_build_generates(tmp_path):
    out = tmp_path / "paper_sled.xml"
    subprocess.run([sys.executable, "-m", "rocketsled_mb.cli", "build", str(REFERENCE), "--out", str(out)], check=True)
    assert out.read_bytes() == (MODELS / "paper_sled.xml").read_bytes()
    assert out.with_suffix(".joints.json").read_bytes() == (MODELS / "paper_sled.joints.json").read_bytes()


def test_committed_mjcf_loads_with_plain_mujoco():
    m = mujoco.MjModel.from_xml_path(str(MODELS / "paper_sled.xml"))
    for name in ("driver", "product", "driver/rocket", "product/turntable", "driver/slider_lf", "product/pin_rb"):
        m.body(name)
    assert m.nplugin == 1


def test_builder_is_pure():
    s = scenario.load(REFERENCE)
    assert mdl.build(s).spec.to_xml() == mdl.build(s).spec.to_xml()


def _rel(Ra, pa, Rb, pb):
    """Pose of b in a's frame: rotation (3,3) and position (3,)."""
    return Ra.T @ Rb, Ra.T @ (pb - pa)


def _angles(R):
    """Small rotation angles about x, y, z of a relative rotation."""
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2


def test_pairs_hold_their_constrained_directions_and_free_ones_move(raw_reference):
    # no thrust in the window: ignition after it
    raw_reference["thrust"]["motors"][0]["ignition"] = "5 s"
    raw_reference["track"]["spectrum"] = "none"
    s = parse_raw(raw_reference)
    b = mdl.build(s)
    m = b.spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    g = s.environment.gravity
    for sled in mdl.SLEDS:
        bid = m.body(sled).id
        mass = m.body_subtreemass[bid]
        # lateral 0.5 g, extra vertical 1 g with a pitch moment, longitudinal 1 g (> friction 0.3 x 2 g), yaw
        d.xfrc_applied[bid, :3] = [1.0 * mass * g, 0.5 * mass * g, -1.0 * mass * g]
        d.xfrc_applied[bid, 3:] = [0, -0.3 * mass * g, 0.2 * mass * g]
    def snapshot():
        return {n: (d.xmat[m.body(n).id].reshape(3, 3).copy(), d.xpos[m.body(n).id].copy())
                for n in [m.body(i).name for i in range(1, m.nbody)]}
    start = snapshot()
    worst = {"revolute": [0, 0], "cylindrical": [0, 0], "planar": [0, 0], "fixed": [0, 0]}
    moved = {"revolute": 0.0, "cylindrical_z": 0.0, "cylindrical_rz": 0.0, "planar_x": 0.0, "planar_z": 0.0, "planar_pitch": 0.0}
    rest = {}
    for sled in mdl.SLEDS:
        for c in mdl.CORNERS:
            rest[(sled, c)] = _rel(*start[f"{sled}/pin_{c}"], *start[f"{sled}/slider_{c}"])
    for _ in range(200):
        mujoco.mj_step(m, d, nstep=100)   # 0.2 s
        now = snapshot()
        for sled in mdl.SLEDS:
            part = "rocket" if sled == "driver" else "turntable"
            R, p = _rel(*now[sled], *now[f"{sled}/{part}"])
            R0, p0 = _rel(*start[sled], *start[f"{sled}/{part}"])
            worst["fixed"] = np.maximum(worst["fixed"], [np.abs(p - p0).max(), np.abs(_angles(R0.T @ R)).max()])
            for c in mdl.CORNERS:
                # revolute sled-pin about X: translation and rotation about y, z held
                R, p = _rel(*now[sled], *now[f"{sled}/pin_{c}"])
                R0, p0 = _rel(*start[sled], *start[f"{sled}/pin_{c}"])
                a = _angles(R0.T @ R)
                worst["revolute"] = np.maximum(worst["revolute"], [np.abs(p - p0).max(), np.abs(a[1:]).max()])
                moved["revolute"] = max(moved["revolute"], abs(a[0]))
                # cylindrical pin-slider along Z: x, y translation and rotation about x, y held
                R, p = _rel(*now[f"{sled}/pin_{c}"], *now[f"{sled}/slider_{c}"])
                R0, p0 = rest[(sled, c)]
                a = _angles(R0.T @ R)
                worst["cylindrical"] = np.maximum(worst["cylindrical"], [np.abs(p - p0)[:2].max(), np.abs(a[:2]).max()])
                moved["cylindrical_z"] = max(moved["cylindrical_z"], abs(p[2] - p0[2]))
                moved["cylindrical_rz"] = max(moved["cylindrical_rz"], abs(a[2]))
                # planar slider-rail: lateral offset from the rail centre, roll and yaw held
                Rs, ps = now[f"{sled}/slider_{c}"]
                y_rail = 0.5 * s.track.gauge * (1 if c[0] == "l" else -1)
                a = _angles(Rs)
                worst["planar"] = np.maximum(worst["planar"], [abs(ps[1] - y_rail), max(abs(a[0]), abs(a[2]))])
                ps0 = start[f"{sled}/slider_{c}"][1]
                moved["planar_x"] = max(moved["planar_x"], abs(ps[0] - ps0[0]))
                moved["planar_z"] = max(moved["planar_z"], abs(ps[2] - ps0[2]))
                moved["planar_pitch"] = max(moved["planar_pitch"], abs(a[1]))
    for pair, (trans, rot) in worst.items():
        assert trans < 1e-4 and rot < 1e-4, (pair, trans, rot)
    assert moved["planar_x"] > 5e-3          # slid along the rail (against friction)
    assert moved["planar_z"] > 1e-6          # heave through the contact law
    assert moved["planar_pitch"] > 1e-6
    assert moved["cylindrical_z"] > 1e-6     # compliance
    assert moved["cylindrical_rz"] > 1e-7
    assert moved["revolute"] > 1e-7          # sled rolls relative to its slippers


def test_steps_without_warnings():
    s = scenario.load(REFERENCE, ["run.duration='0.05 s'"])
    m = mdl.build(s).spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_step(m, d, nstep=5000)
    assert np.all(d.warning.number == 0), d.warning.number
    assert np.all(np.isfinite(d.qpos))


def test_rest_state_sits_at_the_static_penetration(raw_reference):
    """Each shoe carries the weight share that statics gives it, at the IMPACT law's penetration for it."""
    from rocketsled_mb import contact
    raw_reference["thrust"]["motors"][0]["ignition"] = "5 s"
    raw_reference["track"]["spectrum"] = "none"
    s = parse_raw(raw_reference)
    m = mdl.build(s).spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_step(m, d, nstep=20000)   # 20000 steps at rest
    g = s.environment.gravity
    nf = len(contact.SLIDER_FIELDS)
    total = 0.0
    for i, name in enumerate(f"{sl}/slider_{c}" for sl in mdl.SLEDS for c in mdl.CORNERS):
        out = d.plugin_state[i * nf:(i + 1) * nf]
        load = out[0]
        sled = name.split("/")[0]
        b = getattr(s, sled)
        part = s.rocket if sled == "driver" else s.turntable
        # independent statics: lever rule between back and front slippers, left/right symmetric
        mp, ms = mdl.pin_mass(s), mdl.slipper_mass(s)
        msled = b.mass + part.mass + 4 * mp
        xc = (b.mass * b.com[0] + part.mass * part.com[0] + 2 * mp * sum(b.slipper_x)) / msled
        front = (xc - b.slipper_x[0]) / (b.slipper_x[1] - b.slipper_x[0])
        share = msled * g / 2 * (front if name.endswith("f") else 1 - front) + ms * g
        assert load == pytest.approx(share, rel=2e-3), name
        pen = contact.static_penetration(load, s.contact.stiffness, s.contact.exponent, points=2)
        assert out[6] == pytest.approx(pen, rel=2e-3), name
        total += load
    assert total == pytest.approx(mdl.system_mass(s, with_propellant=False) * g, rel=1e-3)
