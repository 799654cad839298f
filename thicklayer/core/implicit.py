"""The cloud's implicit surface on a slicing plane: a check on the voted contours, and their completion.

Votes come from surfels steep enough to vote (:mod:`thicklayer.core.voting`),
so where the surface is nearly parallel to the plane (a lobe's bottom, the
plane a little above a flat face) or bends sharply (a sharp edge, where one
face's surfel extrapolates past the other's), the voted contours can miss a
loop, break open, or stray where there is no surface. The surfels also
define the surface implicitly: once their normals are oriented alike
(:func:`orient`), a blend of their signed distances ``f`` is negative inside
and positive outside, near the scan. Its zero level on the plane (marching
squares on a grid of ``cell`` around the scanned points near the plane) is a
section that is closed wherever the scan is, whatever the slope. It is less
precise than the votes where they are good (the blend rounds what the
surfels resolve), so it does not replace them there; :func:`reconcile`

* drops a voted contour that does not lie on the surface (most of it
  farther than ``tol`` from every surfel's surface),
* and where a closed zero-level loop is not followed by the voted contours
  (a loop missing, or only pieces of it voted), fits the loop's points
  instead and drops the voted pieces it covers.

A zero-level loop counts only where it is trustworthy: every point of it
within ``tol`` of the nearest surfel's surface (a flip of the orientation
makes a zero line that leaves the surface: the loop is broken there), and
the surface crossing the plane steeply enough over most of it (a plane
through a flat face has a zero level made of noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from .bspline import fit_bspline
from .stats import self_neighbours
from .surfels import Surfels
from .types import Contour

#: surfels blended into the implicit value at a point
BLEND = 12
#: surfels whose normals are within this of the heaviest one's belong to its face, deg
FACE_ANGLE = 35.0
#: a second face counts where at least this many of the blended surfels belong to it
EDGE_NEIGHBOURS = 2
PRUNE_ROUNDS = 64
#: how hard a bent quadric gives way to its tangent plane (trust 1 / (1 + (BEND |A| sigma)^2))
BEND = 1.0
#: neighbours per surfel in the orientation graph
ORIENT_NEIGHBOURS = 10
#: a zero-level loop is trusted where the surface's in-plane slope |grad_xy f| exceeds this (6 deg)
MIN_SLOPE = 0.1
#: share of a loop that must cross the plane that steeply
STEEP_SHARE = 0.9
#: a voted contour is kept when at least this share of it lies on the surface
ON_SURFACE_SHARE = 0.5
#: a zero-level loop is taken as followed by the voted contours when this share of it lies near them
COVERED_SHARE = 0.9
#: ... and when no more than this share of theirs strays from it
STRAY_SHARE = 0.02
#: anchors (places the surface meets the plane) away from every voted contour that may be noise
ALONE_ANCHORS = 3


def orient(surfels: Surfels, k: int = ORIENT_NEIGHBOURS) -> np.ndarray:
    """Signs (+1 / -1) that make the surfels' normals consistent, outward on a closed surface.

    Propagated along the minimum spanning tree of the surfels' k-nearest-neighbour
    graph weighted by ``1 - |n_i . n_j|`` (Hoppe et al. 1992): the sign passes
    between neighbours whose normals are most nearly parallel (or opposite, across
    a thin wall) first, so it goes round a sharp edge through the surfels fitted
    across it. Each connected piece is then turned so that its highest surfel's
    normal points up (outward at the top of a closed surface).
    """
    n = len(surfels)
    normals = surfels.normals()
    if n < 2:
        return np.ones(n)
    k = min(k + 1, n)
    pts = surfels.points
    dist, nb = self_neighbours(cKDTree(pts), k)  # (in the parent, before the planes: every core)
    rows = np.repeat(np.arange(n), k - 1)
    cols = nb[:, 1:].ravel()
    ok = cols < n
    rows, cols = rows[ok], cols[ok]
    dots = np.einsum("ij,ij->i", normals[rows], normals[cols])
    scale = max(float(np.median(dist[:, 1])), 1e-12)
    # 1 - |cos| prefers parallel neighbours; a small share of the distance breaks ties towards near ones
    weight = 1.0 - np.abs(dots) + 1e-3 * (1.0 + dist[:, 1:].ravel()[ok] / scale)
    graph = coo_matrix((weight, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree = minimum_spanning_tree(graph)
    tree = tree.maximum(tree.T).tocsr()
    n_pieces, piece = connected_components(tree, directed=False)
    root_sign = np.ones(n)
    up = np.arange(n)
    for lab in range(n_pieces):
        members = np.flatnonzero(piece == lab)
        root = int(members[np.argmax(pts[members, 2])])
        order, pred = breadth_first_order(tree, root, directed=False, return_predecessors=True)
        up[order[1:]] = pred[order[1:]]
        root_sign[root] = 1.0 if normals[root, 2] >= 0 else -1.0
    # each node's sign relative to its parent, then to its root by pointer doubling
    # (a root points at itself with relative sign 1, so doubling past it changes nothing)
    rel = np.where(np.einsum("ij,ij->i", normals, normals[up]) >= 0, 1.0, -1.0)
    while (up != up[up]).any():
        rel = rel * rel[up]
        up = up[up]
    return rel * root_sign[up]


@dataclass
class ImplicitSurface:
    """A signed implicit function from oriented surfels, sharp where the surface is.

    At a point x, the ``BLEND`` surfels nearest it (within ``reach``) give signed
    distances ``d_i``: to their quadric, ``s_i F_i(x) / |grad F_i(x)|``, blended
    towards their tangent plane ``n_i . (x - p_i) + o_i`` as the quadric bends
    (trust ``t_i = 1 / (1 + (|A_i| sigma)^2)``: a pair of planes fits an edge
    exactly, with no residual to show for it, and its zero set runs on past the
    edge along both faces). They are weighted ``w_i = exp(-(|x - p_i| / sigma)^2)
    t_i / (r_i^2 + floor^2)``: Gaussian in the distance, against the bending and
    against the fit's residual ``r_i``. Those whose normals are nearer the
    heaviest one's than the most different one's make one face, the others a
    second (one face only when no normal is ``FACE_ANGLE`` from the heaviest):
    a face's value is the weighted mean of its ``d_i``; two faces meet in an
    edge, and the solid is the intersection of their sides at a convex edge
    (``f = max``) and the union at a concave one (``min``), so the zero level
    keeps the corner instead of rounding it or running on past it along one
    face (in the spirit of Kobbelt et al. 2001's feature-sensitive distances).
    The same rule puts the inside between the two sides of a thin wall.
    """

    surfels: Surfels
    signs: np.ndarray
    sigma: float
    reach: float
    floor: float
    #: zero-level points farther than this from every surfel's point are not kept (mm)
    support: float

    def __post_init__(self):
        self.tree = cKDTree(self.surfels.points)
        grad = 2.0 * self.surfels.b  # grad F at p
        size = np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
        self.normal = grad / size[:, None] * self.signs[:, None]
        self.offset = self.signs * self.surfels.c / size
        # a quadric bent within the blend's reach is a model of a crease (a pair of
        # planes fits an edge exactly, with no residual to show for it), not of a face
        bend = BEND * np.linalg.norm(self.surfels.A, axis=(1, 2)) * self.sigma
        self.trust = 1.0 / (1.0 + bend ** 2)

    @classmethod
    def from_surfels(cls, surfels: Surfels, spacing: float, noise: float,
                     voter_spacing: float = 0.0) -> "ImplicitSurface":
        sigma = 0.5 * float(np.median(surfels.radius))
        return cls(surfels, orient(surfels), sigma=sigma, reach=3.0 * sigma,
                   floor=max(noise, 0.05 * spacing, 1e-6),
                   support=5.0 * max(spacing, voter_spacing) + 2.0 * noise)

    def evaluate(self, x: np.ndarray):
        """``(f, gradient_xy, near, gap)`` at points x (m, 3): the value (mm), its in-plane
        gradient (m, 2), the unsigned distance to the heaviest surfel's quadric (mm, inf farther than ``reach`` from every surfel), and the distance to the nearest
        surfel's point (mm)."""
        m = len(x)
        dist, safe, ok, w = self._neighbours(x)
        k = safe.shape[1]
        val, grad = self.surfels.value_gradient(safe.ravel(), np.repeat(x, k, axis=0))
        size = np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
        sg = self.signs[safe.ravel()]
        d_quadric = (sg * val / size).reshape(m, k)
        g = (sg[:, None] * grad / size[:, None]).reshape(m, k, 3)
        # a bent (crease) surfel's quadric holds both faces, and its zero set runs on
        # past the edge along each: such a surfel speaks through its tangent plane
        plane = self.normal[safe]
        d_plane = np.einsum("mkj,mkj->mk", plane, x[:, None, :] - self.surfels.points[safe]) + self.offset[safe]
        t = self.trust[safe]
        d = t * d_quadric + (1.0 - t) * d_plane
        g = t[..., None] * g + (1.0 - t[..., None]) * plane
        heaviest = np.argmax(w, axis=1)
        rows = np.arange(m)
        # two faces: the heaviest surfel's, and the one whose normal differs most from it;
        # every surfel joins the face whose normal is nearer its own
        dots = np.einsum("mkj,mj->mk", g, g[rows, heaviest])
        other = np.argmin(np.where(ok, dots, np.inf), axis=1)
        split = dots[rows, other] < np.cos(np.radians(FACE_ANGLE))
        face_a = ~split[:, None] | (dots >= np.einsum("mkj,mj->mk", g, g[rows, other]))
        f, gxy = np.full(m, np.nan), np.zeros((m, 2))
        parts = []
        for side in (face_a, ~face_a):
            ws = np.where(side, w, 0.0)
            tot = ws.sum(1)
            wn = ws / np.where(tot > 0, tot, 1.0)[:, None]
            # where each face lies: the plain mean of its surfels' points (weighted ones
            # crowd at the edge near a corner, where they cannot tell convex from concave)
            members = (side & ok).astype(float)
            centre = np.einsum("mk,mkj->mj", members, self.surfels.points[safe]) / \
                np.maximum(members.sum(1), 1.0)[:, None]
            normal = np.einsum("mk,mkj->mj", wn, g)
            normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-12)[:, None]
            parts.append(((wn * d).sum(1), np.einsum("mk,mkj->mj", wn, g[..., :2]), tot, centre, normal))
        (fa, ga, ta, ca, na), (fb, gb, tb, cb, nb) = parts
        total = ta + tb
        has = total > 0
        # the second face counts by its presence among the neighbours, not its share of the
        # weight: past a corner the Gaussian weights favour whichever face is a little nearer
        two = has & ((ok & ~face_a).sum(1) >= EDGE_NEIGHBOURS) & (tb > 0)
        convex = (np.einsum("mj,mj->m", na, cb - ca) + np.einsum("mj,mj->m", nb, ca - cb)) < 0
        take_b = two & np.where(convex, fb > fa, fb < fa)
        f = np.where(has, np.where(take_b, fb, fa), np.nan)
        gxy = np.where(take_b[:, None], gb, ga)
        return f, gxy, self._heaviest_distance(x, safe, ok, w), dist[:, 0]

    def near(self, x: np.ndarray) -> np.ndarray:
        """:meth:`evaluate`'s third value alone, without the blend (m,): the unsigned distance to
        the heaviest surfel's quadric (mm, inf farther than ``reach`` from every surfel)."""
        _, safe, ok, w = self._neighbours(x)
        return self._heaviest_distance(x, safe, ok, w)

    def _neighbours(self, x: np.ndarray):
        """The ``BLEND`` surfels nearest x within ``reach``: distances and indices (m, k; an index
        of 0 where there is none), which are there, and their blend weights (0 where none)."""
        k = min(BLEND, len(self.surfels))
        dist, idx = self.tree.query(x, k=k, distance_upper_bound=self.reach)
        if k == 1:
            dist, idx = dist[:, None], idx[:, None]
        ok = np.isfinite(dist)
        safe = np.where(ok, idx, 0)
        res = self.surfels.residual[safe]
        w = np.where(ok, np.exp(-(dist / self.sigma) ** 2) * self.trust[safe] / (res ** 2 + self.floor ** 2), 0.0)
        return dist, safe, ok, w

    def _heaviest_distance(self, x, safe, ok, w) -> np.ndarray:
        """The distance from x to the heaviest surfel's own quadric, where it models the surface best."""
        val, grad = self.surfels.value_gradient(safe[np.arange(len(x)), np.argmax(w, axis=1)], x)
        return np.where(ok[:, 0], np.abs(val) / np.maximum(np.linalg.norm(grad, axis=1), 1e-12), np.inf)


