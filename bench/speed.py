"""Speed benchmark: wall time and peak memory of thicklayer (and the Poisson peer).

Each case runs in a fresh subprocess, so its peak resident memory
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``, which sees numpy's and the C
extensions' allocations, unlike ``tracemalloc``) belongs to that case alone.
The timed part is ``cloud_from_array`` (or, for the bunny, nothing: reading
is timed apart) plus ``slice_cloud(cloud, layers=N)``; making the synthetic
points is not timed. ``rss before`` is the peak before slicing (interpreter,
imports and the input points).

Cases and targets: a 54,000-point torus at 100 layers (<= 3 s), the 362,272-point
bunny scans at 50 layers (<= 10 s), 1,000,000 torus points at 200 layers
(<= 60 s, peak <= 4 GiB, judged on the larger of the process's
``ru_maxrss`` and the sampled total PSS of it and its forked workers). The Screened Poisson peer (normals, orientation,
depth-9 reconstruction, trimming, slicing) runs on the 54k torus and the
bunny, and the time ratio is printed. Writes ``bench/results/speed.json``::

    python bench/speed.py [--no-peer] [--cases 54k,bunny,1M]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from common import RESULTS, code_version, planes

GIB = 1024**3
CASES = {
    "54k": {"shape": "torus-z", "n": 54_000, "noise": 0.0, "layers": 100, "target_s": 3.0},
    "54k-noisy": {"shape": "torus-z", "n": 54_000, "noise": 0.1, "layers": 100, "target_s": None},
    "bunny": {"shape": "bunny", "layers": 50, "target_s": 10.0},
    "1M": {"shape": "torus-z", "n": 1_000_000, "noise": 0.0, "layers": 200, "target_s": 60.0,
           "target_peak_gib": 4.0},
}
PEER_CASES = ("54k", "bunny")
DEFAULT_CASES = ("54k", "54k-noisy", "bunny", "1M")


def _rss_bytes(who: str = "self") -> int:
    import resource

    w = resource.RUSAGE_SELF if who == "self" else resource.RUSAGE_CHILDREN
    return resource.getrusage(w).ru_maxrss * 1024  # KiB on Linux


def _cpu_s() -> float:
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


class PssSampler:
    """Peak of the summed proportional set size (PSS) of this process and its descendants.

    ``ru_maxrss`` of RUSAGE_SELF misses forked workers and RUSAGE_CHILDREN
    gives only the largest one; summing RSS would count the pages they share
    copy-on-write several times. PSS splits shared pages among the sharers,
    so the sum is the memory the whole job held. Sampled every 50 ms from
    ``/proc`` (Linux); ``peak`` stays 0 where ``/proc`` has no ``smaps_rollup``.
    """

    def __init__(self, interval: float = 0.05):
        import threading

        self.interval, self.peak = interval, 0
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
        me = os.getpid()
        while not self._stop.is_set():
            self.peak = max(self.peak, sum(self._pss(p) for p in self._pids(me)))
            self._stop.wait(self.interval)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def child(case: str, method: str) -> dict:
    """Run one case in this (fresh) process; returns its figures."""
    spec = CASES[case]
    out = {"case": case, "method": method, "layers": spec["layers"]}
    if spec["shape"] == "bunny":
        from common import load_bunny

        t = time.perf_counter()
        cloud, reader = load_bunny()
        out.update(read_s=time.perf_counter() - t, reader=reader)
        points = cloud.points
    else:
        from common import SHAPES

        shape = SHAPES[spec["shape"]]()
        points = shape.sample(spec["n"], noise=spec["noise"], seed=1)
        cloud = None
    out["points"] = len(points)
    out["rss_before_bytes"] = _rss_bytes()
    out["load_average_1min"] = os.getloadavg()[0]
    cpu0 = _cpu_s()
    sampler = PssSampler().__enter__()
    t = time.perf_counter()
    if method == "thicklayer":
        from thicklayer.core.io import cloud_from_array
        from thicklayer.core.slicer import slice_cloud

        if cloud is None:
            cloud = cloud_from_array(points)
        result = slice_cloud(cloud, layers=spec["layers"])
        out["contours"] = sum(len(L.contours) for L in result.layers)
        out["stages_s"] = dict(result.timings)
    else:
        from peer_poisson import poisson_slice

        z = points[:, 2]
        layers, timings, (v, f) = poisson_slice(points, planes(float(z.min()), float(z.max()), spec["layers"]))
        out["contours"] = sum(len(L.contours) for L in layers)
        out["stages_s"] = timings
        out["mesh_faces"] = len(f)
    out["wall_s"] = time.perf_counter() - t
    sampler.__exit__()
    out["cpu_s"] = _cpu_s() - cpu0
    out["peak_rss_bytes"] = _rss_bytes()
    out["peak_worker_rss_bytes"] = _rss_bytes("children")
    out["peak_total_pss_bytes"] = sampler.peak
    out["peak_bytes"] = max(out["peak_rss_bytes"], sampler.peak)
    return out


def run_case(case: str, method: str) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", case, method], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"case": case, "method": method, "error": proc.stderr.strip().splitlines()[-1:] or ["failed"]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def verdict(r: dict) -> tuple[bool | None, str]:
    spec = CASES[r["case"]]
    notes, ok = [], True
    if spec.get("target_s") is not None:
        good = r["wall_s"] <= spec["target_s"]
        ok &= good
        notes.append(f"time <= {spec['target_s']:g} s {'✓' if good else '✗'}")
    if spec.get("target_peak_gib") is not None:
        good = r["peak_bytes"] <= spec["target_peak_gib"] * GIB
        ok &= good
        notes.append(f"peak <= {spec['target_peak_gib']:g} GiB {'✓' if good else '✗'}")
    return (ok if notes else None), ", ".join(notes) or "no target"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-peer", action="store_true", help="skip the Open3D Screened Poisson peer")
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES))
    ap.add_argument("--child", nargs=2, metavar=("CASE", "METHOD"), help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(RESULTS / "speed.json"))
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(*args.child), default=float))
        return {}
    results = []
    print("wall s: slicing wall time (cloud_from_array + slice_cloud; the peer: normals, orientation, "
          "Poisson, trim, slice); cpu s: user+sys of the process and its workers; load: 1-min load "
          "average when the case started (2 cores: above 2 the wall times are inflated by other jobs); "
          "MiB: before = peak RSS before slicing, self = ru_maxrss of the process, worker = largest "
          "forked worker's ru_maxrss, total = sampled peak PSS of the process and all its workers")
    print(f"{'case':<11}{'method':<11}{'points':>10}{'layers':>7}{'wall s':>9}{'cpu s':>8}{'read s':>8}"
          f"{'load':>6}{'before':>8}{'self':>7}{'worker':>8}{'total':>7}  verdict")
    for case in [c for c in args.cases.split(",") if c]:
        methods = ["thicklayer"] + (["poisson"] if case in PEER_CASES and not args.no_peer else [])
        for method in methods:
            r = run_case(case, method)
            results.append(r)
            if "error" in r:
                print(f"{case:<11}{method:<11}  error: {r['error'][0]}", flush=True)
                continue
            ok, notes = verdict(r) if method == "thicklayer" else (None, "")
            tag = "" if ok is None else ("PASS" if ok else "FAIL")
            read = f"{r['read_s']:8.2f}" if "read_s" in r else f"{'-':>8}"
            mib = [r[k] / 2**20 for k in ("rss_before_bytes", "peak_rss_bytes", "peak_worker_rss_bytes",
                                            "peak_total_pss_bytes")]
            print(f"{case:<11}{method:<11}{r['points']:>10,}{r['layers']:>7}{r['wall_s']:>9.2f}{r['cpu_s']:>8.1f}"
                  f"{read}{r['load_average_1min']:>6.1f}{mib[0]:>8.0f}{mib[1]:>7.0f}{mib[2]:>8.0f}{mib[3]:>7.0f}"
                  f"  {tag} {notes}", flush=True)
    ratios = {}
    for case in PEER_CASES:
        tl = next((r for r in results if r["case"] == case and r["method"] == "thicklayer" and "wall_s" in r), None)
        pe = next((r for r in results if r["case"] == case and r["method"] == "poisson" and "wall_s" in r), None)
        if tl and pe:
            ratios[case] = {"wall": pe["wall_s"] / tl["wall_s"], "cpu": pe["cpu_s"] / tl["cpu_s"]}
            print(f"{case}: Poisson peer / thicklayer: wall {pe['wall_s']:.1f} / {tl['wall_s']:.1f} s = "
                  f"{ratios[case]['wall']:.2f}x, cpu {pe['cpu_s']:.1f} / {tl['cpu_s']:.1f} s = "
                  f"{ratios[case]['cpu']:.2f}x")
    out = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "code": code_version(), "cases": CASES, "results": results,
           "peer_over_thicklayer": ratios}
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    print(f"figures written to {args.out}")
    return out


if __name__ == "__main__":
    main()
