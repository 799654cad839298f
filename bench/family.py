"""Randomized benchmark family (issue 14): shapes nobody tuned the slicer to, exact section truth, the peer beside it.

Every case is drawn from ``--seed`` (case ``i`` from ``seed * 1000 + i``, so
one case can be rerun alone with ``--only i``). Even cases are CAD parts,
odd ones smooth shapes, each cycling through its kinds:

* **CAD-like parts** made with CadQuery: boxes with filleted vertical edges,
  chamfered tops, rectangular pockets and through holes; L-brackets with an
  inner fillet and a hole; plates with a filleted boss and a bore; filleted
  and chamfered cylinders; plates with 2-5 ribs (and a cross rib) with root
  fillets; turbine-disk-like parts (a hub disk with a bore and 8-18 curved
  blades, each a spline profile extruded or twisted along the axis). Largest
  size 30-300 mm (log-uniform), walls at least ``MIN_WALL_MM``. Half are
  upright (a random turn about z, possibly upside down: flat faces
  horizontal, as a shop would slice a bracket) with extra planes 0.1-2 mm
  from their horizontal faces; half in a random orientation. Clouds are
  sampled area-uniformly from a fine tessellation of the exact solid
  (tolerance ``TESS_TOL_MM``, so each point lies within that of the solid);
  70 % clean, 15 % with 0.1 mm and 15 % with 0.02-0.1 mm Gaussian noise
  along the normal. Truth: the OCCT section of the same solid
  (``BRepAlgoAPI_Section``), its edges sampled every ``TRUTH_SPACING_MM / 2``
  and chained into loops.
* **Smooth shapes**: ellipsoids and tori (:mod:`thicklayer.core.analytic`'s
  exact area-uniform samplers; truth in closed form or the OCCT section moved
  onto the exact curve), superquadrics and blobs (:mod:`implicit`: a
  superquadric's sampler is exactly area-uniform, a blob's (a smooth union of
  2-4 spheres) is on the surface but area-uniform only approximately; their
  truth has no OCCT solid nor closed form and is the marching-squares section
  of the implicit function with every vertex moved onto the exact curve).
  Random size and orientation; 30 % clean, 30 % 0.1 mm noise, 40 % 0.02-0.2
  mm. 35 % have an **open cut**: the points beyond a random plane are removed
  (a cap of 10-30 % of them), and the truth is trimmed to the kept side, so
  where the cut crosses a plane the true section is open pieces: an open
  contour there is the right answer and is not counted, contour samples whose
  nearest true point is a free end (across the cut) are not scored.
* **Real** (``--real``, on by default in the full run): the merged bunny scans
  without view directions against the reference mesh's sections on planes more
  than ``BUNNY_BASE_CLEARANCE_MM`` above its flat base (scored only where the
  mesh has surface), the rocker arm's mesh sampled clean and with 0.1 mm
  noise against its own sections (:func:`real_case`).

Densities: 20k-400k points (log-uniform; ``--quick``: 20k-60k), 40 planes
(``--quick``: 16) plus the near-face planes. Scoring:
:func:`common.score_against_reference`, both ways, by arc length every 0.1 mm;
planes within 1 mm of the part's z ends are not scored. Open contours count
only on planes whose truth is closed (:func:`score_case`); a true piece is
*missing* when more than 10 % of it lies over ``MISSING_MM`` from every
contour. The end of the report: the distribution over cases (all, CAD,
smooth, real), the worst case, a by-kind table, the cases where the slicer is
at least as good as the peer at p95 and at max (both ways) with the worst
ratios, and the issue's targets (``TARGETS``, :func:`category`) as a
pass/fail table counting the cases that meet each. A case the slicer refuses
(a ``ThickLayerError``) fails with infinite figures.

Neither the cases nor the peer (Open3D Screened Poisson, :mod:`peer_poisson`)
depend on the slicer's code: both are cached in ``bench/results/family-cases/``
and ``bench/results/family-peer/`` (the peer's contours, scored afresh each
run), keyed by ``FAMILY_VERSION``, seed, case and size, and reused.

    python bench/family.py --seed 1                       # 60 cases + the real ones, the peer beside each
    python bench/family.py --quick --cases 24 --no-peer   # small clouds, fewer planes
    python bench/family.py --quick --only 7,bunny         # some cases
    python bench/family.py --cached-peer                  # the peer only where it is cached
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import platform
import time

import numpy as np
from common import (
    RESULTS,
    MeshBorder,
    code_version,
    planes,
    score_against_reference,
    thicklayer_slice,
)
from implicit import Blob, Superquadric, implicit_section, trim_to_kept
from implicit import sample as sample_implicit
from scipy.spatial.transform import Rotation

from thicklayer.core.analytic import Ellipsoid, Torus, densify, polyline_distance
from thicklayer.errors import ThickLayerError

#: chord tolerance of the tessellation the CAD clouds are sampled from, mm
TESS_TOL_MM = 0.005
#: spacing of the truth polylines along the OCCT section edges, mm
TRUTH_SPACING_MM = 0.02
#: a true loop is missing when more than 10 % of it is farther than this from every contour, mm
MISSING_MM = 0.5
CAD_KINDS = ("box", "lbracket", "boss", "cylinder", "ribs", "turbine")
SMOOTH_KINDS = ("ellipsoid", "torus", "superquadric", "blob")
#: thinnest rib or blade, mm (a part thinner than that is sheet metal, not a thick-layer model)
MIN_WALL_MM = 1.5
#: bumped whenever the cases a seed draws change (the cached cases and peer layers carry it)
FAMILY_VERSION = 2
#: height above the bunny's flat base (its lowest reference vertex) below which no plane is put, mm
BUNNY_BASE_CLEARANCE_MM = 2.0
#: the issue's targets, mm: (p95, max) both ways
TARGETS = {"clean CAD": (0.05, 0.3), "clean smooth/real": (None, 0.5), "0.1 mm noise": (0.1, 0.5),
           "merged bunny": (0.2, 1.5)}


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
    elif kind == "ribs":
        W, t = L * rng.uniform(0.5, 0.9), L * rng.uniform(0.04, 0.1)
        n = int(rng.integers(2, 6))
        rt, rh = max(MIN_WALL_MM, rng.uniform(0.02, 0.06) * L), rng.uniform(0.1, 0.35) * L
        r = cq.Workplane("XY").box(L, W, t)
        ys = [(0.0, float(y)) for y in np.linspace(-0.4 * W, 0.4 * W, n)]
        r = r.union(cq.Workplane("XY").workplane(offset=t / 2).pushPoints(ys).rect(0.9 * L, rt).extrude(rh))
        cross = rng.random() < 0.5
        if cross:
            hc = rh * rng.uniform(0.5, 1.0)
            r = r.union(cq.Workplane("XY").workplane(offset=t / 2).rect(rt, 0.8 * W).extrude(hc))
        fr = rng.uniform(0.2, 0.8) * rt
        root = cq.selectors.BoxSelector((-L, -W, t / 2 - 1e-3), (L, W, t / 2 + 1e-3))
        r = _try(r, lambda q: q.edges("|X").edges(root).fillet(fr))
        desc = (f"plate {L:.0f}x{W:.0f}x{t:.1f} {n} ribs {rt:.1f}x{rh:.1f}{' +cross' if cross else ''}"
                f" root fillet {fr:.1f}")
    elif kind == "turbine":
        R = L / 2
        Rh, T = R * rng.uniform(0.45, 0.65), L * rng.uniform(0.08, 0.2)
        n, tb = int(rng.integers(8, 19)), max(MIN_WALL_MM, L * rng.uniform(0.015, 0.04))
        bend, Hb = rng.uniform(0.3, 0.9), T * rng.uniform(0.6, 1.0)
        twist = float(rng.uniform(5, 25)) if rng.random() < 0.5 else 0.0
        # a blade: a curved camber line (angle growing along the radius), thickness tapering to
        # 60 % at the tip; both sides splines, straight root and tip; extruded (or twisted) along z
        rr = np.linspace(0.9 * Rh, R, 7)
        th = bend * (rr - rr[0]) / (R - rr[0])
        c = np.column_stack([rr * np.cos(th), rr * np.sin(th)])
        tan = np.gradient(c, axis=0)
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        off = (tb / 2 * np.linspace(1.0, 0.6, len(rr)))[:, None] * np.column_stack([-tan[:, 1], tan[:, 0]])
        up, lo = c + off, c - off
        w = (cq.Workplane("XY").moveTo(*up[0]).spline([tuple(p) for p in up[1:]], includeCurrent=True)
             .lineTo(*lo[-1]).spline([tuple(p) for p in lo[::-1][1:]], includeCurrent=True).close())
        blade = (w.twistExtrude(Hb, twist) if twist else w.extrude(Hb)).val()
        r = cq.Workplane("XY").circle(Rh).extrude(T)
        for j in range(n):
            r = r.union(cq.Workplane("XY").add(blade.rotate((0, 0, 0), (0, 0, 1), 360.0 * j / n)))
        rb = Rh * rng.uniform(0.1, 0.3)
        r = r.cut(cq.Workplane("XY").circle(rb).extrude(T))
        desc = (f"turbine disk r {R:.1f} hub {Rh:.1f}x{T:.1f} {n} blades {tb:.1f} thick h {Hb:.1f}"
                f"{f' twist {twist:.0f} deg' if twist else ''} bore {2 * rb:.1f}")
    else:
        raise ValueError(kind)
    solid = r.val()
    return solid.translate(-solid.Center()), desc


def smooth_solid(kind: str, rng: np.random.Generator, size: float):
    """A smooth surface of the given kind, about ``size`` mm across, its OCCT solid if it has one, a description.

    Ellipsoids and tori have exact samplers (:mod:`thicklayer.core.analytic`)
    and an OCCT solid; superquadrics and blobs (:mod:`implicit`) have neither
    OCCT solid nor closed-form section: their truth is the marching-squares
    section of their implicit function with every vertex moved onto the
    exact curve (``None`` is returned for the solid).
    """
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
    if kind == "torus":
        R = size / 2 * rng.uniform(0.55, 0.75)
        r = R * rng.uniform(0.2, 0.6)
        return Torus(R, r, axis="z"), cq.Solid.makeTorus(R, r), f"torus R {R:.1f} r {r:.1f}"
    if kind == "superquadric":
        a = size / 2
        surf = Superquadric(a, a * rng.uniform(0.4, 1.0), a * rng.uniform(0.3, 1.0),
                            rng.uniform(2.5, 5.0), rng.uniform(2.5, 5.0))
        return surf, None, surf.describe()
    if kind == "blob":
        k = int(rng.integers(2, 5))
        radii = size / 2 * rng.uniform(0.25, 0.45, k)
        centres = [np.zeros(3)]
        for j in range(1, k):  # each sphere overlaps one placed before it
            d = rng.normal(size=3)
            m = int(rng.integers(j))
            centres.append(centres[m] + d / np.linalg.norm(d) * (radii[j] + radii[m]) * rng.uniform(0.4, 0.75))
        centres = np.array(centres)
        centres -= centres.mean(axis=0)
        surf = Blob(centres, radii, blend=float(radii.min() * rng.uniform(0.1, 0.3)))
        return surf, None, surf.describe()
    raise ValueError(kind)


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
        # not exactly in arc length (ellipses, B-splines); dense on straight edges
        # too: common.polyline_distance tries the segments next to the nearest vertices
        ad = BRepAdaptor_Curve(e.wrapped)
        m = max(2, int(math.ceil(2 * e.Length() / TRUTH_SPACING_MM)) + 1)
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


def case_kind(i: int) -> tuple[bool, str]:
    """(CAD?, kind) of case ``i``: CAD and smooth alternate, each cycling through its kinds."""
    return (True, CAD_KINDS[(i // 2) % len(CAD_KINDS)]) if i % 2 == 0 else \
        (False, SMOOTH_KINDS[(i // 2) % len(SMOOTH_KINDS)])


def draw_noise(rng: np.random.Generator, cad: bool) -> float:
    """Gaussian noise std, mm: CAD 70 % clean, 15 % 0.1, 15 % 0.02-0.1; smooth 30 % clean, 30 % 0.1, 40 % 0.02-0.2."""
    u = rng.random()
    if cad:
        return 0.0 if u < 0.7 else 0.1 if u < 0.85 else float(rng.uniform(0.02, 0.1))
    return 0.0 if u < 0.3 else 0.1 if u < 0.6 else float(rng.uniform(0.02, 0.2))


def make_case(seed: int, i: int, quick: bool) -> dict:
    """Case ``i`` of the family of ``seed``: points, planes, truth per plane and a description."""
    rng = np.random.default_rng(seed * 1000 + i)
    size = float(np.exp(rng.uniform(np.log(30.0), np.log(300.0))))
    n = int(np.exp(rng.uniform(np.log(20_000), np.log(60_000 if quick else 400_000))))
    n_planes = 16 if quick else 40
    cad, kind = case_kind(i)
    noise = draw_noise(rng, cad)
    extra, cut = [], None
    if cad:
        part, desc = cad_part(kind, rng, size)
        upright = rng.random() < 0.5
        if upright:
            rot = Rotation.from_euler("z", rng.uniform(0, 360), degrees=True).as_matrix()
            if rng.random() < 0.3:
                rot = rot @ np.diag([1.0, -1.0, -1.0])
        else:
            rot = Rotation.random(random_state=rng).as_matrix()
        solid = transformed(part, rot)
        pts = sample_solid(solid, n, noise, rng)
        if upright:
            for zf in horizontal_faces(solid):
                for side in (-1, 1):
                    if rng.random() < 0.5:
                        extra.append(zf + side * rng.uniform(0.1, 2.0))
        orient = "upright" if upright else "tilted"
        bb = solid.BoundingBox()
        zlo, zhi = bb.zmin, bb.zmax
    else:
        surf, body, desc = smooth_solid(kind, rng, size)
        rot = Rotation.random(random_state=rng).as_matrix()
        solid = None if body is None else transformed(body, rot)
        seed_pts = int(rng.integers(2 ** 31))
        if body is None:
            clean = sample_implicit(surf, n, 0.0, np.random.default_rng(seed_pts))
            pts = sample_implicit(surf, n, noise, np.random.default_rng(seed_pts))
        else:
            clean = surf.sample(n, noise=0.0, seed=seed_pts)
            pts = surf.sample(n, noise=noise, seed=seed_pts)
        zc = (clean @ rot.T)[:, 2]
        zlo, zhi = float(zc.min()), float(zc.max())
        if rng.random() < 0.35:  # an open cut: a cap of 10-30 % of the points removed
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            t = float(np.quantile(clean @ d, 1 - rng.uniform(0.1, 0.3)))
            cut = (d, t)
            pts = pts[clean @ d <= t]
            desc += " cut"
        pts = pts @ rot.T
        orient = "tilted"
    h = (zhi - zlo) / n_planes
    z = zlo + (np.arange(n_planes) + rng.uniform(0.2, 0.8)) * h
    z = np.sort(np.concatenate([z, [e for e in extra if zlo + 1.0 < e < zhi - 1.0]]))
    truth = []
    for zz in z:
        if cad:
            loops = section_truth(solid, zz)
        elif solid is not None:
            loops = section_truth(solid, zz, surf, rot)
        else:
            loops = implicit_section(surf, rot, zz, TRUTH_SPACING_MM)
        if cut is not None:
            def kept(q, zz=zz):
                return (np.column_stack([q, np.full(len(q), zz)]) @ rot) @ cut[0] <= cut[1]
            loops = trim_to_kept(loops, kept)
        truth.append(loops)
    return {"index": i, "kind": kind, "cad": cad, "real": False, "desc": desc, "orient": orient, "points": pts,
            "n": len(pts), "noise": noise, "size": size, "cut": cut is not None, "z": z, "truth": truth,
            "z_range": (zlo, zhi), "mesh": None}


def real_case(name: str, quick: bool) -> dict:
    """The real cases: the merged bunny scans without view directions, and the rocker arm (clean, 0.1 mm noise).

    Bunny: the ten scans merged by ``bun.conf`` (362,272 points), given to
    the slicer as a bare array (no views, as from a merged PLY); truth: the
    sections of ``stanford-bunny.obj`` (the reference reconstruction, open at
    the base, so scored only where it has surface: :class:`common.MeshBorder`)
    on planes from ``BUNNY_BASE_CLEARANCE_MM`` above its flat base to the top.
    Rocker arm: ``rocker.load_rocker`` (150 mm, watertight), 100,000 (quick
    40,000) area-uniform points, truth its own sections.
    """
    from common import bunny_reference, load_bunny, mesh_sections
    from rocker import load_rocker, sample_mesh

    n_planes = 16 if quick else 40
    if name == "bunny":
        cloud, _ = load_bunny()
        v, f = bunny_reference(cloud)
        pts = np.asarray(cloud.points, float)
        zbase = float(v[:, 2].min())
        zlo, zhi = zbase + BUNNY_BASE_CLEARANCE_MM, min(float(v[:, 2].max()), float(pts[:, 2].max()))
        z = planes(zlo, zhi, 16 if quick else 50)
        return {"index": "bunny", "kind": "bunny", "cad": False, "real": True, "orient": "up +y",
                "desc": f"bunny scans merged, no views, planes > {BUNNY_BASE_CLEARANCE_MM:g} mm above base",
                "points": pts, "n": len(pts), "noise": None, "size": float(np.ptp(pts, axis=0).max()),
                "cut": False, "z": z, "truth": mesh_sections(v, f, z), "z_range": (zbase, zhi), "mesh": (v, f)}
    noise = 0.1 if name == "rocker-noisy" else 0.0
    v, f = load_rocker()
    pts = sample_mesh(v, f, 40_000 if quick else 100_000, noise)
    zlo, zhi = float(v[:, 2].min()), float(v[:, 2].max())
    z = planes(zlo, zhi, n_planes)
    return {"index": name, "kind": "rocker", "cad": False, "real": True, "orient": "bore along z",
            "desc": f"rocker arm 150 mm (scanned mesh){' 0.1 noise' if noise else ''}", "points": pts,
            "n": len(pts), "noise": noise, "size": 150.0, "cut": False, "z": z, "truth": mesh_sections(v, f, z),
            "z_range": (zlo, zhi), "mesh": None}


REAL_CASES = ("bunny", "rocker", "rocker-noisy")


# -- scoring ---------------------------------------------------------------------
def score_case(layers, case: dict, border=None) -> dict:
    """Both-way figures (:func:`common.score_against_reference`), open contours, missing loops.

    Open contours are counted on the scored planes whose every true piece is
    a closed loop: where a cut (or a hole of a reference mesh) leaves the
    truth open, an open contour is the right answer. A true piece (closed or
    open) is missing when over 10 % of it lies farther than ``MISSING_MM``
    from every contour.
    """
    zlo, zhi = case["z_range"]
    s = score_against_reference(layers, case["truth"], z_range=(zlo, zhi), border=border)
    missing_loops = open_ = 0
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
        if all(closed for _, closed in truth):
            open_ += sum(not c.closed for c in layer.contours)
    keys = ("median", "p95", "max", "ref_to_contour_median", "ref_to_contour_p95", "ref_to_contour_max",
            "missing_layers", "scored_layers", "unscored_over_holes")
    out = {k: s[k] for k in keys}
    out.update(open_contours=int(open_), missing_loops=int(missing_loops))
    worst = max(s["per_layer"], key=lambda r: max(r["contour_to_ref"]["max"], r["ref_to_contour"]["max"]),
                default=None)
    out["worst_plane"] = worst
    return out


def refused(message: str, seconds: float) -> dict:
    """The figures of a case the method refused or failed on: every distance infinite."""
    inf = float("inf")
    return {"median": inf, "p95": inf, "max": inf, "ref_to_contour_median": inf, "ref_to_contour_p95": inf,
            "ref_to_contour_max": inf, "missing_layers": 0, "scored_layers": 0, "unscored_over_holes": 0,
            "open_contours": 0, "missing_loops": 0, "worst_plane": None, "seconds": seconds,
            "error": message.splitlines()[0][:300] if message else "failed"}


def _fin(v) -> float:
    return float(v) if v is not None and np.isfinite(v) else np.inf


def category(e: dict) -> str:
    """Which of the issue's targets a case is judged on."""
    if e["kind"] == "bunny":
        return "merged bunny"
    if e["noise"] == 0:
        return "clean CAD" if e["cad"] else "clean smooth/real"
    return "0.1 mm noise" if e["noise"] <= 0.1 + 1e-9 else "noise over 0.1 mm"


