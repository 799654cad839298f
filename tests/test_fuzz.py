"""Fuzzing the doors: the readers and the slicer's inputs, with hypothesis.

Every reader gets valid small files of its format, then broken ones: cut
short anywhere, bytes flipped, header lines replaced by random ones, bytes
spliced in. The slicer gets random small clouds and degenerate ones
(collinear, coplanar, all one point, duplicated, huge and tiny coordinates,
far from the origin). The only outcomes allowed are a result or a
:class:`~thicklayer.errors.ThickLayerError`, whose message is one line that
names the input; anything else (an IndexError, a warning turned error, a
MemoryError, a hang caught by the deadline) is a defect.

The normal suite runs a bounded, derandomized number of examples (a few
seconds in all); ``THICKLAYER_FUZZ=medium`` (minutes) or ``long`` (random,
about 40,000 examples, a quarter of an hour) select longer runs (see
``FUZZ_PROFILES``)::

    THICKLAYER_FUZZ=long python -m pytest -q -W error -p no:cacheprovider tests/test_fuzz.py

What the fuzzer found is pinned at the end of this file (``test_found_*``).
"""

from __future__ import annotations

import os
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from bad_inputs import las_bytes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.core.types import Cloud
from thicklayer.errors import ThickLayerError

#: name -> (max_examples per test, deadline per example in ms). "quick" keeps the whole file to a few seconds.
FUZZ_PROFILES = {"quick": (12, 3000), "medium": (300, 10000), "long": (3000, 20000)}
for _name, (_n, _deadline) in FUZZ_PROFILES.items():
    settings.register_profile(f"thicklayer-{_name}", max_examples=_n, deadline=_deadline, database=None,
                              derandomize=_name == "quick", print_blob=True,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = os.environ.get("THICKLAYER_FUZZ", "quick")
if PROFILE not in FUZZ_PROFILES:
    raise ValueError(f"THICKLAYER_FUZZ={PROFILE!r}: use one of {', '.join(FUZZ_PROFILES)}")
fuzz = settings.get_profile(f"thicklayer-{PROFILE}")

N = 120  # points in each valid file: enough to pass the reader's checks with min_points=4, small to be fast


def _cloud(seed: int = 7) -> np.ndarray:
    """A lumpy closed surface (not a quadric), mm."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = 30.0 + 4.0 * np.sin(3 * d[:, 0]) * np.cos(2 * d[:, 1])
    return d * r[:, None] * [1.0, 0.8, 0.6] + [3.0, -2.0, 10.0]


PTS = _cloud()
NRM = PTS / np.linalg.norm(PTS, axis=1, keepdims=True)


# -- valid files, one per format variant ---------------------------------------------------------

def _ply(fmt: str, normals: bool, faces: bool) -> bytes:
    endian = ">" if fmt == "binary_big_endian" else "<"
    cols = [PTS] + ([NRM] if normals else [])
    table = np.hstack(cols).astype(f"{endian}f4")
    names = list("xyz") + (["nx", "ny", "nz"] if normals else [])
    head = ["ply", f"format {fmt} 1.0", "comment fuzz", f"element vertex {N}"]
    head += [f"property float {n}" for n in names]
    if faces:
        head += ["element face 3", "property list uchar int vertex_indices"]
    head += ["end_header"]
    out = ("\n".join(head) + "\n").encode()
    tri = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    if fmt == "ascii":
        out += "".join(" ".join(f"{v:.6g}" for v in row) + "\n" for row in table.astype(float)).encode()
        if faces:
            out += "".join(f"3 {a} {b} {c}\n" for a, b, c in tri).encode()
    else:
        out += table.tobytes()
        if faces:
            out += b"".join(b"\x03" + row.astype(f"{endian}i4").tobytes() for row in tri)
    return out


def _pcd(mode: str) -> bytes:
    head = ["# .PCD v0.7", "VERSION 0.7", "FIELDS x y z normal_x normal_y normal_z", "SIZE 4 4 4 4 4 4",
            "TYPE F F F F F F", "COUNT 1 1 1 1 1 1", f"WIDTH {N}", "HEIGHT 1", "VIEWPOINT 0 0 100 1 0 0 0",
            f"POINTS {N}", f"DATA {mode}"]
    out = ("\n".join(head) + "\n").encode()
    table = np.hstack([PTS, NRM]).astype("<f4")
    if mode == "ascii":
        return out + "".join(" ".join(f"{v:.6g}" for v in row) + "\n" for row in table.astype(float)).encode()
    if mode == "binary":
        return out + table.tobytes()
    import lzf

    raw = np.ascontiguousarray(table.T).tobytes()
    comp = lzf.compress(raw, 2 * len(raw) + 64)
    return out + struct.pack("<II", len(comp), len(raw)) + comp


def _text(delim: str, header: bool) -> bytes:
    rows = "".join(delim.join(f"{v:.6g}" for v in row) + "\n" for row in np.hstack([PTS, NRM]))
    return ((delim.join(["x", "y", "z", "nx", "ny", "nz"]) + "\n" if header else "") + rows).encode()


FILES: dict[str, tuple[str, bytes]] = {
    "ply-ascii": (".ply", _ply("ascii", True, True)),
    "ply-binary-le": (".ply", _ply("binary_little_endian", False, True)),
    "ply-binary-be": (".ply", _ply("binary_big_endian", True, False)),
    "pcd-ascii": (".pcd", _pcd("ascii")),
    "pcd-binary": (".pcd", _pcd("binary")),
    "pcd-compressed": (".pcd", _pcd("binary_compressed")),
    "xyz": (".xyz", _text(" ", False)),
    "csv-header": (".csv", _text(",", True)),
    "txt-semicolon": (".txt", _text(";", True)),
    "las": (".las", las_bytes(PTS)),
    "conf": (".conf", b"camera 0 0 0 0 0 0 1\nbmesh scan.ply 1.5 -2 0.25 0 0 0.3826834 0.9238795\n"
                      b"bmesh scan.ply 0 0 0 0 0 0 1\n"),
}
CONF_SCAN = _ply("binary_little_endian", False, False)  # what the .conf names; fuzzed by the PLY entries


# -- mutations ---------------------------------------------------------------------------------

def _header_end(data: bytes) -> int:
    for mark in (b"end_header\n", b"DATA ascii\n", b"DATA binary\n", b"DATA binary_compressed\n"):
        i = data.find(mark)
        if i >= 0:
            return i + len(mark)
    return min(len(data), 400)


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` broken in one to three ways (more of them near the header, where the structure is)."""
    head = _header_end(data)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["truncate", "flip", "flip-header", "header-line", "splice", "digits"]))
        if not data:
            break
        if kind == "truncate":
            data = data[:draw(st.integers(0, len(data) - 1))]
        elif kind in ("flip", "flip-header"):
            hi = max(head, 1) if kind == "flip-header" else len(data)
            for _ in range(draw(st.integers(1, 4))):
                i = draw(st.integers(0, min(hi, len(data)) - 1))
                data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
        elif kind == "header-line":  # replace one header line with random text or a random number
            lines = data[:head].split(b"\n")
            i = draw(st.integers(0, max(len(lines) - 1, 0)))
            words = lines[i].split()
            if words and draw(st.booleans()):
                j = draw(st.integers(0, len(words) - 1))
                words[j] = str(draw(st.one_of(st.integers(-2**63, 2**64), st.floats(allow_nan=True),
                                              st.sampled_from(["nan", "inf", "-0", "1e309", "", "x"])))).encode()
                lines[i] = b" ".join(words)
            else:
                lines[i] = draw(st.binary(max_size=40))
            data = b"\n".join(lines) + data[head:]
        elif kind == "splice":
            i = draw(st.integers(0, len(data)))
            data = data[:i] + draw(st.binary(min_size=1, max_size=16)) + data[i:]
        else:  # a number in the header made huge, negative or zero
            text = data[:head]
            spots = [k for k in range(len(text)) if text[k:k + 1].isdigit() and (k == 0 or not text[k - 1:k].isdigit())]
            if spots:
                k = draw(st.sampled_from(spots))
                end = k
                while end < len(text) and text[end:end + 1].isdigit():
                    end += 1
                new = draw(st.sampled_from([b"0", b"-1", b"99999999999", b"18446744073709551617", b"3"]))
                data = text[:k] + new + text[end:] + data[head:]
    return data


