"""Voting along the surfel onto a slicing plane (paper, section 4).

For a point p near the plane z = k, the voting plane tau passes through p and
is spanned by the surfel normal n_p and the build axis. tau meets the slicing
plane in the horizontal line ``L(s) = (p_x, p_y, k) + s h`` with ``h`` the
horizontal direction of n_p; the surfel's voting curve (the conic tau ∩ Q)
meets the slicing plane where ``F(L(s)) = 0``, a quadratic in s. The root
nearer p is the vote. This is the paper's local-frame construction written
directly in the build frame; it is vectorised over all participants.
"""

from __future__ import annotations

import numpy as np

from .surfels import Surfels
from .types import Votes


def cast_votes(surfels: Surfels, idx: np.ndarray, z: float, *, max_normal_z: float = 0.995,
               reach: float = 2.0, sigma: float | None = None, slope_weight: bool = True) -> Votes:
    """Votes of the surfels ``idx`` onto the plane ``z``.

    Parameters
    ----------
    surfels : Surfels
    idx : (m,) int
        Participating points (those within the band around the plane).
    z : float, mm
    max_normal_z : float
        Surfels with ``|n_z|`` above this (near-horizontal surfels) do not vote.
    reach : float
        A vote farther than ``reach`` surfel radii from its point is dropped:
        the surfel is only a model of its neighbourhood.
    sigma : float, mm, optional
        Attenuation of the vote weight ``alpha = exp(-d^2 / sigma^2)``; the
        paper's choice, the standard deviation of the vote distances d, if omitted.
    slope_weight : bool
        Also weight votes by ``|n_h|^2`` (horizontal part of the unit normal):
        near-horizontal surfels place their votes less precisely.
    """
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size == 0:
        return Votes.empty()
    p = surfels.points[idx]
    A = surfels.A[idx]
    b = surfels.b[idx]
    c = surfels.c[idx]
    n = b / np.linalg.norm(b, axis=1, keepdims=True)
    hx, hy = n[:, 0], n[:, 1]
    hn = np.hypot(hx, hy)
    ok = np.abs(n[:, 2]) <= max_normal_z
    hn = np.where(hn > 0, hn, 1.0)
    h = np.stack([hx / hn, hy / hn, np.zeros_like(hx)], axis=1)
    dz = z - p[:, 2]
    y0 = np.zeros_like(p)
    y0[:, 2] = dz
    # F(y0 + s h) = qa s^2 + 2 qb s + qc
    qa = np.einsum("mi,mij,mj->m", h, A, h)
    qb = np.einsum("mi,mij,mj->m", h, A, y0) + np.einsum("mi,mi->m", b, h)
    qc = np.einsum("mi,mij,mj->m", y0, A, y0) + 2 * b[:, 2] * dz + c
    disc = qb * qb - qa * qc
    ok &= disc >= 0
    sq = np.sqrt(np.maximum(disc, 0.0))
    # nearer root of qa s^2 + 2 qb s + qc = 0, in the stable form -qc / (qb ± sq)
    den = qb + np.where(qb >= 0, sq, -sq)
    safe = np.abs(den) > 1e-300
    s = np.where(safe, -qc / np.where(safe, den, 1.0), np.inf)
    ok &= np.isfinite(s)
    dist = np.sqrt(s * s + dz * dz)
    ok &= dist <= reach * surfels.radius[idx]
    if not ok.any():
        return Votes.empty()
    s, dist, idx, p, h, A, b = s[ok], dist[ok], idx[ok], p[ok], h[ok], A[ok], b[ok]
    pos3 = np.stack([p[:, 0] + s * h[:, 0], p[:, 1] + s * h[:, 1], np.full(len(s), z)], axis=1)
    grad = 2 * (np.einsum("mij,mj->mi", A, pos3 - p) + b)
    t = np.stack([grad[:, 1], -grad[:, 0]], axis=1)
    tn = np.linalg.norm(t, axis=1)
    good = tn > 0
    t = t / np.where(good, tn, 1.0)[:, None]
    if sigma is None:
        sigma = float(np.std(dist)) if len(dist) > 1 else 1.0
    sigma = max(sigma, 1e-9)
    alpha = np.exp(-(dist / sigma) ** 2)
    # a surfel's error along its normal moves the vote by error / |n_h| in the
    # plane: weight by the inverse variance, |n_h|^2 (relative to the layer's
    # typical slope so that weights stay comparable between layers)
    nh2 = (grad[:, 0] ** 2 + grad[:, 1] ** 2) / np.maximum((grad ** 2).sum(1), 1e-300)
    alpha = alpha * nh2 / max(float(np.median(nh2)), 1e-12) if slope_weight else alpha
    alpha = np.minimum(alpha, 1.0)
    return Votes(pos3[good, :2], t[good], alpha[good], idx[good])


def face_in_plane(surfels: Surfels, idx: np.ndarray, z: float, *, max_normal_z: float = 0.995,
                  area_per_surfel: float, min_area: float = 25.0, min_share: float = 0.15) -> dict | None:
    """A near-horizontal face that the plane ``z`` runs through, or None.

    Near-horizontal surfels (``|n_z| > max_normal_z``) do not vote: where a
    face lies within 5.7 deg of the plane, a height error ``delta`` moves
    its section by ``delta / tan(angle)``, so the section there is set by
    the scan's noise. That matters only when the plane runs *through* such
    a face, i.e. when the face's surfels among the participants ``idx`` lie
    on both sides of it (each side at least ``min_share`` of them) over at
    least ``min_area`` mm^2; a face wholly above or below the plane (the
    top of a dome, a ceiling) is not cut by it.

    Returns ``{"area": mm^2, "z_range": (lo, hi)}`` (the face's 5-95 % heights
    among the participants), or None.
    """
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size == 0:
        return None
    b = surfels.b[idx]
    nz = np.abs(b[:, 2]) / np.linalg.norm(b, axis=1)
    flat = idx[nz > max_normal_z]
    if flat.size == 0:
        return None
    h = surfels.points[flat, 2]
    above = int((h > z).sum())
    area = flat.size * float(area_per_surfel)
    if area < min_area or min(above, flat.size - above) < min_share * flat.size:
        return None
    lo, hi = np.quantile(h, [0.05, 0.95])
    return {"area": area, "z_range": (float(lo), float(hi))}
