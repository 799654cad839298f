"""A built part measured against a cloud that is on a Dask cluster (never in this process).

:func:`deviation_on_cluster` is :meth:`thicklayer.build.Part.deviation` for a
:class:`~thicklayer.distributed.files.CloudOnCluster`: every part of the cloud measures the distances
of its core's points to the part's mesh on a worker (:func:`~thicklayer.planning.deviation.deviation_report`,
the same code), and only figures come back: each slab's count, median, p95 and max (from that slab's
distances, gathered on one worker: a slab is a slice of the build height), and the overall ones (the
median and p95 from the exact order statistics of all the distances, counted on the workers). The
figures are the in-process report's, bit for bit; the per-point arrays stay on the cluster
(``distances`` and ``slab_of_point`` are None).

:func:`left_out_on_cluster` counts what :func:`thicklayer.build.check_part` counts for its first check
(the share of the cloud the part leaves out). Its second check (the part's bodies and handles against
the cloud's own graph) links every point to its neighbours across the whole cloud and is not made on
a cluster: the part says so in a note.
"""

from __future__ import annotations

import math

import numpy as np

from ..planning.deviation import DeviationReport, distance_stats, left_out_counts, plane_of
from .cluster import order_statistics, part_count, part_cuts

#: The note of a build whose cloud is on a cluster: the topology check is not made.
NO_TOPOLOGY_NOTE = ("the cloud is on a cluster: the check of the part's bodies and handles against the cloud's "
                    "own graph (check_part) was not made; the share of the cloud the part leaves out was")


# -- on the workers ------------------------------------------------------------------------------

def part_distances(part, mesh, planes, names: int, index: list[int]):
    """(distances, slab of each point, heights) of the part's core points (a :class:`DeviationReport`'s)."""
    from ..planning.deviation import deviation_report

    pts = part.points[part.core()]
    if not len(pts):
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0)
    rep = deviation_report(pts, mesh[0], mesh[1], planes, [""] * names, 0.0, index)
    return rep.distances, rep.slab_of_point, pts[:, 2].copy()


def distance_summary(m, names: int) -> dict:
    d, slab, _ = m
    counts = np.bincount(slab + 1, minlength=names + 2)  # slab -1 .. names
    return {"n": len(d), "counts": counts, "lo": float(d.min()) if len(d) else np.inf,
            "hi": float(d.max()) if len(d) else -np.inf}


def sorted_distances(m) -> np.ndarray:
    return np.sort(m[0])


def slab_distances(m, k: int) -> np.ndarray:
    return m[0][m[1] == k]


def slab_stats(*pieces) -> dict:
    return distance_stats(np.concatenate(pieces))


def left_out(m, half: np.ndarray, sep: float) -> dict:
    """:func:`~thicklayer.planning.deviation.left_out_counts` of these points."""
    return left_out_counts(*m, half, sep)


# -- in the driver ---------------------------------------------------------------------------------

def percentile_ranks(n: int, q: float) -> tuple[int, int, float]:
    """``np.percentile(d, q)`` of ``n`` values (its default, linear method) as ranks: it is
    :func:`lerp` of the values of ranks ``lo`` and ``hi`` (0-based, sorted) at ``gamma``."""
    vi = (n - 1) * np.true_divide(q, 100)
    lo = int(math.floor(vi))
    gamma = float(vi - lo)
    lo = min(max(lo, 0), n - 1)
    return lo, min(lo + 1, n - 1), gamma


def lerp(a: float, b: float, t: float) -> float:
    """NumPy's linear interpolation of the quantiles (``a + (b - a) t``, from ``b`` when ``t >= 0.5``)."""
    a, b, t = np.float64(a), np.float64(b), np.float64(t)
    return float(b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t)


