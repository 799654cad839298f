"""The Python API's arguments: what slice_cloud, Slicer, build_part, SliceParams, BuildParams and Part's
exports accept, and the one InputError (in Python terms) for everything else; and the one rule for planes
that slice and build share (:mod:`thicklayer.core.planes`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from thicklayer.build import Part, build_part
from thicklayer.core.analytic import Ellipsoid, Sphere
from thicklayer.core.io import cloud_from_array
from thicklayer.core.limits import PARAM_RANGES
from thicklayer.core.planes import section_heights, slab_planes, slice_heights
from thicklayer.core.slicer import SliceParams, Slicer, slice_cloud
from thicklayer.errors import InputError
from thicklayer.planning.params import BUILD_INTEGERS, BUILD_PARAM_RANGES, BuildParams

NAN, INF = float("nan"), float("inf")


@pytest.fixture(scope="module")
def sphere_pts() -> np.ndarray:
    """A clean sphere of radius 20 mm, 1500 points (slices in well under a second)."""
    return Sphere(20.0).sample(1500, seed=7)


@pytest.fixture(scope="module")
def sphere(sphere_pts):
    return cloud_from_array(sphere_pts)


def no_flags(message: str) -> None:
    """A library message names Python parameters, never the command line's options."""
    assert "--" not in message, message


# ---------------------------------------------------------------------------
# the planes: one rule for slice and build
# ---------------------------------------------------------------------------

class _Stop(Exception):
    pass


def build_planes(cloud, monkeypatch, **kw) -> tuple[np.ndarray, list]:
    """The slab planes build_part chooses (and the contours it sliced on them), without the CAD kernel:
    the planner is replaced by one that records what it was handed and stops."""
    seen = {}

    class Recorder:
        def __init__(self, zs, planes, *args, **kwargs):
            seen.update(zs=np.asarray(zs, float), planes=planes)
            raise _Stop

    monkeypatch.setattr("thicklayer.kernel.plan.Planner", Recorder)
    with pytest.raises(_Stop):
        build_part(cloud, **kw)
    return seen["zs"], seen["planes"]


