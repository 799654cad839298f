"""Slabs where they are needed: slab boundaries from a tolerance and a stock list, on measured deviation.

>>> planner = AdaptivePlanner(sampler, cloud.points, "slanted", tolerance=0.3, stock=[6, 9, 12, 18, 25])  # doctest: +SKIP
>>> plan = planner.plan(); plan.planes, [s.thickness for s in plan.slabs]                                # doctest: +SKIP

Estimate
--------
For a candidate slab between planes ``a < b`` the side is predicted from the
contours the slicer gives at any height (``sampler(z_values) -> list of list
of Contour``, e.g. :meth:`thicklayer.core.slicer.Slicer.slice_at`), and the
cloud's points between the two planes are measured against it, exactly
(point-to-triangle, :func:`thicklayer.planning.deviation.point_mesh_distance`,
and point-to-flat-face distances):

* ``"slanted"``: the ruled surface between the two planes' contours. Contours
  are paired one to one (same kind, outer or hole, overlapping or nearest),
  each resampled by arc length, the upper one's seam at the cyclic shift
  closest to the lower one. A contour without a partner runs to the last
  height of the planning grid where a partner is still found and is capped
  flat there (the kernel finds that end by bisection, :mod:`thicklayer.kernel.plan`).
* ``"curved"``: cubic Hermite rows between the two contours, the tangents
  from the contours one grid step either side of each plane (a C2 side
  through the planes is that good where the sections change smoothly; the
  build's own report checks it).
* ``"vertical"``: the prism of the contour at the grid height nearest
  mid-slab, with its flat faces on both planes.

A slab's figure is the ``quantile`` (99th percentile) of its points'
distances, each slab on its own (points from ``a`` up to, not including,
``b``; the top slab takes the cloud's top point).

Floor
-----
Points that no thickness brings within the tolerance (the inside of an open
hollow base that the part closes, scanner outliers) are found once: the
distances with every slab ``min_thickness`` thick, in two partitions half a
slab apart. Those beyond the tolerance in both are the *floor*: counted and
shown, left out of every slab's figure, never chased with thinner slabs.
Where the plan itself lays a slab of the thinnest thickness whose figure is
still beyond the tolerance (a point may be within it at one placement of a
thin slab and not at the next), that slab's points beyond it join the floor
too (``thin_floor_points``, counted per slab): no thinner slab can do more,
and a slab count driven by them would be chasing them.

Choice
------
Boundaries lie on a grid ``z_start + k * step``. Without stock, from the
bottom each slab is the thickest (``min_thickness`` to ``max_thickness``)
whose figure is within the tolerance (bisection on the grid; a thicker slab
leans further over, so a slab that passes stays passing when made thinner);
this furthest-reach choice gives the fewest slabs. With ``stock`` every
thickness is a stock thickness and the grid step their greatest common
divisor: a breadth-first search over the reachable boundaries, by slab
count, finds the fewest slabs and among those the lowest worst figure.
``plan(count=n)`` instead gives the lowest worst figure with at most ``n``
slabs (bisection on the tolerance), which is also how ``one_fewer`` (what
the tolerance costs) is found.

Verification
------------
The estimate is an estimate: :func:`thicklayer.build.build_part` builds the
part at the planned planes, measures every slab with the build's deviation
report and tightens the tolerance over each slab that fails
(:meth:`AdaptivePlanner.verify`) before planning again; in a slab already at the
thinnest thickness the points the build leaves beyond the tolerance join the floor.
After a build within the tolerance, slabs that measured under their estimates are planned again with
the estimate relieved there (:meth:`AdaptivePlanner.relieve`); a plan of fewer slabs is kept only if
its own build measures within the tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ..core.geometry import point_in_polygon
from ..errors import InputError
from .deviation import point_mesh_distance, point_triangle_sq

Sides = Literal["vertical", "slanted", "curved"]
Sampler = Callable[[np.ndarray], list]

#: Thinnest slab (mm) considered by default, which also sets the floor.
MIN_THICKNESS = 3.0
#: Thickest slab (mm) considered by default.
MAX_THICKNESS = 50.0
#: Grid step (mm) of the boundaries without stock.
GRID_STEP = 1.0
#: Points of the cloud the planner measures (a fixed random subsample of larger clouds).
MAX_POINTS = 20000
#: Arc length (mm) per sample of a contour in the predicted sides (at least 48, at most 400 samples).
SAMPLE_ARC = 1.0
#: Rows of a curved slab's predicted side.
CURVED_ROWS = 8
#: Factor on a slab's tolerance after its build failed it (times tolerance / measured).
PENALTY_MARGIN = 0.85
#: Relief after a build within the tolerance (:meth:`AdaptivePlanner.relieve`): over a slab whose
#: measured figure is under its estimate, the tolerance on the estimate is raised by
#: ``RELIEF_AIM x estimate / measured``, at most ``RELIEF_MAX`` times (the relieved plan is
#: built and measured before it is kept, so the aim needs no margin).
RELIEF_AIM = 1.0
RELIEF_MAX = 2.0


@dataclass
class SlabChoice:
    """One planned slab.

    Attributes
    ----------
    index : int
    z0, z1 : float, mm
    thickness : float, mm
    stock : float or None, mm
        The stock thickness it is cut from (None without a stock list).
    estimate : float, mm
        Predicted ``quantile`` deviation of its points, floor aside.
    points : int
        Planner points between its planes.
    floor : int
        Of those, points beyond the tolerance even at the thinnest slab.
    measured : float or None, mm
        The built part's deviation (same quantile, floor aside), when verified.
    """

    index: int
    z0: float
    z1: float
    thickness: float
    stock: float | None
    estimate: float
    points: int
    floor: int
    measured: float | None = None

    def to_dict(self) -> dict:
        return {"index": self.index, "z0": self.z0, "z1": self.z1, "thickness_mm": self.thickness,
                "stock_mm": self.stock, "estimate_mm": _finite(self.estimate), "measured_mm": _finite(self.measured),
                "points": self.points, "floor_points": self.floor}


@dataclass
class AdaptivePlan:
    """The chosen slabs and what they cost.

    Attributes
    ----------
    planes : (n + 1,) float64, mm
    slabs : list of SlabChoice
    tolerance : float or None, mm
        The tolerance planned for (None for a plan at a given count).
    quantile : float
        Percentile of the per-slab figure (99).
    sides : str
    stock : tuple of float or None, mm
    points, floor_points : int
        Planner points, and those beyond the tolerance at the thinnest slab (not chased).
    one_fewer : float or None, mm
        The lowest worst per-slab figure with one slab fewer (what the tolerance costs).
    deciding : list of int
        Indices of the slabs that decide the count (the thinnest, at their limit).
    notes : list of str
    """

    planes: np.ndarray
    slabs: list[SlabChoice]
    tolerance: float | None
    quantile: float
    sides: str
    stock: tuple[float, ...] | None
    points: int
    floor_points: int
    one_fewer: float | None = None
    deciding: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    rounds: int = 0
    relieved: int = 0  # measured reliefs kept (builds with fewer slabs measured within the tolerance)
    thin_floor_points: int = 0  # of floor_points, those a thinnest slab of this plan leaves beyond the tolerance
    floor_xyz: np.ndarray = field(default=None, repr=False)  # (f, 3) mm: the floor's points (build frame)

    @property
    def thicknesses(self) -> np.ndarray:
        return np.diff(self.planes)

    def stock_of(self, z0: float, z1: float) -> float | None:
        """The stock thickness of the planned slab between ``z0`` and ``z1`` (mm), None without stock."""
        if not self.stock:
            return None
        return next((s.stock for s in self.slabs if abs(s.z0 - z0) < 1e-9 and abs(s.z1 - z1) < 1e-9), None)

    def stock_count(self) -> dict[float, int]:
        """How many slabs of each stock thickness (empty without stock)."""
        out: dict[float, int] = {}
        for s in self.slabs:
            if s.stock is not None:
                out[s.stock] = out.get(s.stock, 0) + 1
        return dict(sorted(out.items()))

    def to_dict(self) -> dict:
        return {"tolerance_mm": self.tolerance, "quantile": self.quantile, "sides": self.sides,
                "stock_mm": list(self.stock) if self.stock else None, "slabs": [s.to_dict() for s in self.slabs],
                "planes_mm": [float(z) for z in self.planes], "points": self.points,
                "floor_points": self.floor_points, "thin_floor_points": self.thin_floor_points, "one_fewer_mm": _finite(self.one_fewer),
                "deciding": self.deciding, "stock_count": {f"{k:g}": v for k, v in self.stock_count().items()},
                "verification_rounds": self.rounds, "relief_rounds": self.relieved, "notes": self.notes}

    def summary(self) -> list[str]:
        """Lines for a user: the count, what decides it, what the tolerance costs, the floor."""
        q = f"p{self.quantile:g}"
        n = len(self.slabs)
        th = self.thicknesses
        lines = [f"{n} slabs, {th.min():.3g} to {th.max():.3g} mm thick"
                 + (f" ({', '.join(f'{v} x {k:g} mm' for k, v in self.stock_count().items())})"
                    if self.stock else "")
                 + (f", each within {q} {self.tolerance:g} mm of the cloud" if self.tolerance is not None else "")]
        if self.tolerance is not None:  # slabs no thickness down to the thinnest brings within it: said, not hidden
            over = [c for c in self.slabs
                    if (c.measured if c.measured is not None else c.estimate) > self.tolerance * (1 + 1e-9)]
            if over:
                worst = max(over, key=lambda c: c.measured if c.measured is not None else c.estimate)
                fig = worst.measured if worst.measured is not None else worst.estimate
                lines[0] = lines[0].replace(", each within", ", within") + (
                    f" except {len(over)} slab(s) that even at {min(c.thickness for c in over):.3g} mm are not "
                    f"(worst: slab {worst.index}, z {worst.z0:.4g} to {worst.z1:.4g} mm, {q} {fig:.3g} mm "
                    f"{'measured' if worst.measured is not None else 'estimated'})")
        if self.deciding:
            lines.append("the count is decided by " + "; ".join(
                f"slab {i} (z {self.slabs[i].z0:.4g} to {self.slabs[i].z1:.4g} mm, {self.slabs[i].thickness:.3g} mm, "
                f"{q} {self.slabs[i].estimate:.3g} mm)" for i in self.deciding))
        if self.one_fewer is not None:
            lines.append(f"with one slab fewer ({n - 1}) the worst slab's {q} would be {self.one_fewer:.3g} mm")
        if self.floor_points:
            where = ", ".join(f"{s.floor} in slab {s.index}" for s in sorted(self.slabs, key=lambda s: -s.floor)[:4]
                              if s.floor)
            thin = (f"; {self.thin_floor_points} of them left by a thinnest slab of this plan that is beyond it"
                    if self.thin_floor_points else "")
            lines.append(f"{self.floor_points} of {self.points} points ({100 * self.floor_points / self.points:.2g} %) "
                         f"are beyond the tolerance even with the thinnest slabs ({where}; an end the sections "
                         f"miss, an open base the part closes, outliers{thin}): counted, not chased")
        measured = [s.measured for s in self.slabs if s.measured is not None]
        if measured:
            lines.append(f"built and measured: worst slab {q} {max(measured):.3g} mm"
                         + (f" after {self.rounds} refinement round(s)" if self.rounds else ""))
        return lines + self.notes


def thickness_text(mm: float) -> str:
    """A thickness for a name or a label: to 0.01 mm, no trailing zeros (``12``, ``12.5``)."""
    return f"{round(float(mm), 2):g}"


def slab_name(index: int, thickness: float) -> str:
    """The name of slab ``index`` of a part whose slabs differ in thickness: ``layer_003_12mm``.

    It names the STEP product and every file cut from the slab (sheets, G-code), so a shop
    sorting unequal slabs reads each one's thickness off its name.
    """
    return f"layer_{int(index):03d}_{thickness_text(thickness)}mm"


def slicer_sampler(slicer) -> Sampler:
    """The planner's ``sampler`` from a :class:`~thicklayer.core.slicer.Slicer` (or anything with ``slice_at``)."""
    from ..core.slicer import Slicer

    def sampler(z_values):
        z_values = np.asarray(z_values, float)
        # a few heights at a time: forking workers costs more than it saves
        kw = {"workers": 1} if isinstance(slicer, Slicer) and len(z_values) < 16 else {}
        return [layer.contours for layer in slicer.slice_at(z_values, **kw)]

    return sampler


