"""trimesh for the rooms outside the kernel: a mesh object of arrays, and where a plane cuts a mesh."""

from __future__ import annotations

import numpy as np


def trimesh_of(vertices: np.ndarray, triangles: np.ndarray):
    """``trimesh.Trimesh(vertices, triangles, process=False)``: the arrays as given (nothing merged)."""
    import trimesh

    return trimesh.Trimesh(vertices, triangles, process=False)


def plane_section(vertices: np.ndarray, faces: np.ndarray, origin, normal) -> np.ndarray:
    """The segments (k, 2, 3) where the plane through ``origin`` with ``normal`` cuts the mesh (mm)."""
    import trimesh

    mesh = trimesh_of(np.asarray(vertices, float), np.asarray(faces))
    return trimesh.intersections.mesh_plane(mesh, np.asarray(normal, float), np.asarray(origin, float))
