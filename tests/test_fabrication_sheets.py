"""Cut sheets, dowels and the STEP assembly, every file read back (ezdxf, svgelements, OCCT) and measured.

Uses the skewed three-slab part of :mod:`test_fabrication_hotwire` (a hole,
a second piece that ends inside the top slab) and a stack of circles whose
bevel is known in closed form. Curves read back are compared with the exact
face curves by Newton projection (``curve_distance``, itself checked here
against brute force) both ways.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import pathlib

import ezdxf
import numpy as np
import pytest
from ezdxf import path as dxf_path
from scipy.spatial import cKDTree
from svgelements import SVG, Circle, Path
from test_fabrication_hotwire import skewed_part

from thicklayer.core.types import Contour, Layer
from thicklayer.fabrication.curves import Curve
from thicklayer.fabrication.faces import part_faces
from thicklayer.fabrication.measure import curve_distance, hausdorff
from thicklayer.fabrication.sheets import SheetOptions, layered_curves, write_sheets


@pytest.fixture(scope="module")
def faces():
    return part_faces(skewed_part())


def circle(r: float, n: int = 32) -> Contour:
    t = np.arange(n) / n * 2 * np.pi
    # poles on a circle of radius 3 r / (2 + cos(2 pi / n)): the cubic is round to ~1e-3 r
    p = 3 * r / (2 + np.cos(2 * np.pi / n)) * np.c_[np.cos(t), np.sin(t)]
    return Contour(3, np.arange(-3, n + 4, dtype=float), np.vstack([p, p[:3]]), True, False)


@functools.cache
def cone_part():
    """Two 10 mm slabs of circles r 50 -> 45 -> 35 mm: bevels atan(-0.5) and atan(-1) everywhere."""
    from thicklayer.build import build_part

    return build_part([Layer(i, 10.0 * i, [circle(r)]) for i, r in enumerate((50.0, 45.0, 35.0))], sides="slanted")


def dense(points: np.ndarray, step: float = 0.05) -> np.ndarray:
    """A closed polyline's points every ``step`` mm or closer (its vertices kept)."""
    p = np.asarray(points, float)
    out = []
    for a, b in zip(p, np.roll(p, -1, axis=0)):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + np.arange(k)[:, None] / k * (b - a))
    return np.vstack(out)


# -- measuring tools, checked first --------------------------------------------------------
def test_curve_distance_is_exact_against_brute_force(faces):
    c = faces[1].bottom[0]
    rng = np.random.default_rng(2)
    q = c.sample(8)[::7] + rng.normal(0, 3, (len(c.sample(8)[::7]), 2))
    brute, _ = cKDTree(c.points(np.linspace(0, c.n, 400_000, endpoint=False))).query(q)
    assert np.abs(curve_distance(c, q) - brute).max() < 2e-4  # the brute force's own sampling error


def test_clamped_and_bezier_forms_are_the_curve(faces):
    from scipy.interpolate import BSpline

    from thicklayer.planning.sections import evaluate

    c = faces[1].top[0]
    u = np.linspace(0, c.n, 5000, endpoint=False)
    assert np.abs(c.points(u) - evaluate(c.poles, u)).max() < 1e-12  # the kernel's own evaluation
    ctrl, knots = c.clamped()
    assert np.abs(BSpline(knots, ctrl, 3)(u) - c.points(u)).max() < 1e-9
    b = c.bezier()
    s = (u - np.floor(u))[:, None]
    k = np.floor(u).astype(int)
    bez = ((1 - s) ** 3 * b[k, 0] + 3 * (1 - s) ** 2 * s * b[k, 1] + 3 * (1 - s) * s ** 2 * b[k, 2] + s ** 3 * b[k, 3])
    assert np.abs(bez - c.points(u)).max() < 1e-9
    box = c.bbox()
    p = c.points(np.linspace(0, c.n, 200_000))
    assert np.allclose(box, np.r_[p.min(axis=0), p.max(axis=0)], atol=1e-6)


