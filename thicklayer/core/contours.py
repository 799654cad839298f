"""Separation of votes into contours, ordering, and curve fitting (paper, section 5).

1. **Separation.** Votes closer than the separation tolerance ``r`` are
   linked; the connected components are those of the Euclidean minimum
   spanning tree with its edges longer than ``r`` cut (computed on a grid
   of ``r / 8``: exact to 0.18 ``r``). Groups too small in extent
   (``min_feature``) or in total weight (``min_weight``) are dropped.
2. **Polygon.** Each group is thinned to a chain of high-weight, locally
   averaged votes about ``r / 2.5`` apart, and the chain is walked along the
   vote tangents: from a point, the next is the nearest unvisited chain point
   ahead (within 60 degrees of the walking direction). A walk that comes back
   to its start is a closed loop; one that dead-ends is walked the other way
   from its start and gives an open contour. A group that holds several loops
   (two sections that nearly touch) is walked once per loop. Where walks
   break, the group is walked again on tangents oriented by the surface's
   outward side (:func:`sided_cells`): the two walls of a rib or blade
   thinner than ``r`` run opposite ways, so each keeps its own cells and the
   walk goes round the rib instead of across it.
3. **Fit.** The votes of the group are averaged in small cells (a few per
   control span); every cell goes to its nearest loop with the parameter of
   its nearest point on that loop's polygon, and a weighted least-squares
   B-spline is fitted to the cells (closed: periodic, C2 at the seam), coarse
   then fine, with parameter correction. The residuals are those of the
   votes themselves. A fit that leaves its votes by more than ``r`` is
   refitted stiffer; an open one whose end runs on past ragged votes is cut
   back to its longest run within ``r / 2`` of them (if that is over half
   of it), and only otherwise dropped. A walk is opened where it crosses a
   hole in the scan (farther than ``r`` from every scanned point) on votes
   cast from afar, and an open contour ends at its last votes that weigh
   something (``WEIGHTLESS``).
4. **Nesting.** Closed contours are nested by containment: odd depth is a
   hole. Outer contours are made counter-clockwise, holes clockwise.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .bspline import arc_length_params, curve_distance, fit_bspline
from .corners import contour_corners, fit_cornered
from .geometry import point_in_polygon, signed_area
from .types import Contour, Votes

#: a vote lighter than this is no evidence of where an open contour ends (see fit_layer)
WEIGHTLESS = 1e-3
#: a plane whose outer contours all have the scan on both sides at fewer of their points than this has none
CROSSED_SHARE = 0.1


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


def cell_groups(pos: np.ndarray, vote_cell: np.ndarray, tol: float) -> list[np.ndarray]:
    """Groups of cells (``vote_cell`` gives each vote's) whose votes are ``tol``-connected.

    The votes' EMST cut at ``tol`` (:func:`separate`), computed on a grid of
    ``tol / 8`` (one point per fine cell: to within 0.18 ``tol``) to bound
    the cost on dense clouds. Linking the coarse cells' means instead
    splits sparse votes: two votes 1.5 mm apart can sit in cells whose means
    are 2.3 mm apart (a clean 52 mm arc of votes 0.3 mm apart fell into 5
    groups at a 1.8 mm tolerance). Votes of one coarse cell are one group.
    """
    fine = cell_index(pos, tol / 8)
    m = int(fine.max()) + 1
    cnt = np.bincount(fine, minlength=m)
    fp = np.stack([np.bincount(fine, pos[:, 0], m), np.bincount(fine, pos[:, 1], m)], 1) / cnt[:, None]
    pairs = cKDTree(fp).query_pairs(tol, output_type="ndarray")
    # and every fine cell to one fine cell of its coarse cell: a coarse cell is one group
    n_coarse = int(vote_cell.max()) + 1
    rep = np.zeros(n_coarse, np.int64)
    rep[vote_cell] = fine  # one fine cell of each coarse cell (which one does not matter)
    rows = np.concatenate([pairs[:, 0], fine])
    cols = np.concatenate([pairs[:, 1], rep[vote_cell]])
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, m))
    _, lab = connected_components(g, directed=False)
    coarse_lab = lab[rep]
    order = np.argsort(coarse_lab, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(coarse_lab[order])) + 1)


def cell_index(pos: np.ndarray, cell: float) -> np.ndarray:
    """Dense index (0..m-1) of the grid cell of side ``cell`` holding each point."""
    key = np.floor(pos / cell).astype(np.int64)
    key -= key.min(axis=0)
    flat = key[:, 0] * (int(key[:, 1].max()) + 1) + key[:, 1]
    _, inv = np.unique(flat, return_inverse=True)
    return inv.ravel()


def thin(pos: np.ndarray, tan: np.ndarray, w: np.ndarray, cell: float, mean_weight: bool = False):
    """Weighted averages of votes per grid cell: a denoised chain ~``cell`` apart.

    Returns positions, unit tangents and the cell weights: summed, or with
    ``mean_weight`` the mean vote weight of the cell.
    """
    return cell_means(cell_index(pos, cell), pos, tan, w, mean_weight)


def cell_means(inv: np.ndarray, pos: np.ndarray, tan: np.ndarray, w: np.ndarray, mean_weight: bool = False):
    """:func:`thin` with the cell of every vote given (``inv``, dense indices 0..m-1)."""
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
    if mean_weight:
        ws = ws / np.bincount(inv, minlength=m)
    return np.stack([cx, cy], 1), np.stack([np.cos(a), np.sin(a)], 1), ws


def sided_cells(vote_cell: np.ndarray, pos: np.ndarray, facing: np.ndarray, w: np.ndarray):
    """Cell averages of votes kept apart by the way the surface faces: positions, oriented tangents, weights.

    ``facing`` are the votes' tangents oriented by the surface's outward side
    (the solid on one side of every one). The two walls of a rib or blade
    thinner than a cell run opposite ways: each cell is split by the sign of
    its votes' tangents against the cell's axis, so the walls keep their own
    cells instead of averaging into one between them.
    """
    _, axis, _ = cell_means(vote_cell, pos, facing, w)
    side = np.einsum("ij,ij->i", facing, axis[vote_cell]) >= 0
    _, inv = np.unique(2 * vote_cell + side, return_inverse=True)
    inv = inv.ravel()
    m = inv.max() + 1
    ws = np.maximum(np.bincount(inv, w, m), 1e-300)
    centre = np.stack([np.bincount(inv, w * pos[:, 0], m), np.bincount(inv, w * pos[:, 1], m)], 1) / ws[:, None]
    t = np.stack([np.bincount(inv, w * facing[:, 0], m), np.bincount(inv, w * facing[:, 1], m)], 1)
    t /= np.maximum(np.linalg.norm(t, axis=1), 1e-300)[:, None]
    return centre, t, ws


def path_width(poly: np.ndarray) -> float:
    """The mean width of a closed polygon: twice its area over its perimeter (mm)."""
    return 2.0 * abs(signed_area(poly)) / max(float(np.linalg.norm(poly - np.roll(poly, -1, axis=0), axis=1).sum()), 1e-300)


def overlapping(rings: list[np.ndarray]) -> bool:
    """Whether two of the closed polygons cross (each is neither inside nor outside the other)."""
    for i, a in enumerate(rings):
        for b in rings[i + 1:]:
            for p, q in ((a, b), (b, a)):
                share = float(point_in_polygon(p, q).mean())
                if 0.05 < share < 0.95:
                    return True
    return False


def walked_weight(pos: np.ndarray, w: np.ndarray, chain: np.ndarray, loops: list, reach: float) -> float:
    """The weight of the votes within half of ``reach`` of the walked loops' chain points."""
    if not loops:
        return 0.0
    d, _ = cKDTree(chain[np.concatenate([p for p, _ in loops])]).query(pos, distance_upper_bound=0.5 * reach)
    return float(w[np.isfinite(d)].sum())


def _walk(chain, tang, nbrs, start, direction, used, reach, sense=0):
    """Walk the chain from ``start`` along ``direction``; returns (path, closed).

    From each point the next is the nearest unvisited chain point ahead
    (within 60 degrees of the walking direction). Points beside or behind
    the current point are retired as the walk passes them, so a noisy band
    is walked once, not zig-zagged. The walk closes when its start is ahead
    and within reach after at least ``3 reach`` of travel.

    With ``sense`` (+1 or -1) the tangents are oriented (:func:`sided_cells`)
    and the walk goes along (+1) or against (-1) them: a point whose tangent
    runs the other way is the far wall of a thin rib, neither a step nor
    retired as beside.

    ``chain`` and ``tang`` are lists of (x, y) tuples and ``used`` a list of
    bools: the loop is scalar Python, where numpy scalars cost ten times more.
    """
    path = [start]
    used[start] = True
    cur = start
    dx, dy = direction
    x0, y0 = chain[start]
    travelled = 0.0
    beside, retire_from_start = 0.45 * reach, reach * reach
    min_travel = 3 * reach
    hypot = math.hypot
    while True:
        px, py = chain[cur]
        best, best_d, can_close = -1, math.inf, False
        for j in nbrs[cur]:
            qx, qy = chain[j]
            ex, ey = qx - px, qy - py
            dist = hypot(ex, ey)
            ahead = (ex * dx + ey * dy) >= 0.5 * dist
            if j == start:
                can_close = ahead and travelled > min_travel and \
                    (not sense or (tang[j][0] * dx + tang[j][1] * dy) * sense > 0)
                continue
            if used[j]:
                continue
            if sense and (tang[j][0] * dx + tang[j][1] * dy) * sense <= 0:
                continue  # (the far wall of a thin rib: it runs the other way)
            if dist == 0 or not ahead:
                if dist < beside and (qx - x0) ** 2 + (qy - y0) ** 2 > retire_from_start:
                    used[j] = True  # beside or behind: part of the band just walked
                continue  # (but the points around the start are kept to close on)
            if dist < best_d:
                best, best_d = j, dist
        if can_close:
            return path, True
        if best < 0:
            return path, False
        bx, by = chain[best]
        ex, ey = (bx - px) / best_d, (by - py) / best_d
        tx, ty = tang[best]
        te = tx * ex + ty * ey
        if te < 0 and not sense:
            tx, ty = -tx, -ty
        elif sense < 0:
            tx, ty, te = -tx, -ty, -te
        # trust the vote tangent only where it agrees with the step (noisy
        # near-horizontal surfels give poor tangents); keep some momentum
        dx, dy = ex + 0.5 * dx, ey + 0.5 * dy
        if abs(te) > 0.7 if not sense else te > 0.7:
            dx, dy = dx + tx, dy + ty
        dn = max(hypot(dx, dy), 1e-300)
        dx, dy = dx / dn, dy / dn
        used[best] = True
        path.append(best)
        travelled += best_d
        cur = best


def order_loops(chain: np.ndarray, tang: np.ndarray, weight: np.ndarray, reach: float,
                close_gap: float, min_points: int = 6,
                bridge_tol: float | None = None, oriented: bool = False) -> list[tuple[np.ndarray, bool]]:
    """Order chain points into loops: list of (indices in order, closed).

    ``oriented``: ``tang`` are oriented (:func:`sided_cells`); walks follow
    them (:func:`_walk`'s ``sense``) and only join fragments end to start.

    ``bridge_tol`` (default ``reach``) is the separation tolerance that
    :func:`bridge_covered_gaps` measures the cover of a gap with; a coarser
    retry keeps the fine tolerance, so a real gap in the scan stays open.
    """
    n = len(chain)
    if n < 3:
        return []
    tree = cKDTree(chain)
    # candidates a little beyond the separation: the group is connected at
    # the tolerance, but not always by a step that is also ahead
    nbrs = tree.query_ball_point(chain, 1.3 * reach)
    pts, tans = list(map(tuple, chain.tolist())), list(map(tuple, tang.tolist()))
    used = [False] * n
    loops = []
    for start in np.argsort(-weight).tolist():
        if used[start]:
            continue
        tx, ty = tans[start]
        fwd, closed = _walk(pts, tans, nbrs, start, (tx, ty), used, reach, sense=int(oriented))
        path = fwd
        if not closed:
            path, closed = _trim_to_closure(chain, fwd, close_gap, reach, tang if oriented else None)
        if not closed:
            back, _ = _walk(pts, tans, nbrs, start, (-tx, -ty), used, reach, sense=-int(oriented))
            path = back[::-1] + fwd[1:]
            path, closed = _trim_to_closure(chain, path, close_gap, reach, tang if oriented else None)
        path = np.asarray(path)
        if len(path) >= 2:
            # chain points beside the walked path belong to it (facing its way, when oriented)
            near = tree.query_ball_point(chain[path], 0.45 * reach)
            if oriented:
                near = [[i for i in nb if tang[i] @ tang[k] > 0] for nb, k in zip(near, path)]
            for i in np.unique(np.concatenate(near).astype(np.int64)).tolist():
                used[i] = True
            loops.append((path, closed))
    # walks break where the band of votes is ragged: join ends (nearest
    # first) within the tolerance; wider breaks are left to the coarser
    # retry in fit_layer (joining at 3 tolerances put fragments of a noisy
    # near-pole section in the wrong order: 1 mm errors)
    loops = join_fragments(chain, loops, close_gap, end_to_start=oriented)
    loops = bridge_covered_gaps(chain, tree, loops, reach if bridge_tol is None else bridge_tol)
    return [(p, c) for p, c in loops if len(p) >= min_points]


def bridge_covered_gaps(chain: np.ndarray, tree: cKDTree, loops: list, reach: float) -> list:
    """Close an open walk whose gap is covered by votes (a doubled band, not a hole in the scan).

    A multi-view scan with registration error can show a surface as two
    parallel bands of votes; the walk then follows one and leaves the other
    as a fragment, and neither closes. An open walk is closed across its
    gap when the gap is short (at most 10 % of the walk and 8 tolerances)
    and every point of the chord has a vote chain point within 3 tolerances;
    fragments lying within 3 tolerances of the closed walk are absorbed.
    A real gap in the scan (no votes across it) stays open.
    """
    out = [lp for lp in loops if lp[1]]
    open_ = sorted([lp for lp in loops if not lp[1]], key=lambda lp: -len(lp[0]))
    absorbed = np.zeros(len(open_), bool)
    for i, (path, _) in enumerate(open_):
        if absorbed[i]:
            continue
        p = chain[path]
        length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
        gap = np.linalg.norm(p[-1] - p[0])
        closed = False
        if len(path) >= 8 and gap <= min(0.1 * length, 8 * reach):
            m = max(2, int(np.ceil(gap / (0.4 * reach))))
            chord = p[0] + np.linspace(0, 1, m)[:, None] * (p[-1] - p[0])
            # covered by votes other than the walk's own: its two ends are
            # within 1.5 tolerances of a chord up to 3 tolerances long, so
            # counting them called any short hole in the scan covered
            others = np.ones(len(chain), bool)
            others[path] = False
            if others.any():
                d, _ = cKDTree(chain[others]).query(chord)
                closed = bool(d.max() <= 1.5 * reach)
        if closed:
            # the votes covering the gap must be a band beside this walk (all
            # of it near the walk), not a contour going on elsewhere
            ptree = cKDTree(p)
            ctree = cKDTree(chord)
            take = []
            for j in range(len(open_)):
                if j == i or absorbed[j]:
                    continue
                q = chain[open_[j][0]]
                if ctree.query(q)[0].min() > 1.5 * reach:
                    continue
                if ptree.query(q)[0].max() > 3 * reach:
                    closed = False
                    break
                take.append(j)
            if closed:
                absorbed[take] = True
        out.append((path, closed))
    # an open fragment hugging a closed loop is the loop's doubled band
    closed_pts = [chain[p] for p, c in out if c]
    if closed_pts:
        ctree = cKDTree(np.vstack(closed_pts))
        out = [(p, c) for p, c in out if c or ctree.query(chain[p])[0].max() > 3 * reach]
    return out


def open_vote_gaps(chain: np.ndarray, loops: list, votes: np.ndarray, tol: float,
                   support: Callable[[np.ndarray], np.ndarray] | None = None) -> list:
    """Loops opened, and open walks split, where a step crosses a gap in the votes or in the scan.

    A walk on the coarser retry steps up to 1.3 x 3 tolerances, so it can
    cross a hole in the scan and close a loop across it: the fit then either
    swings off there and the loop is dropped whole (the bunny's outer wall at
    z 36.5, across a 4.9 mm gap), or it is closed silently. A step of the
    path is a gap when some point of its chord is more than ``tol / 2`` from
    every vote (votes spaced under ``tol`` leave no such point). A closed
    loop with gaps becomes open, starting after its first gap; an open walk
    is split at each gap.

    Votes can also cover a hole in the scan: near a flat face, the surfels
    of the face's rim cast votes several mm sideways (weights 1e-6 to 1e-4),
    and a walk along them bridges the hole (10 mm of the bunny's base at
    z 34.53, 3.6 mm from any scanned point). Given ``support`` (for points of
    the plane, the distance to the nearest scanned point in 3D), a step is
    also a gap when some point of its chord is more than ``tol`` from every
    scanned point. Where the section was scanned the surface passes through
    it: on the bunny's 49 other planes the contours stay within 0.8 mm of
    the scan (``tol`` 1.8 mm), and within 1.5 mm across a notch that the
    scanner saw only in part.
    """
    tree = cKDTree(votes)
    out = []
    for path, closed in loops:
        p = chain[path]
        ends = np.vstack([p[1:], p[:1]]) if closed else p[1:]
        seg = np.linalg.norm(ends - p[:len(ends)], axis=1)
        gaps = set()
        for i in np.flatnonzero(seg > tol):
            m = int(np.ceil(seg[i] / (tol / 4))) + 1
            chord = p[i] + np.linspace(0.0, 1.0, m)[:, None] * (ends[i] - p[i])
            if tree.query(chord)[0].max() > tol / 2:
                gaps.add(int(i))
        if support is not None and len(ends):
            # a chord point is within (s_a + s_b + seg) / 2 of the scan, s_a
            # and s_b its ends' distances: only the other steps are sampled
            # (every tol / 4 at most)
            s_end = support(p)
            s_a, s_b = s_end[:len(ends)], np.roll(s_end, -1)[:len(ends)]
            doubt = np.flatnonzero((s_a + s_b + seg) / 2 > tol)
            if doubt.size:
                m = max(2, int(np.ceil(seg[doubt].max() / (tol / 4))) + 1)
                t = np.linspace(0.0, 1.0, m)
                a, b = p[doubt], ends[doubt]
                chords = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
                far = support(chords.reshape(-1, 2)).reshape(len(doubt), m) > tol
                gaps.update(doubt[far.any(1)].tolist())
        gaps = sorted(gaps)
        if not gaps:
            out.append((path, closed))
            continue
        if closed:  # start after the first gap; the closing step is then the gap
            path = np.roll(path, -(gaps[0] + 1))
            gaps = [(g - gaps[0] - 1) % len(p) for g in gaps[1:]]
        cuts = [0] + [g + 1 for g in sorted(gaps)] + [len(path)]
        out.extend((path[a:b], False) for a, b in zip(cuts[:-1], cuts[1:]) if b - a >= 2)
    return out


def _trim_to_closure(chain, path, gap, reach, oriented=None):
    """A walk that passed back by its start (beside it) is a closed loop: cut it there.

    ``oriented`` (the chain's oriented tangents): it passes back going the start's way.
    """
    if len(path) < 4:
        return path, False
    p = chain[path]
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    travelled = np.concatenate([[0.0], np.cumsum(step)])
    d0 = np.linalg.norm(p - p[0], axis=1)
    cand = (travelled > 3 * reach) & (d0 <= gap)
    if oriented is not None:
        cand &= oriented[path] @ oriented[path[0]] > 0
    cand = np.flatnonzero(cand)
    if cand.size == 0:
        return path, False
    # the first return near the start, at its closest approach
    j = cand[0]
    while j + 1 < len(p) and d0[j + 1] < d0[j] and travelled[j + 1] > 3 * reach:
        j += 1
    return list(path[: j + 1]), True


def join_fragments(chain: np.ndarray, loops: list, gap: float, end_to_start: bool = False) -> list:
    """Join open paths whose ends are within ``gap``; close a path whose own ends meet.

    ``end_to_start``: the paths are oriented, so one is only joined on at its start.
    """
    closed = [lp for lp in loops if lp[1]]
    open_ = [np.asarray(p) for p, c in loops if not c]
    while open_:
        best = None
        ends = [(chain[p[0]], chain[p[-1]]) for p in open_]
        for i, p in enumerate(open_):
            if len(p) > 3:
                dself = np.linalg.norm(ends[i][0] - ends[i][1])
                if dself <= gap and (best is None or dself < best[0]):
                    best = (dself, i, i, 0)
            for j in range(i + 1, len(open_)):
                for kind, (a, b) in enumerate(((1, 0), (1, 1), (0, 0), (0, 1))):
                    if end_to_start and kind in (1, 2):
                        continue
                    d = np.linalg.norm(ends[i][a] - ends[j][b])
                    if d <= gap and (best is None or d < best[0]):
                        best = (d, i, j, kind)
        if best is None:
            break
        _, i, j, kind = best
        if i == j:
            closed.append((open_.pop(i), True))
            continue
        p, q = open_[i], open_[j]
        # kinds: end(p)-start(q), end(p)-end(q), start(p)-start(q), start(p)-end(q)
        merged = {0: lambda: np.concatenate([p, q]), 1: lambda: np.concatenate([p, q[::-1]]),
                  2: lambda: np.concatenate([p[::-1], q]), 3: lambda: np.concatenate([q, p])}[kind]()
        open_ = [x for k, x in enumerate(open_) if k not in (i, j)] + [merged]
    return closed + [(p, False) for p in open_]


def _polyline_params(poly: np.ndarray, closed: bool, pts: np.ndarray, k: int = 3):
    """Normalised arc-length parameter of the nearest polygon point for each of ``pts``, and distance.

    Each point is projected onto the edges at its ``k`` nearest vertices (the
    nearest point of a polygon whose edges are about evenly long lies on one
    of them) and the closest foot is kept.
    """
    P = np.vstack([poly, poly[:1]]) if closed else poly
    seg = np.diff(P, axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(L)])
    total = cum[-1]
    m = len(seg)
    k = min(k, len(poly))
    _, v = cKDTree(poly).query(pts, k=k)
    v = v.reshape(len(pts), k)
    # edges at each vertex: the one ending there and the one starting there
    e = np.concatenate([v - 1, v], axis=1)
    if closed:
        e = np.mod(e, m)
    else:
        e = np.clip(e, 0, m - 1)
    a = P[e]  # (n, 2k, 2)
    d = seg[e]
    L2 = np.maximum(L[e] ** 2, 1e-300)
    t = np.clip(np.einsum("nkd,nkd->nk", pts[:, None, :] - a, d) / L2, 0.0, 1.0)
    foot = a + t[..., None] * d
    dist2 = ((foot - pts[:, None, :]) ** 2).sum(axis=2)
    best = np.argmin(dist2, axis=1)
    r = np.arange(len(pts))
    s = cum[e[r, best]] + t[r, best] * L[e[r, best]]
    return s / total, np.sqrt(dist2[r, best]), total


