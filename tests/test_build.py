"""build_part end to end: real slicer, exports read back, deviation report, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from thicklayer.build import build_part
from thicklayer.core.analytic import Sphere
from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.errors import ExportError, InputError
from thicklayer.kernel.export import read_3mf, read_step
from thicklayer.planning.params import BuildParams

ROOT = Path(__file__).resolve().parents[1]
BUNNY = ROOT.parent / "shared" / "data" / "bunny-scans" / "bun.conf"


@pytest.fixture(scope="module")
def sphere_part():
    """A sphere of 40 mm from 6000 points through the real slicer, 8 mm slanted slabs."""
    pts = Sphere(40.0).sample(6000, seed=3)
    cloud = cloud_from_array(pts, recenter=False)
    return build_part(cloud, layer_height=8.0, sides="slanted"), cloud


def test_real_slicer_sphere_is_closed_with_genus_zero(sphere_part):
    part, cloud = sphere_part
    assert len(part.slabs) == 10
    assert [s.name for s in part.slabs] == [f"layer_{i:03d}" for i in range(10)]
    assert part.genus == 0
    assert part.mesh().is_watertight
    assert part.volume == pytest.approx(4 / 3 * np.pi * 40.0 ** 3, rel=0.03)
    rep = part.deviation(cloud)
    assert rep.overall["count"] == len(cloud)
    assert rep.subset(range(2, 8))["max"] < 0.6


def test_planes_come_from_their_integer_index(sphere_part):
    part, _ = sphere_part
    z0, h = part.planes[0], part.layer_height
    assert all(z == z0 + i * h for i, z in enumerate(part.planes))
    for a, b in zip(part.slabs, part.slabs[1:]):
        assert a.z1 == b.z0  # bit for bit


def test_step_round_trip_names_count_validity_volume(sphere_part, tmp_path):
    import cadquery as cq

    part, _ = sphere_part
    path = tmp_path / "part.step"
    part.export_step(path)
    text = path.read_text(errors="replace")
    assert "AP214" in text.upper() or "AUTOMOTIVE_DESIGN" in text.upper()
    assert "B_SPLINE_SURFACE" in text.upper()  # exact geometry, not facets
    named = read_step(path)
    assert [n for n, _ in named] == [s.name for s in part.slabs]
    vols = [cq.Shape.cast(s).Volume() for _, s in named]
    assert sum(vols) == pytest.approx(part.volume, rel=1e-3)
    wp = cq.importers.importStep(str(path))
    solids = wp.solids().vals()
    assert len(solids) == sum(len(s.solids) for s in part.slabs)
    assert all(s.isValid() for s in solids)
    assert sum(s.Volume() for s in solids) == pytest.approx(part.volume, rel=1e-3)


def test_stl_and_3mf_round_trip(sphere_part, tmp_path):
    part, _ = sphere_part
    stl = tmp_path / "part.stl"
    part.export_stl(stl)
    m = trimesh.load(stl, file_type="stl", process=True)  # STL stores each triangle's corners: merge them
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(part.manifold.volume(), rel=1e-5)
    tmf = tmp_path / "part.3mf"
    part.export_3mf(tmf)
    v, f = read_3mf(tmf)
    m3 = trimesh.Trimesh(v, f, process=False)
    assert m3.is_watertight
    assert m3.volume == pytest.approx(part.manifold.volume(), rel=1e-6)


def test_export_tolerance_option(sphere_part, tmp_path):
    part, _ = sphere_part
    fine, coarse = tmp_path / "fine.stl", tmp_path / "coarse.stl"
    part.export_stl(fine)
    part.export_stl(coarse, tolerance=0.2)
    mf = trimesh.load(fine, file_type="stl", process=True)
    mc = trimesh.load(coarse, file_type="stl", process=True)
    assert len(mc.faces) < len(mf.faces)
    assert mc.is_watertight
    assert mc.volume == pytest.approx(mf.volume, rel=5e-3)


def test_exports_are_atomic(sphere_part, tmp_path, monkeypatch):
    part, _ = sphere_part
    part.export_stl(tmp_path / "missing" / "part.stl")  # a missing folder is made when the file is written
    assert (tmp_path / "missing" / "part.stl").stat().st_size > 84
    target = tmp_path / "keep.stl"
    target.write_bytes(b"old")
    from thicklayer.kernel import export

    def broken(path, v, f):
        return export.atomic_write(path, lambda tmp: (_ for _ in ()).throw(OSError("disk full")))

    monkeypatch.setattr(export, "write_stl", broken)
    with pytest.raises(ExportError, match="disk full"):
        part.export_stl(target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".keep")] == []


def test_deviation_report_table_and_json(sphere_part, tmp_path):
    part, cloud = sphere_part
    rep = part.deviation(cloud)
    d = json.loads(rep.to_json())
    assert d["units"] == "mm" and len(d["per_slab"]) == len(part.slabs)
    assert set(d["overall"]) >= {"median", "p95", "max", "count"}
    assert d["volume_mm3"] == pytest.approx(part.volume)
    lines = rep.table().splitlines()
    assert len(lines) == len(part.slabs) + 3 and lines[-1].startswith("volume")
    out = tmp_path / "report.json"
    rep.write_json(out)
    assert json.loads(out.read_text()) == d


def test_vertical_outer_encloses_and_mid_does_not():
    from test_kernel_shapes import AnalyticSlicer

    shape = Sphere(40.0)
    slicer = AnalyticSlicer(shape)
    outer = build_part(slicer, layer_height=8.0, sides="vertical", vertical="outer")
    mid = build_part(slicer, layer_height=8.0, sides="vertical", vertical="mid")
    truth = 4 / 3 * np.pi * 40.0 ** 3
    assert outer.volume > truth > mid.volume * 0.98
    for slab in outer.slabs:
        v = slab.mesh_vertices
        zc = np.clip(0.0, slab.z0, slab.z1)  # the widest true section in the slab
        assert np.hypot(v[:, 0], v[:, 1]).max() >= np.sqrt(40.0 ** 2 - zc ** 2) - 1e-6


def test_plane_contours_as_source():
    from test_kernel_shapes import AnalyticSlicer

    slicer = AnalyticSlicer(Sphere(40.0))
    layers = slicer.slice_at(np.arange(-36.0, 37.0, 8.0))
    part = build_part(layers, sides="slanted")
    assert len(part.slabs) == len(layers) - 1 and part.genus == 0
    vert = build_part(layers, sides="vertical")
    assert vert.genus == 0
    with pytest.raises(InputError, match="curved"):
        build_part(layers, sides="curved")
    with pytest.raises(InputError):
        build_part(layers, layer_height=5.0)


@pytest.mark.parametrize("kwargs", [dict(layer_height=5.0, layers=3), dict(), dict(layer_height=-1.0),
                                    dict(layer_height=5.0, sides="wavy"),
                                    dict(layer_height=5.0, vertical="inner")])
def test_bad_parameters(sphere_part, kwargs):
    _, cloud = sphere_part
    with pytest.raises(InputError):
        build_part(cloud, **kwargs)


@pytest.mark.slow
@pytest.mark.skipif(not BUNNY.exists(), reason="the bunny scans are not there")
def test_bunny_scans_curved_5mm():
    cloud = read_cloud(BUNNY, units="m", axis="y")
    part = build_part(cloud, layer_height=5.0, sides="curved", params=BuildParams())
    assert part.mesh().is_watertight
    assert part.genus == 0
    assert all(s.isValid() for slab in part.slabs for s in slab.solids)
    rep = part.deviation(cloud)
    assert rep.overall["p95"] <= 0.5, rep.table()


@pytest.mark.parametrize("sides", ["curved", "slanted"])
def test_a_contour_that_lives_inside_one_slab_is_built_capped(sides):
    """A small sphere (r 4 mm, z -2 to 6) beside a large one, between two planes 16 mm apart (z -8
    and 8): the planes see only the large sphere, the sections inside the slab see both. The small
    one is built from where the bisection finds it appearing to where it vanishes, flat caps at
    both ends, as its own body; the note says so.

    Volume: the bisection brackets each end to h / 2 / 2**cap_steps = 0.5 mm, and the slicer loses
    the contour some way before the pole (too few points on a tiny loop): the solid ends about 1 mm
    short of each pole, which leaves out two caps of about pi 1^2 (3 r - 1) / 3 = 11.5 mm^3 each,
    8.6 % of 4/3 pi 4^3 = 268 mm^3. With the implicit check the slicer keeps the loop nearer the
    pole, and a flat cap up to the bisection's 0.5 mm past it holds at most a disc of radius
    sqrt(2 r 0.5) = 2 mm and 0.5 mm thick more than the sphere there (6.3 mm^3, 2.3 % a pole).
    Curved sides through the sections between: within -12 % and +6 % (measured +3.4 %). Ruled sides through three sections only (the end at z = -1, the
    mid-height one at 0 and the end at 5) cut inside the sphere's bulge: measured -34 %, checked
    within -40 % and +6 %. The large sphere's volume is the one it has built alone (within 1 %)."""
    big = Sphere(30.0).sample(30000, seed=3)
    small = Sphere(4.0).sample(3000, seed=4) + [45.0, 0.0, 2.0]
    part = build_part(cloud_from_array(np.vstack([big, small])), layer_height=16.0, z_start=-30.0 + 6.0,
                      sides=sides)
    notes = [n for n in part.notes if "lie on neither plane" in n]
    assert len(notes) == 1, part.notes
    slab = next(s for s in part.slabs if s.z0 < 2.0 < s.z1)
    assert f"z {slab.z0:g} to {slab.z1:g}" in notes[0]
    assert "built from z " in notes[0] and notes[0].endswith("mm, capped")
    a, b = (float(x) for x in notes[0].split("built from z ")[1].split(" mm")[0].split(" to "))
    assert -2.0 < a < 0.0 and 4.0 < b < 6.0
    bodies = sorted(part.manifold.decompose(), key=lambda m: m.volume())
    assert len(bodies) == 2
    small_v, big_v = bodies[0].volume(), bodies[1].volume()
    truth = 4 / 3 * np.pi * 4.0 ** 3
    low = 0.88 if sides == "curved" else 0.60
    assert low * truth < small_v < 1.06 * truth
    box = np.asarray(bodies[0].bounding_box())
    assert 40.0 < box[0] and box[3] < 50.0 and a - 1e-6 <= box[2] and box[5] <= b + 1e-6
    alone = build_part(cloud_from_array(big), layer_height=16.0, z_start=-30.0 + 6.0, sides=sides)
    assert big_v == pytest.approx(alone.volume, rel=0.01)


