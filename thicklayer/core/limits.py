"""The valid range of each numeric slicer parameter, in one place (pure Python, no numpy).

Used by :class:`~thicklayer.core.slicer.Slicer` for parameters given from
Python and by the command line for its options, so that a value outside
its range (NaN, a negative distance, a zero width) is refused before any
work, with the same words both ways.
"""

from __future__ import annotations

import math

#: ``field: (low, low allowed, high)`` for every numeric ``SliceParams`` field.
PARAM_RANGES: dict[str, tuple[float, bool, float]] = {
    "neighbours": (6.0, True, math.inf),  # a quadric has 6 coefficients
    "attenuation": (0.0, False, math.inf),
    "ridge": (0.0, True, math.inf),
    "band": (0.0, False, math.inf),
    "reach": (0.0, False, math.inf),
    "max_normal_z": (0.0, False, 1.0),
    "separation": (0.0, False, math.inf),
    "min_feature": (0.0, True, math.inf),
    "min_weight": (0.0, True, math.inf),
    "pole_spacing": (0.0, False, math.inf),
    "smooth": (0.0, True, math.inf),
    "voter_spacing": (0.0, True, math.inf),
    "incidence_power": (0.0, True, math.inf),
}


def in_range(field: str, value) -> bool:
    """True if ``value`` is a finite number within ``field``'s range."""
    low, low_ok, high = PARAM_RANGES[field]
    try:
        v = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(v) and (v >= low if low_ok else v > low) and v <= high


def range_text(field: str, unit: str = "") -> str:
    """What a valid value of ``field`` is, in words: 'more than 0 mm', '0 or more', 'above 0 and at most 1'."""
    low, low_ok, high = PARAM_RANGES[field]
    unit = f" {unit}" if unit else ""
    if high < math.inf:
        return f"above {low:g} and at most {high:g}"
    return f"{low:g}{unit} or more" if low_ok else f"more than {low:g}{unit}"


def refusal(field: str, value, name: str, unit: str = "") -> str | None:
    """'``name`` must be <range>, got <value>' if ``value`` is outside ``field``'s range, else None."""
    if in_range(field, value):
        return None
    try:
        got = f"{float(value):g}"
    except (TypeError, ValueError):
        got = repr(value)
    return f"{name} must be {range_text(field, unit)}, got {got}"


def neighbours_refusal(k, n_points: int, name: str) -> tuple[str, str] | None:
    """(message, hint) if ``k`` neighbours are more than the cloud's ``n_points``, else None."""
    if k is None or k <= n_points:
        return None
    return (f"{name} {k} is more than the cloud's {n_points:,} points",
            f"leave {name} out (20 on clean scans) or give at most a few hundred")
