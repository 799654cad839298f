"""Distances to the exact geometry: points to a face curve, points to a ruled slab side (numpy/scipy).

What the fabrication outputs are measured against: the face curves and the
ruled sides exactly as the builder made them (:class:`~.curves.Curve` rows
of the side patches), by Newton projection from the nearest point of a dense
sampling. Used by the G-code self-check, the tests and ``bench/fabrication.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core.analytic import polyline_distance as core_polyline_distance
from ..core.geometry import inside_polygons
from .curves import Curve


def curve_distance(curve: Curve, points: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Distances (m,) mm from plane points (m, 2) to ``curve``, to ~1e-9 mm.

    Nearest of 64 samples per span, then Newton steps on ``(C(u) - q) . C'(u) = 0``
    (a polygon: the nearest point of the two edges at the nearest vertex span).
    """
    q = np.asarray(points, float).reshape(-1, 2)
    per = 64
    u0 = np.arange(curve.n * per) / per
    _, k = cKDTree(curve.points(u0)).query(q)
    u = u0[k]
    if curve.degree == 1:
        best = np.full(len(q), np.inf)
        for shift in (-1, 0):  # the edges on both sides of the nearest sample's span
            i = np.floor(u).astype(int) + shift
            a, b = curve.points(i), curve.points(i + 1)
            d = b - a
            t = np.clip(np.einsum("ij,ij->i", q - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1)
            best = np.minimum(best, np.linalg.norm(q - a - t[:, None] * d, axis=1))
        return best
    h = 1.0 / per
    if getattr(curve, "knots", None) is not None:
        # C0 at its corners: Newton on each of the three spans about the nearest sample, held in
        # that span (so that it cannot step across a corner), the nearest foot kept
        i = np.floor(u + 0.5 * h)
        return np.min([_newton_on(curve, q, np.clip(u, i + k, i + k + 1), i + k, iterations, h)
                       for k in (-1, 0, 1)], axis=0)
    for _ in range(iterations):
        r = curve.points(u) - q
        d1, d2 = curve.points(u, 1), curve.points(u, 2)
        f = np.einsum("ij,ij->i", r, d1)
        fp = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", r, d2)
        step = np.where(fp > 0, -f / np.where(fp > 0, fp, 1.0), 0.0)
        u = u + np.clip(step, -h, h)
    return np.linalg.norm(curve.points(u) - q, axis=1)


def _newton_on(curve: Curve, q: np.ndarray, u: np.ndarray, lo: np.ndarray, iterations: int, h: float) -> np.ndarray:
    """Distances from ``q`` to the span ``[lo, lo + 1]`` of ``curve``: Newton steps from ``u`` held in it
    (its polynomial continued to the span's ends: the end points are the span's own)."""
    hi = lo + 1.0
    for _ in range(2 * iterations):
        # evaluate inside the span: at its right end, the span's own end point (not the next span's start)
        x = np.minimum(u, np.nextafter(hi, lo))
        r = curve.points(x) - q
        d1, d2 = curve.points(x, 1), curve.points(x, 2)
        f = np.einsum("ij,ij->i", r, d1)
        fp = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", r, d2)
        step = np.where(fp > 0, -f / np.where(fp > 0, fp, 1.0), 0.0)
        u = np.clip(u + np.clip(step, -4 * h, 4 * h), lo, hi)
    return np.linalg.norm(curve.points(np.minimum(u, np.nextafter(hi, lo))) - q, axis=1)


def hausdorff(curve: Curve, points: np.ndarray, closed_points: bool = True, per_span: int = 32) -> float:
    """Two-way distance (mm) between ``curve`` and a dense polyline ``points`` (m, 2).

    ``points`` must already be dense along the approximation (e.g. an arc or a
    Bezier flattened to 1e-4 mm); the curve side is sampled ``per_span`` per span.
    """
    p = np.asarray(points, float)
    a = float(curve_distance(curve, p).max())
    keep = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-12]
    p = p[keep]
    if closed_points and len(p) > 1 and np.linalg.norm(p[-1] - p[0]) <= 1e-12:
        p = p[:-1]  # the closing copy of the first point
    poly = np.vstack([p, p[:1]]) if closed_points else p
    c = curve.sample(per_span)
    return max(a, float(polyline_distance(c, poly).max()))


