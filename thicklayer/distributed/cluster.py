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

import time
from dataclasses import asdict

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
#: Widening of a halo that a part found too small, over what it said it needs.
HALO_GROWTH = 1.5


def part_cuts(z: np.ndarray, parts: int, cell: float, origin_z: float) -> np.ndarray:
    """``parts + 1`` increasing cut heights: the z quantiles, snapped down onto the voter grid."""
    q = np.quantile(z, np.linspace(0.0, 1.0, parts + 1))
    cuts = [snap(v, origin_z, cell, up=False) for v in q[1:-1]]
    cuts = np.unique([float(z.min()), *cuts])
    return np.append(cuts[cuts >= z.min()], float(z.max()))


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
    """The parts of one run and the client they go to; widens a part's halo when it asks."""

    def __init__(self, client, cloud: Cloud, cuts: np.ndarray, halo: float, cell: float):
        self.client, self.cloud, self.cuts, self.halo, self.cell = client, cloud, cuts, halo, cell
        self._made: tuple[float, list[Part]] | None = None

    def parts(self) -> list[Part]:
        """The parts at the current halo (made again only when the halo changed). They travel with each
        task rather than being scattered once: a worker lost with scattered data would take the data
        with it, while a task's own arguments let the scheduler rerun it elsewhere."""
        if self._made is None or self._made[0] != self.halo:
            self._made = (self.halo, make_parts(self.cloud, self.cuts, self.halo))
        return self._made[1]

    def map(self, fn, args_of, progress: ProgressFn = None, stage: str = "parts"):
        """``fn(part, *args_of(part))`` for every part, results in part order; halos widened as asked."""
        while True:
            parts = self.parts()
            futures = [self.client.submit(guarded, fn, p, *args_of(p), pure=False) for p in parts]
            out = []
            for i, f in enumerate(futures):
                out.append(f.result())
                report(progress, stage, i + 1, len(futures))
            short = [r.needed for r in out if isinstance(r, HaloTooSmall)]
            if not short:
                return out
            self.halo = snap(max(short) * HALO_GROWTH, 0.0, self.cell, up=True)
            report(progress, f"{stage}: halo widened to {self.halo:.3g} mm", 0, len(futures))


def _positions(part: Part, global_sorted: np.ndarray) -> np.ndarray:
    """Positions in ``part.points`` of the sample points (sorted global indices) in its core."""
    pos = np.searchsorted(part.index, global_sorted)
    ok = pos < len(part.index)
    pos, wanted = pos[ok], global_sorted[ok]
    pos = pos[part.index[pos] == wanted]
    return pos[part.core()[pos]]


