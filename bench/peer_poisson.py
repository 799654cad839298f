"""Peer method for the benchmarks: Open3D Screened Poisson reconstruction, then mesh slicing.

The classic RE -> RP route the paper sets out to avoid: estimate normals
(k nearest neighbours, PCA), orient them consistently (Open3D's tangent-plane
MST propagation), reconstruct a triangle mesh by Screened Poisson at octree
depth 9, trim, then cut the mesh with trimesh at the same planes.

Density trimming: Poisson closes every hole with a smooth membrane supported
by few or no points; Open3D reports, per vertex, the density of the samples
that supported it, on a log-like scale (higher = better supported).
Vertices more than ``TRIM_BELOW_MEDIAN`` (1.0) below the median density
are removed. That is a quantile
chosen by the data: 0 % on the closed, evenly sampled synthetic shapes (at
depth 9 their densities span about median -0.8 ... +0.8; a fixed quantile, or
even a 0.5 drop, punches holes all over them and breaks every section into
pieces) and the low tail on the bunny, which is its membrane across the open
base. The fraction trimmed is reported (``trimmed_fraction``).

Usable alone: ``python bench/peer_poisson.py [--n 54000]`` slices a
torus and prints the timings. Needs the ``[bench]`` extra (open3d).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

try:
    from common import mesh_sections, polylines_as_layers
except ImportError:  # imported as bench.peer_poisson
    from bench.common import mesh_sections, polylines_as_layers

DEPTH = 9
NORMAL_KNN = 30
ORIENT_K = 15
TRIM_BELOW_MEDIAN = 1.0


def poisson_mesh(points: np.ndarray, depth: int = DEPTH, normal_knn: int = NORMAL_KNN,
                 orient_k: int = ORIENT_K, trim_below_median: float | None = TRIM_BELOW_MEDIAN):
    """Screened Poisson mesh of ``points`` (n, 3) mm.

    Returns
    -------
    vertices : (v, 3) float64, mm
    faces : (f, 3) int64
    timings : dict of seconds: ``normals``, ``orient``, ``poisson``, ``trim``; and
        ``trimmed_fraction`` of the vertices
    """
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    t = {}
    t0 = time.perf_counter()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(normal_knn))
    t["normals"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pcd.orient_normals_consistent_tangent_plane(orient_k)
    t["orient"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
    t["poisson"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    density = np.asarray(density)
    t["trimmed_fraction"] = 0.0
    if trim_below_median is not None and len(density):
        low = density < np.median(density) - trim_below_median
        mesh.remove_vertices_by_mask(low)
        t["trimmed_fraction"] = float(low.mean())
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.triangles, np.int64)
    t["trim"] = time.perf_counter() - t0
    return v, f, t


def poisson_slice(points: np.ndarray, z_values, **kw):
    """Poisson mesh, then its sections at ``z_values``.

    Returns
    -------
    layers : list of Layer whose contours are :class:`~thicklayer.core.analytic.Polyline`
    timings : dict of seconds (``normals``, ``orient``, ``poisson``, ``trim``, ``slice``, ``total``)
    mesh : (vertices, faces)
    """
    t0 = time.perf_counter()
    v, f, t = poisson_mesh(points, **kw)
    t1 = time.perf_counter()
    layers = polylines_as_layers(z_values, mesh_sections(v, f, z_values))
    t["slice"] = time.perf_counter() - t1
    t["total"] = time.perf_counter() - t0
    return layers, t, (v, f)


def main(argv=None) -> None:
    from common import planes

    from thicklayer.core.analytic import Torus, contour_to_truth

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=54_000)
    ap.add_argument("--layers", type=int, default=100)
    ap.add_argument("--noise", type=float, default=0.0)
    args = ap.parse_args(argv)
    shape = Torus(55.0, 25.0, axis="z")
    z = planes(*shape.z_range(), args.layers)
    layers, t, (v, f) = poisson_slice(shape.sample(args.n, noise=args.noise, seed=1), z)
    s = contour_to_truth(layers, shape)
    print(f"Open3D {os.environ.get('OMP_NUM_THREADS', 'default')} threads; mesh {len(v):,} vertices, {len(f):,} faces")
    print("timings (s): " + ", ".join(f"{k} {x:.2f}" for k, x in t.items()))
    print("contour->truth median {median:.4f} p95 {p95:.4f} max {max:.4f} mm; truth->contour p95 "
          "{truth_to_contour_p95:.4f} mm; missing layers {missing_layers}".format(**s))


if __name__ == "__main__":
    main()
