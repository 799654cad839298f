"""ImplicitSurface.near: the distance to the heaviest surfel's quadric, alone, is evaluate's third value.

``reconcile`` checks every voted contour against the implicit surface with ``near`` (the blend is
not needed there); it must say exactly what ``evaluate`` says, or a plane's contours would change.
"""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.core.analytic import Ellipsoid
from thicklayer.core.implicit import BLEND
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import Slicer


def box_points(rng: np.random.Generator, n: int) -> np.ndarray:
    size = rng.uniform(15.0, 30.0, 3)
    face = rng.integers(0, 6, n)
    p = rng.uniform(-0.5, 0.5, (n, 3)) * size
    ax = face % 3
    p[np.arange(n), ax] = np.where(face < 3, -0.5, 0.5) * size[ax]
    return p + rng.normal(0.0, 0.01, p.shape)


def heaviest_quadric_distance(imp, x: np.ndarray) -> np.ndarray:
    """The definition, point by point: among the BLEND surfels nearest x within reach, the one of the
    largest weight exp(-(d / sigma)^2) trust / (residual^2 + floor^2); |F| / |grad F| of its quadric."""
    s = imp.surfels
    out = np.full(len(x), np.inf)
    for j, p in enumerate(x):
        d = np.linalg.norm(s.points - p, axis=1)
        nearest = np.argsort(d, kind="stable")[:BLEND]
        nearest = nearest[d[nearest] <= imp.reach]
        if nearest.size == 0:
            continue
        w = np.exp(-(d[nearest] / imp.sigma) ** 2) * imp.trust[nearest] / (s.residual[nearest] ** 2 + imp.floor ** 2)
        h = nearest[np.argmax(w)]
        y = p - s.points[h]
        grad = 2.0 * (s.A[h] @ y + s.b[h])
        out[j] = abs(y @ (s.A[h] @ y) + 2.0 * s.b[h] @ y + s.c[h]) / max(np.linalg.norm(grad), 1e-12)
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_near_is_evaluates_distance_on_smooth_and_sharp_clouds(seed):
    rng = np.random.default_rng(seed)
    clouds = [Ellipsoid(*rng.uniform(12.0, 25.0, 3)).sample(5000, noise=0.05, seed=seed), box_points(rng, 6000)]
    for pts in clouds:
        imp = Slicer(cloud_from_array(pts)).implicit
        # points on the surface, a little off it, and far from it (beyond every surfel's reach)
        x = np.vstack([pts[rng.choice(len(pts), 300)] + rng.normal(0.0, 0.3, (300, 3)),
                       pts.mean(0) + rng.normal(0.0, 1.0, (20, 3)) * 200.0])
        near = imp.near(x)
        _, _, from_evaluate, _ = imp.evaluate(x)
        np.testing.assert_array_equal(near, from_evaluate)
        np.testing.assert_allclose(near, heaviest_quadric_distance(imp, x), rtol=1e-12, atol=1e-12)
        assert np.isfinite(near[:300]).mean() > 0.9 and np.median(near[:300]) < 0.5  # (mm: 0.3 mm of noise added)
        assert np.isinf(near[300:]).any()
