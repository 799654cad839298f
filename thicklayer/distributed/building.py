"""Building on a Dask cluster: the slabs' solids lofted and checked as tasks, the driver holding none.

>>> part = build_part(cloud, layer_height=10.0, sides="curved", scheduler="local")   # doctest: +SKIP
>>> part.export_step("part.step"); part.export_stl("part.stl")                       # doctest: +SKIP

Slicing and planning stay in the calling process (the planner slices the sections it needs from
the cloud). Each task takes a run of consecutive planned slabs and does what
:func:`thicklayer.kernel.slabs.build_slabs` does in process, with the same code: the kernel's solids
(in a time-limited child of the worker), the meshes, the volume checks, the fuses withdrawn. It
sends back each slab's plan (with what the checks noted), its solids as OCCT binary BRep bytes, their
volumes and its mesh. The driver writes the BRep bytes to a spool file as they arrive and keeps only
where they are (:class:`StoredSolids`): a slab's OCCT shapes exist in the driver only while something
reads them (a STEP export, a CAD plugin), a batch of slabs at a time for the STEP file
(:func:`write_step_batched`). The meshes are kept: the union (manifold3d, cheap beside the kernel)
and the deviation need them, as in process.

The result is the in-process build's: the same plans through the same checks give the same solids
(the BRep bytes are the shapes the child made, as in process), the same meshes, the same union.
A worker lost mid-build costs a retry of its tasks (the scheduler reruns them elsewhere).
"""

from __future__ import annotations

import os
import pickle
import re
import tempfile
import threading
import weakref
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

from ..errors import InputError, LoftError, ThickLayerError
from ..progress import ProgressFn, report

#: Slabs per task when none is given: about this many tasks per worker thread (a lost worker costs
#: a small share of the build; fewer tasks fork fewer kernel children), at most MAX_SLABS_PER_TASK.
TASKS_PER_SLOT, MAX_SLABS_PER_TASK = 4, 16
#: Slabs per STEP batch: the driver holds this many slabs' OCCT shapes (and their STEP model) at once.
STEP_BATCH = 32

__all__ = ["build_slabs_on_cluster", "StoredSolids", "write_step_batched", "cluster_arguments"]


def cluster_arguments(scheduler, cluster) -> dict:
    """``build_part``'s ``scheduler`` and ``cluster`` checked (before any slicing): the options of
    :func:`build_slabs_on_cluster` (``workers``, ``memory_limit``, ``slabs_per_task``) as a dict."""
    if scheduler is None:
        raise InputError("cluster options were given without a scheduler",
                         hint="add scheduler='local' (or 'tcp://HOST:PORT'), or leave cluster out")
    if isinstance(scheduler, str):
        if scheduler != "local" and not (scheduler.startswith("tcp://") and len(scheduler) > 6):
            raise InputError(f"--scheduler / scheduler= must be 'local' or 'tcp://HOST:PORT', got {scheduler!r}",
                             hint="'local' starts a Dask cluster on this machine for the run")
    elif type(scheduler).__name__ != "Client":
        raise InputError(f"scheduler must be 'local', 'tcp://HOST:PORT' or a distributed.Client, got "
                         f"a {type(scheduler).__name__}", hint="e.g. scheduler='local' (--scheduler local)")
    cluster = {} if cluster is None else cluster
    if not isinstance(cluster, dict):
        raise InputError(f"cluster must be a dict of options (workers, memory_limit, slabs_per_task) or None, "
                         f"got a {type(cluster).__name__}", hint="e.g. cluster={'workers': 2, 'memory_limit': '3GiB'}")
    unknown = sorted(set(cluster) - {"workers", "memory_limit", "slabs_per_task", "part_points"})
    if unknown:
        raise InputError(f"cluster: unknown option(s) {', '.join(map(repr, unknown))}",
                         hint="the options are workers, memory_limit (for scheduler='local'), slabs_per_task and "
                              "part_points")
    pp = cluster.get("part_points")
    if pp is not None and not (isinstance(pp, int) and not isinstance(pp, bool) and pp >= 1000):
        raise InputError(f"cluster['part_points'] (--part-points) must be a whole number >= 1000 or None, got {pp!r}")
    per = cluster.get("slabs_per_task")
    if per is not None and not (isinstance(per, int) and not isinstance(per, bool) and per >= 1):
        raise InputError(f"cluster['slabs_per_task'] must be a whole number >= 1 or None, got {per!r}")
    workers = cluster.get("workers", 2)
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise InputError(f"cluster['workers'] (--cluster-workers) must be a whole number >= 1, got {workers!r}")
    return dict(cluster)


