"""Quantities with units in case files: ``"500 mm"``, ``"30 deg"``, ``"1 ms"``.

Every dimensional value in a case file is a string ``"<number> <unit>"`` (or a
list of them, or ``"<x> <y> <z> <unit>"`` for a vector); the unit must belong
to the key's dimension. Values convert to the internal units mm, s, degrees,
pixels.
"""

from __future__ import annotations

import math
import numbers
import re

from tomorecon.core.errors import TomoreconError

UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1000.0, "cm": 10.0, "mm": 1.0, "um": 1e-3, "µm": 1e-3},
    "angle": {"deg": 1.0, "rad": 180.0 / math.pi},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6},
    "velocity": {"m/s": 1000.0, "mm/s": 1.0, "um/s": 1e-3},
    "rate": {"1/s": 1.0, "Hz": 1.0},
    "angular_velocity": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "circulation": {"m^2/s": 1e6, "mm^2/s": 1.0},
    "pixels": {"px": 1.0},
}
INTERNAL = {"length": "mm", "angle": "deg", "time": "s", "velocity": "mm/s", "rate": "1/s",
            "angular_velocity": "rad/s", "circulation": "mm^2/s", "pixels": "px"}


def _finite(key: str, number: float) -> float:
    if not math.isfinite(number):
        raise TomoreconError(f"{key}: must be finite, got {number}")
    return number


def parse_quantity(key: str, value: object, dimension: str) -> float:
    """One quantity in internal units; ``key`` names it in errors."""
    table = UNITS[dimension]
    if isinstance(value, bool) or not isinstance(value, str):
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            raise TomoreconError(f"{key}: give a unit, e.g. \"{value} {INTERNAL[dimension]}\" "
                                 f"({dimension}: {', '.join(table)})")
        raise TomoreconError(f"{key}: expected a {dimension} such as \"1 {INTERNAL[dimension]}\", "
                             f"got {value!r}")
    parts = value.split()
    if len(parts) != 2:
        raise TomoreconError(f"{key}: expected \"<number> <unit>\", got {value!r}")
    number, unit = parts
    if unit not in table:
        raise TomoreconError(f"{key}: unit {unit!r} is not a {dimension}; use one of "
                             f"{', '.join(table)}")
    try:
        x = float(number)
    except ValueError:
        raise TomoreconError(f"{key}: {number!r} is not a number") from None
    return _finite(key, x * table[unit])


def parse_vector(key: str, value: object, dimension: str, n: int = 3) -> tuple[float, ...]:
    """``"x y z unit"`` or a list of n quantities."""
    if isinstance(value, str):
        parts = value.split()
        if len(parts) != n + 1:
            raise TomoreconError(f"{key}: expected \"{' '.join(['<number>'] * n)} <unit>\", "
                                 f"got {value!r}")
        unit = parts[-1]
        return tuple(parse_quantity(key, f"{p} {unit}", dimension) for p in parts[:-1])
    if isinstance(value, list) and len(value) == n:
        return tuple(parse_quantity(f"{key}[{i}]", v, dimension) for i, v in enumerate(value))
    raise TomoreconError(f"{key}: expected {n} quantities with units, got {value!r}")


def parse_number(key: str, value: object, *, minimum: float | None = None,
                 strict: bool = False, integer: bool = False) -> float:
    """A dimensionless number (counts, ppp, ...)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TomoreconError(f"{key}: expected a number, got {value!r}")
    if integer and not float(value).is_integer():
        raise TomoreconError(f"{key}: expected a whole number, got {value!r}")
    x = _finite(key, float(value))
    if minimum is not None and (x <= minimum if strict else x < minimum):
        raise TomoreconError(f"{key}: must be {'>' if strict else '>='} {minimum}, got {value!r}")
    return int(x) if integer else x


_NUMBER_UNIT = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S+)\s*")


def parse_quantity_text(key: str, text: object, dimension: str) -> float:
    """A quantity typed on a command line: ``0.1mm``, ``0.1 mm``, ``1ms``, ``100 um``.

    The same as :func:`parse_quantity` but the space between number and unit is
    optional.
    """
    if isinstance(text, str):
        m = _NUMBER_UNIT.fullmatch(text)
        if m is not None:
            text = f"{m.group(1)} {m.group(2)}"
    return parse_quantity(key, text, dimension)