def _waist_with_bump(bump: bool) -> np.ndarray:
    """An hourglass r(z) = 20 + |z - 20| / 2 (z 0 to 40, end discs r 30) and, if ``bump``, a sphere
    r 3 at (25, 0, 20): 2 mm clear of the waist (r 20 at z 20), one point cloud."""
    rng = np.random.default_rng(3)
    z, a = rng.uniform(0.0, 40.0, 40000), rng.uniform(0.0, 2 * np.pi, 40000)
    r = 20.0 + 0.5 * np.abs(z - 20.0)
    rr, aa = 30.0 * np.sqrt(rng.random(6000)), rng.uniform(0.0, 2 * np.pi, 6000)
    pts = [np.column_stack([r * np.cos(a), r * np.sin(a), z]),
           np.column_stack([rr * np.cos(aa), rr * np.sin(aa), np.where(rng.random(6000) < 0.5, 0.0, 40.0)])]
    if bump:
        pts.append(Sphere(3.0).sample(3000, seed=4) + [25.0, 0.0, 20.0])
    return np.vstack(pts)


def _sphere_outside(r_cyl: float, z0: float, z1: float) -> float:
    """Volume (mm^3) of the sphere r 3 at (25, 0, 20) outside the cylinder r ``r_cyl``, z0 to z1."""
    areas = []
    zs = np.linspace(z0, z1, 801)
    for z in zs:
        rho = np.sqrt(max(9.0 - (z - 20.0) ** 2, 0.0))
        x = np.linspace(25.0 - rho, 25.0 + rho, 2001)
        h = np.sqrt(np.maximum(rho ** 2 - (x - 25.0) ** 2, 0.0))
        inner = np.minimum(h, np.sqrt(np.maximum(r_cyl ** 2 - x ** 2, 0.0)))
        areas.append(np.trapezoid(2 * (h - inner), x))
    return float(np.trapezoid(areas, zs))


