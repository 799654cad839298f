"""The analytic truth surfaces: exact area-uniform sampling, distances, sections, scoring."""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.core.analytic import (
    Cylinder,
    Ellipsoid,
    Polyline,
    Sphere,
    Torus,
    chain_segments,
    contour_to_truth,
    polyline_distance,
)
from thicklayer.core.types import Layer

SHAPES = [Torus(), Torus(axis="x"), Ellipsoid(80, 60, 45), Sphere(50), Cylinder(40, 80),
          Cylinder(40, 80, capped=True)]
IDS = [s.name for s in SHAPES]
CHI2_CRIT_DF23 = 49.73  # chi-square, 23 degrees of freedom, p = 0.001


def _chi2(counts, probs):
    n = counts.sum()
    return float(np.sum((counts - n * probs) ** 2 / (n * probs)))


def _tube_angle_chi2(v, torus):
    edges = np.linspace(-np.pi, np.pi, 25)
    counts = np.histogram(v, edges)[0]
    R, r = torus.R, torus.r
    probs = (R * np.diff(edges) + r * np.diff(np.sin(edges))) / (2 * np.pi * R)
    return _chi2(counts, probs)


@pytest.mark.parametrize("axis", ["z", "x"])
def test_torus_sampling_is_area_uniform(axis):
    torus = Torus(55, 25, axis=axis)
    v = torus.tube_angle(torus.sample(60_000, seed=3))
    assert _tube_angle_chi2(v, torus) < CHI2_CRIT_DF23
    # the same test has the power to reject parameter-uniform sampling
    v_param = np.random.default_rng(3).uniform(-np.pi, np.pi, 60_000)
    assert _tube_angle_chi2(v_param, torus) > 10 * CHI2_CRIT_DF23


def test_ellipsoid_sampling_is_area_uniform():
    a, b, c = 80.0, 60.0, 45.0
    p = Ellipsoid(a, b, c).sample(60_000, seed=5)
    # 12 z bands x 2 sectors (|x|/a > |y|/b or not); expected areas by quadrature
    # of |r_theta x r_phi| over the (theta, phi) parametrisation
    th = (np.arange(1500) + 0.5) * np.pi / 1500
    ph = (np.arange(3000) + 0.5) * 2 * np.pi / 3000
    T, P = np.meshgrid(th, ph, indexing="ij")
    rt = np.stack([a * np.cos(T) * np.cos(P), b * np.cos(T) * np.sin(P), -c * np.sin(T)], -1)
    rp = np.stack([-a * np.sin(T) * np.sin(P), b * np.sin(T) * np.cos(P), np.zeros_like(T)], -1)
    dA = np.linalg.norm(np.cross(rt, rp), axis=-1)
    zq = c * np.cos(T)
    sq = np.abs(np.cos(P)) > np.abs(np.sin(P))
    edges = np.linspace(-c, c, 13)

    def bins(z, s):
        return np.clip(np.searchsorted(edges, z) - 1, 0, 11) * 2 + s

    probs = np.bincount(bins(zq, sq).ravel(), weights=dA.ravel(), minlength=24)
    probs /= probs.sum()
    counts = np.bincount(bins(p[:, 2], np.abs(p[:, 0]) / a > np.abs(p[:, 1]) / b), minlength=24)
    assert _chi2(counts, probs) < CHI2_CRIT_DF23


def test_sphere_and_cylinder_sampling_is_area_uniform():
    z = Sphere(50).sample(50_000, seed=1)[:, 2]  # Archimedes: z is uniform
    counts = np.histogram(z, np.linspace(-50, 50, 25))[0]
    assert _chi2(counts, np.full(24, 1 / 24)) < CHI2_CRIT_DF23
    p = Cylinder(40, 80, capped=True).sample(50_000, seed=2)
    on_caps = np.mean(np.abs(np.abs(p[:, 2]) - 40) < 1e-12)
    assert on_caps == pytest.approx(40 / (40 + 80), abs=0.01)  # pi R^2 * 2 / (2 pi R h + 2 pi R^2)


