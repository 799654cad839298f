"""Weighted least-squares B-spline fitting of planar contours (paper, section 5).

Closed contours are uniform periodic B-splines (C^(degree-1) everywhere,
the seam included); open ones are clamped. Fitting alternates a weighted
least-squares solve for the control points with re-projection of the data
onto the curve (parameter correction), so the fit minimises orthogonal
distances rather than distances at the initial chord-length parameters.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from ..errors import ContourError
from . import cubic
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
    from scipy.interpolate import BSpline  # (lazily: the closed contours' fast path never needs it)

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


# -- fast path: uniform periodic cubic (the closed contours) --------------------
# On span [i, i+1) with t = u - i the four non-zero basis functions act on the
# poles i, i+1, i+2, i+3 (mod n); these are the standard uniform cubic weights.

def _cubic_basis(u: np.ndarray, n: int):
    """Pole indices (m, 4) and their basis weights (m, 4) at parameters ``u`` of the periodic cubic."""
    i = np.floor(u).astype(np.int64)
    idx = np.mod(np.mod(i, n)[:, None] + np.arange(4), n)
    return idx, cubic.basis(u - i)


def _band_entry(band: np.ndarray, n: int, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Entries A[r, c] of the symmetric periodic band matrix held as ``band[k, j] = A[j, j + k mod n]``."""
    k, kk = np.mod(c - r, n), np.mod(r - c, n)
    return np.where(k <= 3, band[np.minimum(k, 3), r], np.where(kk <= 3, band[np.minimum(kk, 3), c], 0.0))


