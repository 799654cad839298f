"""The fast uniform periodic cubic paths against scipy's general B-spline code.

The span-by-span evaluator, the banded solver and the seeded foot-point
projection replace general code on the slicer's hot path; each must give the
same numbers as the general code it replaces (to rounding), on random data.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline

from thicklayer.core import bspline, cubic
from thicklayer.core.contours import _polyline_params
from thicklayer.core.types import Contour


def _periodic(poles):
    n = len(poles)
    return np.arange(-3, n + 4, dtype=float), np.vstack([poles, poles[:3]])


@pytest.mark.parametrize("n", [4, 7, 31])
def test_span_evaluation_matches_scipy_with_derivatives(n):
    rng = np.random.default_rng(n)
    poles = rng.normal(size=(n, 2)) * 10
    knots, full = _periodic(poles)
    spl = BSpline(knots, full, 3)
    u = rng.uniform(0, n, 500)
    c = cubic.span_coefficients(poles)
    for der in (0, 1, 2):
        ref = spl.derivative(der)(u) if der else spl(u)
        assert np.abs(cubic.evaluate(c, u, der) - ref).max() < 1e-10
    p, d1, d2 = cubic.evaluate_all(c, u)
    assert np.abs(p - spl(u)).max() < 1e-10 and np.abs(d2 - spl.derivative(2)(u)).max() < 1e-9
    # periodic: u and u + n are the same point
    assert np.abs(cubic.evaluate(c, u + n) - cubic.evaluate(c, u)).max() < 1e-9


def test_contour_evaluation_fast_path_matches_general_path():
    rng = np.random.default_rng(3)
    knots, full = _periodic(rng.normal(size=(12, 2)))
    c = Contour(3, knots, full, closed=True)
    assert cubic.is_uniform_periodic(3, knots, True, len(full))
    u = np.linspace(0, 12, 97)
    assert np.abs(c.evaluate(u) - c.bspline()(u)).max() < 1e-12
    r = c.reversed()  # still uniform: the fast path again, the same curve backwards
    assert cubic.is_uniform_periodic(3, r.knots, True, len(r.control_points))
    assert np.abs(r.evaluate(12 - u) - c.evaluate(u)).max() < 1e-12
    assert not cubic.is_uniform_periodic(3, knots * 0.5, True, len(full))


@pytest.mark.parametrize("n", [7, 8, 40, 300])
def test_banded_periodic_solve_matches_the_general_sparse_solve(n):
    rng = np.random.default_rng(n)
    m = 4 * n
    u, pts, w = rng.uniform(0, n, m), rng.normal(size=(m, 2)), rng.uniform(0.1, 1.0, m)
    a = bspline._solve_periodic_cubic(u, pts, w, n, 1e-3)
    b = bspline._solve_periodic_cubic_coo(u, pts, w, n, 1e-3)
    assert np.abs(a - b).max() < 1e-9 * max(1.0, np.abs(b).max())


def test_banded_solve_reports_a_matrix_that_is_not_positive_definite():
    n = 9
    band = np.zeros((4, n))
    band[0] = -1.0  # negative diagonal: no Cholesky
    assert bspline._solve_periodic_band(band, np.ones((n, 2))) is None


def test_seeded_projection_finds_the_same_feet_as_the_dense_search():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    poles = np.c_[50 * np.cos(t), 30 * np.sin(t)]
    rng = np.random.default_rng(0)
    u_true = rng.uniform(0, 40, 2000)
    c = cubic.span_coefficients(poles)
    p, d1, _ = cubic.evaluate_all(c, u_true)
    nrm = np.c_[d1[:, 1], -d1[:, 0]] / np.linalg.norm(d1, axis=1)[:, None]
    pts = p + rng.uniform(-0.5, 0.5, (2000, 1)) * nrm
    u_dense, d_dense = bspline._closest_periodic_cubic(poles, pts)
    # seeds a tenth of a span off, as a cell's parameter is for its votes
    u_seed, d_seed = bspline._closest_periodic_cubic(poles, pts, seeds=u_true + rng.uniform(-0.1, 0.1, 2000))
    assert np.abs(d_seed - d_dense).max() < 1e-9
    # and those are the true feet: the points were set off along the normal
    assert np.abs(d_dense - np.linalg.norm(pts - p, axis=1)).max() < 1e-6


def test_polyline_params_are_exact_feet_on_the_polygon():
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0, 2 * np.pi, 60))
    poly = np.c_[40 * np.cos(t), 25 * np.sin(t)]
    pts = rng.uniform(-45, 45, (3000, 2)) * [1, 0.7]
    u, d, total = _polyline_params(poly, True, pts)
    # brute force: every point against every edge
    P = np.vstack([poly, poly[:1]])
    a, e = P[:-1], np.diff(P, axis=0)
    s = np.clip(np.einsum("mkd,kd->mk", pts[:, None] - a[None], e) / (e * e).sum(1), 0, 1)
    dist = np.linalg.norm(a[None] + s[..., None] * e[None] - pts[:, None], axis=2)
    best = dist.min(axis=1)
    # the nearest edge hangs off one of the 3 nearest vertices except for
    # points far inside a strongly curved polygon; those are off the contour
    near = best < 3.0
    assert np.abs(d[near] - best[near]).max() < 1e-9
    assert np.all(d >= best - 1e-9) and 0 < total
    assert np.all((u >= 0) & (u <= 1))


def test_exact_area_matches_a_dense_shoelace_and_flips_with_direction():
    rng = np.random.default_rng(7)
    t = np.linspace(0, 2 * np.pi, 25, endpoint=False)
    poles = np.c_[(30 + rng.uniform(-3, 3, 25)) * np.cos(t), (20 + rng.uniform(-3, 3, 25)) * np.sin(t)]
    knots, full = _periodic(poles)
    p = BSpline(knots, full, 3)(np.linspace(0, 25, 200_000, endpoint=False))
    shoelace = 0.5 * (p[:, 0] @ np.roll(p[:, 1], -1) - p[:, 1] @ np.roll(p[:, 0], -1))
    exact = cubic.signed_area(cubic.span_coefficients(poles))
    assert abs(exact - shoelace) < 1e-6 * abs(shoelace) and exact > 0
    assert abs(cubic.signed_area(cubic.span_coefficients(poles[::-1])) + exact) < 1e-9 * exact
    c = Contour(3, knots, full, closed=True)
    assert abs(c.signed_area() - exact) < 1e-9 * exact
