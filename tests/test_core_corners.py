"""Contours with sharp corners: knots of full multiplicity (core/corners.py) and their consumers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from thicklayer.core.bspline import arc_length_params, curve_distance
from thicklayer.core.corners import fit_cornered
from thicklayer.core.types import Contour, Layer, SliceResult


def profile(vertices, radii, spacing):
    """Dense points (by arc length) of a closed polygon whose vertex i is rounded by radius radii[i]
    (0: sharp); returns (points, their arc-length fractions, the sharp corners' fractions and points)."""
    v = np.asarray(vertices, float)
    n = len(v)
    starts, ends = [], []
    for i in range(n):
        p, a, b = v[i], v[i - 1], v[(i + 1) % n]
        r = radii[i]
        if r == 0:
            starts.append(p)
            ends.append(p)
            continue
        da, db = (a - p) / np.linalg.norm(a - p), (b - p) / np.linalg.norm(b - p)
        half = 0.5 * np.arccos(np.clip(da @ db, -1, 1))
        t = r / np.tan(half)
        bis = (da + db) / np.linalg.norm(da + db)
        centre = p + bis * r / np.sin(half)
        ends.append(p + da * t)
        starts.append(p + db * t)
    out = []
    corners = []
    for i in range(n):
        # arc (or sharp vertex) at i, then line i -> i+1
        if radii[i] == 0:
            corners.append((sum(len(o) for o in out), v[i]))
        else:
            p, a, b = v[i], v[i - 1], v[(i + 1) % n]
            da, db = (a - p) / np.linalg.norm(a - p), (b - p) / np.linalg.norm(b - p)
            half = 0.5 * np.arccos(np.clip(da @ db, -1, 1))
            bis = (da + db) / np.linalg.norm(da + db)
            centre = p + bis * radii[i] / np.sin(half)
            e0, e1 = ends[i] - centre, starts[i] - centre
            a0, a1 = np.arctan2(e0[1], e0[0]), np.arctan2(e1[1], e1[0])
            turn = np.mod(a1 - a0 + np.pi, 2 * np.pi) - np.pi
            m = max(2, int(np.ceil(abs(turn) * radii[i] / spacing)))
            ang = a0 + turn * np.arange(m) / m
            out.append(centre + radii[i] * np.stack([np.cos(ang), np.sin(ang)], 1))
        q0, q1 = starts[i], ends[(i + 1) % n]
        m = max(1, int(np.ceil(np.linalg.norm(q1 - q0) / spacing)))
        out.append(q0 + (q1 - q0) * (np.arange(m) / m)[:, None])
    pts = np.vstack(out)
    seg = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    frac = s[:-1] / s[-1]
    idx = [k for k, _ in corners]
    return pts, frac, frac[idx], np.array([p for _, p in corners])


def hausdorff(contour: Contour, truth: np.ndarray) -> float:
    """Both ways, against the dense truth polyline (closed)."""
    from thicklayer.core.analytic import polyline_distance
    d1 = polyline_distance(contour.sample(20000), [(truth, True)])
    d2 = curve_distance(contour, truth)
    return float(max(np.max(d1[0] if isinstance(d1, tuple) else d1), d2.max()))


SHAPES = {
    "square": ([[0, 0], [40, 0], [40, 40], [0, 40]], [0, 0, 0, 0]),
    "L": ([[0, 0], [60, 0], [60, 20], [25, 20], [25, 45], [0, 45]], [0, 0, 0, 0, 0, 0]),
    "rectangle with fillets": ([[0, 0], [80, 0], [80, 30], [0, 30]], [6.0, 0, 3.0, 0]),
}


def _placed(name, seed):
    rng = np.random.default_rng(seed)
    verts, radii = SHAPES[name]
    scale = rng.uniform(0.5, 3.0)
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    v = (np.asarray(verts, float) * scale) @ rot.T + rng.uniform(-50, 50, 2)
    return v, [r * scale for r in radii]


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("seed", [0, 1])
def test_fit_keeps_the_corners(name, seed):
    v, radii = _placed(name, seed)
    truth, _, _, _ = profile(v, radii, 0.01)
    pts, frac, cf, cp = profile(v, radii, 0.4)
    rng = np.random.default_rng(seed + 10)
    # start anywhere: the data's parameter origin is not at a corner
    shift = rng.uniform(0, 1)
    u = np.mod(frac - shift, 1.0)
    n_poles = int(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1).sum() / 3)
    c = fit_cornered(pts, u, np.mod(cf - shift, 1.0), n_poles=n_poles, closed=True)
    assert c.closed and not c.periodic
    got = c.evaluate(c.corner_params())
    err = np.linalg.norm(got[:, None] - cp[None], axis=2).min(axis=0)
    assert err.max() < 0.02, err
    assert hausdorff(c, truth) < 0.05
    # the exact area (Gauss on the knot spans) against the truth's shoelace area
    x, y = truth[:, 0], truth[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert abs(abs(c.signed_area()) - area) < 1e-3 * area
    # sampling puts a sample on every corner
    samp = c.sample(500)
    assert np.linalg.norm(samp[:, None] - cp[None], axis=2).min(axis=0).max() < 0.02
    # foot points never cross a corner: distances of the data are small everywhere
    assert curve_distance(c, pts).max() < 0.05
    s = arc_length_params(c, pts)
    assert s.min() >= 0 and s.max() <= 1


def test_fit_with_noise_and_held_corners():
    v, radii = _placed("L", 3)
    pts, frac, cf, cp = profile(v, radii, 0.3)
    rng = np.random.default_rng(4)
    noisy = pts + rng.normal(0, 0.05, pts.shape)
    c = fit_cornered(noisy, frac, cf, n_poles=60)
    got = c.evaluate(c.corner_params())
    assert np.linalg.norm(got - cp, axis=1).max() < 0.1
    held = fit_cornered(noisy, frac, cf, n_poles=60, corner_points=cp)
    assert np.linalg.norm(held.evaluate(held.corner_params()) - cp, axis=1).max() < 1e-9


def test_open_cornered_fit():
    # an open polyline with one corner: a clamped curve with one C0 knot
    a, b, d = np.array([0.0, 0.0]), np.array([30.0, 0.0]), np.array([30.0, 20.0])
    p1 = a + (b - a) * np.linspace(0, 1, 150, endpoint=False)[:, None]
    p2 = b + (d - b) * np.linspace(0, 1, 100)[:, None]
    pts = np.vstack([p1, p2])
    u = np.r_[np.linspace(0, 0.6, 150, endpoint=False), np.linspace(0.6, 1, 100)]
    c = fit_cornered(pts, u, [0.6], closed=False, n_poles=20)
    assert not c.closed
    assert np.linalg.norm(c.evaluate(c.corner_params()) - b, axis=1).max() < 0.01
    assert np.linalg.norm(c.evaluate(np.array(c.domain)) - [a, d], axis=1).max() < 0.01


def test_json_round_trip_and_reversal():
    v, radii = _placed("rectangle with fillets", 2)
    pts, frac, cf, cp = profile(v, radii, 0.4)
    c = fit_cornered(pts, frac, cf, n_poles=60)
    res = SliceResult([Layer(0, 1.5, [c])])
    back = SliceResult.from_dict(json.loads(res.to_json()))
    b = back.layers[0].contours[0]
    assert not b.periodic and b.closed
    assert np.abs(b.sample(777) - c.sample(777)).max() == 0.0
    assert len(b.poles) == len(c.control_points) - 1
    r = c.reversed()
    assert abs(r.signed_area() + c.signed_area()) < 1e-9
    assert np.linalg.norm(r.evaluate(r.corner_params())[:, None] - cp[None], axis=2).min(axis=0).max() < 0.02


def test_step_of_a_cornered_prism(tmp_path):
    """Built through the kernel (slanted sides between two equal cornered sections), written to STEP,
    read back by OCCT: volume within 0.1 % of the exact prism."""
    from OCP.STEPControl import STEPControl_Reader

    from thicklayer.build import build_part
    from thicklayer.kernel.occ import volume
    from thicklayer.planning.params import BuildParams

    verts = np.array([[0, 0], [60, 0], [60, 20], [25, 20], [25, 45], [0, 45]], float)
    pts, frac, cf, _ = profile(verts, [0] * 6, 0.1)
    c = fit_cornered(pts, frac, cf, n_poles=60)
    part = build_part([Layer(0, 0.0, [c]), Layer(1, 10.0, [c])], sides="slanted",
                      params=BuildParams(refit_tolerance=0.05))
    path = tmp_path / "l.step"
    part.export_step(path)
    reader = STEPControl_Reader()
    reader.ReadFile(str(path))
    reader.TransferRoots()
    exact = 10.0 * (60 * 20 + 25 * 25)
    assert abs(volume(reader.OneShape(), precise=True) - exact) < 1e-3 * exact


# -- detection in fit_layer ----------------------------------------------------------------
def _votes(pts, rng, noise, bands=3):
    """Votes along an ordered closed outline: ``bands`` jittered copies of every point, tangents from
    the outline, Gaussian noise ``noise`` (mm) across it."""
    from thicklayer.core.types import Votes
    t = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)
    pos = np.vstack([pts + nrm * rng.normal(0, noise, len(pts))[:, None] for _ in range(bands)]) \
        if noise > 0 else np.vstack([pts] * bands)
    tan = np.vstack([t] * bands)
    n = len(pos)
    return Votes(pos, tan, rng.uniform(0.3, 1.0, n), np.arange(n))