@pytest.fixture(scope="module")
def waist_parts():
    """Planes z 12 and 28 (16 mm apart): the planes see the hourglass (r 24 at both), the sections
    between them see the sphere too, a separate contour. Slanted sides rule the hourglass's slab
    into the cylinder r 24, whose material the sphere (x 22 to 28) crosses: before, the sphere was
    left out with the note '... are not built (they cross the slab's other pieces)'."""
    kw = dict(layer_height=16.0, z_start=12.0, sides="slanted")
    part = build_part(cloud_from_array(_waist_with_bump(True), recenter=False), **kw)
    alone = build_part(cloud_from_array(_waist_with_bump(False), recenter=False), **kw)
    return part, alone, kw


def test_a_contour_inside_a_slab_that_crosses_its_piece_is_fused_with_it(waist_parts):
    """The sphere's capped solid is fused with the slab's piece: one solid (valid B-rep) in slab 1,
    one shell, genus 0.

    Section at z 20 (a section of the bump, a plane of the ruled cylinder): the part's exceeds the
    hourglass-alone part's by the disc r 3 outside the circle r 24, 20.33 mm^2 (numerically);
    within 10 %: a fit 0.1 mm off along the 14 mm of arc outside moves it 1.4 mm^2 (measured
    -0.06 %). Volume: the part's exceeds the alone part's by the sphere outside r 24, 84.8 mm^3;
    the bump's ends are bisected to 0.5 mm and found about 1 mm short of the poles (built z 18
    to 22, which holds 70.7 mm^3 of it, -17 %) and its ruled sides cut inside the bulge: within
    -30 % and +3 % (measured -15.5 %)."""
    import cadquery as cq

    part, alone, _ = waist_parts
    notes = [n for n in part.notes if "lie on neither plane" in n]
    assert len(notes) == 1, part.notes
    assert "capped, fused with the slab's piece 1 of 1 (loft)" in notes[0], notes[0]
    a, b = (float(x) for x in notes[0].split("built from z ")[1].split(" mm")[0].split(" to "))
    assert 17.0 < a < 19.0 and 21.0 < b < 23.0
    assert not any("cross the slab's other pieces" in n for n in part.notes)
    assert part.genus == 0
    assert len(part.manifold.decompose()) == 1
    slab = next(s for s in part.slabs if s.z0 == 12.0)
    assert len(slab.solids) == 1 and slab.kinds == ["cap"]
    assert all(s.isValid() for sl in part.slabs for s in sl.solids)
    assert cq.Compound.makeCompound(slab.solids).isValid()
    from thicklayer.kernel.union import mesh_volume

    assert mesh_volume(slab.mesh_vertices, slab.mesh_triangles) == pytest.approx(slab.volume, rel=0.002)
    extra = part.manifold.slice(20.0).area() - alone.manifold.slice(20.0).area()
    assert extra == pytest.approx(20.33, rel=0.10)
    truth = _sphere_outside(24.0, 17.0, 23.0)
    assert truth == pytest.approx(84.8, abs=0.1)
    assert 0.70 * truth < part.volume - alone.volume < 1.03 * truth