def plan_cloud(cloud, tolerance: float, stock=None, sides: Sides = "slanted", slice_params=None,
               progress=None) -> AdaptivePlan:
    """The plan a build to ``tolerance`` (and ``stock``) starts from, on the cloud's contours, without
    building it (what ``thicklayer info --tolerance`` prints): estimated figures, not measured ones."""
    from ..core.slicer import SliceParams, Slicer

    slicer = Slicer(cloud, slice_params or SliceParams(close_gaps=True), progress)
    return AdaptivePlanner(slicer_sampler(slicer), cloud.points, sides, tolerance, stock).plan()


# -- contours as polygons -------------------------------------------------------
@dataclass
class _Poly:
    xy: np.ndarray        # (N, 2) arc-length samples, closed (no repeat), mm
    hole: bool
    area: float
    length: float

    @property
    def centroid(self) -> np.ndarray:
        return self.xy.mean(axis=0)


def _resample(xy: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length round the closed polyline ``xy``."""
    ring = np.vstack([xy, xy[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ring, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.column_stack([np.interp(t, s, ring[:, 0]), np.interp(t, s, ring[:, 1])])


def _poly(c) -> _Poly:
    dense = c.sample(max(200, 8 * len(c.poles)))
    length = float(np.linalg.norm(np.diff(np.vstack([dense, dense[:1]]), axis=0), axis=1).sum())
    n = int(np.clip(length / SAMPLE_ARC, 48, 400))
    return _Poly(_resample(dense, n), bool(c.hole), float(c.area), length)


def _aligned(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``q`` resampled to ``len(p)`` points, its seam at the cyclic shift closest to ``p``."""
    q = _resample(q, len(p)) if len(q) != len(p) else q
    a, b = p - p.mean(axis=0), q - q.mean(axis=0)
    corr = sum(np.real(np.fft.ifft(np.conj(np.fft.fft(a[:, k])) * np.fft.fft(b[:, k]))) for k in range(2))
    return np.roll(q, -int(np.argmax(corr)), axis=0)


def _mean_gap(p: _Poly, q: _Poly) -> float:
    """Symmetric mean distance between two polygons' samples, mm."""
    return 0.5 * (float(cKDTree(q.xy).query(p.xy)[0].mean()) + float(cKDTree(p.xy).query(q.xy)[0].mean()))


def _overlap(p: _Poly, q: _Poly) -> bool:
    lo = np.maximum(p.xy.min(0), q.xy.min(0))
    hi = np.minimum(p.xy.max(0), q.xy.max(0))
    if np.any(lo > hi):
        return False
    step = max(1, len(p.xy) // 32)
    return bool(point_in_polygon(p.xy[::step], q.xy).any() or point_in_polygon(q.xy[::max(1, len(q.xy) // 32)],
                                                                                p.xy).any())


def _match(lower: list[_Poly], upper: list[_Poly], h: float) -> list[tuple[int, int]]:
    """One-to-one pairs (lower, upper) of the same kind that overlap or lie within ``h``, by least gap."""
    if not lower or not upper:
        return []
    cost = np.full((len(lower), len(upper)), np.inf)
    for i, p in enumerate(lower):
        for j, q in enumerate(upper):
            if p.hole != q.hole:
                continue
            g = _mean_gap(p, q)
            if g < h or _overlap(p, q):
                cost[i, j] = g
    fin = np.isfinite(cost)
    if not fin.any():
        return []
    r, c = linear_sum_assignment(np.where(fin, cost, 1e12))
    return [(int(i), int(j)) for i, j in zip(r, c) if fin[i, j]]


def _rows_triangles(rows: list[np.ndarray]) -> np.ndarray:
    """Triangles (2 N (len(rows) - 1), 3, 3) between consecutive closed rows (N, 3) of equal length."""
    out = []
    for r0, r1 in zip(rows[:-1], rows[1:]):
        r0n, r1n = np.roll(r0, -1, axis=0), np.roll(r1, -1, axis=0)
        out.append(np.stack([r0, r0n, r1n], axis=1))
        out.append(np.stack([r0, r1n, r1], axis=1))
    return np.concatenate(out)


#: Point-triangle pairs below which the distances are measured pair by pair (no search tree).
BRUTE_PAIRS = 0
#: Nearest triangles (by centroid) measured first per point; the search then makes it exact.
KNEAR = 6


def _triangle_distance(pts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """(m,) exact distance from points (m, 3) to the nearest of the triangles (t, 3, 3), mm."""
    m, t = len(pts), len(tris)
    if m * t > BRUTE_PAIRS:
        v = tris.reshape(-1, 3)
        return point_mesh_distance(pts, v, np.arange(len(v)).reshape(-1, 3), k=KNEAR, workers=1)
    chunk = max(1, BRUTE_PAIRS // (4 * t))
    out = np.empty(m)
    for s in range(0, m, chunk):
        p = pts[s:s + chunk]
        pp = np.repeat(p, t, axis=0)
        tt = np.tile(tris, (len(p), 1, 1))
        out[s:s + chunk] = np.sqrt(point_triangle_sq(pp, tt[:, 0], tt[:, 1], tt[:, 2]).reshape(len(p), t).min(axis=1))
    return out


def _lift(xy: np.ndarray, z: float) -> np.ndarray:
    return np.column_stack([xy, np.full(len(xy), float(z))])


def _segment_distance(pts: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """(m,) distance in the plane from points (m, 2) to the closed polyline ``ring`` (k, 2).

    The segments on either side of each point's 4 nearest vertices (arc-length samples: the
    nearest segment ends at one of them).
    """
    k = min(4, len(ring))
    _, idx = cKDTree(ring).query(pts, k=k)
    idx = idx.reshape(len(pts), -1)
    best = np.full(len(pts), np.inf)
    for c in range(idx.shape[1]):
        for s0 in (idx[:, c] - 1, idx[:, c]):
            a, b = ring[s0 % len(ring)], ring[(s0 + 1) % len(ring)]
            ab = b - a
            t = np.clip(np.einsum("ij,ij->i", pts - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
            d = pts - (a + t[:, None] * ab)
            best = np.minimum(best, np.einsum("ij,ij->i", d, d))
    return np.sqrt(best)


def _flat_distance(pts: np.ndarray, rings: list[np.ndarray], z: float, within: np.ndarray | None = None) -> np.ndarray:
    """(m,) distance from points (m, 3) to the flat face at height ``z`` bounded by ``rings`` (even-odd).

    ``within``: distances already known; points farther from the plane than those keep them.
    """
    out = np.full(len(pts), np.inf) if within is None else within.copy()
    dz = np.abs(pts[:, 2] - z)
    near = np.flatnonzero(dz < out)
    if not len(near):
        return out
    xy = pts[near, :2]
    inside = np.zeros(len(near), bool)
    edge = np.full(len(near), np.inf)
    for r in rings:
        inside ^= point_in_polygon(xy, r)
        edge = np.minimum(edge, _segment_distance(xy, r))
    dzn = dz[near]
    out[near] = np.minimum(out[near], np.where(inside, dzn, np.sqrt(dzn * dzn + edge * edge)))
    return out


# -- the planner ------------------------------------------------------------------
def _finite(v: float | None) -> float | None:
    """A figure for JSON: None for none, or for an infinite one (points of a slab with nothing sliced)."""
    return None if v is None or not math.isfinite(v) else float(v)


def _quantile(d: np.ndarray, q: float) -> float:
    """The ``q``-th percentile of distances ``d`` (mm; 0 for none), ``inf`` where it reaches the points of a
    slab that has nothing sliced (infinite distances; ``np.percentile`` gives NaN across an infinity)."""
    d = np.asarray(d, float)
    if not len(d):
        return 0.0
    finite = np.isfinite(d)
    if finite.all():
        return float(np.percentile(d, q))
    top = float(d[finite].max()) if finite.any() else 0.0
    got = float(np.percentile(np.where(finite, d, 2 * top + 1.0), q))
    return got if got <= top else math.inf


def _stock_list(stock) -> tuple[float, ...] | None:
    if stock is None:
        return None
    try:
        vals = sorted({float(s) for s in stock})
    except (TypeError, ValueError):
        raise InputError(f"stock must be a list of thicknesses in mm, got {stock!r}",
                         hint="for example --stock 6,9,12,18,25") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise InputError(f"stock thicknesses must be positive numbers of mm, got {stock!r}",
                         hint="for example --stock 6,9,12,18,25")
    return tuple(vals)


def _grid_step(stock: tuple[float, ...]) -> float:
    """Greatest common divisor of the stock thicknesses and ``GRID_STEP``, to 0.1 mm (the floor and
    the ends need heights finer than thick stock)."""
    tenths = [int(round(s * 10)) for s in stock]
    if any(abs(t - 10 * s) > 1e-6 for t, s in zip(tenths, stock)) or min(tenths) < 1:
        raise InputError(f"stock thicknesses must be multiples of 0.1 mm, got {', '.join(f'{s:g}' for s in stock)}")
    return math.gcd(*tenths, int(round(GRID_STEP * 10))) / 10.0


class AdaptivePlanner:
    """Chooses slab boundaries so that every slab is within a tolerance of the cloud.

    Parameters
    ----------
    sampler : callable
        ``sampler(z_values) -> list of list of Contour`` (contours at any height, build frame).
    points : (n, 3) float64, mm
        The cloud, build frame.
    sides : "vertical", "slanted" or "curved"
    tolerance : float, mm, optional
        Each slab's ``quantile`` deviation must be within it (give it, or a count to :meth:`plan`).
    stock : sequence of float, mm, optional
        The only thicknesses a slab may have.
    z_start : float, mm, optional
        The lowest plane (default the cloud's lowest point); at or below it.
    min_thickness, max_thickness : float, mm
        Thinnest and thickest slab without stock; ``min_thickness`` also sets the floor.
    step : float, mm, optional
        Grid step of the boundaries (default ``GRID_STEP``; with stock the thicknesses' common divisor).
    quantile : float
        Percentile of each slab's figure (99).
    max_points : int
        Points measured (a fixed random subsample of larger clouds).
    """

    def __init__(self, sampler: Sampler, points, sides: Sides, tolerance: float | None = None, stock=None, *,
                 z_start: float | None = None, min_thickness: float = MIN_THICKNESS,
                 max_thickness: float = MAX_THICKNESS, step: float | None = None, quantile: float = 99.0,
                 max_points: int = MAX_POINTS, seed: int = 0):
        if sides not in ("vertical", "slanted", "curved"):
            raise InputError(f"sides must be 'vertical', 'slanted' or 'curved', got {sides!r}")
        if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
            raise InputError(f"tolerance must be a positive number of mm, got {tolerance}")
        if not (0 < min_thickness <= max_thickness and math.isfinite(max_thickness)):
            raise InputError(f"thicknesses must satisfy 0 < min_thickness <= max_thickness, got {min_thickness:g} "
                             f"and {max_thickness:g} mm")
        if not 50 <= quantile <= 100:
            raise InputError(f"quantile must be a percentile between 50 and 100, got {quantile}")
        self.sampler, self.sides, self.tolerance, self.quantile = sampler, sides, tolerance, float(quantile)
        self.stock = _stock_list(stock)
        pts = np.asarray(points, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 10:
            raise InputError("points must be an (n, 3) array of at least 10 points")
        self.zmin, self.zmax = float(pts[:, 2].min()), float(pts[:, 2].max())
        if len(pts) > max_points:
            pts = pts[np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))]
        order = np.argsort(pts[:, 2], kind="stable")
        self.points = pts[order]
        self.z = self.points[:, 2]
        if z_start is not None and not (math.isfinite(z_start) and z_start <= self.zmin + 1e-9):
            raise InputError(f"z_start must be at or below the cloud's lowest point ({self.zmin:.4g} mm) with a "
                             f"tolerance or stock, got {z_start}", hint="leave z_start out")
        self.z0 = self.zmin if z_start is None else float(z_start)
        if self.stock:
            self.step = _grid_step(self.stock) if step is None else float(step)
            self.kstock = [int(round(s / self.step)) for s in self.stock]
            if any(abs(k * self.step - s) > 1e-6 for k, s in zip(self.kstock, self.stock)):
                raise InputError(f"step {self.step:g} mm does not divide every stock thickness")
            self.kmin_floor = max(1, int(math.ceil(min(min_thickness, self.stock[0]) / self.step - 1e-9)))
        else:
            self.step = GRID_STEP if step is None else float(step)
            self.kmin = max(1, int(math.ceil(min_thickness / self.step - 1e-9)))
            self.kmax = max(self.kmin, int(math.floor(max_thickness / self.step + 1e-9)))
            self.kmin_floor = self.kmin
        self.min_thickness = float(min_thickness)
        self.ktop = max(1, int(math.ceil((self.zmax - self.z0) / self.step - 1e-9)))
        self._levels: dict[int, list[_Poly]] = {}
        self._cache: dict[tuple[int, int], float] = {}
        self._dist: dict[tuple[int, int], np.ndarray] = {}
        self.penalties: list[tuple[float, float, float]] = []
        #: (z0, z1, factor > 1) over slabs a build measured under their estimate (:meth:`relieve`)
        self.reliefs: list[tuple[float, float, float]] = []
        self.floor = np.zeros(len(self.points), bool)
        #: Of the floor, the points a thinnest slab of the plan leaves beyond the tolerance (the rest are beyond
        #: it at every thinnest slab tried: both partitions of :meth:`_make_floor`).
        self.thin_floor = np.zeros(len(self.points), bool)
        self._floor_done = False
        self.evaluations = 0

    # -- grid ---------------------------------------------------------------------
    def zk(self, k: int) -> float:
        """Height of grid index ``k``, mm (from the integer index, so shared planes are bit-identical)."""
        return self.z0 + k * self.step

    def _need(self, ks) -> None:
        miss = sorted({k for k in ks if k not in self._levels})
        if not miss:
            return
        got = self.sampler(np.array([self.zk(k) for k in miss]))
        for k, cs in zip(miss, got):
            self._levels[k] = [_poly(c) for c in cs if c.closed]

    def level(self, k: float) -> list[_Poly]:
        if self.zk(k) < self.zmin - 1e-9 or self.zk(k) > self.zmax + 1e-9:
            return []  # beyond the cloud nothing is sliced
        self._need([k])
        return self._levels[k]

    def _span(self, i: int, j: int) -> slice:
        lo = np.searchsorted(self.z, self.zk(i), "left")
        hi = len(self.z) if self.zk(j) >= self.zmax else np.searchsorted(self.z, self.zk(j), "left")
        return slice(int(lo), int(hi))

    # -- the predicted side ------------------------------------------------------------
    #: Bisections of the height where a contour without a partner ends (as the kernel's cap_steps).
    END_STEPS = 3

    def _partner_walk(self, p: _Poly, k: int, stop: int, direction: int) -> tuple[_Poly, float]:
        """Follow ``p`` (at grid index ``k``) towards ``stop`` while a partner is found, then bisect
        (``END_STEPS``) between the last height seen and the first missed: where it ends."""
        cur, kk = p, k
        ks = list(range(k + direction, stop, direction))
        self._need([x for x in ks if self.zk(x) <= self.zmax + 1e-9 and x >= 0])
        missed = stop
        for x in ks:
            lev = self.level(x)
            m = _match([cur], lev, self.step * max(1, abs(x - kk)) + 1e-9)
            if not m:
                missed = x
                break
            cur, kk = lev[m[0][1]], x
        lo, hi = float(kk), float(missed)
        for _ in range(self.END_STEPS):
            mid = 0.5 * (lo + hi)
            lev = self.level(mid)
            m = _match([cur], lev, self.step * abs(mid - lo) + 1e-9)
            if m:
                cur, lo = lev[m[0][1]], mid
            else:
                hi = mid
        return cur, lo

    def _surface(self, i: int, j: int) -> tuple[np.ndarray, list[tuple[list[np.ndarray], float]]]:
        """Triangles (t, 3, 3) and flat faces [(rings, z)] of the side predicted for slab (i, j)."""
        a, b = self.zk(i), self.zk(j)
        tris: list[np.ndarray] = []
        flats: list[tuple[list[np.ndarray], float]] = []
        if self.sides == "vertical":
            mid = self.level((i + j) / 2 if self.zk((i + j) / 2) <= self.zmax else i)  # the kernel's mid-height
            if mid:
                for p in mid:
                    tris.append(_rows_triangles([_lift(p.xy, a), _lift(p.xy, b)]))
                rings = [p.xy for p in mid]
                flats += [(rings, a), (rings, b)]
            return (np.concatenate(tris) if tris else np.zeros((0, 3, 3))), flats
        self._need([k for k in (i - 1, i, i + 1, j - 1, j, j + 1) if k >= 0 and self.zk(k) <= self.zmax + 1e-9])
        lo, up = self.level(i), self.level(j)
        pairs = _match(lo, up, b - a)
        for pi, qi in pairs:
            p, q = lo[pi], up[qi]
            qa = _aligned(p.xy, q.xy)
            if self.sides == "curved":
                rows = self._hermite(p, q, qa, i, j)
            else:
                rows = [_lift(p.xy, a), _lift(qa, b)]
            tris.append(_rows_triangles(rows))
        for plane, polys, used, k, stop, d in ((a, lo, {x for x, _ in pairs}, i, j, +1),
                                                (b, up, {y for _, y in pairs}, j, i, -1)):
            for n, p in enumerate(polys):
                if n in used:
                    continue
                end, ke = self._partner_walk(p, k, stop, d)
                if ke != k:
                    tris.append(_rows_triangles([_lift(p.xy, plane), _lift(_aligned(p.xy, end.xy), self.zk(ke))]))
                flats.append(([end.xy], self.zk(ke)))
        return (np.concatenate(tris) if tris else np.zeros((0, 3, 3))), flats

    def _hermite(self, p: _Poly, q: _Poly, qa: np.ndarray, i: int, j: int) -> list[np.ndarray]:
        """Rows of a cubic Hermite side from ``p`` (grid i) to ``q`` (grid j), tangents from the grid."""
        a, b = self.zk(i), self.zk(j)
        h = b - a

        def tangent(poly: _Poly, ref: np.ndarray, k: int) -> np.ndarray:
            got = {}
            for d in (-1, 1):
                lev = self.level(k + d)
                m = _match([poly], lev, 2 * self.step)
                if m:
                    got[d] = _aligned(ref, lev[m[0][1]].xy)
            if len(got) == 2:
                return (got[1] - got[-1]) / (2 * self.step)
            if 1 in got:
                return (got[1] - ref) / self.step
            if -1 in got:
                return (ref - got[-1]) / self.step
            return None

        ta, tb = tangent(p, p.xy, i), tangent(q, qa, j)
        chord = (qa - p.xy) / h
        ta = chord if ta is None else ta
        tb = chord if tb is None else tb
        rows = []
        for t in np.linspace(0.0, 1.0, CURVED_ROWS + 1):
            h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
            rows.append(_lift(h00 * p.xy + h10 * h * ta + h01 * qa + h11 * h * tb, a + t * h))
        return rows

    def distances(self, i: int, j: int) -> np.ndarray:
        """Distances (mm) of the planner's points between grid planes i and j to the predicted slab."""
        key = (i, j)
        if key in self._dist:
            return self._dist[key]
        sl = self._span(i, j)
        pts = self.points[sl]
        if not len(pts):
            return np.zeros(0)
        self.evaluations += 1
        tris, flats = self._surface(i, j)
        d = np.full(len(pts), np.inf)
        if len(tris):
            d = _triangle_distance(pts, tris)
        for rings, z in flats:
            d = _flat_distance(pts, rings, z, d)
        # nothing sliced in the slab: no slab is built there, and its points (past an end the slicer
        # does not see) are as far as the floor's
        if len(self._dist) < 4000:
            self._dist[key] = d
        return d

    def pooled(self, ks) -> float:
        """The ``quantile`` over every planner point of the slabs between grid boundaries ``ks``, floor aside."""
        d = [self.distances(i, j)[~self.floor[self._span(i, j)]] for i, j in zip(ks[:-1], ks[1:])]
        d = np.concatenate(d) if d else np.zeros(0)
        return _quantile(d, self.quantile)

    def figure(self, i: int, j: int) -> float:
        """The slab's ``quantile`` deviation (mm), floor points aside; 0 for a slab without points."""
        key = (i, j)
        if key not in self._cache:
            d = self.distances(i, j)
            keep = d[~self.floor[self._span(i, j)]] if len(d) else d
            self._cache[key] = _quantile(keep, self.quantile)
        return self._cache[key]

    def _scale(self, i: int, j: int) -> float:
        """Factor on the tolerance for the slab between grid indices ``i`` and ``j``: the lowest
        penalty over it where a build failed any of it; else the lowest relief if reliefs cover
        all of it (a slab reaching where no build measured under its estimate gets none); else 1."""
        a, b = self.zk(i), self.zk(j)
        pen = [s for za, zb, s in self.penalties if za < b - 1e-9 and zb > a + 1e-9]
        if pen:
            return min(1.0, min(pen))
        over = sorted((za, zb, s) for za, zb, s in self.reliefs if za < b - 1e-9 and zb > a + 1e-9)
        reach = a
        for za, zb, _ in over:
            if za > reach + 1e-6:
                break
            reach = max(reach, zb)
        if not over or reach < b - 1e-6:
            return 1.0
        return min(s for _, _, s in over)

    def _ok(self, i: int, j: int, tol: float) -> bool:
        return self.figure(i, j) <= tol * self._scale(i, j)

    # -- floor --------------------------------------------------------------------
    def _make_floor(self, tol: float) -> None:
        """The floor: points beyond ``tol`` with slabs of the thinnest thickness, in both of two
        partitions half a slab apart (so a point near a boundary of one is mid-slab in the other)."""
        if self._floor_done:
            return
        k = self.kmin_floor
        floor = np.ones(len(self.points), bool)
        for off in sorted({0, k // 2}):
            beyond = np.zeros(len(self.points), bool)
            starts = list(range(-off, self.ktop, k))
            self._need([x for x in starts + [s + k for s in starts] if 0 <= x <= self.ktop])
            for s in starts:
                sl = self._span(s, s + k) if s >= 0 else slice(0, self._span(0, s + k).stop)
                d = self.distances(max(s, 0), s + k) if s >= 0 else self.distances(0, s + k)
                beyond[sl] = d > tol
            floor &= beyond
        self.floor = floor
        self._floor_done = True
        self._cache.clear()

    # -- choice -------------------------------------------------------------------
    #: How a slab's figure grows with its thickness (figure ~ thickness ** power), for the first guesses.
    POWER = {"vertical": 1.0, "slanted": 2.0, "curved": 3.0}

    def _guess(self, k: int, fig: float, tol: float) -> float:
        """Grid steps of the thickness whose figure the power law puts at ``tol``, from one at ``k`` steps."""
        if fig <= 0:
            return math.inf
        return k * (tol / fig) ** (1.0 / self.POWER[self.sides])

    def _reach(self, i: int, tol: float, start: int) -> int:
        """The thickest slab (grid steps, ``kmin`` to ``kmax``) from grid index ``i`` within ``tol``.

        Power-law guesses from the figures measured, then bisection of the bracket
        (a slab that passes stays passing when made thinner). ``kmin`` if none passes.
        """
        lo, hi = self.kmin, max(self.kmin, min(self.kmax, self.ktop - i))
        good, bad = lo - 1, hi + 1  # good: largest known to pass; bad: smallest known to fail
        k = int(np.clip(start, lo, hi))
        for _ in range(4):
            if good >= k or k >= bad:
                break
            fig = self.figure(i, i + k)
            if fig <= tol * self._scale(i, i + k):
                good = k
            else:
                bad = k
            g = min(self._guess(k, fig * 1.0 / self._scale(i, i + k), tol), hi + 1.0)
            nxt = int(np.clip(math.floor(0.97 * g) if fig > tol else math.floor(1.03 * g), lo, hi))
            if nxt == k:
                nxt = k + 1 if fig <= tol else k - 1
            if nxt <= good or nxt >= bad:
                break
            k = nxt
        while bad - good > 1:
            m = (good + bad) // 2
            if self._ok(i, i + m, tol):
                good = m
            else:
                bad = m
        return max(good, lo)

    def _greedy(self, tol: float, absorb: bool = False) -> list[int]:
        """Furthest-reach slabs from the bottom. ``absorb``: where even the thinnest slab is beyond
        ``tol``, its points beyond it join the floor (counted per slab, not chased: :meth:`_absorb`)."""
        ks = [0]
        prev = self.kmin
        while ks[-1] < self.ktop:
            i = ks[-1]
            if self.ktop - i <= self.kmin:  # the rest fits in the thinnest slab
                ks.append(i + self.kmin)
                if absorb:
                    self._absorb(i, i + self.kmin, tol)
                break
            k = self._reach(i, tol, prev)
            if absorb and k == self.kmin:
                self._absorb(i, i + k, tol)
            ks.append(i + k)
            prev = k
        return ks

    def _absorb(self, i: int, j: int, tol: float) -> int:
        """Points of the thinnest slab (i, j) beyond ``tol`` join the floor if its figure fails it
        (no thinner slab is made: counted, not chased); how many joined."""
        if self._ok(i, j, tol):
            return 0
        sl = self._span(i, j)
        add = (self.distances(i, j) > tol) & ~self.floor[sl]
        n = int(add.sum())
        if n:
            self.floor[sl] |= add
            self.thin_floor[sl] |= add
            self._cache.clear()
        return n

    #: Boundaries kept per slab count in the stock search (the highest reached).
    BEAM = 6

    def _search(self, tol: float, strict: bool) -> list[int] | None:
        """Fewest stock slabs within ``tol`` (breadth-first by count), lowest worst figure among them.

        Each count keeps the ``BEAM`` highest boundaries reached. From each, the stock is
        tried thickest first (a thickness the power law puts well past the tolerance is not
        measured); the first that passes and the next thinner are kept.
        """
        best: dict[int, tuple[float, int | None]] = {0: (0.0, None)}
        frontier = [0]
        while frontier:
            new: dict[int, tuple[float, int]] = {}
            finals: list[tuple[float, int, int]] = []
            for i in frontier:
                worst = best[i][0]
                allowed = math.inf
                passed = 0
                queue, skipped = sorted(self.kstock, reverse=True), []
                while queue or (skipped and not passed):
                    # none passed: measure the ones the power law ruled out, thinnest first
                    kstep, prune = (queue.pop(0), True) if queue else (skipped.pop(), False)
                    j = i + kstep
                    if j < self.ktop and j in best:
                        continue
                    if prune and kstep > 1.3 * allowed:
                        skipped.append(kstep)
                        continue
                    fig = self.figure(i, j)
                    if fig > tol * self._scale(i, j):
                        allowed = min(allowed, self._guess(kstep, fig / self._scale(i, j), tol))
                        continue
                    w = max(worst, fig)
                    if j >= self.ktop:
                        finals.append((w, i, j))
                    elif j not in new or w < new[j][0]:
                        new[j] = (w, i)
                    passed += 1
                    if passed >= 2:
                        break
            if finals:
                w, i, j = min(finals)
                ks = [j, i]
                while best[ks[-1]][1] is not None:
                    ks.append(best[ks[-1]][1])
                return ks[::-1]
            for j, (w, i) in new.items():
                best[j] = (w, i)
            frontier = sorted(new, reverse=True)[: self.BEAM]
        if strict:
            self._refuse(tol, max(best))
        return None

    def _refuse(self, tol: float, k: int) -> None:
        """A clear error: the slab from grid index ``k`` that no stock thickness brings within ``tol``."""
        a = self.zk(k)
        thinnest = self.stock[0]
        fig = self.figure(k, k + self.kstock[0])
        would = None
        for m in range(self.kstock[0] - 1, 0, -1):
            if m * self.step < self.min_thickness - 1e-9:
                break
            if self._ok(k, k + m, tol):
                would = m * self.step
                break
        hint = (f"add {would:g} mm stock (or thinner), or loosen the tolerance" if would is not None
                else f"no slab down to {self.min_thickness:g} mm meets it there: loosen the tolerance")
        raise InputError(f"the slab from z {a:.4g} mm cannot be cut within the tolerance {tol:g} mm from the stock "
                         f"{', '.join(f'{s:g}' for s in self.stock)} mm: even the thinnest, {thinnest:g} mm, "
                         f"leaves p{self.quantile:g} {fig:.3g} mm there"
                         + (f"; {would:g} mm would meet it" if would is not None else ""), hint=hint)

    def _choose(self, tol: float, strict: bool = True) -> list[int] | None:
        return self._search(tol, strict) if self.stock else self._greedy(tol)

    def _result(self, ks: list[int], tol: float | None, notes: list[str]) -> AdaptivePlan:
        zs = np.array([self.zk(k) for k in ks])
        slabs = []
        for n, (i, j) in enumerate(zip(ks[:-1], ks[1:])):
            sl = self._span(i, j)
            th = (j - i) * self.step
            stock = None
            if self.stock:
                stock = min(self.stock, key=lambda s: abs(s - th))
            slabs.append(SlabChoice(n, float(zs[n]), float(zs[n + 1]), float(zs[n + 1] - zs[n]), stock,
                                    self.figure(i, j), sl.stop - sl.start, int(self.floor[sl].sum())))
        return AdaptivePlan(zs, slabs, tol, self.quantile, self.sides, self.stock, len(self.points),
                            int(self.floor.sum()), notes=notes, floor_xyz=self.points[self.floor],
                            thin_floor_points=int(self.thin_floor.sum()))

    def _minmax(self, count: int, lo: float, hi: float, iters: int = 8) -> tuple[list[int], float] | None:
        """The plan of at most ``count`` slabs with the lowest worst figure, by bisection on the tolerance."""
        got = None
        for _ in range(iters):
            mid = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
            ks = self._choose(mid, strict=False)
            if ks is not None and len(ks) - 1 <= count:
                got, hi = (ks, mid), mid
            else:
                lo = mid
            if hi - lo < 0.01 * hi:
                break
        if got is None:
            ks = self._choose(hi, strict=False)
            if ks is not None and len(ks) - 1 <= count:
                got = (ks, hi)
        return got

    def plan(self, count: int | None = None, costs: bool = True) -> AdaptivePlan:
        """The slabs: the fewest within the tolerance, or (``count``) the most accurate of at most that many.

        ``costs``: also find the worst figure with one slab fewer (``AdaptivePlan.one_fewer``).
        """
        tol = self.tolerance
        notes: list[str] = []
        if count is None and tol is None:
            raise InputError("give a tolerance (mm) or a slab count to plan for")
        if count is not None:
            if int(count) != count or count < 1:
                raise InputError(f"the slab count must be a whole number >= 1, got {count}")
            self._make_floor(tol if tol is not None else math.inf)
            top = max(self.figure(0, max(self.ktop, 1)), 1e-6)
            hi = max(top, 1e-3)
            hi_ks = self._choose(hi * 1.0001, strict=False)
            while hi_ks is None or len(hi_ks) - 1 > count:
                hi *= 2
                if hi > 1e6:
                    raise InputError(f"no plan of {count} slabs covers the part with the "
                                     + (f"stock {', '.join(f'{s:g}' for s in self.stock)} mm" if self.stock
                                        else f"thicknesses {self.min_thickness:g} to {self.kmax * self.step:g} mm"),
                                     hint="give more slabs or other stock")
                hi_ks = self._choose(hi, strict=False)
            got = self._minmax(count, 0.0, hi)
            ks = got[0] if got else hi_ks
            return self._deciding(self._result(ks, None, notes))
        self._make_floor(tol)
        ks = self._search(tol, True) if self.stock else self._greedy(tol, absorb=True)
        out = self._result(ks, tol, notes)
        if costs and len(ks) > 2:
            out.one_fewer = self._one_fewer(len(ks) - 1, tol)
        return self._deciding(out)

    def _one_fewer(self, n: int, tol: float) -> float | None:
        """Worst figure of a plan of at most ``n - 1`` slabs: the tolerance raised by the power law
        for ``n / (n - 1)`` thicker slabs, then further until a plan has ``n - 1`` slabs or fewer."""
        t = tol * (n / (n - 1)) ** self.POWER[self.sides]
        for _ in range(6):
            got = self._choose(t, strict=False)
            if got is not None and len(got) - 1 <= n - 1:
                return float(max(self.figure(i, j) for i, j in zip(got[:-1], got[1:])))
            t *= (n / (n - 1)) ** self.POWER[self.sides]
        return None

    def _deciding(self, plan: AdaptivePlan) -> AdaptivePlan:
        """The slabs that decide the count: the thinnest three whose figure is near the limit."""
        limit = plan.tolerance if plan.tolerance is not None else max(s.estimate for s in plan.slabs)
        near = [s for s in plan.slabs if s.estimate >= 0.7 * limit]
        plan.deciding = [s.index for s in sorted(near, key=lambda s: (s.thickness, -s.estimate))[:3]]
        return plan

    # -- verification -----------------------------------------------------------------
    def measured_figures(self, planes: np.ndarray, distances: np.ndarray) -> list[float]:
        """Per-slab ``quantile`` of measured ``distances`` (of the planner's points, in their order), floor aside."""
        out = []
        for a, b in zip(planes[:-1], planes[1:]):
            lo = np.searchsorted(self.z, a, "left")
            hi = len(self.z) if b >= self.zmax else np.searchsorted(self.z, b, "left")
            d = distances[lo:hi][~self.floor[lo:hi]]
            out.append(_quantile(d, self.quantile))
        return out

    def verify(self, plan: AdaptivePlan, distances: np.ndarray, tol: float) -> bool:
        """Take the build's measured ``distances`` (of the planner's points, in their order) into the plan.

        Each slab's measured figure (floor aside) goes to ``SlabChoice.measured``. The points the
        plan set aside on its estimate in its thinnest slabs (``thin_floor``) are measured again: in
        a slab already at the thinnest thickness whose measured figure is beyond ``tol``, the points
        the build leaves beyond it join the floor (no thinner slab is made: counted, not chased);
        elsewhere they are back in the figures. Over every other slab that fails, the tolerance is
        tightened (by ``PENALTY_MARGIN x tol / measured``) for the next :meth:`plan`.
        Returns whether a slab failed that a new plan can do something about.
        """
        thinnest = (self.kmin_floor if self.stock else self.kmin) * self.step
        failed = False
        grew = False
        for s in plan.slabs:
            lo = int(np.searchsorted(self.z, s.z0, "left"))
            hi = len(self.z) if s.z1 >= self.zmax else int(np.searchsorted(self.z, s.z1, "left"))
            d = distances[lo:hi]
            if self.thin_floor[lo:hi].any():  # set aside on the estimate: the build decides now
                self.floor[lo:hi] &= ~self.thin_floor[lo:hi]
                self.thin_floor[lo:hi] = False
                grew = True
            keep = ~self.floor[lo:hi]
            m = _quantile(d[keep], self.quantile)
            if m > tol and s.thickness <= max(thinnest, min(self.stock) if self.stock else 0.0) + 1e-9:
                self.thin_floor[lo:hi] |= (d > tol) & ~self.floor[lo:hi]
                self.floor[lo:hi] |= d > tol
                grew = True
                keep = ~self.floor[lo:hi]
                m = _quantile(d[keep], self.quantile)
            s.floor = int(self.floor[lo:hi].sum())
            s.measured = m
            if m > tol:
                i, j = int(round((s.z0 - self.z0) / self.step)), int(round((s.z1 - self.z0) / self.step))
                self.penalties.append((s.z0, s.z1, PENALTY_MARGIN * tol / m * self._scale(i, j)))
                failed = True
        if grew:
            self._cache.clear()
            plan.floor_points = int(self.floor.sum())
            plan.thin_floor_points = int(self.thin_floor.sum())
            plan.floor_xyz = self.points[self.floor]
        return failed


    def relieve(self, plan: AdaptivePlan, tol: float) -> bool:
        """After a build measured within ``tol`` (:meth:`verify` found no slab to fix): over each
        slab measured under its estimate, the estimate is taken as that much high there for the
        next :meth:`plan` (the tolerance on it raised by ``RELIEF_AIM x estimate / measured``, at
        most ``RELIEF_MAX`` times; a slab a build failed keeps its penalty). The next plan is
        built and measured again before it is kept (:func:`thicklayer.build.build_part`).
        Returns whether any relief was added or raised."""
        changed = False
        for s in plan.slabs:
            if s.measured is None or s.measured > tol or not (s.estimate > 0 and math.isfinite(s.estimate)):
                continue
            f = min(RELIEF_MAX, RELIEF_AIM * s.estimate / max(s.measured, 1e-9))
            if f <= 1.0 + 1e-3:
                continue
            old = [r for r in self.reliefs if abs(r[0] - s.z0) < 1e-9 and abs(r[1] - s.z1) < 1e-9]
            if old and old[0][2] >= f - 1e-9:
                continue
            self.reliefs = [r for r in self.reliefs if r not in old] + [(s.z0, s.z1, f)]
            changed = True
        if changed:
            self._cache.clear()
        return changed

    def floor_state(self) -> tuple:
        """What :meth:`verify` changes (floor, thin floor), to put back with :meth:`restore_floor`."""
        return self.floor.copy(), self.thin_floor.copy()

    def restore_floor(self, state: tuple) -> None:
        self.floor, self.thin_floor = state[0].copy(), state[1].copy()
        self._cache.clear()


def plan_lines(cloud, tolerance: float | None, stock=None, progress=None) -> tuple[dict, list[str]]:
    """What ``thicklayer info`` says of unequal slabs: ``(figures, lines)``.

    Without a tolerance, estimated slab counts at a few tolerances from the surface's slope and
    curvature (:func:`thicklayer.planning.orientation.estimate_counts`, seconds); with one, the plan on
    the cloud's contours (:func:`plan_cloud`: slabs per stock, what decides the count, the figure with
    one slab fewer), not built.
    """
    if tolerance is None:
        from .orientation import estimate_counts

        counts = estimate_counts(cloud.points)
        return {"estimated_slabs": counts}, [
            "tolerance     " + ", ".join(f"--tolerance {c['tolerance_mm']:g}: about {c['slabs']} slabs"
                                         for c in counts) + " (slanted sides, estimated; info --tolerance MM plans it)"]
    plan = plan_cloud(cloud, tolerance, stock, progress=progress)
    d = plan.to_dict()
    lines = [f"tolerance     --tolerance {tolerance:g}" + (f" --stock {','.join(f'{s:g}' for s in plan.stock)}"
                                                            if plan.stock else "") + ": " + plan.summary()[0]]
    lines += [f"              {line}" for line in plan.summary()[1:]]
    lines.append("              (planned on the contours, not built: build measures the part and replans "
                 "the slabs beyond the tolerance)")
    return d, lines