def _layer(pts, spacing, rng, noise):
    from thicklayer.core.contours import fit_layer
    sep = max(4 * spacing, 1.5)
    return fit_layer(_votes(pts, rng, noise), separation=sep, min_feature=sep, min_weight=0.5,
                     pole_spacing=max(2.5 * spacing, 1.0))


STAR = [[np.cos(a) * (1.0 if k % 2 == 0 else 0.45), np.sin(a) * (1.0 if k % 2 == 0 else 0.45)]
        for k, a in enumerate(np.linspace(0, 2 * np.pi, 10, endpoint=False))]
SHARP = {"square": [[0, 0], [1, 0], [1, 1], [0, 1]],
         "L": [[0, 0], [1, 0], [1, 0.35], [0.4, 0.35], [0.4, 0.8], [0, 0.8]],
         "star": STAR}


@pytest.mark.parametrize("name", list(SHARP))
@pytest.mark.parametrize("seed", range(3))
def test_fit_layer_finds_the_corners(name, seed):
    rng = np.random.default_rng(100 + seed)
    size = rng.uniform(30, 300)
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    v = np.asarray(SHARP[name], float) * size @ rot.T + rng.uniform(-20, 20, 2)
    spacing = rng.uniform(0.15, 0.5)
    # a corner is told from a fillet of two point spacings only where the votes scatter well under
    # the tolerance (a quarter of that fillet's distance from its sides: 0.036 mm at the star's
    # 63 degree inner corners at the 1.5 mm separation floor); noisier sides keep them smooth
    noise = [0.0, 0.004, 0.008][seed]
    truth, _, _, cp = profile(v, [0] * len(v), 0.01)
    cs = _layer(_resampled(truth, spacing, rng), spacing, rng, noise)
    assert len(cs) == 1 and cs[0].closed
    got = cs[0].evaluate(cs[0].corner_params())
    err = np.linalg.norm(got[:, None] - cp[None], axis=2).min(axis=0)
    assert len(got) == len(cp), (len(got), len(cp))
    assert err.max() < 0.1, err
    assert curve_distance(cs[0], truth).max() < 0.1


