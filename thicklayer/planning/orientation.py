"""The build direction chosen for a part (``--axis auto``): the candidate that needs the fewest slabs.

>>> ranking = rank_axes(cloud.points, tolerance=0.5, sides="slanted")        # doctest: +SKIP
>>> best = ranking[0]; best.direction, best.slabs, best.label                # doctest: +SKIP

Estimate
--------
The surface is read once, from a quadric surfel per point of a subsample
(:func:`thicklayer.core.surfels.fit_surfels`: normal ``n`` and second
fundamental form). For a candidate direction ``d`` each point gets the
thickest slab that keeps it within the tolerance ``t``:

* ruled sides (``"slanted"``, and ``"curved"``, which is never worse): the
  side between two planes ``h`` apart is a chord of the surface's profile in
  the plane of ``d`` and ``n``, of length ``h / sin(theta)`` (``theta`` the
  angle of ``n`` from ``d``), which leaves ``kappa L^2 / 8``: ``h = sin(theta)
  sqrt(8 t / kappa)``, ``kappa`` the normal curvature along the profile; a
  surface within the slicer's near-horizontal limit (``SliceParams.max_normal_z``,
  5.7 degrees) gets none: no section follows it;
* vertical sides: the staircase leaves ``h |cos(theta)| / 2``: ``h = 2 t / |cos(theta)|``.

Slabs are then laid from the bottom, each the thickest (``min_thickness`` to
``max_thickness``, on a ``step`` grid) whose points' ``quantile``-th (1st)
percentile of allowed thickness still allows it, as the planner does with
measured deviations (:mod:`thicklayer.planning.adaptive`). Points that need
less than the thinnest slab are *flat*: a face nearly parallel to the planes
(or a sharp fold). As the planner's floor, they are not chased with thin
slabs; a direction's share of them is reported and breaks ties between equal
counts: flat faces parallel to the planes count against it (except within ``min_thickness`` of the
part's two ends, which lie on its end planes).

Without a tolerance the figure is the estimated ``quantile`` (99th
percentile) deviation of equal slabs of the given thickness (``layer_height``,
or the height along ``d`` over ``layers``), the same per-point model read the
other way; flat points count as half a slab.

Candidates
----------
x, y, z and their negatives, the cloud's principal axes and theirs, and a
spread of others (the 26 directions to the faces, edges and corners of a
cube, and a Fibonacci sphere of ``spread`` directions); and the normals of
the surface's big flat faces (the mean normal of its flat surfels near each
of those), since a face parallel to the planes costs nothing only where it
lies exactly on one. Ones closer than ``MERGE_DEG`` are merged. The best
``REFINE`` are then turned by a few degrees at a time while that improves
their figures (a pattern search down to half a degree), which finds a
face's exact direction when the candidates only come near it. Pure numpy/scipy (no CAD kernel); the estimate ranks
directions, the build then measures the part it makes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

#: Points the surface is read at (a fixed random subsample of larger clouds).
MAX_POINTS = 6000
#: Neighbours per surfel.
NEIGHBOURS = 20
#: Directions closer than this (degrees) are one candidate.
MERGE_DEG = 0.5
#: Fibonacci-sphere directions added to the named ones.
SPREAD = 48
#: Allowed thickness (mm) of a point that any slab keeps within the tolerance (a plane along the direction).
UNLIMITED = 1e6
#: Share of a direction's points that may need a thinner slab than it gets (the planner's p99).
QUANTILE = 1.0


@dataclass
class AxisScore:
    """One candidate build direction and its figures.

    Attributes
    ----------
    direction : (3,) float64
        Unit vector in the cloud's frame (what becomes +z).
    label : str
        ``+z``, ``-y``, ``principal 1``, ... or ``other``.
    slabs : int
        Estimated slab count at the tolerance (or the count of equal slabs asked for).
    deviation : float, mm
        Estimated 99th-percentile deviation of equal slabs (no tolerance), else the tolerance.
    flat_share : float
        Share of the points on faces nearly parallel to the planes (not at the part's ends).
    height : float, mm
        The part's height along the direction.
    """

    direction: np.ndarray
    label: str
    slabs: int
    deviation: float
    flat_share: float
    height: float
    key: tuple = field(default=(), repr=False)

    @property
    def axis_text(self) -> str:
        """The direction as ``--axis`` takes it: ``x``, ``-y`` or three numbers."""
        for k, name in enumerate("xyz"):
            for sign in (1, -1):
                e = np.zeros(3)
                e[k] = sign
                if np.allclose(self.direction, e, atol=1e-12):
                    return name if sign > 0 else f"-{name}"
        return ",".join(f"{v:.6g}" for v in self.direction)

    def line(self, tolerance: float | None) -> str:
        what = (f"{self.slabs} slabs at {tolerance:g} mm" if tolerance is not None else
                f"p99 {self.deviation:.3g} mm with {self.slabs} slabs")
        return (f"{self.label} ({', '.join(f'{v:.3f}' for v in self.direction)}): {what}, height {self.height:.4g} mm, "
                f"{100 * self.flat_share:.1f} % of the surface flat across the planes")

    def to_dict(self) -> dict:
        return {"direction": [float(v) for v in self.direction], "axis": self.axis_text, "label": self.label,
                "slabs": self.slabs, "deviation_mm": self.deviation, "flat_share": self.flat_share,
                "height_mm": self.height}


@dataclass
class Surface:
    """What the estimate needs of the surface: points, unit normals, and the quadrics' A / |b| (curvature)."""

    points: np.ndarray
    normals: np.ndarray
    shape: np.ndarray  # (n, 3, 3) 1/mm: normal curvature along a unit tangent t is t' shape t


def read_surface(points, max_points: int = MAX_POINTS, seed: int = 0) -> Surface:
    """Fit surfels at a subsample of ``points`` (neighbours from all of them)."""
    from ..core.surfels import fit_surfels

    pts = np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < NEIGHBOURS + 1 or not np.isfinite(pts).all():
        raise InputError(f"points must be an (n, 3) array of at least {NEIGHBOURS + 1} finite points (mm)")
    centres = np.arange(len(pts)) if len(pts) <= max_points else \
        np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))
    s = fit_surfels(pts, k=NEIGHBOURS, centres=centres, workers=1)
    nb = np.linalg.norm(s.b, axis=1)
    ok = np.isfinite(nb) & (nb > 1e-12)
    return Surface(np.asarray(s.points, float)[ok], s.b[ok] / nb[ok, None], s.A[ok] / nb[ok, None, None])