def plane_anchors(imp: ImplicitSurface, idx: np.ndarray, z: float) -> np.ndarray:
    """Where the surfels ``idx`` meet the plane ``z``: for each whose surface crosses it within
    ``imp.reach`` of its point (in the plane), one Newton step from the point towards that crossing,
    (a, 2). A near-horizontal surfel a little above or below the plane does not meet it there."""
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size == 0:
        return np.zeros((0, 2))
    at = imp.surfels.points[idx].copy()
    at[:, 2] = float(z)
    val, grad = imp.surfels.value_gradient(idx, at)
    gxy2 = (grad[:, :2] ** 2).sum(1)
    step = val / np.maximum(gxy2, 1e-300)  # the in-plane Newton step is -step * grad_xy
    reach = np.abs(step) * np.sqrt(gxy2)
    ok = reach <= imp.reach
    return at[ok, :2] - step[ok, None] * grad[ok, :2]


def zero_level(imp: ImplicitSurface, z: float, anchors_xy: np.ndarray, cell: float, reach: float):
    """The zero level of ``imp`` on the plane ``z`` near the points ``anchors_xy``.

    Marching squares on the grid of ``cell`` (mm) over the nodes within ``reach``
    of an anchor. Returns ``(points (p, 2), near (p,), slope (p,), pieces)``: the
    crossing points on grid edges, their distance to the nearest surfel's surface,
    the surface's in-plane slope there, one ``(members, closed)`` per connected
    piece (members index the points; closed: every point has two neighbours), and
    the pieces' graph (a sparse matrix over the points) for :func:`walk_loop`.
    """
    empty = (np.zeros((0, 2)), np.zeros(0), np.zeros(0), [], None)
    if len(anchors_xy) == 0:
        return empty
    pad = int(np.ceil(reach / cell)) + 1
    lo = anchors_xy.min(0) - pad * cell
    shape = np.floor((anchors_xy.max(0) + pad * cell - lo) / cell).astype(int) + 2
    if shape[0] * shape[1] > 25_000_000:  # a plane far larger than its cell: coarser
        scale = np.sqrt(shape[0] * shape[1] / 25_000_000)
        return zero_level(imp, z, anchors_xy, cell * scale, reach)
    hit = np.zeros(shape, bool)
    ij = np.floor((anchors_xy - lo) / cell).astype(int)
    hit[ij[:, 0], ij[:, 1]] = True
    from scipy.ndimage import binary_dilation  # (lazily: most planes never get here)

    mask = binary_dilation(hit, iterations=pad)
    nodes = np.argwhere(mask)
    xy = lo + nodes * cell
    f, _, _, _ = imp.evaluate(np.column_stack([xy, np.full(len(xy), float(z))]))
    grid = np.full(shape, np.nan)
    grid[nodes[:, 0], nodes[:, 1]] = f
    nx, ny = shape
    # crossings on x-edges (i, j)-(i+1, j) and y-edges (i, j)-(i, j+1)
    a, bx, by = grid, grid[1:, :], grid[:, 1:]
    cross_x = np.isfinite(a[:-1, :]) & np.isfinite(bx) & ((a[:-1, :] < 0) != (bx < 0))
    cross_y = np.isfinite(a[:, :-1]) & np.isfinite(by) & ((a[:, :-1] < 0) != (by < 0))
    id_x = np.full((nx - 1, ny), -1)
    id_y = np.full((nx, ny - 1), -1)
    n_x, n_y = int(cross_x.sum()), int(cross_y.sum())
    id_x[cross_x] = np.arange(n_x)
    id_y[cross_y] = n_x + np.arange(n_y)
    if n_x + n_y == 0:
        return empty
    ix, jx = np.nonzero(cross_x)
    iy, jy = np.nonzero(cross_y)
    fa, fb = a[ix, jx], a[ix + 1, jx]
    tx = fa / (fa - fb)
    ga, gb = a[iy, jy], a[iy, jy + 1]
    ty = ga / (ga - gb)
    pts = np.vstack([np.column_stack([lo[0] + (ix + tx) * cell, lo[1] + jx * cell]),
                     np.column_stack([lo[0] + iy * cell, lo[1] + (jy + ty) * cell])])
    # cells: bottom (x-edge i, j), right (y-edge i+1, j), top (x-edge i, j+1), left (y-edge i, j)
    e_b, e_t = id_x[:, :-1], id_x[:, 1:]
    e_l, e_r = id_y[:-1, :], id_y[1:, :]
    corners = np.stack([a[:-1, :-1], a[1:, :-1], a[1:, 1:], a[:-1, 1:]])
    full = np.isfinite(corners).all(0)
    edges = np.stack([e_b, e_r, e_t, e_l])  # (4, nx-1, ny-1)
    count = (edges >= 0).sum(0)
    pairs = []
    two = full & (count == 2)
    sel = edges[:, two].T  # (c, 4)
    has = sel >= 0
    first = np.argmax(has, axis=1)
    last = 3 - np.argmax(has[:, ::-1], axis=1)
    rows = np.arange(len(sel))
    pairs.append(np.column_stack([sel[rows, first], sel[rows, last]]))
    four = full & (count == 4)
    if four.any():
        e4 = edges[:, four].T
        c4 = corners[:, four]
        centre = c4.mean(0)
        joined = (centre < 0) == (c4[0] < 0)  # corners 0 and 2 connected through the centre
        # cut off corners 1 and 3 (bottom-right, top-left) or corners 0 and 2
        pairs.append(np.where(joined[:, None], np.column_stack([e4[:, 0], e4[:, 1]]),
                              np.column_stack([e4[:, 0], e4[:, 3]])))
        pairs.append(np.where(joined[:, None], np.column_stack([e4[:, 2], e4[:, 3]]),
                              np.column_stack([e4[:, 1], e4[:, 2]])))
    seg = np.vstack(pairs) if pairs else np.zeros((0, 2), int)
    _, p_g, p_near, p_gap = imp.evaluate(np.column_stack([pts, np.full(len(pts), float(z))]))
    slope = np.linalg.norm(p_g, axis=1)
    n_pts = len(pts)
    # a zero level farther from the scan than its points' spacing is one face's surfels
    # running on past an edge: it has no neighbours there
    seg = seg[(p_gap[seg] <= imp.support).all(1)]
    if len(seg) == 0:
        return pts, p_near, slope, [], None
    # arms that end (a face's zero level running a little past a corner before the
    # scan's points run out) are pruned back to the loop they hang from
    alive = np.ones(n_pts, bool)
    for _ in range(PRUNE_ROUNDS):
        degree = np.bincount(seg.ravel(), minlength=n_pts)
        ends = (degree == 1)
        if not ends.any():
            break
        alive &= ~ends
        seg = seg[alive[seg].all(1)]
    graph = coo_matrix((np.ones(len(seg)), (seg[:, 0], seg[:, 1])), shape=(n_pts, n_pts))
    graph = (graph + graph.T).tocsr()
    degree = np.diff(graph.indptr)
    n_comp, comp = connected_components(graph, directed=False)
    order = np.argsort(comp, kind="stable")
    bounds = np.searchsorted(comp[order], np.arange(n_comp + 1))
    pieces = []
    for c in range(n_comp):
        members = order[bounds[c]:bounds[c + 1]]
        if not degree[members].any():
            continue  # a point whose segments were pruned
        pieces.append((members, bool((degree[members] == 2).all()) and len(members) >= 4))
    return pts, p_near, slope, pieces, graph


