"""Sections: contours made compatible for lofting (numpy only).

A :class:`Section` is one closed contour at one height, refitted into the
shared B-spline space every section of a part uses: a uniform periodic cubic
with ``n`` poles, parametrised by arc length from its seam. Two sections of
that space loft without any re-approximation: a ruled side is two rows of
poles, a smooth side a B-spline in z through rows of poles.

Compatibility, as the loft needs it:

* **direction**: outer sections run counter-clockwise seen from +z, holes
  clockwise (reversed here if a contour came in the other way);
* **seam and parametrisation**: equal parameters sit at equal fractions of
  arc length, and :func:`align` rolls the upper poles (an exact re-indexing:
  the curve does not change) so that the seams line up with the lower section;
* :func:`check_pair` refuses a pair whose alignment is not the best one
  (a twisted loft) or whose directions differ (a mismatched one).

A slanted side then re-pairs its two sections for low twist
(:mod:`.pairing`): both are refitted from their contours with parameters
that join points of nearly parallel tangents (:attr:`Section.source` keeps
the contour and where the section's parameter sits on it).

Corners: the uniform space rounds a contour's corners (a knot of multiplicity 3,
:mod:`thicklayer.core.corners`), so the sides are not built in it where the
contours have them. A vertical side is the extrusion of the contour's own spline
(:func:`cornered_source`); sections whose corners pair up from height to height
(same count, matched in running order by nearest position) are fitted into one
cornered space of their own (:func:`cornered_rows`): a shared clamped knot vector
with a knot of multiplicity 3 at each corner, each contour parametrised by arc
length piecewise between its corners, so that matched corners sit at the same
parameter and a ruled or lofted side runs a sharp edge from corner to corner.
Sections still serve the planning (regions, matching, seams, twist checks) in the
uniform space, and sides whose corners do not pair are built there.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.interpolate import BSpline
from scipy.sparse import csr_matrix
from scipy.sparse.linalg import splu

from ..core import cubic
from ..core.geometry import signed_area
from ..core.types import Contour
from ..errors import LoftError

DEGREE = 3


def periodic_design(u: np.ndarray, n: int) -> csr_matrix:
    """Sparse basis matrix (len(u), n) of the uniform periodic cubic, domain [0, n)."""
    knots = np.arange(-DEGREE, n + DEGREE + 1, dtype=float)
    m = BSpline.design_matrix(np.mod(u, n), knots, DEGREE).tocoo()
    return csr_matrix((m.data, (m.row, m.col % n)), shape=(len(u), n))


def evaluate(poles: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Points (len(u), d) of the uniform periodic cubic with ``poles`` (n, d) at ``u`` (taken mod n)."""
    return cubic.evaluate(cubic.span_coefficients(poles), u)


def sample(poles: np.ndarray, per_pole: int = 4) -> np.ndarray:
    """Points evenly spaced in parameter, ``per_pole`` per knot span (no repeated end)."""
    n = len(poles)
    return evaluate(poles, np.arange(n * per_pole) / per_pole)


def curve_area(poles: np.ndarray) -> float:
    """Exact signed area (mm^2) enclosed by the uniform periodic cubic with ``poles`` (n, 2)
    (:func:`thicklayer.core.cubic.signed_area`, Green's theorem span by span)."""
    return cubic.signed_area(cubic.span_coefficients(poles))


