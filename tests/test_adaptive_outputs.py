"""Unequal slabs downstream: every fabrication file says each slab's own thickness (and stock).

A part of three slabs 6, 9 and 12 mm thick (circles at unequal heights, built in under a second) is
written as sheets (DXF, SVG, CSV, JSON), hot-wire G-code and a STEP assembly; each file is read back
and the thickness it states is checked against the part's planes and against the geometry itself
(the STEP product's height, the G-code's tower planes are the slab's faces).
"""

from __future__ import annotations

import csv
import functools
import json
import re
import xml.etree.ElementTree as ET

import ezdxf
import numpy as np
import pytest

from thicklayer.core.types import Contour, Layer

HEIGHTS = (0.0, 6.0, 15.0, 27.0)  # slabs of 6, 9 and 12 mm
RADII = (40.0, 38.0, 33.0, 25.0)


def circle(r: float, n: int = 32) -> Contour:
    t = np.arange(n) / n * 2 * np.pi
    p = 3 * r / (2 + np.cos(2 * np.pi / n)) * np.c_[np.cos(t), np.sin(t)]
    return Contour(3, np.arange(-3, n + 4, dtype=float), np.vstack([p, p[:3]]), True, False)


@functools.cache
def stacked(heights: tuple[float, ...] = HEIGHTS):
    from thicklayer.build import build_part

    return build_part([Layer(i, z, [circle(r)]) for i, (z, r) in enumerate(zip(heights, RADII))], sides="slanted")


def stocked_part():
    """The unequal part with each slab cut from the stock of its own thickness (what a stock build sets)."""
    part = stacked()
    for s in part.slabs:
        s.stock = round(s.z1 - s.z0, 6)
    return part


def named_mm(name: str) -> float:
    m = re.fullmatch(r"layer_\d{3}_([0-9.]+)mm", name)
    assert m, name
    return float(m.group(1))


def test_unequal_slabs_are_named_with_their_thickness_and_equal_ones_are_not():
    part = stacked()
    th = np.diff(part.planes)
    assert part.layer_height is None and list(th) == [6.0, 9.0, 12.0]
    assert [s.name for s in part.slabs] == ["layer_000_6mm", "layer_001_9mm", "layer_002_12mm"]
    assert [named_mm(s.name) for s in part.slabs] == pytest.approx(list(th))
    equal = stacked((0.0, 10.0, 20.0, 30.0))  # today's names, unchanged
    assert equal.layer_height == 10.0 and [s.name for s in equal.slabs] == ["layer_000", "layer_001", "layer_002"]


