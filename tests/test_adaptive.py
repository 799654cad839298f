"""Slabs from a tolerance and a stock list (thicklayer.planning.adaptive, build_part(tolerance=, stock=)).

The planner tests use surfaces of revolution whose sections are exact circles (an analytic sampler,
no slicer), so the deviation each slab thickness leaves is known in closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from thicklayer.core.types import Contour
from thicklayer.errors import InputError
from thicklayer.planning.adaptive import RELIEF_AIM, RELIEF_MAX, AdaptivePlanner


def circle(r: float, n: int = 96) -> Contour:
    t = np.arange(n) / n * 2 * np.pi
    # poles on a circle of radius 3 r / (2 + cos(2 pi / n)): the uniform cubic is round to ~1e-6 r
    p = 3 * r / (2 + np.cos(2 * np.pi / n)) * np.c_[np.cos(t), np.sin(t)]
    return Contour(3, np.arange(-3, n + 4, dtype=float), np.vstack([p, p[:3]]), True, False)


def revolution(radius, z0: float, z1: float, n: int = 3000, seed: int = 0):
    """(sampler, points) of the surface of revolution r = radius(z), z0 <= z <= z1."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(z0, z1, n)
    t = rng.uniform(0, 2 * np.pi, n)
    r = radius(z)
    pts = np.column_stack([r * np.cos(t), r * np.sin(t), z])

    def sampler(zs):
        return [[circle(float(radius(np.array([z]))[0]))] if z0 - 1e-9 <= z <= z1 + 1e-9 and
                radius(np.array([z]))[0] > 0.5 else [] for z in np.asarray(zs, float)]

    return sampler, pts


def sphere_sag(R: float, chord: float) -> float:
    """Largest distance from a sphere of radius R to a chord of it of length ``chord``."""
    return R - math.sqrt(R * R - chord * chord / 4)


def test_hemisphere_thicknesses_follow_the_exact_sag():
    R, tol = 60.0, 0.3
    sampler, pts = revolution(lambda z: np.sqrt(np.maximum(R * R - z * z, 0.0)), 0.0, R)
    plan = AdaptivePlanner(sampler, pts, "slanted", tolerance=tol, step=0.5).plan(costs=False)
    rad = lambda z: math.sqrt(max(R * R - z * z, 0.0))  # noqa: E731
    sags = [sphere_sag(R, math.hypot(s.z1 - s.z0, rad(s.z1) - rad(s.z0))) for s in plan.slabs]
    inner = plan.slabs[:-1]  # the last holds the pole (capped flat where the sections end)
    # every slab within the tolerance by its exact sag, and none wasted: one grid step thicker
    # (0.5 mm) would cost less than 15 % more sag, so each is at least 0.7 of the tolerance
    assert all(sag <= tol * 1.02 for sag in sags[:-1]), sags
    assert all(sag >= 0.7 * tol for sag in sags[:-2]), sags
    # the estimate is the measured p99 of the points against the ruled band: just under the sag
    for s, sag in zip(inner, sags):
        assert 0.85 * sag <= s.estimate <= sag * 1.02 + 1e-3
    # thinner where the surface is flatter (towards the pole), as the chord rule says
    th = np.array([s.thickness for s in inner])
    assert np.all(np.diff(th) <= 0.5 + 1e-9) and th[0] > 2.5 * th[-1], th
    assert th[0] == pytest.approx(math.sqrt(8 * R * tol), abs=1.0)  # the equator: a chord of sqrt(8 R tol)


def test_vertical_cone_slabs_follow_the_slope():
    """Prisms on a double cone: the step a prism leaves is k h / 2 (k = dr/dz), so h = 2 tol / k."""
    tol = 1.5

    def radius(z):
        return np.where(z < 40.0, 60.0 - 0.3 * z, 48.0 - 0.6 * (z - 40.0))

    sampler, pts = revolution(radius, 0.0, 60.0, n=4000)
    plan = AdaptivePlanner(sampler, pts, "vertical", tolerance=tol, step=0.5).plan(costs=False)
    steep = [s.thickness for s in plan.slabs if s.z1 <= 40.0]
    flat = [s.thickness for s in plan.slabs if s.z0 >= 40.0][:-1]
    assert steep and flat
    assert all(0.85 * 2 * tol / 0.3 <= h <= 1.02 * 2 * tol / 0.3 for h in steep), steep
    assert all(0.85 * 2 * tol / 0.6 <= h <= 1.02 * 2 * tol / 0.6 for h in flat), flat
    assert max(s.estimate for s in plan.slabs) <= tol