def candidate_directions(points, spread: int = SPREAD, surface: Surface | None = None) -> list[tuple[np.ndarray, str]]:
    """Unit directions with their labels: x, y, z, the normals of the surface's flat faces, the
    principal axes (each with its negative), then a spread of others."""
    pts = np.asarray(points, float)
    w, v = np.linalg.eigh(np.cov((pts - pts.mean(axis=0)).T))
    out: list[tuple[np.ndarray, str]] = []
    for k, name in enumerate("xyz"):  # first: a direction within MERGE_DEG of one is that one
        e = np.zeros(3)
        e[k] = 1.0
        out += [(e, f"+{name}"), (-e, f"-{name}")]
    principal = []
    for k in range(3):
        axis = v[:, 2 - k]  # the longest first
        axis = axis * (1 if axis[np.argmax(np.abs(axis))] > 0 else -1)
        principal += [(axis, f"principal {k + 1}"), (-axis, f"-principal {k + 1}")]
    cube = [np.array(c, float) for c in np.ndindex(3, 3, 3) if c != (1, 1, 1)]
    others = [((c - 1) / np.linalg.norm(c - 1), "other") for c in cube]
    i = np.arange(spread) + 0.5
    phi, z = math.pi * (3 - math.sqrt(5)) * i, 1 - 2 * i / spread
    r = np.sqrt(1 - z * z)
    others += [(np.array([r[j] * math.cos(phi[j]), r[j] * math.sin(phi[j]), z[j]]), "other") for j in range(spread)]
    if surface is not None:  # a flat face across the planes costs slabs unless it lies on one: its exact normal
        out += flat_face_normals(surface, [d for d, _ in out + principal + others])
    out += principal + others
    kept: list[tuple[np.ndarray, str]] = []
    cos_merge = math.cos(math.radians(MERGE_DEG))
    for d, label in out:  # the named ones first: a spread direction next to one is dropped
        if all(float(d @ k) < cos_merge for k, _ in kept):
            kept.append((d / np.linalg.norm(d), label))
    return kept


