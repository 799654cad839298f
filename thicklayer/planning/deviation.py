"""Distance from a cloud's points to the part's surface, overall and per slab.

Distances are exact point-to-triangle distances to the part's tessellation
(the union body, see :func:`point_mesh_distance`). The tessellation lies
within ``mesh_tolerance`` of the B-spline surfaces, inside them where they
are convex, so the figures are good to that (0.01 mm by default).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree


def point_triangle_sq(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Squared distance from points p (n, 3) to triangles (a, b, c) (n, 3 each).

    Ericson's Voronoi regions, resolved on the barycentric pair (v, w) of the
    closest point ``a + v (b - a) + w (c - a)``.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    d3 = d1 - np.einsum("ij,ij->i", ab, ab)          # ab . (p - b)
    d4 = d2 - np.einsum("ij,ij->i", ac, ab)          # ac . (p - b)
    d5 = d1 - np.einsum("ij,ij->i", ab, ac)          # ab . (p - c)
    d6 = d2 - np.einsum("ij,ij->i", ac, ac)          # ac . (p - c)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v, w = vb / den, vc / den
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        t_ac = d2 / (d2 - d6)
        t_ab = d1 / (d1 - d3)
    # regions in reverse priority, so that the first that applies is the last written
    for mask, vv, ww in (
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 1 - t_bc, t_bc),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0.0, t_ac),
        ((d6 >= 0) & (d5 <= d6), 0.0, 1.0),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), t_ab, 0.0),
        ((d3 >= 0) & (d4 <= d3), 1.0, 0.0),
        ((d1 <= 0) & (d2 <= 0), 0.0, 0.0),
    ):
        v = np.where(mask, vv, v)
        w = np.where(mask, ww, w)
    bad = ~(np.isfinite(v) & np.isfinite(w))  # degenerate triangle: its nearest vertex
    v, w = np.where(bad, 0.0, v), np.where(bad, 0.0, w)
    r = ap - ab * v[:, None] - ac * w[:, None]
    d = np.einsum("ij,ij->i", r, r)
    if bad.any():
        dv = np.minimum(((p - b) ** 2).sum(1), ((p - c) ** 2).sum(1))
        d = np.where(bad, np.minimum(d, dv), d)
    return d


def _edges_sq(tri: np.ndarray) -> np.ndarray:
    """(m, 3) squared edge lengths of triangles (m, 3, 3); edge k runs from corner k to k + 1."""
    e = np.empty(tri.shape[:2])
    for k in range(3):
        d = tri[:, (k + 1) % 3] - tri[:, k]
        e[:, k] = np.einsum("ij,ij->i", d, d)
    return e


#: About how many triangles :func:`point_mesh_distance` splits the long ones into, at most
#: (or twice the mesh's own count): the split only tightens the search, the distances are exact.
SPLIT_BUDGET = 400_000


def split_long(tri: np.ndarray, max_edge: float) -> np.ndarray:
    """Triangles (m, 3, 3) with every edge longer than ``max_edge`` halved (the same surface,
    a triangle soup): keeps the centroid search below tight for long thin triangles."""
    done = []
    lim = max_edge * max_edge
    while len(tri):
        e = _edges_sq(tri)
        k = e.argmax(axis=1)
        long = e[np.arange(len(tri)), k] > lim
        if not long.any():
            done.append(tri)
            break
        done.append(tri[~long])
        t, k = tri[long], k[long]
        r = np.arange(len(t))
        a, b, c = t[r, k], t[r, (k + 1) % 3], t[r, (k + 2) % 3]
        m = 0.5 * (a + b)
        tri = np.concatenate([np.stack([a, m, c], axis=1), np.stack([m, b, c], axis=1)])
    return np.concatenate(done) if done else tri


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                        k: int = 16, workers: int = -1) -> np.ndarray:
    """(n,) float64 mm: exact distance from each point to the nearest triangle of the mesh.

    Triangles with an edge longer than twice the median edge are halved until
    none is (the same surface; or fewer, as far as ``SPLIT_BUDGET`` allows),
    and searched in classes of radius. In each, a k-d tree of centroids gives each point its
    ``k`` nearest triangles and so an upper bound ``best`` of its distance. A
    triangle of radius ``r`` (its farthest corner from its centroid ``c``) is
    at least ``|p - c| - r`` away, so the triangle left out can beat ``best``
    only if ``|p - c| <= best + r``: where the ``k``-th centroid does not
    clear ``best + rmax``, every centroid within ``best + rmax`` is fetched
    and the triangles within ``best + r`` of their own centroid are measured.
    ``workers`` as for :meth:`scipy.spatial.cKDTree.query` (-1: every core).
    """
    p = np.asarray(points, float)
    tri = vertices[triangles]
    e2 = _edges_sq(tri).max(axis=1)
    max_edge = 2.0 * float(np.median(np.sqrt(e2)))
    # bounded: halving the long thin triangles of a big flat face (the cap of a thin disc) down to
    # twice the median edge of finely tessellated sides made 11 million of them (100 s on a 100 mm
    # lens). A triangle of longest edge L gives about (L / max_edge)^2 pieces at most: max_edge is
    # doubled until they are fewer than SPLIT_BUDGET (or twice the mesh's own count)
    pieces = np.maximum(e2, 1e-300)
    while float(np.sum(np.ceil(pieces / (max_edge * max_edge)))) > max(SPLIT_BUDGET, 2 * len(tri)):
        max_edge *= 2.0
    long = e2 > max_edge * max_edge  # split_long's own test
    if long.any():  # only the long ones are looked at again (the same soup as split_long(tri))
        tri = np.concatenate([tri[~long], split_long(tri[long], max_edge)])
    # the centroid search is only as tight as the largest triangle radius it must allow for: the
    # triangles are searched in classes of radius (factors of 2 above twice the median: a flat
    # cap's big ones apart from the sides' fine ones), each with its own bound, biggest first,
    # each point keeping the nearest found so far
    rad = _radii(tri)
    cls = np.floor(np.log2(np.maximum(rad / max(2.0 * float(np.median(rad)), 1e-300), 1.0))).astype(int)
    best = None
    for c in np.unique(cls)[::-1]:
        best = _nearest(p, tri[cls == c], k, workers, best)
    return best


def _radii(tri: np.ndarray) -> np.ndarray:
    """(m,) distance from each triangle's centroid to its farthest corner."""
    cen = tri.mean(axis=1)
    return np.sqrt(np.max([np.einsum("ij,ij->i", d, d) for d in (tri[:, i] - cen for i in range(3))], axis=0))


