"""Tessellation of slab pieces straight from their B-spline sides (numpy + manifold3d's triangulator).

A piece built directly (no boolean) is tessellated here rather than by
BRepMesh: its sides are grids in (u, v) of points evaluated exactly on the
B-spline surfaces, its caps are the planar polygons of the grids' end rows
triangulated by ``manifold3d.triangulate``. The mesh is closed by
construction (caps and sides share their boundary vertices).

Spacing: in u, samples are spread so that every chord sags at most
``tolerance / 2`` below the section curves (curvature-equidistributed,
shared by all slabs of one chain so that two slabs stacked on one plane get
the very same boundary points and cap triangles, the case manifold3d unions
best); in v, rows are added until both the bending of the side in z and the
twist of each grid cell stay below ``tolerance / 2``.
"""

from __future__ import annotations

import numpy as np
from manifold3d import triangulate
from scipy.interpolate import BSpline

from ..errors import LoftError
from ..planning.patches import PieceSpec, SidePatch, SolidSpec, URows
from ..planning.sections import evaluate, periodic_design

MAX_EDGE_MM = 4.0


def _knotted_design(u: np.ndarray, u_knots: np.ndarray):
    """Basis matrix (len(u), m) of the clamped cubic on ``u_knots`` (a cornered row)."""
    t = np.asarray(u_knots, float)
    return BSpline.design_matrix(np.clip(u, t[3], t[-4]), t, 3)


def _row_points(poles: np.ndarray, u: np.ndarray, u_degree: int, u_knots: np.ndarray | None = None) -> np.ndarray:
    if u_knots is not None:
        return np.asarray(_knotted_design(u, u_knots) @ np.asarray(poles, float))
    if u_degree == 1:
        n = len(poles)
        i = np.floor(u).astype(int) % n
        t = (u - np.floor(u))[:, None]
        return poles[i] * (1 - t) + poles[(i + 1) % n] * t
    return evaluate(poles, u)


def u_samples(rows: list[np.ndarray], tolerance: float, u_degree: int = 3,
              max_edge: float = MAX_EDGE_MM, u_knots: np.ndarray | None = None) -> np.ndarray:
    """Parameters in [0, n) (on ``u_knots``: in its domain, without its end) at which to sample
    section curves with these poles.

    Starting from one sample per pole (per knot span: every corner is a sample), every interval
    whose chord is farther than ``tolerance / 2`` from the curve at its middle (on any of the rows)
    or longer than ``max_edge`` mm is halved, until none is.
    """
    n = len(rows[0])
    if u_degree == 1:
        return np.arange(n, dtype=float)
    flat = np.concatenate([np.asarray(r, float) for r in rows], axis=1)  # (n, 2 m)
    if u_knots is None:
        u, period = np.arange(n, dtype=float), float(n)

        def design(x):
            return periodic_design(x, n)
    else:
        t = np.asarray(u_knots, float)
        br = np.unique(t[3:len(t) - 3])
        u, period = br[:-1], float(br[-1] - br[0])

        def design(x):
            return _knotted_design(x, t)
    for _ in range(16):
        nxt = np.append(u[1:], u[0] + period)
        mid = 0.5 * (u + nxt)
        p = (design(u) @ flat).reshape(len(u), -1, 2)
        q = np.roll(p, -1, axis=0)
        c = (design(mid) @ flat).reshape(len(u), -1, 2)
        d = q - p
        length = np.linalg.norm(d, axis=2)
        cross = np.abs(d[..., 0] * (c - p)[..., 1] - d[..., 1] * (c - p)[..., 0])
        dev = cross / np.maximum(length, 1e-300)
        split = ((dev > 0.5 * tolerance) | (length > max_edge)).any(axis=1)
        if not split.any():
            break
        u = np.sort(np.concatenate([u, mid[split]]))
    return u


def v_rows(patch: SidePatch, u: np.ndarray, tolerance: float) -> np.ndarray:
    """Heights of the grid rows of a side: every knot in z (ends included), each span subdivided
    until the bending of the side in z and the twist of the grid cells stay below ``tolerance / 2``."""
    br = np.unique(np.concatenate([[patch.z0, patch.z1], patch.v_knots]))
    br = br[(br >= patch.z0) & (br <= patch.z1)]
    rows = [br[:1]]
    for z0, z1 in zip(br[:-1], br[1:]):
        m = _span_rows(patch, u, z0, z1, tolerance)
        rows.append(np.linspace(z0, z1, m + 1)[1:])
    return np.concatenate(rows)


def _span_rows(patch: SidePatch, u: np.ndarray, z0: float, z1: float, tolerance: float) -> int:
    m = 1
    probe = np.linspace(z0, z1, 9 if patch.v_degree > 1 else 2)
    pts = np.stack([_row_points(patch.row(z), u, patch.u_degree, patch.u_knots) for z in probe])  # (k, nu, 2)
    if patch.v_degree > 1:
        dz = probe[1] - probe[0]
        second = np.abs(pts[2:] - 2 * pts[1:-1] + pts[:-2]).max() / (dz * dz)
        if second > 0:
            m = max(m, int(np.ceil((z1 - z0) / np.sqrt(4.0 * tolerance / second))))
    # twist of a grid cell: the normal part of (P11 - P10) - (P01 - P00), over 4
    a, b = pts[0], pts[-1]
    da = np.roll(a, -1, axis=0) - a
    db = np.roll(b, -1, axis=0) - b
    e_u = np.column_stack([da, np.zeros(len(da))])
    e_v = np.column_stack([b - a, np.full(len(a), z1 - z0)])
    nrm = np.cross(e_u, e_v)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
    twist = np.abs(np.einsum("ij,ij->i", np.column_stack([db - da, np.zeros(len(da))]), nrm)).max() / 4
    m = max(m, int(np.ceil(twist / (0.5 * tolerance))))
    return min(m, 120)


