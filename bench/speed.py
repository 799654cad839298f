"""Speed benchmark: the whole ``thicklayer slice`` process as a user runs it, a breakdown by stage, the peer.

Three measurements per case, each in a fresh process:

* **process**: ``thicklayer slice FILE --layers N -o OUT.json --json`` (the
  installed command), timed from outside: wall time from spawning it to its
  exit (interpreter start, imports, reading, door checks, slicing, writing
  the JSON), user+sys CPU of it and its workers (``os.wait4``), peak memory
  (the larger of its ``ru_maxrss`` and the sampled total PSS of its process
  tree). Targets: 54k points / 100 planes <= 3 s and >= 5x faster than the
  peer's process; the bunny scans (``bun.conf``, 362,272 points, 50 planes)
  <= 10 s; 1,000,000 points / 200 planes <= 60 s and <= 4 GiB.
* **stages**: the same pipeline in one process with a timer on each stage:
  ``import`` (``thicklayer.cli`` and the slicer), ``read`` (parsing the
  file), ``door checks`` (coordinates, duplicates, degenerate clouds,
  isolated points, the frame: ``io._finish``; and the layer-height check),
  the slicer's own ``stats`` and ``surfels`` (``SliceResult.timings``; with
  view directions the incidence weights are computed within ``surfels``),
  ``voting+fitting`` (the rest of the slicing: the planes, in worker
  processes; the slicer's own voting and fitting figures are CPU time
  summed over the workers and are printed beside it), and ``write`` (the
  contours as JSON). Start-up and exit (interpreter, the CLI module's
  imports, tear-down) are the command's process wall time minus the wall
  time it reports itself (``--json``'s ``timings_s.wall``), the same run.
* **peer**: a process that imports Open3D, reads the same points (a PLY),
  runs :func:`peer_poisson.poisson_slice` (normals, orientation, Screened
  Poisson depth 9, trimming, trimesh sections) at the same planes and writes
  the sections as JSON; timed from outside the same way. The ratio printed
  is peer wall / thicklayer wall of the two processes, in the same run.

Inputs: the 54k and 1M clouds are area-uniform points of an upright torus
(R 55, r 25, seed 1) written once as binary PLY under
``bench/results/speed-inputs/``; the bunny is read from the shared data's
``bun.conf`` (``--units m --axis y``) and, for the peer, from a PLY of the
same merged points. Writes ``bench/results/speed.json``::

    python bench/speed.py [--no-peer] [--cases 54k,bunny,1M] [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, code_version, planes

GIB = 1024**3
INPUTS = RESULTS / "speed-inputs"
CASES = {
    "54k": {"cloud": "torus", "n": 54_000, "layers": 100, "target_s": 3.0, "target_ratio": 5.0, "peer": True},
    "bunny": {"cloud": "bunny", "layers": 50, "target_s": 10.0, "peer": True},
    "1M": {"cloud": "torus", "n": 1_000_000, "layers": 200, "target_s": 60.0, "target_peak_gib": 4.0,
           "peer": False},
}
STAGES = ("import", "read", "door checks", "stats", "surfels", "voting+fitting", "write")


def write_ply(path: Path, points) -> Path:
    """``points`` (n, 3) as a binary little-endian PLY of doubles (written once, then reused)."""
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        fh.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\nproperty double x\n"
                 "property double y\nproperty double z\nend_header\n".encode())
        fh.write(np.ascontiguousarray(points, "<f8").tobytes())
    tmp.replace(path)
    return path


def inputs(case: str) -> dict:
    """The files of a case: what thicklayer reads (and with which options), what the peer reads."""
    spec = CASES[case]
    if spec["cloud"] == "bunny":
        from common import BUNNY_CONF, load_bunny

        peer_file = INPUTS / "bunny-merged.ply"
        if not peer_file.exists():
            write_ply(peer_file, load_bunny()[0].points)
        return {"file": str(BUNNY_CONF), "options": ["--units", "m", "--axis", "y"], "units": "m", "axis": "y",
                "peer_file": str(peer_file)}
    f = INPUTS / f"torus-{spec['n']}.ply"
    if not f.exists():
        from common import SHAPES

        write_ply(f, SHAPES["torus-z"]().sample(spec["n"], noise=0.0, seed=1))
    return {"file": str(f), "options": [], "units": "mm", "axis": "z", "peer_file": str(f)}


class PssSampler:
    """Peak of the summed proportional set size (PSS) of a process (``root``, else this one) and its descendants.

    ``ru_maxrss`` of RUSAGE_SELF misses forked workers and RUSAGE_CHILDREN
    gives only the largest one; summing RSS would count the pages they share
    copy-on-write several times. PSS splits shared pages among the sharers,
    so the sum is the memory the whole job held. Sampled every 50 ms from
    ``/proc`` (Linux); ``peak`` stays 0 where ``/proc`` has no ``smaps_rollup``.
    """

    def __init__(self, root: int | None = None, interval: float = 0.05):
        import threading

        self.root, self.interval, self.peak = root, interval, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _pids(pid: int) -> list[int]:
        out, todo = [], [pid]
        while todo:
            p = todo.pop()
            out.append(p)
            try:
                for task in os.listdir(f"/proc/{p}/task"):
                    with open(f"/proc/{p}/task/{task}/children") as fh:
                        todo.extend(int(c) for c in fh.read().split())
            except OSError:
                pass
        return out

    @staticmethod
    def _pss(pid: int) -> int:
        try:
            with open(f"/proc/{pid}/smaps_rollup") as fh:
                for line in fh:
                    if line.startswith("Pss:"):
                        return int(line.split()[1]) * 1024
        except OSError:
            pass
        return 0

    def _run(self):
        root = self.root or os.getpid()
        while not self._stop.is_set():
            self.peak = max(self.peak, sum(self._pss(p) for p in self._pids(root)))
            self._stop.wait(self.interval)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def timed_process(cmd: list[str]) -> dict:
    """Run ``cmd``; its wall time, CPU (user+sys, itself and its waited-for workers), peak memory, output."""
    t = time.perf_counter()
    load = os.getloadavg()[0]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with PssSampler(proc.pid) as sampler:
        out, err = proc.communicate()
    wall = time.perf_counter() - t
    # the child is reaped by communicate(): its rusage is in RUSAGE_CHILDREN, as the increase of the totals
    return {"wall_s": wall, "returncode": proc.returncode, "stdout": out, "stderr": err,
            "load_average_1min": load, "peak_total_pss_bytes": sampler.peak}


def _children_usage() -> tuple[float, int]:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime, r.ru_maxrss * 1024


def measure(cmd: list[str]) -> dict:
    cpu0, _ = _children_usage()
    r = timed_process(cmd)
    cpu1, maxrss = _children_usage()
    # RUSAGE_CHILDREN's maxrss is the largest of all children so far: one fresh helper process per
    # measurement (main runs each in its own ``--measure`` process) keeps it this command's own
    r.update(cpu_s=cpu1 - cpu0, peak_rss_bytes=maxrss, peak_bytes=max(maxrss, r["peak_total_pss_bytes"]))
    return r


def thicklayer_command(case: str, out: Path) -> list[str]:
    spec, f = CASES[case], inputs(case)
    exe = Path(sys.executable).with_name("thicklayer")
    head = [str(exe)] if exe.exists() else [sys.executable, "-c", "from thicklayer.cli import main; main()"]
    return head + ["slice", f["file"], *f["options"], "--layers", str(spec["layers"]), "-o", str(out), "--json"]


def stages_child(case: str, out: str) -> dict:
    """The ``slice`` pipeline in this fresh process, each stage timed (see the module docstring)."""
    t_all = time.perf_counter()
    t = {}
    t0 = time.perf_counter()
    from thicklayer import cli
    from thicklayer.core import io
    from thicklayer.core.checks import MIN_POINTS, check_layer_height
    from thicklayer.core.slicer import slice_cloud

    t["import"] = time.perf_counter() - t0
    spec, f = CASES[case], inputs(case)
    src = f["file"]
    t0 = time.perf_counter()
    raw = io._read_any(Path(src), src)
    t["read"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cloud = io._finish(raw.points, raw.normals, io.unit_scale(f["units"], src), f["units"],
                       io.build_rotation(f["axis"], src), io.recenter_mode("auto", src), src, MIN_POINTS,
                       raw.notes, True, raw.views)
    check_layer_height(cloud, None, spec["layers"], axis_name=f["axis"])
    t["door checks"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = slice_cloud(cloud, layers=spec["layers"])
    slicing = time.perf_counter() - t0
    for k in ("stats", "surfels", "incidence"):
        t[k] = float(result.timings.get(k, 0.0))
    # the planes' voting and fitting run in worker processes: their wall time is the rest of the
    # slicing; the slicer's own figures for them are CPU time summed over the workers
    # (incidence weights are computed within the surfels' timer: part of it, not added to it)
    t["voting+fitting"] = slicing - t["stats"] - t["surfels"]
    t["voting cpu"] = float(result.timings.get("voting", 0.0))
    t["fitting cpu"] = float(result.timings.get("fitting", 0.0))
    t0 = time.perf_counter()
    cli.write_json_atomic(out, result.to_dict())
    t["write"] = time.perf_counter() - t0
    return {"stages_s": t, "slicing_s": slicing, "in_process_s": time.perf_counter() - t_all,
            "points": len(cloud), "contours": sum(len(L.contours) for L in result.layers)}


def peer_child(case: str, out: str) -> dict:
    """The peer end to end in this fresh process: import, read the PLY, Poisson + sections, write JSON."""
    t = {}
    t0 = time.perf_counter()
    import numpy as np
    import open3d as o3d
    from peer_poisson import poisson_slice

    t["import"] = time.perf_counter() - t0
    spec, f = CASES[case], inputs(case)
    t0 = time.perf_counter()
    pts = np.asarray(o3d.io.read_point_cloud(f["peer_file"]).points, float)
    t["read"] = time.perf_counter() - t0
    z = planes(float(pts[:, 2].min()), float(pts[:, 2].max()), spec["layers"])
    layers, timings, _ = poisson_slice(pts, z)
    t.update({k: v for k, v in timings.items() if k != "total"})
    t0 = time.perf_counter()
    doc = {"layers": [{"z": float(L.z), "polylines": [{"closed": bool(c.closed), "points": np.asarray(c.points).tolist()}
                                                       for c in L.contours]} for L in layers]}
    tmp = Path(out).with_suffix(".tmp")
    tmp.write_text(json.dumps(doc))
    tmp.replace(out)
    t["write"] = time.perf_counter() - t0
    return {"stages_s": t, "points": len(pts), "contours": sum(len(L.contours) for L in layers)}


def measure_child(case: str, method: str) -> dict:
    """One measurement, run from a fresh helper process (so RUSAGE_CHILDREN holds this command alone)."""
    out = RESULTS / f"speed-{case}-{method}.json"
    if method == "thicklayer":
        cmd = thicklayer_command(case, out)
    else:
        cmd = [sys.executable, __file__, "--child", method, case, str(out)]
    r = measure(cmd)
    r["command"] = cmd
    if r["returncode"] != 0:
        r["error"] = (r["stderr"].strip().splitlines() or ["failed"])[-1]
    elif method == "thicklayer":
        summary = json.loads(r["stdout"])
        r["cli_timings_s"] = summary.get("timings_s", {})
        r["points"] = summary.get("points")
    else:
        r.update(json.loads(r["stdout"].strip().splitlines()[-1]))
    r.pop("stdout")
    r["stderr"] = r["stderr"][-2000:]
    return r


def run(case: str, method: str) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--measure", case, method], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"case": case, "method": method, "error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    return {"case": case, "method": method, **json.loads(proc.stdout.strip().splitlines()[-1])}


def verdict(case: str, r: dict, peer: dict | None) -> tuple[bool | None, str]:
    spec = CASES[case]
    notes, ok = [], True
    if spec.get("target_s") is not None:
        good = r["wall_s"] <= spec["target_s"]
        ok &= good
        notes.append(f"wall <= {spec['target_s']:g} s {'✓' if good else '✗'}")
    if spec.get("target_peak_gib") is not None:
        good = r["peak_bytes"] <= spec["target_peak_gib"] * GIB
        ok &= good
        notes.append(f"peak <= {spec['target_peak_gib']:g} GiB {'✓' if good else '✗'}")
    if spec.get("target_ratio") is not None and peer is not None and "wall_s" in peer:
        ratio = peer["wall_s"] / r["wall_s"]
        good = ratio >= spec["target_ratio"]
        ok &= good
        notes.append(f"peer / thicklayer {ratio:.2f}x >= {spec['target_ratio']:g}x {'✓' if good else '✗'}")
    return (ok if notes else None), ", ".join(notes) or "no target"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-peer", action="store_true", help="skip the Open3D Screened Poisson peer")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--repeat", type=int, default=1, help="runs of each thicklayer process (the best is judged)")
    ap.add_argument("--measure", nargs=2, metavar=("CASE", "METHOD"), help=argparse.SUPPRESS)
    ap.add_argument("--child", nargs=3, metavar=("WHAT", "CASE", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(RESULTS / "speed.json"))
    args = ap.parse_args(argv)
    if args.child:
        what, case, out = args.child
        print(json.dumps((stages_child if what == "stages" else peer_child)(case, out), default=float))
        return {}
    if args.measure:
        print(json.dumps(measure_child(*args.measure), default=float))
        return {}
    cases = [c for c in args.cases.split(",") if c]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"--cases: unknown {', '.join(unknown)} (known: {', '.join(CASES)})")
    for c in cases:  # inputs written before any timing
        inputs(c)
    print("process: the whole command timed from outside (start-up, imports, reading, door checks, slicing, "
          "writing); cpu: user+sys of it and its workers; load: 1-min load average at its start (2 cores: above 2 "
          "other jobs inflate the wall times); peak MiB: max of its ru_maxrss and its process tree's sampled PSS")
    print(f"{'case':<7}{'method':<12}{'points':>10}{'layers':>7}{'wall s':>8}{'cpu s':>8}{'load':>6}{'peak MiB':>9}"
          "  verdict")
    results = []
    for case in cases:
        spec = CASES[case]
        tls = [run(case, "thicklayer") for _ in range(max(1, args.repeat))]
        good = [r for r in tls if "wall_s" in r]
        tl = min(good, key=lambda r: r["wall_s"]) if good else tls[0]
        tl["all_walls_s"] = [r.get("wall_s") for r in tls]
        st = run(case, "stages")
        pe = run(case, "peer") if spec["peer"] and not args.no_peer else None
        results += [tl, st] + ([pe] if pe else [])
        for method, r in (("thicklayer", tl), ("peer", pe)):
            if r is None:
                continue
            if "error" in r:
                print(f"{case:<7}{method:<12}  error: {r['error']}", flush=True)
                continue
            ok, notes = verdict(case, r, pe) if method == "thicklayer" else (None, "")
            tag = "" if ok is None else ("PASS " if ok else "FAIL ")
            walls = "" if len(tl["all_walls_s"]) < 2 or method != "thicklayer" else \
                f" (runs: {', '.join(f'{w:.2f}' for w in tl['all_walls_s'] if w is not None)})"
            print(f"{case:<7}{method:<12}{r.get('points') or 0:>10,}{spec['layers']:>7}{r['wall_s']:>8.2f}"
                  f"{r['cpu_s']:>8.1f}{r['load_average_1min']:>6.1f}{r['peak_bytes'] / 2**20:>9.0f}  {tag}{notes}{walls}",
                  flush=True)
        if "stages_s" in st:
            s = st["stages_s"]
            own = tl.get("cli_timings_s", {}).get("wall")
            startup = tl["wall_s"] - own if own is not None and "wall_s" in tl else float("nan")
            print(f"{'':<7}stages (s): start-up and exit {startup:.2f} (the command's process wall - its own "
                  "in-command wall, same run); one in-process run: "
                  + ", ".join(f"{k} {s[k]:.2f}" + (f" (of which incidence weights {s['incidence']:.2f})"
                                                      if k == "surfels" and s.get("incidence") else "")
                              for k in STAGES if k in s)
                  + f" (worker CPU: voting {s['voting cpu']:.2f}, fitting {s['fitting cpu']:.2f}); in-process total "
                    f"{st['in_process_s']:.2f}, process wall of this run {st['wall_s']:.2f}", flush=True)
        else:
            print(f"{'':<7}stages: error: {st.get('error')}", flush=True)
        if pe and "stages_s" in pe:
            print(f"{'':<7}peer stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in pe["stages_s"].items()
                                                         if k != "trimmed_fraction"), flush=True)
        if pe and "wall_s" in pe and "wall_s" in tl:
            print(f"{'':<7}peer / thicklayer: wall {pe['wall_s']:.1f} / {tl['wall_s']:.1f} s = "
                  f"{pe['wall_s'] / tl['wall_s']:.2f}x, cpu {pe['cpu_s']:.1f} / {tl['cpu_s']:.1f} s = "
                  f"{pe['cpu_s'] / max(tl['cpu_s'], 1e-9):.2f}x", flush=True)
    out = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "code": code_version(), "cases": CASES, "results": results}
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    print(f"figures written to {args.out}")
    return out


if __name__ == "__main__":
    main()
