"""Analytic surfaces with exact sections, and scoring of contours against them.

The benchmarks and the tests need clouds whose true sections are known to far
better than the contours they judge. Each surface here gives

* ``sample(n, noise, seed)``: exactly area-uniform samples (rejection
  sampling by the true area element of a parametrisation, no approximation),
  optionally moved along the surface normal by Gaussian noise of std
  ``noise`` mm;
* ``normals(points)``, ``z_range()`` and ``distance(points)`` (exact
  distance from 3D points to the surface);
* ``section(z, n)``: the exact section at height ``z`` as dense closed
  polylines (every vertex on the curve to rounding error; vertices evenly
  spaced in arc length; outer loops counter-clockwise, holes clockwise);
* ``section_distance(z, pts2d)``: distance from 2D points to the exact
  section curve, by projection onto a dense polyline refined with foot-point
  iteration on the implicit function (converged to ~1e-12 mm; a point whose
  iteration does not converge keeps the polyline distance, good to ~1e-5 mm).

:func:`contour_to_truth` scores the layers of a slice against a surface in
both directions (contour -> truth and truth -> contour).

Everything is float64 millimetres, build axis z. Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import InputError
from .geometry import signed_area

#: Planes closer than this to the bottom or top of a surface's z range are not
#: scored: there the true section is empty or a tiny loop near a tangency,
#: where any distance figure says more about the tangency than the slicer.
SCORE_MARGIN_MM = 1.0
#: Vertex spacing of the dense truth polylines that seed ``section_distance``.
SEED_SPACING_MM = 0.05
#: Vertex spacing to which contours are densified before truth points are
#: measured against them (chord sag below ~1e-5 mm for radii >= 5 mm).
CONTOUR_SPACING_MM = 0.02

# A closed section loop, parametrised over t in [0, 1), and whether it is a hole.
_Loop = tuple[Callable[[np.ndarray], np.ndarray], bool]


def _points3(points) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points must have shape (n, 3), got {p.shape}")
    return p


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _closed_arclength(p: np.ndarray) -> np.ndarray:
    """Cumulative length at each vertex and, last, the whole loop's length."""
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _rejection(rng: np.random.Generator, n: int, draw: Callable[[int], tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Collect ``n`` accepted candidates; ``draw(m)`` returns (candidates, acceptance probabilities)."""
    out, got = [], 0
    while got < n:
        m = max(1024, int(1.3 * (n - got)))
        cand, prob = draw(m)
        keep = rng.random(m) < prob
        out.append(cand[keep])
        got += int(keep.sum())
    return np.concatenate(out)[:n]


class Surface:
    """Base of the analytic surfaces: sampling with noise, sections, section distances.

    Subclasses define ``_sample_clean``, ``implicit``, ``gradient``,
    ``distance``, ``z_range`` and ``_loops``; ``implicit`` is zero exactly on
    the surface and its gradient does not vanish there (away from the
    tangency planes excluded from scoring).
    """

    name = "surface"

    # -- to be defined by each surface -------------------------------------
    def _sample_clean(self, n: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def implicit(self, points: np.ndarray) -> np.ndarray:
        """(n,) float64: zero on the surface, negative inside."""
        raise NotImplementedError

    def gradient(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float64: gradient of :meth:`implicit`."""
        raise NotImplementedError

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) float64, mm: exact distance from 3D points to the surface."""
        raise NotImplementedError

    def z_range(self) -> tuple[float, float]:
        raise NotImplementedError

    def _loops(self, z: float) -> list[_Loop]:
        raise NotImplementedError

    # -- shared ------------------------------------------------------------
    def normals(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float64: outward unit normals at (or the implicit's gradient direction near) ``points``."""
        return _unit(self.gradient(_points3(points)))

    def sample(self, n: int, noise: float = 0.0, seed: int = 0) -> np.ndarray:
        """``n`` area-uniform samples, (n, 3) float64 mm.

        ``noise`` is the std (mm) of a Gaussian offset along the surface
        normal at each clean sample; ``seed`` makes the draw reproducible.
        """
        if n < 0 or noise < 0:
            raise InputError(f"sample needs n >= 0 and noise >= 0, got n={n}, noise={noise}")
        rng = np.random.default_rng(seed)
        p = self._sample_clean(int(n), rng)
        if noise > 0:
            p = p + rng.normal(0.0, noise, len(p))[:, None] * self.normals(p)
        return p

    def section_loops(self, z: float, n: int | None = 2000, spacing: float | None = None) -> list[tuple[np.ndarray, bool]]:
        """Exact section loops at height ``z`` with their hole flags.

        Each loop is ``(pts, hole)``: ``pts`` (m, 2) float64 mm, closed (the
        first vertex is not repeated), vertices on the curve and evenly spaced
        in arc length; outer loops run counter-clockwise, holes clockwise.
        ``m = n``, or, with ``spacing`` (mm), enough vertices for that spacing.
        """
        out = []
        for f, hole in self._loops(float(z)):
            t = np.linspace(0.0, 1.0, 40_000, endpoint=False)
            s = _closed_arclength(f(t))
            length = s[-1]
            m = int(n) if spacing is None else max(int(n or 0), int(np.ceil(length / spacing)))
            m = max(m, 8)
            u = np.interp(np.linspace(0.0, length, m, endpoint=False), s, np.append(t, 1.0))
            pts = f(u)
            if (signed_area(pts) < 0) != hole:
                pts = pts[::-1].copy()
            out.append((pts, hole))
        return out

    def section(self, z: float, n: int = 2000) -> list[np.ndarray]:
        """The exact section at height ``z``: closed loops, each (n, 2) float64 mm (see :meth:`section_loops`)."""
        return [p for p, _ in self.section_loops(z, n)]

    def _implicit2(self, z: float, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p3 = np.column_stack([q, np.full(len(q), z)])
        return self.implicit(p3), self.gradient(p3)[:, :2]

    def _onto_curve(self, z: float, q: np.ndarray, steps: int) -> np.ndarray:
        for _ in range(steps):
            f, g = self._implicit2(z, q)
            q = q - (f / np.einsum("ij,ij->i", g, g))[:, None] * g
        return q

    def section_distance(self, z: float, pts2d: np.ndarray, iters: int = 12) -> np.ndarray:
        """(m,) float64 mm: distance from 2D points to the exact section at ``z``.

        Seeds the foot point on a dense truth polyline (spacing
        ``SEED_SPACING_MM``), then alternates Newton steps onto the implicit
        curve with steps along its tangent (Hartmann's foot-point iteration).
        A point whose foot point did not converge onto the curve keeps the
        polyline distance. ``inf`` when the section is empty.
        """
        pts = np.asarray(pts2d, float).reshape(-1, 2)
        loops = self.section_loops(z, n=64, spacing=SEED_SPACING_MM)
        if not loops:
            return np.full(len(pts), np.inf)
        d0, q, _ = polyline_distance(pts, [(p, True) for p, _ in loops])
        for _ in range(iters):
            q = self._onto_curve(z, q, 2)
            _, g = self._implicit2(z, q)
            t = _unit(np.column_stack([-g[:, 1], g[:, 0]]))
            q = q + np.einsum("ij,ij->i", pts - q, t)[:, None] * t
        q = self._onto_curve(z, q, 3)
        f, g = self._implicit2(z, q)
        d = np.linalg.norm(pts - q, axis=1)
        on_curve = np.abs(f) / np.linalg.norm(g, axis=1) < 1e-10
        ok = np.isfinite(d) & on_curve & (d <= d0 + 1e-3)
        return np.where(ok, d, d0)


class Torus(Surface):
    """Torus of centre radius ``R`` and tube radius ``r`` (mm), centred at the origin.

    ``axis="z"``: symmetry axis vertical; every section with ``|z| < r`` is an
    annulus (outer loop and a hole). ``axis="x"``: lying on its side; sections
    with ``|z| < R - r`` are two loops that merge into one above ``R - r``.
    The default outer diameter is 2 (R + r) = 160 mm.
    """

    def __init__(self, R: float = 55.0, r: float = 25.0, axis: str = "z"):
        if not (R > r > 0):
            raise InputError(f"Torus needs R > r > 0, got R={R}, r={r}")
        if axis not in ("z", "x"):
            raise InputError(f"Torus axis must be 'z' or 'x', got {axis!r}")
        self.R, self.r, self.axis = float(R), float(r), axis
        self.name = f"torus-{axis}"
        # world = local @ M.T; local symmetry axis is local z
        self._M = np.eye(3) if axis == "z" else np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])

    def _to_local(self, p: np.ndarray) -> np.ndarray:
        return p @ self._M

    def _sample_clean(self, n, rng):
        R, r = self.R, self.r

        def draw(m):
            v = rng.uniform(0.0, 2 * np.pi, m)
            return v, (R + r * np.cos(v)) / (R + r)  # area element r (R + r cos v) du dv

        v = _rejection(rng, n, draw)
        u = rng.uniform(0.0, 2 * np.pi, len(v))
        rho = R + r * np.cos(v)
        local = np.column_stack([rho * np.cos(u), rho * np.sin(u), r * np.sin(v)])
        return local @ self._M.T

    def tube_angle(self, points: np.ndarray) -> np.ndarray:
        """(n,) angle v around the tube (0 on the outer equator), radians."""
        q = self._to_local(_points3(points))
        return np.arctan2(q[:, 2], np.hypot(q[:, 0], q[:, 1]) - self.R)

    def implicit(self, points):
        q = self._to_local(_points3(points))
        return np.hypot(np.hypot(q[:, 0], q[:, 1]) - self.R, q[:, 2]) - self.r

    def gradient(self, points):
        q = self._to_local(_points3(points))
        rho = np.hypot(q[:, 0], q[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.column_stack([(rho - self.R) * q[:, 0] / rho, (rho - self.R) * q[:, 1] / rho, q[:, 2]])
        return _unit(c) @ self._M.T

    def distance(self, points):
        return np.abs(self.implicit(points))

    def z_range(self):
        h = self.r if self.axis == "z" else self.R + self.r
        return (-h, h)

    def _loops(self, z):
        R, r = self.R, self.r
        if self.axis == "z":
            if abs(z) > r:
                return []
            w = np.sqrt(max(r * r - z * z, 0.0))

            def circle(rad):
                return lambda t: rad * np.column_stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)])

            return [(circle(R + w), False)] + ([(circle(R - w), True)] if w > 0 else [])
        k = abs(z)
        if k >= R + r:
            return []

        def branch(theta, sign):
            rho = R + r * np.cos(theta)
            return np.column_stack([r * np.sin(theta), sign * np.sqrt(np.maximum(rho * rho - k * k, 0.0))])

        if k < R - r:  # two loops, one each side of y = 0
            return [(lambda t, s=s: branch(2 * np.pi * t, s), False) for s in (1.0, -1.0)]
        # one loop: tube angles |theta| <= theta0; theta = theta0 sin(phi) removes
        # the square-root crowding where the loop crosses y = 0
        theta0 = float(np.arccos(np.clip((k - R) / r, -1.0, 1.0)))

        def loop(t):
            t = np.asarray(t, float)
            up = t < 0.5
            phi = np.where(up, -np.pi / 2 + 2 * np.pi * t, np.pi / 2 - 2 * np.pi * (t - 0.5))
            return branch(theta0 * np.sin(phi), np.where(up, 1.0, -1.0))

        return [(loop, False)]


