"""Closed plane curves of slab faces: exact forms for files, approximations within a chord tolerance.

numpy only. A :class:`Curve` is one boundary curve of a slab face exactly as
the builder made it (a row of a side patch, :mod:`thicklayer.planning.patches`):

* ``degree == 3``: the uniform periodic cubic B-spline of the shared section
  space, parameter ``u`` in ``[0, n)`` with ``n`` poles, C2 everywhere;
* ``degree == 1``: the closed polygon through the poles (``vertical="outer"``
  prisms), parameter ``u`` in ``[0, n)``, vertex ``k`` at ``u = k``;
* ``degree == 3`` with ``knots``: a contour that keeps its corners (a side patch
  with :attr:`~thicklayer.planning.patches.SidePatch.u_knots`): the closed clamped
  cubic on those knots (a knot of multiplicity 3 at each corner, C0 there, the
  seam at one, the last pole equal to the first), exactly as the builder made it.
  Its parameter ``u`` counts knot spans: ``u`` in ``[0, n)`` with ``n`` the number
  of non-empty spans, span ``k`` (knots ``s_k`` to ``s_(k+1)``) at ``u`` in
  ``[k, k + 1)``, mapped linearly; so every knot, every corner among them, is an
  integer ``u`` (:meth:`Curve.corners`), as a polygon's vertices are.

Outer curves run counter-clockwise seen from +z, holes clockwise. Every form
written to a file is either exact (:meth:`Curve.bezier`, :meth:`Curve.clamped`)
or within a stated chord tolerance of the curve (:meth:`Curve.polyline`,
:meth:`Curve.arcs`): the largest distance between the approximation and the
exact curve, both ways. Corners (:meth:`Curve.corners`) are vertices of every
form: a Bezier segment, a polyline vertex or an arc end sits on each, exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..core import cubic

#: Interior probes per knot span when an approximation's error is measured.
_PROBES_PER_SPAN = 8


@dataclass(frozen=True)
class Curve:
    """A closed boundary curve of a slab face.

    Attributes
    ----------
    poles : (n, 2) float64, mm
        Poles of the uniform periodic cubic (``degree`` 3), vertices of the polygon (1), or
        (``knots`` given) the poles of the closed clamped cubic, the last equal to the first.
    degree : int
        3 or 1.
    hole : bool
        An inner boundary (clockwise; material outside it).
    z : float, mm
        Height of the face the curve bounds.
    knots : (len(poles) + 4,) float64 or None
        The clamped knot vector of a cubic that keeps its corners; None: uniform periodic.
    """

    poles: np.ndarray
    degree: int = 3
    hole: bool = False
    z: float = 0.0
    knots: np.ndarray | None = None

    @property
    def n(self) -> int:
        """The parameter's period: the pole count (uniform cubic, polygon) or the knot spans (knotted)."""
        if self.knots is None:
            return len(self.poles)
        return len(self._breaks) - 1

    @cached_property
    def _breaks(self) -> np.ndarray:
        """The distinct knots of a knotted curve's domain (span ends), from its start to its end."""
        t = np.asarray(self.knots, float)
        return np.unique(t[3:len(t) - 3])

    @cached_property
    def _segments(self) -> np.ndarray:
        """A knotted curve's spans as Bezier segments (n, 4, 2), one per unit of u: each span's cubic
        from four points on it (the ends evaluated, so that segments meet bit for bit)."""
        from scipy.interpolate import BSpline

        br = self._breaks
        spl = BSpline(np.asarray(self.knots, float), np.asarray(self.poles, float), 3, extrapolate=False)
        f = np.arange(4) / 3.0
        s = br[:-1, None] + np.diff(br)[:, None] * f[None, :]
        s[:, -1] = br[1:]
        # evaluate each span's points on that span (an end knot belongs to the span on its right)
        pts = np.empty(s.shape + (2,))
        for j in range(4):
            x = s[:, j]
            pts[:, j] = spl(x) if j < 3 else _left_limit(spl, x, br)
        # Bernstein weights at t = 0, 1/3, 2/3, 1: solve for the control points
        tt = f[:, None]
        m = np.hstack([(1 - tt) ** 3, 3 * (1 - tt) ** 2 * tt, 3 * (1 - tt) * tt ** 2, tt ** 3])
        b = np.einsum("ij,njd->nid", np.linalg.inv(m), pts)
        b[:, 0], b[:, 3] = pts[:, 0], pts[:, 3]
        b[1:, 0] = b[:-1, 3]  # shared ends: one point where two spans meet
        b[0, 0] = b[-1, 3] = self.poles[0]
        return b

    def corners(self) -> np.ndarray:
        """Parameters u (integers, ascending) of the curve's corners: a knotted curve's knots of
        multiplicity 3 and its seam, a polygon's vertices; none on a uniform cubic (C2)."""
        if self.degree == 1:
            return np.arange(self.n, dtype=float)
        if self.knots is None:
            return np.zeros(0)
        vals, mult = np.unique(np.asarray(self.knots, float), return_counts=True)
        at = np.flatnonzero(np.isin(self._breaks, vals[mult >= 3]))
        return at[at < self.n].astype(float)

    # -- evaluation ----------------------------------------------------------
    def _span(self, u) -> tuple[np.ndarray, np.ndarray]:
        u = np.mod(np.asarray(u, float), self.n)
        i = np.minimum(np.floor(u).astype(int), self.n - 1)
        return i, u - i

    def points(self, u, order: int = 0) -> np.ndarray:
        """Points (or ``order``-th derivatives in u) (len(u), 2) at parameters ``u`` (taken modulo n).

        On a knotted curve an integer u is the start of its span: a derivative there is the one on
        the span after the knot (at a corner, the outgoing one)."""
        i, t = self._span(np.atleast_1d(u))
        p = np.asarray(self.poles, float)
        n = self.n
        if self.knots is not None:
            return _bezier_at(self._segments[i], t, order)
        if self.degree == 1:
            a, b = p[i], p[(i + 1) % n]
            if order == 0:
                return a + (b - a) * t[:, None]
            return (b - a) if order == 1 else np.zeros_like(a)
        w = cubic.basis(t, order)
        return sum(w[:, k, None] * p[(i + k) % n] for k in range(4))

    def sample(self, per_span: int = 16) -> np.ndarray:
        """Points evenly spaced in u, ``per_span`` per knot span, without the repeated end."""
        return self.points(np.arange(self.n * per_span) / per_span)

    def reversed(self) -> "Curve":
        """The same curve run the other way (for a cubic, u -> n - 3 - u up to a shift; knotted:
        u -> n - u)."""
        knots = None
        if self.knots is not None:
            t = np.asarray(self.knots, float)
            knots = (t[3] + t[-4]) - t[::-1]
        return Curve(np.asarray(self.poles, float)[::-1].copy(), self.degree, self.hole, self.z, knots)

    # -- measures ------------------------------------------------------------
    @property
    def signed_area(self) -> float:
        """Exact enclosed area, mm^2 (positive counter-clockwise)."""
        from ..core.geometry import signed_area
        from ..planning.sections import curve_area

        p = np.asarray(self.poles, float)
        if self.knots is not None:
            from ..core import cubic

            b = self._segments  # power coefficients of each Bezier span
            c = np.stack([b[:, 0], 3 * (b[:, 1] - b[:, 0]), 3 * (b[:, 0] - 2 * b[:, 1] + b[:, 2]),
                          -b[:, 0] + 3 * b[:, 1] - 3 * b[:, 2] + b[:, 3]], 1)
            return cubic.signed_area(c)
        return curve_area(p) if self.degree == 3 else signed_area(p)

    @property
    def area(self) -> float:
        return abs(self.signed_area)

    def bbox(self) -> np.ndarray:
        """Exact bounding box ``[xmin, ymin, xmax, ymax]`` (mm): Bezier ends and derivative roots."""
        if self.degree == 1:
            p = np.asarray(self.poles, float)
            return np.r_[p.min(axis=0), p.max(axis=0)]
        b = self.bezier()  # (n, 4, 2)
        pts = [b[:, 0], b[:, 3]]
        d0, d1, d2 = b[:, 1] - b[:, 0], b[:, 2] - b[:, 1], b[:, 3] - b[:, 2]
        qa, qb, qc = d0 - 2 * d1 + d2, 2 * (d1 - d0), d0  # B'(t)/3 = qa t^2 + qb t + qc
        for ax in (0, 1):
            a, bb, c = qa[:, ax], qb[:, ax], qc[:, ax]
            disc = bb * bb - 4 * a * c
            with np.errstate(divide="ignore", invalid="ignore"):
                sq = np.sqrt(np.maximum(disc, 0))
                lin = np.abs(a) < 1e-12
                roots = [np.where(lin, -c / bb, (-bb + sq) / (2 * a)), np.where(lin, np.nan, (-bb - sq) / (2 * a))]
            for r in roots:
                ok = np.isfinite(r) & (r > 0) & (r < 1) & (disc >= 0)
                if ok.any():
                    pts.append(_bezier_at(b[ok], r[ok]))
        allp = np.vstack(pts)
        return np.r_[allp.min(axis=0), allp.max(axis=0)]

    # -- exact forms ----------------------------------------------------------
    def bezier(self) -> np.ndarray:
        """The cubic as ``n`` Bezier segments (n, 4, 2), exactly (span k is u in [k, k+1]; a knotted
        curve's segments meet at its knots, so a corner is a segment end)."""
        if self.degree != 3:
            raise ValueError("bezier() is for the cubic; a polygon is its own exact form")
        if self.knots is not None:
            return self._segments.copy()
        p = np.asarray(self.poles, float)
        p1, p2, p3 = np.roll(p, -1, 0), np.roll(p, -2, 0), np.roll(p, -3, 0)
        return np.stack([(p + 4 * p1 + p2) / 6, (2 * p1 + p2) / 3, (p1 + 2 * p2) / 3, (p1 + 4 * p2 + p3) / 6], 1)

    def clamped(self) -> tuple[np.ndarray, np.ndarray]:
        """The cubic as a clamped (open) B-spline: control points (n + 3, 2) and knots
        ``[0, 0, 0, 0, 1, ..., n - 1, n, n, n, n]``, exactly the same curve over u in [0, n]
        (the form CAD and CAM programs read from DXF). A knotted curve is already clamped: its
        own poles and knots (domain ``[knots[3], knots[-4]]``, corners where knots repeat 3 times)."""
        if self.degree != 3:
            raise ValueError("clamped() is for the cubic")
        if self.knots is not None:
            return np.asarray(self.poles, float).copy(), np.asarray(self.knots, float).copy()
        n = self.n
        p = np.asarray(self.poles, float)
        knots = list(np.arange(-3, n + 4, dtype=float))
        ctrl = [p[j % n] for j in range(n + 3)]
        for x in (0.0, 0.0, float(n), float(n)):
            knots, ctrl = _insert_knot(knots, ctrl, x)
        # 0 and n now have multiplicity 3: the curve passes through the control point before
        # the first 0, and the basis functions over [0, n] are the clamped ones
        lo = int(np.flatnonzero(np.asarray(knots) == 0.0)[0])
        c = np.asarray(ctrl)[lo - 1:lo - 1 + n + 3]
        t = np.r_[np.zeros(4), np.arange(1, n, dtype=float), np.full(4, float(n))]
        return c, t

    # -- approximations ----------------------------------------------------------
    def polyline(self, tolerance: float, max_depth: int = 24) -> np.ndarray:
        """Vertices (m, 2) of a closed polygon within ``tolerance`` (mm) of the curve, both ways.

        Starts from 16 intervals (and every corner) and halves every interval whose chord is
        farther than 0.9 ``tolerance`` from the curve at eight interior probes
        per knot span it covers (a polygon is returned as it is: its corners
        are its vertices). The first vertex is not repeated.
        """
        if self.degree == 1:
            return np.asarray(self.poles, float).copy()
        u = _refine(self, _start(self), lambda a, b: _chord_error(self, a, b), 0.9 * tolerance, max_depth)
        return self.points(u[:-1])

    def arcs(self, tolerance: float, max_depth: int = 24) -> tuple[np.ndarray, np.ndarray]:
        """A closed chain of circular arcs within ``tolerance`` (mm) of the curve, both ways.

        Returns the vertices (m, 2) and each vertex's DXF bulge (m,): the arc
        from vertex k to vertex k + 1 (cyclically) has ``bulge = tan(angle / 4)``,
        positive counter-clockwise, 0 for a straight segment. Each arc passes
        through the curve's ends and its mid-parameter point; from 16
        intervals (and every corner: an arc ends on each), each is halved until eight interior probes per knot span
        are within 0.9 ``tolerance`` of its arc.
        """
        if self.degree == 1:
            p = np.asarray(self.poles, float).copy()
            return p, np.zeros(len(p))
        u = _refine(self, _start(self), lambda a, b: _arc_error(self, a, b), 0.9 * tolerance, max_depth)
        bulges = np.array([_arc_through(*self.points([a, 0.5 * (a + b), b]))[2] for a, b in zip(u[:-1], u[1:])])
        return self.points(u[:-1]), bulges


