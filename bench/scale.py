"""Scale benchmark: slicing on a local Dask cluster against the in-process slicer.

Every case on one torus cloud (Torus(55, 25) standing on its side, so that parts along the build
axis have a real height), made here with a fixed seed; the same planes in both runs:

* identity: the cluster's contours against the in-process ones (count, flags, control points; the
  worst difference, mm; the target is <= 1e-6);
* time per point: the cluster's wall time over the in-process wall time (target <= 1.3), driver
  peak memory (the process's ``ru_maxrss``, target <= 1 GiB at 10M) and each worker's peak;
* weak scaling: 1 worker with N points against 2 workers with 2N points (the same parts' size);
* from the measured per-part cost, the time on paper for 1e9 points on 32 workers of 8 cores.

Each run is a fresh process (so peaks belong to it). Timings on a shared machine drift: the two
runs of a pair are measured back to back. Usage::

    python bench/scale.py [--points 2000000] [--planes 500] [--part-points 400000] [--no-inprocess]
                          [--from-file] [--no-weak]

``--build [--slabs 200] [--workers 2] [--sides slanted]``: building instead of slicing, a tall
ellipsoid in ``--slabs`` slabs built in process and on a local cluster (``build_part(scheduler=...)``): both
builds' wall times, STEP + STL export times, the driver's peak, and the two parts compared
(volume, slabs, genus, deviation, STEP read back, STL bytes).

``--from-file`` writes the cloud to a binary PLY a million points at a time (never whole in memory)
and times reading it too; the cluster's workers read it, so the driver's peak is that of a driver
that never holds the cloud (``--points 10000000 --planes 500 --from-file --no-inprocess``: the
10M-point run). Each cluster run prints its stages' wall times (driver's clock).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def cloud_points(n: int, seed: int = 0) -> np.ndarray:
    from thicklayer.core.analytic import Torus

    return Torus(55.0, 25.0, axis="x").sample(n, noise=0.02, seed=seed)


#: ``--read-only``: the cluster run stops after reading and cleaning the file (for a cloud too large
#: to slice in the time there is; its figures are then those of the reading alone).
READ_ONLY = "--read-only" in sys.argv

#: Points generated and written at a time by :func:`write_cloud` (the driver never holds more).
WRITE_CHUNK = 1_000_000


def write_cloud(path: Path, n: int, seed: int = 0) -> None:
    """The bench's torus as a binary PLY of ``n`` float64 points, generated and written a chunk at a
    time (chunk k drawn with seed ``seed + k``), never whole in memory."""
    if path.exists() and path.stat().st_size > 0 and path.with_suffix(".n").exists() and \
            path.with_suffix(".n").read_text() == f"{n} {seed}":
        return  # made before
    with open(path, "wb") as f:
        f.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty double x\n"
                f"property double y\nproperty double z\nend_header\n".encode())
        for k, a in enumerate(range(0, n, WRITE_CHUNK)):
            f.write(np.ascontiguousarray(cloud_points(min(WRITE_CHUNK, n - a), seed + k), "<f8").tobytes())
    path.with_suffix(".n").write_text(f"{n} {seed}")


class Stages:
    """A progress callback noting when each stage is first and last heard of (driver's clock)."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.perf_counter() - self.t0
        stage = stage.split(":")[0]
        self.first.setdefault(stage, now)
        self.last[stage] = now

    def seconds(self) -> dict[str, float]:
        """Each stage's wall time: from the end of the one before to its own end."""
        out, prev = {}, 0.0
        for stage in sorted(self.last, key=self.last.get):
            out[stage] = self.last[stage] - prev
            prev = self.last[stage]
        return out


def one_run(mode: str, n: int, planes: int, workers: int, part_points: int, out: str, source: str | None) -> None:
    """One measured run in this process; writes its layers (npz) and figures (json) to ``out``.
    ``source``: a PLY file to read (in-process: read_cloud; cluster: the workers read it), else the
    cloud is made in memory."""
    from thicklayer.core.io import cloud_from_array, read_cloud
    from thicklayer.core.slicer import SliceParams, Slicer

    t = time.perf_counter()
    stages = Stages()
    workers_peak, timings = [], {}
    if mode == "inprocess":
        cloud = read_cloud(source) if source else cloud_from_array(cloud_points(n), recenter=False)
        t_read = time.perf_counter() - t
        z = cloud.points[:, 2]
        zs = z.min() + (np.arange(planes) + 0.5) * (z.max() - z.min()) / planes
        t = time.perf_counter()
        slicer = Slicer(cloud, SliceParams(implicit_check=False))  # what the cluster slices with: the votes alone
        layers = slicer.slice_at(zs)
        wall = time.perf_counter() - t + (t_read if source else 0.0)
        timings = {"reading": t_read, **slicer.timings}
    else:
        import distributed

        from thicklayer.distributed.cluster import slice_on_cluster, worker_environment
        from thicklayer.distributed.files import read_on_cluster

        with worker_environment(), distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                            memory_limit="3GiB", dashboard_address=":0") as lc, \
                distributed.Client(lc) as c:
            if source:
                t = time.perf_counter()
                stages = Stages()
                cloud = read_on_cluster(source, c, part_points=part_points, progress=stages)
            else:
                cloud = cloud_from_array(cloud_points(n), recenter=False)
                t = time.perf_counter()
                stages = Stages()
            lo, hi = (cloud.lo[2], cloud.hi[2]) if source else (cloud.points[:, 2].min(), cloud.points[:, 2].max())
            zs = lo + (np.arange(planes) + 0.5) * (hi - lo) / planes
            layers = [] if READ_ONLY else slice_on_cluster(cloud, zs, client=c, part_points=part_points,
                                                           progress=stages)
            wall = time.perf_counter() - t
            timings = stages.seconds()
            workers_peak = list(c.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024).values())
    flat = {}
    for i, layer in enumerate(layers):
        for j, c in enumerate(layer.contours):
            flat[f"{i}_{j}"] = np.asarray(c.control_points)
            flat[f"{i}_{j}_flags"] = np.array([c.closed, c.hole])
    np.savez(out + ".npz", **flat)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    Path(out + ".json").write_text(json.dumps({"mode": mode, "points": n, "planes": planes, "workers": workers,
                                               "wall_s": wall, "driver_peak_bytes": peak,
                                               "worker_peak_bytes": workers_peak, "timings_s": timings,
                                               "source": source,
                                               "contours": sum(len(x.contours) for x in layers)}))


