"""``--axis auto``: the build direction that needs the fewest slabs (thicklayer.planning.orientation).

Boxes and cylinders in random orientations, whose best direction is known: a box is fewest slabs along
its shortest edge (its sides then lie along the direction, its two big faces on the end planes), a
cylinder along its axis (its side is straight along it). The estimate's curvature is checked against a
sphere's exact sag.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from thicklayer.core.analytic import Cylinder, Sphere
from thicklayer.errors import InputError
from thicklayer.planning.orientation import allowed_thickness, rank_axes, read_surface


def box(dims, n: int = 4000, seed: int = 0) -> np.ndarray:
    """Area-uniform points on the surface of a box centred at the origin, edges along x, y, z."""
    rng = np.random.default_rng(seed)
    a, b, c = dims
    areas = np.array([b * c, b * c, a * c, a * c, a * b, a * b])
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * dims
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * np.asarray(dims)[axis]
    return p


def angle_deg(u, v) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(u, v))))))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_box_in_any_orientation_is_built_along_its_shortest_edge(seed):
    rng = np.random.default_rng(seed)
    dims = np.sort(rng.uniform(15, 120, 3))[::-1]  # longest first
    rot = Rotation.random(random_state=seed).as_matrix()
    pts = box(dims, seed=seed) @ rot.T
    surface = read_surface(pts)
    ranking = rank_axes(pts, tolerance=0.5, surface=surface)
    short = rot[:, 2]  # the shortest edge's direction
    assert angle_deg(ranking[0].direction, short) < 2.0, ranking[0]
    # at least as good as the best of the six directions along the box's edges
    six = rank_axes(pts, tolerance=0.5, surface=surface, candidates=[s * rot[:, k] for k in range(3) for s in (1, -1)])
    assert ranking[0].slabs <= six[0].slabs
    assert ranking[0].slabs == math.ceil((dims[2] - 1e-6) / 50.0)  # its height in the thickest slabs
    assert ranking[0].flat_share == 0.0  # its flat faces lie on the end planes
    # along the longest edge: its height over 50 mm slabs at the least
    long_dir = rank_axes(pts, tolerance=0.5, surface=surface, candidates=[rot[:, 0]])[0]
    assert long_dir.slabs >= math.ceil(dims[0] / 50.0)


@pytest.mark.parametrize("seed", [4, 5])
def test_cylinder_is_built_along_its_axis_with_a_tolerance_and_with_a_layer_height(seed):
    rng = np.random.default_rng(seed)
    R, h = rng.uniform(15, 40), rng.uniform(90, 160)
    rot = Rotation.random(random_state=seed).as_matrix()
    pts = Cylinder(R, h).sample(4000, seed=seed) @ rot.T  # open tube, axis z before the rotation
    surface = read_surface(pts)
    axis = rot[:, 2]
    by_count = rank_axes(pts, tolerance=0.3, surface=surface)
    assert angle_deg(by_count[0].direction, axis) < 3.0, by_count[0]
    across = rank_axes(pts, tolerance=0.3, surface=surface, candidates=[rot[:, 0]])[0]
    assert by_count[0].slabs == math.ceil(h / 50.0) < across.slabs
    by_deviation = rank_axes(pts, layer_height=10.0, surface=surface)
    assert angle_deg(by_deviation[0].direction, axis) < 3.0, by_deviation[0]
    across_10 = rank_axes(pts, layer_height=10.0, surface=surface, candidates=[rot[:, 0]])[0]
    assert by_deviation[0].deviation < 0.05 and across_10.deviation > 0.5  # the side is straight along the axis


def test_allowed_thickness_follows_the_exact_sag_of_a_sphere():
    """A chord between planes h apart on a sphere of radius R, at a point whose normal is theta from the
    axis: sag R - sqrt(R^2 - (h / 2 sin theta)^2) ~ h^2 / (8 R sin^2 theta), so the allowed h is
    sin(theta) sqrt(8 t R)."""
    R, t = 60.0, 0.3
    pts = Sphere(R).sample(6000, seed=3)
    surface = read_surface(pts)
    d = np.array([0.0, 0.0, 1.0])
    h = allowed_thickness(surface, d, t, "slanted")
    sin = np.sqrt(1 - (surface.normals @ d) ** 2)
    band = (sin > 0.3) & (sin < 0.95)
    want = sin[band] * math.sqrt(8 * t * R)
    assert np.median(np.abs(h[band] / want - 1)) < 0.05
    vertical = allowed_thickness(surface, d, t, "vertical")  # the staircase: 2 t / |cos theta|
    cos = np.abs(surface.normals @ d)
    assert np.allclose(vertical[cos > 0.2], 2 * t / cos[cos > 0.2])


def test_bad_arguments_are_refused():
    pts = box((50.0, 40.0, 30.0), n=500)
    with pytest.raises(InputError, match="sides must be"):
        rank_axes(pts, tolerance=0.5, sides="wavy")
    with pytest.raises(InputError, match="tolerance must be a positive"):
        rank_axes(pts, tolerance=-1.0)
    with pytest.raises(InputError, match="give a tolerance, a layer height or a number of layers"):
        rank_axes(pts)
    with pytest.raises(InputError, match="points must be"):
        rank_axes(np.zeros((5, 3)), tolerance=0.5)


def test_axis_auto_on_the_command_line_prints_the_choice_and_builds_along_it(capsys, tmp_path):
    """slice --axis auto on a tilted tube: the printed choice is its axis, and the contours' frame turns
    that axis onto +z."""
    import json

    from test_cli import run

    rot = Rotation.from_euler("xyz", [30, 50, 10], degrees=True).as_matrix()
    src = tmp_path / "tube.xyz"
    np.savetxt(src, Cylinder(30.0, 120.0).sample(3000, seed=1) @ rot.T, fmt="%.6f")
    rc, out, err = run(capsys, "slice", src, "--axis", "auto", "--layer-height", "10", "-o", tmp_path / "c.json")
    assert rc == 0, err
    assert "--axis auto: " in out and "best first" in out
    doc = json.loads((tmp_path / "c.json").read_text())
    r = np.asarray(doc["frame"]["rotation"], float)
    assert angle_deg(r @ rot[:, 2], [0, 0, 1]) < 3.0


def l_bracket(length: float = 40.0, n: int = 5000, seed: int = 0) -> np.ndarray:
    """Points on an L-bracket: the L profile (legs 60 and 50 mm, 8 mm thick) in x, y, extruded along z."""
    rng = np.random.default_rng(seed)
    poly = np.array([(0, 0), (60, 0), (60, 8), (8, 8), (8, 50), (0, 50)], float)
    edges = np.roll(poly, -1, axis=0) - poly
    lens = np.linalg.norm(edges, axis=1)
    area = 60 * 8 + 8 * 42
    side = int(n * lens.sum() * length / (lens.sum() * length + 2 * area))
    e = rng.choice(len(poly), side, p=lens / lens.sum())
    xy = poly[e] + rng.uniform(0, 1, side)[:, None] * edges[e]
    sides = np.column_stack([xy, rng.uniform(0, length, side)])
    cap = rng.uniform(0, 1, (4 * (n - side), 2)) * [60, 50]
    cap = cap[(cap[:, 1] <= 8) | (cap[:, 0] <= 8)][: n - side]
    caps = np.column_stack([cap, np.where(np.arange(len(cap)) % 2 == 0, 0.0, length)])
    return np.vstack([sides, caps])


@pytest.mark.parametrize("seed", [6, 7])
def test_l_bracket_is_built_along_its_extrusion_and_its_inner_faces_count_against_the_others(seed):
    rot = Rotation.random(random_state=seed).as_matrix()
    pts = l_bracket(seed=seed) @ rot.T
    surface = read_surface(pts)
    ranking = rank_axes(pts, tolerance=0.5, surface=surface)
    assert angle_deg(ranking[0].direction, rot[:, 2]) < 2.0, ranking[0]
    assert ranking[0].slabs == 1 and ranking[0].flat_share == 0.0
    for k in (0, 1):  # across a leg: the inner face of the other leg lies between the end planes
        other = rank_axes(pts, tolerance=0.5, surface=surface, candidates=[rot[:, k]])[0]
        assert other.flat_share > 0.03 and other.slabs > ranking[0].slabs, other