def _check_outcome(path: Path, **kwargs) -> None:
    """read_cloud(path) gives a usable Cloud or a one-line ThickLayerError naming the file."""
    try:
        cloud = read_cloud(path, min_points=4, **kwargs)
    except ThickLayerError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(str(path)), msg
        assert "cannot parse the file (" not in msg, f"an unexpected {msg} (the reader's catch-all)"
        return
    assert isinstance(cloud, Cloud) and cloud.points.ndim == 2 and cloud.points.shape[1] == 3
    assert len(cloud) >= 4 and np.isfinite(cloud.points).all()
    for vec in (cloud.normals, cloud.views):
        assert vec is None or (vec.shape == cloud.points.shape and np.allclose(np.linalg.norm(vec, axis=1), 1.0))


def test_every_valid_file_reads_its_points():
    """The fuzzer's seeds are good files: each reads back the cloud (float32 / 6-digit text precision)."""
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "scan.ply").write_bytes(CONF_SCAN)
        for name, (ext, data) in FILES.items():
            path = Path(d) / f"{name}{ext}"
            path.write_bytes(data)
            cloud = read_cloud(path, recenter=False, min_points=4, outliers=False)
            if ext != ".conf":
                assert np.abs(cloud.points - PTS).max() < 1e-3, name
            else:
                assert len(cloud) == 2 * N