def run(mode, n, planes, workers, part_points, tag, source=None) -> dict:
    out = str(ROOT / "bench" / "results" / f"scale_{tag}")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, __file__, "--one", mode, "--points", str(n), "--planes", str(planes),
                    "--workers", str(workers), "--part-points", str(part_points), "--out", out,
                    *(["--source", str(source)] if source else []), *(["--read-only"] if READ_ONLY else [])],
                   check=True)
    return {**json.loads(Path(out + ".json").read_text()), "out": out}


def _breakdown(r: dict) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in r["timings_s"].items() if v >= 0.05) + " s"


def worst_difference(a: str, b: str) -> float:
    x, y = np.load(a + ".npz"), np.load(b + ".npz")
    if sorted(x.files) != sorted(y.files):
        return float("inf")
    return max([float(np.abs(x[k].astype(float) - y[k].astype(float)).max()) for k in x.files] or [0.0])


def build_cloud(slabs: int, seed: int = 0) -> tuple[np.ndarray, float]:
    """A tall ellipsoid (semi-axes 30, 20 mm and 3 mm of height per slab) sampled at about 1.5 mm, and
    the layer height that cuts it into ``slabs`` slabs."""
    from thicklayer.core.analytic import Ellipsoid

    c = 3.0 * slabs / 2.0
    n = int(2.5 * np.pi * 25.0 * 2.0 * c / 1.5 ** 2 * 1.2)
    return Ellipsoid(30.0, 20.0, c).sample(n, noise=0.01, seed=seed), 2.0 * c / slabs


def _heap_in_use() -> int:
    """Bytes malloc has handed out and not had back (glibc's mallinfo2: C++ shapes included; the
    resident size does not show them, freed heap being reused)."""
    import ctypes

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                           "usmblks", "fsmblks", "uordblks", "fordblks",
                                                           "keepcost")]

    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = MallInfo2
    info = libc.mallinfo2()
    return int(info.uordblks + info.hblkhd)


