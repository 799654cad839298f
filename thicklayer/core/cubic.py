"""The uniform periodic cubic B-spline, evaluated span by span (numpy only).

Every closed contour of the slicer is one of these: poles ``P_0 .. P_{n-1}``,
knots ``-3 .. n+3``, domain ``[0, n)``. On span ``i`` (``t = u - i``) the
curve is the cubic polynomial ``a_0 + a_1 t + a_2 t^2 + a_3 t^3`` whose
coefficients are fixed combinations of the poles ``P_i .. P_{i+3}`` (mod n),
so evaluating it and its derivatives at many parameters is one gather of
per-span coefficients and a Horner step: several times cheaper than building
basis matrices or calling ``scipy.interpolate.BSpline`` on the wrapped poles,
and exactly the same curve.
"""

from __future__ import annotations

import numpy as np

# rows: power of t; columns: poles i .. i+3 (the uniform cubic B-spline matrix)
_M = np.array([[1.0, 4.0, 1.0, 0.0],
               [-3.0, 0.0, 3.0, 0.0],
               [3.0, -6.0, 3.0, 0.0],
               [-1.0, 3.0, -3.0, 1.0]]) / 6.0


def basis(t: np.ndarray, der: int = 0) -> np.ndarray:
    """Weights (m, 4) of the poles ``i .. i+3`` at ``t = u - i`` in [0, 1) on span ``i``: of the
    point, or (``der`` = 1, 2) of its derivative in ``u``."""
    t = np.asarray(t, float)[:, None]
    one, zero = np.ones_like(t), np.zeros_like(t)
    if der == 0:
        powers = [one, t, t * t, t * t * t]
    elif der == 1:
        powers = [zero, one, 2.0 * t, 3.0 * t * t]
    elif der == 2:
        powers = [zero, zero, 2.0 * one, 6.0 * t]
    else:
        raise ValueError(f"derivative order {der} not supported (0, 1 or 2)")
    return np.hstack(powers) @ _M


def span_coefficients(poles: np.ndarray) -> np.ndarray:
    """Polynomial coefficients (n, 4, d) of every span of the periodic cubic with ``poles`` (n, d)."""
    p = np.asarray(poles, float)
    n = len(p)
    idx = np.mod(np.arange(n)[:, None] + np.arange(4), n)
    return np.matmul(_M, p[idx])


def _spans(coeffs: np.ndarray, u: np.ndarray):
    u = np.asarray(u, float)
    i = np.floor(u)
    t = (u - i)[:, None]
    return coeffs[np.mod(i.astype(np.int64), len(coeffs))], t


def evaluate(coeffs: np.ndarray, u: np.ndarray, der: int = 0) -> np.ndarray:
    """Points (or derivative ``der`` = 1, 2) at parameters ``u`` (any real; taken mod n)."""
    c, t = _spans(coeffs, u)
    if der == 0:
        return c[:, 0] + t * (c[:, 1] + t * (c[:, 2] + t * c[:, 3]))
    if der == 1:
        return c[:, 1] + t * (2.0 * c[:, 2] + 3.0 * t * c[:, 3])
    if der == 2:
        return 2.0 * c[:, 2] + 6.0 * t * c[:, 3]
    raise ValueError(f"derivative order {der} not supported (0, 1 or 2)")


def evaluate_all(coeffs: np.ndarray, u: np.ndarray):
    """Points, first and second derivatives at ``u``, from one gather of the spans."""
    c, t = _spans(coeffs, u)
    c1, c2, c3 = c[:, 1], c[:, 2], c[:, 3]
    p = c[:, 0] + t * (c1 + t * (c2 + t * c3))
    d1 = c1 + t * (2.0 * c2 + 3.0 * t * c3)
    d2 = 2.0 * c2 + 6.0 * t * c3
    return p, d1, d2


def is_uniform_periodic(degree: int, knots: np.ndarray, closed: bool, n_control: int) -> bool:
    """True for a closed cubic with knots ``-3 .. n+3`` and ``n + 3`` wrapped control points."""
    if degree != 3 or not closed:
        return False
    n = n_control - 3
    k = np.asarray(knots, float)
    return n >= 4 and len(k) == n + 7 and bool(np.all(k == np.arange(-3, n + 4, dtype=float)))


# integral over one span of t^k * d(t^l)/dt = l / (k + l)   (k + l > 0)
_AREA_W = np.array([[0.0 if k + l == 0 else l / (k + l) for l in range(4)] for k in range(4)])


def signed_area(coeffs: np.ndarray) -> float:
    """Exact signed area (mm^2, positive counter-clockwise) enclosed by the closed curve.

    Green's theorem span by span: ``1/2 sum of the integral of (x y' - y x') dt``,
    with ``x = sum a_k t^k`` and ``y = sum b_l t^l`` on every span.
    """
    a, b = coeffs[:, :, 0], coeffs[:, :, 1]
    return 0.5 * float(np.einsum("nk,kl,nl->", a, _AREA_W, b) - np.einsum("nk,kl,nl->", b, _AREA_W, a))
