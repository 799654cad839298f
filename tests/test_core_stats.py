"""Cloud statistics the slicer derives its defaults from: spacing, noise and the noise's tails."""

from __future__ import annotations

import numpy as np

from thicklayer.core.analytic import Sphere
from thicklayer.core.stats import noise_estimate, noise_profile, point_spacing


def _cylinder(n, a0, a1, radius, noise, rng, offset=0.0):
    a = rng.uniform(a0, a1, n)
    z = rng.uniform(-10.0, 10.0, n)
    r = radius + offset + rng.normal(0.0, noise, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), z])


def test_gaussian_noise_is_measured_and_has_gaussian_tails():
    rng = np.random.default_rng(2)
    pts = _cylinder(30000, 0.0, 2 * np.pi, 30.0, 0.05, rng)
    noise, tail = noise_profile(pts)
    assert noise == noise_estimate(pts)
    assert 0.04 < noise < 0.06
    # Gaussian: 0.27 % beyond 3 sigma
    assert tail < 0.006


def test_misregistered_second_view_gives_heavy_tails():
    rng = np.random.default_rng(3)
    first = _cylinder(30000, 0.0, 2 * np.pi, 30.0, 0.05, rng)
    # a second view over a third of the surface, 0.4 mm (8 sigma) off the first
    second = _cylinder(4000, 0.0, 2 * np.pi / 3, 30.0, 0.05, rng, offset=0.4)
    _, tail = noise_profile(np.vstack([first, second]))
    assert tail > 0.02


def test_clean_quadric_has_almost_no_noise():
    pts = Sphere(40.0).sample(20000, seed=4)
    noise, _ = noise_profile(pts)
    assert noise < 1e-3 * point_spacing(pts)


def test_a_thin_shell_has_no_noise_from_its_two_faces():
    """A clean lens 4 mm thick: a neighbourhood that reaches across it holds both faces, whose
    distance apart is not noise (0.52 mm, 1.4 spacings, before: the slicer took it for a noisy
    scan and sliced it with 80-point surfels, a 2.7 mm band and 100 open contours)."""
    from thicklayer.core.analytic import Ellipsoid

    for pts in (Ellipsoid(50.0, 50.0, 2.0).sample(5000, seed=1),
                (lambda u: u / np.linalg.norm(u, axis=1)[:, None] * [50.0, 50.0, 2.0])(
                    np.random.default_rng(0).normal(size=(20000, 3)))):
        noise, _ = noise_profile(pts)
        assert noise < 0.01 * point_spacing(pts)
    noisy = Ellipsoid(50.0, 50.0, 2.0).sample(5000, noise=0.05, seed=1)
    assert 0.04 < noise_profile(noisy)[0] < 0.075   # the noise of each face is still measured
