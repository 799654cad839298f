"""The CadQuery plugin: registration, exact contour wires, slabs in the input frame, assembly, the sample.

The cloud is an ellipsoid scanned with its long axis along the file's y (``axis="y"``)
and far from the origin (so it is recentred): both parts of the build-frame -> input-frame
motion are exercised. Volumes are exact (``BRepGProp`` with a tolerance).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cadquery as cq
import numpy as np
import pytest

import cad_plugins.cq_thicklayer as plugin
from thicklayer.core.analytic import Ellipsoid
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import SliceParams, Slicer

ROOT = Path(__file__).resolve().parents[1]
H = 15.0  # mm
SHIFT = np.array([2.0e4, -3.0e4, 5.0e3])  # mm: far enough from the origin to be recentred


exact_volume = plugin.volume


def prismatoid(cloud, planes) -> float:
    """Independent estimate from the slicer alone: sum of h/6 (A0 + 4 Am + A1) over the slabs."""
    slicer = Slicer(cloud, SliceParams(close_gaps=True))
    a = [layer.area for layer in slicer.slice_at(planes)]
    m = [layer.area for layer in slicer.slice_at(0.5 * (planes[:-1] + planes[1:]))]
    return sum((planes[i + 1] - planes[i]) / 6 * (a[i] + 4 * m[i] + a[i + 1]) for i in range(len(m)))


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    """(n, 3) mm in the file's frame: ellipsoid 60 x 80 x 45 mm (x, y, z), up = +y, far away."""
    p = Ellipsoid(80.0, 60.0, 45.0).sample(8000, seed=5)[:, [1, 0, 2]]
    return p + SHIFT


@pytest.fixture(scope="module")
def cloud(points):
    c = cloud_from_array(points, axis="y")
    assert np.abs(c.offset).max() > 1e3  # recentred: the test covers the offset too
    return c


@pytest.fixture(scope="module")
def slab_wp(points):
    return cq.Workplane().thicklayer_slabs(points, axis="y", layer_height=H, sides="slanted")


@pytest.fixture(scope="module")
def reference(cloud):
    """build_part itself (build frame) and the section prismatoid at its planes (slicer only)."""
    from thicklayer.build import build_part

    part = build_part(cloud, layer_height=H, sides="slanted", slice_params=SliceParams(close_gaps=True))
    return part, prismatoid(cloud, part.planes)