#: The most points a cloud on a cluster may have for a build to a tolerance or a stock list: the
#: adaptive planner measures every point's distance to its trial parts in this process, so the
#: cloud is brought here (about 50 bytes a point with its view directions).
ADAPTIVE_DRIVER_POINTS = 5_000_000


def slices_on_cluster(source) -> bool:
    """Whether ``build_part(source, scheduler=...)`` slices on the cluster: a cloud, an array of points
    or a scan file's path (not a slicer or contours given, which are sliced already or by their own)."""
    import os

    from ..core.types import Cloud

    if isinstance(source, (Cloud, str, os.PathLike)) or getattr(source, "on_cluster", False):
        return True
    return hasattr(source, "__array__") or (isinstance(source, (list, tuple)) and len(source) > 0
                                            and not any(type(x).__name__ == "Layer" for x in source))


def adaptive_refusal(cloud) -> None:
    """InputError for a build to a tolerance or stock list of a cloud on a cluster past
    :data:`ADAPTIVE_DRIVER_POINTS` (below, the caller brings it here: :meth:`CloudOnCluster.gather`)."""
    if len(cloud) > ADAPTIVE_DRIVER_POINTS:
        raise InputError(f"{cloud.source}: a build to a tolerance or a stock list measures every point of the cloud "
                         f"in this process (the adaptive planner), and this cloud has {len(cloud):,} points, more than "
                         f"the {ADAPTIVE_DRIVER_POINTS:,} it brings here from the cluster",
                         hint="build it with --layer-height (or --layers) on the cluster, or plan the thicknesses on "
                              "a subsampled copy (thicklayer info --tolerance) and give them as planes")


def build_sliced_on_cluster(build_part, source, scheduler, cluster: dict, slice_params, progress, kw: dict):
    """``build_part(source, scheduler=..., **kw)`` of a cloud (a :class:`~thicklayer.core.types.Cloud`,
    points, a path, a :class:`~thicklayer.distributed.files.CloudOnCluster`) sliced on the cluster: a
    path is read by the workers (:func:`~thicklayer.distributed.files.read_on_cluster`, the defaults of
    ``read_cloud``), the contours at the planes and the planner's sections come from a
    :class:`~thicklayer.distributed.cluster.ClusterSlicer` (on the votes alone, as ``slice --scheduler``),
    the slabs are lofted on the cluster. A cloud on the cluster is measured there (deviation, the share
    left out); with a tolerance or a stock list its points are brought here (at most
    :data:`ADAPTIVE_DRIVER_POINTS`), the planner measuring them."""
    import os

    from ..core.slicer import SliceParams
    from ..core.types import Cloud
    from .cluster import PART_POINTS, ClusterSlicer, cluster_client

    opts = dict(cluster)
    part_points = opts.pop("part_points", None) or PART_POINTS
    client = None if isinstance(scheduler, str) else scheduler
    with cluster_client(scheduler if client is None else "local", opts.get("workers", 2),
                        opts.get("memory_limit", "3GiB"), client) as c:
        if isinstance(source, (str, os.PathLike)):
            from .files import read_on_cluster

            source = read_on_cluster(source, c, part_points=part_points, progress=progress)
        elif not (isinstance(source, Cloud) or getattr(source, "on_cluster", False)):
            from ..core.arguments import as_cloud

            source = as_cloud(source, name="source")
        if (kw.get("tolerance") is not None or kw.get("stock") is not None) and getattr(source, "on_cluster", False):
            adaptive_refusal(source)
            source = source.gather()
        slicer = ClusterSlicer(source, slice_params or SliceParams(close_gaps=True), client=c,
                               part_points=part_points, progress=progress)
        try:
            return build_part(slicer, progress=progress, scheduler=c, cluster=opts, **kw)
        finally:
            slicer.close()


# -- on the worker ------------------------------------------------------------------
_ALLOWED = {"lock": threading.Lock(), "count": 0, "was": None}