def meets_target(s: dict, cat: str) -> bool | None:
    """The case's figures ``s`` against its category's target (None: the category has none)."""
    if cat not in TARGETS:
        return None
    p95, mx = TARGETS[cat]
    ok = _fin(s["max"]) <= mx and _fin(s["ref_to_contour_max"]) <= mx and s["missing_layers"] == 0
    if p95 is not None:
        ok &= _fin(s["p95"]) <= p95 and _fin(s["ref_to_contour_p95"]) <= p95
    if cat == "clean CAD":
        ok &= s["open_contours"] == 0 and s["missing_loops"] == 0
    return bool(ok)


def peer_ratios(tl: dict, pe: dict) -> tuple[float, float]:
    """thicklayer / peer at p95 and at max, the worse of the two ways each (<= 1: at least as good)."""
    def r(k):
        a, b = _fin(tl[k]), _fin(pe[k])
        return a / b if b > 0 else (1.0 if a == b else np.inf)
    return max(r("p95"), r("ref_to_contour_p95")), max(r("max"), r("ref_to_contour_max"))


def _f(v: float, w: int = 7) -> str:
    return f"{v:{w}.3f}" if v is not None and np.isfinite(v) else f"{'-':>{w}}"


def _half(s: dict | None) -> str:
    if s is None:
        return f"{'':>48}"
    return (f"{_f(s['p95'])}{_f(s['max'])}{_f(s['ref_to_contour_p95'])}{_f(s['ref_to_contour_max'])}"
            f"{s['open_contours']:>5}{s['missing_loops'] + s['missing_layers']:>5}{s['seconds']:>6.1f}")


