"""The implicit-surface check of the slicer (thicklayer.core.implicit), against exact truth.

CAD solids are made with CadQuery and sampled area-uniformly from a fine
tessellation (within 0.005 mm of the solid); the truth at a plane is OCCT's
section of the same solid. Sizes, turns and seeds are drawn at random per
case, so no rule can hold for one shape only.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from thicklayer.core.implicit import ImplicitSurface, orient, zero_level
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import SliceParams, Slicer

cq = pytest.importorskip("cadquery")


def sample(shape, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` area-uniform points on a tessellation of ``shape`` within 0.005 mm of it."""
    verts, tris = shape.tessellate(0.005, 0.05)
    v = np.array([p.toTuple() for p in verts], float)
    t = np.array(tris, np.int64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(len(t), size=n, p=area / area.sum())
    s, r2 = np.sqrt(rng.random(n)), rng.random(n)
    return (1 - s)[:, None] * a[pick] + (s * (1 - r2))[:, None] * b[pick] + (s * r2)[:, None] * c[pick]


def section(shape, z: float, step: float = 0.02) -> np.ndarray:
    """Points every ``step`` mm along OCCT's section of ``shape`` by the plane z, (m, 2)."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Section
    from OCP.gp import gp_Dir, gp_Pln, gp_Pnt

    sec = BRepAlgoAPI_Section(shape.wrapped, gp_Pln(gp_Pnt(0, 0, float(z)), gp_Dir(0, 0, 1)), False)
    sec.Build()
    pts = []
    for e in cq.Shape.cast(sec.Shape()).Edges():
        ad = BRepAdaptor_Curve(e.wrapped)
        u = np.linspace(ad.FirstParameter(), ad.LastParameter(), max(2, int(math.ceil(2 * e.Length() / step))))
        pts.append(np.array([(q.X(), q.Y()) for q in map(ad.Value, u.tolist())]))
    return np.vstack(pts) if pts else np.zeros((0, 2))


def turned(shape, deg: float, axis=(0, 0, 1)):
    return shape.rotate(cq.Vector(0, 0, 0), cq.Vector(*axis), float(deg))


def both_ways(contours, truth: np.ndarray) -> tuple[float, float]:
    """(max contour -> truth, max truth -> contour), mm."""
    curve = np.vstack([c.sample(max(400, int(c.length() / 0.05))) for c in contours])
    return float(cKDTree(truth).query(curve)[0].max()), float(cKDTree(curve).query(truth)[0].max())


def plate_with_boss(rng):
    L = rng.uniform(30, 80)
    W, t = L * rng.uniform(0.5, 0.9), rng.uniform(4, 9)
    rb, hb = rng.uniform(0.12, 0.22) * W, rng.uniform(8, 20)
    part = cq.Workplane("XY").box(L, W, t).faces(">Z").workplane().circle(rb).extrude(hb).val()
    return turned(part, rng.uniform(0, 360)), t / 2, rb


@pytest.mark.parametrize("seed", [3, 11])
def test_orientation_is_outward_on_a_closed_part(seed):
    """Every surfel's oriented normal points out of the solid: a step along it leaves the part."""
    rng = np.random.default_rng(seed)
    part, _, _ = plate_with_boss(rng)
    part = part.rotate(cq.Vector(0, 0, 0), cq.Vector(*rng.normal(size=3)), float(rng.uniform(0, 180)))
    pts = sample(part, 20_000, rng)
    slicer = Slicer(cloud_from_array(pts), SliceParams())
    surf = slicer.surfels
    signs = orient(surf)
    normals = surf.normals() * signs[:, None]
    probe = rng.choice(len(surf), 300, replace=False)
    out = [part.isInside(cq.Vector(*(surf.points[i] + 0.4 * normals[i])), 1e-6) for i in probe]
    inside = [part.isInside(cq.Vector(*(surf.points[i] - 0.4 * normals[i])), 1e-6) for i in probe]
    # a step of 0.4 mm from a point within 0.4 mm of an edge can land on the other face's
    # side: allow those few
    assert np.mean(out) < 0.03 and np.mean(inside) > 0.97


def test_zero_level_keeps_the_corners_of_a_turned_box():
    """A box turned about z: the zero level at mid height is one closed loop on the square, sharp at its corners."""
    rng = np.random.default_rng(5)
    a, b, h = rng.uniform(20, 60), rng.uniform(20, 60), rng.uniform(15, 30)
    box = turned(cq.Workplane("XY").box(a, b, h).val(), rng.uniform(0, 90))
    pts = sample(box, 40_000, rng)
    slicer = Slicer(cloud_from_array(pts), SliceParams())
    imp = ImplicitSurface.from_surfels(slicer.surfels, slicer.spacing, slicer.noise)
    z = rng.uniform(-h / 4, h / 4)
    from thicklayer.core.implicit import plane_anchors

    anchors = plane_anchors(imp, slicer._participants(z), z)
    cell = slicer.spacing
    loop_pts, near, _, pieces, _ = zero_level(imp, z, anchors, cell, reach=3 * cell)
    big = [(m, closed) for m, closed in pieces if len(m) > 100]
    assert len(big) == 1 and big[0][1], [(len(m), c) for m, c in pieces]
    loop = loop_pts[big[0][0]]
    truth = section(box, z)
    # linear interpolation along the grid edges is exact on a face; in the cells at a
    # corner the kinked field is not linear, which costs a fraction of the cell there
    assert cKDTree(truth).query(loop)[0].max() < max(0.1, 0.5 * cell)
    corners = [v.toTuple()[:2] for v in box.Vertices() if v.toTuple()[2] > 0]
    # each true corner has a zero-level point within a grid cell of it (not cut off by a fillet)
    d = cKDTree(loop).query(np.array(corners))[0]
    assert d.max() < max(0.1, cell), d


@pytest.mark.parametrize("seed", [1, 2, 7])
def test_plane_just_above_a_plate_cuts_only_the_boss(seed):
    """0.1-0.6 mm above a plate's top face, beside a boss that goes on up: the boss's section
    only, none of the plate's outline (the walls' surfels extrapolate it past their edge)."""
    rng = np.random.default_rng(seed)
    part, top, rb = plate_with_boss(rng)
    pts = sample(part, 30_000, rng)
    slicer = Slicer(cloud_from_array(pts), SliceParams())
    z = top + rng.uniform(0.1, 0.6)
    (layer,) = slicer.slice_at([z], workers=1)
    assert len(layer.contours) == 1 and layer.contours[0].closed
    c = layer.contours[0]
    assert abs(c.length() - 2 * math.pi * rb) < 0.01 * 2 * math.pi * rb
    assert max(both_ways(layer.contours, section(part, z))) < 0.3


def box_with_pocket(rng):
    L = rng.uniform(25, 45)
    W, H = L * rng.uniform(0.5, 0.9), rng.uniform(10, 18)
    body = cq.Workplane("XY").box(L, W, H).edges("|Z").fillet(0.1 * W)
    depth = rng.uniform(0.3, 0.6) * H
    body = body.faces(">Z").workplane().center(-0.2 * L, 0).rect(0.3 * L, 0.4 * W).cutBlind(-depth)
    body = body.faces(">Z").workplane().center(0.25 * L, 0).hole(rng.uniform(2, 4))
    return turned(body.val(), rng.uniform(0, 360)), H / 2, depth


@pytest.mark.parametrize("seed", [4, 9])
def test_box_with_a_pocket_near_its_floor_keeps_every_loop(seed):
    """Planes 0.2-1 mm above a pocket's floor (a flat face within one vote band): the outline,
    the pocket and the bore, all closed, every true loop followed within 0.5 mm."""
    rng = np.random.default_rng(seed)
    part, top, depth = box_with_pocket(rng)
    pts = sample(part, 25_000, rng)
    slicer = Slicer(cloud_from_array(pts), SliceParams())
    floor = top - depth
    zs = floor + np.array([rng.uniform(0.2, 0.5), rng.uniform(0.5, 1.0)])
    for layer in slicer.slice_at(zs, workers=1):
        assert all(c.closed for c in layer.contours)
        assert len(layer.contours) == 3, [round(c.length(), 1) for c in layer.contours]
        c_to_t, t_to_c = both_ways(layer.contours, section(part, layer.z))
        assert c_to_t < 0.5 and t_to_c < 0.5, (layer.z, c_to_t, t_to_c)


def tilted_lbracket(seed: int):
    """An L-bracket of random proportions (CadQuery) in a random orientation, centred, and 25,000
    area-uniform points on it."""
    rng = np.random.default_rng(seed)
    L, t = rng.uniform(30, 50), rng.uniform(5, 8)
    W, Hv = L * rng.uniform(0.4, 0.8), L * rng.uniform(0.5, 0.9)
    part = (cq.Workplane("XZ").polyline([(0, 0), (L, 0), (L, t), (t, t), (t, Hv), (0, Hv)]).close()
            .extrude(-W).val())
    rot = Rotation.random(random_state=seed).as_rotvec()
    part = part.rotate(cq.Vector(0, 0, 0), cq.Vector(*rot), float(np.degrees(np.linalg.norm(rot))))
    part = part.translate(-part.Center())
    return part, sample(part, 25_000, rng)


@pytest.mark.parametrize("seed", [6, 13])
def test_tilted_lbracket_sections_are_closed_and_complete(seed):
    """An L-bracket in a random orientation (every face slanted, sharp edges crossing the planes):
    every section closed and following the truth within 1 mm both ways (the smooth cubic fit
    rounds a sharp corner by a fraction of its pole spacing, 1 mm here: issue 14's corner
    knots are what brings that down)."""
    part, pts = tilted_lbracket(seed)
    slicer = Slicer(cloud_from_array(pts), SliceParams())
    bb = part.BoundingBox()
    zs = np.linspace(bb.zmin + 2, bb.zmax - 2, 6)
    for layer in slicer.slice_at(zs, workers=1):
        truth = section(part, layer.z)
        assert layer.contours and all(c.closed for c in layer.contours), layer.z
        c_to_t, t_to_c = both_ways(layer.contours, truth)
        assert c_to_t < 1.0 and t_to_c < 1.0, (layer.z, c_to_t, t_to_c)


@pytest.mark.parametrize("seed", [0, 3, 4])
def test_tilted_lbracket_sections_within_a_band_of_its_ends(seed):
    """The planes within a vote band of the scan's lowest and highest points (the end slabs' own
    sections): there the check takes a trusted zero-level loop (it drops no closed contour, which
    may be the end face's section). The votes alone gave open pieces 1.4-3.8 mm off there."""
    part, pts = tilted_lbracket(seed)
    slicer = Slicer(cloud_from_array(pts, recenter=False), SliceParams())
    lo, hi = float(pts[:, 2].min()), float(pts[:, 2].max())
    zs = [lo + 0.9 * slicer.band, hi - 0.9 * slicer.band]
    for layer in slicer.slice_at(zs, workers=1):
        assert layer.contours and all(c.closed for c in layer.contours), layer.z
        c_to_t, t_to_c = both_ways(layer.contours, section(part, layer.z))
        assert c_to_t < 0.5 and t_to_c < 0.5, (layer.z, c_to_t, t_to_c)


def test_the_check_is_a_checked_switch():
    """implicit_check=False slices on votes alone (no implicit surface is made); a non-bool is refused."""
    from thicklayer.errors import InputError

    rng = np.random.default_rng(1)
    part, top, _ = plate_with_boss(rng)
    pts = sample(part, 20_000, rng)
    off = Slicer(cloud_from_array(pts), SliceParams(implicit_check=False))
    off.slice_at([top + 2.0], workers=1)
    assert "implicit" not in off.timings
    with pytest.raises(InputError, match="implicit_check"):
        SliceParams(implicit_check="yes")
