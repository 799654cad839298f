"""Slab accuracy on a sphere: R 150 mm, 54,000 points, 12 mm slabs, every side mode.

Prints, per mode, the distance from the cloud's points to the built part
(median, p95, max) and the volume error against 4/3 pi R^3, with the targets:

* slanted: max <= 0.5 mm, volume error <= 0.5 %
* curved:  max <= 0.1 mm, p95 <= 0.05 mm, volume error <= 0.1 %

Pole caps aside: the figures leave out the points of the two end slabs at
each pole (the cap slab and the one above it), where the surface is nearly
flat and any slab, ruled or curved, strays most from it; the "all points"
line beside them counts every point. The geometric limits the issue quotes
(vertical ~4.8 mm, ruled ~0.34 mm, curved ~0.004 mm) hold with the same
slabs left out. Writes ``bench/results/build_sphere.json``.

    .venv/bin/python bench/build_sphere.py [--modes vertical,slanted,curved]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

R, N, H = 150.0, 54_000, 12.0
TARGETS = {"slanted": {"max": 0.5, "vol": 0.5}, "curved": {"max": 0.1, "p95": 0.05, "vol": 0.1}}
CAP_SLABS = 2  # slabs left out at each pole


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", default="vertical,slanted,curved")
    args = ap.parse_args(argv)
    from thicklayer.build import build_part
    from thicklayer.core.analytic import Sphere
    from thicklayer.core.io import cloud_from_array
    from thicklayer.core.slicer import Slicer

    sphere = Sphere(R)
    cloud = cloud_from_array(sphere.sample(N, seed=1), recenter=False)
    slicer = Slicer(cloud)
    truth = 4.0 / 3.0 * np.pi * R ** 3
    rows, ok = {}, True
    print(f"sphere R {R:g} mm, {N:,} points, {H:g} mm slabs; figures leave out {CAP_SLABS} slabs at each pole")
    print(f"{'sides':<9} {'slabs':>5} {'median':>8} {'p95':>8} {'max':>8} {'vol err':>8} "
          f"{'all: p95':>9} {'all: max':>9} {'build s':>8}  verdict")
    for sides in args.modes.split(","):
        t = time.perf_counter()
        part = build_part(slicer, layer_height=H, sides=sides)
        t = time.perf_counter() - t
        rep = part.deviation(cloud)
        n = len(part.slabs)
        inner = rep.subset(range(CAP_SLABS, n - CAP_SLABS))
        verr = 100.0 * (part.volume / truth - 1.0)
        tgt = TARGETS.get(sides, {})
        good = (inner["max"] <= tgt.get("max", np.inf) and inner["p95"] <= tgt.get("p95", np.inf)
                and abs(verr) <= tgt.get("vol", np.inf))
        ok &= good
        verdict = ("PASS" if good else "FAIL") if tgt else "(reference)"
        print(f"{sides:<9} {n:5d} {inner['median']:8.4f} {inner['p95']:8.4f} {inner['max']:8.4f} "
              f"{verr:+7.3f}% {rep.overall['p95']:9.4f} {rep.overall['max']:9.4f} {t:8.1f}  {verdict}")
        rows[sides] = {"slabs": n, "inner": inner, "overall": rep.overall, "volume_mm3": part.volume,
                       "volume_error_pct": verr, "genus": part.genus, "build_s": t, "targets": tgt,
                       "pass": good if tgt else None, "notes": part.notes}
    print("targets: slanted max <= 0.5 mm, |vol err| <= 0.5 %; curved max <= 0.1 mm, p95 <= 0.05 mm, "
          "|vol err| <= 0.1 %")
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "build_sphere.json").write_text(json.dumps({"R_mm": R, "points": N, "layer_height_mm": H,
                                                       "cap_slabs_left_out": CAP_SLABS, "modes": rows},
                                                      indent=2, default=float))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