def test_cylinder_takes_the_thickest_stock():
    sampler, pts = revolution(lambda z: np.full_like(z, 40.0), 0.0, 100.0, n=800)
    plan = AdaptivePlanner(sampler, pts, "slanted", tolerance=0.2, stock=[6, 12, 25]).plan()
    assert [s.stock for s in plan.slabs] == [25.0] * 4
    assert np.allclose(plan.thicknesses, 25.0) and plan.planes[0] == pts[:, 2].min()
    assert plan.floor_points == 0  # the top slab's side runs to where the sections end
    assert max(s.estimate for s in plan.slabs) < 0.05  # a ruled side is the cylinder
    assert plan.stock_count() == {25.0: 4}


def test_stock_that_cannot_meet_the_tolerance_names_the_slab_and_a_stock_that_would():
    R = 60.0
    sampler, pts = revolution(lambda z: np.sqrt(np.maximum(R * R - z * z, 0.0)), 0.0, R, n=1500)
    with pytest.raises(InputError) as e:
        AdaptivePlanner(sampler, pts, "slanted", tolerance=0.3, stock=[25, 50]).plan()
    msg = str(e.value)
    assert "the slab from z 0.0" in msg and "thinnest, 25 mm" in msg and "would meet it" in msg
    would = float(msg.split("; ")[1].split(" mm")[0])
    assert sphere_sag(R, math.hypot(would, R - math.sqrt(R * R - would * would))) <= 0.3 * 1.02  # it does
    assert would < 25


def test_stock_plan_at_a_count_is_the_most_accurate_and_uses_only_stock():
    R = 60.0
    sampler, pts = revolution(lambda z: np.sqrt(np.maximum(R * R - z * z, 0.0)), 0.0, R, n=1200)
    planner = AdaptivePlanner(sampler, pts, "slanted", stock=[6, 12, 18, 24])
    plan = planner.plan(count=5)
    assert len(plan.slabs) <= 5 and set(plan.thicknesses.round(6)) <= {6.0, 12.0, 18.0, 24.0}
    worst = max(s.estimate for s in plan.slabs)
    # five slabs of 12 (the only equal split) leave a worse worst slab: the surface flattens upwards
    equal = max(planner.figure(k, k + 12) for k in range(0, 60, 12))
    assert worst < 0.8 * equal
    assert plan.thicknesses[0] > min(plan.thicknesses[1:])  # thinner towards the pole


def test_bad_stock_and_tolerance_are_refused():
    sampler, pts = revolution(lambda z: np.full_like(z, 40.0), 0.0, 50.0, n=500)
    for kw, word in (({"stock": [6, -1]}, "positive"), ({"stock": ["a"]}, "list of thicknesses"),
                     ({"tolerance": 0.0}, "tolerance"), ({"tolerance": float("nan")}, "tolerance")):
        with pytest.raises(InputError, match=word):
            AdaptivePlanner(sampler, pts, "slanted", **({"tolerance": 0.5} | kw))