#: A flat face: surfels whose curvature (1/mm) is below this, and (share of them) big enough to try its normal.
FLAT_CURVATURE, FACE_SHARE, FACE_DEG = 1e-3, 0.02, 12.0


def flat_face_normals(surface: Surface, seeds: list[np.ndarray]) -> list[tuple[np.ndarray, str]]:
    """The mean normal of the flat surfels within ``FACE_DEG`` of each seed direction (either sign), refined
    once, where they are at least ``FACE_SHARE`` of the points: the normals of the part's big flat faces."""
    curv = np.abs(np.linalg.eigvalsh(surface.shape)).max(axis=1)
    n = surface.normals[curv < FLAT_CURVATURE]
    if len(n) < FACE_SHARE * len(surface.normals):
        return []
    cos_face = math.cos(math.radians(FACE_DEG))
    out: list[tuple[np.ndarray, str]] = []
    for d in seeds:
        m = d
        for _ in range(2):
            c = n @ m
            near = np.abs(c) > cos_face
            if near.sum() < FACE_SHARE * len(surface.normals):
                break
            m = (n[near] * np.sign(c[near])[:, None]).sum(axis=0)
            m = m / np.linalg.norm(m)
        else:
            if float(m @ d) < 0:
                m = -m
            out += [(m, "flat face"), (-m, "-flat face")]
    return out


def _max_normal_z() -> float:
    """The slicer's near-horizontal limit (``SliceParams.max_normal_z``): steeper normals do not vote."""
    from ..core.slicer import SliceParams

    return float(SliceParams().max_normal_z)


def allowed_thickness(surface: Surface, d: np.ndarray, tolerance: float, sides: str) -> np.ndarray:
    """(n,) mm: the thickest slab along ``d`` that keeps each point within ``tolerance`` (``UNLIMITED``: any)."""
    n = surface.normals
    c = n @ d
    if sides == "vertical":
        with np.errstate(divide="ignore"):
            return 2 * tolerance / np.abs(c)
    t = d[None, :] - c[:, None] * n
    s2 = np.einsum("ij,ij->i", t, t)  # sin^2 theta
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.abs(np.einsum("ij,ijk,ik->i", t, surface.shape, t)) / s2
        h = np.sqrt(s2) * np.sqrt(8 * tolerance / kappa)
    # across the planes within the slicer's near-horizontal limit: its surfels cast no votes and no
    # section follows the face, however flat (a slight tilt does not make it one the planes can follow)
    h[np.abs(c) > _max_normal_z()] = 0.0
    return np.minimum(np.where(np.isnan(h), np.inf, h), UNLIMITED)