# -- DXF ----------------------------------------------------------------------------------
def read_dxf(path) -> dict[str, list[np.ndarray]]:
    doc = ezdxf.readfile(path)
    assert doc.units == ezdxf.units.MM and doc.header["$INSUNITS"] == 4
    out: dict[str, list] = {}
    for e in doc.modelspace():
        if e.dxftype() in ("TEXT", "MTEXT"):
            out.setdefault("text", []).append(e.dxf.text)
        elif e.dxftype() == "CIRCLE":
            out.setdefault(e.dxf.layer, []).append((e.dxftype(), np.array([e.dxf.center.x, e.dxf.center.y, e.dxf.radius])))
        elif e.dxftype() == "SPLINE":  # evaluated from the file's own control points and knots
            tool = e.construction_tool()
            k = np.asarray(tool.knots())
            pts = np.array([(v.x, v.y) for v in tool.points(np.linspace(k[0], k[-1], 60 * len(k)))])
            out.setdefault(e.dxf.layer, []).append((e.dxftype(), pts))
        else:  # polylines with or without bulges: arcs flattened to 1e-6 mm
            pts = np.array([(v.x, v.y) for v in dxf_path.make_path(e).flattening(1e-6, segments=16)])
            out.setdefault(e.dxf.layer, []).append((e.dxftype(), pts))
    return out


@pytest.fixture(scope="module")
def sheet_files(faces, tmp_path_factory):
    """Sheets written three ways: exact splines, polylines and arcs within 0.02 mm."""
    got = {}
    for key, opts in (("spline", SheetOptions()), ("lines", SheetOptions(dxf_approx=0.02)),
                      ("arcs", SheetOptions(dxf_approx=0.02, dxf_arcs=True))):
        folder = tmp_path_factory.mktemp(key)
        got[key] = write_sheets(folder, faces, [s.volume for s in skewed_part().slabs], opts)
    return got


@pytest.mark.parametrize("key, kind, tol", [("spline", "SPLINE", 5e-5), ("lines", "LWPOLYLINE", 0.02),
                                            ("arcs", "LWPOLYLINE", 0.02)])
def test_dxf_contours_within_the_chord_tolerance_of_the_exact_b_splines(faces, sheet_files, key, kind, tol):
    errors = []
    for f, path in zip(faces, sheet_files[key]["dxf"]):
        got = read_dxf(path)
        want = layered_curves(f)
        for layer in ("BOTTOM", "BOTTOM_HOLES", "TOP", "TOP_HOLES", "INSIDE"):
            curves = [c for lay, c in want if lay == layer]
            ents = got.get(layer, [])
            assert len(ents) == len(curves), (f.name, layer)
            for c, (dxftype, pts) in zip(curves, ents):
                assert dxftype == kind
                errors.append(hausdorff(c, pts if kind == "SPLINE" else dense(pts)))
                if kind == "SPLINE":  # every point of the file's spline is on the exact curve
                    assert curve_distance(c, pts).max() < 1e-9
    assert max(errors) <= tol  # both ways; for splines the sampling of the file's curve dominates
    if key != "spline":
        assert max(errors) > tol / 50  # an approximation, not needlessly fine


@pytest.mark.parametrize("key", ["spline", "lines", "arcs"])
def test_every_dxf_contour_is_flagged_closed(faces, sheet_files, key):
    """CAM that reads the flag must see closed contours. Before: the SPLINEs were closed in shape (their
    ends met) but their flags were 0, so ezdxf read them back as open; the polylines were flagged."""
    for f, path in zip(faces, sheet_files[key]["dxf"]):
        ents = [e for e in ezdxf.readfile(path).modelspace() if e.dxf.layer not in ("LABEL", "DOWELS")]
        assert len(ents) == len(layered_curves(f)) > 0
        for e in ents:
            assert e.closed, (f.name, e.dxf.layer, e.dxftype())
            if e.dxftype() == "SPLINE":  # AutoCAD's closed form: clamped, the last control point the first
                assert e.dxf.flags & ezdxf.entities.Spline.PERIODIC
                cp = np.asarray(e.control_points)
                assert np.array_equal(cp[0], cp[-1])
                # ezdxf's own flattening (what a CAM built on it draws) is one closed loop on the exact curve
                pts = np.array([(v.x, v.y) for v in dxf_path.make_path(e).flattening(1e-4)])
                (c,) = [c for (lay, c), x in zip(layered_curves(f), ents) if x is e]
                assert curve_distance(c, pts).max() < 2e-4 and np.array_equal(pts[0], pts[-1])


