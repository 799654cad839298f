"""Topology of built parts against their clouds (issue 13, defect 2.3).

* an open scan that falls apart into bodies (a sphere with a cone cut out of its side) is warned of;
* a torus on its side with a plane exactly where its two sections merge is one body of genus 1,
  with every kind of side, and the planner's sections make one ring on a family of tori, layer
  heights and plane offsets;
* :mod:`thicklayer.core.topology` reads the components and handles a cloud (and a stack of
  contours) has; :func:`thicklayer.build.check_part` warns when the part differs from the cloud
  or leaves out a share of it, and ``strict`` / ``--strict`` fails instead.
"""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.build import build_part, check_part
from thicklayer.core.analytic import Sphere, Torus
from thicklayer.core.planes import slab_boundaries
from thicklayer.core.slicer import SliceParams, Slicer
from thicklayer.core.topology import cloud_topology, polygon_topology
from thicklayer.core.types import Cloud
from thicklayer.errors import PartCheckError


def _circle(cx: float, cy: float, r: float, hole: bool = False, n: int = 64):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) * (-1 if hole else 1)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)], hole


def _coned_sphere(n: int, half_angle: float, seed: int = 0) -> np.ndarray:
    """A sphere of 50 mm with the points within ``half_angle`` degrees of +x dropped (a cone of
    twice that aperture, apex at the centre, cut out of its side: a scan with a big hole)."""
    pts = Sphere(50.0).sample(n, seed=seed)
    u = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    return pts[u[:, 0] < np.cos(np.radians(half_angle))]


def _separation(pts: np.ndarray) -> float:
    """The slicer's default separation (4 x the 90th-percentile point spacing, at least 1.5 mm)."""
    from thicklayer.core.stats import point_spacing

    return max(4.0 * point_spacing(pts, quantile=0.9), 1.5)


# -- the pure module ---------------------------------------------------------------------
def test_polygon_graph_counts_rings_pieces_and_through_holes():
    ring_on_side = [[_circle(0, 0, 20)], [_circle(-15, 0, 5), _circle(15, 0, 5)],
                    [_circle(-15, 0, 5), _circle(15, 0, 5)], [_circle(0, 0, 20)]]
    t = polygon_topology(ring_on_side)
    assert (t.components, t.handles) == (1, 1)
    # a plane that lost its section parts the stack (what the torus's saddle plane did)
    lost = ring_on_side[:1] + [[]] + ring_on_side[2:]
    assert polygon_topology(lost).components == 2
    # a ring lying flat: a hole open at both ends is a handle; a cup's hole (closed below) is not
    flat = [[_circle(0, 0, 20), _circle(0, 0, 8, hole=True)] for _ in range(3)]
    assert polygon_topology(flat).handles == 1
    cup = [[_circle(0, 0, 20)]] + flat
    assert (polygon_topology(cup).components, polygon_topology(cup).handles) == (1, 0)
    # two below meeting two above inside one slab meet at one height (one hub): no handle
    cross = [[_circle(-6, 0, 5), _circle(6, 0, 5)], [_circle(-3, 0, 5), _circle(3, 0, 5)]]
    assert polygon_topology(cross).handles == 0


@pytest.mark.parametrize("surface, n, handles", [
    (Torus(40, 12, axis="x"), 12000, 1), (Torus(40, 12, axis="z"), 12000, 1), (Sphere(40), 5000, 0)])
def test_cloud_graph_reads_the_surface_handles(surface, n, handles):
    pts = surface.sample(n, seed=4)
    z = pts[:, 2]
    for h, z0 in ((7.0, float(z.min())), (5.5, 1.3)):
        t = cloud_topology(pts, slab_boundaries(z.min(), z.max(), h, z0), radius=_separation(pts))
        assert (t.components, t.handles) == (1, handles), (h, z0, t)


