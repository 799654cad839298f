"""A scan file sliced on a real Dask cluster (a LocalCluster started by the test) without the driver
holding its points: the workers read its pieces and clean them part by part, and the cloud they
hold is read_cloud's point for point, the contours the in-process ones, the driver's memory a
fraction of the cloud's."""

from __future__ import annotations

import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from test_distributed import _same_layers, _tilted_torus  # noqa: E402
from test_io import write_ply, write_xyz  # noqa: E402

from thicklayer.core.io import read_cloud  # noqa: E402
from thicklayer.core.slicer import SliceParams, Slicer  # noqa: E402
from thicklayer.distributed.cluster import slice_on_cluster  # noqa: E402
from thicklayer.distributed.files import read_on_cluster  # noqa: E402
from thicklayer.errors import InputError  # noqa: E402

#: the cluster slices on the votes alone (no implicit check: it orients the whole cloud at once)
VOTES_ONLY = SliceParams(implicit_check=False)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """A cluster outside this process (``dask scheduler`` and ``dask worker`` started as programs), so
    that this process holds only what a driver holds: no scheduler, no worker."""
    where = tmp_path_factory.mktemp("cluster") / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--scheduler-file",
                               str(where), "--port", "0", "--dashboard-address", ":0"], **quiet)]
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                       str(where), "--nworkers", "2", "--nthreads", "1", "--memory-limit", "1GiB",
                                       "--no-dashboard"], **quiet))
        t = time.monotonic()
        while not where.exists() and time.monotonic() - t < 60:
            time.sleep(0.1)
        with distributed.Client(scheduler_file=str(where)) as c:
            c.wait_for_workers(2, timeout=60)
            yield c
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=30)