# -- registration ------------------------------------------------------------------------------
def test_import_adds_the_methods_and_functions_module_does_not():
    code = (
        "import cadquery as cq\n"
        "import cad_plugins.cq_functions as f\n"
        "assert not hasattr(cq.Workplane, 'thicklayer_slabs')\n"
        "class Mine(cq.Workplane): pass\n"
        "assert f.extend(Mine) is Mine and 'thicklayer_contours' in Mine.__dict__\n"
        "assert not hasattr(cq.Workplane, 'thicklayer_contours')\n"
        "import cad_plugins.cq_thicklayer\n"
        "assert cq.Workplane.thicklayer_slabs is f.thicklayer_slabs\n"
        "assert cq.Workplane.thicklayer_contours is f.thicklayer_contours\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=120)


# -- contours ----------------------------------------------------------------------------------
def test_contour_wires_are_the_slicers_splines_in_the_input_frame(points, cloud):
    wp = cq.Workplane()
    out = wp.thicklayer_contours(points, axis="y", layer_height=H)
    assert out is not wp and out.parent is wp
    wires = out.vals()
    from thicklayer.core.slicer import slice_cloud

    layers = slice_cloud(cloud, layer_height=H, params=SliceParams(close_gaps=True)).layers
    contours = [(layer.z, c) for layer in layers for c in layer.contours]
    assert len(wires) == len(contours) > 0
    for wire, (z, c) in zip(wires, contours):
        (edge,) = wire.Edges()
        curve = edge._geomAdaptor().BSpline()
        assert edge.geomType() == "BSPLINE" and wire.IsClosed() == c.closed
        assert curve.IsPeriodic() == c.closed
        assert curve.NbPoles() == len(c.poles) and curve.Degree() == c.degree  # no re-approximation
        u = np.linspace(*c.domain, 101)
        got = np.array([edge.positionAt(x, mode="parameter").toTuple() for x in u])
        want = cloud.to_input_frame(np.column_stack([c.evaluate(u), np.full(len(u), z)]))
        assert np.abs(got - want).max() < 1e-8


def test_contour_edge_without_cloud_stays_in_the_build_frame(cloud):
    (layer,) = Slicer(cloud).slice_at([0.0])
    c = layer.contours[0]
    edge = plugin.contour_edge(c, 0.0)
    p = edge.positionAt(c.domain[0], mode="parameter").toTuple()
    assert np.allclose(p, [*c.evaluate([c.domain[0]])[0], 0.0], atol=1e-9)


# -- slabs -------------------------------------------------------------------------------------
def test_slabs_one_valid_solid_per_slab_in_the_input_frame(slab_wp, points, reference):
    part, prismatoid = reference
    solids = slab_wp.vals()
    assert len(solids) == sum(len(s.solids) for s in part.slabs) == len(part.slabs)
    assert all(isinstance(s, cq.Solid) and s.isValid() for s in solids)
    assert [s.label for s in solids] == [s.name for s in part.slabs]
    # where the scan is: the solids' box is the cloud's, in the file's own frame
    bb = cq.Compound.makeCompound(solids).BoundingBox()
    lo, hi = points.min(axis=0), points.max(axis=0)
    assert np.allclose([bb.xmin, bb.zmin], [lo[0], lo[2]], atol=2.0)
    assert np.allclose([bb.xmax, bb.zmax], [hi[0], hi[2]], atol=2.0)
    assert lo[1] - H <= bb.ymin and bb.ymax <= hi[1] + H  # the build axis: whole slabs
    # the same solids as build_part, moved rigidly
    assert [exact_volume(s) for s in solids] == pytest.approx(
        [exact_volume(s) for slab in part.slabs for s in slab.solids], rel=1e-9)
    # and an independent estimate: ruled sides lie a little inside the convex surface
    volume = sum(exact_volume(s) for s in solids)
    assert 0.93 * prismatoid < volume < 1.005 * prismatoid


def test_assembly_names_colours_and_step(slab_wp, tmp_path):
    assy = plugin.assembly(slab_wp, name="egg")
    names = [child.name for child in assy.children]
    assert names == [s.label for s in slab_wp.vals()]
    assert len({child.color.toTuple() for child in assy.children}) > 1
    step = tmp_path / "egg.step"
    assy.export(str(step))
    back = cq.importers.importStep(str(step)).solids().vals()
    assert len(back) == len(names)
    assert sum(exact_volume(s) for s in back) == pytest.approx(
        sum(exact_volume(s) for s in slab_wp.vals()), rel=1e-6)
    assert all(n.encode() in step.read_bytes() for n in names)


def test_array_path_and_cloud_are_the_same_input(points, cloud, tmp_path):
    path = tmp_path / "egg.xyz"
    np.savetxt(path, points, fmt="%.6f")
    by_path = plugin.as_cloud(path, axis="y")
    assert np.allclose(by_path.points, cloud.points, atol=1e-5)
    assert plugin.as_cloud(cloud) is cloud
    with pytest.raises(ValueError, match="cloud must be a thicklayer Cloud, .* got a dict"):
        plugin.as_cloud({"x": 1})


# -- the sample --------------------------------------------------------------------------------
@pytest.mark.slow
def test_cadquery_example_on_the_bunny(tmp_path):
    """samples/cadquery_example.py end to end, its STEP checked against the slicer's own sections."""
    from thicklayer.core.io import read_cloud
    from thicklayer.core.planes import slab_planes

    p = subprocess.run([sys.executable, str(ROOT / "samples" / "cadquery_example.py"), str(tmp_path)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    solids = cq.importers.importStep(summary["step"]).solids().vals()
    assert len(solids) == summary["solids"] > 0
    assert all(s.isValid() for s in solids)
    assert summary["contours"] > 0
    cloud = read_cloud(ROOT / "samples" / "bunny.ply", axis="y")
    z = cloud.points[:, 2]
    estimate = prismatoid(cloud, slab_planes(float(z.min()), float(z.max()), 20.0))
    # integrated to 1e-3 (relative) rather than 1e-6: 0.3 s instead of 5.4 s on these 11 solids, and
    # 2e-4 off the 1e-6 value (measured), far inside the 10 % this checks against the slicer's estimate
    assert sum(exact_volume(s, tolerance=1e-3) for s in solids) == pytest.approx(estimate, rel=0.10)
    # in the scan's frame: up is +y, so the solids span the cloud's y range
    bb = cq.Compound.makeCompound(solids).BoundingBox()
    raw = cloud.to_input_frame(cloud.points)
    assert raw[:, 1].min() - 1e-6 <= bb.ymin + 1.0 and bb.ymax <= raw[:, 1].max() + 20.0


def _label_mm(label: str) -> float:
    import re

    m = re.fullmatch(r"layer_\d{3}_([0-9.]+)mm(_\d+)?", label)
    assert m, label
    return float(m.group(1))


def test_unequal_slabs_are_labelled_with_their_thickness(points):
    """Explicit unequal planes through the plugin: each solid's label says its slab's thickness, which is
    the solid's own extent along the build axis (the file's y here)."""
    c = cloud_from_array(points, axis="y")
    zc = c.points[:, 2]
    planes = np.array([zc.min(), zc.min() + 12.0, zc.min() + 21.0, zc.min() + 45.0, zc.max()])
    wp = cq.Workplane().thicklayer_slabs(points, axis="y", planes=planes, sides="slanted")
    solids = wp.vals()
    assert len(solids) == 4
    th = np.diff(planes)
    for k, s in enumerate(solids):
        bb = s.BoundingBox()
        assert _label_mm(s.label) == pytest.approx(round(th[k], 2))
        if 0 < k < len(solids) - 1:  # a slab between two others fills its thickness (the end ones are capped)
            assert bb.ymax - bb.ymin == pytest.approx(th[k], abs=1e-4)
        else:
            assert th[k] / 2 < bb.ymax - bb.ymin <= th[k] + 1e-4


@pytest.mark.slow  # a real build to a tolerance, measured: ~20 s on the shared cores
def test_slabs_to_a_tolerance_and_stock_through_the_plugin():
    from thicklayer.core.analytic import Sphere

    pts = Sphere(25.0).sample(1500, seed=5)
    solids = plugin.slabs(pts, tolerance=1.0, stock=[6, 9, 12])
    assert len(solids) >= 4
    for k, s in enumerate(solids):
        bb = s.BoundingBox()
        mm = _label_mm(s.label)
        assert mm in (6.0, 9.0, 12.0)
        if 0 < k < len(solids) - 1:  # a slab between two others fills its thickness (the end ones are capped)
            assert bb.zmax - bb.zmin == pytest.approx(mm, abs=1e-4)
        else:
            assert bb.zmax - bb.zmin <= mm + 1e-4