def walk_loop(graph, members: np.ndarray) -> np.ndarray:
    """The members of a closed piece in order round it."""
    start = int(members[0])
    path = [start]
    prev, cur = -1, start
    indptr, indices = graph.indptr, graph.indices
    for _ in range(len(members)):
        nbrs = indices[indptr[cur]:indptr[cur + 1]]
        nxt = int(nbrs[0]) if int(nbrs[0]) != prev else int(nbrs[-1])
        if nxt == start:
            break
        path.append(nxt)
        prev, cur = cur, nxt
    return np.asarray(path)


def reconcile(contours: list[Contour], imp: ImplicitSurface, z: float, anchors_xy: np.ndarray, *,
              cell: float, pad: float, tol: float, match: float, deviation: float, min_feature: float,
              pole_spacing: float, smooth: float, crossed=None, drop: bool = True) -> tuple[list[Contour], int, int]:
    """The voted ``contours`` of the plane ``z`` checked against the implicit surface's zero level.

    ``anchors_xy``: where the surface meets the plane (:func:`plane_anchors`; the
    zero level is looked for within ``pad`` of them, mm); ``cell``: its grid (mm);
    ``tol``: how far from the surface a point still lies on it (mm); ``match``: how
    near a voted contour must pass to follow a zero-level loop (mm); ``deviation``:
    how far it may stray from a trusted loop it follows before the loop is taken
    instead (mm); ``crossed``: see ``Slicer._crossed`` (a loop is taken only where
    the scan is on both sides of the plane); ``drop``: whether a closed contour off the surface
    is dropped (not at the scan's end, whose end face it may be, nor on a plane through a
    near-horizontal face, whose section there the noise sets; an open one is). Returns the
    contours (not yet nested), and how many were dropped and how many loops taken.
    """
    samples = [c.sample(max(64, int(c.length() / cell))) for c in contours]
    kept, kept_samples, dropped, strayed = [], [], 0, False
    for c, s in zip(contours, samples):
        d = imp.near(np.column_stack([s, np.full(len(s), float(z))]))
        # samples beyond every surfel's reach (a gap closed on request) do not count
        # against it; a contour mostly that far from the scan does
        seen = np.isfinite(d)
        if (drop or not c.closed) and (seen.mean() < 0.2 or float((d <= tol).sum()) < ON_SURFACE_SHARE * seen.sum()):
            dropped += 1
            continue
        strayed |= bool(seen.any()) and float((d[seen] > deviation).mean()) > STRAY_SHARE
        kept.append(c)
        kept_samples.append(s)
    if not dropped and not strayed and all(c.closed for c in kept) and _all_followed(anchors_xy, kept_samples, match):
        return kept, 0, 0  # every place the surface meets the plane is on a closed contour that keeps to it
    pts, near, slope, pieces, graph = zero_level(imp, z, anchors_xy, cell, reach=pad)
    taken = 0
    done = set()
    # a loop left alone as covered may have been covered by a voted piece that a loop taken
    # after it replaced: look at the loops again until none is taken
    while True:
        before = taken
        for j, (members, closed) in enumerate(pieces):
            if not closed or j in done:
                continue
            loop = pts[members]
            ext = loop.max(0) - loop.min(0)
            if np.hypot(*ext) < min_feature:
                continue
            if float((near[members] <= tol + cell).mean()) < 0.98 or float((slope[members] >= MIN_SLOPE).mean()) < STEEP_SHARE:
                continue
            tree = cKDTree(loop)
            near_loop = [float((tree.query(s, distance_upper_bound=match)[0] <= match).mean()) for s in kept_samples]
            if kept_samples:
                covered = np.zeros(len(loop), bool)
                for s in kept_samples:
                    covered |= cKDTree(s).query(loop, distance_upper_bound=match)[0] <= match
                coverage = float(covered.mean())
            else:
                coverage = 0.0
            pieces_of_it = [i for i, share in enumerate(near_loop) if share >= 0.5]
            broken = any(not kept[i].closed for i in pieces_of_it)
            # a voted contour that follows the loop but strays from it in places (votes bent
            # by the surfels of a face just past the plane, or cutting a corner)
            strays = any(float((tree.query(kept_samples[i])[0] > deviation).mean()) > STRAY_SHARE
                         for i in pieces_of_it)
            if coverage >= COVERED_SHARE and not broken and not strays:
                continue
            if crossed is not None and float(crossed(loop).mean()) < 0.5:
                continue
            ordered = pts[walk_loop(graph, members)]
            if len(ordered) < 8:
                continue
            length = float(np.linalg.norm(np.diff(np.vstack([ordered, ordered[:1]]), axis=0), axis=1).sum())
            n_poles = int(np.clip(round(length / pole_spacing), 8, max(8, len(ordered) // 3)))
            c = fit_bspline(ordered, n_poles=n_poles, closed=True, smooth=smooth, iterations=1)
            if 2 * abs(c.signed_area()) / max(c.length(), 1e-12) < min_feature / 2:
                continue  # a sliver, not a section
            for i in sorted(pieces_of_it, reverse=True):
                del kept[i], kept_samples[i]
                dropped += 1
            kept.append(c)
            kept_samples.append(c.sample(max(64, int(c.length() / cell))))
            taken += 1
            done.add(j)
        if taken == before:
            break
    return kept, dropped, taken


def _all_followed(anchors_xy: np.ndarray, samples: list[np.ndarray], match: float) -> bool:
    """Whether (nearly) every anchor lies within ``match`` of a contour sample."""
    if len(anchors_xy) == 0:
        return True
    if not samples:
        return False
    far = cKDTree(np.vstack(samples)).query(anchors_xy, distance_upper_bound=match)[0] > match
    return int(far.sum()) <= max(ALONE_ANCHORS, 0.002 * len(anchors_xy))