HEAD = (f"{'#':>6} {'case':<50}{'points':>7}{'noise':>7} |{'thicklayer: c→t p95':>20}{'max':>7}{'t→c p95':>8}"
        f"{'max':>7}{'open':>5}{'miss':>5}{'s':>6} |{'peer: c→t p95':>14}{'max':>7}{'t→c p95':>8}{'max':>7}"
        f"{'open':>5}{'miss':>5}{'s':>6} |{'×p95':>6}{'×max':>6}  target")


def row(e: dict) -> str:
    d = f"{e['desc']} ({e['orient']})"[:49]
    tl, pe = e.get("thicklayer"), e.get("poisson")
    rp = rm = ""
    if tl and pe:
        a, b = peer_ratios(tl, pe)
        rp, rm = (f"{x:6.2f}" if np.isfinite(x) else f"{'inf':>6}" for x in (a, b))
    ok = e.get("meets_target")
    tag = e["category"] + (": PASS" if ok else ": FAIL" if ok is not None else "")
    for who, s in (("thicklayer", tl), ("peer", pe)):
        if s and s.get("error"):
            tag += f"; {who} refused: {s['error'][:80]}"
    noise = "-" if e["noise"] is None else f"{e['noise']:.3f}"
    return (f"{e['index']!s:>6} {d:<50}{e['n']:>7}{noise:>7} |{_half(tl)}{'':>6} |{_half(pe)}{'':>1} |"
            f"{rp:>6}{rm:>6}  {tag}")