@pytest.mark.parametrize("name", list(FILES))
@fuzz
@given(data=st.data())
def test_reader_fuzz(name, data):
    ext, good = FILES[name]
    bad = data.draw(mutated(good), label="file")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"cloud{ext}"
        path.write_bytes(bad)
        if ext == ".conf":
            (Path(d) / "scan.ply").write_bytes(data.draw(st.sampled_from([CONF_SCAN, CONF_SCAN[:300]]), label="scan"))
        _check_outcome(path)


_TOKENS = list("0123456789.,;-+eE \t\n#xyzn") + ["nan", "inf", "\r\n", "1e309", "\ufeff"]


@fuzz
@given(text=st.lists(st.sampled_from(_TOKENS), max_size=300).map("".join),
       ext=st.sampled_from([".xyz", ".csv", ".txt", ".asc"]), codec=st.sampled_from(["utf-8", "utf-16", "utf-16-le"]))
def test_text_reader_on_random_text(text, ext, codec):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"cloud{ext}"
        path.write_bytes(text.encode(codec))
        _check_outcome(path)


# -- the slicer's inputs ---------------------------------------------------------------------------

@st.composite
def clouds(draw) -> np.ndarray:
    """Small clouds, many of them degenerate, at any scale and position."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(1, 150))
    kind = draw(st.sampled_from(["blob", "box", "collinear", "coplanar", "one-point", "two-points",
                                 "duplicates", "shell", "nan-rows"]))
    if kind == "box":
        pts = rng.uniform(-1.0, 1.0, (n, 3))
    elif kind == "collinear":
        pts = np.outer(rng.uniform(-1.0, 1.0, n), rng.normal(size=3))
    elif kind == "coplanar":
        pts = rng.uniform(-1.0, 1.0, (n, 2)) @ rng.normal(size=(2, 3))
    elif kind == "one-point":
        pts = np.tile(rng.normal(size=3), (n, 1))
    elif kind == "two-points":
        pts = rng.normal(size=(2, 3))[rng.integers(0, 2, n)]
    elif kind == "duplicates":
        base = rng.normal(size=(max(n // 10, 1), 3))
        pts = base[rng.integers(0, len(base), n)]
    else:
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = d * (1.0 + (0.3 * rng.uniform(size=(n, 1)) if kind != "shell" else 0.0))
        if kind == "nan-rows":
            pts[rng.integers(0, n, max(n // 5, 1)), rng.integers(0, 3)] = np.nan
    scale = 10.0 ** draw(st.integers(-7, 9))
    shift = draw(st.sampled_from([0.0, 1.0, 1e4, 1e7, -3e9]))
    return pts * scale * rng.uniform(0.2, 1.0, 3) + shift


@fuzz
@given(pts=clouds(), layers=st.integers(1, 4), axis=st.sampled_from(["z", "x", "-y", "1,1,0"]))
def test_slicer_fuzz(pts, layers, axis):
    """A random small cloud through cloud_from_array and slice_cloud: contours or a ThickLayerError."""
    from thicklayer.core.slicer import slice_cloud

    try:
        cloud = cloud_from_array(pts, axis=axis, source="fuzz", min_points=4)
        result = slice_cloud(cloud, layers=layers)
    except ThickLayerError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("fuzz"), str(exc)
        return
    assert len(result.layers) == layers
    for layer in result.layers:
        assert np.isfinite(layer.z)
        for c in layer.contours:
            assert np.isfinite(np.asarray(c.control_points)).all()


# -- what the fuzzer found (each failed before its fix) ------------------------------------------------

def test_found_signalling_nan_in_binary_floats(tmp_path):
    """A flipped byte made a float32 a signalling NaN: casting it to float64 raised RuntimeWarning 'invalid
    value encountered in cast' (an error under -W error). Now its row is dropped, with a note."""
    data = bytearray(FILES["ply-binary-le"][1])
    start = data.index(b"end_header\n") + len(b"end_header\n")
    data[start + 12:start + 16] = struct.pack("<I", 0x7FA00000)  # vertex 1's x: a signalling NaN
    path = tmp_path / "snan.ply"
    path.write_bytes(bytes(data))
    cloud = read_cloud(path, min_points=4, outliers=False)
    assert len(cloud) == N - 1 and "dropped 1 rows with non-finite coordinates" in cloud.notes


