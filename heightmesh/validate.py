"""Option values checked in one place, for the library and the command line alike.

Each check returns the value or raises :class:`~heightmesh.errors.OptionError`
(exit 2) with a message naming the option and what it got; the CLI's option
callbacks (``heightmesh.cli.options``) turn that into click's usage message.
"""
from __future__ import annotations

import math

from .errors import OptionError


def _number(name: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise OptionError(f"{name} must be a number, got {value!r}") from None


def finite(name: str, value):
    """A finite number (not NaN or ±inf)."""
    if value is not None and not math.isfinite(_number(name, value)):
        raise OptionError(f"{name} must be a finite number, got {value}")
    return value


def nonneg(name: str, value):
    """A finite number >= 0."""
    if value is not None and not (math.isfinite(_number(name, value)) and value >= 0):
        raise OptionError(f"{name} must be a finite number >= 0, got {value}")
    return value


def positive(name: str, value):
    """A finite number > 0."""
    if value is not None and not (math.isfinite(_number(name, value)) and value > 0):
        raise OptionError(f"{name} must be a finite number > 0, got {value}")
    return value


def unit_interval(name: str, value):
    """A number in [0, 1]."""
    if value is not None and not (0.0 <= _number(name, value) <= 1.0):
        raise OptionError(f"{name} must be in [0, 1], got {value}")
    return value


def one_of(name: str, value, allowed):
    """One of ``allowed``."""
    if value is not None and value not in allowed:
        raise OptionError(f"{name} must be one of {', '.join(map(str, allowed))}, got {value}")
    return value


def at_least(name: str, value, lowest: int):
    """An integer >= ``lowest``."""
    if value is not None and int(value) < lowest:
        raise OptionError(f"{name} must be >= {lowest}, got {value}")
    return value


#: Deepest Web Mercator zoom level taken by ``--tile`` (a level-30 tile is 3.7 cm wide).
MAX_TILE_ZOOM = 30


def tile(name: str, value):
    """A Web Mercator XYZ tile address "Z/X/Y" → (z, x, y), with 0 <= x, y < 2^z."""
    if value is None:
        return None
    if isinstance(value, (tuple, list)) and len(value) == 3:
        text = "/".join(str(v) for v in value)
    else:
        text = str(value).strip()
    parts = text.split("/")
    if len(parts) != 3 or not all(p.isdigit() and p.isascii() and len(p) <= 12 for p in parts):
        raise OptionError(f"{name} must be Z/X/Y (a Web Mercator tile address such as "
                          f"12/3641/1613), got {value!r}")
    z, x, y = (int(p) for p in parts)
    if z > MAX_TILE_ZOOM:
        raise OptionError(f"{name} zoom must be 0..{MAX_TILE_ZOOM}, got {z}")
    if x >= 1 << z or y >= 1 << z:
        raise OptionError(f"{name} {text}: at zoom {z} X and Y must be below {1 << z}")
    return (z, x, y)


def derived(name: str, value, why: str):
    """A value computed from option ``name`` that must stay finite (a default scaled
    from it, say): OptionError naming the option otherwise."""
    if value is not None and not math.isfinite(_number(name, value)):
        raise OptionError(f"{name} is too large: {why} is not a finite number")
    return value