@pytest.mark.parametrize("seed", range(5))
def test_slice_and_build_cut_the_same_planes_on_random_ellipsoids(seed, monkeypatch):
    """Random ellipsoids (axes 15-60 mm, random turn, random layer height, z_start or a count):
    slice gives one layer per slab build makes, each at the middle of the slab's share of the part,
    and every one of them cuts the part (a contour). Before: slice made floor(H / h) planes, build
    ceil(H / h) slabs, and the top slab's section was missing from slice."""
    rng = np.random.default_rng(100 + seed)
    axes = rng.uniform(15.0, 60.0, 3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pts = Ellipsoid(*axes).sample(1500, seed=seed) @ q.T
    cloud = cloud_from_array(pts)
    z = cloud.points[:, 2]
    height = float(np.ptp(z))
    kind = seed % 3
    kw = {"layer_height": float(rng.uniform(0.12, 0.3) * height)} if kind != 2 else {"layers": int(rng.integers(3, 7))}
    if kind == 1:
        kw["z_start"] = float(rng.uniform(z.min(), z.max()))
    zs, _ = build_planes(cloud, monkeypatch, **kw)
    layers = slice_cloud(cloud, **kw).layers
    assert len(layers) == len(zs) - 1
    got = np.array([L.z for L in layers])
    assert np.allclose(got, section_heights(zs, z.min(), z.max()), rtol=0, atol=1e-9)
    assert np.all((got > zs[:-1]) & (got < zs[1:])) and np.all((got > z.min()) & (got < z.max()))
    # every slab the part fills at least half cuts it (a sliver at a pole may be below the smallest contour)
    share = np.minimum(zs[1:], z.max()) - np.maximum(zs[:-1], z.min())
    assert all(L.contours for L, s in zip(layers, share / np.diff(zs)) if s >= 0.5), [len(L.contours) for L in layers]
    if "layers" in kw:
        assert len(zs) - 1 == kw["layers"]


def test_the_top_slab_of_an_ellipsoid_has_its_section(monkeypatch):
    """The issue's case: an ellipsoid whose height is not a whole number of layers. The slab above the
    last full one holds a section of the part, which slice now cuts (inside the part, below its top)."""
    cloud = cloud_from_array(Ellipsoid(40.0, 30.0, 22.0).sample(1500, seed=2))
    z = cloud.points[:, 2]
    zs, planes = build_planes(cloud, monkeypatch, layer_height=10.0)
    assert len(zs) - 1 == math.ceil(np.ptp(z) / 10.0) == 5
    layers = slice_cloud(cloud, layer_height=10.0).layers
    assert len(layers) == 5
    top = layers[-1]
    assert zs[-2] < top.z < z.max() and top.contours and top.area > 10.0


def test_the_cadquery_plugin_cuts_the_same_planes(monkeypatch):
    """thicklayer_contours (contour_wires) cut where slice does: one wire per slab build makes."""
    pytest.importorskip("cadquery")
    from cad_plugins import cq_functions

    pts = Ellipsoid(40.0, 30.0, 22.0).sample(1500, seed=2)
    cloud = cloud_from_array(pts)
    zs, _ = build_planes(cloud, monkeypatch, layer_height=10.0)
    wires = cq_functions.contour_wires(pts, layer_height=10.0)
    heights = sorted(round(w.Center().z, 6) for w in wires)  # input frame = build frame here (axis z)
    z = cloud.points[:, 2] + cloud.offset[2]
    assert np.allclose(heights, section_heights(zs + cloud.offset[2], z.min(), z.max()), atol=1e-6)


def test_deviation_takes_a_cloud_or_build_frame_points():
    part = Part([], None, np.array([0.0, 10.0]), "slanted", "mid", BuildParams(), {})
    for bad in (None, np.zeros((4, 2)), [[0.0, 0.0, NAN]], []):
        with pytest.raises(InputError, match=r"deviation: cloud must be a Cloud or an \(n, 3\) array"):
            part.deviation(bad)


def test_planes_rule_on_random_extents():
    """slab_planes covers the part with ceil(H / h) slabs (exactly N for layers=N, also with z_start, the
    thinnest such), boundaries z0 + i h; each section height is inside its slab and inside the part."""
    rng = np.random.default_rng(5)
    for _ in range(2000):
        zmin = rng.uniform(-200, 200)
        zmax = zmin + rng.uniform(1.0, 300.0)
        height = zmax - zmin
        z0 = None if rng.random() < 0.3 else rng.uniform(zmin - height, zmax + height)
        if rng.random() < 0.5:
            h = rng.uniform(height / 40, height)
            b = slab_planes(zmin, zmax, layer_height=h, z_start=z0)
            assert np.allclose(np.diff(b), h)
            assert np.array_equal(slice_heights(zmin, zmax, layer_height=h, z_start=z0), section_heights(b, zmin, zmax))
            if z0 is None:
                assert len(b) - 1 == math.ceil(height / h - 1e-9)
        else:
            n = int(rng.integers(1, 20))
            if n == 1 and z0 is not None and zmin < z0 < zmax:
                with pytest.raises(InputError, match="layers=1 cannot have a plane at z_start"):
                    slab_planes(zmin, zmax, layers=n, z_start=z0)
                continue
            b = slab_planes(zmin, zmax, layers=n, z_start=z0)
            assert len(b) - 1 == n
            h = b[1] - b[0]
            assert h >= height / n * (1 - 1e-12)
            # no thinner grid through z0 makes n slabs (checked on a fine scan of heights)
            hs = np.linspace(height / n, h, 200)[:-1]
            ref = zmin if z0 is None else z0
            count = np.ceil((zmax - ref) / hs - 1e-9) - np.floor((zmin - ref) / hs + 1e-9)
            assert not np.any(count == n) or hs[count == n].min() > h * (1 - 1e-2)
        ref = zmin if z0 is None else z0
        k = (b - ref) / (b[1] - b[0])
        assert np.allclose(k, np.round(k), atol=1e-6)  # every plane on the grid through z0
        assert b[0] <= zmin + 1e-9 * height and b[-1] >= zmax - 1e-9 * height
        mids = section_heights(b, zmin, zmax)
        assert np.all(mids >= np.maximum(b[:-1], zmin)) and np.all(mids <= np.minimum(b[1:], zmax))


@pytest.mark.parametrize("kw, words", [
    ({"layer_height": NAN}, "layer_height must be a finite number"),
    ({"layer_height": -2.0}, "layer_height must be a positive number"),
    ({"layer_height": 0.0}, "layer_height must be a positive number"),
    ({"layer_height": "5"}, "layer_height must be a number of mm"),
    ({"layer_height": True}, "layer_height must be a number of mm"),
    ({"layers": True}, "layers must be a whole number"),
    ({"layers": 2.5}, "layers must be a whole number"),
    ({"layers": 0}, "layers must be a whole number"),
    ({"layer_height": 10.0, "z_start": NAN}, "z_start must be a finite number"),
    ({"layer_height": 10.0, "z_start": INF}, "z_start must be a finite number"),
    ({"layer_height": 10.0, "z_start": "1"}, "z_start must be a number of mm"),
    ({"layer_height": 10.0, "layers": 3}, "both layer_height"),
    ({}, r"give a layer height \(layer_height=MM\)"),
])
def test_bad_layer_arguments_are_refused_in_python_terms(kw, words, sphere, monkeypatch):
    """slice_cloud, build_part and the planes say what is wrong with the Python parameter's name, before
    any slicing. Before: build_part(z_start=nan) raised a raw ValueError, layers=True made one layer,
    and the messages named --layer-height and --z-start."""
    for call in (lambda: slab_planes(-20.0, 20.0, **kw), lambda: slice_cloud(sphere, **kw),
                 lambda: build_part(sphere, **kw)):
        with pytest.raises(InputError, match=words) as err:
            call()
        no_flags(str(err.value))


# ---------------------------------------------------------------------------
# what a cloud may be
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("bad, words", [
    (None, "got None"), (42, "got a int"), ({"x": 1}, "got a dict"),
    ([[1.0, 2.0], [3.0, 4.0]], r"array of shape \(2, 2\)"), (np.zeros((10, 2)), r"array of shape \(10, 2\)"),
    ([["a", "b", "c"]], "got a list"),
])
def test_a_cloud_that_is_not_one_is_a_clear_error(bad, words, monkeypatch):
    """None, a number, a dict, (n, 2) points: an InputError that says what is accepted. Before:
    AttributeError ('NoneType' object has no attribute 'points') or TypeError."""
    for call in (lambda: slice_cloud(bad, layer_height=5.0), lambda: Slicer(bad),
                 lambda: build_part(bad, layer_height=5.0)):
        with pytest.raises(InputError, match=words) as err:
            call()
        assert "(n, 3) array" in str(err.value)


def test_an_array_a_list_or_a_path_is_a_cloud(sphere_pts, sphere, tmp_path):
    """As documented: an (n, 3) array or list of points (mm), or a scan file's path, is read as a cloud;
    the contours are those of the Cloud itself."""
    ref = slice_cloud(sphere, layers=3).layers
    path = tmp_path / "s.xyz"
    np.savetxt(path, sphere_pts, fmt="%.9g")
    for source in (sphere_pts, sphere_pts.tolist(), str(path), path):
        layers = slice_cloud(source, layers=3).layers
        assert [L.z for L in layers] == pytest.approx([L.z for L in ref], abs=1e-6)
        assert [L.area for L in layers] == pytest.approx([L.area for L in ref], rel=1e-6)
    assert Slicer(sphere_pts).cloud.points.shape == (1500, 3)
    with pytest.raises(InputError, match="nope.xyz"):
        slice_cloud(str(tmp_path / "nope.xyz"), layers=3)


def test_z_values_must_be_finite_heights(sphere):
    """z_values=[nan, 0] returned a layer at z = nan; now one InputError naming the entry."""
    with pytest.raises(InputError, match=r"z_values\[0\] is nan"):
        slice_cloud(sphere, z_values=[NAN, 0.0])
    slicer = Slicer(sphere)
    for bad, words in (([0.0, INF], r"z_values\[1\] is inf"), ([], "empty"), ("1,2", "must be numbers"),
                       ([[0.0, 1.0]], "flat list"), ([True, False], "booleans")):
        with pytest.raises(InputError, match=words):
            slicer.slice_at(bad)
    with pytest.raises(InputError, match="not both"):
        slice_cloud(sphere, z_values=[0.0], layer_height=5.0)
    assert [L.z for L in slicer.slice_at(np.float64(1.5))] == [1.5]  # one number is one plane


def test_other_arguments_of_the_entry_points(sphere):
    with pytest.raises(InputError, match="params must be a SliceParams"):
        Slicer(sphere, params={"band": 1.0})
    with pytest.raises(InputError, match="progress must be a function"):
        Slicer(sphere, progress="yes")
    with pytest.raises(InputError, match="workers must be an integer"):
        Slicer(sphere).slice_at([0.0], workers=0)
    with pytest.raises(InputError, match="params must be a BuildParams"):
        build_part(sphere, layer_height=10.0, params={"mesh_tolerance": 0.1})
    with pytest.raises(InputError, match="slice_params must be a SliceParams"):
        build_part(sphere, layer_height=10.0, slice_params=BuildParams())


# ---------------------------------------------------------------------------
# SliceParams and BuildParams
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("field, bad, words", [
    ("neighbours", 2.5, "SliceParams.neighbours must be an integer"),
    ("neighbours", True, "SliceParams.neighbours must be an integer"),
    ("band", "1.0", "SliceParams.band must be a number"),
    ("smooth", True, "SliceParams.smooth must be a number"),
    ("close_gaps", "yes", "SliceParams.close_gaps must be True or False"),
])
def test_slice_params_are_checked_on_construction(field, bad, words):
    """SliceParams(neighbours=2.5) said 'must be 6 or more'; a bool or a string passed as a number."""
    with pytest.raises(InputError, match=words) as err:
        SliceParams(**{field: bad})
    no_flags(str(err.value))


def test_every_numeric_build_param_has_a_range_with_a_unit():
    numeric = {f.name for f in dataclasses.fields(BuildParams) if f.name != "fuse_splits"}
    assert set(BUILD_PARAM_RANGES) == numeric
    defaults = BuildParams()
    for name, (low, low_ok, high, unit) in BUILD_PARAM_RANGES.items():
        value = getattr(defaults, name)
        assert value is None or (value >= low if low_ok else value > low) and value <= high, name
        assert unit in ("", "mm", "mm^3", "s")
    assert BUILD_INTEGERS <= numeric and set(PARAM_RANGES) <= {f.name for f in dataclasses.fields(SliceParams)}


@pytest.mark.parametrize("field, bad, words", [
    ("mesh_tolerance", 0.0, r"BuildParams.mesh_tolerance must be from 0.001 to 10 mm, got 0"),
    ("mesh_tolerance", NAN, "BuildParams.mesh_tolerance must be"),
    ("refit_tolerance", -1.0, "BuildParams.refit_tolerance must be more than 0 mm"),
    ("max_poles", 100.5, "BuildParams.max_poles must be an integer"),
    ("cap_steps", 1000, "BuildParams.cap_steps must be from 1 to 20"),
    ("curved_sections", 0, "BuildParams.curved_sections must be from 1 to 32"),
    ("kernel_timeout", 0.0, "BuildParams.kernel_timeout must be more than 0 s"),
    ("kernel_timeout", INF, "BuildParams.kernel_timeout must be more than 0 s"),
    ("volume_abs_tol", -1.0, "BuildParams.volume_abs_tol must be 0 mm\\^3 or more"),
    ("twist_tolerance", True, "BuildParams.twist_tolerance must be a number"),
    ("fuse_splits", "no", "BuildParams.fuse_splits must be True or False"),
])
def test_build_params_are_checked_on_construction(field, bad, words):
    """BuildParams was never checked: mesh_tolerance=0 asked for millions of samples per row and hung."""
    with pytest.raises(InputError, match=words) as err:
        BuildParams(**{field: bad})
    assert err.value.hint and field in err.value.hint
    assert BuildParams(kernel_timeout=None, curved_sections=None).kernel_timeout is None


# ---------------------------------------------------------------------------
# exports
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("method, bad, good", [
    ("export_step", "x.stl", ".step"), ("export_step", "x", ".step"), ("export_stl", "x.step", ".stl"),
    ("export_3mf", "x.stl", ".3mf"), ("export_stl", "x.STL.bak", ".stl"),
])
def test_an_export_refuses_another_format_s_extension(method, bad, good, tmp_path):
    """Part.export_step('x.stl') wrote STEP into a .stl file; now refused before anything is written."""
    part = Part([], None, np.array([0.0, 10.0]), "slanted", "mid", BuildParams(), {})
    with pytest.raises(InputError, match=rf"{method}\(.*\): a {good}") as err:
        getattr(part, method)(tmp_path / bad)
    assert err.value.hint and list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="tolerance must be from 0.001"):
        part.export_stl(tmp_path / "x.stl", tolerance=0.0)