def _arc_samples(contour: Contour, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense points of a contour and their normalised arc length in [0, 1)."""
    a, b = contour.domain
    p = contour.evaluate(np.linspace(a, b, count, endpoint=False))
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return p, s[:-1] / s[-1]


def refit(contour: Contour, n: int, samples: int | None = None) -> tuple[np.ndarray, float]:
    """Least-squares fit of ``contour`` in the uniform periodic cubic space with ``n`` poles.

    Parameters are arc-length fractions times ``n`` from the contour's own
    start. Returns the poles (n, 2) and the largest distance (mm) between a
    dense sampling of the contour and the fit at the same parameters (an upper
    bound of the geometric change).
    """
    count = samples or max(8 * n, 2000)
    p, s = _arc_samples(contour, count)
    a = periodic_design(s * n, n)
    poles = splu((a.T @ a).tocsc()).solve(np.asarray(a.T @ p))
    err = float(np.linalg.norm(a @ poles - p, axis=1).max())
    return poles, err


def pole_count(contours: list[Contour], tolerance: float, max_poles: int) -> int:
    """Smallest shared pole count (multiple of 16, doubled as needed) that refits every contour within ``tolerance``."""
    if not contours:
        return 16
    n = 16 * int(np.ceil(1.25 * max(len(c.poles) for c in contours) / 16))
    n = min(max(n, 32), max_poles)
    worst = sorted(contours, key=lambda c: -len(c.poles))[:8]
    while n < max_poles and any(refit(c, n)[1] > tolerance for c in worst):
        n = min(2 * n, max_poles)
    return n


@dataclass
class Section:
    """One contour at one height, in the shared B-spline space.

    Attributes
    ----------
    z : float, mm
    poles : (n, 2) float64, mm
        Uniform periodic cubic, arc-length parametrised; counter-clockwise for
        an outer section, clockwise for a hole.
    hole : bool
    area : float, mm^2
        Enclosed area (positive).
    label : str
        Where it came from, for messages (``"layer 3 contour 1"``).
    refit_error : float, mm
    """

    z: float
    poles: np.ndarray
    hole: bool
    area: float
    label: str = ""
    refit_error: float = 0.0
    #: the contour it was refitted from and where its u sits on it: the contour's arc-length
    #: fraction at u is ``(sign u + shift) / n`` (mod 1); None once the curve is no longer a refit of it
    source: tuple[Contour, int, float] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_contour(cls, contour: Contour, z: float, n: int, label: str = "") -> "Section":
        if not contour.closed:
            raise LoftError(f"{label}: the contour is open, a slab side cannot be built on it",
                            hint="slice with close_gaps=True, or fill the scan's gap")
        poles, err = refit(contour, n)
        area = curve_area(poles)
        source = (contour, 1, 0.0)
        if (area < 0) != bool(contour.hole):
            # reversed poles: C'(u) = sum P[n-1-k] N(u - k) = C(n - 3 - u), the cubic basis being symmetric
            poles = poles[::-1].copy()
            source = (contour, -1, float(n - DEGREE))
        return cls(float(z), poles, bool(contour.hole), abs(area), label, err, source)

    def source_points(self, u: np.ndarray) -> np.ndarray | None:
        """Points (len(u), 2) of the contour this section was refitted from, where the section has
        its parameters ``u`` (by the refit's arc-length parametrisation); None without one."""
        if self.source is None:
            return None
        contour, sign, shift = self.source
        n = len(self.poles)
        frac = np.mod((sign * np.asarray(u, float) + shift) / n, 1.0)
        count = max(8 * n, 2000)
        a, b = contour.domain
        t = np.linspace(a, b, count, endpoint=False)
        _, s = _arc_samples(contour, count)
        return contour.evaluate(np.interp(frac, np.r_[s, 1.0], np.r_[t, b]))

    def polygon(self, per_pole: int = 4) -> np.ndarray:
        return sample(self.poles, per_pole)

    def rolled(self, k: int) -> "Section":
        """The same curve with its seam moved ``k`` poles on (exact)."""
        src = self.source
        if src is not None:
            src = (src[0], src[1], src[2] + src[1] * int(k))
        return replace(self, poles=np.roll(self.poles, -int(k), axis=0), source=src)

    def scaled(self, factor: float, z: float) -> "Section":
        """The section shrunk about its pole centroid to ``factor``, moved to height ``z``."""
        c = self.poles.mean(axis=0)
        return replace(self, z=float(z), poles=c + factor * (self.poles - c),
                       area=self.area * factor * factor, label=self.label + " (shrunk)", source=None)

    def at(self, z: float) -> "Section":
        return replace(self, z=float(z))


def best_roll(lower: np.ndarray, upper: np.ndarray) -> tuple[int, np.ndarray]:
    """Cyclic shift k of ``upper`` poles best matching ``lower`` (centroids removed), and the cost of every k."""
    a = lower - lower.mean(axis=0)
    b = upper - upper.mean(axis=0)
    za = a[:, 0] + 1j * a[:, 1]
    zb = b[:, 0] + 1j * b[:, 1]
    corr = np.real(np.fft.ifft(np.conj(np.fft.fft(za)) * np.fft.fft(zb)))
    cost = (np.abs(za) ** 2).sum() + (np.abs(zb) ** 2).sum() - 2 * corr
    return int(np.argmin(cost)), cost


def align(lower: Section, upper: Section) -> Section:
    """``upper`` with its seam lined up with ``lower`` (an exact roll of its poles)."""
    k, _ = best_roll(lower.poles, upper.poles)
    return upper.rolled(k)


def check_pair(lower: Section, upper: Section, tolerance: float, where: str) -> None:
    """Refuse a loft between ``lower`` and ``upper`` that would be twisted or mismatched.

    Raises
    ------
    LoftError
        If the directions differ (one clockwise, one counter-clockwise), the
        pole counts differ, or the best cyclic alignment of the upper poles is
        farther than ``tolerance`` of the period from the one given (and is
        clearly better).
    """
    if len(lower.poles) != len(upper.poles):
        raise LoftError(f"{where}: sections {lower.label!r} and {upper.label!r} are not compatible "
                        f"({len(lower.poles)} vs {len(upper.poles)} poles)",
                        hint="refit both with the same pole count (Section.from_contour)")
    s0 = signed_area(lower.polygon(2))
    s1 = signed_area(upper.polygon(2))
    if (s0 > 0) != (s1 > 0):
        raise LoftError(f"{where}: sections {lower.label!r} and {upper.label!r} run in opposite "
                        "directions; the loft would turn inside out",
                        hint="make outer contours counter-clockwise and holes clockwise")
    n = len(lower.poles)
    k, cost = best_roll(lower.poles, upper.poles)
    shift = min(k, n - k) / n
    if shift > tolerance and cost[0] > 1.05 * cost[k] + 1e-9:
        raise LoftError(f"{where}: sections {lower.label!r} and {upper.label!r} are twisted by "
                        f"{360 * shift:.0f} deg of their period (seams not lined up)",
                        hint="line the seams up (sections.align) before lofting")


# -- sections that keep their corners ----------------------------------------------------------
def cornered_source(sec: Section) -> Contour | None:
    """The contour ``sec`` was refitted from, run the section's way, where it has corners (a closed
    clamped cubic with a knot of multiplicity 3 at each, :mod:`thicklayer.core.corners`); else None."""
    if sec.source is None:
        return None
    c, sign, _ = sec.source
    if not (c.closed and c.degree == DEGREE and not c.periodic):
        return None
    cp = np.asarray(c.control_points, float)
    if len(cp) < 2 * DEGREE or not np.array_equal(cp[0], cp[-1]):
        return None
    return c if sign > 0 else c.reversed()


def _normalised(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``points`` relative to the area centroid of the closed polygon ``poly``, over the square root
    of its area (so that corners of a section and of the same profile scaled compare)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    c = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * a)
    return (points - c) / np.sqrt(abs(a))


def corner_shift(lower: np.ndarray, upper: np.ndarray) -> int | None:
    """Cyclic shift r pairing the corners ``lower`` (k, 2) with ``upper`` (k, 2), corner i with
    corner (i + r) mod k (both in running order, normalised by :func:`_normalised`): the shift of
    least squared distance, taken only if it pairs every corner with its nearest one; else None."""
    k = len(lower)
    if k == 0 or len(upper) != k:
        return None
    cost = [float(((lower - np.roll(upper, -r, axis=0)) ** 2).sum()) for r in range(k)]
    r = int(np.argmin(cost))
    near = np.argmin(np.linalg.norm(lower[:, None] - upper[None], axis=2), axis=1)
    return r if np.array_equal(near, (np.arange(k) + r) % k) else None


def _pieces(contour: Contour, params: np.ndarray, count: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per piece between consecutive corners (contour order, from its seam): dense points without
    the piece's end, their arc-length fractions along the piece, and its length (mm)."""
    a, b = contour.domain
    br = np.r_[params, b]
    out = []
    for t0, t1 in zip(br[:-1], br[1:]):
        m = max(16, int(np.ceil(count * (t1 - t0) / (b - a))))
        p = contour.evaluate(np.linspace(t0, t1, m + 1))
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        out.append((p[:-1], s[:-1] / s[-1], float(s[-1])))
    return out


def cornered_rows(sections: list[Section], tolerance: float, max_spans: int,
                  samples: int = 4000) -> tuple[np.ndarray, list[np.ndarray], float] | None:
    """One cornered space for the contours of ``sections`` (at increasing heights, aligned), where
    their corners pair up; None where they do not.

    Each section's contour must have corners (:func:`cornered_source`), all the same number of
    them, and consecutive sections' corners pair in running order by nearest position
    (:func:`corner_shift`, after their centroids and sizes are taken out). The shared knot vector
    has a knot of multiplicity 3 at each corner, at the fraction of the perimeter the corners sit
    at on average, with uniform spans between; every contour is fitted in it with its corners held
    (:func:`thicklayer.core.corners.fit_cornered`), parametrised by arc length piecewise between
    its corners, so that matched corners land on the same parameter: a ruled or lofted side
    between them runs a sharp edge from corner to corner. The span count is doubled from four
    per corner until every fit is within ``tolerance`` (mm) of its contour or ``max_spans`` is
    reached.

    Returns
    -------
    (knots, rows, error) or None
        The clamped knot vector (m + 4,), each section's poles (m, 2) (the last equal to the
        first, the seam at the matched first corner), and the largest distance (mm) from the
        contours' dense samples to their fits.
    """
    from ..core.corners import fit_cornered
    from ..errors import ContourError

    own = [cornered_source(s) for s in sections]
    if not own or any(c is None for c in own):
        return None
    params = [c.corner_params() for c in own]
    k = len(params[0])
    if any(len(p) != k for p in params):
        return None
    pts = [c.evaluate(p) for c, p in zip(own, params)]
    norm = [_normalised(q, s.polygon(4)) for q, s in zip(pts, sections)]
    start = [0]
    for j in range(1, len(own)):
        r = corner_shift(norm[j - 1], norm[j])
        if r is None:
            return None
        start.append((start[-1] + r) % k)
    pieces = [_pieces(c, p, samples) for c, p in zip(own, params)]
    lengths = np.array([np.roll([q[2] for q in pc], -s0) for pc, s0 in zip(pieces, start)])
    frac = lengths / lengths.sum(axis=1, keepdims=True)
    breaks = np.r_[0.0, np.cumsum(frac.mean(axis=0))]
    breaks[-1] = 1.0
    data = []
    for pc, s0 in zip(pieces, start):
        order = np.roll(np.arange(k), -s0)
        data.append((np.vstack([pc[i][0] for i in order]),
                     np.concatenate([breaks[j] + (breaks[j + 1] - breaks[j]) * pc[i][1]
                                     for j, i in enumerate(order)])))
    spans = 4 * k
    while True:
        try:
            fits = [fit_cornered(p, u, breaks[:-1], n_poles=spans, smooth=1e-6, iterations=1,
                                 corner_points=np.roll(q, -s0, axis=0))
                    for (p, u), q, s0 in zip(data, pts, start)]
        except ContourError:
            return None
        err = max(float(f.residuals.max()) for f in fits)
        if err <= tolerance or spans >= max_spans:
            break
        spans = min(2 * spans, max_spans)
    knots = np.asarray(fits[0].knots, float)
    if any(not np.array_equal(np.asarray(f.knots, float), knots) for f in fits):
        return None
    return knots, [np.asarray(f.control_points, float) for f in fits], err
