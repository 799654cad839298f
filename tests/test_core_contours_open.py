"""Open contours (an open scan's gaps): their ends stay at their votes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from thicklayer.core.contours import cell_groups, cell_index, fit_layer, separate
from thicklayer.core.types import Votes


@pytest.mark.parametrize("radius, span_deg, noise", [(20.0, 150.0, 0.05), (30.0, 100.0, 0.1), (15.0, 200.0, 0.05),
                                                     (10.0, 120.0, 0.02)])
def test_open_arc_of_votes_gives_an_open_contour_on_the_arc(radius, span_deg, noise):
    """Votes along an arc (a wall seen up to a gap): open contours that never leave the arc.

    Without the ends held at the data, the end spans of the clamped spline
    ran on past the last votes (1.1 mm off a 20 mm arc) or the swing check
    dropped the contour altogether.
    """
    rng = np.random.default_rng(3)
    n = int(np.radians(span_deg) * radius / 0.3)
    t = np.sort(rng.uniform(0.0, np.radians(span_deg), n))
    r = radius + rng.normal(0.0, noise, n)
    votes = Votes(np.column_stack([r * np.cos(t), r * np.sin(t)]), np.column_stack([-np.sin(t), np.cos(t)]),
                  np.ones(n), np.arange(n))
    contours = fit_layer(votes, separation=1.5, min_feature=1.5, min_weight=3.0, pole_spacing=1.0)
    assert contours and not any(c.closed for c in contours)
    s = np.vstack([c.sample(4000) for c in contours])
    assert np.abs(np.hypot(s[:, 0], s[:, 1]) - radius).max() < 0.4
    ang = np.arctan2(s[:, 1], s[:, 0])
    ang = np.where(ang < -np.pi / 2, ang + 2 * np.pi, ang)
    # and no end runs on past the arc's ends
    assert ang.min() > -np.radians(2.0) and ang.max() < np.radians(span_deg + 2.0)



DATA = Path(__file__).parent / "data"


def test_an_open_contour_with_a_ragged_end_is_cut_back_not_dropped():
    """Real votes: the bunny scans at z 37.6 mm, where a wall ends in a near-flat face.

    The 162 votes (``data/bunny_z37_ragged_votes.npz``, taken from the
    slicer at its derived parameters) run 25 mm along a wall and end in a
    diffuse blob. The fit ran on 2-3 mm past the blob and the swing check
    then dropped the whole contour (the reference section there was 26 mm
    from any contour). Now it is cut back to where it stays with its votes.
    """
    d = np.load(DATA / "bunny_z37_ragged_votes.npz")
    votes = Votes(d["positions"], d["tangents"], d["weights"], np.arange(len(d["weights"])))
    sep = 1.8
    contours = fit_layer(votes, separation=sep, min_feature=sep, min_weight=3.0, pole_spacing=2.66)
    assert len(contours) == 1 and not contours[0].closed
    c = contours[0]
    extent = np.ptp(votes.positions, axis=0)
    assert c.length() > 0.7 * np.hypot(*extent)  # most of the wall, not a stub
    dist, _ = cKDTree(votes.positions).query(c.sample(4000))
    assert dist.max() <= sep / 2 + 1e-9  # the trim's tolerance


def test_sparse_votes_on_one_arc_are_one_group():
    """Separation follows the votes, not their cell means.

    Votes in clusters along a 68 mm arc, no gap over 1.4 mm, at a 1.8 mm
    tolerance: linking the cell means (2 mm apart) split it into pieces.
    """
    radius, sep = 30.0, 1.8
    # clusters of 4 votes 0.2 mm apart, 1.4 mm between clusters (a scan line
    # pattern): cluster means are 2.0 mm apart, every vote gap under 1.8 mm
    # (separation on the fine grid is exact to 0.18 of the tolerance)
    s_mm = (np.arange(34)[:, None] * 2.0 + np.arange(4)[None, :] * 0.2).ravel()
    t = s_mm / radius
    n = len(t)
    pos = radius * np.column_stack([np.cos(t), np.sin(t)])
    gap = np.linalg.norm(np.diff(pos, axis=0), axis=1).max()
    assert gap < sep  # one component by the definition (EMST cut at sep)
    votes = Votes(pos, np.column_stack([-np.sin(t), np.cos(t)]), np.ones(n), np.arange(n))
    assert len(separate(votes, sep)) == 1
    groups = cell_groups(pos, cell_index(pos, sep / 2.5), sep)
    assert len(groups) == 1


def _circle_with_gap(gap: float, doubled: bool, seed: int = 7):
    """Votes round a 30 mm circle with an empty gap of ``gap`` mm at angle 0.

    ``doubled``: over 40 deg half the votes sit 0.9 mm outside (two views'
    registration error), which breaks the fine walk and sends the fit to
    the coarser retry, whose steps can cross the gap.
    """
    rng = np.random.default_rng(seed)
    radius = 30.0
    t0 = gap / radius
    t = np.sort(rng.uniform(t0 / 2, 2 * np.pi - t0 / 2, 6000))
    r = radius + rng.normal(0, 0.03, len(t))
    if doubled:
        r[(t > 2.0) & (t < 2.7) & (rng.uniform(size=len(t)) < 0.5)] += 0.9
    return Votes(np.column_stack([r * np.cos(t), r * np.sin(t)]), np.column_stack([-np.sin(t), np.cos(t)]),
                 np.ones(len(t)), np.arange(len(t))), radius


@pytest.mark.parametrize("gap, doubled", [(4.0, False), (5.0, True), (6.0, True)])
def test_a_gap_in_the_votes_wider_than_the_tolerance_leaves_the_contour_open(gap, doubled):
    """A hole in the scan wider than the separation is reported open, or closed on request, never lost.

    Before: with a plain 4 mm gap the walk's own ends "covered" the gap, the
    loop was closed across it and its fit (2 mm from any vote there) was
    dropped; with a doubled band the coarser walk stepped across the gap and
    the same happened (the bunny's outer wall at z 36.5 mm, 4.9 mm gap).
    """
    votes, radius = _circle_with_gap(gap, doubled)
    kw = dict(separation=1.8, min_feature=1.8, min_weight=3.0, pole_spacing=2.6)
    opened = fit_layer(votes, **kw)
    assert len(opened) == 1 and not opened[0].closed
    s = opened[0].sample(4000)
    # on the circle (where the band is doubled, between its two bands: 0.45 mm out)
    assert np.abs(np.hypot(s[:, 0], s[:, 1]) - radius).max() < (0.6 if doubled else 0.1)
    # it covers the circle but the gap (its ends held at the last votes, give or take the trim)
    assert 2 * np.pi * radius - gap - 3.0 < opened[0].length() < 2 * np.pi * radius - gap + 0.5
    closed = fit_layer(votes, close_gaps=True, **kw)
    assert len(closed) == 1 and closed[0].closed
    assert closed[0].area == pytest.approx(np.pi * radius ** 2, rel=0.005)


def _arc_votes(radius, t, weights):
    return Votes(np.column_stack([radius * np.cos(t), radius * np.sin(t)]), np.column_stack([-np.sin(t), np.cos(t)]),
                 np.asarray(weights, float), np.arange(len(t)))


KW = dict(separation=1.8, min_feature=1.8, min_weight=3.0, pole_spacing=2.6)


def test_weightless_votes_do_not_carry_an_open_contour_past_the_scanned_wall():
    """An open contour ends at its last votes of some weight, not on a tail of weightless ones.

    Near a flat face, near-horizontal surfels cast votes far sideways with
    weights of 1e-6 to 1e-4; on the bunny at z 34.53 mm a walk ran on along
    them and the fit (with nothing to weigh there) drew a 3.8 mm tail off
    the section. Here: votes of weight 1 over 0-120 deg of a 30 mm circle
    and of weight 1e-5 over 120-150 deg (15.7 mm). The contour used to run
    to 150 deg; it now ends within a cell or two (0.4 mm) of 120 deg.
    """
    radius = 30.0
    t = np.arange(0.0, np.radians(150.0), 0.2 / radius)
    w = np.where(t <= np.radians(120.0), 1.0, 1e-5)
    contours = fit_layer(_arc_votes(radius, t, w), **KW)
    assert len(contours) == 1 and not contours[0].closed
    s = contours[0].sample(4000)
    ang = np.degrees(np.arctan2(s[:, 1], s[:, 0]))
    assert np.abs(np.hypot(s[:, 0], s[:, 1]) - radius).max() < 0.1
    assert 120.0 - 2.0 < ang.max() < 120.0 + np.degrees(1.0 / radius)
    assert ang.min() < np.degrees(1.8 / radius)  # the weighty end is kept (within the tolerance)
    # with close_gaps the stretch is part of the loop closed across the gap, as before
    closed = fit_layer(_arc_votes(radius, t, w), close_gaps=True, **KW)
    assert len(closed) == 1 and closed[0].closed


def test_a_light_stretch_inside_a_closed_loop_keeps_it_closed():
    """Weightless votes end an open contour, but a loop that closes is a section: a light 30 deg stretch stays."""
    radius = 30.0
    t = np.arange(0.0, 2 * np.pi, 0.2 / radius)
    w = np.where((t > np.radians(100.0)) & (t < np.radians(130.0)), 1e-5, 1.0)
    contours = fit_layer(_arc_votes(radius, t, w), **KW)
    assert len(contours) == 1 and contours[0].closed
    assert contours[0].area == pytest.approx(np.pi * radius ** 2, rel=0.002)


@pytest.mark.parametrize("hole_deg", [8.0, 20.0])
def test_votes_across_a_hole_in_the_scan_leave_the_contour_open(hole_deg):
    """Votes over a stretch with no scanned point within the tolerance: open there, closed on request.

    On the bunny at z 34.53 mm votes cast sideways from the rim of a flat
    face covered a 10 mm hole in the scan of a wall (3.6 mm from any scanned
    point) and the contour was closed across it. ``support`` gives the 3D
    distance to the scan: here 5 mm inside a sector of ``hole_deg`` (4.2 and
    10.5 mm of arc) of a 30 mm circle whose votes are complete, 0.2 mm
    elsewhere. The contour is open, and misses the sector (give or take the
    1.8 mm tolerance at each end).
    """
    radius = 30.0
    t = np.arange(0.0, 2 * np.pi, 0.2 / radius)
    votes = _arc_votes(radius, t, np.ones(len(t)))
    half = np.radians(hole_deg / 2)

    def support(xy):
        a = np.arctan2(xy[:, 1], xy[:, 0])
        return np.where(np.abs(a - np.pi / 2) < half, 5.0, 0.2)

    assert fit_layer(votes, **KW)[0].closed  # without support: the votes alone close it
    opened = fit_layer(votes, support=support, **KW)
    assert len(opened) == 1 and not opened[0].closed
    s = opened[0].sample(4000)
    a = np.arctan2(s[:, 1], s[:, 0])
    assert not (np.abs(a - np.pi / 2) < half - 0.05 / radius).any()  # nothing drawn inside the hole
    arc = radius * (2 * np.pi - 2 * half)
    assert arc - 2 * 1.8 < opened[0].length() < arc + 0.5
    closed = fit_layer(votes, support=support, close_gaps=True, **KW)
    assert len(closed) == 1 and closed[0].closed
    assert closed[0].area == pytest.approx(np.pi * radius ** 2, rel=0.002)


def _ring_votes(radius, start_deg, stop_deg, centre=(0.0, 0.0)):
    t = np.arange(np.radians(start_deg), np.radians(stop_deg), 0.2 / radius)
    v = _arc_votes(radius, t, np.ones(len(t)))
    v.positions += np.asarray(centre)
    return v


def _merged(*vs):
    return Votes(np.vstack([v.positions for v in vs]), np.vstack([v.tangents for v in vs]),
                 np.concatenate([v.weights for v in vs]), np.arange(sum(len(v) for v in vs)))


@pytest.mark.parametrize("gap_deg", [10.0, 40.0, 80.0])
def test_a_bore_inside_an_open_outer_wall_is_a_hole(gap_deg):
    """Where the outer wall is open (a gap in the scan), the closed loop inside it is still labelled a hole.

    The rocker arm's bore was labelled outer on 16 of its 48 planes (clean
    cloud) because only closed contours counted for nesting. Here: a 40 mm
    circle open over ``gap_deg`` around a closed 10 mm one, off centre.
    """
    votes = _merged(_ring_votes(40.0, gap_deg, 360.0), _ring_votes(10.0, 0.0, 360.0, centre=(8.0, -5.0)))
    contours = fit_layer(votes, **KW)
    bore = [c for c in contours if c.closed]
    assert len(bore) == 1 and any(not c.closed for c in contours)
    assert bore[0].hole and bore[0].signed_area() < 0  # a hole, clockwise
    assert bore[0].area == pytest.approx(np.pi * 10.0 ** 2, rel=0.002)


def test_an_arc_beside_a_loop_does_not_make_it_a_hole():
    """A stray open arc next to a closed loop (a piece of another wall) leaves the loop an outer contour.

    A 120 deg arc of radius 30 around a closed 10 mm circle: rays from the
    circle cross it in a third of the directions, under the three quarters
    that an enclosing wall needs; 300 deg of the same arc encloses it.
    """
    for span, hole in ((120.0, False), (300.0, True)):
        votes = _merged(_ring_votes(30.0, 0.0, span), _ring_votes(10.0, 0.0, 360.0))
        loops = [c for c in fit_layer(votes, **KW) if c.closed]
        assert len(loops) == 1 and loops[0].hole is hole
        assert (loops[0].signed_area() < 0) is hole


@pytest.mark.parametrize("plane", [0, 1])
def test_a_section_with_a_slot_the_fit_cannot_follow_is_kept_without_the_slot(plane):
    """Real votes: two planes of a randomized family case (``bench/family.py``, a 143 mm turbine
    disk, 22,000 clean points sampled from its CadQuery solid), where the hub's section has a slot
    a few mm wide beside a blade root, narrower than the fit can follow.

    The votes and the exact OCCT section are in ``data/turbine_hub_slot_votes.npz``, with the
    slicer's derived parameters. The closed fit crossed itself at the slot at every stiffness
    tried, and the whole section (445-550 mm round) was dropped: the plane came out empty. Now the
    small loop where it crosses is cut off and the rest refitted: one closed contour, most of it on
    the true section.
    """
    from thicklayer.core.analytic import polyline_distance
    from thicklayer.core.contours import self_crossings

    d = np.load(DATA / "turbine_hub_slot_votes.npz")
    pos = d[f"pos{plane}"].astype(float)
    votes = Votes(pos, d[f"tan{plane}"].astype(float), d[f"w{plane}"].astype(float), np.arange(len(pos)))
    sep, min_feature, min_weight, pole, smooth = d["params"]
    contours = fit_layer(votes, separation=sep, min_feature=min_feature, min_weight=min_weight,
                         pole_spacing=pole, smooth=smooth)
    assert len(contours) == 1 and contours[0].closed
    c = contours[0]
    assert self_crossings(c.sample(8000)) == 0
    truth = d[f"truth{plane}"].astype(float)
    off = polyline_distance(c.sample(8000), [(truth, True)])[0]
    # on the section but near the slot, whose base the contour cuts across (measured: median
    # 0.000-0.004 mm, 80 % within 0.02-0.07 mm, at most 4.3-4.6 mm across the slot)
    assert np.median(off) < 0.02 and np.quantile(off, 0.8) < 0.1 and off.max() < sep
    back = polyline_distance(truth, [(c.sample(8000), True)])[0]
    assert (back > 1.0).mean() < 0.05  # the slot's share of the section, 1-3 %, is missed