def _bezier_at(b: np.ndarray, t: np.ndarray, order: int = 0) -> np.ndarray:
    """Points (or ``order``-th derivatives in t, 0 to 2) of Bezier segments ``b`` (m, 4, 2) at ``t`` (m,)."""
    s = (1 - t)[:, None]
    t = t[:, None]
    if order == 0:
        return s ** 3 * b[:, 0] + 3 * s * s * t * b[:, 1] + 3 * s * t * t * b[:, 2] + t ** 3 * b[:, 3]
    d = 3 * (b[:, 1:] - b[:, :-1])  # the derivative's quadratic Bezier
    if order == 1:
        return s * s * d[:, 0] + 2 * s * t * d[:, 1] + t * t * d[:, 2]
    if order == 2:
        e = 2 * (d[:, 1:] - d[:, :-1])
        return s * e[:, 0] + t * e[:, 1]
    raise ValueError(f"derivative order {order} not supported (0, 1 or 2)")


def _left_limit(spl, x: np.ndarray, br: np.ndarray) -> np.ndarray:
    """Points of the spline at ``x`` (span ends) taken from the span on their left (a C0 curve is
    continuous, so this is the point; evaluated inside the span to avoid the knot's other side)."""
    out = spl(x)
    bad = ~np.all(np.isfinite(out), axis=1)
    if bad.any():  # the domain's end: scipy may leave it out with extrapolate=False
        out[bad] = spl(np.nextafter(x[bad], -np.inf))
    return out


