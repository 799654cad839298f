"""``build_part(scheduler=...)`` and ``thicklayer build --scheduler`` slice on the cluster: the file read
by the workers, the planes' contours and the planner's sections from the cluster's slicer
(ClusterSlicer), the part measured by the workers. On a LocalCluster of 2 worker processes started
by the module: the in-process part built from the same contours (the votes alone, as the cluster
slices), contour for contour."""

from __future__ import annotations

import json

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from test_distributed import _same_layers  # noqa: E402
from test_io import write_ply  # noqa: E402

from thicklayer.build import build_part  # noqa: E402
from thicklayer.core.analytic import Torus  # noqa: E402
from thicklayer.core.io import read_cloud  # noqa: E402
from thicklayer.core.slicer import SliceParams, Slicer  # noqa: E402
from thicklayer.core.types import SliceResult  # noqa: E402
from thicklayer.distributed import building  # noqa: E402
from thicklayer.distributed.checks import NO_TOPOLOGY_NOTE, lerp, percentile_ranks  # noqa: E402
from thicklayer.distributed.cluster import ClusterSlicer  # noqa: E402
from thicklayer.distributed.files import read_on_cluster  # noqa: E402
from thicklayer.errors import InputError  # noqa: E402

#: Starting the cluster, loading the CAD kernel in its workers and the two builds of the fixture:
#: about 20 s on the shared 2-core machine.
CLUSTER = pytest.mark.slow
#: what the cluster slices with: the votes alone (no implicit check), gaps closed as build does
VOTES_ONLY = SliceParams(close_gaps=True, implicit_check=False)
KW = dict(layer_height=5.0, sides="slanted")


def _load_kernel():
    from thicklayer.kernel import load

    load()


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="2GiB",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        c.run(_load_kernel)
        yield c


@pytest.fixture(scope="module")
def torus_file(tmp_path_factory):
    """A torus lying flat (a hole through every slab), 4000 points in a binary PLY: 4 slanted slabs."""
    path = tmp_path_factory.mktemp("slicebuild") / "torus.ply"
    write_ply(path, Torus(30.0, 10.0).sample(4000, seed=2), fmt="binary_little_endian", dtype="f8", after=False)
    return path


def _recording(monkeypatch, cls, calls):
    """Every ``cls.slice_at`` call's heights and layers, in ``calls``."""
    original = cls.slice_at

    def slice_at(self, z_values, *args, **kw):
        layers = original(self, z_values, *args, **kw)
        calls.append((np.array(z_values, float), layers))
        return layers
    monkeypatch.setattr(cls, "slice_at", slice_at)


@pytest.fixture(scope="module")
def builds(client, torus_file):
    """(in-process part, its slicer's calls, cluster part, the cluster slicer's calls, in-process calls
    during the cluster build)."""
    with pytest.MonkeyPatch.context() as mp:
        local, remote, stray = [], [], []
        _recording(mp, Slicer, local)
        ref = build_part(read_cloud(torus_file), **KW, slice_params=VOTES_ONLY)
        _recording(mp, ClusterSlicer, remote)
        mp.setattr(Slicer, "slice_at", lambda self, *a, **k: stray.append(a) or [])
        got = build_part(torus_file, **KW, scheduler=client, cluster={"part_points": 1000})
    return ref, local, got, remote, stray


@CLUSTER
def test_a_build_on_the_cluster_slices_there_and_is_the_in_process_part(builds, torus_file):
    """The planes and every section the planner asked for came from the cluster (the in-process slicer
    was not called), at the same heights, contour for contour (within 1e-6 mm, the JSON too); the slabs'
    volumes and the union's genus are the in-process part's; the deviation figures, measured by the
    workers, are the in-process ones bit for bit."""
    ref, local, got, remote, stray = builds
    assert stray == [] and len(remote) >= 2  # the planes, then the planner's sections
    assert len(remote) == len(local)
    for (za, la), (zb, lb) in zip(local, remote):
        assert np.array_equal(za, zb)
        _same_layers(la, lb)
    ja, jb = (SliceResult(calls[0][1]).to_dict()["layers"] for calls in (local, remote))
    for a, b in zip(ja, jb):
        for ca, cb in zip(a["contours"], b["contours"]):
            assert np.abs(np.asarray(ca["control_points"]) - np.asarray(cb["control_points"])).max() <= 1e-6
    assert len(got.slabs) == len(ref.slabs) == 4
    assert [s.volume for s in got.slabs] == pytest.approx([s.volume for s in ref.slabs], rel=1e-9)
    assert got.genus == ref.genus == 1 and got.bodies == ref.bodies == 1
    assert got.warnings == ref.warnings == []
    assert got.notes == ref.notes + [NO_TOPOLOGY_NOTE]  # the cloud was never here: no topology check
    dr, dg = ref.deviation(read_cloud(torus_file)), got._deviation[2]
    assert dg.overall == dr.overall and dg.per_slab == dr.per_slab
    assert dg.distances is None  # the per-point distances stayed on the cluster


