"""Surfels and voting against quadrics they must reproduce exactly."""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.core.analytic import Cylinder, Sphere
from thicklayer.core.surfels import fit_surfels
from thicklayer.core.voting import cast_votes


def _probe(surf, i, pts_on_surface):
    """Algebraic distance of surface points to surfel i, divided by the gradient (= geometric, to 1st order)."""
    idx = np.full(len(pts_on_surface), i)
    f = surf.value(idx, pts_on_surface)
    g = np.linalg.norm(surf.gradient(idx, pts_on_surface), axis=1)
    return np.abs(f / g)


@pytest.mark.parametrize("shape", [Sphere(50.0), Cylinder(30.0, 80.0)], ids=["sphere", "cylinder"])
def test_quadric_surfels_are_exact_on_quadrics(shape):
    pts = shape.sample(8000, seed=2)
    surf = fit_surfels(pts, k=20, ridge=0.0)
    # near each of 50 points, exact surface points 1-3 mm away lie on its surfel
    rng = np.random.default_rng(0)
    worst = 0.0
    for i in rng.choice(len(pts), 50, replace=False):
        near = shape.sample(20000, seed=int(i))
        near = near[np.linalg.norm(near - pts[i], axis=1) < 3.0][:20]
        worst = max(worst, _probe(surf, i, near).max())
    # a paraboloid (plane + curvature only) would be off by ~r^4/(8 R^3) ~ 1e-4 mm
    # here; what is left is round-off of the tiny w^2 column (w ~ r^2 / 2R)
    assert worst < 1e-5
    n = surf.normals()
    true_n = shape.normals(pts)
    assert np.abs(np.abs(np.einsum("ij,ij->i", n, true_n)) - 1).max() < 1e-8


def test_plane_through_origin_is_well_conditioned():
    # the paper's d = -1 normalisation cannot represent a plane through the origin
    rng = np.random.default_rng(1)
    xy = rng.uniform(-40, 40, (4000, 2))
    pts = np.c_[xy, np.zeros(len(xy))]
    surf = fit_surfels(pts, k=20)
    assert np.abs(np.abs(surf.normals()[:, 2]) - 1).max() < 1e-9
    assert np.abs(surf.c).max() < 1e-9
    assert np.abs(surf.A).max() < 1e-9


def test_noise_is_damped_by_neighbourhood():
    sphere = Sphere(60.0)
    pts = sphere.sample(20000, noise=0.1, seed=4)
    small = fit_surfels(pts, k=20, ridge=0.4)
    large = fit_surfels(pts, k=80, ridge=0.4)
    # distance of the surfel's own centre projection from the true sphere
    def centre_err(s):
        p = s.points
        n = s.normals()
        foot = p - (s.c / np.linalg.norm(2 * s.b, axis=1))[:, None] * n
        return np.abs(np.linalg.norm(foot, axis=1) - 60.0)
    e20, e80 = np.median(centre_err(small)), np.median(centre_err(large))
    assert e80 < 0.6 * e20 and e80 < 0.05


def test_votes_of_a_cylinder_lie_on_its_circle():
    cyl = Cylinder(30.0, 80.0)
    pts = cyl.sample(10000, seed=5)
    surf = fit_surfels(pts, k=20, ridge=0.0)
    z = 3.3
    idx = np.flatnonzero(np.abs(pts[:, 2] - z) < 2.0)
    v = cast_votes(surf, idx, z)
    assert len(v) > 0.95 * len(idx)
    r = np.linalg.norm(v.positions, axis=1)
    assert np.abs(r - 30.0).max() < 1e-6
    radial = v.positions / r[:, None]
    assert np.abs(np.einsum("ij,ij->i", radial, v.tangents)).max() < 1e-5
    assert (v.weights > 0).all() and (v.weights <= 1).all()


def test_votes_of_a_sphere_follow_the_surfel_not_the_perpendicular():
    R = 50.0
    sph = Sphere(R)
    pts = sph.sample(30000, seed=6)
    surf = fit_surfels(pts, k=20, ridge=0.0)
    z = 30.0
    idx = np.flatnonzero(np.abs(pts[:, 2] - z) < 2.0)
    v = cast_votes(surf, idx, z)
    r = np.linalg.norm(v.positions, axis=1)
    # perpendicular projection would spread the votes over ~1.5 mm of radius
    assert np.abs(r - np.sqrt(R * R - z * z)).max() < 1e-5