def polyline_distance(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distances (m,) from points ``q`` (m, 2) to the open polyline ``poly`` (k, 2)
    (:func:`thicklayer.core.analytic.polyline_distance`, the nearest-vertices search)."""
    return core_polyline_distance(q, [(poly, False)])[0]


def inside(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Even-odd containment (m,) bool of plane points (m, 2) in a set of closed polygons (k, 2) each
    (:func:`thicklayer.core.geometry.inside_polygons`)."""
    return inside_polygons(points, polygons)


@dataclass(frozen=True)
class RuledSide:
    """The ruled side between two face curves: ``S(u, t) = (1 - t) C0(u) + t C1(u)``, ``z = z0 + t (z1 - z0)``.

    The builder's slanted side (a side patch of two rows): ``bottom`` and
    ``top`` share the parameter u (same pole count, seams aligned, paired by
    :mod:`thicklayer.planning.pairing`), so the ruling at u joins the points of
    equal u.
    """

    bottom: Curve
    top: Curve

    @property
    def z0(self) -> float:
        return self.bottom.z

    @property
    def z1(self) -> float:
        return self.top.z

    @property
    def n(self) -> int:
        return self.bottom.n

    def point(self, u, t) -> np.ndarray:
        u, t = np.broadcast_arrays(np.asarray(u, float), np.asarray(t, float))
        u, t = u.ravel(), t.ravel()
        xy = (1 - t)[:, None] * self.bottom.points(u) + t[:, None] * self.top.points(u)
        return np.c_[xy, self.z0 + t * (self.z1 - self.z0)]

    def normal(self, u, t) -> np.ndarray:
        """Unit normals (m, 3) pointing away from the material (outward for an outer side, into a hole)."""
        u, t = np.broadcast_arrays(np.asarray(u, float), np.asarray(t, float))
        u, t = u.ravel(), t.ravel()
        su = (1 - t)[:, None] * self.bottom.points(u, 1) + t[:, None] * self.top.points(u, 1)
        st = np.c_[self.top.points(u) - self.bottom.points(u), np.full(len(u), self.z1 - self.z0)]
        su3 = np.c_[su, np.zeros(len(u))]
        nrm = np.cross(su3, st)
        return nrm / np.linalg.norm(nrm, axis=1)[:, None]

    def twist_deg(self, per_span: int = 8) -> float:
        """Largest turn (degrees) of the side's normal along one ruling, from the bottom to the top face.

        0 on a developable side (a cone, a cylinder, a prism): there a wire's
        kerf offset is exact. Where the side twists, the side moved by the kerf
        is no longer ruled: a straight wire on one ruling's offset stays within
        about ``r (1 - cos(twist / 2)) / 2`` of it (the hot wire's lines are
        then held at ``r`` by :func:`thicklayer.fabrication.hotwire._held_lines`).
        """
        u = np.arange(self.n * per_span) / per_span
        n0, n1 = self.normal(u, 0.0), self.normal(u, 1.0)
        return float(np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n0, n1), -1.0, 1.0))).max())

    def project(self, points: np.ndarray, iterations: int = 12,
                extend: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest points of the side to points (m, 3).

        The side is taken extended along its rulings by ``extend`` times its
        height beyond both faces (t in [-extend, 1 + extend]): a point near a
        face of a leaning side is nearest to the surface just beyond the face,
        and that is where a wire passing it cuts. Returns ``(u, t, signed
        distance)``, the distance positive on the side the normal points to
        (away from the material).
        """
        q = np.asarray(points, float).reshape(-1, 3)
        # starts: the 3 rulings (of 8 per knot span) nearest to each point, and the foot on each;
        # a leaning, twisting side has local minima of the distance (a narrow spike of a contour
        # puts two sheets of the side close together), so the nearest foot found is kept
        uu = np.arange(self.n * 8) / 8
        p0 = np.c_[self.bottom.points(uu), np.full(len(uu), self.z0)]
        d = np.c_[self.top.points(uu), np.full(len(uu), self.z1)] - p0
        dd = np.einsum("ij,ij->i", d, d)
        starts = []
        for lo in range(0, len(q), 512):
            w = q[lo:lo + 512, None, :] - p0[None]
            t = np.clip(np.einsum("mij,ij->mi", w, d) / dd, -extend, 1 + extend)
            dist = np.linalg.norm(w - t[:, :, None] * d[None], axis=2)
            j = np.argpartition(dist, 3, axis=1)[:, :3]
            starts.append((uu[j], np.take_along_axis(t, j, axis=1)))
        us = np.vstack([a for a, _ in starts])
        ts = np.vstack([b for _, b in starts])
        starts = [(us[:, j], ts[:, j]) for j in range(3)]
        if self.bottom.knots is not None:
            # C0 at its corners (where the nearest point may be the corner's ruling itself): from
            # each start, Newton held in each of the three spans about it, the nearest foot kept
            span = [np.floor(u0 + 1e-9) for u0, _ in starts]
            starts = [(np.clip(u0, i + k, i + k + 1), t0, i + k) for (u0, t0), i in zip(starts, span)
                      for k in (-1, 0, 1)]
        else:
            starts = [(u0, t0, None) for u0, t0 in starts]
        best = None
        for u0, t0, lo in starts:
            u, t = self._newton(q, u0.copy(), t0.copy(), iterations, extend, lo)
            d = np.linalg.norm(q - self.point(u, t), axis=1)
            if best is None:
                best = [u, t, d]
            else:
                better = d < best[2]
                for b, v in zip(best, (u, t, d)):
                    b[better] = v[better]
        u, t, d = best
        s = self.point(u, t)
        sign = np.sign(np.einsum("ij,ij->i", q - s, self.normal(u, t)))
        return np.mod(u, self.n), t, np.where(sign == 0, 1.0, sign) * d

    def _newton(self, q, u, t, iterations: int, extend: float, lo: np.ndarray | None = None):
        """Newton steps on the squared distance from (u, t) (second derivatives included); with ``lo``,
        u held in the span ``[lo, lo + 1]`` (evaluated on that span's own polynomial up to its end),
        and where it rests on an end, t stepped alone (the distance along a ruling is quadratic in t)."""
        h = self.z1 - self.z0
        c0, c1 = self.bottom, self.top
        for _ in range(iterations):
            x = u if lo is None else np.minimum(u, np.nextafter(lo + 1.0, lo))
            p0, p1 = c0.points(x), c1.points(x)
            d0, d1 = c0.points(x, 1), c1.points(x, 1)
            e0, e1 = c0.points(x, 2), c1.points(x, 2)
            r = np.c_[(1 - t)[:, None] * p0 + t[:, None] * p1, self.z0 + t * h] - q
            su = np.c_[(1 - t)[:, None] * d0 + t[:, None] * d1, np.zeros(len(u))]
            st = np.c_[p1 - p0, np.full(len(u), h)]
            suu = np.c_[(1 - t)[:, None] * e0 + t[:, None] * e1, np.zeros(len(u))]
            sut = np.c_[d1 - d0, np.zeros(len(u))]
            g = np.c_[np.einsum("ij,ij->i", r, su), np.einsum("ij,ij->i", r, st)]
            a = np.einsum("ij,ij->i", su, su) + np.einsum("ij,ij->i", r, suu)
            b = np.einsum("ij,ij->i", su, st) + np.einsum("ij,ij->i", r, sut)
            c = np.einsum("ij,ij->i", st, st)
            det = a * c - b * b
            ok = det > 1e-18 * np.maximum(a * c, 1e-300)
            du = np.where(ok, -(c * g[:, 0] - b * g[:, 1]) / np.where(ok, det, 1), -g[:, 0] / np.maximum(a, 1e-12))
            dt = np.where(ok, -(a * g[:, 1] - b * g[:, 0]) / np.where(ok, det, 1), 0.0)
            u = u + np.clip(du, -0.25, 0.25)
            if lo is not None:
                out = (u < lo) | (u > lo + 1.0)
                u = np.clip(u, lo, lo + 1.0)
                dt = np.where(out, -g[:, 1] / np.maximum(c, 1e-300), dt)
            t = np.clip(t + np.clip(dt, -0.25, 0.25), -extend, 1.0 + extend)
        if lo is not None:
            u = np.minimum(u, np.nextafter(lo + 1.0, lo))
        return u, t
