"""thicklayer.core.geometry: the one shoelace area and even-odd containment every room uses."""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.core.geometry import inside_polygons, point_in_polygon, signed_area


def _regular(n: int, r: float, centre=(0.0, 0.0), turn: float = 0.0) -> np.ndarray:
    a = turn + 2 * np.pi * np.arange(n) / n
    return np.c_[centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)]


@pytest.mark.parametrize("seed", range(5))
def test_signed_area_of_regular_polygons(seed):
    rng = np.random.default_rng(seed)
    n, r = int(rng.integers(3, 200)), float(rng.uniform(0.1, 500))
    p = _regular(n, r, rng.uniform(-1e3, 1e3, 2), rng.uniform(0, 2 * np.pi))
    exact = 0.5 * n * r * r * np.sin(2 * np.pi / n)
    assert signed_area(p) == pytest.approx(exact, rel=1e-9)
    assert signed_area(p[::-1]) == pytest.approx(-exact, rel=1e-9)  # clockwise: negative
    assert signed_area(np.vstack([p, p[:1]])) == pytest.approx(exact, rel=1e-9)  # a closing repeat adds nothing


def test_containment_even_odd_with_a_hole():
    outer = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    hole = np.array([[3.0, 3.0], [3.0, 7.0], [7.0, 7.0], [7.0, 3.0]])  # clockwise
    pts = np.array([[1.0, 1.0], [5.0, 5.0], [11.0, 5.0], [5.0, -0.5], [9.9, 9.9], [2.0, 5.0]])
    assert point_in_polygon(pts, outer).tolist() == [True, True, False, False, True, True]
    assert inside_polygons(pts, [outer, hole]).tolist() == [True, False, False, False, True, True]
    assert inside_polygons(pts, []).tolist() == [False] * len(pts)


@pytest.mark.parametrize("seed", range(3))
def test_containment_matches_the_disc(seed):
    """Points of a fine regular polygon's disc: inside within the chord's sag of the circle."""
    rng = np.random.default_rng(seed)
    r = float(rng.uniform(1, 100))
    poly = _regular(720, r, turn=rng.uniform(0, 1))
    pts = rng.uniform(-1.2 * r, 1.2 * r, (4000, 2))
    d = np.linalg.norm(pts, axis=1)
    sag = r * (1 - np.cos(np.pi / 720))
    got = point_in_polygon(pts, poly)
    clear = np.abs(d - r) > sag
    assert np.array_equal(got[clear], d[clear] < r)
