"""Shared pieces of the benchmarks: planes, shapes, data loading, mesh sections, scoring.

Run the benchmarks from the project root (``python bench/accuracy.py``); the
real data is read from ``../shared/data`` next to the project.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from thicklayer.core.analytic import (  # noqa: E402
    SCORE_MARGIN_MM,
    Ellipsoid,
    Polyline,
    Torus,
    chain_segments,
    densify,
    distance_stats,
    polyline_distance,
)
from thicklayer.core.types import Cloud, Layer  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
BUNNY_CONF = DATA / "bunny-scans" / "bun.conf"
BUNNY_MESH = DATA / "meshes" / "stanford-bunny.obj"
RESULTS = ROOT / "bench" / "results"

#: The synthetic cases of the accuracy benchmark.
SHAPES = {
    "torus-z": lambda: Torus(55.0, 25.0, axis="z"),
    "torus-x": lambda: Torus(55.0, 25.0, axis="x"),
    "ellipsoid": lambda: Ellipsoid(80.0, 60.0, 45.0),
}


def planes(zmin: float, zmax: float, n: int) -> np.ndarray:
    """``n`` planes evenly spaced strictly inside [zmin, zmax]: ``zmin + (i + 1/2) (zmax - zmin) / n``."""
    return zmin + (np.arange(n) + 0.5) * (zmax - zmin) / n


def code_version() -> dict:
    """The commit the benchmark ran on and the core files that differed from it."""
    import subprocess

    def git(*a):
        r = subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True)
        return r.stdout if r.returncode == 0 else ""

    dirty = git("status", "--porcelain", "--", "thicklayer")
    return {"commit": git("rev-parse", "HEAD").strip() or None,
            "uncommitted": [ln[3:] for ln in dirty.splitlines() if ln.strip()]}


# -- thicklayer -------------------------------------------------------------
def thicklayer_available() -> str | None:
    """None if the slicer imports, else why not."""
    try:
        from thicklayer.core.io import cloud_from_array  # noqa: F401
        from thicklayer.core.slicer import slice_cloud  # noqa: F401
    except Exception as exc:  # the slicer is being written in parallel
        return f"{type(exc).__name__}: {exc}"
    return None


def thicklayer_slice(points_or_cloud, z_values) -> tuple[list[Layer], float, dict]:
    """Slice with thicklayer at ``z_values`` (build frame); returns (layers, seconds, result.params).

    An array is wrapped with ``cloud_from_array`` (no recentring, build axis z)
    and the time includes that wrap.
    """
    from thicklayer.core.io import cloud_from_array
    from thicklayer.core.slicer import slice_cloud

    t = time.perf_counter()
    cloud = points_or_cloud
    if not isinstance(cloud, Cloud):
        cloud = cloud_from_array(np.asarray(points_or_cloud, float), recenter=False)
    result = slice_cloud(cloud, z_values=np.asarray(z_values, float))
    return result.layers, time.perf_counter() - t, dict(result.params)


# -- the bunny ----------------------------------------------------------------
def load_bunny() -> tuple[Cloud, str]:
    """The merged bunny scans in the build frame (mm, up = +y -> +z), and which reader was used."""
    from thicklayer.core.io import read_cloud

    return read_cloud(BUNNY_CONF, units="m", axis="y"), "thicklayer.core.io.read_cloud"


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and triangles (m, 3) of a plain OBJ (``v`` and ``f`` lines; polygons fanned)."""
    verts, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append(line.split()[1:4])
        elif line.startswith("f "):
            idx = [int(t.split("/")[0]) for t in line.split()[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces.extend([idx[0], idx[j], idx[j + 1]] for j in range(1, len(idx) - 1))
    return np.array(verts, float), np.array(faces, np.int64)


def bunny_reference(cloud: Cloud) -> tuple[np.ndarray, np.ndarray]:
    """The reference bunny mesh (metres in the scans' frame) moved into ``cloud``'s build frame, mm."""
    v, f = read_obj(BUNNY_MESH)
    return (v * 1000.0 - cloud.offset) @ np.asarray(cloud.rotation).T, f


# -- mesh sections ------------------------------------------------------------
def mesh_sections(vertices: np.ndarray, faces: np.ndarray, z_values) -> list[list[tuple[np.ndarray, bool]]]:
    """Sections of a triangle mesh by the planes z = ``z_values`` (trimesh), chained into polylines.

    Returns, per plane, a list of ``(vertices (k, 2) mm, closed)``; an open
    polyline is where the mesh has a hole or a border.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    z_values = np.asarray(z_values, float)
    lines, to_3d, _ = trimesh.intersections.mesh_multiplane(mesh, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], z_values)
    out = []
    for seg2, T in zip(lines, to_3d):
        seg2 = np.asarray(seg2, float).reshape(-1, 2)
        if len(seg2) == 0:
            out.append([])
            continue
        p3 = trimesh.transformations.transform_points(np.column_stack([seg2, np.zeros(len(seg2))]), T)
        out.append(chain_segments(p3[:, :2].reshape(-1, 2, 2)))
    return out


def polylines_as_layers(z_values, sections) -> list[Layer]:
    """Mesh sections as layers of :class:`Polyline` contours (the peer's output)."""
    return [Layer(i, float(z), [Polyline(p, closed) for p, closed in sec if len(p) >= 2])
            for i, (z, sec) in enumerate(zip(z_values, sections))]


# -- scoring against a reference mesh --------------------------------------------
def arc_samples(curve, spacing: float) -> np.ndarray:
    """Points of a contour or :class:`Polyline` every ``spacing`` mm of its arc length (at least 2)."""
    return curve.sample(max(2, int(np.ceil(curve.length() / spacing))))


class MeshBorder:
    """Tells which 3D points have their nearest reference-mesh point on the mesh's border.

    The border is the set of edges used by one triangle only (the bunny's
    open base and the scan holes the reconstruction left). Closest points
    come from Open3D's ``RaycastingScene`` (float32, so the test tolerance is
    ``tol`` = 0.01 mm).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, tol: float = 0.01, spacing: float = 0.02):
        import open3d as o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                                 o3d.core.Tensor(faces.astype(np.uint32)))
        e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        uniq, count = np.unique(e, axis=0, return_counts=True)
        border = uniq[count == 1]
        a, b = vertices[border[:, 0]], vertices[border[:, 1]]
        n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / spacing).astype(int))
        t = np.concatenate([np.arange(k + 1) / k for k in n])
        i = np.repeat(np.arange(len(border)), n + 1)
        self.n_border_edges = len(border)
        self.tree = cKDTree(a[i] + t[:, None] * (b[i] - a[i])) if len(border) else None
        self.tol = tol + spacing

    def __call__(self, points3: np.ndarray) -> np.ndarray:
        import open3d as o3d

        if self.tree is None:
            return np.zeros(len(points3), bool)
        q = self.scene.compute_closest_points(o3d.core.Tensor(np.asarray(points3, np.float32)))
        d, _ = self.tree.query(q["points"].numpy().astype(float))
        return d < self.tol


def score_against_reference(layers, ref_sections, spacing: float = 0.1, margin: float = SCORE_MARGIN_MM,
                            z_range=None, border: MeshBorder | None = None, scans=None,
                            support_radius: float = 1.0, per_contour: int = 2000,
                            shifted=None, shift_tol: float = 1.5) -> dict:
    """Both-way distances between contours and the sections of a reference mesh, mm.

    Both ways are sampled by arc length, every ``spacing`` mm: a figure over
    the contours is over their length, whatever pieces they come in.

    Only where the reference mesh has surface is scored. A contour sample is
    not scored (``unscored_over_holes`` counts them) when its nearest point
    on the reference section is the free end of an open section piece, or,
    given ``border``, when its nearest point on the reference mesh in 3D is
    on the mesh's border: such a sample spans a hole of the mesh (the
    bunny's open base), where there is nothing to compare with. Reference ->
    contour uses only the reference section pieces, which exist only where
    the mesh has faces. Planes within ``margin`` of ``z_range`` ends, or
    without any reference section, are not scored.

    Given ``scans`` (a ``cKDTree`` of the scanned points), the reference ->
    contour figures are also given over the reference samples that have a
    scanned point within ``support_radius`` mm (``ref_to_contour_supported_*``):
    where the reconstruction filled in surface the scanner never saw (inside
    the bunny's hollow base), no slicer of the scans can be expected to follow.

    ``per_contour_*``: contour -> reference at ``per_contour`` samples per
    contour whatever its length (the rule of earlier sessions, not judged:
    it weighs a 4 mm fragment as much as a 330 mm loop).

    Given ``shifted`` (the reference sections at every plane moved down and
    up by the scanner's noise, two lists like ``ref_sections``), the
    ``well_posed_*`` figures use only the reference samples whose position
    that shift moves by at most ``shift_tol`` mm (both ways: reference
    samples, and contour samples by their nearest reference sample). Where
    a face lies within a few degrees of the plane, a noise-sized error in
    height moves its section by more than the max target itself, and the
    mesh's own noise (single vertices poking through the plane as 0.5 mm
    islands) decides what the reference section is there.
    """
    c2r, c2r_pc, r2c, r2c_sup, missing, per_layer = [], [], [], [], [], []
    c2r_wp, r2c_wp = [], []
    unscored = scored = 0
    lows, highs = shifted if shifted is not None else ([None] * len(ref_sections),) * 2
    for layer, ref, low, high in zip(layers, ref_sections, lows, highs):
        z = float(layer.z)
        if not ref or (z_range is not None and not (z_range[0] + margin < z < z_range[1] - margin)):
            continue
        scored += 1
        contours = list(layer.contours)
        if not contours:
            missing.append(z)
            continue
        n_c2r, n_r2c = len(c2r), len(r2c)
        q_all = [arc_samples(Polyline(p, closed), spacing) for p, closed in ref]
        if shifted is not None:
            qq = np.vstack(q_all)
            posed = np.ones(len(qq), bool)
            for sec in (low, high):
                posed &= (polyline_distance(qq, sec)[0] <= shift_tol) if sec else False
            posed_tree = cKDTree(qq)
        for c in contours:
            for p, out in ((arc_samples(c, spacing), c2r), (c.sample(per_contour), c2r_pc)):
                d, foot, free = polyline_distance(p, ref)
                if border is not None:
                    free |= border(np.column_stack([p, np.full(len(p), z)]))
                out.append(d[~free])
                if out is c2r:
                    unscored += int(free.sum())
                    if shifted is not None:
                        c2r_wp.append(d[~free & posed[posed_tree.query(foot)[1]]])
        dense = [densify(c) for c in contours]
        start = 0
        for q in q_all:
            r2c.append(polyline_distance(q, dense)[0])
            if shifted is not None:
                r2c_wp.append(r2c[-1][posed[start:start + len(q)]])
                start += len(q)
            if scans is not None:
                gap, _ = scans.query(np.column_stack([q, np.full(len(q), z)]), distance_upper_bound=support_radius)
                r2c_sup.append(r2c[-1][np.isfinite(gap)])
        lc = np.concatenate(c2r[n_c2r:]) if len(c2r) > n_c2r else np.zeros(0)
        lr = np.concatenate(r2c[n_r2c:])
        per_layer.append({"z": z, "contours": len(contours), "open": sum(not c.closed for c in contours),
                          "contour_to_ref": dict(zip(("median", "p95", "max"), distance_stats(lc))),
                          "ref_to_contour": dict(zip(("median", "p95", "max"), distance_stats(lr))),
                          "contour_samples_over_0.2": int((lc > 0.2).sum()),
                          "ref_samples_over_0.2": int((lr > 0.2).sum())})

    def stats(parts):
        return distance_stats(np.concatenate(parts) if parts else np.zeros(0))

    cm, cp, cx = stats(c2r)
    rm, rp, rx = stats(r2c)
    sm, sp, sx = stats(r2c_sup)
    pm, pp, px = stats(c2r_pc)
    n_ref = int(sum(len(d) for d in r2c))
    wp = {}
    if shifted is not None:
        wp = dict(zip(("well_posed_median", "well_posed_p95", "well_posed_max"), stats(c2r_wp)))
        wp.update(zip(("well_posed_ref_to_contour_median", "well_posed_ref_to_contour_p95",
                       "well_posed_ref_to_contour_max"), stats(r2c_wp)))
        wp["ill_posed_ref_samples"] = n_ref - int(sum(len(d) for d in r2c_wp))
        wp["ill_posed_contour_samples"] = int(sum(len(d) for d in c2r)) - int(sum(len(d) for d in c2r_wp))
    return {**wp, "median": cm, "p95": cp, "max": cx,
            "ref_to_contour_median": rm, "ref_to_contour_p95": rp, "ref_to_contour_max": rx,
            "per_contour_median": pm, "per_contour_p95": pp, "per_contour_max": px,
            "ref_to_contour_supported_median": sm, "ref_to_contour_supported_p95": sp,
            "ref_to_contour_supported_max": sx,
            "unsupported_ref_samples": n_ref - int(sum(len(d) for d in r2c_sup)) if scans is not None else None,
            "ref_samples": n_ref, "contour_samples": int(sum(len(d) for d in c2r)),
            "missing_layers": len(missing), "missing_z": missing, "scored_layers": scored,
            "unscored_over_holes": unscored, "per_layer": per_layer}
