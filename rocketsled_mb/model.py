"""The sled model: a pure function Scenario -> mujoco.MjSpec, plus the joint map of the paper's pairs.

Tree (names are API, from the 001 paper's Table 2 where it has one):

    world
      ground/rail_l, ground/rail_r            (visual geoms; the rail surface lives in the plugin)
      driver/mode_NN                          modal coordinates of the flexible driver sled (if any)
      driver            free joint            Driver-sled
        driver/rocket                         Rocket            (Fixed-D-R: same rigid body, no joint)
        driver/pin_{lf,lb,rf,rb}   hinge Y    PinD-*            (revolute D-Pin-*)
          driver/slider_*  slide Z + hinge Z  Slider-D-*        (cylindrical PinS_D_*)
      product           free joint            Product-sled
        product/turntable                     Turntable         (Fixed-P-T)
        product/pin_*, product/slider_*       as above          (P-Pin-*, PinS_P_*)

The planar slider-rail pairs (S-D-*, S-P-*), the slider-rail contacts, the dampers (Damper-L/R) and
the product-sled stop are realised inside the native plugin `rocketsled.sled` (see joint map).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from rocketsled_mb import contact, loads, native, track
from rocketsled_mb.errors import InputError
from rocketsled_mb.scenario import Scenario, resolve_path

CORNERS = ("lf", "lb", "rf", "rb")
CONTACT_POINTS = 2  # per shoe: rear and front edge (NPT in the plugin)
SLEDS = ("driver", "product")
SLED_LETTER = {"driver": "D", "product": "P"}


def _fmt(values) -> str:
    """Numbers for a plugin config string, at full double precision (config strings survive to_xml verbatim)."""
    return " ".join(repr(float(v)) for v in np.ravel(values))


def corner_xy(s: Scenario, sled: str, corner: str) -> tuple[float, float]:
    """Slipper position (x, y) [m] of a sled corner in the sled frame at rest."""
    body = getattr(s, sled)
    x = body.slipper_x[1] if corner[1] == "f" else body.slipper_x[0]
    y = 0.5 * s.track.gauge * (1.0 if corner[0] == "l" else -1.0)
    return x, y


def slipper_mass(s: Scenario) -> float:
    sl = s.slipper
    return sl.mass if sl.mass > 0 else sl.density * sl.length * sl.width * sl.height


def pin_mass(s: Scenario) -> float:
    sl = s.slipper
    return sl.pin_mass if sl.pin_mass > 0 else sl.density * math.pi * sl.pin_radius**2 * sl.pin_length


def rail_profile(s: Scenario) -> track.RailProfile:
    """Rail profiles of the scenario, with the irregularity faded in ahead of the sled's front slipper."""
    t = s.track
    prof = track.make_profile(
        t.spectrum, t.length, t.seed, band_m=tuple(t.band), dx=t.grid, x0=t.start, points_n=t.points_n,
        file=str(resolve_path(s, t.file)) if t.file else None, file_unit=t.file_unit,
        sleeper_spacing_m=t.sleeper_spacing, sleeper_amplitude_m=t.sleeper_sag, alignment=t.alignment,
    )
    if t.rails == "identical":
        prof = track.RailProfile(x0=prof.x0, dx=prof.dx, z_left=prof.z_left, z_right=prof.z_left,
                                 y_left=prof.y_left, y_right=prof.y_left, dz_left=prof.dz_left,
                                 dz_right=prof.dz_left, dy_left=prof.dy_left, dy_right=prof.dy_left)
    if t.fade_in <= 0:
        return prof
    x = prof.x
    x_start = s.product.slipper_x[1] + 0.5 * s.slipper.length
    u = np.clip((x - x_start) / t.fade_in, 0.0, 1.0)
    w = u * u * (3 - 2 * u)
    dw = np.where((u > 0) & (u < 1), 6 * u * (1 - u) / t.fade_in, 0.0)
    arrays = {}
    for q in ("z", "y"):
        for rail in ("left", "right"):
            r, dr = getattr(prof, f"{q}_{rail}"), getattr(prof, f"d{q}_{rail}")
            arrays[f"{q}_{rail}"] = w * r
            arrays[f"d{q}_{rail}"] = w * dr + dw * r
    return track.RailProfile(x0=prof.x0, dx=prof.dx, **arrays)