class Ellipsoid(Surface):
    """Ellipsoid with semi-axes ``a, b, c`` (mm) along x, y, z, centred at the origin."""

    def __init__(self, a: float = 80.0, b: float = 60.0, c: float = 45.0):
        if min(a, b, c) <= 0:
            raise InputError(f"Ellipsoid needs positive semi-axes, got {a}, {b}, {c}")
        self.axes = np.array([a, b, c], float)
        self.name = "ellipsoid"

    def _sample_clean(self, n, rng):
        e = self.axes

        def draw(m):
            u = _unit(rng.normal(size=(m, 3)))  # uniform on the unit sphere
            # area of the image of the sphere's area element under diag(e):
            # prod(e) * |u / e|, at most prod(e) / min(e)
            return u, np.linalg.norm(u / e, axis=1) * e.min()

        return _rejection(rng, n, draw) * e

    def implicit(self, points):
        p = _points3(points)
        return np.sum((p / self.axes) ** 2, axis=1) - 1.0

    def gradient(self, points):
        return 2.0 * _points3(points) / self.axes**2

    def distance(self, points):
        """Exact distance (Eberly's root of the foot-point equation, by bisection)."""
        p = np.abs(_points3(points))
        order = np.argsort(-self.axes)
        e = self.axes[order]
        y = p[:, order]
        e2 = e * e
        lo = np.full(len(y), -e2[2])
        hi = np.maximum(e[0] * np.linalg.norm(y, axis=1), 0.0)

        def G(t):
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.sum((e * y / (e2 + t[:, None])) ** 2, axis=1) - 1.0

        for _ in range(110):
            mid = 0.5 * (lo + hi)
            pos = G(mid) > 0
            lo = np.where(pos, mid, lo)
            hi = np.where(pos, hi, mid)
        t = 0.5 * (lo + hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = e2 * y / (e2 + t[:, None])
        # Degenerate case: y on the smallest axis' plane, inside, foot point off it.
        with np.errstate(divide="ignore", invalid="ignore"):
            x01 = e2[:2] * y[:, :2] / (e2[:2] - e2[2])
            rest = 1.0 - np.sum((x01 / e[:2]) ** 2, axis=1)
        degen = (y[:, 2] == 0) & np.isfinite(rest) & (rest > 0) & (e[1] > e[2])
        if degen.any():
            x[degen, :2] = x01[degen]
            x[degen, 2] = e[2] * np.sqrt(rest[degen])
        return np.linalg.norm(x - y, axis=1)

    def z_range(self):
        return (-float(self.axes[2]), float(self.axes[2]))

    def _loops(self, z):
        a, b, c = self.axes
        if abs(z) >= c:
            return []
        s = np.sqrt(1.0 - (z / c) ** 2)
        return [(lambda t: np.column_stack([a * s * np.cos(2 * np.pi * t), b * s * np.sin(2 * np.pi * t)]), False)]


class Sphere(Surface):
    """Sphere of radius ``R`` (mm) centred at the origin."""

    def __init__(self, R: float = 50.0):
        if R <= 0:
            raise InputError(f"Sphere needs R > 0, got {R}")
        self.R = float(R)
        self.name = "sphere"

    def _sample_clean(self, n, rng):
        return self.R * _unit(rng.normal(size=(n, 3)))

    def implicit(self, points):
        return np.linalg.norm(_points3(points), axis=1) - self.R

    def gradient(self, points):
        return _unit(_points3(points))

    def distance(self, points):
        return np.abs(self.implicit(points))

    def z_range(self):
        return (-self.R, self.R)

    def _loops(self, z):
        if abs(z) >= self.R:
            return []
        rad = np.sqrt(self.R**2 - z * z)
        return [(lambda t: rad * np.column_stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)]), False)]


