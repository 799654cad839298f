"""Rocker arm benchmark: the direct slicer and the builder on a scanned mechanical part with a through hole.

The part: ``../shared/data/meshes/rocker-arm.obj`` (INRIA via AIM@SHAPE; a
watertight triangle mesh, 10,044 vertices, genus 1, normalised units, extent
0.30 x 0.51 x 1.0), read from the shared data, never copied. It is scaled by
150 (its longest extent becomes 150 mm) about the origin, where it is centred
already, and turned by the exact cyclic axis permutation (x, y, z) <- (y, z, x):
its through hole runs along the mesh's own x axis (sections across x all hold
a nested loop of the same area, the hole; sections across y and z hold side by
side loops, the arms, and no nested one), so x becomes the build axis z. In
the build frame the part is 77.2 x 150.0 x 45.5 mm, the hole about 37 mm
across, and every plane cuts it.

The clouds: ``N_POINTS`` = 100,000 points drawn area-uniformly on the mesh's
faces (numpy, seed ``SEED``), clean and with Gaussian noise of 0.05 mm and
0.1 mm along the face normal (the same base points each time). The slicer gets
the points only, no normals: ``cloud_from_array(points, recenter=False)``.

Slicing: 50 planes ``planes(zmin, zmax, 50)`` over the mesh's z range (the
same planes for the peer), scored both ways against the mesh's own sections by
:func:`common.score_against_reference` (arc-length samples every 0.1 mm; the
mesh is watertight, so there is no border; planes within 1 mm of the bottom or
top are not scored). Printed: median / p95 / max both ways, open contours,
planes whose closed-contour count differs from the reference's closed pieces,
planes where no closed contour follows the reference's hole loop within 1 mm
(and where one does but is not labelled a hole), missing planes, the worst
planes, and where the samples over 0.2 mm lie: within 1 mm (3D) of a mesh edge
whose dihedral angle (between the two face normals) exceeds 30 degrees, within
1 mm of a face within 5.7 degrees of horizontal (such faces cast no votes), and
on the hole's section, each against the share of all samples there (the base
rate). The Screened Poisson peer (``peer_poisson.poisson_slice``, when Open3D
imports) is sliced at the same planes and scored the same way.

Building: ``build_part`` at 10 mm layers, sides vertical, slanted and curved,
from the clean and the 0.1 mm-noise clouds: closed (watertight union body),
valid (OCCT's check on every slab solid), genus against the mesh's (from its
Euler characteristic), volume against the mesh's exact volume (signed %), and
the part's own deviation report (distance from every cloud point to the part);
also the union body's shells (``Part.genus`` is one figure for the whole body,
so a loose piece beside a genus-1 shell reads 0) and each slab's volume against
the mesh's between the same planes. About 5 minutes on 2 cores (2 for slicing
and the peer, 2.5 for the six builds; each stage's time is printed).

Every figure goes to ``bench/results/rocker.json``::

    .venv/bin/python bench/rocker.py [--no-peer] [--no-build] [--noise 0,0.05,0.1]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from common import (
    DATA,
    RESULTS,
    arc_samples,
    code_version,
    mesh_sections,
    planes,
    read_obj,
    score_against_reference,
    thicklayer_slice,
)
from scipy.spatial import cKDTree

from thicklayer.core.analytic import SCORE_MARGIN_MM, Polyline, densify, polyline_distance
from thicklayer.core.geometry import point_in_polygon, signed_area

ROCKER_MESH = DATA / "meshes" / "rocker-arm.obj"
#: longest extent of the part in the build frame, mm
SIZE_MM = 150.0
#: build frame axis i is the mesh's axis PERMUTATION[i]: the hole's axis (mesh x) becomes z
PERMUTATION = (1, 2, 0)
N_POINTS = 100_000
N_LAYERS = 50
SEED = 7
NOISE_MM = (0.0, 0.05, 0.1)
#: build: slab thickness (mm), side modes, and the noise levels built from
LAYER_MM = 10.0
#: (noise mm, side modes) built: all three from the clean and the 0.1 mm clouds (about 2.5 minutes in all)
BUILDS = ((0.0, ("vertical", "slanted", "curved")), (0.1, ("vertical", "slanted", "curved")))
#: where the large errors are: over this distance (mm), within EDGE_RADIUS of an edge sharper than EDGE_DEG
BAD_MM, EDGE_RADIUS_MM, EDGE_DEG = 0.2, 1.0, 30.0
#: faces whose normal is within this of vertical: what the slicer's ``max_normal_z`` = 0.995 keeps from voting
FLAT_DEG = float(np.degrees(np.arccos(0.995)))


# -- the part -------------------------------------------------------------------
def load_rocker(path: Path = ROCKER_MESH) -> tuple[np.ndarray, np.ndarray]:
    """The rocker arm's vertices (mm, build frame: longest extent ``SIZE_MM``, hole along z) and triangles."""
    v, f = read_obj(path)
    v = v[:, list(PERMUTATION)]  # a cyclic permutation: a proper rotation, the faces keep their orientation
    return v * (SIZE_MM / float(np.ptp(v, axis=0).max())), f


