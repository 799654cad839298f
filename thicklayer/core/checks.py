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
    min_points = positive_int(min_points, "min_points", source)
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
    check_spread(cov, len(pts), float(np.max(np.ptp(pts, axis=0))) if len(pts) else 0.0, source)


def check_spread(cov: np.ndarray, n: int, extent: float, source: str = "<array>") -> None:
    """:func:`check_not_degenerate` from the points' (3, 3) covariance, their count and largest extent
    (a cloud read a piece at a time sums them piece by piece)."""
    sd = np.sqrt(np.clip(np.linalg.eigvalsh(cov), 0.0, None))[::-1]  # descending spreads
    hint = "scan the part from more sides (a solid needs depth in all three directions)"
    if sd[0] == 0.0:
        raise InputError(f"{source}: all points are the same point; a single point cannot make a solid", hint=hint)
    if sd[1] <= DEGENERATE_RATIO * sd[0]:
        raise InputError(f"{source}: all {n:,} points lie on a line ({extent:.6g} long); "
                         f"a linear scan cannot make a solid", hint=hint)
    if sd[2] <= DEGENERATE_RATIO * sd[0]:
        raise InputError(f"{source}: all {n:,} points lie on a plane (spread {sd[2]:.3g} across it, "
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
        n = positive_int(layers, "layers", source)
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


def positive_int(value, name: str, source: str) -> int:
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
    part's lowest plane (merged range scans can hold one 10 mm below the
    part).
    """
    from scipy.spatial import cKDTree

    from .stats import self_neighbours

    n = len(pts)
    if n <= 4 * k:
        return np.zeros(n, bool)
    d, _ = self_neighbours(cKDTree(pts), k + 1)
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
    """How far a typical neighbourhood of the cloud is from a surface: 0 on a surface, about 1/5 in a volume.

    For each point of a fixed-seed subsample of ``sample`` points, its
    ``neighbours`` nearest points (itself included) are measured three ways
    (:func:`_neighbourhood_shares`; the last two only where the first is above
    ``SURFACE_LIMIT``), and the flattest counts: the share of
    their spread along the least-spread direction, ``l3 / (l1 + l2 + l3)``
    (the covariance's eigenvalues); the share left off a quadratic height
    field fitted to them (a surface curved tighter than the neighbourhood,
    the rim of a thin lens, is a surface too); and, where they fall into two
    groups clearly apart along the least-spread direction, the larger plane
    share of the two (both faces of a thin wall). Returns the median over the
    subsample.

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
    return float(np.median(_shares(pts, tree, (k,), sample)[k]))


def _shares(pts: np.ndarray, tree, sizes, sample: int = SURFACE_SAMPLE) -> dict[int, np.ndarray]:
    """Thickness share of each subsampled point's neighbourhood of each size in ``sizes`` (one KD-tree query)."""
    n = len(pts)
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(pts)
    idx = np.random.default_rng(2).choice(n, sample, replace=False) if n > sample else np.arange(n)
    sizes = sorted({min(int(k), n) for k in sizes})
    _, nb = tree.query(pts[idx], k=sizes[-1], workers=-1)
    nb = nb.reshape(len(idx), -1)
    return {k: _neighbourhood_shares(pts[nb[:, :k]]) for k in sizes}


#: Two groups of a neighbourhood are two faces of a thin wall when the gap between them along the
#: least-spread direction is more than this many times the larger group's spread (std) along it
#: (a volume's points have no such gap: their 2-means split cuts through a continuum).
SHEET_GAP = 2.0


def two_faces(t: np.ndarray, gap: float = SHEET_GAP, fewest: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Whether each neighbourhood's points lie on two faces of a thin wall, and which on the lower.

    ``t`` (m, k): the points' coordinates along each neighbourhood's normal
    (its least-spread direction). They are split in two at the best 2-means
    split (each group at least ``fewest`` points; default a fifth of them, and 4); the split is
    two faces when the gap between the groups is more than ``gap`` times the
    larger group's standard deviation along ``t``. Points spread through a
    volume, or one noisy surface, have no such gap.

    Returns
    -------
    lower : (m, k) bool
        The points of the lower group (of any neighbourhood, apart or not).
    apart : (m,) bool
        The neighbourhoods whose two groups are two faces.
    """
    t = np.asarray(t, dtype=np.float64)
    m, k = t.shape
    fewest = max(4, k // 5) if fewest is None else max(1, int(fewest))
    if k < 2 * fewest:
        return np.zeros((m, k), bool), np.zeros(m, bool)
    rows = np.arange(m)
    order = np.argsort(t, axis=1)
    ts = np.take_along_axis(t, order, axis=1)
    s1, s2 = np.cumsum(ts, axis=1), np.cumsum(ts * ts, axis=1)
    n_lo = np.arange(1, k)
    ss_lo = s2[:, :-1] - s1[:, :-1] ** 2 / n_lo
    ss_hi = (s2[:, -1:] - s2[:, :-1]) - (s1[:, -1:] - s1[:, :-1]) ** 2 / (k - n_lo)
    within = np.where((n_lo >= fewest) & (k - n_lo >= fewest), ss_lo + ss_hi, np.inf)
    b = within.argmin(axis=1)  # the lower group is ts[:, :b + 1]
    sd = np.sqrt(np.maximum(np.maximum(ss_lo[rows, b] / (b + 1), ss_hi[rows, b] / (k - b - 1)), 0.0))
    apart = ts[rows, b + 1] - ts[rows, b] > gap * sd
    lower = np.argsort(order, axis=1) <= b[:, None]
    return lower, apart


def _plane_shares(neigh: np.ndarray, weights: np.ndarray | None = None):
    """``l3 / (l1 + l2 + l3)`` of each (weighted) neighbourhood, its least-spread direction and its
    centred points. ``neigh`` (m, k, 3); ``weights`` (m, k) of 0 / 1, or None (all 1)."""
    w = np.ones(neigh.shape[:2]) if weights is None else weights
    mean = np.einsum("mk,mki->mi", w, neigh) / np.maximum(w.sum(axis=1), 1.0)[:, None]
    c = neigh - mean[:, None]
    ev, vec = np.linalg.eigh(np.einsum("mk,mki,mkj->mij", w, c, c))  # ascending
    ev = np.clip(ev, 0.0, None)
    total = ev.sum(axis=1)
    share = np.divide(ev[:, 0], total, out=np.zeros(len(ev)), where=total > 0)
    return share, vec, c, total


def _neighbourhood_shares(neigh: np.ndarray) -> np.ndarray:
    """Thickness share of each neighbourhood ``neigh`` (m, k, 3): its plane share or, where that is
    above ``SURFACE_LIMIT``, the least of it, its quadric share and (two faces of a thin wall) its
    two-sheet share (:func:`thickness_share`)."""
    share = _plane_shares(neigh)[0]
    thick = share > SURFACE_LIMIT  # the others are flat already: only these are looked at again
    if neigh.shape[1] >= 8 and thick.any():
        share[thick] = _curved_or_two_faced(neigh[thick])
    return share


def _curved_or_two_faced(neigh: np.ndarray) -> np.ndarray:
    """The least of the plane, quadric and two-sheet shares of each neighbourhood (m, k, 3)."""
    m, k, _ = neigh.shape
    share, vec, c, total = _plane_shares(neigh)
    # quadric: a height field w = f(u, v) of degree 2 in each of the three principal frames;
    # the residual (per degree of freedom left) over the whole spread
    best = share.copy()
    for h in range(3):
        u, v = (np.einsum("mki,mi->mk", c, vec[:, :, j]) for j in range(3) if j != h)
        w = np.einsum("mki,mi->mk", c, vec[:, :, h])
        a = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=-1)
        ata = np.einsum("mki,mkj->mij", a, a) + 1e-12 * (1.0 + total)[:, None, None] * np.eye(6)
        coef = np.linalg.solve(ata, np.einsum("mki,mk->mi", a, w)[..., None])[..., 0]
        res = w - np.einsum("mki,mi->mk", a, coef)
        rss = (res * res).sum(axis=1) * k / (k - 6)
        best = np.minimum(best, np.divide(rss, total, out=np.ones(m), where=total > 0))
    # two sheets: the points in two groups clearly apart along the least-spread direction
    lower, apart = two_faces(np.einsum("mki,mi->mk", c, vec[:, :, 0]))
    if apart.any():
        low = lower[apart].astype(float)
        faces = np.maximum(_plane_shares(neigh[apart], low)[0], _plane_shares(neigh[apart], 1.0 - low)[0])
        best[apart] = np.minimum(best[apart], faces)
    return best


def check_surface_like(points: np.ndarray, tree=None, spacing: float | None = None, noise: float | None = None,
                       source: str = "<array>", limit: float = SURFACE_LIMIT) -> None:
    """Refuse a cloud that does not sample a surface (random points in a volume, a blob of noise).

    Such a cloud is sliced without complaint into contours of nothing and
    built into a wrong part; this check stops it. The figure is the
    thickness share (:func:`thickness_share`: the flattest of a plane, a
    quadric and two faces) of each point's neighbourhood at 20 and at 80
    neighbours (the range of the slicer's surfels), at the scale where it is
    flatter, and its median over ``SURFACE_SAMPLE`` points (one KD-tree
    query); the cloud is refused when it exceeds ``limit``. A thin closed
    shell (a lens, a blade, a fin) is a surface: neighbourhoods that reach
    across it hold both faces, or wrap a rim curved tighter than they are
    wide, and only the plane share called those a volume.

    Measured (that median; the plane share alone at 20 / 80 points, as
    this check used it before, in brackets where it differs):

    * refused: random points in a 100 mm cube, 50 to 50,000 points, 0.162 to
      0.190; a Gaussian blob 0.198, a uniform ball 0.185, a cubic grid 0.30;
      random points filling a 100 x 100 x 6 mm slab; a 50 mm sphere with
      normal noise of 3 and 10 times its clean spacing, 0.105 and 0.188;
    * passed: tori and ellipsoids of 5,000 to 1,000,000 points, clean and
      with 0.1 mm noise; real scans: a mechanical part, merged and single
      range scans of a sculpture, PCD and LAS files from 397 points up (all
      at most 0.022 with the plane share alone); thin closed shells (ellipsoids 50
      to 300 mm across, 1 to 10 mm thick, 2,000 to 20,000 points sampled
      evenly or crowding the rim, noise to 2 % of the thickness, any
      orientation) at most 0.015 over 40 random ones (the plane share
      refused the 100 x 100 x 4 mm lens of a scaled sphere, 0.078 / 0.145);
    * in between, passed: that sphere with noise of 1 and 2 times its
      spacing, 0.017 and 0.060: noisy, but flat at 80 points. Sparse
      clouds: a torus (tube 25 mm) of 200 points passes (0.038, the quadric;
      the plane share 0.082 refused it), of 100 points is refused (0.096).

    Margin: the limit 0.07 is 3.2 times the thickest real scan (a sparse PCD
    of 397 points, 0.022) and 2.3 times below the thinnest volume (0.162). Noise over
    spacing separates less well: surfaces up to 0.41, volumes from 0.87
    (the grid), 2.1 times apart.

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
    per_point = _shares(pts, tree, SURFACE_NEIGHBOURS)
    # each neighbourhood at the scale where it is flattest (a thin wall's faces are apart at 20
    # points and one sheet at 80; a tight rim the other way round)
    flattest = float(np.median(np.minimum.reduce(list(per_point.values()))))
    if flattest <= limit:
        return
    shares = {k: float(np.median(v)) for k, v in per_point.items()}
    if spacing is None or noise is None:
        from .stats import noise_profile, point_spacing

        spacing = point_spacing(pts, tree) if spacing is None else spacing
        noise = noise_profile(pts, tree)[0] if noise is None else noise
    ratio = f"{noise / spacing:.2f} x" if spacing > 0 else "more than"
    measured = ", ".join(f"{100 * v:.1f} % at {k} points" for k, v in shares.items())
    raise InputError(_one_line(
        f"{source}: {n:,} points that do not sample a surface: their neighbourhoods are not flat "
        f"(thickness share {measured}, {100 * flattest:.1f} % at the flatter scale of each point; a scanned surface: under 3 %, points filling a volume: 17 % or more; "
        f"refused above {100 * limit:g} %), and the noise {noise:.3g} mm is {ratio} the point spacing "
        f"{spacing:.3g} mm"),
        hint="this looks like random points or noise filling a volume, not a scan of a part's surface: "
             "check the file and its export settings (surface points, not a volume or voxel grid); "
             "a real scan this noisy or this sparse cannot be sliced: scan the part again, more densely")