def test_a_fuse_that_fails_its_check_leaves_the_contour_out(waist_parts, monkeypatch):
    """With the fused solid's volume check made impossible the kernel builds the piece alone: the
    note is the old one with the reason, and the part is the hourglass alone's (the sphere's points
    move the fits on the planes a little: within 0.05 %, measured +0.008 %, as before the fuse),
    some 70 mm^3 below the part with the sphere fused."""
    from thicklayer.kernel import slabs

    fused, alone, kw = waist_parts
    monkeypatch.setattr(slabs, "FUSE_REL_TOL", -1.0)
    part = build_part(cloud_from_array(_waist_with_bump(True), recenter=False), **kw)
    notes = [n for n in part.notes if "lie on neither plane" in n]
    assert len(notes) == 1 and "are not built (fusing them with the piece they cross failed" in notes[0], notes
    assert part.genus == 0 and len(part.manifold.decompose()) == 1
    assert part.volume == pytest.approx(alone.volume, rel=5e-4)
    assert part.volume < fused.volume - 0.7 * _sphere_outside(24.0, 17.0, 23.0)


# -- a cavity open to below (the hollow bunny statue on its base, in small) ------------------------
def _ring_points(rad, z, s):
    n = max(8, int(round(2 * np.pi * rad / s)))
    t = np.arange(n) * (2 * np.pi / n) + 0.37 * rad / s  # rings of a disc not lined up
    return np.column_stack([rad * np.cos(t), rad * np.sin(t), np.full(n, float(z))])


