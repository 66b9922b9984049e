"""External loads on the sleds: rocket thrust (Akima spline, burnt mass) and aerodynamic drag.

Per-step forces are evaluated in the native MuJoCo plugin, so every law here can be exported in a
form the C code evaluates exactly: thrust as piecewise-cubic coefficients (`thrust_pieces`, with
`eval_pieces` as the reference evaluation the C code must reproduce), drag as a quadratic
coefficient or a linear-interpolation table (`DragLaw.quadratic_coefficient`, `DragLaw.as_table`).

Thrust follows Adams' AKISPL(time - ignition) (REFERENCE §2), which is Akima interpolation, the
scheme of `scipy.interpolate.Akima1DInterpolator`. Outside [ignition, ignition + last table time]
the thrust is exactly 0 (scipy would give NaN). The spline is not clipped: Akima barely overshoots,
but a badly sampled table can dip below 0 between points; the reference curve is checked for that.

Validation errors are `InputError`s whose field is `<where>.<attribute>`, `where` being an
optional constructor argument (e.g. ``Motor(..., where="loads.motors[0]")``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import InitVar, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.interpolate import Akima1DInterpolator

from rocketsled_mb.errors import InputError

RHO_AIR_KG_M3 = 1.225  # ISA sea level

# Breakpoints of different motors closer than this are merged in `thrust_pieces`, so that float
# round-off in ignition + time does not create sliver pieces in the exported table.
_BREAK_MERGE_S = 1e-9

_TIME_UNITS = {"time_s": 1.0, "time_ms": 1e-3}
_THRUST_UNITS = {"thrust_n": 1.0, "thrust_kn": 1e3, "thrust_lbf": 4.4482216152605}


def _float_tuple(values, field: str, expected: str) -> tuple[float, ...]:
    """Coerce a 1-D sequence of numbers to a tuple of floats, or raise InputError."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InputError(field, values, expected) from None
    if arr.ndim != 1:
        raise InputError(field, values, expected)
    return tuple(float(x) for x in arr)


def _columns(obj, where: str, xname: str, yname: str, xwhat: str, ywhat: str):
    """A two-column table given as attributes xname, yname of obj: tuples of floats, >= 2 rows, equal length."""
    x = _float_tuple(getattr(obj, xname), f"{where}.{xname}", f"a 1-D sequence of {xwhat}")
    y = _float_tuple(getattr(obj, yname), f"{where}.{yname}", f"a 1-D sequence of {ywhat}")
    if len(x) < 2:
        raise InputError(f"{where}.{xname}", getattr(obj, xname), "at least 2 points")
    if len(y) != len(x):
        raise InputError(f"{where}.{yname}", getattr(obj, yname), f"{len(x)} values, as many as {xname}")
    return x, y


