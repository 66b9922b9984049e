"""The run loop: steps MuJoCo in chunks (all per-step physics is native) and samples the channels.

Samples are taken at the output rate from a consistent state: position and velocity captured
between mj_step1 and mj_step2, acceleration and plugin outputs of that same step. Channels are
computed from those raw samples afterwards, vectorised (accelerometers from the free joint's
acceleration, so no per-step sensor cost).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from rocketsled_mb import contact, model as mdl
from rocketsled_mb.signals import G0
from rocketsled_mb.errors import SimulationError
from rocketsled_mb.scenario import Scenario

MAX_PENETRATION_M = 5e-3   # deeper than this (or 5x the rest penetration) is a wedged or broken model (REFERENCE §2)
LEAVE_MARGIN_M = 5e-3      # a shoe this far above the rail top beyond its hook clearance has left the rail
CHECK_BLOCK = 20           # samples per divergence check (1 ms at 20 kHz)


@dataclass
class Channel:
    name: str
    unit: str
    data: np.ndarray
    description: str = ""


@dataclass
class RunResult:
    scenario: Scenario
    time: np.ndarray
    channels: dict[str, Channel]
    wall_s: float
    sim_s: float
    partial: bool = False
    error: str | None = None
    raw: dict = field(default_factory=dict)

    def __getitem__(self, name) -> np.ndarray:
        return self.channels[name].data

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions w,x,y,z -> (n, 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class Simulation:
    """One scenario compiled and ready to run (owns its MjModel/MjData)."""

    def __init__(self, scenario: Scenario, modal_basis=None):
        self.scenario = scenario
        if modal_basis is None and scenario.flex.enabled:
            from rocketsled_mb import flex
            modal_basis = flex.driver_modes(scenario)
        self.built = mdl.build(scenario, modal_basis)
        self.model = self.built.spec.compile()
        self.data = mujoco.MjData(self.model)
        self._burn = None
        if scenario.thrust.burn_model == "varying":
            rid = self.model.body("driver/rocket").id
            self._burn = (rid, scenario.rocket.mass, self.model.body_inertia[rid].copy(), mdl.motors(scenario))
        self.reset()
        m = self.model
        self.sliders = [f"{sl}/slider_{c}" for sl in mdl.SLEDS for c in mdl.CORNERS]
        self.free_adr = {sl: (m.joint(f"{sl}/free").qposadr[0], m.joint(f"{sl}/free").dofadr[0]) for sl in mdl.SLEDS}
        self.mode_dofs = [m.joint(f"driver/mode_{j + 1:02d}").dofadr[0] for j in range(len(modal_basis.freq_hz))] if modal_basis is not None else []

    def reset(self):
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("rest").id)
        if self._burn is not None:
            self._set_rocket_mass(0.0)

    def _set_rocket_mass(self, t: float) -> None:
        """thrust.burn_model = "varying": the rocket body carries its propellant left at time t [s]."""
        rid, mass0, inertia0, motors = self._burn
        mass = mass0 + sum(float(mo.propellant_left(t)) for mo in motors)
        self.model.body_mass[rid] = mass
        self.model.body_inertia[rid] = inertia0 * (mass / (mass0 + sum(mo.propellant_kg for mo in motors)))

    def run(self, duration: float | None = None, progress: bool | None = None) -> RunResult:
        """Simulate from rest; returns channels sampled at the scenario's output rate."""
        s = self.scenario
        m, d = self.model, self.data
        self.reset()
        duration = s.run.duration if duration is None else duration
        every = int(round(1.0 / (s.run.output_rate * s.run.dt)))
        n_out = int(math.floor(duration / (every * s.run.dt) + 1e-9)) + 1
        qpos = np.empty((n_out, m.nq))
        qvel = np.empty((n_out, m.nv))
        qacc = np.empty((n_out, m.nv))
        pst = np.empty((n_out, m.npluginstate))
        tt = np.empty(n_out)
        if progress is None:
            progress = sys.stderr.isatty()
        nsl = len(self.sliders)
        pen_idx = [i * len(contact.SLIDER_FIELDS) + 6 for i in range(nsl)]
        off_idx = nsl * len(contact.SLIDER_FIELDS) + 6
        dz_adr = self.free_adr["driver"][0] + 2
        gap_idx = [i * len(contact.SLIDER_FIELDS) + 7 for i in range(nsl)]
        # bound from the law's static penetration (the metre reading sits ~7.5 mm deep at rest)
        rest_pen = max(pen for _, pen in mdl.static_state(s).values())
        pen_limit = max(MAX_PENETRATION_M, 5.0 * rest_pen)
        # above the rail top by more than the hook clearance plus a hook penetration past the bound
        leave_limit = s.slipper.vertical_clearance + max(LEAVE_MARGIN_M, pen_limit)
        badqacc = int(mujoco.mjtWarning.mjWARN_BADQACC)
        n_bad0 = d.warning[badqacc].number
        error = None
        t_wall = time.perf_counter()
        last_print = 0.0
        i = 0
        def check(lo, hi):
            """First sample in [lo, hi) that is diverged, wedged or off the rail: (index, message) or None."""
            bad = ~np.isfinite(qacc[lo:hi, 0]) | ~np.isfinite(qpos[lo:hi, dz_adr])
            pens = pst[lo:hi][:, pen_idx]
            gaps = pst[lo:hi][:, gap_idx]
            off = pst[lo:hi, off_idx] != 0
            for k in range(hi - lo):
                t_k = tt[lo + k]
                if bad[k]:
                    return lo + k, f"t = {t_k:.6f} s: the state became non-finite (NaN)"
                if gaps[k].max() > leave_limit:
                    w = int(np.argmax(gaps[k]))
                    return lo + k, (f"t = {t_k:.6f} s: slipper {self.sliders[w]} is {gaps[k, w] * 1e3:.1f} mm above the "
                                    f"rail top, beyond its {s.slipper.vertical_clearance * 1e3:.1f} mm hook clearance: "
                                    "it left the rail")
                if pens[k].max() > pen_limit:
                    w = int(np.argmax(pens[k]))
                    return lo + k, (f"t = {t_k:.6f} s: slipper {self.sliders[w]} penetration {pens[k, w] * 1e3:.2f} mm "
                                    f"> {pen_limit * 1e3:.1f} mm (wedged or diverging)")
                if off[k]:
                    return lo + k, (f"t = {t_k:.6f} s: a slipper left the rail-profile table "
                                    f"(x = {qpos[lo + k, self.free_adr['driver'][0]]:.1f} m; lengthen track.length)")
            return None

        checked = 0
        try:
            for i in range(n_out):
                if i > 0 and every > 1:
                    mujoco.mj_step(m, d, nstep=every - 1)
                if self._burn is not None:
                    # the propellant burns off at the output rate (a few grams per sample)
                    self._set_rocket_mass(d.time)
                mujoco.mj_step1(m, d)
                tt[i] = d.time
                qpos[i] = d.qpos
                qvel[i] = d.qvel
                mujoco.mj_step2(m, d)
                qacc[i] = d.qacc
                pst[i] = d.plugin_state
                # divergence checks in blocks of samples (vectorised; the run stops at the first bad one)
                if i + 1 - checked >= CHECK_BLOCK or i == n_out - 1:
                    found = check(checked, i + 1)
                    checked = i + 1
                    if found:
                        i, msg = found
                        raise SimulationError(msg)
                    if d.warning[badqacc].number != n_bad0:
                        # MuJoCo reset the state after a non-finite acceleration: the run is void from here
                        raise SimulationError(f"t = {tt[i]:.6f} s: the integration diverged (non-finite "
                                              f"acceleration, MuJoCo reset the state); reduce run.dt")
                    if progress and time.perf_counter() - last_print > 0.5:
                        last_print = time.perf_counter()
                        el = last_print - t_wall
                        sys.stderr.write(f"\r  t = {tt[i]:6.3f} s  v = {qvel[i, 0]:6.1f} m/s  x = {qpos[i, 0]:7.1f} m"
                                         f"  wall {el:6.1f} s  ({tt[i] / max(el, 1e-9):.2f}x real time)   ")
                        sys.stderr.flush()
        except SimulationError as e:
            error = str(e)
            n_out = i + 1
        except KeyboardInterrupt:
            error = f"interrupted at t = {d.time:.6f} s"
            n_out = i
        wall = time.perf_counter() - t_wall
        if progress:
            sys.stderr.write("\n")
        raw = dict(time=tt[:n_out], qpos=qpos[:n_out], qvel=qvel[:n_out], qacc=qacc[:n_out], plugin_state=pst[:n_out])
        channels = self.channels(raw)
        return RunResult(scenario=s, time=raw["time"], channels=channels, wall_s=wall,
                         sim_s=float(raw["time"][-1]) if n_out else 0.0, partial=error is not None, error=error, raw=raw)

    def channels(self, raw: dict) -> dict[str, Channel]:
        """All output channels from raw samples (declared here once; every writer iterates over them)."""
        s = self.scenario
        m = self.model
        ch: dict[str, Channel] = {}

        def add(name, unit, data, desc=""):
            ch[name] = Channel(name, unit, np.asarray(data, dtype=float), desc)

        qpos, qvel, qacc, ps = raw["qpos"], raw["qvel"], raw["qacc"], raw["plugin_state"]
        add("time", "s", raw["time"], "simulated time")
        for sled in mdl.SLEDS:
            qa, va = self.free_adr[sled]
            add(f"{sled}.x", "m", qpos[:, qa], f"{sled} sled frame origin, track position")
            add(f"{sled}.z", "m", qpos[:, qa + 2], f"{sled} sled frame origin height")
            add(f"{sled}.speed", "m/s", qvel[:, va], f"{sled} speed along the track")
        R = {sled: quat_to_mat(qpos[:, self.free_adr[sled][0] + 3: self.free_adr[sled][0] + 7]) for sled in mdl.SLEDS}
        for sled in mdl.SLEDS:
            Rm = R[sled]
            add(f"{sled}.pitch", "rad", np.arcsin(np.clip(-Rm[:, 2, 0], -1, 1)), f"{sled} pitch (nose down +)")
            add(f"{sled}.roll", "rad", np.arctan2(Rm[:, 2, 1], Rm[:, 2, 2]), f"{sled} roll")
        basis = self.built.modal
        for a in s.accelerometers:
            sled = "driver" if a.body in ("driver", "rocket") else "product"
            qa, va = self.free_adr[sled]
            r = np.asarray(a.position)
            w = qvel[:, va + 3: va + 6]
            al = qacc[:, va + 3: va + 6]
            # local-frame rigid acceleration of the site: R^T a_origin + α×r + ω×(ω×r); gravity removed
            a_origin_l = np.einsum("nji,nj->ni", R[sled], qacc[:, va: va + 3])
            acc = a_origin_l + np.cross(al, r) + np.cross(w, np.cross(w, r))
            if basis is not None and a.body == "driver" and self.mode_dofs:
                phi = basis.node_phi(f"accel_{a.name}")[:3]   # (3, nmode)
                acc = acc + qacc[:, self.mode_dofs] @ phi.T
            for k, axis in enumerate(("longitudinal", "lateral", "vertical")):
                add(f"accel.{a.name}.{axis}", "g", acc[:, k] / G0,
                    f"accelerometer {a.name} on {a.body}, {axis} (sled frame), gravity removed")
        nf = len(contact.SLIDER_FIELDS)
        for i, name in enumerate(self.sliders):
            for j, (fname, unit) in enumerate(contact.SLIDER_FIELDS):
                add(f"{name}.{fname}", unit, ps[:, i * nf + j], f"slipper {name}: {fname}")
        g0 = len(self.sliders) * nf
        for j, (fname, unit) in enumerate(contact.GLOBAL_FIELDS):
            if not fname.startswith("spare"):
                add(f"loads.{fname}", unit, ps[:, g0 + j])
        for j, dof in enumerate(self.mode_dofs):
            add(f"driver.mode_{j + 1:02d}", "m*kg^0.5", qpos[:, m.jnt_qposadr[m.dof_jntid[dof]]], "modal coordinate")
        return ch
