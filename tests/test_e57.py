"""E57 reading: several posed scans merged into the file's frame, view directions from the poses."""

from __future__ import annotations

import json
import sys
import uuid

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from thicklayer.core.analytic import Torus
from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.core.slicer import Slicer
from thicklayer.errors import InputError

pye57 = pytest.importorskip("pye57")

#: Scanner stations: (quaternion w, x, y, z, not normalised on purpose; translation, mm).
STATIONS = [
    ((0.9, 0.1, -0.3, 0.2), (180.0, 20.0, 60.0)),
    ((0.2, -0.7, 0.4, 0.5), (-150.0, 110.0, -40.0)),
    ((-0.4, 0.3, 0.8, -0.1), (30.0, -190.0, 90.0)),
    ((0.5, 0.5, 0.5, -0.5), (-60.0, -80.0, -170.0)),
]
SHAPE = Torus(R=40.0, r=16.0)
Z = np.linspace(-12.0, 12.0, 5)


def _rotation(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()  # scipy normalises; scalar last


def _stations_split(world: np.ndarray) -> np.ndarray:
    """Each point's station: the one that sees it most head-on."""
    nrm = SHAPE.normals(world)
    cos = np.stack([np.einsum("ij,ij->i", nrm, _unit(np.array(t) - world)) for _, t in STATIONS], axis=1)
    return cos.argmax(axis=1)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _write_raw_scan(e57, data: dict, name: str, q_wxyz, t) -> None:
    """A scan of any fields (double coordinates) through pye57's libE57 bindings, for what write_scan_raw
    cannot write: spherical coordinates, no coordinates, no points."""
    lib, imf = pye57.libe57, e57.image_file
    node = lib.StructureNode(imf)
    node.set("guid", lib.StringNode(imf, "{%s}" % uuid.uuid4()))
    node.set("name", lib.StringNode(imf, name))
    pose, rot, tr = lib.StructureNode(imf), lib.StructureNode(imf), lib.StructureNode(imf)
    for k, v in zip("wxyz", q_wxyz):
        rot.set(k, lib.FloatNode(imf, float(v)))
    for k, v in zip("xyz", t):
        tr.set(k, lib.FloatNode(imf, float(v)))
    pose.set("rotation", rot)
    pose.set("translation", tr)
    node.set("pose", pose)
    proto = lib.StructureNode(imf)
    for f in data:
        if f.endswith("InvalidState"):
            proto.set(f, lib.IntegerNode(imf, 0, 0, 2))
        else:
            proto.set(f, lib.FloatNode(imf, 0.0, lib.E57_DOUBLE, -1e12, 1e12))
    points = lib.CompressedVectorNode(imf, proto, lib.VectorNode(imf, True))
    node.set("points", points)
    e57.data3d.append(node)
    n = len(next(iter(data.values())))
    arrays, buffers = e57.make_buffers(list(data), max(n, 1))
    for f, v in data.items():
        arrays[f][:n] = v
    writer = points.writer(buffers)
    if n:
        writer.write(n)
    writer.close()


def make_e57(path, n=6000, seed=3, spherical=(), invalid=0):
    """Torus seen from STATIONS; returns the true world points, their stations' origins and the valid mask.

    Stations listed in ``spherical`` are written in spherical coordinates (double), the others with
    pye57's ``write_scan_raw`` (float32 coordinates: the truth is made float32-exact in each scan's frame).
    ``invalid`` points of the first scan are written at a wrong place and flagged invalid.
    """
    world = SHAPE.sample(n, seed=seed)
    station = _stations_split(world)
    truth, origins = [], []
    with pye57.E57(str(path), mode="w") as e57:
        for k, (q, t) in enumerate(STATIONS):
            R, t = _rotation(q), np.array(t)
            local = (world[station == k] - t) @ R  # R^T (p - t), row vectors
            if k in spherical:
                r = np.linalg.norm(local, axis=1)
                az = np.arctan2(local[:, 1], local[:, 0])
                el = np.arcsin(local[:, 2] / r)
                _write_raw_scan(e57, {"sphericalRange": r, "sphericalAzimuth": az, "sphericalElevation": el},
                                f"station {k}", q, t)
                local = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
                good = np.ones(len(local), bool)
            else:
                local = local.astype(np.float32).astype(np.float64)
                good = np.ones(len(local), bool)
                data = {f"cartesian{a}": local[:, i].copy() for i, a in enumerate("XYZ")}
                if k == 0 and invalid:
                    good[:invalid] = False
                    for a in "XYZ":
                        data[f"cartesian{a}"][:invalid] = 1e4
                    data["cartesianInvalidState"] = np.where(good, 0, 2).astype(np.int8)
                e57.write_scan_raw(data, name=f"station {k}", rotation=np.array(q, float), translation=t)
            truth.append((local @ R.T + t)[good])
            origins.append(np.broadcast_to(t, (int(good.sum()), 3)))
    return np.concatenate(truth), np.concatenate(origins)


def _same_contours(a, b, tol=1e-9):
    assert len(a) == len(b)
    for la, lb in zip(a, b):
        assert len(la.contours) == len(lb.contours) > 0, la.z
        for ca, cb in zip(la.contours, lb.contours):
            assert (ca.closed, ca.hole, ca.parent, ca.degree) == (cb.closed, cb.hole, cb.parent, cb.degree)
            assert ca.control_points.shape == cb.control_points.shape
            assert np.abs(ca.control_points - cb.control_points).max() <= tol
            assert np.abs(ca.knots - cb.knots).max() <= tol


@pytest.mark.parametrize("spherical", [(), (1, 3)])
def test_e57_scans_merge_by_their_poses_with_views(tmp_path, spherical):
    path = tmp_path / "torus.e57"
    truth, origins = make_e57(path, spherical=spherical, invalid=25)
    cloud = read_cloud(path, recenter=False, outliers=False)
    assert cloud.points.shape == truth.shape  # the 25 invalid points dropped
    assert np.abs(cloud.points - truth).max() <= 1e-12 * np.abs(truth).max()
    assert np.abs(SHAPE.distance(cloud.points)).max() < 1e-4  # float32 storage of 200 mm coordinates
    expected = _unit(truth - origins)
    assert cloud.views is not None
    assert np.abs(cloud.views - expected).max() < 1e-12
    assert any("merged 4 scan(s)" in n for n in cloud.notes)
    assert any("dropped 25 point(s)" in n for n in cloud.notes)
    # the slicer sees the same cloud as the array with the same views
    twin = cloud_from_array(truth, views=expected, recenter=False, outliers=False)
    _same_contours(Slicer(cloud).slice_at(Z, workers=1), Slicer(twin).slice_at(Z, workers=1))


def test_e57_views_change_the_contours(tmp_path):
    """Guard for the comparison above: without the views the same points give other contours."""
    path = tmp_path / "torus.e57"
    truth, _ = make_e57(path)
    cloud = read_cloud(path, recenter=False, outliers=False)
    bare = cloud_from_array(truth, recenter=False, outliers=False)
    with pytest.raises(AssertionError):
        _same_contours(Slicer(cloud).slice_at(Z, workers=1), Slicer(bare).slice_at(Z, workers=1))


def test_e57_build_axis_turns_points_and_views(tmp_path):
    path = tmp_path / "torus.e57"
    truth, origins = make_e57(path, n=2000)
    cloud = read_cloud(path, axis="x", recenter=False, outliers=False)
    R = cloud.rotation
    assert np.abs(cloud.points - truth @ R.T).max() <= 1e-12 * np.abs(truth).max()
    assert np.abs(cloud.views - _unit(truth - origins) @ R.T).max() < 1e-12


def test_info_reports_the_views(tmp_path):
    from typer.testing import CliRunner

    from thicklayer.cli import app
    path = tmp_path / "torus.e57"
    truth, _ = make_e57(path, n=2000)
    res = CliRunner().invoke(app, ["info", str(path)])
    assert res.exit_code == 0, res.output
    assert "view directions" in res.output
    assert "merged 4 scan(s)" in res.output
    res = CliRunner().invoke(app, ["info", str(path), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["views"] is True and d["points"] == len(truth)


# -- bad files -------------------------------------------------------------------

def _raises(path, pattern):
    with pytest.raises(InputError, match=pattern) as exc:
        read_cloud(path)
    assert str(path.name) in str(exc.value)
    return exc.value


def test_e57_not_an_e57(tmp_path):
    path = tmp_path / "scan.e57"
    path.write_text("1 2 3\n4 5 6\n")
    _raises(path, r"scan\.e57: not an E57 file")
    path.write_bytes(b"")
    _raises(path, r"scan\.e57: not an E57 file")


@pytest.mark.parametrize("keep", [0.3, 0.9, 40 / 1e9])
def test_e57_truncated(tmp_path, keep):
    path = tmp_path / "scan.e57"
    make_e57(path, n=2000)
    data = path.read_bytes()
    path.write_bytes(data[:max(20, int(len(data) * keep))])
    _raises(path, r"scan\.e57: .*(truncated|ends inside)")


def test_e57_corrupt_points_name_the_scan(tmp_path):
    path = tmp_path / "scan.e57"
    make_e57(path, n=2000)
    data = bytearray(path.read_bytes())
    data[2000:2400] = bytes(400)  # inside the first scan's binary section: its page checksum fails
    path.write_bytes(bytes(data))
    err = _raises(path, r"scan\.e57: scan 0 \('station 0'\): pye57 cannot read it \(checksum mismatch")
    assert "****" not in str(err)


def _bad_scan_file(path, data):
    with pye57.E57(str(path), mode="w") as e57:
        local = SHAPE.sample(500, seed=1)
        e57.write_scan_raw({f"cartesian{a}": local[:, i] for i, a in enumerate("XYZ")}, name="good",
                           rotation=np.array([1.0, 0, 0, 0]), translation=np.zeros(3))
        _write_raw_scan(e57, data, "bad one", (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_e57_scan_with_no_points(tmp_path):
    path = tmp_path / "scan.e57"
    _bad_scan_file(path, {f"cartesian{a}": np.zeros(0) for a in "XYZ"})
    _raises(path, r"scan\.e57: scan 1 \('bad one'\) has no points")


def test_e57_scan_with_no_coordinates(tmp_path):
    path = tmp_path / "scan.e57"
    _bad_scan_file(path, {"intensity": np.ones(50)})
    _raises(path, r"scan\.e57: scan 1 \('bad one'\) has no coordinates \(its fields: intensity\)")


def test_e57_scan_all_invalid(tmp_path):
    path = tmp_path / "scan.e57"
    _bad_scan_file(path, {"cartesianX": np.ones(50), "cartesianY": np.ones(50), "cartesianZ": np.ones(50),
                          "cartesianInvalidState": np.full(50, 2, np.int8)})
    _raises(path, r"scan\.e57: scan 1 \('bad one'\): all its 50 points are marked invalid")


def test_e57_zero_quaternion(tmp_path):
    path = tmp_path / "scan.e57"
    with pye57.E57(str(path), mode="w") as e57:
        local = SHAPE.sample(500, seed=1)
        _write_raw_scan(e57, {f"cartesian{a}": local[:, i] for i, a in enumerate("XYZ")}, "zero",
                        (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    _raises(path, r"scan\.e57: scan 0 \('zero'\): its pose's quaternion is zero")


def test_e57_without_pye57(tmp_path, monkeypatch):
    path = tmp_path / "scan.e57"
    make_e57(path, n=500)
    monkeypatch.setitem(sys.modules, "pye57", None)  # import pye57 now raises ImportError
    _raises(path, r"scan\.e57: reading E57 needs the pye57 package")


def _read_by_scans(path):
    """The file read a piece at a time as a cluster's workers read it: (chunks, raws, notes)."""
    from thicklayer.core.io import chunk_notes, chunk_plan, read_chunk

    chunks, plan_notes = chunk_plan(path, 100)
    raws = [read_chunk(c) for c in chunks]
    return chunks, raws, chunk_notes(chunks, [len(r.points) for r in raws]) + [n for r in raws for n in r.notes] + \
        plan_notes


@pytest.mark.parametrize("spherical", [(), (1, 3)])
def test_e57_read_scan_by_scan_is_the_whole_file_read(tmp_path, spherical):
    """One piece per scan (each read on its own, its pose turning it), put together: the whole-file
    reader's points and view directions bit for bit, and its notes (the scans merged, the 25 invalid
    points dropped)."""
    from thicklayer.core.io import _read_any

    path = tmp_path / "torus.e57"
    make_e57(path, spherical=spherical, invalid=25)
    whole = _read_any(path, str(path))
    chunks, raws, notes = _read_by_scans(path)
    assert [c.kind for c in chunks] == ["e57"] * len(STATIONS)
    assert np.array_equal(np.concatenate([r.points for r in raws]), whole.points)
    assert np.array_equal(np.concatenate([r.views for r in raws]), whole.views)
    assert all(r.normals is None for r in raws) and whole.normals is None
    assert notes == whole.notes and any("dropped 25 point(s)" in n for n in notes)


def _corrupt(path):
    make_e57(path, n=2000)
    data = bytearray(path.read_bytes())
    data[2000:2400] = bytes(400)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("make", [
    _corrupt,
    lambda p: _bad_scan_file(p, {f"cartesian{a}": np.zeros(0) for a in "XYZ"}),
    lambda p: _bad_scan_file(p, {"intensity": np.ones(50)}),
    lambda p: _bad_scan_file(p, {"cartesianX": np.ones(50), "cartesianY": np.ones(50), "cartesianZ": np.ones(50),
                                 "cartesianInvalidState": np.full(50, 2, np.int8)}),
], ids=["corrupt", "no-points", "no-coordinates", "all-invalid"])
def test_e57_read_scan_by_scan_refuses_as_the_whole_file_read(tmp_path, make):
    from thicklayer.core.io import _read_any

    path = tmp_path / "scan.e57"
    make(path)
    with pytest.raises(InputError) as whole:
        _read_any(path, str(path))
    with pytest.raises(InputError) as pieces:
        _read_by_scans(path)
    assert str(pieces.value) == str(whole.value) and "scan" in str(whole.value)
