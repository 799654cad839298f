"""Adaptive slabs benchmark: slab counts and deviations, uniform layer heights against a tolerance plan.

For each case (a cloud, a side kind, a tolerance) the figure of a slab is the 99th percentile of the
distance from the cloud's points between its planes to the part, each slab on its own, the points no
slab of ``MIN_THICKNESS`` brings within the tolerance (the *floor*: an end the sections miss, an open
base the part closes, outliers) aside, for uniform and adaptive alike. Printed per case:

* the uniform sweep: for layer heights ``UNIFORM_MM`` (whole millimetres, planes from the cloud's
  bottom), the slab count and the worst slab's predicted p99 (the planner's own estimate,
  :mod:`thicklayer.planning.adaptive`: the points against the side predicted from the slicer's
  contours);
* the coarsest uniform height that meets the tolerance, and the adaptive plan's slab count at that
  tolerance: target ``adaptive <= 0.6 x uniform``;
* at the adaptive plan's slab count, the worst uniform slab against the adaptive worst slab: target
  ``adaptive <= 0.5 x uniform``;
* real builds (``build_part``; ``--no-build`` skips them): the adaptive part (``tolerance=``,
  measured and refined by the build itself) and the coarsest uniform part that meets the tolerance
  by the estimate, each with the build's deviation report: worst slab p99 (floor aside), overall
  p99 / p95 / max over every point, the floor count, the build times.

Cases (``--cases``, default all): ``sphere`` (R 150 mm, 60,000 area-uniform points, slanted, 0.3 mm:
the issue's target is every slab within it and fewer slabs than the uniform height that meets it),
``bunny`` (samples/bunny.ply, axis y), ``scans`` (the merged Stanford bunny scans of
../shared/data, a fixed random 60,000 of their points) and ``rocker`` (the rocker arm of
../shared/data, 60,000 points sampled on it, bench/rocker.py's frame), each slanted and curved.
Results go to ``bench/results/adaptive.json``::

    .venv/bin/python bench/adaptive.py [--cases sphere,bunny-slanted] [--no-build]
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
from thicklayer.planning.adaptive import AdaptivePlanner

os.environ.setdefault("THICKLAYER_WORKERS", "2")

#: Uniform layer heights swept, mm.
UNIFORM_MM = (3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50)
#: Points of the larger clouds kept (a fixed random subsample).
N_POINTS = 60_000
SEED = 0


def _subsample(pts: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    if len(pts) <= n:
        return pts
    return pts[np.sort(np.random.default_rng(SEED).choice(len(pts), n, replace=False))]


def cloud_of(name: str):
    if name == "sphere":
        from thicklayer.core.analytic import Sphere

        return cloud_from_array(Sphere(150.0).sample(N_POINTS, seed=SEED))
    if name == "bunny":
        return read_cloud(ROOT / "samples" / "bunny.ply", axis="y")
    if name == "scans":
        c, _ = load_bunny()
        return cloud_from_array(_subsample(c.points))
    if name == "rocker":
        from rocker import load_rocker, sample_mesh

        v, f = load_rocker()
        return cloud_from_array(sample_mesh(v, f, N_POINTS))
    raise SystemExit(f"unknown cloud {name}")


#: case -> (cloud, sides, tolerance mm)
CASES = {
    "sphere": ("sphere", "slanted", 0.3),
    "bunny-slanted": ("bunny", "slanted", 1.0),
    "bunny-curved": ("bunny", "curved", 1.0),
    "scans-slanted": ("scans", "slanted", 1.0),
    "scans-curved": ("scans", "curved", 1.0),
    "rocker-slanted": ("rocker", "slanted", 0.3),
    "rocker-curved": ("rocker", "curved", 0.3),
}


def uniform_ks(planner: AdaptivePlanner, h_mm: float) -> list[int]:
    k = int(round(h_mm / planner.step))
    return sorted(set(list(range(0, planner.ktop, k)) + [((planner.ktop + k - 1) // k) * k]))


def uniform_worst(planner: AdaptivePlanner, h_mm: float) -> tuple[int, float]:
    """(slabs, worst slab figure) of uniform slabs ``h_mm`` thick from the planner's first plane."""
    ks = uniform_ks(planner, h_mm)
    return len(ks) - 1, max(planner.figure(i, j) for i, j in zip(ks[:-1], ks[1:]))


