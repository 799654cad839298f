"""Reading clouds: every format variant round-trips, real files read right, units and frames."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from thicklayer.core.io import (
    build_rotation,
    cloud_from_array,
    describe_cloud,
    quaternion_matrix,
    read_cloud,
)
from thicklayer.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("THICKLAYER_DATA", ROOT.parent / "shared" / "data"))
SCANS = DATA / "bunny-scans"
FORMATS = DATA / "formats"
needs_data = pytest.mark.skipif(not (SCANS / "bun.conf").exists(), reason="shared test data not found")

RTOL = 1e-6


def random_cloud(n=500, seed=42):
    """Points (mm, near but not at the origin) and unit normals."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * [30.0, 20.0, 10.0] + [5.0, -3.0, 40.0]
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm


def assert_close(actual, expected, rtol=RTOL):
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    scale = np.abs(expected).max()
    err = np.abs(actual - expected).max()
    assert err <= rtol * scale, f"max error {err:g} > {rtol:g} x {scale:g}"


# -- writers (test fixtures only) ---------------------------------------------

PLY_NAMES = {"f4": "float", "f8": "double", "i2": "short", "i4": "int", "u1": "uchar"}


def write_ply(path, pts, normals=None, fmt="ascii", dtype="f4", crlf=False, before=False, after=True,
              type_names=None):
    """PLY with an optional list element before the vertices and a Stanford-like range_grid after."""
    names = dict(PLY_NAMES, **(type_names or {}))
    endian = {"ascii": "<", "binary_little_endian": "<", "binary_big_endian": ">"}[fmt]
    cols = [("x", pts[:, 0]), ("y", pts[:, 1]), ("z", pts[:, 2])]
    if normals is not None:
        cols += [("nx", normals[:, 0]), ("ny", normals[:, 1]), ("nz", normals[:, 2])]
    cols.append(("confidence", np.linspace(0, 1, len(pts))))
    n = len(pts)
    rng = np.random.default_rng(1)
    pre_counts = rng.integers(0, 5, size=7)          # variable-length lists before the vertices
    grid = rng.integers(-1, n, size=3 * n)             # range_grid: 0 or 1 index per cell
    head = ["ply", f"format {fmt} 1.0", "comment written by thicklayer tests", "obj_info num_cols 3"]
    if before:
        head += ["element camera 7", "property float focal", "property list uchar int ids"]
    head += [f"element vertex {n}"] + [f"property {names[dtype]} {c}" for c, _ in cols[:-1]]
    head += ["property float confidence"]
    if after:
        head += [f"element range_grid {len(grid)}", "property list uchar int vertex_indices"]
    head += ["end_header"]
    nl = "\r\n" if crlf else "\n"
    out = (nl.join(head) + nl).encode()
    vdt = np.dtype([(c, endian + (dtype if c != "confidence" else "f4")) for c, _ in cols])
    vert = np.zeros(n, vdt)
    for c, v in cols:
        vert[c] = v
    if fmt == "ascii":
        body = []
        if before:
            body += [f"{1.5 * k} {c} " + " ".join(str(j) for j in range(c)) for k, c in enumerate(pre_counts)]
        body += [" ".join(repr(v.item()) for v in row) + " " for row in vert]
        if after:
            body += ["0" if g < 0 else f"1 {g}" for g in grid]
        out += (nl.join(body) + nl).encode()
    else:
        if before:
            for k, c in enumerate(pre_counts):
                out += np.array([1.5 * k], endian + "f4").tobytes() + np.array([c], "u1").tobytes()
                out += np.arange(c, dtype=endian + "i4").tobytes()
        out += vert.tobytes()
        if after:
            for g in grid:
                out += b"\x00" if g < 0 else b"\x01" + np.array([g], endian + "i4").tobytes()
    Path(path).write_bytes(out)
    return vert


def write_xyz(path, pts, normals=None, delim=" ", header=None, comments=False, extra=0):
    cols = [pts] + ([normals] if normals is not None else []) + ([np.full((len(pts), extra), 7.0)] if extra else [])
    table = np.hstack(cols)
    lines = ["# a comment line"] if comments else []
    if header:
        lines.append(delim.join(header))
    for i, row in enumerate(table):
        line = delim.join(repr(float(v)) for v in row)
        lines.append(line + ("  # trailing comment" if comments and i % 50 == 0 else ""))
    Path(path).write_text("\n".join(lines) + "\n")


def write_pcd(path, pts, normals=None, mode="ascii", dtype="f4", order=None, viewpoint="0 0 0 1 0 0 0"):
    """PCD v0.7 with fields in ``order`` (default x y z [normal_*]), a padding field and a count-3 field.

    ``viewpoint`` is the VIEWPOINT line's values (None: no VIEWPOINT line).
    """
    import lzf

    fields = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    if normals is not None:
        fields.update(normal_x=normals[:, 0], normal_y=normals[:, 1], normal_z=normals[:, 2])
    fields["_"] = np.zeros(len(pts))
    fields["hist"] = np.tile(np.arange(3.0), (len(pts), 1))
    order = order or list(fields)
    count = {k: 3 if k == "hist" else 1 for k in order}
    size = np.dtype(dtype).itemsize
    head = ["# .PCD v0.7 - Point Cloud Data file format", "VERSION 0.7", "FIELDS " + " ".join(order),
            "SIZE " + " ".join(str(size) for _ in order), "TYPE " + " ".join("F" for _ in order),
            "COUNT " + " ".join(str(count[k]) for k in order), f"WIDTH {len(pts)}", "HEIGHT 1",
            f"VIEWPOINT {viewpoint}", f"POINTS {len(pts)}", f"DATA {mode}"]
    if viewpoint is None:
        head.remove("VIEWPOINT None")
    out = ("\n".join(head) + "\n").encode()
    arrays = [np.asarray(fields[k], dtype).reshape(len(pts), count[k]) for k in order]
    if mode == "ascii":
        table = np.hstack(arrays)
        out += ("\n".join(" ".join(repr(v.item()) for v in row) for row in table) + "\n").encode()
    elif mode == "binary":
        out += np.hstack([a.view(np.uint8).reshape(len(pts), -1) for a in arrays]).tobytes()
    else:
        raw = b"".join(np.ascontiguousarray(a.T).tobytes() for a in arrays)  # field by field
        comp = lzf.compress(raw, len(raw) + 64)
        out += np.array([len(comp), len(raw)], "<u4").tobytes() + comp
    Path(path).write_bytes(out)


