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
