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
    if points is None or isinstance(points, (str, bytes)) or np.iscomplexobj(points):
        raise InputError(f"{source}: {what} must be an (n, 3) array of numbers, got {_one_line(repr(points))[:60]}",
                         hint="pass an (n, 3) array of x, y, z coordinates")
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


# -- is it a surface at all? --------------------------------------------------

#: Neighbourhood sizes the surface check looks at: the fewest and the most
#: points the slicer's surfels are fitted to (20 on clean clouds, up to 80 on
#: noisy ones). A cloud passes when either scale sees a surface (a dense
#: noisy scan is flat at 80 points, a sparse curved one at 20).
SURFACE_NEIGHBOURS = (20, 80)
#: Points (fixed-seed subsample) whose neighbourhoods the surface check measures.
SURFACE_SAMPLE = 2000
#: Largest thickness share (:func:`thickness_share`, the lower of the two
#: scales) of a sampled surface; :func:`check_surface_like` has the figures
#: it was chosen from: 3.2 times the thickest real scan (0.022), 2.4 times
#: below the thinnest volume of random points (0.168).
SURFACE_LIMIT = 0.07


def thickness_share(points: np.ndarray, tree=None, neighbours: int = 20, sample: int = SURFACE_SAMPLE) -> float:
    """How far a typical neighbourhood of the cloud is from flat: 0 on a surface, about 1/5 in a volume.

    For each point of a fixed-seed subsample of ``sample`` points, the
    covariance of its ``neighbours`` nearest points (itself included); the
    share of their spread along the least-spread direction, ``l3 / (l1 + l2
    + l3)`` (its eigenvalues). Returns the median over the subsample.

    A smooth surface with noise ``nu`` gives about ``nu^2 / (nu^2 + r^2 / 2)``
    for a neighbourhood of radius ``r``: nearly 0 even for noisy scans.
    Points spread through a volume give 1/3 in the limit (a uniform ball);
    0.17 to 0.30 for 20-point neighbourhoods.

    Parameters
    ----------
    points : (n, 3) float64, mm
    tree : scipy.spatial.cKDTree over ``points``, optional (built if not given)
    neighbours : int
        Neighbourhood size (capped at the number of points).
    sample : int
        Points measured (all of them when the cloud has fewer).

    Returns
    -------
    float
        In [0, 1/3]; 0 for fewer than 4 points, or where every neighbourhood
        is a single repeated point.
    """
    pts = np.asarray(points, dtype=np.float64)
    k = min(int(neighbours), len(pts))
    if k < 4:
        return 0.0
    return _shares(pts, tree, (k,), sample)[k]


def _shares(pts: np.ndarray, tree, sizes, sample: int = SURFACE_SAMPLE) -> dict[int, float]:
    """Median least-spread share of the neighbourhoods of each size in ``sizes`` (one KD-tree query)."""
    n = len(pts)
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(pts)
    idx = np.random.default_rng(2).choice(n, sample, replace=False) if n > sample else np.arange(n)
    sizes = sorted({min(int(k), n) for k in sizes})
    _, nb = tree.query(pts[idx], k=sizes[-1], workers=-1)
    nb = nb.reshape(len(idx), -1)
    out = {}
    for k in sizes:
        neigh = pts[nb[:, :k]]
        c = neigh - neigh.mean(axis=1, keepdims=True)
        ev = np.clip(np.linalg.eigvalsh(np.einsum("nki,nkj->nij", c, c)), 0.0, None)  # ascending
        total = ev.sum(axis=1)
        share = np.divide(ev[:, 0], total, out=np.zeros(len(ev)), where=total > 0)
        out[k] = float(np.median(share)) if len(share) else 0.0
    return out


