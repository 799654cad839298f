"""Reading a scan file a piece at a time (thicklayer.core.io.iter_chunks): the pieces put together
are the whole-file reader's points, normals and view directions, in every format, and a fault in a
piece (a truncated file, a bad number) is refused with the whole-file reader's message."""

from __future__ import annotations

import numpy as np
import pytest
from bad_inputs import las_bytes
from test_io import write_pcd, write_ply, write_xyz

from thicklayer.core.io import _read_any, chunk_plan, iter_chunks
from thicklayer.errors import InputError


def _cloud(n=1000, seed=4):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * [30.0, 20.0, 40.0]
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _whole_and_pieces(path, rows):
    whole = _read_any(path, str(path))
    got = list(iter_chunks(path, rows))
    cat = {k: (None if getattr(got[0][1], k) is None else np.concatenate([getattr(r, k) for _, r in got]))
           for k in ("points", "normals", "views")}
    return whole, got, cat


def _same(whole, cat):
    for k in ("points", "normals", "views"):
        a, b = getattr(whole, k), cat[k]
        assert (a is None) == (b is None), k
        if a is not None:
            assert np.array_equal(np.asarray(a), b), k


WRITERS = {
    "ply-ascii": lambda p, pts, nrm: write_ply(p, pts, nrm, fmt="ascii", before=True, after=False),
    "ply-le": lambda p, pts, nrm: write_ply(p, pts, nrm, fmt="binary_little_endian", dtype="f8", before=True),
    "ply-be": lambda p, pts, nrm: write_ply(p, pts, nrm, fmt="binary_big_endian", after=False),
    "xyz": lambda p, pts, nrm: write_xyz(p, pts, nrm, comments=True),
    "csv-header": lambda p, pts, nrm: write_xyz(p, pts, nrm, delim=",", header=["x", "y", "z", "nx", "ny", "nz"]),
    "pcd-ascii": lambda p, pts, nrm: write_pcd(p, pts, nrm, mode="ascii", viewpoint="5 6 7 1 0 0 0"),
    "pcd-binary": lambda p, pts, nrm: write_pcd(p, pts, nrm, mode="binary", dtype="f8"),
    "las": lambda p, pts, nrm: p.write_bytes(las_bytes(pts)),
    "laz": lambda p, pts, nrm: _write_laz(p, pts),
}
EXT = {"ply-ascii": ".ply", "ply-le": ".ply", "ply-be": ".ply", "xyz": ".xyz", "csv-header": ".csv",
       "pcd-ascii": ".pcd", "pcd-binary": ".pcd", "las": ".las", "laz": ".laz"}


def _write_laz(path, pts):
    """A LAZ (laspy with its lazrs backend): pieces are found by seeking into the compressed points."""
    import laspy

    head = laspy.LasHeader(point_format=3, version="1.2")
    head.scales, head.offsets = [0.001] * 3, [0.0] * 3
    las = laspy.LasData(head)
    las.x, las.y, las.z = pts.T
    las.write(str(path))


@pytest.mark.parametrize("kind", list(WRITERS))
def test_pieces_put_together_are_the_whole_file(tmp_path, kind):
    pts, nrm = _cloud()
    path = tmp_path / f"c{EXT[kind]}"
    WRITERS[kind](path, pts, nrm)
    whole, got, cat = _whole_and_pieces(path, 300)
    assert len(got) >= 4 and {c.kind for c, _ in got} != {"whole"}  # really in pieces
    assert len(cat["points"]) == 1000
    _same(whole, cat)


@pytest.mark.parametrize("kind", ["ply-ascii", "ply-le", "xyz", "pcd-ascii", "pcd-binary", "las"])
def test_a_truncated_file_is_refused_as_the_whole_file_reader_refuses_it(tmp_path, kind):
    pts, nrm = _cloud()
    path = tmp_path / f"c{EXT[kind]}"
    WRITERS[kind](path, pts, nrm)
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * 0.6)])
    if kind == "xyz":  # a text file cut short is a shorter file, but its last line is cut
        path.write_bytes(data[:data.index(b"\n", int(len(data) * 0.6)) + 4])
    with pytest.raises(InputError) as whole:
        _read_any(path, str(path))
    with pytest.raises(InputError) as pieces:
        list(iter_chunks(path, 150))
    assert str(pieces.value) == str(whole.value)


def test_a_bad_number_in_a_later_piece_names_its_line(tmp_path):
    pts, _ = _cloud()
    path = tmp_path / "c.xyz"
    write_xyz(path, pts, comments=True)
    lines = path.read_text().split("\n")
    lines[777] = "1.0 2.0 abc"
    path.write_text("\n".join(lines))
    with pytest.raises(InputError, match="line 778") as pieces:
        list(iter_chunks(path, 100))
    with pytest.raises(InputError) as whole:
        _read_any(path, str(path))
    assert str(pieces.value) == str(whole.value)


def test_formats_read_whole_are_one_piece(tmp_path):
    pts, nrm = _cloud(200)
    path = tmp_path / "c.pcd"
    write_pcd(path, pts, nrm, mode="binary_compressed")
    chunks, _ = chunk_plan(path, 50)
    assert [c.kind for c in chunks] == ["whole"]
    _same(_read_any(path, str(path)), _whole_and_pieces(path, 50)[2])
