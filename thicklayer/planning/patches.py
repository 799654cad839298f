"""Side patches and chains: the B-spline surfaces of slab sides (numpy only).

A :class:`SidePatch` is one side surface of one slab piece: periodic in u (the
contour direction, uniform knots shared by every section; or, for sections that
keep their corners, closed clamped on a knot vector with a knot of multiplicity 3
at each corner, :attr:`SidePatch.u_knots`), clamped in v
(the build direction) between two heights. Its z coordinate is exactly
linear in v (``z = v``, the control rows sit at the Greville abscissae of the
v knots, the end rows exactly at the plane heights), so every iso-curve
``v = const`` is a planar section and the end rows lie on the slab planes.

A :class:`Chain` is a run of sections of one contour followed through the
stack (bottom to top, seams aligned); its surface interpolates every section
with a B-spline in z of degree 1 (ruled between consecutive sections) or 3
(smooth: C2 through every section of the chain, so tangents are continuous
across the slabs it crosses). A slab's side is the chain's surface cut at the
slab's planes: :meth:`Chain.segment`. A ruled span between two slab planes
carries its own pair of rows instead, the two sections reparametrised so that
the rulings twist as little as they can (:mod:`.pairing`): the slab's STEP
side, its hot-wire G-code and the G-code's check all use those rows.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline, make_lsq_spline
from scipy.sparse.linalg import splu

from ..core.geometry import signed_area
from ..core.types import Contour
from ..errors import LoftError
from .sections import (
    DEGREE,
    Section,
    check_pair,
    cornered_rows,
    cornered_source,
    curve_area,
    evaluate,
    periodic_design,
)


class URows:
    """Section poles that the patches of one chain share: their tessellation samples u from
    all of them, so two slabs stacked on a plane get the same points on it (see :mod:`.mesh`).
    ``u_knots``: the rows' clamped knot vector (cornered sections), None for the uniform space."""

    def __init__(self, rows: list[np.ndarray], u_degree: int = 3, u_knots: np.ndarray | None = None):
        self.rows, self.u_degree, self.u_knots = rows, u_degree, u_knots
        self.cache: dict[float, np.ndarray] = {}


def knotted_curve(poles: np.ndarray, u_knots: np.ndarray) -> Contour:
    """The closed clamped cubic of a cornered row: ``poles`` (m, 2), the last equal to the first,
    on the knot vector ``u_knots`` (a knot of multiplicity 3 at each corner)."""
    return Contour(DEGREE, np.asarray(u_knots, float), np.asarray(poles, float), closed=True)


def knotted_params(u_knots: np.ndarray, per_span: int) -> np.ndarray:
    """``per_span`` parameters evenly spaced on every knot span of ``u_knots``, from the domain's
    start, without its end (every knot, so every corner, is one of them)."""
    t = np.asarray(u_knots, float)
    br = np.unique(t[DEGREE:len(t) - DEGREE])
    f = np.arange(per_span) / per_span
    return (br[:-1, None] + np.diff(br)[:, None] * f[None, :]).ravel()