class Cylinder(Surface):
    """Cylinder of radius ``R`` and height ``h`` (mm), axis z, ``-h/2 <= z <= h/2``.

    ``capped=False`` is the open tube (lateral surface only); ``capped=True``
    adds the two end discs. ``implicit`` is that of the infinite tube, which is
    what the sections (circles of radius ``R`` for ``|z| < h/2``) need.
    """

    def __init__(self, R: float = 40.0, h: float = 80.0, capped: bool = False):
        if R <= 0 or h <= 0:
            raise InputError(f"Cylinder needs R > 0 and h > 0, got R={R}, h={h}")
        self.R, self.h, self.capped = float(R), float(h), bool(capped)
        self.name = "cylinder-capped" if capped else "cylinder"

    def _sample_clean(self, n, rng):
        R, h = self.R, self.h
        side = np.ones(n, bool)
        if self.capped:
            side = rng.random(n) < (2 * np.pi * R * h) / (2 * np.pi * R * h + 2 * np.pi * R * R)
        out = np.empty((n, 3))
        m = int(side.sum())
        a = rng.uniform(0.0, 2 * np.pi, m)
        out[side] = np.column_stack([R * np.cos(a), R * np.sin(a), rng.uniform(-h / 2, h / 2, m)])
        k = n - m
        if k:
            a = rng.uniform(0.0, 2 * np.pi, k)
            rad = R * np.sqrt(rng.random(k))
            zc = np.where(rng.random(k) < 0.5, -h / 2, h / 2)
            out[~side] = np.column_stack([rad * np.cos(a), rad * np.sin(a), zc])
        return out

    def _lateral(self, p):
        rho = np.hypot(p[:, 0], p[:, 1])
        dz = np.maximum(np.abs(p[:, 2]) - self.h / 2, 0.0)
        return np.hypot(rho - self.R, dz)

    def _cap(self, p):
        rho = np.hypot(p[:, 0], p[:, 1])
        return np.hypot(np.maximum(rho - self.R, 0.0), np.abs(p[:, 2]) - self.h / 2)

    def implicit(self, points):
        p = _points3(points)
        return np.hypot(p[:, 0], p[:, 1]) - self.R

    def gradient(self, points):
        p = _points3(points)
        return _unit(np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))]))

    def normals(self, points):
        p = _points3(points)
        g = self.gradient(p)
        if self.capped:
            on_cap = self._cap(p) < self._lateral(p)
            g[on_cap] = np.column_stack([np.zeros((on_cap.sum(), 2)), np.sign(p[on_cap, 2])])
        return g

    def distance(self, points):
        p = _points3(points)
        d = self._lateral(p)
        return np.minimum(d, self._cap(p)) if self.capped else d

    def z_range(self):
        return (-self.h / 2, self.h / 2)

    def _loops(self, z):
        if abs(z) > self.h / 2:
            return []
        R = self.R
        return [(lambda t: R * np.column_stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)]), False)]