def distribution(entries: list[dict], method: str, label: str) -> list[str]:
    got = [e[method] for e in entries if method in e]
    if not got:
        return []
    out = [f"{label} ({len(got)} cases) {method}: over cases, median / p95 / max of"]
    for key in ("p95", "max", "ref_to_contour_p95", "ref_to_contour_max"):
        v = np.array([_fin(g[key]) for g in got], float)
        q = np.quantile(v, [0.5, 0.95]) if np.isfinite(v).all() else [np.median(v), np.inf]
        name = key.replace("ref_to_contour_", "t→c ")
        name = name if name.startswith("t→c") else "c→t " + name
        out.append(f"    {name:<12} {q[0]:8.3f} {q[1]:8.3f} {v.max():8.3f}")
    out.append(f"    open contours {sum(g['open_contours'] for g in got)}, missing loops "
               f"{sum(g['missing_loops'] for g in got)}, missing planes {sum(g['missing_layers'] for g in got)}, "
               f"cases with an open contour {sum(g['open_contours'] > 0 for g in got)}")
    return out


def by_kind(cases: list[dict]) -> list[str]:
    """Per kind of shape: cases, the larger of the two ways' max (median and worst over cases), targets met."""
    lines = [f"{'kind':<14}{'cases':>6}{'tl max med':>11}{'worst':>9}{'peer max med':>13}{'worst':>9}"
             f"{'target met':>11}{'>= peer':>8}"]
    for kind in dict.fromkeys(e["kind"] for e in cases):
        sel = [e for e in cases if e["kind"] == kind]
        mx = [max(_fin(e["thicklayer"]["max"]), _fin(e["thicklayer"]["ref_to_contour_max"])) for e in sel]
        pm = [max(_fin(e["poisson"]["max"]), _fin(e["poisson"]["ref_to_contour_max"])) for e in sel if "poisson" in e]
        judged = [e["meets_target"] for e in sel if e["meets_target"] is not None]
        vs = [max(peer_ratios(e["thicklayer"], e["poisson"])) <= 1 for e in sel if "poisson" in e]
        lines.append(f"{kind:<14}{len(sel):>6}{np.median(mx):>11.3f}{max(mx):>9.3f}"
                     + (f"{np.median(pm):>13.3f}{max(pm):>9.3f}" if pm else f"{'-':>13}{'-':>9}")
                     + f"{f'{sum(judged)}/{len(judged)}' if judged else '-':>11}"
                     + f"{f'{sum(vs)}/{len(vs)}' if vs else '-':>8}")
    return lines


