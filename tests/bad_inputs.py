"""The catalogue of bad cloud files: one table, every command is run against it (as shapely's tests/common.py
keeps one catalogue of geometries).

Each :class:`BadInput` is a small file (made in a temporary folder by
:func:`BadInput.make`) and a fragment of the one-line error every command must
give for it. All are refused at the door, while the cloud is read and checked,
so running the whole table through every command takes seconds.

To add a case: append a ``BadInput`` to ``BAD_INPUTS``; tests/test_bad_input_catalogue.py
picks it up for every command.
"""

from __future__ import annotations

import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: A directory entry instead of a file, or nothing at all.
FOLDER, MISSING = "<folder>", "<missing>"


@dataclass(frozen=True)
class BadInput:
    """One bad cloud: ``content`` is the file's bytes (or FOLDER / MISSING); ``needle`` must be in the error."""

    name: str
    filename: str
    content: bytes | str
    needle: str

    def make(self, folder: Path) -> Path:
        """Write the bad input into ``folder``; its path (which may not exist, for MISSING)."""
        path = Path(folder) / self.filename
        if self.content == FOLDER:
            path.mkdir()
        elif self.content != MISSING:
            path.write_bytes(self.content)
        return path


def _blob(n: int = 300, seed: int = 11) -> np.ndarray:
    """A lumpy closed surface, mm (a usable cloud that the bad files are made from)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (30.0 + 3.0 * np.sin(3 * d[:, :1])) * [1.0, 0.8, 0.6]


PTS = _blob()


def _rows(pts: np.ndarray, fmt: str = "{:.4f} {:.4f} {:.4f}\n") -> bytes:
    return "".join(fmt.format(*row) for row in pts.tolist()).encode()


def _ply_head(n: int, fmt: str = "ascii", props: str = "xyz", extra: str = "") -> bytes:
    return (f"ply\nformat {fmt} 1.0\nelement vertex {n}\n" + "".join(f"property float {p}\n" for p in props)
            + extra + "end_header\n").encode()


def _pcd_head(n: int, mode: str, fields: str = "x y z") -> bytes:
    k = len(fields.split())
    return (f"VERSION 0.7\nFIELDS {fields}\nSIZE {' '.join(['4'] * k)}\nTYPE {' '.join(['F'] * k)}\n"
            f"COUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA {mode}\n").encode()


def las_bytes(pts: np.ndarray) -> bytes:
    """An uncompressed LAS 1.2 (point format 3, scale 0.001 mm, offset 0) of the points ``pts``."""
    import laspy

    head = laspy.LasHeader(point_format=3, version="1.2")
    head.scales, head.offsets = [0.001] * 3, [0.0] * 3
    las = laspy.LasData(head)
    las.x, las.y, las.z = pts.T
    with tempfile.TemporaryDirectory() as d:
        las.write(str(Path(d) / "c.las"))
        return (Path(d) / "c.las").read_bytes()


def _las(scale: float = 0.001, count: int | None = None, cut: int | None = None) -> bytes:
    """An uncompressed LAS 1.2 of PTS; ``scale`` and ``count`` overwrite the header's, ``cut`` truncates."""
    raw = bytearray(las_bytes(PTS))
    if scale != 0.001:
        struct.pack_into("<ddd", raw, 131, scale, scale, scale)
    if count is not None:
        struct.pack_into("<I", raw, 107, count)
    return bytes(raw[:cut])


_BOX = np.random.default_rng(2).uniform(0.0, 50.0, (20, 3))
_FLAT = np.column_stack([np.random.default_rng(3).uniform(0.0, 50.0, (300, 2)), np.full(300, 7.0)])
_LINE = np.outer(np.linspace(0.0, 1.0, 300), [30.0, 20.0, 10.0])