# -- polylines and distances ------------------------------------------------
@dataclass
class Polyline:
    """A contour given as a polyline (e.g. a mesh section), duck-typed like ``Contour``.

    Attributes
    ----------
    points : (k, 2) float64, mm
        Vertices; a closed polyline does not repeat its first vertex.
    closed : bool
    hole : bool
    """

    points: np.ndarray
    closed: bool = True
    hole: bool = False

    def length(self, n: int | None = None) -> float:
        p = np.asarray(self.points, float)
        if self.closed:
            return float(_closed_arclength(p)[-1])
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    def sample(self, n: int = 400, endpoint: bool | None = None) -> np.ndarray:
        """``n`` points evenly spaced in arc length; closed polylines omit the repeated end."""
        p = np.asarray(self.points, float)
        if self.closed:
            s = _closed_arclength(p)
            p = np.vstack([p, p[:1]])
        else:
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        if endpoint is None:
            endpoint = not self.closed
        u = np.linspace(0.0, s[-1], n, endpoint=endpoint)
        return np.column_stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])])


def polyline_distance(pts: np.ndarray, polylines: Iterable[tuple[np.ndarray, bool]], k: int = 4):
    """Distance from 2D points to a set of polylines.

    Parameters
    ----------
    pts : (m, 2) float64, mm
    polylines : iterable of ``(vertices (k, 2), closed)``
    k : int
        Nearest vertices whose adjacent segments are tried (exact when the
        vertices are dense compared with the distances measured).

    Returns
    -------
    d : (m,) float64, mm
    foot : (m, 2) float64, mm
        Nearest point on the polylines.
    at_free_end : (m,) bool
        The nearest point is the free end of an open polyline (the point lies
        beyond where the polyline stops).
    """
    pts = np.asarray(pts, float).reshape(-1, 2)
    verts, seg_a, seg_b, after, before, free_start, free_end = [], [], [], [], [], [], []
    base = 0
    for p, closed in polylines:
        p = np.asarray(p, float).reshape(-1, 2)
        m = len(p)
        if m == 0:
            continue
        idx = np.arange(m) + base
        if closed and m >= 2:
            a, b = idx, np.roll(idx, -1)
        else:
            a, b = idx[:-1], idx[1:]
        nseg = sum(len(s) for s in seg_a)
        sid = np.arange(len(a)) + nseg
        aft = np.full(m, -1)
        bef = np.full(m, -1)
        aft[a - base] = sid
        bef[b - base] = sid
        fs = np.zeros(len(a), bool)
        fe = np.zeros(len(a), bool)
        if not closed and len(a):
            fs[0] = fe[-1] = True
        if len(a) == 0:  # a lone vertex: a zero-length segment
            a = b = idx[:1]
            sid = np.array([nseg])
            aft[0] = bef[0] = nseg
            fs = fe = np.array([True])
        verts.append(p)
        seg_a.append(a)
        seg_b.append(b)
        after.append(aft)
        before.append(bef)
        free_start.append(fs)
        free_end.append(fe)
        base += m
    if not verts:
        return np.full(len(pts), np.inf), np.full((len(pts), 2), np.nan), np.zeros(len(pts), bool)
    V = np.vstack(verts)
    A, B = V[np.concatenate(seg_a)], V[np.concatenate(seg_b)]
    after, before = np.concatenate(after), np.concatenate(before)
    fs, fe = np.concatenate(free_start), np.concatenate(free_end)
    kk = min(k, len(V))
    _, nb = cKDTree(V).query(pts, k=kk)
    nb = nb.reshape(len(pts), kk)
    cand = np.concatenate([after[nb], before[nb]], axis=1)  # (m, 2k) segment ids, -1 = none
    valid = cand >= 0
    c = np.where(valid, cand, 0)
    a, ab = A[c], B[c] - A[c]
    L2 = np.einsum("mkj,mkj->mk", ab, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.einsum("mkj,mkj->mk", pts[:, None, :] - a, ab) / L2
    u = np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0)
    foot = a + u[..., None] * ab
    d = np.linalg.norm(pts[:, None, :] - foot, axis=2)
    d[~valid] = np.inf
    j = np.argmin(d, axis=1)
    r = np.arange(len(pts))
    best, ub = c[r, j], u[r, j]
    free = (fs[best] & (ub <= 0.0)) | (fe[best] & (ub >= 1.0))
    return d[r, j], foot[r, j], free