def test_arcs_are_fewer_than_segments(faces):
    c = faces[1].bottom[0]
    v, bulge = c.arcs(0.002)
    assert len(v) < len(c.polyline(0.002)) and np.abs(bulge).max() > 0


def test_dxf_has_the_layers_and_a_label_with_index_thickness_and_bevel(faces, sheet_files):
    for f, path in zip(faces, sheet_files["spline"]["dxf"]):
        doc = ezdxf.readfile(path)
        assert {"BOTTOM", "BOTTOM_HOLES", "TOP", "TOP_HOLES", "INSIDE", "DOWELS", "LABEL"} <= \
            {layer.dxf.name for layer in doc.layers}
        text = " ".join(read_dxf(path)["text"])
        lo, hi = f.bevel_deg
        assert f"slab {f.index}" in text and f.name in text and f"thickness {f.thickness:.6g} mm" in text
        assert f"bevel {lo:+.1f} to {hi:+.1f} deg" in text
    top = read_dxf(sheet_files["spline"]["dxf"][2])
    assert len(top["INSIDE"]) == 1 and "cap at z" in " ".join(top["text"])  # the piece that ends inside


# -- SVG ----------------------------------------------------------------------------------
def read_svg(path) -> tuple[dict[str, list[np.ndarray]], SVG]:
    svg = SVG.parse(str(path), ppi=25.4)  # 1 px = 1 mm
    ox, oy = float(svg.values["data-origin-x"]), float(svg.values["data-origin-y"])
    k = svg.viewbox.width / svg.width  # svgelements' mm factor is off by ~5e-7: back to user units
    out: dict[str, list] = {}
    for e in svg.elements():
        if isinstance(e, Path) and e.id:
            p = k * e.npoint(np.linspace(0, 1, 120 * len(e)))
            out.setdefault(e.values["class"], []).append(np.c_[p[:, 0] + ox, oy - p[:, 1]])
        elif isinstance(e, Circle) and e.id:
            out.setdefault("DOWELS", []).append(np.array([k * e.cx + ox, oy - k * e.cy, k * e.rx]))
    return out, svg


def test_svg_beziers_trace_the_exact_b_splines_in_mm(faces, sheet_files):
    worst = 0.0
    for f, path in zip(faces, sheet_files["spline"]["svg"]):
        got, svg = read_svg(path)
        assert svg.values["width"].endswith("mm") and float(svg.values["width"][:-2]) == \
            pytest.approx(svg.viewbox.width, abs=1e-5)
        for layer in ("BOTTOM", "BOTTOM_HOLES", "TOP", "TOP_HOLES", "INSIDE"):
            curves = [c for lay, c in layered_curves(f) if lay == layer]
            assert len(got.get(layer, [])) == len(curves)
            for c, pts in zip(curves, got.get(layer, [])):
                worst = max(worst, hausdorff(c, pts[:-1], per_span=8))
    assert worst < 2e-5  # 6 decimals in the file, chords of 120 points per Bezier