def _nearest(p: np.ndarray, tri: np.ndarray, k: int, workers: int, bound: np.ndarray | None = None) -> np.ndarray:
    """Exact distance from each point to the nearest of the triangles ``tri`` (m, 3, 3), or ``bound``
    (a distance already known, to other triangles) where that is nearer (:func:`point_mesh_distance`)."""
    cen = tri.mean(axis=1)
    rad = _radii(tri)
    rmax = float(rad.max())
    tree = cKDTree(cen, leafsize=32, balanced_tree=False)
    k = min(k, len(tri))
    dc, idx = tree.query(p, k, workers=workers)
    dc, idx = dc.reshape(len(p), -1), idx.reshape(len(p), -1)
    best = np.full(len(p), np.inf)
    for j in range(idx.shape[1]):
        t = tri[idx[:, j]]
        best = np.minimum(best, point_triangle_sq(p, t[:, 0], t[:, 1], t[:, 2]))
    best = np.sqrt(best) if bound is None else np.minimum(np.sqrt(best), bound)
    todo = np.flatnonzero(best > dc[:, -1] - rmax)
    for chunk in np.array_split(todo, max(1, len(todo) // 2048)):
        if not len(chunk):
            continue
        cands = tree.query_ball_point(p[chunk], best[chunk] + rmax, workers=workers, return_sorted=False)
        lens = np.fromiter((len(c) for c in cands), np.int64, len(cands))
        if not lens.sum():
            continue
        rows = np.repeat(chunk, lens)
        cols = np.concatenate([np.asarray(c, dtype=np.int64) for c in cands])
        dp = p[rows] - cen[cols]
        near = np.einsum("ij,ij->i", dp, dp) <= (best[rows] + rad[cols]) ** 2 * (1 + 1e-12)
        rows, cols = rows[near], cols[near]
        t = tri[cols]
        d2 = point_triangle_sq(p[rows], t[:, 0], t[:, 1], t[:, 2])
        m = np.full(len(p), np.inf)
        np.minimum.at(m, rows, d2)
        best[chunk] = np.minimum(best[chunk], np.sqrt(m[chunk]))
    return best


def distance_stats(d: np.ndarray) -> dict[str, float]:
    """Count, median, p95 and max (mm) of distances (None for each but the count when there are none)."""
    if len(d) == 0:
        return {"count": 0, "median": None, "p95": None, "max": None}
    return {"count": int(len(d)), "median": float(np.median(d)), "p95": float(np.percentile(d, 95)),
            "max": float(d.max())}


@dataclass
class DeviationReport:
    """Distances (mm) from a cloud's points to a part's surface.

    Attributes
    ----------
    overall : dict
        ``count, median, p95, max`` over every point (nothing excluded).
    per_slab : list of dict
        The same per slab (points binned by z between the slab's planes),
        with ``index, name, z0, z1``.
    volume : float, mm^3
        The part's volume.
    distances : (n,) float64, mm
        Per point.
    slab_of_point : (n,) int64
        Slab index of each point (-1 below the first slab, len(slabs) above the last or in a
        slab the part left out).
    """

    overall: dict[str, Any]
    per_slab: list[dict[str, Any]]
    volume: float
    distances: np.ndarray = field(repr=False)
    slab_of_point: np.ndarray = field(repr=False)

    def subset(self, slabs) -> dict[str, float]:
        """``count, median, p95, max`` over the points of the given slab indices only."""
        mask = np.isin(self.slab_of_point, np.asarray(list(slabs), int))
        return distance_stats(self.distances[mask])

    def to_dict(self) -> dict[str, Any]:
        return {"units": "mm", "overall": self.overall, "per_slab": self.per_slab,
                "volume_mm3": self.volume}

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    def write_json(self, path) -> None:
        from ..outputs import write_text

        write_text(path, self.to_json())

    def table(self) -> str:
        """A short text table: one line per slab, then the overall figures and the volume."""
        def f(x):
            return "      -" if x is None else f"{x:7.3f}"

        lines = [f"{'slab':<10} {'z0':>8} {'z1':>8} {'points':>7} {'median':>7} {'p95':>7} {'max':>7}  (mm)"]
        for s in self.per_slab:
            lines.append(f"{s['name']:<10} {s['z0']:8.2f} {s['z1']:8.2f} {s['count']:7d} "
                         f"{f(s['median'])} {f(s['p95'])} {f(s['max'])}")
        o = self.overall
        lines.append(f"{'all':<10} {'':>8} {'':>8} {o['count']:7d} {f(o['median'])} {f(o['p95'])} {f(o['max'])}")
        lines.append(f"volume {self.volume:.6g} mm^3")
        return "\n".join(lines)


def plane_of(z: np.ndarray, planes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plane interval of each height (``planes[i] <= z < planes[i + 1]``, the last plane in the last
    interval) and whether it lies beyond the first or last plane."""
    plane = np.searchsorted(planes, z, side="right") - 1
    plane = np.where(z == planes[-1], len(planes) - 2, plane)
    return plane, (plane < 0) | (plane >= len(planes) - 1)


def left_out_counts(d: np.ndarray, slab: np.ndarray, z: np.ndarray, half: np.ndarray, sep: float) -> dict:
    """What a part leaves out of its cloud (:func:`thicklayer.build.check_part`'s first check): of the
    points at distances ``d`` in slabs ``slab`` (-1 or past the last: in none) at heights ``z``, those
    farther than half their slab (``half``, one per slab and a last 0) plus ``sep``, or in no slab and
    farther than ``sep``: how many, how many in no slab, their heights' and limits' ranges."""
    s = len(half) - 1
    nowhere = (slab < 0) | (slab >= s)
    far_of = half[np.where(nowhere, s, slab)] + sep
    left = (d > far_of) | (nowhere & (d > sep))
    far = far_of[left & ~nowhere]
    return {"left": int(left.sum()), "nowhere": int(nowhere.sum()),
            "z_lo": float(z[left].min()) if left.any() else np.inf, "z_hi": float(z[left].max()) if left.any() else -np.inf,
            "far_lo": float(far.min()) if len(far) else np.inf, "far_hi": float(far.max()) if len(far) else -np.inf}


def deviation_report(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                     planes: np.ndarray, names: list[str], volume: float,
                     index: list[int] | None = None) -> DeviationReport:
    """Distances of ``points`` (n, 3) to the mesh, binned per slab by the plane heights ``planes``.

    ``index`` gives the plane index of each named slab (default ``0, 1, ...``): a part that left
    out a slab (no contour to build it on) has fewer slabs than planes. ``overall`` also counts
    ``outside_planes`` (points beyond the first or last plane) and ``outside_slabs`` (points in
    no slab of the part: those, and the points of slabs left out).
    """
    d = point_mesh_distance(points, vertices, triangles)
    z = np.asarray(points, float)[:, 2]
    planes = np.asarray(planes, float)
    index = list(range(len(names))) if index is None else [int(i) for i in index]
    plane, beyond = plane_of(z, planes)
    at = np.full(len(planes) + 1, len(names))  # plane interval (shifted by one) -> slab, or none
    at[0] = -1
    at[np.array(index, int) + 1] = np.arange(len(names))
    slab = at[np.clip(plane, -1, len(planes) - 1) + 1]
    slab = np.where(plane < (index[0] if index else 0), -1, slab)
    per = []
    for k, (i, name) in enumerate(zip(index, names)):
        s = distance_stats(d[slab == k])
        s.update(index=k, name=name, z0=float(planes[i]), z1=float(planes[i + 1]))
        per.append(s)
    overall = distance_stats(d)
    overall["outside_planes"] = int(beyond.sum())
    overall["outside_slabs"] = int(((slab < 0) | (slab >= len(names))).sum())
    return DeviationReport(overall, per, float(volume), d, slab)
