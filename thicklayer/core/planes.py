"""Where the planes go: one rule for slicing, building, the CAD plugins and fabrication (pure Python + numpy).

A part of height ``H = zmax - zmin`` (mm, build frame) is cut into slabs of
thickness ``h``. Their boundaries, the *slab planes*, are ``z0 + i h``,
each computed once from its integer index ``i`` (so a face two stacked slabs
share is one plane to the last bit), from the last one at or below ``zmin``
to the first at or above ``zmax``: ``ceil(H / h)`` slabs when ``z0 = zmin``
(the top slab holds only what is left of the part). ``z0`` is ``z_start``
when given, else ``zmin``.

Each slab has one *section height*, where ``slice`` cuts its contours: the
middle of the slab's share of the part, ``(max(z_i, zmin) + min(z_{i+1},
zmax)) / 2``. That is the slab's mid-height for every slab the part fills,
and for an end slab the part only partly fills, the middle of the part
inside it (where ``build --sides vertical`` takes its prism's section). So
``slice`` gives one layer per slab that ``build`` makes, always inside the
part.

``layers=N`` asks for N slabs of equal thickness: ``h = H / N`` from
``zmin``; with ``z_start`` as well, the thinnest ``h`` whose grid through
``z_start`` covers the part with exactly N slabs.

Every argument is checked here, in Python terms (``layer_height``,
``layers``, ``z_start``); the command line says them as its options.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from .arguments import real_number, whole_number
from .checks import MAX_LAYERS as MAX_SLABS

#: ``z_start`` farther than this from the part (mm) is refused: a plane index that large loses precision,
#: and only where z_start falls between two planes matters.
MAX_Z_START_DISTANCE = 1e6
#: Slab counts are rounded to the nearest index within this fraction of a slab (float noise at a boundary).
_EPS = 1e-9


def slab_boundaries(zmin: float, zmax: float, h: float, z0: float) -> np.ndarray:
    """Slab boundaries ``z0 + i h`` covering [zmin, zmax] (at least one slab), mm; arguments unchecked."""
    i0 = math.floor((zmin - z0) / h + _EPS)
    i1 = max(math.ceil((zmax - z0) / h - _EPS), i0 + 1)
    return z0 + np.arange(i0, i1 + 1, dtype=float) * h


def _height_for_count(zmin: float, zmax: float, n: int, z0: float) -> float:
    """The thinnest ``h`` whose grid ``z0 + i h`` covers [zmin, zmax] with exactly ``n`` slabs.

    With ``a = zmin - z0``, ``b = zmax - z0`` (mirrored so that ``b > 0``)
    the grid needs an index ``k`` (its lowest plane) with ``k h <= a`` and
    ``(k + n) h >= b``. Both hold with equality at ``h = H / n``,
    ``k = k* = a n / H``; for an integral ``k*`` that is the answer, else the
    thinnest ``h`` is at an index next to ``k*`` (farther ones only make the
    slabs thicker), so a few indices around it are tried.
    """
    a, b = zmin - z0, zmax - z0
    if b <= 0:  # z0 at or above the part: mirror it below
        a, b = -b, -a
    height = b - a
    k_star = a * n / height
    if abs(k_star - round(k_star)) <= _EPS * max(1.0, abs(k_star)):
        return height / n
    best = math.inf
    for k in range(max(1 - n, math.floor(k_star) - 2), math.floor(k_star) + 3):
        low, high = b / (k + n), math.inf  # (k + n) h >= b
        if k > 0:
            high = a / k  # k h <= a
        elif k < 0:
            low = max(low, a / k)
        elif a < 0:
            continue
        if low <= high * (1 + _EPS):
            best = min(best, low)
    return best


def slab_planes(zmin: float, zmax: float, layer_height: float | None = None, layers: int | None = None,
                z_start: float | None = None) -> np.ndarray:
    """The slab planes (boundaries) for a part from ``zmin`` to ``zmax`` (mm, build frame).

    Parameters
    ----------
    zmin, zmax : float, mm
        The part's extent along the build axis (the cloud's lowest and highest point).
    layer_height : float, mm, optional
        Slab thickness, more than 0 and at most the part's height.
    layers : int, optional
        Number of slabs of equal thickness instead (an integer >= 1).
    z_start : float, mm, optional
        Height one plane passes through (default ``zmin``).

    Returns
    -------
    (n + 1,) float64, mm
        ``z0 + i h``, increasing; ``n`` slabs (exactly ``layers`` when given).

    Raises
    ------
    InputError
        Neither or both of ``layer_height`` and ``layers``; a value that is
        not a finite number (NaN, inf, a bool, a string), a layer height of
        0 or less or above the part's height, or one that makes more than
        ``MAX_SLABS`` slabs; a ``z_start`` more than ``MAX_Z_START_DISTANCE``
        mm from the part; an extent that is not finite or has no height.
    """
    zmin, zmax = float(zmin), float(zmax)
    if not (math.isfinite(zmin) and math.isfinite(zmax)) or zmax <= zmin:
        raise InputError(f"the part has no height to cut into slabs (z {zmin:g} to {zmax:g} mm)",
                         hint="check the cloud and the build axis")
    height = zmax - zmin
    if layer_height is not None and layers is not None:
        raise InputError(f"both layer_height={layer_height!r} and layers={layers!r} were given",
                         hint="give one of them: the other follows from the part's height")
    if layer_height is None and layers is None:
        raise InputError("give a layer height (layer_height=MM) or a layer count (layers=N)",
                         hint=f"the part is {height:.4g} mm tall")
    z0 = zmin if z_start is None else real_number(z_start, "z_start")
    if abs(z0 - 0.5 * (zmin + zmax)) > MAX_Z_START_DISTANCE + 0.5 * height:
        raise InputError(f"z_start={z0:g} mm is more than a kilometre from the part (z {zmin:.4g} to {zmax:.4g} mm)",
                         hint="give a height in or near the part: only where it falls between two planes counts")
    if layers is not None:
        n = whole_number(layers, "layers")
        if n > MAX_SLABS:
            raise InputError(f"layers={n} is more than the {MAX_SLABS:,} slabs thicklayer makes",
                             hint=f"thick-layer slabs are 5-50 mm; the part is {height:.4g} mm tall")
        h = height / n if z_start is None else _height_for_count(zmin, zmax, n, z0)
        if not math.isfinite(h):  # one slab, and a plane inside the part
            raise InputError(f"layers=1 cannot have a plane at z_start={z0:g} mm, inside the part "
                             f"(z {zmin:.4g} to {zmax:.4g} mm)", hint="give layers=2 or more, or leave z_start out")
    else:
        h = real_number(layer_height, "layer_height")
        if h <= 0:
            raise InputError(f"layer_height must be a positive number of mm, got {h:g}", hint=f"try {height / 10:.3g} mm")
        if h > height * (1 + _EPS):
            raise InputError(f"layer height {h:g} mm is larger than the part ({height:.4g} mm tall)",
                             hint=f"use at most {height:.4g} mm, or layers=N")
        if height / h > MAX_SLABS:
            raise InputError(f"layer height {h:g} mm makes {_count(height / h)} slabs of the part's {height:.4g} mm, "
                             f"more than the {MAX_SLABS:,} thicklayer makes",
                             hint=f"use at least {height / MAX_SLABS:.3g} mm (thick-layer slabs are 5-50 mm)")
    return slab_boundaries(zmin, zmax, h, z0)


def _count(n: float) -> str:
    """A slab count for a message: 79,916 (or 8e+301 when it has no business being written out)."""
    return f"{n:,.0f}" if n < 1e15 else f"{n:.3g}"


def section_heights(planes, zmin: float, zmax: float) -> np.ndarray:
    """One height per slab: the middle of the slab's share of [zmin, zmax] (mm).

    Parameters
    ----------
    planes : (n + 1,) float, mm
        Slab boundaries (:func:`slab_planes`).
    zmin, zmax : float, mm
        The part's extent.

    Returns
    -------
    (n,) float64, mm
        ``(max(z_i, zmin) + min(z_{i+1}, zmax)) / 2``: the mid-height of a
        slab the part fills, the middle of the part inside an end slab.
    """
    z = np.asarray(planes, float)
    lo, hi = np.maximum(z[:-1], float(zmin)), np.minimum(z[1:], float(zmax))
    return 0.5 * (lo + hi)


def slice_heights(zmin: float, zmax: float, layer_height: float | None = None, layers: int | None = None,
                  z_start: float | None = None) -> np.ndarray:
    """The section height of every slab :func:`slab_planes` makes (what ``slice`` cuts), mm."""
    return section_heights(slab_planes(zmin, zmax, layer_height, layers, z_start), zmin, zmax)
