"""Weighted least-squares B-spline fitting of planar contours (paper, section 5).

Closed contours are uniform periodic B-splines (C^(degree-1) everywhere,
the seam included); open ones are clamped. Fitting alternates a weighted
least-squares solve for the control points with re-projection of the data
onto the curve (parameter correction), so the fit minimises orthogonal
distances rather than distances at the initial chord-length parameters.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline
from scipy.sparse import csr_matrix
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from ..errors import ContourError
from .types import Contour


def periodic_knots(n_poles: int, degree: int = 3) -> np.ndarray:
    """Uniform knots of a periodic B-spline with ``n_poles`` distinct poles; domain [0, n_poles]."""
    return np.arange(-degree, n_poles + degree + 1, dtype=float)


def clamped_knots(n_poles: int, degree: int = 3) -> np.ndarray:
    """Uniform clamped knots with domain [0, n_poles - degree]."""
    inner = np.arange(1, n_poles - degree, dtype=float)
    end = float(n_poles - degree)
    return np.concatenate([np.zeros(degree + 1), inner, np.full(degree + 1, end)])


def _design(u: np.ndarray, knots: np.ndarray, degree: int, n_poles: int, periodic: bool):
    """Sparse basis matrix (len(u), n_poles); periodic columns folded modulo n_poles."""
    m = BSpline.design_matrix(u, knots, degree).tocoo()
    cols = m.col % n_poles if periodic else m.col
    return csr_matrix((m.data, (m.row, cols)), shape=(len(u), n_poles))


def _second_difference(n: int, periodic: bool):
    rows = n if periodic else n - 2
    i = np.arange(rows)
    r = np.concatenate([i, i, i])
    c = np.concatenate([i % n, (i + 1) % n, (i + 2) % n])
    v = np.concatenate([np.ones(rows), -2 * np.ones(rows), np.ones(rows)])
    return csr_matrix((v, (r, c)), shape=(rows, n))


def _solve(u, pts, w, degree, n_poles, periodic, smooth):
    knots = periodic_knots(n_poles, degree) if periodic else clamped_knots(n_poles, degree)
    b = _design(u, knots, degree, n_poles, periodic)
    bw = b.multiply(w[:, None]).tocsr()
    lhs = b.T @ bw
    d2 = _second_difference(n_poles, periodic)
    # scale the fairness term to the data so that `smooth` is dimensionless
    scale = lhs.diagonal().sum() / n_poles
    lhs = (lhs + (smooth * scale) * (d2.T @ d2)).tocsc()
    rhs = np.asarray(bw.T @ pts)
    try:
        poles = splu(lhs).solve(rhs)
    except RuntimeError:  # singular: fall back to least squares
        poles = np.linalg.lstsq(lhs.toarray(), rhs, rcond=None)[0]
    return knots, poles


def _closest_params(knots, poles_full, degree, pts, domain, periodic, samples_per_span=6):
    """Closest-point parameters of ``pts`` on the curve (dense seed + 3 Newton steps)."""
    a, b = domain
    spl = BSpline(knots, poles_full, degree)
    ns = max(64, int((b - a) * samples_per_span))
    us = np.linspace(a, b, ns, endpoint=not periodic)
    _, j = cKDTree(spl(us)).query(pts)
    u = us[j]
    d1, d2 = spl.derivative(1), spl.derivative(2)
    for _ in range(2):
        uu = np.mod(u - a, b - a) + a if periodic else np.clip(u, a, b)
        r = spl(uu) - pts
        t1, t2 = d1(uu), d2(uu)
        f = np.einsum("ij,ij->i", r, t1)
        fp = np.einsum("ij,ij->i", t1, t1) + np.einsum("ij,ij->i", r, t2)
        step = np.where(np.abs(fp) > 1e-12, f / np.where(np.abs(fp) > 1e-12, fp, 1.0), 0.0)
        u = uu - np.clip(step, -0.5, 0.5)
    u = np.mod(u - a, b - a) + a if periodic else np.clip(u, a, b)
    dist = np.linalg.norm(spl(u) - pts, axis=1)
    return u, dist


def fit_bspline(points: np.ndarray, params: np.ndarray | None = None, weights: np.ndarray | None = None,
                n_poles: int | None = None, closed: bool = True, degree: int = 3,
                smooth: float = 1e-4, iterations: int = 2, with_residuals: bool = True) -> Contour:
    """Weighted least-squares B-spline through planar data.

    Parameters
    ----------
    points : (n, 2) float64, mm
        Data points (votes). Unless ``params`` is given they must be in order
        along the curve.
    params : (n,) float64, optional
        Initial parameters in [0, 1) (closed) or [0, 1] (open), e.g. from a
        polygon; chord length of the given order if omitted.
    weights : (n,) float64, optional
        Data weights (vote weights alpha); 1 if omitted.
    n_poles : int, optional
        Distinct control points. Default: one per ~8 data points, at least 8.
    closed : bool
        Periodic (closed, C2 at the seam for degree 3) or clamped (open).
    smooth : float
        Weight of a second-difference fairness term on the control polygon,
        relative to the data term. Keeps spans without data well defined.
    iterations : int
        Parameter-correction rounds (project data onto the curve, refit).
    with_residuals : bool
        Compute the final orthogonal residuals (one more projection).

    Returns
    -------
    Contour
        With ``residuals`` = orthogonal distances of the data to the curve.
    """
    pts = np.asarray(points, float)
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 2 or n < degree + 2:
        raise ContourError(f"cannot fit a B-spline to {n} points (need at least {degree + 2})")
    w = np.ones(n) if weights is None else np.asarray(weights, float)
    if n_poles is None:
        n_poles = max(8, n // 8)
    n_poles = int(min(n_poles, max(degree + 1, n - 1)))
    if params is None:
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if closed:
            seg = np.append(seg, np.linalg.norm(pts[0] - pts[-1]))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        params = s[:n] / s[-1]
    span = n_poles if closed else n_poles - degree
    u = np.asarray(params, float) * span
    if closed:
        u = np.mod(u, span)
    else:
        u = np.clip(u, 0.0, span)
    domain = (0.0, float(span))
    for it in range(iterations + 1):
        knots, poles = _solve(u, pts, w, degree, n_poles, closed, smooth)
        full = np.vstack([poles, poles[:degree]]) if closed else poles
        if it < iterations or with_residuals:
            u, dist = _closest_params(knots, full, degree, pts, domain, closed)
    return Contour(degree=degree, knots=knots, control_points=full, closed=closed,
                   residuals=dist if with_residuals else np.zeros(0), weights=w.copy())


def fit_closed_bspline(points: np.ndarray, weights: np.ndarray | None = None,
                       n_poles: int | None = None, degree: int = 3, params: np.ndarray | None = None,
                       smooth: float = 1e-4) -> Contour:
    """Closed periodic B-spline through ordered points (see :func:`fit_bspline`)."""
    return fit_bspline(points, params=params, weights=weights, n_poles=n_poles, closed=True,
                       degree=degree, smooth=smooth)


def curve_distance(contour: Contour, pts: np.ndarray) -> np.ndarray:
    """Orthogonal distances (mm) from points (m, 2) to a contour's B-spline."""
    _, d = _closest_params(np.asarray(contour.knots, float), np.asarray(contour.control_points, float),
                           contour.degree, np.asarray(pts, float), contour.domain, contour.closed)
    return d


def arc_length_params(contour: Contour, pts: np.ndarray, samples: int = 4000) -> np.ndarray:
    """Normalised arc-length parameters (in [0, 1]) of the closest curve points to ``pts``."""
    a, b = contour.domain
    us = np.linspace(a, b, samples)
    knots = np.asarray(contour.knots, float)
    cps = np.asarray(contour.control_points, float)
    spl = BSpline(knots, cps, contour.degree)
    seg = np.linalg.norm(np.diff(spl(us), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u, _ = _closest_params(knots, cps, contour.degree, np.asarray(pts, float), contour.domain, contour.closed)
    out = np.interp(u, us, s) / s[-1]
    return np.mod(out, 1.0) if contour.closed else out
