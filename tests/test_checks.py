"""Checks at the door: bad points, bad files and bad layer parameters give one-line InputErrors."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from thicklayer.core.checks import (
    SURFACE_LIMIT,
    check_layer_height,
    check_points,
    check_surface_like,
    thickness_share,
)
from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.errors import InputError


def blob(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * [20.0, 15.0, 10.0]


def expect_error(fn, source, *parts):
    """Run ``fn``; it must raise a one-line InputError naming ``source`` then ``parts`` in order."""
    with pytest.raises(InputError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg
    pattern = re.escape(str(source)) + "".join(".*" + p for p in parts)
    assert re.search(pattern, msg), f"{msg!r} does not match {pattern!r}"
    return msg


# -- check_points ---------------------------------------------------------------

def test_non_finite_rows_are_dropped_and_counted():
    pts = blob()
    pts[[3, 10, 11], [0, 2, 1]] = [np.nan, np.inf, -np.inf]
    out = check_points(pts, "scan.ply")
    assert len(out.points) == 297
    assert out.notes == ["dropped 3 rows with non-finite coordinates"]
    assert not np.isin([3, 10, 11], out.index).any()
    assert np.array_equal(out.points, pts[out.index])


def test_all_non_finite_is_an_error():
    pts = np.full((50, 3), np.nan)
    expect_error(lambda: check_points(pts, "scan.ply"), "scan.ply", "none of the 50 points has finite")


def test_exact_duplicates_removed_first_kept_in_order():
    pts = blob()
    dup = np.vstack([pts, pts[:12], [[0.0, 0.0, 0.0], [-0.0, 0.0, -0.0]]])
    out = check_points(dup, "d.xyz")
    assert out.notes == ["removed 13 exact duplicate points"]
    assert np.array_equal(out.index, np.r_[np.arange(300), 312])   # [-0, 0, -0] equals [0, 0, 0]
    assert len(out.points) == 301


def test_notes_in_cleaning_order():
    pts = blob()
    pts = np.vstack([pts, pts[:5], [[np.nan, 0, 0]] * 2])
    assert check_points(pts, "x").notes == ["dropped 2 rows with non-finite coordinates",
                                            "removed 5 exact duplicate points"]


def test_too_few_points_counts_after_cleaning():
    pts = np.vstack([blob(60), blob(60)])   # 60 distinct points, each twice
    msg = expect_error(lambda: check_points(pts, "small.pcd", min_points=100), "small.pcd",
                       "only 60 usable points", "removed 60 exact duplicate", "at least 100")
    assert "hint:" in msg
    assert len(check_points(pts, "small.pcd", min_points=60).points) == 60


@pytest.mark.parametrize("shape", ["line", "plane", "tilted plane", "float32 plane far away"])
def test_linear_and_flat_clouds_are_refused(shape):
    rng = np.random.default_rng(3)
    t = rng.uniform(-50, 50, size=(400, 2))
    if shape == "line":
        pts = np.outer(t[:, 0], [0.3, -0.5, 0.8]) + [1, 2, 3]
        what = "on a line"
    else:
        pts = np.column_stack([t, np.full(400, 7.0)])
        what = "on a plane"
        if shape == "tilted plane":
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            pts = pts @ q.T
        if shape.startswith("float32"):
            pts = (pts + [6.4e5, 8.5e5, 400.0]).astype(np.float32).astype(float)
    expect_error(lambda: check_points(pts, "flat.ply"), "flat.ply", what, "cannot make a solid")


def test_thin_but_real_part_passes():
    pts = blob(500)
    pts[:, 2] *= 0.002          # a 0.1 mm sheet, 100 mm across: thin, not flat
    assert len(check_points(pts, "sheet.ply").points) == 500


def test_single_point_repeated():
    pts = np.tile([1.0, 2.0, 3.0], (200, 1))
    expect_error(lambda: check_points(pts, "p.xyz"), "p.xyz", "only 1 usable points")
    expect_error(lambda: check_points(pts, "p.xyz", min_points=1), "p.xyz", "same point")


@pytest.mark.parametrize("bad,what", [(np.zeros((10, 2)), r"shape \(n, 3\)"), (np.zeros(9), "shape"),
                                      ([["a", "b", "c"]], "not numbers"), (np.zeros((0, 3)), "no points")])
def test_bad_arrays(bad, what):
    expect_error(lambda: check_points(bad, "<array>"), "<array>", what)


def test_cloud_from_array_runs_the_checks():
    pts = np.vstack([blob(), [[np.nan, 1, 2]]])
    cloud = cloud_from_array(pts, source="mine")
    assert len(cloud) == 300 and cloud.notes == ["dropped 1 rows with non-finite coordinates"]
    expect_error(lambda: cloud_from_array(np.zeros((100, 3)) + np.arange(100)[:, None], source="mine"),
                 "mine", "on a line")


# -- check_layer_height ---------------------------------------------------------

@pytest.fixture
def cloud():
    pts = blob()
    return cloud_from_array(pts, source="part.ply")


def test_layer_height_ok(cloud):
    extent = np.ptp(cloud.points[:, 2])
    assert check_layer_height(cloud, layer_height=2.0) == 2.0
    assert check_layer_height(cloud, layer_height=extent) == extent
    assert check_layer_height(cloud, layers=8) == pytest.approx(extent / 8)
    assert check_layer_height(cloud, layers=np.int64(3)) == pytest.approx(extent / 3)
    assert check_layer_height(cloud) is None


@pytest.mark.parametrize("h", [0, -1.0, float("nan"), float("inf")])
def test_layer_height_must_be_positive(cloud, h):
    expect_error(lambda: check_layer_height(cloud, layer_height=h), "part.ply", "positive number of mm")


def test_layer_height_not_a_number(cloud):
    expect_error(lambda: check_layer_height(cloud, layer_height="thick"), "part.ply", "not a number")


def test_layer_height_larger_than_part(cloud):
    extent = np.ptp(cloud.points[:, 2])
    msg = expect_error(lambda: check_layer_height(cloud, layer_height=500.0, axis_name="y"), "part.ply",
                       "500 mm is larger than the part's extent along y", f"{extent:.4g} mm", "hint: use at most")
    assert f"{extent / 10:.3g} mm" in msg


def test_layer_height_and_layers_not_both(cloud):
    expect_error(lambda: check_layer_height(cloud, layer_height=1.0, layers=3), "part.ply", "both",
                 "hint: give one of them")


@pytest.mark.parametrize("n", [0, -2, 2.5, True, "3"])
def test_layers_must_be_integer_at_least_one(cloud, n):
    expect_error(lambda: check_layer_height(cloud, layers=n), "part.ply", "layers must be an integer >= 1")


# -- bad files: every message names the file (and the line) -------------------------

PLY_HEAD = "ply\nformat ascii 1.0\ncomment c\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


def ascii_rows(pts):
    return "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.tolist())


def test_ply_ascii_truncated(tmp_path):
    path = tmp_path / "cut.ply"
    path.write_text(PLY_HEAD.format(n=500) + ascii_rows(blob(300)))
    expect_error(lambda: read_cloud(path), path, r"line 309: the file is truncated: "
                 "the header says 500 vertex rows but only 300 are there")


def test_ply_ascii_bad_number_and_line(tmp_path):
    pts = blob()
    rows = ascii_rows(pts).splitlines()
    rows[11] = "1.0 abc 3.0"
    path = tmp_path / "bad.ply"
    path.write_text(PLY_HEAD.format(n=300).replace("\n", "\r\n") + "\r\n".join(rows) + "\r\n")
    expect_error(lambda: read_cloud(path), path, "line 20: bad number 'abc'")
    rows[11] = "1.0 3.0"
    path.write_text(PLY_HEAD.format(n=300) + "\n".join(rows) + "\n")
    expect_error(lambda: read_cloud(path), path, "line 20: expected 3 numbers, found 2")


def test_ply_binary_truncated(tmp_path):
    head = PLY_HEAD.format(n=300).replace("ascii", "binary_little_endian").encode()
    path = tmp_path / "cut.ply"
    path.write_bytes(head + blob().astype("<f4").tobytes()[: 12 * 250 + 5])
    expect_error(lambda: read_cloud(path), path, "truncated", "300 vertices but only 250")


def test_ply_binary_truncated_in_element_before_vertices(tmp_path):
    head = ("ply\nformat binary_little_endian 1.0\nelement face 1000\nproperty list uchar int v\n"
            "element vertex 300\nproperty float x\nproperty float y\nproperty float z\nend_header\n").encode()
    path = tmp_path / "cut.ply"
    path.write_bytes(head + (b"\x03" + b"\x00" * 12) * 10)
    expect_error(lambda: read_cloud(path), path, "truncated inside element 'face'")


BAD_TEXT_FILES = [
    ("h.ply", "plx\n", "not a PLY file"),
    ("h.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "no 'end_header'"),
    ("h.ply", "ply\nformat ascii 1.0\nelement face 3\nproperty list uchar int v\nend_header\n",
     "no 'element vertex'"),
    ("h.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nend_header\n",
     "line 3: the vertex element has no z property"),
    ("h.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float128 x\nend_header\n",
     "line 4: cannot read PLY property"),
    ("h.ply", "ply\nformat ascii 1.0\nelement vertex three\nend_header\n", "line 3: bad element count 'three'"),
    ("h.ply", "ply\nformat binary_middle_endian 1.0\nend_header\n", "line 2: unknown PLY format"),
    ("h.ply", "ply\nformat ascii 1.0\nvertices 3\nend_header\n", "line 3: cannot read PLY header line"),
    ("h.ply", "ply\nelement vertex 3\nend_header\n", "no 'format' line"),
    ("t.csv", "", "no data rows"),
    ("t.csv", "# only a comment\n\n", "no data rows"),
    ("t.csv", "x,y,z\n", "a header line but no data rows"),
    ("t.xyz", "1 2\n3 4\n", "line 1: only 2 column"),
    ("t.txt", "1 2 3\n4 5 6\n7 8\n", "line 3: expected 3 numbers, found 2"),
]


@pytest.mark.parametrize("name,text,what", BAD_TEXT_FILES)
def test_bad_text_files(tmp_path, name, text, what):
    path = tmp_path / name
    path.write_text(text)
    expect_error(lambda: read_cloud(path), path, what)


def test_xyz_bad_number_line_counts_comments(tmp_path):
    rows = ascii_rows(blob()).splitlines()
    rows[40] = "1.0 2.0 3,0"
    path = tmp_path / "bad.xyz"
    path.write_text("# exported by X\n# units: mm\nx y z\n" + "\n".join(rows))
    expect_error(lambda: read_cloud(path), path, "line 44: bad number '3,0'")


def test_file_cleaning_notes_and_flat_file(tmp_path):
    pts = blob()
    text = ascii_rows(pts) + ascii_rows(pts[:12]) + "nan 1 2\n1 inf 2\n3 4 nan\n"
    path = tmp_path / "dirty.xyz"
    path.write_text(text)
    cloud = read_cloud(path)
    assert len(cloud) == 300
    assert cloud.notes == ["dropped 3 rows with non-finite coordinates", "removed 12 exact duplicate points"]
    flat = pts.copy()
    flat[:, 2] = 4.0
    path.write_text(ascii_rows(flat))
    expect_error(lambda: read_cloud(path), path, "on a plane", "flat scan cannot make a solid")
    path.write_text("nan nan nan\n" * 200)
    expect_error(lambda: read_cloud(path), path, "none of the 200 points")
    path.write_text(ascii_rows(pts[:40]))
    expect_error(lambda: read_cloud(path), path, "only 40 usable points", "at least 100")
    assert len(read_cloud(path, min_points=40)) == 40


PCD_HEAD = ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n")


def test_pcd_bad_files(tmp_path):
    pts = blob()
    path = tmp_path / "bad.pcd"
    path.write_bytes(PCD_HEAD.format(n=300, mode="binary").encode() + pts.astype("<f4").tobytes()[:1200])
    expect_error(lambda: read_cloud(path), path, "truncated", "300 points but only 100")
    path.write_text(PCD_HEAD.format(n=300, mode="ascii") + ascii_rows(pts[:250]))
    expect_error(lambda: read_cloud(path), path, "line 261: the file is truncated", "300 points but only 250")
    raw = pts.astype("<f4").T.tobytes()
    path.write_bytes(PCD_HEAD.format(n=300, mode="binary_compressed").encode()
                     + struct.pack("<II", 100, len(raw)) + b"\x1f" * 100)
    expect_error(lambda: read_cloud(path), path, "LZF-compressed data is corrupt")
    path.write_bytes(PCD_HEAD.format(n=300, mode="binary_compressed").encode()
                     + struct.pack("<II", 100, len(raw)) + b"\x1f" * 10)
    expect_error(lambda: read_cloud(path), path, "truncated: 10 of 100 compressed bytes")
    path.write_text(PCD_HEAD.format(n=300, mode="zipped"))
    expect_error(lambda: read_cloud(path), path, "line 10: unknown PCD DATA mode 'zipped'")
    path.write_text(PCD_HEAD.format(n=3, mode="ascii").replace("x y z", "x y w"))
    expect_error(lambda: read_cloud(path), path, "no z field")
    path.write_text("VERSION 0.7\nFIELDS x y z\n")
    expect_error(lambda: read_cloud(path), path, "no DATA line")


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".las", ".laz", ".xyz", ".conf"])
def test_garbage_bytes_give_input_error(tmp_path, ext):
    path = tmp_path / f"garbage{ext}"
    path.write_bytes(np.random.default_rng(5).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    expect_error(lambda: read_cloud(path), path)


def test_conf_errors(tmp_path):
    pts = blob()
    (tmp_path / "a.xyz").write_text(ascii_rows(pts))
    conf = tmp_path / "scan.conf"
    conf.write_text("camera 0 0 0 0 0 0 1\nbmesh a.xyz 0 0 0 0 0 0 1\nbmesh missing.ply 0 0 0 0 0 0 1\n")
    expect_error(lambda: read_cloud(conf), conf, "line 3: scan 'missing.ply' not found")
    conf.write_text("bmesh a.xyz 0 0 0 0 0 1\n")
    expect_error(lambda: read_cloud(conf), conf, "line 1: expected 'bmesh FILE")
    conf.write_text("bmesh a.xyz 0 0 0 0 0 0 0\n")
    expect_error(lambda: read_cloud(conf), conf, "line 1: the quaternion is zero")
    conf.write_text("\nmove a.xyz 0 0 0 0 0 0 1\n")
    expect_error(lambda: read_cloud(conf), conf, "line 2: unknown .conf line")
    conf.write_text("camera 0 0 0 0 0 0 1\n")
    expect_error(lambda: read_cloud(conf), conf, "names no scans")
    conf.write_text("bmesh a.xyz 1 2 3 0 0 0 2\n")       # non-unit quaternion is normalised
    assert np.allclose(read_cloud(conf, units="m", recenter=False).points, (pts + [1, 2, 3]) * 1000)
    (tmp_path / "bad.xyz").write_text("1 2 3\n4 five 6\n")
    conf.write_text("bmesh bad.xyz 0 0 0 0 0 0 1\n")
    expect_error(lambda: read_cloud(conf), tmp_path / "bad.xyz", "line 2: bad number 'five'")


def test_path_problems(tmp_path):
    expect_error(lambda: read_cloud(tmp_path / "scan.stl"), tmp_path / "scan.stl", "unknown extension '.stl'",
                 "PLY", "XYZ", "PCD", "LAS")
    expect_error(lambda: read_cloud(tmp_path / "scan"), tmp_path / "scan", "no file extension")
    expect_error(lambda: read_cloud(tmp_path / "nope.ply"), tmp_path / "nope.ply", "no such file")
    (tmp_path / "dir.ply").mkdir()
    expect_error(lambda: read_cloud(tmp_path / "dir.ply"), tmp_path / "dir.ply", "is a folder")
    path = tmp_path / "ok.xyz"
    path.write_text(ascii_rows(blob()))
    expect_error(lambda: read_cloud(path, units="yards"), path, "unknown units 'yards'")
    expect_error(lambda: read_cloud(path, axis="up"), path, "unknown axis 'up'")
    expect_error(lambda: read_cloud(Path(str(path)), recenter="maybe"), path, "recenter must be")


def test_truncated_las(tmp_path):
    src = Path(__file__).resolve().parents[2] / "shared" / "data" / "formats" / "simple.las"
    if not src.exists():
        pytest.skip("shared test data not found")
    path = tmp_path / "cut.las"
    path.write_bytes(src.read_bytes()[:20000])
    expect_error(lambda: read_cloud(path), path, "the file is truncated: the header says 1,065 points but only 581")


def test_isolated_points_are_removed_and_noted():
    from thicklayer.core.analytic import Sphere
    from thicklayer.core.io import cloud_from_array

    pts = Sphere(40.0).sample(5000, seed=3)
    stray = np.array([[0.0, 0.0, -60.0], [70.0, 0.0, 0.0]])  # 20-30 mm off the surface
    cloud = cloud_from_array(np.vstack([pts, stray]))
    assert len(cloud) == 5000
    assert cloud.points[:, 2].min() > -40.01  # the lowest plane is the sphere's again
    assert any("removed 2 isolated" in n for n in cloud.notes)
    kept = cloud_from_array(np.vstack([pts, stray]), outliers=False)
    assert len(kept) == 5002


def test_real_bunny_stray_point_below_the_base_is_removed():
    from pathlib import Path

    from thicklayer.core.io import read_cloud

    conf = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bunny-scans" / "bun.conf"
    if not conf.exists():
        pytest.skip(f"{conf} not found (the shared test data)")
    raw = read_cloud(conf, units="m", axis="y", outliers=False)
    clean = read_cloud(conf, units="m", axis="y")
    assert raw.points[:, 2].min() < 24.0  # one return 10 mm below the base
    assert clean.points[:, 2].min() > 32.5 and len(raw) - len(clean) < 50


# -- check_surface_like: is it a sampled surface at all? ---------------------------

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _figures(pts):
    from scipy.spatial import cKDTree

    from thicklayer.core.stats import noise_profile, point_spacing

    tree = cKDTree(pts)
    return tree, point_spacing(pts, tree), noise_profile(pts, tree)[0]


def _volume_clouds():
    rng = np.random.default_rng(0)
    return {
        "cube.xyz": rng.uniform(0.0, 100.0, (50_000, 3)),
        "sparse_cube.xyz": rng.uniform(0.0, 100.0, (500, 3)),
        "blob.ply": rng.normal(size=(20_000, 3)) * 20.0,
        "grid.pcd": np.stack(np.meshgrid(*[np.arange(20.0)] * 3), -1).reshape(-1, 3) * 2.5,
    }


@pytest.mark.parametrize("name", ["cube.xyz", "sparse_cube.xyz", "blob.ply", "grid.pcd"])
def test_points_filling_a_volume_are_refused(name):
    pts = _volume_clouds()[name]
    tree, s, nu = _figures(pts)
    msg = expect_error(lambda: check_surface_like(pts, tree, s, nu, name), name,
                       f"{len(pts):,} points that do not sample a surface", r"thickness share \d+\.\d % at 20 points",
                       r"\d+\.\d % at 80 points", "refused above 7 %",
                       f"the noise {nu:.3g} mm is {nu / s:.2f} x the point spacing {s:.3g} mm",
                       "hint: ", "not a scan of a part's surface", "scan the part again")
    shares = [float(x) for x in re.findall(r"(\d+\.\d) % at \d+ points", msg)]
    assert len(shares) == 2 and min(shares) > 15.0   # volumes: 18 % or more, far above the limit


def test_thick_shell_is_refused_thin_noisy_shell_passes():
    from thicklayer.core.analytic import Sphere
    from thicklayer.core.stats import point_spacing

    sphere = Sphere(50.0)
    s0 = point_spacing(sphere.sample(20_000, seed=3))
    for factor in (3.0, 10.0):
        pts = sphere.sample(20_000, noise=factor * s0, seed=3)
        expect_error(lambda: check_surface_like(pts, source="shell.xyz"), "shell.xyz", "do not sample a surface")
    pts = sphere.sample(20_000, noise=1.0 * s0, seed=3)   # noisy, but a surface at 80 neighbours
    check_surface_like(pts, source="noisy_sphere.xyz")
    assert thickness_share(pts, neighbours=80) < SURFACE_LIMIT / 3


@pytest.mark.parametrize("shape", ["torus", "torus-x", "ellipsoid"])
@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_synthetic_surfaces_pass_with_margin(shape, noise):
    from thicklayer.core.analytic import Ellipsoid, Torus

    surf = {"torus": Torus(), "torus-x": Torus(axis="x"), "ellipsoid": Ellipsoid()}[shape]
    pts = surf.sample(5000, noise=noise, seed=1)
    tree, s, nu = _figures(pts)
    check_surface_like(pts, tree, s, nu, f"{shape}.xyz")
    assert min(thickness_share(pts, tree, 30), thickness_share(pts, tree, 80)) < SURFACE_LIMIT / 5


def test_bundled_bunny_sample_passes():
    cloud = read_cloud(Path(__file__).resolve().parents[1] / "samples" / "bunny.ply", axis="y")
    check_surface_like(cloud.points, source=cloud.source)
    assert thickness_share(cloud.points) < SURFACE_LIMIT / 5


@pytest.mark.parametrize("rel, units", [("formats/milk.pcd", "m"), ("formats/bun0.pcd", "m"),
                                        ("formats/simple.las", "m"), ("bunny-scans/bun000.ply", "m")])
def test_real_scans_pass(rel, units):
    path = SHARED / rel
    if not path.exists():
        pytest.skip(f"{path} not found (the shared test data)")
    cloud = read_cloud(path, units=units)
    check_surface_like(cloud.points, source=cloud.source)
    assert thickness_share(cloud.points) < SURFACE_LIMIT / 2   # the thickest real scan: bun0.pcd, 0.027


def test_random_cloud_through_the_reader_is_refused_by_name(tmp_path):
    path = tmp_path / "noise.xyz"
    np.savetxt(path, np.random.default_rng(5).uniform(-50, 50, (3000, 3)), fmt="%.6f")
    cloud = read_cloud(path)   # readable, not flat, no outliers: only this check stops it
    expect_error(lambda: check_surface_like(cloud.points, source=cloud.source), path, "3,000 points",
                 "do not sample a surface")


def test_limit_and_figures_are_the_ones_given():
    pts = _volume_clouds()["cube.xyz"][:5000]
    check_surface_like(pts, source="x", limit=0.5)   # every share is below 0.5
    expect_error(lambda: check_surface_like(pts, spacing=2.0, noise=3.0, source="x"), "x",
                 "the noise 3 mm is 1.50 x the point spacing 2 mm")


def test_tiny_and_degenerate_clouds_do_not_crash():
    check_surface_like(np.zeros((3, 3)), source="t")
    assert thickness_share(np.zeros((3, 3))) == 0.0
    same = np.repeat(np.array([[1.0, 2.0, 3.0]]), 200, axis=0)
    check_surface_like(same, source="t")     # every neighbourhood is one point: nothing to refuse
    assert thickness_share(same) == 0.0
    few = np.random.default_rng(1).uniform(0, 10, (40, 3))   # fewer points than 80 neighbours
    expect_error(lambda: check_surface_like(few, source="few.xyz"), "few.xyz", "40 points", "at 20 points")


def test_merged_bunny_scans_pass():
    conf = SHARED / "bunny-scans" / "bun.conf"
    if not conf.exists():
        pytest.skip(f"{conf} not found (the shared test data)")
    cloud = read_cloud(conf, units="m", axis="y")   # 10 views, registration error, 0.41 noise/spacing
    tree, s, nu = _figures(cloud.points)
    check_surface_like(cloud.points, tree, s, nu, cloud.source)
    assert thickness_share(cloud.points, tree, 80) < SURFACE_LIMIT / 5


def test_sparse_but_real_surface_passes():
    from thicklayer.core.analytic import Sphere

    check_surface_like(Sphere(40.0).sample(400, seed=4), source="sparse.xyz")   # 3 mm apart


# -- thin closed shells (a lens, a blade, a fin) are surfaces -----------------------

def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def _thin_shell(rng, seed):
    """A closed thin shell: an ellipsoid of random size (50-300 mm across), thickness (1-10 mm) and
    aspect, sampled area-uniformly or as a scaled sphere (points crowd its rim), randomly turned."""
    from thicklayer.core.analytic import Ellipsoid

    size, thick = rng.uniform(50.0, 300.0), rng.uniform(1.0, 10.0)
    axes = np.array([size / 2, size / 2 * rng.uniform(0.3, 1.0), thick / 2])
    n = int(rng.integers(2000, 20_000))
    if rng.random() < 0.5:
        pts = Ellipsoid(*axes).sample(n, seed=seed)
    else:
        u = rng.normal(size=(n, 3))
        pts = u / np.linalg.norm(u, axis=1)[:, None] * axes
    pts = pts + rng.normal(size=pts.shape) * rng.uniform(0.0, 0.02) * thick / np.sqrt(3)
    return pts @ _rotation(rng).T + rng.uniform(-500, 500, 3), (size, thick, n)


@pytest.mark.parametrize("seed", range(6))
def test_thin_closed_shells_pass(seed):
    """A thin closed shell is a surface: neighbourhoods that reach across it hold both faces (two
    parallel sheets) or wrap its rim (curved tighter than they are wide); neither is a volume."""
    rng = np.random.default_rng(100 + seed)
    for k in range(2):
        pts, what = _thin_shell(rng, 10 * seed + k)
        check_surface_like(pts, source=f"shell {what}")


def test_the_thin_lens_of_issue_13_passes():
    # a unit sphere scaled by 50, 50, 2 mm: refused before as "random points filling a volume"
    # (thickness share 7.8 % at 20 points, 14.5 % at 80)
    for seed in (0, 1):
        u = np.random.default_rng(seed).normal(size=(20_000, 3))
        check_surface_like(u / np.linalg.norm(u, axis=1)[:, None] * [50.0, 50.0, 2.0], source="lens.xyz")


def test_a_thin_slab_of_random_points_is_still_refused():
    # points filling a thin volume (no two faces, no surface): 100 x 100 x 6 mm
    pts = np.random.default_rng(3).uniform([0, 0, 0], [100, 100, 6], (20_000, 3))
    expect_error(lambda: check_surface_like(pts, source="slab.xyz"), "slab.xyz", "do not sample a surface")