def _insert_knot(knots: list, ctrl: list, x: float, p: int = 3) -> tuple[list, list]:
    """Boehm's insertion of knot ``x`` once into a degree-``p`` B-spline (exact)."""
    t = np.asarray(knots)
    k = int(np.searchsorted(t, x, side="left") - 1)  # t[k] < x <= t[k + 1]
    new = []
    for i in range(len(ctrl) + 1):
        if i <= k - p:
            new.append(ctrl[i])
        elif i > k:
            new.append(ctrl[i - 1])
        else:
            a = (x - t[i]) / (t[i + p] - t[i])
            new.append((1 - a) * ctrl[i - 1] + a * ctrl[i])
    return knots[:k + 1] + [x] + knots[k + 1:], new


def _start(curve: "Curve") -> np.ndarray:
    """First intervals of an approximation: 16 (or one per span) and one end at every corner."""
    n = curve.n
    return np.unique(np.r_[np.linspace(0.0, float(n), min(n, 16) + 1), curve.corners()])


def _probes(a: float, b: float) -> np.ndarray:
    m = _PROBES_PER_SPAN * max(1, int(np.ceil(b - a)))
    return a + (b - a) * np.arange(1, m + 1) / (m + 1)


def _refine(curve: Curve, u: np.ndarray, error, tol: float, max_depth: int) -> np.ndarray:
    """Halve the intervals of ``u`` (sorted, closed: last = first + n) until ``error(a, b) <= tol``."""
    out = [u[0]]
    stack = [(a, b, 0) for a, b in zip(u[::-1][1:], u[::-1][:-1])]  # processed left to right
    while stack:
        a, b, depth = stack.pop()
        if depth < max_depth and error(a, b) > tol:
            m = 0.5 * (a + b)
            stack.append((m, b, depth + 1))
            stack.append((a, m, depth + 1))
        else:
            out.append(b)
    return np.asarray(out)


