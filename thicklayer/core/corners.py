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
from scipy.interpolate import BSpline
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.linalg import splu

from ..errors import ContourError
from .bspline import _closest_params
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
                 corner_points: np.ndarray | None = None) -> Contour:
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

    Returns
    -------
    Contour
        Clamped; closed: the seam at the first corner, the parameter
        running from it, the last control point equal to the first.
    """
    pts = np.asarray(points, float)
    n = len(pts)
    w = np.ones(n) if weights is None else np.asarray(weights, float)
    u = np.asarray(params, float)
    cs = np.asarray(corners, float).ravel()
    order = np.argsort(np.mod(cs, 1.0) if closed else cs)
    cs = cs[order]
    cpts = None if corner_points is None else np.asarray(corner_points, float).reshape(-1, 2)[order]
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
            uu, dist = _closest_params(knots, poles, DEGREE, pts, domain, False)
    return Contour(degree=DEGREE, knots=knots, control_points=poles, closed=closed,
                   residuals=dist if with_residuals else np.zeros(0), weights=w.copy())
