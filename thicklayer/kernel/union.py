"""Union of the slab meshes into one watertight body (manifold3d), with its checks.

Stacked slabs touch on their planes, manifold3d's weakest case and its
slowest (tens of milliseconds per pair of touching slabs). Where two slabs'
faces on a shared plane are the same triangles (a chain runs through the
plane: both were tessellated from the same section at the same u, see
:mod:`.mesh`), the union is exact and cheap: those triangle pairs cancel and
the two meshes are glued along the plane's boundary. Blocks of slabs glued
this way are then unioned by manifold3d (splits, merges, vertical steps).
The result is always rebuilt as a ``Manifold`` and checked: status, and
volume equal to the sum of the slabs'.
"""

from __future__ import annotations

import numpy as np
from manifold3d import Error, Manifold, Mesh64, OpType

from ..errors import LoftError

#: Meshes with fewer vertices than this have each triangle's three indices packed in one int64 (21 bits
#: each) when the glue looks for triangles that cancel; larger ones are sorted row by row.
PACKED_INDEX_LIMIT = 1 << 21


def to_manifold(vertices: np.ndarray, triangles: np.ndarray, where: str) -> Manifold:
    """A Manifold from one closed mesh (double precision); LoftError if it is not a 2-manifold."""
    m = Manifold(Mesh64(vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
                        tri_verts=np.ascontiguousarray(triangles, dtype=np.uint64)))
    if m.status() != Error.NoError:
        raise LoftError(f"{where}: its mesh is not a closed 2-manifold ({m.status().name})",
                        hint="try another mesh tolerance")
    return m


def _edge_keys(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges of triangles ``f`` as int64 keys ``i * n + j``, and the keys of their reverses."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)
    n = int(e.max()) + 1 if len(e) else 1
    return e[:, 0] * n + e[:, 1], e[:, 1] * n + e[:, 0]


def check_closed(f: np.ndarray, where: str) -> None:
    """Every directed edge once, and its reverse once: a closed, consistently oriented mesh.

    Sorted, the keys are strictly increasing (no directed edge twice) and
    equal to the sorted keys of the reversed edges (every reverse is an edge,
    and there are as many of one as of the other).
    """
    key, rkey = _edge_keys(f)
    key.sort()
    rkey.sort()
    if len(key) == 0 or (np.diff(key) <= 0).any() or not np.array_equal(key, rkey):
        raise LoftError(f"{where}: the tessellated slab is not a closed oriented surface",
                        hint="try another mesh tolerance")


def mesh_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Enclosed volume of a closed outward mesh, mm^3."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    det = (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1]) + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
           + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))
    return float(det.sum() / 6.0)


def _cap_keys(v: np.ndarray, f: np.ndarray, z: float, up: bool) -> np.ndarray:
    """The mesh's triangles lying on the plane ``z`` and facing up (or down), as a sorted array
    of their corners' (x, y), each triangle's corners in lexicographic order."""
    f = f[(v[:, 2] == z)[f].all(axis=1)]
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    nz = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    t = v[f[(nz > 0) if up else (nz < 0)]][:, :, :2]  # (k, 3, 2)
    order = np.lexsort((t[:, :, 1], t[:, :, 0]), axis=1)
    t = np.take_along_axis(t, order[:, :, None], axis=1).reshape(len(t), 6)
    return t[np.lexsort(t.T[::-1])] if len(t) else t


def _first_of_equal_rows(x: np.ndarray) -> np.ndarray:
    """(n,) int64: for each row of ``x`` (n, d), the index of the first row equal to it (bit for bit)."""
    order = np.lexsort(x.T[::-1])
    xs = x[order]
    start = np.ones(len(x), bool)
    start[1:] = (xs[1:] != xs[:-1]).any(axis=1)
    group = np.cumsum(start) - 1
    first = np.full(int(group[-1]) + 1 if len(x) else 0, len(x), dtype=np.int64)
    np.minimum.at(first, group, order)
    out = np.empty(len(x), np.int64)
    out[order] = first[group]
    return out