def _resampled(dense, spacing, rng):
    """Points along the closed polyline ``dense``, ``spacing`` apart on average, unevenly (jittered by
    up to 0.4 spacing along it, never off it)."""
    seg = np.linalg.norm(np.diff(np.vstack([dense, dense[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    m = int(s[-1] / spacing)
    at = np.mod((np.arange(m) + rng.uniform(-0.4, 0.4, m)) * s[-1] / m, s[-1])
    closed = np.vstack([dense, dense[:1]])
    return np.stack([np.interp(at, s, closed[:, 0]), np.interp(at, s, closed[:, 1])], 1)


def _ellipse(a, b, spacing):
    m = int(np.pi * (a + b) / spacing)
    t = np.linspace(0, 2 * np.pi, 20 * m, endpoint=False)
    p = np.stack([a * np.cos(t), b * np.sin(t)], 1)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    k = np.searchsorted(s, np.arange(m) * s[-1] / m)
    return p[np.clip(k, 0, len(p) - 1)]


@pytest.mark.parametrize("seed", range(4))
def test_no_corner_on_smooth_curves(seed):
    """Circles, ellipses (down to a 6:1 aspect) and polygons with fillets of two point spacings or
    more: no corner anywhere (a false corner is a defect), at any size, turn, density and noise."""
    rng = np.random.default_rng(200 + seed)
    spacing = rng.uniform(0.15, 0.5)
    noise = [0.0, 0.02, 0.1, 0.2][seed]
    size = rng.uniform(30, 300)
    shapes = [_ellipse(size / 2, size / 2, spacing), _ellipse(size / 2, size / 2 / rng.uniform(1.5, 6), spacing)]
    for name in SHARP:
        v = np.asarray(SHARP[name], float) * size
        r = rng.uniform(2, 4) * spacing
        shapes.append(_resampled(profile(v, [r] * len(v), 0.01)[0], spacing, rng))
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    for pts in shapes:
        cs = _layer(pts @ rot.T, spacing, rng, noise)
        assert len(cs) == 1
        assert cs[0].periodic and cs[0].corner_params().size == 0


# -- prismatic parts: a sharp-cornered profile extruded along the build axis ----------------------
def prism_cloud(poly, height, n, rng):
    """Area-uniform points on the closed prism of the counter-clockwise polygon ``poly`` from z 0 to
    ``height``; and the polygon's area."""
    from thicklayer.core.geometry import point_in_polygon
    e = np.roll(poly, -1, axis=0) - poly
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * (x @ np.roll(y, -1) - y @ np.roll(x, -1))
    side = np.linalg.norm(e, axis=1) * height
    counts = rng.multinomial(n, np.r_[side, 2 * area] / (side.sum() + 2 * area))
    out = []
    for k in range(len(poly)):
        t, z = rng.uniform(size=(2, counts[k]))
        out.append(np.c_[poly[k] + t[:, None] * e[k], z * height])
    m = counts[-1]
    caps = np.zeros((0, 2))
    while len(caps) < m:
        q = rng.uniform(poly.min(0), poly.max(0), (2 * m, 2))
        caps = np.vstack([caps, q[point_in_polygon(q, poly)]])
    out.append(np.c_[caps[:m], np.where(rng.uniform(size=m) < 0.5, height, 0.0)])
    return np.vstack(out), area


PROFILES = {"L": np.array([[0, 0], [1, 0], [1, 0.33], [0.42, 0.33], [0.42, 0.75], [0, 0.75]]),
            "star": np.array(STAR)}


def _prism(name, seed, n=20000):
    rng = np.random.default_rng(300 + seed)
    size = rng.uniform(30, 120)
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    poly = PROFILES[name] * size @ rot.T
    height = rng.uniform(10, 30)
    pts, area = prism_cloud(poly, height, n, rng)
    return pts, poly, area, height


_STAR_XFAIL = pytest.mark.xfail(strict=True, reason="issue 14 (sharp-edge surfels): at the star's 45 degree tips "
                                "the votes are not clean enough: one plane breaks open into two pieces (seed 1), "
                                "on another a few heavy votes lie 2 mm off a side beside a tip and that corner "
                                "stays rounded (seed 0)")


@pytest.mark.parametrize("name,seed", [("L", 0), ("L", 1), pytest.param("star", 0, marks=_STAR_XFAIL),
                                       pytest.param("star", 1, marks=_STAR_XFAIL)])
def test_prism_sections_keep_their_corners(name, seed):
    """Sliced (not built): every section of the prism has every corner within 0.05 mm, lies within
    0.05 mm of the true outline and encloses its area to 0.1 %."""
    from thicklayer.core.slicer import slice_cloud
    pts, poly, area, height = _prism(name, seed)
    res = slice_cloud(pts, z_values=[0.3 * height, 0.7 * height])
    truth, _, _, _ = profile(poly, [0] * len(poly), 0.01)
    for layer in res.layers:
        cs = [c for c in layer.contours]
        assert len(cs) == 1 and cs[0].closed
        c = cs[0]
        got = c.evaluate(c.corner_params())
        assert len(got) == len(poly)
        assert np.linalg.norm(got[:, None] - poly[None], axis=2).min(axis=0).max() < 0.05
        assert curve_distance(c, truth).max() < 0.05
        from thicklayer.core.analytic import polyline_distance
        d = polyline_distance(c.sample(20000), [(truth, True)])
        assert float(np.max(d[0] if isinstance(d, tuple) else d)) < 0.05
        assert abs(c.area - area) < 1e-3 * area


@pytest.mark.slow
def test_prism_built_with_vertical_sides():
    """Built with vertical sides: volume within 0.1 % and the surface within 0.05 mm of the true
    solid (the prisms are the contours' own splines: 0.0001 mm; refitted into the uniform
    periodic space, the corners were rounded, 0.075 mm)."""
    from thicklayer.build import build_part
    pts, poly, area, height = _prism("L", 0)
    part = build_part(pts, layers=2, sides="vertical")
    exact = area * height
    assert abs(part.volume - exact) < 1e-3 * exact
    # the cloud lies on the true solid: its distance to the built surface is the part's error
    assert part.deviation(pts).overall["max"] < 0.05


def test_cadquery_edge_of_a_cornered_contour():
    """The CadQuery plugin's edge is the contour's own spline, knots with multiplicities: its length
    is the L's perimeter and it passes through the corners."""
    pytest.importorskip("cadquery")
    from cad_plugins.cq_functions import contour_edge

    verts = np.array([[0, 0], [60, 0], [60, 20], [25, 20], [25, 45], [0, 45]], float)
    pts, frac, cf, _ = profile(verts, [0] * 6, 0.1)
    c = fit_cornered(pts, frac, cf, n_poles=60)
    edge = contour_edge(c, 5.0)
    assert edge.isValid() and edge.IsClosed()
    assert abs(edge.Length() - c.length(200000)) < 1e-4  # the contour's own curve
    assert abs(edge.Length() - 2 * (60 + 45)) < 0.01
    import cadquery as cq
    for x, y in c.evaluate(c.corner_params()):  # (within 0.001 mm of the L's)
        assert edge.distance(cq.Vertex.makeVertex(x, y, 5.0)) < 1e-6
