"""Run-level outputs of the flexible driver sled: the measured modes table and the per-run flex outputs.

`modes_table(s)` lists the kept modes with the frequency and damping MEASURED in the compiled MuJoCo
model: a copy of the scenario's model with the plugin instance deleted and gravity off (so nothing
else moves), one modal joint released from a small deflection at a time, free vibration integrated
with the scenario's time step and integrator. The damped frequency comes from the zero crossings,
the damping ratio from the logarithmic decrement of successive peaks, and the natural frequency
f = √(f_d² + (σ/2π)²) with σ the decay rate. A mode that does not oscillate (overdamped: Adams'
100 % damping above 1 kHz) has too few peaks for a decrement; it is measured by a second-order
linear-prediction (Prony) fit of the same decay, whose two roots give ω = √(s₁s₂), ζ = −(s₁+s₂)/2ω.
The FE frequency only sets how long each release is recorded.

`write_flex_outputs(sim, result, out_dir)` picks the instants of largest strain energy from the
modal history and writes the deformed meshes and the loads on the driver sled at those instants
(force ON the sled, sled axes) for an external FE check with inertia relief.

CLI: `add_modes_parser(subparsers)` adds `rocketsled modes SCENARIO [--json] [--set ...]`, handled
by `cmd_modes(args)`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np

from rocketsled_mb import flex, modal
from rocketsled_mb import model as mdl
from rocketsled_mb.errors import InputError
from rocketsled_mb.scenario import Scenario

__all__ = ["modes_table", "measure_free_vibration", "free_vibration_model", "release", "format_modes_table",
           "add_modes_parser", "cmd_modes", "driver_loads", "write_flex_outputs"]

RELEASE_AMPLITUDE = 1e-4   # m·kg^0.5: initial modal deflection of a release (the model is linear in it)
RELEASE_CYCLES = 12        # periods recorded per release (at the FE frequency)
MIN_PEAKS_DECREMENT = 3    # below this many positive peaks the Prony fit is used


# --------------------------------------------------------------------------------------------
# Free vibration in MuJoCo
# --------------------------------------------------------------------------------------------

def free_vibration_model(s: Scenario, basis: modal.ModalBasis | None = None):
    """(MjModel, rest qpos, basis): the scenario's compiled model without the plugin instance, gravity off.

    Without the plugin no force couples the modal joints to anything, and with gravity off every
    other body stays exactly at its rest pose: a released modal joint vibrates alone. The modal
    coordinates of the returned rest pose are 0, their equilibrium without the pin reactions (the
    scenario's rest keyframe holds them at the static sag under the sled's weight).
    """
    if basis is None:
        basis = flex.driver_modes(s)
    try:
        built = mdl.build(s, basis)
    except ValueError as e:   # the native plugin refused the modal configuration (e.g. too many modes)
        msg = " ".join(str(e).split())
        if "rocketsled.sled" not in msg:
            raise
        raise InputError("flex.n_modes", basis.n_modes,
                         f"a mode count the native plugin accepts ({msg})") from None
    spec = built.spec
    spec.delete(spec.plugin("sled"))
    spec.option.gravity = [0.0, 0.0, 0.0]
    m = spec.compile()
    qpos0 = built.initial_qpos.copy()
    for j in range(basis.n_modes):
        qpos0[m.joint(f"driver/mode_{j + 1:02d}").qposadr[0]] = 0.0
    return m, qpos0, basis


def _prony(q: np.ndarray, dt: float) -> tuple[float, float]:
    """Natural frequency [Hz] and damping ratio of a free 2nd-order decay q[n+1] = a1 q[n] + a2 q[n-1]."""
    A = np.column_stack([q[1:-1], q[:-2]])
    (a1, a2), *_ = np.linalg.lstsq(A, q[2:], rcond=None)
    z = np.roots([1.0, -a1, -a2]).astype(complex)
    sroots = np.log(z) / dt
    w2 = float(np.real(sroots[0] * sroots[1]))
    w = math.sqrt(max(w2, 0.0))
    zeta = float(-np.real(sroots[0] + sroots[1]) / (2 * w)) if w > 0 else float("nan")
    return w / (2 * math.pi), zeta


def _peaks(q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and values of the positive local maxima, refined by a parabola through 3 samples."""
    i = np.nonzero((q[1:-1] > q[:-2]) & (q[1:-1] >= q[2:]) & (q[1:-1] > 0))[0] + 1
    y0, y1, y2 = q[i - 1], q[i], q[i + 1]
    den = y0 - 2 * y1 + y2
    off = np.where(den != 0, 0.5 * (y0 - y2) / np.where(den != 0, den, 1.0), 0.0)
    return (i + off) * dt, y1 - 0.25 * (y0 - y2) * off


