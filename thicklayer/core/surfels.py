"""Quadric surfels: one implicit quadric per point by weighted least squares (paper, section 3).

The paper normalises the global quadric with ``d = -1``, which fails for
surfaces through or near the origin (the true ``d`` is 0 there) and is badly
conditioned far from it. Here every surfel is fitted in a local frame centred
at its point, with axes from a weighted PCA of the neighbourhood and
coordinates scaled by the neighbourhood radius. In that frame the quadric

    F(u, v, w) = w - (a u^2 + b uv + c v^2 + g uw + h vw + i w^2 + d u + e v + f) = 0

is normalised by its w coefficient (the normal direction, never 0 for a
surface through the neighbourhood), so the fit is a well-conditioned linear
least-squares problem. It is a full quadric: spheres and cylinders are
reproduced exactly. The three w-terms are damped by a ridge term that grows
with the noise estimate, since under noise they mostly fit noise.

The quadric is stored in the build frame, relative to its point p:
``F(y) = y^T A y + 2 b^T y + c`` with ``y = x - p``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..progress import ProgressFn, default_workers, report
from .stats import local_frames


@dataclass
class Surfels:
    """Per-point quadrics in the build frame.

    Attributes
    ----------
    points : (n, 3) float64, mm
    A : (n, 3, 3) float64
        Symmetric quadratic part, 1/mm.
    b : (n, 3) float64
        Half the linear part (dimensionless); ``2 b`` is the gradient at p.
    c : (n,) float64, mm
        Value of F at p (the signed offset of p from its surfel, to first order).
    radius : (n,) float64, mm
        Distance to the farthest neighbour used (the surfel's support).
    residual : (n,) float64, mm
        Weighted RMS of the fit (a local noise estimate).
    """

    points: np.ndarray
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    radius: np.ndarray
    residual: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def normals(self) -> np.ndarray:
        """Unit gradients of the surfels at their points, (n, 3)."""
        g = self.b
        return g / np.linalg.norm(g, axis=1, keepdims=True)

    def value(self, i: np.ndarray, x: np.ndarray) -> np.ndarray:
        """F_i(x) for points x (m, 3) and surfel indices i (m,)."""
        return self.value_gradient(i, x)[0]

    def gradient(self, i: np.ndarray, x: np.ndarray) -> np.ndarray:
        """grad F_i(x), (m, 3)."""
        return self.value_gradient(i, x)[1]

    def value_gradient(self, i: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(F_i(x), grad F_i(x))`` for points x (m, 3) and surfel indices i (m,)."""
        y = x - self.points[i]
        ay_b = np.einsum("mij,mj->mi", self.A[i], y) + self.b[i]  # A y + b
        return np.einsum("mi,mi->m", y, ay_b + self.b[i]) + self.c[i], 2 * ay_b


def fit_surfels(points: np.ndarray, k: int = 20, attenuation: float = 0.7, ridge: float = 1e-6,
                tree: cKDTree | None = None, chunk: int = 4_096, progress: ProgressFn = None,
                centres: np.ndarray | None = None, workers: int | None = None,
                point_weights: np.ndarray | None = None, robust: float = 0.0) -> Surfels:
    """Fit a quadric surfel to every point.

    Parameters
    ----------
    points : (n, 3) float64, mm
    k : int
        Neighbours per surfel, the point itself included.
    attenuation : float
        Gaussian weight width as a fraction of the neighbourhood radius:
        ``w_i = exp(-d_i^2 / (attenuation * r)^2)`` (paper eq. 5 with
        sigma tied to the local radius instead of the spread of d_i).
    ridge : float
        Damping of the three normal-direction terms (dimensionless, in the
        scaled frame); raise it for noisy clouds.
    centres : (m,) int, optional
        Fit surfels only at these points (their neighbours still come from
        all points); every point if omitted.
    workers : int, optional
        Threads fitting chunks of ``chunk`` surfels at once (default:
        ``THICKLAYER_WORKERS`` or the CPU count, at most 4); results do not
        depend on it.
    point_weights : (n,) float64, optional
        A confidence per point of ``points`` (for instance from the scanner's
        incidence angle, :func:`incidence_weights`), multiplied into the
        Gaussian weights of every neighbourhood it is part of. Only ratios
        within a neighbourhood matter.
    robust : float
        0 (default): weighted least squares, as in the paper. Above 0: one
        more solve, the neighbour weights times Cauchy weights
        ``1 / (1 + (d / (robust sigma))^2)``, where d are the first fit's
        residuals minus their median and sigma = 1.4826 median |d| (2.385
        keeps 95 % efficiency under Gaussian noise). For merged multi-view
        scans, whose overlapping views disagree by more than their noise.
    """
    allpts = np.asarray(points, float)
    tree = tree if tree is not None else cKDTree(allpts)
    pts = allpts if centres is None else allpts[np.asarray(centres)]
    pw = None if point_weights is None else np.asarray(point_weights, float)
    if pw is not None and pw.shape != (len(allpts),):
        raise ValueError(f"point_weights has shape {pw.shape}, expected ({len(allpts)},)")
    n = len(pts)
    A = np.empty((n, 3, 3))
    B = np.empty((n, 3))
    C = np.empty(n)
    rad = np.empty(n)
    resid = np.empty(n)
    reg = np.zeros((9, 9))
    reg[[3, 4, 5], [3, 4, 5]] = ridge
    reg[np.arange(9), np.arange(9)] += 1e-10

    # surfels are fitted in the KD-tree's order of their points, each written back to its own row
    # (every fit is independent of the others in its chunk): a chunk's neighbour queries then walk
    # the same nodes, which in the file's order they need not (points in random order)
    ranks = np.empty(len(allpts), np.int64)
    ranks[tree.indices] = np.arange(len(allpts))
    order = np.argsort(ranks if centres is None else ranks[np.asarray(centres)], kind="stable")

    def fit_chunk(s: int, e: int, kd_workers: int) -> None:
        rows = order[s:e]
        at = pts[rows]
        dist, nb = tree.query(at, k=k, workers=kd_workers)
        r = np.maximum(dist[:, -1], 1e-12)
        neigh = allpts[nb] - at[:, None, :]
        wts = np.exp(-(dist / (attenuation * r[:, None])) ** 2)
        if pw is not None:
            wts *= pw[nb]
        frames = local_frames(neigh, wts)
        loc = np.matmul(neigh, frames / r[:, None, None])
        u, v, w = loc[..., 0], loc[..., 1], loc[..., 2]
        # design rows as (m, 9, k): every monomial contiguous over the
        # neighbours (stacking on the last axis interleaves: 3x slower)
        # columns: a b c | g h i | d e f
        M = np.empty((e - s, 9, k))
        np.multiply(u, u, out=M[:, 0])
        np.multiply(u, v, out=M[:, 1])
        np.multiply(v, v, out=M[:, 2])
        np.multiply(u, w, out=M[:, 3])
        np.multiply(v, w, out=M[:, 4])
        np.multiply(w, w, out=M[:, 5])
        M[:, 6], M[:, 7], M[:, 8] = u, v, 1.0
        MW = M * wts[:, None, :]
        lhs = np.matmul(MW, M.transpose(0, 2, 1)) + reg
        rhs = np.matmul(MW, w[..., None])
        coef = np.linalg.solve(lhs, rhs)
        res = w - np.matmul(coef.transpose(0, 2, 1), M)[:, 0]
        if robust > 0:
            # one reweighted solve (IRLS): Cauchy weights on the residuals,
            # centred on their median (the first fit is biased towards the
            # views that disagree, which would inflate a plain scale) and
            # scaled by their robust spread, so that where the views of a
            # merged scan disagree the surfel follows the ones that agree
            dev = res - np.median(res, axis=1, keepdims=True)
            sigma = 1.4826 * np.median(np.abs(dev), axis=1, keepdims=True)
            # (in the radius-scaled frame: a spread below 1e-9 is an exact fit)
            t = dev / (robust * np.maximum(sigma, 1e-9))
            MW = M * (wts / (1.0 + t * t))[:, None, :]
            lhs = np.matmul(MW, M.transpose(0, 2, 1)) + reg
            rhs = np.matmul(MW, w[..., None])
            coef = np.linalg.solve(lhs, rhs)
            res = w - np.matmul(coef.transpose(0, 2, 1), M)[:, 0]
        coef = coef[..., 0]
        resid[rows] = np.sqrt((wts * res ** 2).sum(1) / wts.sum(1)) * r
        a, bb, cc, g, h, ii, d, ee, f = coef.T
        # F in scaled local coords; multiply by r to get F in mm with y_loc in mm
        A_loc = -np.stack([
            np.stack([a, bb / 2, g / 2], -1),
            np.stack([bb / 2, cc, h / 2], -1),
            np.stack([g / 2, h / 2, ii], -1),
        ], -2) / r[:, None, None]
        b_loc = 0.5 * np.stack([-d, -ee, np.ones_like(d)], -1)
        A[rows] = np.matmul(np.matmul(frames, A_loc), frames.transpose(0, 2, 1))
        B[rows] = np.matmul(frames, b_loc[..., None])[..., 0]
        C[rows] = -f * r
        rad[rows] = r

    starts = list(range(0, n, chunk))
    if workers is None:
        workers = default_workers()
    threads = max(1, min(int(workers), len(starts)))
    if threads == 1:
        for s in starts:
            fit_chunk(s, min(n, s + chunk), -1)
            report(progress, "surfels", min(n, s + chunk), n)
    else:
        # numpy, LAPACK and the KD-tree release the GIL: chunks in threads
        # use every core without copying the cloud into processes
        with ThreadPoolExecutor(threads) as pool:
            jobs = [pool.submit(fit_chunk, s, min(n, s + chunk), 1) for s in starts]
            for done, job in enumerate(jobs):
                job.result()
                report(progress, "surfels", min(n, starts[done] + chunk), n)
    return Surfels(pts, A, B, C, rad, resid)


def incidence_weights(points: np.ndarray, views: np.ndarray, normals: np.ndarray | None = None,
                      tree: cKDTree | None = None, k: int = 20, power: float = 2.0,
                      floor: float = 0.05) -> np.ndarray:
    """Confidence of range-scan points from the angle at which the scanner saw them.

    A triangulation scanner places a point seen at grazing incidence less
    well (the laser spot smears along the surface) and, on the Stanford
    bunny's Cyberware scans, systematically outside the surface: points with
    ``|n . v| < 0.4`` sit 0.1 to 0.5 mm out, head-on ones within 0.05 mm.
    Range-scan merging weights each point by that cosine for this reason
    (Curless and Levoy 1996). The weight is ``max(|n . v|, floor) ** power``.

    Parameters
    ----------
    points : (n, 3) float64, mm
    views : (n, 3) float64
        Unit viewing direction of the scanner at each point (sign not significant).
    normals : (n, 3) float64, optional
        Unit normals; a PCA of the ``k`` nearest neighbours if omitted.
    tree : cKDTree, optional
        Of ``points``, if one exists.
    power, floor : float
        Sharpness of the weighting, and the least cosine counted (a point
        seen edge-on still counts a little where nothing else saw the surface).

    Returns
    -------
    (n,) float64 in [floor ** power, 1]
    """
    pts = np.asarray(points, float)
    if normals is None:
        tree = tree if tree is not None else cKDTree(pts)
        normals = np.empty_like(pts)
        order = tree.indices  # (chunks of points in the tree's order: see fit_surfels)

        def chunk(s: int) -> None:
            rows = order[s:s + 16_384]
            _, nb = tree.query(pts[rows], k=min(k, len(pts)))
            normals[rows] = local_frames(pts[nb] - pts[rows, None, :])[:, :, 2]

        with ThreadPoolExecutor(max(1, default_workers())) as pool:
            list(pool.map(chunk, range(0, len(pts), 16_384)))
    cos = np.abs(np.einsum("ij,ij->i", normals, views))
    return np.maximum(cos, floor) ** power