@pytest.mark.slow  # a real build, measured and (where a slab fails) rebuilt: 37-58 s on the shared 2 cores
def test_unequal_slab_build_is_closed_valid_and_within_the_tolerance():
    """A real build of a sphere to a tolerance: unequal slabs, one closed genus-0 body, measured within it."""
    from thicklayer.build import build_part
    from thicklayer.core.analytic import Sphere
    from thicklayer.core.io import cloud_from_array

    tol = 1.0
    cloud = cloud_from_array(Sphere(25.0).sample(1500, seed=5))
    part = build_part(cloud, tolerance=tol, sides="slanted")
    th = part.thicknesses
    assert np.ptp(th) > 1.0 and part.layer_height is None  # unequal
    assert part.bodies == 1 and part.genus == 0
    assert all(s.isValid() for slab in part.slabs for s in slab.solids)
    ball = 4 / 3 * math.pi * 25.0 ** 3
    # the ruled sides are chords of the sphere, inside it by at most the tolerance
    assert ball - 4 * math.pi * 25.0 ** 2 * tol < part.volume < ball
    plan = part.adaptive
    assert [s.thickness for s in plan.slabs] == pytest.approx(list(th))
    measured = [s.measured for s in plan.slabs]
    assert all(m is not None and m <= tol for m in measured), measured
    # the measurement is the real deviation report's: p99 per slab of every cloud point, the
    # floor (points beyond the tolerance even with the thinnest slabs: the poles past the last
    # section the slicer sees) aside, and the floor is small
    rep = part.deviation(cloud)
    from scipy.spatial import cKDTree
    floor = np.zeros(len(cloud.points), bool)
    if len(plan.floor_xyz):
        floor = cKDTree(plan.floor_xyz).query(cloud.points)[0] == 0
    assert floor.sum() <= 0.02 * len(floor)
    for i in range(len(part.slabs)):
        d = rep.distances[(rep.slab_of_point == i) & ~floor]
        assert np.percentile(d, 99) <= tol * 1.001


@pytest.mark.parametrize("argv, needle", [
    (["--tolerance", "0.5", "--layer-height", "5"], "give --layer-height (equal slabs) or --tolerance"),
    (["--stock", "6,x"], "--stock: 'x' is not a thickness in mm"),
    (["--stock", "6,-2", "--tolerance", "1"], "--stock: thicknesses must be positive"),
    (["--stock", "6,9"], "--stock needs --tolerance MM"),
    (["--tolerance", "0"], "--tolerance must be a positive number of mm"),
    (["--tolerance", "1", "--stock", "6", "--layers", "4"], "give --tolerance or --layers with --stock"),
])
def test_build_refuses_bad_tolerance_and_stock_options(capsys, tmp_path, clouds, argv, needle):
    from test_cli import leftovers, one_error_line, run

    from thicklayer import cli

    rc, out, err = run(capsys, "build", clouds.sphere, "-o", tmp_path / "p.step", *argv)
    assert rc == cli.EXIT_CODES["input"], err
    assert needle in one_error_line(err) and leftovers(tmp_path) == []


@pytest.mark.slow  # a real build: 29 s on the shared 2 cores
def test_build_with_tolerance_and_stock_on_the_command_line(capsys, tmp_path):
    """End to end: every slab a stock thickness, each slab's thickness and stock in the report."""
    from test_cli import run

    from thicklayer.core.analytic import Sphere

    src = tmp_path / "ball.xyz"
    np.savetxt(src, Sphere(25.0).sample(1500, seed=5), fmt="%.7g")
    report = tmp_path / "r.json"
    rc, out, err = run(capsys, "build", src, "-o", tmp_path / "p.step", "--tolerance", "1.0", "--stock", "6,9,12",
                       "--report", report)
    assert rc == 0, err
    import json

    d = json.loads(report.read_text())
    assert {s["stock_mm"] for s in d["slabs"]} <= {6.0, 9.0, 12.0}
    assert all(abs(s["thickness_mm"] - s["stock_mm"]) < 1e-9 for s in d["slabs"])
    assert d["layer_height_mm"] is None or len({s["thickness_mm"] for s in d["slabs"]}) == 1
    plan = d["adaptive"]
    assert plan["tolerance_mm"] == 1.0 and all(s["measured_mm"] <= 1.0 for s in plan["slabs"])
    assert "x 6 mm" in out or "x 9 mm" in out or "x 12 mm" in out  # the sheets per stock, in the summary