def _solve_periodic_band(band: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Solve the SPD periodic band system (bandwidth 3, n >= 7); None if it is not positive definite.

    The periodic corners couple only the last three unknowns with the first
    ones, so those three are the border of a Schur complement: one banded
    Cholesky (LAPACK ``dpbsv``) of the interior block for the right-hand
    sides and the three border columns, then a 3 x 3 solve.
    """
    n = band.shape[1]
    m = n - 3
    ab = np.zeros((4, m))
    for k in range(4):
        ab[k, : m - k] = band[k, : m - k]  # lower band storage: ab[k, j] = A[j + k, j]
    inner, border = np.arange(m), np.arange(m, n)
    a_ib = _band_entry(band, n, inner[:, None], border[None, :])
    a_bb = _band_entry(band, n, border[:, None], border[None, :])
    _, x, info = lapack.dpbsv(ab, np.hstack([rhs[:m], a_ib]), lower=1)
    if info != 0:
        return None
    y, z = x[:, :2], x[:, 2:]
    try:
        xb = np.linalg.solve(a_bb - a_ib.T @ z, rhs[m:] - a_ib.T @ y)
    except np.linalg.LinAlgError:
        return None
    return np.vstack([y - z @ xb, xb])


def _solve_periodic_cubic(u, pts, w, n, smooth):
    """Control points of the weighted least-squares periodic cubic with a fairness term.

    The normal matrix is assembled straight into its four band arrays
    ``band[k, j] = A[j, j + k mod n]`` (one bincount per pair of basis
    functions) and solved by :func:`_solve_periodic_band`.
    """
    if n < 7:
        return _solve_periodic_cubic_coo(u, pts, w, n, smooth)
    i = np.floor(u).astype(np.int64)
    v = cubic.basis(u - i).T
    i = np.mod(i, n)
    wv = [w * b for b in v]
    rhs = np.zeros((n, 2))
    for a in range(4):
        ia = np.mod(i + a, n)
        rhs[:, 0] += np.bincount(ia, wv[a] * pts[:, 0], n)
        rhs[:, 1] += np.bincount(ia, wv[a] * pts[:, 1], n)
    band = np.zeros((4, n))
    for a in range(4):
        ia = np.mod(i + a, n)
        for b in range(a, 4):
            band[b - a] += np.bincount(ia, wv[a] * v[b], n)
    scale = band[0].sum() / n
    # periodic second-difference fairness D^T D: stencil 1 -4 6 -4 1
    band[:3] += (smooth * scale) * np.array([6.0, -4.0, 1.0])[:, None]
    poles = _solve_periodic_band(band, rhs)
    if poles is None:  # not positive definite (degenerate data): the general sparse path
        return _solve_periodic_cubic_coo(u, pts, w, n, smooth)
    return poles


def _solve_periodic_cubic_coo(u, pts, w, n, smooth):
    idx, v = _cubic_basis(u, n)
    wv = v * w[:, None]
    rows = np.repeat(idx, 4, axis=1).ravel()
    cols = np.tile(idx, (1, 4)).ravel()
    vals = (np.repeat(wv, 4, axis=1) * np.tile(v, (1, 4))).ravel()
    rhs = np.stack([np.bincount(idx.ravel(), (wv * pts[:, d:d + 1]).ravel(), n) for d in range(2)], 1)
    diag = np.bincount(rows[rows == cols], vals[rows == cols], n)
    scale = diag.sum() / n
    # periodic second-difference fairness D^T D: stencil 1 -4 6 -4 1
    k = np.arange(n)
    f_rows = np.tile(k, 5)
    f_cols = np.concatenate([np.mod(k + off, n) for off in (0, 1, -1, 2, -2)])
    f_vals = np.repeat(np.array([6.0, -4.0, -4.0, 1.0, 1.0]) * smooth * scale, n)
    # sparse LU: the matrix is banded with periodic corners; dense LAPACK
    # through a threaded BLAS is slower here and erratic on a loaded machine
    lhs = coo_matrix((np.concatenate([vals, f_vals]), (np.concatenate([rows, f_rows]),
                      np.concatenate([cols, f_cols]))), shape=(n, n)).tocsc()
    try:
        return splu(lhs).solve(rhs)
    except RuntimeError:  # singular: least squares
        return np.linalg.lstsq(lhs.toarray(), rhs, rcond=None)[0]


def _newton_periodic_cubic(coeffs, pts, u, steps=2):
    """Foot-point iteration of ``pts`` on the periodic cubic from the seeds ``u``; (u, distance)."""
    n = len(coeffs)
    for _ in range(steps):
        p, t1, t2 = cubic.evaluate_all(coeffs, u)
        r = p - pts
        f = (r * t1).sum(axis=1)
        fp = (t1 * t1).sum(axis=1) + (r * t2).sum(axis=1)
        ok = np.abs(fp) > 1e-12
        u = np.mod(u - np.clip(np.where(ok, f / np.where(ok, fp, 1.0), 0.0), -0.5, 0.5), n)
    return u, np.linalg.norm(cubic.evaluate(coeffs, u) - pts, axis=1)


def _closest_periodic_cubic(poles, pts, samples_per_span=6, newton=2, seeds=None):
    """Closest-point parameters on the periodic cubic: dense-sample seeds (or ``seeds``), then Newton."""
    n = len(poles)
    coeffs = cubic.span_coefficients(poles)
    if seeds is None:
        us = np.arange(n * samples_per_span) / samples_per_span
        _, j = cKDTree(cubic.evaluate(coeffs, us)).query(pts)
        seeds = us[j]
    return _newton_periodic_cubic(coeffs, pts, np.mod(np.asarray(seeds, float), n), newton)


def _solve(u, pts, w, degree, n_poles, periodic, smooth):
    if periodic and degree == 3:
        return periodic_knots(n_poles, 3), _solve_periodic_cubic(u, pts, w, n_poles, smooth)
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


def closest_params(knots, poles_full, degree, pts, domain, periodic, samples_per_span=6, seeds=None,
                    uniform=True):
    """Closest-point parameters of ``pts`` on the curve (dense seed + 2 Newton steps).

    ``seeds`` (parameters near the answer, e.g. those of the previous fit)
    replace the dense seed on the uniform periodic cubic, where Newton from
    a close seed converges to the same foot point. ``uniform`` False: a
    periodic curve whose knots are not ``-3 .. n+3`` (the general path).
    """
    if periodic and degree == 3 and uniform:
        return _closest_periodic_cubic(np.asarray(poles_full)[:-3], pts, samples_per_span, seeds=seeds)
    from scipy.interpolate import BSpline

    a, b = domain
    spl = BSpline(knots, poles_full, degree)
    ns = max(64, int((b - a) * samples_per_span))
    us = np.linspace(a, b, ns, endpoint=not periodic)
    vals, mults = np.unique(np.asarray(knots, float), return_counts=True)
    brk = vals[(mults >= degree) & (vals > a) & (vals < b)]
    ends = np.asarray(poles_full, float)[[0, -1]]
    kinked = not periodic and (brk.size > 0 or bool(np.allclose(ends[0], ends[1], rtol=0.0, atol=1e-12)))
    if not kinked:
        _, j = cKDTree(spl(us)).query(pts)
        return _newton_feet(spl, pts, us[j], np.full(len(pts), a), np.full(len(pts), b), a, b, periodic)
    # C0 corners (knots of multiplicity >= degree) or a clamped closed seam:
    # a foot stays on the smooth piece of its seed (Newton across a corner
    # follows the wrong side's tangent), and a seed at a corner or at the
    # seam belongs to either side: the better of the pieces on both sides
    # of the nearest two samples
    edges = np.concatenate([[a], brk, [b]])
    _, j = cKDTree(spl(us)).query(pts, k=2)
    seed = us[j[:, 0]]
    k = np.clip(np.searchsorted(edges, seed, side="right") - 1, 0, len(edges) - 2)
    best_u, best_d = _newton_feet(spl, pts, seed, edges[k], edges[k + 1], a, b, False)
    # (only the seeds within two samples of a corner or the seam can belong to either side)
    step = (b - a) / max(ns - 1, 1)
    near = np.flatnonzero((np.abs(edges[None, :] - seed[:, None]).min(axis=1) <= 2 * step)
                          | (np.abs(edges[None, :] - us[j[:, 1]][:, None]).min(axis=1) <= 2 * step))
    if near.size:
        q, bu, bd = pts[near], best_u[near], best_d[near]
        for sd, side in ((us[j[near, 0]], "left"), (us[j[near, 1]], "right"), (us[j[near, 1]], "left")):
            k = np.clip(np.searchsorted(edges, sd, side=side) - 1, 0, len(edges) - 2)
            u, d = _newton_feet(spl, q, sd, edges[k], edges[k + 1], a, b, False)
            better = d < bd
            bu, bd = np.where(better, u, bu), np.where(better, d, bd)
        best_u[near], best_d[near] = bu, bd
    return best_u, best_d


def _newton_feet(spl, pts, u, lo, hi, a, b, periodic, steps=2):
    """Newton foot-point steps from ``u``, kept within [lo, hi] (or taken mod the period); (u, distance)."""
    for _ in range(steps):
        uu = np.mod(u - a, b - a) + a if periodic else np.clip(u, lo, hi)
        r = spl(uu) - pts
        # derivatives at the parameters, not derivative splines (scipy makes none at a triple knot)
        t1, t2 = spl(uu, 1), spl(uu, 2)
        f = np.einsum("ij,ij->i", r, t1)
        fp = np.einsum("ij,ij->i", t1, t1) + np.einsum("ij,ij->i", r, t2)
        step = np.where(np.abs(fp) > 1e-12, f / np.where(np.abs(fp) > 1e-12, fp, 1.0), 0.0)
        u = uu - np.clip(step, -0.5, 0.5)
    u = np.mod(u - a, b - a) + a if periodic else np.clip(u, lo, hi)
    return u, np.linalg.norm(spl(u) - pts, axis=1)


def fit_bspline(points: np.ndarray, params: np.ndarray | None = None, weights: np.ndarray | None = None,
                n_poles: int | None = None, closed: bool = True, degree: int = 3,
                smooth: float = 1e-4, iterations: int = 2, with_residuals: bool = True,
                seeded: bool = False, return_params: bool = False):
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
    seeded : bool
        Project the data in each correction round by Newton from their
        current parameters instead of from a dense sampling of the curve:
        right when ``params`` are already close to the feet (a refit), not
        when they come from a polygon far from the curve.
    return_params : bool
        Also return the data's last parameters (normalised to [0, 1)).

    Returns
    -------
    Contour, or (Contour, params) with ``return_params``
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
            # the data's feet moved little with the last solve: Newton from
            # their current parameters (closed cubics) finds them again
            u, dist = closest_params(knots, full, degree, pts, domain, closed,
                                      seeds=u if seeded else None)
    c = Contour(degree=degree, knots=knots, control_points=full, closed=closed,
                residuals=dist if with_residuals else np.zeros(0), weights=w.copy())
    return (c, u / span) if return_params else c


def fit_closed_bspline(points: np.ndarray, weights: np.ndarray | None = None,
                       n_poles: int | None = None, degree: int = 3, params: np.ndarray | None = None,
                       smooth: float = 1e-4) -> Contour:
    """Closed periodic B-spline through ordered points (see :func:`fit_bspline`)."""
    return fit_bspline(points, params=params, weights=weights, n_poles=n_poles, closed=True,
                       degree=degree, smooth=smooth)


def curve_distance(contour: Contour, pts: np.ndarray, seeds: np.ndarray | None = None) -> np.ndarray:
    """Orthogonal distances (mm) from points (m, 2) to a contour's B-spline.

    ``seeds``: parameters near the feet (normalised to the domain, [0, 1]),
    for closed cubics only; without them the curve is densely sampled.
    """
    a, b = contour.domain
    s = None if seeds is None else a + np.asarray(seeds, float) * (b - a)
    _, d = closest_params(np.asarray(contour.knots, float), np.asarray(contour.control_points, float),
                           contour.degree, np.asarray(pts, float), contour.domain, contour.periodic, seeds=s,
                           uniform=_uniform(contour))
    return d


def _uniform(contour: Contour) -> bool:
    return cubic.is_uniform_periodic(contour.degree, contour.knots, contour.closed, len(contour.control_points))


def arc_length_params(contour: Contour, pts: np.ndarray, samples: int = 4000,
                      seeds: np.ndarray | None = None) -> np.ndarray:
    """Normalised arc-length parameters (in [0, 1]) of the closest curve points to ``pts``.

    ``seeds``: see :func:`curve_distance`.
    """
    a, b = contour.domain
    us = np.linspace(a, b, samples)
    seg = np.linalg.norm(np.diff(contour.evaluate(us), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s0 = None if seeds is None else a + np.asarray(seeds, float) * (b - a)
    u, _ = closest_params(np.asarray(contour.knots, float), np.asarray(contour.control_points, float),
                           contour.degree, np.asarray(pts, float), contour.domain, contour.periodic, seeds=s0,
                           uniform=_uniform(contour))
    out = np.interp(u, us, s) / s[-1]
    return np.mod(out, 1.0) if contour.closed else out