def self_crossings(poly: np.ndarray, closed: bool = True) -> int:
    """Number of crossings between non-adjacent edges of a polygon (k, 2)."""
    return len(crossing_edges(poly, closed))


def crossing_edges(poly: np.ndarray, closed: bool = True) -> np.ndarray:
    """The pairs ``(i, j)``, ``i < j``, of non-adjacent edges of a polygon (k, 2) that cross, (c, 2);
    edge ``i`` runs from vertex ``i`` to vertex ``i + 1``."""
    none = np.zeros((0, 2), np.int64)
    P = np.vstack([poly, poly[:1]]) if closed else poly
    a, b = P[:-1], P[1:]
    m = len(a)
    if m < 4:
        return none
    mid = 0.5 * (a + b)
    half = 0.5 * np.linalg.norm(b - a, axis=1).max()
    pairs = cKDTree(mid).query_pairs(2 * half + 1e-12, output_type="ndarray")
    if len(pairs) == 0:
        return none
    i, j = pairs[:, 0], pairs[:, 1]
    adjacent = (np.abs(i - j) == 1) | (closed & (np.abs(i - j) == m - 1))
    i, j = i[~adjacent], j[~adjacent]

    def orient(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    hit = (orient(a[i], b[i], a[j]) * orient(a[i], b[i], b[j]) < 0) & \
          (orient(a[j], b[j], a[i]) * orient(a[j], b[j], b[i]) < 0)
    return np.sort(np.column_stack([i[hit], j[hit]]), axis=1)


#: the most of a closed fit that the small loops at its self-crossings may hold and still be cut off
#: (:func:`without_spikes`): more is a tangle, not a spike
SPIKE_SHARE = 0.1
#: how many times a refit that still crosses itself has its new loops cut off (_fit_without_spikes)
SPIKE_ROUNDS = 3


def without_spikes(dense: np.ndarray, cells: np.ndarray, margin: float = 0.0) -> np.ndarray | None:
    """Which ``cells`` (points, (n, 2)) to keep so that a closed fit, sampled as ``dense``, loses the
    small loops it makes where it crosses itself; None if it does not cross itself, or the loops are
    more than ``SPIKE_SHARE`` of it.

    A spike or slot narrower than the pole spacing (a thin blade's root, a slot seen edge-on) cannot
    be followed by the fit: its two sides cross, and the contour would be dropped whole. Cut off at
    its base, the rest of the section keeps to its votes. A cell goes with the loops when its nearest
    sample is on them, or when it is within ``margin`` (mm) of them.
    """
    pairs = crossing_edges(dense, True)
    if len(pairs) == 0:
        return None
    m = len(dense)
    spike = np.zeros(m, bool)
    for i, j in pairs.tolist():
        inner = np.arange(i + 1, j + 1)
        if 2 * len(inner) > m:
            inner = np.setdiff1d(np.arange(m), inner)
        spike[inner] = True
    if spike.mean() > SPIKE_SHARE:
        return None
    gone = spike[cKDTree(dense).query(cells)[1]]
    if margin > 0:
        gone |= cKDTree(dense[spike]).query(cells, distance_upper_bound=margin)[0] <= margin
    return ~gone


#: directions of the rays that tell whether open contours surround a point (see nest)
RAY_DIRECTIONS = 32
#: share of those rays that must cross the open contours an odd number of times
SURROUNDED = 0.75


def ray_crossings(origin: np.ndarray, segments: np.ndarray, n_dirs: int = RAY_DIRECTIONS) -> np.ndarray:
    """How many of the ``segments`` (s, 2, 2) each of ``n_dirs`` rays from ``origin`` (2,) crosses."""
    ang = (np.arange(n_dirs) + 0.5) * (2 * np.pi / n_dirs)  # off the axes, where polylines have vertices
    d = np.column_stack([np.cos(ang), np.sin(ang)])  # (r, 2)
    a = segments[:, 0] - origin  # (s, 2)
    e = segments[:, 1] - segments[:, 0]
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    den = cross(d[:, None, :], e[None, :, :])  # (r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(a[None, :, :], e[None, :, :]) / den  # along the ray
        u = cross(a[None, :, :], d[:, None, :]) / den  # along the segment
    hit = (np.abs(den) > 1e-300) & (t > 0) & (u >= 0) & (u < 1)
    return hit.sum(axis=1)


def nest(contours: list[Contour]) -> list[Contour]:
    """Set hole flags, parents and orientation (outer CCW, holes CW) of closed contours.

    A closed contour's depth is the number of closed contours around it,
    plus one where open contours surround it: where an outer wall is open
    (a gap in the scan, a face within a few degrees of the plane) the bore
    inside it is still a hole. Open contours surround a point when at least
    ``SURROUNDED`` of ``RAY_DIRECTIONS`` rays from it cross them an odd
    number of times (a wall with a gap, seen from inside, is crossed once by
    every ray but those through the gap; a stray arc beside a contour only
    by the few rays that point at it). The parent is the smallest closed
    contour around (None when only open ones surround it).
    """
    closed = [i for i, c in enumerate(contours) if c.closed]
    polys = {i: contours[i].sample(256) for i in closed}
    signed = {i: contours[i].signed_area() for i in closed}
    areas = {i: abs(a) for i, a in signed.items()}
    open_segs = None
    opened = [c for c in contours if not c.closed]
    if opened and closed:
        pieces = [c.sample(max(64, int(c.length() / 0.5))) for c in opened]
        open_segs = np.concatenate([np.stack([q[:-1], q[1:]], axis=1) for q in pieces])
    for i in closed:
        probe = polys[i][:1]
        inside = [j for j in closed if j != i and areas[j] > areas[i] and point_in_polygon(probe, polys[j])[0]]
        depth = len(inside)
        if open_segs is not None:
            odd = ray_crossings(probe[0], open_segs) % 2 == 1
            depth += int(odd.mean() >= SURROUNDED)
        c = contours[i]
        c.hole = depth % 2 == 1
        c.parent = min(inside, key=lambda j: areas[j]) if inside else None
        ccw = signed[i] > 0
        if ccw == c.hole:
            flipped = c.reversed()
            contours[i] = flipped
    return contours


def _unit_range(u: np.ndarray) -> np.ndarray:
    """Parameters stretched to span [0, 1] exactly."""
    lo, hi = float(u.min()), float(u.max())
    return np.clip((u - lo) / (hi - lo), 0.0, 1.0) if hi > lo else u


def _trim_open(c: Contour, dense: np.ndarray, swing: np.ndarray, tol: float, n_poles: int):
    """An open fit cut back to its longest run of samples within ``tol`` of the data.

    ``dense`` samples ``c`` in order and ``swing`` is their distance to the
    nearest datum. The kept run is refitted as an open spline through dense
    samples of ``c`` itself (the same curve, to far below the tolerance).
    Returns ``(contour, lo, hi)`` with the run's ends as fractions of
    ``c``'s arc length, or None when the run is under half of the curve
    (then it is not one coherent piece).
    """
    good = np.concatenate([[False], swing <= tol, [False]])
    edges = np.flatnonzero(np.diff(good.astype(np.int8)))
    if len(edges) < 2:
        return None
    starts, stops = edges[::2], edges[1::2] - 1
    j = int(np.argmax(stops - starts))
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-300)
    lo, hi = float(s[starts[j]]), float(s[stops[j]])
    if hi - lo < 0.5:
        return None
    run = dense[starts[j]:stops[j] + 1]
    poles = max(8, int(round(n_poles * (hi - lo))))
    cut = fit_bspline(run, n_poles=poles, closed=False, smooth=1e-6, iterations=1, with_residuals=False)
    return cut, lo, hi


