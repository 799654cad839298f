"""The valid range of each numeric slicer parameter, in one place (pure Python, no numpy).

Used by :class:`~thicklayer.core.slicer.Slicer` for parameters given from
Python and by the command line for its options, so that a value outside
its range (NaN, a negative distance, a zero width) is refused before any
work, with the same words both ways.
"""

from __future__ import annotations

import math
import numbers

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
#: ``SliceParams`` fields that take whole numbers only.
INTEGERS = frozenset({"neighbours"})


def in_range(field: str, value, table: dict = PARAM_RANGES, integers: frozenset = INTEGERS) -> bool:
    """True if ``value`` is a finite number (an integer for ``integers``) within ``field``'s range.

    A bool or a string is not a number here (``True`` is not 1, ``"2"`` not 2).
    """
    low, low_ok, high = table[field][:3]
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    if field in integers and not isinstance(value, numbers.Integral):
        return False
    v = float(value)
    return math.isfinite(v) and (v >= low if low_ok else v > low) and v <= high


def range_text(field: str, unit: str = "", table: dict = PARAM_RANGES) -> str:
    """What a valid value of ``field`` is, in words: 'more than 0 mm', '0 or more', 'above 0 and at most 1'."""
    low, low_ok, high = table[field][:3]
    unit = f" {unit}" if unit else ""
    if high < math.inf:
        return f"from {low:g} to {high:g}{unit}" if low_ok else f"above {low:g} and at most {high:g}{unit}"
    return f"{low:g}{unit} or more" if low_ok else f"more than {low:g}{unit}"


def refusal(field: str, value, name: str, unit: str = "", table: dict = PARAM_RANGES,
            integers: frozenset = INTEGERS) -> str | None:
    """'``name`` must be <range>, got <value>' if ``value`` is outside ``field``'s range, else None.

    A value that is not a whole number where ``field`` in ``integers`` needs
    one: '``name`` must be an integer (<range>), got 2.5'.
    """
    if in_range(field, value, table, integers):
        return None
    number = isinstance(value, numbers.Real) and not isinstance(value, bool)
    got = f"{float(value):g}" if number else repr(value)
    if field in integers and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
        return f"{name} must be an integer ({range_text(field, unit, table)}), got {got}"
    if not number:
        return f"{name} must be a number ({range_text(field, unit, table)}), got {got}"
    return f"{name} must be {range_text(field, unit, table)}, got {got}"


def neighbours_refusal(k, n_points: int, name: str) -> tuple[str, str] | None:
    """(message, hint) if ``k`` neighbours are more than the cloud's ``n_points``, else None."""
    if k is None or k <= n_points:
        return None
    return (f"{name} {k} is more than the cloud's {n_points:,} points",
            f"leave {name} out (20 on clean scans) or give at most a few hundred")
