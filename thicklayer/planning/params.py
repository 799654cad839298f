"""Every tolerance and knob of the building step, in one place, with its unit.

``BuildParams`` is what :func:`thicklayer.build.build_part` takes as ``params``;
every field is checked on construction against :data:`BUILD_PARAM_RANGES`.
Pure Python: the CAD kernel is not imported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from ..core.limits import refusal
from ..errors import InputError

#: ``field: (low, low allowed, high, unit)`` for every numeric ``BuildParams`` field (the style of
#: :data:`thicklayer.core.limits.PARAM_RANGES`). The bounds keep the work finite: a mesh tolerance of 0
#: asks for millions of samples per row of a side, 40 bisection steps for heights below float precision.
BUILD_PARAM_RANGES: dict[str, tuple[float, bool, float, str]] = {
    "refit_tolerance": (0.0, False, math.inf, "mm"),
    "max_poles": (16, True, 8192, ""),
    "curved_sections": (1, True, 32, ""),
    "curved_tolerance": (0.0, False, math.inf, "mm"),
    "cap_steps": (1, True, 20, ""),
    "outer_samples": (2, True, 100, ""),
    "outer_margin": (0.0, True, math.inf, "mm"),
    "volume_rel_tol": (0.0, False, math.inf, ""),
    "split_volume_rel_tol": (0.0, False, math.inf, ""),
    "ruled_volume_rel_tol": (0.0, False, math.inf, ""),
    "volume_abs_tol": (0.0, True, math.inf, "mm^3"),
    "side_tolerance": (0.0, True, math.inf, "mm"),
    "twist_tolerance": (0.0, False, 1.0, ""),
    "sew_tolerance": (0.0, False, 1.0, "mm"),
    "mesh_tolerance": (0.001, True, 10.0, "mm"),
    "kernel_timeout": (0.0, False, math.inf, "s"),
    "plan_timeout": (0.0, False, math.inf, "s"),
    "union_rel_tol": (0.0, False, 1.0, ""),
}
#: ``BuildParams`` fields that take whole numbers only.
BUILD_INTEGERS = frozenset({"max_poles", "curved_sections", "cap_steps", "outer_samples"})
#: Fields for which ``None`` is a value (derived, or no limit).
OPTIONAL = frozenset({"curved_sections", "kernel_timeout", "plan_timeout"})


def build_param_refusal(field: str, value, name: str | None = None) -> str | None:
    """Why ``value`` cannot be ``BuildParams.<field>`` (``name`` in the message), or None if it can."""
    if value is None and field in OPTIONAL:
        return None
    unit = BUILD_PARAM_RANGES[field][3]
    return refusal(field, value, name or f"BuildParams.{field}", unit, BUILD_PARAM_RANGES, BUILD_INTEGERS)


@dataclass(frozen=True)
class BuildParams:
    """Parameters of slab building, union, export and deviation.

    Attributes
    ----------
    refit_tolerance : float, mm
        Contours are refitted to one shared uniform periodic cubic B-spline
        space (same pole count, arc-length parametrisation) so that any two
        of them loft without re-approximation. The refit may move a contour
        by at most this much (measured on a dense sampling); the pole count
        is doubled until it holds.
    max_poles : int
        Upper bound of that shared pole count.
    curved_sections : int or None
        Intermediate sections sliced inside each slab for ``sides="curved"``
        (evenly spaced; 1 = the mid-height contour). More follow the surface
        more closely between the planes and cost slicing time. ``None``: where
        the stack needs them, judged from how the section areas vary (see
        ``Planner._fractions``): none on a gently curved part with thin slabs,
        one or three where the surface turns fast.
    curved_tolerance : float, mm
        The error allowed to a cubic through the plane sections alone before
        intermediate sections are added.
    cap_steps : int
        Bisection steps used to find where a contour vanishes inside a slab
        (the end cap's height is known to ``h / 2**cap_steps``), or where
        contours split or merge. Needs a slicer. A hole lost within that
        resolution of the height where its contour merges with others (or
        where that contour's side is only extrapolated) ends there with its
        side, open, instead of being capped just short of it.
    outer_samples : int
        Heights sliced per slab (both planes included) for ``vertical="outer"``.
    outer_margin : float, mm
        Extra outward offset of the ``vertical="outer"`` contour, on top of
        the chord sag of its sampling, so it encloses the surface between
        the sampled heights.
    volume_rel_tol : float
        A slab's kernel volume may differ from its prismatoid estimate
        ``h/6 (A0 + 4 Am + A1)`` by this fraction (plus ``volume_abs_tol``).
        Twisted lofts lose far more.
    split_volume_rel_tol : float
        The same for slabs where contours split or merge (union of lofts,
        which follows the surface less closely there).
    ruled_volume_rel_tol : float
        Slabs with ruled (slanted) sides beyond ``volume_rel_tol`` but within
        this fraction get a note, not an error: a ruled side between
        contours far apart (coarse slabs on a curved part) cuts into the
        surface; twists are refused before lofting.
    volume_abs_tol : float, mm^3
    side_tolerance : float, mm
        The slab check also allows the sides to sit this far, on average,
        from where the sections put them (h * perimeter / 2 * this, in mm^3):
        what matters on slabs of small contours, where a relative bound is
        too tight; a twisted loft misses by far more.
    twist_tolerance : float
        Sections handed to a loft must be aligned: the cyclic shift of the
        upper poles that best matches the lower ones must be within this
        fraction of the period of the shift the loft uses.
    sew_tolerance : float, mm
        Tolerance of sewing the side faces and caps of a slab into a shell.
    mesh_tolerance : float, mm
        Linear deflection of the slab tessellation (chord error) used for the
        union body, STL/3MF export and the deviation report.
    fuse_splits : bool
        Fuse the pieces of a slab where contours split or merge into one
        solid in the kernel (exact, but an OCCT boolean on B-spline solids
        takes seconds per slab). Off: they stay separate solids that touch
        on the plane of the split, exported together under the slab's name
        (the union body fuses them either way).
    kernel_timeout : float or None, s
        Wall-clock limit per slab for the CAD kernel, which runs in a child
        process. ``None`` runs the kernel in this process without a limit
        (debugging only).
    union_rel_tol : float
        Union volume must match the sum of the slab mesh volumes this closely.
    plan_timeout : float or None, s
        Wall-clock limit for planning the slabs (mostly slicing the sections
        between the planes that place caps and splits). Planning stops with a
        ``LoftError`` before a batch of sections that would take it past the
        limit, at the time each section has taken so far. ``None``: no limit.
    """

    refit_tolerance: float = 0.01
    max_poles: int = 768
    curved_sections: int | None = None
    curved_tolerance: float = 0.002
    cap_steps: int = 4
    outer_samples: int = 5
    outer_margin: float = 0.05
    volume_rel_tol: float = 0.10
    split_volume_rel_tol: float = 0.35
    ruled_volume_rel_tol: float = 0.3
    volume_abs_tol: float = 1.0
    side_tolerance: float = 0.5
    twist_tolerance: float = 0.05
    sew_tolerance: float = 1e-5
    mesh_tolerance: float = 0.01
    fuse_splits: bool = False
    kernel_timeout: float | None = 120.0
    union_rel_tol: float = 1e-6
    plan_timeout: float | None = 120.0

    def __post_init__(self):
        """Refuse a value outside its range (:data:`BUILD_PARAM_RANGES`), naming the field and its unit."""
        defaults = {f.name: f.default for f in fields(self)}
        for name in BUILD_PARAM_RANGES:
            why = build_param_refusal(name, getattr(self, name))
            if why:
                raise InputError(why, hint=f"leave {name} out for the default ({defaults[name]})")
        if not isinstance(self.fuse_splits, bool):
            raise InputError(f"BuildParams.fuse_splits must be True or False, got {self.fuse_splits!r}",
                             hint="leave fuse_splits out for the default (False)")

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)