def _deviation(surface: Surface, d: np.ndarray, h: float, sides: str) -> np.ndarray:
    """(n,) mm: each point's estimated deviation with equal slabs ``h`` thick (capped at half a slab)."""
    n = surface.normals
    c = n @ d
    if sides == "vertical":
        return 0.5 * h * np.abs(c)
    t = d[None, :] - c[:, None] * n
    s2 = np.einsum("ij,ij->i", t, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.abs(np.einsum("ij,ijk,ik->i", t, surface.shape, t)) / s2
        e = kappa * h * h / (8 * s2)
    return np.minimum(np.nan_to_num(e, nan=0.5 * h, posinf=0.5 * h), 0.5 * h)


def _lay_slabs(z: np.ndarray, allowed: np.ndarray, zmin: float, zmax: float, min_thickness: float,
               max_thickness: float, step: float, quantile: float) -> int:
    """Slabs from the bottom, each the thickest on the grid whose points' ``quantile`` % allowed thickness
    permits it (points sorted by ``z``)."""
    kmin = max(1, int(math.ceil(min_thickness / step - 1e-9)))
    kmax = max(kmin, int(math.floor(max_thickness / step + 1e-9)))
    count, a = 0, zmin
    while a < zmax - 1e-9:
        def fits(k: int) -> bool:
            lo, hi = np.searchsorted(z, a, "left"), np.searchsorted(z, a + k * step, "left")
            if hi <= lo:
                return True
            return float(np.percentile(allowed[lo:hi], quantile)) >= k * step - 1e-9
        lo_k, hi_k = kmin, kmax
        if fits(hi_k):
            lo_k = hi_k
        else:
            while hi_k - lo_k > 1:  # the last that fits (a thicker slab only adds points and leans further)
                mid = (lo_k + hi_k) // 2
                lo_k, hi_k = (mid, hi_k) if fits(mid) else (lo_k, mid)
        a += lo_k * step
        count += 1
    return count


def score_direction(surface: Surface, d, label: str = "", *, tolerance: float | None = None,
                    layer_height: float | None = None, layers: int | None = None, sides: str = "slanted",
                    min_thickness: float = 3.0, max_thickness: float = 50.0, step: float = 1.0) -> AxisScore:
    """The figures of one direction (see the module's docstring)."""
    d = np.asarray(d, float)
    d = d / np.linalg.norm(d)
    z = surface.points @ d
    order = np.argsort(z, kind="stable")
    z = z[order]
    zmin, zmax = float(z[0]), float(z[-1])
    height = zmax - zmin
    # the part's end faces lie on its end planes; their edges' surfels (which reach round them) are an end too
    ends = (z > zmin + min_thickness) & (z < zmax - min_thickness)
    if tolerance is not None:
        allowed = allowed_thickness(surface, d, tolerance, sides)[order]
        flat = (allowed < min_thickness) & ends
        slabs = _lay_slabs(z, np.where(ends & ~flat, allowed, UNLIMITED), zmin, zmax, min_thickness, max_thickness, step,
                           QUANTILE)
        dev = float(tolerance)
        key = (slabs, round(float(flat.mean()), 3), round(height, 1))
    else:
        if (layer_height is None) == (layers is None):
            raise InputError("give a tolerance, a layer height or a number of layers to compare directions by")
        h = float(layer_height) if layer_height is not None else height / int(layers)
        slabs = max(1, int(math.ceil(height / h - 1e-9)))
        e = _deviation(surface, d, h, sides)[order]
        flat = (e >= 0.5 * h - 1e-12) & ends
        dev = float(np.percentile(e[ends], 100 - QUANTILE)) if ends.any() else 0.0
        key = (round(dev, 4), float(flat.mean()), slabs)
    return AxisScore(d + 0.0, label, int(slabs), dev, float(flat.mean()), height, key)


def rank_axes(points, *, tolerance: float | None = None, layer_height: float | None = None,
              layers: int | None = None, sides: str = "slanted", candidates=None, surface: Surface | None = None,
              **kw) -> list[AxisScore]:
    """Every candidate direction scored, best first (fewest slabs at the tolerance, then the fewest flat
    faces across the planes; without a tolerance the lowest estimated deviation)."""
    if sides not in ("vertical", "slanted", "curved"):
        raise InputError(f"sides must be 'vertical', 'slanted' or 'curved', got {sides!r}")
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"tolerance must be a positive number of mm, got {tolerance}")
    surface = surface or read_surface(points)
    cands = candidate_directions(points, surface=surface) if candidates is None else \
        [(np.asarray(c[0] if isinstance(c, tuple) else c, float), c[1] if isinstance(c, tuple) else "given")
         for c in candidates]
    def score(d, label):
        return score_direction(surface, d, label, tolerance=tolerance, layer_height=layer_height, layers=layers,
                               sides=sides, **kw)

    scores = sorted((score(d, label) for d, label in cands), key=lambda s: s.key)
    if candidates is None:  # the best few, turned while that helps (a face the candidates just miss)
        scores += [_refined(score, s) for s in scores[:REFINE]]
        scores.sort(key=lambda s: s.key)
    return scores


