"""The slicer on sharp edges and flat faces near a plane, against exact truth (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from thicklayer.core.analytic import Cylinder, Torus, densify, polyline_distance
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import Slicer


def box_surface(lo, hi, n, rng):
    """``n`` area-uniform points on the surface of the axis-aligned box [lo, hi], (n, 3)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    e = hi - lo
    areas = np.array([e[1] * e[2], e[0] * e[2], e[0] * e[1]])
    axis = rng.choice(3, size=n, p=areas / areas.sum())
    p = lo + rng.random((n, 3)) * e
    side = rng.random(n) < 0.5
    p[np.arange(n), axis] = np.where(side, lo[axis], hi[axis])
    return p


def clip_polygon(poly, normal, offset):
    """The part of a convex polygon (k, 2) where ``normal . x <= offset`` (Sutherland-Hodgman)."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        da, db = normal @ a - offset, normal @ b - offset
        if da <= 0:
            out.append(a)
        if da * db < 0:
            out.append(a + (b - a) * da / (da - db))
    return np.array(out)


def box_section(rot, half, z):
    """Exact section at ``z`` of the box ``|x_i| <= half_i`` rotated by ``rot`` (world = rot @ local)."""
    big = 10 * float(np.max(half))
    poly = np.array([[-big, -big], [big, -big], [big, big], [-big, big]], float)
    for i in range(3):
        for sgn in (1.0, -1.0):
            # sgn * (rot^T x)_i <= half_i with x = (q, z)
            row = sgn * rot[:, i]
            poly = clip_polygon(poly, row[:2], half[i] - row[2] * z)
            if len(poly) < 3:
                return None
    return poly


def resample(poly, spacing=0.02):
    """A closed polygon with vertices every ``spacing`` mm (for polyline distances)."""
    P = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], int(np.ceil(s[-1] / spacing)), endpoint=False)
    return np.column_stack([np.interp(u, s, P[:, 0]), np.interp(u, s, P[:, 1])])


def both_ways(contours, truth):
    """(max contour -> truth, max truth -> contour) over closed truth polylines, mm."""
    loops = [(t, True) for t in truth]
    c2t = max(polyline_distance(c.sample(4000), loops)[0].max() for c in contours)
    dense = [densify(c) for c in contours]
    t2c = max(polyline_distance(t, dense)[0].max() for t in truth)
    return c2t, t2c


def polygon_corners_error(contours, corners):
    """Largest distance from a true corner to the nearest contour, mm."""
    dense = [densify(c) for c in contours]
    return float(polyline_distance(np.asarray(corners, float), dense)[0].max())


@pytest.fixture(scope="module")
def tilted_cube():
    rng = np.random.default_rng(3)
    half = np.array([20.0, 20.0, 20.0])
    rot = Rotation.from_euler("xyz", [25.0, -35.0, 10.0], degrees=True).as_matrix()
    pts = box_surface(-half, half, 24_000, rng) @ rot.T
    return pts, rot, half


def test_tilted_cube_sections_keep_to_the_faces(tilted_cube):
    # a cube in a general orientation: every plane cuts it in a convex polygon
    # whose corners lie on the cube's edges (here 5 to 6 sides, corners of
    # 90 to 150 deg)
    pts, rot, half = tilted_cube
    sl = Slicer(cloud_from_array(pts, recenter=False))
    for layer in sl.slice_at([0.0, 10.0], workers=1):
        truth = box_section(rot, half, layer.z)
        assert len(layer.contours) == 1 and layer.contours[0].closed
        c2t, t2c = both_ways(layer.contours, [resample(truth)])
        # spacing 0.7 mm: the corners are rounded by about the B-spline's
        # pole spacing, the faces themselves followed to far below that
        assert c2t < 0.4 and t2c < 0.4, (layer.z, c2t, t2c)


def test_tilted_cube_sections_are_closed(tilted_cube):
    pts, rot, half = tilted_cube
    sl = Slicer(cloud_from_array(pts, recenter=False))
    for layer in sl.slice_at([-20.0, -10.0, 20.0], workers=1):
        assert len(layer.contours) == 1 and layer.contours[0].closed, layer.z


def test_cube_plane_within_a_band_of_its_top_face():
    # planes 0.3 mm below the top face and 0.3 mm above the bottom one (well
    # inside the vote band): one closed square each, no open piece, no tail
    rng = np.random.default_rng(5)
    half = np.array([25.0, 18.0, 12.0])
    pts = box_surface(-half, half, 20_000, rng)
    sl = Slicer(cloud_from_array(pts, recenter=False))
    assert sl.band > 0.3
    sq = resample(np.array([[-25.0, -18.0], [25.0, -18.0], [25.0, 18.0], [-25.0, 18.0]]))
    for layer in sl.slice_at([half[2] - 0.3, -half[2] + 0.3, 0.0], workers=1):
        assert len(layer.contours) == 1, layer.z
        assert layer.contours[0].closed
        c2t, t2c = both_ways(layer.contours, [sq])
        assert c2t < 0.4 and t2c < 0.4, (layer.z, c2t, t2c)


def lbracket_cloud(n, rng, L=60.0, W=30.0, t=8.0, H=40.0):
    """Points on an upright L-bracket: a foot [0, L] x [0, W] x [0, t] under an upright [0, t] x [0, W] x [t, H]."""
    foot = box_surface([0, 0, 0], [L, W, t], n, rng)
    up = box_surface([0, 0, t], [t, W, H], n, rng)
    # the faces the two boxes share are inside the part
    foot = foot[~((np.abs(foot[:, 2] - t) < 1e-9) & (foot[:, 0] < t))]
    up = up[np.abs(up[:, 2] - t) > 1e-9]
    pts = np.vstack([foot, up])
    area_foot = 2 * (L * W + L * t + W * t) - t * W
    area_up = 2 * (t * W + t * (H - t) + W * (H - t)) - t * W
    keep = rng.random(len(pts)) < n / (len(pts) * (area_foot + area_up) / (area_foot + area_up))
    return pts[keep]


def test_lbracket_upright_section():
    rng = np.random.default_rng(8)
    L, W, t, H = 60.0, 30.0, 8.0, 40.0
    pts = lbracket_cloud(12_000, rng, L, W, t, H)
    sl = Slicer(cloud_from_array(pts, recenter=False))
    layer = sl.slice_at([25.0], workers=1)[0]
    assert len(layer.contours) == 1 and layer.contours[0].closed
    c2t, t2c = both_ways(layer.contours, [resample(np.array([[0, 0], [t, 0], [t, W], [0, W]], float))])
    assert c2t < 0.5 and t2c < 0.6, (c2t, t2c)


@pytest.mark.xfail(strict=True, reason="issue 14: planes within one band of the foot's top face: closed now "
                   "(core.implicit), but 0.3 mm under the face the section is 1.3 mm off near the corner: the "
                   "face's surfels bend the votes and the implicit surface alike")
def test_lbracket_planes_near_its_flat_faces():
    # planes 0.3 mm under the foot's top face (the whole footprint) and 0.3 mm
    # over it (the upright alone), both within one band of that face
    rng = np.random.default_rng(8)
    L, W, t, H = 60.0, 30.0, 8.0, 40.0
    pts = lbracket_cloud(12_000, rng, L, W, t, H)
    sl = Slicer(cloud_from_array(pts, recenter=False))
    assert sl.band > 0.3
    truths = {t - 0.3: [[0, 0], [L, 0], [L, W], [0, W]], t + 0.3: [[0, 0], [t, 0], [t, W], [0, W]]}
    for layer in sl.slice_at(sorted(truths), workers=1):
        corners = np.array(truths[min(truths, key=lambda k: abs(k - layer.z))], float)
        assert len(layer.contours) == 1 and layer.contours[0].closed, layer.z
        c2t, t2c = both_ways(layer.contours, [resample(corners)])
        assert c2t < 0.5 and t2c < 0.8, (layer.z, c2t, t2c)


@pytest.mark.xfail(strict=True, reason="issue 14: a plane 0.1 mm inside a flat cap gets one closed circle, but "
                   "0.50 mm inside the true radius: the rim's surfels, fitted across the edge, bend the wall's "
                   "votes, and the implicit surface there follows them")
def test_cylinder_cap_cut_just_below():
    # a capped cylinder cut 0.1 mm below its flat top and above its flat
    # bottom: the circle of the wall, nothing else. The surfels of the rim
    # span wall and cap; blended, their votes pulled the circle 0.5 to 0.86 mm
    # off; fitted on their own side they leave 0.22 and 0.57
    shape = Cylinder(25.0, 40.0, capped=True)
    pts = shape.sample(15_000, seed=4)
    sl = Slicer(cloud_from_array(pts, recenter=False))
    for z, tol in ((19.9, 0.3), (-19.9, 0.7), (0.0, 0.01)):
        layer = sl.slice_at([z], workers=1)[0]
        assert len(layer.contours) == 1 and layer.contours[0].closed, z
        r = np.hypot(*layer.contours[0].sample(2000).T)
        assert np.abs(r - 25.0).max() < tol, (z, np.abs(r - 25.0).max())


def test_torus_at_its_tangent_top():
    # the plane tangent to an upright torus's top touches it along a circle;
    # just below it cuts two thin circles. Never an open piece, and what is
    # there lies on the true section
    shape = Torus(30.0, 10.0)
    pts = shape.sample(20_000, seed=6)
    sl = Slicer(cloud_from_array(pts, recenter=False))
    top, below = sl.slice_at([10.0, 9.0], workers=1)
    assert all(c.closed for c in top.contours)
    for c in top.contours:
        assert np.abs(np.hypot(*c.sample(1000).T) - 30.0).max() < 2.0
    w = np.sqrt(10.0 ** 2 - 9.0 ** 2)
    assert len(below.contours) == 2 and all(c.closed for c in below.contours)
    radii = sorted(float(np.median(np.hypot(*c.sample(500).T))) for c in below.contours)
    assert abs(radii[0] - (30 - w)) < 0.05 and abs(radii[1] - (30 + w)) < 0.05


def test_rotating_the_cloud_rotates_the_contours(tilted_cube):
    # metamorphic: a turn about the build axis and a shift move the contours
    # the same way (to within the slicer's own accuracy on sharp corners)
    pts, _, _ = tilted_cube
    ang = np.radians(37.0)
    Rz = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    shift = np.array([12.5, -7.25, 0.0])
    z = [-8.0, 4.0]
    a = Slicer(cloud_from_array(pts, recenter=False)).slice_at(z, workers=1)
    b = Slicer(cloud_from_array(pts @ Rz.T + shift, recenter=False)).slice_at(z, workers=1)
    for la, lb in zip(a, b):
        assert len(la.contours) == len(lb.contours) == 1
        back = (lb.contours[0].sample(2000) - shift[:2]) @ Rz[:2, :2]
        d = polyline_distance(back, [densify(la.contours[0])])[0]
        assert d.max() < 0.3, d.max()


@pytest.mark.parametrize("seed,check", [(0, False), (1, False), (2, True)])
def test_thin_fin_narrower_than_the_separation(seed, check):
    """A fin 0.9-1.4 mm thick (thinner than the separation's 1.5 mm floor; a rib or a turbine
    blade), turned and tilted at random: each plane through it has one closed contour on its exact
    section, not a 'sliver' dropped (which left the plane empty on the votes alone, as the cluster
    slices, and wherever the implicit check does not take the loop instead)."""
    from thicklayer.core.slicer import SliceParams
    rng = np.random.default_rng(40 + seed)
    width = rng.uniform(0.9, 1.4)
    half = np.array([rng.uniform(8.0, 15.0), width / 2, 6.0])
    rot = Rotation.from_euler("zx", [rng.uniform(0, 360), rng.uniform(-20, 20)], degrees=True).as_matrix()
    pts = box_surface(-half, half, 30_000, rng) @ rot.T
    s = Slicer(cloud_from_array(pts, recenter=False), SliceParams(implicit_check=check))
    assert s.params.separation > width  # the case the old rule got wrong
    for layer in s.slice_at([-3.0, 0.0, 2.5], workers=1):
        truth = box_section(rot, half, layer.z)
        assert [c.closed for c in layer.contours] == [True], f"plane z {layer.z}"
        c2t, t2c = both_ways(layer.contours, [resample(truth)])
        # the fin's 1 mm ends come out rounded (corners that close together are not found):
        # 0.10-0.17 mm off with the implicit check, 0.23-0.35 mm on the votes alone
        limit = 0.25 if check else 0.4
        assert c2t < limit and t2c < limit, (layer.z, c2t, t2c)