# -- round trips ------------------------------------------------------------

PLY_VARIANTS = [
    dict(fmt="ascii", dtype="f4"),
    dict(fmt="ascii", dtype="f8"),
    dict(fmt="ascii", dtype="f8", crlf=True),
    dict(fmt="ascii", dtype="f4", crlf=True, normals=True, before=True),
    dict(fmt="binary_little_endian", dtype="f4"),
    dict(fmt="binary_little_endian", dtype="f8", normals=True),
    dict(fmt="binary_big_endian", dtype="f4"),
    dict(fmt="binary_big_endian", dtype="f8", normals=True, before=True),
    dict(fmt="binary_little_endian", dtype="f4", crlf=True, before=True, after=False),
    dict(fmt="binary_little_endian", dtype="f4", type_names={"f4": "float32"}),
]


@pytest.mark.parametrize("variant", PLY_VARIANTS, ids=lambda v: "-".join(str(x) for x in v.values()))
def test_ply_round_trip(tmp_path, variant):
    variant = dict(variant)
    with_normals = variant.pop("normals", False)
    pts, nrm = random_cloud()
    path = tmp_path / "cloud.ply"
    vert = write_ply(path, pts, nrm if with_normals else None, **variant)
    cloud = read_cloud(path, recenter=False)
    expected = np.column_stack([vert["x"], vert["y"], vert["z"]]).astype(float)
    assert_close(cloud.points, expected)
    if with_normals:
        assert cloud.normals is not None
        assert_close(cloud.normals, nrm, rtol=1e-6)
    else:
        assert cloud.normals is None
    if variant.get("after", True):      # a range_grid element: a range image, seen along +z
        assert np.array_equal(cloud.views, np.tile([0.0, 0.0, 1.0], (len(pts), 1)))
    else:
        assert cloud.views is None
    assert cloud.notes == []
    assert cloud.source == str(path)


def test_ply_integer_coordinates(tmp_path):
    pts = np.round(random_cloud()[0] * 100)
    path = tmp_path / "ints.ply"
    write_ply(path, pts, fmt="binary_big_endian", dtype="i4")
    assert_close(read_cloud(path, recenter=False).points, pts, rtol=0)
    write_ply(path, pts / 10, fmt="ascii", dtype="i2")
    assert_close(read_cloud(path, recenter=False).points, np.trunc(pts / 10).astype(np.int16), rtol=0)


XYZ_VARIANTS = [
    dict(ext="xyz", delim=" "),
    dict(ext="txt", delim="\t", comments=True),
    dict(ext="csv", delim=",", header=["x", "y", "z"]),
    dict(ext="csv", delim=",", header=["X", "Y", "Z", "Nx", "Ny", "Nz"], normals=True),
    dict(ext="csv", delim=";", header=["//X", "Y", "Z"], comments=True),
    dict(ext="xyz", delim=" ", normals=True),            # 6 columns, no header: unit vectors -> normals
    dict(ext="asc", delim=", ", normals=True, extra=2),
]


@pytest.mark.parametrize("variant", XYZ_VARIANTS, ids=lambda v: "-".join(str(x) for x in v.values()))
def test_xyz_round_trip(tmp_path, variant):
    variant = dict(variant)
    ext, with_normals = variant.pop("ext"), variant.pop("normals", False)
    pts, nrm = random_cloud()
    path = tmp_path / f"cloud.{ext}"
    write_xyz(path, pts, nrm if with_normals else None, **variant)
    cloud = read_cloud(path, recenter=False)
    assert_close(cloud.points, pts, rtol=1e-12)
    assert (cloud.normals is not None) == with_normals
    if with_normals:
        assert_close(cloud.normals, nrm)


def test_xyz_header_picks_columns_by_name(tmp_path):
    pts, nrm = random_cloud()
    path = tmp_path / "reordered.csv"
    table = np.column_stack([nrm[:, 0], pts[:, 2], nrm[:, 1], pts[:, 0], nrm[:, 2], pts[:, 1]])
    write_xyz(path, table[:, :3], table[:, 3:], delim=",", header=["nx", "z", "ny", "x", "nz", "y"])
    cloud = read_cloud(path, recenter=False)
    assert_close(cloud.points, pts, rtol=1e-12)
    assert_close(cloud.normals, nrm)


def test_xyz_colour_columns_are_not_normals(tmp_path):
    pts, _ = random_cloud()
    rgb = np.tile([255.0, 128.0, 0.0], (len(pts), 1))
    path = tmp_path / "xyzrgb.xyz"
    write_xyz(path, pts, rgb)
    cloud = read_cloud(path, recenter=False)
    assert cloud.normals is None
    assert any("not unit vectors" in n for n in cloud.notes)


def test_semicolon_with_decimal_comma(tmp_path):
    pts = np.round(random_cloud()[0], 3)
    path = tmp_path / "euro.csv"
    path.write_text("X;Y;Z\n" + "\n".join(";".join(f"{v:.3f}".replace(".", ",") for v in row) for row in pts))
    assert_close(read_cloud(path, recenter=False).points, pts, rtol=1e-12)


@pytest.mark.parametrize("mode", ["ascii", "binary", "binary_compressed"])
@pytest.mark.parametrize("dtype", ["f4", "f8"])
def test_pcd_round_trip(tmp_path, mode, dtype):
    pts, nrm = random_cloud()
    path = tmp_path / "cloud.pcd"
    write_pcd(path, pts, nrm, mode=mode, dtype=dtype)
    cloud = read_cloud(path, recenter=False)
    assert_close(cloud.points, pts.astype(dtype).astype(float))
    assert_close(cloud.normals, nrm)