def slice_on_cluster(cloud: Cloud, z_values, params: SliceParams | None = None, *, scheduler: str = "local",
                     workers: int = 2, memory_limit: str = "3GiB", part_points: int = PART_POINTS,
                     progress: ProgressFn = None, client=None, resolved: dict | None = None) -> list[Layer]:
    """The layers of ``cloud`` at ``z_values`` (mm, build frame), sliced in parts on a Dask cluster.

    Parameters
    ----------
    cloud : Cloud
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
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:  # pragma: no cover - the test extra has it
        raise InputError("slicing on a cluster needs Dask's distributed",
                         hint="pip install 'thicklayer[cluster]'") from e
    z_values = np.atleast_1d(np.asarray(z_values, float))
    if not np.isfinite(z_values).all():
        raise InputError("z_values must be finite heights in mm")
    if not (isinstance(part_points, int) and part_points >= 1000):
        raise InputError(f"part_points must be a whole number >= 1000, got {part_points!r}")
    own = None
    if client is None:
        if scheduler == "local":
            own = LocalCluster(n_workers=workers, threads_per_worker=1, memory_limit=memory_limit,
                               processes=True, dashboard_address=":0")
            client = Client(own)
        elif isinstance(scheduler, str) and scheduler.startswith("tcp://"):
            client = Client(scheduler)
        else:
            raise InputError(f"scheduler must be 'local' or 'tcp://HOST:PORT', got {scheduler!r}")
    try:
        return _slice(client, cloud, z_values, params or SliceParams(), part_points, progress,
                      {} if resolved is None else resolved)
    finally:
        if own is not None:
            client.close()
            own.close()


def slice_cloud_on_cluster(cloud: Cloud, *, layer_height: float | None = None, layers: int | None = None,
                           z_start: float | None = None, params: SliceParams | None = None,
                           progress: ProgressFn = None, **cluster) -> SliceResult:
    """:func:`thicklayer.core.slicer.slice_cloud` on a cluster (``cluster``: the options of
    :func:`slice_on_cluster`): the same planes, the same contours."""
    t = time.perf_counter()
    z = cloud.points[:, 2]
    zs = slice_heights(float(z.min()), float(z.max()), layer_height, layers, z_start)
    resolved: dict = {}
    out = slice_on_cluster(cloud, zs, params, progress=progress, resolved=resolved, **cluster)
    return SliceResult(out, params=resolved, frame=cloud.frame_dict(),
                       timings={"total": time.perf_counter() - t})


def _slice(client, cloud: Cloud, z_values: np.ndarray, given: SliceParams, part_points: int,
           progress: ProgressFn, resolved: dict) -> list[Layer]:
    pts = cloud.points
    n = len(pts)
    if n < 30:
        raise InputError(f"{cloud.source}: only {n} points; at least 30 are needed to slice")
    z = pts[:, 2]
    n_parts = max(1, int(np.ceil(n / part_points)))
    extent = float(z.max() - z.min())
    # pass 1: the sample statistics, with no voter grid yet (cuts anywhere)
    run = _Run(client, cloud, part_cuts(z, n_parts, 0.0, 0.0), halo=0.05 * extent / n_parts + 1e-9, cell=0.0)
    s_idx, n_idx = spacing_sample(n), noise_sample(n)
    s_sorted, n_sorted = np.sort(s_idx), np.sort(n_idx)
    stats = run.map(sample_stats, lambda p: (_positions(p, s_sorted), _positions(p, n_sorted)), progress,
                    "statistics")
    d = np.concatenate([s[0] for s in stats])
    fits = [s[1] for s in stats if s[1] is not None]
    fits = {key: np.concatenate([f[key] for f in fits]) for key in fits[0]} if fits else None
    if len(d) != len(s_idx) or (0 if fits is None else len(fits["rms"])) != len(n_idx):
        raise RuntimeError("a sample point was answered for by no part, or by two")  # a bug, not an input
    spacing, spacing90 = spacing_from(d, 0.5), spacing_from(d, 0.9)
    noise, tail = noise_from(fits) if fits is not None else (0.0, 0.0)
    weighed = cloud.views is not None and given.incidence_power > 0
    params, robust = resolve_params(given, spacing, spacing90, noise, tail, n, weighed, cloud.source)
    cell, origin = params.voter_spacing, pts.min(axis=0)
    # pass 2: the voter grid (parts cut on it from now on)
    run = _Run(client, cloud, part_cuts(z, n_parts, cell, float(origin[2])),
               halo=snap(max(run.halo, 2.0 * params.separation), 0.0, cell, up=True), cell=cell)
    voxels = sum(run.map(core_voxels, lambda p: (cell, origin), progress, "voter grid"))
    reduce = bool(cell > 0) and not voxels > 0.8 * n
    radii = np.concatenate(run.map(core_radii, lambda p: (params.neighbours, cell, origin, reduce), progress,
                                   "neighbourhoods"))
    if params.band is not None:
        band = float(params.band)
    else:
        band = (1.0 if params.neighbours <= 24 else 0.7) * float(np.median(radii))
    area = float(np.median(np.pi * radii ** 2)) / params.neighbours * n / len(radii)
    whole = WholeCloud(params, robust, spacing, spacing90, noise, tail, band, area, origin, reduce)
    resolved.update(asdict(params), band=band, point_spacing_mm=spacing, noise_mm=noise, noise_tail_share=tail,
                    robust=robust, voters=int(len(radii)), parts=len(run.cuts) - 1, halo_mm=run.halo)
    # pass 3: every part slices the planes of its core; the halo what slice_part will check for
    hops = 2.0 if weighed else 1.0
    reach = band + max(hops * float(np.quantile(radii, 0.999)) if len(radii) else 0.0, 1.5 * params.separation)
    run.halo = max(run.halo, snap(1.05 * reach, 0.0, cell, up=True))
    owner = np.searchsorted(run.cuts[1:-1], z_values, side="right")  # planes past the ends: the end parts
    planes = run.map(slice_part, lambda p: (whole, z_values[owner == p.number]), progress, "contours")
    layers = [layer for part_layers in planes for layer in part_layers]
    layers.sort(key=lambda layer: layer.z)
    if len(layers) != len(z_values):
        raise RuntimeError("a plane was sliced by no part, or by two")
    for i, layer in enumerate(layers):
        layer.index = i
    return layers