def one_build(mode: str, slabs: int, workers: int, out: str, sides: str = "slanted") -> None:
    """One measured build (``mode`` build-inprocess or build-cluster) in this process: the build, its
    STEP and STL, the deviation; figures to ``out``.json. The driver's peak is ``ru_maxrss`` (with the
    LocalCluster's scheduler, which runs in this process); the workers' peaks come from the workers."""
    from thicklayer.build import build_part
    from thicklayer.core.io import cloud_from_array
    from thicklayer.kernel import load

    load()  # the CAD kernel imported before the clock starts, here and (below) on the workers
    pts, h = build_cloud(slabs)
    cloud = cloud_from_array(pts, recenter=False)
    workers_peak: list = []
    t = time.perf_counter()
    if mode == "build-inprocess":
        from thicklayer.core.slicer import SliceParams

        # what a cluster build slices with: the votes alone
        part = build_part(cloud, layer_height=h, sides=sides, slice_params=SliceParams(close_gaps=True,
                                                                                        implicit_check=False))
        wall = time.perf_counter() - t
        t = time.perf_counter()
        part.export_step(out + ".step")
        part.export_stl(out + ".stl")
        t_out = time.perf_counter() - t
    else:
        import distributed

        from thicklayer.distributed.cluster import worker_environment

        with worker_environment(), distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                            memory_limit="3GiB", dashboard_address=":0") as lc, \
                distributed.Client(lc) as c:
            c.run(load)
            t = time.perf_counter()  # the cluster's start not counted (a running cluster would be used)
            part = build_part(cloud, layer_height=h, sides=sides, scheduler=c)
            wall = time.perf_counter() - t
            workers_peak = list(c.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024).values())
        t = time.perf_counter()
        part.export_step(out + ".step")
        part.export_stl(out + ".stl")
        t_out = time.perf_counter() - t
    dev = part.deviation(cloud).overall
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    meshes = sum(s.mesh_vertices.nbytes + s.mesh_triangles.nbytes for s in part.slabs)
    spool = getattr(getattr(part.slabs[0].solids, "spool", None), "size", 0)
    shapes = 0
    if spool:  # what holding every slab's shapes, as the in-process part does, would add here
        before = _heap_in_use()
        held = [list(s.solids) for s in part.slabs]
        shapes = _heap_in_use() - before
        del held
    Path(out + ".json").write_text(json.dumps({
        "mode": mode, "points": len(pts), "slabs": len(part.slabs), "wall_s": wall, "exports_s": t_out,
        "timings_s": {k: v for k, v in part.timings.items()}, "volume": part.volume, "genus": part.genus,
        "deviation": dev, "driver_peak_bytes": peak, "worker_peak_bytes": workers_peak,
        "mesh_bytes": meshes, "spool_bytes": spool, "all_shapes_bytes": shapes, "warnings": part.warnings}))


def step_volume(path: str) -> float:
    from thicklayer.kernel.export import read_step
    from thicklayer.kernel.occ import cq_solids

    return float(sum(s.Volume() for _, shape in read_step(path) for s in cq_solids([shape])))