def peer_summary(cases: list[dict]) -> list[str]:
    """Cases where thicklayer is at least as good as the peer at p95 and at max (both ways), the worst ratios."""
    both = [e for e in cases if "thicklayer" in e and "poisson" in e]
    if not both:
        return []
    rat = [(peer_ratios(e["thicklayer"], e["poisson"]), e) for e in both]
    p_ok = sum(r[0] <= 1 for r, _ in rat)
    m_ok = sum(r[1] <= 1 for r, _ in rat)
    all_ok = sum(r[0] <= 1 and r[1] <= 1 for r, _ in rat)
    wp = max(rat, key=lambda x: x[0][0])
    wm = max(rat, key=lambda x: x[0][1])
    return [f"thicklayer at least as good as the peer (both ways): at p95 {p_ok}/{len(both)} cases, at max "
            f"{m_ok}/{len(both)}, at both {all_ok}/{len(both)}; worst ratio thicklayer / peer: p95 "
            f"{wp[0][0]:.2f} (#{wp[1]['index']}), max {wm[0][1]:.2f} (#{wm[1]['index']})"]


def target_table(cases: list[dict]) -> list[str]:
    """The issue's targets, pass/fail: cases that meet each, for both methods."""
    desc = {"clean CAD": "p95 <= 0.05, max <= 0.3 both ways, no open contour, no missing loop",
            "clean smooth/real": "max <= 0.5 both ways",
            "0.1 mm noise": "noise 0.02-0.1 mm: p95 <= 0.1, max <= 0.5 both ways",
            "merged bunny": "p95 <= 0.2, max <= 1.5 both ways, planes > 2 mm above the base",
            "noise over 0.1 mm": "no absolute target (the peer comparison only)"}
    lines = [f"{'target':<20}{'what':<70}{'cases':>6}{'thicklayer':>11}{'peer':>6}  verdict  failing (thicklayer)"
             "   (peer: cases met / cases with the peer)"]
    for cat, what in desc.items():
        sel = [e for e in cases if e["category"] == cat and "thicklayer" in e]
        if not sel:
            continue
        tl = [meets_target(e["thicklayer"], cat) for e in sel]
        pe = [meets_target(e["poisson"], cat) for e in sel if "poisson" in e]
        if tl[0] is None:
            lines.append(f"{cat:<20}{what:<70}{len(sel):>6}{'-':>11}{'-':>6}  -")
            continue
        fail = [str(e["index"]) for e, ok in zip(sel, tl) if not ok]
        lines.append(f"{cat:<20}{what:<70}{len(sel):>6}{sum(tl):>11}{f'{sum(pe)}/{len(pe)}' if pe else '-':>6}  "
                     f"{'PASS' if not fail else 'FAIL'}     {' '.join(fail[:20])}{' ...' if len(fail) > 20 else ''}")
    both = [e for e in cases if "thicklayer" in e and "poisson" in e]
    if both:
        ok = [e for e in both if max(peer_ratios(e["thicklayer"], e["poisson"])) <= 1]
        fail = [str(e["index"]) for e in both if e not in ok]
        lines.append(f"{'vs the peer':<20}{'at least as good as the peer at p95 and max, both ways':<70}"
                     f"{len(both):>6}{len(ok):>11}{'-':>6}  {'PASS' if not fail else 'FAIL'}     "
                     f"{' '.join(fail[:20])}{' ...' if len(fail) > 20 else ''}")
    return lines


