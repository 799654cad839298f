"""Building on a real Dask cluster (a LocalCluster of worker processes started by the test): the
same part as the in-process build (volumes, slabs, genus, deviation, STEP and STL read back), the
driver holding BRep bytes in a spool rather than shapes, and a worker killed mid-build costs a
retry, not the run."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from thicklayer.build import build_part  # noqa: E402
from thicklayer.core.analytic import Torus  # noqa: E402
from thicklayer.core.io import cloud_from_array  # noqa: E402
from thicklayer.core.slicer import SliceParams  # noqa: E402
from thicklayer.errors import InputError  # noqa: E402

#: The tests on the module's LocalCluster: starting it, loading the CAD kernel in its workers and the
#: two builds of the fixture take 20 to 36 s on the shared 2-core machine (load 6 to 12), 1 to 11 s a
#: test after that.
CLUSTER = pytest.mark.slow

#: a torus lying flat (a hole through every slab: genus 1), 5 mm slanted slabs: 4 slabs
KW = dict(layer_height=5.0, sides="slanted")


@pytest.fixture(scope="module")
def cloud():
    return cloud_from_array(Torus(30.0, 10.0).sample(3000, seed=2), recenter=False)


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="2GiB",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        # the workers load the CAD kernel while the in-process part is built
        warm = [c.submit(_load_kernel, workers=[w], pure=False) for w in c.scheduler_info()["workers"]]
        yield c
        del warm


def _load_kernel():
    from thicklayer.kernel import load

    load()


@pytest.fixture(scope="module")
def parts(cloud, client):
    """The in-process part (on the votes alone, as the cluster slices) and the one built on the cluster,
    one slab per task."""
    return (build_part(cloud, **KW, slice_params=SliceParams(close_gaps=True, implicit_check=False)),
            build_part(cloud, **KW, scheduler=client, cluster={"slabs_per_task": 1}))


@CLUSTER
def test_the_cluster_builds_the_in_process_part(parts, cloud):
    ref, got = parts
    assert len(ref.slabs) == len(got.slabs) == 4
    assert got.volume == pytest.approx(ref.volume, rel=1e-6)
    assert [s.volume for s in got.slabs] == pytest.approx([s.volume for s in ref.slabs], rel=1e-9)
    assert [s.name for s in got.slabs] == [s.name for s in ref.slabs]
    assert ref.genus == got.genus == 1 and ref.bodies == got.bodies == 1
    assert got.notes == ref.notes and got.warnings == ref.warnings == []
    for a, b in zip(ref.slabs, got.slabs):  # the meshes the union and the deviation are made of
        assert np.array_equal(a.mesh_vertices, b.mesh_vertices) and np.array_equal(a.mesh_triangles, b.mesh_triangles)
        assert a.kinds == b.kinds
    dr, dg = ref.deviation(cloud), got.deviation(cloud)
    assert dg.overall == pytest.approx(dr.overall, rel=1e-12)
    assert np.array_equal(dr.distances, dg.distances)


@CLUSTER
def test_the_driver_keeps_brep_bytes_and_the_solids_read_back_are_the_kernels(parts):
    from thicklayer.distributed.building import StoredSolids

    ref, got = parts
    for a, b in zip(ref.slabs, got.slabs):
        assert isinstance(b.solids, StoredSolids) and not isinstance(a.solids, StoredSolids)
        assert len(b.solids) == len(a.solids)
        assert sum(s.Volume() for s in b.solids) == pytest.approx(sum(s.Volume() for s in a.solids), rel=1e-12)
        assert all(s.isValid() for s in b.solids)


@CLUSTER
def test_step_in_batches_and_stl_read_back_as_the_in_process_files(parts, tmp_path, monkeypatch):
    """Two slabs per STEP batch (2 batches merged): the same products, names and volumes as the
    in-process file; the STL the same bytes (both the same union body)."""
    import cadquery as cq

    from thicklayer.distributed import building
    from thicklayer.kernel.export import read_step

    monkeypatch.setattr(building, "STEP_BATCH", 2)
    ref, got = parts
    files = []
    for k, part in enumerate(parts):
        step, stl = tmp_path / f"p{k}.step", tmp_path / f"p{k}.stl"
        part.export_step(step)
        part.export_stl(stl)
        files.append((step, stl))
    (a_step, a_stl), (b_step, b_stl) = files
    text = b_step.read_text()
    assert text.startswith("ISO-10303-21;") and text.count("END-ISO-10303-21;") == 1 and text.count("\nDATA;") == 1 and text.rstrip().endswith("END-ISO-10303-21;")
    ids = [int(line.split("=")[0][1:]) for line in text.splitlines() if line.startswith("#") and "=" in line]
    assert len(ids) == len(set(ids))  # renumbered after each other, no entity twice
    a, b = read_step(a_step), read_step(b_step)
    assert [n for n, _ in b] == [n for n, _ in a] == [s.name for s in got.slabs]
    va = [cq.Shape.cast(s).Volume() for _, s in a]
    vb = [cq.Shape.cast(s).Volume() for _, s in b]
    assert vb == pytest.approx(va, rel=1e-9)
    assert sum(vb) == pytest.approx(got.volume, rel=1e-3)  # the STEP round trip (as tests/test_build.py)
    assert all(s.isValid() for s in cq.importers.importStep(str(b_step)).solids().vals())
    assert a_stl.read_bytes() == b_stl.read_bytes()


@pytest.mark.parametrize("kwargs, match", [
    (dict(scheduler="udp://nowhere:1"), "scheduler"),
    (dict(scheduler=3), "scheduler"),
    (dict(cluster={"workers": 2}), "without a scheduler"),
    (dict(scheduler="local", cluster={"threads": 2}), "unknown option"),
    (dict(scheduler="local", cluster={"slabs_per_task": 0}), "slabs_per_task"),
    (dict(scheduler="local", cluster={"workers": 0}), "workers"),
    (dict(scheduler="local", cluster={"part_points": 999}), r"part_points.*>= 1000"),
    (dict(scheduler="local", cluster=[2]), "cluster must be a dict"),
])
def test_bad_cluster_arguments_are_refused_before_any_slicing(kwargs, match, monkeypatch):
    import thicklayer.core.slicer as slicer_module
    from thicklayer.distributed.cluster import ClusterSlicer

    monkeypatch.setattr(slicer_module.Slicer, "__init__", lambda *a, **k: pytest.fail("sliced"))
    monkeypatch.setattr(ClusterSlicer, "__init__", lambda *a, **k: pytest.fail("sliced on a cluster"))
    with pytest.raises(InputError, match=match):
        build_part(Torus(30.0, 10.0).sample(500, seed=1), **KW, **kwargs)


def test_no_scheduler_answering_is_an_input_error_naming_the_option(monkeypatch):
    from thicklayer.distributed import cluster as cluster_module
    from thicklayer.distributed.building import build_slabs_on_cluster
    from thicklayer.planning.params import BuildParams

    monkeypatch.setattr(cluster_module, "CONNECT_TIMEOUT", 1.0)
    with pytest.raises(InputError, match=r"--scheduler tcp://127\.0\.0\.1:9: no Dask scheduler answered"):
        build_slabs_on_cluster([], BuildParams(), scheduler="tcp://127.0.0.1:9")
    with pytest.raises(InputError, match="--worker-memory"):
        build_slabs_on_cluster([], BuildParams(), scheduler="local", memory_limit="lots")


@pytest.mark.parametrize("scheduler", ["udp://x:1", "tcp://127.0.0.1:9"])
def test_build_command_with_a_bad_scheduler_is_a_one_line_error(scheduler, tmp_path, capsys, monkeypatch):
    """Refused (an address no scheduler answers at, within the timeout) before the cloud is read."""
    import thicklayer.core.slicer as slicer_module
    from thicklayer import cli
    from thicklayer.distributed import cluster as cluster_module

    monkeypatch.setattr(cluster_module, "CONNECT_TIMEOUT", 1.0)
    monkeypatch.setattr(slicer_module.Slicer, "__init__", lambda *a, **k: pytest.fail("sliced"))
    f = tmp_path / "torus.xyz"
    np.savetxt(f, Torus(30.0, 10.0).sample(1500, seed=3), fmt="%.6f")
    out = tmp_path / "p.step"
    rc = cli.main(["build", str(f), "--layer-height", "5", "-o", str(out), "--scheduler", scheduler, "-q"])
    err = capsys.readouterr().err
    assert rc != 0 and not out.exists()
    assert err.count("\n") == 1 and err.startswith("thicklayer: error: --scheduler") and "Traceback" not in err


@CLUSTER
def test_build_command_on_a_running_cluster_writes_the_in_process_part(client, tmp_path, capsys):
    """``thicklayer build --scheduler tcp://...`` (the module's cluster): the report's figures and the
    STEP file read back are those of the build without it (on the votes alone, as the cluster slices)."""
    import json

    from thicklayer import cli
    from thicklayer.kernel.export import read_step
    from thicklayer.kernel.occ import cq_solids

    f = tmp_path / "torus.xyz"
    np.savetxt(f, Torus(30.0, 10.0).sample(2000, seed=3), fmt="%.6f")
    got = []
    for k, extra in enumerate((["--no-implicit-check"], ["--scheduler", client.scheduler.address])):
        step, report = tmp_path / f"p{k}.step", tmp_path / f"r{k}.json"
        rc = cli.main(["build", str(f), "--layer-height", "5", "-o", str(step), "--report", str(report), "-q",
                       *extra])
        capsys.readouterr()
        assert rc == 0
        doc = json.loads(report.read_text())
        vol = sum(s.Volume() for _, shape in read_step(step) for s in cq_solids([shape]))
        got.append((doc, vol))
    (a, va), (b, vb) = got
    assert len(b["slabs"]) == len(a["slabs"]) >= 3 and b["genus"] == a["genus"] and b["bodies"] == a["bodies"]
    assert b["volume_mm3"] == pytest.approx(a["volume_mm3"], rel=1e-9) and vb == pytest.approx(va, rel=1e-9)
    assert b["deviation"]["overall"] == pytest.approx(a["deviation"]["overall"], rel=1e-9)


@CLUSTER
def test_a_worker_killed_mid_build_costs_a_retry_not_the_run(client, parts):
    """SIGKILL a worker process building a slab when the first slab is back (the planned slabs of the
    in-process part built again, one per task): the nanny restarts it, the scheduler reruns its
    tasks, and every slab is the in-process one. (The last test on the module's cluster: it is left
    with a new worker.)"""
    from thicklayer.distributed.building import build_slabs_on_cluster

    ref, _ = parts
    pids = client.run(os.getpid)
    killed = []

    def progress(stage, done, total):
        if stage == "slabs" and done < total and not killed:
            busy = [w for w, keys in client.processing().items() if keys]  # a worker building a slab now
            if busy:
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(pids[busy[0]])

    got = build_slabs_on_cluster([s.plan for s in ref.slabs], ref.params, progress, scheduler=client,
                                 slabs_per_task=1)
    assert killed and killed[0] not in client.run(os.getpid).values()  # the worker killed is gone
    assert [b.plan.index for b in got] == [s.index for s in ref.slabs]
    assert [b.volume for b in got] == pytest.approx([s.volume for s in ref.slabs], rel=1e-9)
    for a, b in zip(ref.slabs, got):
        assert np.array_equal(a.mesh_vertices, b.vertices) and np.array_equal(a.mesh_triangles, b.triangles)


def test_a_kernel_error_on_a_worker_comes_back_as_it_was(monkeypatch):
    """A LoftError raised by a task (workers in this process, threads, so the kernel can be patched):
    the driver raises that LoftError, message and hint whole, and cancels the other tasks."""
    from types import SimpleNamespace

    import thicklayer.kernel.slabs as slabs_module
    from thicklayer.distributed.building import build_slabs_on_cluster
    from thicklayer.errors import LoftError
    from thicklayer.planning.params import BuildParams

    def refuse(plans, params, progress=None):
        raise LoftError(f"layer {plans[0].index} (z 0 to 5 mm): a twisted loft", hint="try sides='slanted'")

    monkeypatch.setattr(slabs_module, "build_slabs", refuse)
    plans = [SimpleNamespace(index=k, specs=[1]) for k in range(3)]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        with pytest.raises(LoftError, match=r"^layer \d \(z 0 to 5 mm\): a twisted loft") as got:
            build_slabs_on_cluster(plans, BuildParams(), scheduler=c, slabs_per_task=1)
    assert got.value.hint == "try sides='slanted'"


def test_step_batches_renumber_references_not_the_text_of_names(tmp_path):
    """Names holding '#12' and a quote survive the merge of 3 batches; every box comes back where it was."""
    import cadquery as cq

    from thicklayer.distributed.building import write_step_batched
    from thicklayer.kernel.export import read_step

    named = [(f"slab #{k}2 'q'", cq.Workplane().box(10, 10, 2 + k).translate((0, 0, 10 * k)).val().wrapped)
             for k in range(5)]
    write_step_batched(tmp_path / "b.step", iter(named), batch=2)
    back = read_step(tmp_path / "b.step")
    assert [n for n, _ in back] == [n for n, _ in named]
    for k, (_, shape) in enumerate(back):
        s = cq.Shape.cast(shape)
        assert s.Volume() == pytest.approx(100.0 * (2 + k), rel=1e-9)
        assert s.Center().z == pytest.approx(10.0 * k, abs=1e-9)