def measure_free_vibration(q, dt: float) -> dict:
    """Natural frequency [Hz], damping ratio and method of a recorded free decay q (samples every dt).

    Oscillating decay: damped frequency from the mean spacing of the zero crossings (linear
    interpolation between samples), decay rate σ from the log decrement of the first and last
    positive peaks (n periods apart: δ = ln(A₀/Aₙ)/n, σ = δ/T_d, ζ = δ/√(4π²+δ²)), natural frequency
    √(ω_d² + σ²)/2π. Fewer than 3 positive peaks: the Prony fit (see module docstring).
    """
    q = np.asarray(q, float).ravel()
    if len(q) < 8 or not np.all(np.isfinite(q)) or not np.any(q):
        raise InputError("flex.free_vibration", f"{len(q)} samples", "a finite, nonzero decay of >= 8 samples")
    tp, ap = _peaks(q, dt)
    sign = np.signbit(q)
    zc = np.nonzero(sign[1:] != sign[:-1])[0]
    if len(tp) >= MIN_PEAKS_DECREMENT and len(zc) >= 4:
        # zero-crossing times by linear interpolation between the samples around each sign change
        tz = (zc + q[zc] / (q[zc] - q[zc + 1])) * dt
        half = (tz[-1] - tz[0]) / (len(tz) - 1)
        Td = 2.0 * half
        n_per = (tp[-1] - tp[0]) / Td
        n = int(round(n_per))
        delta = math.log(ap[0] / ap[-1]) / n
        zeta = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)
        wd = 2 * math.pi / Td
        sigma = delta / Td
        return {"freq_hz": math.sqrt(wd ** 2 + sigma ** 2) / (2 * math.pi), "damping_ratio": zeta,
                "method": "zero crossings + log decrement", "damped_hz": wd / (2 * math.pi)}
    f, zeta = _prony(q, dt)
    return {"freq_hz": f, "damping_ratio": zeta, "method": "Prony fit (overdamped or few cycles)",
            "damped_hz": f * math.sqrt(max(1 - zeta * zeta, 0.0))}