BAD_INPUTS: list[BadInput] = [
    # -- the path itself
    BadInput("missing", "nope.xyz", MISSING, "nope.xyz: no such file"),
    BadInput("folder", "scans", FOLDER, "scans: is a folder, not a file"),
    BadInput("folder-with-extension", "scans.ply", FOLDER, "scans.ply: is a folder, not a file"),
    BadInput("unknown-extension", "part.stl", _rows(PTS), "part.stl: unknown extension '.stl'"),
    BadInput("no-extension", "cloud", _rows(PTS), "cloud: no file extension"),
    # -- text
    BadInput("empty", "empty.xyz", b"", "empty.xyz: no data rows"),
    BadInput("comments-only", "c.xyz", b"# x y z\n# nothing else\n", "c.xyz: no data rows"),
    BadInput("header-only", "h.csv", b"x,y,z\n", "h.csv: a header line but no data rows"),
    BadInput("two-columns", "two.xyz", _rows(PTS[:, :2], "{:.4f} {:.4f}\n"), "two.xyz, line 1: only 2 column(s)"),
    BadInput("ragged-row", "ragged.xyz", _rows(PTS[:40]) + b"1.0 2.0\n" + _rows(PTS[40:]),
             "ragged.xyz, line 41: expected 3 numbers, found 2"),
    BadInput("decimal-commas", "comma.xyz", _rows(PTS).replace(b".", b","),
             "comma.xyz, line 1: space-separated numbers with commas inside them"),
    BadInput("text-column", "label.csv", b"x,y,z,label\n" + _rows(PTS, "{:.4f},{:.4f},{:.4f},pt\n"),
             "label.csv, line 2: bad number 'pt' in column 4"),
    BadInput("binary-in-text", "bin.xyz", _rows(PTS[:5]) + b"\x00\x01\x02\x03\n", "bin.xyz, line 6: binary data"),
    BadInput("too-few-points", "few.xyz", _rows(_BOX), "few.xyz: only 20 usable points"),
    BadInput("one-point", "same.xyz", _rows(np.tile(PTS[:1], (300, 1))), "same.xyz: only 1 usable points"),
    BadInput("all-nan", "nan.xyz", b"nan nan nan\n" * 300, "nan.xyz: none of the 300 points has finite"),
    BadInput("flat", "flat.xyz", _rows(_FLAT), "flat.xyz: all 300 points lie on a plane"),
    BadInput("linear", "line.xyz", _rows(_LINE), "line.xyz: all 300 points lie on a line"),
    # -- PLY
    BadInput("ply-not-ply", "x.ply", b"plx\n" + _rows(PTS), "x.ply: not a PLY file"),
    BadInput("ply-no-end-header", "x.ply", _ply_head(300)[:-len(b"end_header\n")] + _rows(PTS),
             "x.ply: the PLY header has no 'end_header' line"),
    BadInput("ply-no-z", "x.ply", _ply_head(300, props="xy") + _rows(PTS[:, :2], "{} {}\n"),
             "x.ply, line 3: the vertex element has no z property"),
    BadInput("ply-duplicate-x", "x.ply", _ply_head(300, props="yxxz") + _rows(np.c_[PTS, np.ones(300)],
                                                                               "{} {} {} {}\n"),
             "x.ply, line 3: the vertex element has 2 properties named 'x'"),
    BadInput("ply-unknown-format", "x.ply", _ply_head(300, fmt="binary_middle_endian") + b"\x00" * 3600,
             "x.ply, line 2: unknown PLY format 'binary_middle_endian'"),
    BadInput("ply-truncated-ascii", "x.ply", _ply_head(300) + _rows(PTS[:250]),
             "x.ply, line 258: the file is truncated: the header says 300 vertex rows but only 250"),
    BadInput("ply-truncated-binary", "x.ply", _ply_head(300, "binary_little_endian") + PTS[:250].astype("<f4").tobytes(),
             "x.ply: the file is truncated: the header says 300 vertices but only 250"),
    BadInput("ply-more-vertices", "x.ply", _ply_head(150) + _rows(PTS),
             "x.ply, line 3: the file holds 150 more rows than its header announces"),
    BadInput("ply-huge-list-count", "x.ply", b"ply\nformat ascii 1.0\nelement face 99999999999\n"
             b"property list uchar int v\n" + _ply_head(300)[len(b"ply\nformat ascii 1.0\n"):] + _rows(PTS),
             "x.ply, line 3: the file is truncated inside element 'face'"),
    # -- PCD
    BadInput("pcd-no-data-line", "x.pcd", _pcd_head(300, "ascii")[:-len(b"DATA ascii\n")] + _rows(PTS),
             "x.pcd: the PCD header has no DATA line"),
    BadInput("pcd-no-z", "x.pcd", _pcd_head(300, "ascii", "x y") + _rows(PTS[:, :2], "{} {}\n"),
             "x.pcd: the PCD file has no z field"),
    BadInput("pcd-truncated-binary", "x.pcd", _pcd_head(300, "binary") + PTS[:200].astype("<f4").tobytes(),
             "x.pcd: the file is truncated: the header says 300 points but only 200"),
    BadInput("pcd-unknown-mode", "x.pcd", _pcd_head(300, "zipped") + b"\x00" * 3600,
             "x.pcd, line 9: unknown PCD DATA mode 'zipped'"),
    # -- LAS
    BadInput("las-not-las", "x.las", _rows(PTS), "x.las: not a LAS file"),
    BadInput("las-garbage-header", "x.las", b"LASF" + bytes(range(256)) * 4, "x.las: the LAS header is broken"),
    BadInput("las-vlr-count", "x.las", _las()[:100] + struct.pack("<I", 10**9) + _las()[104:],
             "x.las: the LAS header is broken: 1,000,000,000 variable-length records cannot fit"),
    BadInput("las-scale-zero", "x.las", _las(scale=0.0), "x.las: the LAS header's x scale factor is 0"),
    BadInput("las-count-too-big", "x.las", _las(count=10_000_000),
             "x.las: the file is truncated: the header says 10,000,000 points but only 300"),
    BadInput("las-cut-short", "x.las", _las(cut=227 + 34 * 120),
             "x.las: the file is truncated: the header says 300 points but only 120"),
    # -- Stanford .conf
    BadInput("conf-names-itself", "bun.conf", b"camera 0 0 0 0 0 0 1\nbmesh bun.conf 0 0 0 0 0 0 1\n",
             "bun.conf, line 2: the .conf names itself ('bun.conf') as a scan"),
    BadInput("conf-missing-scan", "bun.conf", b"bmesh gone.ply 0 0 0 0 0 0 1\n",
             "bun.conf, line 1: scan 'gone.ply' not found next to the .conf"),
    BadInput("conf-unknown-line", "bun.conf", b"camera 0 0 0 0 0 0 1\nscan x.ply 0 0 0 0 0 0 1\n",
             "bun.conf, line 2: unknown .conf line 'scan x.ply"),
    BadInput("conf-zero-quaternion", "bun.conf", b"bmesh x.ply 0 0 0 0 0 0 0\n",
             "bun.conf, line 1: the quaternion is zero or not finite"),
    BadInput("conf-no-scans", "bun.conf", b"camera 0 0 0 0 0 0 1\n", "bun.conf: the .conf names no scans"),
]

# Names must be unique: they are the test ids.
assert len({b.name for b in BAD_INPUTS}) == len(BAD_INPUTS)
