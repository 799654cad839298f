"""Cloud statistics that the defaults are derived from: point spacing and noise.

Both are robust (medians over a fixed-seed subsample), so they cost well under
a second even for millions of points.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_SUBSAMPLE = 20_000


def _subsample(n: int, m: int, seed: int = 0) -> np.ndarray:
    if n <= m:
        return np.arange(n)
    return np.random.default_rng(seed).choice(n, m, replace=False)


def point_spacing(points: np.ndarray, tree: cKDTree | None = None, quantile: float = 0.5) -> float:
    """Typical distance from a point to its nearest neighbour, mm.

    Parameters
    ----------
    points : (n, 3) float64, mm
    tree : cKDTree over ``points``, optional (built if not given)
    quantile : float
        0.5 gives the median spacing; 0.9 a spacing that covers sparse regions.
    """
    pts = np.asarray(points, float)
    if len(pts) < 2:
        return 0.0
    tree = tree if tree is not None else cKDTree(pts)
    return spacing_from(nearest_distances(pts, tree, spacing_sample(len(pts))), quantile)


def spacing_sample(n: int) -> np.ndarray:
    """Indices of the points whose nearest-neighbour distances :func:`point_spacing` takes."""
    return _subsample(n, _SUBSAMPLE)


def nearest_distances(points: np.ndarray, tree: cKDTree, idx: np.ndarray) -> np.ndarray:
    """Distance from each point ``points[idx]`` to its nearest other point of ``tree``, mm."""
    d, _ = tree.query(points[idx], k=2, workers=-1)
    return d[:, 1]


def spacing_from(d: np.ndarray, quantile: float = 0.5) -> float:
    """The ``quantile`` of the positive nearest-neighbour distances ``d`` (0 if none), mm."""
    d = d[d > 0]
    return float(np.quantile(d, quantile)) if d.size else 0.0


def local_frames(neigh: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Principal frames of neighbourhoods (batched weighted PCA).

    Parameters
    ----------
    neigh : (n, k, 3) float64
        Neighbour coordinates, relative to their centre point.
    weights : (n, k) float64, optional

    Returns
    -------
    frames : (n, 3, 3) float64
        Columns are e1, e2, normal (the normal is the least-variance direction).
    """
    if weights is None:
        weights = np.ones(neigh.shape[:2])
    w = weights / weights.sum(axis=1, keepdims=True)
    mean = np.matmul(w[:, None, :], neigh)
    c = neigh - mean
    cov = np.matmul((c * w[..., None]).transpose(0, 2, 1), c)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    return vecs[:, :, [2, 1, 0]]


def noise_estimate(points: np.ndarray, tree: cKDTree | None = None, k: int = 30) -> float:
    """Robust estimate of the scanner noise (std along the normal), mm.

    For a subsample of points, fits a quadratic height field to the ``k``
    nearest neighbours in the local principal frame and takes the residual
    RMS (corrected for the 6 fitted parameters); returns the median. A
    smooth clean surface gives nearly 0 (only third-order terms remain).
    """
    return noise_profile(points, tree, k)[0]


def noise_profile(points: np.ndarray, tree: cKDTree | None = None, k: int = 30) -> tuple[float, float]:
    """The noise estimate of :func:`noise_estimate` and how heavy its tails are.

    Returns
    -------
    noise : float, mm
        Median over the subsample of the residual RMS of local quadratic fits.
    tail_share : float
        Share of all those residuals beyond 3 robust standard deviations
        (1.4826 x their median absolute value). Gaussian noise gives 0.0027;
        merged multi-view scans whose views disagree (registration error,
        artefacts at grazing angles) give several times more: the
        overlapping views are not one noisy surface but several.
    """
    pts = np.asarray(points, float)
    n = len(pts)
    if n < k + 1:
        return 0.0, 0.0
    tree = tree if tree is not None else cKDTree(pts)
    return noise_from(*local_fit_residuals(pts, tree, noise_sample(n), k))


def noise_sample(n: int) -> np.ndarray:
    """Indices of the points whose neighbourhoods :func:`noise_profile` fits."""
    return _subsample(n, 3000, seed=1)


def local_fit_residuals(points: np.ndarray, tree: cKDTree, idx: np.ndarray, k: int = 30):
    """Residual RMS (corrected for 6 parameters) and residuals of a quadratic height field fitted to
    the ``k`` nearest neighbours of each point ``points[idx]`` in its principal frame: (m,), (m, k), mm."""
    _, nb = tree.query(points[idx], k=k, workers=-1)
    neigh = points[nb] - points[idx][:, None, :]
    frames = local_frames(neigh)
    loc = np.einsum("nkd,ndj->nkj", neigh, frames)
    u, v, w = loc[..., 0], loc[..., 1], loc[..., 2]
    a = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=-1)
    ata = np.einsum("nki,nkj->nij", a, a) + 1e-12 * np.eye(6)
    atb = np.einsum("nki,nk->ni", a, w)
    coef = np.linalg.solve(ata, atb[..., None])[..., 0]
    res = w - np.einsum("nki,ni->nk", a, coef)
    rms = np.sqrt((res ** 2).sum(axis=1) / (k - 6))
    return rms, res


def noise_from(rms: np.ndarray, res: np.ndarray) -> tuple[float, float]:
    """:func:`noise_profile`'s two figures from the local fits' RMS and residuals."""
    r = np.abs(res.ravel())
    sigma = 1.4826 * float(np.median(r))
    tail = float(np.mean(r > 3 * sigma)) if sigma > 0 else 0.0
    return float(np.median(rms)), tail
