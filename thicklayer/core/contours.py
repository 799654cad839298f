"""Separation of votes into contours, ordering, and curve fitting (paper, section 5).

1. **Separation.** Votes closer than the separation tolerance ``r`` are
   linked; the connected components are exactly those of the Euclidean
   minimum spanning tree with its edges longer than ``r`` cut. Groups too
   small in extent (``min_feature``) or in total weight (``min_weight``) are
   dropped.
2. **Polygon.** Each group is thinned to a chain of high-weight, locally
   averaged votes about ``r / 2.5`` apart, and the chain is walked along the
   vote tangents: from a point, the next is the nearest unvisited chain point
   ahead (within 60 degrees of the walking direction). A walk that comes back
   to its start is a closed loop; one that dead-ends is walked the other way
   from its start and gives an open contour. A group that holds several loops
   (two sections that nearly touch) is walked once per loop.
3. **Fit.** Every vote of the group is given the parameter of its nearest
   point on its loop's polygon, and a weighted least-squares B-spline is
   fitted (closed: periodic, C2 at the seam) with parameter correction.
4. **Nesting.** Closed contours are nested by containment: odd depth is a
   hole. Outer contours are made counter-clockwise, holes clockwise.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .bspline import curve_distance, fit_bspline
from .types import Contour, Votes


def separate(votes: Votes, tol: float) -> list[np.ndarray]:
    """Indices of the vote groups: components of the EMST cut at ``tol`` (mm)."""
    n = len(votes)
    if n == 0:
        return []
    pairs = cKDTree(votes.positions).query_pairs(tol, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    ncomp, lab = connected_components(g, directed=False)
    order = np.argsort(lab, kind="stable")
    splits = np.flatnonzero(np.diff(lab[order])) + 1
    return np.split(order, splits)


def thin(pos: np.ndarray, tan: np.ndarray, w: np.ndarray, cell: float):
    """Weighted averages of votes per grid cell: a denoised chain ~``cell`` apart."""
    key = np.floor(pos / cell).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    m = inv.max() + 1
    ws = np.bincount(inv, w, m)
    ws = np.where(ws > 0, ws, 1e-300)
    cx = np.bincount(inv, w * pos[:, 0], m) / ws
    cy = np.bincount(inv, w * pos[:, 1], m) / ws
    # tangents have no sign: average the doubled-angle representation
    ang2 = 2 * np.arctan2(tan[:, 1], tan[:, 0])
    sx = np.bincount(inv, w * np.cos(ang2), m)
    sy = np.bincount(inv, w * np.sin(ang2), m)
    a = 0.5 * np.arctan2(sy, sx)
    return np.stack([cx, cy], 1), np.stack([np.cos(a), np.sin(a)], 1), ws


def _walk(chain, tang, nbrs, start, direction, used):
    """Walk the chain from ``start`` along ``direction``; returns (path, closed)."""
    path = [start]
    used[start] = True
    cur, d = start, direction
    while True:
        cand = nbrs[cur]
        best, best_d = -1, np.inf
        p = chain[cur]
        for j in cand:
            if used[j] and not (j == start and len(path) > 3):
                continue
            e = chain[j] - p
            dist = np.hypot(e[0], e[1])
            if dist == 0 or (e[0] * d[0] + e[1] * d[1]) < 0.5 * dist:
                continue
            if dist < best_d:
                best, best_d = j, dist
        if best < 0:
            return path, False
        if best == start:
            return path, True
        e = (chain[best] - p) / best_d
        t = tang[best]
        t = t if t[0] * e[0] + t[1] * e[1] >= 0 else -t
        d = 0.5 * (t + e)
        d = d / max(np.hypot(d[0], d[1]), 1e-300)
        used[best] = True
        path.append(best)
        cur = best


def order_loops(chain: np.ndarray, tang: np.ndarray, weight: np.ndarray, reach: float,
                close_gap: float, min_points: int = 6) -> list[tuple[np.ndarray, bool]]:
    """Order chain points into loops: list of (indices in order, closed)."""
    n = len(chain)
    if n < 3:
        return []
    tree = cKDTree(chain)
    nbrs = tree.query_ball_point(chain, reach)
    used = np.zeros(n, bool)
    loops = []
    order = np.argsort(-weight)
    for start in order:
        if used[start]:
            continue
        fwd, closed = _walk(chain, tang, nbrs, start, tang[start], used)
        path = fwd
        if not closed:
            back, _ = _walk(chain, tang, nbrs, start, -tang[start], used)
            path = back[::-1] + fwd[1:]
            if len(path) > 3 and np.linalg.norm(chain[path[0]] - chain[path[-1]]) <= close_gap:
                closed = True
        path = np.asarray(path)
        # chain points beside the walked path belong to it
        if len(path) >= 2:
            near = tree.query_ball_point(chain[path], 0.6 * reach)
            for lst in near:
                used[lst] = True
        if len(path) >= min_points:
            loops.append((path, closed))
    return loops


def _polyline_params(poly: np.ndarray, closed: bool, pts: np.ndarray):
    """Normalised arc-length parameter of the nearest polygon point for each of ``pts``, and distance."""
    P = np.vstack([poly, poly[:1]]) if closed else poly
    seg = np.diff(P, axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(L)])
    total = cum[-1]
    # dense resampling then nearest
    step = max(total / (20 * len(seg)), 1e-9)
    nsub = np.maximum(1, np.ceil(L / step).astype(int))
    rep = np.repeat(np.arange(len(seg)), nsub)
    frac = np.concatenate([np.arange(k) / k for k in nsub])
    dense = P[rep] + seg[rep] * frac[:, None]
    s_dense = cum[rep] + L[rep] * frac
    dist, j = cKDTree(dense).query(pts)
    return s_dense[j] / total, dist, total


def point_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd containment of points (m, 2) in a closed polygon (k, 2)."""
    x, y = pts[:, 0][:, None], pts[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (cond & (x < xint)).sum(axis=1) % 2 == 1


def nest(contours: list[Contour]) -> list[Contour]:
    """Set hole flags, parents and orientation (outer CCW, holes CW) of closed contours."""
    closed = [i for i, c in enumerate(contours) if c.closed]
    polys = {i: contours[i].sample(256) for i in closed}
    areas = {i: abs(contours[i].signed_area()) for i in closed}
    for i in closed:
        probe = polys[i][:1]
        inside = [j for j in closed if j != i and areas[j] > areas[i] and point_in_polygon(probe, polys[j])[0]]
        c = contours[i]
        c.hole = len(inside) % 2 == 1
        c.parent = min(inside, key=lambda j: areas[j]) if inside else None
        ccw = c.signed_area() > 0
        if ccw == c.hole:
            flipped = c.reversed()
            contours[i] = flipped
    return contours


def fit_layer(votes: Votes, *, separation: float, min_feature: float, min_weight: float,
              pole_spacing: float, close_gaps: bool = False, smooth: float = 1e-4) -> list[Contour]:
    """All contours of one plane from its votes (steps 1 to 4 above)."""
    contours: list[Contour] = []
    for g in separate(votes, separation):
        pos, w = votes.positions[g], votes.weights[g]
        ext = pos.max(0) - pos.min(0)
        if np.hypot(*ext) < min_feature or w.sum() < min_weight:
            continue
        cell = separation / 2.5
        chain, ctan, cw = thin(pos, votes.tangents[g], w, cell)
        loops = order_loops(chain, ctan, cw, reach=separation, close_gap=separation)
        if not loops:
            continue
        # assign every vote of the group to its nearest loop
        best_d = np.full(len(pos), np.inf)
        best_u = np.zeros(len(pos))
        best_l = np.full(len(pos), -1)
        for li, (path, closed) in enumerate(loops):
            u, d, _ = _polyline_params(chain[path], closed, pos)
            better = d < best_d
            best_d[better], best_u[better], best_l[better] = d[better], u[better], li
        for li, (path, closed) in enumerate(loops):
            sel = (best_l == li) & (best_d <= separation)
            if sel.sum() < 8:
                continue
            poly = chain[path]
            seg = np.linalg.norm(np.diff(np.vstack([poly, poly[:1]]) if closed else poly, axis=0), axis=1)
            length = seg.sum()
            if length < min_feature:
                continue
            is_closed = closed or close_gaps
            # fit to cell averages of the votes (a few per control span): same
            # least-squares solution to second order, a fraction of the cost
            cpos, _, cwt = thin(pos[sel], votes.tangents[g][sel], w[sel], pole_spacing / 6)
            cu, _, _ = _polyline_params(poly, closed, cpos)
            n_poles = int(np.clip(round(length / pole_spacing), 8, max(8, len(cpos) // 3)))
            if len(cpos) < 8:
                continue
            c = fit_bspline(cpos, params=cu, weights=cwt, n_poles=n_poles,
                            closed=is_closed, smooth=smooth)
            c.residuals = curve_distance(c, pos[sel])
            c.weights = w[sel].copy()
            contours.append(c)
    return nest(contours)