def _grid(patch: SidePatch, u: np.ndarray, tolerance: float):
    zs = v_rows(patch, u, tolerance)
    pts = [np.column_stack([_row_points(patch.row(z), u, patch.u_degree, patch.u_knots), np.full(len(u), z)])
           for z in zs]
    v = np.vstack(pts)
    nu, nv = len(u), len(zs)
    j = np.arange(nu)
    jn = (j + 1) % nu
    tris = []
    for k in range(nv - 1):
        a, b = k * nu + j, k * nu + jn
        c, d = (k + 1) * nu + jn, (k + 1) * nu + j
        tris.append(np.column_stack([a, b, c]))
        tris.append(np.column_stack([a, c, d]))
    return v, np.vstack(tris), nu, nv


def patch_u(patch: SidePatch, tolerance: float) -> np.ndarray:
    """u parameters at which a side is sampled: shared by every patch of its chain."""
    if patch.u_rows is None:
        patch.u_rows = URows([patch.row(patch.z0), patch.row(patch.z1)], patch.u_degree, patch.u_knots)
    rows = patch.u_rows
    if tolerance not in rows.cache:
        rows.cache[tolerance] = u_samples(rows.rows, tolerance, rows.u_degree, u_knots=rows.u_knots)
    return rows.cache[tolerance]


def piece_mesh(piece: PieceSpec, tolerance: float):
    """Closed outward mesh of a piece: (vertices (n, 3) float64 mm, triangles (m, 3) int64)."""
    verts, tris, bottoms, tops, base = [], [], [], [], 0
    for patch in [piece.outer, *piece.holes]:
        v, f, nu, nv = _grid(patch, patch_u(patch, tolerance), tolerance)
        verts.append(v)
        tris.append(f + base)
        bottoms.append(base + np.arange(nu))
        tops.append(base + (nv - 1) * nu + np.arange(nu))
        base += len(v)
    v = np.vstack(verts)
    for rings, top in ((bottoms, False), (tops, True)):
        polys = [v[r, :2] for r in rings]
        t = np.asarray(triangulate(polys), dtype=np.int64)
        if len(t) == 0:
            raise LoftError(f"{piece.label}: the flat cap at z = {v[rings[0][0], 2]:g} mm could not be "
                            "triangulated", hint="the contours of this layer may cross each other")
        idx = np.concatenate(rings)
        t = idx[t]
        tris.append(t if top else t[:, ::-1])
    return v, np.vstack(tris)


def spec_mesh(spec: SolidSpec, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh of one solid of a slab: its piece directly, or the manifold3d union of its
    pieces (which touch only on planes)."""
    from .union import manifold_arrays, to_manifold

    if len(spec.adds) == 1:
        return piece_mesh(spec.adds[0], tolerance)
    from manifold3d import Manifold, OpType

    meshes = [piece_mesh(p, tolerance) for p in spec.adds]
    ms = [to_manifold(v, f, p.label) for (v, f), p in zip(meshes, spec.adds)]
    v, f = manifold_arrays(Manifold.batch_boolean(ms, OpType.Add))
    restored = _restore_caps(v, f, meshes, min(p.z0 for p in spec.adds), max(p.z1 for p in spec.adds))
    return (v, f) if restored is None else (v, restored)


def _on_plane(v: np.ndarray, f: np.ndarray, z: float, up: bool) -> np.ndarray:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    nz = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return (v[f, 2] == z).all(axis=1) & ((nz > 0) if up else (nz < 0))


def _restore_caps(v, f, meshes, z0: float, z1: float):
    """The union's faces on its outer planes, put back as the pieces had them.

    manifold3d re-triangulates coplanar faces; the pieces' own caps on the
    slab's planes are the triangles the neighbouring slabs share, and with them
    back the stack glues without a boolean (:mod:`.union`). None if the
    pieces' cap corners are not all vertices of the union (then the union's
    faces stay).
    """
    from .union import check_closed

    index = {tuple(p): i for i, p in enumerate(v)}
    keep = ~(_on_plane(v, f, z0, False) | _on_plane(v, f, z1, True))
    caps = []
    for pv, pf in meshes:
        for z, up in ((z0, False), (z1, True)):
            t = pf[_on_plane(pv, pf, z, up)]
            try:
                caps.append(np.array([[index[tuple(pv[k])] for k in tri] for tri in t], dtype=np.int64)
                            .reshape(-1, 3))
            except KeyError:
                return None
    out = np.vstack([f[keep]] + caps)
    try:
        check_closed(out, "")
    except LoftError:
        return None
    return out
