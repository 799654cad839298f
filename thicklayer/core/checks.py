"""Checks at the door: is this cloud (or this layer height) usable at all?

Everything here runs before any heavy work and fails with a one-line
:class:`~thicklayer.errors.InputError` that names the file (and the line,
where there is one), says what is wrong and what to do about it.

Pure numpy; no input check uses ``assert``.
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple

import numpy as np

from ..errors import InputError

#: Default smallest number of points a scan file must keep after cleaning.
MIN_POINTS = 100

#: Most slabs one layer height (or layer count) may ask for: thick layers are 5-50 mm, and a typo
#: (0.001 for 1, a cloud in metres read as mm) would otherwise slice for hours.
MAX_LAYERS = 1000

#: A cloud is flat (or linear) when its spread across the plane (line) of
#: best fit is below this fraction of its spread along the main axis.
DEGENERATE_RATIO = 1e-5


class CheckedPoints(NamedTuple):
    """Result of :func:`check_points`.

    Attributes
    ----------
    points : (m, 3) float64
        The kept points, in the order they came in (same units as given).
    index : (m,) int64
        Rows of the input that were kept (``points == input[index]``).
    notes : list of str
        What was cleaned, e.g. ``"removed 12 exact duplicate points"``.
    """

    points: np.ndarray
    index: np.ndarray
    notes: list[str]


# -- error helpers (used by the readers in thicklayer.core.io) -------------

def malformed(source: str, what: str, line: int | None = None, hint: str | None = None) -> InputError:
    """An :class:`InputError` for a file that cannot be parsed.

    Parameters
    ----------
    source : str
        File name.
    what : str
        What is wrong, e.g. ``"bad number 'abc'"``.
    line : int, optional
        1-based line number in the file.
    hint : str, optional
        What to do; defaults to a generic suggestion.
    """
    where = f"{source}, line {line}" if line is not None else f"{source}"
    return InputError(_one_line(f"{where}: {what}"),
                      hint=_one_line(hint or "check that the file is complete and in the format its extension says"))


def truncated(source: str, expected: int, got: int, what: str = "vertex rows",
              line: int | None = None) -> InputError:
    """An :class:`InputError` for a file that ends before its header says.

    Parameters
    ----------
    source : str
        File name.
    expected, got : int
        Rows the header announces and rows found.
    what : str
        What the rows are (``"vertex rows"``, ``"points"``).
    line : int, optional
        Line (1-based) where the file ends, for text files.
    """
    return malformed(source, f"the file is truncated: the header says {expected:,} {what} "
                             f"but only {got:,} are there", line=line,
                     hint="the download or export was probably cut short; export the scan again")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# -- points -----------------------------------------------------------------

def as_points(points, source: str = "<array>", what: str = "points") -> np.ndarray:
    """Coerce ``points`` to a float64 (n, 3) array or raise :class:`InputError`.

    Parameters
    ----------
    points : array_like, (n, 3)
        Coordinates.
    source : str
        Name used in the error message.
    what : str
        What the array is (``"points"``, ``"normals"``).

    Returns
    -------
    (n, 3) float64
    """
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source}: {what} are not numbers ({_one_line(exc)})",
                         hint="pass an (n, 3) array of x, y, z coordinates") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{source}: {what} must have shape (n, 3), got {arr.shape}",
                         hint="pass one row of x, y, z per point")
    return arr


def check_points(points, source: str = "<array>", min_points: int = MIN_POINTS) -> CheckedPoints:
    """Clean a cloud's coordinates and refuse the ones that cannot make a solid.

    In this order: rows with a non-finite coordinate are dropped, exact
    duplicate points are removed (the first of each is kept), then the cloud
    must still have ``min_points`` points and must not lie on a line or a
    plane (principal component analysis of the points).

    Parameters
    ----------
    points : (n, 3) array_like
        Coordinates, any length unit (mm in the reader).
    source : str
        File name, for the messages.
    min_points : int
        Fewest points acceptable after cleaning.

    Returns
    -------
    CheckedPoints
        ``(points, index, notes)``: the kept rows, their indices into the
        input and what was cleaned.

    Raises
    ------
    InputError
        No finite point, too few points, or a linear/flat cloud.
    """
    pts = as_points(points, source)
    n_in = len(pts)
    min_points = _positive_int(min_points, "min_points", source)
    notes: list[str] = []
    if n_in == 0:
        raise InputError(f"{source}: the cloud has no points",
                         hint="check that the file holds the scan's points")

    index = np.arange(n_in, dtype=np.int64)
    finite = np.isfinite(pts).all(axis=1)
    n_bad = int(n_in - np.count_nonzero(finite))
    if n_bad == n_in:
        raise InputError(f"{source}: none of the {n_in:,} points has finite coordinates (all NaN or inf)",
                         hint="check the export settings of the scanning software")
    if n_bad:
        index = index[finite]
        notes.append(f"dropped {n_bad:,} rows with non-finite coordinates")

    keep = unique_rows(pts[index])
    n_dup = len(index) - len(keep)
    if n_dup:
        index = index[keep]
        notes.append(f"removed {n_dup:,} exact duplicate points")

    kept = pts[index]
    if len(kept) < min_points:
        cleaned = f" after cleaning ({'; '.join(notes)})" if notes else ""
        raise InputError(f"{source}: only {len(kept):,} usable points{cleaned}, at least {min_points:,} are needed",
                         hint="use a denser scan, or lower min_points if the cloud really is this sparse")
    check_not_degenerate(kept, source)
    return CheckedPoints(kept, index, notes)


def unique_rows(pts: np.ndarray) -> np.ndarray:
    """Indices (sorted) of the first occurrence of each distinct row.

    Parameters
    ----------
    pts : (n, 3) float64

    Returns
    -------
    (m,) int64
        Increasing row indices; ``-0.0`` and ``0.0`` count as equal.
    """
    if len(pts) < 2:
        return np.arange(len(pts), dtype=np.int64)
    order = np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))  # stable: first occurrence leads its group
    s = pts[order]
    new = np.ones(len(s), dtype=bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    return np.sort(order[new])


def check_not_degenerate(pts: np.ndarray, source: str = "<array>") -> None:
    """Refuse a cloud whose points all lie on a point, a line or a plane.

    Parameters
    ----------
    pts : (n, 3) float64
        Finite points.
    source : str
        File name, for the message.

    Raises
    ------
    InputError
        If the spread across the best-fit line (plane) is below
        ``DEGENERATE_RATIO`` times the spread along the main axis.
    """
    centred = pts - pts.mean(axis=0)
    cov = centred.T @ centred / max(len(pts), 1)
    sd = np.sqrt(np.clip(np.linalg.eigvalsh(cov), 0.0, None))[::-1]  # descending spreads
    extent = float(np.max(np.ptp(pts, axis=0))) if len(pts) else 0.0
    hint = "scan the part from more sides (a solid needs depth in all three directions)"
    if sd[0] == 0.0:
        raise InputError(f"{source}: all points are the same point; a single point cannot make a solid", hint=hint)
    if sd[1] <= DEGENERATE_RATIO * sd[0]:
        raise InputError(f"{source}: all {len(pts):,} points lie on a line ({extent:.6g} long); "
                         f"a linear scan cannot make a solid", hint=hint)
    if sd[2] <= DEGENERATE_RATIO * sd[0]:
        raise InputError(f"{source}: all {len(pts):,} points lie on a plane (spread {sd[2]:.3g} across it, "
                         f"{extent:.6g} along it); a flat scan cannot make a solid", hint=hint)


# -- slicing parameters -------------------------------------------------------

def check_layer_height(cloud, layer_height: float | None = None, layers: int | None = None,
                       axis_name: str = "z") -> float | None:
    """Check a layer height (mm) or a layer count against the cloud's extent.

    Parameters
    ----------
    cloud : Cloud
        The cloud in the build frame (``cloud.points`` (n, 3) float64, mm).
    layer_height : float, optional
        Slab thickness, mm. Must be finite, > 0 and at most the part's extent
        along the build axis.
    layers : int, optional
        Number of layers; an integer >= 1.
    axis_name : str
        Name of the build axis, for the message (e.g. ``"y"`` when the user
        asked for ``axis="y"``).

    Returns
    -------
    float or None
        The layer height in mm: ``layer_height`` if given, else the extent
        divided by ``layers``, else None.

    Raises
    ------
    InputError
        Non-positive, non-finite or too large layer height; a layer count
        that is not an integer >= 1; both given.
    """
    source = getattr(cloud, "source", "<array>")
    pts = np.asarray(cloud.points, dtype=np.float64)
    extent = float(np.ptp(pts[:, 2])) if len(pts) else 0.0
    if layer_height is not None and layers is not None:
        raise InputError(f"{source}: both layer_height={layer_height!r} and layers={layers!r} were given",
                         hint="give one of them: the other follows from the part's height")
    if layers is not None:
        n = _positive_int(layers, "layers", source)
        if n > MAX_LAYERS:
            raise InputError(f"{source}: layers={n} is more than the {MAX_LAYERS:,} slabs thicklayer makes",
                             hint=f"thick-layer slabs are 5-50 mm; this part is {extent:.4g} mm tall along "
                                  f"{axis_name}: try layers={max(1, min(round(extent / 10), MAX_LAYERS))}")
        return extent / n
    if layer_height is None:
        return None
    try:
        h = float(layer_height)
    except (TypeError, ValueError):
        raise InputError(f"{source}: layer height {layer_height!r} is not a number",
                         hint="give the layer height in mm, e.g. 2.0") from None
    if not math.isfinite(h) or h <= 0:
        raise InputError(f"{source}: layer height must be a positive number of mm, got {layer_height!r}",
                         hint=f"try {_suggest(extent)} mm")
    if h > extent:
        raise InputError(f"{source}: layer height {h:g} mm is larger than the part's extent "
                         f"along {axis_name} ({extent:.4g} mm)",
                         hint=f"use at most {extent:.4g} mm, e.g. {_suggest(extent)} mm for about 10 layers, "
                              f"or check the units of the file")
    if extent / h > MAX_LAYERS:
        raise InputError(f"{source}: layer height {h:g} mm makes {extent / h:,.0f} slabs of the "
                         f"part's {extent:.4g} mm along {axis_name}, more than the {MAX_LAYERS:,} thicklayer makes",
                         hint=f"use at least {extent / MAX_LAYERS:.3g} mm (thick-layer slabs are 5-50 mm), "
                              f"e.g. {_suggest(extent)} mm for about 10 layers, or check the units of the file")
    return h


def _suggest(extent: float) -> str:
    return f"{extent / 10:.3g}" if extent > 0 else "1"


def _positive_int(value, name: str, source: str) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise InputError(f"{source}: {name} must be an integer >= 1, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        if isinstance(value, float) and value.is_integer():
            n = int(value)
        else:
            raise InputError(f"{source}: {name} must be an integer >= 1, got {value!r}",
                             hint=f"give a whole number, e.g. {name}=10") from None
    if n < 1:
        raise InputError(f"{source}: {name} must be an integer >= 1, got {value!r}",
                         hint=f"give a whole number, e.g. {name}=10")
    return n


#: A point is isolated when the mean distance to its nearest neighbours is
#: more than this many times the cloud's median of that mean.
OUTLIER_FACTOR = 5.0


def isolated_points(pts: np.ndarray, k: int = 6, factor: float = OUTLIER_FACTOR) -> np.ndarray:
    """Mask of isolated points (stray scanner returns far from the surface).

    Parameters
    ----------
    pts : (n, 3) float64, mm
    k : int
        Neighbours the mean distance is taken over.
    factor : float
        Threshold relative to the median of the mean distances.

    Such points carry no surface, but one of them below the part moves the
    part's lowest plane (the Stanford bunny's merged scans have one 10 mm
    below the base).
    """
    from scipy.spatial import cKDTree

    n = len(pts)
    if n <= 4 * k:
        return np.zeros(n, bool)
    d, _ = cKDTree(pts).query(pts, k=k + 1, workers=-1)
    m = d[:, 1:].mean(axis=1)
    med = float(np.median(m))
    if not med > 0:
        return np.zeros(n, bool)
    return m > factor * med
