"""The flexible driver sled of a scenario: its FE frame, its modes, and the rigid part MuJoCo carries.

Formulation (mean axes, REFERENCE §5): the driver sled's MuJoCo body is the reference frame with the
structure's mass, centre of mass and inertia; each kept free-free elastic mode is a unit-mass
oscillator (slide joint `driver/mode_NN`, stiffness ω², damping 2ζω). Forces at nodes excite the
modes by Φᵀ F (pins through the slipper compliance, thrust, drag, dampers: all in the plugin), and
the modal deflection moves the pin points (the slipper springs see it), the damper faces and the
accelerometers. Because the elastic modes are mass-orthogonal to the rigid ones, a uniform
acceleration of the sled excites none. Neglected: the inertia coupling of large rotation rates
with the modes (centrifugal/gyroscopic terms, tiny at sled angular rates), the geometric
stiffening by axial load, and the x/y deflection at the pins moving the slippers (x/y pin forces
still excite the modes one-way).
The rocket, the pins and the slippers are rigid MuJoCo bodies; in the FE they are lumped masses
(at the rocket's centre of mass and at the pin nodes) so the mode shapes include them, and they are
removed again from the rigid properties the driver body carries, so nothing is counted twice. The
slipper's lumped mass also moves vertically with the pin node in the mode shapes although the real
slipper sits on its compliance spring (30 kg against ~1600 kg: neglected).
"""
from __future__ import annotations

import numpy as np

from rocketsled_mb import modal
from rocketsled_mb.errors import InputError
from rocketsled_mb.scenario import Scenario

CORNERS = ("lf", "lb", "rf", "rb")


def _section(values, field) -> modal.BeamSection:
    if len(values) != 3:
        raise InputError(field, values, "[width, height, wall] of a box section")
    return modal.BeamSection(width_m=values[0], height_m=values[1], wall_m=values[2])


def named_points(s: Scenario) -> dict[str, tuple[float, float, float]]:
    """FE nodes the coupling needs, in the sled frame [m]."""
    half = 0.5 * s.track.gauge
    pts = {}
    for c in CORNERS:
        x = s.driver.slipper_x[1] if c[1] == "f" else s.driver.slipper_x[0]
        pts[f"pin_{c}"] = (x, half if c[0] == "l" else -half, s.slipper.pin_height)
    pts["thrust"] = tuple(s.thrust.point)
    pts["damper_l"] = (s.coupling.driver_x, s.coupling.y, s.coupling.z)
    pts["damper_r"] = (s.coupling.driver_x, -s.coupling.y, s.coupling.z)
    pts["cop"] = tuple(s.drag.driver.cop)
    pts["rocket"] = tuple(s.rocket.com)
    pts["equipment"] = tuple(s.driver.com)
    for a in s.accelerometers:
        if a.body == "driver":
            pts[f"accel_{a.name}"] = tuple(a.position)
    return pts


def rigid_lumps(s: Scenario) -> list[tuple[str, float]]:
    """Rigid MuJoCo bodies lumped into the FE for the mode shapes only: the rocket, and at each pin
    its pin and slipper (their inertia is then part of the modal body in x and y, so the x/y forces
    the plugin hands to the modes at the pins are the rail's forces on the slipper)."""
    from rocketsled_mb import model as mdl
    per_pin = mdl.slipper_mass(s) + mdl.pin_mass(s)
    return [("rocket", s.rocket.mass)] + [(f"pin_{c}", per_pin) for c in CORNERS]


def frame_spec(s: Scenario, equipment_kg: float = 0.0) -> modal.FrameSpec:
    f = s.flex
    d = s.driver
    cross = tuple(f.cross_x) if f.cross_x else (d.x_back, d.slipper_x[0], 0.5 * sum(d.slipper_x), d.slipper_x[1], d.x_front)
    lumped = list(rigid_lumps(s))
    if equipment_kg > 0:
        lumped.append(("equipment", equipment_kg))
    return modal.FrameSpec(
        x_back_m=d.x_back, x_front_m=d.x_front, half_width_m=0.5 * s.track.gauge, z_m=d.deck_z,
        cross_x_m=cross, rail_section=_section(f.rail_section, "flex.rail_section"),
        cross_section=_section(f.cross_section, "flex.cross_section"),
        post_section=_section(f.post_section, "flex.post_section"),
        points=tuple(named_points(s).items()), lumped=tuple(lumped), element_size_m=f.element_size,
    )


def _damping(s: Scenario):
    txt = s.flex.damping.strip()
    if txt == "adams":
        return "adams"
    try:
        z = float(txt)
    except ValueError:
        raise InputError("flex.damping", s.flex.damping, '"adams" or a damping ratio such as "0.02"') from None
    if not 0 <= z:
        raise InputError("flex.damping", s.flex.damping, "a ratio >= 0")
    return z


def driver_fe(s: Scenario) -> modal.FEModel:
    """The driver sled's FE frame with the rocket and the non-structural mass lumped on it.

    The steel frame's own mass comes from its sections; the rest of driver.mass (equipment,
    fittings) is lumped at driver.com, so the FE carries exactly driver.mass + rocket.mass.
    """
    bare = modal.build_frame(frame_spec(s))
    steel = float(bare.element_mass_kg.sum()) if bare.element_mass_kg is not None else 0.0
    equipment = s.driver.mass - steel
    if equipment < 0:
        raise InputError("driver.mass", s.driver.mass,
                         f">= the steel frame's own mass {steel:.0f} kg (flex sections too heavy)")
    return modal.build_frame(frame_spec(s, equipment))


def driver_modes(s: Scenario) -> modal.ModalBasis:
    """Kept elastic modes of the driver sled (free-free, or Craig-Bampton at pins and thrust)."""
    fe = driver_fe(s)
    n = s.flex.n_modes if s.flex.n_modes > 0 else None
    fmax = s.flex.f_max if s.flex.f_max > 0 else None
    interface = [f"pin_{c}" for c in CORNERS] + ["thrust"] if s.flex.craig_bampton else ()
    return modal.solve_modes(fe, n_modes=n, f_max_hz=fmax, damping=_damping(s),
                             craig_bampton=s.flex.craig_bampton, interface=interface)


def structure_properties(s: Scenario, basis: modal.ModalBasis) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], com (3,) [m] and inertia (3,3) about it [kg·m²] of the FE without the rigid lumps
    (rocket, pins and slippers are MuJoCo bodies of their own: nothing is counted twice)."""
    M, com, J = basis.total_mass_kg, np.asarray(basis.com_m, float), np.asarray(basis.inertia_kg_m2, float)
    pts = named_points(s)
    lumps = [(m, np.asarray(pts[name], float)) for name, m in rigid_lumps(s)]
    ml = sum(m for m, _ in lumps)
    ms = M - ml
    cs = (M * com - sum(m * r for m, r in lumps)) / ms

    def shift(m, d):
        return m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    Js = J - sum(shift(m, r - com) for m, r in lumps) - shift(ms, cs - com)
    return ms, cs, Js
