"""Built parts keep their contours' corners (issue 14): vertical sides are extrusions of the
contours' own splines; slanted sides between sections whose corners pair up are built in one
cornered space (planning.sections.cornered_rows), each corner running to its match."""

from __future__ import annotations

import numpy as np
import pytest
from test_core_corners import PROFILES, _prism, profile

from thicklayer.core.corners import fit_cornered
from thicklayer.core.types import Layer


def _rotation(ang):
    return np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])


def _centroid(poly):
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = 0.5 * cr.sum()
    return np.array([((x + xn) * cr).sum(), ((y + yn) * cr).sum()]) / (6 * a), abs(a)


def _contour(poly, spacing=0.1):
    """The cornered contour of the polygon (its corners at the vertices), as the slicer fits one."""
    pts, frac, cf, _ = profile(poly, [0] * len(poly), spacing)
    length = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1).sum()
    return fit_cornered(pts, frac, cf, n_poles=int(length / 2))


@pytest.mark.parametrize("seed", [2, 4])
def test_prism_from_its_cloud_with_vertical_sides(seed):
    """An L profile extruded along the build axis (random size 30-120 mm, rotation, height),
    sampled, sliced and built with vertical sides: the cloud (on the true solid) within 0.05 mm
    of the part, the volume within 0.1 % of the exact prism's. (Refitted into the uniform
    periodic space, the corners were rounded: 0.08 and 0.06 mm off here; now 0.0001.)"""
    from thicklayer.build import build_part

    pts, poly, area, height = _prism("L", seed)
    part = build_part(pts, layers=2, sides="vertical")
    exact = area * height
    assert abs(part.volume - exact) < 1e-3 * exact
    assert part.deviation(pts).overall["max"] < 0.05


class ExactFrustum:
    """A slicer (``slice_at``, ``cloud``) of the exact frustum of a cornered profile: at height z
    in [0, h] the polygon scaled by ``1 + (f - 1) z / h`` about its centroid (f = 1: a prism),
    fitted as the slicer fits a cornered contour; the cloud is the solid's vertices and edges."""

    def __init__(self, bottom, f, h):
        self.bottom, self.f, self.h = np.asarray(bottom, float), float(f), float(h)
        self.c, self.a0 = _centroid(self.bottom)
        self.top = self.at(h)
        pts = _edge_points(self.bottom, self.top, h)
        self.cloud = type("Pts", (), {"points": pts})()
        self.volume = h / 3 * (self.a0 + f * f * self.a0 + f * self.a0)

    def at(self, z):
        return self.c + (1 + (self.f - 1) * z / self.h) * (self.bottom - self.c)

    def slice_at(self, zs):
        return [Layer(k, float(z), [_contour(self.at(z))] if -1e-9 <= z <= self.h + 1e-9 else [])
                for k, z in enumerate(zs)]


@pytest.mark.parametrize("seed", [0, 1])
def test_star_prism_with_vertical_sides(seed):
    """A star prism (ten 45 to 130 degree corners; random size, rotation, height) from exact
    cornered sections, built with vertical sides: the true faces and edges within 0.01 mm of the
    part (the sections are the profile's to 0.001 mm; refitted into the uniform space they were
    0.1 to 0.2 mm off at the tips), its volume within 0.1 %."""
    from thicklayer.build import build_part

    rng = np.random.default_rng(600 + seed)
    poly = PROFILES["star"] * rng.uniform(30, 120) @ _rotation(rng.uniform(0, 2 * np.pi)).T
    solid = ExactFrustum(poly, 1.0, rng.uniform(10, 30))
    part = build_part(solid, layers=2, sides="vertical")
    assert abs(part.volume - solid.volume) < 1e-3 * solid.volume
    truth = np.vstack([_truth_points(solid.bottom, solid.top, solid.h, rng), solid.cloud.points])
    assert part.deviation(truth).overall["max"] < 0.01


def _tapered(name, seed):
    """A frustum of a cornered profile: the polygon at z 0, the same scaled about its centroid at
    z h (random size, rotation, scale 0.6 to 0.9, height 8 to 25 mm). Returns the two polygons,
    the height and the exact volume."""
    rng = np.random.default_rng(500 + seed)
    size = rng.uniform(30, 120)
    poly = PROFILES[name] * size @ _rotation(rng.uniform(0, 2 * np.pi)).T + rng.uniform(-30, 30, 2)
    f = rng.uniform(0.6, 0.9)
    h = rng.uniform(8, 25)
    c, a0 = _centroid(poly)
    top = c + f * (poly - c)
    a1 = f * f * a0
    return poly, top, h, h / 3 * (a0 + a1 + np.sqrt(a0 * a1))


