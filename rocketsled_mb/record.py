"""Rerun recordings of a run (`recording.rrd`), replay, and an offscreen PNG snapshot.

`write_recording(result, sim, path)` writes one `.rrd` file headless (no socket, no viewer): every
row is on the `sim_time` timeline (a duration, ns), time-varying data is sent in bulk with
`send_columns` (one chunk per entity), and a default blueprint travels in the file so that opening
it shows the 3D view beside the acceleration and contact plots.

Frames and precision
--------------------
The sled travels hundreds of metres while the interesting motion is sub-millimetre; rerun stores
positions and transforms as float32 (ulp 3e-5 m at 300 m). So the 3D scene is logged in a frame
that follows the driver sled: `world` is the *follow frame*, whose origin is the track point under
the driver sled's frame origin at each sample (x_follow = world x - driver.x(t); y, z unchanged).

* Sleds: every body's pose is computed in float64 (MuJoCo kinematics on the sampled qpos), the
  driver's x is subtracted in float64, and only then cast: near-origin values, full float32 precision.
* Track: rails and sleepers are static geometry in track (world) coordinates under `world/track`,
  whose one time-varying transform is the translation (-driver.x(t), 0, 0). Only the x of the
  track carries the float32 rounding of a few hundred metres (< 3e-5 m along the rail, invisible),
  the vertical coordinates stay small and exact.
* The camera (blueprint) looks at the follow frame's origin, so the sleds stay in view and the
  rails scroll past.

Exaggeration (stated in entity names and in the TextDocument `notes/scene`)
---------------------------------------------------------------------------
Vertical deviations from the rest configuration are multiplied by `exaggerate_track` (default
200) for the whole scene alike: a point whose rest height is z0 is drawn at z0 + f·(z - z0). The
rail top is drawn at f·r(x) (r = vertical irregularity, rest height 0); a rigid body with pose
(p, R) and rest pose (p0, R0) gets the affine display transform with translation
(p_x - x_driver, p_y, p0_z + f·(p_z - p0_z)) and matrix R with its third row replaced by
f·R[2] - (f-1)·R0[2] (exact for every point of the body, not a small-angle approximation). So the
slippers ride the exaggerated rail as they ride the true one; heave, pitch, roll and the slipper
travel are exaggerated by the same factor, lateral and longitudinal coordinates are true.
Rail/sleeper names carry the factor: `world/track/rails_zx200`, `world/track/sleepers_zx200`.

The flexible driver sled's FE mesh (when `sim.built.modal` is a ModalBasis) is drawn as line
strips of its elements, nodes at the driver's display pose plus `exaggerate_modes` × the modal
deflection rotated into the world (the modal deflection is *not* also multiplied by the track
factor): `world/sleds/driver/fe_modes_x100`. FE nodes are taken to be in the driver body frame.

Contact forces: one arrow per shoe-edge site (`<sled>/slider_<c>/rear|front`) and kind (top, hook,
side) wherever that point's normal force is > 0 (the plugin's per-point outputs), starting at the
site's display position, length force × `force_scale` (default 1e-5 m/N: 1 m per 100 kN,
`world/contacts/forces_100kN_per_m`), along +z (top: the rail head pushes the shoe up), -z (hook:
the rail-head underside pulls it down) or ±y (side: away from the rail the shoe presses on).
Arrows carry class ids (slot = slider·6 + kind·2 + point) resolved by an AnnotationContext into
colours (top green, hook red, side blue) and labels; a sample without contact is an empty batch.

The 3D scene is sampled at `scene_rate` (default 2 kHz, every k-th output sample; None: every
sample); the time series under `plots/` hold every output sample.

Time series (units in the series names and the paths)
----------------------------------------------------
plots/accel/<name>/<axis>/raw|cfc60       [g]   (SAE J211 CFC60 by signals.cfc_filter)
plots/speed/<sled>                       [m/s]
plots/position/<sled>                    [m]
plots/contact/normal_force_N/<sled>/slider_<c>    top, hook, side [N]
plots/contact/penetration_m/<sled>/slider_<c>     [m]
plots/contact/gap_m/<sled>/slider_<c>             top, hook, side [m]
plots/loads/thrust_N, plots/loads/drag_N (driver, product), plots/loads/coupling_N (dampers, stop)
plots/modes/mode_NN                      [m*kg^0.5]   (only with a flexible driver sled)

Snapshot: `render_snapshot` renders with MuJoCo's own renderer offscreen. Headless it creates an
EGL context itself (mujoco.egl; the MUJOCO_GL variable is read when mujoco is imported, too late
to set here), then tries OSMesa, then falls back to matplotlib drawing the geom meshes.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from rocketsled_mb import model as mdl, signals
from rocketsled_mb.errors import InputError

RECORDING_NAME = "recording.rrd"
TIMELINE = "sim_time"
DEFAULT_TRACK_EXAGGERATION = 200.0
DEFAULT_MODE_EXAGGERATION = 100.0
DEFAULT_FORCE_SCALE = 1e-5          # m of arrow per N: 1 m per 100 kN
SNAPSHOT_FORCE_SCALE = 5e-5        # m per N in the PNG: 1 m per 20 kN (arrows under the decks need length)
DEFAULT_SCENE_RATE = 2000.0         # Hz of the 3D scene (the plots keep every output sample)
MARGIN_BEHIND_M = 5.0               # track drawn behind the driver's rear and ahead of the product's front
MARGIN_AHEAD_M = 10.0
RAIL_STATION_M = 0.1                # longitudinal spacing of the drawn rail stations (>= profile grid)
SLEEPER_WIDTH_M = 0.25              # drawing only (the model has no sleepers)
SLEEPER_DEPTH_M = 0.18
SLEEPER_OVERHANG_M = 0.35           # beyond each rail
KINDS = ("top", "hook", "side")
POINTS = ("rear", "front")
KIND_COLORS = {"top": (40, 190, 60, 255), "hook": (220, 40, 40, 255), "side": (50, 110, 230, 255)}
CFC_PLOT = 60


def _fmt_factor(f: float) -> str:
    return f"{f:g}".replace(".", "p").replace("-", "m").replace("+", "")


def _ns(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t, float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def slider_names() -> list[str]:
    return [f"{sl}/slider_{c}" for sl in mdl.SLEDS for c in mdl.CORNERS]


def contact_slot(slider_index: int, kind: str, point: str) -> int:
    """Class id of one arrow slot: slider·6 + kind·2 + point (kinds top, hook, side; points rear, front)."""
    return slider_index * 6 + KINDS.index(kind) * 2 + POINTS.index(point)


def entity_names(exaggerate_track=DEFAULT_TRACK_EXAGGERATION, exaggerate_modes=DEFAULT_MODE_EXAGGERATION,
                 force_scale=DEFAULT_FORCE_SCALE) -> dict[str, str]:
    """Entity paths of the 3D scene whose names carry a stated factor."""
    ft, fm = _fmt_factor(exaggerate_track), _fmt_factor(exaggerate_modes)
    return {
        "rails": f"world/track/rails_zx{ft}",
        "sleepers": f"world/track/sleepers_zx{ft}",
        "contacts": f"world/contacts/forces_{_fmt_factor(1.0 / force_scale / 1e3)}kN_per_m",
        "fe": f"world/sleds/driver/fe_modes_x{fm}",
        "notes": "notes/scene",
    }


# ------------------------------------------------------------------------------------------------
# geometry
# ------------------------------------------------------------------------------------------------

def _geom_mesh(m: mujoco.MjModel, gid: int):
    """trimesh of a box/cylinder geom, in its body's frame (from the compiled model's sizes)."""
    import trimesh
    size = m.geom_size[gid]
    gtype = m.geom_type[gid]
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2.0 * size[:3])
    elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=float(size[0]), height=2.0 * float(size[1]), sections=32)
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=float(size[0]))
    elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(radius=float(size[0]), height=2.0 * float(size[1]))
    else:
        return None
    T = np.eye(4)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, m.geom_quat[gid])
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = m.geom_pos[gid]
    mesh.apply_transform(T)
    mesh.unmerge_vertices()   # flat shading: every face its own vertices and normal
    return mesh


def _sled_bodies(m: mujoco.MjModel) -> list[tuple[int, str, str]]:
    """(body id, MuJoCo name, entity path) of every sled body (the modal bodies excluded)."""
    out = []
    for b in range(1, m.nbody):
        name = m.body(b).name
        sled = name.split("/")[0]
        if sled not in mdl.SLEDS or name.startswith("driver/mode_"):
            continue
        short = "frame" if name == sled else name.split("/", 1)[1].replace("/", "_")
        out.append((b, name, f"world/sleds/{sled}/{short}"))
    return out


class _Kinematics:
    """World poses of bodies and sites at the given samples (float64), from the sampled qpos."""

    def __init__(self, sim, qpos: np.ndarray, body_ids, site_ids):
        m = sim.model
        d = mujoco.MjData(m)
        n = len(qpos)
        self.xpos = np.empty((n, len(body_ids), 3))
        self.xmat = np.empty((n, len(body_ids), 3, 3))
        self.site = np.empty((n, len(site_ids), 3))
        for i in range(n):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            self.xpos[i] = d.xpos[body_ids]
            self.xmat[i] = d.xmat[body_ids].reshape(-1, 3, 3)
            self.site[i] = d.site_xpos[site_ids]
        d.qpos[:] = sim.built.initial_qpos
        mujoco.mj_kinematics(m, d)
        self.xpos0 = d.xpos[body_ids].copy()
        self.xmat0 = d.xmat[body_ids].reshape(-1, 3, 3).copy()


def display_transforms(xpos, xmat, xpos0, xmat0, x_follow, factor):
    """Affine display transforms (translation (n,b,3), matrix (n,b,3,3)) of bodies: see module doc."""
    t = np.array(xpos, float, copy=True)
    t[..., 0] -= x_follow[:, None]
    t[..., 2] = xpos0[None, :, 2] + factor * (xpos[..., 2] - xpos0[None, :, 2])
    M = np.array(xmat, float, copy=True)
    M[..., 2, :] = factor * xmat[..., 2, :] - (factor - 1.0) * xmat0[None, :, 2, :]
    return t, M


def _track_meshes(s, profile, x_lo: float, x_hi: float, factor: float):
    """(rails, sleepers) trimesh meshes in track coordinates, vertical irregularity × factor."""
    import trimesh
    tr = s.track
    x_lo = max(x_lo, profile.x0)
    x_hi = min(x_hi, profile.x0 + profile.length)
    n = max(2, int(math.ceil((x_hi - x_lo) / max(RAIL_STATION_M, profile.dx))) + 1)
    xs = np.linspace(x_lo, x_hi, n)
    half, w, h = 0.5 * tr.gauge, tr.rail_head_width, tr.rail_head_height
    rails = []
    for rail, yc in (("left", half), ("right", -half)):
        z, _ = profile.evaluate(rail, "z", xs)
        y, _ = profile.evaluate(rail, "y", xs)
        zt = factor * z
        # 4 corners per station: top-left, top-right, bottom-right, bottom-left (left = +y)
        ring = np.stack([
            np.stack([xs, yc + y + 0.5 * w, zt], -1), np.stack([xs, yc + y - 0.5 * w, zt], -1),
            np.stack([xs, yc + y - 0.5 * w, zt - h], -1), np.stack([xs, yc + y + 0.5 * w, zt - h], -1),
        ], 1)  # (n, 4, 3)
        v = ring.reshape(-1, 3)
        faces = []
        for a in range(4):
            b = (a + 1) % 4
            i0 = np.arange(n - 1) * 4
            faces.append(np.stack([i0 + a, i0 + 4 + b, i0 + 4 + a], -1))   # wound so normals point outwards
            faces.append(np.stack([i0 + a, i0 + b, i0 + 4 + b], -1))
        mesh = trimesh.Trimesh(v, np.concatenate(faces), process=False)
        mesh.unmerge_vertices()
        rails.append(mesh)
    rail_mesh = trimesh.util.concatenate(rails)
    sp = tr.sleeper_spacing
    sleeper_mesh = None
    xj = np.arange(math.ceil(x_lo / sp), math.floor(x_hi / sp) + 1) * sp if sp > 0 else np.empty(0)
    if xj.size:
        # one box per sleeper from trimesh's unit-box topology (outward winding kept): corners at
        # x ± width/2, y = ±(gauge/2 + overhang), top under each rail's exaggerated bottom
        unit = trimesh.creation.box(extents=[2.0, 2.0, 2.0])
        sgn = np.sign(unit.vertices)                                          # (8, 3) of ±1
        zl, _ = profile.evaluate("left", "z", xj)
        zr, _ = profile.evaluate("right", "z", xj)
        ztop = np.where(sgn[None, :, 1] > 0, factor * zl[:, None], factor * zr[:, None]) - h
        v = np.empty((xj.size, 8, 3))
        v[..., 0] = xj[:, None] + 0.5 * SLEEPER_WIDTH_M * sgn[None, :, 0]
        v[..., 1] = (half + SLEEPER_OVERHANG_M) * sgn[None, :, 1]
        v[..., 2] = ztop - np.where(sgn[None, :, 2] > 0, 0.0, SLEEPER_DEPTH_M)
        faces = (unit.faces[None] + 8 * np.arange(xj.size)[:, None, None]).reshape(-1, 3)
        sleeper_mesh = trimesh.Trimesh(v.reshape(-1, 3), faces, process=False)
        sleeper_mesh.unmerge_vertices()
    return rail_mesh, sleeper_mesh, xs


def _mesh3d(rr, mesh, rgba):
    return rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                     triangle_indices=np.asarray(mesh.faces, np.uint32),
                     vertex_normals=np.asarray(mesh.vertex_normals, np.float32),
                     albedo_factor=[int(round(255 * c)) for c in rgba] if max(rgba) <= 1.0 else list(rgba))


# ------------------------------------------------------------------------------------------------
# contacts and FE
# ------------------------------------------------------------------------------------------------

def contact_arrows(sim, result, idx, site_pos, site_display, force_scale):
    """Arrows of the scene samples idx: (lengths (n,), origins (N,3), vectors (N,3), class ids (N,)).

    site_pos (n, 16, 3) world positions and site_display (n, 16, 3) display positions of the shoe
    edges in slider order × (rear, front).
    """
    ch = result.channels
    prof = sim.built.profile
    half = 0.5 * sim.scenario.track.gauge
    n = len(idx)
    names = slider_names()
    slots = len(names) * 6
    force = np.zeros((n, slots))
    vec_dir = np.zeros((n, slots, 3))
    origin = np.zeros((n, slots, 3))
    for si, name in enumerate(names):
        rail, yc = ("left", half) if name[-2] == "l" else ("right", -half)
        for pi, pt in enumerate(POINTS):
            k = si * 2 + pi
            for kind in KINDS:
                slot = contact_slot(si, kind, pt)
                force[:, slot] = ch[f"{name}.{kind}_{pt}"].data[idx]
                origin[:, slot] = site_display[:, k]
                if kind == "top":
                    vec_dir[:, slot, 2] = 1.0
                elif kind == "hook":
                    vec_dir[:, slot, 2] = -1.0
                else:
                    xs = np.clip(site_pos[:, k, 0], prof.x0, prof.x0 + prof.length)   # a partial run may end off the table
                    yr, _ = prof.evaluate(rail, "y", xs)
                    e = site_pos[:, k, 1] - (yc + yr)
                    vec_dir[:, slot, 1] = -np.sign(e)
    mask = force > 0
    lengths = mask.sum(axis=1)
    vectors = (vec_dir * (force * force_scale)[..., None])[mask]
    cls = np.broadcast_to(np.arange(slots), (n, slots))[mask]
    return lengths, origin[mask], vectors, cls


def _modal_q(result, n_modes: int) -> np.ndarray:
    cols = []
    for j in range(n_modes):
        name = f"driver.mode_{j + 1:02d}"
        if name not in result.channels:
            raise InputError("recording.modal", name, f"the channels driver.mode_01..{n_modes:02d} of a flexible run")
        cols.append(result.channels[name].data)
    return np.stack(cols, axis=1) if cols else np.zeros((len(result.time), 0))


def fe_display_nodes(basis, q, t_driver, M_driver, R_driver, mode_factor):
    """(n, nodes, 3) display positions of the FE nodes: driver display pose + factor × R·(Φq)."""
    nodes = np.asarray(basis.fe.nodes, float)
    phi = np.asarray(basis.phi, float)
    dof = phi.shape[0] // nodes.shape[0]
    u = (q @ phi.T).reshape(len(q), nodes.shape[0], dof)[..., :3]           # sled axes
    base = t_driver[:, None, :] + np.einsum("nij,kj->nki", M_driver, nodes)
    return base + mode_factor * np.einsum("nij,nkj->nki", R_driver, u)


# ------------------------------------------------------------------------------------------------
# the recording
# ------------------------------------------------------------------------------------------------

def default_blueprint(s, names: dict[str, str]):
    import rerun.blueprint as rrb
    ref = s.reference_accelerometer
    accel_tabs = [rrb.TimeSeriesView(name=f"accel {a.name} [g]", origin=f"plots/accel/{a.name}")
                  for a in s.accelerometers]
    accel_tabs.sort(key=lambda v: 0 if v.name == f"accel {ref} [g]" else 1)
    contact_tabs = [
        rrb.TimeSeriesView(name="slipper normal force [N]", origin="plots/contact/normal_force_N"),
        rrb.TimeSeriesView(name="penetration [m]", origin="plots/contact/penetration_m"),
        rrb.TimeSeriesView(name="gap [m]", origin="plots/contact/gap_m"),
        rrb.TimeSeriesView(name="thrust, drag, coupling [N]", origin="plots/loads"),
        rrb.TimeSeriesView(name="speed [m/s]", origin="plots/speed"),
        rrb.TimeSeriesView(name="position [m]", origin="plots/position"),
    ]
    view3d = rrb.Spatial3DView(
        name=f"sleds on the rails (z deviations x{exaggerated_label(names)}, follows the driver)",
        origin="world",
        eye_controls=rrb.EyeControls3D(position=[-3.0, -9.0, 3.0], look_target=[2.8, 0.0, 0.3], eye_up=[0, 0, 1]),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(view3d, rrb.TextDocumentView(name="scene notes", origin=names["notes"]), row_shares=[4, 1]),
            rrb.Vertical(rrb.Tabs(*accel_tabs), rrb.Tabs(*contact_tabs)),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def exaggerated_label(names: dict[str, str]) -> str:
    return names["rails"].rsplit("_zx", 1)[1]


def _notes(s, names, exaggerate_track, exaggerate_modes, force_scale, every, fs, modal) -> str:
    return "\n".join([
        f"# {s.name}: rerun recording",
        "",
        f"* Timeline `{TIMELINE}`: simulated time. Plots: every output sample ({fs:g} Hz). "
        f"3D scene: every {every} sample(s) ({fs / every:g} Hz).",
        "* `world` follows the driver sled: x is track position minus driver.x(t); the track "
        "(`world/track`) moves by -driver.x(t) under it.",
        f"* **Vertical deviations from rest are exaggerated x{exaggerate_track:g}** for rails, sleepers, "
        "sleds, pins and slippers alike (rest height z0 drawn at z0 + f (z - z0)); x and y are true.",
        f"* Contact force arrows (`{names['contacts']}`): {1.0 / force_scale / 1e3:g} kN per metre of arrow, at "
        "the shoe-edge sites; green = top (rail head pushes up), red = hook (rail-head underside), blue = side. "
        "Drawn only where that point's normal force is > 0.",
        (f"* FE mesh of the flexible driver sled (`{names['fe']}`): modal deflection x{exaggerate_modes:g} "
         "(on top of the driver's display pose)." if modal else "* Driver sled rigid (no modal basis): no FE mesh."),
        "* Sleepers are drawing only (the contact law sees the rail profile, not sleepers).",
    ])


def write_recording(result, sim, path, exaggerate_track: float = DEFAULT_TRACK_EXAGGERATION,
                    exaggerate_modes: float = DEFAULT_MODE_EXAGGERATION, force_scale: float = DEFAULT_FORCE_SCALE,
                    scene_rate: float | None = DEFAULT_SCENE_RATE, app_id: str = "rocketsled_mb") -> dict:
    """Write the run as a rerun recording (.rrd) headless; returns {"path", "bytes", "seconds", ...}.

    result: RunResult of sim.run(); sim: the Simulation that made it (model, profile, modal basis).
    seconds is the wall time spent here, to compare with result.wall_s. See the module docstring.
    """
    import rerun as rr

    t_start = time.perf_counter()
    for field, v in (("exaggerate_track", exaggerate_track), ("exaggerate_modes", exaggerate_modes),
                     ("force_scale", force_scale)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"recording.{field}", v, "a positive finite number")
    s = sim.scenario
    m = sim.model
    ch = result.channels
    n = len(result.time)
    if n == 0:
        raise InputError("recording.result", "0 samples", "a run with at least one output sample")
    fs = s.run.output_rate
    every = 1 if scene_rate is None else max(1, int(round(fs / float(scene_rate))))
    idx = np.arange(0, n, every)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    names = entity_names(exaggerate_track, exaggerate_modes, force_scale)
    basis = sim.built.modal
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")

    rec = rr.RecordingStream(app_id)
    rec.save(tmp, default_blueprint=default_blueprint(s, names))
    t_all = rr.TimeColumn(TIMELINE, duration=_ns(result.time))
    t_scene = rr.TimeColumn(TIMELINE, duration=_ns(result.time[idx]))

    # ---------------- static scene ----------------
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(names["notes"], rr.TextDocument(
        _notes(s, names, exaggerate_track, exaggerate_modes, force_scale, every, fs, basis is not None),
        media_type=rr.MediaType.MARKDOWN), static=True)
    xd = ch["driver.x"].data
    xp = ch["product.x"].data
    x_lo = float(min(xd.min() + s.driver.x_back, xp.min() + s.product.x_back)) - MARGIN_BEHIND_M
    x_hi = float(max(xd.max() + s.driver.x_front, xp.max() + s.product.x_front)) + MARGIN_AHEAD_M
    rails, sleepers, _ = _track_meshes(s, sim.built.profile, x_lo, x_hi, exaggerate_track)
    rec.log(names["rails"], _mesh3d(rr, rails, (0.62, 0.62, 0.68, 1.0)), static=True)
    if sleepers is not None:
        rec.log(names["sleepers"], _mesh3d(rr, sleepers, (0.45, 0.36, 0.28, 1.0)), static=True)
    rec.send_columns("world/track", indexes=[t_scene],
                     columns=rr.Transform3D.columns(translation=np.stack(
                         [-xd[idx], np.zeros(len(idx)), np.zeros(len(idx))], -1).astype(np.float32)))

    bodies = _sled_bodies(m)
    body_ids = [b for b, _, _ in bodies]
    for b, _, ent in bodies:
        for g in np.flatnonzero(m.geom_bodyid == b):
            mesh = _geom_mesh(m, int(g))
            if mesh is not None:
                gname = m.geom(int(g)).name.split("/", 1)[-1] or f"geom{g}"
                rec.log(f"{ent}/{gname}", _mesh3d(rr, mesh, tuple(m.geom_rgba[g])), static=True)

    # ---------------- poses ----------------
    sliders = slider_names()
    site_names = [f"{sl}/{pt}" for sl in sliders for pt in POINTS]
    site_ids = [m.site(nm).id for nm in site_names]
    kin = _Kinematics(sim, result.raw["qpos"][idx], body_ids, site_ids)
    tr, M = display_transforms(kin.xpos, kin.xmat, kin.xpos0, kin.xmat0, xd[idx], exaggerate_track)
    import pyarrow as pa
    mat_type = rr.components.TransformMat3x3Batch._ARROW_DATATYPE
    for j, (_, _, ent) in enumerate(bodies):
        flat = np.ascontiguousarray(np.transpose(M[:, j], (0, 2, 1)), dtype=np.float32).reshape(-1)  # column-major
        mats = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 9).cast(mat_type)
        rec.send_columns(ent, indexes=[t_scene],
                         columns=rr.Transform3D.columns(translation=tr[:, j].astype(np.float32), mat3x3=mats))

    # ---------------- contact arrows ----------------
    slider_body = {nm: body_ids.index(m.body(nm).id) for nm in sliders}
    site_local = m.site_pos[site_ids]                                          # in the slider body frame
    site_disp = np.empty((len(idx), len(site_ids), 3))
    for k, nm in enumerate(site_names):
        j = slider_body[nm.rsplit("/", 1)[0]]
        site_disp[:, k] = tr[:, j] + M[:, j] @ site_local[k]
    lengths, origins, vectors, cls = contact_arrows(sim, result, idx, kin.site, site_disp, force_scale)
    ann = [rr.AnnotationInfo(id=contact_slot(si, kind, pt), label=f"{nm} {kind} {pt}", color=KIND_COLORS[kind])
           for si, nm in enumerate(sliders) for kind in KINDS for pt in POINTS]
    rec.log("world/contacts", rr.AnnotationContext(ann), static=True)
    rec.log(names["contacts"], rr.Arrows3D.from_fields(radii=0.012, show_labels=False), static=True)
    rec.send_columns(names["contacts"], indexes=[t_scene],
                     columns=rr.Arrows3D.columns(origins=origins.astype(np.float32), vectors=vectors.astype(np.float32),
                                                 class_ids=cls.astype(np.uint16)).partition(lengths=lengths))

    # ---------------- flexible driver sled ----------------
    n_modes = 0
    if basis is not None:
        n_modes = int(np.asarray(basis.phi).shape[1])
        q = _modal_q(result, n_modes)
        j = body_ids.index(m.body("driver").id)
        nodes = fe_display_nodes(basis, q[idx], tr[:, j], M[:, j], kin.xmat[:, j], exaggerate_modes)
        el = np.asarray(basis.fe.elements, int).reshape(-1, 2)
        if len(el):
            pts = nodes[:, el.reshape(-1)].astype(np.float32)                   # (n, 2e, 3)
            n_strips = len(idx) * len(el)
            strip_type = rr.components.LineStrip3DBatch._ARROW_DATATYPE
            inner = pa.FixedSizeListArray.from_arrays(pa.array(pts.reshape(-1), pa.float32()), 3)
            strips = pa.ListArray.from_arrays(pa.array(np.arange(0, 2 * n_strips + 1, 2, dtype=np.int32)), inner)
            strips = strips.cast(strip_type)
            rec.log(names["fe"], rr.LineStrips3D.from_fields(colors=[255, 140, 0], radii=0.006), static=True)
            rec.send_columns(names["fe"], indexes=[t_scene],
                             columns=rr.LineStrips3D.columns(strips=strips).partition(lengths=np.full(len(idx), len(el))))

    # ---------------- time series ----------------
    def series(path_, labels, data, colors=None):
        data = np.asarray(data, float)
        rec.log(path_, rr.SeriesLines(names=labels, colors=colors), static=True)
        rec.send_columns(path_, indexes=[t_all], columns=rr.Scalars.columns(scalars=data))

    n_series = 0
    for a in s.accelerometers:
        for axis in ("longitudinal", "lateral", "vertical"):
            c = ch[f"accel.{a.name}.{axis}"]
            series(f"plots/accel/{a.name}/{axis}/raw", [f"{a.name} {axis} raw [{c.unit}]"], c.data, [[150, 150, 150]])
            n_series += 1
            if n >= 2 and fs >= signals.CFC_MIN_FS_RATIO * CFC_PLOT:
                f = signals.cfc_filter(c.data, fs=fs, cfc=CFC_PLOT)
                series(f"plots/accel/{a.name}/{axis}/cfc{CFC_PLOT}", [f"{a.name} {axis} CFC{CFC_PLOT} [{c.unit}]"], f,
                       [[230, 120, 20]])
                n_series += 1
    for sled in mdl.SLEDS:
        series(f"plots/speed/{sled}", [f"{sled} speed [m/s]"], ch[f"{sled}.speed"].data)
        series(f"plots/position/{sled}", [f"{sled} x [m]"], ch[f"{sled}.x"].data)
        n_series += 2
    kind_rgb = [list(KIND_COLORS[k][:3]) for k in KINDS]
    for nm in sliders:
        series(f"plots/contact/normal_force_N/{nm}", [f"{nm} {k} [N]" for k in KINDS],
               np.stack([ch[f"{nm}.normal_{k}"].data for k in KINDS], -1), kind_rgb)
        series(f"plots/contact/penetration_m/{nm}", [f"{nm} penetration [m]"], ch[f"{nm}.penetration"].data)
        series(f"plots/contact/gap_m/{nm}", [f"{nm} gap {k} [m]" for k in KINDS],
               np.stack([ch[f"{nm}.gap_{k}"].data for k in KINDS], -1), kind_rgb)
        n_series += 7
    series("plots/loads/thrust_N", ["thrust [N]"], ch["loads.thrust"].data, [[200, 30, 30]])
    series("plots/loads/drag_N", ["drag driver [N]", "drag product [N]"],
           np.stack([ch["loads.drag_driver"].data, ch["loads.drag_product"].data], -1))
    series("plots/loads/coupling_N", ["damper left [N]", "damper right [N]", "stop [N]"],
           np.stack([ch["loads.damper_l"].data, ch["loads.damper_r"].data, ch["loads.stop"].data], -1))
    n_series += 6
    for jm in range(n_modes):
        c = ch[f"driver.mode_{jm + 1:02d}"]
        series(f"plots/modes/mode_{jm + 1:02d}", [f"driver mode {jm + 1:02d} [{c.unit}]"], c.data)
        n_series += 1

    rec.flush()
    rec.disconnect()
    os.replace(tmp, path)
    seconds = time.perf_counter() - t_start
    size = path.stat().st_size
    return {"path": str(path), "bytes": int(size), "seconds": float(seconds),
            "bytes_per_sim_s": float(size / result.sim_s) if result.sim_s > 0 else float("nan"),
            "wall_share": float(seconds / (seconds + result.wall_s)) if result.wall_s > 0 else float("nan"),
            "samples": int(n), "scene_samples": int(len(idx)), "series": int(n_series),
            "exaggerate_track": float(exaggerate_track), "exaggerate_modes": float(exaggerate_modes),
            "force_scale_m_per_N": float(force_scale)}


# ------------------------------------------------------------------------------------------------
# replay
# ------------------------------------------------------------------------------------------------

def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> str:
    """The `rerun` CLI of this environment (beside the interpreter first: same version as the SDK)."""
    local = Path(sys.executable).with_name("rerun")
    if local.exists():
        return str(local)
    found = shutil.which("rerun")
    if found:
        return found
    return f"{sys.executable} -m rerun"


def replay_command(run_dir, web: bool = False, port: int = 9090) -> list[str]:
    rrd = Path(run_dir) / RECORDING_NAME
    exe = rerun_executable().split()
    if web:
        # --bind applies to the gRPC and the web-viewer servers: loopback only, never 0.0.0.0
        return exe + ["--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(int(port)), str(rrd)]
    return exe + [str(rrd)]


def replay(run_dir, web: bool = False, port: int = 9090, dry_run: bool = False) -> dict:
    """Open run_dir/recording.rrd: native viewer when a display exists, else print how to open it.

    web=True serves it to a browser on 127.0.0.1 only (blocking until interrupted). dry_run: do
    everything but start a process. Returns {"action": "viewer"|"web"|"printed", "command": [...]}.
    """
    run_dir = Path(run_dir)
    rrd = run_dir / RECORDING_NAME
    if not rrd.is_file():
        raise InputError("replay.run_dir", str(run_dir), f"a run folder containing {RECORDING_NAME} "
                                                         "(written by `rocketsled run` without --no-record)")
    cmd = replay_command(run_dir, web=web, port=port)
    if web:
        print(f"serving {rrd} on http://127.0.0.1:{port} (loopback only; Ctrl-C to stop)")
        if not dry_run:
            rc = subprocess.call(cmd)
            return {"action": "web", "command": cmd, "returncode": rc}
        return {"action": "web", "command": cmd}
    if not has_display():
        print(f"no display here (DISPLAY / WAYLAND_DISPLAY unset). Open the recording elsewhere with:\n"
              f"  rerun {rrd}\n"
              f"or serve it to a browser from here: rocketsled replay {run_dir} --web "
              f"(then forward port {port} and the gRPC port 9876 over ssh)")
        return {"action": "printed", "command": cmd}
    if not dry_run:
        rc = subprocess.call(cmd)
        return {"action": "viewer", "command": cmd, "returncode": rc}
    return {"action": "viewer", "command": cmd}


def add_replay_parser(subparsers):
    """`rocketsled replay RUN_DIR [--web] [--port N]` (for the CLI to wire in)."""
    p = subparsers.add_parser("replay", help="open a run's rerun recording (viewer, or --web on 127.0.0.1)")
    p.add_argument("run_dir", help="run output folder containing recording.rrd")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead of a native window")
    p.add_argument("--port", type=int, default=9090, help="web-viewer HTTP port with --web (default 9090)")
    p.set_defaults(func=cmd_replay)
    return p


def cmd_replay(args) -> int:
    out = replay(args.run_dir, web=args.web, port=args.port)
    return int(out.get("returncode", 0) or 0)


# ------------------------------------------------------------------------------------------------
# offscreen snapshot
# ------------------------------------------------------------------------------------------------

def _gl_context(width: int, height: int):
    """(context, backend name) for offscreen MuJoCo rendering, or (None, reason) when none works."""
    errors = []
    if has_display() or os.environ.get("MUJOCO_GL"):
        try:
            from mujoco import gl_context
            return gl_context.GLContext(width, height), os.environ.get("MUJOCO_GL") or "glfw"
        except Exception as e:  # noqa: BLE001 - any backend failure means: try the next one
            errors.append(f"default: {e}")
    # never try GLFW without a display: it aborts the process (seen with MuJoCo 4.0.1)
    plat = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    for name in ("egl", "osmesa"):
        if plat and plat != name:
            errors.append(f"{name}: PYOPENGL_PLATFORM={plat}")
            continue
        try:
            if name == "egl":
                from mujoco.egl import GLContext
            else:
                from mujoco.osmesa import GLContext
            return GLContext(width, height), name
        except Exception as e:  # noqa: BLE001
            errors.append(f"{name}: {type(e).__name__}: {e}")
    return None, "; ".join(errors)


def _add_geom(scn, gtype, size, pos, mat, rgba):
    if scn.ngeom >= scn.maxgeom:
        return
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, gtype, np.asarray(size, float), np.asarray(pos, float),
                        np.asarray(mat, float).reshape(9), np.asarray(rgba, np.float32))
    scn.ngeom += 1


def _snapshot_state(sim, result, index):
    n = len(result.time)
    if not (isinstance(index, (int, np.integer)) and -n <= index < n):
        raise InputError("snapshot.index", index, f"a sample index in [0, {n})")
    index = int(index) % n
    d = mujoco.MjData(sim.model)
    d.qpos[:] = result.raw["qpos"][index]
    mujoco.mj_kinematics(sim.model, d)
    mujoco.mj_comPos(sim.model, d)
    mujoco.mj_camlight(sim.model, d)
    return index, d


def _snapshot_caption(sim, result, index, force_scale=None) -> str:
    s = sim.scenario
    ch = result.channels
    ref = s.reference_accelerometer
    txt = f"t = {result.time[index]:.4f} s   v = {ch['driver.speed'].data[index]:.1f} m/s"
    key = f"accel.{ref}.vertical"
    if key in ch:
        txt += f"   {ref} vertical {ch[key].data[index]:+.1f} g (raw)"
    if force_scale:
        txt += f"   contact force arrows: 1 m per {1.0 / force_scale / 1e3:g} kN"
    return txt


def render_snapshot(sim, result, index: int, path, width: int = 1280, height: int = 720,
                    backend: str = "auto", force_scale: float = SNAPSHOT_FORCE_SCALE) -> dict:
    """PNG of the sleds on the rails at sample `index` (true scale), offscreen; returns {"path", "backend"}.

    backend "auto": MuJoCo's renderer on an EGL (then OSMesa) context when headless, the default
    context with a display; "matplotlib": the geom meshes drawn with matplotlib (also the fallback).
    Sleepers (drawing only) and contact-force arrows (force_scale m/N) are added to the scene.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    index, d = _snapshot_state(sim, result, index)
    why = "requested"
    if backend != "matplotlib":
        ctx, why = _gl_context(width, height)
        if ctx is not None:
            try:
                img = _render_mujoco(sim, result, index, d, ctx, width, height, force_scale)
            finally:
                try:
                    ctx.free()
                except Exception:  # noqa: BLE001
                    pass
            import matplotlib.pyplot as plt
            plt.imsave(path, img)
            return {"path": str(path), "backend": f"mujoco/{why}", "index": index, "time_s": float(result.time[index])}
    _render_matplotlib(sim, result, index, d, path, width, height)
    return {"path": str(path), "backend": "matplotlib", "index": index, "time_s": float(result.time[index]),
            "why": why}