@pytest.mark.parametrize("mode", ["ascii", "binary", "binary_compressed"])
def test_pcd_fields_in_any_order(tmp_path, mode):
    pts, nrm = random_cloud()
    path = tmp_path / "order.pcd"
    write_pcd(path, pts, nrm, mode=mode, order=["hist", "normal_z", "z", "_", "x", "normal_x", "y", "normal_y"])
    cloud = read_cloud(path, recenter=False)
    assert_close(cloud.points, pts.astype("f4").astype(float))
    assert_close(cloud.normals, nrm)


# -- real files ---------------------------------------------------------------

def _header_count(path):
    return int(re.search(rb"element vertex (\d+)", path.read_bytes()[:4000]).group(1))


@needs_data
@pytest.mark.parametrize("name", ["bun000", "bun045", "bun090", "bun180", "bun270", "bun315",
                                  "chin", "ear_back", "top2", "top3"])
def test_bunny_scans_read_fast_and_whole(name):
    path = SCANS / f"{name}.ply"
    t = time.perf_counter()
    cloud = read_cloud(path, units="m", outliers=False)
    elapsed = time.perf_counter() - t
    assert len(cloud) == _header_count(path)
    assert elapsed < 1.0
    assert np.all(np.ptp(cloud.points, axis=0) > 50)  # mm: a real part of the bunny, in mm


@needs_data
def test_bunny_scan_first_vertex_in_mm():
    cloud = read_cloud(SCANS / "bun000.ply", units="m")
    assert np.allclose(cloud.points[0], np.array([-0.06325, 0.0359793, 0.0420873], "f4") * 1000.0, rtol=1e-7)
    assert np.array_equal(cloud.offset, np.zeros(3))


@needs_data
def test_pcd_real_files():
    milk = read_cloud(FORMATS / "milk.pcd", units="m")
    assert len(milk) == 13704 and milk.normals is None
    bun = read_cloud(FORMATS / "bun0.pcd", units="m")
    assert len(bun) == 397 and bun.normals is not None
    assert np.allclose(bun.points[0], np.array([0.0054215998, 0.11349, 0.040748999], "f4") * 1000)
    first_normal = np.array([-0.16884723, -0.45159745, -0.87609947])
    assert np.allclose(bun.normals[0], first_normal / np.linalg.norm(first_normal), atol=1e-6)


@needs_data
def test_las_recentred_and_maps_back():
    import laspy

    las = laspy.read(str(FORMATS / "simple.las"))
    ref = np.column_stack([las.x, las.y, las.z]).astype(float)
    cloud = read_cloud(FORMATS / "simple.las", units="m")
    assert len(cloud) == 1065
    assert np.linalg.norm(cloud.offset) > 1e8          # 637 km east, 851 km north, in mm
    assert np.all(np.abs(cloud.points).max(axis=0) < 3e6)  # build frame near the origin
    assert np.abs(cloud.to_input_frame(cloud.points) / 1000.0 - ref).max() < 1e-6
    assert any("recentred" in n for n in cloud.notes)


def _exact_distances(points, vertices, faces, k=16):
    """Distance from each point to the nearest of its k nearest-by-centroid triangles (exact per triangle)."""
    from scipy.spatial import cKDTree
    from trimesh.triangles import closest_point

    _, cand = cKDTree(vertices[faces].mean(axis=1)).query(points, k=k)
    tris = vertices[faces[cand.reshape(-1)]]
    q = np.repeat(points, k, axis=0)
    return np.linalg.norm(closest_point(tris, q) - q, axis=1).reshape(-1, k).min(axis=1)


@needs_data
def test_conf_merge_lands_on_the_reference_surface():
    import trimesh

    cloud = read_cloud(SCANS / "bun.conf", units="m", outliers=False)
    assert len(cloud) == sum(_header_count(p) for p in SCANS.glob("*.ply")) == 362272
    assert cloud.notes[0].startswith("merged 10 scans")
    mesh = trimesh.load(DATA / "meshes" / "stanford-bunny.obj", process=False)
    sub = cloud.points[np.random.default_rng(0).choice(len(cloud), 3000, replace=False)]
    d = _exact_distances(sub, np.asarray(mesh.vertices) * 1000.0, np.asarray(mesh.faces))
    assert np.median(d) < 0.12      # measured 0.064 mm: the scanner's noise
    assert np.percentile(d, 90) < 0.4
    # the other convention (R(q) p + t) puts the scans centimetres apart
    wrong = []
    for line in (SCANS / "bun.conf").read_text().splitlines():
        tok = line.split()
        if tok and tok[0] == "bmesh":
            raw = read_cloud(SCANS / tok[1], units="m").points / 1000.0
            q = np.array(tok[5:9], float)
            wrong.append(raw @ quaternion_matrix(q / np.linalg.norm(q)).T + np.array(tok[2:5], float))
    wrong = np.concatenate(wrong)[np.random.default_rng(0).choice(len(cloud), 3000, replace=False)] * 1000
    assert np.median(_exact_distances(wrong, np.asarray(mesh.vertices) * 1000.0, np.asarray(mesh.faces))) > 2.0


def test_sample_bunny():
    path = ROOT / "samples" / "bunny.ply"
    head = path.read_bytes()[:1000]
    assert b"format binary_little_endian 1.0" in head and b"property float x" in head
    assert b"property float nx" not in head
    cloud = read_cloud(path, outliers=False)
    assert 38000 <= len(cloud) <= 42000
    assert path.stat().st_size < 600_000
    ext = np.ptp(cloud.points, axis=0)
    assert np.allclose(ext, [175.6, 164.7, 128.4], atol=1.0)   # mm, up = +y
    up = read_cloud(path, axis="y", outliers=False)
    assert np.isclose(np.ptp(up.points[:, 2]), ext[1])


# -- units, axes, recentring --------------------------------------------------

@pytest.mark.parametrize("units,factor", [("mm", 1.0), ("cm", 10.0), ("m", 1000.0), ("in", 25.4),
                                          ("metres", 1000.0), ("Inch", 25.4)])
