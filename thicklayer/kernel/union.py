"""Union of the slab meshes into one watertight body (manifold3d), with its checks."""

from __future__ import annotations

import numpy as np
from manifold3d import Error, Manifold, Mesh64, OpType

from ..errors import LoftError


def to_manifold(vertices: np.ndarray, triangles: np.ndarray, where: str) -> Manifold:
    """A Manifold from one closed mesh (double precision); LoftError if it is not a 2-manifold."""
    m = Manifold(Mesh64(vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
                        tri_verts=np.ascontiguousarray(triangles, dtype=np.uint64)))
    if m.status() != Error.NoError:
        raise LoftError(f"{where}: its mesh is not a closed 2-manifold ({m.status().name})",
                        hint="try another mesh tolerance")
    return m


def union(meshes: list[tuple[np.ndarray, np.ndarray]], labels: list[str], rel_tol: float) -> Manifold:
    """Union of closed meshes that touch along shared planes.

    Checks: every input and the result have a clean status, and the result's
    volume equals the sum of the inputs' (the slabs only touch; they never
    overlap) within ``rel_tol``.
    """
    parts = [to_manifold(v, f, lab) for (v, f), lab in zip(meshes, labels)]
    body = Manifold.batch_boolean(parts, OpType.Add) if len(parts) > 1 else parts[0]
    if body.status() != Error.NoError:
        raise LoftError(f"the union of the slabs failed ({body.status().name})",
                        hint="try another layer height or z_start")
    total = sum(p.volume() for p in parts)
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