def base_level(z: np.ndarray, dx: float, wavelength: float) -> tuple[np.ndarray, np.ndarray]:
    """A rail's base level for the revise model: its profile z (n,) [m] on the grid dx [m] smoothed by a
    Gaussian of σ = wavelength/(2π) (waves of that length keep e^-1/2 of their amplitude, shorter ones
    vanish), and its slope [-] from the derivative of the same Gaussian."""
    from scipy.ndimage import gaussian_filter1d
    sigma = wavelength / (2 * math.pi) / dx
    return (gaussian_filter1d(z, sigma, mode="nearest"),
            gaussian_filter1d(z, sigma, order=1, mode="nearest") / dx)


def revise_curve(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Impact velocity [m/s] -> deformation [m] table of the revise contact model (CSV with units in
    the header: velocity_mps|velocity_mmps, deformation_m|deformation_mm)."""
    path = resolve_path(s, s.contact.revise_curve)
    field = "contact.revise_curve"
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    except OSError:
        raise InputError(field, str(path), "an existing CSV file (relative to the scenario)") from None
    head = [h.strip().lower() for h in lines[0].split(",")]
    scale = {"velocity_mps": 1.0, "velocity_mmps": 1e-3, "deformation_m": 1.0, "deformation_mm": 1e-3,
             "deformation_um": 1e-6}
    if len(head) != 2 or head[0] not in scale or head[1] not in scale:
        raise InputError(field, lines[0], "a header 'velocity_mps,deformation_m' (or _mmps, _mm, _um units)")
    try:
        tab = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    except ValueError:
        raise InputError(field, str(path), "numbers in every row") from None
    if tab.ndim != 2 or tab.shape[0] < 2 or not np.all(np.isfinite(tab)):
        raise InputError(field, str(path), ">= 2 finite rows")
    v, dfm = tab[:, 0] * scale[head[0]], tab[:, 1] * scale[head[1]]
    if not np.all(np.diff(v) > 0) or v[0] < 0 or np.any(dfm < 0):
        raise InputError(field, str(path), "velocities >= 0 strictly increasing, deformations >= 0")
    return v, dfm


def motors(s: Scenario) -> list[loads.Motor]:
    out = []
    for i, m in enumerate(s.thrust.motors):
        path = resolve_path(s, m.file)
        if not path.exists():
            raise InputError(f"thrust.motors[{i}].file", m.file, "an existing CSV file (relative to the scenario)")
        out.append(loads.read_motor_csv(path, ignition_s=m.ignition, propellant_kg=m.propellant_mass,
                                        where=f"thrust.motors[{i}]"))
    return out


def drag_law(s: Scenario, sled: str) -> loads.DragLaw:
    d = getattr(s.drag, sled)
    if d.table:
        path = resolve_path(s, d.table)
        try:
            tab = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except (OSError, ValueError) as e:
            raise InputError(f"drag.{sled}.table", d.table, f"a CSV speed_mps,force_n ({e})") from None
        return loads.DragLaw(speed_mps=tuple(tab[:, 0]), force_n=tuple(tab[:, 1]), where=f"drag.{sled}")
    return loads.DragLaw(cd=d.cd, area_m2=d.area, rho_kg_m3=s.environment.air_density, where=f"drag.{sled}")


def system_mass(s: Scenario, with_propellant: bool) -> float:
    """Total mass [kg] of both sleds with everything fixed to them."""
    m = s.driver.mass + s.rocket.mass + s.product.mass + s.turntable.mass + 8 * (slipper_mass(s) + pin_mass(s))
    if with_propellant:
        m += sum(mo.propellant_mass for mo in s.thrust.motors)
    return m


@dataclass(frozen=True)
class Built:
    """What the builder made: the spec plus the plain data other stages need."""
    spec: mujoco.MjSpec
    profile: track.RailProfile
    thrust_breaks: np.ndarray
    thrust_coef: np.ndarray
    modal: object | None   # rocketsled_mb.modal.ModalBasis when the driver sled is flexible
    initial_qpos: np.ndarray


def _box_inertia(m, a, b, c):
    return [m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12]


def static_state(s: Scenario):
    """Per sled and corner: spring compression s [m] and penetration delta [m] at rest (flat rail)."""
    g = s.environment.gravity
    out = {}
    ms = slipper_mass(s)
    for sled in SLEDS:
        b = getattr(s, sled)
        part = s.rocket if sled == "driver" else s.turntable
        m_sled = b.mass + part.mass + 4 * pin_mass(s)
        if sled == "driver" and s.thrust.burn_model == "varying":
            m_sled += sum(mo.propellant_mass for mo in s.thrust.motors)
        x_com = (b.mass * b.com[0] + part.mass * part.com[0] + 2 * pin_mass(s) * sum(b.slipper_x)) / m_sled
        xb, xf = b.slipper_x
        w_front = m_sled * g * (x_com - xb) / (xf - xb) / 2  # per side
        w_back = m_sled * g / 2 - w_front
        for c in CORNERS:
            w = w_front if c[1] == "f" else w_back
            if w <= 0:
                raise InputError(f"{sled}.com", b.com, "a centre of mass between the back and front slippers")
            comp = w / s.slipper.compliance_stiffness
            pen = float(contact.static_penetration(w + ms * g, s.contact.stiffness, s.contact.exponent,
                                                   points=CONTACT_POINTS))
            out[(sled, c)] = (comp, pen)
    return out


def build(s: Scenario, modal_basis=None) -> Built:
    """Scenario -> MjSpec (pure: same scenario, same spec). Loads the native plugin if needed."""
    native.load_plugin()
    spec = mujoco.MjSpec()
    spec.modelname = s.name
    spec.compiler.degree = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = s.run.dt
    spec.option.gravity = [0.0, 0.0, -s.environment.gravity]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    # no MuJoCo collision or constraint: every contact and guide force is the plugin's. Modal damping
    # is integrated explicitly (checked below) to skip Euler's second factorisation.
    D = mujoco.mjtDisableBit
    spec.option.disableflags |= D.mjDSBL_CONTACT | D.mjDSBL_CONSTRAINT | D.mjDSBL_EULERDAMP
    spec.visual.map.znear = 0.01
    spec.stat.extent = 6.0
    spec.stat.center = [3.0, 0.0, 0.3]

    prof = rail_profile(s)
    wb = spec.worldbody
    half = 0.5 * s.track.gauge
    x_mid = prof.x0 + 0.5 * prof.length
    for side, y in (("l", half), ("r", -half)):
        wb.add_geom(name=f"ground/rail_{side}", type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[0.5 * prof.length, 0.5 * s.track.rail_head_width, 0.5 * s.track.rail_head_height],
                    pos=[x_mid, y, -0.5 * s.track.rail_head_height], rgba=[0.55, 0.55, 0.6, 1],
                    contype=0, conaffinity=0)
    wb.add_light(name="sun", pos=[3, 0, 8], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)

    # modal coordinates first, so their qpos and dof addresses coincide (the plugin checks)
    mode_names = []
    if modal_basis is not None:
        w_max = 2 * math.pi * float(np.max(modal_basis.freq_hz))
        z_max = float(np.max(np.asarray(modal_basis.damping) * 2 * math.pi * np.asarray(modal_basis.freq_hz))) / w_max
        if w_max * s.run.dt > 1.0 or 2 * z_max * w_max * s.run.dt > 1.0:
            raise InputError("flex.n_modes", len(modal_basis.freq_hz),
                             f"modes the explicit step can carry: the highest, {w_max / 2 / math.pi:.0f} Hz, "
                             f"needs run.dt <= {1 / w_max / max(1.0, 2 * z_max):.2e} s (or fewer modes / flex.f_max)")
        for j, (f, z) in enumerate(zip(modal_basis.freq_hz, modal_basis.damping)):
            w = 2 * math.pi * float(f)
            name = f"driver/mode_{j + 1:02d}"
            b = wb.add_body(name=name, pos=[0, 0, -1.0], mass=1.0, ipos=[0, 0, 0], inertia=[1e-3, 1e-3, 1e-3])
            b.explicitinertial = True
            # unit modal mass along world y (no gravity component): q'' + 2 zeta w q' + w^2 q = Phi^T F
            b.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0],
                        stiffness=[w * w, 0, 0], damping=[2 * float(z) * w, 0, 0])
            mode_names.append(name)

    sl = s.slipper
    ms, mp = slipper_mass(s), pin_mass(s)
    static = static_state(s)
    for sled in SLEDS:
        b = getattr(s, sled)
        body = wb.add_body(name=sled, pos=[0, 0, 0])
        body.add_freejoint(name=f"{sled}/free")
        if sled != "driver" or modal_basis is None:
            body.mass, body.ipos, body.inertia = b.mass, list(b.com), list(b.inertia)
        else:
            from rocketsled_mb import flex
            mass, com, J = flex.structure_properties(s, modal_basis)
            body.mass, body.ipos = mass, list(com)
            body.fullinertia = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]
        body.explicitinertial = True
        L = b.x_front - b.x_back
        body.add_geom(name=f"{sled}/deck", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[0.5 * L, half + 0.1, 0.5 * b.deck_height],
                      pos=[0.5 * (b.x_front + b.x_back), 0, b.deck_z], rgba=[0.8, 0.35, 0.2, 1] if sled == "driver" else [0.2, 0.45, 0.8, 1],
                      contype=0, conaffinity=0)
        part_name = "rocket" if sled == "driver" else "turntable"
        part = getattr(s, part_name)
        pmass = part.mass
        if sled == "driver" and s.thrust.burn_model == "varying":
            pmass += sum(mo.propellant_mass for mo in s.thrust.motors)
        pb = body.add_body(name=f"{sled}/{part_name}", pos=list(part.com))
        pb.mass, pb.ipos, pb.inertia, pb.explicitinertial = pmass, [0, 0, 0], list(part.inertia), True
        if part_name == "rocket":
            pb.add_geom(name="driver/rocket", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                        size=[0.5 * part.size[1], 0.5 * part.size[0], 0], quat=[math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0],
                        rgba=[0.85, 0.85, 0.85, 1], contype=0, conaffinity=0)
            pb.add_site(name="driver/nozzle", pos=[s.thrust.point[i] - part.com[i] for i in range(3)], size=[0.03, 0, 0])
        else:
            pb.add_geom(name="product/turntable", type=mujoco.mjtGeom.mjGEOM_BOX,
                        size=[0.5 * v for v in part.size], rgba=[0.3, 0.7, 0.3, 1], contype=0, conaffinity=0)
        for c in CORNERS:
            x, y = corner_xy(s, sled, c)
            pin = body.add_body(name=f"{sled}/pin_{c}", pos=[x, y, sl.pin_height])
            pin.mass, pin.ipos, pin.explicitinertial = mp, [0, 0, 0], True
            ipin = _box_inertia(mp, 2 * sl.pin_radius, sl.pin_length, 2 * sl.pin_radius)
            pin.inertia = ipin
            pin.add_joint(name=f"{sled}/pin_{c}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1, 0, 0])
            pin.add_geom(name=f"{sled}/pin_{c}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                         size=[sl.pin_radius, 0.5 * sl.pin_length, 0], quat=[math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0],
                         rgba=[0.2, 0.2, 0.2, 1], contype=0, conaffinity=0)
            zc = 0.5 * sl.height - sl.pin_height
            slider = pin.add_body(name=f"{sled}/slider_{c}", pos=[0, 0, zc])
            slider.mass, slider.ipos, slider.explicitinertial = ms, [0, 0, 0], True
            slider.inertia = _box_inertia(ms, sl.length, sl.width, sl.height)
            slider.add_joint(name=f"{sled}/pins_{c}/slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
            slider.add_joint(name=f"{sled}/pins_{c}/rotate", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
            slider.add_geom(name=f"{sled}/slider_{c}", type=mujoco.mjtGeom.mjGEOM_BOX,
                            size=[0.5 * sl.length, 0.5 * sl.width, 0.5 * sl.height], rgba=[0.9, 0.75, 0.2, 1],
                            contype=0, conaffinity=0)
            for k, px in enumerate((-0.5 * sl.length, 0.5 * sl.length)):
                slider.add_site(name=f"{sled}/slider_{c}/{'rear' if k == 0 else 'front'}",
                                pos=[px, 0, -0.5 * sl.height], size=[0.01, 0, 0])
        for a in s.accelerometers:
            if a.body in (sled, "rocket" if sled == "driver" else "turntable"):
                target = body if a.body == sled else pb
                off = [0, 0, 0] if a.body == sled else list(part.com)
                target.add_site(name=f"accel/{a.name}", pos=[a.position[i] - off[i] for i in range(3)], size=[0.02, 0, 0])
        zc = s.coupling.z
        if sled == "driver":
            for side, y in (("l", s.coupling.y), ("r", -s.coupling.y)):
                body.add_site(name=f"driver/damper_{side}", pos=[s.coupling.driver_x, y, zc], size=[0.03, 0, 0])
        else:
            for side, y in (("l", s.coupling.y), ("r", -s.coupling.y)):
                body.add_site(name=f"product/damper_{side}", pos=[s.coupling.product_x, y, zc], size=[0.03, 0, 0])
            body.add_site(name="product/stop", pos=[s.stop.product_x, 0, s.stop.z], size=[0.03, 0, 0])

    # Accelerometers are sites, sampled at the output rate by the run loop (mj_rnePostConstraint
    # there): MuJoCo accelerometer sensors would cost that on every step.

    mo = motors(s)
    breaks, coef = loads.thrust_pieces(mo)
    if s.thrust.burn_model == "equivalent":
        prop = sum(m.propellant_kg for m in mo)
        t0 = min(m.ignition_s for m in mo)
        t1 = max(m.ignition_s + m.burn_time for m in mo)
        rate = prop / (t1 - t0) if prop > 0 else 0.0
        eq = [system_mass(s, with_propellant=False), prop, rate, t0, t1]
    else:
        eq = [0, 0, 0, 0, 0]

    sliders = [f"{sled}/slider_{c}" for sled in SLEDS for c in CORNERS]
    config = {
        "k": _fmt([s.contact.stiffness]), "e": _fmt([s.contact.exponent]), "c": _fmt([s.contact.damping]),
        "dmax": _fmt([s.contact.penetration_max]),
        "mu_static": _fmt([s.contact.mu_static]), "mu_dynamic": _fmt([s.contact.mu_dynamic]),
        "v_stiction": _fmt([s.contact.v_stiction]), "v_friction": _fmt([s.contact.v_friction]),
        "vertical_clearance": _fmt([sl.vertical_clearance]), "lateral_clearance": _fmt([sl.lateral_clearance]),
        "guidance": "0" if s.contact.guidance == "planar" else "1",
        "substeps": str(int(s.run.substeps)),
        "guide_lateral": _fmt([s.contact.guide_lateral_stiffness, s.contact.guide_lateral_damping]),
        "guide_roll": _fmt([s.contact.guide_roll_stiffness, s.contact.guide_roll_damping]),
        "guide_yaw": _fmt([s.contact.guide_yaw_stiffness, s.contact.guide_yaw_damping]),
        "compliance": _fmt([sl.compliance_stiffness, sl.compliance_damping]),
        "gravity": _fmt([s.environment.gravity]),
        "track_x0": _fmt([prof.x0]), "track_dx": _fmt([prof.dx]),
        "rail_y": _fmt([half, -half]), "rail_z": _fmt([0.0, 0.0]),
        "z_left": _fmt(prof.z_left), "dz_left": _fmt(prof.dz_left),
        "z_right": _fmt(prof.z_right), "dz_right": _fmt(prof.dz_right),
        "y_left": _fmt(prof.y_left), "dy_left": _fmt(prof.dy_left),
        "y_right": _fmt(prof.y_right), "dy_right": _fmt(prof.dy_right),
        "sliders": " ".join(sliders),
        "slider_rail": " ".join("0" if n.endswith(("_lf", "_lb")) else "1" for n in sliders),
        "slider_sled": " ".join("0" if n.startswith("driver") else "1" for n in sliders),
        "point_x": _fmt([-0.5 * sl.length, 0.5 * sl.length]),
        "shoe_z": _fmt([-0.5 * sl.height]),
        "sleds": "driver product",
        "bumpers": ";".join(
            # the plugin's gap is measured from the two points' rest separation (the damper's free length)
            [f"driver product {_fmt([s.coupling.driver_x, y, s.coupling.z, s.coupling.product_x, y, s.coupling.z])} "
             f"{_fmt([s.coupling.stiffness, s.coupling.damping, s.coupling.gap - (s.coupling.product_x - s.coupling.driver_x)])}"
             for y in (s.coupling.y, -s.coupling.y)]
            + [f"product ground {_fmt([s.stop.product_x, 0.0, s.stop.z, s.stop.x, 0.0, 0.0])} "
               f"{_fmt([s.stop.stiffness, s.stop.damping, 0.0])}"]),
        "thrust": f"driver {_fmt(s.thrust.point)} {_fmt(np.asarray(s.thrust.axis) / np.linalg.norm(s.thrust.axis))}",
        "thrust_breaks": _fmt(breaks), "thrust_coef": _fmt(coef),
        "thrust_equivalent": _fmt(eq),
    }
    if s.contact.model == "revise":
        vel, dfm = revise_curve(s)
        per_node = 4 * s.contact.revise_nodes   # the whole-sled values shared by 4 shoes x nodes
        config["contact_model"] = "1"
        config["revise"] = _fmt([s.contact.revise_stiffness / per_node, s.contact.revise_damping / per_node,
                                 s.contact.revise_nodes, 1 if s.contact.revise_mode == "theoretical" else 0])
        config["revise_curve"] = _fmt(np.column_stack([vel, dfm]))
        for rail in ("left", "right"):
            zb, dzb = base_level(getattr(prof, f"z_{rail}"), prof.dx, s.contact.revise_base_wavelength)
            config[f"zb_{rail}"], config[f"dzb_{rail}"] = _fmt(zb), _fmt(dzb)
    drags, tables = [], []
    for sled in SLEDS:
        law = drag_law(s, sled)
        kq = law.quadratic_coefficient or 0.0
        drags.append(f"{sled} {_fmt(getattr(s.drag, sled).cop)} {_fmt([kq])}")
        tables.append("" if law.quadratic_coefficient is not None else _fmt(np.column_stack([law.speed_mps, law.force_n])))
    config["drag"] = ";".join(drags)
    config["drag_table"] = ";".join(tables)
    if modal_basis is not None:
        def phi3(name):
            return modal_basis.node_phi(name)[:3].T  # (nmode, 3): per mode ux uy uz
        config["modes"] = " ".join(mode_names)
        config["phi_sliders"] = _fmt([phi3(f"pin_{c}") for c in CORNERS])
        config["phi_thrust"] = _fmt(phi3("thrust"))
        config["phi_bumpers"] = _fmt([phi3("damper_l"), phi3("damper_r")])
        config["phi_drag"] = _fmt(phi3("cop"))
    spec.activate_plugin(native.PLUGIN_NAME)
    plugin = spec.add_plugin(name="sled", plugin_name=native.PLUGIN_NAME, active=True)
    plugin.config = config

    # the rest state: springs preloaded, shoes at their static penetration, sleds level
    model = spec.compile()
    qpos = model.qpos0.copy()
    for sled in SLEDS:
        b = getattr(s, sled)
        L = b.slipper_x[1] - b.slipper_x[0]
        dz = {c: -(sum(static[(sled, c)])) for c in CORNERS}
        dzb, dzf = dz["lb"], dz["lf"]
        theta = math.atan2(dzb - dzf, L)  # nose down = positive rotation about +y
        R = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
        pin_b = np.array([b.slipper_x[0], half, sl.pin_height])
        t = pin_b + np.array([0, 0, dzb]) - R @ pin_b
        j = model.joint(f"{sled}/free")
        qpos[j.qposadr[0]: j.qposadr[0] + 3] = t
        qpos[j.qposadr[0] + 3: j.qposadr[0] + 7] = [math.cos(theta / 2), 0, math.sin(theta / 2), 0]
        for c in CORNERS:
            comp, _ = static[(sled, c)]
            qpos[model.joint(f"{sled}/pins_{c}/slide").qposadr[0]] = comp
    if modal_basis is not None:
        # the driver sled rests deflected by its pin reactions (gravity itself, a uniform field,
        # excites no mean-axis mode): q = Phi_pin_z^T W / w^2, and the slipper springs follow u_pin
        w2 = (2 * math.pi * np.asarray(modal_basis.freq_hz)) ** 2
        phiz = {c: modal_basis.node_phi(f"pin_{c}")[2] for c in CORNERS}
        q = sum(phiz[c] * static[("driver", c)][0] * sl.compliance_stiffness for c in CORNERS) / w2
        for j, name in enumerate(mode_names):
            qpos[model.joint(name).qposadr[0]] = q[j]
        for c in CORNERS:
            qpos[model.joint(f"driver/pins_{c}/slide").qposadr[0]] += float(phiz[c] @ q)
    spec.add_key(name="rest", qpos=qpos.tolist(), time=0.0)
    return Built(spec=spec, profile=prof, thrust_breaks=breaks, thrust_coef=coef, modal=modal_basis,
                 initial_qpos=qpos)


def joint_map(s: Scenario) -> list[dict]:
    """One entry per pair of the 001 paper's Table 2 (+ the stop): paper name, type, bodies, realisation."""
    out = []
    for sled in SLEDS:
        L = SLED_LETTER[sled]
        paper_body = "Driver-sled" if sled == "driver" else "Product-sled"
        for c in CORNERS:
            C = c.upper()
            out.append(dict(
                paper_name=f"{L}-Pin-{C}", type="revolute", body1=paper_body, body2=f"Pin{L}-{C}",
                mujoco_bodies=[sled, f"{sled}/pin_{c}"], mujoco_elements=[f"joint:{sled}/pin_{c}"],
                axis_sled_frame=[1, 0, 0], free=["rotation about X (roll of the slipper relative to the sled)"],
                constrained=["x", "y", "z", "rotation about Y", "rotation about Z"],
                why="tree hinge: exact. The pin axis is longitudinal (X): the slipper wraps the rail head and cannot "
                    "roll on it (planar pair), so the sled's roll must be free relative to its slippers and is carried "
                    "by the left/right vertical forces across the gauge, as on a real sled. A lateral (Y) pin would "
                    "let each 0.3 m slipper pitch freely under thrust and friction moments until it wedges between "
                    "rail top and hook (3 mm over 0.3 m): the slipper follows the sled's pitch instead."))
            out.append(dict(
                paper_name=f"PinS_{L}_{C}", type="cylindrical", body1=f"Pin{L}-{C}", body2=f"Slider-{L}-{C}",
                mujoco_bodies=[f"{sled}/pin_{c}", f"{sled}/slider_{c}"],
                mujoco_elements=[f"joint:{sled}/pins_{c}/slide", f"joint:{sled}/pins_{c}/rotate"],
                axis_sled_frame=[0, 0, 1], free=["translation along Z (carries the slipper compliance)", "rotation about Z"],
                constrained=["x", "y", "rotation about X", "rotation about Y"],
                why="tree slide + hinge about the vertical axis: exact. A free vertical slide would leave the sled "
                    "unsupported, so the translation carries the slipper compliance spring-damper "
                    "(slipper.compliance_*), applied by the plugin and coupled to the driver sled's modes "
                    "(REFERENCE §2: ~1e8 N/m between slipper and sled is what keeps contacts physical)."))
            rail = "L-rail" if c[0] == "l" else "R-rail"
            out.append(dict(
                paper_name=f"Contact-S-{L}-{C}", type="contact", body1=f"Slider-{L}-{C}", body2=f"Ground.{rail}",
                mujoco_bodies=[f"{sled}/slider_{c}", "world"],
                mujoco_elements=[f"plugin:sled/contact/{sled}/slider_{c}",
                                 f"site:{sled}/slider_{c}/rear", f"site:{sled}/slider_{c}/front"],
                axis_sled_frame=[0, 0, 1], free=["separation within the clearances"], constrained=[],
                why="Adams IMPACT + friction at the shoe's rear and front edges against the rail top, the rail-head "
                    "underside (hook, after slipper.vertical_clearance) and in 'gap' guidance the rail-head sides."))
            planar = [c]
            if sled == "driver":
                # Table 2 names the driver's planar pairs per side: S-D-LF/B, S-D-RF/B
                if c[1] == "b":
                    continue
                planar = [c, c[0] + "b"]
            out.append(dict(
                paper_name=f"S-{L}-{C}" + ("/B" if len(planar) == 2 else ""), type="planar",
                body1="/".join(f"Slider-{L}-{p.upper()}" for p in planar), body2=f"Ground.{rail}",
                mujoco_bodies=[f"{sled}/slider_{p}" for p in planar] + ["world"],
                mujoco_elements=[f"plugin:sled/guide/{sled}/slider_{p}" for p in planar] + [f"geom:ground/rail_{c[0]}"],
                axis_sled_frame=[0, 1, 0], free=["x", "z", "rotation about Y (pitch)"],
                constrained=["y (lateral, guidance='planar'; rail-side IMPACT contact in 'gap')", "rotation about X (roll)",
                             "rotation about Z (yaw)"],
                why="MuJoCo has no planar equality (REFERENCE §7) and a weld closure per slider costs ~18 us/step: "
                    "a stiff bilateral guide (spring-damper) inside the native plugin holds y, roll and yaw; "
                    "vertical and longitudinal motion and pitch stay free so the vertical load passes through the "
                    "contact law, never through a rigid constraint."))
    for side in ("L", "R"):
        out.append(dict(
            paper_name=f"Damper-{side}", type="contact", body1="Driver-sled", body2="Product-sled",
            mujoco_bodies=["driver", "product"],
            mujoco_elements=[f"plugin:sled/bumper/damper_{side.lower()}", f"site:driver/damper_{side.lower()}",
                             f"site:product/damper_{side.lower()}"],
            axis_sled_frame=[1, 0, 0], free=["separation (push only)"], constrained=[],
            why="push-only spring-damper with its own gap (coupling.*), in the plugin, coupled to the driver modes."))
    out.append(dict(
        paper_name="Stop", type="contact", body1="Product-sled.Stop", body2="Ground.Spring-damper",
        mujoco_bodies=["product", "world"], mujoco_elements=["plugin:sled/bumper/stop", "site:product/stop"],
        axis_sled_frame=[1, 0, 0], free=["separation (push only)"], constrained=[],
        why="push-only spring-damper at track position stop.x (the arresting buffer)."))
    out.append(dict(
        paper_name="Fixed-P-T", type="fixed", body1="Product-sled", body2="Turntable",
        mujoco_bodies=["product", "product/turntable"], mujoco_elements=["body:product/turntable"],
        axis_sled_frame=[0, 0, 0], free=[], constrained=["x", "y", "z", "rotation about X", "Y", "Z"],
        why="child body without joints: welded exactly, no constraint cost."))
    out.append(dict(
        paper_name="Fixed-D-R", type="fixed", body1="Driver-sled", body2="Rocket",
        mujoco_bodies=["driver", "driver/rocket"], mujoco_elements=["body:driver/rocket"],
        axis_sled_frame=[0, 0, 0], free=[], constrained=["x", "y", "z", "rotation about X", "Y", "Z"],
        why="child body without joints: welded exactly; thrust acts at site driver/nozzle along thrust.axis."))
    return out


def write_outputs(s: Scenario, out_xml: Path, modal_basis=None) -> dict:
    """Write the generated MJCF and the joint map next to it (models/<name>.xml, .joints.json)."""
    built = build(s, modal_basis)
    out_xml = Path(out_xml)
    xml = built.spec.to_xml()
    out_xml.write_text(xml)
    jm = out_xml.with_suffix(".joints.json")
    jm.write_text(json.dumps({"scenario": s.name, "pairs": joint_map(s)}, indent=2) + "\n")
    return {"xml": str(out_xml), "joints": str(jm)}