def test_units_scale_to_mm(tmp_path, units, factor):
    pts, _ = random_cloud()
    path = tmp_path / "c.xyz"
    write_xyz(path, pts)
    cloud = read_cloud(path, units=units, recenter=False)
    assert_close(cloud.points, pts * factor, rtol=1e-12)
    assert cloud.units in ("mm", "cm", "m", "in")


def test_unknown_units(tmp_path):
    with pytest.raises(InputError, match=r"<array>: unknown units 'furlong'.*mm, cm, m, in"):
        cloud_from_array(random_cloud()[0], units="furlong")


AXES = ["x", "y", "z", "-x", "-y", "-z", "+y", " Z ", "0,1,0", "0 0 -1", "1, 2, 3", (1, 1, 1),
        [0.0, -0.3, 1e-9], np.array([0.0, 1e-12, -1.0]), "-1;0;0"]


@pytest.mark.parametrize("axis", AXES, ids=str)
def test_build_rotation_is_proper_and_maps_axis_to_z(axis):
    R = build_rotation(axis)
    if isinstance(axis, str):
        s = axis.strip().lower()
        a = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}.get(s.lstrip("+-"))
        a = np.array(a, float) * (-1 if s.startswith("-") else 1) if a else np.array(
            [float(t) for t in re.split(r"[,; ]+", s)])
    else:
        a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    assert np.isclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.allclose(R @ a, [0, 0, 1], atol=1e-12)