def _measure(part, cloud, parts):
    """The per-part distances on the cluster: (their futures, their summaries, the slab bookkeeping)."""
    from .cluster import hold_on_cluster

    c = cloud.client
    if parts is None:
        n_parts = part_count(c, cloud.n, 400_000)
        parts = cloud.parts_of(part_cuts(cloud.z_sample, n_parts, 0.0, 0.0, float(cloud.lo[2]), float(cloud.hi[2])),
                               0.0)
    v, f = part._arrays(None)
    mesh = hold_on_cluster(c, [(v, f)])[0]
    names = len(part.slabs)
    index = [s.index for s in part.slabs]
    measured = [c.submit(part_distances, p, mesh, np.asarray(part.planes, float), names, index, pure=False)
                for p in parts]
    sums = c.gather([c.submit(distance_summary, m, names, pure=False) for m in measured])
    return measured, sums


def deviation_on_cluster(part, cloud, parts=None, measured=None) -> DeviationReport:
    """:meth:`thicklayer.build.Part.deviation` of a cloud on a cluster (``parts``: its parts' futures,
    made here when not given); the figures are the in-process report's."""
    c = cloud.client
    if measured is None:
        measured = _measure(part, cloud, parts)
    futures, sums = measured
    names = len(part.slabs)
    planes = np.asarray(part.planes, float)
    per = []
    for k, slab in enumerate(part.slabs):
        mine = [c.submit(slab_distances, m, k, pure=False) for m, s in zip(futures, sums) if s["counts"][k + 1]]
        s = c.submit(slab_stats, *mine, pure=False).result() if mine else distance_stats(np.zeros(0))
        i = slab.index
        s.update(index=k, name=slab.name, z0=float(planes[i]), z1=float(planes[i + 1]))
        per.append(s)
    n = sum(s["n"] for s in sums)
    if n:
        ordered = [c.submit(sorted_distances, m, pure=False) for m in futures]
        lo, hi, gamma = percentile_ranks(n, 95)
        ranks = sorted({(n - 1) // 2, n // 2, lo, hi})
        got = dict(zip(ranks, order_statistics(c, ordered, sums, ranks)))
        overall = {"count": n, "median": float(np.median(np.array([got[(n - 1) // 2], got[n // 2]]))),
                   "p95": lerp(got[lo], got[hi], gamma), "max": max(s["hi"] for s in sums)}
    else:
        overall = distance_stats(np.zeros(0))
    counts = np.sum([s["counts"] for s in sums], axis=0)
    z = np.asarray(planes)
    # beyond the planes: the slab index -1 (below the first of the part's slabs) or past its last
    overall["outside_planes"] = _outside_planes(c, futures, z)
    overall["outside_slabs"] = int(counts[0] + counts[names + 1])
    return DeviationReport(overall, per, float(part.volume), None, None)


def _beyond(m, planes: np.ndarray) -> int:
    return int(plane_of(m[2], planes)[1].sum())


def _outside_planes(c, futures, planes) -> int:
    return int(sum(c.gather([c.submit(_beyond, m, planes, pure=False) for m in futures])))


def check_on_cluster(part, slicer, sep: float) -> tuple[DeviationReport, dict]:
    """The deviation report and the left-out counts of a part built from a cloud on a cluster."""
    cloud = slicer.cloud
    measured = _measure(part, cloud, slicer.parts)
    rep = deviation_on_cluster(part, cloud, measured=measured)
    half = 0.5 * np.array([s.z1 - s.z0 for s in part.slabs] + [0.0])
    c = cloud.client
    got = c.gather([c.submit(left_out, m, half, sep, pure=False) for m in measured[0]])
    out = {"left": sum(g["left"] for g in got), "nowhere": sum(g["nowhere"] for g in got), "n": rep.overall["count"],
           "z_lo": min(g["z_lo"] for g in got), "z_hi": max(g["z_hi"] for g in got),
           "far_lo": min(g["far_lo"] for g in got), "far_hi": max(g["far_hi"] for g in got)}
    return rep, out
