"""The whole slicer on analytic clouds: accuracy, topology, metamorphic relations, JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.spatial import cKDTree

from thicklayer.core.analytic import Sphere, Torus, contour_to_truth
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import SliceParams, Slicer, plane_heights, slice_cloud
from thicklayer.core.types import SliceResult
from thicklayer.errors import InputError


@pytest.fixture(scope="module")
def torus_z():
    shape = Torus(30.0, 12.0)
    return shape, shape.sample(20000, seed=11)


def test_sphere_contours_are_circles(tmp_path):
    R = 40.0
    pts = Sphere(R).sample(15000, seed=1)
    res = slice_cloud(cloud_from_array(pts), layers=12)
    assert len(res.layers) == 12
    for layer in res.layers:
        assert len(layer.contours) == 1
        c = layer.contours[0]
        assert c.closed and not c.hole and c.signed_area() > 0
        s = c.sample(1000)
        r_true = np.sqrt(R * R - layer.z ** 2)
        # clean quadric: the surfels are exact, only fitting error remains
        assert np.abs(np.hypot(s[:, 0], s[:, 1]) - r_true).max() < 0.01


def test_vertical_torus_has_a_hole_in_every_section(torus_z):
    shape, pts = torus_z
    res = slice_cloud(cloud_from_array(pts), layers=10)
    m = contour_to_truth(res.layers, shape)
    for layer in res.layers:
        assert [c.hole for c in sorted(layer.contours, key=lambda c: -c.area)] == [False, True]
    assert m["p95"] < 0.01 and m["truth_to_contour_p95"] < 0.01 and m["missing_layers"] == 0


def test_lying_torus_sections_split_and_merge():
    shape = Torus(30.0, 12.0, axis="x")
    pts = shape.sample(20000, seed=12)
    slicer = Slicer(cloud_from_array(pts))
    z = [0.0, 25.0, 40.0]  # two ovals | one merged crescent-like loop with a hole? no: one blob | near top
    counts = [len(L.contours) for L in slicer.slice_at(z)]
    truth = [len(shape.section(v)) for v in z]
    assert counts == truth and truth[0] == 2


def test_rigid_motion_moves_contours_the_same_way(torus_z):
    shape, pts = torus_z
    ang = np.radians(37.0)
    rot = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    shift = np.array([1500.0, -700.0, 20.0])
    moved = pts @ rot.T + shift
    a = slice_cloud(cloud_from_array(pts, recenter=False), z_values=[-5.0, 3.0])
    b = slice_cloud(cloud_from_array(moved, recenter=False), z_values=[15.0, 23.0])
    for la, lb in zip(a.layers, b.layers):
        assert len(la.contours) == len(lb.contours) == 2
        sb = np.vstack([c.sample(40000) for c in lb.contours])  # 0.007 mm apart
        sa = np.vstack([c.sample(2000) for c in la.contours]) @ rot[:2, :2].T + shift[:2]
        d, _ = cKDTree(sb).query(sa)
        # both are within ~0.005 mm of the truth, so within 0.01 + sampling of each other
        assert d.max() < 0.015


def test_doubling_density_changes_contours_less_than_tolerance():
    shape = Torus(30.0, 12.0)
    sparse = slice_cloud(cloud_from_array(shape.sample(15000, seed=21)), z_values=[2.0])
    dense = slice_cloud(cloud_from_array(shape.sample(30000, seed=22)), z_values=[2.0])
    sa = np.vstack([c.sample(2000) for c in sparse.layers[0].contours])
    sb = np.vstack([c.sample(40000) for c in dense.layers[0].contours])
    d, _ = cKDTree(sb).query(sa)
    assert d.max() < 0.05 < sparse.params["separation"]


def test_noisy_torus_within_targets():
    shape = Torus(30.0, 12.0)
    pts = shape.sample(30000, noise=0.1, seed=31)
    res = slice_cloud(cloud_from_array(pts), layers=8)
    assert res.params["neighbours"] > 20  # noise was seen and the neighbourhood grew
    m = contour_to_truth(res.layers, shape)
    assert m["median"] < 0.03 and m["p95"] < 0.1 and m["max"] < 0.5


def test_json_round_trip_evaluates_to_the_same_curve(torus_z):
    _, pts = torus_z
    res = slice_cloud(cloud_from_array(pts), layers=3)
    d = json.loads(res.to_json())
    assert d["units"] == "mm" and len(d["layers"]) == 3
    for lj, layer in zip(d["layers"], res.layers):
        assert lj["z"] == pytest.approx(layer.z)
        for cj, c in zip(lj["contours"], layer.contours):
            k = cj["degree"]
            t = np.asarray(cj["knots"])
            spl = BSpline(t, np.asarray(cj["control_points"]), k)
            u = np.linspace(t[k], t[-k - 1], 500)
            assert np.allclose(spl(u), c.evaluate(u), atol=1e-12)
            assert np.allclose(spl(t[k]), spl(t[-k - 1]))  # closed
            assert cj["hole"] == c.hole and cj["closed"] == c.closed
    back = SliceResult.from_dict(d)
    assert back.layers[1].contours[0].area == pytest.approx(res.layers[1].contours[0].area)


def test_parameters_are_derived_and_overridable(torus_z):
    _, pts = torus_z
    auto = Slicer(cloud_from_array(pts))
    assert auto.params.neighbours == 20  # clean cloud
    assert auto.params.separation == pytest.approx(max(4 * max(auto.spacing90, auto.spacing), 1.5))
    fixed = Slicer(cloud_from_array(pts), SliceParams(neighbours=33, separation=7.0, band=1.0))
    assert fixed.params.neighbours == 33 and fixed.params.separation == 7.0 and fixed.band == 1.0


def test_plane_heights_and_bad_layer_requests():
    z = plane_heights(0.0, 100.0, layer_height=10.0)
    assert np.allclose(z, np.arange(5, 100, 10))
    assert len(plane_heights(0.0, 100.0, layers=7)) == 7
    with pytest.raises(InputError, match="larger than the part"):
        plane_heights(0.0, 10.0, layer_height=25.0)
    with pytest.raises(InputError, match="positive"):
        plane_heights(0.0, 10.0, layer_height=-1.0)
    with pytest.raises(InputError, match="whole number"):
        plane_heights(0.0, 10.0, layers=0)
    with pytest.raises(InputError, match="layer height"):
        plane_heights(0.0, 10.0)


def test_workers_do_not_change_results(torus_z):
    _, pts = torus_z
    s = Slicer(cloud_from_array(pts))
    z = np.linspace(-10, 10, 6)
    a = s.slice_at(z, workers=1)
    b = s.slice_at(z, workers=2)
    for la, lb in zip(a, b):
        assert len(la.contours) == len(lb.contours)
        for ca, cb in zip(la.contours, lb.contours):
            assert np.array_equal(ca.control_points, cb.control_points)


def test_open_scan_gives_open_contours_and_closes_on_request():
    # a sphere scanned with a 24 mm strip missing: wider than the separation tolerance
    R = 40.0
    pts = Sphere(R).sample(6000, seed=4)
    pts = pts[~((np.abs(pts[:, 1]) < 12) & (pts[:, 0] > 0))]
    z = [-20.0, 0.0, 20.0]
    opened = Slicer(cloud_from_array(pts)).slice_at(z)
    closed = Slicer(cloud_from_array(pts), SliceParams(close_gaps=True)).slice_at(z)
    for lo, lc in zip(opened, closed):
        r = np.sqrt(R * R - lo.z ** 2)
        assert len(lo.contours) == 1 and not lo.contours[0].closed
        s = lo.contours[0].sample(500)
        assert np.abs(np.hypot(s[:, 0], s[:, 1]) - r).max() < 0.05
        # the open arc stops at the strip: its ends are about the gap apart
        assert 20.0 < np.linalg.norm(s[0] - s[-1]) < 30.0
        assert len(lc.contours) == 1 and lc.contours[0].closed
        # bridging 24 mm across a circle of radius >= 34 mm: the area is within 1 % of the circle's
        assert lc.contours[0].area == pytest.approx(np.pi * r * r, rel=0.01)
        # and closing the gap does not pull the curve off its votes: where
        # there are data it stays within 0.08 mm of the circle (the open arc's
        # 0.05 mm, plus the bridge's pull near the gap ends)
        c = lc.contours[0].sample(2000)
        data = (np.abs(c[:, 1]) > 14) | (c[:, 0] < 0)
        assert np.abs(np.hypot(c[data, 0], c[data, 1]) - r).max() < 0.08


def _four_view_cylinder(seed: int = 0):
    """A 20 mm cylinder scanned from four sides, each view's grazing points pushed out.

    Each view sees 85 deg either side of its axis; a point seen at incidence
    cosine ``c`` sits ``0.4 (1 - c)^2`` mm outside the surface (0.4 mm at
    grazing, the size measured on the bunny's Cyberware scans), plus 0.02 mm
    of noise.
    """
    rng = np.random.default_rng(seed)
    radius, pts, views = 20.0, [], []
    for a in np.radians([0.0, 90.0, 180.0, 270.0]):
        n = 25_000
        th = a + rng.uniform(-np.radians(85), np.radians(85), n)
        v = np.array([np.cos(a), np.sin(a), 0.0])
        cos = np.abs(np.cos(th - a))
        r = radius + 0.4 * (1 - cos) ** 2 + rng.normal(0.0, 0.02, n)
        pts.append(np.column_stack([r * np.cos(th), r * np.sin(th), rng.uniform(0.0, 20.0, n)]))
        views.append(np.tile(v, (n, 1)))
    return np.vstack(pts), np.vstack(views), radius


def test_grazing_scan_points_are_weighted_down_by_their_view():
    """With the scanner's views the contour follows the head-on points.

    Where two views overlap, one sees the surface head-on (on it) and the
    other at grazing incidence (up to 0.4 mm out). Weighted by |n.v|^2 the
    contour's radial error is p95 0.04 mm; weighing all points alike (no
    views, or incidence_power 0) it is 0.13 mm.
    """
    pts, views, radius = _four_view_cylinder()

    def p95(cloud, **kw):
        layer = slice_cloud(cloud, z_values=[10.0], params=SliceParams(**kw)).layers[0]
        assert len(layer.contours) == 1 and layer.contours[0].closed
        s = layer.contours[0].sample(4000)
        return float(np.quantile(np.abs(np.hypot(s[:, 0], s[:, 1]) - radius), 0.95))

    weighted = p95(cloud_from_array(pts, views=views))
    alike = p95(cloud_from_array(pts))
    assert weighted < 0.06 and alike > 0.1
    assert p95(cloud_from_array(pts, views=views), incidence_power=0.0) == pytest.approx(alike, abs=1e-12)


@pytest.mark.parametrize("bad", [-1.0, float("nan")])
def test_bad_incidence_power_is_a_clear_error(bad):
    pts, views, _ = _four_view_cylinder()
    with pytest.raises(InputError, match="SliceParams.incidence_power must be 0 or more"):
        Slicer(cloud_from_array(pts[::10], views=views[::10]), SliceParams(incidence_power=bad))


def _puck(seed: int = 1, noise: float = 0.05):
    """A closed cylinder (r 30, h 20 mm, flat caps), area-uniform points with noise along the normal."""
    rng = np.random.default_rng(seed)
    r, h = 30.0, 20.0
    n_side, n_cap = 24_000, 12_000
    th = rng.uniform(0, 2 * np.pi, n_side)
    rr = r + rng.normal(0, noise, n_side)
    side = np.column_stack([rr * np.cos(th), rr * np.sin(th), rng.uniform(0, h, n_side)])
    caps = []
    for zc in (0.0, h):
        rho, phi = r * np.sqrt(rng.uniform(0, 1, n_cap)), rng.uniform(0, 2 * np.pi, n_cap)
        caps.append(np.column_stack([rho * np.cos(phi), rho * np.sin(phi), zc + rng.normal(0, noise, n_cap)]))
    return np.vstack([side] + caps)


def test_a_plane_through_a_flat_face_is_named_in_a_note():
    """A plane inside the noise of a flat cap gets a note; planes that clear the caps do not.

    At z 0.01 the bottom cap's points lie on both sides of the plane (the
    cap's section is its noise); at z 10 there is no flat face, and at
    z 19.3 the top cap is wholly above the plane (a face not cut by it).
    """
    result = slice_cloud(cloud_from_array(_puck()), z_values=[0.01, 10.0, 19.3])
    notes = [layer.notes for layer in result.layers]
    assert len(notes[0]) == 1 and not notes[1] and not notes[2], notes
    assert "plane z 0.01 mm runs through a near-horizontal face" in notes[0][0]
    # the face's extent: the cap is 2827 mm^2, the estimate (surfels x the area each
    # stands for, from its neighbourhood's radius) is good to a few tens of percent
    area = float(notes[0][0].split("about ")[1].split(" mm^2")[0])
    assert 0.5 * np.pi * 30.0 ** 2 < area < 1.2 * np.pi * 30.0 ** 2
    assert result.notes == notes[0]
    # and the notes travel with the JSON
    again = SliceResult.from_dict(json.loads(result.to_json()))
    assert again.layers[0].notes == notes[0] and not again.layers[1].notes


def test_z_start_moves_the_mid_layer_planes():
    """One plane per slab of build_part's grid, at the middle of the slab's share of the part."""
    z = plane_heights(0.0, 20.0, 5.0, z_start=2.5)
    # slabs -2.5..2.5, ..., 17.5..22.5: the end slabs hold 0..2.5 and 17.5..20 of the part
    assert np.allclose(z, [1.25, 5.0, 10.0, 15.0, 18.75])
    assert np.allclose(plane_heights(0.0, 20.0, 5.0, z_start=0.0), plane_heights(0.0, 20.0, 5.0))
    assert np.allclose(plane_heights(0.0, 20.0, 4.0, z_start=-30.0), [1.0, 4.0, 8.0, 12.0, 16.0, 19.0])
    # with a count, the thinnest slabs through z_start that make that many: -4, 8, 20
    assert np.allclose(plane_heights(0.0, 20.0, layers=2, z_start=-4.0), [4.0, 14.0])
    with pytest.raises(InputError, match="z_start must be a finite number"):
        plane_heights(0.0, 20.0, 5.0, z_start=float("nan"))
    with pytest.raises(InputError, match="layer height 50 mm is larger"):
        plane_heights(0.0, 20.0, 50.0, z_start=1.0)


def _cylinder_view(n, a0, a1, radius, rng, offset=0.0, noise=0.05):
    a = rng.uniform(a0, a1, n)
    z = rng.uniform(-10.0, 10.0, n)
    r = radius + offset + rng.normal(0.0, noise, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), z])


def test_merged_views_that_disagree_are_fitted_to_the_views_that_agree():
    """A second, misregistered view over a third of a cylinder: the surfels follow the majority.

    The second view is 0.4 mm (8 noise sigma) off the first and has 3/8 of
    its density: the least-squares surfels follow the mean of both, 0.1 mm
    out; the robust ones stay with the first view. One view alone (Gaussian
    noise only) is fitted by plain least squares.
    """
    R = 30.0
    rng = np.random.default_rng(5)
    first = _cylinder_view(20000, 0.0, 2 * np.pi, R, rng)
    second = _cylinder_view(2500, 0.0, 2 * np.pi / 3, R, rng, offset=0.4)
    alone = Slicer(cloud_from_array(first))
    assert alone.robust == 0.0 and alone.resolved["robust"] == 0.0
    merged = Slicer(cloud_from_array(np.vstack([first, second])))
    assert merged.robust > 0 and merged.noise_tail > 0.02
    for layer in merged.slice_at([-4.0, 0.0, 4.0], workers=1):
        assert len(layer.contours) == 1 and layer.contours[0].closed
        s = layer.contours[0].sample(4000)
        ang = np.mod(np.arctan2(s[:, 1], s[:, 0]), 2 * np.pi)
        err = np.hypot(s[:, 0], s[:, 1]) - R
        in_second = (ang > 0.3) & (ang < 2 * np.pi / 3 - 0.3)
        assert abs(err[in_second].mean()) < 0.07  # least squares: 0.10
        assert np.abs(err[ang > 2 * np.pi / 3 + 0.3]).max() < 0.08  # one view: noise only


def test_robust_surfels_are_off_when_the_views_are_known():
    """With view directions the incidence weighting handles disagreeing views; robust surfels stay off."""
    R = 30.0
    rng = np.random.default_rng(5)
    first = _cylinder_view(20000, 0.0, 2 * np.pi, R, rng)
    second = _cylinder_view(2500, 0.0, 2 * np.pi / 3, R, rng, offset=0.4)
    pts = np.vstack([first, second])
    views = np.zeros_like(pts)
    views[:, :2] = pts[:, :2] / np.hypot(pts[:, 0], pts[:, 1])[:, None]
    with_views = Slicer(cloud_from_array(pts, views=views))
    assert with_views.noise_tail > 0.02 and with_views.robust == 0.0
    off = Slicer(cloud_from_array(pts, views=views), SliceParams(incidence_power=0.0))
    assert off.robust > 0  # views given but not used: the robust fit again


@pytest.mark.parametrize("field, bad, words", [
    ("neighbours", 0, "must be 6 or more"), ("band", -1.0, "must be more than 0"),
    ("attenuation", 0.0, "must be more than 0"), ("smooth", float("nan"), "must be 0 or more"),
    ("max_normal_z", 1.5, "must be above 0 and at most 1"), ("reach", float("inf"), "must be more than 0"),
    ("neighbours", 5000, "is more than the cloud's 2,000 points")])
def test_slice_params_out_of_range_are_refused_from_python(field, bad, words):
    """The command line's ranges hold for Python callers (a CadQuery script) too: one InputError that
    names the field (and the cloud, where its size matters), before any work (before: a numpy error
    deep in the fit, or empty layers with band -1)."""
    cloud = cloud_from_array(Sphere(20.0).sample(2000, seed=1))
    with pytest.raises(InputError, match=rf"SliceParams\.{field} .*{words}") as err:
        Slicer(cloud, SliceParams(**{field: bad}))
    assert err.value.hint


BUNNY_SCANS = Path(__file__).resolve().parents[2] / "shared" / "data" / "bunny-scans" / "bun.conf"


@pytest.mark.skipif(not BUNNY_SCANS.exists(), reason="the bunny scans are not there")
def test_bunny_contours_stay_on_the_scan_at_its_flat_base():
    """Real scans: at z 34.53 mm (through the bunny's flat base) no contour is drawn across a hole in the scan.

    The rim of the base casts votes 3-4 mm sideways there, and a contour
    was closed over a 10 mm hole in the scan of the base's cavity wall, 3.6 mm
    from any scanned point (the bench's contour -> reference max, 9.3 mm).
    Every point of every contour is now within the separation tolerance of
    the scan (the other 49 bench planes stay within 0.8 mm, with or without).
    """
    from thicklayer.core.io import read_cloud

    cloud = read_cloud(BUNNY_SCANS, units="m", axis="y")
    slicer = Slicer(cloud)
    z = 34.53
    layer = slicer.slice_at([z], workers=1)[0]
    assert sum(c.length() for c in layer.contours) > 300.0  # the base's walls are there (about 400 mm)
    s = np.vstack([c.sample(max(200, int(c.length() / 0.1))) for c in layer.contours])
    d, _ = slicer.tree.query(np.column_stack([s, np.full(len(s), z)]))
    assert d.max() <= slicer.params.separation