def test_an_end_the_sections_miss_gives_finite_figures_not_nan():
    """Points below the lowest height the sampler sees are infinitely far from a slab with nothing
    sliced; np.percentile interpolates across such infinities to NaN (a RuntimeWarning, then a crash in
    the planner's guesses: seen planning an L-bracket along one axis). The figures are the percentile
    or inf, and the plan is made."""
    rng = np.random.default_rng(0)
    z, t = rng.uniform(0, 30, 3000), rng.uniform(0, 2 * np.pi, 3000)
    pts = np.column_stack([20 * np.cos(t), 20 * np.sin(t), z])
    for blind in (0.7, 2.5):
        def sampler(zs, blind=blind):
            return [[] if zz <= blind else [circle(20.0)] for zz in np.asarray(zs, float)]

        plan = AdaptivePlanner(sampler, pts, "slanted", tolerance=0.5).plan()
        assert all(np.isfinite(s.estimate) and s.estimate <= 0.5 for s in plan.slabs)
        assert 0 < plan.floor_points < 0.15 * plan.points  # the blind end's points, counted, not chased
        assert plan.planes[0] <= pts[:, 2].min() + 1e-9 and plan.planes[-1] >= pts[:, 2].max() - 1e-9


def test_a_thinnest_slab_beyond_the_tolerance_sets_its_points_aside_not_chased():
    """A shelf (the radius falls by 30 mm over about 6 mm of height, a surface leaning nearly flat):
    no 3 mm slab with a ruled side across it is within 0.3 mm, and where a point lands within it
    depends on where the planes fall. The plan's thinnest slabs there set their points beyond the
    tolerance aside (counted per slab, said in the summary) instead of reporting slabs at p99 0.65
    to 0.9 mm (the plan before); everywhere else nothing is set aside."""
    sampler, pts = revolution(lambda z: 45.0 - 15.0 * np.tanh((z - 30.0) / 1.5), 0.0, 60.0, n=4000, seed=1)
    plan = AdaptivePlanner(sampler, pts, "slanted", tolerance=0.3).plan(costs=False)
    assert all(s.estimate <= 0.3 for s in plan.slabs), [s.estimate for s in plan.slabs]
    shelf = [s for s in plan.slabs if s.z1 > 24.0 and s.z0 < 36.0 and s.floor]
    assert shelf and all(s.thickness == pytest.approx(3.0) for s in shelf)
    assert all(s.floor == 0 for s in plan.slabs if s.z1 <= 24.0 or s.z0 >= 36.0)
    assert 0 < plan.thin_floor_points <= plan.floor_points == sum(s.floor for s in plan.slabs)
    assert plan.floor_points < 0.15 * len(pts)
    assert np.all(np.abs(plan.floor_xyz[:, 2] - 30.0) < 6.0)  # the shelf's points only
    assert "left by a thinnest slab of this plan" in " ".join(plan.summary())
    assert plan.to_dict()["thin_floor_points"] == plan.thin_floor_points


def test_planted_outliers_are_counted_and_not_chased():
    """1.3 % scanner outliers 3 to 8 mm off a hemisphere: every one counted in the floor, the plan's
    planes exactly those of the clean cloud (the outliers never make a slab thinner)."""
    R, tol = 60.0, 0.3
    radius = lambda z: np.sqrt(np.maximum(R * R - z * z, 0.0))  # noqa: E731
    sampler, pts = revolution(radius, 0.0, R, n=3000)
    clean = AdaptivePlanner(sampler, pts, "slanted", tolerance=tol, step=0.5).plan(costs=False)
    rng = np.random.default_rng(7)
    z, t, off = rng.uniform(2.0, 50.0, 40), rng.uniform(0, 2 * np.pi, 40), rng.uniform(3.0, 8.0, 40)
    r = radius(z) + off
    outliers = np.column_stack([r * np.cos(t), r * np.sin(t), z])
    plan = AdaptivePlanner(sampler, np.vstack([pts, outliers]), "slanted", tolerance=tol, step=0.5).plan(costs=False)
    assert np.array_equal(plan.planes, clean.planes)
    floor = {tuple(p) for p in plan.floor_xyz}
    assert all(tuple(p) in floor for p in outliers) and plan.floor_points - clean.floor_points == 40
    assert all(s.estimate <= tol for s in plan.slabs)
    assert any("40" in line or str(plan.floor_points) in line for line in plan.summary())