def _finite_scalar(value, field: str, expected: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(field, value, expected) from None
    if not math.isfinite(x):
        raise InputError(field, value, expected)
    return x


@dataclass(frozen=True)
class Motor:
    """One rocket motor: thrust table (time since ignition [s], thrust [N]) and ignition time [s];
    propellant mass [kg] burnt at a constant rate over the table's span (optional, 0 = ignore).

    Tables: equal lengths >= 2, times strictly increasing from exactly 0, thrust finite and >= 0.
    """

    time_s: tuple[float, ...]
    thrust_n: tuple[float, ...]
    ignition_s: float = 0.0
    propellant_kg: float = 0.0
    name: str = "motor"
    where: InitVar[str] = "motor"

    def __post_init__(self, where: str) -> None:
        t, f = _columns(self, where, "time_s", "thrust_n", "times [s]", "thrusts [N]")
        ta, fa = np.array(t), np.array(f)
        if not np.all(np.isfinite(ta)):
            raise InputError(f"{where}.time_s", self.time_s, "finite times")
        if ta[0] != 0.0:
            raise InputError(f"{where}.time_s", self.time_s, "first time exactly 0 (time since ignition)")
        if not np.all(np.diff(ta) > 0):
            raise InputError(f"{where}.time_s", self.time_s, "strictly increasing times")
        if not np.all(np.isfinite(fa)) or np.any(fa < 0):
            raise InputError(f"{where}.thrust_n", self.thrust_n, "finite thrusts >= 0 [N]")
        ign = _finite_scalar(self.ignition_s, f"{where}.ignition_s", "a finite time >= 0 [s]")
        if ign < 0:
            raise InputError(f"{where}.ignition_s", self.ignition_s, "a finite time >= 0 [s]")
        mp = _finite_scalar(self.propellant_kg, f"{where}.propellant_kg", "a finite mass >= 0 [kg]")
        if mp < 0:
            raise InputError(f"{where}.propellant_kg", self.propellant_kg, "a finite mass >= 0 [kg]")
        # Frozen: normalise through object.__setattr__ so equal inputs compare and hash equal.
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "thrust_n", f)
        object.__setattr__(self, "ignition_s", ign)
        object.__setattr__(self, "propellant_kg", mp)
        object.__setattr__(self, "_spline", Akima1DInterpolator(ta, fa))

    @property
    def burn_time(self) -> float:
        """Duration of the table (= burn) [s]."""
        return self.time_s[-1]

    @property
    def spline(self) -> Akima1DInterpolator:
        """The Akima spline in time since ignition (a PPoly: `.x` [s], `.c` shape (4, n-1))."""
        return self._spline

    def thrust(self, t) -> np.ndarray:
        """Thrust [N] at simulation time t [s] (scalar or array, same shape out).

        AKISPL(t - ignition) on the closed interval [ignition, ignition + burn_time], exactly 0
        outside; NaN times give NaN.
        """
        t = np.asarray(t, dtype=float)
        tau = t - self.ignition_s
        inside = (tau >= 0.0) & (tau <= self.burn_time)
        out = np.where(inside, self._spline(np.clip(tau, 0.0, self.burn_time)), 0.0)
        return np.where(np.isnan(t), np.nan, out)

    def impulse(self) -> float:
        """Total impulse ∫F dt of the spline over the burn [N·s] (exact polynomial integral)."""
        return float(self._spline.integrate(0.0, self.burn_time))

    def burn_rate(self) -> float:
        """Propellant mass flow [kg/s] = propellant_kg / burn_time (0 when no propellant given)."""
        return self.propellant_kg / self.burn_time

    def propellant_left(self, t) -> np.ndarray:
        """Propellant mass [kg] left at simulation time t [s]: full before ignition, 0 after burnout."""
        tau = np.clip(np.asarray(t, dtype=float) - self.ignition_s, 0.0, self.burn_time)
        return self.propellant_kg - self.burn_rate() * tau


def read_motor_csv(path, name=None, ignition_s=0.0, propellant_kg=0.0, where=None) -> Motor:
    """Read a thrust table from a CSV file into a Motor.

    The header names the units: one time column (`time_s` or `time_ms`) and one thrust column
    (`thrust_n`, `thrust_kn` or `thrust_lbf`), case-insensitive; other columns are ignored. Blank
    lines are skipped. `name` defaults to the file stem; `where` (error field prefix) to the path.
    """
    path = Path(path)
    where = str(path) if where is None else where
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(where, str(path), f"a readable CSV file ({exc.strerror})") from None
    rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
    if not rows:
        raise InputError(where, str(path), "a CSV file with a header and data rows")
    header = [c.strip().lower() for c in rows[0]]
    time_cols = [i for i, c in enumerate(header) if c in _TIME_UNITS]
    thrust_cols = [i for i, c in enumerate(header) if c in _THRUST_UNITS]
    for prefix, cols, units in (("time", time_cols, _TIME_UNITS), ("thrust", thrust_cols, _THRUST_UNITS)):
        unknown = [c for c in header if c.startswith(prefix) and c not in units]
        if unknown or len(cols) != 1:
            raise InputError(f"{where}.header", rows[0], f"exactly one of {sorted(units)}")
    it, iF = time_cols[0], thrust_cols[0]
    t_scale, f_scale = _TIME_UNITS[header[it]], _THRUST_UNITS[header[iF]]
    times, thrusts = [], []
    for lineno, row in enumerate(rows[1:], start=2):
        try:
            times.append(float(row[it]) * t_scale)
            thrusts.append(float(row[iF]) * f_scale)
        except (IndexError, ValueError):
            raise InputError(f"{where}:row {lineno}", row, "numbers in the time and thrust columns") from None
    return Motor(tuple(times), tuple(thrusts), ignition_s=ignition_s, propellant_kg=propellant_kg,
                 name=path.stem if name is None else name, where=where)