def test_cloud_graph_counts_separate_and_nested_surfaces():
    a = Sphere(20).sample(3000, seed=1)
    two = np.vstack([a, a + [60.0, 0, 0]])
    z = two[:, 2]
    assert cloud_topology(two, slab_boundaries(z.min(), z.max(), 6.0, z.min()), _separation(two)).components == 2
    hollow = np.vstack([Sphere(30).sample(5000, seed=2), Sphere(18).sample(2000, seed=3)])
    z = hollow[:, 2]
    t = cloud_topology(hollow, slab_boundaries(z.min(), z.max(), 6.0, z.min()), _separation(hollow))
    assert (t.components, t.handles) == (2, 0)  # a body and its sealed void: two closed shells


# -- an open scan -----------------------------------------------------------------------------
def test_an_open_scan_that_falls_apart_is_warned_of_and_refused_under_strict():
    """A sphere with a cone of 100 degrees cut out of its side: the slicer drops the contours it
    cannot close across the hole, and the part falls apart into bodies (the issue's 3 bodies, exit
    0, no warning). Now a loud warning names it; strict raises."""
    pts = _coned_sphere(9000, 50.0, seed=1)
    slicer = Slicer(Cloud(pts), SliceParams(close_gaps=True))
    part = build_part(slicer, layer_height=12.5, sides="slanted")
    assert part.bodies > 1  # not fixed: the slicer's closure across a gap this wide (see the report)
    text = " ".join(part.warnings)
    assert f"the part is {part.bodies} bodies" in text and "is 1 closed surface(s)" in text
    assert "the contours on the planes make" in text  # the slicer lost the connection, not the kernel
    with pytest.raises(PartCheckError, match=f"is {part.bodies} bodies"):
        check_part(part, slicer, strict=True)


# -- a torus on its side with a plane at the merge --------------------------------------------
def _planned(R: float, r: float, n: int, h: float, z_start: float, sides: str, seed: int):
    from thicklayer.kernel.plan import Planner
    from thicklayer.planning.params import BuildParams

    pts = Torus(R, r, axis="x").sample(n, seed=seed)
    slicer = Slicer(Cloud(pts), SliceParams(close_gaps=True))
    z = pts[:, 2]
    zs = slab_boundaries(float(z.min()), float(z.max()), h, z_start)
    planner = Planner(zs, [layer.contours for layer in slicer.slice_at(zs)], sides, "mid", BuildParams(),
                      lambda zv: [layer.contours for layer in slicer.slice_at(np.asarray(zv, float))],
                      extent=(float(z.min()), float(z.max())))
    planner.plan()
    return planner, polygon_topology([[(s.polygon(4), s.hole) for s in secs] for secs in planner.secs])


