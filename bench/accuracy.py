"""Accuracy benchmark: thicklayer (and the Screened Poisson peer) against exact and reference sections.

Synthetic: 54,000 area-uniform points on an upright torus, a lying torus and
an ellipsoid, clean and with 0.1 mm Gaussian noise along the normal, sliced
at 100 planes evenly spaced strictly inside the z range (the same planes for
both methods), scored by :func:`thicklayer.core.analytic.contour_to_truth`
(planes within 1 mm of the top or bottom are not scored).

Real: the merged Stanford bunny scans (362,272 points) against sections of
the reference mesh at 50 planes inside the mesh's z range, scored both ways
by :func:`common.score_against_reference`, both ways sampled every 0.1 mm of
arc length, only where the mesh has surface (its base is open): contour
samples whose nearest reference point is on the mesh's border or the free
end of an open section piece are not scored. PASS/FAIL uses every other
sample of every plane. Also shown, not judged: reference -> contour over the
reference samples that have a scanned point within 1 mm (the reconstruction
filled in parts of the hollow base that the scanner never saw); contour ->
reference at 2000 samples per contour (earlier sessions' rule); and every
plane but the lowest (z 34.53 mm lies within +-0.2 mm of the bunny's flat
base over much of it, so its reference section follows the mesh's noise).

Prints a table with PASS/FAIL beside the targets and writes every figure to
``bench/results/accuracy.json``::

    python bench/accuracy.py [--no-peer] [--no-bunny] [--cases torus-z,ellipsoid]
    python bench/accuracy.py --no-peer --cases none      # the bunny alone
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from common import (
    BUNNY_MESH,
    RESULTS,
    SHAPES,
    MeshBorder,
    bunny_reference,
    code_version,
    load_bunny,
    mesh_sections,
    planes,
    score_against_reference,
    thicklayer_available,
    thicklayer_slice,
)
from scipy.spatial import cKDTree

from thicklayer.core.analytic import contour_to_truth

N_POINTS = 54_000
N_LAYERS = 100
BUNNY_LAYERS = 50
NOISE = {"clean": 0.0, "noisy": 0.1}
SEED = 1
#: how far the bunny's planes are moved to tell where its reference section is ill-posed, mm
SHIFT_MM = 0.1
#: (median, p95, max) targets, mm. Synthetic: contour -> truth, and p95 also
#: truth -> contour; bunny: both ways.
TARGETS = {"clean": (0.002, 0.01, 0.1), "noisy": (0.03, 0.1, 0.5), "bunny": (0.05, 0.2, 1.5)}


def _check(value: float, limit: float) -> bool:
    return bool(np.isfinite(value) and value <= limit)


def verdict_synthetic(s: dict, kind: str) -> dict:
    med, p95, mx = TARGETS[kind]
    checks = {"median": _check(s["median"], med), "p95": _check(s["p95"], p95), "max": _check(s["max"], mx),
              "truth_to_contour_p95": _check(s["truth_to_contour_p95"], p95),
              "no_missing_layers": s["missing_layers"] == 0}
    gaps = bool(s["open_contours"] or s["loop_count_mismatch"] or not _check(s["truth_to_contour_max"], mx))
    return {"targets_mm": {"median": med, "p95": p95, "max": mx}, "checks": checks, "pass": all(checks.values()),
            "gaps": gaps}


def verdict_bunny(s: dict) -> dict:
    med, p95, mx = TARGETS["bunny"]
    checks = {"median": _check(s["median"], med), "p95": _check(s["p95"], p95), "max": _check(s["max"], mx),
              "ref_to_contour_median": _check(s["ref_to_contour_median"], med),
              "ref_to_contour_p95": _check(s["ref_to_contour_p95"], p95),
              "ref_to_contour_max": _check(s["ref_to_contour_max"], mx),
              "no_missing_layers": s["missing_layers"] == 0}
    return {"targets_mm": {"median": med, "p95": p95, "max": mx}, "checks": checks, "pass": all(checks.values())}


def _fmt(v: float, ok: bool | None = None) -> str:
    s = f"{v:8.4f}" if np.isfinite(v) else f"{'-':>8}"
    return s + ("  " if ok is None else (" ✓" if ok else " ✗"))


HEADER = (f"{'case':<18}{'method':<11}{'c→t med':>10}{'c→t p95':>10}{'c→t max':>10}"
          f"{'t→c med':>10}{'t→c p95':>10}{'t→c max':>10}{'miss':>5}{'loops≠':>7}{'open':>5}{'time s':>8}  verdict")


def row(case: str, method: str, s: dict, v: dict, seconds: float, back: str) -> str:
    c = v["checks"]
    return (f"{case:<18}{method:<11}{_fmt(s['median'], c['median'])}{_fmt(s['p95'], c['p95'])}"
            f"{_fmt(s['max'], c['max'])}{_fmt(s[back + '_median'], c.get(back + '_median'))}"
            f"{_fmt(s[back + '_p95'], c.get(back + '_p95'))}{_fmt(s[back + '_max'], c.get(back + '_max'))}"
            f"{s['missing_layers']:>5}{s.get('loop_count_mismatch', 0):>7}{s.get('open_contours', 0):>5}"
            f"{seconds:>8.1f}  {'PASS' if v['pass'] else 'FAIL'}{' +gaps' if v['pass'] and v.get('gaps') else ''}")


def per_layer_rows(s: dict, worst: int = 8) -> list[str]:
    """The planes that carry most of the distances over 0.2 mm (where the p95 comes from)."""
    rows = sorted(s["per_layer"], key=lambda r: -(r["contour_samples_over_0.2"] + r["ref_samples_over_0.2"]))
    out = [f"{'':<18}{'worst planes: z mm':<22}{'c→r p95':>9}{'c→r max':>9}{'r→c p95':>9}{'r→c max':>9}"
           f"{'c→r>0.2':>9}{'r→c>0.2':>9}  contours (open)"]
    for r in rows[:worst]:
        a, b = r["contour_to_ref"], r["ref_to_contour"]
        out.append(f"{'':<18}{r['z']:<22.2f}{a['p95']:>9.3f}{a['max']:>9.3f}{b['p95']:>9.3f}{b['max']:>9.3f}"
                   f"{r['contour_samples_over_0.2']:>9}{r['ref_samples_over_0.2']:>9}  {r['contours']} ({r['open']})")
    return out


def supported_row(s: dict, rest: dict, z0: float) -> str:
    """The bunny's figures under other rules (shown, not judged)."""
    pad = f"{'':<18}{'':<11}"
    return (f"{pad}{'(reference -> contour where the scans have data:)':<32}"
            f"{_fmt(s['ref_to_contour_supported_median'])}{_fmt(s['ref_to_contour_supported_p95'])}"
            f"{_fmt(s['ref_to_contour_supported_max'])}  ({s['unsupported_ref_samples']:,} of "
            f"{s['ref_samples']:,} reference samples unsupported; {s['unscored_over_holes']:,} contour "
            "samples over mesh holes unscored)\n"
            f"{pad}(contour -> reference at 2000 samples per contour whatever its length: earlier sessions' "
            "rule, not judged)\n"
            f"{pad}{'':<20}{_fmt(s['per_contour_median'])}{_fmt(s['per_contour_p95'])}{_fmt(s['per_contour_max'])}\n"
            f"{pad}(every plane but the lowest, z {z0:.2f} mm, which lies within +-0.2 mm of the flat base: "
            "not judged)\n"
            f"{pad}{'':<20}{_fmt(rest['median'])}{_fmt(rest['p95'])}{_fmt(rest['max'])}"
            f"{_fmt(rest['ref_to_contour_median'])}{_fmt(rest['ref_to_contour_p95'])}"
            f"{_fmt(rest['ref_to_contour_max'])}\n"
            f"{pad}(only where moving the plane {SHIFT_MM} mm down or up moves the reference section by at most "
            f"{TARGETS['bunny'][2]} mm: {s['ill_posed_ref_samples']:,} reference and "
            f"{s['ill_posed_contour_samples']:,} contour samples left out; not judged)\n"
            f"{pad}{'':<20}{_fmt(s['well_posed_median'])}{_fmt(s['well_posed_p95'])}{_fmt(s['well_posed_max'])}"
            f"{_fmt(s['well_posed_ref_to_contour_median'])}{_fmt(s['well_posed_ref_to_contour_p95'])}"
            f"{_fmt(s['well_posed_ref_to_contour_max'])}")