def _dirty(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A tilted torus in metres far from the origin, with what the door cleans: a NaN row, exact
    duplicates, a stray point 30 mm off the surface; and random (not unit) normals."""
    rng = np.random.default_rng(seed)
    pts = _tilted_torus(n, 0.02, seed) / 1000.0 + [3000.0, 20.0, -5.0]
    pts[100:110] = pts[500:510]
    pts[7] = np.nan
    pts[9] += [0.0, 0.03, 0.0]
    return pts, rng.normal(size=pts.shape)


@pytest.mark.parametrize("fmt", ["ply", "xyz"])
def test_a_file_read_on_the_cluster_is_read_cloud_point_for_point(client, tmp_path, fmt):
    pts, nrm = _dirty(20000, 1)
    path = tmp_path / f"c.{fmt}"
    if fmt == "ply":
        write_ply(path, pts, nrm, fmt="binary_little_endian", dtype="f8", after=False)
    else:
        write_xyz(path, pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True), comments=True)
    ref = read_cloud(path, units="m", axis="y")
    got = read_on_cluster(path, client, units="m", axis="y", chunk_rows=3000, part_points=4000)
    assert len(ref.notes) == 4 and got.notes == ref.notes  # NaN, duplicates, stray, recentred
    assert len(got) == len(ref) and np.array_equal(got.offset, ref.offset)
    assert np.array_equal(got.lo, ref.points.min(axis=0)) and np.array_equal(got.hi, ref.points.max(axis=0))
    whole, = client.gather(got.parts_of(np.array([got.lo[2], got.hi[2]]), 0.0))
    assert np.array_equal(whole.points, ref.points) and np.array_equal(whole.index, np.arange(len(ref)))
    assert np.abs(whole.normals - ref.normals).max() <= 1e-15  # the same unit normals (to the last bit or so)


def test_the_door_refuses_on_the_cluster_as_read_cloud_does(client, tmp_path):
    """Too few points after cleaning, a flat cloud, coordinates a million km away: read_cloud's messages."""
    flat = np.column_stack([np.random.default_rng(3).uniform(0, 50, (3000, 2)), np.full(3000, 7.0)])
    few = np.repeat(np.random.default_rng(4).uniform(0, 50, (40, 3)), 30, axis=0)  # 1,200 rows, 40 points
    far = np.random.default_rng(5).uniform(0, 50, (500, 3))
    far[17] = 1e13
    for name, pts in (("flat", flat), ("few", few), ("far", far)):
        path = tmp_path / f"{name}.xyz"
        write_xyz(path, pts)
        with pytest.raises(InputError) as want:
            read_cloud(path)
        with pytest.raises(InputError) as got:
            read_on_cluster(path, client, chunk_rows=256, part_points=1000)
        assert str(got.value) == str(want.value), name


def test_a_file_sliced_on_the_cluster_gives_the_in_process_contours(client, tmp_path):
    """Read and cleaned by the workers (a NaN row, duplicates, a stray point, metres, far from the
    origin, up = +y), sliced in parts: read_cloud's and the in-process slicer's contours."""
    pts, _ = _dirty(16000, 3)
    path = tmp_path / "c.ply"
    write_ply(path, pts, fmt="binary_big_endian", dtype="f8", after=False)
    ref_cloud = read_cloud(path, units="m", axis="y")
    z = ref_cloud.points[:, 2]
    planes = np.linspace(z.min() + 1.0, z.max() - 1.0, 20)
    ref = Slicer(ref_cloud, VOTES_ONLY).slice_at(planes, workers=1)
    assert sum(len(layer.contours) for layer in ref) > 20  # two loops on some planes
    cloud = read_on_cluster(path, client, units="m", axis="y", chunk_rows=2500, part_points=5000)
    _same_layers(ref, slice_on_cluster(cloud, planes, client=client, part_points=5000))


@pytest.mark.slow
def test_the_driver_holds_a_fraction_of_a_file_sliced_on_the_cluster(client, tmp_path):
    """300,000 points (7.2 MB of coordinates) on disk, read, cleaned and sliced by the workers: the
    driver's peak allocation (tracemalloc, numpy's arrays included) stays under 0.6 of the cloud.
    Measured: 3.5 MB, of which 2.4 MB is numpy's drawing of the in-process slicer's sample indices
    (``Generator.choice`` shuffles all n indices below about a million points, and draws without them
    above) and about 1 MB does not grow with the cloud; reading the cloud in this process takes 1.0
    of it and more."""
    n = 300_000
    path = tmp_path / "big.ply"
    write_ply(path, _tilted_torus(n, 0.0, 8), fmt="binary_little_endian", dtype="f8", after=False)
    size = n * 3 * 8
    tracemalloc.start()
    try:
        cloud = read_on_cluster(path, client, chunk_rows=25_000, part_points=75_000)
        layers = slice_on_cluster(cloud, [0.0], client=client, part_points=75_000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(cloud) == n and len(layers) == 1 and len(layers[0].contours) == 2  # the torus's two loops
    assert peak < 0.6 * size, f"driver peak {peak / 1e6:.2f} MB for a {size / 1e6:.1f} MB cloud"


@pytest.mark.slow
def test_a_worker_killed_while_slicing_a_file_costs_a_rereading_not_the_run(tmp_path):
    """SIGKILL one of two worker processes during the neighbourhoods pass: the pieces of the file it
    held are read again by the scheduler's retry, and the contours are still the in-process ones."""
    import os
    import signal

    pts, _ = _dirty(12000, 6)
    path = tmp_path / "c.ply"
    write_ply(path, pts, fmt="binary_little_endian", dtype="f8", after=False)
    ref_cloud = read_cloud(path, units="m")
    z = ref_cloud.points[:, 2]
    planes = np.linspace(z.min() + 1.0, z.max() - 1.0, 12)
    ref = Slicer(ref_cloud, VOTES_ONLY).slice_at(planes, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="1GiB",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        pids = list(c.run(os.getpid).values())
        killed = []

        def progress(stage, done, total):
            if stage == "neighbourhoods" and not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(stage)

        cloud = read_on_cluster(path, c, units="m", chunk_rows=2000, part_points=3000)
        got = slice_on_cluster(cloud, planes, client=c, part_points=3000, progress=progress)
    assert killed
    _same_layers(ref, got)


@pytest.mark.slow
def test_a_build_on_the_cluster_does_not_hold_the_cloud_in_the_driver(client, tmp_path, monkeypatch):
    """``build_part(path, scheduler=...)`` of a torus file (slanted 5 mm slabs): the workers read, slice
    and measure it. The driver's peak allocation (tracemalloc, numpy's arrays included; the scheduler
    and the workers are other processes) in each stage that touches the cloud (reading, the whole
    cloud's passes, the planes' and the planner's sections, the measuring of the part) grows by less
    than a quarter of the coordinates' growth when the cloud grows from 10,000 to 60,000 points (1.2 MB
    more); in process, slicing alone holds them and their k-d tree and surfels. (The build as a whole
    grows by about 0.8 MB: the denser cloud's contours, plans and meshes, which the driver holds.)

    The exact order statistics (median radius, isolated-point distances, deviation) bring at most
    ORDER_GATHER values here, 100,000 (0.8 MB) at any cloud size: more than these clouds have, so it
    is lowered to keep the figures below it proportional."""
    import functools

    from thicklayer.build import BuildParams, build_part
    from thicklayer.core.analytic import Torus
    from thicklayer.distributed import checks, cluster, files
    from thicklayer.kernel import load

    monkeypatch.setattr(cluster, "ORDER_GATHER", 1000)
    peaks: dict = {}

    def measured(mod, name):
        fn = getattr(mod, name)

        @functools.wraps(fn)
        def wrapper(*args, **kw):
            base = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            try:
                return fn(*args, **kw)
            finally:
                peak = tracemalloc.get_traced_memory()[1] - base
                peaks[name] = max(peaks.get(name, 0), peak)
        monkeypatch.setattr(mod, name, wrapper)
    for mod, name in ((files, "read_on_cluster"), (cluster, "_prepare"), (cluster, "_slice_planes"),
                      (checks, "check_on_cluster")):
        measured(mod, name)
    load()
    client.run(load)
    kw = dict(layer_height=5.0, sides="slanted", params=BuildParams(mesh_tolerance=0.05), scheduler=client)
    grew = {}
    tracemalloc.start()
    try:
        for n in (3000, 10_000, 60_000):  # the first: the imports made on the way, before measuring
            path = tmp_path / f"torus{n}.ply"
            write_ply(path, Torus(30.0, 10.0).sample(n, seed=2), fmt="binary_little_endian", dtype="f8", after=False)
            peaks.clear()
            part = build_part(path, **kw, cluster={"part_points": max(1000, n // 4)})
            assert len(part.slabs) == 4 and part.genus == 1
            grew[n] = dict(peaks)
            del part
    finally:
        tracemalloc.stop()
    assert len(grew[60_000]) == 4
    coordinates = (60_000 - 10_000) * 3 * 8
    for stage, peak in grew[60_000].items():
        assert peak - grew[10_000][stage] < coordinates / 4, \
            f"{stage}: driver peak {grew[10_000][stage] / 1e6:.2f} MB at 10k points, {peak / 1e6:.2f} MB at 60k"


def test_an_e57_read_on_the_cluster_scan_by_scan_is_read_cloud(client, tmp_path):
    """Four posed scans (two spherical, 25 invalid points), one piece per scan read by the workers:
    read_cloud's cloud, points and view directions bit for bit, its notes, in metres and up = +y."""
    pytest.importorskip("pye57")
    from test_e57 import make_e57

    path = tmp_path / "scans.e57"
    make_e57(path, spherical=(1, 3), invalid=25)
    ref = read_cloud(path, units="m", axis="y")
    cloud = read_on_cluster(path, client, units="m", axis="y", part_points=2000)
    here = cloud.gather()
    assert len(cloud._pieces) == 4 and cloud.has_views
    assert np.array_equal(here.points, ref.points) and np.array_equal(here.views, ref.views)
    assert here.notes == ref.notes and any("merged 4 scan(s)" in n for n in ref.notes)
