"""Units at the boundary: scenario quantities are strings like "1e8 N/mm^2.2", converted once to SI."""
from __future__ import annotations

import math

import pint

from rocketsled_mb.errors import InputError

UREG = pint.UnitRegistry()
UREG.define("g0 = 9.80665 m/s^2")  # standard gravity, for inputs written in g


def to_si(value, unit: str, field: str) -> float:
    """Convert a quantity string (e.g. "3 mm") to a float in `unit` (an SI unit expression).

    Plain numbers are accepted only for dimensionless fields (unit ""): a dimensional value must
    say its unit, since the papers mix mm and m (REFERENCE §2).
    """
    if isinstance(value, bool):
        raise InputError(field, value, f"a quantity in {unit or 'plain number'}")
    if unit == "":
        if isinstance(value, (int, float)):
            x = float(value)
        else:
            raise InputError(field, value, "a plain number (dimensionless)")
    else:
        if isinstance(value, (int, float)):
            raise InputError(field, value, f"a quantity with its unit, e.g. \"{value} {unit}\"")
        if not isinstance(value, str):
            raise InputError(field, value, f"a quantity string in units of {unit}")
        try:
            q = UREG.Quantity(value)
            x = float(q.to(unit).magnitude)
        except pint.DimensionalityError:
            raise InputError(field, value, f"a quantity convertible to {unit}") from None
        except Exception:
            raise InputError(field, value, f"a quantity string like \"1.5 {unit}\"") from None
    if not math.isfinite(x):
        raise InputError(field, value, "a finite number")
    return x
