"""Low-twist rulings: the builder pairs the sections of every slanted side, and the wire cuts that side.

A ruled side that joins equal fractions of arc length twists where its two
contours differ in shape; moved by a hot wire's kerf it is no longer ruled.
The builder pairs the sections of each slab's side (``planning.pairing``) so
that the rulings join points with nearly parallel tangents, and the STEP
side, the G-code and its check all use that pairing. Tested on a circle
below an offset, turned ellipse (convex: a developable side exists, the
pairing must find it) and on two real sections of the bundled bunny (slab
9 of 12 mm slabs, where the rulings twisted 133 degrees).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from thicklayer.core.types import Contour, Layer
from thicklayer.fabrication.faces import part_faces
from thicklayer.fabrication.hotwire import Machine, hotwire_program
from thicklayer.fabrication.measure import hausdorff
from thicklayer.planning.pairing import pair, ruling_bow, ruling_twist
from thicklayer.planning.params import BuildParams
from thicklayer.planning.sections import Section, align, pole_count

ROOT = Path(__file__).resolve().parents[1]
REFIT = BuildParams().refit_tolerance
#: the wire's path tolerance (Machine default) plus the 0.05 mm the issue asks of the cut
CUT_MM = 0.05


def ellipse(cx, cy, rx, ry, rot=0.0, n=48) -> Contour:
    t = np.arange(n) / n * 2 * np.pi
    x, y = rx * np.cos(t), ry * np.sin(t)
    p = np.c_[cx + x * np.cos(rot) - y * np.sin(rot), cy + x * np.sin(rot) + y * np.cos(rot)]
    return Contour(3, np.arange(-3, n + 4, dtype=float), np.vstack([p, p[:3]]), True, False)


def circle_and_ellipse():
    return ellipse(0, 0, 30, 30), ellipse(8, 4, 42, 18, rot=0.6)


def test_a_circle_below_a_turned_ellipse_pairs_developably():
    """Both convex: rulings between points of parallel tangents make a developable side. Arc-length
    pairing twists it 45 degrees; the pairing brings that under 5 degrees (what is left is the
    smoothing of the warp and the refit), within the refit tolerance of both contours."""
    c0, c1 = circle_and_ellipse()
    n = pole_count([c0, c1], REFIT, 768)
    lo = Section.from_contour(c0, 0.0, n)
    up = align(lo, Section.from_contour(c1, 12.0, n))
    assert ruling_twist(lo.poles, up.poles, 12.0).max() > 40
    a, b, how = pair(lo, up, REFIT)
    assert how.twist_before > 40 and how.twist_after < 5
    assert ruling_twist(a.poles, b.poles, 12.0).max() == pytest.approx(how.twist_after)
    assert how.bow_after < 0.1 * how.bow_before
    for new, old in ((a, lo), (b, up)):  # the same curves, reparametrised: within the refit tolerance
        assert new.refit_error <= REFIT
        assert hausdorff_poles(new.poles, old.poles) <= REFIT
        assert len(new.poles) >= len(old.poles) and len(new.poles) % len(old.poles) == 0


def test_a_developable_side_is_left_as_it_is():
    """Two circles (a cone): the arc-length pairing is developable already."""
    n = 64
    lo = Section.from_contour(ellipse(0, 0, 30, 30), 0.0, n)
    up = align(lo, Section.from_contour(ellipse(3, 1, 25, 25), 10.0, n))
    a, b, how = pair(lo, up, REFIT)
    assert a is lo and b is up and how.width is None and how.twist_after < 1.0


def hausdorff_poles(p: np.ndarray, q: np.ndarray) -> float:
    from thicklayer.fabrication.curves import Curve

    c = Curve(np.asarray(p, float), 3, False, 0.0)
    return hausdorff(c, Curve(np.asarray(q, float), 3, False, 0.0).sample(64))


@functools.cache
def stacked_part():
    """Three 12 mm slabs: circle, turned ellipse, circle again (each plane section is the top of
    one slab and the bottom of the next)."""
    from thicklayer.build import build_part

    c0, c1 = circle_and_ellipse()
    layers = [Layer(0, 0.0, [c0]), Layer(1, 12.0, [c1]), Layer(2, 24.0, [ellipse(-4, 2, 28, 30)])]
    return build_part(layers, sides="slanted")


def test_stacked_faces_coincide_and_the_union_is_watertight():
    """A plane section is paired twice, for the slab below and the slab above: both face curves
    are the contour to within the refit tolerance, so within twice that of each other; the union
    is one closed body of genus 0 whose volume is the slab meshes' sum."""
    part = stacked_part()
    faces = part_faces(part)
    assert all(p.width is not None for s in part.slabs for p in s.plan.pairings)  # both sides paired
    top, bottom = faces[0].top[0], faces[1].bottom[0]
    assert hausdorff(top, bottom.sample(64)) <= 2 * REFIT
    assert part.genus == 0
    from manifold3d import Error

    from thicklayer.kernel.union import mesh_volume

    assert part.manifold.status() == Error.NoError
    meshes = sum(mesh_volume(s.mesh_vertices, s.mesh_triangles) for s in part.slabs)
    assert part.manifold.volume() == pytest.approx(meshes, rel=1e-6)  # the slabs touch, nothing lost