def _chord_error(curve: Curve, a: float, b: float) -> float:
    p = curve.points(_probes(a, b))
    return float(segment_distance(p, *curve.points([a, b])).max())


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (m,) from points ``p`` (m, d) to the segment from ``a`` to ``b``."""
    d = b - a
    L2 = float(d @ d)
    t = np.clip(((p - a) @ d) / L2, 0, 1) if L2 > 0 else np.zeros(len(p))
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


def _arc_through(a: np.ndarray, m: np.ndarray, b: np.ndarray) -> tuple[np.ndarray | None, float, float]:
    """Centre, radius and DXF bulge of the arc from ``a`` through ``m`` to ``b`` (None, inf, 0: a line)."""
    ab, am = b - a, m - a
    cross = ab[0] * am[1] - ab[1] * am[0]
    chord = float(np.hypot(*ab))
    if abs(cross) <= 1e-12 * max(chord, 1e-300) ** 2:
        return None, np.inf, 0.0
    d = 2 * (a[0] * (m[1] - b[1]) + m[0] * (b[1] - a[1]) + b[0] * (a[1] - m[1]))
    sa, sm, sb = a @ a, m @ m, b @ b
    c = np.array([sa * (m[1] - b[1]) + sm * (b[1] - a[1]) + sb * (a[1] - m[1]),
                  sa * (b[0] - m[0]) + sm * (a[0] - b[0]) + sb * (m[0] - a[0])]) / d
    r = float(np.hypot(*(a - c)))
    ccw = (m - a)[0] * (b - m)[1] - (m - a)[1] * (b - m)[0] > 0  # left turn a -> m -> b
    ang = np.arctan2(*(b - c)[::-1]) - np.arctan2(*(a - c)[::-1])
    ang = np.mod(ang, 2 * np.pi) if ccw else -np.mod(-ang, 2 * np.pi)
    return c, r, float(np.tan(ang / 4))


def arc_points(a: np.ndarray, b: np.ndarray, bulge: float, count: int) -> np.ndarray:
    """``count`` points (count, 2) from ``a`` to ``b`` along the arc of DXF ``bulge`` (ends included)."""
    s = np.linspace(0, 1, count)
    if abs(bulge) < 1e-15:
        return a + s[:, None] * (b - a)
    ang = 4 * np.arctan(bulge)
    chord = b - a
    L = float(np.hypot(*chord))
    r = L / (2 * np.sin(abs(ang) / 2))
    mid = 0.5 * (a + b)
    nrm = np.array([-chord[1], chord[0]]) / L  # left of the chord
    h = r * np.cos(ang / 2)  # centre sits left of the chord for a ccw arc below half a turn
    c = mid + np.sign(ang) * nrm * h
    a0 = np.arctan2(*(a - c)[::-1])
    th = a0 + s * ang
    return c + r * np.c_[np.cos(th), np.sin(th)]


def _arc_error(curve: Curve, a: float, b: float) -> float:
    pa, pm, pb = curve.points([a, 0.5 * (a + b), b])
    p = curve.points(_probes(a, b))
    c, r, _ = _arc_through(pa, pm, pb)
    if c is None:
        return float(segment_distance(p, pa, pb).max())
    # a probe off the arc's angular span would be measured to the full circle: also bound the
    # distance to the chord's circle by the arc's own sagitta so that a reversal is caught
    d = np.abs(np.linalg.norm(p - c, axis=1) - r)
    side = np.sign((pb - pa)[0] * (p - pa)[:, 1] - (pb - pa)[1] * (p - pa)[:, 0])
    mside = np.sign((pb - pa)[0] * (pm - pa)[1] - (pb - pa)[1] * (pm - pa)[0])
    wrong = side * mside < 0
    d[wrong] = np.inf
    return float(d.max())
