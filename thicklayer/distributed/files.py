"""A scan file on a Dask cluster, without the driver ever holding its points.

>>> from thicklayer.distributed.cluster import cluster_client, slice_cloud_on_cluster  # doctest: +SKIP
>>> with cluster_client("local", workers=2) as client:
...     cloud = read_on_cluster("scan.ply", client, units="m", axis="y")
...     result = slice_cloud_on_cluster(cloud, layer_height=10.0, client=client)

The driver reads the file's header and plans its pieces (:func:`thicklayer.core.io.chunk_plan`:
a text file is scanned once for line starts, a block at a time); every piece is read by a worker
(:func:`thicklayer.core.io.read_chunk`) and stays in the cluster's memory as a task's result, so
that a lost worker costs a rereading of its pieces, not the run (the workers must see the file:
this machine, or a shared file system).

The door checks and the cleaning of :func:`thicklayer.core.io.read_cloud` run piece by piece and
part by part, with its messages and notes, and give its cloud point for point (the same points in
the same order, so the same sample indices and the same contours):

* coordinates too far from the origin and rows that are not finite: counted per piece;
* exact duplicates (the first of each kept): found per part of the build height (equal points are
  at the same height, so in the same part);
* isolated points (the mean distance to the 6 nearest neighbours over 5 times the median): the
  distances per part (with a halo that must hold every neighbour: a part says when it does not
  and the halo is widened), the median of all of them exactly, by counting in rounds;
* too few points, a flat or linear cloud (the principal spreads from per-part sums), recentring
  (the bounding box of what is kept), the rotation onto the build axis.

Only counts, sums, bounds, a sample of heights and the rows removed come back to the driver.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core.checks import MIN_POINTS, OUTLIER_FACTOR, check_spread, unique_rows
from ..core.io import (
    CHUNK_ROWS,
    MAX_COORDINATE,
    RECENTER_DISTANCE,
    canonical_unit,
    chunk_notes,
    chunk_plan,
    read_chunk,
    reading_arguments,
)
from ..errors import InputError
from ..progress import ProgressFn, report
from .cluster import HALO_GROWTH, ClusterFacts, order_statistics, part_count, part_cuts
from .parts import HaloTooSmall, Part, guarded

#: Heights each piece puts in the sample the parts' cuts are the quantiles of.
Z_SAMPLE = 1024
#: Neighbours the isolated-point test averages over (as :func:`thicklayer.core.checks.isolated_points`).
ISOLATED_K = 6


# -- on the workers ----------------------------------------------------------------------------

@dataclass
class Piece:
    """One piece's finite rows on a worker: input frame, mm (scaled, not yet recentred or rotated)."""

    points: np.ndarray
    zb: np.ndarray             # heights along the build axis before recentring (points @ R[2])
    normals: np.ndarray | None
    views: np.ndarray | None
    rows: int                  # rows read (finite or not)
    far: int                   # rows with a coordinate beyond MAX_COORDINATE
    far_max: float             # the largest such coordinate, file units
    notes: list