def summary_lines(cases: list[dict]) -> list[str]:
    """The end of the report: distributions, worst case, peer comparison, by kind, the targets table."""
    lines = []
    for label, sel in (("all", cases), ("CAD", [e for e in cases if e["cad"]]),
                       ("smooth", [e for e in cases if not e["cad"] and not e["real"]]),
                       ("real", [e for e in cases if e["real"]])):
        for method in ("thicklayer", "poisson"):
            lines += distribution(sel, method, label)
    if cases:
        w = max(cases, key=lambda e: max(_fin(e["thicklayer"]["max"]), _fin(e["thicklayer"]["ref_to_contour_max"])))
        wp = w["thicklayer"]["worst_plane"]
        lines.append(f"worst case (thicklayer): #{w['index']} {w['desc']} ({w['orient']}), max c→t "
                     f"{w['thicklayer']['max']:.3f} t→c {w['thicklayer']['ref_to_contour_max']:.3f} mm"
                     + (f"; worst plane z {wp['z']:.3f}: {wp['contours']} contours ({wp['open']} open)" if wp else ""))
    lines += peer_summary(cases)
    lines += ["", "by kind (max: the larger of c→t and t→c, mm):"] + by_kind(cases)
    lines += ["", "targets (every case of the category must meet it):"] + target_table(cases)
    return lines


