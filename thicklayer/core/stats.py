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


def self_neighbours(tree: cKDTree, k: int, workers: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(tree.data, k=k, workers=workers)``: the same distances and indices, faster.

    The points are queried in the tree's own order, so that neighbouring queries walk the same
    nodes (in a file's order they need not: a million points in random order, 3.1 s instead of
    8.5 s for k = 7), and the answers are put back in the points' order.
    """
    order = tree.indices
    d, i = tree.query(tree.data[order], k=k, workers=workers)
    dist, idx = np.empty_like(d), np.empty_like(i)
    dist[order], idx[order] = d, i
    return dist, idx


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


#: Share of the noise estimate's neighbourhoods that hold two faces of a thin wall (a blade, a
#: lens) from which the cloud counts as one and only each point's own face is fitted. Thin
#: shells: 0.3 and more; the merged bunny scans 0.013 (views that disagree), left as they were.
THIN_WALL_SHARE = 0.1


def _face_split(neigh: np.ndarray) -> np.ndarray:
    """Which points of each neighbourhood (n, k, 3; relative to its point, first) lie on the point's
    own face, where it reaches across a thin wall (all True where it does not).

    A neighbourhood that reaches across a thin wall holds both faces, whose distance apart is no
    noise. It is split (:func:`~thicklayer.core.checks.two_faces`) along the normal of its 10
    nearest points, which lie on its own face (the principal frame of a neighbourhood holding both
    faces can tilt off them); one that would keep fewer than 9 points is left whole. The noise
    estimate uses the split only where at least ``THIN_WALL_SHARE`` of the sample is split
    (:func:`noise_from`).
    """
    from .checks import two_faces

    near = neigh[:, :10] - neigh[:, :10].mean(axis=1, keepdims=True)
    normal = np.linalg.eigh(np.einsum("nki,nkj->nij", near, near))[1][:, :, 0]
    lower, apart = two_faces(np.einsum("nkd,nd->nk", neigh, normal), fewest=3)
    keep = np.where(apart[:, None], lower == lower[:, :1], True)
    keep[keep.sum(axis=1) < 9] = True
    return keep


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
    return noise_from(local_fit_residuals(pts, tree, noise_sample(n), k))


def noise_sample(n: int) -> np.ndarray:
    """Indices of the points whose neighbourhoods :func:`noise_profile` fits."""
    return _subsample(n, 3000, seed=1)


def local_fit_residuals(points: np.ndarray, tree: cKDTree, idx: np.ndarray, k: int = 30) -> dict:
    """Quadratic height fields fitted to the ``k`` nearest neighbours of each point ``points[idx]`` in
    its principal frame, two ways: over the whole neighbourhood (``rms``, ``res``), and over the points
    of its own face where it reaches across a thin wall (``rms_own``, ``res_own``; ``keep`` (m, k) marks
    them, all True elsewhere). RMS corrected for the 6 parameters, mm. Which of the two
    :func:`noise_from` takes depends on the whole sample (the share of split neighbourhoods), so both
    are given: a part of a cloud (:mod:`thicklayer.distributed`) answers for its own sample points."""
    _, nb = tree.query(points[idx], k=k, workers=-1)
    neigh = points[nb] - points[idx][:, None, :]
    frames = local_frames(neigh)
    loc = np.einsum("nkd,ndj->nkj", neigh, frames)
    rms, res = _height_fit(loc, None)
    keep = _face_split(neigh)
    split = ~keep.all(axis=1)
    loc_own = loc.copy()
    if split.any():
        loc_own[split] = np.einsum("nkd,ndj->nkj", neigh[split], local_frames(neigh[split], keep[split].astype(float)))
    rms_own, res_own = _height_fit(loc_own, keep.astype(float))
    return {"rms": rms, "res": res, "rms_own": rms_own, "res_own": res_own, "keep": keep}


def _height_fit(loc: np.ndarray, wt: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares quadratic height field w(u, v) of each neighbourhood (n, k, 3 in its frame), over
    the points of weight 1 of ``wt`` (n, k) of 0 or 1 (None: all): residual RMS over them, residuals."""
    u, v, w = loc[..., 0], loc[..., 1], loc[..., 2]
    a = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=-1)
    if wt is None:
        ata = np.einsum("nki,nkj->nij", a, a) + 1e-12 * np.eye(6)
        atb = np.einsum("nki,nk->ni", a, w)
    else:
        ata = np.einsum("nk,nki,nkj->nij", wt, a, a) + 1e-12 * np.eye(6)
        atb = np.einsum("nk,nki,nk->ni", wt, a, w)
    coef = np.linalg.solve(ata, atb[..., None])[..., 0]
    res = w - np.einsum("nki,ni->nk", a, coef)
    if wt is None:
        return np.sqrt((res ** 2).sum(axis=1) / (a.shape[1] - 6)), res
    res = res * wt
    return np.sqrt((res ** 2).sum(axis=1) / (wt.sum(axis=1) - 6)), res


def noise_from(fits: dict) -> tuple[float, float]:
    """:func:`noise_profile`'s two figures from :func:`local_fit_residuals` (of the whole sample)."""
    keep = fits["keep"]
    if len(keep) and np.mean(~keep.all(axis=1)) >= THIN_WALL_SHARE:  # a thin wall: each point's own face
        rms, r = fits["rms_own"], np.abs(fits["res_own"][keep])
    else:
        rms, r = fits["rms"], np.abs(fits["res"].ravel())
    sigma = 1.4826 * float(np.median(r))
    tail = float(np.mean(r > 3 * sigma)) if sigma > 0 else 0.0
    return float(np.median(rms)), tail