# -- sheet list ---------------------------------------------------------------------------
def test_sheet_list_csv_and_json_agree_with_the_slabs(faces, sheet_files):
    part = skewed_part()
    with open(sheet_files["spline"]["list"][0]) as fh:
        rows = list(csv.DictReader(fh))
    doc = json.loads(pathlib.Path(sheet_files["spline"]["list"][1]).read_text())
    assert doc["units"] == "mm" and len(rows) == len(doc["slabs"]) == len(part.slabs)
    for row, js, f, s in zip(rows, doc["slabs"], faces, part.slabs):
        assert int(row["index"]) == js["index"] == s.index
        assert float(row["thickness_mm"]) == pytest.approx(s.z1 - s.z0, rel=1e-5)
        assert js["volume_mm3"] == pytest.approx(s.volume, rel=1e-12)
        pts = np.vstack([c.sample(400) for c in f.bottom + f.top if not c.hole])
        assert js["xmin_mm"] == pytest.approx(pts[:, 0].min(), abs=1e-4)
        assert js["ymax_mm"] == pytest.approx(pts[:, 1].max(), abs=1e-4)
        shoelace = sum((-1 if c.hole else 1) * abs(_shoelace(c.sample(400))) for c in f.bottom)
        assert js["bottom_area_mm2"] == pytest.approx(shoelace, rel=1e-5)
    assert [r["hot_wire"] for r in rows] == ["yes", "yes", "no"]


def _shoelace(p):
    return 0.5 * float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


def test_bevel_range_of_a_cone_is_known():
    faces = part_faces(cone_part())
    for f, want in zip(faces, (math.degrees(math.atan(-0.5)), math.degrees(math.atan(-1.0)))):
        assert f.bevel_deg == pytest.approx((want, want), abs=0.3)  # the circles are round to ~0.1 %


def test_options_refused_before_anything_is_written():
    with pytest.raises(ValueError):
        SheetOptions(dxf_approx=0)
    with pytest.raises(ValueError):
        SheetOptions(dxf_arcs=True)


def test_polygon_curves_are_written_as_closed_polylines(tmp_path):
    from thicklayer.fabrication.faces import SlabFaces
    from thicklayer.fabrication.sheets import write_dxf

    sq = Curve(np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]]), degree=1, z=0.0)
    f = SlabFaces(0, "layer_000", 0.0, 5.0, bottom=[sq], top=[Curve(sq.poles, 1, False, 5.0)], bevel_deg=(0.0, 0.0))
    got = read_dxf(write_dxf(tmp_path / "sq.dxf", f))
    assert got["BOTTOM"][0][0] == "LWPOLYLINE" and hausdorff(sq, dense(got["BOTTOM"][0][1])) < 1e-12


# -- registration -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def drilled():
    from thicklayer.fabrication.registration import drill, place_dowels

    part = skewed_part()
    reg = place_dowels(part, count=2, diameter=6.0, wall=3.0)
    return part, reg, drill(part, reg)


def test_dowel_holes_only_where_every_slab_they_cross_has_material(drilled):
    part, reg, _ = drilled
    slabs = {s.index: s for s in part.slabs}
    assert reg.holes and reg.dowels
    for h in reg.holes:
        s = slabs[h.slab]
        for z in np.linspace(s.z0, s.z1, 9):  # more heights than the placement used
            polys = [np.asarray(p.outer.curve_points(z, 16)) for sp in s.plan.specs for p in sp.adds
                     if p.z0 - 1e-9 <= z <= p.z1 + 1e-9]
            holes = [np.asarray(q.curve_points(z, 16)) for sp in s.plan.specs for p in sp.adds
                     if p.z0 - 1e-9 <= z <= p.z1 + 1e-9 for q in p.holes]
            from test_fabrication_hotwire import inside

            c = np.array([[h.x, h.y]])
            assert any(inside(c, p)[0] for p in polys) and not any(inside(c, q)[0] for q in holes)
            clearance = min(float(np.linalg.norm(np.vstack(polys + holes) - c, axis=1).min()), 1e9)
            assert clearance >= reg.diameter / 2 + reg.wall - 0.01, (h, z, clearance)


