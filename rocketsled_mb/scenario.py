"""Scenario files: one TOML file parsed once into frozen dataclasses in SI units, checked at the entry.

Every dimensional value in the file carries its unit ("3 mm", "1e8 N/mm^2.2"); it is converted
here and nowhere else. Errors name the field (dotted path), the value and what was expected.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from rocketsled_mb.errors import InputError
from rocketsled_mb.units import to_si

_REQUIRED = object()


def q(unit: str, default=_REQUIRED, positive: bool = False, nonneg: bool = False, doc: str = ""):
    """A scenario field in `unit` (SI expression; "" = dimensionless number)."""
    kw = {} if default is _REQUIRED else {"default": default}
    return field(metadata={"unit": unit, "positive": positive, "nonneg": nonneg, "doc": doc}, **kw)


def opt(default=_REQUIRED, choices: tuple | None = None, doc: str = ""):
    """A non-quantity field (string, bool, int, nested section)."""
    kw = {} if default is _REQUIRED else ({"default_factory": default} if callable(default) else {"default": default})
    return field(metadata={"choices": choices, "doc": doc}, **kw)


# Adams contact presets: the paper's numbers in Adams' two usual unit systems (REFERENCE §2).
CONTACT_PRESETS = {
    "adams-mm": {"stiffness": "1e8 N/mm^2.2", "damping": "1e4 N*s/mm"},
    "adams-m": {"stiffness": "1e8 N/m^2.2", "damping": "1e4 N*s/m"},
}


@dataclass(frozen=True, kw_only=True)
class Run:
    duration: float = q("s", positive=True)
    dt: float = q("s", positive=True)
    output_rate: float = q("Hz", positive=True)
    substeps: int = opt(10, doc="contact sub-cycles per MuJoCo step")


@dataclass(frozen=True, kw_only=True)
class Environment:
    gravity: float = q("m/s^2", positive=True)
    air_density: float = q("kg/m^3", positive=True)


@dataclass(frozen=True, kw_only=True)
class Track:
    spectrum: str = opt(choices=("fra1", "fra2", "fra3", "fra4", "fra5", "fra6", "german-low", "german-high",
                                 "points", "file", "none"))
    seed: int = opt(0)
    band: tuple = q("m", (1.524, 304.8), positive=True)
    start: float = q("m", -20.0)
    length: float = q("m", positive=True)
    grid: float = q("m", 0.05, positive=True)
    gauge: float = q("m", positive=True)
    rail_head_width: float = q("m", 0.07, positive=True)
    rail_head_height: float = q("m", 0.04, positive=True)
    sleeper_spacing: float = q("m", 0.5, positive=True)
    sleeper_sag: float = q("m", 0.0, nonneg=True)
    alignment: bool = opt(True)
    rails: str = opt("independent", choices=("independent", "identical"),
                     doc="identical: both rails carry the left rail's profile (the paper's symmetric half model: no cross-level)")
    fade_in: float = q("m", 2.0, nonneg=True, doc="irregularity faded in over this length ahead of the front slipper")
    points_n: int = opt(20)
    file: str = opt("")
    file_unit: str = opt("m")


@dataclass(frozen=True, kw_only=True)
class Contact:
    model: str = opt("impact", choices=("impact", "revise"))
    preset: str = opt("", choices=("", "adams-mm", "adams-m"))
    stiffness: float = q("", doc="N/m^exponent; unit handled with the exponent")
    exponent: float = q("", positive=True)
    damping: float = q("N*s/m", nonneg=True)
    penetration_max: float = q("m", positive=True)
    mu_static: float = q("", nonneg=True)
    mu_dynamic: float = q("", nonneg=True)
    v_stiction: float = q("m/s", positive=True)
    v_friction: float = q("m/s", positive=True)
    guidance: str = opt("planar", choices=("planar", "gap"))
    guide_lateral_stiffness: float = q("N/m", positive=True)
    guide_lateral_damping: float = q("N*s/m", nonneg=True)
    guide_roll_stiffness: float = q("N*m/rad", positive=True)
    guide_roll_damping: float = q("N*m*s/rad", nonneg=True)
    guide_yaw_stiffness: float = q("N*m/rad", positive=True)
    guide_yaw_damping: float = q("N*m*s/rad", nonneg=True)
    # model = "revise" (000 paper): IMPACT against the rail's base level + the revise force of the
    # irregularity at `revise_nodes` nodes per shoe; stiffness/damping are for a whole sled (4 shoes)
    revise_stiffness: float = q("N/m", 2.283e8, positive=True, doc="000 paper: 2.283e5 N/mm for the whole sled")
    revise_damping: float = q("N*s/m", 0.0, nonneg=True)
    revise_nodes: int = opt(60)
    revise_curve: str = opt("", doc="CSV impact velocity -> deformation (velocity_mps, deformation_m)")
    revise_mode: str = opt("revised", choices=("revised", "theoretical"))
    revise_base_wavelength: float = q("m", 20.0, positive=True,
                                      doc="the rail's base level: its waves longer than this, which the shoes follow")


@dataclass(frozen=True, kw_only=True)
class Slipper:
    length: float = q("m", positive=True)
    width: float = q("m", positive=True)
    height: float = q("m", positive=True)
    mass: float = q("kg", 0.0, nonneg=True, doc="0: from the box volume and density")
    density: float = q("kg/m^3", 7850.0, positive=True)
    pin_height: float = q("m", positive=True, doc="pin axis above the shoe bottom")
    pin_radius: float = q("m", 0.03, positive=True)
    pin_length: float = q("m", 0.12, positive=True)
    pin_mass: float = q("kg", 0.0, nonneg=True)
    vertical_clearance: float = q("m", positive=True)
    lateral_clearance: float = q("m", positive=True)
    compliance_stiffness: float = q("N/m", positive=True)
    compliance_damping: float = q("N*s/m", nonneg=True)


@dataclass(frozen=True, kw_only=True)
class RigidPart:
    """A rigid body fixed to a sled (rocket, turntable): mass, centre of mass, principal inertia (sled axes)."""
    mass: float = q("kg", positive=True)
    com: tuple = q("m")
    inertia: tuple = q("kg*m^2", positive=True)
    size: tuple = q("m", (0.5, 0.3, 0.3), positive=True, doc="visual box (or cylinder length, diameter)")


@dataclass(frozen=True, kw_only=True)
class SledBody:
    mass: float = q("kg", positive=True)
    com: tuple = q("m")
    inertia: tuple = q("kg*m^2", positive=True)
    slipper_x: tuple = q("m", doc="back and front slipper positions")
    x_back: float = q("m")
    x_front: float = q("m")
    deck_z: float = q("m", positive=True)
    deck_height: float = q("m", positive=True)


@dataclass(frozen=True, kw_only=True)
class Coupling:
    """Damper-L/R: push-only spring-dampers between the driver's front and the product's rear."""
    stiffness: float = q("N/m", positive=True)
    damping: float = q("N*s/m", nonneg=True)
    gap: float = q("m", nonneg=True)
    y: float = q("m", positive=True)
    z: float = q("m", positive=True)
    driver_x: float = q("m")
    product_x: float = q("m")


@dataclass(frozen=True, kw_only=True)
class Stop:
    """Product-sled stop against the ground spring-damper at track position x."""
    x: float = q("m")
    product_x: float = q("m")
    z: float = q("m", positive=True)
    stiffness: float = q("N/m", positive=True)
    damping: float = q("N*s/m", nonneg=True)


@dataclass(frozen=True, kw_only=True)
class MotorSpec:
    file: str = opt()
    ignition: float = q("s", 0.0, nonneg=True)
    propellant_mass: float = q("kg", 0.0, nonneg=True)


@dataclass(frozen=True, kw_only=True)
class Thrust:
    burn_model: str = opt("equivalent", choices=("equivalent", "varying", "none"))
    point: tuple = q("m", doc="nozzle-axis point on the driver sled")
    axis: tuple = q("", (1.0, 0.0, 0.0))
    motors: tuple = opt(())


@dataclass(frozen=True, kw_only=True)
class DragSpec:
    cd: float = q("", 0.0, nonneg=True)
    area: float = q("m^2", 0.0, nonneg=True)
    table: str = opt("", doc="CSV speed_mps,force_n instead of cd·area")
    cop: tuple = q("m", doc="centre of pressure, sled frame")


@dataclass(frozen=True, kw_only=True)
class Drag:
    driver: DragSpec = opt()
    product: DragSpec = opt()


@dataclass(frozen=True, kw_only=True)
class Flex:
    enabled: bool = opt(False)
    n_modes: int = opt(8)
    f_max: float = q("Hz", 0.0, nonneg=True, doc="0: use n_modes")
    damping: str = opt("adams", doc='"adams" or a ratio as a string, e.g. "0.02"')
    craig_bampton: bool = opt(False)
    element_size: float = q("m", 0.1, positive=True)
    rail_section: tuple = q("m", (0.2, 0.3, 0.01), positive=True, doc="side beams: width, height, wall")
    cross_section: tuple = q("m", (0.15, 0.2, 0.008), positive=True)
    post_section: tuple = q("m", (0.12, 0.12, 0.01), positive=True)
    cross_x: tuple = q("m", ())


@dataclass(frozen=True, kw_only=True)
class Accelerometer:
    name: str = opt()
    body: str = opt(choices=("driver", "product", "rocket", "turntable"))
    position: tuple = q("m")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    name: str = opt()
    description: str = opt("")
    run: Run = opt()
    environment: Environment = opt()
    track: Track = opt()
    contact: Contact = opt()
    slipper: Slipper = opt()
    driver: SledBody = opt()
    rocket: RigidPart = opt()
    product: SledBody = opt()
    turntable: RigidPart = opt()
    coupling: Coupling = opt()
    stop: Stop = opt()
    thrust: Thrust = opt()
    drag: Drag = opt()
    flex: Flex = opt(Flex)
    accelerometers: tuple = opt(())
    reference_accelerometer: str = opt("ref")
    source: str = opt("", doc="file the scenario came from (set by the loader)")


_LIST_ITEMS = {("Thrust", "motors"): MotorSpec, ("Scenario", "accelerometers"): Accelerometer}


def _nearest(name: str, options) -> str:
    m = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean '{m[0]}'?)" if m else ""


def _convert(cls, raw, path: str):
    if not isinstance(raw, dict):
        raise InputError(path or "scenario", raw, "a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in fields:
            raise InputError(f"{path}.{key}" if path else key, raw[key],
                             f"a known key of [{path or 'top level'}]{_nearest(key, fields)}")
    out = {}
    for name, f in fields.items():
        fp = f"{path}.{name}" if path else name
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise InputError(fp, None, "a value (this key is required)")
            continue
        val = raw[name]
        typ = hints[name]
        meta = f.metadata
        if "unit" in meta:
            unit = meta["unit"]
            if typ is tuple:
                if not isinstance(val, list):
                    raise InputError(fp, val, f"a list of quantities in {unit or 'plain numbers'}")
                conv = tuple(to_si(v, unit, f"{fp}[{i}]") for i, v in enumerate(val))
            elif unit == "" and name == "stiffness":
                conv = val  # resolved together with the exponent
            else:
                conv = to_si(val, unit, fp)
                if typ is int:
                    conv = int(conv)
            for x in (conv if isinstance(conv, tuple) else (conv,)):
                if isinstance(x, float) and meta.get("positive") and not x > 0:
                    raise InputError(fp, val, "a value > 0")
                if isinstance(x, float) and meta.get("nonneg") and not x >= 0:
                    raise InputError(fp, val, "a value >= 0")
            out[name] = conv
        elif dataclasses.is_dataclass(typ):
            out[name] = _convert(typ, val, fp)
        elif (cls.__name__, name) in _LIST_ITEMS:
            item = _LIST_ITEMS[(cls.__name__, name)]
            if not isinstance(val, list):
                raise InputError(fp, val, f"an array of tables [[{fp}]]")
            out[name] = tuple(_convert(item, v, f"{fp}[{i}]") for i, v in enumerate(val))
        else:
            want = {str: str, bool: bool, int: int}.get(typ, typ)
            if want is int and isinstance(val, bool) or not isinstance(val, want):
                raise InputError(fp, val, f"a {want.__name__}")
            choices = meta.get("choices")
            if choices and val not in choices:
                raise InputError(fp, val, f"one of {', '.join(repr(c) for c in choices)}{_nearest(val, choices)}")
            out[name] = val
    return cls(**out)


def _resolve_contact(raw: dict) -> None:
    """Fill preset values and convert the stiffness, whose unit depends on the exponent."""
    c = raw.get("contact")
    if not isinstance(c, dict):
        return
    preset = c.get("preset", "")
    if preset in CONTACT_PRESETS:
        for k, v in CONTACT_PRESETS[preset].items():
            c.setdefault(k, v)
    if "stiffness" in c and "exponent" in c:
        e = c["exponent"]
        if isinstance(e, bool) or not isinstance(e, (int, float)) or not e > 0:
            raise InputError("contact.exponent", e, "a plain number > 0")
        k = to_si(c["stiffness"], f"N/m**{float(e)!r}", "contact.stiffness")
        if not k > 0:
            raise InputError("contact.stiffness", c["stiffness"], "a value > 0")
        c["stiffness"] = k


def _set_override(raw: dict, assignment: str) -> None:
    """Apply one `section.key=value` override (value in TOML syntax; bare words are strings)."""
    if "=" not in assignment:
        raise InputError("--set", assignment, "section.key=value")
    key, text = assignment.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    node = raw
    parts = key.split(".")
    for p in parts[:-1]:
        if p not in node or not isinstance(node[p], dict):
            known = [k for k, v in node.items() if isinstance(v, dict)]
            raise InputError("--set", assignment, f"an existing section{_nearest(p, known)}")
        node = node[p]
    node[parts[-1]] = value


def _check(s: Scenario) -> None:
    """Consistency of values that are each fine alone."""
    if s.run.dt > s.run.duration:
        raise InputError("run.dt", s.run.dt, f"a step <= run.duration ({s.run.duration} s)")
    if s.run.output_rate * s.run.dt > 1.0 + 1e-12:
        raise InputError("run.output_rate", s.run.output_rate, f"<= 1/run.dt = {1 / s.run.dt:g} Hz")
    ratio = 1.0 / (s.run.output_rate * s.run.dt)
    if abs(ratio - round(ratio)) > 1e-6:
        raise InputError("run.output_rate", s.run.output_rate, "a rate whose period is a whole number of run.dt")
    if s.run.substeps < 1:
        raise InputError("run.substeps", s.run.substeps, "an integer >= 1")
    if len(s.track.band) != 2 or not s.track.band[0] < s.track.band[1]:
        raise InputError("track.band", s.track.band, "[shortest, longest] wavelength, shortest < longest")
    if s.contact.mu_dynamic > s.contact.mu_static:
        raise InputError("contact.mu_dynamic", s.contact.mu_dynamic, f"<= contact.mu_static ({s.contact.mu_static})")
    if not s.contact.v_stiction < s.contact.v_friction:
        raise InputError("contact.v_friction", s.contact.v_friction, f"> contact.v_stiction ({s.contact.v_stiction} m/s)")
    if s.slipper.pin_height <= s.slipper.height:
        raise InputError("slipper.pin_height", s.slipper.pin_height,
                         f"> slipper.height ({s.slipper.height} m): the pin sits above the slipper")
    if s.slipper.lateral_clearance >= s.track.rail_head_width:
        raise InputError("slipper.lateral_clearance", s.slipper.lateral_clearance, "smaller than track.rail_head_width")
    for name in ("driver", "product"):
        b: SledBody = getattr(s, name)
        for fld, n in (("com", 3), ("inertia", 3), ("slipper_x", 2)):
            if len(getattr(b, fld)) != n:
                raise InputError(f"{name}.{fld}", getattr(b, fld), f"{n} values")
        if not b.x_back < b.slipper_x[0] < b.slipper_x[1] < b.x_front:
            raise InputError(f"{name}.slipper_x", b.slipper_x,
                             f"back < front slipper, both inside [x_back, x_front] = [{b.x_back}, {b.x_front}] m")
        if b.deck_z <= s.slipper.pin_height:
            raise InputError(f"{name}.deck_z", b.deck_z, f"> slipper.pin_height ({s.slipper.pin_height} m)")
        I = b.inertia
        if I[0] + I[1] < I[2] or I[1] + I[2] < I[0] or I[0] + I[2] < I[1]:
            raise InputError(f"{name}.inertia", I, "principal moments satisfying the triangle inequality")
    if s.driver.slipper_x[0] != 0.0:
        raise InputError("driver.slipper_x", s.driver.slipper_x,
                         "back slipper at x = 0 m (frame origin at the midpoint of the two back slippers)")
    if not s.driver.x_front <= s.product.x_back:
        raise InputError("product.x_back", s.product.x_back, f">= driver.x_front ({s.driver.x_front} m)")
    if not s.coupling.driver_x <= s.coupling.product_x:
        raise InputError("coupling.product_x", s.coupling.product_x, f">= coupling.driver_x ({s.coupling.driver_x} m)")
    for part in ("rocket", "turntable"):
        p: RigidPart = getattr(s, part)
        if len(p.com) != 3 or len(p.inertia) != 3:
            raise InputError(f"{part}.com", p.com, "3 values each for com and inertia")
    if len(s.thrust.point) != 3 or len(s.thrust.axis) != 3 or math.hypot(*s.thrust.axis) == 0:
        raise InputError("thrust.axis", s.thrust.axis, "a nonzero 3-vector (and thrust.point 3 values)")
    if not s.thrust.motors:
        raise InputError("thrust.motors", (), "at least one [[thrust.motors]] table")
    for nm in ("driver", "product"):
        d: DragSpec = getattr(s.drag, nm)
        if bool(d.table) == (d.cd > 0 and d.area > 0):
            raise InputError(f"drag.{nm}", {"cd": d.cd, "area": d.area, "table": d.table},
                             "either cd and area (both > 0) or a table file")
    names = [a.name for a in s.accelerometers]
    if len(set(names)) != len(names):
        raise InputError("accelerometers", names, "unique names")
    if s.reference_accelerometer not in names:
        raise InputError("reference_accelerometer", s.reference_accelerometer, f"one of {names}")
    for i, a in enumerate(s.accelerometers):
        if len(a.position) != 3:
            raise InputError(f"accelerometers[{i}].position", a.position, "3 values")
    if s.track.spectrum == "file" and not s.track.file:
        raise InputError("track.file", "", "a CSV path when track.spectrum = 'file'")
    if s.track.grid * 4 > s.track.band[0]:
        raise InputError("track.grid", s.track.grid, f"<= band[0]/4 = {s.track.band[0] / 4} m to resolve the shortest wavelength")
    if s.contact.model == "revise":
        if not s.contact.revise_curve:
            raise InputError("contact.revise_curve", "", "a CSV (velocity, deformation) when contact.model = 'revise'")
        if s.contact.revise_nodes < 1:
            raise InputError("contact.revise_nodes", s.contact.revise_nodes, "an integer >= 1")
    if s.flex.enabled and s.flex.n_modes < 1 and s.flex.f_max <= 0:
        raise InputError("flex.n_modes", s.flex.n_modes, "a mode count >= 1 or a flex.f_max")


def resolve_path(s: Scenario, relative: str) -> Path:
    """A path written in the scenario, relative to the scenario file's folder."""
    p = Path(relative)
    if p.is_absolute() or not s.source:
        return p
    return Path(s.source).parent / p