def _truth_points(bottom, top, h, rng, n=20000):
    """Points on the frustum's slanted faces (bilinear between matching edges: planar trapezoids)."""
    k = len(bottom)
    e = rng.integers(0, k, n)
    s, t = rng.uniform(size=(2, n))
    b = bottom[e] + s[:, None] * (bottom[(e + 1) % k] - bottom[e])
    u = top[e] + s[:, None] * (top[(e + 1) % k] - top[e])
    return np.c_[b + t[:, None] * (u - b), t * h]


def _edge_points(bottom, top, h, per_edge=11):
    """Points along the frustum's lateral edges (bottom vertex to top vertex), ends included."""
    t = np.linspace(0, 1, per_edge)
    return np.vstack([np.c_[b + t[:, None] * (u - b), t * h] for b, u in zip(bottom, top)])


@pytest.mark.parametrize("name,seed,sides", [("L", 0, "slanted"), ("L", 1, "slanted"), ("star", 0, "slanted"),
                                             ("L", 3, "curved"), ("star", 1, "curved")])
def test_tapered_prism_keeps_sharp_edges(name, seed, sides):
    """Slanted (ruled) or curved sides through cornered sections of a frustum (the profile scaled
    between its planes): each corner runs to the matching one, so the part's lateral edges are
    the frustum's: every point of them within 0.01 mm of the part (the sections are the
    profile's to 0.001 mm), points of its faces likewise, the volume within 0.1 %. (Refitted
    into the uniform space the edges were 0.06 to 0.25 mm off here; now 0.0003.)"""
    from thicklayer.build import build_part

    bottom, top, h, _ = _tapered(name, seed)
    solid = ExactFrustum(bottom, _centroid(top)[1] ** 0.5 / _centroid(bottom)[1] ** 0.5, h)
    part = build_part(solid, layers=2, sides=sides)
    assert abs(part.volume - solid.volume) < 1e-3 * solid.volume
    rng = np.random.default_rng(seed)
    assert part.deviation(_truth_points(solid.bottom, solid.top, h, rng)).overall["max"] < 0.01
    assert part.deviation(solid.cloud.points).overall["max"] < 0.01


def test_cornered_rows_put_matched_corners_on_one_parameter():
    """The common space: one knot vector, a knot of multiplicity 3 at every corner, and each
    section passing through its own corner there (matched by position, whatever the seams)."""
    from thicklayer.planning.sections import Section, cornered_rows

    bottom, top, h, _ = _tapered("L", 3)
    lo = _contour(bottom)
    # the upper contour's seam at another corner: the match is by position, not by seam
    up = _contour(np.roll(top, 2, axis=0))
    secs = [Section.from_contour(lo, 0.0, 64), Section.from_contour(up, h, 64)]
    knots, rows, err = cornered_rows(secs, 0.01, 512)
    assert err < 0.01
    vals, mult = np.unique(knots, return_counts=True)
    corners = vals[(mult >= 3)]
    assert len(corners) == len(bottom) + 1  # the seam at both ends of the domain
    from thicklayer.planning.patches import knotted_curve
    for c, row in ((lo, rows[0]), (up, rows[1])):  # through the contours' own corners, exactly
        got = knotted_curve(row, knots).evaluate(corners[:-1])
        own = c.evaluate(c.corner_params())
        assert np.linalg.norm(got[:, None] - own[None], axis=2).min(axis=1).max() < 1e-9
    # matched: the same parameter is the same vertex index at both heights
    g0 = knotted_curve(rows[0], knots).evaluate(corners[:-1])
    g1 = knotted_curve(rows[1], knots).evaluate(corners[:-1])
    i0 = np.linalg.norm(g0[:, None] - bottom[None], axis=2).argmin(axis=1)
    i1 = np.linalg.norm(g1[:, None] - top[None], axis=2).argmin(axis=1)
    assert np.array_equal(i0, i1)


