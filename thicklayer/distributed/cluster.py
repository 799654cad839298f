"""Slicing on a Dask cluster: the cloud in parts along the build axis, each part a task.

>>> from thicklayer.distributed.cluster import slice_on_cluster   # doctest: +SKIP
>>> layers = slice_on_cluster(cloud, z_values, scheduler="local", workers=2, memory_limit="3GiB")

``scheduler="local"`` starts a ``distributed.LocalCluster`` on this machine for the call (and
closes it after); ``"tcp://HOST:PORT"`` uses a running scheduler (``dask scheduler`` and
``dask worker`` started by hand, or a Kubernetes/SLURM deployment). A worker lost during the run
costs a retry of its tasks (the scheduler reruns them on another worker), not the run.

The result is the in-process slicer's (:class:`thicklayer.core.slicer.Slicer`), contour for
contour: three light passes over the parts measure what the slicer derives from the whole cloud
(sample statistics, voter grid, band), then one pass slices each part's planes.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..core.planes import slice_heights
from ..core.slicer import SliceParams, resolve_params
from ..core.stats import noise_from, noise_sample, spacing_from, spacing_sample
from ..core.types import Cloud, Layer, SliceResult
from ..errors import InputError
from ..progress import ProgressFn, report
from .parts import (
    HaloTooSmall,
    Part,
    WholeCloud,
    core_radii,
    core_voxels,
    guarded,
    sample_stats,
    slice_part,
    snap,
)

#: Points per part when none is given: a part and its surfels stay well under 1 GiB of a worker.
PART_POINTS = 400_000
#: Seconds to wait for a running scheduler (``tcp://HOST:PORT``) to answer before giving up.
CONNECT_TIMEOUT = 10.0
#: Widening of a halo that a part found too small, over what it said it needs.
HALO_GROWTH = 1.5


def part_cuts(z: np.ndarray, parts: int, cell: float, origin_z: float, zmin: float | None = None,
              zmax: float | None = None) -> np.ndarray:
    """``parts + 1`` increasing cut heights from ``zmin`` to ``zmax`` (``z``'s own by default): the
    quantiles of ``z`` (all the heights, or a sample of them) between, snapped down onto the voter grid."""
    zmin = float(z.min()) if zmin is None else float(zmin)
    zmax = float(z.max()) if zmax is None else float(zmax)
    q = np.quantile(z, np.linspace(0.0, 1.0, parts + 1))
    cuts = [snap(v, origin_z, cell, up=False) for v in q[1:-1]]
    cuts = np.unique([zmin, *cuts])
    cuts = cuts[(cuts >= zmin) & (cuts < zmax)]
    return np.append(cuts if len(cuts) else [zmin], zmax)  # one part at least, also of a cloud of one height


def make_parts(cloud: Cloud, cuts: np.ndarray, halo: float) -> list[Part]:
    z = cloud.points[:, 2]
    parts = []
    for i, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:])):
        top = i == len(cuts) - 2
        keep = np.nonzero((z >= lo - halo) & (z <= hi + halo))[0]
        parts.append(Part(i, float(lo), float(hi), float(halo), cloud.points[keep], keep,
                          None if cloud.views is None else cloud.views[keep],
                          None if cloud.normals is None else cloud.normals[keep],
                          bottom=lo - halo <= z.min(), top=hi + halo >= z.max(), last=top,
                          source=cloud.source))
    return parts


class _Run:
    """The parts of one run and the client they go to; widens a part's halo when it asks.

    ``parts_of(cuts, halo)`` makes the parts: :class:`Part` objects, or futures of them on the cluster."""

    def __init__(self, client, parts_of, cuts: np.ndarray, halo: float, cell: float):
        self.client, self.parts_of, self.cuts, self.halo, self.cell = client, parts_of, cuts, halo, cell
        self._made: tuple[float, list] | None = None

    def parts(self) -> list:
        """The parts at the current halo (made again only when the halo changed). They are futures, not
        scattered data: a worker lost with scattered data would take the data with it, while a future's
        task lets the scheduler make it again elsewhere."""
        if self._made is None or self._made[0] != self.halo:
            self._made = None  # the old parts go before the new ones are made
            self._made = (self.halo, self.parts_of(self.cuts, self.halo))
        return self._made[1]

    def map(self, fn, args_of, progress: ProgressFn = None, stage: str = "parts", which=None):
        """``fn(part, *args_of(i))`` for every part ``i`` (or those of ``which``), results in part order;
        halos widened as asked."""
        while True:
            parts = self.parts()
            asked = range(len(parts)) if which is None else which
            futures = [self.client.submit(guarded, fn, parts[i], *args_of(i), pure=False) for i in asked]
            out = []
            for i, f in enumerate(futures):
                out.append(f.result())
                report(progress, stage, i + 1, len(futures))
            short = [r.needed for r in out if isinstance(r, HaloTooSmall)]
            if not short:
                return out
            self.halo = snap(max(short) * HALO_GROWTH, 0.0, self.cell, up=True)
            report(progress, f"{stage}: halo widened to {self.halo:.3g} mm", 0, len(futures))


    def map_kept(self, fn, args_of, summary, progress: ProgressFn = None, stage: str = "parts"):
        """As :meth:`map`, the results left on the cluster: ``(futures, [summary(result) ...])``, the
        summaries (small) brought back."""
        while True:
            parts = self.parts()
            futures = [self.client.submit(guarded, fn, p, *args_of(i), pure=False) for i, p in enumerate(parts)]
            out = []
            for i, f in enumerate([self.client.submit(_unless_short, summary, f, pure=False) for f in futures]):
                out.append(f.result())
                report(progress, stage, i + 1, len(futures))
            short = [r.needed for r in out if isinstance(r, HaloTooSmall)]
            if not short:
                return futures, out
            self.halo = snap(max(short) * HALO_GROWTH, 0.0, self.cell, up=True)
            report(progress, f"{stage}: halo widened to {self.halo:.3g} mm", 0, len(futures))


def part_count(client, n: int, part_points: int) -> int:
    """Parts for ``n`` points: about ``part_points`` each, as many as the cluster runs at once or a
    multiple of that (3 parts on 2 workers take two rounds, 4 parts of 3/4 the size take the time of 3/2)."""
    slots = sum(w.get("nthreads", 1) for w in client.scheduler_info(n_workers=-1)["workers"].values()) or 1
    parts = max(1, int(np.ceil(n / part_points)))
    return int(np.ceil(parts / slots)) * slots


def _reach_guess(spacing90: float, k: int) -> float:
    """A halo for the voter grid's passes likely to be the contours' too (the neighbourhoods' surfels are
    kept with the parts only while the parts stay): about what the band and twice the widest
    neighbourhoods reach on a surface sampled at ``spacing90``, whose k-neighbourhoods have a radius of
    about ``spacing90 sqrt(k / pi) / 0.55``. Too small costs remaking the parts, not the result."""
    return 5.0 * spacing90 * math.sqrt(k / math.pi)


def _unless_short(fn, result):
    return result if isinstance(result, HaloTooSmall) else fn(result)


def _sorted(values: np.ndarray) -> np.ndarray:
    return np.sort(np.asarray(values, dtype=np.float64))


def _extent(values: np.ndarray) -> dict:
    """Count and range of sorted values."""
    return {"n": len(values), "lo": float(values[0]) if len(values) else np.inf,
            "hi": float(values[-1]) if len(values) else -np.inf}


def _count_below(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.searchsorted(values, edges, side="left")


def _between(values: np.ndarray, a: float, b: float) -> np.ndarray:
    return values[np.searchsorted(values, a, "left"):np.searchsorted(values, b, "left")]


#: Bins of one round of :func:`order_statistics`, and the most values it gathers in the end.
ORDER_BINS, ORDER_GATHER = 4096, 100_000


def order_statistics(client, sorted_futures: list, extents: list[dict], ranks) -> list[float]:
    """The values of ranks ``ranks`` (0-based) among all the values of sorted arrays on the cluster
    (``extents``: their :func:`_extent`), exactly, without bringing them to the driver: the values below
    bin edges are counted in rounds until one bin holds few enough, whose values are gathered."""
    n = sum(e["n"] for e in extents)
    out = []
    for k in ranks:
        if not 0 <= k < n:
            raise ValueError(f"rank {k} of {n} values")  # a bug, not an input
        a = min(e["lo"] for e in extents)
        b = float(np.nextafter(max(e["hi"] for e in extents), np.inf))
        while True:
            edges = np.linspace(a, b, ORDER_BINS + 1)
            counts = np.sum(client.gather([client.submit(_count_below, f, edges, pure=False)
                                           for f in sorted_futures]), axis=0)
            j = int(np.searchsorted(counts, k, side="right")) - 1  # counts[j] <= k < counts[j + 1]
            a, b, below = float(edges[j]), float(edges[j + 1]), int(counts[j])
            if counts[j + 1] - counts[j] <= ORDER_GATHER or not np.nextafter(a, np.inf) < b:
                vals = np.sort(np.concatenate(client.gather([client.submit(_between, f, a, b, pure=False)
                                                             for f in sorted_futures])))
                out.append(float(vals[k - below]))
                break
    return out


def _positions(part: Part, global_sorted: np.ndarray) -> np.ndarray:
    """Positions in ``part.points`` of the sample points (sorted global indices) in its core."""
    pos = np.searchsorted(part.index, global_sorted)
    ok = pos < len(part.index)
    pos, wanted = pos[ok], global_sorted[ok]
    pos = pos[part.index[pos] == wanted]
    return pos[part.core()[pos]]


def _core_radii_sorted(part: Part, k: int, cell: float, origin: np.ndarray, reduce: bool, fit) -> np.ndarray:
    return _sorted(core_radii(part, k, cell, origin, reduce, fit))


def _sample_statistics(stats: list, n_spacing: int, n_noise: int) -> tuple[float, float, float, float]:
    """Spacing (median, 90 %), noise and its tail share from the parts' answers for the sample points."""
    d = np.concatenate([s[0] for s in stats])
    fits = [s[1] for s in stats if s[1] is not None]
    fits = {key: np.concatenate([f[key] for f in fits]) for key in fits[0]} if fits else None
    if len(d) != n_spacing or (0 if fits is None else len(fits["rms"])) != n_noise:
        raise RuntimeError("a sample point was answered for by no part, or by two")  # a bug, not an input
    noise, tail = noise_from(fits) if fits is not None else (0.0, 0.0)
    return spacing_from(d, 0.5), spacing_from(d, 0.9), noise, tail


def _stats_at(part: Part, spacing_sorted: np.ndarray, noise_sorted: np.ndarray):
    """:func:`sample_stats` of the sample points (sorted global indices) in the part's core."""
    return sample_stats(part, _positions(part, spacing_sorted), _positions(part, noise_sorted))


@dataclass(frozen=True)
class ClusterFacts:
    """What the driver knows of a whole cloud: the count, the build-frame bounds, a sample of heights
    (the parts' cuts are its quantiles), whether there are view directions, the name."""

    n: int
    lo: np.ndarray
    hi: np.ndarray
    z_sample: np.ndarray
    views: bool
    source: str


def _cloud_facts(cloud: Cloud) -> ClusterFacts:
    pts = cloud.points
    return ClusterFacts(len(pts), pts.min(axis=0), pts.max(axis=0), pts[:, 2], cloud.views is not None, cloud.source)


@contextmanager
def worker_environment():
    """Dask's configuration for the worker processes a ``LocalCluster`` started in it spawns, without
    ``MALLOC_TRIM_THRESHOLD_``: Dask sets it (to give freed memory back to the system at once), and
    glibc then puts every allocation of 128 kB or more in pages of its own, mapped and zeroed anew
    each time: the fits' temporaries (megabytes a chunk) ran 1.4 to 1.6 times slower than in this
    process (a part's neighbourhoods, alternated on one worker and here; without it 0.9 times).
    The results are the same. (A cluster started by hand: start its workers with
    ``DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON='{}'``.)"""
    import os

    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    dasks = env.pop("MALLOC_TRIM_THRESHOLD_", None)
    # a nanny puts its variables in this process's environment (its children inherit them), where
    # a later nanny takes them over its configuration: Dask's value is left out while this cluster
    # spawns its workers (a value of the user's own is kept)
    was = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    ours = was is not None and dasks is not None and was == str(dasks)
    if ours:
        del os.environ["MALLOC_TRIM_THRESHOLD_"]
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
            yield
    finally:
        if ours:
            os.environ["MALLOC_TRIM_THRESHOLD_"] = was


@contextmanager
def cluster_client(scheduler: str = "local", workers: int = 2, memory_limit: str = "3GiB", client=None):
    """A ``distributed.Client``: ``client`` itself, a new ``LocalCluster``'s (``"local"``, closed after),
    or a running scheduler's (``"tcp://HOST:PORT"``)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:  # pragma: no cover - the test extra has it
        raise InputError("slicing on a cluster needs Dask's distributed",
                         hint="pip install 'thicklayer[cluster]'") from e
    if client is not None:
        yield client
        return
    if scheduler == "local":
        try:
            from dask.utils import parse_bytes

            parse_bytes(memory_limit)
        except (TypeError, ValueError):
            raise InputError(f"--worker-memory / memory_limit must be a size like '3GiB' or '800MB', got "
                             f"{memory_limit!r}") from None
        with worker_environment(), LocalCluster(n_workers=workers, threads_per_worker=1, memory_limit=memory_limit,
                                                processes=True, dashboard_address=":0") as own, Client(own) as c:
            yield c
    elif isinstance(scheduler, str) and scheduler.startswith("tcp://"):
        try:
            c = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered within {CONNECT_TIMEOUT:g} s "
                             f"({type(e).__name__})",
                             hint="start one (dask scheduler; dask worker tcp://HOST:8786), check the address "
                                  "and port, or use --scheduler local") from None
        with c:
            yield c
    else:
        raise InputError(f"scheduler must be 'local' or 'tcp://HOST:PORT', got {scheduler!r}")


def slice_on_cluster(cloud: Cloud, z_values, params: SliceParams | None = None, *, scheduler: str = "local",
                     workers: int = 2, memory_limit: str = "3GiB", part_points: int = PART_POINTS,
                     progress: ProgressFn = None, client=None, resolved: dict | None = None) -> list[Layer]:
    """The layers of ``cloud`` at ``z_values`` (mm, build frame), sliced in parts on a Dask cluster.

    Parameters
    ----------
    cloud : Cloud, or CloudOnCluster (:func:`thicklayer.distributed.files.read_on_cluster`)
    z_values : array of float, mm
    params : SliceParams, optional
        As for :class:`~thicklayer.core.slicer.Slicer`; ``None`` fields are derived from the whole cloud.
    scheduler : ``"local"`` or ``"tcp://HOST:PORT"``
    workers, memory_limit : for ``"local"``: worker processes (one thread each) and each one's limit.
    part_points : int
        About how many points a part's core holds.
    client : distributed.Client, optional
        Use this client (its cluster) instead of ``scheduler``.
    resolved : dict, optional
        Filled with the parameters used (as ``Slicer.resolved``).
    """
    z_values = np.atleast_1d(np.asarray(z_values, float))
    if not np.isfinite(z_values).all():
        raise InputError("z_values must be finite heights in mm")
    if not (isinstance(part_points, int) and part_points >= 1000):
        raise InputError(f"part_points must be a whole number >= 1000, got {part_points!r}")
    with cluster_client(scheduler, workers, memory_limit, client) as c:
        facts, parts_of = _facts_and_parts(cloud, c)
        # the implicit check orients the surfels of the whole cloud at once (one spanning tree);
        # a part cannot, so the cluster slices on the votes alone (the parameters say so)
        given = replace(params or SliceParams(), implicit_check=False)
        return _slice(c, facts, parts_of, z_values, given, part_points, progress,
                      {} if resolved is None else resolved)


def _facts_and_parts(cloud, client):
    """The facts of a cloud (a :class:`Cloud`, or one on the cluster:
    :class:`~thicklayer.distributed.files.CloudOnCluster`) and its parts' maker."""
    if isinstance(cloud, Cloud):
        # each part sent once and held by a worker for every pass (with its k-d tree); a worker lost
        # with it costs a resending (the scheduler keeps the task that made it)
        return _cloud_facts(cloud), lambda cuts, halo: hold_on_cluster(client, make_parts(cloud, cuts, halo))
    return cloud.facts(), cloud.parts_of


def hold_on_cluster(client, parts: list[Part]) -> list:
    """Futures of ``parts``, each sent once (Dask's warning that a task's arguments are large is about
    sending them with every task: these are the one sending)."""
    import dask

    with dask.config.set({"distributed.admin.large-graph-warning-threshold": "1TiB"}):
        return [client.submit(_held, p, pure=False) for p in parts]


def _held(part: Part) -> Part:
    return part


def slice_cloud_on_cluster(cloud: Cloud, *, layer_height: float | None = None, layers: int | None = None,
                           z_start: float | None = None, params: SliceParams | None = None,
                           progress: ProgressFn = None, **cluster) -> SliceResult:
    """:func:`thicklayer.core.slicer.slice_cloud` on a cluster (``cluster``: the options of
    :func:`slice_on_cluster`): the same planes, the same contours."""
    t = time.perf_counter()
    lo, hi = (cloud.points[:, 2].min(), cloud.points[:, 2].max()) if isinstance(cloud, Cloud) else \
        (cloud.lo[2], cloud.hi[2])
    zs = slice_heights(float(lo), float(hi), layer_height, layers, z_start)
    resolved: dict = {}
    out = slice_on_cluster(cloud, zs, params, progress=progress, resolved=resolved, **cluster)
    return SliceResult(out, params=resolved, frame=cloud.frame_dict(),
                       timings={"total": time.perf_counter() - t})


def _slice(client, facts: ClusterFacts, parts_of, z_values: np.ndarray, given: SliceParams, part_points: int,
           progress: ProgressFn, resolved: dict) -> list[Layer]:
    run, whole = _prepare(client, facts, parts_of, given, part_points, progress, resolved)
    return _slice_planes(run, whole, z_values, progress)


def _prepare(client, facts: ClusterFacts, parts_of, given: SliceParams, part_points: int, progress: ProgressFn,
             resolved: dict) -> tuple[_Run, WholeCloud]:
    """Passes 1 and 2 (what the slicer derives from the whole cloud): the parts (held on the cluster, at
    the halo the contours pass checks for) and the :class:`WholeCloud` every part slices with."""
    n = facts.n
    if n < 30:
        raise InputError(f"{facts.source}: only {n} points; at least 30 are needed to slice")
    z = facts.z_sample
    n_parts = part_count(client, n, part_points)
    zmin, zmax = float(facts.lo[2]), float(facts.hi[2])
    extent = zmax - zmin
    # pass 1: the sample statistics, with no voter grid yet (cuts anywhere)
    run = _Run(client, parts_of, part_cuts(z, n_parts, 0.0, 0.0, zmin, zmax), halo=0.05 * extent / n_parts + 1e-9,
               cell=0.0)
    s_idx, n_idx = spacing_sample(n), noise_sample(n)
    s_sorted, n_sorted = np.sort(s_idx), np.sort(n_idx)
    stats, _ = run.map_kept(_stats_at, lambda i: (s_sorted, n_sorted), len, progress, "statistics")
    # the statistics from the sample's answers, on a worker (the noise fits are large beside a small cloud)
    spacing, spacing90, noise, tail = client.submit(_sample_statistics, stats, len(s_idx), len(n_idx),
                                                    pure=False).result()
    del stats
    weighed = facts.views and given.incidence_power > 0
    params, robust = resolve_params(given, spacing, spacing90, noise, tail, n, weighed, facts.source)
    cell, origin = params.voter_spacing, np.asarray(facts.lo, float)
    # pass 2: the voter grid (parts cut on it from now on)
    run = _Run(client, parts_of, part_cuts(z, n_parts, cell, float(origin[2]), zmin, zmax),
               halo=snap(max(run.halo, 2.0 * params.separation, _reach_guess(spacing90, params.neighbours)), 0.0, cell,
                         up=True), cell=cell)
    voxels = sum(run.map(core_voxels, lambda i: (cell, origin), progress, "voter grid"))
    reduce = bool(cell > 0) and not voxels > 0.8 * n
    fit = None if facts.views and params.incidence_power > 0 else (params.attenuation, params.ridge, robust)
    radii, sizes = run.map_kept(_core_radii_sorted, lambda i: (params.neighbours, cell, origin, reduce, fit),
                                _extent, progress, "neighbourhoods")
    voters = sum(e["n"] for e in sizes)
    r_mid = np.array(order_statistics(client, radii, sizes, sorted({(voters - 1) // 2, voters // 2}))
                     if voters else [np.nan])
    r_far = order_statistics(client, radii, sizes, [min(voters - 1, int(np.ceil(0.999 * (voters - 1))))])[0] \
        if voters else 0.0
    del radii
    # np.median of all the radii (of their circles' areas) is that of the two middle ones (of theirs)
    if params.band is not None:
        band = float(params.band)
    else:
        band = (1.0 if params.neighbours <= 24 else 0.7) * float(np.median(np.resize(r_mid, 2)))
    area = float(np.median(np.pi * np.resize(r_mid, 2) ** 2)) / params.neighbours * n / voters
    whole = WholeCloud(params, robust, spacing, spacing90, noise, tail, band, area, origin, reduce)
    resolved.update(asdict(params), band=band, point_spacing_mm=spacing, noise_mm=noise, noise_tail_share=tail,
                    robust=robust, voters=int(voters), parts=len(run.cuts) - 1, halo_mm=run.halo)
    # the contours pass: the halo what slice_part will check for
    hops = 2.0 if weighed else 1.0
    reach = band + max(hops * r_far, 1.5 * params.separation)  # r_far: at least the radii's 0.999 quantile
    run.halo = max(run.halo, snap(1.05 * reach, 0.0, cell, up=True))
    return run, whole


def _slice_planes(run: _Run, whole: WholeCloud, z_values: np.ndarray, progress: ProgressFn) -> list[Layer]:
    """Pass 3: every part slices the planes of its core (only the parts that own a plane are asked)."""
    owner = np.searchsorted(run.cuts[1:-1], z_values, side="right")  # planes past the ends: the end parts
    asked = sorted(set(owner.tolist()))
    planes = run.map(slice_part, lambda i: (whole, z_values[owner == i]), progress, "contours", which=asked)
    layers = [layer for part_layers in planes for layer in part_layers]
    layers.sort(key=lambda layer: layer.z)
    if len(layers) != len(z_values):
        raise RuntimeError("a plane was sliced by no part, or by two")
    for i, layer in enumerate(layers):
        layer.index = i
    return layers


class ClusterSlicer:
    """A slicer whose cloud and work are on a Dask cluster: ``slice_at(z_values)`` as
    :class:`~thicklayer.core.slicer.Slicer`'s, contour for contour (on the votes alone: no implicit
    check, see :func:`slice_on_cluster`), for ``build_part`` (its planes and its planner's sections).

    What the slicer derives from the whole cloud (passes 1 and 2 of :func:`slice_on_cluster`) is
    measured once, at the first ``slice_at`` (or the first look at ``params`` / ``resolved``); the parts
    (their k-d trees and surfels) stay on the workers until :meth:`close`, and each ``slice_at`` asks
    only the parts that own one of its planes.

    ``cloud``: a :class:`~thicklayer.core.types.Cloud` (sent to the workers part by part) or a
    :class:`~thicklayer.distributed.files.CloudOnCluster` (never in this process). ``client``: a
    ``distributed.Client``, open for as long as the slicer is used.
    """

    def __init__(self, cloud, params: SliceParams | None = None, *, client, part_points: int = PART_POINTS,
                 progress: ProgressFn = None):
        if not (isinstance(part_points, int) and part_points >= 1000):
            raise InputError(f"part_points must be a whole number >= 1000, got {part_points!r}")
        if params is not None and not isinstance(params, SliceParams):
            raise InputError(f"slice_params must be a SliceParams or None, got a {type(params).__name__}")
        self.cloud, self.client, self.progress, self.part_points = cloud, client, progress, part_points
        self._given = replace(params or SliceParams(), implicit_check=False)
        self._ready: tuple | None = None
        self._resolved: dict = {}
        self.timings: dict = {}

    def _prepared(self) -> tuple:
        if self._ready is None:
            t = time.perf_counter()
            facts, parts_of = _facts_and_parts(self.cloud, self.client)
            self._ready = _prepare(self.client, facts, parts_of, self._given, self.part_points, self.progress,
                                   self._resolved)
            self.timings["whole_cloud"] = time.perf_counter() - t
        return self._ready

    @property
    def params(self) -> SliceParams:
        """The parameters used (resolved: no None left)."""
        return self._prepared()[1].params

    @property
    def resolved(self) -> dict:
        """As ``Slicer.resolved``: the parameters used and the whole cloud's figures."""
        self._prepared()
        return self._resolved

    @property
    def parts(self) -> list:
        """The parts' futures (on the cluster), at the halo of the last pass."""
        return self._prepared()[0].parts()

    def slice_at(self, z_values, workers=None) -> list[Layer]:
        """The layers at ``z_values`` (mm, build frame); ``workers`` is ignored (the cluster's)."""
        z_values = np.atleast_1d(np.asarray(z_values, float))
        if not np.isfinite(z_values).all():
            raise InputError("z_values must be finite heights in mm")
        if not len(z_values):
            return []
        run, whole = self._prepared()
        return _slice_planes(run, whole, z_values, self.progress)

    def close(self) -> None:
        """Let the cluster drop the parts (made again if the slicer is used after)."""
        if self._ready is not None:
            self._ready[0]._made = None
