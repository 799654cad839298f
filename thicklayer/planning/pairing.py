"""Low-twist rulings: pairing the lower and upper sections of a ruled side (numpy/scipy).

A ruled side joins the points of equal parameter u of its two sections
(:func:`thicklayer.planning.patches.ruled`). With both sections parametrised by
arc length from aligned seams, the rulings slide round the contour wherever
the two contours differ in shape, and the side *twists*: its normal turns
along a ruling. A twisted side is not developable; moved by a hot wire's
kerf it is no longer ruled, and no straight wire follows it.

Two plane curves in parallel planes bound a developable ruled side where the
rulings join points with parallel tangents (the tangent plane along a
ruling meets both planes in parallel lines). :func:`pair` looks for the
monotone, cyclic correspondence between the two sections' arc-length
parameters that keeps each ruling's normal turn small, by dynamic
programming over samples (a cyclic time warp, cost = ``1 - n0 . n1`` of the
ruling's end normals plus a small ruling-length term), smooths it (a cyclic
Gaussian keeps it monotone), splits it evenly between the two curves and
refits both in the shared uniform periodic space with the parameters of
that map: the side is still two rows of poles.

Each slab's side is paired on its own (:class:`thicklayer.planning.patches.Chain`
does it per span between two slab planes), so a plane section is refitted
twice, as the top of the slab below and as the bottom of the slab above:
the two face curves are each within the refit tolerance of the sliced
contour (so within twice that of each other), not the same bit for bit. A paired side is taken only if both refits stay within the
refit tolerance of the sliced contours, its rulings
do not cross (its sections stay simple) and its largest twist is lower.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import BSpline
from scipy.sparse.linalg import splu

from .sections import DEGREE, Section, periodic_design

#: Sides whose rulings' normals bow at most this (:func:`ruling_bow`) are left as they are: a wire's
#: 1 mm kerf offset misses them by under 0.005 mm (uniformly turning normals: a twist under 23 deg).
BOW_OK = 0.02
#: Widths (knot spans) of the smoothing tried on the warp, narrowest first.
_WIDTHS = (1.0, 2.0, 4.0, 8.0, 16.0)
#: Shares of the warp (against the arc-length pairing) tried at each width, strongest first.
_BLENDS = (1.0, 0.75, 0.5, 0.25)
#: Weight of the squared ruling length (over the slab height squared) in the warp's cost.
_LENGTH_WEIGHT = 0.001
#: Steps (lower samples, upper samples) of the warp: slopes 1/4 to 4, never a fan from one point.
_STEPS = ((1, 1), (1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2), (1, 4), (4, 1), (3, 4), (4, 3))
#: Paired sections have at least this many poles (the shared count doubled until they do): a
#: warped parametrisation needs more of them than the arc-length one.
MIN_PAIRED_POLES = 256
#: ... and at most this many: a warp these cannot follow is taken weaker (blended, smoothed more).
MAX_PAIRED_POLES = 1024
#: Fractions of a ruling where the normal's bow is measured.
_BOW_T = (0.25, 0.5, 0.75)


def _spline(poles: np.ndarray) -> BSpline:
    n = len(poles)
    return BSpline(np.arange(-DEGREE, n + DEGREE + 1, dtype=float), np.vstack([poles, poles[:DEGREE]]), DEGREE)


def _normals(t0: np.ndarray, t1: np.ndarray, d: np.ndarray, dz: float) -> tuple[np.ndarray, np.ndarray]:
    """Normals (..., 3), not unit, of a ruled side at both ends of rulings ``(d, dz)`` (..., 2) whose
    curves run along ``t0``, ``t1`` (..., 2) there: ``(t, 0) x (d, dz)``."""
    def cross(t):
        return np.stack(np.broadcast_arrays(t[..., 1] * dz, -t[..., 0] * dz,
                                            t[..., 0] * d[..., 1] - t[..., 1] * d[..., 0]), axis=-1)

    return cross(t0), cross(t1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.sqrt(np.einsum("...i,...i->...", v, v)), 1e-300)[..., None]


def _bow(n0: np.ndarray, n1: np.ndarray, ts=_BOW_T) -> np.ndarray:
    """How far (unitless, ...) the unit normal along a ruling, ``(1 - t) n0 + t n1`` normalised, strays
    from turning evenly from end to end (the chord of its ends), at fractions ``ts``: ``1 - cos(twist
    / 2)`` where both ends' normals are as long, more where one is shorter (the rulings crowd there)."""
    u0, u1 = _unit(n0), _unit(n1)
    out = np.zeros(n0.shape[:-1])
    for t in ts:
        d = _unit((1 - t) * n0 + t * n1) - ((1 - t) * u0 + t * u1)
        out = np.maximum(out, np.sqrt(np.einsum("...i,...i->...", d, d)))
    return out


