"""The benchmark family's own pieces (bench/implicit.py, bench/family.py scoring): exact truth, fair scoring."""

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("contourpy")
BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import family  # noqa: E402
from implicit import Blob, Superquadric, implicit_section, sample, trim_to_kept  # noqa: E402

from thicklayer.core.analytic import Ellipsoid, Polyline  # noqa: E402
from thicklayer.core.types import Layer  # noqa: E402


def test_superquadric_samples_are_on_the_surface_and_area_uniform():
    # p = q = 2 is the ellipsoid: its exact area-uniform sampler gives the share of points in |z| > c/2;
    # the raw radial projection (without the rejection weights) puts 0.66 of its points there, not 0.57
    sq = Superquadric(60.0, 40.0, 30.0, 2.0, 2.0)
    pts = sample(sq, 40_000, 0.0, np.random.default_rng(3))
    assert np.abs(sq.implicit(pts)).max() < 1e-12
    ref = Ellipsoid(60.0, 40.0, 30.0).sample(40_000, seed=4)
    share, share_ref = [(np.abs(p[:, 2]) > 15.0).mean() for p in (pts, ref)]
    assert abs(share - share_ref) < 0.012  # 3 sigma of the difference of two 40k shares near 0.57


def test_superquadric_section_is_exact():
    sq = Superquadric(60.0, 40.0, 30.0, 2.0, 2.0)
    z = 12.0
    loops = implicit_section(sq, np.eye(3), z, 0.02)
    assert len(loops) == 1 and loops[0][1]
    q = loops[0][0]
    s = np.sqrt(1 - (z / 30.0) ** 2)
    # on the ellipse x^2/(60 s)^2 + y^2/(40 s)^2 = 1 to 1e-9, spaced 0.02 mm
    assert np.abs(np.hypot(q[:, 0] / (60 * s), q[:, 1] / (40 * s)) - 1).max() < 1e-9
    step = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert step.max() < 0.025


def test_blob_of_one_sphere_is_the_sphere():
    b = Blob([[1.0, -2.0, 0.5]], [20.0], blend=3.0)
    pts = sample(b, 5_000, 0.0, np.random.default_rng(1))
    assert np.abs(np.linalg.norm(pts - [1.0, -2.0, 0.5], axis=1) - 20.0).max() < 1e-9
    (q, closed), = implicit_section(b, np.eye(3), 10.5, 0.05)
    assert closed and np.abs(np.linalg.norm(q - [1.0, -2.0], axis=1) - np.sqrt(400 - 100)).max() < 1e-9


def test_trim_to_kept_opens_a_loop_at_a_cut():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    circle = np.column_stack([np.cos(t + 1.0), np.sin(t + 1.0)]) * 10
    pieces = trim_to_kept([(circle, True)], lambda q: q[:, 0] < 5.0)
    assert len(pieces) == 1 and not pieces[0][1]
    p = pieces[0][0]
    assert (p[:, 0] < 5.0).all() and p[:, 0].max() > 4.8  # one run, ending at the cut on both sides
    assert len(trim_to_kept([(circle, True)], lambda q: q[:, 0] < 20.0)[0][0]) == 400


def _case(truth):
    return {"truth": [truth], "z_range": (-10.0, 10.0)}


def test_open_contours_at_a_cut_are_not_defects():
    t = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    circle = np.column_stack([np.cos(t), np.sin(t)]) * 10
    cut = trim_to_kept([(circle, True)], lambda q: q[:, 0] < 5.0)
    # the slicer's answer on the cut cloud: the open arc, and a chord closing the gap would be unscored
    layer = Layer(0, 0.0, [Polyline(cut[0][0], False)])
    s = family.score_case([layer], _case(cut))
    assert s["open_contours"] == 0 and s["missing_loops"] == 0 and s["max"] < 1e-3
    # the same open arc where the truth is the whole closed circle: an open contour and a missing piece
    s = family.score_case([layer], _case([(circle, True)]))
    assert s["open_contours"] == 1 and s["ref_to_contour_max"] > 4.0


def test_targets_and_peer_ratio():
    good = {"p95": 0.02, "max": 0.2, "ref_to_contour_p95": 0.03, "ref_to_contour_max": 0.25, "missing_layers": 0,
            "open_contours": 0, "missing_loops": 0}
    assert family.meets_target(good, "clean CAD")
    assert not family.meets_target({**good, "open_contours": 1}, "clean CAD")
    assert not family.meets_target({**good, "ref_to_contour_max": 0.31}, "clean CAD")
    assert family.meets_target({**good, "p95": 0.09}, "0.1 mm noise")
    assert family.meets_target({**good, "max": float("inf")}, "clean smooth/real") is False
    assert family.meets_target(good, "noise over 0.1 mm") is None
    peer = {**good, "p95": 0.01, "ref_to_contour_max": 0.5}
    rp, rm = family.peer_ratios(good, peer)
    assert rp == pytest.approx(2.0) and rm == pytest.approx(1.0)
