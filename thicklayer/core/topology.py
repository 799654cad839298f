"""The topology a part built from a cloud should have: how many closed shells, how many handles.

A thick-layer part is a stack of slabs, and the stack can part where the
cloud does not (a section lost on a plane, two pieces that end a hair apart)
or close a ring the cloud leaves open: both give a part whose volume and
deviation look right. What the cloud itself says is read here from its own
connectivity, on the slabs' planes, with nothing from the CAD kernel:

* :func:`cloud_topology`: the *Reeb-like graph of the cloud over the
  slabs*. Its nodes are the connected pieces of the points of each slab
  (a point's ``k`` nearest neighbours within ``radius`` link it); its edges
  join pieces of neighbouring slabs that some such link joins. Its
  connected components are the surface's (each closed surface bounds one
  shell of the part: a body, or a sealed void inside one), and its cycles
  ``b1 = E - V + C`` count the handles the slabs see (a torus on its side:
  one cap, two bars, one cap; a torus lying flat: two walls per slab, joined
  at the top and bottom). It cannot see a handle thinner than a slab.
* :func:`contour_topology`: the same graph of the plane contours (nodes:
  outer contours per plane; edges: overlapping outer contours of
  neighbouring planes), with holes that run through the part (open at both
  ends) counted as handles. Where it has more components than the cloud's
  graph, the contours lost a connection the cloud has (the slicer found no
  section, or only part of it, on a plane).

Every edge set of contours that split or merge within one slab (``m``
below, ``n`` above, ``m + n > 2``) is counted through one hub node, as the
builder makes it (the pieces meet at one height): ``m x n`` overlaps would
count ``(m - 1)(n - 1)`` cycles that no solid has.

Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .geometry import point_in_polygon

#: Neighbours per point that may link it to another (within the radius) in the cloud's graph.
CLOUD_NEIGHBOURS = 16
#: A piece of the cloud holding fewer points than this share of the cloud (and fewer than
#: ``MIN_PIECE_POINTS``) is noise, not a surface: it is left out of the graph.
MIN_SHARE = 0.002
MIN_PIECE_POINTS = 20
#: Samples per contour for the overlap tests of :func:`contour_topology`.
CONTOUR_SAMPLES = 128


@dataclass(frozen=True)
class Topology:
    """Components and cycles of a Reeb-like graph (see the module's docstring).

    Attributes
    ----------
    components : int
        Connected surfaces (cloud) or pieces (contours): the part's expected closed shells.
    handles : int
        ``b1 = E - V + C`` of the graph, plus, for contours, the holes open at both ends.
    nodes, edges : int
    """

    components: int
    handles: int
    nodes: int
    edges: int


def _graph(n: int, a: np.ndarray, b: np.ndarray) -> tuple[int, np.ndarray]:
    g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)


def cloud_topology(points: np.ndarray, planes: np.ndarray, radius: float,
                   neighbours: int = CLOUD_NEIGHBOURS, tree: cKDTree | None = None) -> Topology:
    """The Reeb-like graph of a cloud over the slabs between ``planes``.

    Parameters
    ----------
    points : (n, 3) float64, mm
        The cloud, build frame (z up). Points beyond the first or last plane are left out.
    planes : (m + 1,) float64, mm
        Increasing plane heights; slab ``i`` holds the points with ``planes[i] <= z < planes[i + 1]``.
    radius : float, mm
        Two points closer than this can be linked (the slicer's separation: farther apart, its
        votes make different contours).
    neighbours : int
        How many nearest neighbours of a point are looked at.
    tree : cKDTree of ``points``, optional
    """
    p = np.asarray(points, float)
    zs = np.asarray(planes, float)
    tree = tree if tree is not None else cKDTree(p)
    k = min(neighbours + 1, len(p))
    d, j = tree.query(p, k=k, distance_upper_bound=radius)
    d, j = d.reshape(len(p), -1), j.reshape(len(p), -1)
    i = np.broadcast_to(np.arange(len(p))[:, None], j.shape)
    ok = np.isfinite(d) & (j != i)
    a, b = i[ok], j[ok]
    slab = np.clip(np.searchsorted(zs, p[:, 2], side="right") - 1, 0, len(zs) - 2)
    inside = (p[:, 2] >= zs[0]) & (p[:, 2] <= zs[-1])
    keep = inside[a] & inside[b]
    a, b = a[keep], b[keep]
    same = slab[a] == slab[b]
    # nodes: the pieces of each slab's points (links within the slab only)
    _, piece = _graph(len(p), a[same], b[same])
    size = np.bincount(piece[inside], minlength=piece.max() + 1)
    small = max(MIN_PIECE_POINTS, MIN_SHARE * int(inside.sum()))
    big = size >= min(small, size.max(initial=0))
    # edges: pieces of neighbouring slabs that a link joins (a link that skips a slab thinner than
    # the radius would close a cycle around the pieces of the slab between)
    cross = np.abs(slab[a] - slab[b]) == 1
    pa, pb = piece[a[cross]], piece[b[cross]]
    pair = big[pa] & big[pb]
    e = np.unique(np.sort(np.stack([pa[pair], pb[pair]], axis=1), axis=1), axis=0) \
        if pair.any() else np.zeros((0, 2), int)
    nodes = np.flatnonzero(big)
    index = np.full(len(big), -1)
    index[nodes] = np.arange(len(nodes))
    ncomp, _ = _graph(len(nodes), index[e[:, 0]], index[e[:, 1]])
    return Topology(int(ncomp), int(len(e) - len(nodes) + ncomp), int(len(nodes)), int(len(e)))


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two closed polygons (k, 2) enclose overlapping regions (a vertex of one inside the
    other, or crossing edges)."""
    lo, hi = np.maximum(a.min(0), b.min(0)), np.minimum(a.max(0), b.max(0))
    if np.any(lo > hi):
        return False
    if point_in_polygon(a, b).any() or point_in_polygon(b, a).any():
        return True
    p, q = a, np.roll(a, -1, axis=0)
    r, s = b, np.roll(b, -1, axis=0)

    def orient(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1])
                       - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))

    P, Q, R, S = p[:, None], q[:, None], r[None], s[None]
    return bool(((orient(P, Q, R) * orient(P, Q, S) < 0) & (orient(R, S, P) * orient(R, S, Q) < 0)).any())