def _render_mujoco(sim, result, index, d, ctx, width, height, force_scale):
    m = sim.model
    s = sim.scenario
    ctx.make_current()
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scn = mujoco.MjvScene(m, maxgeom=m.ngeom + 600)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        xd = float(d.qpos[sim.free_adr["driver"][0]])
        xc = xd + 0.5 * (s.driver.x_back + s.product.x_front)
        cam.lookat[:] = [xc, 0.0, 0.35]
        cam.distance = 1.35 * (s.product.x_front - s.driver.x_back)
        cam.azimuth, cam.elevation = -120.0, -9.0
        opt = mujoco.MjvOption()
        mujoco.mjv_updateScene(m, d, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0     # the shadow map is too coarse for a 100 m scene
        # ground, sleepers (true scale, drawing only) and contact-force arrows
        prof = sim.built.profile
        half, h = 0.5 * s.track.gauge, s.track.rail_head_height
        eye = np.eye(3)
        _add_geom(scn, mujoco.mjtGeom.mjGEOM_BOX, [60, 8, 0.05], [xc, 0, -h - SLEEPER_DEPTH_M - 0.05], eye,
                  [0.55, 0.52, 0.45, 1])
        sp = s.track.sleeper_spacing
        if sp > 0:
            lo = max(prof.x0, xc - 40)
            hi = min(prof.x0 + prof.length, xc + 40)
            for x in np.arange(math.ceil(lo / sp), math.floor(hi / sp) + 1) * sp:
                zl = float(prof.evaluate("left", "z", x)[0])
                zr = float(prof.evaluate("right", "z", x)[0])
                _add_geom(scn, mujoco.mjtGeom.mjGEOM_BOX,
                          [0.5 * SLEEPER_WIDTH_M, half + SLEEPER_OVERHANG_M, 0.5 * SLEEPER_DEPTH_M],
                          [x, 0, 0.5 * (zl + zr) - h - 0.5 * SLEEPER_DEPTH_M], eye, [0.42, 0.34, 0.27, 1])
        ch = result.channels
        for name in slider_names():
            for pt in POINTS:
                p = d.site_xpos[m.site(f"{name}/{pt}").id]
                for kind, sign in (("top", 1.0), ("hook", -1.0)):
                    f = float(ch[f"{name}.{kind}_{pt}"].data[index])
                    if f > 0 and scn.ngeom < scn.maxgeom:
                        g = scn.geoms[scn.ngeom]
                        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                            np.array([c / 255 for c in KIND_COLORS[kind]], np.float32))
                        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.02, p,
                                             p + np.array([0, 0, sign * f * force_scale]))
                        scn.ngeom += 1
        # slippers see-through so the contact arrows at their shoe edges show
        slider_geoms = {m.geom(f"{nm}").id for nm in slider_names()}
        for k in range(scn.ngeom):
            g = scn.geoms[k]
            if int(g.objtype) == int(mujoco.mjtObj.mjOBJ_GEOM) and int(g.objid) in slider_geoms:
                g.rgba[3] = 0.35
        vp = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(vp, scn, con)
        rgb = np.empty((height, width, 3), np.uint8)
        depth = np.empty((height, width), np.float32)
        mujoco.mjr_readPixels(rgb, depth, vp, con)
        mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, vp,
                           _snapshot_caption(sim, result, index, force_scale), "", con)
        text = np.empty((height, width, 3), np.uint8)
        mujoco.mjr_readPixels(text, None, vp, con)
    finally:
        con.free()
    # sky where nothing was drawn (far plane) and the caption left the pixel alone
    sky = (depth >= 1.0 - 1e-7) & np.all(text == rgb, axis=-1)
    out = text[::-1].copy()
    sky = sky[::-1]
    grad = np.linspace(1.0, 0.0, height)[:, None, None]
    top, bottom = np.array([120, 160, 210]), np.array([215, 228, 240])
    bg = np.broadcast_to((grad * top + (1 - grad) * bottom).astype(np.uint8), out.shape)
    out[sky] = bg[sky]
    return out