def densify(contour, spacing: float = CONTOUR_SPACING_MM, n_min: int = 2000, n_max: int = 200_000):
    """A contour (``Contour`` or :class:`Polyline`) as a dense polyline ``(vertices, closed)``."""
    length = contour.length(2000) if not isinstance(contour, Polyline) else contour.length()
    n = int(np.clip(np.ceil(length / spacing), n_min, n_max))
    return contour.sample(n, endpoint=not contour.closed), bool(contour.closed)


def distance_stats(d: np.ndarray) -> tuple[float, float, float]:
    """(median, p95, max) of distances; NaNs when there are none."""
    if d.size == 0:
        return (float("nan"),) * 3
    return float(np.median(d)), float(np.quantile(d, 0.95)), float(d.max())


def contour_to_truth(layers, shape: Surface, samples: int = 2000, truth_samples: int = 2000,
                     margin: float = SCORE_MARGIN_MM) -> dict:
    """Score the contours of ``layers`` against the exact sections of ``shape``.

    Parameters
    ----------
    layers : iterable of ``Layer`` (or a ``SliceResult``)
        Each has ``z`` and ``contours``; a contour is a ``Contour`` or a
        :class:`Polyline` (anything with ``sample(n, endpoint)``, ``closed``
        and ``length``).
    shape : Surface
    samples : int
        Points per contour (evenly spaced in its parameter) measured against the truth.
    truth_samples : int
        Points per truth loop (evenly spaced in arc length) measured against the contours,
        which are densified to ``CONTOUR_SPACING_MM`` for that.
    margin : float, mm
        Planes within ``margin`` of the bottom or top of ``shape.z_range()``
        are not scored (``excluded_layers``): there the true section is empty
        or a tiny loop at a tangency.

    Returns
    -------
    dict with
        ``median``, ``p95``, ``max``: contour -> truth distances, mm, over all
        contour samples of the scored layers;
        ``truth_to_contour_median``, ``truth_to_contour_p95``, ``truth_to_contour_max``:
        truth -> contour distances, mm (a missing piece of contour shows here),
        over the scored layers that have contours;
        ``missing_layers``: scored layers with no contour at all (their truth
        is not in the truth -> contour figures; count them as failures);
        ``missing_z``; ``loop_count_mismatch``: scored layers whose number of
        closed contours differs from the number of true loops;
        ``scored_layers``, ``excluded_layers``, ``open_contours``.
    """
    layers = getattr(layers, "layers", layers)
    zmin, zmax = shape.z_range()
    c2t, t2c, missing, mismatch = [], [], [], []
    scored = excluded = n_open = 0
    for layer in layers:
        z = float(layer.z)
        truth = shape.section_loops(z, n=truth_samples) if zmin + margin < z < zmax - margin else []
        if not truth:
            excluded += 1
            continue
        scored += 1
        contours = list(layer.contours)
        if not contours:
            missing.append(z)
            continue
        c2t.append(shape.section_distance(z, np.vstack([c.sample(samples) for c in contours])))
        dense = [densify(c) for c in contours]
        n_open += sum(not closed for _, closed in dense)
        for tp, _ in truth:
            t2c.append(polyline_distance(tp, dense)[0])
        if sum(closed for _, closed in dense) != len(truth):
            mismatch.append(z)
    med, p95, mx = distance_stats(np.concatenate(c2t) if c2t else np.zeros(0))
    tmed, tp95, tmx = distance_stats(np.concatenate(t2c) if t2c else np.zeros(0))
    return {
        "median": med, "p95": p95, "max": mx,
        "truth_to_contour_median": tmed, "truth_to_contour_p95": tp95, "truth_to_contour_max": tmx,
        "missing_layers": len(missing), "missing_z": missing,
        "loop_count_mismatch": len(mismatch), "mismatch_z": mismatch,
        "scored_layers": scored, "excluded_layers": excluded, "open_contours": n_open,
    }


