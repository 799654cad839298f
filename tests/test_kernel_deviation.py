"""Point-to-mesh distances (planning.deviation): exact against brute force, and the report's binning."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from thicklayer.planning.deviation import (
    deviation_report,
    point_mesh_distance,
    point_triangle_sq,
    split_long,
)


def brute_force(points, v, f):
    """Distance from every point to every triangle, the smallest kept (small meshes only)."""
    t = v[f]
    n, m = len(points), len(t)
    p = np.repeat(points, m, axis=0)
    tt = np.tile(t, (n, 1, 1))
    return np.sqrt(point_triangle_sq(p, tt[:, 0], tt[:, 1], tt[:, 2]).reshape(n, m).min(axis=1))


def test_point_triangle_regions():
    """The seven Voronoi regions of one triangle, each with its distance by hand."""
    a, b, c = np.array([0.0, 0, 0]), np.array([4.0, 0, 0]), np.array([0.0, 3, 0])
    p = np.array([[1, 1, 2], [-1, -1, 0], [5, -1, 0], [-1, 4, 0], [2, -2, 1], [-2, 1, 0], [4, 3, 0]], float)
    want = [2.0, np.sqrt(2), np.sqrt(2), np.sqrt(2), np.sqrt(5), 2.0, 12 / 5]
    n = len(p)
    got = np.sqrt(point_triangle_sq(p, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1))))
    assert got == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize("shape", ["sphere", "long box"])
def test_distances_equal_brute_force(shape):
    """Points inside, on and far outside; the long box has triangles 40 times longer than wide
    (split before the centroid search). Exact to rounding: the same triangles are measured."""
    if shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    else:
        mesh = trimesh.creation.box(extents=(80.0, 2.0, 2.0))
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    rng = np.random.default_rng(7)
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    scale = np.array([20.0, 20.0, 20.0]) if shape == "sphere" else np.array([40.0, 1.0, 1.0])
    r = np.where(rng.uniform(size=(400, 1)) < 0.3, rng.uniform(0.97, 1.03, (400, 1)), rng.uniform(0, 3, (400, 1)))
    pts = dirs * scale * r
    d = point_mesh_distance(pts, v, f, k=4)
    assert np.abs(d - brute_force(pts, v, f)).max() <= 1e-9
    assert (d > 1.0).sum() > 100 and (d < 0.5).sum() > 20  # far and near points both tested


def test_sphere_distances_are_the_radial_offsets():
    """Points at R + e from a fine sphere mesh (R 30 mm): |distance - |e|| within the mesh's sag."""
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=30.0)
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).max()
    sag = edge ** 2 / (8 * 30.0) * 2  # chord sag of the longest edge, twice for the triangle's middle
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    e = rng.uniform(-5.0, 5.0, size=3000)
    d = point_mesh_distance(dirs * (30.0 + e)[:, None], v, f)
    assert np.abs(d - np.abs(e)).max() <= sag + 1e-9
    assert sag < 0.05


def test_split_long_keeps_the_surface():
    rng = np.random.default_rng(3)
    tri = rng.uniform(-10, 10, size=(50, 3, 3))
    out = split_long(tri, 1.5)
    area = lambda t: 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)  # noqa: E731
    assert area(out).sum() == pytest.approx(area(tri).sum(), rel=1e-12)
    edges = np.linalg.norm(np.roll(out, -1, axis=1) - out, axis=2)
    assert edges.max() <= 1.5 and len(out) > 50


def test_report_bins_points_by_slab():
    """A box 0..30 in z as three slabs: points are binned by their z, those on a plane go to the
    slab above it (the last plane to the last slab), those outside are counted apart."""
    mesh = trimesh.creation.box(extents=(10.0, 10.0, 30.0))
    v = np.asarray(mesh.vertices, float) + [0, 0, 15.0]
    f = np.asarray(mesh.faces, np.int64)
    z = np.array([-1.0, 0.0, 5.0, 10.0, 15.0, 20.0, 29.0, 30.0, 31.0])
    pts = np.column_stack([np.full(len(z), 6.0), np.zeros(len(z)), z])  # 1 mm outside the x = 5 wall
    rep = deviation_report(pts, v, f, np.array([0.0, 10.0, 20.0, 30.0]), ["a", "b", "c"], 3000.0)
    assert [s["count"] for s in rep.per_slab] == [2, 2, 3]
    assert rep.overall["count"] == 9 and rep.overall["outside_planes"] == 2
    assert rep.per_slab[1]["max"] == pytest.approx(1.0, abs=1e-12)
    assert rep.overall["max"] == pytest.approx(np.sqrt(2.0), abs=1e-12)  # (6, 0, 31): the top edge
