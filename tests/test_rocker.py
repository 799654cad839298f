"""The scanned rocker arm (a mechanical part with a through hole): slicing accuracy, the hole, a slanted build.

The part, its clouds and the scoring come from ``bench/rocker.py`` (150 mm
long, hole along z, 100,000 area-uniform points, seed 7, 50 planes over the
mesh's z range). The bounds are about twice what the benchmark measured at
the commit that added this file (clean cloud: contour -> reference median
0.0067 mm, p95 0.046 mm; slanted 10 mm build: volume -5.1 % of the mesh's,
genus 1, one shell), so that a regression fails and machine-to-machine noise
does not. Skipped without ``../shared/data`` (the rocker arm mesh).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MESH = ROOT.parent / "shared" / "data" / "meshes" / "rocker-arm.obj"

pytestmark = pytest.mark.skipif(not MESH.exists(), reason=f"{MESH} not found (the shared test data)")

#: bounds, mm: about 2x the measured clean figures (median 0.0067, p95 0.046 both ways)
C2R_MEDIAN_MM, C2R_P95_MM = 0.015, 0.1
#: slanted 10 mm build: measured -5.1 % (the top slab, which holds the part's flat top 5.5 mm above its
#: bottom plane, is 16 % short; the others within 3 %); 10 % is twice that
VOLUME_PCT = 10.0


@pytest.fixture(scope="module")
def rocker():
    if str(ROOT / "bench") not in sys.path:
        sys.path.insert(0, str(ROOT / "bench"))
    import rocker as bench

    v, f = bench.load_rocker(MESH)
    return bench, v, f, bench.sample_mesh(v, f, bench.N_POINTS, 0.0)


def test_clean_slice_accuracy_and_through_hole(rocker):
    """Clean cloud at 50 planes: both-way distances within ~2x the measured, no plane missing, and the hole.

    On every scored plane the reference section has the hole as a nested
    loop (48 of 50; the other two are within 1 mm of the flat ends); a closed
    contour must follow it within 1 mm everywhere, both ways, and where every
    contour of the plane is closed it must also be labelled a hole. (Where
    the outer contour is open, at a near-horizontal face, the slicer cannot
    tell the hole from an outer contour: every section is closed now, see below.)
    """
    bench, v, f, pts = rocker
    zmin, zmax = float(v[:, 2].min()), float(v[:, 2].max())
    z = bench.planes(zmin, zmax, bench.N_LAYERS)
    ref = bench.mesh_sections(v, f, z)
    layers, _, _ = bench.thicklayer_slice(pts, z)
    s = bench.score_against_reference(layers, ref, z_range=(zmin, zmax))
    assert s["missing_layers"] == 0, s["missing_z"]
    assert s["median"] <= C2R_MEDIAN_MM and s["p95"] <= C2R_P95_MM, (s["median"], s["p95"])
    assert s["ref_to_contour_median"] <= C2R_MEDIAN_MM and s["ref_to_contour_p95"] <= C2R_P95_MM, \
        (s["ref_to_contour_median"], s["ref_to_contour_p95"])
    checked = 0
    for layer, sec in zip(layers, ref):
        if not sec or not bench.in_scored_range(float(layer.z), (zmin, zmax)):
            continue
        for (p, _), is_hole in zip(sec, bench.reference_holes(sec)):
            if not is_hole:
                continue
            checked += 1
            traced = bench.hole_contour(layer.contours, p)
            assert traced is not None, f"z {layer.z:.2f}: no closed contour within 1 mm of the reference hole"
            assert traced, f"z {layer.z:.2f}: the hole is traced but not labelled a hole"
        # the mesh is watertight: every section closed, also where the plane runs through a
        # near-horizontal face (the implicit check takes the zero-level loop where the votes break)
        assert all(c.closed for c in layer.contours), f"z {layer.z:.2f}: an open contour"
    assert checked >= 45, checked  # the hole runs through the whole part


@pytest.mark.slow
def test_slanted_build_volume_and_genus(rocker):
    """10 mm slanted build from the clean cloud: closed, valid, one shell of the mesh's genus, volume within 10 %."""
    from thicklayer.build import build_part
    from thicklayer.core.io import cloud_from_array

    bench, v, f, pts = rocker
    part = build_part(cloud_from_array(pts, recenter=False), layer_height=bench.LAYER_MM, sides="slanted")
    assert part.mesh().is_watertight
    assert all(s.isValid() for slab in part.slabs for s in slab.solids)
    assert len(part.manifold.decompose()) == 1
    assert part.genus == bench.mesh_genus(v, f) == 1
    err = 100.0 * (part.volume / bench.mesh_volume(v, f) - 1.0)
    assert abs(err) <= VOLUME_PCT, f"volume {err:+.2f} % of the mesh's"