def test_dowels_per_joint_spacing_and_the_capped_slab(drilled):
    part, reg, _ = drilled
    joints = {}
    for d in reg.dowels:
        joints.setdefault((d.lower, d.upper), []).append(d)
        assert d.length == pytest.approx(12.0) and d.z0 == pytest.approx(0.5 * (part.slabs[d.lower].z0 + part.slabs[d.lower].z1))
    assert set(joints) == {(0, 1), (1, 2)} and all(len(v) == 2 for v in joints.values())
    for k, hs in reg.by_slab().items():
        for i, a in enumerate(hs):
            for b in hs[i + 1:]:
                assert math.hypot(a.x - b.x, a.y - b.y) >= reg.diameter + reg.wall - 1e-9
    # every pin sits in a hole of both slabs it crosses
    holes = {(h.slab, round(h.x, 9), round(h.y, 9)) for h in reg.holes}
    for d in reg.dowels:
        assert (d.lower, round(d.x, 9), round(d.y, 9)) in holes and (d.upper, round(d.x, 9), round(d.y, 9)) in holes


def test_drilled_solids_lose_exactly_the_holes(drilled):
    from thicklayer.kernel.occ import volume

    part, reg, dp = drilled
    r = reg.diameter / 2
    for s0, s1 in zip(part.slabs, dp.slabs):
        n = len(reg.by_slab().get(s0.index, []))
        before = sum(volume(x.wrapped, precise=True) for x in s0.solids)
        after = sum(volume(x.wrapped, precise=True) for x in s1.solids)
        assert all(x.isValid() for x in s1.solids)
        assert before - after == pytest.approx(n * math.pi * r * r * (s0.z1 - s0.z0), rel=1e-4)
        for h in reg.by_slab().get(s0.index, []):
            import cadquery as cq

            mid = 0.5 * (s0.z0 + s0.z1)
            assert not any(x.isInside(cq.Vector(h.x, h.y, mid)) for x in s1.solids)
            assert any(x.isInside(cq.Vector(h.x + r + 0.5, h.y, mid)) for x in s1.solids)
    # the union body and its STL lose the columns (less the inscribed polygon's sliver)
    cut = sum(math.pi * r * r * (h.z1 - h.z0) for h in reg.holes)
    assert part.manifold.volume() - dp.manifold.volume() == pytest.approx(cut, rel=0.01)
    assert dp.genus == part.genus + 1  # one column runs through all three slabs


def test_sheets_and_step_carry_the_holes(drilled, tmp_path):
    from thicklayer.kernel.export import read_step
    from thicklayer.kernel.occ import volume

    part, reg, dp = drilled
    f = part_faces(dp)
    out = write_sheets(tmp_path, f, [s.volume for s in dp.slabs], dowels=reg.by_slab())
    for face, path, svg in zip(f, out["dxf"], out["svg"]):
        want = sorted((h.x, h.y) for h in reg.by_slab().get(face.index, []))
        got = sorted((c[1][0], c[1][1]) for c in read_dxf(path).get("DOWELS", []))
        assert np.allclose(got, want, atol=1e-9) if want else not got
        sv = sorted((c[0], c[1]) for c in read_svg(svg)[0].get("DOWELS", []))
        assert np.allclose(sv, want, atol=1e-5) if want else not sv
    dp.export_step(tmp_path / "drilled.step")
    back = read_step(tmp_path / "drilled.step")
    assert [n for n, _ in back] == [s.name for s in dp.slabs]
    assert [volume(s, precise=True) for _, s in back] == pytest.approx([s.volume for s in dp.slabs], rel=1e-6)


def test_dowel_options_are_checked():
    from thicklayer.errors import InputError
    from thicklayer.fabrication.registration import place_dowels

    for kw in ({"count": 0}, {"diameter": -1.0}, {"wall": float("nan")}):
        with pytest.raises(InputError):
            place_dowels(skewed_part(), **kw)