def load_piece(chunk, scale: float, rz: np.ndarray) -> Piece:
    raw = read_chunk(chunk)
    pts = np.asarray(raw.points, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        far = np.abs(np.where(np.isfinite(pts), pts, 0.0)) * scale > MAX_COORDINATE
    far_rows = int(far.any(axis=1).sum()) if far.size else 0
    far_max = float(np.abs(pts[far]).max()) if far_rows else 0.0
    rows = len(pts)
    if scale != 1.0:
        pts = pts * scale
    finite = np.isfinite(pts).all(axis=1)
    keep = None if finite.all() else np.flatnonzero(finite)

    def rows_of(a):
        if a is None:
            return None
        a = np.asarray(a, dtype=np.float64)
        return a if keep is None else a[keep]
    pts = rows_of(pts)
    return Piece(pts, pts @ rz, rows_of(raw.normals), rows_of(raw.views), rows, far_rows, far_max, list(raw.notes))


def piece_summary(p: Piece) -> dict:
    n = len(p.points)
    step = max(1, n // Z_SAMPLE)
    return {"rows": p.rows, "finite": n, "far": p.far, "far_max": p.far_max, "notes": p.notes,
            "lo": p.points.min(axis=0) if n else None, "hi": p.points.max(axis=0) if n else None,
            "zb_sample": p.zb[::step].copy(), "zb_lo": float(p.zb.min()) if n else None,
            "zb_hi": float(p.zb.max()) if n else None, "normals": p.normals is not None, "views": p.views is not None}


def split_heights(p: Piece, first: int, cuts: np.ndarray, halo: float) -> list:
    """The rows of ``p`` (``first``: the first one's index among the file's finite rows) in each part
    ``[cuts[j] - halo, cuts[j + 1] + halo]`` of the build heights before recentring."""
    out = []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        k = np.flatnonzero((p.zb >= lo - halo) & (p.zb <= hi + halo))
        out.append((p.points[k], p.zb[k], first + k))
    return out


@dataclass
class CleanPart:
    """One part of the cleaning pass: its core's rows kept after the duplicates, and their mean
    distances to their nearest neighbours (the isolated-point test)."""

    f: np.ndarray          # the kept core rows' indices among the file's finite rows
    points: np.ndarray     # their points (input frame, mm)
    m: np.ndarray          # their mean distances to the ISOLATED_K nearest other points
    m_sorted: np.ndarray
    duplicates: np.ndarray  # core rows removed as a duplicate of an earlier one


def clean_part(pieces: list, lo: float, hi: float, halo: float, bottom: bool, top: bool, last: bool,
               isolated: bool) -> CleanPart:
    pts = np.concatenate([q[0] for q in pieces])
    zb = np.concatenate([q[1] for q in pieces])
    f = np.concatenate([q[2] for q in pieces])
    keep = unique_rows(pts)
    core = (zb >= lo) & ((zb < hi) | last)
    kept = np.zeros(len(pts), bool)
    kept[keep] = True
    dups = f[core & ~kept]
    pts, zb, f, core = pts[keep], zb[keep], f[keep], core[keep]
    m = np.zeros(int(core.sum()))
    if isolated and len(m) and not (len(pts) <= ISOLATED_K and bottom and top):  # (a cloud that small has none)
        if len(pts) <= ISOLATED_K:
            raise HaloTooSmall(2 * halo + (hi - lo))
        d, _ = cKDTree(pts).query(pts[core], k=ISOLATED_K + 1)
        m = d[:, 1:].mean(axis=1)
        r, z = d[:, -1], zb[core]
        below = 0.0 if bottom else (lo - halo) - float((z - r).min())
        above = 0.0 if top else float((z + r).max()) - (hi + halo)
        if below > 0 or above > 0:
            raise HaloTooSmall(halo + max(below, above))
    return CleanPart(f[core], pts[core], m, np.sort(m), dups)


def clean_summary(c, centre: np.ndarray):
    """Counts and sums of a :class:`CleanPart` (or the :class:`HaloTooSmall` it was)."""
    if isinstance(c, HaloTooSmall):
        return c
    d = c.points - centre
    return {"n": len(c.f), "duplicates": c.duplicates, "sum": d.sum(axis=0), "scatter": d.T @ d,
            "m_lo": float(c.m_sorted[0]) if len(c.m) else np.inf,
            "m_hi": float(c.m_sorted[-1]) if len(c.m) else -np.inf}


def clean_finish(c: CleanPart, threshold: float | None) -> dict:
    """The isolated rows of the core (``m > threshold``), and the bounds and the bad normals and view
    directions of what is kept."""
    stray = np.zeros(len(c.f), bool) if threshold is None else c.m > threshold
    p = c.points[~stray]
    return {"stray": c.f[stray], "lo": p.min(axis=0) if len(p) else None, "hi": p.max(axis=0) if len(p) else None}


def bad_directions(p: Piece, first: int, removed: np.ndarray) -> tuple[int, int]:
    """Zero or non-finite normals and view directions among the kept rows of a piece."""
    keep = _kept(p, first, removed)
    out = []
    for a in (p.normals, p.views):
        if a is None:
            out.append(0)
            continue
        length = np.linalg.norm(a[keep], axis=1)
        out.append(int(np.count_nonzero(~(np.isfinite(length) & (length > 0)))))
    return tuple(out)


def _kept(p: Piece, first: int, removed: np.ndarray) -> np.ndarray:
    f = first + np.arange(len(p.points))
    if not len(removed):
        return np.arange(len(f))
    i = np.searchsorted(removed, f)
    hit = (i < len(removed)) & (removed[np.minimum(i, len(removed) - 1)] == f)
    return np.flatnonzero(~hit)


@dataclass(frozen=True)
class Frame:
    """How kept rows become the cloud's: recentring, rotation, which rows are removed."""

    offset: np.ndarray | None  # subtracted when recentred
    rotation: np.ndarray | None  # applied when not the identity
    removed: np.ndarray        # sorted indices (among the finite rows) of the rows removed
    normals: bool
    views: bool


def build_rows(p: Piece, first: int, fr: Frame):
    """The kept rows of a piece in the build frame, as :func:`thicklayer.core.io.read_cloud` makes them:
    (points, cloud index, normals, views)."""
    keep = _kept(p, first, fr.removed)
    f = first + keep
    index = f - np.searchsorted(fr.removed, f)
    pts = p.points[keep]
    if fr.offset is not None:
        pts = pts - fr.offset
    dirs = []
    for on, a in ((fr.normals, p.normals), (fr.views, p.views)):
        if not on or a is None:
            dirs.append(None)
            continue
        a = np.asarray(a, dtype=np.float64)[keep]
        dirs.append(a / np.linalg.norm(a, axis=1)[:, None])
    if fr.rotation is not None:
        pts, *dirs = (None if a is None else a @ fr.rotation.T for a in (pts, *dirs))
    return pts, index, dirs[0], dirs[1]


def build_summary(p: Piece, first: int, fr: Frame) -> dict:
    pts = build_rows(p, first, fr)[0]
    step = max(1, len(pts) // Z_SAMPLE)
    return {"n": len(pts), "lo": pts.min(axis=0) if len(pts) else None, "hi": pts.max(axis=0) if len(pts) else None,
            "z_sample": pts[::step, 2].copy()}


def split_build(p: Piece, first: int, fr: Frame, cuts: np.ndarray, halo: float) -> list:
    pts, index, nrm, vws = build_rows(p, first, fr)
    out = []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        k = np.flatnonzero((pts[:, 2] >= lo - halo) & (pts[:, 2] <= hi + halo))
        out.append((pts[k], index[k], None if nrm is None else nrm[k], None if vws is None else vws[k]))
    return out


def make_part(number: int, pieces: list, lo: float, hi: float, halo: float, zmin: float, zmax: float,
              last: bool, source: str) -> Part:
    cat = [None if pieces[0][j] is None else np.concatenate([q[j] for q in pieces]) for j in range(4)]
    return Part(number, float(lo), float(hi), float(halo), cat[0], cat[1], cat[3], cat[2],
                bottom=lo - halo <= zmin, top=hi + halo >= zmax, last=last, source=source)


# -- on the driver -----------------------------------------------------------------------------

class CloudOnCluster:
    """A cloud whose points are in a cluster's memory (read by :func:`read_on_cluster`).

    ``points`` holds only the two corners of its bounding box (build frame, mm): the checks that look
    at a cloud's extent (layer heights, the units) take it as they take a :class:`Cloud`; ``len()``
    is the number of points.
    """

    def __init__(self, client, pieces, firsts, summary: dict):
        self.client, self._pieces, self._firsts = client, pieces, firsts
        self.__dict__.update(summary)
        self.points = np.array([self.lo, self.hi])

    on_cluster = True

    def __len__(self) -> int:
        return self.n

    def gather(self):
        """The cloud in this process: the :class:`~thicklayer.core.types.Cloud` ``read_cloud`` gives
        (the same points in the same order, normals and view directions, frame and notes)."""
        from ..core.types import Cloud

        c = self.client
        rows = c.gather([c.submit(build_rows, p, f0, self._frame, pure=False)
                         for p, f0 in zip(self._pieces, self._firsts)])
        rows = [r for r in rows if len(r[0])]

        def cat(j):
            return None if not rows or rows[0][j] is None else np.concatenate([r[j] for r in rows])
        return Cloud(points=cat(0), rotation=self.rotation, offset=self.offset, normals=cat(2), views=cat(3),
                     source=self.source, units=self.units, notes=list(self.notes))

    def frame_dict(self) -> dict:
        return {"source": self.source, "units": self.units, "rotation": self.rotation.tolist(),
                "offset_mm": self.offset.tolist()}

    def facts(self) -> ClusterFacts:
        return ClusterFacts(self.n, self.lo, self.hi, self.z_sample, self.has_views, self.source)

    def parts_of(self, cuts: np.ndarray, halo: float) -> list:
        """Futures of the parts ``[cuts[j], cuts[j + 1])`` with a halo of ``halo`` mm."""
        c = self.client
        splits = [c.submit(split_build, p, f0, self._frame, cuts, halo, pure=False)
                  for p, f0 in zip(self._pieces, self._firsts)]
        parts = []
        for j, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:])):
            mine = [c.submit(operator.getitem, s, j, pure=False) for s in splits]
            parts.append(c.submit(make_part, j, mine, lo, hi, halo, float(self.lo[2]), float(self.hi[2]),
                                  j == len(cuts) - 2, self.source, pure=False))
        return parts