@dataclass
class SidePatch:
    """One side surface of a slab piece.

    Attributes
    ----------
    poles : (n_v, n_u, 2) float64, mm
        x, y of the control net (rows along v, columns along u).
    v_knots : (n_v + v_degree + 1,) float64, mm
        Clamped knot vector in z, from ``z0`` to ``z1``.
    v_degree : int
    z0, z1 : float, mm
        Bottom and top heights (exact plane heights where the patch ends on a plane).
    hole : bool
        An inner side (clockwise in u seen from +z).
    u_degree : int
        3 (uniform periodic cubic, the section space) or 1 (a polygon).
    u_knots : (n_u + 4,) float64 or None
        A cubic whose sections keep their corners: every row is a closed clamped cubic on
        these knots (a knot of multiplicity 3 at each corner, the seam at one, the last
        column of poles equal to the first). None: the uniform periodic space.
    """

    poles: np.ndarray
    v_knots: np.ndarray
    v_degree: int
    z0: float
    z1: float
    hole: bool
    u_degree: int = 3
    u_rows: "URows | None" = None
    u_knots: np.ndarray | None = None

    @property
    def n_u(self) -> int:
        return self.poles.shape[1]

    def periodic_row(self, z: float, tolerance: float = 0.01, max_poles: int = 1024) -> np.ndarray:
        """Poles of the section at ``z`` in a uniform periodic space: the row itself if the patch
        is in one; a cornered row fitted by least squares at equal fractions of its parameter (so
        that the rows of one patch keep their pairing), its pole count (from twice its own, a
        multiple of 16) doubled until the fit is within ``tolerance`` (mm) at its samples or
        reaches ``max_poles`` (the corners are rounded as in the builder's uniform space)."""
        p = self.row(z)
        if self.u_knots is None:
            return p
        a, b = float(self.u_knots[DEGREE]), float(self.u_knots[-DEGREE - 1])
        curve = knotted_curve(p, self.u_knots)
        n = 16 * int(np.ceil(2 * len(p) / 16))
        while True:
            f = np.arange(8 * n) / (8 * n)
            pts = curve.evaluate(a + (b - a) * f)
            m = periodic_design(f * n, n)
            poles = np.asarray(splu((m.T @ m).tocsc()).solve(np.asarray(m.T @ pts)))
            if n >= max_poles or np.linalg.norm(m @ poles - pts, axis=1).max() <= tolerance:
                return poles
            n = min(2 * n, max_poles)

    def row(self, z: float) -> np.ndarray:
        """Poles (n_u, 2) of the iso-curve at height ``z`` (a section of the patch)."""
        if z <= self.z0:
            return self.poles[0]
        if z >= self.z1:
            return self.poles[-1]
        spl = BSpline(self.v_knots, self.poles.reshape(len(self.poles), -1), self.v_degree)
        return spl(z).reshape(-1, 2)

    def curve_points(self, z: float, per_pole: int = 4) -> np.ndarray:
        """Points of the section at ``z`` (m, 2), evenly spaced in u."""
        p = self.row(z)
        if self.u_knots is not None:  # per span, as densely as 256 uniform poles at least (spans can be few)
            spans = len(np.unique(self.u_knots)) - 1
            per = per_pole * max(1, -(-256 // spans))
            return knotted_curve(p, self.u_knots).evaluate(knotted_params(self.u_knots, per))
        if self.u_degree == 1:
            t = np.arange(per_pole) / per_pole
            nxt = np.roll(p, -1, axis=0)
            return (p[:, None, :] * (1 - t)[None, :, None] + nxt[:, None, :] * t[None, :, None]).reshape(-1, 2)
        return evaluate(p, np.arange(len(p) * per_pole) / per_pole)

    def area(self, z: float) -> float:
        """Exact enclosed area of the section at ``z``, mm^2 (positive)."""
        p = self.row(z)
        if self.u_knots is not None:
            return abs(knotted_curve(p, self.u_knots).signed_area())
        return abs(curve_area(p) if self.u_degree == 3 else signed_area(p))

    def z_rows(self) -> np.ndarray:
        """z of each control row: Greville abscissae (z is linear in v), ends exactly z0 and z1."""
        k = self.v_degree
        t = self.v_knots
        g = np.array([t[j + 1:j + k + 1].mean() for j in range(len(self.poles))])
        g[0], g[-1] = self.z0, self.z1
        return g

    def poles3d(self) -> np.ndarray:
        """(n_v, n_u, 3) control net with z."""
        z = self.z_rows()
        return np.concatenate([self.poles, np.broadcast_to(z[:, None, None], self.poles.shape[:2] + (1,))], axis=2)

    def reversed(self) -> "SidePatch":
        """The same surface with u running the other way (an inner side becomes an outer one)."""
        knots = None
        if self.u_knots is not None:
            t = np.asarray(self.u_knots, float)
            knots = (t[DEGREE] + t[-DEGREE - 1]) - t[::-1]
        return SidePatch(self.poles[:, ::-1].copy(), self.v_knots, self.v_degree, self.z0, self.z1,
                         not self.hole, self.u_degree, u_knots=knots)

    def volume(self) -> float:
        """Volume this side encloses between z0 and z1 (mm^3), exactly: the section area is a
        polynomial of degree <= 2 v_degree on each knot span in z, integrated by 4-point Gauss."""
        br = np.unique(np.concatenate([[self.z0, self.z1], self.v_knots]))
        br = br[(br >= self.z0) & (br <= self.z1)]
        x, w = _G4
        total = 0.0
        for a, b in zip(br[:-1], br[1:]):
            zq = a + 0.5 * (b - a) * (x + 1)
            total += 0.5 * (b - a) * float(sum(wi * self.area(z) for wi, z in zip(w, zq)))
        return total


_G4 = np.polynomial.legendre.leggauss(4)


def prism(points: np.ndarray, z0: float, z1: float, hole: bool, u_degree: int,
          u_knots: np.ndarray | None = None) -> SidePatch:
    """A vertical side: the same curve (poles or polygon ``points`` (n, 2), on ``u_knots`` if
    given) at both heights."""
    p = np.asarray(points, float)
    return SidePatch(np.stack([p, p]), np.array([z0, z0, z1, z1], float), 1, z0, z1, hole, u_degree,
                     u_knots=None if u_knots is None else np.asarray(u_knots, float))


def section_prism(sec: Section, z0: float, z1: float) -> SidePatch:
    """The vertical side of a section: the extrusion of the contour it was refitted from, its own
    spline (knots and multiplicities as they are, no refit), where that contour has corners
    (:func:`~.sections.cornered_source`); else of the section's poles."""
    own = cornered_source(sec)
    if own is None:
        return prism(sec.poles, z0, z1, sec.hole, 3)
    return prism(own.control_points, z0, z1, sec.hole, 3, own.knots)


def ruled(lower: Section, upper: Section) -> SidePatch:
    """The ruled side between two aligned sections (their heights are the patch ends)."""
    return SidePatch(np.stack([lower.poles, upper.poles]), np.array([lower.z, lower.z, upper.z, upper.z]),
                     1, lower.z, upper.z, lower.hole)


class Chain:
    """Sections of one contour followed up the stack, and the surface through them.

    Parameters
    ----------
    sections : list of Section
        At increasing heights. Each is rolled onto the previous one here
        (seams lined up) and every consecutive pair is checked (direction,
        twist) before anything is lofted.
    degree : int
        1 = ruled between consecutive sections, 3 = smooth (C2) through all.
    twist_tolerance : float
        See :func:`thicklayer.planning.sections.check_pair`.
    align : bool
        Line the seams up (the normal case). ``False`` takes the sections as
        given, so that a twisted input is refused rather than repaired.
    refit_tolerance : float or None, mm
        Ruled chains (``degree=1`` asked; a smooth chain of two sections is
        not paired): the side between two consecutive sections that both
        lie on one of ``planes`` is paired for low twist
        (:func:`thicklayer.planning.pairing.pair`), both refitted within this
        tolerance; ``None`` keeps the arc-length pairing.
    planes : array of float or None, mm
        The slab planes (a segment never crosses one).
    simple : callable or None
        ``simple(patch) -> bool``, whether a ruled side's sections between its
        ends stay simple; a pairing whose rulings cross is not taken.
    corners : bool
        Where the sections' contours have corners that pair up from section to section, build
        the surface in their common cornered space (:func:`~.sections.cornered_rows`): a corner
        runs to the matching corner, a sharp edge. Taken when its fits are within the
        refit tolerance (or the sections' own refit error, if larger); else the uniform space,
        except that a ruled chain builds each span whose two sections' corners pair in their
        own cornered space (its rows on a plane then differ from the next span's, within the
        tolerance, as a low-twist pairing's do).

    Attributes
    ----------
    pairings : dict
        Span index k (sections k, k + 1) -> :class:`~thicklayer.planning.pairing.Pairing`
        of the spans that were paired (twist before and after, degrees).
    """

    def __init__(self, sections: list[Section], degree: int, twist_tolerance: float = 0.05,
                 align: bool = True, refit_tolerance: float | None = None, planes=None, simple=None,
                 corners: bool = True):
        from .pairing import pair
        from .sections import align as align_pair

        if len(sections) < 2:
            raise LoftError(f"{sections[0].label if sections else 'chain'}: a loft needs two sections or more")
        secs = sorted(sections, key=lambda s: s.z)
        out = [secs[0]]
        for s in secs[1:]:
            if s.z - out[-1].z <= 1e-9:
                raise LoftError(f"{s.label}: two sections of one side at the same height {s.z:g} mm")
            s = align_pair(out[-1], s) if align else s
            check_pair(out[-1], s, twist_tolerance, where=s.label)
            out.append(s)
        self.degree = int(min(degree, len(out) - 1))
        # contours whose corners pair up: one cornered space for all (sharp edges corner to corner)
        self.u_knots: np.ndarray | None = None
        rows = [s.poles for s in out]
        if corners:
            tol = max([refit_tolerance or 0.0] + [s.refit_error for s in out])
            got = cornered_rows(out, tol, max(len(out[0].poles), 4))
            if got is not None and got[2] <= tol:
                self.u_knots, rows = got[0], got[1]
        # ruled spans between two slab planes: their own low-twist rows (lower, upper)
        self.pairings: dict = {}
        self._paired: dict[int, tuple[np.ndarray, np.ndarray, URows]] = {}
        self._span_knots: dict[int, np.ndarray] = {}
        if corners and self.u_knots is None and degree == 1 and len(out) > 2:
            # ruled, the corners pairing on some spans only: those spans in their own cornered space
            for k in range(len(out) - 1):
                tol = max(refit_tolerance or 0.0, out[k].refit_error, out[k + 1].refit_error)
                got = cornered_rows(out[k:k + 2], tol, max(len(out[0].poles), 4))
                if got is not None and got[2] <= tol:
                    self._span_knots[k] = got[0]
                    self._paired[k] = (got[1][0], got[1][1], URows(got[1], 3, got[0]))
        if degree == 1 and refit_tolerance is not None and planes is not None \
                and self.u_knots is None:  # slanted sides only (a cornered chain is paired by its corners)
            on_plane = [bool(np.any(np.asarray(planes, float) == s.z)) for s in out]
            for k in range(len(out) - 1):
                if not (on_plane[k] and on_plane[k + 1]) or k in self._span_knots:
                    continue
                lo, up = out[k], out[k + 1]
                ok = None if simple is None else \
                    (lambda p0, p1, lo=lo, up=up: simple(ruled(replace(lo, poles=p0), replace(up, poles=p1))))
                a, b, how = pair(lo, up, refit_tolerance, ok)
                self.pairings[k] = how
                if a is not lo:  # its own rows (maybe more poles), tessellated on their own
                    self._paired[k] = (a.poles, b.poles, URows([a.poles, b.poles]))
        self.sections = out
        self.rows = rows
        self.hole = out[0].hole
        self.z = np.array([s.z for s in out])
        stacked = np.stack(rows)
        self._shape = stacked.shape[1:]
        self.spline = make_interp_spline(self.z, stacked.reshape(len(out), -1), k=self.degree)
        self.u_rows = URows(list(rows), 3, self.u_knots)  # so that all its slabs are tessellated alike

    @property
    def z0(self) -> float:
        return float(self.z[0])

    @property
    def z1(self) -> float:
        return float(self.z[-1])

    def covers(self, za: float, zb: float) -> bool:
        return self.z0 <= za + 1e-9 and zb <= self.z1 + 1e-9

    def segment(self, za: float, zb: float) -> SidePatch:
        """The chain's surface between heights ``za`` < ``zb`` (inside the chain), exactly."""
        if not self.covers(za, zb):
            raise LoftError(f"{self.sections[0].label}: side asked for [{za:g}, {zb:g}] mm, "
                            f"outside its sections [{self.z0:g}, {self.z1:g}] mm")
        span = self._paired_span(za, zb)
        if span is not None:
            return self._paired_segment(span, za, zb)
        k = self.degree
        t = self.spline.t
        inner = t[(t > za + 1e-9) & (t < zb - 1e-9)]
        knots = np.concatenate([np.full(k + 1, za), inner, np.full(k + 1, zb)])
        n_ctrl = len(knots) - k - 1
        if k == 1 and n_ctrl == 2:
            rows = self.spline(np.array([za, zb]))
        else:
            x = np.linspace(za, zb, 4 * n_ctrl + 4)
            rows = make_lsq_spline(x, self.spline(x), knots, k).c
        rows = np.array(rows).reshape((n_ctrl,) + self._shape)
        # end rows: the section's own poles on a section height, else the chain's value there,
        # so that two segments that meet at a height share their boundary bit for bit
        for end, z in ((0, za), (-1, zb)):
            hit = np.flatnonzero(self.z == z)
            rows[end] = self.rows[hit[0]] if len(hit) else self.spline(z).reshape(self._shape)
        return SidePatch(rows, knots, k, float(za), float(zb), self.hole, u_rows=self.u_rows, u_knots=self.u_knots)

    def pairing(self, za: float, zb: float):
        """The :class:`~thicklayer.planning.pairing.Pairing` of the span from ``za`` to ``zb`` (two
        consecutive sections on slab planes), or None where it was not paired."""
        hit = np.flatnonzero(self.z == za)
        if len(hit) and hit[0] + 1 < len(self.z) and self.z[hit[0] + 1] == zb:
            return self.pairings.get(int(hit[0]))
        return None

    def _paired_span(self, za: float, zb: float) -> int | None:
        """The paired span holding [za, zb], if any."""
        for k in self._paired:
            if self.z[k] <= za + 1e-9 and zb <= self.z[k + 1] + 1e-9:
                return k
        return None

    def _paired_segment(self, k: int, za: float, zb: float) -> SidePatch:
        """Part of a paired ruled span: its own rows, exact at the span's ends, linear between."""
        lo, up, u_rows = self._paired[k]
        z0, z1 = self.z[k], self.z[k + 1]

        def row(z):
            if z == z0:
                return lo
            if z == z1:
                return up
            f = (z - z0) / (z1 - z0)
            return (1 - f) * lo + f * up

        return SidePatch(np.stack([row(za), row(zb)]), np.array([za, za, zb, zb], float), 1, float(za), float(zb),
                         self.hole, u_rows=u_rows, u_knots=self._span_knots.get(k))


@dataclass
class PieceSpec:
    """One solid to build directly: an outer side, inner sides, flat caps at ``z0`` and ``z1``.

    Every side spans exactly [z0, z1]; the caps are the planar regions
    between the outer side's end curves and the holes' end curves.
    """

    outer: SidePatch
    holes: list[SidePatch]
    label: str

    @property
    def z0(self) -> float:
        return self.outer.z0

    @property
    def z1(self) -> float:
        return self.outer.z1

    def volume(self) -> float:
        """Exact volume of the piece as specified, mm^3 (see :meth:`SidePatch.volume`)."""
        return self.outer.volume() - sum(p.volume() for p in self.holes)


def retry_hint(pieces: list[PieceSpec], what: str = "another layer height or z_start") -> str:
    """What to try when a solid of these pieces fails: ``sides='slanted'`` only where a side is
    curved (a slanted or vertical build told to use slanted sides would try the same again)."""
    curved = any(p.outer.v_degree > 1 or any(h.v_degree > 1 for h in p.holes) for p in pieces)
    return f"try sides='slanted' or {what}" if curved else f"try {what}"


@dataclass
class SolidSpec:
    """One solid of one slab: the union of ``adds``, pieces that touch only on planes.

    ``kind`` says how it was made: ``"loft"`` (one contour to one contour),
    ``"cap"`` (the contour vanishes inside the slab: flat cap where it does),
    ``"split"`` (contours split or merge: pieces below and above the height
    where they do) or ``"prism"`` (vertical sides). A hole that ends inside
    a piece splits that piece at the hole's end.
    """

    adds: list[PieceSpec]
    label: str
    kind: str = "loft"