def test_build_rotation_clean_matrices():
    assert np.array_equal(build_rotation("z"), np.eye(3))
    assert np.array_equal(build_rotation("y"), [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    assert np.array_equal(build_rotation("0,1,0"), build_rotation("y"))
    assert np.array_equal(build_rotation("x"), [[0, 0, -1], [0, 1, 0], [1, 0, 0]])
    assert np.array_equal(build_rotation("-z"), np.diag([1.0, -1.0, -1.0]))


@pytest.mark.parametrize("axis", ["w", "", "1,2", "0,0,0", "nan,0,1", (1, 2, 3, 4), None])
def test_bad_axis(axis):
    with pytest.raises(InputError, match="axis"):
        build_rotation(axis)


def test_axis_rotates_points_and_normals(tmp_path):
    pts, nrm = random_cloud()
    path = tmp_path / "n.ply"
    write_ply(path, pts, nrm, fmt="binary_little_endian", dtype="f8")
    cloud = read_cloud(path, axis="y", recenter=False)
    R = build_rotation("y")
    assert_close(cloud.points, pts @ R.T, rtol=1e-12)
    assert_close(cloud.normals, nrm @ R.T)
    assert np.allclose(cloud.points[:, 2], pts[:, 1])      # old y is the new height
    assert_close(cloud.to_input_frame(cloud.points), pts, rtol=1e-12)


def test_recenter_modes():
    pts, _ = random_cloud()
    far = pts + [2.0e6, -3.0e5, 1.0e3]
    auto = cloud_from_array(far)
    centre = 0.5 * (far.min(axis=0) + far.max(axis=0))
    assert np.allclose(auto.offset, centre)
    assert np.allclose(0.5 * (auto.points.min(axis=0) + auto.points.max(axis=0)), 0, atol=1e-9)
    assert np.abs(auto.to_input_frame(auto.points) - far).max() < 1e-9
    assert np.array_equal(cloud_from_array(far, recenter=False).offset, np.zeros(3))
    assert np.array_equal(cloud_from_array(pts).offset, np.zeros(3))      # near: auto leaves it
    forced = cloud_from_array(pts, recenter=True, axis="x")
    assert np.allclose(forced.offset, 0.5 * (pts.min(axis=0) + pts.max(axis=0)))
    assert np.abs(forced.to_input_frame(forced.points) - pts).max() < 1e-12
    with pytest.raises(InputError, match="recenter must be"):
        cloud_from_array(pts, recenter="yes")


def test_cloud_from_array_normals_and_source():
    pts, nrm = random_cloud()
    cloud = cloud_from_array(pts / 1000, units="m", axis="-x", normals=nrm * 3.0, source="scan-42")
    R = build_rotation("-x")
    assert cloud.source == "scan-42" and cloud.units == "m"
    assert_close(cloud.points, pts @ R.T, rtol=1e-12)
    assert_close(cloud.normals, nrm @ R.T)            # normalised
    with pytest.raises(InputError, match="scan-42: 3 normals for 500 points"):
        cloud_from_array(pts, normals=nrm[:3], source="scan-42")


def test_bad_normals_are_dropped_with_a_note():
    pts, nrm = random_cloud()
    nrm[5] = 0.0
    cloud = cloud_from_array(pts, normals=nrm)
    assert cloud.normals is None
    assert cloud.notes == ["ignored the file's normals: 1 of them are zero or not finite"]


def test_describe_cloud(tmp_path):
    pts, _ = random_cloud()
    metres = cloud_from_array(pts / 1000.0, units="mm")          # metres data declared as mm
    d = describe_cloud(metres)
    assert d["points"] == 500 and d["units"] == "mm" and d["normals"] is False
    assert d["units_guess"].startswith("probably metres")
    far = cloud_from_array(pts + [1e5, 0, 0], axis="y")
    d = describe_cloud(far)
    assert np.allclose(d["bounds_input_mm"]["min"], (pts + [1e5, 0, 0]).min(axis=0))
    assert np.allclose(d["bounds_build_mm"]["max"], far.points.max(axis=0))
    assert np.allclose(d["extent_mm"], np.ptp(far.points, axis=0))
    assert d["units_guess"].startswith("mm (as declared")
    assert d["spacing_mm"] is None or d["spacing_mm"] > 0
    assert describe_cloud(cloud_from_array(pts * 1000, units="m"))["units_guess"].startswith("probably millimetres")


@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian"])
def test_ply_vertex_with_list_property(tmp_path, fmt):
    """Vertices that carry a variable-length list (slow path), between x and y."""
    pts, _ = random_cloud(n=200)
    counts = np.arange(200) % 4
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 200\nproperty double x\n"
            "property list uchar short tags\nproperty double y\nproperty double z\nend_header\n").encode()
    if fmt == "ascii":
        rows = [f"{float(p[0])!r} {c} " + " ".join(["9"] * c) + f" {float(p[1])!r} {float(p[2])!r}"
                for p, c in zip(pts, counts)]
        body = ("\n".join(rows) + "\n").encode()
    else:
        body = b"".join(np.array([p[0]], ">f8").tobytes() + bytes([c]) + np.full(c, 9, ">i2").tobytes()
                        + np.array(p[1:], ">f8").tobytes() for p, c in zip(pts, counts))
    path = tmp_path / "lists.ply"
    path.write_bytes(head + body)
    assert_close(read_cloud(path, recenter=False).points, pts, rtol=1e-12)


def test_xyz_header_with_other_delimiter_than_data(tmp_path):
    pts, _ = random_cloud()
    path = tmp_path / "mixed.csv"
    write_xyz(path, pts, delim=",", comments=True)
    path.write_text("X Y Z\n" + path.read_text())
    assert_close(read_cloud(path, recenter=False).points, pts, rtol=1e-12)


@needs_data
def test_laz_via_lazrs(tmp_path):
    import laspy

    las = laspy.read(str(FORMATS / "simple.las"))
    las.write(str(tmp_path / "simple.laz"))
    cloud = read_cloud(tmp_path / "simple.laz", units="m")
    assert len(cloud) == 1065
    assert np.abs(cloud.to_input_frame(cloud.points) / 1000.0 - np.column_stack([las.x, las.y, las.z])).max() < 1e-6


@needs_data
def test_sample_bunny_is_reproducible(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_bunny_sample", ROOT / "samples" / "make_bunny_sample.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(["make_bunny_sample.py", str(DATA), str(tmp_path / "bunny.ply")])
    assert (tmp_path / "bunny.ply").read_bytes() == (ROOT / "samples" / "bunny.ply").read_bytes()


# -- view directions ------------------------------------------------------------

def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@needs_data
def test_conf_views_are_each_scans_z_in_the_build_frame():
    cloud = read_cloud(SCANS / "bun.conf", units="m", axis="y", outliers=False)
    assert cloud.views is not None and cloud.views.shape == cloud.points.shape
    assert np.abs(np.linalg.norm(cloud.views, axis=1) - 1.0).max() < 1e-12
    assert len(np.unique(cloud.views, axis=0)) == 10
    assert describe_cloud(cloud)["views"] is True
    # bun000's quaternion is the identity: its view is the build-frame image of the file's +z
    R = build_rotation("y")
    assert np.allclose(cloud.rotation, R)
    n0 = _header_count(SCANS / "bun000.ply")
    assert np.allclose(cloud.views[:n0], R @ [0.0, 0.0, 1.0], atol=1e-12)
    assert np.allclose(cloud.views[0], [0.0, -1.0, 0.0], atol=1e-12)
    # every scan: its own +z, rotated like its points (row vectors: z @ R(q)), then into the build frame
    start = 0
    for line in (SCANS / "bun.conf").read_text().splitlines():
        tok = line.split()
        if not tok or tok[0] != "bmesh":
            continue
        n = _header_count(SCANS / tok[1])
        q = np.array(tok[5:9], float)
        expected = R @ (np.array([0.0, 0.0, 1.0]) @ quaternion_matrix(q / np.linalg.norm(q)))
        assert np.allclose(cloud.views[start:start + n], expected, atol=1e-9), tok[1]
        start += n
    assert start == len(cloud)


@needs_data
def test_single_stanford_scan_views_are_z():
    cloud = read_cloud(SCANS / "bun045.ply", units="m", axis="x")
    assert np.allclose(cloud.views, build_rotation("x") @ [0.0, 0.0, 1.0], atol=1e-12)
    assert len(cloud.views) == len(cloud)


def test_range_image_ply_views_are_z(tmp_path):
    pts, _ = random_cloud(n=200)
    rows = "\n".join(" ".join(repr(float(v)) for v in p) for p in pts)
    grid = "\n".join("1 %d" % i for i in range(200)) + "\n0\n0"
    vertex = "element vertex 200\nproperty float x\nproperty float y\nproperty float z\n"

    def ply(info, grid_element):
        return (f"ply\nformat ascii 1.0\nobj_info {info}\n{vertex}{grid_element}end_header\n{rows}\n"
                + (grid + "\n" if grid_element else ""))

    path = tmp_path / "range.ply"
    path.write_text(ply("num_cols 2", "element range_grid 202\nproperty list uchar int vertex_indices\n"))
    cloud = read_cloud(path, recenter=False, axis="-y")
    assert np.allclose(cloud.views, build_rotation("-y") @ [0.0, 0.0, 1.0], atol=1e-12)
    # the Cyberware flag alone also marks a range image; a plain PLY has no views
    path.write_text(ply("is_cyberware_data 1", ""))
    assert np.array_equal(read_cloud(path, recenter=False).views, np.tile([0.0, 0.0, 1.0], (200, 1)))
    path.write_text(ply("is_cyberware_data 0", ""))
    cloud = read_cloud(path, recenter=False)
    assert cloud.views is None and describe_cloud(cloud)["views"] is False


def test_cleaning_keeps_views_aligned():
    """NaN rows, duplicates (the first is kept) and a stray point drop their views with them."""
    pts, _ = random_cloud(n=300)
    views = _unit(np.random.default_rng(7).normal(size=(300, 3)))
    pts[[3, 50, 51]] = np.nan
    pts[[10, 20, 299]] = pts[[9, 2, 0]]           # exact duplicates of earlier rows, with other views
    pts[150] = [5e3, 5e3, 5e3]                       # isolated
    R = build_rotation("x")
    cloud = cloud_from_array(pts, axis="x", recenter=False, views=views * 2.5, normals=views)
    kept = np.setdiff1d(np.arange(300), [3, 50, 51, 10, 20, 299, 150])
    assert any("isolated" in n for n in cloud.notes) and any("duplicate" in n for n in cloud.notes)
    assert len(cloud) == len(kept)
    assert_close(cloud.points, pts[kept] @ R.T, rtol=1e-12)
    assert np.abs(cloud.views - views[kept] @ R.T).max() < 1e-12       # rotated, unit, in step
    assert np.abs(cloud.views - cloud.normals).max() < 1e-15           # cleaned exactly like the normals


def test_pcd_viewpoint_views_point_at_the_sensor(tmp_path):
    pts, _ = random_cloud()
    pts[7] = np.nan                                   # an organised cloud's missing return
    pts[8] = pts[6]
    sensor = np.array([100.0, -50.0, 200.0])
    path = tmp_path / "vp.pcd"
    write_pcd(path, pts, mode="binary", dtype="f8", viewpoint="100 -50 200 0.7071068 0 0.7071068 0")
    cloud = read_cloud(path, axis="y", recenter=True)
    kept = np.setdiff1d(np.arange(len(pts)), [7, 8])
    R = build_rotation("y")
    assert len(cloud) == len(kept)
    expected = _unit(sensor - pts[kept]) @ R.T
    assert np.abs(cloud.views - expected).max() < 1e-12
    # in the build frame too, each view runs from its point towards the sensor
    sensor_build = R @ (sensor - cloud.offset)
    assert np.abs(cloud.views - _unit(sensor_build - cloud.points)).max() < 1e-9
    # the same file in metres: directions do not scale
    assert np.abs(read_cloud(path, units="m", axis="y").views - expected).max() < 1e-12


@pytest.mark.parametrize("viewpoint", ["0 0 0 1 0 0 0", "0.0 0 -0 1.0 0 0 0", None])
def test_pcd_default_or_missing_viewpoint_gives_no_views(tmp_path, viewpoint):
    pts, nrm = random_cloud()
    path = tmp_path / "default.pcd"
    write_pcd(path, pts, nrm, viewpoint=viewpoint)
    cloud = read_cloud(path)
    assert cloud.views is None and cloud.normals is not None
    assert cloud.notes == []


def test_pcd_bad_viewpoint_is_ignored_with_a_note(tmp_path):
    pts, _ = random_cloud()
    path = tmp_path / "bad.pcd"
    write_pcd(path, pts, viewpoint="1 2 3")
    cloud = read_cloud(path)
    assert cloud.views is None and len(cloud) == len(pts)
    assert cloud.notes == ["ignored the VIEWPOINT on line 9 ('1 2 3'): it should be 7 numbers, tx ty tz qw qx qy qz"]


def test_bad_views_in_cloud_from_array():
    pts, nrm = random_cloud()
    with pytest.raises(InputError, match="scan-7: 499 views for 500 points") as err:
        cloud_from_array(pts, views=nrm[:-1], source="scan-7")
    assert err.value.hint == "give one view direction per point, or none"
    with pytest.raises(InputError, match=r"scan-7: views must have shape \(n, 3\)"):
        cloud_from_array(pts, views=nrm[:, :2], source="scan-7")
    # a row that is not finite or zero: the views are ignored with a note, the normals stay
    note = ["ignored the file's view directions: 1 of them are zero or not finite"]
    for bad in ([0.0, np.inf, 0.0], [0.0, 0.0, 0.0]):
        views = nrm.copy()
        views[4] = bad
        cloud = cloud_from_array(pts, views=views, normals=nrm)
        assert cloud.views is None and cloud.normals is not None
        assert cloud.notes == note


def test_arrays_without_views_have_none():
    pts, nrm = random_cloud()
    cloud = cloud_from_array(pts, normals=nrm)
    assert cloud.views is None and describe_cloud(cloud)["views"] is False


# -- misleading messages and silent misreads (issue 13, 2.7, 2.12, 2.13) ------------------------------

def write_las(path, pts, scale=0.001, count=None):
    """An uncompressed LAS 1.2 file; ``count`` overwrites the header's point count (bytes 107-111)."""
    import struct

    import laspy

    head = laspy.LasHeader(point_format=3, version="1.2")
    head.scales, head.offsets = [0.001] * 3, [0.0] * 3
    las = laspy.LasData(head)
    las.x, las.y, las.z = pts.T
    las.write(str(path))
    raw = bytearray(Path(path).read_bytes())
    if scale != 0.001:
        struct.pack_into("<ddd", raw, 131, scale, scale, scale)
    if count is not None:
        struct.pack_into("<I", raw, 107, count)
    Path(path).write_bytes(bytes(raw))


def test_space_separated_decimal_commas_are_refused_with_the_line(tmp_path):
    """``9,44 -9,91 48,08``. Before: read as six columns (x = 9, y = 44, z = -9, ...), no error: `info` reported
    a part a hundred times too big and `build` refused it as random points filling a volume."""
    pts, _ = random_cloud(300)
    path = tmp_path / "comma.xyz"
    path.write_text("x y z\n" + "".join(f"{x:.2f} {y:.2f} {z:.2f}\n" for x, y, z in pts).replace(".", ","))
    with pytest.raises(InputError) as exc:
        read_cloud(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}, line 2: space-separated numbers with commas inside them")
    assert "decimal commas are not read" in msg and "replace every ',' by '.'" in msg and "with ';'" in msg
    # what the hint says works: the same file with points, or with ';' between the columns, reads the points
    for text in (path.read_text().replace(",", "."), path.read_text().replace(" ", ";")):
        path.write_text(text)
        assert_close(read_cloud(path, recenter=False).points, np.round(pts, 2), rtol=1e-12)


@pytest.mark.parametrize("row", ["1,234.5 2,000.25 3.5", "1,5\t2,5\t-3,5"])
def test_commas_inside_numbers_any_white_space(tmp_path, row):
    path = tmp_path / "c.txt"
    path.write_text("\n".join([row] * 200) + "\n")
    with pytest.raises(InputError, match=r"c\.txt, line 1: space-separated numbers with commas inside them"):
        read_cloud(path)


def test_comma_separated_with_spaces_still_reads(tmp_path):
    """A CSV with spaces after (some of) its commas is not a decimal-comma file."""
    pts, _ = random_cloud(200)
    path = tmp_path / "spaced.csv"
    path.write_text("".join(f"{x!r},{y!r}, {z!r}\n" if i % 2 else f"{x!r}, {y!r}, {z!r}\n"
                            for i, (x, y, z) in enumerate(pts.tolist())))
    assert_close(read_cloud(path, recenter=False).points, pts, rtol=1e-12)


def test_decimal_comma_in_a_later_row_says_so(tmp_path):
    pts, _ = random_cloud(200)
    path = tmp_path / "late.xyz"
    write_xyz(path, pts)
    lines = path.read_text().splitlines()
    lines[9] = "1,5 2 3"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"late\.xyz, line 10: bad number '1,5' in column 1: a decimal comma.*point"):
        read_cloud(path)


def test_ply_duplicated_property_is_named(tmp_path):
    """z mis-named x and a constant column named z. Before: 'all 500 points lie on a plane' (z read from the
    constant column, the first x taken)."""
    pts, _ = random_cloud()
    path = tmp_path / "dup.ply"
    head = "ply\nformat ascii 1.0\nelement vertex 500\n" + "".join(f"property float {c}\n" for c in "yxxz")
    path.write_text(head + "end_header\n" + "".join(f"{y} {x} {z} 1.0\n" for x, y, z in pts))
    with pytest.raises(InputError) as exc:
        read_cloud(path)
    assert str(exc.value).startswith(f"{path}, line 3: the vertex element has 2 properties named 'x'")
    assert "give each vertex property its own name" in str(exc.value)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_utf8_byte_order_mark_is_accepted(tmp_path, fmt):
    """Before: 'not a PLY file (it does not start with 'ply')'."""
    pts, _ = random_cloud()
    plain, bom = tmp_path / "plain.ply", tmp_path / "bom.ply"
    write_ply(plain, pts, fmt=fmt)
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert np.array_equal(read_cloud(bom).points, read_cloud(plain).points)


@pytest.mark.parametrize("codec", ["utf-16", "utf-16-le", "utf-16-be", "utf-32"])
def test_utf16_text_is_read(tmp_path, codec):
    """Before: 'line 5001: expected 3 numbers, found 1' at the end of a 5000-line UTF-16 file (Notepad's
    'Unicode'), a line that is not there."""
    pts, _ = random_cloud()
    path = tmp_path / "u.xyz"
    path.write_bytes("x y z\n".join(["", "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.tolist())]).encode(codec))
    assert_close(read_cloud(path, recenter=False).points, pts, rtol=1e-12)


def test_binary_data_in_a_text_file_names_its_line(tmp_path):
    path = tmp_path / "b.xyz"
    path.write_bytes(b"1 2 3\n4 5 6\n7 8\x009\n")
    with pytest.raises(InputError, match=r"b\.xyz, line 3: binary data \(a NUL byte\), not text"):
        read_cloud(path)


@pytest.mark.parametrize("name", ["scans", "scans.ply"])
def test_a_folder_is_named_a_folder(tmp_path, name):
    """Before: 'scans: no file extension; cannot tell the format'."""
    (tmp_path / name).mkdir()
    with pytest.raises(InputError, match=r": is a folder, not a file \(hint: name the scan file itself\)"):
        read_cloud(tmp_path / name)


@pytest.mark.parametrize("target", ["self.conf", "other.conf"])
def test_conf_naming_a_conf(tmp_path, target):
    """Before: 'self.conf: unknown extension '.conf''."""
    (tmp_path / "other.conf").write_text("bmesh self.conf 0 0 0 0 0 0 1\n")
    path = tmp_path / "self.conf"
    path.write_text(f"camera 0 0 0 0 0 0 1\nbmesh {target} 0 0 0 0 0 0 1\n")
    what = "itself" if target == "self.conf" else "another .conf"
    with pytest.raises(InputError, match=rf"self\.conf, line 2: the \.conf names {what} \('{target}'\) as a scan"):
        read_cloud(path)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_with_more_vertices_than_its_header_says(tmp_path, fmt):
    """'element vertex 250' over 500 vertices. Before: read the first 250, no word. It is refused: the header
    and the data disagree, and half a scan makes a wrong part; the hint gives the one-line fix."""
    pts, _ = random_cloud()
    path = tmp_path / "more.ply"
    write_ply(path, pts, fmt=fmt, after=False)
    path.write_bytes(path.read_bytes().replace(b"element vertex 500", b"element vertex 250", 1))
    with pytest.raises(InputError) as exc:
        read_cloud(path)
    msg = str(exc.value)
    more = "250 more rows than its header announces" if fmt == "ascii" else "(room for 250 more vertices)"
    assert msg.startswith(f"{path}, line 5: the file holds") and more in msg
    assert "set 'element vertex 500' on line 5" in msg
    # fixed as the hint says, it reads every vertex
    path.write_bytes(path.read_bytes().replace(b"element vertex 250", b"element vertex 500", 1))
    assert len(read_cloud(path)) == 500


def test_ply_trailing_newline_after_binary_data_is_fine(tmp_path):
    pts, _ = random_cloud()
    path = tmp_path / "nl.ply"
    write_ply(path, pts, fmt="binary_little_endian", after=False)
    path.write_bytes(path.read_bytes() + b"\n" + b"\x00" * 40)
    assert len(read_cloud(path)) == 500


def test_ply_element_count_larger_than_the_file_is_refused_before_allocating(tmp_path):
    pts, _ = random_cloud()
    path = tmp_path / "huge.ply"
    write_ply(path, pts, fmt="ascii", before=True)
    path.write_bytes(path.read_bytes().replace(b"element camera 7", b"element camera 999999999999", 1))
    with pytest.raises(InputError, match=r"huge\.ply, line 5: the file is truncated inside element 'camera': the "
                                         r"header announces 999,999,999,999 items"):
        read_cloud(path)


def test_las_scale_factor_zero(tmp_path):
    """Before: 'only 1 usable points after cleaning (removed 1,999 exact duplicate points)'."""
    path = tmp_path / "s0.las"
    write_las(path, random_cloud(2000)[0], scale=0.0)
    with pytest.raises(InputError, match=r"s0\.las: the LAS header's x scale factor is 0: the coordinates cannot"):
        read_cloud(path)


def test_las_header_count_beyond_the_points(tmp_path):
    """Header count 10,000,000 over 2,000 points. Before: read the 2,000 silently (laspy logged an error line)."""
    path = tmp_path / "c.las"
    write_las(path, random_cloud(2000)[0], count=10_000_000)
    with pytest.raises(InputError, match=r"c\.las: the file is truncated: the header says 10,000,000 points but "
                                         r"only 2,000 are there"):
        read_cloud(path)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(points=np.zeros((5, 2))), "Cloud: points must have shape (n, 3), got (5, 2)"),
    (dict(points=np.array([[0.0, 0.0, np.nan], [1.0, 2.0, 3.0]])), "Cloud: 1 row(s) of points hold NaN or inf"),
    (dict(points=None), "Cloud: points must be an (n, 3) array of numbers, got None"),
    (dict(points="scan.ply"), "Cloud: points must be an (n, 3) array of numbers, got 'scan.ply'"),
    (dict(points=np.zeros((0, 3))), "Cloud: points is empty"),
    (dict(points=np.eye(3), rotation=2 * np.eye(3)), "Cloud: rotation must be a proper rotation matrix"),
    (dict(points=np.eye(3), offset=[0, 0]), "Cloud: offset must be a finite (3,) array of numbers, got [0, 0]"),
    (dict(points=np.eye(3), normals=np.eye(2)), "Cloud: normals must have shape (n, 3), got (2, 2)"),
    (dict(points=np.eye(3), views=np.ones((2, 3))), "Cloud: 2 views for 3 points"),
    (dict(points=np.eye(3), units="furlong"), "Cloud: units must be one of 'mm', 'cm', 'm', 'in', got 'furlong'"),
    (dict(points=np.eye(3), source=None), "Cloud: source must be a str"),
])
def test_cloud_checks_its_fields(kwargs, needle):
    """Before: Cloud() took all of these; slicing an (n, 2) or NaN cloud then raised IndexError from scipy."""
    from thicklayer.core.types import Cloud

    with pytest.raises(InputError) as exc:
        Cloud(**kwargs)
    assert str(exc.value).startswith(needle) and "\n" not in str(exc.value)


def test_cloud_takes_array_likes_as_float64():
    from thicklayer.core.types import Cloud

    c = Cloud([[0, 0, 1], [0, 1, 0], [1, 0, 0]], normals=[[0, 0, 2]] * 3)
    assert c.points.dtype == np.float64 and c.points.shape == (3, 3) and np.allclose(c.normals, [[0, 0, 1]] * 3)


@pytest.mark.parametrize("call, needle", [
    (lambda: read_cloud(None), "read_cloud: path must be a file name (a non-empty str or path-like), got None"),
    (lambda: read_cloud(np.zeros((5, 3))), "read_cloud: path must be a file name"),
    (lambda: read_cloud(""), "read_cloud: path must be a file name (a non-empty str or path-like), got ''"),
    (lambda: read_cloud("x.xyz", outliers="no"), "x.xyz: outliers must be True or False, got 'no'"),
    (lambda: read_cloud("x.xyz", min_points=0), "x.xyz: min_points must be an integer >= 1, got 0"),
    (lambda: cloud_from_array(np.eye(3) + 1j), "<array>: points must be an (n, 3) array of numbers"),
    (lambda: cloud_from_array(np.eye(3), source=3), "cloud_from_array: source must be a str"),
    (lambda: cloud_from_array(np.eye(3), outliers=None), "<array>: outliers must be True or False, got None"),
])
def test_reader_arguments_in_python_terms(call, needle):
    """Before: TypeError from pathlib (None, an array), 'is a folder' (''), a ComplexWarning, or accepted."""
    with pytest.raises(InputError) as exc:
        call()
    assert str(exc.value).startswith(needle) and "--" not in str(exc.value) and "\n" not in str(exc.value)


# -- memory-mapped binary PLY ------------------------------------------------------

_PEAK_PROBE = """
import sys
from pathlib import Path
from thicklayer.core.io import _read_any

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024

base = status("VmRSS:")
raw = _read_any(Path(sys.argv[1]), sys.argv[1])
print(base, status("VmHWM:"), len(raw.points), *raw.points[[0, -1]].ravel().tolist())
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux's /proc")
def test_binary_ply_is_read_through_a_memory_map(tmp_path):
    """A 200 MB binary PLY (float32 x y z, 16.7M vertices) is converted from the mapped file in chunks
    whose pages go back to the page cache: the reader's peak adds at most 1.25x the float64 points
    (24 bytes a vertex, the result itself; the rest is a chunk of 1M rows and the interpreter).
    Before: the file read whole (12 bytes a vertex) plus three float64 columns stacked (48): 2.5x."""
    import subprocess
    import sys

    n = 200_000_000 // 12
    path = tmp_path / "big.ply"
    head = (f"ply\nformat binary_big_endian 1.0\nelement vertex {n}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n")
    pts = np.empty((n, 3), ">f4")
    pts[:, 0] = np.arange(n, dtype=np.float32) * np.float32(1e-3)
    pts[:, 1] = np.float32(-2.5)
    pts[:, 2] = np.float32(7.25)
    with open(path, "wb") as f:
        f.write(head.encode())
        pts.tofile(f)
    del pts
    out = subprocess.run([sys.executable, "-c", _PEAK_PROBE, str(path)], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    base, peak, count = (int(v) for v in out[:3])
    first_last = np.array(out[3:], float)
    assert count == n
    assert np.array_equal(first_last, [0.0, -2.5, 7.25, float(np.float32(n - 1) * np.float32(1e-3)), -2.5, 7.25])
    assert peak - base <= 1.25 * 24 * n, f"peak {(peak - base) / 2**20:.0f} MiB for {24 * n / 2**20:.0f} MiB of points"
