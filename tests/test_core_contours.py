"""Separation, ordering, orientation, nesting and B-spline fitting of votes."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline

from thicklayer.core.bspline import fit_closed_bspline
from thicklayer.core.contours import fit_layer, separate
from thicklayer.core.types import Votes

FIT = dict(separation=3.0, min_feature=3.0, min_weight=3.0, pole_spacing=1.5)


def circle_votes(cx, cy, r, n, rng, noise=0.0, arc=(0.0, 2 * np.pi)):
    # shuffled: the slicer gets votes in no particular order
    t = rng.uniform(arc[0], arc[1], n)
    pos = np.c_[cx + r * np.cos(t), cy + r * np.sin(t)] + rng.normal(scale=noise, size=(n, 2))
    tan = np.c_[-np.sin(t), np.cos(t)] * rng.choice([-1, 1], n)[:, None]  # sign is arbitrary
    return Votes(pos, tan, np.ones(n), np.arange(n))


def merge(*vs):
    return Votes(np.vstack([v.positions for v in vs]), np.vstack([v.tangents for v in vs]),
                 np.concatenate([v.weights for v in vs]), np.arange(sum(len(v) for v in vs)))


def radial_error(c, cx, cy, r):
    s = c.sample(2000)
    return np.abs(np.hypot(s[:, 0] - cx, s[:, 1] - cy) - r)


def test_closed_fit_is_c2_at_the_seam_and_accurate():
    th = np.linspace(0, 2 * np.pi, 1500, endpoint=False)
    pts = np.c_[50 * np.cos(th), 30 * np.sin(th)]
    c = fit_closed_bspline(pts, n_poles=60)
    spl = BSpline(c.knots, c.control_points, c.degree)
    a, b = c.domain
    for der in range(3):
        assert np.allclose(spl(a, der), spl(b, der), atol=1e-9)
    s = c.sample(4000)
    # algebraic -> geometric distance to the ellipse (first order, gradient-normalised)
    f = (s[:, 0] / 50) ** 2 + (s[:, 1] / 30) ** 2 - 1
    g = np.hypot(2 * s[:, 0] / 2500, 2 * s[:, 1] / 900)
    assert np.abs(f / g).max() < 2e-3
    assert abs(c.area - np.pi * 50 * 30) / (np.pi * 50 * 30) < 1e-5


def test_one_circle_gives_one_closed_ccw_contour():
    rng = np.random.default_rng(0)
    cs = fit_layer(circle_votes(5, -3, 40, 3000, rng), **FIT)
    assert len(cs) == 1
    c = cs[0]
    assert c.closed and not c.hole and c.signed_area() > 0
    assert radial_error(c, 5, -3, 40).max() < 2e-3
    assert np.median(c.residuals) < 1e-3 and len(c.residuals) == 3000


def test_annulus_gives_outer_ccw_and_hole_cw_with_parent():
    rng = np.random.default_rng(1)
    cs = fit_layer(merge(circle_votes(0, 0, 40, 3000, rng), circle_votes(0, 0, 20, 1500, rng)), **FIT)
    assert len(cs) == 2
    outer = [c for c in cs if not c.hole]
    holes = [c for c in cs if c.hole]
    assert len(outer) == 1 and len(holes) == 1
    assert outer[0].signed_area() > 0 and holes[0].signed_area() < 0
    i_hole = next(i for i, c in enumerate(cs) if c.hole)
    i_outer = next(i for i, c in enumerate(cs) if not c.hole)
    assert cs[i_hole].parent == i_outer
    assert radial_error(holes[0], 0, 0, 20).max() < 2e-3


def test_two_separate_contours_and_island_in_hole():
    rng = np.random.default_rng(2)
    votes = merge(circle_votes(-50, 0, 20, 2000, rng), circle_votes(50, 0, 20, 2000, rng),
                  circle_votes(50, 0, 10, 1000, rng), circle_votes(50, 0, 5, 600, rng))
    assert len(separate(votes, 3.0)) == 4
    cs = fit_layer(votes, **FIT)
    assert len(cs) == 4
    by_r = sorted(cs, key=lambda c: c.area)
    # radius 5 island inside the radius 10 hole inside the radius 20 outer
    assert [c.hole for c in by_r] == [False, True, False, False]
    assert all((c.signed_area() > 0) != c.hole for c in cs)


def test_two_loops_closer_than_the_tolerance_are_walked_apart():
    # sections about to merge (lying torus): one vote group, two loops 1.5 mm apart
    rng = np.random.default_rng(3)
    votes = merge(circle_votes(-20.75, 0, 20, 3000, rng), circle_votes(20.75, 0, 20, 3000, rng))
    assert len(separate(votes, 3.0)) == 1
    cs = fit_layer(votes, **FIT)
    assert len(cs) == 2
    for c in cs:
        cx = -20.75 if c.sample(10)[:, 0].mean() < 0 else 20.75
        assert radial_error(c, cx, 0, 20).max() < 5e-3


def test_open_scan_gap_is_reported_open_unless_asked_to_close():
    rng = np.random.default_rng(4)
    votes = circle_votes(0, 0, 30, 2500, rng, arc=(0.0, 1.7 * np.pi))  # 0.3 pi gap ~ 28 mm
    cs = fit_layer(votes, **FIT)
    assert len(cs) == 1 and not cs[0].closed
    assert radial_error(cs[0], 0, 0, 30).max() < 5e-3
    closed = fit_layer(votes, **FIT, close_gaps=True)
    assert len(closed) == 1 and closed[0].closed


def test_small_and_light_groups_are_dropped():
    rng = np.random.default_rng(5)
    speck = Votes(rng.normal(scale=0.3, size=(30, 2)) + 100, np.tile([1.0, 0.0], (30, 1)), np.ones(30), np.arange(30))
    cs = fit_layer(merge(circle_votes(0, 0, 30, 2500, rng), speck), **FIT)
    assert len(cs) == 1


def test_noisy_votes_are_averaged():
    rng = np.random.default_rng(6)
    cs = fit_layer(circle_votes(0, 0, 40, 6000, rng, noise=0.1), **FIT)
    assert len(cs) == 1
    e = radial_error(cs[0], 0, 0, 40)
    # 6000 votes over 84 control spans: ~70 per span -> ~0.1 / sqrt(70) ~ 0.012 mm
    assert np.median(e) < 0.03 and e.max() < 0.1


def test_self_crossings_counts_figure_eight_but_not_circle():
    from thicklayer.core.contours import self_crossings
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    assert self_crossings(np.c_[np.cos(t), np.sin(t)]) == 0
    u = t + 0.0123  # keep the crossing off the vertices
    assert self_crossings(np.c_[np.sin(u), np.sin(u) * np.cos(u)]) == 1  # a figure eight


def test_fitted_contours_never_cross_themselves():
    from thicklayer.core.contours import self_crossings
    rng = np.random.default_rng(7)
    # ragged votes: a wavy outline with heavy scatter, where a loose fit could loop
    t = rng.uniform(0, 2 * np.pi, 5000)
    r = 30 + 3 * np.sin(9 * t)
    pos = np.c_[r * np.cos(t), r * np.sin(t)] + rng.normal(scale=0.4, size=(5000, 2))
    tan = np.c_[-np.sin(t), np.cos(t)]
    cs = fit_layer(Votes(pos, tan, np.ones(5000), np.arange(5000)), **FIT)
    assert len(cs) == 1 and cs[0].closed
    assert self_crossings(cs[0].sample(8000)) == 0


def _rib_votes(rng, length, width, step, angle):
    """Votes every ``step`` mm round a ``length`` x ``width`` rectangle turned by ``angle``, tangents
    of random sign, and the same tangents oriented counter-clockwise (the solid on their left)."""
    corners = np.array([[-length / 2, -width / 2], [length / 2, -width / 2], [length / 2, width / 2],
                        [-length / 2, width / 2]])
    pts, tans = [], []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        m = max(2, int(np.linalg.norm(b - a) / step))
        t = np.linspace(0.0, 1.0, m, endpoint=False)[:, None]
        pts.append(a + t * (b - a))
        tans.append(np.repeat(((b - a) / np.linalg.norm(b - a))[None], m, axis=0))
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    p = (np.vstack(pts) + rng.normal(0.0, 0.01, (sum(map(len, pts)), 2))) @ rot.T
    facing = np.vstack(tans) @ rot.T
    sign = rng.choice([-1.0, 1.0], len(p))
    return Votes(p, facing * sign[:, None], np.ones(len(p)), np.arange(len(p))), facing, rot


def _rectangle_distance(xy, length, width):
    q = np.abs(xy) - [length / 2, width / 2]
    return np.abs(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(np.maximum(q[:, 0], q[:, 1]), 0.0))


def test_a_rib_narrower_than_the_separation_is_walked_round_its_own_walls():
    # Sparse clouds have a separation (four point spacings) wider than a rib or blade: both
    # walls fall in one group and the walk, on unsigned tangents, steps across or retires the
    # far wall as "beside" it and breaks open. Oriented by the surface's outward side, the two
    # walls run opposite ways and are walked round as one loop. Without ``facing``, 3 of
    # these 5 random ribs (seeds 2, 3, 4) came out as one open piece of 58 to 66 % of the loop.
    for seed in range(5):
        rng = np.random.default_rng(seed)
        length, width, sep = rng.uniform(30, 80), rng.uniform(1.5, 4.0), rng.uniform(4.5, 7.0)
        votes, facing, rot = _rib_votes(rng, length, width, rng.uniform(0.25, 0.5), rng.uniform(0, np.pi))
        contours = fit_layer(votes, separation=sep, min_feature=sep, min_weight=1.0, pole_spacing=1.0,
                             min_width=0.5, facing=facing)
        assert [c.closed for c in contours] == [True], seed
        c = contours[0]
        assert abs(c.length() - 2 * (length + width)) < 0.015 * 2 * (length + width), seed
        # the four corners are rounded by the cubic (pole spacing 1 mm): at most 0.3 mm there
        assert _rectangle_distance(c.sample(4000) @ rot, length, width).max() < 0.3, seed