def test_points_set_aside_on_the_estimate_are_measured_again():
    """The build decides: points a thinnest slab set aside on the estimate are back in the figures
    where the built part brings them within the tolerance, and set aside again where it does not."""
    sampler, pts = revolution(lambda z: 45.0 - 15.0 * np.tanh((z - 30.0) / 1.5), 0.0, 60.0, n=4000, seed=1)
    planner = AdaptivePlanner(sampler, pts, "slanted", tolerance=0.3)
    plan = planner.plan(costs=False)
    base = plan.floor_points - plan.thin_floor_points
    assert plan.thin_floor_points > 0
    # a build within 0.1 mm everywhere but the two-partition floor: nothing else is set aside
    d = np.where(planner.floor & ~planner.thin_floor, 5.0, 0.1)
    assert planner.verify(plan, d, 0.3) is False
    assert plan.thin_floor_points == 0 and plan.floor_points == base == sum(s.floor for s in plan.slabs)
    assert all(s.measured == pytest.approx(0.1) for s in plan.slabs)
    # a build as bad as the estimate: the thinnest slabs' points beyond it are aside again, the rest within
    est = np.concatenate([planner.distances(int(round((s.z0 - planner.z0) / planner.step)),
                                            int(round((s.z1 - planner.z0) / planner.step))) for s in plan.slabs])
    planner.verify(plan, est, 0.3)
    assert plan.thin_floor_points > 0 and all(s.measured <= 0.3 for s in plan.slabs if s.thickness <= 3.0)


@pytest.mark.slow  # the bundled bunny planned, built and measured: 6.5 min on the 2 cores shared with the bench
def test_bunny_build_to_a_tolerance_measures_within_it():
    """The bundled bunny (real merged scans, open base) built to p99 2 mm with slanted sides: every
    slab's measured p99 (the build's own deviation report, the floor aside) within it, the floor
    small and said, and fewer slabs than 0.6 x the 3 mm layers (bench/adaptive.py measured 27 slabs; uniform
    4 mm slabs, 39, meet 2 mm, 5 mm ones do not: 2.06 mm)."""
    from pathlib import Path

    from scipy.spatial import cKDTree

    from thicklayer.build import build_part
    from thicklayer.core.io import read_cloud

    tol = 2.0
    cloud = read_cloud(Path(__file__).resolve().parents[1] / "samples" / "bunny.ply", axis="y")
    part = build_part(cloud, tolerance=tol, sides="slanted")
    plan = part.adaptive
    assert all(s.measured is not None and s.measured <= tol for s in plan.slabs), [s.measured for s in plan.slabs]
    height = np.ptp(cloud.points[:, 2])
    assert len(part.slabs) <= 0.6 * math.ceil(height / 3.0)
    assert plan.floor_points <= 0.03 * plan.points
    assert any("counted, not chased" in line for line in plan.summary()) or plan.floor_points == 0
    rep = part.deviation(cloud)  # every cloud point, not only the planner's: the same figure
    floor = cKDTree(plan.floor_xyz).query(cloud.points)[0] == 0 if len(plan.floor_xyz) else np.zeros(len(rep.distances), bool)
    for i in range(len(part.slabs)):
        d = rep.distances[(rep.slab_of_point == i) & ~floor]
        assert np.percentile(d, 99) <= tol * 1.1, i  # the planner measures a 20,000-point subsample


def _grid(planner, z: float) -> int:
    return int(round((z - planner.z0) / planner.step))