def test_sheets_say_each_slabs_thickness_and_stock(tmp_path):
    from thicklayer.fabrication.faces import part_faces
    from thicklayer.fabrication.sheets import write_sheets

    part = stocked_part()
    th = np.diff(part.planes)
    files = write_sheets(tmp_path, part_faces(part), [s.volume for s in part.slabs])
    assert [p.rsplit("/", 1)[-1] for p in files["dxf"]] == [f"{s.name}.dxf" for s in part.slabs]
    for k, (dxf, svg) in enumerate(zip(files["dxf"], files["svg"])):
        text = " ".join(e.dxf.text for e in ezdxf.readfile(dxf).modelspace() if e.dxftype() in ("TEXT", "MTEXT"))
        got = re.search(r"thickness ([0-9.]+) mm  stock ([0-9.]+) mm", text)
        assert got and float(got.group(1)) == pytest.approx(th[k]) and float(got.group(2)) == pytest.approx(th[k])
        root = ET.parse(svg).getroot()
        ns = {"s": "http://www.w3.org/2000/svg"}
        assert named_mm(root.find("s:title", ns).text) == pytest.approx(th[k])
        label = " ".join(t.text for t in root.iter("{http://www.w3.org/2000/svg}text"))
        assert f"thickness {th[k]:g} mm  stock {th[k]:g} mm" in label
    with open(tmp_path / "sheets.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["thickness_mm"]) for r in rows] == pytest.approx(list(th))
    assert [float(r["stock_mm"]) for r in rows] == pytest.approx(list(th))
    doc = json.loads((tmp_path / "sheets.json").read_text())
    groups = doc["by_thickness"]  # how many sheets of which thickness: one of each here
    assert [(g["thickness_mm"], g["stock_mm"], g["slabs"]) for g in groups] == [(6.0, 6.0, 1), (9.0, 9.0, 1),
                                                                               (12.0, 12.0, 1)]
    assert [n for g in groups for n in g["names"]] == [s.name for s in part.slabs]


def test_sheet_list_groups_slabs_by_thickness():
    from thicklayer.fabrication.faces import SlabFaces
    from thicklayer.fabrication.sheets import thickness_groups

    faces = [SlabFaces(i, f"s{i}", z0, z1, stock=st) for i, (z0, z1, st) in
             enumerate([(0, 12, 12.0), (12, 21, 9.0), (21, 33, 12.0), (33, 45, 12.0), (45, 50, None)])]
    assert [(g["thickness_mm"], g["stock_mm"], g["slabs"], g["names"]) for g in thickness_groups(faces)] == [
        (5.0, None, 1, ["s4"]), (9.0, 9.0, 1, ["s1"]), (12.0, 12.0, 3, ["s0", "s2", "s3"])]


def test_hot_wire_headers_and_file_names_say_each_slabs_thickness_and_stock():
    from thicklayer.fabrication.faces import part_faces
    from thicklayer.fabrication.hotwire import Machine, hotwire_program

    part = stocked_part()
    th = np.diff(part.planes)
    for k, f in enumerate(part_faces(part)):
        prog = hotwire_program(f, Machine(span=400.0, kerf=1.0))
        head = prog.text.splitlines()[:3]
        got = re.search(r"thickness ([0-9.]+) mm, from the ([0-9.]+) mm stock", head[0])
        assert got and float(got.group(1)) == pytest.approx(th[k]) and float(got.group(2)) == pytest.approx(th[k])
        block = re.search(r"block: foam [0-9.]+ x [0-9.]+ x ([0-9.]+) mm", " ".join(head))
        assert float(block.group(1)) == pytest.approx(th[k])
        assert named_mm(prog.faces.name) == pytest.approx(th[k])  # the .nc file is named after the slab


def test_step_assembly_names_say_each_slabs_thickness(tmp_path):
    import cadquery as cq

    from thicklayer.fabrication.assembly import read_assembly, write_assembly

    part = stacked()
    write_assembly(tmp_path / "part.step", part.slabs)
    comps = read_assembly(tmp_path / "part.step")
    assert [c["product"] for c in comps] == [s.name for s in part.slabs]
    for c, z0, z1 in zip(comps, part.planes[:-1], part.planes[1:]):
        bb = cq.Shape.cast(c["shape"]).BoundingBox()
        assert named_mm(c["product"]) == pytest.approx(z1 - z0) == pytest.approx(bb.zmax - bb.zmin, abs=1e-6)


# -- the fabrication commands take --tolerance and --stock as build does --------------------------
@pytest.mark.parametrize("command", ["sheets", "gcode", "assembly"])
@pytest.mark.parametrize("argv, needle", [
    (["--tolerance", "0"], "--tolerance must be a positive number of mm"),
    (["--tolerance", "nan"], "--tolerance must be a positive number of mm"),
    (["--stock", "6,x", "--tolerance", "1"], "--stock: 'x' is not a thickness in mm"),
    (["--stock", "6,9"], "--stock needs --tolerance MM"),
    (["--tolerance", "0.5", "--layer-height", "5"], "give --layer-height (equal slabs) or --tolerance"),
    (["--tolerance", "1", "--stock", "6", "--layers", "4"], "give --tolerance or --layers with --stock"),
])
def test_fabrication_commands_check_tolerance_and_stock_as_build_does(capsys, tmp_path, clouds, command, argv,
                                                                      needle):
    from test_cli import leftovers, one_error_line, run

    from thicklayer import cli

    target = tmp_path / ("p.step" if command == "assembly" else "out")
    rc, out, err = run(capsys, command, clouds.sphere, "-o", target, *argv)
    assert rc == cli.EXIT_CODES["input"], err
    assert needle in one_error_line(err) and leftovers(tmp_path) == []


def test_gcode_path_tolerance_is_its_own_option(capsys, tmp_path, clouds):
    """--tolerance is the slabs' (as in build); the machine path's is --path-tolerance, refused by that name."""
    from test_cli import leftovers, one_error_line, run

    from thicklayer import cli

    rc, out, err = run(capsys, "gcode", clouds.sphere, "-o", tmp_path / "out", "--layer-height", "10",
                       "--path-tolerance", "-1")
    assert rc == cli.EXIT_CODES["input"] and "--path-tolerance" in one_error_line(err) and leftovers(tmp_path) == []


def _ball(tmp_path):
    from thicklayer.core.analytic import Sphere

    src = tmp_path / "ball.xyz"
    np.savetxt(src, Sphere(25.0).sample(1500, seed=5), fmt="%.7g")
    return src


@pytest.mark.slow  # a real build to a tolerance, measured and rebuilt where a slab fails: ~30 s on 2 shared cores
def test_sheets_command_with_tolerance_and_stock(capsys, tmp_path):
    """End to end: every sheet a stock thickness, its name, label and list row saying it, grouped by stock."""
    from test_cli import run

    rc, out, err = run(capsys, "sheets", _ball(tmp_path), "-o", tmp_path / "out", "--tolerance", "1.0",
                       "--stock", "6,9,12", "--json")
    assert rc == 0, err
    d = json.loads(out)
    doc = json.loads((tmp_path / "out" / "sheets.json").read_text())
    planes = doc["adaptive"]["planes_mm"]
    rows = doc["slabs"]
    assert [r["thickness_mm"] for r in rows] == pytest.approx(list(np.diff(planes)))
    assert all(r["stock_mm"] in (6.0, 9.0, 12.0) and r["thickness_mm"] == pytest.approx(r["stock_mm"]) for r in rows)
    for r in rows:
        assert named_mm(r["name"]) == pytest.approx(r["stock_mm"])
        text = (tmp_path / "out" / f"{r['name']}.svg").read_text()
        assert f"stock {r['stock_mm']:g} mm" in text
    assert sum(g["slabs"] for g in d["by_thickness"]) == len(rows)
    assert {g["stock_mm"] for g in d["by_thickness"]} == {r["stock_mm"] for r in rows}
    assert all(s["measured_mm"] <= 1.0 for s in doc["adaptive"]["slabs"])


@pytest.mark.slow  # as above
def test_gcode_command_with_tolerance_cuts_unequal_slabs(capsys, tmp_path):
    from test_cli import run

    rc, out, err = run(capsys, "gcode", _ball(tmp_path), "-o", tmp_path / "out", "--tolerance", "1.0",
                       "--span", "400", "--json")
    assert rc == 0, err
    d = json.loads(out)
    progs = d["programs"]
    th = [p["thickness_mm"] for p in progs]
    assert np.ptp(th) > 0.5  # unequal
    for p in progs:
        head = (tmp_path / "out" / f"{p['name']}.nc").read_text().splitlines()[0]
        assert f"thickness {p['thickness_mm']:.6g} mm" in head and named_mm(p["name"]) == pytest.approx(
            p["thickness_mm"])


# -- check_part holds each slab to its own thickness -----------------------------------------------
def flanged_tube(n: int = 3000, seed: int = 0) -> np.ndarray:
    """A closed cylinder r 30, z 0 to 60 mm, with a flange r 30 to 50 mm between z 31 and 33 mm."""
    rng = np.random.default_rng(seed)

    def ring(m, r0, r1, z):
        r, t = np.sqrt(rng.uniform(r0 ** 2, r1 ** 2, m)), rng.uniform(0, 2 * np.pi, m)
        return np.column_stack([r * np.cos(t), r * np.sin(t), np.full(m, z) if np.isscalar(z) else z])

    return np.vstack([ring(n // 2, 30, 30, rng.uniform(0, 60, n // 2)), ring(n // 8, 0, 30, 0.0),
                      ring(n // 8, 0, 30, 60.0), ring(n // 8, 30, 50, 31.0), ring(n // 8, 30, 50, 33.0),
                      ring(n // 20, 50, 50, rng.uniform(31, 33, n // 20))])


def test_check_part_holds_a_thin_slab_to_its_own_thickness():
    """An 8 mm slab between a 28 and a 24 mm one misses the flange inside it (its planes are clear of it):
    the flange's points lie up to 20 mm off the part, beyond half the thin slab plus the separation but
    within half the thickest one plus it, which is the bound the check took for unequal slabs before."""
    from thicklayer.build import build_part
    from thicklayer.core.io import cloud_from_array

    cloud = cloud_from_array(flanged_tube())
    z0 = float(cloud.points[:, 2].min())
    part = build_part(cloud, planes=[z0, z0 + 28, z0 + 36, float(cloud.points[:, 2].max())], sides="slanted")
    assert list(np.round(part.thicknesses, 6)) == [28.0, 8.0, 24.0] and part.bodies == 1
    (w,) = [w for w in part.warnings if "leaves out" in w]
    left = int(re.search(r"leaves out ([0-9,]+) of", w).group(1).replace(",", ""))
    flange = (np.hypot(cloud.points[:, 0], cloud.points[:, 1]) > 31.0)
    assert 0.01 * len(cloud.points) < left <= flange.sum()
    assert "z 31 to 33 mm" in w  # where they are: the flange