def _fit_open(pts: np.ndarray, u: np.ndarray, w: np.ndarray, n_poles: int, smooth: float) -> Contour:
    """Open (clamped) B-spline with one parameter correction, its ends held at the data's ends.

    The feet of the data on a first fit need not reach the curve's ends: a
    fit that runs on past the last data leaves their parameters short of 0
    or 1, and an end span left without data is held by the fairness term
    alone and swings off (millimetres on the ragged ends of an open scan,
    and the swing check then drops the whole contour). Stretching the
    parameters to [0, 1] before each solve pins the ends to the first and
    last data.
    """
    c = fit_bspline(pts, params=_unit_range(u), weights=w, n_poles=n_poles, closed=False, smooth=smooth,
                    iterations=0, with_residuals=False)
    return fit_bspline(pts, params=_unit_range(arc_length_params(c, pts)), weights=w, n_poles=n_poles,
                       closed=False, smooth=smooth, iterations=0, with_residuals=False)


def fit_layer(votes: Votes, *, separation: float, min_feature: float, min_weight: float,
              pole_spacing: float, close_gaps: bool = False, smooth: float = 1e-4,
              support: Callable[[np.ndarray], np.ndarray] | None = None,
              crossed: Callable[[np.ndarray], np.ndarray] | None = None, at_end: bool = False,
              min_width: float | None = None, facing: np.ndarray | None = None) -> list[Contour]:
    """All contours of one plane from its votes (steps 1 to 4 above).

    Separation runs on the cell averages of the votes (cells of
    ``separation / 2.5``): linking cells closer than the tolerance gives the
    same components as cutting the votes' EMST, at a fraction of the cost.

    ``support`` (the distance from points of the plane to the nearest
    scanned point in 3D) opens a contour where its walk crosses a hole in
    the scan on votes cast from afar (:func:`open_vote_gaps`); with
    ``close_gaps`` it is not used: the contour is closed across the hole.
    ``crossed`` (whether the scan has points on both sides of the plane near
    points of it) drops contours that run past the end of the scanned
    surface (:func:`_drop_beyond_ends`).
    ``min_width`` (mm; default: the separation): a closed loop whose mean
    width (twice its area over its length) is less is a sliver between two
    bands of votes of one surface, not a section; a thin wall, rib or blade
    wider than it is kept.
    ``facing`` (the votes' tangents oriented by the surface's outward side, as
    :func:`sided_cells` takes them): where the walks leave open pieces, the
    walls of a rib or blade thinner than the separation are walked apart,
    each along its own way round (kept if that leaves fewer open pieces).
    """
    if len(votes) < 8:
        return []
    narrowest = separation if min_width is None else float(min_width)
    cell = separation / 2.5
    vote_cell = cell_index(votes.positions, cell)
    chain_all, ctan_all, cw_all = cell_means(vote_cell, votes.positions, votes.tangents, votes.weights)
    contours: list[Contour] = []
    for cg in cell_groups(votes.positions, vote_cell, separation):
        chain, ctan, cw = chain_all[cg], ctan_all[cg], cw_all[cg]
        ext = chain.max(0) - chain.min(0)
        if np.hypot(*ext) < min_feature or cw.sum() < min_weight:
            continue
        in_group = np.zeros(len(chain_all), bool)
        in_group[cg] = True
        g = np.flatnonzero(in_group[vote_cell])
        pos, w, tan = votes.positions[g], votes.weights[g], votes.tangents[g]
        loops = order_loops(chain, ctan, cw, reach=separation, close_gap=separation)
        n_open = sum(not c for _, c in loops)
        if n_open and facing is not None:
            c2, t2, w2 = sided_cells(cell_index(pos, cell), pos, facing[g], w)
            alt = order_loops(c2, t2, w2, reach=separation, close_gap=separation, oriented=True)
            alt_open = sum(not c for _, c in alt)
            # (kept only if it walks the same votes, and its loops are neither slivers nor cross each
            # other: a face whose orientation flips part-way shows as two opposite walls)
            rings = [c2[q] for q, c in alt if c]
            if alt and alt_open < n_open and all(path_width(r) >= narrowest for r in rings) and \
                    not overlapping(rings) and \
                    walked_weight(pos, w, c2, alt, separation) >= 0.99 * walked_weight(pos, w, chain, loops, separation):
                chain, ctan, cw, loops, n_open = c2, t2, w2, alt, alt_open
        for scale in (2.0, 3.0):
            # a multi-view scan can show one surface as two parallel bands of
            # votes (registration error); walks then follow both and break.
            # A coarser chain averages the bands into one: try it when the
            # fine walks leave open pieces, keep it if it leaves fewer.
            if n_open == 0 or not loops:
                break
            c2, t2, w2 = thin(pos, tan, w, scale * cell)
            alt = order_loops(c2, t2, w2, reach=scale * separation, close_gap=separation,
                              bridge_tol=separation)
            alt_open = sum(not c for _, c in alt)
            if alt and alt_open < n_open:
                chain, ctan, cw, loops, n_open = c2, t2, w2, alt, alt_open
        # with close_gaps a loop is closed across a hole in the scan anyway:
        # split there, each piece would be closed on its own
        loops = open_vote_gaps(chain, loops, pos, separation, support=None if close_gaps else support)
        if not loops:
            continue
        # the fit runs on cell averages of the votes (a few per control span):
        # same least-squares solution to second order, a fraction of the cost;
        # mean (not summed) vote weight per cell: evenly spread data
        vinv = cell_index(pos, pole_spacing / 6)
        cpos_all, _, cwt_all = cell_means(vinv, pos, tan, w, mean_weight=True)
        cvotes = np.bincount(vinv)
        cheavy = np.zeros(len(cpos_all), bool)
        cheavy[vinv[w >= WEIGHTLESS]] = True
        # assign every cell (and with it its votes) to its nearest loop
        best_d = np.full(len(cpos_all), np.inf)
        best_l = np.full(len(cpos_all), -1)
        best_u = np.zeros(len(cpos_all))
        for li, (path, closed) in enumerate(loops):
            u, d, _ = _polyline_params(chain[path], closed, cpos_all)
            if not closed:
                # votes past the ends of an open path would all get the end
                # parameter and drag the clamped end of the spline
                d = np.where((u <= 1e-9) | (u >= 1 - 1e-9), np.inf, d)
            better = d < best_d
            best_d[better], best_l[better], best_u[better] = d[better], li, u[better]
        for li, (path, closed) in enumerate(loops):
            csel = (best_l == li) & (best_d <= separation)
            if cvotes[csel].sum() < 8:
                continue
            poly = chain[path]
            seg = np.linalg.norm(np.diff(np.vstack([poly, poly[:1]]) if closed else poly, axis=0), axis=1)
            length = seg.sum()
            if length < min_feature:
                continue
            is_closed = closed or close_gaps
            if not is_closed:
                # an open walk can run on past the end of the scanned wall
                # along votes that near-horizontal surfels cast from afar
                # (weights 1e-6 to 1e-4): with nothing to weigh, the fit draws
                # a smooth tail there (3.8 mm off the bunny's reference at
                # z 34.53, over a face within 0.2 mm of the plane). The open
                # contour ends at its last cells that hold a vote of weight
                # WEIGHTLESS or more (in the order of the walk)
                weighty = best_u[csel & cheavy]
                if weighty.size < 2:
                    continue
                ends = (best_u >= weighty.min()) & (best_u <= weighty.max())
                length *= float(weighty.max() - weighty.min())
                csel &= ends
            cpos, cwt, cu = cpos_all[csel], cwt_all[csel], best_u[csel]
            cells = np.flatnonzero(csel)  # (a trimmed fit keeps some of these: of cpos)
            if len(cpos) < 8 or length < min_feature:
                continue
            sel = csel[vinv]
            in_sel = np.cumsum(csel) - 1  # cell index among the selected cells
            n_poles = int(np.clip(round(length / pole_spacing), 8, max(8, len(cpos) // 3)))
            # coarse-to-fine: the chain polygon zig-zags at the cell scale, and
            # its arc length would give the fine spline an uneven speed that
            # costs accuracy; a coarse fit's arc length is an even parameter
            coarse = fit_bspline(cpos, params=cu, weights=cwt, n_poles=max(8, n_poles // 4),
                                 closed=is_closed, smooth=smooth, iterations=0, with_residuals=False)
            # the polygon parameters are close seeds for the feet on the coarse
            # curve when the walk closed by itself; across a gap closed on
            # request they are not (the gap has no parameter length): search
            seeded = bool(closed)
            cu = arc_length_params(coarse, cpos, seeds=cu if seeded else None)
            c = None
            corners = None
            for sm in (smooth, smooth * 100, smooth * 1e4):
                if is_closed:
                    c, cu_fit = fit_bspline(cpos, params=cu, weights=cwt, n_poles=n_poles, closed=True,
                                            smooth=sm, iterations=1, with_residuals=False, seeded=seeded,
                                            return_params=True)
                    if sm == smooth:
                        first = c
                        corners = _sharp_corners(c, cpos, cu_fit, cwt, pos, w, separation)
                    if corners is not None:
                        c = fit_cornered(cpos, corners[2], corners[0], weights=cwt, n_poles=n_poles, closed=True,
                                         smooth=sm, iterations=1, with_residuals=False, corner_points=corners[1],
                                         clear=1.5 * pole_spacing / 6)
                        cu_fit = corners[2]  # (no seeds on a cornered curve: its feet are searched)

                else:
                    c, cu_fit = _fit_open(cpos, cu, cwt, n_poles, sm), None
                # the curve must stay with its votes: where data are thin an
                # under-constrained span can swing away; refit stiffer if so
                dense = c.sample(max(64, 8 * n_poles))
                swing, _ = cKDTree(cpos).query(dense)
                # and a section boundary never crosses itself: a small loop
                # where the votes are ragged is fitted stiffer
                if (swing.max() <= separation or (is_closed and not closed)) and \
                        self_crossings(dense, c.closed) == 0:
                    break  # (a gap closed on request has no votes to stay with)
                if not is_closed and swing.max() > separation:
                    # the ragged end of an open scan: the fit runs on past its
                    # coherent votes; cut the contour back to where it stays
                    # with them rather than lose the whole of it
                    cut = _trim_open(c, dense, swing, separation / 2, n_poles)
                    if cut is not None:
                        u = arc_length_params(c, cpos)
                        c, lo, hi = cut
                        inside = (u >= lo) & (u <= hi)
                        kept = cells[inside]
                        csel = np.zeros_like(csel)
                        csel[kept] = True
                        sel = csel[vinv]
                        if self_crossings(c.sample(max(64, 8 * n_poles)), False) == 0 and inside.sum() >= 8:
                            break
            else:
                spiked = _fit_without_spikes(first, cpos, cu, cwt, n_poles, smooth, separation) if is_closed else None
                if spiked is None:
                    continue
                c, keep = spiked
                csel = np.zeros_like(csel)
                csel[cells[keep]] = True
                sel = csel[vinv]
                seeded = False
            # every vote's foot is near its cell's: Newton from there
            c.residuals = curve_distance(c, pos[sel], seeds=cu_fit[in_sel[vinv[sel]]] if seeded else None)
            c.weights = w[sel].copy()
            if c.closed:
                # a loop narrower than ``min_width`` (mean width 2A/L) is a
                # sliver between doubled bands of votes, not a section
                if 2 * abs(c.signed_area()) / max(c.length(), 1e-12) < narrowest:
                    continue
            contours.append(c)
    contours = nest(contours)
    return contours if crossed is None else _drop_beyond_ends(contours, crossed, at_end)


def _sharp_corners(smooth_fit: Contour, cpos: np.ndarray, cu: np.ndarray, cwt: np.ndarray, votes: np.ndarray,
                   w: np.ndarray, separation: float):
    """The sharp corners of a closed contour (:func:`~thicklayer.core.corners.contour_corners`) from its
    cells ordered along its first smooth fit, or None.

    Judged on the votes (and cells, ``cwt`` their mean vote weights) of some
    weight: surfels fitted across an edge leave it by a few tenths of a mm
    and weigh a hundredth of the others or less.
    The smooth fit orders the cells (a coarse one rounds a sharp tip so much
    that the cells beside it come out of order).
    """
    u = arc_length_params(smooth_fit, cpos, seeds=cu)
    return contour_corners(cpos, u, True, separation, votes=votes[w >= 0.1 * np.median(w)],
                           heavy=cwt >= 0.1 * np.median(cwt), length=smooth_fit.length())


def _fit_without_spikes(fit: Contour, cpos: np.ndarray, cu: np.ndarray, cwt: np.ndarray, n_poles: int,
                        smooth: float, separation: float):
    """A closed refit of the cells ``cpos`` without those of the small loops where ``fit`` crosses
    itself (:func:`without_spikes`), and the cells kept; or None if that does not give a fit that
    keeps within the separation of its cells without crossing itself.

    A refit can cross itself again lower down the spike (its sides are still closer than the fit
    can follow): up to ``SPIKE_ROUNDS`` times, the new loops are cut off too (with the cells within
    the separation of them, where they hold no cell left).
    """
    m = max(64, 8 * n_poles)
    keep = np.ones(len(cpos), bool)
    for _ in range(SPIKE_ROUNDS):
        dense = fit.sample(m)
        cut = without_spikes(dense, cpos)
        if cut is not None and not (keep & ~cut).any():
            # the new loop is over the cells already cut off: the cells beside it go too
            cut = without_spikes(dense, cpos, margin=separation)
        if cut is None:
            return None
        keep &= cut
        if keep.sum() < 8:
            return None
        fit = fit_bspline(cpos[keep], params=cu[keep], weights=cwt[keep], n_poles=n_poles, closed=True,
                          smooth=smooth, iterations=1, with_residuals=False)
        dense = fit.sample(m)
        if not self_crossings(dense, True):
            # (where it bridges the cut, the fit has no cells to keep to)
            gap, nearest = cKDTree(cpos).query(dense)
            if (gap[keep[nearest]] > separation).any():
                return None
            return fit, keep
    return None


def _drop_beyond_ends(contours: list[Contour], crossed, at_end: bool = False) -> list[Contour]:
    """No contour that runs past the end of the scanned surface.

    Past a flat end face (the plane 0.1-0.5 mm below a drum's base, or just
    above a plate's top beside a boss that goes on up) every scanned point
    near the contour is on one side of the plane: the wall's surfels
    extrapolate the section by up to half the vote band, and a part built on
    it overshoots the face (+3 % on a 30 mm drum cut off its grid). A contour
    along which fewer than ``CROSSED_SHARE`` of the points have the scan on
    both sides is dropped: a hole of that kind (above a cavity's ceiling)
    with anything inside it; an outer one alone (what it enclosed is nested
    again). On a plane within a vote band of the scan's lowest or highest
    point (``at_end``) there is no scan beyond to cross: an outer contour
    the scan does not cross is the end face's section (a wavy base dipping
    below the plane), and the end slab needs it; it stays unless every outer
    one is of that kind.
    """
    share = [float(crossed(c.sample(64)).mean()) for c in contours]  # a share to 1 in 64 is enough
    gone = {i for i, c in enumerate(contours) if share[i] < CROSSED_SHARE}
    outer = [i for i, c in enumerate(contours) if not c.hole]
    if at_end and outer and not all(i in gone for i in outer):
        gone = {i for i in gone if contours[i].hole}  # the end face's own section stays
    if not gone:
        return contours
    holes = {i for i in gone if contours[i].hole}
    grew = True
    while grew:
        more = {i for i, c in enumerate(contours) if c.parent in holes} - holes
        holes |= more
        gone |= more
        grew = bool(more)
    return nest([c for i, c in enumerate(contours) if i not in gone])