def _ends(lower: np.ndarray, upper: np.ndarray, dz: float, per_span: int):
    n = len(lower)
    u = np.arange(n * per_span) / per_span
    a, b = _spline(lower), _spline(upper)
    n0, n1 = _normals(a.derivative()(u), b.derivative()(u), b(u) - a(u), dz)
    return n0, n1


def ruling_twist(lower: np.ndarray, upper: np.ndarray, dz: float, per_span: int = 8) -> np.ndarray:
    """Turn (degrees) of the ruled side's normal along the ruling at each of ``per_span`` u per knot span.

    ``lower`` and ``upper`` are poles (n, 2) of the uniform periodic cubic,
    ``dz`` (mm) the height between them. 0 on a developable side.
    """
    n0, n1 = _ends(lower, upper, dz, per_span)
    c = np.einsum("ij,ij->i", n0, n1) / (np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def ruling_bow(lower: np.ndarray, upper: np.ndarray, dz: float, per_span: int = 8) -> np.ndarray:
    """The normal's bow along each ruling (see :func:`_bow`): a straight wire ``r`` off the side
    misses the side moved by ``r`` by about ``r`` times this over 2."""
    return _bow(*_ends(lower, upper, dz, per_span))


def _strip_cost(p0, p1, q0, q1, dz: float, a: int, b: int) -> np.ndarray:
    """Cost of the ruled strips from lower chord p0 -> p1 (2,) to upper chords q0 -> q1 (k, 2): the
    normal's bow (:func:`_bow`) plus the ruling length term, times the samples covered."""
    d = 0.5 * (q0 + q1 - (p0 + p1))
    n0, n1 = _normals(np.broadcast_to(p1 - p0, d.shape), q1 - q0, d, dz)
    return (_bow(n0, n1, (0.5,)) + _LENGTH_WEIGHT * (d * d).sum(axis=-1) / dz ** 2) * 0.5 * (a + b)


def _warp(p: np.ndarray, q: np.ndarray, dz: float, center: np.ndarray, band: int) -> np.ndarray:
    """Cheapest path of :data:`_STEPS` from (0, 0) to (m, m) over lower samples ``p`` and upper
    samples ``q`` (m, 2 each, cyclic), within ``band`` upper samples of ``center`` (m + 1,) (an
    increasing guess of the upper index at each lower index, unrolled). Returns its vertices (k, 2):
    lower index, upper index."""
    m = len(p)
    c = np.round(center).astype(int)
    c[0], c[-1] = 0, m
    w = 2 * band + 1
    d = np.full((m + 1, w), np.inf)
    back = np.zeros((m + 1, w), np.int8)
    d[0, band] = 0.0
    k = np.arange(w)
    rows = np.arange(m + 1)
    jg = c[:, None] + k[None, :] - band  # upper index of every band cell
    steps = np.array(_STEPS)
    sa, sb = steps[:, :1], steps[:, 1:]  # (s, 1)
    costs = np.stack([_strip_cost(p[(rows - a) % m][:, None, :], p[rows % m][:, None, :], q[(jg - b) % m],
                                  q[jg % m], dz, a, b) for a, b in _STEPS], axis=1)  # (m + 1, s, w)
    for i in range(1, m + 1):
        j = jg[i][None, :]  # (1, w)
        prev_row = np.maximum(i - sa, 0)  # (s, 1)
        kp = j - sb - c[prev_row] + band  # (s, w)
        ok = (i >= sa) & (j >= 0) & (j <= m) & (kp >= 0) & (kp < w) & (j - sb >= 0)
        cand = np.where(ok, d[prev_row, np.clip(kp, 0, w - 1)] + costs[i], np.inf)
        arg = np.argmin(cand, axis=0)
        d[i] = cand[arg, k]
        back[i] = arg
    i, j = m, m
    path = [(m, m)]
    while i > 0:
        a, b = _STEPS[back[i, j - c[i] + band]]
        i, j = i - a, j - b
        path.append((i, j))
    return np.array(path[::-1], float)


def warp(lower: np.ndarray, upper: np.ndarray, dz: float, samples: int) -> np.ndarray:
    """Shift ``delta`` (samples,) in knot spans: the upper parameter paired with lower u_k = k n / samples
    is u_k + delta[k].

    Two passes: a coarse one (a quarter of the samples, any pairing) and a
    fine one within a sixteenth of the period (16 samples at least) of it, started half-way round
    the coarse path so that the seam does not pin the pairing.
    """
    n = len(lower)
    m = int(samples)
    mc = max(m // 4, 16)
    uc = np.arange(mc) * n / mc
    pc, qc = _spline(lower)(uc), _spline(upper)(uc)
    coarse = _warp(pc, qc, dz, np.arange(mc + 1, dtype=float), mc)
    # the coarse path, in fine samples, restarted half-way round
    i0 = m // 2
    jc = np.interp(np.arange(2 * m + 1) * mc / m, np.r_[coarse[:, 0], coarse[1:, 0] + mc],
                   np.r_[coarse[:, 1], coarse[1:, 1] + mc]) * m / mc
    j0 = int(round(jc[i0])) % m
    center = jc[i0:i0 + m + 1] - jc[i0]
    u = np.arange(m) * n / m
    p = np.roll(_spline(lower)(u), -i0, axis=0)
    q = np.roll(_spline(upper)(u), -j0, axis=0)
    path = _warp(p, q, dz, center, max(m // 16, 16))
    k = np.arange(m)
    delta = np.empty(m)
    delta[(k + i0) % m] = (np.interp(k, path[:, 0], path[:, 1]) + j0 - (k + i0)) * n / m
    return delta


def _smoothed(delta: np.ndarray, width: float) -> np.ndarray:
    """Cyclic Gaussian smoothing (``width`` in samples); u + delta stays non-decreasing."""
    m = len(delta)
    k = np.arange(m)
    k = np.minimum(k, m - k)
    g = np.exp(-0.5 * (k / width) ** 2)
    return np.real(np.fft.ifft(np.fft.fft(delta) * np.fft.fft(g / g.sum())))


def reparametrised(sec: Section, delta: np.ndarray, n_out: int | None = None) -> tuple[np.ndarray, float]:
    """``sec``'s curve refitted in the uniform periodic space of ``n_out`` poles (default: as many as
    it has, n) so that at new parameter ``w`` it passes where it was at old ``u = w n / n_out +
    delta`` (``delta`` at evenly spaced u, knot spans of the old space, linear between); and the
    largest distance (mm) of the fit from its target at the same parameters. The target is the
    contour the section was refitted from where it has one (so the error is the shape's change from
    the contour), else the section's own curve."""
    n = len(sec.poles)
    n_out = int(n_out or n)
    count = max(8 * n_out, 2000)
    w = np.arange(count) * n_out / count
    u = w * n / n_out
    m = len(delta)
    v = u + np.interp(u, np.r_[np.arange(m) * n / m, n], np.r_[delta, delta[0]])
    target = sec.source_points(v)
    if target is None:
        target = _spline(sec.poles)(np.mod(v, n))
    a, lu = _fit_space(n_out, count)
    new = lu.solve(np.asarray(a.T @ target))
    return new, float(np.linalg.norm(a @ new - target, axis=1).max())


@functools.lru_cache(maxsize=8)
def _fit_space(n: int, count: int):
    """Design matrix of ``count`` evenly spaced parameters in the space of ``n`` poles, and the
    factorised normal equations of the least-squares fit (the same for every refit there)."""
    a = periodic_design(np.arange(count) * n / count, n)
    return a, splu((a.T @ a).tocsc())


@dataclass
class Pairing:
    """What :func:`pair` did to one ruled side: largest twist (degrees) and bow (:func:`ruling_bow`)
    of its rulings before and after, the refits' largest error (mm), the warp taken."""

    twist_before: float
    twist_after: float
    bow_before: float
    bow_after: float
    refit_error: float = 0.0
    width: float | None = None  # smoothing (knot spans) of the warp taken; None: left as it was
    blend: float = 0.0  # share of the warp against the arc-length pairing


def split_shift(delta: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairing ``u <-> u + delta(u)`` (``delta`` at evenly spaced u, knot spans) as shifts of both
    curves from a common parameter, half the warp each: the lower curve's new u = its old u +
    the first shift, the upper's likewise with the second (both at evenly spaced u)."""
    m = len(delta)
    u = np.arange(m) * n / m
    tau = u + 0.5 * delta  # the common parameter: increasing, tau(u + n) = tau(u) + n
    uu, tt, dd = np.r_[u - n, u, u + n], np.r_[tau - n, tau, tau + n], np.r_[delta, delta, delta]
    lower = np.interp(u, tt, uu)
    return lower - u, lower + np.interp(u, tt, dd) - u


def pair(lower: Section, upper: Section, tolerance: float, simple=None) -> tuple[Section, Section, Pairing]:
    """``lower`` and ``upper`` refitted so that the ruled side between them twists as little as it can.

    Parameters
    ----------
    lower, upper : Section
        Aligned sections of the same pole count, ``upper.z > lower.z``, both
        parametrised by arc length (as refitted from their contours).
    tolerance : float, mm
        The refit tolerance: each paired section stays within it of the
        contour the section was refitted from (of the section's own curve,
        plus its refit error, where it has no contour).
    simple : callable or None
        ``simple(lower_poles, upper_poles) -> bool``: False if the side's
        sections between the planes cross themselves (the rulings cross);
        such a pairing is not taken.

    The warp (:func:`warp`) is smoothed at several widths and blended with
    the arc-length pairing; each candidate is split evenly between the two
    curves (:func:`split_shift`, so neither is stretched more than half the
    warp), both are refitted with at least :data:`MIN_PAIRED_POLES` poles
    (the shared count, doubled until the warp fits within the tolerance
    unblended at some width, up to :data:`MAX_PAIRED_POLES`) and the one whose rulings bow least (:func:`ruling_bow`, what a
    wire's kerf offset misses by) within the tolerance is taken. Returns the
    two sections to loft (``lower`` and ``upper`` themselves where the side
    is developable enough already, :data:`BOW_OK`, or where nothing bows
    less) and what was done.
    """
    dz = upper.z - lower.z
    twist = float(ruling_twist(lower.poles, upper.poles, dz).max())
    bow = float(ruling_bow(lower.poles, upper.poles, dz).max())
    out = Pairing(twist, twist, bow, bow)
    if bow <= BOW_OK:
        return lower, upper, out
    n = len(lower.poles)
    m = int(min(max(n, 128), 1024))
    delta = warp(lower.poles, upper.poles, dz, m)
    best = (lower, upper)
    n_out = n * 2 ** max(0, int(np.ceil(np.log2(MIN_PAIRED_POLES / n))))
    while True:
        full = False  # a warp, unblended, fitted within the tolerance
        for w in _WIDTHS:
            smooth = _smoothed(delta, w * m / n)
            for lam in _BLENDS:
                d0, d1 = split_shift(lam * smooth, n)
                p0, e0 = reparametrised(lower, d0, n_out)
                p1, e1 = reparametrised(upper, d1, n_out)
                e0 += 0.0 if lower.source is not None else lower.refit_error
                e1 += 0.0 if upper.source is not None else upper.refit_error
                if e0 > tolerance or e1 > tolerance:
                    continue
                if simple is not None and not simple(p0, p1):
                    continue
                full |= lam == 1.0
                b = float(ruling_bow(p0, p1, dz).max())
                if b < 0.97 * out.bow_after:
                    best = (replace(lower, poles=p0, refit_error=e0, source=None),
                            replace(upper, poles=p1, refit_error=e1, source=None))
                    out = Pairing(twist, float(ruling_twist(p0, p1, dz).max()), bow, b, max(e0, e1), w, lam)
                break  # a weaker blend of this width only bows more
        if full or 2 * n_out > MAX_PAIRED_POLES:
            return best[0], best[1], out
        n_out *= 2  # the warp needs more poles than that
