"""Adaptive slabs benchmark: real builds to a tolerance against the coarsest uniform layer height that meets it.

Every figure is measured on real builds (``build_part`` and its deviation report: the distance from
the planner's points, a fixed random ``MAX_POINTS`` of the cloud, to the built part), every part by
the same rule:

* a slab's figure is the 99th percentile of the distances of the points between its planes, each
  slab on its own;
* set aside for every part alike, the *common floor*: the points the planner's estimate puts beyond
  the tolerance at every thinnest slab it tried (``MIN_THICKNESS``, two partitions half a slab
  apart: the inside of an open base, ends the sections miss, outliers);
* and in a slab of the thinnest thickness (uniform or adaptive) whose figure is still beyond the
  tolerance, that slab's points beyond it (no thinner slab is made: counted, not chased).

The points set aside are counted and printed for each part. Per case (a cloud, a side kind, a
tolerance):

* the adaptive build (``build_part(tolerance=)``: planned, built, measured, the failing slabs
  replanned, ``VERIFY_ROUNDS``; then measured relief, build_part's default ``relief_rounds``: a plan
  of fewer slabs where they measured under their estimates, kept only if its build measures within);
* uniform builds, a bisection over ``UNIFORM_MM`` bracketed by the build at the adaptive's count
  (``MAX_UNIFORM_BUILDS`` more at most): the coarsest uniform height whose measured part meets the
  tolerance. Target: ``adaptive slabs <= 0.6 x its slabs``;
* the uniform build with at most the adaptive's slab count (the thinnest whole-mm height giving it):
  target ``adaptive worst slab p99 <= 0.5 x its worst slab p99``;
* for each part also the pooled p99 and max over every planner point, nothing aside.

Cases (``--cases``, default all): ``sphere`` (R 150 mm, area-uniform points, slanted, 0.3 mm: the
target is every slab within it, with fewer slabs than the uniform height that meets it), ``bunny``
(samples/bunny.ply, axis y), ``scans`` (the merged Stanford bunny scans of ../shared/data) and
``rocker`` (the rocker arm of ../shared/data, points sampled on it, bench/rocker.py's frame, built
along its 45.5 mm hole axis), each slanted and curved, and ``rocker-long-slanted`` (the same points
built along the part's 150 mm extent). Big clouds are decimated for the shared 2-core machine (``--points``: a fixed
random subsample; the output says so). The ratio table closes the run. Results go to
``bench/results/adaptive.json``::

    .venv/bin/python bench/adaptive.py [--cases sphere,bunny-slanted] [--points 30000] [--no-build]

``--no-build``: the planner's estimates only (the same rule on the sides it predicts).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from common import DATA, RESULTS, ROOT, code_version, load_bunny

from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.core.slicer import SliceParams, Slicer
from thicklayer.errors import ThickLayerError
from thicklayer.planning.adaptive import AdaptivePlanner, _quantile, slicer_sampler

os.environ.setdefault("THICKLAYER_WORKERS", "2")

#: Uniform layer heights tried, mm.
UNIFORM_MM = (3, 4, 5, 6, 7, 8, 9, 10, 12, 15, 20, 25, 30, 40, 50)
#: Points kept of the larger clouds by default (a fixed random subsample).
N_POINTS = 30_000
SEED = 0


def _subsample(pts: np.ndarray, n: int) -> np.ndarray:
    if len(pts) <= n:
        return pts
    return pts[np.sort(np.random.default_rng(SEED).choice(len(pts), n, replace=False))]


def cloud_of(name: str, n: int = N_POINTS):
    """(cloud, what it is) of a case's cloud name; clouds over ``n`` points decimated to ``n``."""
    if name == "sphere":
        from thicklayer.core.analytic import Sphere

        return cloud_from_array(Sphere(150.0).sample(n, seed=SEED)), f"{n} points sampled on it"
    if name == "bunny":
        c = read_cloud(ROOT / "samples" / "bunny.ply", axis="y")
        if len(c.points) <= n:
            return c, f"all {len(c.points)} points"
        return cloud_from_array(_subsample(c.points, n)), f"decimated: {n} of its {len(c.points)} points"
    if name == "scans":
        c, _ = load_bunny()
        return cloud_from_array(_subsample(c.points, n)), f"decimated: {n} of the {len(c.points)} scan points"
    if name == "rocker":
        from rocker import load_rocker, sample_mesh

        v, f = load_rocker()
        return cloud_from_array(sample_mesh(v, f, n)), f"{n} points sampled on the mesh"
    if name == "rocker-long":  # the same points, built along the part's longest extent (150 mm)
        from rocker import load_rocker, sample_mesh

        v, f = load_rocker()
        return (cloud_from_array(sample_mesh(v, f, n)[:, [2, 0, 1]]),
                f"{n} points sampled on the mesh, build axis its 150 mm extent")
    raise SystemExit(f"unknown cloud {name}")