def run_synthetic(cases, peer: bool, out: dict, have_tl: bool) -> None:
    for name in cases:
        shape = SHAPES[name]()
        z = planes(*shape.z_range(), N_LAYERS)
        for kind, noise in NOISE.items():
            case = f"{name} {kind}"
            pts = shape.sample(N_POINTS, noise=noise, seed=SEED)
            entry = out.setdefault("synthetic", {}).setdefault(case, {"points": N_POINTS, "layers": N_LAYERS,
                                                                       "noise_mm": noise, "seed": SEED})
            if have_tl:
                layers, sec, params = thicklayer_slice(pts, z)
                s = contour_to_truth(layers, shape)
                v = verdict_synthetic(s, kind)
                entry["thicklayer"] = {**s, **v, "seconds": sec, "params": params}
                print(row(case, "thicklayer", s, v, sec, "truth_to_contour"), flush=True)
            if peer:
                from peer_poisson import poisson_slice

                layers, t, _ = poisson_slice(pts, z)
                s = contour_to_truth(layers, shape)
                v = verdict_synthetic(s, kind)
                entry["poisson"] = {**s, **v, "seconds": t["total"], "timings": t}
                print(row(case, "poisson", s, v, t["total"], "truth_to_contour"), flush=True)


def run_bunny(peer: bool, out: dict, have_tl: bool) -> None:
    cloud, reader = load_bunny()
    v_ref, f_ref = bunny_reference(cloud)
    zlo = max(float(v_ref[:, 2].min()), float(cloud.points[:, 2].min()))
    zhi = min(float(v_ref[:, 2].max()), float(cloud.points[:, 2].max()))
    z = planes(zlo, zhi, BUNNY_LAYERS)
    ref = mesh_sections(v_ref, f_ref, z)
    # the reference sections with the planes moved by the scanner's noise (the
    # 0.1 mm of the synthetic cases; the slicer estimates 0.104 mm for these scans)
    shifted = (mesh_sections(v_ref, f_ref, z - SHIFT_MM), mesh_sections(v_ref, f_ref, z + SHIFT_MM))
    border = MeshBorder(v_ref, f_ref)
    scans = cKDTree(cloud.points)
    entry = out.setdefault("bunny", {"points": len(cloud), "layers": BUNNY_LAYERS, "reader": reader,
                                     "reference": str(BUNNY_MESH), "z_range_mm": [zlo, zhi],
                                     "open_reference_pieces": int(sum(not c for sec in ref for _, c in sec)),
                                     "reference_border_edges": border.n_border_edges})
    case = "bunny (real)"
    if have_tl:
        layers, sec, params = thicklayer_slice(cloud, z)
        s = score_against_reference(layers, ref, z_range=(zlo, zhi), border=border, scans=scans,
                                    shifted=shifted, shift_tol=TARGETS["bunny"][2])
        s["open_contours"] = int(sum(not c.closed for L in layers for c in L.contours))
        rest = score_against_reference(layers[1:], ref[1:], z_range=(zlo, zhi), border=border)
        v = verdict_bunny(s)
        entry["thicklayer"] = {**s, **v, "seconds": sec, "params": params, "without_lowest_plane": rest}
        print(row(case, "thicklayer", s, v, sec, "ref_to_contour"), flush=True)
        print(supported_row(s, rest, z[0]), flush=True)
        notes = [n for L in layers for n in L.notes]
        entry["thicklayer"]["notes"] = notes
        print("\n".join(f"{'':<18}slicer note: {n}" for n in notes), flush=True)
        print("\n".join(per_layer_rows(s)), flush=True)
    if peer:
        from peer_poisson import poisson_slice

        layers, t, _ = poisson_slice(cloud.points, z)
        s = score_against_reference(layers, ref, z_range=(zlo, zhi), border=border, scans=scans,
                                    shifted=shifted, shift_tol=TARGETS["bunny"][2])
        s["open_contours"] = int(sum(not c.closed for L in layers for c in L.contours))
        rest = score_against_reference(layers[1:], ref[1:], z_range=(zlo, zhi), border=border)
        v = verdict_bunny(s)
        entry["poisson"] = {**s, **v, "seconds": t["total"], "timings": t, "without_lowest_plane": rest}
        print(row(case, "poisson", s, v, t["total"], "ref_to_contour"), flush=True)
        print(supported_row(s, rest, z[0]), flush=True)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-peer", action="store_true", help="skip the Open3D Screened Poisson peer")
    ap.add_argument("--no-bunny", action="store_true", help="skip the real bunny scans")
    ap.add_argument("--cases", default=",".join(SHAPES),
                    help="synthetic shapes, comma-separated; 'none' for the bunny alone")
    ap.add_argument("--out", default=str(RESULTS / "accuracy.json"))
    args = ap.parse_args(argv)
    why = thicklayer_available()
    if why:
        print(f"thicklayer slicer not importable yet ({why}): running the peer only")
    out = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.platform(),
           "code": code_version(), "targets_mm": TARGETS, "thicklayer_error": why}
    t0 = time.perf_counter()
    print("c→t: contour -> truth (or reference), t→c: truth (reference) -> contour, mm; "
          "miss: scored planes without contour; loops≠: planes whose closed-contour count differs from "
          "the truth's; open: open contours; ✓/✗: against the target; PASS/FAIL: c→t median, p95, max, "
          "t→c p95 and no missing plane; +gaps: passes that still have open contours, a wrong loop count "
          "or a t→c max over the max target (a missing piece of contour)")
    print(HEADER)
    cases = [c for c in args.cases.split(",") if c and c != "none"]
    unknown = [c for c in cases if c not in SHAPES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}: choose from {', '.join(SHAPES)} or 'none'")
    run_synthetic(cases, not args.no_peer, out, why is None)
    if not args.no_bunny:
        run_bunny(not args.no_peer, out, why is None)
    out["wall_seconds"] = time.perf_counter() - t0
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    print(f"targets (mm, median/p95/max): clean {TARGETS['clean']}, noisy {TARGETS['noisy']}, "
          f"bunny {TARGETS['bunny']} both ways; figures written to {args.out}")
    return out


if __name__ == "__main__":
    main()