def test_the_wire_cuts_the_paired_side_at_kerf_1mm():
    """The G-code follows the builder's pairing ruling by ruling: the side it is measured against is
    the STEP side (the slab's patch rows), its twist is the pairing's, and the cut read back keeps
    to 0.05 mm plus half the kerf."""
    part = stacked_part()
    faces = part_faces(part)
    m = Machine(span=300.0, travel_x=3000.0, travel_y=3000.0, kerf=1.0)
    for slab, f in zip(part.slabs, faces):
        (how,) = slab.plan.pairings
        patch = slab.plan.specs[0].adds[0].outer
        side = f.wire[0].outer
        assert np.array_equal(side.bottom.poles, patch.poles[0]) and np.array_equal(side.top.poles, patch.poles[1])
        assert side.twist_deg() == pytest.approx(how.twist_after, abs=0.5)
        assert how.twist_after < 10 < how.twist_before
        prog = hotwire_program(f, m)
        dev = prog.deviation()
        assert dev["outside"] and dev["max_mm"] <= CUT_MM


@pytest.fixture(scope="module")
def bunny_slab9():
    """The bundled bunny's contours on the planes of its slab 9 (12 mm slabs from the lowest point)."""
    from thicklayer.core.io import read_cloud
    from thicklayer.core.slicer import SliceParams, Slicer

    cloud = read_cloud(ROOT / "samples" / "bunny.ply", axis="y")
    z0 = float(cloud.points[:, 2].min()) + 9 * 12.0
    layers = Slicer(cloud, SliceParams(close_gaps=True)).slice_at(np.array([z0, z0 + 12.0]))
    return [[c for c in lay.contours if not c.hole] for lay in layers], z0


def test_bunny_slab_9_twists_far_less(bunny_slab9):
    """The bunny's back (slab 9): an ear's root on the upper plane that the lower one lacks. The
    rulings twisted 133 degrees; paired, under 95 (what is left is the ear's root: the two
    contours' tangents cannot all be matched), and the normal's bow, what a kerf offset misses
    by, at most 60 % of what it was."""
    (lower,), (upper,) = bunny_slab9[0]
    z0 = bunny_slab9[1]
    n = pole_count([lower, upper], REFIT, 768)
    lo = Section.from_contour(lower, z0, n)
    up = align(lo, Section.from_contour(upper, z0 + 12.0, n))
    a, b, how = pair(lo, up, REFIT)
    assert how.twist_before > 120 and how.twist_after < 95
    assert how.bow_after < 0.6 * how.bow_before
    assert ruling_bow(a.poles, b.poles, 12.0).max() == pytest.approx(how.bow_after)
    assert max(a.refit_error, b.refit_error) <= REFIT


@pytest.mark.slow
def test_bunny_slab_9_is_cut_within_0_05_mm_at_kerf_1mm(bunny_slab9):
    """Built from those two planes and cut with a 1 mm kerf: within 0.05 mm of its ruled side
    (the arc-length pairing's cut was 0.19 mm off), the lines held at the kerf where it twists."""
    from thicklayer.build import build_part

    (lower,), (upper,) = bunny_slab9[0]
    z0 = bunny_slab9[1]
    part = build_part([Layer(0, z0, [lower]), Layer(1, z0 + 12.0, [upper])], sides="slanted")
    (f,) = part_faces(part)
    prog = hotwire_program(f, Machine(span=250.0, travel_x=3000.0, travel_y=3000.0, kerf=1.0))
    dev = prog.deviation()
    assert dev["outside"] and dev["max_mm"] <= CUT_MM
    assert "each wire line is held 0.5 mm from the side" in prog.text
