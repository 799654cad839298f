"""``--axis auto`` benchmark: the estimated choice against the six axis directions, planned on contours.

For each case (a cloud, a tolerance, slanted sides) the candidates are ranked by the estimate
(:func:`thicklayer.planning.orientation.rank_axes`); then the contour planner
(:class:`thicklayer.planning.adaptive.AdaptivePlanner`, the slicer's contours at every height it
asks for, the deviation measured against the sides it predicts) plans the part along the chosen
direction and along each of +x, -x, +y, -y, +z, -z. Target (issue 16): the choice is at least as
good at the tolerance as the best of the six. Printed: the estimate's best four, and per direction
the planner's slab count, worst slab p99 and floor, and the time.

Cases (``--cases``): ``rocker`` (the rocker arm of ../shared/data, bench/rocker.py's frame, points
sampled on it), ``bracket`` (an L-bracket with filleted edges made with CadQuery, points sampled on
its tessellation, turned by a fixed rotation so that no axis of the file is one of its own).
Results go to ``bench/results/axis_auto.json``::

    .venv/bin/python bench/axis_auto.py [--cases rocker,bracket] [--points 20000]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from common import RESULTS, code_version

from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import SliceParams, Slicer
from thicklayer.planning.adaptive import AdaptivePlanner, slicer_sampler
from thicklayer.planning.orientation import rank_axes

os.environ.setdefault("THICKLAYER_WORKERS", "2")

SEED = 0
#: case -> tolerance (mm)
CASES = {"rocker": 0.3, "bracket": 0.3}
SIX = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def bracket_points(n: int) -> np.ndarray:
    """An L-bracket (legs 80 and 60 mm, 10 mm thick, 40 mm wide, its edges filleted 3 mm), sampled
    on its tessellation and turned so that its own axes are none of the file's."""
    import cadquery as cq
    from rocker import sample_mesh
    from scipy.spatial.transform import Rotation

    prof = [(0, 0), (80, 0), (80, 10), (10, 10), (10, 60), (0, 60)]
    solid = cq.Workplane("XY").polyline(prof).close().extrude(40).edges().fillet(3.0).val()
    verts, tris = solid.tessellate(0.01, 0.2)
    v = np.array([p.toTuple() for p in verts], float)
    f = np.array(tris, int)
    rot = Rotation.from_euler("xyz", [20, 35, -10], degrees=True).as_matrix()
    return sample_mesh(v, f, n) @ rot.T


def points_of(name: str, n: int) -> np.ndarray:
    if name == "rocker":
        from rocker import load_rocker, sample_mesh

        v, f = load_rocker()
        return sample_mesh(v, f, n)
    if name == "bracket":
        return bracket_points(n)
    raise SystemExit(f"unknown case {name}")


def plan_along(points: np.ndarray, direction, tol: float) -> dict:
    t = time.perf_counter()
    cloud = cloud_from_array(points, axis=np.asarray(direction, float))
    slicer = Slicer(cloud, SliceParams(close_gaps=True))
    planner = AdaptivePlanner(slicer_sampler(slicer), cloud.points, "slanted", tolerance=tol)
    plan = planner.plan(costs=False)
    return {"slabs": len(plan.slabs), "worst_p99": max(s.estimate for s in plan.slabs),
            "floor_points": plan.floor_points, "points": plan.points, "seconds": time.perf_counter() - t}


def run_case(name: str, n: int) -> dict:
    tol = CASES[name]
    pts = points_of(name, n)
    t = time.perf_counter()
    ranking = rank_axes(pts, tolerance=tol, sides="slanted")
    out = {"case": name, "tolerance_mm": tol, "points": len(pts), "rank_s": time.perf_counter() - t,
           "estimate_best": [s.to_dict() for s in ranking[:4]]}
    print(f"{name}: {len(pts):,} points, tolerance {tol:g} mm; the estimate ranked {len(ranking)} directions in "
          f"{out['rank_s']:.1f} s:")
    for s in ranking[:4]:
        print(f"  {s.line(tol)}")
    out["auto"] = {"direction": ranking[0].direction.tolist(), **plan_along(pts, ranking[0].direction, tol)}
    a = out["auto"]
    print(f"  planned along the choice: {a['slabs']} slabs, worst p99 {a['worst_p99']:.3g} mm, floor "
          f"{a['floor_points']} of {a['points']} ({a['seconds']:.0f} s)")
    out["six"] = {}
    for label, d in SIX.items():
        r = plan_along(pts, d, tol)
        out["six"][label] = r
        print(f"  planned along {label}: {r['slabs']} slabs, worst p99 {r['worst_p99']:.3g} mm, floor "
              f"{r['floor_points']} ({r['seconds']:.0f} s)")
    best = min(r["slabs"] for r in out["six"].values())
    out["best_six_slabs"] = best
    out["target_met"] = a["slabs"] <= best
    print(f"  auto {a['slabs']} slabs against the best of the six {best}: "
          f"{'met' if out['target_met'] else 'NOT met'}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--out", default=str(RESULTS / "axis_auto.json"))
    args = ap.parse_args()
    results = [run_case(c, args.points) for c in args.cases.split(",")]
    with open(args.out, "w") as fh:
        json.dump({"code": code_version(), "results": results}, fh, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