@contextmanager
def _children_allowed():
    """Let this (Dask worker) process fork the kernel's time-limited child. Dask's worker processes are
    daemonic, which multiprocessing takes to forbid children lest they outlive it; the kernel's child
    dies with its parent (:func:`thicklayer.children.die_with_parent`). Counted, for a worker of
    several threads: the flag comes back when the last task holding it ends."""
    import multiprocessing

    config = multiprocessing.current_process()._config
    with _ALLOWED["lock"]:
        if _ALLOWED["count"] == 0:
            _ALLOWED["was"] = config.get("daemon")
            config["daemon"] = False
        _ALLOWED["count"] += 1
    try:
        yield
    finally:
        with _ALLOWED["lock"]:
            _ALLOWED["count"] -= 1
            if _ALLOWED["count"] == 0:
                if _ALLOWED["was"] is None:
                    config.pop("daemon", None)
                else:
                    config["daemon"] = _ALLOWED["was"]


def build_task(job: bytes) -> bytes:
    """Runs on a worker: :func:`~thicklayer.kernel.slabs.build_slabs` of a run of planned slabs
    (``job``: the pickled plans and parameters), pickled as
    ``("ok", [(plan, [BRep bytes, ...], volumes, vertices, triangles), ...])``, or a ThickLayerError as
    ``("error", class name, message, hint)`` (raised again by the driver as it was).

    Both ways the task's data is one pickle of bytes: Dask sends numpy arrays as out-of-band buffers
    that can arrive unaligned, which scipy's B-spline evaluation refuses."""
    from ..kernel import occ
    from ..kernel.slabs import build_slabs

    plans, params = pickle.loads(job)
    try:
        with _children_allowed():
            built = build_slabs(plans, params)
    except ThickLayerError as e:
        return pickle.dumps(("error", type(e).__name__, e.message, e.hint))
    return pickle.dumps(("ok", [(b.plan, [occ.to_bytes(s) for s in b.shapes], list(b.volumes), b.vertices,
                                 b.triangles) for b in built]))


# -- in the driver --------------------------------------------------------------------
class Spool:
    """An unnamed temporary file that BRep bytes are appended to and read back from (by offset)."""

    def __init__(self):
        self._file = tempfile.TemporaryFile(prefix="thicklayer-brep-")
        self._lock = threading.Lock()
        self.size = 0
        weakref.finalize(self, self._file.close)  # closed (and gone) with the last slab that reads it

    def put(self, data: bytes) -> tuple[int, int]:
        with self._lock:
            at = self.size
            self._file.seek(at)
            self._file.write(data)
            self._file.flush()
            self.size += len(data)
        return at, len(data)

    def get(self, where: tuple[int, int]) -> bytes:
        at, n = where
        return os.pread(self._file.fileno(), n, at)


class StoredSolids(Sequence):
    """A slab's solids kept as BRep bytes in a :class:`Spool`: a sequence of ``cadquery.Solid``, each
    made from its bytes when it is read (and not kept)."""

    stored = True

    def __init__(self, spool: Spool, places: list[tuple[int, int]]):
        self.spool, self.places = spool, list(places)

    def __len__(self) -> int:
        return len(self.places)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        from ..kernel.occ import cq_solids, from_bytes

        return cq_solids([from_bytes(self.spool.get(self.places[i]))])[0]

    def __repr__(self) -> str:
        return f"StoredSolids({len(self)} solids, {sum(n for _, n in self.places):,} bytes of BRep)"


