"""Topology cases: upright torus (a hole in every slab), torus on its side (splits and merges), the bunny.

For each case and side mode, through the real slicer: closed (the union
body is watertight), valid (every slab solid passes OCCT's check), genus
(against the truth), deviation of the cloud's points from the part (median,
p95, max over every point) and, for the tori, the volume error. Target on
the bunny (real scans, 5 mm): curved-side deviation p95 <= 0.5 mm.
Writes ``bench/results/build_shapes.json``.

    .venv/bin/python bench/build_shapes.py [--cases torus-z,torus-x,bunny] [--modes slanted,curved]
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

BUNNY = ROOT.parent / "shared" / "data" / "bunny-scans" / "bun.conf"
BUNNY_P95 = 0.5


def _cases():
    from thicklayer.core.analytic import Torus

    return {
        "torus-z": (lambda: Torus(55.0, 25.0, axis="z"), 3.0, 1),
        "torus-x": (lambda: Torus(55.0, 25.0, axis="x"), 4.0, 1),
        "bunny": (None, 5.0, 0),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="torus-z,torus-x,bunny")
    ap.add_argument("--modes", default="vertical,slanted,curved")
    args = ap.parse_args(argv)
    from thicklayer.build import build_part
    from thicklayer.core.io import cloud_from_array, read_cloud
    from thicklayer.core.slicer import SliceParams, Slicer

    rows, ok = {}, True
    print(f"{'case':<8} {'sides':<9} {'slabs':>5} {'closed':>6} {'valid':>5} {'genus':>5} {'median':>7} "
          f"{'p95':>7} {'max':>7} {'vol err':>8} {'build s':>7}  notes")
    for name in args.cases.split(","):
        make, h, genus = _cases()[name]
        if make is None:
            if not BUNNY.exists():
                print(f"{name:<8} skipped: {BUNNY} not found")
                continue
            cloud = read_cloud(BUNNY, units="m", axis="y")
            truth = None
        else:
            shape = make()
            cloud = cloud_from_array(shape.sample(54_000, seed=1), recenter=False)
            truth = 2 * np.pi ** 2 * shape.R * shape.r ** 2
        slicer = Slicer(cloud, SliceParams(close_gaps=True))
        for sides in args.modes.split(","):
            t = time.perf_counter()
            part = build_part(slicer, layer_height=h, sides=sides)
            t = time.perf_counter() - t
            rep = part.deviation(cloud)
            closed = bool(part.mesh().is_watertight)
            valid = all(s.isValid() for slab in part.slabs for s in slab.solids)
            verr = None if truth is None else 100.0 * (part.volume / truth - 1.0)
            o = rep.overall
            good = closed and valid and part.genus == genus
            if name == "bunny" and sides == "curved":
                good &= o["p95"] <= BUNNY_P95
            ok &= good
            kinds = sorted({k for s in part.slabs for k in s.kinds})
            print(f"{name:<8} {sides:<9} {len(part.slabs):5d} {str(closed):>6} {str(valid):>5} "
                  f"{part.genus:5d} {o['median']:7.3f} {o['p95']:7.3f} {o['max']:7.3f} "
                  f"{'' if verr is None else f'{verr:+7.2f}%':>8} {t:7.1f}  {'PASS' if good else 'FAIL'} "
                  f"kinds {','.join(kinds)}; {len(part.notes)} notes")
            rows[f"{name}/{sides}"] = {"slabs": len(part.slabs), "closed": closed, "valid": valid,
                                       "genus": part.genus, "genus_expected": genus, "overall": o,
                                       "per_slab": rep.per_slab, "volume_mm3": part.volume,
                                       "volume_error_pct": verr, "build_s": t, "timings": part.timings,
                                       "kinds": kinds, "notes": part.notes, "pass": good}
    print(f"target: bunny curved p95 <= {BUNNY_P95} mm (every point counted); all: closed, valid, genus right")
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "build_shapes.json").write_text(json.dumps(rows, indent=2, default=float))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