def build_main(a) -> None:
    """``--build``: the same part built in process and on a local cluster, side by side."""
    mib = 1024 ** 2
    rows = {}
    for mode in ("build-inprocess", "build-cluster"):
        out = str(ROOT / "bench" / "results" / f"scale_{mode}")
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, __file__, "--one", mode, "--slabs", str(a.slabs), "--workers",
                        str(a.workers), "--out", out, "--sides", a.sides], check=True)
        rows[mode] = r = {**json.loads(Path(out + ".json").read_text()), "out": out}
        t = r["timings_s"]
        print(f"{mode}: {r['slabs']} slabs from {r['points']:,} points: build {r['wall_s']:.1f} s (slicing "
              f"{t['slicing']:.1f}, planning {t['planning']:.1f}, kernel {t['kernel']:.1f}, union {t['union']:.1f}), "
              f"STEP + STL {r['exports_s']:.1f} s; driver peak {r['driver_peak_bytes'] / mib:.0f} MiB (meshes "
              f"{r['mesh_bytes'] / mib:.0f} MiB, BRep spool on disk {r['spool_bytes'] / mib:.0f} MiB"
              + (f"; every slab's shapes loaded at once would add {r['all_shapes_bytes'] / mib:.0f} MiB"
                 if r["spool_bytes"] else "") + ")"
              + (f", workers' peaks {', '.join(f'{w / mib:.0f}' for w in r['worker_peak_bytes'])} MiB"
                 if r["worker_peak_bytes"] else ""))
    ip, cl = rows["build-inprocess"], rows["build-cluster"]
    sv = [step_volume(r["out"] + ".step") for r in (ip, cl)]
    same_stl = Path(ip["out"] + ".stl").read_bytes() == Path(cl["out"] + ".stl").read_bytes()
    print(f"cluster / in-process: build time {cl['wall_s'] / ip['wall_s']:.2f}, kernel time "
          f"{cl['timings_s']['kernel'] / ip['timings_s']['kernel']:.2f}; volume difference "
          f"{abs(cl['volume'] / ip['volume'] - 1):.2g} (relative), slabs {ip['slabs']} / {cl['slabs']}, genus "
          f"{ip['genus']} / {cl['genus']}, deviation max {ip['deviation']['max']:.4f} / {cl['deviation']['max']:.4f} mm, "
          f"STEP read back {sv[0]:.6g} / {sv[1]:.6g} mm^3, STL {'the same bytes' if same_stl else 'DIFFERENT'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--build", action="store_true",
                    help="build mode: a part of --slabs slabs built in process and on a local cluster of "
                         "--workers workers (wall times, the driver's peak, the parts compared)")
    ap.add_argument("--slabs", type=int, default=200)
    ap.add_argument("--sides", default="slanted", choices=["vertical", "slanted", "curved"],
                    help="build mode: the slabs' sides")
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--planes", type=int, default=500)
    ap.add_argument("--part-points", type=int, default=400_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-inprocess", action="store_true")
    ap.add_argument("--from-file", action="store_true",
                    help="write the cloud to a binary PLY (a chunk at a time) and time reading it too: "
                         "in-process read_cloud, on the cluster the workers read it (the driver never holds it)")
    ap.add_argument("--no-weak", action="store_true", help="skip the weak-scaling run")
    ap.add_argument("--read-only", action="store_true", help="with --from-file: the cluster only reads and "
                                                             "cleans the file (no slicing, no in-process run)")
    ap.add_argument("--one")
    ap.add_argument("--out")
    ap.add_argument("--source")
    a = ap.parse_args()
    if a.one and a.one.startswith("build-"):
        one_build(a.one, a.slabs, a.workers, a.out, a.sides)
        return
    if a.build:
        build_main(a)
        return
    if a.one:
        one_run(a.one, a.points, a.planes, a.workers, a.part_points, a.out, a.source)
        return
    gib = 1024 ** 3
    source = None
    if a.from_file:
        source = ROOT / "bench" / "results" / f"scale_cloud_{a.points}.ply"
        source.parent.mkdir(parents=True, exist_ok=True)
        write_cloud(source, a.points)
    cl = run("cluster", a.points, a.planes, a.workers, a.part_points, "cluster", source)
    print(f"cluster, {a.workers} workers: {a.points:,} points, {a.planes} planes{' from a file' if source else ''}: "
          f"{cl['wall_s']:.1f} s ({_breakdown(cl)}), driver peak "
          f"{cl['driver_peak_bytes'] / gib:.2f} GiB, workers' peaks "
          f"{', '.join(f'{w / gib:.2f}' for w in cl['worker_peak_bytes'])} GiB, {cl['contours']} contours")
    if not a.no_inprocess and not a.read_only:
        ip = run("inprocess", a.points, a.planes, a.workers, a.part_points, "inprocess", source)
        print(f"in-process: {ip['wall_s']:.1f} s ({_breakdown(ip)}), peak {ip['driver_peak_bytes'] / gib:.2f} GiB; "
              f"time ratio cluster / in-process {cl['wall_s'] / ip['wall_s']:.2f} (target <= 1.3); "
              f"worst contour difference {worst_difference(cl['out'], ip['out']):.3g} mm (target <= 1e-6)")
    if a.no_weak or a.read_only:
        return
    half = run("cluster", a.points // 2, a.planes // 2, 1, a.part_points, "cluster_half")
    print(f"weak scaling: 1 worker, {a.points // 2:,} points: {half['wall_s']:.1f} s; {a.workers} workers, "
          f"{a.points:,} points: {cl['wall_s']:.1f} s (efficiency {half['wall_s'] / cl['wall_s']:.2f})")
    parts = max(1, a.points // a.part_points)
    per_part = half["wall_s"] / max(1, (a.points // 2) // a.part_points)
    cores = 32 * 8
    n_parts = 1e9 / a.part_points
    print(f"on paper, 1e9 points on 32 workers of 8 cores ({cores} tasks at once): {n_parts:,.0f} parts of "
          f"{a.part_points:,} points at {per_part:.1f} s each (measured here, one core) -> "
          f"{n_parts * per_part / cores / 60:.1f} min, plus the driver's share (reading and partitioning, "
          f"measured here as the cluster run minus its parts: {max(0.0, cl['wall_s'] - parts * per_part / a.workers):.1f} s "
          f"at {a.points:,} points)")


if __name__ == "__main__":
    main()