def release(m: mujoco.MjModel, qpos0: np.ndarray, joint: str, duration_s: float,
            amplitude: float = RELEASE_AMPLITUDE) -> tuple[np.ndarray, float]:
    """(q history, max |motion| of every other dof): one joint released from `amplitude` at rest, all else at rest."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    d.qvel[:] = 0.0
    adr = int(m.joint(joint).qposadr[0])
    dof = int(m.joint(joint).dofadr[0])
    d.qpos[adr] += amplitude
    n = max(int(math.ceil(duration_s / m.opt.timestep)), 16)
    q = np.empty(n + 1)
    q[0] = d.qpos[adr] - qpos0[adr]
    for i in range(n):
        mujoco.mj_step(m, d)
        q[i + 1] = d.qpos[adr] - qpos0[adr]
    others = np.delete(np.arange(m.nv), dof)
    dq = np.delete(d.qpos - qpos0, adr)
    # free-joint quaternions change by round-off only; compare positions and all velocities
    moved = max(float(np.abs(dq).max(initial=0.0)), float(np.abs(d.qvel[others]).max(initial=0.0)))
    return q, moved


def _measured(s: Scenario, basis: modal.ModalBasis):
    m, qpos0, basis = free_vibration_model(s, basis)
    out = []
    for j, f_fe in enumerate(basis.freq_hz):
        name = f"driver/mode_{j + 1:02d}"
        q, moved = release(m, qpos0, name, RELEASE_CYCLES / float(f_fe))
        meas = measure_free_vibration(q, m.opt.timestep)
        meas["others_moved"] = moved
        out.append(meas)
    return out


def modes_table(s: Scenario, basis: modal.ModalBasis | None = None, details: bool = False) -> list[dict]:
    """One dict per kept mode: index (1-based), fe_hz, mujoco_hz (measured), damping_ratio (measured), shape.

    `details=True` adds damping_set (the ratio given to MuJoCo), method and others_moved (largest
    motion of any other dof during the release, which must be 0).
    """
    if basis is None:
        basis = flex.driver_modes(s)
    rows = []
    for j, meas in enumerate(_measured(s, basis)):
        row = {"index": j + 1, "fe_hz": float(basis.freq_hz[j]), "mujoco_hz": float(meas["freq_hz"]),
               "damping_ratio": float(meas["damping_ratio"]), "shape": str(basis.shape[j])}
        if details:
            row.update(damping_set=float(basis.damping[j]), method=meas["method"],
                       others_moved=float(meas["others_moved"]))
        rows.append(row)
    return rows


def format_modes_table(rows: list[dict], title: str = "") -> str:
    lines = [title] if title else []
    has_set = all("damping_set" in r for r in rows)
    head = f"{'mode':>4}  {'shape':<17} {'FE [Hz]':>10} {'MuJoCo [Hz]':>12} {'diff [%]':>9} {'zeta':>8}"
    if has_set:
        head += f" {'zeta set':>9}"
    lines.append(head)
    for r in rows:
        diff = 100.0 * (r["mujoco_hz"] - r["fe_hz"]) / r["fe_hz"]
        line = (f"{r['index']:>4}  {r['shape']:<17} {r['fe_hz']:>10.3f} {r['mujoco_hz']:>12.3f} "
                f"{diff:>+9.4f} {r['damping_ratio']:>8.4f}")
        if has_set:
            line += f" {r['damping_set']:>9.4f}"
        lines.append(line)
    lines.append("MuJoCo columns measured by free vibration of each modal joint (plugin removed, gravity off): "
                 "frequency from zero crossings, damping from the log decrement (Prony fit if overdamped).")
    return "\n".join(lines)


def add_modes_parser(subparsers):
    """Add `modes SCENARIO [--json] [--set ...]` to an argparse subparsers object; returns the parser."""
    p = subparsers.add_parser("modes", help="list the driver sled's kept modes: FE and measured MuJoCo frequency, damping")
    p.add_argument("scenario", help="scenario TOML file (models/*.toml)")
    p.add_argument("--json", action="store_true",
                   help='print {"modes": [{"index", "fe_hz", "mujoco_hz", "damping_ratio", "shape"}, ...]}')
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a scenario value (TOML syntax, units in strings: flex.n_modes=12); repeatable")
    p.set_defaults(func=cmd_modes)
    return p


def cmd_modes(args) -> int:
    from rocketsled_mb import scenario
    s = scenario.load(args.scenario, list(getattr(args, "set", None) or []))
    basis = flex.driver_modes(s)
    if getattr(args, "json", False):
        rows = modes_table(s, basis)
        print(json.dumps({"modes": rows}))
        return 0
    rows = modes_table(s, basis, details=True)
    title = (f"{s.name}: driver sled, {basis.n_modes} {basis.method} modes"
             + ("" if s.flex.enabled else " (flex.enabled = false in this scenario: the run uses a rigid sled)"))
    print(format_modes_table(rows, title))
    return 0


# --------------------------------------------------------------------------------------------
# Loads on the driver sled and the per-run outputs
# --------------------------------------------------------------------------------------------

def _driver_rotation(sim, result) -> np.ndarray:
    from rocketsled_mb.simulate import quat_to_mat
    qa = sim.free_adr["driver"][0]
    return quat_to_mat(result.raw["qpos"][:, qa + 3:qa + 7])


def driver_loads(sim, result) -> tuple[dict, np.ndarray]:
    """Forces ON the driver sled at its FE nodes, sled axes [N], (T, 3) each, and the export acceleration (T, 3).

    Pins (node pin_XX of each driver slipper): the slipper spring reaction along the sled's z
    (−`driver/slider_XX.spring`: the channel is the force on the slipper), plus the friction and the
    planar guide's lateral force, which the channels give on the slipper along world x and y and
    which the pin transmits unchanged to the sled (slipper inertia neglected, as in the plugin).
    In 'gap' guidance the rail-side contact's lateral force is not in the channels (only its
    magnitude) and is left out. Thrust (node thrust): `loads.thrust` along thrust.axis. Dampers
    (damper_l/r): `loads.damper_*` pushing the driver back (−x world). Drag (cop):
    `loads.drag_driver` against the driver's motion.
    Acceleration: the rigid acceleration of the FE centre of mass in sled axes minus gravity
    (ANSYS ACEL convention, so +g on z at rest): by mean axes the modes do not move the centre of mass.
    """
    s = sim.scenario
    ch = result.channels
    R = _driver_rotation(sim, result)
    T = len(result.time)

    def to_sled(fw):
        return np.einsum("nji,nj->ni", R, fw)

    def world(x=None, y=None):
        f = np.zeros((T, 3))
        if x is not None:
            f[:, 0] = x
        if y is not None:
            f[:, 1] = y
        return f

    out = {}
    for c in mdl.CORNERS:
        base = f"driver/slider_{c}"
        f = to_sled(world(ch[f"{base}.friction"].data, ch[f"{base}.guide_lateral"].data))
        f[:, 2] += -ch[f"{base}.spring"].data
        out[f"pin_{c}"] = f
    axis = np.asarray(s.thrust.axis, float)
    axis = axis / np.linalg.norm(axis)
    out["thrust"] = ch["loads.thrust"].data[:, None] * axis[None, :]
    for side in ("l", "r"):
        out[f"damper_{side}"] = to_sled(world(-ch[f"loads.damper_{side}"].data))
    v = ch["driver.speed"].data
    out["cop"] = to_sled(world(-np.sign(v) * ch["loads.drag_driver"].data))

    basis = sim.built.modal
    qacc, qvel = result.raw["qacc"], result.raw["qvel"]
    va = sim.free_adr["driver"][1]
    r = np.asarray(basis.com_m, float)
    w, al = qvel[:, va + 3:va + 6], qacc[:, va + 3:va + 6]   # local frame (MuJoCo free joint)
    a = np.einsum("nji,nj->ni", R, qacc[:, va:va + 3]) + np.cross(al, r) + np.cross(w, np.cross(w, r))
    g_world = np.array([0.0, 0.0, -s.environment.gravity])
    accel = a - np.einsum("nji,j->ni", R, g_world)
    return out, accel


def _nice_scale(x: float) -> float:
    """Round up to 1, 2 or 5 × 10^k."""
    if not x > 0 or not math.isfinite(x):
        return 1.0
    e = math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10 ** e >= x * (1 - 1e-12):
            return m * 10 ** e
    return 10.0 ** (e + 1)


def write_flex_outputs(sim, result, out_dir, k: int = 4, *, min_separation_s: float | None = None,
                       scale: float | None = None, display_fraction: float = 0.05) -> dict:
    """Deformed meshes and loads of the driver sled at the k instants of largest strain energy.

    The instants (modal.top_energy_instants on the `driver.mode_NN` channels, at least
    `min_separation_s` apart: 0.05 s, or duration/(2k) for shorter runs) get a PLY and a GLB of
    the deformed frame, one PNG of all (deflection × `scale`, by default the 1-2-5 number that
    draws the largest deflection at `display_fraction` of the sled's size; the PNG title states it),
    and the loads (driver_loads) as CSV + one APDL file each (modal.write_load_export).
    Returns {'instants_s', 'indices', 'strain_energy_j', 'scale', 'ply', 'glb', 'png', 'csv',
    'apdl', 'summary'}: plain JSON types, paths as str (the run summary embeds this dict). The
    summary file (flex_instants.json) adds per instant the modal coordinates, the nodal forces, their
    resultant, ACEL and the imbalance ΣF − M_FE·ACEL: the driver's pins and slippers (in MuJoCo, not
    in the FE) are accelerated through the pin nodes, and the pin loads, like the plugin's modal
    coupling, leave their inertia out, so the x imbalance is about their share of the mass; ANSYS'
    inertia relief (IRLF) absorbs it.
    """
    basis = sim.built.modal
    if basis is None:
        raise InputError("flex.enabled", False, "a flexible driver sled (flex.enabled = true) for flex outputs")
    names = [f"driver.mode_{j + 1:02d}" for j in range(basis.n_modes)]
    missing = [n for n in names if n not in result.channels]
    if missing:
        raise InputError("result.channels", missing[0], "the modal channels driver.mode_NN of a flexible run")
    t = np.asarray(result.time, float)
    if len(t) < 1:
        raise InputError("result.time", "0 samples", "a run with at least one sample")
    q = np.column_stack([result.channels[n].data for n in names])
    if min_separation_s is None:
        span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        min_separation_s = min(0.05, span / (2 * k)) if span > 0 else 0.0
    idx = modal.top_energy_instants(t, q, k=k, min_separation_s=min_separation_s, basis=basis)
    times = t[idx]
    energy = modal.strain_energy(basis, q[idx])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    if scale is None:
        dpn = basis.fe.dof_per_node
        umax = max(float(np.abs((basis.phi @ q[i]).reshape(-1, dpn)[:, :3]).max()) for i in idx)
        extent = float(np.ptp(basis.fe.nodes, axis=0).max())
        scale = _nice_scale(display_fraction * extent / umax) if umax > 0 else 1.0
    paths = modal.write_deformed_meshes(basis, [q[i] for i in idx], times, out, scale)
    ply, png = paths[:-1], paths[-1]
    glb = []
    try:
        import trimesh
        for p in ply:
            g = p.with_suffix(".glb")
            trimesh.load(p, force="mesh").export(g)
            glb.append(g)
    except Exception as e:  # GLB is a convenience copy of the PLY; the PLY stays the output
        glb = []
        glb_error = str(e)
    else:
        glb_error = None

    forces, accel = driver_loads(sim, result)
    exp = modal.write_load_export(basis, times, {n: f[idx] for n, f in forces.items()}, accel[idx], out)
    summary = {
        "scale": scale,
        "deflection_note": f"deformed shapes drawn with the deflection multiplied by {scale:g}",
        "instants": [
            {"time_s": float(t[i]), "strain_energy_j": float(e),
             "modal_coordinates": [float(x) for x in q[i]],
             "nodal_forces_n": {n: [float(x) for x in f[i]] for n, f in forces.items()},
             "resultant_n": [float(x) for x in sum(f[i] for f in forces.values())],
             "accel_mps2": [float(x) for x in accel[i]],
             "imbalance_n": [float(x) for x in sum(f[i] for f in forces.values()) - basis.total_mass_kg * accel[i]]}
            for i, e in zip(idx, energy)],
        "frame": "sled axes; forces ON the driver sled; accel = rigid acceleration of the FE centre of mass "
                 "minus gravity (ANSYS ACEL)",
    }
    if glb_error:
        summary["glb_error"] = glb_error
    sp = out / "flex_instants.json"
    sp.write_text(json.dumps(summary, indent=2) + "\n")
    return {"instants_s": [float(x) for x in times], "indices": [int(i) for i in idx],
            "strain_energy_j": [float(e) for e in energy], "scale": float(scale),
            "ply": [str(p) for p in ply], "glb": [str(p) for p in glb], "png": str(png), "csv": str(exp["csv"]),
            "apdl": [str(p) for p in exp["apdl"]], "summary": str(sp)}
