"""Slicing on a real Dask cluster (a LocalCluster of worker processes started by the test):
the same contours as the in-process slicer, whatever the partitioning, and a worker killed
mid-run costs a retry, not the run."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from thicklayer.core.analytic import Ellipsoid, Torus  # noqa: E402
from thicklayer.core.io import cloud_from_array  # noqa: E402
from thicklayer.core.slicer import SliceParams, Slicer  # noqa: E402
from thicklayer.distributed.cluster import slice_on_cluster  # noqa: E402
from thicklayer.errors import InputError  # noqa: E402

#: the cluster slices on the votes alone (no implicit check: it orients the whole cloud at once)
VOTES_ONLY = SliceParams(implicit_check=False)


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="2GiB",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        yield c


def _same_layers(ref, got):
    """Contour for contour: count, flags and control points within 1e-6 mm."""
    assert [round(a.z, 9) for a in ref] == [round(b.z, 9) for b in got]
    worst = 0.0
    for a, b in zip(ref, got):
        assert len(a.contours) == len(b.contours), a.z
        for ca, cb in zip(a.contours, b.contours):
            assert (ca.closed, ca.hole, ca.parent) == (cb.closed, cb.hole, cb.parent)
            pa, pb = np.asarray(ca.control_points), np.asarray(cb.control_points)
            assert pa.shape == pb.shape
            worst = max(worst, float(np.abs(pa - pb).max()))
    assert worst <= 1e-6
    return worst


def _tilted_torus(n: int, noise: float, seed: int) -> np.ndarray:
    """A torus (R 40, r 12 mm) stood up 70 degrees from lying flat: 100 mm tall, a hole to cross."""
    pts = Torus(40.0, 12.0).sample(n, noise=noise, seed=seed)
    a = np.radians(70.0)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return pts @ rot.T


@pytest.mark.parametrize("part_points", [4000, 9000])
def test_cluster_contours_are_the_in_process_ones_whatever_the_partitioning(client, part_points):
    """A noisy tilted torus (holes, two loops per plane in the middle) in 5 or 3 parts."""
    cloud = cloud_from_array(_tilted_torus(16000, 0.05, 3), recenter=False)
    z = cloud.points[:, 2]
    planes = np.linspace(z.min() + 1.0, z.max() - 1.0, 25)
    ref = Slicer(cloud, VOTES_ONLY).slice_at(planes, workers=1)
    assert sum(len(layer.contours) for layer in ref) > 30  # loops to compare, two on the middle planes
    got = slice_on_cluster(cloud, planes, client=client, part_points=part_points)
    _same_layers(ref, got)


def test_cluster_slicing_of_a_cloud_with_view_directions(client):
    """Incidence-weighted surfels (their neighbours' normals reach one hop further)."""
    pts = Ellipsoid(40.0, 30.0, 60.0).sample(12000, seed=5)
    views = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    cloud = cloud_from_array(pts, recenter=False)
    cloud.views = views
    planes = np.linspace(-55.0, 55.0, 12)
    ref = Slicer(cloud, VOTES_ONLY).slice_at(planes, workers=1)
    _same_layers(ref, slice_on_cluster(cloud, planes, client=client, part_points=3000))


def test_a_worker_killed_mid_run_costs_a_retry_not_the_run():
    """SIGKILL one of two worker processes while the parts are being sliced: the nanny restarts it,
    the scheduler reruns its tasks, and the contours are still the in-process ones."""
    cloud = cloud_from_array(_tilted_torus(16000, 0.0, 4), recenter=False)
    z = cloud.points[:, 2]
    planes = np.linspace(z.min() + 1.0, z.max() - 1.0, 20)
    ref = Slicer(cloud, VOTES_ONLY).slice_at(planes, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="2GiB",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        pids = list(c.run(os.getpid).values())
        stages = []
        killed = threading.Event()

        def progress(stage, done, total):
            stages.append(stage)
            if stage == "neighbourhoods" and not killed.is_set():
                os.kill(pids[0], signal.SIGKILL)
                killed.set()

        t = time.perf_counter()
        got = slice_on_cluster(cloud, planes, client=c, part_points=4000, progress=progress)
        assert killed.is_set() and time.perf_counter() - t < 300
        assert len(c.scheduler_info()["workers"]) >= 1
    _same_layers(ref, got)


def test_bad_arguments_are_input_errors():
    cloud = cloud_from_array(Ellipsoid().sample(2000, seed=1), recenter=False)
    with pytest.raises(InputError, match="scheduler"):
        slice_on_cluster(cloud, [0.0], scheduler="udp://nowhere")
    with pytest.raises(InputError, match="part_points"):
        slice_on_cluster(cloud, [0.0], scheduler="local", part_points=10)
    with pytest.raises(InputError, match="z_values"):
        slice_on_cluster(cloud, [np.nan], scheduler="local")


def test_slice_command_on_a_local_cluster_writes_the_in_process_contours(capsys, tmp_path):
    """``thicklayer slice --scheduler local`` (a LocalCluster started and closed by the command):
    the same JSON contours as without, to 1e-6 mm."""
    import json

    from thicklayer import cli

    f = tmp_path / "torus.xyz"
    np.savetxt(f, _tilted_torus(12000, 0.0, 7), fmt="%.6f")
    docs = []
    for extra in ([], ["--scheduler", "local", "--cluster-workers", "2", "--worker-memory", "1GiB",
                       "--part-points", "3000"]):
        out = tmp_path / f"c{len(docs)}.json"
        rc = cli.main(["slice", str(f), "--layer-height", "8", "--no-implicit-check", "-o", str(out), "-q", *extra])
        capsys.readouterr()
        assert rc == 0
        docs.append(json.loads(out.read_text()))
    a, b = docs
    assert len(a["layers"]) == len(b["layers"]) >= 10
    for la, lb in zip(a["layers"], b["layers"]):
        assert la["z"] == pytest.approx(lb["z"], abs=1e-9) and len(la["contours"]) == len(lb["contours"])
        for ca, cb in zip(la["contours"], lb["contours"]):
            assert ca["closed"] == cb["closed"] and ca["hole"] == cb["hole"]
            assert np.abs(np.array(ca["control_points"]) - np.array(cb["control_points"])).max() <= 1e-6


def test_the_contours_pass_takes_the_surfels_the_neighbourhoods_pass_fitted(monkeypatch):
    """Workers in this process (threads), so that the slicer's own surfel fitting can be counted: the
    parts keep the surfels their neighbourhoods pass fitted, and slicing their planes fits none again."""
    import thicklayer.core.slicer as slicer_module

    cloud = cloud_from_array(_tilted_torus(12000, 0.0, 9), recenter=False)
    z = cloud.points[:, 2]
    planes = np.linspace(z.min() + 1.0, z.max() - 1.0, 15)
    ref = Slicer(cloud, VOTES_ONLY).slice_at(planes, workers=1)
    fits = []
    real = slicer_module.fit_surfels
    monkeypatch.setattr(slicer_module, "fit_surfels", lambda *a, **k: fits.append(1) or real(*a, **k))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        got = slice_on_cluster(cloud, planes, client=c, part_points=3000)
    assert fits == []
    _same_layers(ref, got)


def test_a_part_sent_as_dask_sends_it_arrives_with_aligned_arrays():
    """Dask sends a part's arrays as out-of-band buffers and hands them over as views of its message,
    at any byte offset: the part takes aligned, contiguous copies (numpy and scipy run slower on
    unaligned float64). Here the buffers are put 3 bytes into a larger one, as a message may."""
    import pickle

    from thicklayer.distributed.cluster import make_parts

    cloud = cloud_from_array(_tilted_torus(2000, 0.0, 1), recenter=False)
    part = make_parts(cloud, np.array([cloud.points[:, 2].min(), cloud.points[:, 2].max()]), 1.0)[0]
    buffers = []
    data = pickle.dumps(part, protocol=5, buffer_callback=buffers.append)
    shifted = []
    for b in buffers:
        raw = b.raw()
        store = bytearray(len(raw) + 3)
        store[3:] = raw
        shifted.append(memoryview(store)[3:])
    got = pickle.loads(data, buffers=shifted)
    assert not np.frombuffer(shifted[0], np.uint8).ctypes.data % 8 == 0  # the buffers were unaligned
    for name in ("points", "index"):
        a = getattr(got, name)
        assert a.flags.aligned and a.flags.c_contiguous and np.array_equal(a, getattr(part, name))


def test_a_part_sliced_again_checks_its_surface_once(monkeypatch):
    """The build's planner asks a part for sections many times: the surface check (a k-d tree query of
    a sample) is made on its first slicing only, with the part's own tree."""
    from thicklayer.distributed import parts as parts_module
    from thicklayer.distributed.cluster import ClusterSlicer

    cloud = cloud_from_array(_tilted_torus(3000, 0.0, 2), recenter=False)
    z = cloud.points[:, 2]
    seen = []
    real = parts_module.check_surface_like
    monkeypatch.setattr(parts_module, "check_surface_like", lambda pts, tree, *a: seen.append(tree) or real(pts, tree, *a))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        slicer = ClusterSlicer(cloud, VOTES_ONLY, client=c, part_points=3000)
        for k in range(3):
            slicer.slice_at([z.min() + 10.0 + k, z.max() - 10.0 - k])
    assert len(seen) == 1 and seen[0] is not None


def test_a_local_cluster_spawns_its_workers_without_dasks_malloc_trim_threshold():
    """Dask gives its worker processes MALLOC_TRIM_THRESHOLD_ (glibc then maps and zeroes every large
    allocation anew: the fits ran 1.4-1.6x slower there); the LocalCluster of --scheduler local does not."""
    from thicklayer.distributed.cluster import cluster_client

    with cluster_client("local", workers=1, memory_limit="1GiB") as c:
        env = list(c.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_")).values())
    assert env == [None]
