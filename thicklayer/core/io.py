"""Reading point clouds into the build frame.

:func:`read_cloud` reads a scan file, :func:`cloud_from_array` wraps an array;
both scale to millimetres, clean the points (see :mod:`thicklayer.core.checks`),
recentre far-from-origin coordinates and rotate the build axis onto +z::

    p_build = R @ (p_input_mm - offset)        # R = build_rotation(axis)

Formats (by extension, case-insensitive):

* ``.ply``: ASCII, binary little/big endian; any numeric property type;
  optional normals ``nx ny nz``; any other elements (also variable-length
  lists such as the Stanford scans' ``range_grid``), before or after the
  vertices; CRLF line ends. A Cyberware/Stanford range image (``obj_info
  is_cyberware_data 1`` or a ``range_grid`` element) was seen along its +z:
  every point gets the view direction (0, 0, 1). Header and data must agree:
  more rows (ASCII) or vertex records (binary, when the elements after the
  vertices have no lists) than the header announces are refused, since
  either half may be the scan. The file is memory-mapped: binary vertices
  are converted to float64 from its pages a chunk at a time, never copied
  whole into memory.
* ``.xyz .txt .csv .asc``: whitespace, comma or semicolon separated columns
  ``x y z [nx ny nz] ...``, optional header line, ``#`` comments; decimal
  commas with ``;`` between the columns. Space-separated numbers with commas
  inside (``9,44 -9,91 48,08``) are refused with the line: decimal commas and
  thousands separators cannot be told apart.
* ``.pcd``: PCL's ASCII, binary and binary_compressed (LZF) data; fields in
  any order (``x y z`` and optionally ``normal_x normal_y normal_z``). A
  ``VIEWPOINT tx ty tz qw qx qy qz`` other than PCL's default ``0 0 0 1 0 0
  0`` (which means "unknown") gives each point the direction towards the
  sensor at ``(tx, ty, tz)``.
* ``.las .laz``: through laspy (LAZ needs its ``lazrs`` backend).
* ``.conf``: a Stanford range-scan configuration; all its ``bmesh`` scans
  are read and merged (``p' = R(q)^-1 p + t``); each scan's view direction
  is its own +z rotated the same way.
* ``.e57``: ASTM E57 through pye57; every scan (cartesian or spherical
  coordinates) is put into the file's frame by its pose (``p' = R(q) p +
  t``) and merged; each point gets the direction from its scan's origin
  ``t`` to it. Points flagged by the scan's invalid-state field are dropped;
  intensity and colour are ignored. The standard's unit is the metre.

View directions (``Cloud.views``) are unit vectors, sign not significant;
formats that do not record the viewpoint give None.

Text (and the PLY/PCD headers) may be UTF-8 with or without a byte-order
mark, UTF-16 or UTF-32. Counts in a header are checked against the file's
size before anything is allocated for them.

The module is pure numpy; laspy, lzf and pye57 are imported only when such a file
is read. Every failure is a one-line :class:`~thicklayer.errors.InputError`
naming the file (and the line, for text).
"""

from __future__ import annotations

import itertools
import logging
import math
import mmap
import os
import re
import struct
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..errors import InputError
from .checks import (
    MIN_POINTS,
    OUTLIER_FACTOR,
    as_points,
    check_points,
    isolated_points,
    malformed,
    positive_int,
    truncated,
)
from .types import UNIT_SCALE, Cloud

_UNIT_ALIASES = {
    "millimetre": "mm", "millimetres": "mm", "millimeter": "mm", "millimeters": "mm",
    "centimetre": "cm", "centimetres": "cm", "centimeter": "cm", "centimeters": "cm",
    "metre": "m", "metres": "m", "meter": "m", "meters": "m",
    "inch": "in", "inches": "in", '"': "in",
}

#: Farthest a coordinate may lie from the origin, mm (a million km; geocentric coordinates of the earth's
#: surface are 6.4e9 mm). Beyond it the squares of coordinates that the checks and fits take lose all
#: precision or overflow.
MAX_COORDINATE = 1e12

#: Recentre (``recenter="auto"``) when the bounding-box centre is farther than this from the origin, mm.
RECENTER_DISTANCE = 1e4

SUPPORTED = "PLY (.ply), XYZ/CSV/TXT (.xyz .csv .txt .asc), PCD (.pcd), LAS/LAZ (.las .laz), E57 (.e57), Stanford .conf"

_XYZ = ("x", "y", "z")
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"),
                 ("normalx", "normaly", "normalz"))


class _Raw(NamedTuple):
    """What a format reader hands back: coordinates in file units."""

    points: np.ndarray          # (n, 3) float64, file units
    normals: np.ndarray | None  # (n, 3) float64 or None
    notes: list[str]
    views: np.ndarray | None = None  # (n, 3) scanner viewing directions (any length, any sign) or None


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------

def reading_arguments(units, axis, recenter, min_points, outliers, source: str):
    """``read_cloud``'s arguments checked: ``(scale, rotation, recenter mode)``, or an InputError naming ``source``."""
    scale = unit_scale(units, source)
    rotation = build_rotation(axis, source)
    mode = recenter_mode(recenter, source)
    positive_int(min_points, "min_points", source)
    flag_value(outliers, "outliers", source)
    return scale, rotation, mode


def read_cloud(path, units: str = "mm", axis="z", recenter="auto", min_points: int = MIN_POINTS,
               outliers: bool = True) -> Cloud:
    """Read a scan file into a :class:`~thicklayer.core.types.Cloud`.

    Parameters
    ----------
    path : str or path-like
        The file; its extension picks the format (see the module docstring).
    units : {"mm", "cm", "m", "in"}
        Length unit of the file's coordinates.
    axis : str or (3,) array_like
        Build direction in the input frame: ``"x"``, ``"-y"``, ``"z"``, ...,
        a 3-vector or a string such as ``"0,1,0"``. It becomes +z.
    recenter : {"auto", True, False}
        Move the origin to the bounding-box centre: ``"auto"`` when that
        centre is farther than ``RECENTER_DISTANCE`` (10 m) from the origin.
    min_points : int
        Fewest points acceptable after cleaning.
    outliers : bool
        Remove isolated points (stray returns; see
        :func:`~thicklayer.core.checks.isolated_points`), noted in ``notes``.

    Returns
    -------
    Cloud
        ``points`` (n, 3) float64 mm in the build frame, ``rotation``,
        ``offset`` (mm, input frame), rotated unit ``normals`` if the file had
        them, rotated unit ``views`` if it records the scanner's viewpoint
        (see the module docstring), ``notes`` on what was cleaned.

    Raises
    ------
    InputError
        Missing or unreadable file, unknown extension, malformed or truncated
        data (with the line number for text), too few points, flat or linear
        cloud, bad ``units``/``axis``/``recenter``.
    """
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise InputError(f"read_cloud: path must be a file name (a non-empty str or path-like), got {_shown(path)}",
                         hint="e.g. read_cloud('scan.ply'); for an array of points use cloud_from_array")
    source = str(path)
    scale, rotation, recenter = reading_arguments(units, axis, recenter, min_points, outliers, source)
    raw = _read_any(Path(path), source)
    return _finish(raw.points, raw.normals, scale, units, rotation, recenter, source, min_points, raw.notes,
                   outliers, raw.views)


def cloud_from_array(points, units: str = "mm", axis="z", recenter="auto", source: str = "<array>",
                     normals=None, min_points: int = 4, outliers: bool = True, views=None) -> Cloud:
    """Wrap an array of points as a :class:`~thicklayer.core.types.Cloud`.

    Same cleaning, scaling, recentring and rotation as :func:`read_cloud`.

    Parameters
    ----------
    points : (n, 3) array_like
        Coordinates in ``units``.
    units, axis, recenter
        As for :func:`read_cloud`.
    source : str
        Name used in messages and stored in ``Cloud.source``.
    normals : (n, 3) array_like, optional
        Normals in the input frame (any length; they are normalised).
    min_points : int
        Fewest points acceptable after cleaning (arrays are often small
        synthetic clouds, so the default is 4, not ``MIN_POINTS``).
    outliers : bool
        As for :func:`read_cloud`.
    views : (n, 3) array_like, optional
        The scanner's viewing direction at each point, input frame (any
        length and sign; they are normalised and rotated like the normals).

    Returns
    -------
    Cloud

    Raises
    ------
    InputError
        As for :func:`read_cloud`, and ``normals`` or ``views`` that are not
        (n, 3) numbers with one row per point.
    """
    if not isinstance(source, str):
        raise InputError(f"cloud_from_array: source must be a str (a name for messages), got {_shown(source)}")
    scale = unit_scale(units, source)
    rotation = build_rotation(axis, source)
    recenter = recenter_mode(recenter, source)
    positive_int(min_points, "min_points", source)
    flag_value(outliers, "outliers", source)
    pts = as_points(points, source)
    nrm = _per_point(normals, pts, source, "normals", "normal")
    vws = _per_point(views, pts, source, "views", "view direction")
    return _finish(pts, nrm, scale, units, rotation, recenter, source, min_points, [], outliers, vws)


def _per_point(arr, pts: np.ndarray, source: str, what: str, one: str) -> np.ndarray | None:
    """``arr`` as (n, 3) float64 with one row per point of ``pts``, or None when it is None."""
    if arr is None:
        return None
    arr = as_points(arr, source, what)
    if len(arr) != len(pts):
        raise InputError(f"{source}: {len(arr):,} {what} for {len(pts):,} points",
                         hint=f"give one {one} per point, or none")
    return arr


def build_rotation(axis, source: str | None = None) -> np.ndarray:
    """Rotation that turns the build direction ``axis`` into +z.

    The smallest rotation taking ``axis`` to +z (about ``axis x z``); for
    ``-z`` the half turn about x. For the coordinate axes the result is exact:
    ``"z"`` gives the identity, ``"y"`` gives ``[[1,0,0],[0,0,-1],[0,1,0]]``
    (a quarter turn about x), ``"x"`` a quarter turn about y.

    Parameters
    ----------
    axis : str or (3,) array_like
        ``"x" "y" "z"`` with optional sign (``"-z"``, ``"+y"``), a 3-vector,
        or a string of three numbers (``"0,1,0"`` or ``"0 1 0"``).
    source : str, optional
        File name for the error message.

    Returns
    -------
    (3, 3) float64
        Proper rotation (det +1) with ``R @ (axis / |axis|) == (0, 0, 1)``.

    Raises
    ------
    InputError
        ``axis`` is not one of the forms above, is zero or not finite.
    """
    a = _axis_vector(axis, source)
    c = float(a[2])
    if 1.0 + c < 1e-10:  # (nearly) -z: half turn about the direction nearest x that is normal to a
        u = np.array([1.0, 0.0, 0.0]) - a[0] * a
        u /= np.linalg.norm(u)
        return 2.0 * np.outer(u, u) - np.eye(3)
    vx, vy = a[1], -a[0]  # v = a x z = (a_y, -a_x, 0)
    k = np.array([[0.0, 0.0, vy], [0.0, 0.0, -vx], [-vy, vx, 0.0]])
    return np.eye(3) + k + (k @ k) / (1.0 + c)


