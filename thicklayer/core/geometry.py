"""Plane polygon primitives, written once for every room: signed area and even-odd containment.

A polygon is an (m, 2) array of vertices in order, closed implicitly (the last
vertex joins the first; a repeated first vertex adds nothing). numpy only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["signed_area", "point_in_polygon", "inside_polygons"]


def signed_area(p: np.ndarray) -> float:
    """Shoelace area of a closed polygon (m, 2), mm^2: positive counter-clockwise, negative clockwise."""
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def point_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd containment (m,) bool of points (m, 2) in a closed polygon (k, 2).

    A point counts as inside when a ray towards +x crosses the polygon's edges an
    odd number of times (edges parallel to the ray never count).
    """
    x, y = pts[:, 0][:, None], pts[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (cond & (x < xint)).sum(axis=1) % 2 == 1


def inside_polygons(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Even-odd containment (m,) bool of points (m, 2) in a set of closed polygons (outer loops and
    holes alike): inside when inside an odd number of them."""
    pts = np.asarray(points, float).reshape(-1, 2)
    out = np.zeros(len(pts), bool)
    for p in polygons:
        out ^= point_in_polygon(pts, np.asarray(p, float))
    return out