def test_corners_that_do_not_pair_keep_the_uniform_space():
    """An L below a rectangle (6 corners against 4): no cornered space, the side is built as
    before (refitted into the uniform periodic space) and closes."""
    from thicklayer.build import build_part
    from thicklayer.planning.sections import Section, cornered_rows

    ell = PROFILES["L"] * 60 @ _rotation(0.3).T
    rect = np.array([[5, 5], [50, 5], [50, 35], [5, 35]], float) @ _rotation(0.3).T
    a, b = _contour(ell), _contour(rect)
    assert cornered_rows([Section.from_contour(a, 0.0, 64), Section.from_contour(b, 10.0, 64)], 0.05, 256) is None
    part = build_part([Layer(0, 0.0, [a]), Layer(1, 10.0, [b])], sides="slanted")
    assert part.volume > 0 and len(part.slabs) == 1


@pytest.mark.parametrize("name,seed", [("L", 5), ("star", 5)])
def test_prism_from_plane_contours_with_vertical_sides(name, seed):
    """Contours given at the two planes only (no slicer): the vertical prism of the section half-way
    between them, here the same cornered profile on both: its faces and edges within 0.01 mm of
    the part, the volume within 0.1 %. (The mean of the uniform refits rounded the corners.)"""
    from thicklayer.build import build_part

    rng = np.random.default_rng(700 + seed)
    poly = PROFILES[name] * rng.uniform(30, 120) @ _rotation(rng.uniform(0, 2 * np.pi)).T
    solid = ExactFrustum(poly, 1.0, rng.uniform(10, 30))
    c = _contour(poly)
    part = build_part([Layer(0, 0.0, [c]), Layer(1, solid.h, [c])], sides="vertical")
    assert abs(part.volume - solid.volume) < 1e-3 * solid.volume
    truth = np.vstack([_truth_points(solid.bottom, solid.top, solid.h, rng), solid.cloud.points])
    assert part.deviation(truth).overall["max"] < 0.01


def test_tapered_frame_with_a_cornered_hole():
    """A rectangle with a rectangular hole, scaled by 0.8 from z 0 to 15 mm (slanted sides): the hole
    (clockwise, its section reversed from its contour) keeps its corners too: the outer and inner
    lateral edges within 0.01 mm of the part, the volume within 0.1 % of the frustum's."""
    from dataclasses import replace

    from thicklayer.build import build_part

    rot = _rotation(0.4)
    outer = np.array([[0, 0], [80, 0], [80, 60], [0, 60]], float) @ rot.T
    hole = np.array([[20, 15], [20, 45], [55, 45], [55, 15]], float) @ rot.T  # clockwise
    c = outer.mean(axis=0)

    def layer(k, f, z):
        return Layer(k, z, [_contour(c + f * (outer - c)), replace(_contour(c + f * (hole - c)), hole=True, parent=0)])

    part = build_part([layer(0, 1.0, 0.0), layer(1, 0.8, 15.0)], sides="slanted")
    a0 = 80 * 60 - 35 * 30
    exact = 15.0 / 3 * (a0 + 0.64 * a0 + 0.8 * a0)
    assert abs(part.volume - exact) < 1e-3 * exact
    edges = np.vstack([_edge_points(p, c + 0.8 * (p - c), 15.0) for p in (outer, hole)])
    assert part.deviation(edges).overall["max"] < 0.01


def test_corners_kept_on_the_spans_where_they_pair():
    """Ruled sides through three planes: an L, the L scaled by 0.8, then a rectangle (6 corners
    against 4). The first span's corners pair: its lateral edges (up to just below the middle plane)
    within 0.01 mm of the part; the second span is built in the uniform space; the part closes."""
    from thicklayer.build import build_part

    rot = _rotation(1.1)
    ell = PROFILES["L"] * 70 @ rot.T
    c, a0 = _centroid(ell)
    mid = c + 0.8 * (ell - c)
    rect = c + (np.array([[-20, -15], [20, -15], [20, 15], [-20, 15]], float) @ rot.T)
    part = build_part([Layer(0, 0.0, [_contour(ell)]), Layer(1, 10.0, [_contour(mid)]),
                       Layer(2, 20.0, [_contour(rect)])], sides="slanted")
    assert len(part.slabs) == 2
    t = np.linspace(0, 0.9, 10)
    edges = np.vstack([np.c_[b + t[:, None] * (u - b), 10.0 * t] for b, u in zip(ell, mid)])
    assert part.deviation(edges).overall["max"] < 0.01
    exact0 = 10.0 / 3 * (a0 + 0.64 * a0 + 0.8 * a0)
    assert abs(part.slabs[0].volume - exact0) < 1e-3 * exact0