def describe_cloud(cloud: Cloud) -> dict[str, Any]:
    """Summary of a cloud for reports and the command line.

    Parameters
    ----------
    cloud : Cloud

    Returns
    -------
    dict
        ``source``, ``units`` (declared), ``points`` (count), ``normals``
        and ``views`` (bools: whether the cloud has them), ``bounds_input_mm``
        and ``bounds_build_mm`` (each ``{"min": [x, y, z], "max": [x, y,
        z]}``), ``extent_mm`` (build frame
        [dx, dy, dz]), ``offset_mm``, ``units_guess`` (e.g. ``"probably
        metres"``), ``notes``, and ``spacing_mm`` / ``noise_mm`` from
        :mod:`thicklayer.core.stats` (None while it is not there).
    """
    pts = np.asarray(cloud.points, dtype=np.float64)
    inp = cloud.to_input_frame(pts) if len(pts) else pts

    def bounds(p):
        if not len(p):
            return {"min": None, "max": None}
        return {"min": p.min(axis=0).tolist(), "max": p.max(axis=0).tolist()}

    extent = np.ptp(pts, axis=0) if len(pts) else np.zeros(3)
    out: dict[str, Any] = {
        "source": cloud.source,
        "units": cloud.units,
        "points": int(len(pts)),
        "normals": cloud.normals is not None,
        "views": cloud.views is not None,
        "bounds_input_mm": bounds(inp),
        "bounds_build_mm": bounds(pts),
        "extent_mm": extent.tolist(),
        "offset_mm": np.asarray(cloud.offset, float).tolist(),
        "units_guess": _units_guess(float(extent.max()) if len(pts) else 0.0, cloud.units),
        "notes": list(cloud.notes),
        "spacing_mm": None,
        "noise_mm": None,
    }
    try:
        from .stats import point_spacing
        out["spacing_mm"] = float(point_spacing(pts))
    except ImportError:
        pass
    try:
        from .stats import noise_estimate
        out["noise_mm"] = float(noise_estimate(pts))
    except ImportError:
        pass
    return out


# ---------------------------------------------------------------------------
# frame, units, cleaning
# ---------------------------------------------------------------------------

