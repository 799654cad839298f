"""Contours with sharp corners: B-splines with a knot of full multiplicity at each corner.

A cubic with a knot of multiplicity 3 at a parameter passes through one of
its control points there and is only C0: a corner. Elsewhere it stays C2.
:func:`fit_cornered` fits such a curve to ordered data by the same weighted
least squares and second-difference fairness as
:func:`~thicklayer.core.bspline.fit_bspline`, with no fairness across a
corner. A closed contour with corners is written clamped, its seam at one of
them, its last control point tied to its first: still one
``scipy.interpolate.BSpline``, and exact in STEP (a knot vector with
multiplicities).

:func:`find_corners` locates corners on an ordered chain of vote averages:
where the direction turns by more than ``angle`` within a short arc and both
sides are straight (they fit lines to within a fraction of the chain's
spacing), the corner is placed at the intersection of the two side lines,
not at a datum.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from ..errors import ContourError
from .bspline import closest_params
from .types import Contour

DEGREE = 3


def cornered_knots(breaks: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """Clamped cubic knots on ``[breaks[0], breaks[-1]]``: ``spans[j]`` uniform spans between
    ``breaks[j]`` and ``breaks[j + 1]``, each inner break a knot of multiplicity 3."""
    parts = [np.full(DEGREE + 1, breaks[0])]
    for j, m in enumerate(spans):
        inner = np.linspace(breaks[j], breaks[j + 1], int(m) + 1)[1:-1]
        parts.append(inner)
        last = j == len(spans) - 1
        parts.append(np.full(DEGREE + 1 if last else DEGREE, breaks[j + 1]))
    return np.concatenate(parts)


def _fairness(n: int, corner_poles: np.ndarray) -> csr_matrix:
    """Second differences of the control polygon, none centred on a corner pole."""
    centre = np.setdiff1d(np.arange(1, n - 1), corner_poles)
    r = np.arange(len(centre))
    rows = np.concatenate([r, r, r])
    cols = np.concatenate([centre - 1, centre, centre + 1])
    vals = np.concatenate([np.ones(len(r)), -2 * np.ones(len(r)), np.ones(len(r))])
    return csr_matrix((vals, (rows, cols)), shape=(len(r), n))


def fit_cornered(points: np.ndarray, params: np.ndarray, corners: np.ndarray, *,
                 weights: np.ndarray | None = None, n_poles: int | None = None, closed: bool = True,
                 smooth: float = 1e-4, iterations: int = 2, with_residuals: bool = True,
                 corner_points: np.ndarray | None = None, clear: float = 0.0) -> Contour:
    """Weighted least-squares cubic with a C0 corner at each of ``corners``.

    Parameters
    ----------
    points : (n, 2) float64, mm
        Data, with their parameters ``params`` in [0, 1) (closed) or [0, 1] (open).
    corners : (k,) float64
        Parameters of the corners (same scale as ``params``), k >= 1 for a closed curve.
    weights, n_poles, smooth, iterations, with_residuals
        As :func:`~thicklayer.core.bspline.fit_bspline`; ``n_poles`` counts
        the knot spans shared out between the corners (by parameter length).
    corner_points : (k, 2) float64, optional
        Where the corners are (e.g. the intersection of the sides' lines):
        the corner poles are held there instead of being fitted.
    clear : float, mm
        With ``corner_points``: data within this of a corner are left out
        (cell averages of data straddling the corner lie inside it and
        would bend the sides beside it).

    Returns
    -------
    Contour
        Clamped; closed: the seam at the first corner, the parameter
        running from it, the last control point equal to the first.
    """
    from scipy.interpolate import BSpline  # (lazily: most slices have no corner)

    pts = np.asarray(points, float)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, float)
    u = np.asarray(params, float)
    cs = np.asarray(corners, float).ravel()
    order = np.argsort(np.mod(cs, 1.0) if closed else cs)
    cs = cs[order]
    cpts = None if corner_points is None else np.asarray(corner_points, float).reshape(-1, 2)[order]
    if cpts is not None and clear > 0:
        far = cKDTree(cpts).query(pts)[0] > clear
        pts, w, u = pts[far], w[far], u[far]
    n = len(pts)
    if closed and cs.size == 0:
        raise ContourError("fit_cornered: a closed curve needs at least one corner (fit_bspline fits one without)")
    if n < 2 * DEGREE + 2:
        raise ContourError(f"cannot fit a cornered B-spline to {n} points (need at least {2 * DEGREE + 2})")
    if closed:
        c0 = cs[0]
        u = np.mod(u - c0, 1.0)
        inner = np.mod(cs[1:] - c0, 1.0)
        breaks = np.concatenate([[0.0], inner, [1.0]])
    else:
        breaks = np.concatenate([[0.0], np.clip(cs, 0.0, 1.0), [1.0]])
        u = np.clip(u, 0.0, 1.0)
    if np.any(np.diff(breaks) <= 1e-9):
        raise ContourError("fit_cornered: two corners at the same parameter")
    if n_poles is None:
        n_poles = max(8, n // 8)
    lengths = np.diff(breaks)
    spans = np.maximum(1, np.round(n_poles * lengths).astype(int))
    total = float(spans.sum())
    knots = cornered_knots(breaks * total, spans)
    m = len(knots) - DEGREE - 1
    uu = u * total
    corner_u = breaks[1:-1] * total
    # the pole the curve passes through at each corner (basis weight 1 there)
    at = BSpline.design_matrix(np.concatenate([[0.0], corner_u, [total]]), knots, DEGREE).toarray()
    corner_poles = np.argmax(at, axis=1)
    held = np.zeros(m, bool)
    if cpts is not None:
        fixed_at = corner_poles[:-1] if closed else corner_poles[1:-1]
        held_xy = np.zeros((m, 2))
        held[fixed_at] = True
        held_xy[fixed_at] = cpts
        if closed:
            held[m - 1] = True
            held_xy[m - 1] = cpts[0]
    d2 = _fairness(m, corner_poles)
    # columns of the unknowns: closed, the last pole is the first
    col = np.arange(m)
    if closed:
        col[m - 1] = 0
    free = ~held
    if closed:
        free[m - 1] = False  # never its own unknown
    unknown = np.full(m, -1)
    ids = np.flatnonzero(free)
    unknown[ids] = np.arange(len(ids))
    n_unknown = len(ids)
    if n_unknown == 0:
        raise ContourError("fit_cornered: every control point is held")
    domain = (0.0, total)
    for it in range(iterations + 1):
        b = BSpline.design_matrix(np.clip(uu, 0.0, total), knots, DEGREE).tocoo()
        full_b = csr_matrix((b.data, (b.row, col[b.col])), shape=(n, m))
        fixed = np.zeros((m, 2))
        if held.any():
            fixed[held] = held_xy[held]
        if closed and held[0]:
            fixed[m - 1] = fixed[0]
        # map full columns to unknowns; held columns go to the right-hand side
        bc = b.col
        keep = unknown[col[bc]] >= 0
        a = coo_matrix((b.data[keep], (b.row[keep], unknown[col[bc[keep]]])), shape=(n, n_unknown)).tocsr()
        rhs_pts = pts - np.asarray(full_b @ fixed) if held.any() else pts
        aw = a.multiply(w[:, None]).tocsr()
        lhs = (a.T @ aw).tocsc()
        scale = lhs.diagonal().sum() / max(n_unknown, 1)
        # fairness on the full control polygon, folded onto the unknowns
        dc = d2.tocoo()
        dcol = col[dc.col]
        dk = unknown[dcol] >= 0
        d_u = coo_matrix((dc.data[dk], (dc.row[dk], unknown[dcol[dk]])), shape=(d2.shape[0], n_unknown)).tocsr()
        d_rhs = -np.asarray(d2 @ fixed) if held.any() else np.zeros((d2.shape[0], 2))
        lhs = (lhs + (smooth * scale) * (d_u.T @ d_u)).tocsc()
        rhs = np.asarray(aw.T @ rhs_pts) + (smooth * scale) * np.asarray(d_u.T @ d_rhs)
        try:
            sol = splu(lhs).solve(rhs)
        except RuntimeError:
            sol = np.linalg.lstsq(lhs.toarray(), rhs, rcond=None)[0]
        poles = fixed.copy()
        poles[ids] = sol
        if closed:
            poles[m - 1] = poles[0]
        if it < iterations or with_residuals:
            uu, dist = closest_params(knots, poles, DEGREE, pts, domain, False)
    return Contour(degree=DEGREE, knots=knots, control_points=poles, closed=closed,
                   residuals=dist if with_residuals else np.zeros(0), weights=w.copy())


# -- detection -----------------------------------------------------------------
#: a corner turns the contour by more than this, degrees
MIN_TURN_DEG = 30.0


def _running_sums(x, y):
    """Cumulative sums (from 0) of x, y, x^2, xy, y^2 for :func:`_window_lines`."""
    return tuple(np.concatenate([[0.0], np.cumsum(v)]) for v in (x, y, x * x, x * y, y * y))


def _window_lines(x, y, s, lo, hi, sums=None):
    """Principal lines of the points with ``lo <= s < hi`` (per row): count, mean, unit direction
    along increasing ``s``, and the RMS distance of the points to the line (``sums``: the
    :func:`_running_sums` of x and y, if at hand)."""
    cx, cy, cxx, cxy, cyy = _running_sums(x, y) if sums is None else sums
    i0 = np.searchsorted(s, lo, side="left")
    i1 = np.searchsorted(s, hi, side="left")
    cnt = (i1 - i0).astype(float)
    safe = np.maximum(cnt, 1.0)
    mx, my = (cx[i1] - cx[i0]) / safe, (cy[i1] - cy[i0]) / safe
    vxx = (cxx[i1] - cxx[i0]) / safe - mx * mx
    vxy = (cxy[i1] - cxy[i0]) / safe - mx * my
    vyy = (cyy[i1] - cyy[i0]) / safe - my * my
    ang = 0.5 * np.arctan2(2 * vxy, vxx - vyy)
    d = np.stack([np.cos(ang), np.sin(ang)], 1)
    # orient along the walk: from the window's first point to its last
    last = np.clip(i1 - 1, 0, len(x) - 1)
    first = np.clip(i0, 0, len(x) - 1)
    run = np.stack([x[last] - x[first], y[last] - y[first]], 1)
    d = np.where(((d * run).sum(1) < 0)[:, None], -d, d)
    half = 0.5 * (vxx + vyy)
    lam = half - np.sqrt(np.maximum(0.25 * (vxx - vyy) ** 2 + vxy * vxy, 0.0))
    rms = np.sqrt(np.maximum(lam, 0.0))
    return cnt, np.stack([mx, my], 1), d, rms


def find_corners(points: np.ndarray, closed: bool, *, window: float, max_radius: float,
                 votes: np.ndarray | None = None, arc: np.ndarray | None = None, length: float | None = None,
                 min_turn_deg: float = MIN_TURN_DEG):
    """Sharp corners of an ordered chain of points (e.g. cell averages of votes along a contour).

    A corner is where the two sides, fitted by lines on ``window`` of arc
    on either side (leaving out two point spacings around the candidate),
    turn by more than ``min_turn_deg`` and every datum (of ``votes``,
    default the chain) within ``window`` of the lines' intersection lies on
    the two sides, to a quarter of the distance ``r (1 - cos(turn / 2))``
    from the middle of a fillet of radius ``max_radius`` to them: a fillet
    of that radius or more leaves them by more (its samples, a point
    spacing apart, by about half that distance or more). Where the data
    scatter more than that tolerance a corner cannot be told from such a
    fillet, and none is found. A fillet of a larger radius, a circle or an ellipse has
    no corner; a corner too close to another for ``window`` is tried again
    with the window halved (down to four point spacings; the data are
    checked within ``2 max_radius`` of the corner at least).

    ``arc`` (with ``length``, the whole curve's): the points' arc-length
    positions along the curve, increasing, when the chain's own cumulative
    chord would not do (where the points zig-zag beside a sharp tip).

    Returns
    -------
    (k,) indices of the chain points nearest the corners (in chain order),
    the corners (k, 2): the intersections of the side lines, and the unit
    directions (k, 2) of the sides coming in and going out.
    """
    p = np.asarray(points, float)
    n = len(p)
    none = np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
    if n < 12:
        return none
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]) if closed else p, axis=0), axis=1)
    if arc is None:
        s = np.concatenate([[0.0], np.cumsum(seg)])
        length = s[-1]
        s = s[:n]
    else:
        s = np.asarray(arc, float)
    h = float(np.median(np.diff(s)))
    if closed:  # three laps: windows wrap around the seam
        ext = np.vstack([p, p, p])
        es = np.concatenate([s - length, s, s + length])
    else:
        ext, es = p, s
    x, y = ext[:, 0], ext[:, 1]
    sums = _running_sums(x, y)
    data = None  # (a KD-tree of the data, built at the first candidate)
    min_turn = np.deg2rad(min_turn_deg)
    found_i: list[int] = []
    found_x: list[np.ndarray] = []
    found_d: list[tuple[np.ndarray, np.ndarray]] = []
    w = float(window)
    while w >= 4 * h:
        # a quarter of the window is left out on each side of a candidate: the
        # points nearest a corner are averages across it (or out of order)
        gap = max(2.0 * h, 0.25 * w)
        lc, lm, ld, lr = _window_lines(x, y, es, s - w, s - gap, sums)
        rc, rm, rd, rr = _window_lines(x, y, es, s + gap, s + w, sums)
        turn = np.arccos(np.clip((ld * rd).sum(1), -1.0, 1.0))
        # the middle of a fillet of max_radius is r (1 - cos(turn / 2)) off its two sides
        # (its samples, a spacing apart, about half that): the data may leave the sides by a
        # quarter of it (capped at its value at a right angle: on a short noisy window a
        # sharper turn is as likely the noise's)
        tol = 0.25 * max_radius * (1.0 - np.cos(0.5 * np.minimum(turn, 0.5 * np.pi)))
        ok = (lc >= 4) & (rc >= 4) & (turn > min_turn) & (np.maximum(lr, rr) <= tol)
        if not closed:
            ok &= (s - w >= 0) & (s + w <= length)
        for run in _runs(ok, closed):
            # where both sides are straightest: the windows clear of the corner's cells
            i = run[np.argmin(np.maximum(lr, rr)[run] - 1e-9 * turn[run])]
            corner = _intersection(lm[i], ld[i], rm[i], rd[i])
            if corner is None or any(np.linalg.norm(corner - c) < w for c in found_x):
                continue  # (or found with a larger window already)
            # every datum near the corner lies on the two sides (a fillet's leave them)
            # (within two fillet radii at least: on a shorter window lines that cut across a
            # fillet's arc pass close to all of it)
            if data is None:
                data = cKDTree(p if votes is None else np.asarray(votes, float))
            near = data.query_ball_point(corner, max(w, 2.0 * max_radius))
            if len(near) < 8 or _two_rays(corner, -ld[i], rd[i], data.data[near]).max() > tol[i]:
                continue
            # with data along both sides, not only beside the corner
            q = data.data[near] - corner
            if min(np.count_nonzero(q @ -ld[i] > 0.5 * w), np.count_nonzero(q @ rd[i] > 0.5 * w)) < 3:
                continue
            # and it lies ahead of the left side and behind the right one
            if (corner - lm[i]) @ ld[i] <= 0 or (corner - rm[i]) @ rd[i] >= 0:
                continue
            found_i.append(int(np.argmin(np.linalg.norm(p - corner, axis=1))))
            found_x.append(corner)
            found_d.append((ld[i], rd[i]))
        w *= 0.5
    if not found_i:
        return none
    order = np.argsort(found_i)
    d_in = np.asarray([d[0] for d in found_d])[order]
    d_out = np.asarray([d[1] for d in found_d])[order]
    return np.asarray(found_i)[order], np.asarray(found_x)[order], d_in, d_out


def _two_rays(x: np.ndarray, d0: np.ndarray, d1: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distances from the points ``q`` to the union of the rays from ``x`` along ``d0`` and ``d1``."""
    out = []
    for d in (d0, d1):
        t = np.maximum((q - x) @ d, 0.0)
        out.append(np.linalg.norm(q - x - t[:, None] * d[None, :], axis=1))
    return np.minimum(out[0], out[1])


def _runs(mask: np.ndarray, closed: bool) -> list[np.ndarray]:
    """Index runs of True in ``mask`` (a run across the seam joined when ``closed``)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    if closed and len(runs) > 1 and runs[0][0] == 0 and runs[-1][-1] == len(mask) - 1:
        runs = [np.concatenate([runs[-1], runs[0]])] + runs[1:-1]
    return runs


def _intersection(p0, d0, p1, d1):
    a = np.array([[d0[0], -d1[0]], [d0[1], -d1[1]]])
    det = np.linalg.det(a)
    if abs(det) < 1e-9:
        return None
    t = np.linalg.solve(a, p1 - p0)
    return p0 + t[0] * d0


def _polyline_distance(x: np.ndarray, q: np.ndarray) -> float:
    """Distance from the point ``x`` to the open polyline ``q``."""
    if len(q) < 2:
        return float(np.linalg.norm(q - x, axis=1).min()) if len(q) else np.inf
    a, b = q[:-1], q[1:]
    ab = b - a
    t = np.clip(((x - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * ab - x, axis=1).min())


def contour_corners(cells: np.ndarray, params: np.ndarray, closed: bool, separation: float,
                    votes: np.ndarray | None = None, heavy: np.ndarray | None = None,
                    length: float | None = None):
    """The corners of one contour's data before its fit (the hook of
    :func:`~thicklayer.core.contours.fit_layer`), or None without any.

    ``cells`` are the contour's vote cell averages with their ``params``
    (arc-length fractions) along it, ``votes`` its votes; only the cells
    ``heavy`` (a mask; default all) are used to find the corners; with the
    curve's ``length`` their arc-length positions are ``params * length``,
    otherwise their cumulative chord in parameter order. Sides are
    fitted on two separations of arc each; a fillet of radius ``separation / 2``
    or more (the separation is four point spacings or more: two spacings or
    more) is no corner.

    Returns
    -------
    (corner parameters, corner points, cell parameters) or None
        The cells within two separations of a corner get the parameter of
        their foot on the side they lie on (a smooth first fit rounds the
        corner, and its parameters put cells beside the corner on the wrong
        side of it).
    """
    if not closed:
        return None
    heavy = np.ones(len(cells), bool) if heavy is None else np.asarray(heavy, bool)
    order = np.flatnonzero(heavy)[np.argsort(params[heavy], kind="stable")]
    chain = cells[order]
    window = 2.0 * separation
    arc = None if length is None else np.asarray(params, float)[order] * length
    idx, pts, d_in, d_out = find_corners(chain, True, window=window, max_radius=separation / 2.0, votes=votes,
                                         arc=arc, length=length)
    if idx.size == 0:
        return None
    u = np.asarray(params, float)[order][idx]
    # two corners on one cell (a corner found twice, or sides too short to tell): the first
    keep = np.concatenate([[True], np.diff(u) > 1e-6])
    if keep.size > 1 and np.mod(u[0] - u[-1], 1.0) <= 1e-6:
        keep[-1] = False
    u, pts, d_in, d_out = u[keep], pts[keep], d_in[keep], d_out[keep]
    if length is None:
        length = float(np.linalg.norm(np.diff(np.vstack([chain, chain[:1]]), axis=0), axis=1).sum())
    cu = np.asarray(params, float).copy()
    for uc, x, da, db in zip(u, pts, d_in, d_out):
        du = np.mod(cu - uc + 0.5, 1.0) - 0.5
        q = cells - x
        near = (np.abs(du) * length <= window) & (np.linalg.norm(q, axis=1) <= window)
        ta, tb = q[near] @ -da, q[near] @ db
        ea = np.linalg.norm(q[near] + np.maximum(ta, 0)[:, None] * da, axis=1)
        eb = np.linalg.norm(q[near] - np.maximum(tb, 0)[:, None] * db, axis=1)
        on_b = eb < ea
        cu[near] = np.mod(uc + np.where(on_b, np.maximum(tb, 0), -np.maximum(ta, 0)) / length, 1.0)
    return u, pts, cu
