"""Fabrication benchmark: hot-wire G-code and cut-sheet accuracy on a sphere and the bunny.

Figures, not tests. For each case the part is built from its cloud
(``slanted`` sides), then

* every slab a hot wire can cut gets its G-code, written, read back from the
  file (``thicklayer.fabrication.hotwire.parse_gcode``) and measured against
  the slab's exact ruled sides: the largest ``|distance - kerf / 2|`` of the
  wire inside the block (4 steps per move, 5 heights), target 0.05 mm; with
  kerf 0 (the path itself) and 1 mm. Where a side twists (its normal turns
  along a ruling), the side moved by the kerf is not ruled: a wire on one
  ruling's offset would miss it by up to ``kerf/2 (1 - cos(twist / 2)) / 2``
  (printed beside each slab's figure, the "unheld bound"); the builder pairs
  its sections for low twist (``thicklayer.planning.pairing``: each slab's
  twist with the arc-length pairing it replaced is printed too) and the
  G-code holds each wire line at the kerf (``hotwire._held_lines``);
* every slab's DXF is written three ways (exact SPLINE, polylines and arcs
  within ``--chord`` mm) and its SVG once (exact Beziers), read back with
  ezdxf and svgelements, and each curve's two-way distance to the exact face
  curve measured, target: within the chord tolerance (splines and Beziers:
  ~0).

Run from the project root::

    .venv/bin/python bench/fabrication.py                 # sphere R 150 + bunny, ~2-4 min on 2 cores
    .venv/bin/python bench/fabrication.py --cases sphere --chord 0.02

Writes ``bench/results/fabrication.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from thicklayer.core.analytic import Sphere  # noqa: E402
from thicklayer.core.types import Cloud  # noqa: E402

RESULTS = ROOT / "bench" / "results"
GCODE_TARGET_MM = 0.05


def sphere_cloud(n: int = 60_000) -> Cloud:
    """R 150 mm, area-uniform points (seed 1), the same cloud every run."""
    return Cloud(Sphere(150.0).sample(n, seed=1), source="sphere R150")


def bunny_cloud() -> Cloud:
    from thicklayer.core.io import read_cloud

    return read_cloud(ROOT / "samples" / "bunny.ply", axis="y")


CASES = {"sphere": (sphere_cloud, 12.0), "bunny": (bunny_cloud, 12.0)}


def _flatten_dxf(entity) -> np.ndarray:
    from ezdxf import path as dxf_path

    if entity.dxftype() == "SPLINE":
        tool = entity.construction_tool()
        k = np.asarray(tool.knots())
        return np.array([(v.x, v.y) for v in tool.points(np.linspace(k[0], k[-1], 40 * len(k)))])
    pts = np.array([(v.x, v.y) for v in dxf_path.make_path(entity).flattening(1e-6, segments=16)])
    out = []  # straight segments densified so that both-way distances see their middles
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / 0.05)))
        out.append(a + np.arange(k)[:, None] / k * (b - a))
    return np.vstack(out)


def sheet_errors(faces_list, folder: Path, chord: float) -> dict:
    """Largest two-way distance (mm) of each sheet form from the exact face curves, and entity counts."""
    import ezdxf
    from svgelements import SVG
    from svgelements import Path as SvgPath

    from thicklayer.fabrication.measure import hausdorff
    from thicklayer.fabrication.sheets import SheetOptions, layered_curves, write_dxf, write_svg

    out = {}
    forms = {"dxf_spline": SheetOptions(), f"dxf_polyline_{chord:g}": SheetOptions(dxf_approx=chord),
             f"dxf_arcs_{chord:g}": SheetOptions(dxf_approx=chord, dxf_arcs=True)}
    for key, opts in forms.items():
        worst, count = 0.0, 0
        for f in faces_list:
            path = write_dxf(folder / f"{f.name}.{key}.dxf", f, opts)
            ents = [e for e in ezdxf.readfile(path).modelspace() if e.dxf.layer != "LABEL"]
            for (_, c), e in zip(layered_curves(f), ents):
                pts = _flatten_dxf(e)
                worst = max(worst, hausdorff(c, pts))
                count += len(e) if e.dxftype() == "LWPOLYLINE" else len(e.control_points)
        out[key] = {"max_mm": worst, "vertices_or_poles": count}
    worst = 0.0
    for f in faces_list:
        path = write_svg(folder / f"{f.name}.svg", f)
        svg = SVG.parse(str(path), ppi=25.4)
        ox, oy = float(svg.values["data-origin-x"]), float(svg.values["data-origin-y"])
        k = svg.viewbox.width / svg.width  # svgelements' mm factor is off by ~5e-7: back to user units
        paths = [e for e in svg.elements() if isinstance(e, SvgPath) and e.id]
        for (_, c), e in zip(layered_curves(f), paths):
            p = k * e.npoint(np.linspace(0, 1, 120 * len(e)))
            worst = max(worst, hausdorff(c, np.c_[p[:, 0] + ox, oy - p[:, 1]][:-1], per_span=8))
    out["svg_bezier"] = {"max_mm": worst}
    return out


def gcode_errors(faces_list, folder: Path, kerf: float, span: float) -> dict:
    from thicklayer.fabrication.hotwire import HotWireError, Machine, hotwire_program

    m = Machine(span=span, travel_x=3000.0, travel_y=3000.0, kerf=kerf)
    rows, skipped = [], []
    for f in faces_list:
        if f.wire_refusal is not None:
            skipped.append(f.name)
            continue
        t = time.perf_counter()
        try:
            prog = hotwire_program(f, m)
        except HotWireError as e:
            skipped.append(f"{f.name}: {e}")
            continue
        path = folder / f"{f.name}.nc"
        path.write_text(prog.text)
        dev = prog.deviation(path.read_text())
        P = np.array([[float(w[1:]) for w in ln.split()[1:5]] for ln in prog.text.splitlines() if ln.startswith("G1")])
        twist = prog.twist_deg()
        bound = kerf / 2 * (1 - np.cos(np.radians(twist) / 2)) / 2
        rows.append({"slab": f.name, "deviation_mm": dev["max_mm"], "outside": dev["outside"], "points": dev["points"],
                     "twist_deg": twist, "twist_bound_mm": bound,
                     "moves": len(P), "bevel_deg": list(f.bevel_deg), "tower_x_max_mm": float(P[:, [0, 2]].max()),
                     "tower_y_max_mm": float(P[:, [1, 3]].max()), "seconds": time.perf_counter() - t})
    worst = max((r["deviation_mm"] for r in rows), default=float("nan"))
    return {"kerf_mm": kerf, "span_mm": span, "programs": rows, "skipped": skipped, "max_mm": worst}


def run_case(name: str, chord: float, kerfs: list[float], span: float) -> dict:
    from thicklayer.build import build_part
    from thicklayer.core.slicer import SliceParams, Slicer
    from thicklayer.fabrication.faces import part_faces

    make, h = CASES[name]
    t = time.perf_counter()
    cloud = make()
    part = build_part(Slicer(cloud, SliceParams(close_gaps=True)), layer_height=h, sides="slanted")
    built = time.perf_counter() - t
    faces_list = part_faces(part)
    pairings = {s_.name: [{"twist_before_deg": p.twist_before, "twist_after_deg": p.twist_after,
                           "bow_before": p.bow_before, "bow_after": p.bow_after, "refit_error_mm": p.refit_error}
                          for p in s_.plan.pairings] for s_ in part.slabs}
    with tempfile.TemporaryDirectory(prefix="fab-bench-") as tmp:
        t = time.perf_counter()
        g = [gcode_errors(faces_list, Path(tmp), k, span) for k in kerfs]
        tg = time.perf_counter() - t
        t = time.perf_counter()
        s = sheet_errors(faces_list, Path(tmp), chord)
        ts = time.perf_counter() - t
    return {"case": name, "points": len(cloud), "layer_height_mm": h, "slabs": len(part.slabs),
            "kinds": [s_.kinds for s_ in part.slabs], "pairings": pairings, "gcode": g, "sheets": s, "chord_mm": chord,
            "seconds": {"build": built, "gcode": tg, "sheets": ts}}


def report(r: dict) -> list[str]:
    s, c = r["sheets"], r["chord_mm"]
    lines = [f"{r['case']}: {r['points']:,} points, {r['slabs']} slabs of {r['layer_height_mm']:g} mm "
             f"(built in {r['seconds']['build']:.0f} s)"]
    for g in r["gcode"]:
        ok = "PASS" if g["max_mm"] <= GCODE_TARGET_MM else "FAIL"
        lines.append(f"  G-code, kerf {g['kerf_mm']:g} mm: {len(g['programs'])} slabs cut by the wire (towers "
                     f"{g['span_mm']:g} mm apart), {len(g['skipped'])} from sheets; cut vs ruled side: "
                     f"max |d - kerf/2| = {g['max_mm']:.4f} mm [target {GCODE_TARGET_MM} mm: {ok}]")
        for p in g["programs"]:
            before = max((q["twist_before_deg"] for q in r["pairings"].get(p["slab"], [])), default=float("nan"))
            lines.append(f"    {p['slab']}: {p['deviation_mm']:.4f} mm (twist {p['twist_deg']:.0f} deg along a ruling, "
                         f"{before:.0f} deg paired by arc length; unheld bound {p['twist_bound_mm']:.3f} mm), "
                         f"{p['moves']} moves, bevel "
                         f"{p['bevel_deg'][0]:+.0f}..{p['bevel_deg'][1]:+.0f} deg, towers to X "
                         f"{p['tower_x_max_mm']:.0f} Y {p['tower_y_max_mm']:.0f} mm")
    for key, v in s.items():
        tol = 1e-4 if key in ("dxf_spline", "svg_bezier") else c
        extra = f", {v['vertices_or_poles']} vertices/poles" if "vertices_or_poles" in v else ""
        lines.append(f"  {key}: max two-way distance to the exact B-splines {v['max_mm']:.2e} mm "
                     f"[{'PASS' if v['max_mm'] <= tol else 'FAIL'} at {tol:g} mm{extra}]")
    return lines


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="sphere,bunny")
    ap.add_argument("--chord", type=float, default=0.01, help="DXF polyline/arc tolerance, mm")
    ap.add_argument("--kerfs", default="0,1", help="kerf widths to cut with, mm (0: the path itself)")
    ap.add_argument("--span", type=float, default=250.0, help="wire span between the tower planes, mm")
    a = ap.parse_args(argv)
    out = {"cases": []}
    for name in a.cases.split(","):
        r = run_case(name.strip(), a.chord, [float(k) for k in a.kerfs.split(",")], a.span)
        out["cases"].append(r)
        print("\n".join(report(r)), flush=True)
    try:
        sys.path.insert(0, str(ROOT / "bench"))
        from common import code_version

        out["code"] = code_version()
    except Exception:  # the figures stand without it
        pass
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "fabrication.json").write_text(json.dumps(out, indent=1, default=float) + "\n")
    return out


if __name__ == "__main__":
    main()