def uniform_at_count(planner: AdaptivePlanner, n: int) -> tuple[float, int, float]:
    """(height, slabs, worst) of the thinnest whole-grid uniform height giving at most ``n`` slabs."""
    k = max(1, int(np.ceil(planner.ktop / n)))
    h = k * planner.step
    cnt, worst = uniform_worst(planner, h)
    return h, cnt, worst


def measured(part, planner: AdaptivePlanner, cloud) -> dict:
    """The build's deviation report: per-slab p99 of the planner's points, floor aside; overall figures."""
    rep = part.deviation(planner.points)
    per = planner.measured_figures(part.planes, rep.distances)
    full = part.deviation(cloud).distances
    return {"slabs": len(part.slabs), "worst_slab_p99": max(per), "per_slab_p99": per,
            "overall_p99": float(np.percentile(full, 99)), "overall_p95": float(np.percentile(full, 95)),
            "overall_max": float(full.max()), "genus": part.genus, "bodies": part.bodies,
            "volume_mm3": part.volume, "timings_s": dict(part.timings)}


def run_case(name: str, build: bool) -> dict:
    cloud_name, sides, tol = CASES[name]
    out: dict = {"case": name, "cloud": cloud_name, "sides": sides, "tolerance_mm": tol}
    t = time.perf_counter()
    cloud = cloud_of(cloud_name)
    slicer = Slicer(cloud, SliceParams(close_gaps=True))
    slicer.surfels
    out["points"] = len(cloud.points)
    out["slicer_s"] = time.perf_counter() - t

    def sampler(z):
        z = np.asarray(z, float)
        return [layer.contours for layer in slicer.slice_at(z, workers=1 if len(z) < 16 else None)]

    t = time.perf_counter()
    planner = AdaptivePlanner(sampler, cloud.points, sides, tolerance=tol)
    plan = planner.plan()
    out["plan_s"] = time.perf_counter() - t
    H = planner.zmax - planner.zmin
    sweep = []
    for h in UNIFORM_MM:
        if h > H:
            break
        n, w = uniform_worst(planner, h)
        sweep.append({"height_mm": h, "slabs": n, "worst_p99": w, "pooled_p99": planner.pooled(uniform_ks(planner, h))})
    meets = [s for s in sweep if s["worst_p99"] <= tol]
    coarsest = max(meets, key=lambda s: s["height_mm"]) if meets else None
    n_a = len(plan.slabs)
    hc, nc, wc = uniform_at_count(planner, n_a)
    worst_a = max(s.estimate for s in plan.slabs)
    ks_a = [int(round((z - planner.z0) / planner.step)) for z in plan.planes]
    pooled_a = planner.pooled(ks_a)
    pooled_u = planner.pooled(uniform_ks(planner, hc))
    out.update(adaptive_pooled_p99=pooled_a, same_count_uniform_pooled_p99=pooled_u)
    pooled_meets = [s for s in sweep if s["pooled_p99"] <= pooled_a]
    pooled_coarsest = max(pooled_meets, key=lambda s: s["height_mm"]) if pooled_meets else None
    out["pooled_coarsest_uniform"] = pooled_coarsest
    out.update(sweep=sweep, coarsest_uniform=coarsest, adaptive_slabs=n_a,
               adaptive_thicknesses=[float(x) for x in plan.thicknesses], adaptive_worst_est=worst_a,
               adaptive_one_fewer=plan.one_fewer, floor_points=plan.floor_points, planner_points=plan.points,
               same_count_uniform={"height_mm": hc, "slabs": nc, "worst_p99": wc},
               ratio_slabs=(n_a / coarsest["slabs"]) if coarsest else None,
               ratio_p99_same_count=worst_a / wc if wc > 0 else None, evaluations=planner.evaluations)
    lines = [f"== {name}: {cloud_name} ({len(cloud.points)} points), {sides} sides, tolerance {tol} mm "
             f"(p99 per slab, {plan.floor_points} of {plan.points} planner points beyond it at "
             f"{planner.min_thickness:g} mm slabs aside)",
             "uniform  h mm: " + " ".join(f"{s['height_mm']:>6g}" for s in sweep),
             "        slabs: " + " ".join(f"{s['slabs']:>6d}" for s in sweep),
             "    worst p99: " + " ".join(f"{s['worst_p99']:>6.3f}" for s in sweep),
             "   pooled p99: " + " ".join(f"{s['pooled_p99']:>6.3f}" for s in sweep),
             f"adaptive: {n_a} slabs {plan.thicknesses.min():.3g}-{plan.thicknesses.max():.3g} mm, worst p99 "
             f"(estimate) {worst_a:.3f} mm, one slab fewer {plan.one_fewer}; planned in {out['plan_s']:.1f} s "
             f"({planner.evaluations} slab estimates)"]
    if coarsest:
        lines.append(f"same p99: coarsest uniform meeting {tol} mm is {coarsest['height_mm']} mm "
                     f"({coarsest['slabs']} slabs); adaptive / uniform slabs = {out['ratio_slabs']:.2f} (target <= 0.6)")
    else:
        lines.append(f"same p99: no uniform height from {UNIFORM_MM[0]} mm meets {tol} mm")
    lines.append(f"same count {n_a}: uniform {hc:g} mm ({nc} slabs) worst p99 {wc:.3f} mm; adaptive / uniform p99 = "
                 f"{out['ratio_p99_same_count']:.2f} (target <= 0.5)")
    lines.append(f"pooled p99 (all planner points, floor aside): adaptive {pooled_a:.3f} mm; uniform at the same count "
                 f"{pooled_u:.3f} mm (ratio {pooled_a / pooled_u if pooled_u else float('nan'):.2f}); coarsest uniform "
                 "with a pooled p99 at most the adaptive one: " + (f"{pooled_coarsest['height_mm']} mm, "
                 f"{pooled_coarsest['slabs']} slabs (ratio {n_a / pooled_coarsest['slabs']:.2f})" if pooled_coarsest
                 else "none"))
    print("\n".join(lines), flush=True)
    if build:
        from thicklayer.build import build_part

        t = time.perf_counter()
        part = build_part(slicer, tolerance=tol, sides=sides)
        wall = time.perf_counter() - t
        m = measured(part, planner, cloud)
        m.update(wall_s=wall, rounds=part.adaptive.rounds, thicknesses=[float(x) for x in part.thicknesses],
                 summary=part.adaptive.summary())
        out["adaptive_build"] = m
        print(f"adaptive build: {m['slabs']} slabs, worst slab p99 {m['worst_slab_p99']:.3f} mm (floor aside), overall "
              f"p99 {m['overall_p99']:.3f} / p95 {m['overall_p95']:.3f} / max {m['overall_max']:.3f} mm, "
              f"{m['bodies']} body, genus {m['genus']}, {part.adaptive.rounds} refinement round(s), {wall:.0f} s",
              flush=True)
        for line in part.adaptive.summary():
            print("   ", line)
        if coarsest:
            t = time.perf_counter()
            upart = build_part(slicer, layer_height=float(coarsest["height_mm"]), sides=sides)
            uwall = time.perf_counter() - t
            u = measured(upart, planner, cloud)
            u.update(wall_s=uwall, height_mm=coarsest["height_mm"])
            out["uniform_build"] = u
            print(f"uniform build {coarsest['height_mm']} mm: {u['slabs']} slabs, worst slab p99 "
                  f"{u['worst_slab_p99']:.3f} mm, overall p99 {u['overall_p99']:.3f} / p95 {u['overall_p95']:.3f} / "
                  f"max {u['overall_max']:.3f} mm, {uwall:.0f} s; planning overhead {m['wall_s'] / uwall:.2f} x",
                  flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
    ap.add_argument("--no-build", action="store_true", help="estimates only, no real builds")
    ap.add_argument("--out", default=str(RESULTS / "adaptive.json"))
    a = ap.parse_args()
    if not DATA.exists():
        print(f"note: {DATA} not found: the scans and rocker cases will fail")
    results = {"version": code_version(), "cases": []}
    path = a.out
    os.makedirs(os.path.dirname(path), exist_ok=True)
    old = json.load(open(path)) if os.path.exists(path) else {"cases": []}
    for name in a.cases.split(","):
        r = run_case(name.strip(), not a.no_build)
        results["cases"].append(r)
        keep = [c for c in old.get("cases", []) if c["case"] not in {x["case"] for x in results["cases"]}]
        with open(path + ".tmp", "w") as fh:
            json.dump({"version": results["version"], "cases": keep + results["cases"]}, fh, indent=1, default=float)
        os.replace(path + ".tmp", path)


if __name__ == "__main__":
    main()