def _render_matplotlib(sim, result, index, d, path, width, height):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    m = sim.model
    s = sim.scenario
    fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_subplot(projection="3d")
    xd = float(d.qpos[sim.free_adr["driver"][0]])
    for b, _, _ in _sled_bodies(m):
        for g in np.flatnonzero(m.geom_bodyid == b):
            mesh = _geom_mesh(m, int(g))
            if mesh is None:
                continue
            v = mesh.vertices @ d.xmat[b].reshape(3, 3).T + d.xpos[b]
            ax.add_collection3d(Poly3DCollection(v[mesh.faces], facecolor=m.geom_rgba[g], edgecolor="none"))
    half = 0.5 * s.track.gauge
    xs = np.linspace(xd + s.driver.x_back - 3, xd + s.product.x_front + 3, 200)
    for rail, yc in (("left", half), ("right", -half)):
        z, _ = sim.built.profile.evaluate(rail, "z", xs)
        ax.plot(xs, np.full_like(xs, yc), z, color="0.4", lw=2)
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(-half - 0.6, half + 0.6)
    ax.set_zlim(-0.3, 1.2)
    ax.set_box_aspect((xs[-1] - xs[0], 2 * half + 1.2, 1.5), zoom=1.4)
    ax.view_init(elev=16, azim=-125)
    ax.set_title(_snapshot_caption(sim, result, index))
    ax.set_axis_off()
    fig.savefig(path)
    plt.close(fig)