def chain_segments(segments: np.ndarray, tol: float = 1e-7) -> list[tuple[np.ndarray, bool]]:
    """Join loose 2D segments (a mesh section) into polylines.

    Parameters
    ----------
    segments : (m, 2, 2) float64, mm
    tol : float, mm
        End points closer than this are the same vertex.

    Returns
    -------
    list of ``(vertices (k, 2), closed)``; a closed polyline does not repeat
    its first vertex. Open ones run between free ends (a hole in the mesh).
    """
    seg = np.asarray(segments, float).reshape(-1, 2, 2)
    if len(seg) == 0:
        return []
    ends = seg.reshape(-1, 2)
    pairs = cKDTree(ends).query_pairs(tol, output_type="ndarray")
    n = len(ends)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
    _, label = connected_components(g, directed=False)
    a, b = label[0::2], label[1::2]
    keep = a != b
    a, b, seg = a[keep], b[keep], seg[keep]
    pos = {}
    for i in range(len(a)):
        pos.setdefault(a[i], seg[i, 0])
        pos.setdefault(b[i], seg[i, 1])
    adj: dict[int, list[tuple[int, int]]] = {}
    for i, (u, v) in enumerate(zip(a.tolist(), b.tolist())):
        adj.setdefault(u, []).append((i, v))
        adj.setdefault(v, []).append((i, u))
    used = np.zeros(len(a), bool)
    out = []

    def walk(start):
        path, node = [start], start
        while True:
            nxt = next(((s, w) for s, w in adj[node] if not used[s]), None)
            if nxt is None:
                return path
            used[nxt[0]] = True
            node = nxt[1]
            path.append(node)

    starts = [u for u, e in adj.items() if len(e) % 2 == 1] + list(adj)
    for s in starts:
        while any(not used[i] for i, _ in adj[s]):
            path = walk(s)
            closed = len(path) > 2 and path[-1] == path[0]
            verts = np.array([pos[v] for v in (path[:-1] if closed else path)])
            out.append((verts, closed))
    return out
