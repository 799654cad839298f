"""Time to build 100 curved slabs from a 54k-point cloud, union them, write STEP and STL.

Target: <= 20 s on the 2-core machine, wall clock, from the cloud in memory
(CadQuery/OCP imports excluded, printed apart) to both files on disk.
Prints a breakdown by stage and writes ``bench/results/build_speed.json``.

    .venv/bin/python bench/build_speed.py [--slabs 100] [--points 54000] [--sides curved]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

TARGET_S = 20.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slabs", type=int, default=100)
    ap.add_argument("--points", type=int, default=54_000)
    ap.add_argument("--radius", type=float, default=150.0)
    ap.add_argument("--sides", default="curved")
    args = ap.parse_args(argv)

    t = time.perf_counter()
    import cadquery  # noqa: F401 - the kernel's import cost, reported apart
    import manifold3d  # noqa: F401

    from thicklayer.build import build_part
    from thicklayer.core.analytic import Sphere
    from thicklayer.core.io import cloud_from_array
    t_import = time.perf_counter() - t

    cloud = cloud_from_array(Sphere(args.radius).sample(args.points, seed=1), recenter=False)
    t0 = time.perf_counter()
    part = build_part(cloud, layers=args.slabs, sides=args.sides)
    with tempfile.TemporaryDirectory() as d:
        part.export_step(Path(d) / "part.step")
        part.export_stl(Path(d) / "part.stl")
        sizes = {k: (Path(d) / f"part.{k}").stat().st_size for k in ("step", "stl")}
    wall = time.perf_counter() - t0
    stages = {k: part.timings[k] for k in ("slicing", "planning", "kernel", "union", "step", "stl")}
    print(f"{len(part.slabs)} {args.sides} slabs of {part.layer_height:.3g} mm from {args.points:,} points "
          f"(sphere R {args.radius:g} mm)")
    print(f"  imports (cadquery, manifold3d)   {t_import:6.2f} s  (not counted)")
    for k, v in stages.items():
        print(f"  {k:<32} {v:6.2f} s")
    other = wall - sum(stages.values())
    print(f"  {'other':<32} {other:6.2f} s")
    verdict = "PASS" if wall <= TARGET_S else "FAIL"
    print(f"  {'total':<32} {wall:6.2f} s   target <= {TARGET_S:g} s  {verdict}")
    print(f"  STEP {sizes['step'] / 1e6:.1f} MB, STL {sizes['stl'] / 1e6:.1f} MB, "
          f"{len(part.mesh().faces):,} triangles, genus {part.genus}")
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "build_speed.json").write_text(json.dumps({
        "slabs": len(part.slabs), "points": args.points, "sides": args.sides, "stages_s": stages,
        "other_s": other, "total_s": wall, "imports_s": t_import, "target_s": TARGET_S,
        "pass": wall <= TARGET_S, "bytes": sizes}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