def mesh_genus(v: np.ndarray, f: np.ndarray) -> int:
    """Genus of a closed connected mesh from its Euler characteristic, V - E + F = 2 - 2g (trimesh)."""
    import trimesh

    return int(round((2 - trimesh.Trimesh(v, f, process=False).euler_number) / 2))


def mesh_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Exact enclosed volume of the mesh, mm^3 (trimesh, divergence theorem)."""
    import trimesh

    return float(trimesh.Trimesh(v, f, process=False).volume)


def sample_mesh(v: np.ndarray, f: np.ndarray, n: int, noise: float = 0.0, seed: int = SEED) -> np.ndarray:
    """``n`` points area-uniform on the triangles, moved by N(0, ``noise``) mm along the face normal.

    The same ``seed`` gives the same base points whatever the noise (the
    noise is drawn after them from the same generator).
    """
    rng = np.random.default_rng(seed)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    pts = (1 - r1)[:, None] * a[face] + (r1 * (1 - r2))[:, None] * b[face] + (r1 * r2)[:, None] * c[face]
    nrm = cross[face] / area[face, None]
    eps = rng.standard_normal(n)
    return pts + (noise * eps)[:, None] * nrm if noise > 0 else pts


def sharp_edge_tree(v: np.ndarray, f: np.ndarray, degrees: float = EDGE_DEG, spacing: float = 0.1):
    """KD-tree of points every ``spacing`` mm along the mesh edges whose dihedral angle exceeds ``degrees``.

    The angle is between the two faces' normals (0 on a flat surface, 90 at
    a square edge). Returns (tree or None, number of such edges, their length mm).
    """
    import trimesh

    mesh = trimesh.Trimesh(v, f, process=False)
    sharp = mesh.face_adjacency_edges[np.degrees(mesh.face_adjacency_angles) > degrees]
    if len(sharp) == 0:
        return None, 0, 0.0
    a, b = v[sharp[:, 0]], v[sharp[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    k = np.maximum(1, np.ceil(length / spacing).astype(int))
    t = np.concatenate([np.arange(m + 1) / m for m in k])
    i = np.repeat(np.arange(len(sharp)), k + 1)
    return cKDTree(a[i] + t[:, None] * (b[i] - a[i])), len(sharp), float(length.sum())


def flat_face_tree(v: np.ndarray, f: np.ndarray, degrees: float = FLAT_DEG, spacing: float = 0.2):
    """KD-tree of points about ``spacing`` mm apart on the faces within ``degrees`` of horizontal.

    Returns (tree or None, their area mm^2).
    """
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    flat = np.abs(cross[:, 2]) > np.cos(np.radians(degrees)) * 2 * area
    if not flat.any():
        return None, 0.0
    n = int(np.ceil(area[flat].sum() / spacing ** 2))
    return cKDTree(sample_mesh(v, f[flat], n, seed=1)), float(area[flat].sum())


def slab_volumes(v: np.ndarray, f: np.ndarray, bounds, dz: float = 0.05) -> list[float]:
    """The mesh's volume between consecutive ``bounds`` (mm^3): section areas every ``dz`` mm, midpoint rule.

    Areas are outer loops minus nested ones; over the whole part this gives
    the exact volume to about 1e-6 (checked against trimesh's at 0.02 mm).
    """
    zmin, zmax = float(v[:, 2].min()), float(v[:, 2].max())
    zs = np.arange(zmin + dz / 2, zmax, dz)
    area = np.array([sum(abs(signed_area(p)) * (-1 if h else 1) for (p, c), h in zip(sec, reference_holes(sec)) if c)
                     for sec in mesh_sections(v, f, zs)])
    return [float(area[(zs >= a) & (zs < b)].sum() * dz) for a, b in zip(bounds[:-1], bounds[1:])]


def _inside(pt: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd point in polygon."""
    return bool(point_in_polygon(np.asarray(pt, float)[None], np.asarray(poly, float))[0])


def reference_holes(section) -> list[bool]:
    """Per piece of one plane's reference section: a closed loop inside an odd number of other loops."""
    loops = [(p, c) for p, c in section]
    return [bool(c and sum(_inside(p[0], q) for j, (q, cq) in enumerate(loops) if cq and j != i) % 2)
            for i, (p, c) in enumerate(loops)]


# -- scoring --------------------------------------------------------------------
def in_scored_range(z: float, z_range) -> bool:
    return z_range[0] + SCORE_MARGIN_MM < z < z_range[1] - SCORE_MARGIN_MM


def topology(layers, ref, z_range) -> dict:
    """Closed-contour count against the reference's closed pieces, and the hole, per scored plane."""
    loops_off, untraced, unlabelled, hole_planes = [], [], [], 0
    for layer, sec in zip(layers, ref):
        z = float(layer.z)
        if not sec or not in_scored_range(z, z_range):
            continue
        n_ref = sum(c for _, c in sec)
        n = sum(bool(c.closed) for c in layer.contours)
        if n != n_ref:
            loops_off.append({"z": z, "contours": n, "reference": n_ref})
        for (p, _), is_hole in zip(sec, reference_holes(sec)):
            if not is_hole:
                continue
            hole_planes += 1
            traced = hole_contour(layer.contours, p)
            if traced is None:
                untraced.append(z)
            elif not traced:
                unlabelled.append(z)
    return {"loop_count_mismatch": len(loops_off), "loop_count_mismatch_planes": loops_off,
            "hole_planes": hole_planes, "hole_untraced": len(untraced), "hole_untraced_z": untraced,
            "hole_unlabelled": len(unlabelled), "hole_unlabelled_z": unlabelled}


def hole_contour(contours, hole: np.ndarray, tol: float = 1.0) -> bool | None:
    """Whether the reference ``hole`` loop is traced: a closed contour within ``tol`` mm of it everywhere,
    both ways. None if none is; else whether that contour is labelled a hole (``Contour.hole``; for the
    peer's polylines, lying inside another closed contour)."""
    closed = [c for c in contours if c.closed]
    for i, c in enumerate(closed):
        p = c.sample(max(50, int(np.ceil(c.length() / 0.5))))
        if polyline_distance(p, [(hole, True)])[0].max() > tol:
            continue
        if polyline_distance(hole, [densify(c)])[0].max() > tol:
            continue
        is_hole = c.hole
        if isinstance(c, Polyline):  # the peer's mesh sections carry no hole flag
            is_hole = any(_inside(p[0], o.sample(2000)) for j, o in enumerate(closed) if j != i)
        return bool(is_hole)
    return None


def where_bad(layers, ref, z_range, near: dict, spacing: float = 0.1) -> dict:
    """Share of the samples over ``BAD_MM`` that lie in each kind of place, against the share of all samples.

    Contour samples (every ``spacing`` mm of arc) are placed by their nearest
    reference point, reference samples by themselves. Places: ``hole``, the
    reference point is on the hole's loop; and, for each ``near[name]`` (a
    KD-tree of points on some feature of the mesh), the 3D point within
    ``EDGE_RADIUS_MM`` of it (``edge``: edges sharper than ``EDGE_DEG``;
    ``flat``: faces within ``FLAT_DEG`` of horizontal, which cast no votes).
    """
    kinds = ["hole", *near]
    acc = {f"{w}_{k}": [] for w in "cr" for k in ["d", *kinds]}
    for layer, sec in zip(layers, ref):
        z = float(layer.z)
        if not sec or not layer.contours or not in_scored_range(z, z_range):
            continue
        q = [arc_samples(Polyline(p, c), spacing) for p, c in sec]
        label = np.concatenate([np.full(len(s), h) for s, h in zip(q, reference_holes(sec))])
        qq = np.vstack(q)
        c_pts = np.vstack([arc_samples(c, spacing) for c in layer.contours])
        d, foot, _ = polyline_distance(c_pts, sec)
        acc["c_d"].append(d)
        acc["r_d"].append(polyline_distance(qq, [densify(c) for c in layer.contours])[0])
        acc["c_hole"].append(label[cKDTree(qq).query(foot)[1]])
        acc["r_hole"].append(label)
        for w, xy in (("c", foot), ("r", qq)):
            p3 = np.column_stack([xy, np.full(len(xy), z)])
            for name, tree in near.items():
                acc[f"{w}_{name}"].append(tree.query(p3, distance_upper_bound=EDGE_RADIUS_MM)[0] <= EDGE_RADIUS_MM
                                          if tree is not None else np.zeros(len(xy), bool))
    out = {}
    for w in "cr":
        if not acc[w + "_d"]:
            continue
        d = np.concatenate(acc[w + "_d"])
        bad = d > BAD_MM
        for kind in kinds:
            m = np.concatenate(acc[f"{w}_{kind}"]).astype(bool)
            out[f"{w}_{kind}"] = {"bad": int(bad.sum()), "bad_there": int((bad & m).sum()),
                                  "bad_share": float((bad & m).sum() / max(1, bad.sum())),
                                  "all_share": float(m.mean()),
                                  "p95_there": float(np.percentile(d[m], 95)) if m.any() else float("nan"),
                                  "p95_elsewhere": float(np.percentile(d[~m], 95)) if (~m).any() else float("nan")}
    return out


def score(layers, ref, z_range, near: dict) -> dict:
    s = score_against_reference(layers, ref, z_range=z_range)
    s["open_contours"] = int(sum(not c.closed for L in layers for c in L.contours))
    s.update(topology(layers, ref, z_range))
    s["where_bad"] = where_bad(layers, ref, z_range, near)
    return s


# -- printing -------------------------------------------------------------------
HEADER = (f"{'cloud':<10}{'method':<11}{'c→r med':>9}{'c→r p95':>9}{'c→r max':>9}{'r→c med':>9}{'r→c p95':>9}"
          f"{'r→c max':>9}{'open':>5}{'loops≠':>7}{'hole✗':>6}{'hole?':>6}{'miss':>5}{'time s':>8}")


def row(cloud: str, method: str, s: dict, seconds: float) -> str:
    return (f"{cloud:<10}{method:<11}{s['median']:9.4f}{s['p95']:9.4f}{s['max']:9.3f}"
            f"{s['ref_to_contour_median']:9.4f}{s['ref_to_contour_p95']:9.4f}{s['ref_to_contour_max']:9.3f}"
            f"{s['open_contours']:5d}{s['loop_count_mismatch']:7d}{s['hole_untraced']:6d}{s['hole_unlabelled']:6d}"
            f"{s['missing_layers']:5d}{seconds:8.1f}")


def detail_rows(s: dict, worst: int = 5) -> list[str]:
    pad = " " * 21
    out = []
    w = s["where_bad"]
    for way, name in (("c", "contour -> reference"), ("r", "reference -> contour")):
        if f"{way}_edge" not in w:
            continue
        e, fl, h = w[f"{way}_edge"], w[f"{way}_flat"], w[f"{way}_hole"]
        out.append(f"{pad}{name}: {e['bad']:,} samples > {BAD_MM} mm; of them "
                   + "; ".join(f"{100 * x['bad_share']:.0f}% {where} ({100 * x['all_share']:.0f}% of all samples; "
                               f"p95 there {x['p95_there']:.3f}, elsewhere {x['p95_elsewhere']:.3f})"
                               for x, where in ((e, f"within {EDGE_RADIUS_MM:g} mm of an edge > {EDGE_DEG:g} deg"),
                                                (fl, f"within {EDGE_RADIUS_MM:g} mm of a near-horizontal face"),
                                                (h, "on the hole"))))
    if s["loop_count_mismatch_planes"]:
        out.append(pad + "loops≠ at z (contours/reference): " + ", ".join(
            f"{r['z']:.2f} ({r['contours']}/{r['reference']})" for r in s["loop_count_mismatch_planes"]))
    if s["hole_untraced_z"]:
        out.append(pad + "hole not traced within 1 mm at z: " + ", ".join(f"{z:.2f}" for z in s["hole_untraced_z"]))
    if s["hole_unlabelled_z"]:
        out.append(pad + "hole traced but not labelled a hole at z: "
                   + ", ".join(f"{z:.2f}" for z in s["hole_unlabelled_z"]))
    rows = sorted(s["per_layer"], key=lambda r: -(r["contour_samples_over_0.2"] + r["ref_samples_over_0.2"]))
    out.append(f"{pad}{'worst planes: z mm':<20}{'c→r p95':>9}{'c→r max':>9}{'r→c p95':>9}{'r→c max':>9}"
               f"{'c→r>0.2':>9}{'r→c>0.2':>9}  contours (open)")
    for r in rows[:worst]:
        a, b = r["contour_to_ref"], r["ref_to_contour"]
        out.append(f"{pad}{r['z']:<20.2f}{a['p95']:>9.3f}{a['max']:>9.3f}{b['p95']:>9.3f}{b['max']:>9.3f}"
                   f"{r['contour_samples_over_0.2']:>9}{r['ref_samples_over_0.2']:>9}  {r['contours']} ({r['open']})")
    return out


# -- stages ---------------------------------------------------------------------
def run_slicing(clouds: dict, z, ref, z_range, near: dict, peer: bool, out: dict) -> None:
    print(HEADER, flush=True)
    for name, pts in clouds.items():
        entry = out["slicing"].setdefault(name, {})
        layers, sec, params = thicklayer_slice(pts, z)
        t = time.perf_counter()
        s = score(layers, ref, z_range, near)
        entry["thicklayer"] = {**s, "seconds": sec, "score_seconds": time.perf_counter() - t, "params": params,
                               "notes": [n for L in layers for n in L.notes]}
        print(row(name, "thicklayer", s, sec), flush=True)
        print("\n".join(detail_rows(s)), flush=True)
        if peer:
            from peer_poisson import poisson_slice

            layers, t, _ = poisson_slice(pts, z)
            s = score(layers, ref, z_range, near)
            entry["poisson"] = {**s, "seconds": t["total"], "timings": t}
            print(row(name, "poisson", s, t["total"]), flush=True)
            print("\n".join(detail_rows(s)), flush=True)


def run_build(clouds: dict, v: np.ndarray, f: np.ndarray, volume: float, genus: int, out: dict) -> None:
    from thicklayer.build import build_part
    from thicklayer.core.io import cloud_from_array

    print(f"\nbuild: {LAYER_MM:g} mm layers; mesh volume {volume:,.0f} mm^3, genus {genus}; shells: connected "
          "pieces of the union body (1 for the rocker arm); genus: Part.genus; slab vol err: each slab against the "
          "mesh between its planes", flush=True)
    print(f"{'cloud':<10}{'sides':<10}{'slabs':>5}{'closed':>7}{'valid':>6}{'shells':>7}{'genus':>6}"
          f"{'volume mm^3':>13}{'vol err':>9}{'median':>8}{'p95':>8}{'max':>8}{'build s':>8}{'dev s':>7}"
          "  slab vol err %", flush=True)
    truth = {}
    for name, (pts, modes) in clouds.items():
        cloud = cloud_from_array(pts, recenter=False)
        for sides in modes:
            t = time.perf_counter()
            part = build_part(cloud, layer_height=LAYER_MM, sides=sides)
            tb = time.perf_counter() - t
            t = time.perf_counter()
            rep = part.deviation(cloud)
            td = time.perf_counter() - t
            key = tuple(np.round(part.planes, 9))
            if key not in truth:
                truth[key] = slab_volumes(v, f, part.planes)
            slab_err = [100.0 * (s.volume / tv - 1.0) for s, tv in zip(part.slabs, truth[key])]
            closed = bool(part.mesh().is_watertight)
            valid = all(s.isValid() for slab in part.slabs for s in slab.solids)
            shells = len(part.manifold.decompose())
            verr = 100.0 * (part.volume / volume - 1.0)
            o = rep.overall
            print(f"{name:<10}{sides:<10}{len(part.slabs):5d}{str(closed):>7}{str(valid):>6}{shells:7d}"
                  f"{part.genus:6d}{part.volume:13,.0f}{verr:+8.2f}%{o['median']:8.3f}{o['p95']:8.3f}{o['max']:8.3f}"
                  f"{tb:8.1f}{td:7.1f}  " + " ".join(f"{e:+.1f}" for e in slab_err), flush=True)
            for n in part.notes:
                print(f"{'':<20}note: {n}", flush=True)
            out["build"][f"{name}/{sides}"] = {
                "slabs": len(part.slabs), "planes": [float(p) for p in part.planes], "closed": closed,
                "valid": valid, "shells": shells, "genus": part.genus, "genus_mesh": genus,
                "volume_mm3": part.volume, "volume_error_pct": verr, "slab_volumes_mm3": [s.volume for s in part.slabs],
                "mesh_slab_volumes_mm3": truth[key], "slab_volume_error_pct": slab_err, "deviation": o,
                "per_slab": rep.per_slab, "build_s": tb, "deviation_s": td, "timings": part.timings,
                "notes": part.notes, "kinds": [s.kinds for s in part.slabs]}


def cloud_name(noise: float) -> str:
    return "clean" if noise == 0 else f"{noise:g} mm"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-peer", action="store_true", help="skip the Open3D Screened Poisson peer")
    ap.add_argument("--no-build", action="store_true", help="skip building parts")
    ap.add_argument("--noise", default=",".join(f"{x:g}" for x in NOISE_MM), help="noise std, mm, comma-separated")
    ap.add_argument("--out", default=str(RESULTS / "rocker.json"))
    args = ap.parse_args(argv)
    if not ROCKER_MESH.exists():
        ap.exit(1, f"{ROCKER_MESH} not found (the shared test data)\n")
    peer = not args.no_peer
    if peer:
        try:
            import open3d  # noqa: F401
        except ImportError:
            print("Open3D not importable: the peer is skipped")
            peer = False
    noises = [float(x) for x in args.noise.split(",") if x.strip()]
    times: dict[str, float] = {}
    t0 = time.perf_counter()

    t = time.perf_counter()
    v, f = load_rocker()
    genus, volume = mesh_genus(v, f), mesh_volume(v, f)
    zmin, zmax = float(v[:, 2].min()), float(v[:, 2].max())
    z = planes(zmin, zmax, N_LAYERS)
    ref = mesh_sections(v, f, z)
    edges, n_sharp, sharp_len = sharp_edge_tree(v, f)
    flat, flat_area = flat_face_tree(v, f)
    clouds = {cloud_name(s): sample_mesh(v, f, N_POINTS, s) for s in noises}
    times["reference"] = time.perf_counter() - t
    ext = np.ptp(v, axis=0)
    n_holes = [sum(reference_holes(sec)) for sec in ref]
    print(f"rocker arm: {len(v):,} vertices, {len(f):,} triangles, {ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} mm, "
          f"genus {genus}, volume {volume:,.0f} mm^3; {n_sharp:,} edges sharper than {EDGE_DEG:g} deg "
          f"({sharp_len:,.0f} mm), {flat_area:,.0f} mm^2 of faces within {FLAT_DEG:.1f} deg of horizontal; "
          f"{N_POINTS:,} points per cloud, seed {SEED}; {N_LAYERS} planes z "
          f"{z[0]:.2f} ... {z[-1]:.2f} mm (step {z[1] - z[0]:.3f}); the hole is a nested loop on "
          f"{sum(h > 0 for h in n_holes)} of them")
    print("c→r: contour -> reference, r→c: reference -> contour (mm); open: open contours; loops≠: planes whose "
          "closed-contour count differs from the reference's closed pieces; hole✗: planes whose reference hole "
          "no closed contour follows within 1 mm; hole?: planes where one does but is not labelled a hole; "
          "miss: scored planes without contour\n")
    out = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.platform(), "code": code_version(),
           "mesh": str(ROCKER_MESH), "size_mm": SIZE_MM, "permutation": PERMUTATION, "extent_mm": ext.tolist(),
           "genus": genus, "volume_mm3": volume, "points": N_POINTS, "seed": SEED, "noise_mm": noises,
           "z": z.tolist(), "reference_closed": [sum(c for _, c in sec) for sec in ref],
           "reference_holes": n_holes, "sharp_edges": n_sharp, "sharp_edge_length_mm": sharp_len,
           "flat_area_mm2": flat_area,
           "slicing": {}, "build": {}, "times_s": times}
    t = time.perf_counter()
    run_slicing(clouds, z, ref, (zmin, zmax), {"edge": edges, "flat": flat}, peer, out)
    times["slicing"] = time.perf_counter() - t
    if not args.no_build:
        t = time.perf_counter()
        build_clouds = {cloud_name(s): (clouds[cloud_name(s)], modes) for s, modes in BUILDS
                        if cloud_name(s) in clouds}
        run_build(build_clouds, v, f, volume, genus, out)
        times["build"] = time.perf_counter() - t
    times["total"] = time.perf_counter() - t0
    print("\ntimes (s): " + ", ".join(f"{k} {s:.1f}" for k, s in times.items()))
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1, default=float))
    print(f"figures written to {path}")
    return out


if __name__ == "__main__":
    main()
