"""Sheets and hot-wire G-code keep the contours' sharp corners (issue 14, point 1).

A frustum of an L profile (five convex corners and one concave, random size, rotation, taper and
height) built with slanted sides from cornered contours: the part keeps every corner
(tests/test_kernel_corners.py); here the files written from it must too. The contours are the
polygon exactly (the slicer's cornered type: a clamped closed cubic with a knot of multiplicity 3
at each vertex) or fitted to dense samples of it as the slicer fits one (its corners 0.0004 mm off
the vertices). Truth is the polygon: its vertices, and for a kerf the lines where the offsets of
two adjacent (planar) faces meet. Before, the sheets and G-code took every side in the uniform
periodic space and rounded each corner by 0.04 to 0.05 mm.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

import ezdxf
import numpy as np
import pytest
from ezdxf import path as dxf_path
from svgelements import SVG, Path
from test_kernel_corners import _contour, _tapered

from thicklayer.core.types import Contour
from thicklayer.fabrication.faces import slab_faces
from thicklayer.fabrication.hotwire import Machine, hotwire_program, parse_gcode
from thicklayer.fabrication.sheets import SheetOptions, write_sheets

#: What the files must keep a corner to (mm), from the true vertex.
CORNER_MM = 0.001


def polygon_contour(poly: np.ndarray) -> Contour:
    """The closed polygon as a cornered contour, exactly: one cubic span per edge (its poles at the
    thirds), a knot of multiplicity 3 at every vertex, clamped at the first, the last pole the first."""
    v = np.asarray(poly, float)
    k = len(v)
    nxt = np.roll(v, -1, axis=0)
    cps = np.vstack([np.stack([v, v + (nxt - v) / 3, v + 2 * (nxt - v) / 3], 1).reshape(-1, 2), v[:1]])
    knots = np.r_[np.zeros(4), np.repeat(np.arange(1.0, k), 3), np.full(4, float(k))]
    return Contour(3, knots, cps, True, False)


@functools.cache
def frustum(kind: str, seed: int):
    """(slab, bottom polygon, top polygon, height) of the L frustum from ``kind`` contours: the slab's
    plan is the one ``build_part(layers, sides="slanted")`` hands the kernel (its planner, without
    the kernel's solids: the files are written from the plan alone)."""
    from thicklayer.kernel.plan import Planner
    from thicklayer.planning.params import BuildParams

    bottom, top, h, _ = _tapered("L", seed)
    make = polygon_contour if kind == "exact" else _contour
    (plan,) = Planner([0.0, h], [[make(bottom)], [make(top)]], "slanted", "mid", BuildParams()).plan()
    slab = SimpleNamespace(index=0, name="layer_000", z0=plan.z0, z1=plan.z1, plan=plan, stock=None,
                           kinds=[s.kind for s in plan.specs], volume=sum(p.volume() for s in plan.specs for p in s.adds))
    return slab, bottom, top, h


CASES = [("exact", 0), ("exact", 1), ("fitted", 2)]


def nearest(truth: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per true point, the distance to the nearest of ``pts`` and its index."""
    d = np.linalg.norm(truth[:, None] - pts[None], axis=2)
    return d.min(axis=1), d.argmin(axis=1)


def assert_corners_on_one_line(prog, corner_pairs):
    """Each (bottom, top) pair of corner sets is passed within CORNER_MM, each corner's bottom and top
    point on the same G-code line, and the program reads back within its tolerance on the air side."""
    b, t, lines = face_paths(prog)
    for want_b, want_t in corner_pairs:
        db, ib = nearest(want_b, b)
        dt, it = nearest(want_t, t)
        assert db.max() < CORNER_MM and dt.max() < CORNER_MM
        assert np.array_equal(lines[ib], lines[it])
    dev = prog.deviation()
    assert dev["max_mm"] <= prog.machine.tolerance and dev["outside"]


# -- DXF and SVG ----------------------------------------------------------------------------
@functools.cache
def sheets(kind: str, seed: int, approx: float | None, folder: str):
    slab, *_ = frustum(kind, seed)
    faces = [slab_faces(slab)]
    return faces, write_sheets(folder, faces, [slab.volume], SheetOptions(dxf_approx=approx))


@pytest.mark.parametrize("kind,seed", CASES)
def test_dxf_splines_keep_the_corners_on_triple_knots(kind, seed, tmp_path):
    """The DXF read back by ezdxf: each face's SPLINE has a knot of multiplicity 3 at every corner, its
    point there (from the file's own control points and knots) within 0.001 mm of the true vertex, one
    to one, and ezdxf's own flattening (what a CAM built on it cuts) passes through every vertex.
    Before: uniform knots (no corner knot at all) and the flattening 0.04 to 0.05 mm off the vertices."""
    _, bottom, top, _ = frustum(kind, seed)
    _, out = sheets(kind, seed, None, str(tmp_path))
    doc = ezdxf.readfile(out["dxf"][0])
    splines = {e.dxf.layer: e for e in doc.modelspace() if e.dxftype() == "SPLINE"}
    assert set(splines) == {"BOTTOM", "TOP"}
    for layer, truth in (("BOTTOM", bottom), ("TOP", top)):
        e = splines[layer]
        assert e.closed
        tool = e.construction_tool()
        vals, mult = np.unique(np.round(np.asarray(tool.knots()), 12), return_counts=True)
        at = vals[mult >= 3][:-1]  # the seam at both ends of the domain: once
        assert len(at) == len(truth)
        pts = np.array([(v.x, v.y) for v in tool.points(at)])
        d, idx = nearest(truth, pts)
        assert d.max() < CORNER_MM and len(set(idx)) == len(truth)
        flat = np.array([(v.x, v.y) for v in dxf_path.make_path(e).flattening(1e-3)])
        assert nearest(truth, flat)[0].max() < CORNER_MM
    texts = [e.dxf.text for e in doc.modelspace() if e.dxftype() == "TEXT"]
    assert any(t.startswith("corners: 12 sharp corners kept exact") for t in texts)


@pytest.mark.parametrize("kind,seed", CASES[:2])
def test_dxf_polylines_have_a_vertex_on_every_corner(kind, seed, tmp_path):
    """With ``dxf_approx`` (LWPOLYLINEs within 0.01 mm): a vertex within 0.001 mm of every true vertex.
    Before: the rounded corner was chorded, its nearest vertex 0.04 mm off."""
    _, bottom, top, _ = frustum(kind, seed)
    _, out = sheets(kind, seed, 0.01, str(tmp_path))
    ents = {e.dxf.layer: e for e in ezdxf.readfile(out["dxf"][0]).modelspace() if e.dxftype() == "LWPOLYLINE"}
    for layer, truth in (("BOTTOM", bottom), ("TOP", top)):
        v = np.array([(x, y) for x, y, *_ in ents[layer].get_points()])
        assert nearest(truth, v)[0].max() < CORNER_MM
        assert len(v) < 4 * len(truth)  # straight edges need no more than their ends (and the first intervals)


@pytest.mark.parametrize("kind,seed", CASES)
def test_svg_path_segments_end_on_the_corners(kind, seed, tmp_path):
    """The SVG read back by svgelements (1 user unit = 1 mm): a Bezier segment of each face's path ends
    within 0.001 mm of every true vertex, and the path is smooth nowhere else: its segments meet at a
    kink only at the corners. Before: 1024 uniform Beziers, their ends 0.04 mm from the vertices."""
    _, bottom, top, _ = frustum(kind, seed)
    _, out = sheets(kind, seed, None, str(tmp_path))
    svg = SVG.parse(out["svg"][0], ppi=25.4)
    ox, oy = float(svg.values["data-origin-x"]), float(svg.values["data-origin-y"])
    k = svg.viewbox.width / svg.width
    paths = {e.values["class"]: e for e in svg.elements() if isinstance(e, Path) and e.id}
    for layer, truth in (("BOTTOM", bottom), ("TOP", top)):
        segs = [s for s in paths[layer].segments() if type(s).__name__ == "CubicBezier"]
        ends = np.array([(k * s.end.x + ox, oy - k * s.end.y) for s in segs])
        assert nearest(truth, ends)[0].max() < CORNER_MM
        # a kink (tangents turning > 1 degree where two segments meet) only at a true vertex
        t_in = np.array([(s.end.x - s.control2.x, s.control2.y - s.end.y) for s in segs])
        t_out = np.array([(s.control1.x - s.start.x, s.start.y - s.control1.y) for s in segs])
        t_out = np.roll(t_out, -1, axis=0)
        cos = np.einsum("ij,ij->i", t_in, t_out) / np.linalg.norm(t_in, axis=1) / np.linalg.norm(t_out, axis=1)
        kinks = ends[cos < np.cos(np.radians(1.0))]
        assert len(kinks) == len(truth) and nearest(kinks, truth)[0].max() < CORNER_MM


# -- hot wire --------------------------------------------------------------------------------
def face_paths(prog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cutting moves of the loop read back: the wire's crossings of the bottom and top face
    planes (slab x, y; from the two towers' X Y and U V on the same line) and the G-code line numbers."""
    pl = prog.placement
    mv = [m for m in parse_gcode(prog.text) if m["cut"] and not m["first"]]
    left = pl.to_slab(np.array([[m["X"], m["Y"]] for m in mv]))
    right = pl.to_slab(np.array([[m["U"], m["V"]] for m in mv]))

    def at(z):
        f = (z - pl.z_right) / (pl.z_left - pl.z_right)
        return right + f * (left - right)

    return at(pl.z1 - pl.h), at(pl.z1), np.array([m["line"] for m in mv])


def offset_corners(bottom: np.ndarray, top: np.ndarray, h: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the planes of two adjacent lateral faces of the frustum, each moved ``r`` away from the
    material, meet the bottom (z 0) and top (z h) planes: per vertex, the miter (convex) or the
    crossing (concave) point the wire must pass."""
    k = len(bottom)
    planes = []
    for i in range(k):
        a, b, c = np.r_[bottom[i], 0.0], np.r_[bottom[(i + 1) % k], 0.0], np.r_[top[i], h]
        n = np.cross(b - a, c - a)  # counter-clockwise profile: right of the edge, away from the material
        n /= np.linalg.norm(n)
        n = n if n @ np.r_[(b - a)[1], -(b - a)[0], 0.0] > 0 else -n
        planes.append((n, n @ a + r))
    out = []
    for z in (0.0, h):
        pts = []
        for i in range(k):
            (n1, d1), (n2, d2) = planes[i - 1], planes[i]
            pts.append(np.linalg.solve(np.array([n1[:2], n2[:2]]), [d1 - n1[2] * z, d2 - n2[2] * z]))
        out.append(np.array(pts))
    return out[0], out[1]


@pytest.mark.parametrize("kind,seed", CASES)
@pytest.mark.parametrize("kerf", [0.0, 1.0])
def test_gcode_wire_passes_the_paired_corners_on_one_line(kind, seed, kerf):
    """The hot-wire program read back: its bottom-face and top-face paths (the two towers' moves
    extended to the faces) each pass within 0.001 mm of every corner the wire must pass (no kerf:
    the true vertices; a 1 mm kerf: where the 0.5 mm offsets of the two faces meet, a miter at the
    five convex corners, the crossing at the concave one), and a corner's bottom and top points are
    on the same G-code line (the wire does not twist at a corner). The cut keeps to its offset
    (read-back deviation within the 0.01 mm tolerance, on the air side everywhere). Before: no
    move within 0.04 mm of a vertex."""
    slab, bottom, top, h = frustum(kind, seed)
    faces = slab_faces(slab)
    prog = hotwire_program(faces, Machine(span=300.0, block_offset=100.0, kerf=kerf, decimals=6))
    want_b, want_t = (bottom, top) if kerf == 0 else offset_corners(bottom, top, h, kerf / 2)
    assert_corners_on_one_line(prog, [(want_b, want_t)])


def test_gcode_concave_corner_does_not_gouge():
    """At the L's concave corner the wire stops where the two faces' offsets cross: no move of the
    program, at either face, comes closer than the half kerf to the true profile (its distance to
    the polygon, sampled 20 times per move). A wire run along one face's offset up to the corner and
    then along the other's would cut 0.5 mm into both."""
    slab, bottom, top, h = frustum("exact", 0)
    prog = hotwire_program(slab_faces(slab), Machine(span=300.0, block_offset=100.0, kerf=1.0, decimals=6))
    b, t, _ = face_paths(prog)
    s = np.linspace(0, 1, 20, endpoint=False)
    for path, poly in ((b, bottom), (t, top)):
        nxt = np.roll(path, -1, axis=0)
        pts = (path[:, None] + s[None, :, None] * (nxt - path)[:, None]).reshape(-1, 2)
        a, e = poly, np.roll(poly, -1, axis=0) - poly  # every edge of the polygon, exactly
        f = np.clip(np.einsum("mkj,kj->mk", pts[:, None] - a[None], e) / np.einsum("kj,kj->k", e, e), 0, 1)
        d = np.linalg.norm(pts[:, None] - (a[None] + f[:, :, None] * e[None]), axis=2).min(axis=1)
        assert d.min() > 0.5 - 1e-3


@functools.cache
def frame(seed: int):
    """(slab, [(bottom, top) of the outer and of the hole], height) of a rectangular frame (random
    size, rotation; the hole clockwise) scaled by 0.7 to 0.9 about its centroid from z 0 to h."""
    from dataclasses import replace

    from thicklayer.kernel.plan import Planner
    from thicklayer.planning.params import BuildParams

    rng = np.random.default_rng(900 + seed)
    w, d = rng.uniform(50, 120, 2)
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    outer = np.array([[0, 0], [w, 0], [w, d], [0, d]]) @ rot.T
    hole = np.array([[0.25 * w, 0.25 * d], [0.25 * w, 0.7 * d], [0.6 * w, 0.7 * d], [0.6 * w, 0.25 * d]]) @ rot.T
    c, f, h = outer.mean(axis=0), rng.uniform(0.7, 0.9), rng.uniform(10, 25)
    polys = [(outer, c + f * (outer - c)), (hole, c + f * (hole - c))]

    def contours(i):
        return [polygon_contour(polys[0][i]), replace(polygon_contour(polys[1][i]), hole=True, parent=0)]

    (plan,) = Planner([0.0, h], [contours(0), contours(1)], "slanted", "mid", BuildParams()).plan()
    slab = SimpleNamespace(index=0, name="layer_000", z0=plan.z0, z1=plan.z1, plan=plan, stock=None,
                           kinds=[s.kind for s in plan.specs], volume=sum(p.volume() for s in plan.specs for p in s.adds))
    return slab, polys, h


@pytest.mark.parametrize("seed", [0, 1])
def test_frame_hole_corners_in_the_sheet_and_the_gcode(seed, tmp_path):
    """A frame (a rectangle with a rectangular hole, slanted sides): the hole's four corners are concave
    for the material. The DXF's hole SPLINE has its corners within 0.001 mm of the true ones; the G-code
    (1 mm kerf) passes, on one line per corner, each corner's miter (outer) or offsets' crossing (hole)
    within 0.001 mm at both faces, keeps to its offset within the tolerance and stays on the air side.
    Before: 0.04 mm and more off the corners."""
    slab, polys, h = frame(seed)
    faces = slab_faces(slab)
    out = write_sheets(tmp_path, [faces], [slab.volume])
    ents = {e.dxf.layer: e for e in ezdxf.readfile(out["dxf"][0]).modelspace() if e.dxftype() == "SPLINE"}
    for layer, truth in (("BOTTOM_HOLES", polys[1][0]), ("TOP_HOLES", polys[1][1]), ("BOTTOM", polys[0][0])):
        tool = ents[layer].construction_tool()
        vals, mult = np.unique(np.round(np.asarray(tool.knots()), 12), return_counts=True)
        pts = np.array([(v.x, v.y) for v in tool.points(vals[mult >= 3][:-1])])
        assert len(pts) == 4 and nearest(truth, pts)[0].max() < CORNER_MM
    prog = hotwire_program(faces, Machine(span=300.0, block_offset=100.0, kerf=1.0, decimals=6))
    assert_corners_on_one_line(prog, [offset_corners(bottom, top, h, 0.5) for bottom, top in polys])


@pytest.mark.parametrize("sides", ["slanted", "vertical"])
def test_right_angled_prism_reads_back_on_the_air_side(sides):
    """A straight L prism (right-angled corners; the same fitted contour on both planes): slanted sides
    are ruled on the contours' own knots, vertical ones here a polygon prism. The G-code (1 mm kerf)
    read back keeps to its offset within the 0.01 mm tolerance and on the air side. Before: the
    offsets of a face's end at a right-angled corner were measured along the next face's normal,
    their sign the rounding's (read back 1.0 mm off and cut into, on both); the slanted sides were
    also rounded (0.11 mm)."""
    from thicklayer.kernel.plan import Planner
    from thicklayer.planning.params import BuildParams

    rng = np.random.default_rng(77)
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    c = _contour(np.array([[0, 0], [1, 0], [1, 0.33], [0.42, 0.33], [0.42, 0.75], [0, 0.75]]) * 80 @ rot.T)
    (plan,) = Planner([0.0, 20.0], [[c], [c]], sides, "mid", BuildParams()).plan()
    slab = SimpleNamespace(index=0, name="layer_000", z0=plan.z0, z1=plan.z1, plan=plan, stock=None,
                           kinds=[s.kind for s in plan.specs])
    prog = hotwire_program(slab_faces(slab), Machine(span=300.0, block_offset=100.0, kerf=1.0, decimals=6))
    dev = prog.deviation()
    assert dev["max_mm"] <= prog.machine.tolerance and dev["outside"]


@pytest.mark.parametrize("kind,seed", [("exact", 0), ("fitted", 2)])
def test_knotted_face_curve_forms_are_the_patch_curve(kind, seed):
    """A face curve on its own knots is the side patch's row exactly, in every form: its points (u
    counts knot spans) against the patch's own clamped cubic at the mapped knot parameter, its
    Bezier segments, its clamped form (scipy), the reversed curve, the exact area and box, the
    distance to it (Newton held in each span: across a corner it had stopped 0.02 to 0.07 mm off
    the foot); its polyline and arcs (0.01 mm) have a vertex on every corner."""
    from scipy.interpolate import BSpline

    from thicklayer.fabrication.measure import curve_distance
    from thicklayer.planning.patches import knotted_curve

    slab, bottom, top, _ = frustum(kind, seed)
    patch = slab.plan.specs[0].adds[0].outer
    c = slab_faces(slab).bottom[0]
    assert c.knots is not None and len(c.corners()) == len(bottom)
    br = np.unique(patch.u_knots)
    u = np.linspace(0, c.n, 4001)[:-1]
    i = np.floor(u).astype(int)
    s = br[i] + (u - i) * (br[i + 1] - br[i])
    own = knotted_curve(patch.row(0.0), patch.u_knots).evaluate(s)
    assert np.abs(c.points(u) - own).max() < 1e-9
    ctrl, knots = c.clamped()
    assert np.abs(BSpline(knots, ctrl, 3)(s) - own).max() < 1e-9
    b = c.bezier()
    t = (u - i)[:, None]
    bez = (1 - t) ** 3 * b[i, 0] + 3 * (1 - t) ** 2 * t * b[i, 1] + 3 * (1 - t) * t ** 2 * b[i, 2] + t ** 3 * b[i, 3]
    assert np.abs(bez - own).max() < 1e-9
    assert curve_distance(c, own).max() < 1e-9 and curve_distance(c.reversed(), own).max() < 1e-9
    dense = c.points(np.linspace(0, c.n, 200_001))
    x, y = dense[:, 0], dense[:, 1]
    dense = np.vstack([dense, c.points(c.corners())])  # a corner is a vertex of the box
    assert c.signed_area == pytest.approx(0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])), rel=1e-7)
    assert np.allclose(c.bbox(), np.r_[dense.min(axis=0), dense.max(axis=0)], atol=1e-6)
    assert nearest(bottom, c.polyline(0.01))[0].max() < CORNER_MM
    assert nearest(bottom, c.arcs(0.01)[0])[0].max() < CORNER_MM


def test_ruled_side_projection_near_corners_is_the_nearest_point():
    """RuledSide.project (the G-code read-back's and the wire lines' distance) at points scattered
    about the corner rulings of the cornered frustum's side (1 mm spread): never farther than a dense
    sampling of the side about each corner (the foot may be the corner's ruling itself, where the
    surface is C0). Before: Newton stepped across the corner and stopped up to 0.98 mm farther."""
    slab, *_ = frustum("exact", 1)
    side = slab_faces(slab).wire[0].outer
    rng = np.random.default_rng(5)
    for uc in side.bottom.corners():
        u = uc + rng.uniform(-0.3, 0.3, 150)
        q = side.point(u, rng.uniform(0, 1, 150)) + rng.normal(0, 0.7, (150, 3))
        q[:, 2] = np.clip(q[:, 2], side.z0, side.z1)
        # brute force: the nearest of 4001 rulings about the corner (each ruling's nearest point exactly)
        gu = uc + np.linspace(-0.6, 0.6, 4001)
        a, b = side.point(gu, 0.0), side.point(gu, 1.0)
        e = b - a
        w = q[:, None] - a[None]
        f = np.clip(np.einsum("mkj,kj->mk", w, e) / np.einsum("kj,kj->k", e, e), -0.5, 1.5)
        brute = np.linalg.norm(w - f[:, :, None] * e[None], axis=2).min(axis=1)
        _, _, d = side.project(q)
        assert (np.abs(d) - brute).max() < 1e-6
        assert (brute - np.abs(d)).max() < 0.01  # the rulings' spacing (0.006 mm)