def _cylinder_points(rad, z0, z1, s):
    return np.vstack([_ring_points(rad, z, s) for z in np.linspace(z0, z1, int(round((z1 - z0) / s)) + 1)])


def _disc_points(r0, r1, z, s):
    return np.vstack([_ring_points(r, z, s) for r in np.arange(r1, max(r0, 0.5 * s) - 1e-9, -s)])


def cup_on_feet(gap=None, s=0.5):
    """A thick-walled cup upside down on three feet, sampled every ``s`` mm: wall from r = 20 to
    R = 30 mm, z 0 to 40, the cavity (r 20) open at the bottom up to its ceiling at z = 30.5, and
    three feet (r 3 mm, under the wall at r = 25) from z = -3 to 0. ``gap``: (angle from, to, rad;
    z from, to) of the outer wall left unscanned."""
    feet = [(25 * np.cos(a), 25 * np.sin(a)) for a in np.radians([90, 210, 330])]
    wall = _cylinder_points(30.0, 0.0, 40.0, s)
    if gap is not None:
        t = np.mod(np.arctan2(wall[:, 1], wall[:, 0]), 2 * np.pi)
        wall = wall[~((t >= gap[0]) & (t <= gap[1]) & (wall[:, 2] >= gap[2]) & (wall[:, 2] <= gap[3]))]
    bottom = _disc_points(20.0, 30.0, 0.0, s)
    bottom = bottom[np.min([np.hypot(*(bottom[:, :2] - f).T) for f in feet], axis=0) > 3.0]
    pts = [wall, _cylinder_points(20.0, 0.0, 30.5, s), _disc_points(0.0, 20.0, 30.5, s),
           _disc_points(0.0, 30.0, 40.0, s), bottom]
    for f in feet:
        pts += [p + [f[0], f[1], 0.0] for p in (_cylinder_points(3.0, -3.0, 0.0, s), _disc_points(0.0, 3.0, -3.0, s))]
    return np.vstack(pts)


def _axis_clear(part, z0, z1):
    """True if no slice of the body from z0 to z1 (0.1 mm apart) has material at x = y = 0."""
    from manifold3d import CrossSection

    probe = CrossSection.square([0.2, 0.2], center=True)
    return all((part.manifold.slice(z) ^ probe).area() == 0 for z in np.arange(z0, z1, 0.1))


@pytest.mark.parametrize("gap", [None, (1.0, 1.0 + 5 / 30.0, 3.0, 6.0)], ids=["clean", "scan-gap"])
def test_a_cavity_open_to_below_stays_open(gap):
    """The cup's cavity reaches the part's bottom: slab 0 (z -3 to 7 mm) holds the feet merging
    into the wall, whose hole is on its upper plane only. The slicer used to see the wall's end a
    little below the rim (z -0.97 mm, its votes band) but lose the hole there first (z -0.5): capped
    there, that made a floor 0.47 mm thick and sealed the cavity (a void of 39,600 mm^3, genus -1).
    With a 5 mm gap in the scan of the outer wall at z 3 to 6 mm, the slicer also loses the outer
    contour at z 3.75 to 5.25 (the hole then nests as an outer), and the intermediate section at
    z 4.5 capped the hole there (void 32,200 mm^3). Now no plane below the rim has a contour of
    the wall (the scan does not cross it there) but each foot keeps its own, and the cavity opens
    to below from the wall's bottom."""
    part = build_part(cloud_from_array(cup_on_feet(gap), recenter=False), layer_height=10.0, sides="curved")
    assert part.genus == 0
    assert len(part.manifold.decompose()) == 1  # no inner shell
    assert not [n for n in part.notes if "sealed void" in n]
    # the feet are built as three columns up to the wall (r 3 mm: 28.3 mm^2 each); one 10 mm slab
    # holds them and the wall's bottom, and its curved sides interpolate the feet between their
    # sections, so 20 % (the merge into the ring at z 0 widens them above z -1)
    feet = part.manifold.slice(-1.0)
    assert len(feet.to_polygons()) == 3
    assert feet.area() == pytest.approx(3 * np.pi * 3.0 ** 2, rel=0.2)
    # the axis of the cup is clear from below the body up to just under the ceiling: the cavity opens
    # to below (its bottom end is where the wall's is, within the slicer's band of about 1 mm)
    assert _axis_clear(part, -3.0, 30.0)
    # the wall in slab 0, through the gap's heights too: a ring of pi (30^2 - 20^2) mm^2 (0.5 %: the
    # contours of a clean cylinder are within hundredths of a millimetre)
    for z in (2.0, 4.5):
        cs = part.manifold.slice(z)
        assert len(cs.to_polygons()) == 2
        assert cs.area() == pytest.approx(np.pi * (30.0 ** 2 - 20.0 ** 2), rel=0.005)
    # the cavity ends at its ceiling (z 30.5), within the bisection's 0.31 mm: the hole's contour
    # extrapolated past it by the slicer's band put it at 31.15 before
    assert not _axis_clear(part, 30.85, 31.0)
    # the body is the wall, the top and the feet: 75,024 mm^3 analytic, -0.15 % built (top at 40.05,
    # ceiling at 30.55); before, +2.6 % (wall bottom at -0.97, ceiling 31.15, top 40.4)
    assert part.manifold.volume() == pytest.approx(75024.0, rel=0.01)