def _shift_cubic(c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Re-expand cubics c (m, 4) given in τ about x_i to the same cubics about x_i + d (m,)."""
    a0, a1, a2, a3 = c.T
    return np.stack([
        a0,
        3 * a0 * d + a1,
        (3 * a0 * d + 2 * a1) * d + a2,
        ((a0 * d + a1) * d + a2) * d + a3,
    ], axis=1)


def thrust_pieces(motors: Sequence[Motor]) -> tuple[np.ndarray, np.ndarray]:
    """Summed thrust of all motors as one piecewise cubic on the union of all (shifted) breakpoints:
    breaks (n+1,) [s] and coefficients (n, 4) [N/s^3, N/s^2, N/s, N] in local power form
    f = c0·τ³+c1·τ²+c2·τ+c3, τ = t − breaks[i]; zero pieces before/between/after burns are included
    explicitly so that the function is exactly 0 there.

    "Before" is a zero piece from t = 0 to the first ignition (when that is > 0), "between" any gap
    where no motor burns; after the last burnout `eval_pieces` gives 0 (outside the breaks).
    Pieces are closed on the left, so at a burnout time inside the table the value is that of the
    next piece; this differs from the sum of `Motor.thrust` (closed at burnout) only at that instant
    and only for a motor whose table ends above 0.
    """
    if isinstance(motors, Motor) or len(motors) == 0:
        raise InputError("motors", motors, "a non-empty sequence of Motor")
    for i, m in enumerate(motors):
        if not isinstance(m, Motor):
            raise InputError(f"motors[{i}]", m, "a Motor")
    raw = [np.asarray(m.spline.x) + m.ignition_s for m in motors]
    start = min(0.0, min(r[0] for r in raw))
    cand = np.unique(np.concatenate([[start], *raw]))
    breaks = cand[np.concatenate([[True], np.diff(cand) > _BREAK_MERGE_S])]
    mid = 0.5 * (breaks[:-1] + breaks[1:])
    coef = np.zeros((len(breaks) - 1, 4))
    for m, x in zip(motors, raw):
        # A motor contributes to a union piece when the piece's midpoint lies in its burn.
        on = (mid > x[0]) & (mid < x[-1])
        piece = np.searchsorted(x, mid[on], side="right") - 1
        coef[on] += _shift_cubic(np.asarray(m.spline.c)[:, piece].T, breaks[:-1][on] - x[piece])
    return breaks, coef


def eval_pieces(breaks, coef, t) -> np.ndarray:
    """Reference evaluation of `thrust_pieces` output (what the C code reproduces) at times t [s].

    breaks (n+1,) increasing, coef (n, 4); piece i covers [breaks[i], breaks[i+1]) and the last one
    also its right end; 0 outside [breaks[0], breaks[-1]]; NaN times give NaN. Horner in τ.
    """
    breaks = np.asarray(breaks, dtype=float)
    coef = np.asarray(coef, dtype=float)
    if breaks.ndim != 1 or len(breaks) < 2 or not np.all(np.diff(breaks) > 0):
        raise InputError("breaks", breaks, "a strictly increasing 1-D array of >= 2 times [s]")
    if coef.shape != (len(breaks) - 1, 4):
        raise InputError("coef", coef.shape, f"shape ({len(breaks) - 1}, 4)")
    t = np.asarray(t, dtype=float)
    i = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(coef) - 1)
    tau = t - breaks[i]
    c = coef[i]
    val = ((c[..., 0] * tau + c[..., 1]) * tau + c[..., 2]) * tau + c[..., 3]
    out = np.where((t >= breaks[0]) & (t <= breaks[-1]), val, 0.0)
    return np.where(np.isnan(t), np.nan, out)


def equivalent_thrust(thrust_n, t, sled_mass_kg, propellant_kg, burn_rate_kg_s) -> np.ndarray:
    """000 paper's constant-mass equivalent: F_eq = M·F/(M + Mr − k·t) (REFERENCE §6); exact for
    the acceleration only (drag and contact forces are not rescaled).

    thrust_n [N] and t [s, time since ignition] broadcast together; M = sled_mass_kg (the constant
    mass of the model) > 0, Mr = propellant_kg >= 0, k = burn_rate_kg_s >= 0. The burnt mass k·t is
    clamped to [0, Mr], so before ignition and after burnout the mass is M + Mr and M.
    With several motors igniting at different times, sum `Motor.propellant_left` instead.
    """
    M = _finite_scalar(sled_mass_kg, "sled_mass_kg", "a finite mass > 0 [kg]")
    if M <= 0:
        raise InputError("sled_mass_kg", sled_mass_kg, "a finite mass > 0 [kg]")
    Mr = _finite_scalar(propellant_kg, "propellant_kg", "a finite mass >= 0 [kg]")
    if Mr < 0:
        raise InputError("propellant_kg", propellant_kg, "a finite mass >= 0 [kg]")
    k = _finite_scalar(burn_rate_kg_s, "burn_rate_kg_s", "a finite rate >= 0 [kg/s]")
    if k < 0:
        raise InputError("burn_rate_kg_s", burn_rate_kg_s, "a finite rate >= 0 [kg/s]")
    F = np.asarray(thrust_n, dtype=float)
    burnt = np.clip(k * np.asarray(t, dtype=float), 0.0, Mr)
    return M * F / (M + Mr - burnt)


def bernoulli_pressure(v_mps, rho=None, chinese_code=False) -> np.ndarray:
    """Dynamic pressure q = ½ρv² [Pa] (ρ defaults to 1.225 kg/m³); chinese_code=True gives the 001
    paper's w = v²/1600 kN/m² (56.25 kN/m² at 300 m/s), returned in Pa; it equals ½ρv² with
    ρ = 1.25 kg/m³, so `rho` must not be given with it.
    """
    v = np.asarray(v_mps, dtype=float)
    if chinese_code:
        if rho is not None:
            raise InputError("rho", rho, "None with chinese_code=True (the code formula fixes ρ)")
        return v * v / 1600.0 * 1e3
    rho = RHO_AIR_KG_M3 if rho is None else _finite_scalar(rho, "rho", "a finite density > 0 [kg/m^3]")
    if rho <= 0:
        raise InputError("rho", rho, "a finite density > 0 [kg/m^3]")
    return 0.5 * rho * v * v


@dataclass(frozen=True)
class DragLaw:
    """Aerodynamic drag of one sled: either cd·area with air density (F = q·cd·A, q = ½ρv²) or a
    table speed [m/s] → force [N] (e.g. from CFD).

    Table form: speeds >= 0 strictly increasing, forces finite >= 0, >= 2 points; linear
    interpolation between points; below the first speed linear from (0 m/s, 0 N) — drag vanishes at
    rest; above the last speed constant drag area (F ∝ v², F = F_last·(v/v_last)²), since constant
    extrapolation would under-predict drag for a sled that outruns the CFD table. rho is unused.
    Negative speeds are an error: `force` returns the magnitude, the caller applies it against
    the motion.
    """

    cd: float | None = None
    area_m2: float | None = None
    rho_kg_m3: float = RHO_AIR_KG_M3
    speed_mps: tuple[float, ...] | None = None
    force_n: tuple[float, ...] | None = None
    where: InitVar[str] = "drag"

    def __post_init__(self, where: str) -> None:
        coeff = self.cd is not None or self.area_m2 is not None
        table = self.speed_mps is not None or self.force_n is not None
        if coeff == table:
            raise InputError(where, {"cd": self.cd, "area_m2": self.area_m2, "speed_mps": self.speed_mps,
                                     "force_n": self.force_n},
                             "either cd and area_m2, or speed_mps and force_n (exactly one form)")
        if coeff:
            for attr in ("cd", "area_m2", "rho_kg_m3"):
                val = getattr(self, attr)
                x = None if val is None else _finite_scalar(val, f"{where}.{attr}", "a finite value > 0")
                if x is None or x <= 0:
                    raise InputError(f"{where}.{attr}", val, "a finite value > 0")
                object.__setattr__(self, attr, x)
            return
        for attr in ("speed_mps", "force_n"):
            if getattr(self, attr) is None:
                raise InputError(f"{where}.{attr}", None, "a table (given with the other column)")
        v, f = _columns(self, where, "speed_mps", "force_n", "speeds [m/s]", "forces [N]")
        va, fa = np.array(v), np.array(f)
        if not np.all(np.isfinite(va)) or va[0] < 0 or not np.all(np.diff(va) > 0):
            raise InputError(f"{where}.speed_mps", self.speed_mps, "finite speeds >= 0, strictly increasing")
        if not np.all(np.isfinite(fa)) or np.any(fa < 0):
            raise InputError(f"{where}.force_n", self.force_n, "finite forces >= 0 [N]")
        object.__setattr__(self, "speed_mps", v)
        object.__setattr__(self, "force_n", f)

    @property
    def quadratic_coefficient(self) -> float | None:
        """k = ½ρ·cd·A [N·s²/m²] so that F = k·v² exactly (cd form); None for the table form."""
        if self.cd is None:
            return None
        return 0.5 * self.rho_kg_m3 * self.cd * self.area_m2

    def force(self, v_mps) -> np.ndarray:
        """Drag magnitude [N] at speed v_mps [m/s] >= 0 (scalar or array), to be applied against the motion."""
        v = np.asarray(v_mps, dtype=float)
        if np.any(np.isnan(v)) or np.any(v < 0):
            raise InputError("v_mps", v_mps if v.size <= 8 else f"array with min {np.nanmin(v)}",
                             "speeds >= 0 [m/s] (force is a magnitude)")
        k = self.quadratic_coefficient
        if k is not None:
            return k * v * v
        vs, fs = np.array(self.speed_mps), np.array(self.force_n)
        if vs[0] > 0:
            vs, fs = np.concatenate([[0.0], vs]), np.concatenate([[0.0], fs])
        inner = np.interp(v, vs, fs)
        return np.where(v > vs[-1], fs[-1] * (v / vs[-1]) ** 2, inner)

    def as_table(self, v_max, n=256) -> tuple[np.ndarray, np.ndarray]:
        """Speed grid [m/s] and drag [N] for the C code's linear interpolation on [0, v_max].

        The grid is n uniform points on [0, v_max] merged with the table's own speeds below v_max,
        so the table form is reproduced exactly inside its range (no kinks cut off). Where the law
        is quadratic (cd form, or table extrapolation above its last speed) linear interpolation
        over a step h over-estimates by at most F''·h²/8 = k·h²/4 (mid-step), i.e.
        ≤ F(v_max)/(4(n−1)²) (3.8e-6 of the peak at n = 256). Prefer `quadratic_coefficient` for the cd form: it is exact.
        """
        vmax = _finite_scalar(v_max, "v_max", "a finite speed > 0 [m/s]")
        if vmax <= 0:
            raise InputError("v_max", v_max, "a finite speed > 0 [m/s]")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError("n", n, "an integer >= 2")
        grid = np.linspace(0.0, vmax, int(n))
        if self.speed_mps is not None:
            knots = np.array(self.speed_mps)
            grid = np.unique(np.concatenate([grid, knots[knots < vmax]]))
        return grid, self.force(grid)
