"""Behaviours of the CAD kernels (manifold3d, OCCT through CadQuery/OCP) that thicklayer depends on.

One place, as build123d's ``test_occt_bugs.py`` keeps its kernel facts: when an upgrade changes one
of these, a test here fails and names the dependency, instead of a check going silently dead (as
``Manifold.decompose()`` did when manifold3d 4.0 stopped splitting an inner void shell off the shell
around it; thicklayer now finds voids from the union mesh's shells, tested below either way).
Each test builds real kernel objects and measures them against exact figures.
"""

from __future__ import annotations

import numpy as np
import pytest
from manifold3d import CrossSection, Manifold

from thicklayer.kernel.union import body_shells, manifold_arrays, mesh_volume


def _hollow_cube() -> Manifold:
    """A 20 mm cube with a sealed 10 x 10 x 4 mm void centred at z = 5: 8000 - 400 mm^3."""
    box = Manifold.cube([20.0, 20.0, 20.0], center=True)
    return box - Manifold.cube([10.0, 10.0, 4.0], center=True).translate([0.0, 0.0, 5.0])


# -- manifold3d ---------------------------------------------------------------------------------
def test_mesh_shells_find_a_sealed_void_whatever_decompose_does():
    """The void is its own shell of negative volume in the mesh (the builder's void notes and body
    counts rest on this, not on decompose)."""
    shells = sorted(body_shells(_hollow_cube()), key=lambda s: s["volume"])
    assert [round(s["volume"], 6) for s in shells] == [-400.0, 8000.0]
    lo, hi = shells[0]["bounds"]
    assert np.allclose(lo, [-5, -5, 3]) and np.allclose(hi, [5, 5, 7])
    assert [s["genus"] for s in shells] == [0, 0]


def test_manifold_decompose_keeps_disjoint_bodies_apart():
    """decompose() still splits bodies that share nothing (manifold3d 3.x and 4.x)."""
    a = Manifold.cube([10.0, 10.0, 10.0])
    b = Manifold.cube([10.0, 10.0, 10.0]).translate([20.0, 0.0, 0.0])
    parts = (a + b).decompose()
    assert sorted(round(p.volume(), 6) for p in parts) == [1000.0, 1000.0]


def test_union_of_stacked_boxes_touching_on_a_plane_is_one_body_of_exact_volume():
    """Slabs touch on their planes: the union of two such is one body, volume the exact sum."""
    lower = Manifold.cube([10.0, 10.0, 5.0])
    upper = Manifold.cube([6.0, 6.0, 5.0]).translate([2.0, 2.0, 5.0])
    body = lower + upper
    shells = body_shells(body)
    assert len(shells) == 1 and shells[0]["volume"] == pytest.approx(500.0 + 180.0, abs=1e-9)
    v, f = manifold_arrays(body)
    assert mesh_volume(v, f) == pytest.approx(680.0, abs=1e-9)


def test_genus_of_a_ring_from_the_mesh_shells_and_from_manifold():
    ring = Manifold.cube([20.0, 20.0, 5.0], center=True) - Manifold.cube([8.0, 8.0, 10.0], center=True)
    (shell,) = body_shells(ring)
    assert shell["genus"] == 1 == ring.genus()
    assert shell["volume"] == pytest.approx((400.0 - 64.0) * 5.0, abs=1e-9)


def test_cross_section_decompose_keeps_a_hole_with_its_outline_and_splits_islands():
    """The planner counts ``CrossSection.decompose()`` pieces to tell a split section from one with
    holes: a square with a hole is one piece, two apart squares are two."""
    square = CrossSection.square([10.0, 10.0], center=True)
    holed = square - CrossSection.square([4.0, 4.0], center=True)
    (piece,) = holed.decompose()
    assert piece.area() == pytest.approx(84.0, abs=1e-9)
    islands = square + square.translate([20.0, 0.0])
    assert sorted(round(p.area(), 9) for p in islands.decompose()) == [100.0, 100.0]


# -- OCCT ---------------------------------------------------------------------------------------
def _ruled_piece(turn_deg: float, h: float = 10.0):
    """A ruled piece between the control polygon of an ellipse (30 x 15 mm, 24 uniform periodic
    cubic poles) at z 0 and the same polygon turned by ``turn_deg`` at z ``h``: a twisted ruled side,
    as the builder makes between two contours that are not aligned."""
    from thicklayer.planning.patches import PieceSpec, SidePatch

    t = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    lower = np.column_stack([30.0 * np.cos(t), 15.0 * np.sin(t)])
    c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
    upper = lower @ np.array([[c, s], [-s, c]])
    side = SidePatch(np.stack([lower, upper]), np.array([0.0, 0.0, h, h]), 1, 0.0, h, hole=False)
    return PieceSpec(side, [], f"twist {turn_deg:g} deg")


@pytest.mark.parametrize("turn_deg", [0.0, 20.0, 45.0])
def test_a_twisted_ruled_side_sews_into_a_valid_solid_of_its_exact_volume(turn_deg):
    """OCCT sews thicklayer's exact B-spline ruled side and two flat caps into one valid closed solid
    (BRepCheck) whose volume is the side's exactly integrated one (PieceSpec.volume) to 1e-4, the
    check every slab passes (kernel.occ.piece_solid raises otherwise; the builder allows far more).
    OCCT 7.9's adaptive integration lands 4.5e-5 under on all three twists: a change of kernel
    that moves it past 1e-4 is worth knowing of. Up to 45 degrees of twist, more than the rulings'
    pairing leaves (planning.pairing)."""
    from thicklayer.kernel.occ import check_solid, piece_solid, volume

    piece = _ruled_piece(turn_deg)
    solid = piece_solid(piece, sew_tolerance=1e-4, rel_tol=1e-4, abs_tol=0.0)
    assert check_solid(solid, piece.label, "") == pytest.approx(piece.volume(), rel=1e-4)
    assert volume(solid, precise=True) == pytest.approx(piece.volume(), rel=1e-4)


def test_occt_tessellation_meshes_every_face_of_a_sewn_slab():
    """BRepMesh on a sewn ruled slab (what ``cq.Shape.tessellate`` and CAD viewers use) triangulates
    every face: the merged mesh is closed (each edge used twice) and encloses the solid's volume
    within its chord error (0.5 % at 0.01 mm on a 30 x 15 mm section). thicklayer tessellates its
    sides itself (kernel.mesh); this pins what a user reading the STEP gets."""
    import cadquery as cq

    from thicklayer.kernel.occ import piece_solid

    solid = cq.Solid(piece_solid(_ruled_piece(30.0), 1e-4, 1e-4, 0.0))
    verts, tris = solid.tessellate(0.01, 0.1)
    v = np.array([p.toTuple() for p in verts], float)
    _, inverse = np.unique(np.round(v, 5), axis=0, return_inverse=True)
    f = inverse.reshape(-1)[np.array(tris, np.int64)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert (uses == 2).all()
    vm = np.zeros((inverse.max() + 1, 3))
    vm[inverse.reshape(-1)] = v
    assert abs(mesh_volume(vm, f)) == pytest.approx(solid.Volume(), rel=5e-3)