def read_on_cluster(path, client, units: str = "mm", axis="z", recenter="auto", min_points: int = MIN_POINTS,
                    outliers: bool = True, chunk_rows: int = CHUNK_ROWS, part_points: int = 400_000,
                    progress: ProgressFn = None) -> CloudOnCluster:
    """:func:`thicklayer.core.io.read_cloud` into a cluster's memory: the same cloud, point for point,
    the same notes and the same refusals, read a piece of ``chunk_rows`` points at a time by the
    workers (``part_points``: about how many points each part of the cleaning holds)."""
    source = str(path)
    scale, rotation, recenter = reading_arguments(units, axis, recenter, min_points, outliers, source)
    chunks, plan_notes = chunk_plan(path, chunk_rows)
    c = client
    pieces = [c.submit(load_piece, ch, scale, rotation[2], pure=False) for ch in chunks]
    sums = []
    for i, f in enumerate([c.submit(piece_summary, p, pure=False) for p in pieces]):
        sums.append(f.result())
        report(progress, "reading", i + 1, len(pieces))
    notes = chunk_notes(chunks, [s["rows"] for s in sums]) + [n for s in sums for n in s["notes"]] + list(plan_notes)
    far = sum(s["far"] for s in sums)
    if far:
        raise InputError(f"{source}: {far:,} points lie more than {MAX_COORDINATE:g} mm from the origin (up to "
                         f"{max(s['far_max'] for s in sums):.3g} {units}): no scan is that large",
                         hint="check the file's numbers (a corrupt export?) and its units")
    n_in, n_fin = sum(s["rows"] for s in sums), sum(s["finite"] for s in sums)
    if n_in == 0:
        raise InputError(f"{source}: the cloud has no points", hint="check that the file holds the scan's points")
    if n_fin == 0:
        raise InputError(f"{source}: none of the {n_in:,} points has finite coordinates (all NaN or inf)",
                         hint="check the export settings of the scanning software")
    if n_in > n_fin:
        notes.append(f"dropped {n_in - n_fin:,} rows with non-finite coordinates")
    firsts = np.concatenate([[0], np.cumsum([s["finite"] for s in sums])[:-1]]).astype(int).tolist()
    has = [s for s in sums if s["finite"]]
    lo_in = np.min([s["lo"] for s in has], axis=0)
    hi_in = np.max([s["hi"] for s in has], axis=0)
    zb = np.concatenate([s["zb_sample"] for s in has])
    zb_lo, zb_hi = min(s["zb_lo"] for s in has), max(s["zb_hi"] for s in has)
    # cleaning, part by part along the build height
    measure = bool(outliers) and n_fin > 4 * ISOLATED_K  # the mean distances (used if the kept are that many)
    cuts = _cuts(zb, part_count(c, n_fin, part_points), zb_lo, zb_hi)
    centre = 0.5 * (lo_in + hi_in)
    halo = 1e-3 * float(np.linalg.norm(hi_in - lo_in)) + 1e-9
    while True:
        splits = [c.submit(split_heights, p, f0, cuts, halo, pure=False) for p, f0 in zip(pieces, firsts)]
        parts = []
        for j, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:])):
            mine = [c.submit(operator.getitem, s, j, pure=False) for s in splits]
            parts.append(c.submit(guarded, clean_part, mine, lo, hi, halo, lo - halo <= zb_lo, hi + halo >= zb_hi,
                                  j == len(cuts) - 2, measure, pure=False))
        del splits
        out = []
        for i, f in enumerate([c.submit(clean_summary, p, centre, pure=False) for p in parts]):
            out.append(f.result())
            report(progress, "cleaning", i + 1, len(parts))
        short = [r.needed for r in out if isinstance(r, HaloTooSmall)]
        if not short:
            break
        halo = max(short) * HALO_GROWTH
        report(progress, f"cleaning: halo widened to {halo:.3g} mm", 0, len(parts))
    dups = np.sort(np.concatenate([r["duplicates"] for r in out]))
    n = sum(r["n"] for r in out)
    if len(dups):
        notes.append(f"removed {len(dups):,} exact duplicate points")
    if n < min_points:
        cleaned = f" after cleaning ({'; '.join(notes)})" if notes else ""
        raise InputError(f"{source}: only {n:,} usable points{cleaned}, at least {min_points:,} are needed",
                         hint="use a denser scan, or lower min_points if the cloud really is this sparse")
    s1 = np.sum([r["sum"] for r in out], axis=0)
    s2 = np.sum([r["scatter"] for r in out], axis=0)
    mean = s1 / n
    check_spread(s2 / n - np.outer(mean, mean), n, float(np.max(hi_in - lo_in)), source)
    threshold = None
    if measure and n > 4 * ISOLATED_K:
        ms = [c.submit(getattr, p, "m_sorted", pure=False) for p in parts]
        mid = order_statistics(c, ms, [{"n": r["n"], "lo": r["m_lo"], "hi": r["m_hi"]} for r in out],
                               sorted({(n - 1) // 2, n // 2}))
        med = float(np.median(np.resize(mid, 2)))  # np.median of all the distances: that of the middle two
        del ms
        threshold = OUTLIER_FACTOR * med if med > 0 else None
    fins = c.gather([c.submit(clean_finish, p, threshold, pure=False) for p in parts])
    strays = np.concatenate([r["stray"] for r in fins]) if fins else np.zeros(0, int)
    removed = dups
    if len(strays) and n - len(strays) >= min_points:
        notes.append(f"removed {len(strays):,} isolated point(s): mean distance to their 6 nearest "
                     f"neighbours over {OUTLIER_FACTOR:g}x the cloud's median")
        removed = np.sort(np.concatenate([dups, strays]))
        lo_k = np.min([r["lo"] for r in fins if r["lo"] is not None], axis=0)
        hi_k = np.max([r["hi"] for r in fins if r["hi"] is not None], axis=0)
        n -= len(strays)
    else:
        lo_k, hi_k = _kept_bounds(c, parts)
    del parts
    bad = np.sum(c.gather([c.submit(bad_directions, p, f0, removed, pure=False) for p, f0 in zip(pieces, firsts)]),
                 axis=0)
    normals = all(s["normals"] for s in sums)
    views = all(s["views"] for s in sums)
    for on, k, what in ((normals, 0, "normals"), (views, 1, "view directions")):
        if on and bad[k]:
            notes.append(f"ignored the file's {what}: {int(bad[k]):,} of them are zero or not finite")
    normals, views = normals and not bad[0], views and not bad[1]
    centre = 0.5 * (lo_k + hi_k)
    offset = None
    if recenter is True or (recenter == "auto" and float(np.linalg.norm(centre)) > RECENTER_DISTANCE):
        offset = centre
        notes.append("recentred: the origin moved to the bounding-box centre "
                     f"({', '.join(f'{v:.12g}' for v in offset)}) mm")
    frame = Frame(offset, None if np.array_equal(rotation, np.eye(3)) else rotation, removed, normals, views)
    built = c.gather([c.submit(build_summary, p, f0, frame, pure=False) for p, f0 in zip(pieces, firsts)])
    built = [b for b in built if b["n"]]
    cloud = CloudOnCluster(client, pieces, firsts, {
        "n": n, "lo": np.min([b["lo"] for b in built], axis=0), "hi": np.max([b["hi"] for b in built], axis=0),
        "z_sample": np.concatenate([b["z_sample"] for b in built]), "has_views": views, "has_normals": normals,
        "source": source, "units": canonical_unit(units, source), "notes": notes, "rotation": rotation,
        "offset": np.zeros(3) if offset is None else offset})
    cloud._frame = frame
    return cloud


def _kept_bounds(c, parts):
    fins = c.gather([c.submit(clean_finish, p, None, pure=False) for p in parts])
    return (np.min([r["lo"] for r in fins if r["lo"] is not None], axis=0),
            np.max([r["hi"] for r in fins if r["hi"] is not None], axis=0))


def _cuts(z: np.ndarray, parts: int, zmin: float, zmax: float) -> np.ndarray:
    return part_cuts(z, parts, 0.0, 0.0, zmin, zmax)