@CLUSTER
def test_the_build_command_on_the_cluster_writes_the_part_built_from_the_same_contours(client, torus_file,
                                                                                      tmp_path, capsys):
    """``thicklayer build --scheduler tcp://...``: the report's volume, slabs, deviation and the STEP
    file read back are those of ``build --no-implicit-check`` in process."""
    from thicklayer import cli
    from thicklayer.kernel.export import read_step
    from thicklayer.kernel.occ import cq_solids

    got = []
    for k, extra in enumerate((["--no-implicit-check"], ["--scheduler", client.scheduler.address,
                                                         "--part-points", "1000"])):
        step, report = tmp_path / f"p{k}.step", tmp_path / f"r{k}.json"
        rc = cli.main(["build", str(torus_file), "--layer-height", "5", "-o", str(step), "--report", str(report),
                       "-q", *extra])
        capsys.readouterr()
        assert rc == 0
        doc = json.loads(report.read_text())
        got.append((doc, sum(s.Volume() for _, shape in read_step(step) for s in cq_solids([shape]))))
    (a, va), (b, vb) = got
    assert [s["volume_mm3"] for s in b["slabs"]] == pytest.approx([s["volume_mm3"] for s in a["slabs"]], rel=1e-9)
    assert vb == pytest.approx(va, rel=1e-9) and b["genus"] == a["genus"] == 1
    assert b["deviation"] == a["deviation"] and b["points"] == a["points"] == 4000
    assert b["slicer_params"]["parts"] == 4 and b["notes"] == a["notes"] + [NO_TOPOLOGY_NOTE]


@CLUSTER
def test_a_tolerance_build_brings_a_small_cloud_here_and_refuses_a_large_one(client, torus_file, monkeypatch):
    """The adaptive planner measures every point in the driver: a cloud on the cluster is brought here
    (read_cloud's cloud, point for point) up to ADAPTIVE_DRIVER_POINTS, refused past it, before any
    slicing."""
    cloud = read_on_cluster(torus_file, client, part_points=1000)
    ref = read_cloud(torus_file)
    here = cloud.gather()
    assert np.array_equal(here.points, ref.points) and np.array_equal(here.offset, ref.offset)
    assert here.notes == ref.notes and here.views is None and here.normals is None
    monkeypatch.setattr(building, "ADAPTIVE_DRIVER_POINTS", 3999)
    monkeypatch.setattr(ClusterSlicer, "slice_at", lambda *a, **k: pytest.fail("sliced before refusing"))
    with pytest.raises(InputError, match=r"4,000 points, more than the 3,999"):
        build_part(cloud, tolerance=0.5, scheduler=client)


def test_percentiles_from_ranks_are_numpys():
    """The overall p95 of a cloud on a cluster is made from two order statistics as np.percentile makes
    it, to the last bit, whatever the count."""
    rng = np.random.default_rng(4)
    for n in list(range(1, 60)) + [999, 1000, 1001, 123457]:
        d = rng.exponential(size=n)
        s = np.sort(d)
        lo, hi, gamma = percentile_ranks(n, 95)
        assert lerp(s[lo], s[hi], gamma) == float(np.percentile(d, 95)), n


@pytest.mark.parametrize("command", ["build", "slice"])
def test_axis_auto_with_a_scheduler_is_a_one_line_error(command, torus_file, tmp_path, capsys, monkeypatch):
    """--axis auto compares directions on the cloud in this process, which a cluster run never holds:
    refused before any cluster is started (it said "unknown axis 'auto'" from a worker before)."""
    from thicklayer import cli
    from thicklayer.distributed import cluster as cluster_module

    monkeypatch.setattr(cluster_module, "LocalCluster", lambda *a, **k: pytest.fail("cluster started"), raising=False)
    out = tmp_path / ("p.step" if command == "build" else "c.json")
    rc = cli.main([command, str(torus_file), "--layer-height", "5", "--axis", "auto", "-o", str(out),
                   "--scheduler", "local", "-q"])
    err = capsys.readouterr().err
    assert rc != 0 and not out.exists()
    assert err.count("\n") == 1 and err.startswith("thicklayer: error: --axis auto needs the cloud in this process")