#: case -> (cloud, sides, tolerance mm)
CASES = {
    "sphere": ("sphere", "slanted", 0.3),
    "bunny-slanted": ("bunny", "slanted", 2.0),
    "bunny-curved": ("bunny", "curved", 2.0),
    "scans-slanted": ("scans", "slanted", 2.0),
    "scans-curved": ("scans", "curved", 2.0),
    "rocker-slanted": ("rocker", "slanted", 1.0),
    "rocker-curved": ("rocker", "curved", 1.0),
    "rocker-long-slanted": ("rocker-long", "slanted", 1.0),
}


#: Adaptive builds: verification rounds (build, measure, replan the failing slabs).
VERIFY_ROUNDS = 2
#: Uniform builds tried per case at most (besides the one at the adaptive's count).
MAX_UNIFORM_BUILDS = 4


def measure(planner: AdaptivePlanner, planes, distances: np.ndarray, common: np.ndarray, tol: float) -> dict:
    """Per-slab figures of a built part by the one rule for every part (the module's docstring).

    ``distances``: of the planner's points (in their order) to the part; ``common``: the common floor.
    """
    planes = np.asarray(planes, float)
    figs, aside, thin = [], 0, 0
    for a, b in zip(planes[:-1], planes[1:]):
        lo = int(np.searchsorted(planner.z, a, "left"))
        hi = len(planner.z) if b >= planner.zmax else int(np.searchsorted(planner.z, b, "left"))
        d, keep = distances[lo:hi], ~common[lo:hi]
        f = _quantile(d[keep], 99.0)
        if f > tol and b - a <= planner.min_thickness + 1e-6:
            left = keep & (d > tol)
            thin += int(left.sum())
            keep &= ~left
            f = _quantile(d[keep], 99.0)
        aside += int((~keep).sum())
        figs.append(f)
    return {"slabs": len(figs), "worst_slab_p99": max(figs), "per_slab_p99": figs,
            "slabs_beyond": int(sum(f > tol * (1 + 1e-9) for f in figs)), "aside": aside, "thin_aside": thin,
            "pooled_p99": _quantile(distances, 99.0), "pooled_max": float(distances.max()),
            "thicknesses": [float(x) for x in np.diff(planes)]}


def estimate(planner: AdaptivePlanner, h: float, common: np.ndarray, tol: float) -> dict:
    """The same figures from the planner's predicted sides, uniform slabs ``h`` mm from its first plane."""
    k = int(round(h / planner.step))
    n = int(np.ceil(planner.ktop / k))
    ks = [i * k for i in range(n + 1)]
    d = np.concatenate([planner.distances(i, j) for i, j in zip(ks[:-1], ks[1:])])
    full = np.full(len(planner.points), np.inf)
    full[: len(d)] = d
    return measure(planner, [planner.zk(i) for i in ks], full, common, tol)


def uniform_planes(planner: AdaptivePlanner, h: float) -> np.ndarray:
    n = int(np.ceil((planner.zmax - planner.z0) / h - 1e-9))
    return planner.z0 + h * np.arange(n + 1)


def height_for_count(planner: AdaptivePlanner, n: int) -> int:
    """The thinnest whole-mm uniform height giving at most ``n`` slabs."""
    h = max(1, int(np.floor((planner.zmax - planner.z0) / n)))
    while len(uniform_planes(planner, h)) - 1 > n:
        h += 1
    return h


def line(tag: str, m: dict, tol: float) -> str:
    th = m["thicknesses"]
    return (f"{tag}: {m['slabs']} slabs {min(th):.3g}-{max(th):.3g} mm, worst slab p99 {m['worst_slab_p99']:.3f} mm"
            f" ({m['slabs_beyond']} slab(s) beyond {tol:g}), aside {m['aside']} points ({m['thin_aside']} of them "
            f"in thinnest slabs), pooled p99 {m['pooled_p99']:.3f} / max {m['pooled_max']:.2f} mm"
            + (f", built in {m['wall_s']:.0f} s" if "wall_s" in m else ""))