@pytest.mark.parametrize("shape", SHAPES, ids=IDS)
def test_samples_lie_on_surface_and_noise_is_along_normal(shape):
    clean = shape.sample(5000, seed=7)
    assert shape.distance(clean).max() < 1e-9
    noisy = shape.sample(5000, noise=0.1, seed=7)
    offset = np.linalg.norm(noisy - clean, axis=1)
    assert np.std(np.einsum("ij,ij->i", noisy - clean, shape.normals(clean))) == pytest.approx(0.1, rel=0.05)
    if not getattr(shape, "capped", False):  # near a cap's rim the other face can be closer
        np.testing.assert_allclose(shape.distance(noisy), offset, atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES, ids=IDS)
def test_sections_are_exact_and_oriented(shape):
    lo, hi = shape.z_range()
    for z in np.linspace(lo, hi, 11)[1:-1]:
        loops = shape.section_loops(z, n=2000)
        assert loops
        for pts, hole in loops:
            p3 = np.column_stack([pts, np.full(len(pts), z)])
            assert np.abs(shape.implicit(p3)).max() < 1e-9
            assert shape.distance(p3).max() < 1e-9
            area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - pts[:, 1] * np.roll(pts[:, 0], -1))
            assert (area < 0) == hole
            step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            assert step.max() < 1.01 * step.min()  # even in arc length


def test_torus_section_topology():
    lying = Torus(55, 25, axis="x")
    assert len(lying.section(0.0)) == 2
    assert len(lying.section(29.0)) == 2
    assert len(lying.section(31.0)) == 1
    assert len(lying.section(79.5)) == 1
    assert lying.section(80.5) == []
    upright = Torus(55, 25, axis="z")
    assert [h for _, h in upright.section_loops(10.0)] == [False, True]
    radii = [np.linalg.norm(p, axis=1).mean() for p in upright.section(0.0)]
    np.testing.assert_allclose(radii, [80.0, 30.0], atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES[:3], ids=IDS[:3])
def test_section_distance_is_exact(shape):
    rng = np.random.default_rng(0)
    lo, hi = shape.z_range()
    for z in (lo + 2.0, 0.3 * lo + 0.7 * hi, 0.0):
        for pts, _ in shape.section_loops(z, n=500):
            tan = np.roll(pts, -1, 0) - np.roll(pts, 1, 0)
            nrm = np.column_stack([tan[:, 1], -tan[:, 0]]) / np.linalg.norm(tan, axis=1)[:, None]
            off = rng.uniform(-0.3, 0.3, len(pts))
            d = shape.section_distance(z, pts + off[:, None] * nrm)
            np.testing.assert_allclose(d, np.abs(off), atol=1e-7)


def test_contour_to_truth_scores_known_offsets():
    cyl = Cylinder(40, 80)
    zs = np.linspace(-40, 40, 21)[1:-1]
    layers = []
    for i, z in enumerate(zs):
        t = np.linspace(0, 2 * np.pi, 900, endpoint=False)
        rad = 40.05 if i % 2 else 40.0
        poly = Polyline(rad * np.column_stack([np.cos(t), np.sin(t)]))
        layers.append(Layer(i, float(z), [] if i == 5 else [poly]))
    s = contour_to_truth(layers, cyl)
    assert s["scored_layers"] == len(zs) and s["excluded_layers"] == 0
    assert s["missing_layers"] == 1 and s["missing_z"] == [float(zs[5])]
    assert s["max"] == pytest.approx(0.05, abs=1e-6)
    assert s["truth_to_contour_max"] == pytest.approx(0.05, abs=3e-4)  # chord sag of the 900-gon
    # a plane within 1 mm of the top is not scored
    s2 = contour_to_truth([Layer(0, 39.5, [poly])], cyl)
    assert s2["scored_layers"] == 0 and s2["excluded_layers"] == 1


def test_chain_segments_and_free_ends():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    segs = np.stack([sq, np.roll(sq, -1, 0)], axis=1)
    segs[1] = segs[1][::-1]  # one segment the other way round
    loops = chain_segments(segs[[2, 0, 3, 1]])
    assert len(loops) == 1 and loops[0][1] and len(loops[0][0]) == 4
    opened = chain_segments(segs[:3])
    assert len(opened) == 1 and not opened[0][1] and len(opened[0][0]) == 4
    d, foot, free = polyline_distance(np.array([[0.5, -1.0], [-1.0, 1.5]]), [(opened[0][0], False)])
    np.testing.assert_allclose(d, [1.0, np.hypot(1.0, 0.5)])
    assert free.tolist() == [False, True]
