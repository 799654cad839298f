"""Closed plane curves of slab faces: exact forms for files, approximations within a chord tolerance.

numpy only. A :class:`Curve` is one boundary curve of a slab face exactly as
the builder made it (a row of a side patch, :mod:`thicklayer.planning.patches`):

* ``degree == 3``: the uniform periodic cubic B-spline of the shared section
  space, parameter ``u`` in ``[0, n)`` with ``n`` poles, C2 everywhere;
* ``degree == 1``: the closed polygon through the poles (``vertical="outer"``
  prisms), parameter ``u`` in ``[0, n)``, vertex ``k`` at ``u = k``.

Outer curves run counter-clockwise seen from +z, holes clockwise. Every form
written to a file is either exact (:meth:`Curve.bezier`, :meth:`Curve.clamped`)
or within a stated chord tolerance of the curve (:meth:`Curve.polyline`,
:meth:`Curve.arcs`): the largest distance between the approximation and the
exact curve, both ways.
"""

from __future__ import annotations

from dataclasses import dataclass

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
        Poles of the uniform periodic cubic (``degree`` 3) or vertices of the polygon (1).
    degree : int
        3 or 1.
    hole : bool
        An inner boundary (clockwise; material outside it).
    z : float, mm
        Height of the face the curve bounds.
    """

    poles: np.ndarray
    degree: int = 3
    hole: bool = False
    z: float = 0.0

    @property
    def n(self) -> int:
        return len(self.poles)

    # -- evaluation ----------------------------------------------------------
    def _span(self, u) -> tuple[np.ndarray, np.ndarray]:
        u = np.mod(np.asarray(u, float), self.n)
        i = np.minimum(np.floor(u).astype(int), self.n - 1)
        return i, u - i

    def points(self, u, order: int = 0) -> np.ndarray:
        """Points (or ``order``-th derivatives in u) (len(u), 2) at parameters ``u`` (taken modulo n)."""
        i, t = self._span(np.atleast_1d(u))
        p = np.asarray(self.poles, float)
        n = self.n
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
        """The same curve run the other way (for a cubic, u -> n - 3 - u up to a shift)."""
        return Curve(np.asarray(self.poles, float)[::-1].copy(), self.degree, self.hole, self.z)

    # -- measures ------------------------------------------------------------
    @property
    def signed_area(self) -> float:
        """Exact enclosed area, mm^2 (positive counter-clockwise)."""
        from ..core.geometry import signed_area
        from ..planning.sections import curve_area

        p = np.asarray(self.poles, float)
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
        """The cubic as ``n`` Bezier segments (n, 4, 2), exactly (span k is u in [k, k+1])."""
        if self.degree != 3:
            raise ValueError("bezier() is for the cubic; a polygon is its own exact form")
        p = np.asarray(self.poles, float)
        p1, p2, p3 = np.roll(p, -1, 0), np.roll(p, -2, 0), np.roll(p, -3, 0)
        return np.stack([(p + 4 * p1 + p2) / 6, (2 * p1 + p2) / 3, (p1 + 2 * p2) / 3, (p1 + 4 * p2 + p3) / 6], 1)

    def clamped(self) -> tuple[np.ndarray, np.ndarray]:
        """The cubic as a clamped (open) B-spline: control points (n + 3, 2) and knots
        ``[0, 0, 0, 0, 1, ..., n - 1, n, n, n, n]``, exactly the same curve over u in [0, n]
        (the form CAD and CAM programs read from DXF)."""
        if self.degree != 3:
            raise ValueError("clamped() is for the cubic")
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

        Starts from 16 intervals and halves every interval whose chord is
        farther than 0.9 ``tolerance`` from the curve at eight interior probes
        per knot span it covers (a polygon is returned as it is: its corners
        are its vertices). The first vertex is not repeated.
        """
        if self.degree == 1:
            return np.asarray(self.poles, float).copy()
        u = _refine(self, _start(self.n), lambda a, b: _chord_error(self, a, b), 0.9 * tolerance, max_depth)
        return self.points(u[:-1])

    def arcs(self, tolerance: float, max_depth: int = 24) -> tuple[np.ndarray, np.ndarray]:
        """A closed chain of circular arcs within ``tolerance`` (mm) of the curve, both ways.

        Returns the vertices (m, 2) and each vertex's DXF bulge (m,): the arc
        from vertex k to vertex k + 1 (cyclically) has ``bulge = tan(angle / 4)``,
        positive counter-clockwise, 0 for a straight segment. Each arc passes
        through the curve's ends and its mid-parameter point; from 16
        intervals, each is halved until eight interior probes per knot span
        are within 0.9 ``tolerance`` of its arc.
        """
        if self.degree == 1:
            p = np.asarray(self.poles, float).copy()
            return p, np.zeros(len(p))
        u = _refine(self, _start(self.n), lambda a, b: _arc_error(self, a, b), 0.9 * tolerance, max_depth)
        bulges = np.array([_arc_through(*self.points([a, 0.5 * (a + b), b]))[2] for a, b in zip(u[:-1], u[1:])])
        return self.points(u[:-1]), bulges


def _bezier_at(b: np.ndarray, t: np.ndarray) -> np.ndarray:
    s = (1 - t)[:, None]
    t = t[:, None]
    return s ** 3 * b[:, 0] + 3 * s * s * t * b[:, 1] + 3 * s * t * t * b[:, 2] + t ** 3 * b[:, 3]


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


def _start(n: int) -> np.ndarray:
    return np.linspace(0.0, float(n), min(n, 16) + 1)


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