def run_case(name: str, build: bool, n_points: int) -> dict:
    cloud_name, sides, tol = CASES[name]
    out: dict = {"case": name, "cloud": cloud_name, "sides": sides, "tolerance_mm": tol}
    t = time.perf_counter()
    cloud, note = cloud_of(cloud_name, n_points)
    slicer = Slicer(cloud, SliceParams(close_gaps=True))
    out["points"], out["cloud_note"] = len(cloud.points), note
    planner = AdaptivePlanner(slicer_sampler(slicer), cloud.points, sides, tolerance=tol)
    planner._make_floor(tol)
    common = planner.floor.copy()
    plan = planner.plan()
    out["plan_s"] = time.perf_counter() - t
    H = planner.zmax - planner.z0
    heights = [h for h in UNIFORM_MM if h <= H]
    est = {h: estimate(planner, h, common, tol) for h in heights}
    meets = [h for h in heights if est[h]["slabs_beyond"] == 0]
    est_coarsest = max(meets) if meets else heights[0]
    print(f"== {name}: {cloud_name}, {note}; {sides} sides, tolerance {tol:g} mm; {len(planner.points)} points "
          f"measured, common floor {int(common.sum())}", flush=True)
    print("estimate  h mm: " + " ".join(f"{h:>6g}" for h in heights))
    print("         slabs: " + " ".join(f"{est[h]['slabs']:>6d}" for h in heights))
    print("     worst p99: " + " ".join(f"{est[h]['worst_slab_p99']:>6.2f}" for h in heights))
    print(f"estimate adaptive: {plan.summary()[0]}; coarsest uniform meeting it by the estimate: {est_coarsest} mm "
          f"({est[est_coarsest]['slabs']} slabs)", flush=True)
    out.update(estimate_sweep={str(h): {k: v for k, v in est[h].items() if k != "per_slab_p99"} for h in heights},
               estimate_adaptive_slabs=len(plan.slabs), estimate_coarsest_uniform_mm=est_coarsest)
    if not build:
        return out
    from thicklayer.build import build_part

    def built(**kw):
        t0 = time.perf_counter()
        part = build_part(slicer, sides=sides, **kw)
        wall = time.perf_counter() - t0
        m = measure(planner, part.planes, part.deviation(planner.points).distances, common, tol)
        m.update(wall_s=wall, bodies=part.bodies, genus=part.genus)
        return part, m

    try:
        part, a = built(tolerance=tol, verify_rounds=VERIFY_ROUNDS)
    except ThickLayerError as exc:  # said, and the case's other figures kept
        out["adaptive_error"] = str(exc).splitlines()[0]
        print(f"adaptive build failed: {out['adaptive_error']}", flush=True)
        return out
    a.update(summary=part.adaptive.summary(), planning_s=part.timings.get("adaptive_planning", 0.0),
             rounds=part.adaptive.rounds)
    out["adaptive"] = a
    print(line("adaptive (built)", a, tol), flush=True)
    for s in part.adaptive.summary()[1:]:
        print("    plan:", s)
    uni: dict[int, dict] = {}

    def uniform(h):
        if h not in uni:
            try:
                _, uni[h] = built(layer_height=float(h), z_start=planner.z0)
            except ThickLayerError as exc:  # a failed build meets nothing; said
                uni[h] = {"error": str(exc).splitlines()[0], "slabs_beyond": -1, "slabs": 0, "worst_slab_p99": np.inf,
                          "wall_s": np.nan}
                print(f"uniform {h} mm: build failed: {uni[h]['error']}", flush=True)
                return uni[h]
            uni[h]["height_mm"] = h
            print(line(f"uniform {h} mm (built)", uni[h], tol), flush=True)
        return uni[h]

    hc = height_for_count(planner, a["slabs"])
    same = uniform(hc)
    # the coarsest meeting it: bisection over the heights (a measured build each), bracketed by the
    # build at the adaptive's count (a thicker uniform slab leans further over)
    good, bad = -1, len(heights)
    if same["slabs_beyond"] == 0:
        good = max(k for k, h in enumerate(heights) if h <= hc)
    else:
        bad = min([k for k, h in enumerate(heights) if h >= hc] + [len(heights)])
    while bad - good > 1 and len(uni) < MAX_UNIFORM_BUILDS + 1:
        m = (good + bad) // 2
        if uniform(heights[m])["slabs_beyond"] == 0:
            good = m
        else:
            bad = m
    ok = [h for h, m in uni.items() if m["slabs_beyond"] == 0]
    coarsest = max(ok) if ok else None
    out.update(uniform={str(h): m for h, m in uni.items()}, coarsest_uniform_mm=coarsest, same_count_uniform_mm=hc)
    out["ratio_slabs"] = a["slabs"] / uni[coarsest]["slabs"] if coarsest else None
    out["ratio_p99_same_count"] = (a["worst_slab_p99"] / same["worst_slab_p99"]
                                   if 0 < same["worst_slab_p99"] < np.inf else None)
    out["adaptive_within"] = a["slabs_beyond"] == 0
    if coarsest:
        print(f"same p99: coarsest uniform meeting {tol:g} mm (measured): {coarsest} mm, {uni[coarsest]['slabs']} slabs; "
              f"adaptive / uniform slabs = {out['ratio_slabs']:.2f} (target <= 0.6)")
    else:
        print(f"same p99: no uniform height tried ({', '.join(f'{h}' for h in sorted(uni))} mm) meets {tol:g} mm")
    r2 = out["ratio_p99_same_count"]
    print(f"same count: uniform {hc} mm ({same['slabs']} slabs) worst slab p99 {same['worst_slab_p99']:.3f} mm; "
          f"adaptive / uniform = " + (f"{r2:.2f}" if r2 is not None else "n/a") + " (target <= 0.5)")
    ref = uni[coarsest or hc]["wall_s"]
    out["planning_overhead"] = a["planning_s"] / ref if ref > 0 else None
    print(f"planning overhead: {a['planning_s']:.0f} s of planning (and verifying) against one uniform build "
          f"({ref:.0f} s): {a['planning_s'] / ref:.2f} x (target <= 2); the whole adaptive build {a['wall_s']:.0f} s "
          f"({a['rounds']} rebuild(s))", flush=True)
    return out