def check_surface_like(points: np.ndarray, tree=None, spacing: float | None = None, noise: float | None = None,
                       source: str = "<array>", limit: float = SURFACE_LIMIT) -> None:
    """Refuse a cloud that does not sample a surface (random points in a volume, a blob of noise).

    Such a cloud is sliced without complaint into contours of nothing and
    built into a wrong part; this check stops it. The figure is
    :func:`thickness_share` at 20 and at 80 neighbours (the range of the
    slicer's surfels), from one KD-tree query of ``SURFACE_SAMPLE`` points
    (under 0.1 s on a million points, 2 cores); the cloud is refused when
    the lower of the two exceeds ``limit``.

    Measured (the lower thickness share of 20 / 80 neighbours; noise over
    spacing from :mod:`thicklayer.core.stats` in brackets):

    * refused: random points in a 100 mm cube, 50 to 1,000,000 points,
      0.168 to 0.202 (1.12 to 1.32); Gaussian blobs 0.198 to 0.201 (1.09 to
      1.27); a uniform ball 0.198 (1.30); a cubic grid 0.30 (0.87); a 50 mm
      sphere with normal noise of 3 and 10 times its clean spacing, 0.108
      and 0.195 (1.10, 1.25);
    * passed: tori and ellipsoids of 5,000 to 1,000,000 points, clean and
      with 0.1 mm noise, at most 0.0034 (0.22); the rocker arm (100,000
      points, noise 0, 0.05, 0.1 mm) at most 0.0046 (0.35); the merged
      Stanford bunny scans 0.0084 (0.41), single views at most 0.0026,
      ``samples/bunny.ply`` 0.0092 (0.22); ``milk.pcd`` 0.013 (0.35);
      ``bun0.pcd`` (397 points) 0.022 (0.31); ``simple.las`` 0.0022 (0.27);
    * in between, passed: that sphere with noise of 1 and 2 times its
      spacing, 0.017 and 0.060 (0.67, 0.97): noisy, but flat at 80 points.
      Sparse clouds of curved surfaces: spheres, ellipsoids and cylinders
      of 100 points or more pass (at most 0.043), a torus (tube 25 mm) of
      400 points or more passes (0.041); a torus of 100 or 200 points (8 to
      11 mm apart, 0.084 and 0.082) and most 50-point clouds are refused:
      20-point neighbourhoods that wrap around the surface are no better
      for the surfels.

    Margin: the limit 0.07 is 3.2 times the thickest real or synthetic scan
    (``bun0.pcd``, 0.022; every cloud of 10,000 points or more is below
    0.014, 5 times) and 2.4 times below the thinnest volume (0.168; 0.175
    from 500 points on). Noise over spacing separates less well: surfaces
    up to 0.41, volumes from 0.87 (the grid), 2.1 times apart.

    Parameters
    ----------
    points : (n, 3) float64, mm
    tree : scipy.spatial.cKDTree over ``points``, optional (built if not given)
    spacing, noise : float, mm, optional
        The cloud's point spacing and noise (:func:`~thicklayer.core.stats.point_spacing`,
        :func:`~thicklayer.core.stats.noise_profile`), for the message only;
        computed if not given.
    source : str
        File name, for the message.
    limit : float
        Largest thickness share accepted.

    Raises
    ------
    InputError
        One line: the file, the thickness shares measured against the limit
        and what surfaces and volumes give, the noise against the spacing,
        and what to do.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 4:
        return
    shares = _shares(pts, tree, SURFACE_NEIGHBOURS)
    if min(shares.values()) <= limit:
        return
    if spacing is None or noise is None:
        from .stats import noise_profile, point_spacing

        spacing = point_spacing(pts, tree) if spacing is None else spacing
        noise = noise_profile(pts, tree)[0] if noise is None else noise
    ratio = f"{noise / spacing:.2f} x" if spacing > 0 else "more than"
    measured = ", ".join(f"{100 * v:.1f} % at {k} points" for k, v in shares.items())
    raise InputError(_one_line(
        f"{source}: {n:,} points that do not sample a surface: their neighbourhoods are not flat "
        f"(thickness share {measured}; a scanned surface: under 3 %, points filling a volume: 17 % or more; "
        f"refused above {100 * limit:g} %), and the noise {noise:.3g} mm is {ratio} the point spacing "
        f"{spacing:.3g} mm"),
        hint="this looks like random points or noise filling a volume, not a scan of a part's surface: "
             "check the file and its export settings (surface points, not a volume or voxel grid); "
             "a real scan this noisy or this sparse cannot be sliced: scan the part again, more densely")