def contour_topology(planes: list[list], samples: int = CONTOUR_SAMPLES) -> Topology:
    """The Reeb-like graph of the closed contours on consecutive planes (see the module's docstring).

    Parameters
    ----------
    planes : list of list of Contour
        Each plane's contours, bottom to top (open contours are left out: no slab is built on one).
    """
    return polygon_topology([[(c.sample(samples), bool(c.hole)) for c in cs if c.closed] for cs in planes])


def polygon_topology(polys: list[list[tuple[np.ndarray, bool]]]) -> Topology:
    """:func:`contour_topology` of closed polygons: per plane, bottom to top, ``(points (k, 2) mm,
    hole)`` of each contour."""
    total = {}
    for hole in (False, True):
        ids = [[k for k, (_, h) in enumerate(ps) if h == hole] for ps in polys]
        node = {}
        for i, ks in enumerate(ids):
            for k in ks:
                node[(i, k)] = len(node)
        edges, n = [], len(node)
        for i in range(len(polys) - 1):
            link = [(a, b) for a in ids[i] for b in ids[i + 1] if _overlap(polys[i][a][0], polys[i + 1][b][0])]
            if not link:
                continue
            lo = np.array([node[(i, a)] for a, _ in link])
            up = np.array([node[(i + 1, b)] for _, b in link])
            # one hub per split or merge of the slab (see the module's docstring)
            nn, lab = _graph(len(node), lo, up)
            groups: dict[int, list[tuple[int, int]]] = {}
            for x, y in zip(lo, up):
                groups.setdefault(int(lab[x]), []).append((int(x), int(y)))
            for grp in groups.values():
                below = {x for x, _ in grp}
                above = {y for _, y in grp}
                if len(below) + len(above) <= 2:
                    edges += grp
                else:
                    edges += [(x, n) for x in below] + [(n, y) for y in above]
                    n += 1
        e = np.array(edges, int).reshape(-1, 2)
        ncomp, lab = _graph(n, e[:, 0], e[:, 1])
        b1 = len(e) - n + ncomp
        if hole:
            # a hole open at both ends (nothing of the part over its ends) runs through the part
            ends = np.zeros(ncomp, int)
            for (i, k), v in node.items():
                for j in (i - 1, i + 1):
                    near = [m for m in range(len(polys[j])) if _overlap(polys[i][k][0], polys[j][m][0])] \
                        if 0 <= j < len(polys) else []
                    if not near:  # nothing of the part beyond this end: the hole opens there
                        ends[lab[v]] += 1
            b1 += int(sum(max(int(x) - 1, 0) for x in ends))
            total["holes"] = b1
        else:
            total["outer"] = (int(ncomp), b1, n, len(e))
    ncomp, b1, n, m = total["outer"]
    return Topology(ncomp, b1 + total["holes"], n, m)