def table(cases: list[dict]) -> list[str]:
    """The ratio table, one row per built case, and the targets' pass / fail."""
    rows = ["| case | tolerance | adaptive slabs (worst p99, aside) | coarsest uniform meeting it | slab ratio "
            "(<= 0.6) | same count: uniform worst p99 | p99 ratio (<= 0.5) | adaptive within |",
            "|---|---|---|---|---|---|---|---|"]
    for c in cases:
        if "adaptive_error" in c:
            rows.append(f"| {c['case']} | {c['tolerance_mm']:g} | build failed: {c['adaptive_error'][:80]} | | | | | |")
        if "adaptive" not in c:
            continue
        a, co = c["adaptive"], c["coarsest_uniform_mm"]
        u = c["uniform"].get(str(co)) if co else None
        s = c["uniform"][str(c["same_count_uniform_mm"])]
        r1, r2 = c["ratio_slabs"], c["ratio_p99_same_count"]
        rows.append(f"| {c['case']} | {c['tolerance_mm']:g} | {a['slabs']} ({a['worst_slab_p99']:.2f}, {a['aside']}) | "
                    + (f"{co} mm: {u['slabs']} ({u['worst_slab_p99']:.2f}, {u['aside']})" if u else "none tried") + " | "
                    + (f"{r1:.2f} {'met' if r1 <= 0.6 else 'NOT met'}" if r1 is not None else "n/a") + " | "
                    + f"{c['same_count_uniform_mm']} mm: {s['slabs']} ({s['worst_slab_p99']:.2f}) | "
                    + (f"{r2:.2f} {'met' if r2 <= 0.5 else 'NOT met'}" if r2 is not None else "n/a") + " | "
                    + ("yes" if c["adaptive_within"] else f"NO ({a['slabs_beyond']} slabs)") + " |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
    ap.add_argument("--no-build", action="store_true", help="estimates only, no real builds")
    ap.add_argument("--points", type=int, default=N_POINTS, help="decimate bigger clouds to this many points")
    ap.add_argument("--out", default=str(RESULTS / "adaptive.json"))
    a = ap.parse_args()
    if not DATA.exists():
        print(f"note: {DATA} not found: the scans and rocker cases will fail")
    results = {"version": code_version(), "cases": []}
    path = a.out
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    old = json.load(open(path)) if os.path.exists(path) else {"cases": []}
    for name in a.cases.split(","):
        r = run_case(name.strip(), not a.no_build, a.points)
        results["cases"].append(r)
        keep = [c for c in old.get("cases", []) if c["case"] not in {x["case"] for x in results["cases"]}]
        with open(path + ".tmp", "w") as fh:
            json.dump({"version": results["version"], "cases": keep + results["cases"]}, fh, indent=1, default=float)
        os.replace(path + ".tmp", path)
    if not a.no_build:
        print("\n".join(table(results["cases"])))


if __name__ == "__main__":
    main()
