"""Randomized benchmark family: shapes nobody tuned the slicer to, exact section truth, the peer beside it.

Every case is drawn from ``--seed`` (case ``i`` from ``seed * 1000 + i``, so
one case can be rerun alone with ``--only i``):

* **CAD-like parts** made with CadQuery: boxes with filleted vertical edges
  and chamfered tops, through holes, rectangular pockets, L-brackets with
  holes, plates with a boss (and a bore through it), filleted cylinders;
  largest size 30-300 mm. Half are upright (a random turn about z, possibly
  upside down: flat faces horizontal, as a shop would slice a bracket) with
  extra planes 0.1-2 mm from their horizontal faces; half in a random
  orientation. Clouds are sampled area-uniformly from a fine tessellation of
  the exact solid (tolerance ``TESS_TOL_MM``, so each point lies within that
  of the solid), a quarter of them with Gaussian noise along the triangle
  normal.
* **Smooth shapes**: ellipsoids and tori (:mod:`thicklayer.core.analytic`'s
  exact area-uniform samplers) with random size, random orientation, noise
  0-0.2 mm.

The truth at every plane is the OCCT section of the same solid
(``BRepAlgoAPI_Section``), its edges sampled every ``TRUTH_SPACING_MM`` and
chained into loops; the scoring is :func:`common.score_against_reference`
(both ways, by arc length every 0.1 mm; planes within 1 mm of the part's z
ends are not scored). Every cloud is closed, so every open contour counts
against the slicer; a true loop is *missing* when more than 10 % of it lies
over ``MISSING_MM`` from every contour.

Neither the cases nor the peer (Open3D Screened Poisson, :mod:`peer_poisson`)
depend on the slicer's code: the cases are kept in
``bench/results/family-cases/`` and the peer's figures in
``bench/results/family-peer.json``, per (seed, case, size), and reused.

    python bench/family.py --seed 1 --cases 60            # the full family
    python bench/family.py --quick --cases 24 --no-peer   # small clouds, fewer planes
    python bench/family.py --quick --only 7               # one case
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import platform
import time

import numpy as np
from common import RESULTS, code_version, score_against_reference, thicklayer_slice
from scipy.spatial.transform import Rotation

from thicklayer.core.analytic import Ellipsoid, Torus, densify, polyline_distance

#: chord tolerance of the tessellation the CAD clouds are sampled from, mm
TESS_TOL_MM = 0.005
#: spacing of the truth polylines along the OCCT section edges, mm
TRUTH_SPACING_MM = 0.02
#: a true loop is missing when more than 10 % of it is farther than this from every contour, mm
MISSING_MM = 0.5
CAD_KINDS = ("box", "lbracket", "boss", "cylinder")
SMOOTH_KINDS = ("ellipsoid", "torus")


# -- shapes ---------------------------------------------------------------------
def _try(r, op):
    """``op(r)`` if CadQuery can do it (a fillet too large for its edges fails), else ``r``."""
    try:
        out = op(r)
        return out if out.val().isValid() else r
    except Exception:
        return r


def cad_part(kind: str, rng: np.random.Generator, size: float):
    """A CadQuery solid of the given kind, largest dimension about ``size`` mm, and a short description."""
    import cadquery as cq

    L = size
    if kind == "box":
        W, H = L * rng.uniform(0.4, 0.9), L * rng.uniform(0.15, 0.5)
        r = cq.Workplane("XY").box(L, W, H)
        f = rng.uniform(0.03, 0.2) * W
        r = _try(r, lambda q: q.edges("|Z").fillet(f))
        c = rng.uniform(0.02, 0.1) * H
        r = _try(r, lambda q: q.faces(">Z").edges().chamfer(c))
        pocket = rng.random() < 0.6
        if pocket:
            a, b, d = rng.uniform(0.2, 0.4) * L, rng.uniform(0.2, 0.5) * W, rng.uniform(0.2, 0.6) * H
            r = _try(r, lambda q: q.faces(">Z").workplane().center(-0.2 * L, 0).rect(a, b).cutBlind(-d))
        dh = rng.uniform(0.1, 0.3) * W
        r = _try(r, lambda q: q.faces(">Z").workplane().center(0.25 * L, 0).hole(dh))
        desc = f"box {L:.0f}x{W:.0f}x{H:.0f} fillet {f:.1f} chamfer {c:.1f}{' pocket' if pocket else ''} hole {dh:.1f}"
    elif kind == "lbracket":
        W, t = L * rng.uniform(0.3, 0.8), L * rng.uniform(0.06, 0.2)
        Hv = L * rng.uniform(0.4, 0.9)
        r = (cq.Workplane("XZ").polyline([(0, 0), (L, 0), (L, t), (t, t), (t, Hv), (0, Hv)]).close()
             .extrude(-W))
        fi = rng.uniform(0.2, 1.0) * t
        r = _try(r, lambda q: q.edges("|Y").edges(cq.selectors.NearestToPointSelector((t, W / 2, t))).fillet(fi))
        dh = rng.uniform(0.15, 0.4) * min(W, L - t)
        r = _try(r, lambda q: q.faces("<Z").workplane().center(-(L + t) / 2, W / 2).hole(dh))
        desc = f"L-bracket {L:.0f}x{W:.0f}x{Hv:.0f} wall {t:.1f} inner fillet {fi:.1f} hole {dh:.1f}"
    elif kind == "boss":
        W, t = L * rng.uniform(0.5, 1.0), L * rng.uniform(0.06, 0.2)
        rb, hb = rng.uniform(0.1, 0.25) * min(L, W), rng.uniform(0.2, 0.6) * L
        r = cq.Workplane("XY").box(L, W, t).faces(">Z").workplane().circle(rb).extrude(hb)
        fb = rng.uniform(0.1, 0.5) * t
        r = _try(r, lambda q: q.faces(">Z[1]").edges("%CIRCLE").fillet(fb))
        db = rng.uniform(0.3, 0.7) * 2 * rb
        r = _try(r, lambda q: q.faces(">Z").workplane().hole(db))
        desc = f"plate {L:.0f}x{W:.0f}x{t:.1f} boss r {rb:.1f} h {hb:.1f} fillet {fb:.1f} bore {db:.1f}"
    elif kind == "cylinder":
        R, H = L / 2, L * rng.uniform(0.3, 1.0)
        r = cq.Workplane("XY").circle(R).extrude(H)
        f = rng.uniform(0.02, 0.2) * R
        r = _try(r, lambda q: q.faces(">Z").edges().fillet(f))
        c = rng.uniform(0.02, 0.1) * R
        r = _try(r, lambda q: q.faces("<Z").edges().chamfer(c))
        desc = f"cylinder r {R:.1f} h {H:.1f} top fillet {f:.1f} bottom chamfer {c:.1f}"
    else:
        raise ValueError(kind)
    solid = r.val()
    return solid.translate(-solid.Center()), desc


def smooth_solid(kind: str, rng: np.random.Generator, size: float):
    """An analytic surface (exact sampler) and the same shape as an OCCT solid, and a description."""
    import cadquery as cq
    from OCP.BRepBuilderAPI import BRepBuilderAPI_GTransform
    from OCP.gp import gp_GTrsf, gp_Mat, gp_XYZ

    if kind == "ellipsoid":
        a = size / 2
        b, c = a * rng.uniform(0.4, 1.0), a * rng.uniform(0.3, 1.0)
        surf = Ellipsoid(a, b, c)
        g = gp_GTrsf(gp_Mat(a, 0, 0, 0, b, 0, 0, 0, c), gp_XYZ(0, 0, 0))
        solid = cq.Shape.cast(BRepBuilderAPI_GTransform(cq.Solid.makeSphere(1.0, angleDegrees1=-90).wrapped, g, True).Shape())
        return surf, solid, f"ellipsoid {a:.1f} {b:.1f} {c:.1f}"
    R = size / 2 * rng.uniform(0.55, 0.75)
    r = R * rng.uniform(0.2, 0.6)
    return Torus(R, r, axis="z"), cq.Solid.makeTorus(R, r), f"torus R {R:.1f} r {r:.1f}"


def transformed(shape, rot: np.ndarray):
    """The OCCT shape rotated by the 3x3 matrix ``rot`` (about the origin)."""
    import cadquery as cq
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Trsf

    t = gp_Trsf()
    m = rot
    t.SetValues(m[0, 0], m[0, 1], m[0, 2], 0.0, m[1, 0], m[1, 1], m[1, 2], 0.0, m[2, 0], m[2, 1], m[2, 2], 0.0)
    return cq.Shape.cast(BRepBuilderAPI_Transform(shape.wrapped, t, True).Shape())


def sample_solid(shape, n: int, noise: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` area-uniform points on a fine tessellation of ``shape`` (within ``TESS_TOL_MM`` of it), mm."""
    verts, tris = shape.tessellate(TESS_TOL_MM, 0.05)
    v = np.array([p.toTuple() for p in verts], float)
    t = np.array(tris, np.int64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1)
    pick = rng.choice(len(t), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    p = (1 - s)[:, None] * a[pick] + (s * (1 - r2))[:, None] * b[pick] + (s * r2)[:, None] * c[pick]
    if noise > 0:
        p += rng.normal(0.0, noise, n)[:, None] * (cr[pick] / np.maximum(area[pick], 1e-300)[:, None])
    return p


def section_truth(shape, z: float, surf=None, rot=None) -> list[tuple[np.ndarray, bool]]:
    """The exact section of ``shape`` by the plane ``z``: polylines (vertices (k, 2), closed), OCCT.

    Given the analytic surface ``surf`` that ``shape`` is (rotated by
    ``rot``), every vertex is moved onto its exact section curve (Newton on
    the implicit function in the plane): OCCT approximates the sections of
    curved surfaces by B-splines to about 1e-4 mm.
    """
    if isinstance(surf, Ellipsoid):
        return ellipsoid_section(surf, rot, z)
    import cadquery as cq
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Section
    from OCP.gp import gp_Dir, gp_Pln, gp_Pnt

    sec = BRepAlgoAPI_Section(shape.wrapped, gp_Pln(gp_Pnt(0, 0, float(z)), gp_Dir(0, 0, 1)), False)
    sec.Build()
    polys = []
    for e in cq.Shape.cast(sec.Shape()).Edges():
        # twice the vertices the spacing needs: uniform in the curve's parameter,
        # not exactly in arc length (ellipses, B-splines)
        m = max(2, int(math.ceil(2 * e.Length() / TRUTH_SPACING_MM)) + 1)
        ad = BRepAdaptor_Curve(e.wrapped)
        u = np.linspace(ad.FirstParameter(), ad.LastParameter(), m)
        polys.append(np.array([(q.X(), q.Y()) for q in map(ad.Value, u.tolist())], float))
    loops = chain_polylines(polys)
    if surf is not None:
        loops = [(_onto_section(surf, rot, z, p), c) for p, c in loops]
    return loops


def ellipsoid_section(surf: Ellipsoid, rot: np.ndarray, z: float) -> list[tuple[np.ndarray, bool]]:
    """The section of the ellipsoid rotated by ``rot`` at ``z``, in closed form (an ellipse), as a polyline."""
    M = rot @ np.diag(1 / surf.axes ** 2) @ rot.T
    M2, m = M[:2, :2], M[:2, 2]
    c = -z * np.linalg.solve(M2, m)
    rhs = 1 - z * z * M[2, 2] + z * z * m @ np.linalg.solve(M2, m)
    if rhs <= 0:
        return []
    w, V = np.linalg.eigh(M2)
    ax = np.sqrt(rhs / w)
    m_pts = int(math.ceil(2 * 2 * np.pi * ax.max() / TRUTH_SPACING_MM))
    t = np.linspace(0, 2 * np.pi, m_pts, endpoint=False)
    q = c + (np.column_stack([ax[0] * np.cos(t), ax[1] * np.sin(t)])) @ V.T
    return [(q, True)]


def _onto_section(surf, rot: np.ndarray, z: float, q: np.ndarray, steps: int = 6) -> np.ndarray:
    """Points ``q`` (k, 2) of the plane ``z`` moved onto the section of ``surf`` rotated by ``rot``."""
    for _ in range(steps):
        p3 = np.column_stack([q, np.full(len(q), float(z))])
        f = surf.implicit(p3 @ rot)
        g = (surf.gradient(p3 @ rot) @ rot.T)[:, :2]
        q = q - (f / np.einsum("ij,ij->i", g, g))[:, None] * g
    return q


def chain_polylines(polys: list[np.ndarray], tol: float = 1e-4) -> list[tuple[np.ndarray, bool]]:
    """Polylines (section edges) joined end to end into chains: ``(vertices, closed)``."""
    left = list(range(len(polys)))
    out = []
    while left:
        cur = polys[left.pop(0)]
        grown = True
        while grown and np.linalg.norm(cur[-1] - cur[0]) > tol:
            grown = False
            for j in left:
                q = polys[j]
                for cand in (q, q[::-1]):
                    if np.linalg.norm(cand[0] - cur[-1]) <= tol:
                        cur = np.vstack([cur, cand[1:]])
                        left.remove(j)
                        grown = True
                        break
                    if np.linalg.norm(cand[-1] - cur[0]) <= tol:
                        cur = np.vstack([cand, cur[1:]])
                        left.remove(j)
                        grown = True
                        break
                if grown:
                    break
        closed = len(cur) > 2 and np.linalg.norm(cur[-1] - cur[0]) <= tol
        out.append((cur[:-1] if closed else cur, bool(closed)))
    return out


def horizontal_faces(shape) -> list[float]:
    """Heights of the planar faces of ``shape`` whose normal is vertical, mm."""
    out = []
    for f in shape.Faces():
        if f.geomType() == "PLANE" and abs(abs(f.normalAt().z) - 1) < 1e-9:
            out.append(float(f.Center().z))
    return sorted(set(round(z, 6) for z in out))


def make_case(seed: int, i: int, quick: bool) -> dict:
    """Case ``i`` of the family of ``seed``: points, planes, truth per plane and a description."""
    rng = np.random.default_rng(seed * 1000 + i)
    size = float(np.exp(rng.uniform(np.log(30.0), np.log(300.0))))
    n = int(np.exp(rng.uniform(np.log(20_000), np.log(60_000 if quick else 400_000))))
    n_planes = 16 if quick else 40
    cad = i % 3 != 2  # two CAD parts for one smooth shape
    extra = []
    if cad:
        kind = CAD_KINDS[int(rng.integers(len(CAD_KINDS)))]
        part, desc = cad_part(kind, rng, size)
        upright = rng.random() < 0.5
        if upright:
            rot = Rotation.from_euler("z", rng.uniform(0, 360), degrees=True).as_matrix()
            if rng.random() < 0.3:
                rot = rot @ np.diag([1.0, -1.0, -1.0])
        else:
            rot = Rotation.random(random_state=rng).as_matrix()
        solid = transformed(part, rot)
        noise = float(rng.uniform(0.0, 0.1)) if rng.random() < 0.25 else 0.0
        pts = sample_solid(solid, n, noise, rng)
        if upright:
            for zf in horizontal_faces(solid):
                for side in (-1, 1):
                    if rng.random() < 0.5:
                        extra.append(zf + side * rng.uniform(0.1, 2.0))
        orient = "upright" if upright else "tilted"
    else:
        kind = SMOOTH_KINDS[int(rng.integers(len(SMOOTH_KINDS)))]
        surf, body, desc = smooth_solid(kind, rng, size)
        rot = Rotation.random(random_state=rng).as_matrix()
        solid = transformed(body, rot)
        noise = float(rng.uniform(0.0, 0.2)) if rng.random() < 0.75 else 0.0
        pts = surf.sample(n, noise=noise, seed=int(rng.integers(2 ** 31))) @ rot.T
        orient = "tilted"
    bb = solid.BoundingBox()
    zlo, zhi = bb.zmin, bb.zmax
    h = (zhi - zlo) / n_planes
    z = zlo + (np.arange(n_planes) + rng.uniform(0.2, 0.8)) * h
    z = np.sort(np.concatenate([z, [e for e in extra if zlo + 1.0 < e < zhi - 1.0]]))
    truth = [section_truth(solid, zz, None if cad else surf, None if cad else rot) for zz in z]
    return {"index": i, "kind": kind, "cad": cad, "desc": desc, "orient": orient, "points": pts,
            "n": n, "noise": noise, "size": size, "z": z, "truth": truth, "z_range": (zlo, zhi)}


# -- scoring ---------------------------------------------------------------------
def score_case(layers, case: dict) -> dict:
    """Both-way figures (:func:`common.score_against_reference`), open contours, missing loops."""
    s = score_against_reference(layers, case["truth"], z_range=case["z_range"])
    missing_loops = 0
    zlo, zhi = case["z_range"]
    for layer, truth in zip(layers, case["truth"]):
        if not truth or not (zlo + 1.0 < layer.z < zhi - 1.0):
            continue
        dense = [densify(c) for c in layer.contours]
        for p, _ in truth:
            if not dense:
                missing_loops += 1
                continue
            d = polyline_distance(p, dense)[0]
            missing_loops += int((d > MISSING_MM).mean() > 0.1)
    open_ = sum(not c.closed for L, t in zip(layers, case["truth"]) if t and zlo + 1.0 < L.z < zhi - 1.0
                for c in L.contours)
    keys = ("median", "p95", "max", "ref_to_contour_median", "ref_to_contour_p95", "ref_to_contour_max",
            "missing_layers", "scored_layers")
    out = {k: s[k] for k in keys}
    out.update(open_contours=int(open_), missing_loops=int(missing_loops))
    worst = max(s["per_layer"], key=lambda r: max(r["contour_to_ref"]["max"], r["ref_to_contour"]["max"]),
                default=None)
    out["worst_plane"] = worst
    return out


def _f(v: float) -> str:
    return f"{v:8.3f}" if np.isfinite(v) else f"{'-':>8}"


HEAD = (f"{'#':>3} {'case':<58}{'n':>7}{'noise':>6} {'method':<6}{'c→t med':>8}{'p95':>8}{'max':>8}"
        f"{'t→c med':>8}{'p95':>8}{'max':>8}{'open':>5}{'miss':>5}{'s':>6}")


def row(case: dict, method: str, s: dict) -> str:
    d = f"{case['desc']} ({case['orient']})"[:57]
    return (f"{case['index']:>3} {d:<58}{case['n']:>7}{case['noise']:>6.2f} {method:<6}"
            f"{_f(s['median'])}{_f(s['p95'])}{_f(s['max'])}{_f(s['ref_to_contour_median'])}"
            f"{_f(s['ref_to_contour_p95'])}{_f(s['ref_to_contour_max'])}{s['open_contours']:>5}"
            f"{s['missing_loops'] + s['missing_layers']:>5}{s['seconds']:>6.1f}")


def distribution(entries: list[dict], method: str, label: str) -> list[str]:
    got = [e[method] for e in entries if method in e]
    if not got:
        return []
    out = [f"{label} ({len(got)} cases) {method}: over cases, median / p95 / max of"]
    for key in ("p95", "max", "ref_to_contour_p95", "ref_to_contour_max"):
        v = np.array([g[key] for g in got], float)
        v = np.where(np.isfinite(v), v, np.inf)
        q = np.quantile(v, [0.5, 0.95]) if np.isfinite(v).all() else [np.median(v), np.inf]
        name = key.replace("ref_to_contour_", "t→c ")
        name = name if name.startswith("t→c") else "c→t " + name
        out.append(f"    {name:<12} {q[0]:8.3f} {q[1]:8.3f} {v.max():8.3f}")
    out.append(f"    open contours {sum(g['open_contours'] for g in got)}, missing loops "
               f"{sum(g['missing_loops'] for g in got)}, missing planes {sum(g['missing_layers'] for g in got)}, "
               f"cases with an open contour {sum(g['open_contours'] > 0 for g in got)}")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cases", type=int, default=60)
    ap.add_argument("--only", type=str, default=None, help="comma-separated case indices")
    ap.add_argument("--quick", action="store_true", help="20k-60k points, 16 planes (+ near-face planes)")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    size = "quick" if args.quick else "full"
    out_path = args.out or str(RESULTS / f"family-{size}-seed{args.seed}.json")
    cache_path = RESULTS / "family-peer.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    idx = [int(x) for x in args.only.split(",")] if args.only else list(range(args.cases))
    out = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.platform(),
           "code": code_version(), "seed": args.seed, "size": size, "cases": []}
    print("c→t: contour -> truth, t→c: truth -> contour (OCCT sections of the same solid), mm; open: open "
          f"contours (every cloud is closed); miss: true loops over {MISSING_MM} mm from every contour "
          "over 10 % of their length, and scored planes without contour")
    print(HEAD, flush=True)
    case_dir = RESULTS / "family-cases"
    for i in idx:
        # the cases do not depend on the slicer: made once per (seed, case, size)
        f = case_dir / f"{args.seed}-{i}-{size}.pkl"
        if f.exists():
            case = pickle.loads(f.read_bytes())
        else:
            case = make_case(args.seed, i, args.quick)
            case_dir.mkdir(parents=True, exist_ok=True)
            f.write_bytes(pickle.dumps(case))
        e = {k: case[k] for k in ("index", "kind", "cad", "desc", "orient", "n", "noise", "size")}
        e["planes"] = len(case["z"])
        layers, sec, _ = thicklayer_slice(case["points"], case["z"])
        e["thicklayer"] = {**score_case(layers, case), "seconds": sec}
        print(row(case, "tl", e["thicklayer"]), flush=True)
        if not args.no_peer:
            key = f"{args.seed}/{i}/{size}"
            if key not in cache:
                from peer_poisson import poisson_slice

                players, t, _ = poisson_slice(case["points"], case["z"])
                cache[key] = {**score_case(players, case), "seconds": t["total"]}
                RESULTS.mkdir(parents=True, exist_ok=True)
                cache_path.write_text(json.dumps(cache, default=float))
            e["poisson"] = cache[key]
            print(row(case, "peer", e["poisson"]), flush=True)
        out["cases"].append(e)
    cases = out["cases"]
    lines = []
    for label, sel in (("all", cases), ("CAD", [e for e in cases if e["cad"]]),
                       ("smooth", [e for e in cases if not e["cad"]])):
        for method in ("thicklayer", "poisson"):
            lines += distribution(sel, method, label)
    tl = [e for e in cases if "thicklayer" in e]
    if tl:
        w = max(tl, key=lambda e: max(e["thicklayer"]["max"], e["thicklayer"]["ref_to_contour_max"]))
        wp = w["thicklayer"]["worst_plane"]
        lines.append(f"worst case (thicklayer): #{w['index']} {w['desc']} ({w['orient']}), max c→t "
                     f"{w['thicklayer']['max']:.3f} t→c {w['thicklayer']['ref_to_contour_max']:.3f} mm"
                     + (f"; worst plane z {wp['z']:.3f}: {wp['contours']} contours ({wp['open']} open)" if wp else ""))
    print("\n".join(lines))
    out["summary"] = lines
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(out_path, "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    print(f"written to {out_path}")
    return out


if __name__ == "__main__":
    main()
