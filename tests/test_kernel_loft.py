"""Lofts you can trust: compatible sections, twisted or mismatched ones refused, every check armed."""

from __future__ import annotations

import time

import numpy as np
import pytest

from thicklayer.core.bspline import fit_closed_bspline
from thicklayer.errors import LoftError
from thicklayer.kernel import occ
from thicklayer.kernel.plan import SlabPlan
from thicklayer.kernel.slabs import build_slabs
from thicklayer.kernel.timeout import KernelProcess
from thicklayer.planning.params import BuildParams
from thicklayer.planning.patches import Chain, PieceSpec, SolidSpec, prism, ruled
from thicklayer.planning.sections import Section, align, check_pair, curve_area, refit


def _ellipse(a, b, z, n_poles=64, phase=0.0, n=400, hole=False):
    t = phase + 2 * np.pi * np.arange(n) / n
    pts = np.column_stack([a * np.cos(t), b * np.sin(t)])
    c = fit_closed_bspline(pts[::-1] if hole else pts, n_poles=n_poles)
    c.hole = hole
    return Section.from_contour(c, z, 128, f"ellipse at {z:g}")


def test_refit_keeps_the_curve_and_makes_areas_exact():
    c = fit_closed_bspline(np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 500, endpoint=False)),
                                            np.sin(np.linspace(0, 2 * np.pi, 500, endpoint=False))]) * 30,
                           n_poles=40)
    poles, err = refit(c, 96)
    assert err < 1e-4
    dense = Section(0.0, poles, False, 0.0).polygon(200)
    assert curve_area(poles) == pytest.approx(0.5 * float(np.dot(dense[:, 0], np.roll(dense[:, 1], -1))
                                                          - np.dot(dense[:, 1], np.roll(dense[:, 0], -1))),
                                              rel=1e-7)


def test_sections_are_made_compatible_direction_and_seam():
    lower = _ellipse(40, 25, 0.0)
    # the same ellipse, its contour started a third of the way round and run clockwise
    t = 2 * np.pi / 3 + 2 * np.pi * np.arange(400) / 400
    c = fit_closed_bspline(np.column_stack([38 * np.cos(-t), 24 * np.sin(-t)]), n_poles=64)
    upper = Section.from_contour(c, 10.0, 128, "upper")  # reversed to counter-clockwise here
    assert curve_area(upper.poles) > 0
    with pytest.raises(LoftError, match="twisted"):
        check_pair(lower, upper, 0.05, "test")
    check_pair(lower, align(lower, upper), 0.05, "test")  # lined up: accepted


def test_twisted_sections_are_refused_before_lofting():
    lower = _ellipse(40, 25, 0.0)
    upper = _ellipse(40, 25, 10.0).rolled(40)  # a quarter turn and more out of line
    with pytest.raises(LoftError, match="twisted"):
        Chain([lower, upper], 1, align=False)
    Chain([lower, upper], 1)  # aligned by the chain itself: fine


def test_mismatched_directions_are_refused():
    lower = _ellipse(40, 25, 0.0)
    upper = _ellipse(40, 25, 10.0)
    flipped = Section(upper.z, upper.poles[::-1].copy(), False, upper.area, "flipped")
    with pytest.raises(LoftError, match="opposite"):
        check_pair(lower, flipped, 0.05, "test")


def test_a_twisted_loft_passes_the_kernel_but_not_the_prismatoid_check():
    """The OCCT #1315 / CadQuery #520 case: valid solid, wrong volume; the slab check catches it."""
    lower = _ellipse(40, 25, 0.0)
    upper = _ellipse(40, 25, 10.0).rolled(64)  # half a turn: the loft pinches to a waist
    piece = PieceSpec(ruled(lower, upper), [], "twisted piece")
    solid = occ.piece_solid(piece, 1e-5, 0.05, 1.0)  # the kernel is happy with it
    assert occ.check_solid(solid, "twisted", "") > 0
    frustum = 10.0 / 3 * (lower.area + upper.area + np.sqrt(lower.area * upper.area))
    plan = SlabPlan(0, 0.0, 10.0, [SolidSpec([piece], "twisted", "loft")], frustum, perimeter=0.0)
    with pytest.raises(LoftError, match=r"layer 0 .*prismatoid"):
        build_slabs([plan], BuildParams(kernel_timeout=30))


def test_straight_loft_volume_matches_the_frustum():
    lower, upper = _ellipse(40, 25, 0.0), _ellipse(30, 18.75, 12.0)
    piece = PieceSpec(ruled(lower, align(lower, upper)), [], "frustum")
    frustum = 12.0 / 3 * (lower.area + upper.area + np.sqrt(lower.area * upper.area))
    assert piece.volume() == pytest.approx(frustum, rel=1e-9)
    solid = occ.piece_solid(piece, 1e-5, 0.01, 0.1)
    assert occ.volume(solid, precise=True) == pytest.approx(frustum, rel=1e-6)


def test_piece_with_a_hole_is_one_valid_solid():
    outer = prism(_ellipse(40, 25, 0.0).poles, 0.0, 8.0, False, 3)
    hole = prism(_ellipse(20, 10, 0.0, hole=True).poles, 0.0, 8.0, True, 3)
    piece = PieceSpec(outer, [hole], "ring")
    solid = occ.piece_solid(piece, 1e-5, 0.01, 0.1)
    expected = 8.0 * (np.pi * 40 * 25 - np.pi * 20 * 10)
    assert occ.volume(solid, precise=True) == pytest.approx(expected, rel=1e-3)


def test_a_hole_running_the_wrong_way_is_caught_by_the_kernel_checks():
    outer = prism(_ellipse(40, 25, 0.0).poles, 0.0, 8.0, False, 3)
    wrong = prism(_ellipse(20, 10, 0.0, hole=False).poles, 0.0, 8.0, True, 3)  # counter-clockwise
    with pytest.raises(LoftError):
        occ.piece_solid(PieceSpec(outer, [wrong], "inside out"), 1e-5, 0.01, 0.1)


def _sleep(seconds):
    time.sleep(seconds)
    return seconds


def _fail():
    raise LoftError("layer 7: boom", hint="try something")


def test_kernel_calls_have_a_time_limit():
    with KernelProcess(1.0) as kp:
        with pytest.raises(LoftError, match="layer 3.*did not finish within 1 s"):
            kp.call(_sleep, 30, where="layer 3")
        assert kp.call(_sleep, 0.01, where="layer 4") == 0.01  # a fresh child after the kill


def test_kernel_errors_come_back_with_their_message():
    with KernelProcess(10.0) as kp:
        with pytest.raises(LoftError, match="layer 7: boom"):
            kp.call(_fail, where="layer 7")