# -- STEP assembly -------------------------------------------------------------------------------
def test_assembly_names_and_places_every_slab(tmp_path):
    import cadquery as cq

    from thicklayer.fabrication.assembly import (
        read_assembly,
        split_paths,
        write_assembly,
        write_split,
    )
    from thicklayer.kernel.export import read_step
    from thicklayer.kernel.occ import volume

    part = skewed_part()
    write_assembly(tmp_path / "part.step", part.slabs)
    comps = read_assembly(tmp_path / "part.step")
    assert [c["name"] for c in comps] == [c["product"] for c in comps] == [s.name for s in part.slabs]
    assert {c["assembly"] for c in comps} == {"part"}
    for c, s in zip(comps, part.slabs):
        bb = cq.Shape.cast(c["shape"]).BoundingBox()
        assert c["z"] == pytest.approx(s.z0) and (bb.zmin, bb.zmax) == pytest.approx((s.z0, s.z1), abs=1e-6)
        assert volume(c["shape"], precise=True) == pytest.approx(s.volume, rel=1e-6)
    for in_place in (False, True):
        paths = write_split(tmp_path / "part.step", part.slabs, in_place)
        assert paths == split_paths(tmp_path / "part.step", part.slabs)
        for p, s in zip(paths, part.slabs):
            ((name, shape),) = read_step(p)
            bb = cq.Shape.cast(shape).BoundingBox()
            z0 = s.z0 if in_place else 0.0
            assert name == s.name and (bb.zmin, bb.zmax) == pytest.approx((z0, z0 + s.z1 - s.z0), abs=1e-6)
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # atomic: no temporary left


def test_one_sheet_is_one_solid_per_physical_piece(tmp_path):
    """A slab where contours merge inside it is built as pieces that touch on the step's plane (here: one
    block below, two above it on its top, as the kernel makes them) and a separate piece beside them. The
    STEP assembly and the split files hold one solid for the touching pieces and one for the separate
    piece, as the sheet list says (solids = 2), named without suffixes. Before: 4 unfused solids, which
    a CAD program shows as layer_000_0 ... layer_000_3, while sheets.csv said solids=2."""
    from types import SimpleNamespace

    import cadquery as cq

    from thicklayer.fabrication import assembly
    from thicklayer.fabrication.assembly import read_assembly, write_assembly, write_split
    from thicklayer.fabrication.faces import SlabFaces
    from thicklayer.fabrication.sheets import sheet_rows
    from thicklayer.kernel.export import read_step
    from thicklayer.kernel.occ import volume

    def box(x, y, z, dx, dy, dz):
        return cq.Solid.makeBox(dx, dy, dz, cq.Vector(x, y, z))

    pieces = [box(0, 0, 10, 20, 10, 4), box(0, 0, 14, 6, 10, 6), box(14, 0, 14, 6, 10, 6), box(40, 0, 10, 5, 5, 10)]
    slab = SimpleNamespace(index=0, name="layer_000", z0=10.0, z1=20.0, solids=pieces, kinds=["split", "loft"],
                           volume=800 + 360 + 360 + 250.0, plan=SimpleNamespace(specs=["split", "loft"]))
    (row,) = sheet_rows([SlabFaces(0, slab.name, slab.z0, slab.z1, kinds=slab.kinds)], [slab.volume])
    write_assembly(tmp_path / "a.step", [slab])
    (comp,) = read_assembly(tmp_path / "a.step")
    got = cq.Shape.cast(comp["shape"]).Solids()
    assert comp["name"] == "layer_000" and len(got) == row["solids"]
    assert sorted(round(s.Volume(), 6) for s in got) == [250.0, 1520.0] and all(s.isValid() for s in got)
    (path,) = write_split(tmp_path / "a.step", [slab])
    ((name, shape),) = read_step(path)
    assert name == "layer_000" and len(cq.Shape.cast(shape).Solids()) == 2
    assert volume(shape, precise=True) == pytest.approx(slab.volume, rel=1e-9)
    sheet = assembly.sheet_solids(slab)
    assert sheet.note is None and len(sheet.solids) == 2
