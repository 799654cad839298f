"""Implicit smooth shapes for the benchmark family: superquadrics and blobs, their clouds and exact sections.

Neither has a closed-form area-uniform sampler or section, so:

* **Clouds**, superquadric: exactly area-uniform. It is star-shaped about
  its centre and its implicit function below is homogeneous of degree 1, so
  the ray along a uniformly random direction ``u`` meets the surface at
  ``x = u / G(u)`` exactly; such points have the surface density
  ``(u . n) / |x|^2`` (the solid angle an area element subtends), so
  keeping each with probability ``|x|^2 / (u . n)`` (over its largest value)
  makes them area-uniform (rejection sampling).
* **Clouds**, blob: candidates are area-uniform points of its spheres moved
  onto the surface by Newton steps along the gradient (to ``|f| < 1e-9``
  mm), then thinned to an even density: each is kept with probability
  proportional to the area it stands for (the squared distance to its 8th
  nearest candidate). On the surface to 1e-9 mm, area-uniform only to
  within the noise of that density estimate, like a scan.
* Noise is Gaussian along the unit gradient.
* **Sections**: marching squares (contourpy) of the implicit function on a
  grid in the plane, resampled every ``spacing`` mm of arc length, and every
  vertex moved onto the exact section curve by Newton steps in the plane
  (``|f| / |grad f| < 1e-9`` mm). So the truth is exact at its vertices; the
  chord between two vertices ``spacing`` apart strays from the curve by
  ``spacing^2 * curvature / 8`` (1e-5 mm for 0.02 mm on a 5 mm radius).

Pure numpy/scipy plus contourpy (which matplotlib, an Open3D dependency,
brings); used by :mod:`family` only.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class Superquadric:
    """A superellipsoid with semi-axes ``a, b, c`` (mm) and exponents ``p`` (around z) and ``q`` (along z).

    ``f(x) = ((|x/a|^p + |y/b|^p)^(q/p) + |z/c|^q)^(1/q) - 1``: an ellipsoid
    for p = q = 2, boxier (flatter faces, tighter rounded edges) as they
    grow; for p, q > 2 the surface is C2 and the gradient never vanishes on it.
    """

    name = "superquadric"

    def __init__(self, a: float, b: float, c: float, p: float, q: float):
        self.axes = np.array([a, b, c], float)
        self.p, self.q = float(p), float(q)

    def _g(self, x: np.ndarray) -> np.ndarray:
        u = np.abs(x / self.axes)
        return ((u[:, 0] ** self.p + u[:, 1] ** self.p) ** (self.q / self.p) + u[:, 2] ** self.q) ** (1 / self.q)

    def implicit(self, x: np.ndarray) -> np.ndarray:
        return self._g(np.asarray(x, float)) - 1.0

    def gradient(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        p, q = self.p, self.q
        u = x / self.axes
        au = np.abs(u)
        s = au[:, 0] ** p + au[:, 1] ** p
        with np.errstate(divide="ignore", invalid="ignore"):
            g = (s ** (q / p) + au[:, 2] ** q) ** (1 / q)
            dg_dS = g ** (1 - q) / q  # dG/d(S^(q/p) + |w|^q)
            sq = np.where(s > 0, (q / p) * s ** (q / p - 1), 0.0)
            gx = dg_dS * sq * p * au[:, 0] ** (p - 1) * np.sign(u[:, 0]) / self.axes[0]
            gy = dg_dS * sq * p * au[:, 1] ** (p - 1) * np.sign(u[:, 1]) / self.axes[1]
            gz = dg_dS * q * au[:, 2] ** (q - 1) * np.sign(u[:, 2]) / self.axes[2]
        return np.nan_to_num(np.column_stack([gx, gy, gz]))

    def bound(self) -> float:
        return float(self.axes.max())

    def sample_clean(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` exactly area-uniform points (rejection from the radial projection; module docstring)."""
        out, got = [], 0
        while got < n:
            u = rng.normal(size=(max(1024, 3 * (n - got)), 3))
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            x = u / self._g(u)[:, None]  # f is homogeneous of degree 1: exactly on the surface
            g = self.gradient(x)
            cos = np.einsum("ij,ij->i", u, g) / np.linalg.norm(g, axis=1)
            w = np.einsum("ij,ij->i", x, x) / cos
            keep = rng.random(len(x)) < w / w.max()
            out.append(x[keep])
            got += int(keep.sum())
        return np.concatenate(out)[:n]

    def describe(self) -> str:
        a, b, c = self.axes
        return f"superquadric {a:.1f} {b:.1f} {c:.1f} p {self.p:.1f} q {self.q:.1f}"