# -- running -----------------------------------------------------------------------
def _cached(path, make):
    """``make()``, pickled to ``path`` the first time and read back afterwards."""
    if path.exists():
        return pickle.loads(path.read_bytes())
    obj = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(obj))
    tmp.replace(path)
    return obj


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cases", type=int, default=60)
    ap.add_argument("--only", type=str, default=None,
                    help="comma-separated case indices (and real case names: bunny, rocker, rocker-noisy)")
    ap.add_argument("--quick", action="store_true", help="20k-60k points, 16 planes (+ near-face planes)")
    ap.add_argument("--real", action=argparse.BooleanOptionalAction, default=None,
                    help="include the real cases (bunny scans, rocker arm); default: on, off with --quick")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--cached-peer", action="store_true",
                    help="the peer only where its contours are cached already (no new Poisson runs)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--report", nargs="+", metavar="JSON", default=None,
                    help="print the summary of saved results (later files' cases replace earlier ones'), run nothing")
    args = ap.parse_args(argv)
    if args.report:
        merged = {}
        for path in args.report:
            for e in json.loads(open(path).read())["cases"]:
                merged[str(e["index"])] = e
        print("\n".join(row(e) for e in merged.values()))
        print("\n".join(summary_lines(list(merged.values()))))
        return {"cases": list(merged.values())}
    size = "quick" if args.quick else "full"
    real = (not args.quick) if args.real is None else args.real
    out_path = args.out or str(RESULTS / f"family-{size}-seed{args.seed}.json")
    if args.only:
        ids = [int(x) if x.strip().isdigit() else x.strip() for x in args.only.split(",") if x.strip()]
    else:
        ids = list(range(args.cases)) + (list(REAL_CASES) if real else [])
    out = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.platform(),
           "code": code_version(), "seed": args.seed, "size": size, "family_version": FAMILY_VERSION, "cases": []}
    print("c→t: contour -> truth, t→c: truth -> contour, mm (p95 and max over arc-length samples every 0.1 mm); "
          "open: open contours on planes whose truth is closed; miss: true pieces over "
          f"{MISSING_MM} mm from every contour over 10 % of their length, and scored planes without contour; "
          "×p95, ×max: thicklayer / peer, the worse way (<= 1: at least as good)")
    print(HEAD, flush=True)
    t_run = time.perf_counter()
    for i in ids:
        if isinstance(i, int):
            tag = f"v{FAMILY_VERSION}-{args.seed}-{i}-{size}"
            case = _cached(RESULTS / "family-cases" / f"{tag}.pkl", lambda: make_case(args.seed, i, args.quick))
        else:
            if i not in REAL_CASES:
                ap.error(f"--only: unknown case {i!r} (indices, or {', '.join(REAL_CASES)})")
            tag = f"real-{i}-{size}"
            case = _cached(RESULTS / "family-cases" / f"{tag}.pkl", lambda: real_case(i, args.quick))
        border = MeshBorder(*case["mesh"]) if case.get("mesh") is not None else None
        e = {k: case[k] for k in ("index", "kind", "cad", "real", "desc", "orient", "n", "noise", "size", "cut")}
        e["planes"] = len(case["z"])
        e["category"] = category(e)
        t0 = time.perf_counter()
        try:
            layers, sec, _ = thicklayer_slice(case["points"], case["z"])
            e["thicklayer"] = {**score_case(layers, case, border), "seconds": sec}
        except ThickLayerError as exc:  # a refusal is a failed case, not the end of the run
            e["thicklayer"] = refused(str(exc), time.perf_counter() - t0)
        e["meets_target"] = meets_target(e["thicklayer"], e["category"])
        if not args.no_peer:
            def run_peer():
                from peer_poisson import poisson_slice

                players, t, _ = poisson_slice(case["points"], case["z"])
                return {"layers": players, "seconds": t["total"]}
            path = RESULTS / "family-peer" / f"{tag}.pkl"
            peer = _cached(path, run_peer) if path.exists() or not args.cached_peer else None
            if peer is not None:
                e["poisson"] = {**score_case(peer["layers"], case, border), "seconds": peer["seconds"]}
                e["peer_meets_target"] = meets_target(e["poisson"], e["category"])
        print(row(e), flush=True)
        out["cases"].append(e)
    cases = out["cases"]
    lines = summary_lines(cases)
    lines.append(f"{len(cases)} cases in {time.perf_counter() - t_run:.0f} s")
    print("\n".join(lines))
    out["summary"] = lines
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(out_path, "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    print(f"written to {out_path}")
    return out


if __name__ == "__main__":
    main()
