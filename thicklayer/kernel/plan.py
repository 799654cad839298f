"""Planning the slabs: which contour lofts to which, where caps go, what each solid is made of.

Matching
--------
Between two consecutive planes, outer contours are matched by the overlap of
the regions they enclose (manifold3d's polygon clipper), holes likewise among
holes. A contour that overlaps nothing is paired with the nearest unmatched
contour of the other plane if that one is closer than the slab thickness
(a steep side). The overlap graph's connected components decide each piece,
and every contour of both planes is in exactly one component: nothing is
left out.

* **one to one** (``kind="loft"``): a side from one contour to the other;
  consecutive one-to-one matches form a *chain*, one surface through the
  whole run of slabs (ruled per slab, or C2 through all its sections for
  ``sides="curved"``), cut at the planes, so curved sides are tangent
  continuous across the planes along a chain;
* **one to none** (``kind="cap"``): the contour vanishes inside the slab.
  With a slicer, the height where it does is found by bisection
  (``cap_steps`` steps, to h / 2**steps) and the side runs to the last
  contour found there, closed by a flat cap; without one, the side runs to
  the contour shrunk by half at mid-slab. An intermediate section that
  misses the contour while one farther on has it (the slicer lost it
  there) does not end it. A hole that vanishes in the same slab ends the
  piece with it (the top of a ring closes as a ring);
* **split or merge** (``kind="split"``): one contour meets two or more (the
  bunny's ears joining the head, a torus on its side). The slab is split at
  the height ``z_s`` where the topology changes, bracketed by bisection
  between sections that match the lower contours one to one and sections
  that match the upper ones: below ``z_s`` the lower contours' sides run up
  to it, above it the upper contours' sides start there, and flat faces at
  ``z_s`` close the step between them. The pieces touch on that plane; the
  union body fuses them (and ``fuse_splits`` fuses the exact solids too).
  Tangent continuity is lost (only position is continuous) at ``z_s``.
  Where sections between match neither side (a nearly flat base), the
  smaller contours' sides are carried across, with a note. A hole the
  sections lose just short of ``z_s`` ends with its side there, open (a
  cavity open to below stays open), with a note.

A plane exactly at a saddle (where two loops touch) can get no section, or
only part of one, from the slicer while the slices a hair beside it are clean:
the lost contours are put back from there (:meth:`Planner._recover_lost`),
else the part falls apart at a slit on that plane.

A hole that starts or ends inside a piece splits the piece at that height,
so no solid ever needs a boolean cut. Contours that cross themselves are
replaced by their outline, and sides that would cross themselves near a cap
or a split are made vertical; both leave a note (``Planner.notes``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from manifold3d import CrossSection, JoinType, OpType
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..core.geometry import point_in_polygon, signed_area
from ..core.types import Contour
from ..errors import InputError, LoftError
from ..planning.params import BuildParams
from ..planning.patches import (
    Chain,
    PieceSpec,
    SidePatch,
    SolidSpec,
    knotted_curve,
    knotted_params,
    prism,
    section_prism,
)
from ..planning.sections import Section, align, cornered_rows
from ..progress import ProgressFn, report

Sampler = Callable[[np.ndarray], list[list[Contour]]]


# -- regions ------------------------------------------------------------------
def region(sec: Section) -> CrossSection:
    """The region a section encloses (holes as their own filled region)."""
    p = sec.polygon(2)
    return CrossSection([p[::-1] if sec.hole else p])


def mid_region(lower: Section, upper: Section, tolerance: float) -> CrossSection:
    """The region of the section half-way between ``lower`` and ``upper`` (aligned outer
    sections): in their common cornered space where their contours' corners pair up
    (:func:`~thicklayer.planning.sections.cornered_rows`; the polygon has every corner among its
    vertices), else the mean of their poles in the uniform space."""
    got = cornered_rows([lower, upper], max(tolerance, lower.refit_error, upper.refit_error),
                        max(len(lower.poles), 4))
    if got is None or got[2] > max(tolerance, lower.refit_error, upper.refit_error):
        return region(Section(0.5 * (lower.z + upper.z), 0.5 * (lower.poles + upper.poles), False, 0.0))
    knots, rows, _ = got
    return CrossSection([knotted_curve(0.5 * (rows[0] + rows[1]), knots).evaluate(knotted_params(knots, 8))])


def overlap_matrix(lower: list[Section], upper: list[Section]) -> np.ndarray:
    a = np.zeros((len(lower), len(upper)))
    rl = [region(s) for s in lower]
    ru = [region(s) for s in upper]
    for i, x in enumerate(rl):
        bx = x.bounds()
        for j, y in enumerate(ru):
            by = y.bounds()
            if bx[0] > by[2] or by[0] > bx[2] or bx[1] > by[3] or by[1] > bx[3]:
                continue
            a[i, j] = (x ^ y).area()
    return a


def components(lower: list[Section], upper: list[Section], h: float) -> list[tuple[list[int], list[int], np.ndarray]]:
    """Connected components of the overlap graph: (lower indices, upper indices, overlap pairs)."""
    nl, nu = len(lower), len(upper)
    ov = overlap_matrix(lower, upper)
    small = np.minimum.outer(np.array([s.area for s in lower]), np.array([s.area for s in upper])) \
        if nl and nu else np.zeros((nl, nu))
    link = ov > 1e-6 * np.maximum(small, 1e-9)
    # nearest-neighbour fallback for contours that overlap nothing (steep sides)
    for i in np.flatnonzero(~link.any(axis=1)) if nu else []:
        free = np.flatnonzero(~link.any(axis=0))
        if len(free):
            d = [np.min(np.linalg.norm(lower[i].poles[:, None] - upper[j].poles[None], axis=2)) for j in free]
            if min(d) < h:
                link[i, free[int(np.argmin(d))]] = True
    n = nl + nu
    r, c = np.nonzero(link)
    g = coo_matrix((np.ones(len(r)), (r, c + nl)), shape=(n, n))
    ncomp, lab = connected_components(g, directed=False)
    out = []
    for k in range(ncomp):
        lo = [i for i in range(nl) if lab[i] == k]
        up = [j for j in range(nu) if lab[nl + j] == k]
        pairs = np.array([(i, j) for i in lo for j in up if link[i, j]], dtype=int).reshape(-1, 2)
        out.append((lo, up, pairs))
    return out


# -- plan ---------------------------------------------------------------------
@dataclass
class SlabPlan:
    """What one slab is made of, ready for the kernel."""

    index: int
    z0: float
    z1: float
    specs: list[SolidSpec]
    prismatoid: float
    topology: bool = False  # has caps, splits or merges (wider volume tolerance)
    perimeter: float = 0.0  # mm, of the sections on both planes (scales the volume check's allowance)
    notes: list[str] = field(default_factory=list)
    encloses: bool = False  # an enclosing prism (vertical="outer"): only a lower volume bound holds
    pairings: list = field(default_factory=list)  # Pairing of each low-twist ruled side (planning.pairing)
    withdrawn: list[str] = field(default_factory=list)  # planner notes that the kernel took back
    #: (frustum estimate mm^3, why) where the mid-height section that ``prismatoid`` rests on is not a
    #: section of this slab's pieces (:meth:`Planner.mid_mismatch`); the volume check takes either
    alternative: tuple[float, str] | None = None


@dataclass
class FusedSpec(SolidSpec):
    """A solid of a slab (``alone``) with the capped solids of contours inside the slab that
    overlap it added to its pieces (last in ``adds``): the pieces overlap, so the mesh is their
    manifold3d union (:func:`thicklayer.kernel.mesh.spec_mesh`) and the kernel fuses them
    (:func:`thicklayer.kernel.occ.fused_solid`). ``alone`` is built instead (and ``note``
    withdrawn) if the fuse fails its checks (:func:`thicklayer.kernel.slabs.kernel_job`)."""

    alone: SolidSpec | None = None
    note: str = ""
    fuse_overlapping = True


def _sections(contours: list[Contour], z: float, n: int, label: str,
              notes: list[str] | None = None) -> tuple[list[Section], list[int | None]]:
    """Sections of one height and, for each, the index (in the list) of its parent outer section.

    A contour that crosses itself (a noisy scan can give one) cannot bound a
    face: it is replaced by the outline of the region it winds around once
    (its largest part), and a note says so.
    """
    secs = [_untangled(Section.from_contour(c, z, n, f"{label} contour {k}"), c, n, notes)
            for k, c in enumerate(contours)]
    parent: list[int | None] = []
    for k, c in enumerate(contours):
        p = c.parent
        if not c.hole:
            parent.append(None)
            continue
        if p is None or p >= len(contours) or contours[p].hole:
            p = _enclosing(secs, k)
        parent.append(p)
    return secs, parent


def _crosses_itself(sec: Section) -> bool:
    p = sec.polygon(4)
    cs = CrossSection([p[::-1] if sec.hole else p])
    a = abs(signed_area(p))
    return len(cs.decompose()) != 1 or abs(cs.area() - a) > 1e-7 * a + 1e-9


def _untangled(sec: Section, contour: Contour, n: int, notes: list[str] | None) -> Section:  # noqa: ARG001
    if not _crosses_itself(sec):
        return sec
    cs = region(sec)
    if cs.is_empty():
        raise LoftError(f"{sec.label}: the contour encloses no area", hint="check the slicer's contours here")
    for delta in (0.0, 0.02, 0.1, 0.5):  # smooth the outline's corners until its refit is clean
        big = max(cs.decompose(), key=lambda p: p.area())
        if delta:
            big = big.offset(delta, JoinType.Round, 2.0, 0).offset(-delta, JoinType.Round, 2.0, 0)
        poly = max((np.asarray(p, float) for p in big.to_polygons()), key=lambda p: abs(signed_area(p)))
        if sec.hole:
            poly = poly[::-1]
        m = len(poly)
        outline = Contour(1, np.arange(-1, m + 2, dtype=float), np.vstack([poly, poly[:1]]), True, sec.hole)
        fixed = Section.from_contour(outline, sec.z, n, sec.label)
        if not _crosses_itself(fixed):
            break
    else:
        raise LoftError(f"{sec.label}: the contour crosses itself and could not be untangled",
                        hint="check the slicer's contours here; try another layer height")
    if notes is not None:
        notes.append(f"{sec.label} crosses itself: replaced by its outline ({sec.area:.4g} -> {fixed.area:.4g} mm^2)")
    return fixed


def _enclosing(secs: list[Section], k: int) -> int | None:
    pt = secs[k].polygon(1)[0]
    best, area = None, np.inf
    for j, s in enumerate(secs):
        if s.hole or j == k:
            continue
        poly = s.polygon(2)
        if point_in_polygon(pt[None], poly)[0] and s.area < area:
            best, area = j, s.area
    return best


def material_area(secs: list[Section]) -> float:
    return float(sum(-s.area if s.hole else s.area for s in secs))


class Planner:
    """Turns plane contours (and a slicer, if any) into :class:`SlabPlan` s.

    Parameters
    ----------
    zs : (n + 1,) float64, mm
        Plane heights, computed once from their integer index.
    planes : list of list of Contour
        Contours at each plane.
    sides : "vertical", "slanted" or "curved"
    vertical : "mid" or "outer"
    params : BuildParams
    sampler : callable or None
        ``sampler(z_values) -> list of list of Contour`` (a slicer); needed for
        curved sides, mid-height prismatoid estimates, cap heights and outer prisms.
    """

    def __init__(self, zs, planes, sides, vertical, params: BuildParams, sampler: Sampler | None = None,
                 extent: tuple[float, float] | None = None, progress: ProgressFn = None,
                 section_time: float | None = None):
        self.zs = np.asarray(zs, float)
        self.extent = extent
        self.n = len(self.zs) - 1
        self.sides, self.vertical, self.params, self.sampler = sides, vertical, params, sampler
        self.progress = progress
        self.work = 0  # sections sliced between the planes (:meth:`_slice`)
        self._slicing = 0.0  # s spent slicing them
        self._each = section_time  # s per section until some are timed here (the planes' own, if given)
        self._start = time.perf_counter()
        self._planes_c = planes
        if sides == "curved" and sampler is None:
            raise InputError("curved sides need contours between the planes: pass the cloud or a Slicer, "
                             "not plane contours", hint="or use sides='slanted'")
        self.planes_c = planes
        # intermediate heights (fractions of each slab): for curved sides the sections between
        # the planes; otherwise mid-height (prismatoid estimate, vertical prisms) when a slicer is there
        self.fracs = self._fractions(planes)
        self.mid_z = [[self.zs[i] + f * (self.zs[i + 1] - self.zs[i]) for f in self.fracs[i]] for i in range(self.n)]
        mids_c: list[list[list[Contour]]] = [[] for _ in range(self.n)]
        flat = [z for zz in self.mid_z for z in zz]
        if flat:
            got = iter(self._slice(np.array(flat), "the sections between the planes"))
            mids_c = [[next(got) for _ in zz] for zz in self.mid_z]
        all_c = [c for cs in planes for c in cs] + [c for m in mids_c for cs in m for c in cs]
        from ..planning.sections import pole_count

        self.n_poles = pole_count([c for c in all_c if c.closed], params.refit_tolerance, params.max_poles)
        self.notes: list[str] = []
        self.secs, self.parent = [], []
        for i, cs in enumerate(planes):
            s, p = _sections(cs, self.zs[i], self.n_poles, f"layer {i} (z = {self.zs[i]:g} mm)", self.notes)
            self.secs.append(s)
            self.parent.append(p)
        self.mids: list[list[list[Section]]] = []
        self.mid_parent: list[list[list[int | None]]] = []
        for i in range(self.n):
            got = [_sections(cs, z, self.n_poles, f"slab {i} at z = {z:g} mm", self.notes)
                   for z, cs in zip(self.mid_z[i], mids_c[i])]
            self.mids.append([g[0] for g in got])
            self.mid_parent.append([g[1] for g in got])

    def _fractions(self, planes) -> list[list[float]]:
        """Heights, as fractions of each slab, of the sections sliced between its planes.

        Curved sides: ``curved_sections`` per slab, or (``None``) as many as the
        stack needs there: the fourth difference of the sections' equivalent
        radii sqrt(A / pi) over the planes around the slab estimates how far a
        cubic through the planes alone strays ((3/128) |d4|); where that is
        above ``curved_tolerance``, one section (error / 16) or three are added.
        Otherwise the mid-height section (prismatoid estimate, vertical prisms)
        when a slicer is there; ``vertical="outer"`` samples ``outer_samples``.
        """
        p, n = self.params, self.n
        if self.sampler is None:
            return [[] for _ in range(n)]
        if self.sides == "vertical" and self.vertical == "outer":
            m = p.outer_samples - 2
            return [[k / (m + 1) for k in range(1, m + 1)] for _ in range(n)]
        if self.sides != "curved":
            return [[0.5] for _ in range(n)]
        if p.curved_sections is not None:
            m = p.curved_sections
            return [[k / (m + 1) for k in range(1, m + 1)] for _ in range(n)]
        area = np.array([sum(-c.area if c.hole else c.area for c in cs if c.closed) for cs in planes])
        r = np.sqrt(np.maximum(area, 0.0) / np.pi)
        d4 = np.full(n + 1, np.inf)
        gaps = np.diff(self.zs)
        even = np.ptp(gaps) <= 1e-9 * gaps.max()
        if len(r) >= 5 and even:
            d4[2:-2] = np.abs(r[:-4] - 4 * r[1:-3] + 6 * r[2:-2] - 4 * r[3:-1] + r[4:])
        elif len(r) >= 5:  # unequal slabs (thicklayer.planning.adaptive): 24 h^4 x the fourth divided difference
            for c in range(2, len(r) - 2):
                zz, dd = self.zs[c - 2:c + 3], r[c - 2:c + 3]
                for order in range(1, 5):
                    dd = (dd[1:] - dd[:-1]) / (zz[order:] - zz[:-order])
                d4[c] = abs(float(dd[0]))
        out = []
        for i in range(n):
            near = d4[max(0, i - 1):i + 3]
            scale = 1.0 if even else 24.0 * gaps[i] ** 4
            err = 3.0 / 128.0 * scale * (near.max() if len(near) else np.inf)
            m = 0 if err <= p.curved_tolerance else (1 if err <= 16 * p.curved_tolerance else 3)
            out.append([k / (m + 1) for k in range(1, m + 1)])
        return out

    # -- helpers ------------------------------------------------------------------
    def _mid_area(self, i: int) -> float | None:
        if 0.5 not in self.fracs[i]:
            return None
        return material_area(self.mids[i][self.fracs[i].index(0.5)])

    def mid_mismatch(self, i: int) -> str | None:
        """Why slab ``i``'s mid-height section is no section of its pieces, or None.

        Where both planes hold the same number of outer contours and of holes
        and the section half-way between holds another number of either, yet
        the slab's sides are lofted from the planes' contours alone (no curved
        sides, no other section between), the section is not one of the solid
        that is built: a plane through a near-horizontal face, where the
        slicer's section is set by the scan's noise, can gain or lose a loop.
        The prismatoid estimate then rests on a section the sides never pass.
        """
        if self.fracs[i] != [0.5] or self.sides == "curved":
            return None

        def counts(secs):
            return sum(not s.hole for s in secs), sum(s.hole for s in secs)

        ends, mid = counts(self.secs[i]), counts(self.mids[i][0])
        if counts(self.secs[i + 1]) != ends or mid == ends:
            return None
        z = self.mid_z[i][0]
        return (f"its mid-height section (z = {z:g} mm) holds {mid[0]} outer contour(s) and {mid[1]} hole(s), "
                f"its planes {ends[0]} and {ends[1]}")

    def _frustum(self, i: int, comps_outer) -> float:
        """``h/6 (A0 + 4 Am + A1)`` with Am the frustum estimate of each matched region."""
        h = self.zs[i + 1] - self.zs[i]
        am = 0.0
        for lo, up, _ in comps_outer:
            x = sum(self._region_area(i, k) for k in lo)
            y = sum(self._region_area(i + 1, k) for k in up)
            am += (0.5 * (np.sqrt(max(x, 0)) + np.sqrt(max(y, 0)))) ** 2
        return h / 6 * (material_area(self.secs[i]) + 4 * am + material_area(self.secs[i + 1]))

    def prismatoid(self, i: int, comps_outer) -> float:
        """``h/6 (A0 + 4 Am + A1)`` of slab ``i``'s sections (material areas), mm^3.

        With sections at a quarter, half and three quarters of the slab, the
        same rule on each half (composite Simpson); without a mid-height
        section, Am is the frustum estimate of each matched region.
        """
        h = self.zs[i + 1] - self.zs[i]
        a0, a1 = material_area(self.secs[i]), material_area(self.secs[i + 1])
        fr = self.fracs[i]
        if all(any(abs(f - q) < 1e-9 for f in fr) for q in (0.25, 0.5, 0.75)):
            a = [material_area(self.mids[i][[abs(f - q) < 1e-9 for f in fr].index(True)])
                 for q in (0.25, 0.5, 0.75)]
            return h / 12 * (a0 + 4 * a[0] + 2 * a[1] + 4 * a[2] + a1)
        am = self._mid_area(i)
        if am is None:
            return self._frustum(i, comps_outer)
        return h / 6 * (a0 + 4 * am + a1)

    def _covers(self, secs: list[Section], i: int) -> bool:
        """Every outer contour of both planes of slab ``i`` overlaps an outer one of ``secs``."""
        outs = [s for s in secs if not s.hole]
        return all(_best_overlap(p, outs) is not None
                   for p in self.secs[i] + self.secs[i + 1] if not p.hole)

    def _perimeter(self, i: int) -> float:
        pts = [s.polygon(2) for s in self.secs[i] + self.secs[i + 1]]
        return float(sum(np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1).sum() for p in pts))

    def _region_area(self, i: int, k: int) -> float:
        return self.secs[i][k].area - sum(s.area for s, p in zip(self.secs[i], self.parent[i]) if p == k)

    def _match(self, i: int, hole: bool):
        lo_idx = [k for k, s in enumerate(self.secs[i]) if s.hole == hole]
        up_idx = [k for k, s in enumerate(self.secs[i + 1]) if s.hole == hole]
        comps = components([self.secs[i][k] for k in lo_idx], [self.secs[i + 1][k] for k in up_idx],
                           self.zs[i + 1] - self.zs[i])
        out = []
        for lo, up, pairs in comps:
            out.append(([lo_idx[k] for k in lo], [up_idx[k] for k in up],
                        np.array([(lo_idx[a], up_idx[b]) for a, b in pairs], int).reshape(-1, 2)))
        return out

    # -- slicing between the planes ---------------------------------------------------
    def _slice(self, z_values: np.ndarray, what: str) -> list[list[Contour]]:
        """``sampler(z_values)``, each distinct height sliced once, counted in ``work`` and reported
        to ``progress`` (stage ``"planning"``: sections sliced so far, of at most ``max_work``).

        Bounded in time: with ``params.plan_timeout`` set, a batch that would take the planning
        past it (at the time its sections have taken so far) is not sliced; a
        :class:`~thicklayer.errors.LoftError` says how many sections it needed and what to try.
        """
        z = np.asarray(z_values, float)
        if not len(z):
            return []
        _, first, inverse = np.unique(np.round(z, 9), return_index=True, return_inverse=True)
        uniq = z[first]  # each distinct height as it was asked for
        self._afford(len(uniq), what)
        t = time.perf_counter()
        got = self.sampler(uniq)
        self._slicing += time.perf_counter() - t
        self.work += len(uniq)
        report(self.progress, "planning", self.work, max(self.work, self.max_work()))
        return [got[k] for k in inverse.ravel()]

    def _afford(self, count: int, what: str) -> None:
        """Raise the planner's :class:`~thicklayer.errors.LoftError` if slicing ``count`` more
        sections, at the time each has taken so far, would take planning past ``plan_timeout``."""
        limit = self.params.plan_timeout
        each = self._slicing / self.work if self.work else self._each
        if limit is None or not each or not count:
            return
        spent = time.perf_counter() - self._start
        if spent + each * count > limit:
            raise LoftError(self._too_slow(what, count, each, spent, limit), hint=self._try_instead())

    def _bisection_work(self, brackets, what: str) -> None:
        """Before a bisection of ``cap_steps`` steps: the sections it slices at most (states that
        share a starting bracket share their slices), checked against the time left."""
        n, b = len(brackets), len({(round(lo, 9), round(hi, 9)) for lo, hi in brackets})
        self._afford(sum(min(n, b * 2 ** k) for k in range(self.params.cap_steps)), what)

    def max_work(self) -> int:
        """An upper bound of the sections :meth:`plan` slices between the planes.

        Per slab: its intermediate sections (``fracs``), two for the prisms of
        vertical sides, and, for each kind of end the bisections place, ``2**cap_steps
        - 1`` per bracket it starts from: caps ending up, caps ending down and
        both ends of contours inside the slab start from an interval between
        consecutive heights of the slab's sections, splits and merges from a
        pair of them. States sharing a bracket share its slices, so the bound
        does not grow with the number of contours.
        """
        tree = 2 ** self.params.cap_steps - 1
        if self.sampler is None:
            return 0
        # caps up, caps down, two ends inside: one bracket per interval between the slab's heights;
        # splits: one per pair of its heights (sections like neither side are passed over)
        return int(sum(len(f) + 2 + (4 * (len(f) + 1) + (len(f) + 2) * (len(f) + 1) // 2) * tree
                       for f in self.fracs))

    def _too_slow(self, what: str, count: int, each: float, spent: float, limit: float) -> str:  # noqa: PLR0913
        busiest = max(range(len(self._planes_c)), key=lambda k: len(self._planes_c[k]))
        cs = self._planes_c[busiest]
        crowd = (f"; the busiest plane, z = {self.zs[busiest]:g} mm, has {len(cs)} contour(s), "
                 f"{sum(not c.closed for c in cs)} of them open") if cs else ""
        return (f"planning the slabs: {what} need up to {count} more section(s) between the planes, at "
                f"{each:.2g} s each; {self.work} sliced, {spent:.0f} s spent already, and the limit is "
                f"{limit:g} s (BuildParams.plan_timeout){crowd}")

    @staticmethod
    def _try_instead() -> str:
        return ("the planes cut the surface where it is nearly parallel to them, or the scan is too noisy there: "
                "try a thicker layer or another layer count, another start height, or another build axis "
                "(slice the cloud first to see its contours); or raise plan_timeout")

    # -- caps -------------------------------------------------------------------------
    def _resolution(self, i: int) -> float:
        """How close the bisection in slab ``i`` brackets a height, mm."""
        return (self.zs[i + 1] - self.zs[i]) / 2 ** self.params.cap_steps

    def _find_ends(self, requests):
        """Where each vanishing section ends. ``requests``: (slab, plane section, direction +1/-1).

        Returns, per request, the sections beyond the plane in order away from
        it (intermediate sections that still continue it, then the end section
        found by bisection; the side ends, with a flat cap, at the last one)
        and whether any was seen (else the end is a guess: the contour shrunk
        by half, half-way to where it was missed).

        An intermediate section that misses the contour while one farther
        from the plane still continues it did not see the end: the slicer
        lost the contour there (an outer it could not fit makes the holes in
        it outers), and it is passed over with a note, as chains pass over
        the sections that do not follow them.
        """
        state = []
        for i, sec, d in requests:
            zp = self.zs[i] if d > 0 else self.zs[i + 1]
            zq = self.zs[i + 1] if d > 0 else self.zs[i]
            members, last, lo, hi = [], sec, zp, zq
            order = list(range(len(self.fracs[i])) if d > 0 else range(len(self.fracs[i]) - 1, -1, -1))
            for n, f in enumerate(order):
                hit = self._continued(last, i, f)
                if hit is None:
                    on = next((g for g in order[n + 1:] if self._continued(last, i, g) is not None), None)
                    if on is not None:
                        self.notes.append(f"slab {i} at z = {self.mid_z[i][f]:g} mm: the section misses "
                                          f"{sec.label}, which the section at z = {self.mid_z[i][on]:g} mm "
                                          "continues; passed over (the slicer lost a contour there)")
                        continue
                    hi = self.mid_z[i][f]
                    break
                last, lo = hit, self.mid_z[i][f]
                members.append(hit)
            state.append({"members": members, "last": last, "lo": lo, "hi": hi, "end": None, "label": sec.label})
        self._bisect(state)
        results = []
        for (i, sec, d), s in zip(requests, state):
            # the end (found only by bisection) lies between the last height
            # seen and the first missed: the cap goes half-way, not at the
            # near end of the bracket (which left every end up to a step short)
            end = None if s["end"] is None else s["end"].at(0.5 * (s["lo"] + s["hi"]))
            members = s["members"] + ([end] if end is not None else [])
            seen = bool(members)
            if not seen:  # vanishes before anything was seen: half-size contour half-way to there
                zp = self.zs[i] if d > 0 else self.zs[i + 1]
                members = [sec.scaled(0.5, zp + 0.5 * (s["hi"] - zp))]
            results.append((members, seen))
        return results

    def _bisect(self, state) -> None:
        """``cap_steps`` bisections of each state's bracket [``lo`` (seen), ``hi`` (missed)]:
        ``last`` and ``end`` become the last section found continuing it (one that overlaps it
        most and encloses at most the state's ``max_area``, if it has one), ``lo`` and ``hi`` the
        bracket's new ends. All states step together; states that share a bracket share its
        slices (:meth:`_slice`), so a slab's ends cost at most ``2**cap_steps - 1`` slices per
        bracket they start from, however many contours end there."""
        if self.sampler is None or not state:
            return
        self._bisection_work([(s["lo"], s["hi"]) for s in state], f"the ends of {len(state)} contour(s)")
        for _ in range(self.params.cap_steps):
            zq = np.array([0.5 * (s["lo"] + s["hi"]) for s in state])
            for s, z, cs in zip(state, zq, self._slice(zq, f"the ends of {len(state)} contour(s)")):
                last = s["last"]
                cand = [_untangled(Section.from_contour(c, z, self.n_poles, f"{s['label']}: end at z = {z:g} mm"),
                                   c, self.n_poles, self.notes)
                        for c in cs if c.closed and bool(c.hole) == last.hole]
                hit = _best_overlap(last, cand)
                if hit is None or hit.area > s.get("max_area", np.inf):
                    s["hi"] = z
                else:
                    s["last"], s["lo"], s["end"] = hit, z, hit

    def _continued(self, last: Section, i: int, f: int) -> Section | None:
        """The section of slab ``i``'s intermediate height ``f`` that continues ``last``, if any."""
        return _best_overlap(last, [s for s in self.mids[i][f] if s.hole == last.hole])

    def _find_splits(self, splits) -> dict:
        """Where contours that split or merge inside a slab change topology.

        For each component (``hole``, slab ``i``, lower indices, upper indices)
        the height ``z_s`` is bracketed by bisection between the last height
        whose sections match the lower contours one to one and the first whose
        sections match the upper ones (intermediate sections first, then
        ``cap_steps`` slices). Lower sides run up to ``z_s`` (the last lower-like
        section is placed there), upper sides start at ``z_s``; flat faces at
        ``z_s`` close the step between them and the kernel fuses the pieces.
        Without a slicer ``z_s`` is mid-slab and the pieces are vertical there.

        A slice like neither side (the saddle where two loops touch, or a base
        that is nearly flat, which the planes cut at a tangent into fragments)
        says nothing of which sides belong there: the sides of the smaller
        contours (less enclosed area, the smaller guess) are the ones carried
        across it, and bisection goes on on the other side of it. Where the
        sides so carried run over more than the bisection's resolution, a
        note says so.

        Returns ``{(hole, plane, k, direction): [sections beyond the plane]}``
        and, for the same keys, ``(z_seen, z_s)``: the height of the last
        section seen like that contour, which was moved to ``z_s`` (the
        side is extrapolated from it over the rest of the way).
        """
        state = []
        for hole, i, lo, up in splits:
            low = [self.secs[i][k] for k in lo]
            upp = [self.secs[i + 1][k] for k in up]
            st = {"lo": self.zs[i], "hi": self.zs[i + 1], "below": [], "above": [], "low": low, "upp": upp,
                  "carry": "lo" if sum(s.area for s in low) < sum(s.area for s in upp) else "hi"}
            for f, z in enumerate(self.mid_z[i]):
                cand = [c for c in self.mids[i][f] if c.hole == hole]
                if st["above"] and z > st["hi"]:
                    # above the first section like the upper contours: more sections of their sides
                    # (else a curved side would span from there to the plane through nothing)
                    kind, m = self._like(st, cand)
                    if kind == "above":
                        st["above"].append(m)
                else:
                    self._classify(st, cand, z)
            state.append(st)
        if self.sampler is not None and state:
            self._bisection_work([(st["lo"], st["hi"]) for st in state], "where contours split or merge")
            for _ in range(self.params.cap_steps):
                zq = np.array([0.5 * (st["lo"] + st["hi"]) for st in state])
                for st, z, cs, (hole, *_r) in zip(state, zq, self._slice(zq, "where contours split or merge"),
                                                  splits):
                    cand = [_untangled(Section.from_contour(c, z, self.n_poles, f"split at z = {z:g} mm"),
                                       c, self.n_poles, self.notes)
                            for c in cs if c.closed and bool(c.hole) == hole]
                    if self._classify(st, cand, z) is None:
                        st[st["carry"]] = z  # neither: the smaller contours' sides are carried across it
        out, seen = {}, {}
        for (hole, i, lo, up), st in zip(splits, state):
            zs_ = st["hi"] if self.sampler is not None else 0.5 * (self.zs[i] + self.zs[i + 1])
            if not (self.zs[i] < zs_ < self.zs[i + 1]):
                zs_ = 0.5 * (st["lo"] + self.zs[i + 1]) if zs_ >= self.zs[i + 1] else 0.5 * (self.zs[i] + st["hi"])
            for j, k in enumerate(lo):
                secs = [m[j] for m in st["below"] if m[0].z < zs_]
                last = secs[-1] if secs else st["low"][j]
                out[(hole, i, k, +1)] = secs[:-1] + [last.at(zs_)]
                seen[(hole, i, k, +1)] = (last.z, zs_)
            for j, k in enumerate(up):
                secs = [m[j] for m in st["above"] if m[0].z >= zs_]
                first = secs[0] if secs else st["upp"][j]
                if first.z > zs_:
                    secs = [first.at(zs_)] + secs[1:]
                out[(hole, i + 1, k, -1)] = secs
                seen[(hole, i + 1, k, -1)] = (first.z, zs_)
            below = max(seen[(hole, i, k, +1)][0] for k in lo)
            above = min(seen[(hole, i + 1, k, -1)][0] for k in up)
            if self.sampler is not None and above - below > self._resolution(i):
                what = "hole(s)" if hole else "contour(s)"
                carried = (f"the sides of the {len(lo)} below (the smaller) are carried up" if st["carry"] == "lo"
                           else f"the sides of the {len(up)} above (the smaller) are carried down")
                self.notes.append(f"slab {i} (z {self.zs[i]:g} to {self.zs[i + 1]:g} mm): no section between z = "
                                  f"{below:g} and {above:g} mm matches the {len(lo)} {what} below or the {len(up)} "
                                  f"above, which {'split' if len(up) > len(lo) else 'merge'} there; {carried} "
                                  f"to z = {zs_:g} mm")
        return out, seen

    def _carry_holes(self, reqs, ends, seen) -> dict:
        """Holes that end with the side they are in, where that side meets a split.

        A side next to a split runs to ``z_s``; below its last section seen
        like its contour (above, for a lower side) it is that section, moved
        to ``z_s`` (:meth:`_find_splits`). A hole in it that the sections lose
        no farther from ``z_s`` than that section, or than the bisection's
        resolution ``h / 2**cap_steps`` (to which both heights are known),
        ends with the side, as a hole that vanishes in a cap slab ends the
        piece (the bottom of a ring): it runs on to ``z_s`` the same way,
        its section there moved to ``z_s``, and is open on the face there.
        Capped where the sections lost it instead, it would leave a floor a
        fraction of a millimetre thick under it, and a cavity open to below
        (the inside of a hollow statue on its base, a cup on feet) would be
        sealed. A hole lost farther up, while its side was still seen, has a
        floor and keeps it; one that goes on past ``z_s`` reaches the face
        anyway.

        Returns ``{(True, plane, k, direction): [sections beyond the plane]}``
        for the holes carried on; each leaves a note.
        """
        out = {}
        for (i, sec, d, key), (members, any_seen) in zip(reqs, ends):
            hole, plane, k, _ = key
            p = self.parent[plane][k] if hole else None
            if not any_seen or p is None or (False, plane, p, d) not in seen:
                continue
            z_seen, z_s = seen[(False, plane, p, d)]
            res = self._resolution(i)
            short = d * (z_s - members[-1].z)  # how far short of z_s the hole was last seen
            if not (1e-9 < short <= max(res, d * (z_s - z_seen)) + 1e-9):
                continue
            before = [m for m in members if d * (m.z - z_seen) < -1e-9]
            rest = members[len(before):]
            anchor = rest[0] if rest else before.pop()
            out[key] = before + [anchor.at(z_s)]
            side = "" if abs(z_seen - z_s) <= 1e-9 else f", its contour last seen at z = {z_seen:g} mm"
            self.notes.append(f"slab {i} (z {self.zs[i]:g} to {self.zs[i + 1]:g} mm): {sec.label}, a hole, is "
                              f"last seen at z = {members[-1].z:g} mm, {short:.3g} mm short of z = {z_s:g} mm where "
                              f"its contour {'merges with' if d < 0 else 'splits into'} others and its side ends"
                              f"{side}; it ends with the side, open there, not capped")
        return out

    @staticmethod
    def _like(st, cand):
        """``("below", sections)`` or ``("above", sections)``, ``cand`` (sections at one height)
        matched one to one to the lower or upper contours, or ``(None, None)`` if like neither."""
        rel = [c for c in cand if _best_overlap(c, st["low"] + st["upp"]) is not None]
        # like one side: one to one with its contours, and covering every contour of the other
        # side (a section at the saddle that sees only one of two touching loops is neither)
        for kind, this, other in (("below", st["low"], st["upp"]), ("above", st["upp"], st["low"])):
            m = _one_to_one(this, rel)
            if m is not None and all(_best_overlap(u, rel) is not None for u in other):
                return kind, m
        return None, None

    @classmethod
    def _classify(cls, st, cand, z):
        """Record ``cand`` (sections at ``z``) as lower-like or upper-like; None if neither."""
        if not (st["lo"] < z < st["hi"]):
            return None
        kind, m = cls._like(st, cand)
        if kind == "below":
            st["lo"] = z
            st["below"].append(m)
        elif kind == "above":
            st["hi"] = z
            st["above"].insert(0, m)
        return kind

    # -- contours a plane lost ------------------------------------------------------
    #: Share of the material just below and just above a plane that the plane must miss, on both
    #: sides and in the same place, for its contours to count as lost (:meth:`_recover_lost`).
    LOST_SHARE = 0.05

    def _recover_lost(self) -> None:
        """Put back on the planes the contours the slicer lost there.

        On a plane exactly at a saddle (where two loops touch: a torus on its
        side at ``|z| = R - r``, where its two sections merge into one) the
        slicer can find no section, or only one of the two loops, while
        sections a hair below and above it are clean. A contour of a
        neighbouring plane then vanishes in the slab next to the plane, as if
        the part ended there: it falls apart into bodies (or its ring is cut
        open) at a slit of the bisection's resolution, and nothing else says so.

        A plane ``p`` is looked at where an outer contour of plane ``p - 1``
        that vanishes in slab ``p - 1`` overlaps (seen along z) the material
        of plane ``p + 1``, or one of plane ``p + 1`` that vanishes in slab
        ``p`` that of plane ``p - 1``: the part goes on across the plane. The
        cloud is sliced at ``z_p`` minus and plus a fraction of the bisection's
        resolution; if the material there that plane ``p`` misses, below and
        above, overlaps in more than ``LOST_SHARE`` of it, the plane lost
        contours. The sections of the side with the more material (the union,
        at a saddle) that overlap what it missed, with their holes, replace
        the plane's outer contours they overlap (moved to ``z_p``), with a
        note; the matching and the splits then run across the plane as on
        any other.
        """
        if self.sampler is None or self.n < 2:
            return
        todo = []
        for p in range(1, self.n):
            ends = [(self.secs[p - 1][k], p + 1) for lo, up, _ in self._match(p - 1, False) if lo and not up
                    for k in lo]
            ends += [(self.secs[p + 1][k], p - 1) for lo, up, _ in self._match(p, False) if up and not lo
                     for k in up]
            if any(not (region(sec) ^ _material(self.secs[q])).is_empty() for sec, q in ends):
                todo.append(p)
        for frac in (0.125, 0.5, 1.0):  # as close to the plane as the slicer is clean there
            if not todo:
                break
            eps = [frac * min(self._resolution(p - 1), self._resolution(p)) for p in todo]
            zq = np.array([z for p, e in zip(todo, eps) for z in (self.zs[p] - e, self.zs[p] + e)])
            got = self.sampler(zq)
            todo = [p for m, p in enumerate(todo) if not self._put_back(p, got[2 * m:2 * m + 2], zq[2 * m:2 * m + 2])]

    def _put_back(self, p: int, got: list[list[Contour]], zq: np.ndarray) -> bool:
        """Put the contours lost on plane ``p`` back from the slices ``got`` at ``zq`` (just below and
        above it), if both show them (:meth:`_recover_lost`); whether they did."""
        probes = []
        for cs, z in zip(got, zq):
            if not cs or not all(c.closed for c in cs):
                return False
            secs, parent = _sections(cs, z, self.n_poles, f"layer {p} (z = {self.zs[p]:g} mm) lost contour, "
                                     f"seen at z = {z:g} mm", self.notes)
            probes.append((secs, parent, z))
        here = _material(self.secs[p])
        missed = [_material(secs) - here for secs, _, _ in probes]
        lost = missed[0] ^ missed[1]
        if lost.area() <= self.LOST_SHARE * min(_material(secs).area() for secs, _, _ in probes):
            return False  # nothing lost here (the part may end next to the plane): look farther out
        secs, parent, z = max(probes, key=lambda pr: material_area(pr[0]))
        new = [k for k, s in enumerate(secs) if not s.hole and not (region(s) ^ lost).is_empty()]
        new += [k for k, s in enumerate(secs) if s.hole and parent[k] in new]
        put = [secs[k] for k in new]
        gone = {k for k, s in enumerate(self.secs[p]) if not s.hole and _best_overlap(s, put) is not None}
        gone |= {k for k, q in enumerate(self.parent[p]) if q in gone}
        old = [k for k in range(len(self.secs[p])) if k not in gone]
        kept = {k: n for n, k in enumerate(old)}  # new index of a kept contour of the plane
        added = {k: len(old) + n for n, k in enumerate(new)}  # and of a section put on it
        self.secs[p] = [self.secs[p][k] for k in old] + [s.at(self.zs[p]) for s in put]
        self.parent[p] = [None if self.parent[p][k] is None else kept.get(self.parent[p][k]) for k in old] + \
            [None if parent[k] is None else added[parent[k]] for k in new]
        self.notes.append(f"layer {p} (z = {self.zs[p]:g} mm): the slicer lost {lost.area():.4g} mm^2 of the "
                          f"section that the slices just below and above it show (a saddle on the plane?); "
                          f"{len(gone)} of its contours replaced by {len(put)} sliced at z = {z:g} mm, "
                          "moved onto the plane")
        return True

    # -- main -------------------------------------------------------------------------
    def plan(self) -> list[SlabPlan]:
        """Plans of every slab, bottom to top (``self.notes`` says what was repaired or guessed)."""
        if self.sides == "vertical":
            return [self._vertical(i) for i in range(self.n)]
        self._recover_lost()
        deg = 3 if self.sides == "curved" else 1
        comps = {hole: [self._match(i, hole) for i in range(self.n)] for hole in (False, True)}
        # cap requests
        reqs = []
        for hole in (False, True):
            for i in range(self.n):
                for lo, up, pairs in comps[hole][i]:
                    if lo and not up:
                        reqs.extend((i, self.secs[i][k], +1, (hole, i, k, +1)) for k in lo)
                    elif up and not lo:
                        reqs.extend((i, self.secs[i + 1][k], -1, (hole, i + 1, k, -1)) for k in up)
        ends = self._find_ends([(a, b, c) for a, b, c, _ in reqs])
        end_of = {key: e[0] for (_, _, _, key), e in zip(reqs, ends)}
        splits = [(hole, i, lo, up) for hole in (False, True) for i in range(self.n)
                  for lo, up, _ in comps[hole][i] if lo and up and len(lo) + len(up) > 2]
        split_ends, seen = self._find_splits(splits)
        end_of.update(split_ends)
        end_of.update(self._carry_holes(reqs, ends, seen))
        chains, chain_of = self._chains(comps, end_of, deg)
        plans = [self._slab(i, comps, chains, chain_of) for i in range(self.n)]
        for i, plan in enumerate(plans):
            why = self.mid_mismatch(i)
            if why is not None:
                plan.alternative = (self._frustum(i, comps[False][i]), why)
        return plans

    def _chains(self, comps, end_of, deg):
        """Sections of every chain; chain_of[(hole, plane, k)] = chain index."""
        members: list[list[Section]] = []
        chain_of: dict = {}
        use_mids = self.sides == "curved"
        for hole in (False, True):
            for i in range(self.n):
                for lo, up, pairs in comps[hole][i]:
                    if len(lo) == 1 and len(up) == 1:
                        b, t = lo[0], up[0]
                        key = (hole, i, b)
                        if key not in chain_of:
                            chain_of[key] = len(members)
                            members.append([self.secs[i][b]])
                        c = chain_of[key]
                        if use_mids:
                            for f in range(len(self.fracs[i])):
                                cand = [s for s in self.mids[i][f] if s.hole == hole]
                                hit = _best_overlap(self.secs[i][b], cand)
                                if hit is not None and _best_overlap(self.secs[i + 1][t], cand) is hit \
                                        and _unique_overlap(hit, [s for s in self.secs[i + 1] if s.hole == hole]) \
                                        and _unique_overlap(hit, [s for s in self.secs[i] if s.hole == hole]):
                                    members[c].append(hit)
                        members[c].append(self.secs[i + 1][t])
                        chain_of[(hole, i + 1, t)] = c
                    else:  # caps, splits, merges: lower sides run up to their end, upper ones start at theirs
                        for b in lo:
                            key = (hole, i, b)
                            if key not in chain_of:
                                chain_of[key] = len(members)
                                members.append([self.secs[i][b]])
                            members[chain_of[key]].extend(end_of[key + (+1,)])
                        for t in up:
                            key = (hole, i + 1, t)
                            if key not in chain_of:
                                chain_of[key] = len(members)
                                members.append(list(end_of[key + (-1,)]) + [self.secs[i + 1][t]])
        chains: list[Chain | None] = []
        for m in members:
            m = _dedupe(m)
            if len(m) < 2:
                chains.append(None)
                continue
            chains.append(Chain(m, deg, self.params.twist_tolerance, refit_tolerance=self.params.refit_tolerance,
                                planes=self.zs, simple=_sound))
        return chains, chain_of

    def _slab(self, i, comps, chains, chain_of) -> SlabPlan:
        z0, z1 = self.zs[i], self.zs[i + 1]
        label = f"slab {i} (z {z0:g} to {z1:g} mm)"
        specs: list[SolidSpec] = []
        topology = False
        # the hole chains of this slab, by the outer (plane, index) they sit in
        holes_in: dict = {}
        for lo, up, _ in comps[True][i]:
            for plane, ks in ((i, lo), (i + 1, up)):
                for k in ks:
                    ch = chains[chain_of[(True, plane, k)]]
                    got = holes_in.setdefault((plane, self.parent[plane][k]), [])
                    if ch is not None and all(ch is not g for g in got):
                        got.append(ch)
        for lo, up, _ in comps[False][i]:
            holes = []
            for o in [(i, k) for k in lo] + [(i + 1, k) for k in up]:
                holes += [h for h in holes_in.get(o, []) if all(h is not g for g in holes)]
            if len(lo) == 1 and len(up) == 1:
                ch = chains[chain_of[(False, i, lo[0])]]
                sides, kind = [(ch, z0, z1, z0)], "loft"
                if not _sound(ch.segment(z0, z1)):
                    raise LoftError(f"{label}: the side from {ch.sections[0].label} crosses itself "
                                    "between the planes (contours too different to loft)",
                                    hint="try a smaller layer height or sides='vertical'")
            elif len(lo) + len(up) == 1:
                ch = chains[chain_of[(False, i, lo[0])]] if lo else chains[chain_of[(False, i + 1, up[0])]]
                za, zb = (z0, ch.z1) if lo else (ch.z0, z1)
                # holes that vanish in this slab too end the piece with them: the top of a ring
                # closes outer and hole together (a slicer that loses the thin hole first would
                # otherwise cap it with a disc and change the genus)
                for h in holes:
                    if lo and z0 + 1e-9 < h.z1 < zb and h.z0 <= z0 + 1e-9:
                        zb = h.z1
                    elif up and za < h.z0 < z1 - 1e-9 and h.z1 >= z1 - 1e-9:
                        za = h.z0
                sides, kind = [(ch, za, zb, z0 if lo else z1)], "cap"
            else:
                sides = [(chains[chain_of[(False, i, k)]], z0, None, z0) for k in lo]
                sides += [(chains[chain_of[(False, i + 1, k)]], None, z1, z1) for k in up]
                sides = [(c, c.z0 if a is None else a, c.z1 if b is None else b, p) for c, a, b, p in sides]
                kind = "split"
            topology |= kind != "loft"
            adds = []
            for ch, za, zb, plane in sides:
                adds += self._pieces(ch, za, zb, plane, holes, label)
            specs.append(SolidSpec(adds, label, kind))
        # the end slabs hold the part's ends: their outer plane cuts the scan at its extreme,
        # where the section says little about the volume (checked as a note, not an error)
        topology |= i in (0, self.n - 1)
        # a contour that the sections between the planes show but neither plane does (it
        # appears and ends inside the slab: a bump, an island) is built from where it appears to
        # where it vanishes, or, where it cannot be, named in a note; the volume check is a note
        on_planes = max(sum(not s.hole for s in self.secs[i]), sum(not s.hole for s in self.secs[i + 1]))
        inside = [(z, sum(not s.hole for s in secs) - on_planes) for z, secs in zip(self.mid_z[i], self.mids[i])]
        inside = [(z, k) for z, k in inside if k > 0]
        if inside and not topology:
            topology = True
            specs += self._inside_slab(i, specs, label, inside[0])
        used = [chains[c] for (_, plane, _), c in chain_of.items() if plane in (i, i + 1)]
        pairings = [p for c in {id(c): c for c in used if c is not None}.values()
                    if (p := c.pairing(z0, z1)) is not None]
        return SlabPlan(i, z0, z1, specs, self.prismatoid(i, comps[False][i]), topology,
                        perimeter=self._perimeter(i), pairings=pairings)

    def _inside_slab(self, i: int, specs: list[SolidSpec], label: str, first: tuple[float, int]) -> list[SolidSpec]:
        """Solids of the outer contours that the sections between slab ``i``'s planes show but
        neither plane does (no plane contour overlaps them most).

        Each is followed through consecutive intermediate sections, and its ends
        found by bisection (``cap_steps``, as a cap's) towards the heights where it
        was missed, among contours no more than twice its largest section's area
        (not the body it may merge into there); its side runs through those
        sections (ruled, or C2 for curved sides) and flat caps close it. One
        inside the other pieces' material needs no solid; one that crosses the
        material of one solid of the slab (a bump on its side) is fused with it:
        that solid becomes a :class:`FusedSpec` (in ``specs``, in place). One
        that crosses several, that the bisection never saw beyond one section,
        or whose side crosses itself is not built: the note of ``first``
        (height, count) says so.
        """
        z0, z1 = self.zs[i], self.zs[i + 1]
        planes = [s for s in self.secs[i] + self.secs[i + 1] if not s.hole]
        tracks: list[tuple[int, list[Section]]] = []  # (index of its last height, sections)
        for f, secs in enumerate(self.mids[i]):
            outs = [s for s in secs if not s.hole]
            claimed = {id(_best_overlap(p, outs)) for p in planes}
            for s in outs:
                if id(s) in claimed:
                    continue
                t = next((t for t in tracks if t[0] == f - 1 and _best_overlap(t[1][-1], [s]) is not None), None)
                if t is None:
                    tracks.append((f, [s]))
                else:
                    tracks[tracks.index(t)] = (f, t[1] + [s])
        built, failed, fused = [], [], []
        deg = 3 if self.sides == "curved" else 1
        ends = []
        for f_last, secs in tracks:
            f_first = f_last - len(secs) + 1
            big = 2 * max(s.area for s in secs)
            down = {"last": secs[0], "lo": secs[0].z, "hi": self.mid_z[i][f_first - 1] if f_first else z0,
                    "end": None, "label": secs[0].label, "max_area": big}
            up = {"last": secs[-1], "lo": secs[-1].z,
                  "hi": self.mid_z[i][f_last + 1] if f_last + 1 < len(self.mid_z[i]) else z1,
                  "end": None, "label": secs[-1].label, "max_area": big}
            ends.append((down, up))
        self._bisect([s for pair in ends for s in pair])  # all tracks together: shared brackets, shared slices
        for (f_last, secs), (down, up) in zip(tracks, ends):
            members = _dedupe([m for m in (down["end"], *secs, up["end"]) if m is not None])
            why = self._inside_solid(members, specs, deg, label)
            if isinstance(why, SolidSpec):
                built.append((why, members[0].z, members[-1].z))
            elif isinstance(why, tuple):
                fused.append((*why, members[0].z, members[-1].z))
            elif why:
                failed.append(why)
        what = f"{label}: {first[1]} contour(s) at z = {first[0]:g} mm lie on neither plane (they appear and end " \
               "inside the slab)"
        for spec, a, b in built:
            self.notes.append(f"{what}; built from z {a:g} to {b:g} mm, capped")
        for k, piece, a, b in fused:
            sp = specs[k]
            alone = sp.alone if isinstance(sp, FusedSpec) else sp
            note = f"{what}; built from z {a:g} to {b:g} mm, capped, fused with the slab's piece {k + 1} of " \
                   f"{len(specs)} ({alone.kind})"
            if isinstance(sp, FusedSpec):
                self.notes.remove(sp.note)
                note = sp.note + f"; and from z {a:g} to {b:g} mm"
            specs[k] = FusedSpec(sp.adds + [piece], sp.label, "split" if alone.kind == "split" else "cap",
                                 alone=alone, note=note)
            self.notes.append(note)
        for why in failed:
            self.notes.append(f"{what} and {why}; thinner slabs would catch them")
        if not built and not failed and not fused:
            self.notes.append(f"{what} and lie inside the slab's other pieces: no solid of their own")
        return [spec for spec, _, _ in built]

    def _inside_solid(self, members: list[Section], specs: list[SolidSpec], deg: int, label: str):
        """The solid of one contour inside a slab (:meth:`_inside_slab`), None if it lies inside
        the other pieces, (index of the spec, piece) if it crosses one spec's material (and no hole
        of it at its heights), or why it is not built."""
        if len(members) < 2:
            return "are not built (seen at one height only)"
        za, zb = members[0].z, members[-1].z
        # the other pieces' material at the contour's heights: inside it, outside it, or across it
        pieces = [p for sp in specs for p in sp.adds]
        inside, crosses = True, False
        for m in members:
            mat, r = _pieces_material(pieces, m.z), region(m)
            out = (r - mat).area()
            inside &= out < 1e-3 * r.area()
            crosses |= (r ^ mat).area() > 1e-6 * r.area()
        if inside:
            return None
        target = None
        if crosses:
            # it crosses one solid's material only: fused with that solid (kernel.occ, kernel.mesh)
            hit = [k for k, sp in enumerate(specs) if any(_crosses(m, sp.adds) for m in members)]
            if len(hit) != 1 or any(h.z0 < zb and h.z1 > za for p in specs[hit[0]].adds for h in p.holes):
                return "are not built (they cross the slab's other pieces)"
            target = hit[0]
        try:
            ch = Chain(members, deg, self.params.twist_tolerance)
            seg = ch.segment(za, zb)
        except LoftError:
            return "are not built (their sections do not loft)"
        if not _sound(seg):
            return "are not built (their side crosses itself)"
        where = f"{label} contour inside at z {za:g} to {zb:g} mm"
        if target is not None:
            return target, PieceSpec(seg, [], where)
        return SolidSpec([PieceSpec(seg, [], where)], where, "cap")

    def _pieces(self, ch: Chain, za: float, zb: float, plane: float, holes: list[Chain], label: str):
        """The pieces of one outer side between ``za`` and ``zb``, with the holes inside it.

        A hole that starts or ends between ``za`` and ``zb`` splits the piece
        there: below and above, pieces with and without that hole touch on
        the plane of its end (no boolean needed, nothing cut).
        """
        mine = []
        for h in holes:
            a, b = max(za, h.z0), min(zb, h.z1)
            if b - a <= 1e-9:
                continue
            zm = 0.5 * (a + b)
            inner = CrossSection([h.segment(a, b).curve_points(zm, 2)[::-1]])
            outer = CrossSection([ch.segment(za, zb).curve_points(zm, 2)])
            if (inner ^ outer).area() > 0.5 * inner.area():
                mine.append((h, a, b))
        levels = sorted({za, zb} | {z for _, a, b in mine for z in (a, b)})
        pieces = []
        for a, b in zip(levels[:-1], levels[1:]):
            outer = self._robust(ch.segment(a, b), plane if a == za or b == zb else a, label)
            faces = [h.segment(a, b) for h, ha, hb in mine if ha <= a + 1e-9 and hb >= b - 1e-9]
            fit = _inside_faces(outer, faces)
            for f, ok in zip(faces, fit):
                if not ok:
                    self.notes.append(f"{label}: a hole between z = {a:g} and {b:g} mm runs outside its "
                                      "contour or into another hole; left out of that piece")
            pieces.append(PieceSpec(outer, [f for f, ok in zip(faces, fit) if ok], label))
        return pieces

    def _robust(self, patch: SidePatch, plane: float, label: str) -> SidePatch:
        """``patch``, or, if its sections cross themselves between its ends (a cap or split side
        towards a contour too unlike the one on the plane), a vertical side on the plane's
        contour over the same heights (with a note)."""
        if _sound(patch):
            return patch
        where = (f"{label}: a side from z = {plane:g} mm to the {'end' if plane == patch.z0 else 'start'} "
                 f"at {patch.z1 if plane == patch.z0 else patch.z0:g} mm")
        a, b = patch.row(patch.z0), patch.row(patch.z1)
        if patch.v_degree > 1:
            p = SidePatch(np.stack([a, b]), np.array([patch.z0, patch.z0, patch.z1, patch.z1]), 1,
                          patch.z0, patch.z1, patch.hole, patch.u_degree, patch.u_rows, patch.u_knots)
            if _sound(p):
                self.notes.append(f"{where} overshot; made ruled")
                return p
        self.notes.append(f"{where} crossed itself; made vertical")
        p = prism(patch.row(plane), patch.z0, patch.z1, patch.hole, patch.u_degree, patch.u_knots)
        p.u_rows = patch.u_rows
        return p

    # -- vertical -----------------------------------------------------------------------
    def _vertical(self, i: int) -> SlabPlan:
        """Prisms: of the mid-height sections (exact), or of the region that encloses the slab's sections."""
        z0, z1 = self.zs[i], self.zs[i + 1]
        label = f"slab {i} (z {z0:g} to {z1:g} mm)"
        comps = self._match(i, False)
        # the prisms of the end slabs stop where the part does: a grid off the part (z_start)
        # leaves the first and last slab partly empty, and a full-height prism there overshot it
        pz0, pz1 = z0, z1
        if self.extent is not None:
            pz0, pz1 = max(z0, self.extent[0]), min(z1, self.extent[1])
            if pz1 <= pz0:
                pz0, pz1 = z0, z1
            elif pz1 - pz0 < (z1 - z0) - 1e-6:
                self.notes.append(f"{label}: the part runs from z {pz0:g} to {pz1:g} mm of it; "
                                  f"its prisms stop there, of the contours at z = {0.5 * (pz0 + pz1):g} mm")
        if self.vertical == "mid" and 0.5 in self.fracs[i]:
            f = self.fracs[i].index(0.5)
            secs, parent = self.mids[i][f], self.mid_parent[i][f]
            if (pz0, pz1) != (z0, z1) and self.sampler is not None:
                # the prism of the section half-way up the part's share of the slab
                zm = 0.5 * (pz0 + pz1)
                secs, parent = _sections(self._slice(np.array([zm]), "an end slab's prism")[0], zm, self.n_poles,
                                         f"slab {i} at z = {zm:g} mm", self.notes)
            if not self._covers(secs, i):
                # a mid-height slice that misses a contour both planes see (a saddle exactly there):
                # slice a little higher instead
                z = pz0 + 0.6 * (pz1 - pz0)
                secs, parent = _sections(self._slice(np.array([z]), "a prism's section")[0], z, self.n_poles,
                                         f"slab {i} at z = {z:g} mm", self.notes)
                self.notes.append(f"{label}: the mid-height contours miss part of the slab; "
                                  f"prisms of the contours at z = {z:g} mm instead")
            if not self._covers(secs, i):
                # still not: add the plane contours nothing covers (a piece ending inside the slab)
                outs = [s for s in secs if not s.hole]
                extra = [region(p) for p in self.secs[i] + self.secs[i + 1]
                         if not p.hole and _best_overlap(p, outs) is None]
                self.notes.append(f"{label}: {len(extra)} contour(s) on its planes have none between them; "
                                  "their prisms are added")
                return SlabPlan(i, z0, z1, _prisms_of(_union([_material(secs)] + extra), pz0, pz1, label),
                                self.prismatoid(i, comps), topology=True, perimeter=self._perimeter(i))
            specs = []
            for k, s in enumerate(secs):
                if s.hole:
                    continue
                sides = [s] + [h for h, p in zip(secs, parent) if h.hole and p == k]
                patches = [section_prism(x, pz0, pz1) for x in sides]  # a contour's corners kept
                fit = _inside_faces(patches[0], patches[1:])
                if not all(fit):
                    self.notes.append(f"{label}: {fit.count(False)} hole(s) of contour {k} run outside it "
                                      "or into each other; left out of its prism")
                patches = patches[:1] + [h for h, ok in zip(patches[1:], fit) if ok]
                specs.append(SolidSpec([PieceSpec(patches[0], patches[1:], f"{label} prism {k}")],
                                       f"{label} prism {k}", "prism"))
        elif self.vertical == "outer":
            regs = [_material(self.secs[i]), _material(self.secs[i + 1])] + [_material(m) for m in self.mids[i]]
            cs = _union(regs).offset(self.params.outer_margin, JoinType.Round, 2.0, 0)
            specs = _prisms_of(cs, pz0, pz1, label)
        else:
            # plane contours only: the mid-height section of the ruled side where contours
            # match one to one, the union of both planes' regions where they do not
            parts = []
            for lo, up, pairs in comps:
                if len(lo) == 1 and len(up) == 1:
                    a, b = self.secs[i][lo[0]], self.secs[i + 1][up[0]]
                    parts.append(mid_region(a, align(a, b), self.params.refit_tolerance))
                else:
                    parts += [region(self.secs[i][k]) for k in lo] + [region(self.secs[i + 1][k]) for k in up]
            cs = _union(parts) - _union([region(s) for s in self.secs[i] + self.secs[i + 1] if s.hole])
            specs = _prisms_of(cs, pz0, pz1, label)
        topo = any(not (len(lo) == 1 and len(up) == 1) for lo, up, _ in comps) or i in (0, self.n - 1)
        return SlabPlan(i, z0, z1, specs, self.prismatoid(i, comps), topology=topo, perimeter=self._perimeter(i),
                        encloses=self.vertical == "outer")


def _union(regs: list[CrossSection]) -> CrossSection:
    regs = [r for r in regs if not r.is_empty()]
    return CrossSection.batch_boolean(regs, OpType.Add) if regs else CrossSection()


def _sound(patch: SidePatch) -> bool:
    """True if the side's sections at ten heights between its ends neither cross themselves nor
    turn over (a smooth side can overshoot next to a cap or a split)."""
    for f in np.linspace(0.05, 0.95, 10):
        z = patch.z0 + f * (patch.z1 - patch.z0)
        p = patch.curve_points(z, 2)
        cs = CrossSection([p[::-1] if patch.hole else p])
        a = abs(signed_area(p))
        if len(cs.decompose()) != 1 or abs(cs.area() - a) > 1e-3 * a:
            return False
    return True


def _inside_faces(outer: SidePatch, holes: list[SidePatch]) -> list[bool]:
    """Which holes can be inner faces of the piece: inside the outer section and clear of each
    other at both ends (else they are cut from it as solids, which the kernel can do)."""
    ok = [True] * len(holes)
    for z in (outer.z0, outer.z1):
        o = CrossSection([outer.curve_points(z, 2)])
        regs = [CrossSection([h.curve_points(z, 2)[::-1]]) for h in holes]
        for k, r in enumerate(regs):
            if (r - o).area() > 1e-9 * max(r.area(), 1e-9) + 1e-9:
                ok[k] = False
            for j in range(k):
                if (r ^ regs[j]).area() > 0:
                    ok[k] = ok[j] = False
    return ok


def _dedupe(members: list[Section]) -> list[Section]:
    out, seen = [], set()
    for m in sorted(members, key=lambda s: s.z):
        key = round(m.z, 9)
        if key in seen:
            continue
        seen.add(key)
        out.append(m)
    return out


def _best_overlap(sec: Section, cands: list[Section]) -> Section | None:
    if not cands:
        return None
    ov = overlap_matrix([sec], cands)[0]
    k = int(np.argmax(ov))
    return cands[k] if ov[k] > 1e-6 * min(sec.area, cands[k].area) else None


def _one_to_one(group: list[Section], cands: list[Section]) -> list[Section] | None:
    """``cands`` ordered as ``group`` if they overlap it one to one, else None."""
    if len(group) != len(cands) or not cands:
        return None
    link = overlap_matrix(group, cands) > 1e-6 * min(min(s.area for s in group), min(c.area for c in cands))
    if not (link.sum(axis=0) == 1).all() or not (link.sum(axis=1) == 1).all():
        return None
    return [cands[int(np.argmax(row))] for row in link]


def _unique_overlap(sec: Section, cands: list[Section]) -> bool:
    if not cands:
        return False
    ov = overlap_matrix([sec], cands)[0]
    return int((ov > 1e-6 * sec.area).sum()) == 1


def _material(secs: list[Section]) -> CrossSection:
    return _union([region(s) for s in secs if not s.hole]) - _union([region(s) for s in secs if s.hole])


def _prisms_of(cs: CrossSection, z0: float, z1: float, label: str) -> list[SolidSpec]:
    """One prism per connected region of ``cs`` (outer polygon + its holes), degree-1 sides."""
    specs = []
    for k, part in enumerate(cs.decompose()):
        polys = [np.asarray(p, float) for p in part.to_polygons()]
        outer = [p for p in polys if signed_area(p) > 0]
        holes = [p for p in polys if signed_area(p) < 0]  # clockwise, as hole sides run
        if len(outer) != 1:
            raise LoftError(f"{label}: a prism region has {len(outer)} outer boundaries",
                            hint="report this shape; try vertical='mid'")
        o = prism(outer[0], z0, z1, False, 1)
        hs = [prism(h, z0, z1, True, 1) for h in holes]
        specs.append(SolidSpec([PieceSpec(o, hs, f"{label} prism {k}")], f"{label} prism {k}", "prism"))
    return specs


def _pieces_material(pieces: list[PieceSpec], z: float) -> CrossSection:
    """The pieces' material at height ``z``: their outer sections less their holes'."""
    mat = _union([CrossSection([p.outer.curve_points(z, 2)]) for p in pieces if p.z0 <= z <= p.z1])
    return mat - _union([CrossSection([h.curve_points(z, 2)[::-1]]) for p in pieces
                         if p.z0 <= z <= p.z1 for h in p.holes])


def _crosses(m: Section, pieces: list[PieceSpec]) -> bool:
    """Whether section ``m`` overlaps the pieces' material at its height."""
    r = region(m)
    return (r ^ _pieces_material(pieces, m.z)).area() > 1e-6 * r.area()