def parse(raw: dict, source: str = "") -> Scenario:
    """Validate a raw scenario dict (as from TOML) into a Scenario."""
    raw = _deepcopy(raw)
    if source:
        raw["source"] = str(source)
    _resolve_contact(raw)
    s = _convert(Scenario, raw, "")
    _check(s)
    return s


def _deepcopy(x):
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    return x


def read_toml(path, field: str = "scenario", what: str = "an existing TOML file") -> dict:
    """A TOML file as a raw dict; a missing or malformed file is an InputError naming `field`."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(field, str(path), what) from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(field, str(path), f"valid TOML ({e})") from None


def apply_override(raw: dict, assignment: str) -> None:
    """Apply one `section.key=value` override (as `--set`) to a raw scenario dict in place."""
    _set_override(raw, assignment)


def load(path, overrides=()) -> Scenario:
    """Read a scenario TOML file, apply `section.key=value` overrides, validate."""
    raw = read_toml(path)
    for a in overrides:
        _set_override(raw, a)
    return parse(raw, source=str(path))


def replace(s: Scenario, **changes) -> Scenario:
    """Copy of a scenario with dotted-path overrides, e.g. replace(s, **{"track.seed": 3})."""
    out = s
    for key, val in changes.items():
        parts = key.split(".")
        out = _replace_path(out, parts, val)
    _check(out)
    return out


def _replace_path(obj, parts, val):
    if len(parts) == 1:
        return dataclasses.replace(obj, **{parts[0]: val})
    child = getattr(obj, parts[0])
    return dataclasses.replace(obj, **{parts[0]: _replace_path(child, parts[1:], val)})