def run_length(n: int, slots: int, given: int | None = None) -> int:
    """Consecutive slabs per task: ``given``, else about :data:`TASKS_PER_SLOT` tasks per worker thread."""
    if given is not None:
        return given
    return max(1, min(MAX_SLABS_PER_TASK, -(-n // (TASKS_PER_SLOT * max(1, slots)))))


def build_slabs_on_cluster(plans: list, params, progress: ProgressFn = None, *, scheduler="local",
                           workers: int = 2, memory_limit: str = "3GiB", slabs_per_task: int | None = None,
                           part_points: int | None = None) -> list:
    """:func:`thicklayer.kernel.slabs.build_slabs` as Dask tasks: the same ``BuiltSlab`` list (in
    order, empty slabs left out), each one's ``shapes`` a :class:`StoredSolids` instead of OCCT shapes.

    ``scheduler``: ``"local"`` (a LocalCluster of ``workers`` processes of ``memory_limit``, started and
    closed here), ``"tcp://HOST:PORT"`` (a running scheduler) or a ``distributed.Client``.
    ``part_points`` is the slicing's (:func:`build_sliced_on_cluster`), not used here.
    """
    from ..kernel.slabs import BuiltSlab
    from .cluster import cluster_client

    client = None if isinstance(scheduler, str) else scheduler
    plans = [p for p in plans if p.specs]
    spool = Spool()
    built: dict[int, BuiltSlab] = {}
    with cluster_client(scheduler if client is None else "local", workers, memory_limit, client) as c:
        import dask
        from distributed import as_completed
        from distributed.client import FutureCancelledError
        from distributed.scheduler import KilledWorker

        slots = sum(w.get("nthreads", 1) for w in c.scheduler_info(n_workers=-1)["workers"].values())
        per = run_length(len(plans), slots, slabs_per_task)
        runs = [plans[i:i + per] for i in range(0, len(plans), per)]
        # each run's plans go with its task (what lets the scheduler rerun it on another worker)
        with dask.config.set({"distributed.admin.large-graph-warning-threshold": "1TiB"}):
            futures = {c.submit(build_task, pickle.dumps((run, params)), pure=False): k for k, run in enumerate(runs)}
        done = 0
        try:
            for future in as_completed(futures):
                k = futures[future]
                try:
                    answer = pickle.loads(future.result())
                except FutureCancelledError:  # pragma: no cover - the cluster went away under the run
                    raise LoftError("the cluster cancelled the build's tasks (its scheduler or workers went away)",
                                    hint="run again, or without --scheduler") from None
                except KilledWorker:
                    run = runs[k]
                    raise LoftError(f"layers {run[0].index} to {run[-1].index}: every worker that built them died "
                                    "(the kernel crashed, or a worker ran out of memory)",
                                    hint="try sides='slanted' or another layer height; with --scheduler local, a "
                                         "larger --worker-memory") from None
                future.release()
                if answer[0] == "error":
                    from .. import errors

                    _, name, message, hint = answer
                    raise getattr(errors, name, LoftError)(message, hint)
                for plan, blobs, volumes, vertices, triangles in answer[1]:
                    built[plan.index] = BuiltSlab(plan, StoredSolids(spool, [spool.put(b) for b in blobs]),
                                                  volumes, vertices, triangles)
                del answer
                done += len(runs[k])
                report(progress, "slabs", done, len(plans))
        except BaseException:
            c.cancel(list(futures))
            raise
    return [built[p.index] for p in plans]


# -- STEP in batches --------------------------------------------------------------------
#: A STEP entity reference ``#123``, or a quoted string (left as it is: it may hold a ``#``).
_TOKEN = re.compile(r"'(?:[^']|'')*'|#(\d+)")


def _data_section(text: str, where: str) -> tuple[str, str]:
    """(the file up to and including ``DATA;``, the entities after it up to its ``ENDSEC;``)."""
    start = text.find("\nDATA;")
    end = text.rfind("ENDSEC;")
    if start < 0 or end < start:
        raise LoftError(f"{where}: the STEP writer's output has no DATA section")  # a bug, not an input
    return text[:start + 6], text[start + 6:end]


def write_step_batched(path, named_shapes, batch: int | None = None) -> Path:
    """STEP AP214 (mm) of ``(name, shape)`` pairs (any iterable, read one batch at a time), atomically:
    each batch written by OCCT's writer as :func:`thicklayer.kernel.export.write_step` writes a whole
    part, then the batches' entities put in one file, renumbered after each other. The file is one
    product per name, as ``write_step``'s; the driver holds one batch's shapes at a time (``batch``
    slabs, default :data:`STEP_BATCH`)."""
    from ..kernel.export import slab_document, write_xcaf_file
    from ..outputs import atomic_write

    batch = STEP_BATCH if batch is None else batch

    def write(tmp: Path) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as out, \
                tempfile.TemporaryDirectory(prefix="thicklayer-step-") as scratch:
            offset, first, names = 0, True, iter(named_shapes)
            while True:
                chunk = [pair for _, pair in zip(range(batch), names)]
                if not chunk:
                    break
                part = Path(scratch) / "batch.step"
                write_xcaf_file(slab_document(chunk), part, path, "the slabs")
                del chunk
                head, data = _data_section(part.read_text(encoding="utf-8"), str(path))
                if first:
                    out.write(head)
                    first = False
                top = 0

                def renumber(m, base=offset):
                    nonlocal top
                    if m.group(1) is None:
                        return m.group(0)
                    n = int(m.group(1))
                    top = max(top, n)
                    return f"#{n + base}"

                out.write(_TOKEN.sub(renumber, data))
                offset += top
            if first:
                raise LoftError(f"{path}: no slab to write")
            out.write("ENDSEC;\nEND-ISO-10303-21;\n")

    return atomic_write(path, write)
