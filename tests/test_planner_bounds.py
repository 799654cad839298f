"""The planner's work is bounded (issue 13, 2.2): a thin lens built at 1 mm ran for more than 8
minutes in the cap bisection with no progress output.

The planner slices sections between the planes to place caps and splits; each distinct height
is now sliced once (contours that end in the same slab share their bisection), counted
(``Planner.work``, at most ``Planner.max_work()``), reported as the ``"planning"`` stage, and
bounded in time (``BuildParams.plan_timeout``: a clear LoftError before the work, not after).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from thicklayer.core.analytic import Ellipsoid
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import SliceParams, Slicer
from thicklayer.errors import LoftError, ThickLayerError
from thicklayer.kernel.plan import Planner
from thicklayer.planning.params import BuildParams

R = 5.0  # mm, radius of each pin's head


@pytest.fixture(scope="module")
def pins():
    """8 small spheres side by side (a bed of pins' heads), sliced at z = 2: all 8 contours end
    inside the slab above and the slab below."""
    rng = np.random.default_rng(4)
    heads = []
    for k in range(8):
        u = rng.normal(size=(500, 3))
        heads.append(u / np.linalg.norm(u, axis=1)[:, None] * R + [20.0 * (k % 4), 20.0 * (k // 4), 0.0])
    slicer = Slicer(cloud_from_array(np.vstack(heads), source="pins.xyz"), SliceParams(close_gaps=True))
    zs = np.array([-6.0, 2.0, 10.0])
    planes = [layer.contours for layer in slicer.slice_at(zs)]
    assert [len(p) for p in planes] == [0, 8, 0]
    return slicer, zs, planes


class Counting:
    """A sampler that counts the heights it is asked for (and can be slow)."""

    def __init__(self, slicer, delay=0.0):
        self.slicer, self.delay, self.heights = slicer, delay, []

    def __call__(self, z_values):
        z_values = np.asarray(z_values, float)
        self.heights += list(z_values)
        time.sleep(self.delay * len(z_values))
        return [layer.contours for layer in self.slicer.slice_at(z_values)]


def test_contours_ending_in_one_slab_share_their_bisection(pins):
    slicer, zs, planes = pins
    sampler = Counting(slicer)
    reports = []
    planner = Planner(zs, planes, "slanted", "mid", BuildParams(), sampler,
                      progress=lambda stage, done, total: reports.append((stage, done, total)))
    plans = planner.plan()
    # each height once: 2 mid-slab sections and, per slab, at most 2**4 - 1 bisection heights
    # for its 8 caps (before: 4 steps x 8 contours = 32 per slab, 66 in all)
    assert len(sampler.heights) == len(set(np.round(sampler.heights, 9))) == planner.work
    assert planner.work <= 2 + 2 * 15 <= planner.max_work()
    assert [r[0] for r in reports] == ["planning"] * len(reports)
    assert [r[1] for r in reports] == sorted(r[1] for r in reports) and reports[-1][1] == planner.work
    assert all(done <= total for _, done, total in reports)
    # every head is capped near its top and its bottom (the slicer loses the last few tenths of a
    # millimetre of a sparse 5 mm sphere's pole; the bisection's resolution is 0.5 mm)
    ends = [(sp.adds[0].outer.z0, sp.adds[0].outer.z1) for p in plans for sp in p.specs]
    assert len(ends) == 16
    tops = [b for a, b in ends if a == pytest.approx(2.0)]
    bottoms = [a for a, b in ends if b == pytest.approx(2.0)]
    assert len(tops) == len(bottoms) == 8
    assert all(R - 1.0 < z < R for z in tops), tops
    assert all(-R < z < -R + 1.0 for z in bottoms), bottoms


def test_planning_that_would_run_past_its_time_limit_stops_before_it(pins):
    slicer, zs, planes = pins
    sampler = Counting(slicer, delay=0.2)
    t = time.perf_counter()
    with pytest.raises(LoftError) as info:
        Planner(zs, planes, "slanted", "mid", BuildParams(plan_timeout=1.0), sampler).plan()
    assert time.perf_counter() - t < 3.0
    msg = str(info.value)
    assert "\n" not in msg
    for part in ("planning the slabs", "the ends of 16 contour(s)", "more section(s) between the planes",
                 "s each", "BuildParams.plan_timeout", "z = 2 mm, has 8 contour(s)",
                 "hint: ", "thicker layer", "another build axis"):
        assert part in msg, (part, msg)
    assert len(sampler.heights) == 2  # the mid-slab sections only: the bisection was not started


def test_a_plane_time_known_beforehand_stops_planning_before_any_slice(pins):
    slicer, zs, planes = pins
    sampler = Counting(slicer)
    with pytest.raises(LoftError, match="plan_timeout"):
        Planner(zs, planes, "slanted", "mid", BuildParams(plan_timeout=5.0), sampler, section_time=10.0)
    assert sampler.heights == []
    # no limit: the same sections are sliced
    Planner(zs, planes, "slanted", "mid", BuildParams(plan_timeout=None), sampler, section_time=10.0)
    assert len(sampler.heights) == 2


def _lens(n, seed, rim):
    """The issue's thin lens, 100 x 100 x 4 mm: a sphere scaled by 50, 50, 2 (points crowd the rim)
    or sampled evenly by area."""
    if rim:
        u = np.random.default_rng(seed).normal(size=(n, 3))
        return u / np.linalg.norm(u, axis=1)[:, None] * [50.0, 50.0, 2.0]
    return Ellipsoid(50.0, 50.0, 2.0).sample(n, seed=seed)


@pytest.mark.parametrize("n, seed, rim, h", [(5000, 0, False, 1.0), (20000, 1, True, 1.47)])
def test_the_thin_lens_builds_in_bounded_time(n, seed, rim, h):
    """Before: refused at the door, or sliced into 100 open contours and planned for over 8 minutes.
    Now it builds in seconds. Its faces lie within 2.3 deg of the planes, where the slicer sees no
    section (the slicer's notes say so), so the slabs stop where the faces flatten out: the part is
    the lens's steep rim, one closed body, its caps within the layer height of the faces."""
    from thicklayer.build import build_part

    pts = _lens(n, seed, rim)
    cloud = cloud_from_array(pts, source="lens.xyz")
    reports = []
    t = time.perf_counter()
    try:
        part = build_part(cloud, layer_height=h, progress=lambda s, d, tot: reports.append((s, d, tot)))
    except ThickLayerError as exc:  # a clear refusal is allowed (one line, with a hint), not at the door
        assert "\n" not in str(exc) and "hint: " in str(exc)
        assert "do not sample a surface" not in str(exc)
        part = None
    wall = time.perf_counter() - t
    assert wall < 60.0
    work = [d for s, d, _ in reports if s == "planning"]
    assert work and max(work) <= 40
    if part is None:
        return
    assert part.bodies == 1 and part.volume > 0
    assert any("near-horizontal face" in note for note in part.notes)
    dev = part.deviation(cloud).overall
    assert dev["p95"] < 1.2 * h and dev["max"] < 1.4 * h   # measured: p95 1.07 / 1.09, max 1.14 / 1.26 mm