class Blob:
    """A smooth union of spheres (centres (k, 3), radii (k,), mm) blended over ``blend`` mm.

    ``f(x) = -blend * log(sum_i exp(-(|x - c_i| - r_i) / blend))``: the
    smooth minimum of the spheres' signed distances, a distance-like
    function (|grad f| <= 1) whose zero set is the union with fillets about
    ``blend`` wide where the spheres meet. Smooth everywhere but at the
    centres, which lie inside.
    """

    name = "blob"

    def __init__(self, centres, radii, blend: float):
        self.c = np.asarray(centres, float).reshape(-1, 3)
        self.r = np.asarray(radii, float).ravel()
        self.blend = float(blend)

    def _d(self, x):
        diff = np.asarray(x, float)[:, None, :] - self.c[None]
        dist = np.linalg.norm(diff, axis=2)
        return diff, dist, dist - self.r

    def implicit(self, x: np.ndarray) -> np.ndarray:
        _, _, d = self._d(x)
        m = d.min(axis=1)
        return m - self.blend * np.log(np.exp(-(d - m[:, None]) / self.blend).sum(axis=1))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        diff, dist, d = self._d(x)
        w = np.exp(-(d - d.min(axis=1)[:, None]) / self.blend)
        w /= w.sum(axis=1, keepdims=True)
        return np.einsum("ij,ijk->ik", w, diff / np.maximum(dist, 1e-300)[:, :, None])

    def bound(self) -> float:
        return float((np.linalg.norm(self.c, axis=1) + self.r).max() + self.blend * np.log(len(self.r)) + 1.0)

    def sample_clean(self, n: int, rng: np.random.Generator, oversample: int = 3) -> np.ndarray:
        """``n`` points at an even density (module docstring)."""
        cand = self._candidates(oversample * n, rng)
        r8 = cKDTree(cand).query(cand, k=9, workers=-1)[0][:, -1]
        w = r8 ** 2
        pts = cand[rng.random(len(cand)) < w / np.quantile(w, 0.99)]
        if len(pts) < n:  # not expected at 3x oversampling; top up the same way
            pts = np.vstack([pts, self.sample_clean(n - len(pts), rng, oversample)])
        return pts[rng.permutation(len(pts))[:n]]

    def _candidates(self, m: int, rng: np.random.Generator) -> np.ndarray:
        area = self.r ** 2
        k = rng.choice(len(self.r), size=m, p=area / area.sum())
        d = rng.normal(size=(m, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        x = self.c[k] + self.r[k, None] * d
        return onto_surface(self, x)

    def describe(self) -> str:
        return f"blob of {len(self.r)} spheres r {self.r.min():.1f}-{self.r.max():.1f} blend {self.blend:.1f}"


def onto_surface(surf, x: np.ndarray, steps: int = 30, tol: float = 1e-9) -> np.ndarray:
    """Points moved onto ``surf``'s zero set by Newton steps along the gradient (to ``|f| / |g| < tol``)."""
    x = np.array(x, float)
    todo = np.arange(len(x))
    for _ in range(steps):
        f = surf.implicit(x[todo])
        g = surf.gradient(x[todo])
        gg = np.maximum(np.einsum("ij,ij->i", g, g), 1e-300)
        x[todo] -= (f / gg)[:, None] * g
        todo = todo[np.abs(f) / np.sqrt(gg) > tol]
        if not len(todo):
            break
    return x


def sample(surf, n: int, noise: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` points on ``surf`` (see the module docstring), Gaussian noise of std ``noise`` along the normal, mm."""
    pts = surf.sample_clean(n, rng)
    if noise > 0:
        g = surf.gradient(pts)
        pts = pts + rng.normal(0.0, noise, n)[:, None] * (g / np.linalg.norm(g, axis=1, keepdims=True))
    return pts


def implicit_section(surf, rot: np.ndarray, z: float, spacing: float, grid: int = 700) -> list[tuple[np.ndarray, bool]]:
    """The section at height ``z`` of ``surf`` turned by ``rot`` (world = rot @ body): ``[(vertices (k, 2), closed)]``.

    Marching squares on a ``grid`` x ``grid`` lattice over the shape's
    bounding disc, resampled every ``spacing`` mm and moved onto the curve
    (see the module docstring).
    """
    import contourpy

    R = surf.bound()
    t = np.linspace(-R, R, grid)
    X, Y = np.meshgrid(t, t)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))])
    F = surf.implicit(P @ rot).reshape(X.shape)
    gen = contourpy.contour_generator(X, Y, F, line_type=contourpy.LineType.Separate)
    out = []
    for line in gen.lines(0.0):
        line = np.asarray(line, float)
        closed = len(line) > 3 and np.linalg.norm(line[0] - line[-1]) < 1e-9
        if not closed or len(line) < 4:
            continue  # every section of a closed surface inside the lattice is a closed loop
        line = line[:-1]
        seg = np.linalg.norm(np.diff(np.vstack([line, line[:1]]), axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        m = max(8, int(np.ceil(s[-1] / spacing)))
        u = np.linspace(0.0, s[-1], m, endpoint=False)
        ext = np.vstack([line, line[:1]])
        q = np.column_stack([np.interp(u, s, ext[:, 0]), np.interp(u, s, ext[:, 1])])
        out.append((onto_section(surf, rot, z, q), True))
    return out


def onto_section(surf, rot: np.ndarray, z: float, q: np.ndarray, steps: int = 12, tol: float = 1e-9) -> np.ndarray:
    """2D points of the plane ``z`` moved onto the section of ``surf`` turned by ``rot`` (Newton in the plane)."""
    q = np.array(q, float)
    for _ in range(steps):
        p3 = np.column_stack([q, np.full(len(q), float(z))])
        f = surf.implicit(p3 @ rot)
        g = (surf.gradient(p3 @ rot) @ rot.T)[:, :2]
        gg = np.maximum(np.einsum("ij,ij->i", g, g), 1e-300)
        q = q - (f / gg)[:, None] * g
        if (np.abs(f) / np.sqrt(gg)).max() < tol:
            break
    return q


def trim_to_kept(loops: list[tuple[np.ndarray, bool]], kept) -> list[tuple[np.ndarray, bool]]:
    """Section polylines cut to where ``kept(points (k, 2)) -> bool (k,)`` holds: the pieces over a cut become open.

    A closed loop wholly kept stays closed; a closed loop partly kept is
    rotated to start at a removed vertex and split into the open runs of
    kept vertices; an open polyline is split likewise.
    """
    out = []
    for p, closed in loops:
        k = np.asarray(kept(p), bool)
        if k.all():
            out.append((p, closed))
            continue
        if not k.any():
            continue
        if closed:
            s = int(np.flatnonzero(~k)[0])
            p, k = np.roll(p, -s, axis=0), np.roll(k, -s)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], k.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= 2:
                out.append((p[a:b], False))
    return out