def _glue(meshes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate closed meshes, merge equal vertices, drop triangle pairs that cancel.

    Vertices and triangles keep their order (the first of equal vertices
    stays): the meshes' own locality is what manifold3d builds fastest from.
    """
    v = np.vstack([m[0] for m in meshes])
    offs = np.cumsum([0] + [len(m[0]) for m in meshes])
    f = np.vstack([m[1] + o for m, o in zip(meshes, offs[:-1])]).astype(np.int64)
    rep = _first_of_equal_rows(v)
    used = rep == np.arange(len(v))
    new = np.cumsum(used) - 1
    v, f = v[used], new[rep][f]
    # triangles on the same three vertices (one up, one down on a shared plane) cancel
    key = np.sort(f, axis=1)
    if len(v) < PACKED_INDEX_LIMIT:  # three indices in one int64
        key = (key[:, 0] << 42) | (key[:, 1] << 21) | key[:, 2]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        same = ks[1:] == ks[:-1]
    else:
        order = np.lexsort(key.T[::-1])
        ks = key[order]
        same = (ks[1:] == ks[:-1]).all(axis=1)
    dup = np.zeros(len(ks), bool)
    dup[1:] = same
    dup[:-1] |= same
    keep = np.ones(len(f), bool)
    keep[order[dup]] = False
    return v, f[keep]


def union(meshes: list[tuple[np.ndarray, np.ndarray]], labels: list[str], rel_tol: float,
          planes: list[tuple[float, float]] | None = None) -> Manifold:
    """Union of closed meshes (slabs, bottom to top) that touch along shared planes.

    ``planes[k] = (z0, z1)`` of mesh k; consecutive meshes whose faces on the
    plane between them are the same triangles are glued directly, the rest
    unioned by manifold3d. Checks: every input and the result have a clean
    status, and the result's volume equals the sum of the inputs' within
    ``rel_tol`` (the slabs only touch; they never overlap).
    """
    for (_, f), lab in zip(meshes, labels):
        check_closed(f, lab)
    total = sum(mesh_volume(v, f) for v, f in meshes)
    blocks: list[list[int]] = [[0]] if meshes else []
    for k in range(1, len(meshes)):
        clean = False
        if planes is not None and planes[k - 1][1] == planes[k][0]:
            z = planes[k][0]
            top = _cap_keys(*meshes[k - 1], z, up=True)
            bottom = _cap_keys(*meshes[k], z, up=False)
            clean = len(top) > 0 and top.shape == bottom.shape and bool((top == bottom).all())
        if clean:
            blocks[-1].append(k)
        else:
            blocks.append([k])
    bodies = []
    for b in blocks:
        if len(b) == 1:
            bodies.append(to_manifold(*meshes[b[0]], labels[b[0]]))
        else:
            bodies.append(to_manifold(*_glue([meshes[k] for k in b]), f"{labels[b[0]]} to {labels[b[-1]]}"))
    body = Manifold.batch_boolean(bodies, OpType.Add) if len(bodies) > 1 else bodies[0]
    if body.status() != Error.NoError:
        raise LoftError(f"the union of the slabs failed ({body.status().name})",
                        hint="try another layer height or z_start")
    if abs(body.volume() - total) > rel_tol * abs(total) + 1e-6:
        raise LoftError(f"the union of the slabs has volume {body.volume():.9g} mm^3, but the slabs "
                        f"add up to {total:.9g} mm^3 (slabs overlap or a face went missing)",
                        hint="try another layer height or z_start")
    return body


def manifold_arrays(m: Manifold) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64 mm, triangles (k, 3) int64) of a Manifold."""
    mesh = m.to_mesh64()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    return v, f


def mesh_shells(v: np.ndarray, f: np.ndarray) -> list[dict]:
    """The connected closed shells of a watertight mesh, each with its signed volume, genus and box.

    Shells are the connected components of the triangles sharing vertices
    (a 2-manifold mesh, as manifold3d gives, merges its vertices). A shell
    of negative volume faces inward: it is the boundary of a sealed void.
    This does not lean on ``Manifold.decompose()``, which manifold3d 4.0
    changed (it keeps an inner void shell with the shell around it).
    Each item: ``volume`` (mm^3, negative for a void), ``genus`` (from
    V - E + F = 2 - 2g), ``bounds`` ((3,) low corner, (3,) high corner), ``triangles``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(f, dtype=np.int64)
    if len(f) == 0:
        return []
    n = len(v)
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    _, vertex_label = connected_components(graph, directed=False)
    face_label = vertex_label[f[:, 0]]
    shells = []
    for label in np.unique(face_label):
        faces = f[face_label == label]
        used = np.unique(faces)
        edges = len(faces) * 3 // 2
        euler = len(used) - edges + len(faces)
        pts = v[used]
        shells.append({"volume": mesh_volume(v, faces), "genus": int(round((2 - euler) / 2)),
                       "bounds": (pts.min(axis=0), pts.max(axis=0)), "triangles": len(faces)})
    return shells


def body_shells(m: Manifold) -> list[dict]:
    """:func:`mesh_shells` of a Manifold's mesh."""
    return mesh_shells(*manifold_arrays(m))