def test_near_horizontal_surfels_do_not_vote():
    sph = Sphere(50.0)
    pts = sph.sample(30000, seed=7)
    surf = fit_surfels(pts, k=20, ridge=0.0)
    idx = np.flatnonzero(pts[:, 2] > 49.9)
    v = cast_votes(surf, idx, 49.5, max_normal_z=0.995)
    n = surf.normals()[v.source]
    assert np.all(np.abs(n[:, 2]) <= 0.995)


def test_threaded_surfel_fit_gives_the_same_surfels(monkeypatch):
    pts = Sphere(40.0).sample(12000, noise=0.05, seed=4)
    one = fit_surfels(pts, k=30, ridge=1e-3, chunk=1000, workers=1)
    two = fit_surfels(pts, k=30, ridge=1e-3, chunk=1000, workers=3)
    for f in ("A", "b", "c", "radius", "residual"):
        assert np.array_equal(getattr(one, f), getattr(two, f)), f
    # and the fit is a real one: every normal radial within 3 degrees (0.05 mm noise over a ~1.5 mm support)
    cosang = np.abs((one.normals() * pts).sum(1)) / np.linalg.norm(pts, axis=1)
    assert cosang.min() > np.cos(np.radians(3.0))


def test_bad_worker_count_in_the_environment_is_a_clear_error(monkeypatch):
    from thicklayer.errors import InputError

    monkeypatch.setenv("THICKLAYER_WORKERS", "two")
    with pytest.raises(InputError, match="THICKLAYER_WORKERS='two'"):
        fit_surfels(Sphere(10.0).sample(500, seed=1), k=12)


def test_incidence_weights_are_the_squared_cosine_of_the_view():
    """On a plane the PCA normal is exact: weights are max(|n.v|, floor)^power."""
    from thicklayer.core.surfels import incidence_weights

    rng = np.random.default_rng(2)
    xy = rng.uniform(-10, 10, (2000, 2))
    pts = np.column_stack([xy, 0.3 * xy[:, 0] + 1.0])  # a tilted plane, normal ~ (-0.3, 0, 1)
    normal = np.array([-0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0)
    ang = rng.uniform(0, np.pi, 2000)
    views = np.column_stack([np.sin(ang), np.zeros(2000), np.cos(ang)])
    cos = np.abs(views @ normal)
    w = incidence_weights(pts, views)
    assert np.allclose(w, np.maximum(cos, 0.05) ** 2, atol=1e-9)
    assert np.allclose(incidence_weights(pts, views, power=1.0, floor=0.2), np.maximum(cos, 0.2), atol=1e-9)


def test_robust_surfels_stay_exact_on_quadrics_and_follow_the_majority_of_views():
    """robust > 0: exact on clean quadrics still; with a second view off by 8 sigma, follows the first."""
    shape = Sphere(50.0)
    pts = shape.sample(8000, seed=2)
    surf = fit_surfels(pts, k=20, ridge=0.0, robust=2.385)
    rng = np.random.default_rng(0)
    for i in rng.choice(len(pts), 20, replace=False):
        near = shape.sample(20000, seed=int(i))
        near = near[np.linalg.norm(near - pts[i], axis=1) < 3.0][:20]
        assert _probe(surf, i, near).max() < 1e-5
    # first view: 0.05 mm noise; second view over a cap, a quarter as dense, 0.4 mm out
    first = shape.sample(20000, seed=3)
    first = first * (1 + rng.normal(0, 0.05, len(first)) / 50.0)[:, None]
    cap = shape.sample(20000, seed=4)
    cap = cap[cap[:, 2] > 25.0][:1200] * (1 + 0.4 / 50.0)
    pts = np.vstack([first, cap])
    top = np.flatnonzero(first[:, 2] > 35.0)  # well inside the cap, where both views overlap
    for robust, bound in ((0.0, (0.04, 0.2)), (2.385, (0.0, 0.03))):  # measured 0.065, 0.019
        surf = fit_surfels(pts, k=80, ridge=1.0, robust=robust, centres=top)
        # the surfel's foot below its own point, against the true sphere
        foot = surf.points - (surf.c / np.linalg.norm(2 * surf.b, axis=1))[:, None] * surf.normals()
        offset = np.median(np.linalg.norm(foot, axis=1) - 50.0)
        assert bound[0] <= offset < bound[1], (robust, offset)