#: Best candidates refined, and the turns tried (degrees, coarse to fine; a few moves at each).
REFINE, REFINE_DEG, REFINE_MOVES = 2, (8.0, 4.0, 2.0, 1.0, 0.5), 4


def _refined(score, start: AxisScore) -> AxisScore:
    """Pattern search from ``start``: turn it by each of ``REFINE_DEG`` towards four sides, keeping a turn
    whenever it needs fewer slabs, or as many over less height (not for fewer flat points alone: a
    slight tilt moves points across the flat limit without making the part any easier to follow)."""
    def cost(s: AxisScore) -> tuple:  # the key without its flat share: (slabs, height) or (deviation, slabs)
        return s.key[0], s.key[2]

    best = start
    for deg in REFINE_DEG:
        for _ in range(REFINE_MOVES):
            d = best.direction
            u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
            u /= np.linalg.norm(u)
            v = np.cross(d, u)
            a = math.radians(deg)
            tried = [score(math.cos(a) * d + math.sin(a) * w, "") for w in (u, -u, v, -v)]
            top = min(tried, key=cost)
            if not cost(top) < cost(best):
                break
            best = top
    if best is not start:
        best.label = f"{start.label} turned"
    return best


#: Equal slabs the directions are compared at when neither a tolerance nor a thickness is given.
DEFAULT_LAYERS = 10
#: Candidates printed with the choice.
SHOWN = 4


def read_auto(path, units: str = "mm", *, tolerance: float | None = None, layer_height: float | None = None,
              layers: int | None = None, sides: str = "slanted"):
    """``read_cloud(path, axis=...)`` with the direction :func:`rank_axes` puts first (``--axis auto``).

    The cloud is read in its file's frame, the candidates ranked (by the slab count at ``tolerance``,
    else by the deviation at ``layer_height`` or ``layers``, else at ``DEFAULT_LAYERS`` equal slabs),
    and read again with the best as its build axis. Returns ``(cloud, ranking)``; the cloud's
    ``axis_choice`` holds the ranking and ``axis_lines`` what to print.
    """
    from ..core.io import read_cloud

    raw = read_cloud(path, units=units, axis="z")
    if tolerance is None and layer_height is None and layers is None:
        layers = DEFAULT_LAYERS
    ranking = rank_axes(raw.points, tolerance=tolerance, layer_height=None if tolerance is not None else layer_height,
                        layers=None if tolerance is not None or layer_height is not None else layers, sides=sides)
    cloud = read_cloud(path, units=units, axis=ranking[0].direction)
    cloud.axis_choice = ranking
    by = (f"the fewest slabs at {tolerance:g} mm" if tolerance is not None else
          f"the lowest estimated p99 with {'slabs of ' + format(layer_height, 'g') + ' mm' if layer_height else str(layers) + ' equal slabs'}")
    cloud.axis_lines = [f"--axis auto: {ranking[0].axis_text}, {by}, of {len(ranking)} directions "
                        f"(an estimate from the surface's slope and curvature; best first):"] + \
        [f"  {s.line(tolerance)}" for s in ranking[:SHOWN]]
    return cloud, ranking


#: Tolerances (mm) ``thicklayer info`` gives estimated slab counts for.
INFO_TOLERANCES = (0.25, 0.5, 1.0, 2.0)


def estimate_counts(points, tolerances=INFO_TOLERANCES, sides: str = "slanted",
                    surface: Surface | None = None) -> list[dict]:
    """Estimated slab counts along +z at each tolerance (:func:`score_direction`), for a first look."""
    surface = surface or read_surface(points)
    z = np.array([0.0, 0.0, 1.0])
    return [{"tolerance_mm": float(t), "slabs": score_direction(surface, z, tolerance=t, sides=sides).slabs}
            for t in tolerances]