def test_a_build_measured_under_its_estimate_is_replanned_with_fewer_slabs():
    """Measured relief: where a build measured every slab at half its estimate, the next plan lays
    fewer, thicker slabs there (the estimate taken as that much high), and none where no build
    measured (a slab reaching past the relieved range gets no relief)."""
    R, tol = 40.0, 0.3
    sampler, pts = revolution(lambda z: np.sqrt(np.maximum(R * R - z * z, 0.0)), 0.0, R, n=1500)
    planner = AdaptivePlanner(sampler, pts, "slanted", tolerance=tol, step=0.5)
    plan = planner.plan(costs=False)
    est = np.concatenate([planner.distances(_grid(planner, s.z0), _grid(planner, s.z1)) for s in plan.slabs])
    assert planner.verify(plan, 0.5 * est, tol) is False  # a build at half the estimate: within it
    assert planner.relieve(plan, tol) is True
    relieved = planner.plan(costs=False)
    assert len(relieved.slabs) <= 0.85 * len(plan.slabs), (len(plan.slabs), len(relieved.slabs))
    # where the relieved plan's slabs lie in the relieved range, their estimates stay within the relief
    for s in relieved.slabs:
        assert s.estimate <= tol * RELIEF_MAX * RELIEF_AIM * 1.001
    # a slab over relieved and unrelieved heights: no relief; penalties still win over reliefs
    half = _grid(planner, plan.slabs[1].z0)
    planner.reliefs = [(plan.slabs[0].z0, plan.slabs[0].z1, 1.5)]
    assert planner._scale(0, half) == 1.5 and planner._scale(0, half + 1) == 1.0
    planner.penalties = [(plan.slabs[0].z0, plan.slabs[0].z1, 0.8)]
    assert planner._scale(0, half) == 0.8
    # nothing to relieve where the build measured as high as the estimate
    p2 = AdaptivePlanner(sampler, pts, "slanted", tolerance=tol, step=0.5)
    plan2 = p2.plan(costs=False)
    est2 = np.concatenate([p2.distances(_grid(p2, s.z0), _grid(p2, s.z1)) for s in plan2.slabs])
    p2.verify(plan2, est2, tol)
    assert p2.relieve(plan2, tol) is False


def test_a_relieved_plan_is_kept_only_if_its_build_measures_within_the_tolerance(monkeypatch):
    """build_part's relief round (thicklayer.build._relieved) with the build replaced by a model:
    a build whose deviation is a fixed fraction of the planner's estimate. At 0.5 x the relieved
    plan (fewer slabs) is built, measured and kept; at 2.4 x, beyond the relief (the relieved slabs
    measure over the tolerance) the first build stays, whatever the rounds."""
    import thicklayer.build as build

    R, tol = 40.0, 0.3
    sampler, pts = revolution(lambda z: np.sqrt(np.maximum(R * R - z * z, 0.0)), 0.0, R, n=1500)

    def run(factor_first: float, factor_relieved: float):
        planner = AdaptivePlanner(sampler, pts, "slanted", tolerance=tol, step=0.5)
        plan = planner.plan(costs=False)
        built = []

        class FakePart:
            def __init__(self, planes):
                self.planes, self.timings = np.asarray(planes), {}
                f = factor_first if not built else factor_relieved
                d = np.zeros(len(planner.points))
                for a, b in zip(self.planes[:-1], self.planes[1:]):
                    sl = planner._span(_grid(planner, a), _grid(planner, b))
                    d[sl] = f * planner.distances(_grid(planner, a), _grid(planner, b))
                self.d = d
                built.append(len(self.planes) - 1)

            def deviation(self, points):
                return type("Rep", (), {"distances": self.d})()

        first = FakePart(plan.planes)
        assert planner.verify(plan, first.d, tol) is False
        monkeypatch.setattr(build, "build_part", lambda source, planes, **kw: FakePart(planes))
        part, kept, _ = build._relieved(None, planner, first, plan, tol, 2, 0.0, {})
        return plan, part, kept, built

    plan, part, kept, built = run(0.5, 0.5)
    assert len(kept.slabs) < len(plan.slabs) and part is not None and kept.relieved >= 1
    assert all(s.measured <= tol for s in kept.slabs)
    assert any("measured relief" in n for n in kept.notes)
    plan, part, kept, built = run(0.5, 2.4)  # the relieved builds measure 2.4 x the estimate
    assert kept is plan and len(built) >= 2  # tried, measured beyond the tolerance, not kept
    assert all(s.measured <= tol for s in kept.slabs)