def test_a_sealed_void_is_named_in_a_note():
    from manifold3d import Manifold

    from thicklayer.build import void_notes

    box = Manifold.cube([20.0, 20.0, 20.0], center=True)
    hollow = box - Manifold.cube([10.0, 10.0, 4.0], center=True).translate([0.0, 0.0, 5.0])
    (note,) = void_notes(hollow)
    assert "sealed void of 400 mm^3" in note and "z 3 to 7 mm" in note
    assert void_notes(box) == []
    ring = box - Manifold.cube([10.0, 10.0, 30.0], center=True)  # a hole through it: no void
    assert void_notes(ring) == []


def test_a_closed_hollow_scan_builds_with_its_sealed_void_named():
    """Two concentric sampled spheres (R 40 and 25 mm): a hollow ball, built through the real
    slicer, planner and manifold3d union. The union's mesh has two shells, the inner one
    facing in; the void is found from them, not from ``Manifold.decompose()`` (which
    manifold3d 4.0 stopped splitting voids off with). Slanted slabs of 6 mm cut inside the
    true sphere by the chords' sag (about 0.6 % of a 25 mm ball's volume at this height), so
    the void's volume is within 5 % of 4/3 pi 25^3 and its box within one slab of +-25 mm."""
    pts = np.vstack([Sphere(40.0).sample(12000, seed=5), Sphere(25.0).sample(6000, seed=6)])
    part = build_part(cloud_from_array(pts, recenter=False), layer_height=6.0, sides="slanted")
    shells = sorted(part.shells, key=lambda s: s["volume"])
    assert len(shells) == 2 and part.bodies == 1
    inner, outer = shells
    assert inner["volume"] == pytest.approx(-4 / 3 * np.pi * 25.0 ** 3, rel=0.05)
    assert outer["volume"] == pytest.approx(4 / 3 * np.pi * 40.0 ** 3, rel=0.05)
    assert np.allclose(inner["bounds"][0][:2], -25.0, atol=1.0) and np.allclose(inner["bounds"][1][:2], 25.0, atol=1.0)
    assert -25.0 - 6.0 < inner["bounds"][0][2] < -25.0 + 6.0
    voids = [n for n in part.notes if "sealed void" in n]
    assert len(voids) == 1 and f"{-inner['volume']:.4g} mm^3" in voids[0]