@pytest.mark.parametrize("case", range(6))
def test_the_planner_keeps_a_torus_one_ring_across_its_merge_planes(case):
    rng = np.random.default_rng(100 + case)
    R, r = [(40.0, 12.0), (30.0, 9.0)][case % 2]
    h = float(rng.uniform(5.0, 9.0))
    # half the cases put a plane exactly on the saddles (|z| = R - r), the rest anywhere
    z_start = R - r if case < 4 else float(rng.uniform(-20, 20))
    sides = ["slanted", "curved"][(case // 2) % 2]
    planner, t = _planned(R, r, int(11000 * R * r / 480), h, z_start, sides, seed=case)
    assert (t.components, t.handles) == (1, 1), (R, r, h, z_start, sides, planner.notes)


@pytest.mark.parametrize("sides", ["vertical", "slanted", "curved"])
def test_a_torus_with_planes_on_its_saddles_is_one_body_of_genus_one(sides):
    R, r = 40.0, 12.0
    pts = Torus(R, r, axis="x").sample(11000, seed=2)
    # planes at z = -(R - r) and +(R - r) exactly: there the two sections merge into one
    part = build_part(Cloud(pts), layer_height=(2 * (R - r)) / 6, z_start=-(R - r), sides=sides)
    assert part.bodies == 1 and part.genus == 1
    # ruled sides cut the tube's chords: 9.3 mm slabs on a 12 mm tube lose up to about 5 %
    assert part.volume == pytest.approx(2 * np.pi ** 2 * R * r * r, rel=0.06 if sides == "slanted" else 0.03)
    assert part.warnings == []


# -- the checks ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sphere_and_blob():
    """A sphere of 40 mm (6000 points) and, beside it, a blob of 1 mm (250 points, 4 %) that no
    contour catches (smaller than the slicer's smallest feature)."""
    big = Sphere(40.0).sample(6000, seed=3)
    blob = Sphere(1.0).sample(250, seed=4) + [70.0, 0.0, 0.0]
    return np.vstack([big, blob])


def test_a_part_that_leaves_out_a_piece_of_the_cloud_is_warned_of_or_refused(sphere_and_blob):
    cloud = Cloud(sphere_and_blob)
    part = build_part(cloud, layer_height=10.0, sides="slanted")
    text = " ".join(part.warnings)
    assert "leaves out 250 of the cloud's 6,250 points (4.0 %" in text
    assert "is 1 body" in text and "is 2 closed surface(s)" in text
    assert check_part(part, None) == []  # contours given (no cloud): nothing to check against
    with pytest.raises(PartCheckError, match="the part does not match the cloud: the part leaves out 250"):
        build_part(Cloud(sphere_and_blob), layer_height=10.0, sides="slanted", strict=True)


def test_strict_on_the_command_line(sphere_and_blob, tmp_path, capsys):
    from thicklayer import cli

    src = tmp_path / "scan.xyz"
    np.savetxt(src, sphere_and_blob)
    out = tmp_path / "part.step"
    rc = cli.main(["build", str(src), "--layer-height", "10", "-o", str(out)])
    _, err = capsys.readouterr()
    assert rc == 0 and out.exists()
    assert "thicklayer: WARNING: the part leaves out 250" in err
    out.unlink()
    rc = cli.main(["build", str(src), "--layer-height", "10", "-o", str(out), "--strict"])
    _, err = capsys.readouterr()
    assert rc == 3 and not out.exists()
    assert err.startswith("thicklayer: error: the part does not match the cloud") and len(err.splitlines()) == 1


def test_deviation_bins_by_each_slabs_own_planes():
    import trimesh

    from thicklayer.planning.deviation import deviation_report

    box = trimesh.creation.box((10, 10, 30))
    box.apply_translation((0, 0, 15))
    pts = np.array([[0, 0, 5.0], [0, 0, 15.0], [0, 0, 25.0], [0, 0, 35.0]])
    # slabs on plane intervals 0 and 2 only (interval 1 left out)
    rep = deviation_report(pts, np.asarray(box.vertices), np.asarray(box.faces), np.array([0.0, 10, 20, 30]),
                           ["layer_000", "layer_001"], 3000.0, index=[0, 2])
    assert [(s["z0"], s["z1"], s["count"]) for s in rep.per_slab] == [(0.0, 10.0, 1), (20.0, 30.0, 1)]
    assert rep.overall["outside_planes"] == 1 and rep.overall["outside_slabs"] == 2


def test_the_retry_hint_names_slanted_sides_only_for_curved_ones():
    from thicklayer.planning.patches import PieceSpec, SidePatch, prism, retry_hint

    ring = np.c_[np.cos(np.linspace(0, 2 * np.pi, 8, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 8,
                                                                                         endpoint=False))]
    ruled = PieceSpec(prism(ring, 0.0, 5.0, False, 3), [], "ruled")
    assert "slanted" not in retry_hint([ruled])
    curved = SidePatch(np.stack([ring] * 4), np.array([0.0] * 4 + [5.0] * 4), 3, 0.0, 5.0, False)
    assert "sides='slanted'" in retry_hint([ruled, PieceSpec(curved, [], "curved")])