@pytest.mark.parametrize("patch, needle", [
    ((100, struct.pack("<I", 10**9)), "the LAS header is broken: 1,000,000,000 variable-length records"),
    ((24, b"\x07\x09"), "the LAS header is broken: LAS version 7.9 is not 1.0-1.4"),
    ((96, struct.pack("<I", 2**31)), "the LAS header is broken: its header size (227) and offset to the points"),
    ((104, b"\x1f"), "the LAS header is broken: point format 31"),
])
def test_found_las_header_garbage(tmp_path, patch, needle):
    """Random bytes in the LAS header made laspy.open loop and allocate for minutes (3.9 GB, killed). The header
    is checked before laspy reads the file."""
    at, new = patch
    data = bytearray(FILES["las"][1])
    data[at:at + len(new)] = new
    path = tmp_path / "g.las"
    path.write_bytes(bytes(data))
    with pytest.raises(ThickLayerError) as exc:
        read_cloud(path)
    assert str(exc.value).startswith(f"{path}: {needle}")


def test_found_absurd_text_counts(tmp_path):
    """'POINTS 18446744073709551617' in an ASCII PCD (or 'element vertex' in an ASCII PLY): OverflowError 'Python
    int too large to convert to C ssize_t'. Now: truncated, with the counts."""
    for ext, good, old, new in ((".pcd", FILES["pcd-ascii"][1], b"POINTS 120", b"POINTS 18446744073709551617"),
                                (".ply", FILES["ply-ascii"][1], b"vertex 120", b"vertex 18446744073709551617")):
        path = tmp_path / f"big{ext}"
        path.write_bytes(good.replace(old, new))
        with pytest.raises(ThickLayerError, match="the file is truncated: the header says 18,446,744,073,709,551,617"):
            read_cloud(path)


def test_found_huge_coordinates(tmp_path):
    """'1e300' coordinates (a LAS scale of 1e300, a corrupt text file): RuntimeWarning 'overflow encountered in
    matmul' in the flatness check. Now refused, with the size."""
    path = tmp_path / "far.xyz"
    path.write_bytes(FILES["xyz"][1] + b"1e300 2 3 0 0 1\n")
    with pytest.raises(ThickLayerError) as exc:
        read_cloud(path)
    assert str(exc.value).startswith(f"{path}: 1 points lie more than 1e+12 mm from the origin (up to 1e+300 mm)")


def test_found_conf_error_names_the_conf_line(tmp_path):
    """A truncated scan named by a .conf: the message started with the scan, not the file the user gave."""
    (tmp_path / "scan.ply").write_bytes(CONF_SCAN[:400])
    path = tmp_path / "bun.conf"
    path.write_bytes(FILES["conf"][1])
    with pytest.raises(ThickLayerError) as exc:
        read_cloud(path)
    assert str(exc.value).startswith(f"{path}, line 2: {tmp_path / 'scan.ply'}: the file is truncated")


def test_found_fewer_points_than_surfel_neighbours():
    """A 60-point cloud (cloud_from_array takes 4 or more) sliced with the default neighbours: IndexError 'index 60
    is out of bounds' from the surfel fit. Now an InputError that says why."""
    from thicklayer.core.slicer import slice_cloud

    d = np.random.default_rng(1).normal(size=(60, 3))
    cloud = cloud_from_array(d / np.linalg.norm(d, axis=1, keepdims=True) * 30.0, source="tiny", min_points=4)
    with pytest.raises(ThickLayerError, match=r"^tiny: 60 points are too few to slice: each surfel is fitted to its"):
        slice_cloud(cloud, layers=2)


def test_found_pcd_count_larger_than_the_file(tmp_path):
    """'COUNT 1 1 99999999999 ...' in a binary PCD: 'cannot parse the file (ValueError: invalid shape in
    fixed-type tuple: dimension does not fit into a C int.)'."""
    path = tmp_path / "count.pcd"
    path.write_bytes(FILES["pcd-binary"][1].replace(b"COUNT 1 1 1", b"COUNT 1 1 99999999999", 1))
    with pytest.raises(ThickLayerError) as exc:
        read_cloud(path)
    assert str(exc.value).startswith(f"{path}, line 6: the PCD header's field counts 1 1 99999999999 1 1 1 make one")