def test_a_slab_plane_through_a_flat_face_is_named_in_the_part_notes(shelf_points):
    """The slicer's note on a plane that runs through a flat face reaches Part.notes first.

    With a plane at the shelf (z 10) the part is 3.7 % over the true volume
    (40,841 mm^3) and the note says why; planes clear of it (z_start 2.5)
    give no such note and -1.4 % (the open ends found to 0.08 mm, and the
    ruled sides across the shelf's step).
    """
    cloud = cloud_from_array(shelf_points)
    through = build_part(cloud, layer_height=5.0, z_start=0.0, sides="slanted")
    assert "plane z 10.00 mm runs through a near-horizontal face" in through.notes[0]
    clear = build_part(cloud, layer_height=5.0, z_start=2.5, sides="slanted")
    assert not any("near-horizontal face" in n for n in clear.notes)
    true = np.pi * (30.0 ** 2 + 20.0 ** 2) * 10.0
    assert clear.volume == pytest.approx(true, rel=0.02)


# -- flat end faces off the slab grid -----------------------------------------------------------
def _drum(s=0.5):
    """A closed drum, r 20 mm, z 0 to 30: wall and both flat ends sampled every ``s`` mm."""
    return np.vstack([_cylinder_points(20.0, 0.0, 30.0, s), _disc_points(0.0, 20.0, 0.0, s),
                      _disc_points(0.0, 20.0, 30.0, s)])


def test_no_contour_past_a_flat_end_face():
    """Planes 0.1 to 0.4 mm past a drum's flat ends have no contour; 0.05 mm inside, the whole section.

    The wall's surfels extrapolated the section past the end by up to half
    the vote band (1.1 mm here): contours of the full 1,247 mm^2 came out at
    z -0.4 and 30.3. Past the end, every scanned point near the contour is
    on one side of the plane.
    """
    from thicklayer.core.slicer import SliceParams, Slicer

    slicer = Slicer(cloud_from_array(_drum(), recenter=False), SliceParams(close_gaps=True))
    z = [-0.4, -0.2, -0.1, 0.05, 29.95, 30.1, 30.2, 30.4]
    layers = slicer.slice_at(z, workers=1)
    for L in layers:
        if 0.0 < L.z < 30.0:
            assert len(L.contours) == 1 and L.contours[0].area == pytest.approx(np.pi * 20.0 ** 2, rel=0.01)
        else:
            assert L.contours == [], L.z


def test_a_drum_off_the_slab_grid_does_not_overshoot_its_ends():
    """Slanted slabs on a 10 mm grid from z -3 (the drum spans 0 to 30): the part ends at its flat faces.

    Each end is bracketed by bisection to 10 / 2**4 = 0.625 mm and capped
    half-way: within 0.31 mm, so within 2 x 0.31 mm x 1,257 mm^2 = 2.1 % of
    the 37,699 mm^3 (measured +0.0003 %). Before, the contours that the
    wall's surfels extrapolated past the ends made it +3.0 % (and capped at
    the near end of the bracket, with those gone, -1.0 %).
    """
    part = build_part(cloud_from_array(_drum(), recenter=False), layer_height=10.0, z_start=7.0,
                      sides="slanted")
    truth = np.pi * 20.0 ** 2 * 30.0
    assert part.mesh().is_watertight and part.genus == 0
    assert part.volume == pytest.approx(truth, rel=0.021)
    lo, hi = part.mesh().bounds[:, 2]
    assert lo == pytest.approx(0.0, abs=0.32) and hi == pytest.approx(30.0, abs=0.32)


def test_vertical_prisms_stop_where_the_part_does():
    """Vertical slabs on a grid off the part (z_start 7: slabs from -3 to 37 around a drum of 0 to 30).

    The end slabs' prisms ran the slab's full 10 mm: +33 % (12,566 mm^3 for
    7 mm of drum in the bottom slab, 3 mm in the top one). They now stop at
    the cloud's z extent, within the drum's 0.5 mm sampling of it (measured
    -0.001 %), and a note says so.
    """
    part = build_part(cloud_from_array(_drum(), recenter=False), layer_height=10.0, z_start=7.0,
                      sides="vertical")
    truth = np.pi * 20.0 ** 2 * 30.0
    assert part.volume == pytest.approx(truth, rel=0.005)
    assert part.slabs[0].volume == pytest.approx(np.pi * 20.0 ** 2 * 7.0, rel=0.005)
    assert [n for n in part.notes if "slab 0 (z -3 to 7 mm): the part runs from z 0 to 7 mm" in n], part.notes
    assert part.slabs[0].z0 == -3.0  # the slab (a sheet of stock) is still 10 mm