def _finish(pts, nrm, scale, units, rotation, recenter, source, min_points, notes, outliers=True,
            views=None) -> Cloud:
    pts = np.asarray(pts, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        far = np.abs(np.where(np.isfinite(pts), pts, 0.0)) * scale > MAX_COORDINATE
    if far.any():
        raise InputError(f"{source}: {int(far.any(axis=1).sum()):,} points lie more than {MAX_COORDINATE:g} mm from "
                         f"the origin (up to {np.abs(pts[far]).max():.3g} {units}): no scan is that large",
                         hint="check the file's numbers (a corrupt export?) and its units")
    if scale != 1.0:
        pts = pts * scale
    checked = check_points(pts, source, min_points)
    notes = list(notes) + checked.notes
    p = checked.points
    keep = checked.index
    if outliers:
        stray = isolated_points(p)
        if stray.any() and (~stray).sum() >= min_points:
            notes.append(f"removed {int(stray.sum()):,} isolated point(s): mean distance to their 6 nearest "
                         f"neighbours over {OUTLIER_FACTOR:g}x the cloud's median")
            p, keep = p[~stray], keep[~stray]
    nrm = _unit_rows(nrm, keep, "normals", notes)
    views = _unit_rows(views, keep, "view directions", notes)
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre = 0.5 * (lo + hi)
    if recenter is True or (recenter == "auto" and float(np.linalg.norm(centre)) > RECENTER_DISTANCE):
        offset = centre
        p = p - offset
        notes.append("recentred: the origin moved to the bounding-box centre "
                     f"({', '.join(f'{v:.12g}' for v in offset)}) mm")
    else:
        offset = np.zeros(3)
    if not np.array_equal(rotation, np.eye(3)):  # directions turn with the points, unshifted
        p, nrm, views = (None if a is None else a @ rotation.T for a in (p, nrm, views))
    return Cloud(points=np.ascontiguousarray(p), rotation=rotation, offset=offset, normals=nrm, views=views,
                 source=source, units=canonical_unit(units, source), notes=notes)


def _unit_rows(vec, keep: np.ndarray, what: str, notes: list[str]) -> np.ndarray | None:
    """Rows ``keep`` of the per-point directions ``vec``, normalised; None (noted) if one is zero or not finite."""
    if vec is None:
        return None
    vec = np.asarray(vec, dtype=np.float64)[keep]
    length = np.linalg.norm(vec, axis=1)
    bad = int(np.count_nonzero(~(np.isfinite(length) & (length > 0))))
    if bad:
        notes.append(f"ignored the file's {what}: {bad:,} of them are zero or not finite")
        return None
    return vec / length[:, None]


def canonical_unit(units, source) -> str:
    u = str(units).strip().lower()
    u = _UNIT_ALIASES.get(u, u)
    if u not in UNIT_SCALE:
        raise InputError(f"{source}: unknown units {units!r}",
                         hint=f"use one of {', '.join(UNIT_SCALE)}")
    return u


def unit_scale(units, source) -> float:
    return UNIT_SCALE[canonical_unit(units, source)]


def flag_value(value, name: str, source: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(f"{source}: {name} must be True or False, got {_shown(value)}")
    return bool(value)


def recenter_mode(recenter, source):
    if isinstance(recenter, (bool, np.bool_)):
        return bool(recenter)
    if isinstance(recenter, str) and recenter.strip().lower() == "auto":
        return "auto"
    raise InputError(f"{source}: recenter must be 'auto', True or False, got {recenter!r}")


def _axis_vector(axis, source) -> np.ndarray:
    where = f"{source}: " if source else ""
    hint = "give 'x', 'y', 'z' (optionally with a sign, e.g. '-z'), or three numbers such as '0,1,0'"
    if isinstance(axis, str):
        s = axis.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        name = s.lstrip("+-").strip()
        if name in _XYZ:
            v = np.zeros(3)
            v[_XYZ.index(name)] = sign
            return v
        try:
            v = np.array([float(t) for t in s.replace(",", " ").replace(";", " ").split()])
        except ValueError:
            raise InputError(f"{where}unknown axis {axis!r}", hint=hint) from None
    else:
        try:
            v = np.asarray(axis, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"{where}unknown axis {axis!r}", hint=hint) from None
    if v.shape != (3,) or not np.all(np.isfinite(v)) or not np.any(v):
        raise InputError(f"{where}axis must be a non-zero finite 3-vector, got {axis!r}", hint=hint)
    v = v / np.abs(v).max()  # first: the norm of '1e-300,0,0' underflows, that of '1e200,1e200,0' overflows
    return v / np.linalg.norm(v)


def _shown(value) -> str:
    """``repr(value)`` on one line, clipped (for messages about a bad argument)."""
    return _clip(" ".join(repr(value).split()))


def _clip(text: str, n: int = 60) -> str:
    text = text.strip()
    return text if len(text) <= n else text[:n] + "..."


def _units_guess(extent_mm: float, declared: str) -> str:
    if extent_mm <= 0:
        return "unknown (no extent)"
    if extent_mm < 2.0:
        if declared != "m":
            return (f"probably metres: the part is only {extent_mm:.3g} mm across as declared "
                    f"({declared}); read it with units='m'")
        return f"unusually small: {extent_mm:.3g} mm across; check the units"
    if extent_mm > 2e4:
        if declared != "mm":
            return (f"probably millimetres: the part would be {extent_mm / 1000:.3g} m across as "
                    f"declared ({declared}); read it with units='mm'")
        return f"unusually large: {extent_mm / 1000:.3g} m across; check the units"
    return f"{declared} (as declared; the part is {extent_mm:.4g} mm across)"


# ---------------------------------------------------------------------------
# dispatch
# ---------------------------------------------------------------------------

def _read_any(path: Path, source: str, allow_conf: bool = True) -> _Raw:
    ext = path.suffix.lower()
    readers = {".ply": _read_ply, ".xyz": _read_xyz, ".txt": _read_xyz, ".csv": _read_xyz,
               ".asc": _read_xyz, ".pcd": _read_pcd, ".las": _read_las, ".laz": _read_las,
               ".e57": _read_e57}
    if allow_conf:
        readers[".conf"] = _read_conf
    if path.is_dir():
        raise InputError(f"{source}: is a folder, not a file", hint="name the scan file itself")
    if ext not in readers:
        what = f"unknown extension {ext!r}" if ext else "no file extension"
        raise InputError(f"{source}: {what}; cannot tell the format",
                         hint=f"supported: {SUPPORTED}")
    if not path.exists():
        raise InputError(f"{source}: no such file", hint="check the path")
    return _reading(readers[ext], path, source)


def _reading(reader, path: Path, source: str, *args):
    """``reader(path, source, *args)``, its failures as one-line InputErrors naming the file."""
    try:
        return reader(path, source, *args)
    except InputError:
        raise
    except MemoryError:
        raise InputError(f"{source}: not enough memory to read the file",
                         hint="subsample the scan first") from None
    except OSError as exc:
        raise InputError(f"{source}: cannot read the file ({exc.strerror or exc})",
                         hint="check the path and its permissions") from None
    except (ValueError, TypeError, IndexError, KeyError, struct.error, UnicodeError) as exc:
        raise malformed(source, f"cannot parse the file ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------------
# text rows (shared by PLY ASCII, PCD ASCII and XYZ)
# ---------------------------------------------------------------------------

_BOMS = ((b"\xef\xbb\xbf", "utf-8"), (b"\xff\xfe\x00\x00", "utf-32-le"), (b"\x00\x00\xfe\xff", "utf-32-be"),
         (b"\xff\xfe", "utf-16-le"), (b"\xfe\xff", "utf-16-be"))


def _text_bytes(data: bytes, source: str, binary: bool = False) -> bytes:
    """A file's bytes with a byte-order mark dropped and UTF-16/32 text re-encoded as UTF-8.

    ``binary`` files (PLY, PCD) may hold NUL bytes after their header; a text
    format's NUL byte is UTF-16 without a byte-order mark (every other byte
    NUL) or not text at all, which is refused with its line.
    """
    codec, start = None, 0
    for bom, name in _BOMS:
        if data.startswith(bom):
            codec, start = name, len(bom)
            break
    if codec is None and not binary and b"\x00" in data:
        head = data[:4096]
        if len(head) >= 4 and not any(head[1::2]) and all(head[0::2]):
            codec = "utf-16-le"
        elif len(head) >= 4 and not any(head[0::2]) and all(head[1::2]):
            codec = "utf-16-be"
        else:
            nul = data.index(b"\x00")
            raise malformed(source, "binary data (a NUL byte), not text", line=data.count(b"\n", 0, nul) + 1,
                            hint="check the file, or give it the extension of its real format")
    if codec is None or codec == "utf-8":
        return data[start:]
    try:
        return data[start:].decode(codec).encode("utf-8")
    except UnicodeDecodeError as exc:
        raise malformed(source, f"the file looks like {codec.upper()} text but cannot be decoded as such "
                                f"(byte {start + exc.start:,})",
                        hint="save it again as plain (ASCII or UTF-8) text") from None


def _text_block(body: bytes, skip: int, n: int, first_line: int, source: str, ncols: int,
                what: str = "vertex rows") -> np.ndarray:
    """Parse the ``n`` rows of ``ncols`` numbers that follow ``skip`` lines of ``body``.

    ``first_line`` is the file's line number of ``body``'s first line.
    """
    parts = body.split(b"\n", min(skip + n, body.count(b"\n") + 1))  # a header's count may be absurd
    rows = parts[skip:skip + n]
    if len(parts) <= skip + n:  # the file ends inside the block: trailing blank lines are its end
        got = len(rows)
        while got and not rows[got - 1].strip():
            got -= 1
        if got < n:
            raise truncated(source, n, got, what, line=first_line + skip + got)
    return _parse_rows(rows, first_line + skip, source, ncols)


def _parse_rows(rows: list[bytes], lines, source: str, ncols: int) -> np.ndarray:
    """(len(rows), ncols) float64 from text rows; ``lines`` is the first row's line number or one per row."""
    def line_of(i):
        return lines + i if isinstance(lines, int) else lines[i]

    counts = np.fromiter(map(len, map(bytes.split, rows)), dtype=np.int64, count=len(rows))
    wrong = np.flatnonzero(counts != ncols)
    if wrong.size:
        i = int(wrong[0])
        raise malformed(source, f"expected {ncols} numbers, found {counts[i]}", line=line_of(i))
    flat = None
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy < 2.3 warns on unparsed data
        try:
            flat = np.fromstring(b" ".join(rows), dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            flat = None
    if flat is None or flat.size != len(rows) * ncols:
        for i, row in enumerate(rows):
            for j, tok in enumerate(row.split()):
                try:
                    float(tok)
                except ValueError:
                    if _NUMBER_TOKENS[1].fullmatch(tok):
                        raise malformed(source, f"bad number {tok.decode('latin-1')!r} in column {j + 1}: a "
                                                "decimal comma", line=line_of(i),
                                        hint="write decimals with a point (replace every ',' by '.')") from None
                    raise malformed(source, f"bad number {_clip(tok.decode('latin-1'))!r} in column {j + 1}",
                                    line=line_of(i), hint=f"every column must hold numbers; if column {j + 1} is "
                                    "text (a name, a label), delete it or export x y z only") from None
        raise malformed(source, "numbers that cannot be read", line=line_of(0))
    return flat.reshape(len(rows), ncols)


# ---------------------------------------------------------------------------
# PLY
# ---------------------------------------------------------------------------

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


class _PlyElement(NamedTuple):
    name: str
    count: int
    props: list  # (name, type) for scalars, (name, count_type, item_type) for lists
    line: int

    @property
    def has_lists(self) -> bool:
        return any(len(p) == 3 for p in self.props)

    def dtype(self, endian: str) -> np.dtype:
        return np.dtype([(f"p{i}", endian + p[1]) for i, p in enumerate(self.props)])


def _read_ply(path: Path, source: str) -> _Raw:
    data = _ply_data(path, source)
    fmt, elements, body_start, n_header_lines, cyberware, vi, want, nrm_idx = _ply_layout(data, source)
    vert = elements[vi]
    if fmt == "ascii":
        body = data[body_start:]
        skip = sum(e.count for e in elements[:vi])
        if vert.has_lists:
            table = _ply_ascii_lists(body, skip, vert, n_header_lines + 1, source)
        else:
            table = _text_block(body, skip, vert.count, n_header_lines + 1, source, len(vert.props))
        cols = [table[:, i] for i in range(table.shape[1])]
        _ply_ascii_extra(body, elements, vi, source)
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        pos = body_start
        for e in elements[:vi]:
            pos = _ply_binary_skip(data, pos, e, endian, source)
        cols = _ply_binary_vertices(data, pos, vert, endian, source)
        _ply_binary_extra(data, pos, elements, vi, endian, source)
    release = None if fmt == "ascii" or vert.has_lists else _mapped_release(data, pos, vert.dtype(endian).itemsize)
    pts = _float64_columns([cols[i] for i in want], release)
    nrm = None if nrm_idx is None else _float64_columns([cols[i] for i in nrm_idx], release)
    views = None
    if _ply_seen_along_z(elements, cyberware):
        views = np.broadcast_to(np.array([0.0, 0.0, 1.0]), pts.shape)
    return _Raw(pts, nrm, [], views)


def _ply_seen_along_z(elements: list, cyberware: bool) -> bool:
    """A Cyberware/Stanford range image: every point seen along the scan's +z."""
    return cyberware or any(e.name == "range_grid" for e in elements)


def _ply_layout(data, source: str):
    """A PLY file's header, checked: ``(fmt, elements, body_start, header_lines, cyberware, vi, want,
    nrm_idx)`` with ``vi`` the vertex element's index and ``want`` / ``nrm_idx`` its x y z / normal
    properties' positions."""
    fmt, elements, body_start, n_header_lines, cyberware = _ply_header(data, source)
    vi = next((i for i, e in enumerate(elements) if e.name in ("vertex", "vertices")), None)
    if vi is None:
        raise malformed(source, "the PLY header has no 'element vertex'", line=None,
                        hint="the file holds no points; export the scan's vertices")
    vert = elements[vi]
    names = [p[0] for p in vert.props]
    missing = [c for c in _XYZ if c not in names]
    if missing:
        raise malformed(source, f"the vertex element has no {'/'.join(missing)} property",
                        line=vert.line, hint="the vertices need x, y and z")
    want = [names.index(c) for c in _XYZ]
    nrm_idx = next(([names.index(c) for c in trip] for trip in _NORMAL_NAMES
                    if all(c in names for c in trip)), None)
    for i in want + (nrm_idx or []):
        if len(vert.props[i]) == 3:
            raise malformed(source, f"vertex property {vert.props[i][0]!r} is a list", line=vert.line)
        if names.count(names[i]) > 1:
            raise malformed(source, f"the vertex element has {names.count(names[i])} properties named "
                                    f"{names[i]!r}: which one is the coordinate is not known", line=vert.line,
                            hint="give each vertex property its own name in the header, then read it again")
    _ply_check_counts(elements[:vi + 1], len(data) - body_start, fmt, source)
    return fmt, elements, body_start, n_header_lines, cyberware, vi, want, nrm_idx


def _ply_check_counts(elements: list, size: int, fmt: str, source: str) -> None:
    """Refuse list elements whose count the ``size`` bytes after the header cannot hold, before the
    readers allocate a row per item (a flipped digit can announce 10^12 items).

    An item takes at least its fixed-size fields and list counts in binary, at
    least a character and a separator per property in ASCII. Elements without
    lists need no check here: their readers measure the data first.
    """
    need = 0
    for e in elements:
        least = max(1, 2 * len(e.props)) if fmt == "ascii" else sum(np.dtype(p[1]).itemsize for p in e.props)
        need += e.count * least
        if e.has_lists and need > size:
            raise malformed(source, f"the file is truncated inside element {e.name!r}: the header announces "
                                    f"{e.count:,} items, more than the {size:,} bytes after the header can hold",
                            line=e.line, hint="the download or export was probably cut short, or the header is "
                                              "wrong; export the scan again")


def _ply_extra_hint(elements: list, vi: int, extra: int, unit: str) -> str:
    vert = elements[vi]
    if all(e.count == 0 for e in elements[vi + 1:]):
        return (f"if they are vertices, set 'element vertex {vert.count + extra}' on line {vert.line}; "
                f"otherwise cut the file after the {vert.count:,} {unit} its header announces")
    return "the header's element counts do not match the data; export the scan again"


def _ply_ascii_extra(body: bytes, elements: list, vi: int, source: str) -> None:
    """Refuse an ASCII PLY with more rows than its header's elements (the data and the counts disagree)."""
    total = sum(e.count for e in elements)
    if body.rstrip().count(b"\n") < total:  # cheap test first: no room for an extra row
        return
    rest = body.split(b"\n", total)
    extra = sum(1 for row in rest[total].split(b"\n") if row.strip()) if len(rest) > total else 0
    if extra:
        counts = ", ".join(f"{e.name} {e.count:,}" for e in elements)
        raise malformed(source, f"the file holds {extra:,} more rows than its header announces ({counts})",
                        line=elements[vi].line, hint=_ply_extra_hint(elements, vi, extra, "rows"))


def _ply_binary_extra(data: bytes, pos: int, elements: list, vi: int, endian: str, source: str) -> None:
    """Refuse a binary PLY with at least a vertex's worth of data past its elements.

    Checked when every element after the vertices is of fixed size (the end is
    known without walking variable-length lists); trailing white space or NUL
    padding is allowed.
    """
    later = elements[vi + 1:]
    if elements[vi].has_lists or any(e.has_lists and e.count for e in later):
        return
    stride = elements[vi].dtype(endian).itemsize
    end = pos + sum(e.count * e.dtype(endian).itemsize for e in elements[vi:])
    trailing = len(data) - end
    if stride and trailing >= stride and data[end:].strip(b" \t\r\n\x00"):
        raise malformed(source, f"the file holds {trailing:,} bytes after the elements its header announces "
                                f"(room for {trailing // stride:,} more vertices)", line=elements[vi].line,
                        hint=_ply_extra_hint(elements, vi, trailing // stride, "vertices"))


#: Rows converted at a time by :func:`_float64_columns`.
_CHUNK_ROWS = 1 << 20


def _float64_columns(cols: list, release=None) -> np.ndarray:
    """(n, len(cols)) float64 from binary columns; a signalling NaN (a corrupt float) casts to NaN quietly,
    and the cleaning drops its row.

    Filled in chunks of rows; ``release(a, b)``, if given, is called after rows
    ``a..b`` are converted (see :func:`_mapped_release`).
    """
    n = len(cols[0]) if cols else 0
    out = np.empty((n, len(cols)))
    with np.errstate(invalid="ignore"):
        for a in range(0, n, _CHUNK_ROWS):
            b = min(n, a + _CHUNK_ROWS)
            for j, c in enumerate(cols):
                out[a:b, j] = c[a:b]
            if release is not None:
                release(a, b)
    return out


def _ply_data(path: Path, source: str):
    """A PLY file's bytes: memory-mapped, so that binary vertices are converted from the file's pages
    without a copy of the file; read whole (and re-encoded as UTF-8) if it starts with a byte-order mark."""
    with open(path, "rb") as f:
        head = f.read(4)
        if os.fstat(f.fileno()).st_size and not any(head.startswith(bom) for bom, _ in _BOMS):
            return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    return _text_bytes(path.read_bytes(), source, binary=True)


def _mapped_release(data, start: int, stride: int):
    """``release(a, b)`` for :func:`_float64_columns`: gives the pages of rows ``a..b`` of a memory-mapped
    element (``stride`` bytes a row from byte ``start``) back to the page cache, so that a large file is
    never resident as a whole. None if ``data`` is not a memory map."""
    if not isinstance(data, mmap.mmap) or not hasattr(mmap, "MADV_DONTNEED") or not stride:
        return None
    page = mmap.PAGESIZE

    def release(a: int, b: int) -> None:
        lo = (start + a * stride) // page * page
        hi = min(len(data), (start + b * stride + page - 1) // page * page)
        if hi > lo:
            data.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
    return release


def _ply_header(data: bytes, source: str):
    if data[:3] != b"ply":
        raise malformed(source, "not a PLY file (it does not start with 'ply')",
                        hint="check the file, or give it the extension of its real format")
    found = re.search(rb"\nend_header[ \t]*(\r\n|\n|\r)?", data)
    if found is None:
        raise malformed(source, "the PLY header has no 'end_header' line")
    end, body_start = found.start() + 1, found.end()
    lines = data[:end].decode("latin-1").splitlines()
    fmt, cyberware = None, False
    elements: list[_PlyElement] = []
    for no, line in enumerate(lines, start=1):
        tok = line.split()
        if tok[:3] == ["obj_info", "is_cyberware_data", "1"]:
            cyberware = True
        if not tok or tok[0] in ("ply", "comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
            if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise malformed(source, f"unknown PLY format {fmt!r}", line=no)
        elif tok[0] == "element" and len(tok) == 3:
            try:
                count = int(tok[2])
            except ValueError:
                raise malformed(source, f"bad element count {tok[2]!r}", line=no) from None
            if count < 0:
                raise malformed(source, f"negative element count {count}", line=no)
            elements.append(_PlyElement(tok[1], count, [], no))
        elif tok[0] == "property" and elements:
            if len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]]))
            elif len(tok) == 5 and tok[1] == "list" and tok[2] in _PLY_TYPES and tok[3] in _PLY_TYPES:
                elements[-1].props.append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            else:
                raise malformed(source, f"cannot read PLY property line {_clip(line)!r}", line=no)
        else:
            raise malformed(source, f"cannot read PLY header line {_clip(line)!r}", line=no)
    if fmt is None:
        raise malformed(source, "the PLY header has no 'format' line")
    return fmt, elements, body_start, len(lines) + 1, cyberware


def _ply_ascii_lists(body: bytes, skip: int, vert: _PlyElement, first_line: int, source: str) -> np.ndarray:
    """Slow path: ASCII vertex rows that hold list properties; returns the scalar columns in place."""
    parts = body.split(b"\n", skip + vert.count)
    rows = parts[skip:skip + vert.count]
    out = np.full((vert.count, len(vert.props)), np.nan)
    for i, row in enumerate(rows):
        tok = row.split()
        if not tok:
            raise truncated(source, vert.count, i, "vertex rows", line=first_line + skip + i)
        k = 0
        try:
            for j, p in enumerate(vert.props):
                if len(p) == 3:
                    k += 1 + int(tok[k])
                else:
                    out[i, j] = float(tok[k])
                    k += 1
        except (ValueError, IndexError):
            raise malformed(source, "bad vertex row", line=first_line + skip + i) from None
    if len(rows) < vert.count:
        raise truncated(source, vert.count, len(rows), "vertex rows", line=first_line + skip + len(rows))
    return out


def _ply_binary_skip(data: bytes, pos: int, e: _PlyElement, endian: str, source: str) -> int:
    """Byte position after binary element ``e`` starting at ``pos``."""
    if not e.has_lists:
        end = pos + e.count * e.dtype(endian).itemsize
    else:
        end = _ply_walk_lists(data, pos, e, endian, source)[1]
    if end > len(data):
        raise malformed(source, f"the file is truncated inside element {e.name!r} "
                                f"({e.count:,} items announced)", hint="export the scan again")
    return end


def _ply_walk_lists(data: bytes, pos: int, e: _PlyElement, endian: str, source: str):
    """Walk an element with list properties; returns (scalar columns, end position)."""
    # Fast path: every list as long as the first item's (triangles, fixed-size lists).
    fields, p0 = [], pos
    try:
        for i, p in enumerate(e.props):
            if len(p) == 2:
                fields.append((f"p{i}", endian + p[1]))
                p0 += np.dtype(p[1]).itemsize
            else:
                ct = np.dtype(endian + p[1])
                c = int(np.frombuffer(data, ct, count=1, offset=p0)[0])
                fields.append((f"c{i}", ct))
                fields.append((f"p{i}", endian + p[2], (c,)))
                p0 += ct.itemsize + c * np.dtype(p[2]).itemsize
    except ValueError:
        raise malformed(source, f"the file is truncated inside element {e.name!r}") from None
    dt = np.dtype(fields)
    if e.count == 0:
        return [], pos
    if pos + e.count * dt.itemsize <= len(data):
        arr = np.frombuffer(data, dt, count=e.count, offset=pos)
        counts = [arr[f"c{i}"] for i, p in enumerate(e.props) if len(p) == 3]
        firsts = [int(c[0]) for c in counts]
        if all(np.all(c == f) for c, f in zip(counts, firsts)):
            cols = [arr[f"p{i}"] if len(p) == 2 else None for i, p in enumerate(e.props)]
            return cols, pos + e.count * dt.itemsize
    # General path: item by item.
    cols = [np.empty(e.count) if len(p) == 2 else None for p in e.props]
    fmt = {k: struct.Struct(endian + np.dtype(k).char) for k in set(_PLY_TYPES.values())}
    try:
        for n in range(e.count):
            for i, p in enumerate(e.props):
                if len(p) == 2:
                    cols[i][n] = fmt[p[1]].unpack_from(data, pos)[0]
                    pos += fmt[p[1]].size
                else:
                    c = fmt[p[1]].unpack_from(data, pos)[0]
                    pos += fmt[p[1]].size + int(c) * fmt[p[2]].size
    except struct.error:
        raise malformed(source, f"the file is truncated inside element {e.name!r}: "
                                f"{n:,} of {e.count:,} items are there", hint="export the scan again") from None
    return cols, pos


def _ply_binary_vertices(data: bytes, pos: int, vert: _PlyElement, endian: str, source: str) -> list:
    if vert.has_lists:
        cols, end = _ply_walk_lists(data, pos, vert, endian, source)
        if end > len(data):
            raise truncated(source, vert.count, 0, "vertices")
        return cols
    dt = vert.dtype(endian)
    avail = (len(data) - pos) // dt.itemsize if dt.itemsize else 0
    if avail < vert.count:
        raise truncated(source, vert.count, max(avail, 0), "vertices")
    arr = np.frombuffer(data, dt, count=vert.count, offset=pos)
    return [arr[f"p{i}"] for i in range(len(vert.props))]


# ---------------------------------------------------------------------------
# XYZ / CSV / TXT
# ---------------------------------------------------------------------------

_EXP = rb"(?:[eE][+-]?\d+)?"
#: A number as text: with a decimal point, with a decimal comma, with thousands separators.
_NUMBER_TOKENS = (re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)" + _EXP), re.compile(rb"[+-]?\d*,\d+" + _EXP),
                  re.compile(rb"[+-]?\d{1,3}(?:,\d{3})+(?:\.\d*)?" + _EXP))


def _refuse_commas_in_numbers(row: bytes, line: int, source: str) -> None:
    """Refuse a row of space-separated numbers with commas inside them (``9,44 -9,91 48,08``).

    Split at its commas such a row would be twice as many columns of wrong
    numbers; decimal commas and thousands separators cannot be told apart
    (``1,234``), so the file is refused with what to change. A comma-separated
    row (``1.5, 2.5, 3.5``, ``1.5,2.5,3.5``) does not match.
    """
    tok = row.split()
    if len(tok) < 2 or not any(b"," in t for t in tok):
        return
    if not all(any(p.fullmatch(t) for p in _NUMBER_TOKENS) for t in tok):
        return
    example = next(t for t in tok if b"," in t).decode("latin-1")
    what = "thousands separators" if any(b"," in t and b"." in t for t in tok) else "decimal commas"
    raise malformed(source, f"space-separated numbers with commas inside them ({example!r}): {what} are not "
                            "read, and splitting at the commas would make wrong columns", line=line,
                    hint="write decimals with a point (replace every ',' by '.', and drop thousands separators); "
                         "or, to keep decimal commas, separate the columns with ';'")


def _read_xyz(path: Path, source: str) -> _Raw:
    data = _text_bytes(path.read_bytes(), source)
    numbered = _xyz_rows(data, 1)
    if not numbered:
        raise InputError(f"{source}: no data rows", hint="the file is empty or holds only comments")
    numbered, split, ncols, xyz, nrm_cols, _ = _xyz_layout(numbered, source)
    linenos = [no for no, _ in numbered]
    rows = [split(line) for _, line in numbered]
    table = _parse_rows(rows, linenos, source, ncols)
    notes: list[str] = []
    if nrm_cols is None and ncols >= 6:
        nrm_cols = _xyz_guess_normals(table, notes)
    pts = table[:, xyz]
    nrm = table[:, nrm_cols] if nrm_cols else None
    return _Raw(pts, nrm, notes)


def _xyz_rows(data: bytes, first_line: int) -> list[tuple[int, bytes]]:
    """(line number, text) of the non-blank lines of ``data``, ``#`` comments cut off."""
    has_comments = b"#" in data
    numbered = []
    for no, line in enumerate(data.split(b"\n"), start=first_line):
        if has_comments:
            line = line.split(b"#", 1)[0]
        if line.strip():
            numbered.append((no, line))
    return numbered


def _xyz_layout(numbered: list, source: str):
    """From an XYZ file's first non-blank lines: ``(data rows, split, ncols, xyz, nrm_cols, header_line)``;
    ``split(line)`` makes a row's numbers space-separated; ``nrm_cols`` the normals' columns a header
    names, ``[]`` when a header names the columns but no normals, None when there is no such header
    (the numbers tell); ``header_line`` the header's line number, or None."""
    header, header_line = None, None
    head_tok = re.split(rb"[,;\s]+", numbered[0][1].strip())
    try:
        [float(t) for t in head_tok]
    except ValueError:
        header = [t.decode("latin-1").strip("\"'/ ").lower() for t in head_tok]
        header_line = numbered[0][0]
        numbered = numbered[1:]
        if not numbered:
            raise InputError(f"{source}: a header line but no data rows", hint="the file holds no points") from None
    first = numbered[0][1]  # the delimiter is the first data row's
    delim = b";" if b";" in first else b"," if b"," in first else None
    decimal_comma = delim == b";" and b"," in first and b"." not in first
    if delim == b",":
        _refuse_commas_in_numbers(first, numbered[0][0], source)
    split = _XyzSplit(delim, decimal_comma)
    ncols = len(split(first).split())
    if ncols < 3:
        raise malformed(source, f"only {ncols} column(s); need x, y, z", line=numbered[0][0],
                        hint="one point a line: x y z [nx ny nz ...]")
    xyz, nrm_cols = [0, 1, 2], None
    if header is not None and len(header) == ncols and all(c in header for c in _XYZ):
        xyz = [header.index(c) for c in _XYZ]
        nrm_cols = next(([header.index(c) for c in trip] for trip in _NORMAL_NAMES
                         if all(c in header for c in trip)), None)
        if nrm_cols is None:
            nrm_cols = []  # the header says: no normals (no guess from the numbers)
    return numbered, split, ncols, xyz, nrm_cols, header_line


class _XyzSplit(NamedTuple):
    """An XYZ row's numbers separated by spaces (decimal commas made points). Picklable."""

    delim: bytes | None
    decimal_comma: bool

    def __call__(self, line: bytes) -> bytes:
        if self.decimal_comma:
            line = line.replace(b",", b".")
        return line.replace(self.delim, b" ") if self.delim else line


def _xyz_guess_normals(table: np.ndarray, notes: list[str]) -> list[int] | None:
    """Columns 4-6 as normals when they are unit vectors (the median row's length within 1e-3 of 1)."""
    length = np.linalg.norm(table[:, 3:6], axis=1)
    if np.median(np.abs(length - 1.0)) < 1e-3:
        return [3, 4, 5]
    notes.append("columns 4-6 are not unit vectors: read as extra data, not normals")
    return None


# ---------------------------------------------------------------------------
# PCD
# ---------------------------------------------------------------------------

def _read_pcd(path: Path, source: str) -> _Raw:
    data = _text_bytes(path.read_bytes(), source, binary=True)
    names, dtypes, counts, column, npts, mode, pos, no, head, head_line = _pcd_layout(data, source)
    if mode == "ascii":
        table = _text_block(data[pos:], 0, npts, no + 1, source, int(column[-1]), what="points")
        cols = [table[:, column[i]] for i in range(len(names))]
    elif mode == "binary":
        dt = np.dtype([(f"f{i}", d, (c,)) for i, (d, c) in enumerate(zip(dtypes, counts))])
        avail = (len(data) - pos) // dt.itemsize
        if avail < npts:
            raise truncated(source, npts, avail, "points")
        arr = np.frombuffer(data, dt, count=npts, offset=pos)
        cols = [arr[f"f{i}"][:, 0] for i in range(len(names))]
    elif mode == "binary_compressed":
        cols = _pcd_decompress(data, pos, npts, dtypes, counts, source)
    else:
        raise malformed(source, f"unknown PCD DATA mode {mode!r}", line=no,
                        hint="PCD data must be ascii, binary or binary_compressed")
    pts = _float64_columns([cols[names.index(c)] for c in _XYZ])
    nrm = None
    for trip in _NORMAL_NAMES:
        if all(c in names for c in trip):
            nrm = _float64_columns([cols[names.index(c)] for c in trip])
            break
    notes: list[str] = []
    sensor = _pcd_viewpoint(head.get("VIEWPOINT"), head_line.get("VIEWPOINT"), notes)
    return _Raw(pts, nrm, notes, None if sensor is None else sensor - pts)


def _pcd_layout(data, source: str):
    """A PCD file's header, checked: ``(names, dtypes, counts, column, npts, mode, pos, no, head,
    head_line)``; ``pos`` the data's first byte, ``no`` the DATA line's number."""
    head: dict[str, list[str]] = {}
    head_line: dict[str, int] = {}
    pos, no = 0, 0
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise malformed(source, "the PCD header has no DATA line")
        line = data[pos:nl].split(b"#", 1)[0].decode("latin-1").strip()
        pos, no = nl + 1, no + 1
        if not line:
            continue
        key, *vals = line.split()
        head[key.upper()] = vals
        head_line[key.upper()] = no
        if key.upper() == "DATA":
            break
    try:
        fields = head["FIELDS"]
        sizes = [int(v) for v in head["SIZE"]]
        types = [t.upper() for t in head["TYPE"]]
        counts = [int(v) for v in head.get("COUNT", ["1"] * len(fields))]
        npts = int(head["POINTS"][0]) if "POINTS" in head else int(head["WIDTH"][0]) * int(head.get("HEIGHT", ["1"])[0])
        mode = head["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise malformed(source, f"the PCD header is incomplete or bad ({type(exc).__name__}: {exc})") from None
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise malformed(source, "the PCD header's FIELDS, SIZE, TYPE and COUNT differ in length")
    if any(s not in ((2, 4, 8) if t == "F" else (1, 2, 4, 8) if t in ("I", "U") else ()) for t, s in zip(types, sizes)):
        raise malformed(source, f"unsupported PCD field types {head['TYPE']} / sizes {head['SIZE']}",
                        line=head_line.get("TYPE"), hint="PCD fields are F (float, 4 or 8 bytes), I or U (integer, "
                                                         "1, 2, 4 or 8 bytes)")
    if npts < 0 or any(c < 1 for c in counts):
        raise malformed(source, f"the PCD header gives {npts:,} points and field counts {counts}: they must be "
                                "0 or more and 1 or more", hint="export the scan again")
    if sum(s * c for s, c in zip(sizes, counts)) > len(data):
        raise malformed(source, f"the PCD header's field counts {_clip(' '.join(head['COUNT']))} make one point "
                                f"larger than the whole file", line=head_line.get("COUNT"), hint="export the scan again")
    names = [f.lower() for f in fields]
    missing = [c for c in _XYZ if c not in names]
    if missing:
        raise malformed(source, f"the PCD file has no {'/'.join(missing)} field", hint="the points need x, y and z")
    dtypes = [np.dtype(f"<{t.lower()}{s}") for t, s in zip(types, sizes)]
    column = np.concatenate([[0], np.cumsum(counts)])  # first column of each field
    return names, dtypes, counts, column, npts, mode, pos, no, head, head_line


#: PCL writes this VIEWPOINT (sensor at the origin, no rotation) when it does not know the sensor's pose.
_PCD_DEFAULT_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _pcd_viewpoint(vals: list[str] | None, line: int | None, notes: list[str]) -> np.ndarray | None:
    """Sensor origin ``(tx, ty, tz)`` of a PCD ``VIEWPOINT tx ty tz qw qx qy qz``.

    None when the line is absent or PCL's default; also when it is not 7
    finite numbers, with a note (the points are still good).
    """
    if vals is None:
        return None
    try:
        vp = tuple(float(v) for v in vals)
    except ValueError:
        vp = ()
    if len(vp) != 7 or not all(math.isfinite(v) for v in vp):
        notes.append(f"ignored the VIEWPOINT on line {line} ({_clip(' '.join(vals))!r}): "
                     "it should be 7 numbers, tx ty tz qw qx qy qz")
        return None
    return None if vp == _PCD_DEFAULT_VIEWPOINT else np.array(vp[:3])


def _pcd_decompress(data: bytes, pos: int, npts: int, dtypes, counts, source: str) -> list:
    try:
        import lzf
    except ImportError:
        raise InputError(f"{source}: binary_compressed PCD needs the python-lzf package",
                         hint="pip install python-lzf") from None
    if len(data) < pos + 8:
        raise malformed(source, "the file is truncated: no compressed data after the header")
    csize, usize = struct.unpack_from("<II", data, pos)
    need = sum(npts * d.itemsize * c for d, c in zip(dtypes, counts))
    if usize != need:
        raise malformed(source, f"the compressed data should unpack to {need:,} bytes for {npts:,} points, "
                                f"the file says {usize:,}")
    chunk = data[pos + 8:pos + 8 + csize]
    if len(chunk) < csize:
        raise malformed(source, f"the file is truncated: {len(chunk):,} of {csize:,} compressed bytes are there",
                        hint="export the scan again")
    try:
        raw = lzf.decompress(chunk, usize) if usize else b""
    except ValueError:
        raw = None
    if raw is None or len(raw) != usize:
        raise malformed(source, "the LZF-compressed data is corrupt", hint="export the scan again")
    cols, off = [], 0
    for d, c in zip(dtypes, counts):  # field by field (structure of arrays)
        cols.append(np.frombuffer(raw, d, count=npts * c, offset=off).reshape(npts, c)[:, 0])
        off += npts * c * d.itemsize
    return cols


# ---------------------------------------------------------------------------
# LAS / LAZ
# ---------------------------------------------------------------------------

def _read_las(path: Path, source: str) -> _Raw:
    try:
        import laspy
    except ImportError:
        raise InputError(f"{source}: reading LAS/LAZ needs the laspy package",
                         hint="pip install 'laspy[lazrs]'") from None
    size = path.stat().st_size
    with open(path, "rb") as f:
        _check_las_header(f.read(_LAS_HEADER_14), size, source)
    said = _LogRecords()  # laspy logs what it could not read (to stderr, by default): keep it off the terminal
    logger = logging.getLogger("laspy")
    logger.addHandler(said)
    try:
        las = laspy.read(str(path))
    except Exception as exc:  # laspy raises its own and assorted errors: wrap them all
        msg = " ".join(str(exc).split()) or type(exc).__name__
        hint = ("LAZ needs a decompressor: pip install 'laspy[lazrs]'"
                if "laz" in msg.lower() and "backend" in msg.lower() else "export the scan again")
        raise malformed(source, f"laspy cannot read it ({msg})", hint=hint) from None
    finally:
        logger.removeHandler(said)
    if len(las.points) != las.header.point_count:
        raise truncated(source, int(las.header.point_count), len(las.points), "points")
    pts = np.column_stack([np.asarray(las.x, dtype=np.float64), np.asarray(las.y, dtype=np.float64),
                           np.asarray(las.z, dtype=np.float64)])
    return _Raw(pts, None, [])


class _LogRecords(logging.Handler):
    """Collects log records (so that a library's log lines do not reach the terminal)."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


#: Bytes of the LAS 1.0-1.3 and of the LAS 1.4 public header block.
_LAS_HEADER, _LAS_HEADER_14 = 227, 375
#: Smallest point record of each LAS point data format, bytes.
_LAS_RECORD = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}
#: A LAZ file's points take at least 1/_LAZ_RATIO of their uncompressed size (a bound, not a measure).
_LAZ_RATIO = 1000


def _check_las_header(head: bytes, size: int, source: str) -> bool:
    """Refuse a LAS/LAZ public header that cannot describe the file of ``size`` bytes, before laspy reads it.

    ``head`` is the file's first bytes. Checked: the signature, the header and
    VLR sizes against the offset to the points, the point format and record
    length, finite non-zero scale factors and finite offsets, and a point
    count the file can hold (a flipped byte otherwise makes laspy allocate or
    loop for ever). Returns whether the points are compressed (LAZ).
    """
    if len(head) < _LAS_HEADER or not head.startswith(b"LASF"):
        raise malformed(source, "not a LAS file (it does not start with 'LASF' and a 227-byte header)",
                        hint="check the file, or give it the extension of its real format")
    major, minor = head[24], head[25]
    header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
    fmt_id, record = struct.unpack_from("<BH", head, 104)
    legacy_count = struct.unpack_from("<I", head, 107)[0]
    fmt, compressed = fmt_id & 0x3F, bool(fmt_id & 0xC0)
    bad = None
    if major != 1 or minor > 4:
        bad = f"LAS version {major}.{minor} is not 1.0-1.4"
    elif not _LAS_HEADER <= header_size <= offset <= size:
        bad = f"its header size ({header_size:,}) and offset to the points ({offset:,}) do not fit a {size:,}-byte file"
    elif n_vlrs * 54 > offset - header_size:
        bad = f"{n_vlrs:,} variable-length records cannot fit in the {offset - header_size:,} bytes before the points"
    elif fmt not in _LAS_RECORD or record < _LAS_RECORD[fmt]:
        bad = f"point format {fmt} with {record}-byte records is not a LAS point format"
    if bad:
        raise malformed(source, f"the LAS header is broken: {bad}", hint="export the scan again")
    scales, offsets = struct.unpack_from("<3d", head, 131), struct.unpack_from("<3d", head, 155)
    for name, values in (("scale factor", scales), ("offset", offsets)):
        for axis, v in zip(_XYZ, values):
            if not math.isfinite(v) or (name == "scale factor" and v == 0.0):
                raise malformed(source, f"the LAS header's {axis} {name} is {v:g}: the coordinates cannot be "
                                        "recovered from it", hint="export the scan again with a usable "
                                        "scale (e.g. 0.001)")
    count = legacy_count
    if minor >= 4 and header_size >= _LAS_HEADER_14 and len(head) >= _LAS_HEADER_14:
        count = max(count, struct.unpack_from("<Q", head, 247)[0])
        evlr_start, n_evlrs = struct.unpack_from("<QI", head, 235)
        if n_evlrs and (evlr_start > size or n_evlrs * 60 > size - evlr_start):
            raise malformed(source, f"the LAS header is broken: {n_evlrs:,} extended records cannot fit after "
                                    f"byte {evlr_start:,} of a {size:,}-byte file", hint="export the scan again")
    room = (size - offset) // record * (_LAZ_RATIO if compressed else 1)
    if count > room:
        if compressed:
            raise malformed(source, f"the file is truncated or its header is wrong: {count:,} points cannot be "
                                    f"held in {size - offset:,} compressed bytes", hint="export the scan again")
        raise truncated(source, count, room, "points")
    return compressed


# ---------------------------------------------------------------------------
# E57
# ---------------------------------------------------------------------------

#: An E57 file's binary header: signature, version (2 x uint32), physical length, XML offset and length,
#: page size (4 x uint64), little endian.
_E57_HEADER = struct.Struct("<8sIIQQQQ")
_E57_CARTESIAN = ("cartesianX", "cartesianY", "cartesianZ")
_E57_SPHERICAL = ("sphericalRange", "sphericalAzimuth", "sphericalElevation")


def _read_e57(path: Path, source: str) -> _Raw:
    e57 = _open_e57(path, source)
    pts, views, counts = [], [], []
    try:
        count = _e57_count(e57, source)
        for i in range(count):
            world, view, n = _e57_world(e57, i, source)
            pts.append(world)
            views.append(view)
            counts.append(n)
    finally:
        e57.close()
    merged = np.concatenate(pts)
    return _Raw(merged, None, e57_notes(path.name, counts, [len(p) for p in pts]), np.concatenate(views))


def e57_notes(name: str, counts: list[int], kept: list[int]) -> list[str]:
    """What reading an E57 whole notes, from its scans' point counts and the points read of each (the
    others the file marks invalid): the same from the whole file or scan by scan (:func:`chunk_notes`)."""
    notes = [f"merged {len(counts)} scan(s) ({sum(kept):,} points) from {name}"]
    dropped = sum(counts) - sum(kept)
    if dropped:
        notes.append(f"dropped {dropped:,} point(s) that the E57 marks invalid")
    return notes


def _e57_world(e57, i: int, source: str) -> tuple[np.ndarray, np.ndarray, int]:
    """Scan ``i`` of an open E57 in the file's frame: (points, view directions from the scan's origin,
    the scan's point count with those marked invalid)."""
    local, rot, t, n_invalid, label = _e57_scan(e57, i, source)
    world = local @ rot.T  # from the scan's origin t to the point, before the shift
    return world + t, world, len(local) + n_invalid


def _e57_count(e57, source: str) -> int:
    count = e57.scan_count
    if not count:
        raise InputError(f"{source}: the E57 file holds no scans", hint="export the scan again with its points")
    return count


def _open_e57(path: Path, source: str):
    """An open ``pye57.E57`` of ``path``, its header checked (signature, length) first."""
    try:
        import pye57
    except ImportError:
        raise InputError(f"{source}: reading E57 needs the pye57 package", hint="pip install pye57") from None
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(_E57_HEADER.size)
    if not head.startswith(b"ASTM-E57"):
        raise malformed(source, "not an E57 file (it does not start with the 'ASTM-E57' signature)",
                        hint="check the file, or give it the extension of its real format")
    if len(head) < _E57_HEADER.size:
        raise malformed(source, f"the file ends inside its {_E57_HEADER.size}-byte E57 header ({size:,} bytes)",
                        hint="the file is truncated: copy or export it again")
    length = _E57_HEADER.unpack(head)[3]
    if length > size:
        raise malformed(source, f"truncated: the E57 header announces {length:,} bytes, the file has {size:,}",
                        hint="the file is truncated: copy or export it again")
    try:
        return pye57.E57(str(path))
    except MemoryError:
        raise
    except Exception as exc:  # libE57 raises its own exceptions: wrap them all
        raise malformed(source, f"pye57 cannot read it ({_e57_message(exc)})", hint="export the scan again") from None


def _plan_e57(path: Path, source: str, chunk_rows: int) -> tuple[list[Chunk], list[str]]:
    """One piece per scan (libE57 reads a scan's compressed points from its start only: a scan is not
    split), ``info``: (scan index, its point count with the invalid ones)."""
    e57 = _open_e57(path, source)
    try:
        count = _e57_count(e57, source)
        heads = []
        for i in range(count):
            try:
                heads.append(int(e57.get_header(i).point_count))
            except Exception:  # read it as the whole-file reader does, for its message
                _e57_scan(e57, i, source)
                raise
    finally:
        e57.close()
    return [Chunk(source, str(path), "e57", -1, n, 0, -1, 1, (i, n)) for i, n in enumerate(heads)], []


def _read_e57_piece(path: Path, source: str, chunk: Chunk) -> _Raw:
    e57 = _open_e57(path, source)
    try:
        world, view, _ = _e57_world(e57, chunk.info[0], source)
    finally:
        e57.close()
    return _Raw(world, None, [], view)


def chunk_notes(chunks: list[Chunk], rows: list[int]) -> list[str]:
    """The notes reading the file whole gives that only its pieces together tell, from the points each
    piece gave (``rows``): an E57's scans merged and its invalid points dropped."""
    scans = [(c.info[1], r) for c, r in zip(chunks, rows) if c.kind == "e57"]
    if not scans:
        return []
    return e57_notes(Path(chunks[0].path).name, [n for n, _ in scans], [r for _, r in scans])


def _e57_message(exc: BaseException) -> str:
    """libE57's first sentence (its messages go on with a debug dump)."""
    return " ".join(str(exc).split("****", 1)[0].split())[:200] or type(exc).__name__


def _e57_scan(e57, i: int, source: str):
    """Scan ``i`` of an open E57: local points (n, 3), pose rotation (3, 3) and translation, invalid count, label."""
    label = f"scan {i}"
    try:
        node = e57.data3d[i]
        if node.isDefined("name"):
            label = f"scan {i} ({_clip(str(node['name'].value()), 40)!r})"
        header = e57.get_header(i)
        fields = set(header.point_fields)
        cartesian = all(f in fields for f in _E57_CARTESIAN)
        if not cartesian and not all(f in fields for f in _E57_SPHERICAL):
            raise malformed(source, f"{label} has no coordinates (its fields: {', '.join(sorted(fields)) or 'none'})",
                            hint="it needs cartesianX/Y/Z or sphericalRange/Azimuth/Elevation")
        n = int(header.point_count)
        if n == 0:
            raise malformed(source, f"{label} has no points", hint="export the scan again, or without that scan")
        rot, t = _e57_pose(node, label, source)
        data = e57.read_scan(i, transform=False, ignore_missing_fields=True)
    except (InputError, MemoryError):
        raise
    except Exception as exc:  # libE57 / pye57 errors (truncated or corrupt data)
        raise malformed(source, f"{label}: pye57 cannot read it ({_e57_message(exc)})",
                        hint="the file may be truncated or corrupt: export it again") from None
    if cartesian:
        local = np.column_stack([np.asarray(data[f], dtype=np.float64) for f in _E57_CARTESIAN])
    else:
        r, az, el = (np.asarray(data[f], dtype=np.float64) for f in _E57_SPHERICAL)
        local = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
    if not len(local):
        raise malformed(source, f"{label}: all its {n:,} points are marked invalid",
                        hint="export the scan again, or without that scan")
    return local, rot, t, n - len(local), label


def _e57_pose(node, label: str, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix and translation of a scan's pose (identity and zero where the file gives none)."""
    q, t = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
    if node.isDefined("pose"):
        pose = node["pose"]
        if pose.isDefined("rotation"):
            r = pose["rotation"]
            q = np.array([float(r[k].value()) if r.isDefined(k) else 0.0 for k in "xyzw"])
        if pose.isDefined("translation"):
            tr = pose["translation"]
            t = np.array([float(tr[k].value()) if tr.isDefined(k) else 0.0 for k in "xyz"])
    qn = float(np.linalg.norm(q))
    if not (math.isfinite(qn) and qn > 0 and np.all(np.isfinite(t))):
        raise malformed(source, f"{label}: its pose's quaternion is zero or not finite, or its translation is "
                                "not finite", hint="export the scan again")
    return quaternion_matrix(q / qn), t


# ---------------------------------------------------------------------------
# Stanford .conf
# ---------------------------------------------------------------------------

def _read_conf(path: Path, source: str) -> _Raw:
    text = _text_bytes(path.read_bytes(), source).decode("latin-1")
    pts, nrms, views, n_scans = [], [], [], 0
    for no, line in enumerate(text.splitlines(), start=1):
        tok = line.split("#", 1)[0].split()
        if not tok or tok[0] == "camera":
            continue
        if tok[0] not in ("bmesh", "mesh"):
            raise malformed(source, f"unknown .conf line {_clip(line)!r}", line=no,
                            hint="a Stanford .conf has 'camera' and 'bmesh FILE tx ty tz qx qy qz qw' lines")
        if len(tok) != 9:
            raise malformed(source, f"expected 'bmesh FILE tx ty tz qx qy qz qw', got {len(tok)} fields", line=no)
        try:
            t = np.array([float(v) for v in tok[2:5]])
            q = np.array([float(v) for v in tok[5:9]])
        except ValueError:
            raise malformed(source, f"bad number in {_clip(line)!r}", line=no) from None
        qn = float(np.linalg.norm(q))
        if not (math.isfinite(qn) and qn > 0 and np.all(np.isfinite(t))):
            raise malformed(source, "the quaternion is zero or not finite", line=no)
        scan_path = path.parent / tok[1]
        if scan_path.suffix.lower() == ".conf":
            itself = scan_path.exists() and scan_path.resolve() == path.resolve()
            raise malformed(source, f"the .conf names {'itself' if itself else 'another .conf'} ({tok[1]!r}) "
                                    "as a scan", line=no,
                            hint="a .conf lists scan files (.ply, ...); read another .conf on its own")
        if not scan_path.exists():
            raise malformed(source, f"scan {tok[1]!r} not found next to the .conf", line=no,
                            hint=f"put {tok[1]} in {path.parent}")
        try:
            raw = _read_any(scan_path, str(scan_path), allow_conf=False)
        except InputError as exc:  # the scan is what is wrong; say which line of the .conf named it
            raise InputError(f"{source}, line {no}: {exc.message}", hint=exc.hint) from None
        rot = quaternion_matrix(q / qn)
        pts.append(raw.points @ rot + t)  # p' = R(q)^-1 p + t, with row vectors
        nrms.append(None if raw.normals is None else raw.normals @ rot)
        views.append(np.broadcast_to(np.array([0.0, 0.0, 1.0]) @ rot, raw.points.shape))  # the scan's +z
        n_scans += 1
    if not n_scans:
        raise InputError(f"{source}: the .conf names no scans", hint="it needs 'bmesh FILE ...' lines")
    merged = np.concatenate(pts)
    nrm = None if any(n is None for n in nrms) else np.concatenate(nrms)
    return _Raw(merged, nrm, [f"merged {n_scans} scans ({len(merged):,} points) from {path.name}"],
                np.concatenate(views))


def quaternion_matrix(q) -> np.ndarray:
    """Rotation matrix of the unit quaternion ``q = (qx, qy, qz, qw)``.

    Parameters
    ----------
    q : (4,) array_like
        Unit quaternion, scalar last (as in Stanford ``.conf`` files).

    Returns
    -------
    (3, 3) float64
    """
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# ---------------------------------------------------------------------------
# chunks: a scan file read a piece at a time
# ---------------------------------------------------------------------------

#: Points a piece holds when none is given (24 MiB of float64 coordinates).
CHUNK_ROWS = 1 << 20


class Chunk(NamedTuple):
    """One piece of a scan file, what :func:`read_chunk` needs to read it. Picklable, so that a
    cluster's worker can read its own pieces of a file it sees.

    ``kind``: ``"records"`` (fixed-size binary records from byte ``start``), ``"rows"`` (``rows``
    lines of numbers from byte ``start``, PLY/PCD ASCII), ``"xyz"`` (the XYZ rows between bytes
    ``start`` and ``end``), ``"las"`` (points ``first_row`` on, through laspy), ``"e57"`` (one scan of an
    E57, ``info`` its index and point count) or ``"whole"`` (the
    file through its whole-file reader: .conf, LZF-compressed PCD, PLY vertices with lists,
    UTF-16/32 text). ``first_row``: the file's index of the piece's first point (-1 for XYZ, whose
    blank and comment lines are known only once read); ``line``: the file's line number at byte
    ``start``; ``end`` -1: the file's end.
    """

    source: str
    path: str
    kind: str
    first_row: int
    rows: int
    start: int
    end: int
    line: int
    info: tuple


def iter_chunks(path, chunk_rows: int = CHUNK_ROWS):
    """The points of a scan file a piece at a time: ``(chunk, raw)`` pairs in file order, ``raw``
    holding the piece's points in file units (as the whole-file readers give them, with the same
    messages for the same faults). See :func:`chunk_plan`."""
    chunks, _ = chunk_plan(path, chunk_rows)
    for c in chunks:
        yield c, read_chunk(c)


def chunk_plan(path, chunk_rows: int = CHUNK_ROWS) -> tuple[list[Chunk], list[str]]:
    """The pieces of a scan file, in file order, each about ``chunk_rows`` points, and the notes that
    reading it whole gives about the file as a whole (a PCD viewpoint ignored, XYZ columns 4-6 not read
    as normals).

    Headers are read and checked here, with the whole-file readers' messages; the points are not
    (text files are scanned once for line starts, a block at a time). Whether XYZ columns 4-6 are
    normals is decided from the first piece's rows (the whole-file reader looks at every row).
    """
    source = str(path)
    path = Path(path)
    positive_int(chunk_rows, "chunk_rows", source)
    if path.is_dir() or not path.exists() or path.suffix.lower() not in (".ply", ".xyz", ".txt", ".csv", ".asc",
                                                                          ".pcd", ".las", ".laz", ".e57", ".conf"):
        _read_any(path, source)  # raises the reader's message (folder, no such file, unknown extension)
    planner = {".ply": _plan_ply, ".pcd": _plan_pcd, ".las": _plan_las, ".laz": _plan_las, ".e57": _plan_e57}.get(
        path.suffix.lower(), _plan_xyz if path.suffix.lower() in (".xyz", ".txt", ".csv", ".asc") else None)
    if planner is None:
        return [_whole(path, source)], []
    return _reading(planner, path, source, chunk_rows)


def read_chunk(chunk: Chunk) -> _Raw:
    """The points of one piece (:func:`chunk_plan`) in file units; ``notes`` only for a ``"whole"`` piece."""
    path = Path(chunk.path)
    if chunk.kind == "whole":
        return _read_any(path, chunk.source)
    return _reading(_CHUNK_READERS[chunk.kind], path, chunk.source, chunk)


def _whole(path: Path, source: str) -> Chunk:
    return Chunk(source, str(path), "whole", 0, -1, 0, -1, 1, ())


def _pieces(source, path, kind, n, chunk_rows, start_of, line_of=None, info=(), end_of=None) -> list[Chunk]:
    """``n`` points in pieces of ``chunk_rows``; ``start_of(k)`` / ``end_of(k)`` / ``line_of(k)`` for piece k."""
    out = []
    for k, a in enumerate(range(0, n, chunk_rows)):
        out.append(Chunk(source, str(path), kind, a, min(chunk_rows, n - a), start_of(k),
                         -1 if end_of is None else end_of(k), 1 if line_of is None else line_of(k), info))
    return out


def _line_starts(path: Path, start: int, wanted, block: int = 1 << 24) -> list[int]:
    """Byte offsets of the lines ``wanted`` (an increasing iterable, lines counted from 0 at byte
    ``start``), as far as the file has them (fewer when it ends first)."""
    wanted = iter(wanted)
    out, line, pos = [], 0, start
    nxt = next(wanted, None)
    while nxt == 0:
        out.append(start)
        nxt = next(wanted, None)
    with open(path, "rb") as f:
        f.seek(start)
        while nxt is not None:
            buf = f.read(block)
            if not buf:
                break
            nl = np.flatnonzero(np.frombuffer(buf, np.uint8) == 10)
            while nxt is not None and nxt <= line + len(nl):
                out.append(pos + int(nl[nxt - line - 1]) + 1)
                nxt = next(wanted, None)
            line, pos = line + len(nl), pos + len(buf)
    return out


def _text_pieces(path, source, body_start, first_line, skip, n, ncols, chunk_rows, info, what) -> list[Chunk]:
    """``n`` rows of numbers after ``skip`` lines from byte ``body_start`` (line ``first_line``) in pieces;
    a piece the file ends before starts at its end (reading it says the file is truncated)."""
    firsts = list(range(0, n, chunk_rows))
    starts = _line_starts(path, body_start, [skip + a for a in firsts] + [skip + n])
    size = path.stat().st_size
    if len(starts) < len(firsts) + 1:  # the file ends inside the rows: say so before any row is parsed
        got = 0
        if starts:
            with open(path, "rb") as f:
                f.seek(starts[-1])
                tail = f.read().split(b"\n")
            while tail and not tail[-1].strip():
                tail.pop()
            got = min(n, firsts[len(starts) - 1] + len(tail))
        if got < n:
            raise truncated(source, n, got, what, line=first_line + skip + got)
    out = []
    for k, a in enumerate(firsts):
        end = starts[k + 1] if k + 1 < len(starts) else -1
        out.append(Chunk(source, str(path), "rows", a, min(chunk_rows, n - a), starts[k] if k < len(starts) else size,
                         end, first_line + skip + a, (ncols, *info, n, what)))
    return out


def _plan_ply(path: Path, source: str, chunk_rows: int) -> tuple[list[Chunk], list[str]]:
    data = _ply_data(path, source)
    if not isinstance(data, mmap.mmap):  # a byte-order mark: re-encoded text, read whole
        return [_whole(path, source)], []
    try:
        fmt, elements, body_start, n_header_lines, cyberware, vi, want, nrm_idx = _ply_layout(data, source)
        vert = elements[vi]
        if vert.has_lists:
            return [_whole(path, source)], []
        views = "z" if _ply_seen_along_z(elements, cyberware) else None
        if fmt == "ascii":
            skip = sum(e.count for e in elements[:vi])
            info = (want, nrm_idx, views)
            pieces = _text_pieces(path, source, body_start, n_header_lines + 1, skip, vert.count, len(vert.props),
                                  chunk_rows, info, "vertex rows")
            _ply_ascii_extra_streamed(path, body_start, elements, vi, source)
            return pieces, []
        endian = "<" if fmt == "binary_little_endian" else ">"
        pos = body_start
        for e in elements[:vi]:
            pos = _ply_binary_skip(data, pos, e, endian, source)
        dt = vert.dtype(endian)
        avail = (len(data) - pos) // dt.itemsize if dt.itemsize else 0
        if avail < vert.count:
            raise truncated(source, vert.count, max(avail, 0), "vertices")
        _ply_binary_extra(data, pos, elements, vi, endian, source)
        info = (dt.descr, [f"p{i}" for i in want], None if nrm_idx is None else [f"p{i}" for i in nrm_idx], views)
        return _pieces(source, path, "records", vert.count, chunk_rows, lambda k: pos + k * chunk_rows * dt.itemsize,
                       info=info), []
    finally:
        try:
            data.close()
        except BufferError:  # a view of a list element still open: the map goes with it
            pass


def _ply_ascii_extra_streamed(path: Path, body_start: int, elements: list, vi: int, source: str) -> None:
    """:func:`_ply_ascii_extra` reading only what follows the elements' rows."""
    total = sum(e.count for e in elements)
    after = _line_starts(path, body_start, [total])
    if not after:
        return
    extra, tail = 0, b""
    with open(path, "rb") as f:
        f.seek(after[0])
        while True:
            buf = f.read(1 << 24)
            if not buf:
                break
            rows = (tail + buf).split(b"\n")
            tail = rows.pop()
            extra += sum(1 for row in rows if row.strip())
    extra += 1 if tail.strip() else 0
    if extra:
        counts = ", ".join(f"{e.name} {e.count:,}" for e in elements)
        raise malformed(source, f"the file holds {extra:,} more rows than its header announces ({counts})",
                        line=elements[vi].line, hint=_ply_extra_hint(elements, vi, extra, "rows"))


def _plan_pcd(path: Path, source: str, chunk_rows: int) -> tuple[list[Chunk], list[str]]:
    with open(path, "rb") as f:
        if not os.fstat(f.fileno()).st_size or any(f.read(4).startswith(b) for b, _ in _BOMS):
            return [_whole(path, source)], []
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        names, dtypes, counts, column, npts, mode, pos, no, head, head_line = _pcd_layout(data, source)
        size = len(data)
    finally:
        data.close()
    notes: list[str] = []
    sensor = _pcd_viewpoint(head.get("VIEWPOINT"), head_line.get("VIEWPOINT"), notes)
    views = None if sensor is None else tuple(float(v) for v in sensor)
    nrm = next(([names.index(c) for c in trip] for trip in _NORMAL_NAMES if all(c in names for c in trip)), None)
    xyz = [names.index(c) for c in _XYZ]
    if mode == "ascii":
        info = ([int(column[i]) for i in xyz], None if nrm is None else [int(column[i]) for i in nrm], views)
        return _text_pieces(path, source, pos, no + 1, 0, npts, int(column[-1]), chunk_rows, info, "points"), notes
    if mode == "binary":
        dt = np.dtype([(f"f{i}", d, (c,)) for i, (d, c) in enumerate(zip(dtypes, counts))])
        avail = (size - pos) // dt.itemsize
        if avail < npts:
            raise truncated(source, npts, avail, "points")
        info = (dt.descr, [f"f{i}" for i in xyz], None if nrm is None else [f"f{i}" for i in nrm], views)
        return _pieces(source, path, "records", npts, chunk_rows, lambda k: pos + k * chunk_rows * dt.itemsize,
                       info=info), notes
    if mode == "binary_compressed":
        return [_whole(path, source)], []
    raise malformed(source, f"unknown PCD DATA mode {mode!r}", line=no,
                    hint="PCD data must be ascii, binary or binary_compressed")


def _plan_las(path: Path, source: str, chunk_rows: int) -> tuple[list[Chunk], list[str]]:
    try:
        import laspy  # noqa: F401
    except ImportError:
        raise InputError(f"{source}: reading LAS/LAZ needs the laspy package",
                         hint="pip install 'laspy[lazrs]'") from None
    size = path.stat().st_size
    with open(path, "rb") as f:
        _check_las_header(f.read(_LAS_HEADER_14), size, source)
    count = int(_las_call(lambda r: r.header.point_count, path, source))
    return _pieces(source, path, "las", count, chunk_rows, lambda k: 0, info=(count,)), []


def _las_call(fn, path: Path, source: str, *args):
    """``fn(reader, *args)`` on an open laspy reader of ``path``, laspy's failures as the reader's messages."""
    import laspy

    said = _LogRecords()
    logger = logging.getLogger("laspy")
    logger.addHandler(said)
    try:
        with laspy.open(str(path)) as reader:
            return fn(reader, *args)
    except InputError:
        raise
    except Exception as exc:  # laspy raises its own and assorted errors: wrap them all
        msg = " ".join(str(exc).split()) or type(exc).__name__
        hint = ("LAZ needs a decompressor: pip install 'laspy[lazrs]'"
                if "laz" in msg.lower() and "backend" in msg.lower() else "export the scan again")
        raise malformed(source, f"laspy cannot read it ({msg})", hint=hint) from None
    finally:
        logger.removeHandler(said)


def _plan_xyz(path: Path, source: str, chunk_rows: int) -> tuple[list[Chunk], list[str]]:
    with open(path, "rb") as f:
        head = f.read(4)
    bom = next((b for b, _ in _BOMS if head.startswith(b)), None)
    if bom is not None and bom != b"\xef\xbb\xbf":  # UTF-16/32: re-encoded whole
        return [_whole(path, source)], []
    skip = 0 if bom is None else len(bom)
    starts = _line_starts(path, skip, itertools.count(0, chunk_rows))  # a piece every chunk_rows lines
    with open(path, "rb") as f:
        f.seek(skip)
        first = f.read((starts[1] if len(starts) > 1 else path.stat().st_size) - skip)
    if b"\x00" in first:
        _text_bytes(first, source)  # refuses NUL bytes with their line (or reads UTF-16 without a mark)
        return [_whole(path, source)], []
    numbered = _xyz_rows(first, 1)
    if not numbered:
        if len(starts) == 1:
            raise InputError(f"{source}: no data rows", hint="the file is empty or holds only comments")
        return [_whole(path, source)], []  # a first piece of comments only: the whole-file reader decides
    numbered, split, ncols, xyz, nrm_cols, header_line = _xyz_layout(numbered, source)
    notes: list[str] = []
    if nrm_cols is None and ncols >= 6:
        table = _parse_rows([split(line) for _, line in numbered], [no for no, _ in numbered], source, ncols)
        nrm_cols = _xyz_guess_normals(table, notes)
        del table
    info = (split, ncols, xyz, nrm_cols or None, header_line)
    out = [Chunk(source, str(path), "xyz", -1, -1, a, starts[k + 1] if k + 1 < len(starts) else -1,
                 1 + k * chunk_rows, info) for k, a in enumerate(starts)]
    return out, notes


def _read_records(path: Path, source: str, c: Chunk) -> _Raw:
    descr, xyz, nrm, views = c.info
    dt = np.dtype([tuple(d) for d in descr])
    with open(path, "rb") as f:
        f.seek(c.start)
        buf = f.read(c.rows * dt.itemsize)
    if len(buf) < c.rows * dt.itemsize:  # the file shrank since it was planned
        raise truncated(source, c.first_row + c.rows, c.first_row + len(buf) // dt.itemsize, "vertices")
    arr = np.frombuffer(buf, dt, count=c.rows)

    def col(name):
        a = arr[name]
        return a[:, 0] if a.ndim == 2 else a
    pts = _float64_columns([col(n) for n in xyz])
    normals = None if nrm is None else _float64_columns([col(n) for n in nrm])
    return _Raw(pts, normals, [], _chunk_views(views, pts))


def _chunk_views(views, pts: np.ndarray) -> np.ndarray | None:
    if views is None:
        return None
    if views == "z":
        return np.broadcast_to(np.array([0.0, 0.0, 1.0]), pts.shape)
    return np.asarray(views, float) - pts  # towards the sensor


def _read_rows(path: Path, source: str, c: Chunk) -> _Raw:
    ncols, xyz, nrm, views, total, what = c.info
    with open(path, "rb") as f:
        f.seek(c.start)
        buf = f.read() if c.end < 0 else f.read(c.end - c.start)
    parts = buf.split(b"\n", c.rows)
    rows = parts[:c.rows]
    if len(parts) <= c.rows:  # the file ends inside the piece: trailing blank lines are its end
        got = len(rows)
        while got and not rows[got - 1].strip():
            got -= 1
        if got < c.rows:
            raise truncated(source, total, c.first_row + got, what, line=c.line + got)
    table = _parse_rows(rows, c.line, source, ncols)
    pts = table[:, xyz]
    return _Raw(pts, None if nrm is None else table[:, nrm], [], _chunk_views(views, pts))


def _read_xyz_piece(path: Path, source: str, c: Chunk) -> _Raw:
    split, ncols, xyz, nrm, header_line = c.info
    with open(path, "rb") as f:
        f.seek(c.start)
        buf = f.read() if c.end < 0 else f.read(c.end - c.start)
    if b"\x00" in buf:
        nul = buf.index(b"\x00")
        raise malformed(source, "binary data (a NUL byte), not text", line=c.line + buf.count(b"\n", 0, nul),
                        hint="check the file, or give it the extension of its real format")
    numbered = [(no, line) for no, line in _xyz_rows(buf, c.line) if no != header_line]
    if not numbered:
        return _Raw(np.empty((0, 3)), None if nrm is None else np.empty((0, 3)), [])
    table = _parse_rows([split(line) for _, line in numbered], [no for no, _ in numbered], source, ncols)
    return _Raw(table[:, xyz], None if nrm is None else table[:, nrm], [])


def _read_las_piece(path: Path, source: str, c: Chunk) -> _Raw:
    def read(reader):
        if c.first_row:
            reader.seek(c.first_row)
        return reader.read_points(c.rows)
    pts = _las_call(read, path, source)
    if len(pts) < c.rows:
        raise truncated(source, c.info[0], c.first_row + len(pts), "points")
    return _Raw(np.column_stack([np.asarray(pts.x, dtype=np.float64), np.asarray(pts.y, dtype=np.float64),
                                 np.asarray(pts.z, dtype=np.float64)]), None, [])


_CHUNK_READERS = {"records": _read_records, "rows": _read_rows, "xyz": _read_xyz_piece, "las": _read_las_piece,
                  "e57": _read_e57_piece}
