"""4-axis hot-wire G-code for slabs with ruled (slanted or vertical) sides, and its read-back check.

numpy/scipy only.

The machine
-----------
Two towers carry the wire: the left one moves X (horizontal, across the
wire) and Y (up), the right one U and V the same way; X/Y and U/V are
measured in the two *tower planes*, ``span`` mm apart. ``W`` is the distance
along the wire from the left tower plane. (X, Y, W) is taken right-handed, as
on a machine seen from the front with X running away from you; if yours runs
X towards you, set ``mirror_x`` (else every slab comes out mirrored).

Placement
---------
The slab stands with its thickness along the wire: its top face (``z1``)
towards the left tower, ``block_offset`` mm from it (default: the block
centred on the wire), its bottom face ``h`` mm further. The foam block is the
slab's outline box (both faces) grown by ``margin`` on every side; it stands
with its near edge at ``X = block_x`` and its bottom at ``Y = block_y``. In
slab (build-frame) coordinates, with ``(xmin, ymin, xmax, ymax)`` the
outline box and ``m`` the margin::

    X = block_x + (xmax + m - x)        (mirror_x: X = block_x + (x - xmin + m))
    Y = block_y + (y - ymin + m)
    W = block_offset + (z1 - z)

a half turn about the vertical, so the cut slab is the slab, not its mirror
image. ``block_x`` and ``block_y`` are chosen (when not given) as the
smallest values keeping every tower coordinate at 0 or more; the program
refuses coordinates beyond ``travel_x`` / ``travel_y``.

The cut
-------
A ruled side is ``S(u, t) = (1 - t) C0(u) + t C1(u)``: the bottom and top
face curves at *equal parameter u*, which is how the builder pairs them
(both are sections of the shared uniform B-spline space with their seams
aligned, :mod:`thicklayer.planning.sections`, reparametrised per slab so that
the rulings twist as little as they can, :mod:`thicklayer.planning.pairing`;
a polygon's corners are its integer u). The wire follows those rulings, the
builder's, ruling by ruling: at each sample u the wire's
line is the ruling at u moved ``kerf / 2`` along the side's normal, away from
the material (the 3-D offset at both faces), extended to the two tower
planes: the left tower gets the top end, the right tower the bottom end.
Where the side twists (its normal turns along a ruling) the side moved by
the kerf is not ruled, and each wire line is then moved a little, crossing
the rulings slantwise, until it keeps ``kerf / 2`` from the side at nine
heights through the block (:func:`_held_lines`). Samples include every
knot (corners and anchors) and are added until the wire's crossing of each
face, linearly interpolated between samples as the machine moves, stays
within ``tolerance`` of the ideal one.

Sharp corners: a side whose contours keep their corners (face curves on their
own knots, a knot of multiplicity 3 at each corner, :mod:`.curves`) has a
corner ruling from the bottom face's corner to the paired top one (the same
u), and the wire passes both ends of it on one G-code line, so it does not
twist there. With a kerf the side's normal jumps at the corner: round a
convex corner the wire runs along the offset of the face before it to the
miter (the line ``kerf / 2`` from both faces' planes) and on along the offset
of the face after it, so both faces are cut up to the sharp edge; in a
concave corner it stops where the two faces' offsets cross, the samples
whose offset lies past that crossing left out (:func:`_cornered_lines`).
The read-back check measures a point beyond a convex corner from the nearer
of the two faces' planes (the miter keeps to those), not from the edge.

Each loop starts with a lead-in from outside the block (holes: from a start
hole drilled through the block, the wire threaded through it during a pause)
to the loop's start, and leaves along the same line. Feed is set at the foam:
every cutting move takes ``distance / feed``, the distance being the longer of
the wire's paths on the two block faces (inverse-time ``G93`` words, or with
``feed_mode="xy"``, ``G94`` feeds for the left tower's XY path that take the
same time). All moves are ``G1`` (the wire never sweeps through foam at an
uncontrolled speed); travels go over the block at ``travel_feed``.

``travel_feed`` is also the fastest a tower moves at all: where the wire's
line is extended far past the block (a long span, a slanted side), a tower
can have to run several times as fast as the wire at the foam (above all in
a lead-in, where the wire turns from upright to the side's slant), and such a
move is slowed until neither tower (X/Y, U/V) exceeds ``travel_feed``. So no
move of the program takes a tower faster than ``travel_feed`` or the wire
through the foam faster than ``feed``; the header says both, and how many
moves were slowed.

The program assumes the wire starts at X0 Y0 U0 V0, clear of the block, and
ends there.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from ..errors import InputError, ThickLayerError
from .faces import SlabFaces, WirePiece
from .measure import RuledSide, inside, polyline_distance

FeedMode = Literal["inverse-time", "xy"]


class HotWireError(ThickLayerError, ValueError):
    """A slab cannot be cut by the hot wire as asked (shape, machine size or placement).

    ``kind`` names the reason's kind, the same for every slab it stops (``span``, ``travel_x``,
    ``travel_y``, ``below_0``, ``shape``, ``lead``, ...): what :func:`refusal_summary` groups by.
    """

    def __init__(self, message: str, hint: str | None = None, kind: str = "other"):
        super().__init__(message, hint=hint)
        self.kind = kind


@dataclass(frozen=True)
class Machine:
    """A 4-axis hot-wire cutter and how to cut with it (mm, mm/min, s).

    Attributes
    ----------
    span : float, mm
        Distance between the tower planes, where X/Y and U/V are measured.
    travel_x, travel_y : float, mm
        Axis travel of each tower (from 0).
    block_offset : float or None, mm
        From the left tower plane to the block's top face; None centres the block.
    block_x, block_y : float or None, mm
        Where the block's near edge (lowest X) and bottom stand; None: as low as fits.
    margin : float, mm
        Foam around the slab's outline box on each side.
    kerf : float, mm
        Width of the wire's cut; the path is offset half of it away from the material.
    feed : float, mm/min
        Wire speed through the foam (on the faster of the two block faces).
    travel_feed : float, mm/min
        Speed of moves outside the foam (of the faster tower).
    lead_in : float, mm
        Straight run outside the block before the wire enters (and after it leaves).
    tolerance : float, mm
        Largest distance between the machine's interpolated path and the ideal
        one on either block face.
    feed_mode : "inverse-time" or "xy"
        ``G93`` with F = 1 / minutes per move, or ``G94`` with F for the left tower's XY path.
    preheat : float, s
        Dwell after the wire is switched on.
    power : float or None
        S word of the M3 that switches the wire on (None: plain M3).
    mirror_x : bool
        The machine's (X, Y, left-to-right wire) frame is left-handed.
    decimals : int
        Digits after the point in coordinates.
    """

    span: float = 1000.0
    travel_x: float = 1000.0
    travel_y: float = 500.0
    block_offset: float | None = None
    block_x: float | None = None
    block_y: float | None = None
    margin: float = 5.0
    kerf: float = 1.0
    feed: float = 300.0
    travel_feed: float = 1000.0
    lead_in: float = 5.0
    tolerance: float = 0.01
    feed_mode: FeedMode = "inverse-time"
    preheat: float = 2.0
    power: float | None = None
    mirror_x: bool = False
    decimals: int = 4

    def __post_init__(self):
        refused = machine_refusal(vars(self))
        if refused:
            raise InputError(*refused)
        for f in MACHINE_RANGES:  # plain numbers: numpy ones broke 10 ** -decimals and the JSON summary
            if getattr(self, f) is not None:
                object.__setattr__(self, f, float(getattr(self, f)))
        object.__setattr__(self, "decimals", int(self.decimals))

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


#: The range of each numeric :class:`Machine` field, ``field: (low, low allowed, None allowed)``, in the order
#: they are checked; a low of -inf means any finite number (a position, mm). None is the automatic placement
#: or a plain M3. Shared by ``Machine`` and the ``gcode`` command (which names the fields as its options).
MACHINE_RANGES: dict[str, tuple[float, bool, bool]] = {
    "block_offset": (-math.inf, False, True),
    "block_x": (-math.inf, False, True),
    "block_y": (-math.inf, False, True),
    "power": (0.0, True, True),
    "span": (0.0, False, False),
    "travel_x": (0.0, False, False),
    "travel_y": (0.0, False, False),
    "feed": (0.0, False, False),
    "travel_feed": (0.0, False, False),
    "tolerance": (0.0, False, False),
    "margin": (0.0, True, False),
    "kerf": (0.0, True, False),
    "lead_in": (0.0, True, False),
    "preheat": (0.0, True, False),
}


def machine_refusal(settings: Mapping[str, object], name: Callable[[str], str] = str, label: str = "hot wire: "
                    ) -> tuple[str, str | None] | None:
    """(message, hint) for the first of ``settings`` (Machine fields) a hot wire cannot use, else None.

    The message starts with ``label`` and calls a field ``name(field)``: ``hot wire: block_x`` from Python
    (the defaults), ``--block-x`` on the command line. Fields not in ``settings`` are not checked.
    """
    for f, (low, low_ok, none_ok) in MACHINE_RANGES.items():
        if f not in settings or (none_ok and settings[f] is None):
            continue
        v = settings[f]
        if isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and (
                v >= low if low_ok else v > low):
            continue
        if low == -math.inf:
            return f"{label}{name(f)} must be a number of mm, got {v!r}", f"leave {name(f)} out for the default"
        return f"{label}{name(f)} must be {'0 or more' if low_ok else 'a positive number'}, got {v!r}", None
    mode = settings.get("feed_mode", "inverse-time")
    if mode not in ("inverse-time", "xy"):
        return f"{label}{name('feed_mode')} must be 'inverse-time' or 'xy', got {mode!r}", None
    if settings.get("tolerance", 0.0) > 0.04:
        return (f"{label}{name('tolerance')} {settings['tolerance']:g} mm is coarser than the 0.05 mm the cut must "
                "keep to", "use 0.01 mm")
    d = settings.get("decimals", 4)
    if not (isinstance(d, numbers.Integral) and not isinstance(d, bool) and 2 <= d <= 6):
        return f"{label}{name('decimals')} must be a whole number from 2 to 6, got {d!r}", None
    return None


@dataclass(frozen=True)
class Placement:
    """Where one slab's block stands on the machine (see the module docstring), mm."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float
    margin: float
    block_x: float
    block_y: float
    block_offset: float
    z1: float
    h: float
    span: float
    mirror_x: bool
    lead_in: float = 5.0

    def to_machine(self, xy: np.ndarray) -> np.ndarray:
        """Slab x, y (m, 2) -> machine X, Y (m, 2) (the same in both tower planes)."""
        xy = np.asarray(xy, float)
        if self.mirror_x:
            x = self.block_x + (xy[:, 0] - self.xmin + self.margin)
        else:
            x = self.block_x + (self.xmax + self.margin - xy[:, 0])
        return np.c_[x, self.block_y + (xy[:, 1] - self.ymin + self.margin)]

    def to_slab(self, XY: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_machine`."""
        XY = np.asarray(XY, float)
        if self.mirror_x:
            x = XY[:, 0] - self.block_x + self.xmin - self.margin
        else:
            x = self.xmax + self.margin + self.block_x - XY[:, 0]
        return np.c_[x, XY[:, 1] - self.block_y + self.ymin - self.margin]

    @property
    def z_left(self) -> float:
        """Slab z of the left tower plane."""
        return self.z1 + self.block_offset

    @property
    def z_right(self) -> float:
        return self.z1 + self.block_offset - self.span

    @property
    def near(self) -> float:
        """+1 if the block's near edge (low X) is at high slab x, else -1."""
        return -1.0 if self.mirror_x else 1.0

    def header(self) -> str:
        sx = f"{self.block_x:.6g} + (x - {self.xmin - self.margin:.6g})" if self.mirror_x else \
            f"{self.block_x:.6g} + ({self.xmax + self.margin:.6g} - x)"
        return (f"placement: X = {sx}, Y = {self.block_y:.6g} + (y - {self.ymin - self.margin:.6g}), "
                f"W = {self.block_offset:.6g} + ({self.z1:.6g} - z)")


@dataclass
class Line:
    """A wire position: its crossings of the bottom (z0) and top (z1) face planes, slab x, y."""

    bottom: np.ndarray
    top: np.ndarray


@dataclass
class Loop:
    """One closed cut: wire positions around a side (first = last) and its lead path."""

    side: RuledSide
    u: np.ndarray
    lines: list[Line]
    lead: list[Line]  # from the start point (outside, or in a start hole) to lines[0]
    hole: bool
    label: str
    held_mm: float | None = None  # largest |distance - r| of its wire lines from the side (_held_lines)


@dataclass
class Program:
    """The G-code of one slab and what it was made from."""

    faces: SlabFaces
    machine: Machine
    placement: Placement
    loops: list[Loop]
    text: str
    notes: list[str] = field(default_factory=list)

    def deviation(self, text: str | None = None) -> dict:
        """Read the program (or ``text``, e.g. the file as written) back and measure its cut (mm).

        Returns the largest ``|distance - kerf / 2|`` of the wire from the ruled
        side it cuts (``max_mm``), over every cutting move (4 steps per move, 5
        heights through the block), the points measured, and whether the wire
        stayed on the air side of every side (``outside``).
        """
        return measure_program(self.text if text is None else text, [lp.side for lp in self.loops],
                               self.placement, self.machine.kerf / 2)

    def twist_deg(self) -> float:
        """Largest turn of a side's normal along a ruling over the cut sides (see RuledSide.twist_deg)."""
        return max(lp.side.twist_deg() for lp in self.loops)

    def block_size(self) -> list[float]:
        """Foam block width, height and thickness (mm)."""
        pl = self.placement
        return [pl.xmax - pl.xmin + 2 * pl.margin, pl.ymax - pl.ymin + 2 * pl.margin, pl.h]


# -- sampling the sides --------------------------------------------------------------
#: Fractions of the thickness where the wire's line is fitted to the offset side.
_FIT_T = np.linspace(0.0, 1.0, 5)


def _offset_lines(side: RuledSide, u: np.ndarray, r: float, how: str = "normal") -> tuple[np.ndarray, np.ndarray]:
    """Face-plane crossings (len(u), 2) at z0 and z1 of the wire's line for the rulings at ``u``.

    ``how``: ``"normal"`` the side's normal at u (at a corner, of the face after it), ``"before"``
    the normal of the face before u (a corner's incoming face), ``"miter"`` the miter of the two
    (:func:`_miter`: the point ``r`` from both faces' planes).

    The line is fitted (least squares in x, y against z) to the ruling's points
    moved ``r`` along the side's normal, away from the material, at five
    heights through the block. On a developable side the normal is constant
    along a ruling and the fit is exact; where the side twists, the offset
    points bow away from any line and the fit splits that bow evenly between
    the middle and the faces (half of what a line through the face offsets
    would leave).
    """
    u = np.asarray(u, float)
    if r <= 0:
        return side.bottom.points(u), side.top.points(u)
    t = _FIT_T
    uu, tt = np.repeat(u, len(t)), np.tile(t, len(u))
    if side.bottom.degree == 1 or how == "miter":
        nrm = _miter(side, uu, tt)
    else:
        nrm = side.normal(uu - (_EPS if how == "before" else 0.0), tt)
    q = (side.point(uu, tt) + r * nrm).reshape(len(u), len(t), 3)
    z = q[:, :, 2]
    zc = z - z.mean(axis=1, keepdims=True)
    slope = np.einsum("ij,ijk->ik", zc, q[:, :, :2]) / np.einsum("ij,ij->i", zc, zc)[:, None]
    mean = q[:, :, :2].mean(axis=1)
    zm = z.mean(axis=1)[:, None]
    return mean + slope * (side.z0 - zm), mean + slope * (side.z1 - zm)


#: Fractions of the thickness where a wire line is held ``r`` from the side (:func:`_held_lines`).
_HOLD_T = np.linspace(0.0, 1.0, 9)


def _held_lines(side: RuledSide, b: np.ndarray, t: np.ndarray, r: float,
                iterations: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
    """Wire lines (face crossings ``b``, ``t`` (k, 2)) moved until they keep ``r`` from the side, and
    the largest ``|distance - r|`` (mm) left at the nine heights.

    Where the side twists, the side moved by ``r`` is not ruled, and the line
    fitted to one ruling's offset points bows away from it; but near that
    ruling a line crossing the rulings a little slantwise keeps much closer
    to ``r`` (the offset surface curves least along it). Damped Gauss-Newton
    steps on ``distance - r`` at nine heights through the block (the
    distance's gradient is the side's unit normal at the foot): the damping
    keeps each line where it was along the side, where the distance does not
    change. Lines it does not bring closer are left as they were.
    """
    f = _HOLD_T
    z = side.z0 + f * (side.z1 - side.z0)
    x = np.c_[b, t].astype(float)

    feet = None

    def residual(x):
        nonlocal feet
        q = (1 - f)[None, :, None] * x[:, None, :2] + f[None, :, None] * x[:, None, 2:]
        q3 = np.c_[q.reshape(-1, 2), np.tile(z, len(x))]
        if feet is None:  # the nearest foot once; then Newton steps from the last feet (the lines move little)
            uu, tt, _ = side.project(q3)
        else:
            uu, tt = side._newton(q3, feet[0].copy(), feet[1].copy(), 6, 0.5)
        feet = (uu, tt)
        foot = side.point(uu, tt)
        n3 = side.normal(uu, tt)
        d = np.einsum("ij,ij->i", q3 - foot, n3)
        return d.reshape(len(x), len(f)) - r, n3[:, :2].reshape(len(x), len(f), 2)

    e, nrm = residual(x)
    best, score = x.copy(), np.abs(e).max(axis=1)
    for _ in range(iterations):
        jac = np.concatenate([(1 - f)[None, :, None] * nrm, f[None, :, None] * nrm], axis=2)  # (k, 9, 4)
        a = np.einsum("kji,kjl->kil", jac, jac) + 1e-3 * np.eye(4)[None]
        g = np.einsum("kji,kj->ki", jac, e)
        x = x - np.linalg.solve(a, g[:, :, None])[:, :, 0]
        e, nrm = residual(x)
        worst = np.abs(e).max(axis=1)
        better = worst < score
        best[better], score[better] = x[better], worst[better]
    return best[:, :2], best[:, 2:], float(score.max())


#: Parameter step (in knot spans) to the face before a corner: its normal there, to ~1e-9.
_EPS = 1e-9


def _miter(side: RuledSide, u: np.ndarray, t) -> np.ndarray:
    """At a corner the offset that keeps both faces' offsets exact: ``(a + b) / (1 + a . b)`` for the
    unit normals ``a``, ``b`` of the faces before and after it, the point ``r`` from both faces'
    planes (beyond a convex corner, a miter; in a concave one, where the two offsets cross)."""
    eps = 1e-7 if side.bottom.degree == 1 else _EPS
    a = side.normal(u - eps, t)
    b = side.normal(u + (eps if side.bottom.degree == 1 else 0.0), t)
    m = a + b
    return m / np.maximum(1.0 + np.einsum("ij,ij->i", a, b), 1e-3)[:, None]


def sample_side(side: RuledSide, r: float, tolerance: float, max_depth: int = 24) -> np.ndarray:
    """Parameters u (closed: last = first + n) at which the wire's path keeps to ``tolerance``.

    Starts from 16 intervals (a polygon: its corners, where the rulings between
    straight edges interpolate exactly; a side with corners: also every corner,
    :func:`side_corners`); an interval is halved while, at 7
    interior probes per knot span it covers, the face crossings the machine
    interpolates linearly between its ends are farther than ``tolerance`` from
    the ideal crossings at the same fraction (an interval ending on a corner:
    the offset of the face before it there).
    """
    n = side.n
    if side.bottom.degree == 1:
        return np.arange(n + 1, dtype=float)
    corners = side_corners(side)
    u = np.unique(np.r_[np.linspace(0.0, float(n), min(n, 16) + 1), corners, corners + n])
    u = u[u <= n]
    for _ in range(max_depth):
        a, b = u[:-1], u[1:]
        m = 7 * np.maximum(1, np.ceil(b - a - 1e-9)).astype(int)
        k = np.repeat(np.arange(len(a)), m)
        start = np.r_[0, np.cumsum(m)[:-1]]
        s = (np.arange(len(k)) - start[k] + 1) / (m[k] + 1)
        lo0, lo1 = _offset_lines(side, a, r)
        # an interval ending on a corner ends on the offset of the face before it
        at = on_corner(b, n, corners)
        hi0, hi1 = _offset_lines(side, b, r)
        if at.any():
            hi0[at], hi1[at] = _offset_lines(side, b[at], r, "before")
        q0, q1 = _offset_lines(side, a[k] + s * (b - a)[k], r)
        m0 = lo0[k] + s[:, None] * (hi0[k] - lo0[k])
        m1 = lo1[k] + s[:, None] * (hi1[k] - lo1[k])
        err = np.maximum(np.linalg.norm(m0 - q0, axis=1), np.linalg.norm(m1 - q1, axis=1))
        bad = np.zeros(len(a), bool)
        np.logical_or.at(bad, k, err > tolerance)
        if not bad.any():
            break
        u = np.sort(np.r_[u, 0.5 * (a[bad] + b[bad])])
    return u


def side_corners(side: RuledSide) -> np.ndarray:
    """Parameters u of a ruled side's corners (knots of multiplicity 3 of its face curves, shared by
    both: a corner ruling joins the bottom face's corner to the paired top one); none for a
    uniform cubic side. A polygon side's are its vertices."""
    return side.bottom.corners()


def on_corner(u: np.ndarray, n: int, corners: np.ndarray) -> np.ndarray:
    """Which parameters ``u`` (any lap) are on one of ``corners`` (to 1e-9 of a knot span)."""
    if not len(corners):
        return np.zeros(len(u), bool)
    d = np.abs(np.mod(np.asarray(u, float)[:, None] - corners[None, :] + 0.5 * n, n) - 0.5 * n)
    return d.min(axis=1) <= 1e-9


def corner_convex(side: RuledSide, u: float) -> bool:
    """Is the side's corner at ``u`` convex (the material's angle there below 180 degrees)?

    The material lies left of the running direction (outers counter-clockwise, holes clockwise),
    so a convex corner turns left: the cross product of the incoming and outgoing directions,
    summed over both faces, is positive."""
    turn = 0.0
    for c in (side.bottom, side.top):
        a = c.points(np.array([u - _EPS]), 1)[0]
        b = c.points(np.array([u]), 1)[0]
        turn += float(a[0] * b[1] - a[1] * b[0]) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-300)
    return turn > 0


def _plane_gap(side: RuledSide, uc: float, before: bool, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Least distance (k,) over five heights of wire lines (face crossings ``b``, ``t``) to the plane of
    the face before (``before``) or after the corner at ``uc``, positive on the air side."""
    f = _FIT_T
    z = side.z0 + f * (side.z1 - side.z0)
    q = (1 - f)[None, :, None] * b[:, None, :] + f[None, :, None] * t[:, None, :]
    q3 = np.concatenate([q, np.broadcast_to(z[None, :, None], q.shape[:2] + (1,))], axis=2)
    e = side.point(np.full(len(f), uc), f)
    nrm = side.normal(np.full(len(f), uc - (_EPS if before else 0.0)), f)
    return np.einsum("kjd,jd->kj", q3 - e[None], nrm).min(axis=1)


def _swallowed(side: RuledSide, u: np.ndarray, r: float, b: np.ndarray | None = None,
               t: np.ndarray | None = None) -> np.ndarray:
    """Which samples ``u`` (ascending) lie next to a concave corner with their offset (face crossings
    ``b``, ``t``; computed if not given) past the crossing of the two faces' offsets: closer than
    ``r`` to the other face's plane, where the wire would cut into that face."""
    n = side.n
    at = on_corner(u, n, side_corners(side))
    drop = np.zeros(len(u), bool)
    if r <= 0 or not at.any():
        return drop
    if b is None or t is None:
        b, t = _offset_lines(side, u, r)
    for j in np.flatnonzero(at):
        if corner_convex(side, float(u[j])):
            continue
        for step, before in ((-1, False), (1, True)):
            i = j + step
            while 0 <= i < len(u) and not at[i] and \
                    _plane_gap(side, float(u[j]), before, b[i:i + 1], t[i:i + 1])[0] < r * (1 - 1e-6):
                drop[i] = True
                i += step
    return drop


def _cornered_lines(side: RuledSide, u: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wire lines (face crossings at z0, z1) for the samples ``u`` (ascending, one lap) of a side with
    corners, and which of them are corner lines (a line set by a corner, not by its own ruling).

    At a corner ``uc`` the side's normal jumps from the face before to the face after:

    * convex: three lines, the offset of the face before (its end at the corner), the miter (the
      point ``r`` from both faces' planes) and the offset of the face after; the wire runs along
      each face's offset to the miter and on, so the corner is cut sharp, both faces up to it;
    * concave: one line where the two faces' offsets cross (the miter formula again); the samples
      on either side whose offset would pass that crossing (closer than ``r`` to the other face's
      plane: the wire would cut into it) are left out;
    * no kerf (``r`` 0): the corner ruling itself.
    """
    n = side.n
    corners = side_corners(side)
    b, t = _offset_lines(side, u, r)
    at = on_corner(u, n, corners)
    if r <= 0 or not at.any():
        return b, t, at
    drop = _swallowed(side, u, r, b, t)
    rows: list[tuple[int, np.ndarray, np.ndarray, bool]] = []  # (sample index, bottom, top, corner line)
    for j in range(len(u)):
        if not at[j]:
            if not drop[j]:
                rows.append((j, b[j], t[j], False))
            continue
        uc = np.array([u[j]])
        for how in ("before", "miter", "normal") if corner_convex(side, float(u[j])) else ("miter",):
            x, y = _offset_lines(side, uc, r, how)
            rows.append((j, x[0], y[0], True))
    return (np.array([row[1] for row in rows]), np.array([row[2] for row in rows]),
            np.array([row[3] for row in rows], bool))


# -- leads ------------------------------------------------------------------------
def _polygons(pieces: list[WirePiece], t: float) -> list[np.ndarray]:
    """Dense polygons of every side of the slab's pieces at fraction t of the thickness."""
    out = []
    for p in pieces:
        for side in [p.outer, *p.holes]:
            per = 1 if side.bottom.degree == 1 else 8
            u = np.arange(side.n * per) / per
            xy = (1 - t) * side.bottom.points(u) + t * side.top.points(u)
            out.append(np.vstack([xy, xy[:1]]))
    return out


def _crosses(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> bool:
    """Does the segment a -> b cross the closed polyline ``poly`` (k + 1, 2)?"""
    p, q = poly[:-1], poly[1:]
    d = b - a
    e = q - p
    den = d[0] * e[:, 1] - d[1] * e[:, 0]
    w = p - a
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
        t = (w[:, 0] * d[1] - w[:, 1] * d[0]) / den
    hit = (np.abs(den) > 1e-15) & (s >= 0) & (s <= 1) & (t >= 0) & (t <= 1)
    return bool(hit.any())


def _lead_ok(start: list[np.ndarray], end: list[np.ndarray], polys: list[list[np.ndarray]], r: float) -> bool:
    """A lead from ``start`` to ``end`` (per level) crosses no side and keeps r from the material but at its end."""
    for a, b, level in zip(start, end, polys):
        L = float(np.hypot(*(b - a)))
        if L < 1e-9:
            continue
        stop = b - (b - a) * min(1.0, (r + 0.05) / L)  # the lead meets its side at its end
        for poly in level:
            if _crosses(a, stop, poly):
                return False
        s = np.linspace(0, 1, max(int(L / 0.2), 8))[:-1]
        pts = a + s[:, None] * (b - a)
        keep = np.linalg.norm(pts - b, axis=1) > 2 * r + 0.05  # near its end the wire meets the side anyway
        if keep.any():
            d = min(float(polyline_distance(pts[keep], poly).min()) for poly in level)
            if d < r * 0.999:
                return False
    return True


def _levels(side: RuledSide, u: float, r: float) -> list[np.ndarray]:
    """The wire's ideal position at u crossing the bottom, mid and top of the block (x, y each)."""
    b, t = _offset_lines(side, np.array([u]), r)
    return [b[0], 0.5 * (b[0] + t[0]), t[0]]


def _outside_lead(side: RuledSide, usamp: np.ndarray, r: float, pl: Placement, polys) -> tuple[float, list] | None:
    """Entry parameter and start point (per level) of a lead from outside the block, or None."""
    u = usamp[:-1]
    b, t = _offset_lines(side, u, r)
    edge_near = pl.xmax + pl.margin + pl.lead_in if pl.near > 0 else pl.xmin - pl.margin - pl.lead_in
    edge_far = pl.xmin - pl.margin - pl.lead_in if pl.near > 0 else pl.xmax + pl.margin + pl.lead_in
    top_y = pl.ymax + pl.margin + pl.lead_in
    for axis, sign, level in ((0, pl.near, edge_near), (1, 1.0, top_y), (0, -pl.near, edge_far)):
        score = sign * (b[:, axis] + t[:, axis])
        for k in np.argsort(-score)[:60]:
            ends = _levels(side, u[k], r)
            starts = []
            for e in ends:
                s = e.copy()
                s[axis] = level
                starts.append(s)
            if _lead_ok(starts, ends, polys, r):
                return float(u[k]), starts
    return None


def _hole_lead(side: RuledSide, usamp: np.ndarray, r: float, polys) -> tuple[float, list] | None:
    """Entry parameter and start-hole point (per level) of a hole's lead, or None."""
    u = usamp[:-1]
    starts = []
    for t in (0.0, 0.5, 1.0):
        xy = (1 - t) * side.bottom.points(u) + t * side.top.points(u)
        poly = np.vstack([xy, xy[:1]])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 41), np.linspace(lo[1], hi[1], 41)), -1).reshape(-1, 2)
        g = g[inside(g, [xy])]
        if not len(g):
            return None
        d = polyline_distance(g, poly)
        starts.append(g[int(np.argmax(d))])
    ends = [_levels(side, x, r) for x in u]
    cost = np.array([max(np.linalg.norm(e[i] - starts[i]) for i in range(3)) for e in ends])
    for k in np.argsort(cost)[:40]:
        if _lead_ok(starts, ends[k], polys, r):
            return float(u[k]), starts
    return None


# -- the program ----------------------------------------------------------------------
class _Writer:
    """Accumulates wire positions and writes G-code lines for them."""

    def __init__(self, machine: Machine, pl: Placement, label: str):
        self.m, self.pl, self.label = machine, pl, label
        self.lines: list[str] = []
        self.pos = np.zeros(4)  # X Y U V, the program starts homed
        self.face_pos: np.ndarray | None = None
        self.bounds = [np.inf, -np.inf, np.inf, -np.inf]  # X min/max, Y min/max over both towers
        self.fmt = f"{{:.{machine.decimals}f}}"
        self.slowed: list[float] = []  # foam speeds (mm/min) of cutting moves slowed for the towers' limit

    def tower(self, line: Line) -> np.ndarray:
        """X Y U V of a wire position (extended from the face crossings to the tower planes)."""
        pl = self.pl
        h = pl.h
        z0 = pl.z1 - h
        b, t = np.asarray(line.bottom, float), np.asarray(line.top, float)
        left = b + (t - b) * (pl.z_left - z0) / h
        right = b + (t - b) * (pl.z_right - z0) / h
        L, R = pl.to_machine(np.vstack([left, right]))
        return np.r_[L, R]

    def move(self, line: Line, cutting: bool) -> None:
        target = np.round(self.tower(line), self.m.decimals) + 0.0  # + 0.0: no negative zero (X-0.0000)
        faces = self.pl.to_machine(np.vstack([line.bottom, line.top])).ravel()
        if np.all(np.abs(target - self.pos) < 0.5 * 10 ** -self.m.decimals):
            self.face_pos = faces
            return
        X, Y, U, V = target
        for c in (X, U):
            self.bounds[0], self.bounds[1] = min(self.bounds[0], c), max(self.bounds[1], c)
        for c in (Y, V):
            self.bounds[2], self.bounds[3] = min(self.bounds[2], c), max(self.bounds[3], c)
        tower = max(np.hypot(*(target[:2] - self.pos[:2])), np.hypot(*(target[2:] - self.pos[2:])))
        minutes = tower / self.m.travel_feed  # no tower ever faster than travel_feed
        if cutting and self.face_pos is not None:
            dist = max(np.hypot(*(faces[:2] - self.face_pos[:2])), np.hypot(*(faces[2:] - self.face_pos[2:])))
            if dist / self.m.feed < minutes * (1 - 1e-9):
                self.slowed.append(dist / minutes)
            minutes = max(minutes, dist / self.m.feed)
        minutes = max(minutes, 1e-9)
        if self.m.feed_mode == "inverse-time":
            f = 1.0 / minutes
        else:  # G94: the controller paces the move by the left tower's XY path (UV if XY stands still)
            xy = np.hypot(*(target[:2] - self.pos[:2]))
            f = (xy if xy > 10 ** -self.m.decimals else np.hypot(*(target[2:] - self.pos[2:]))) / minutes
        w = self.fmt.format
        self.lines.append(f"G1 X{w(X)} Y{w(Y)} U{w(U)} V{w(V)} F{f:.6g}")
        self.pos, self.face_pos = target, faces

    def text(self, s: str) -> None:
        self.lines.append(s)

    def comment(self, s: str) -> None:
        self.lines.append(f"({_clean(s)})")


def _fixed(v: float, digits: int) -> str:
    """``v`` with ``digits`` decimals, never as a negative zero."""
    return f"{round(float(v), digits) + 0.0:.{digits}f}"


def _clean(s: str) -> str:
    return s.replace("(", "[").replace(")", "]")


def _flat(xy: np.ndarray) -> Line:
    """A wire position straight along W (both faces at the same x, y)."""
    return Line(np.asarray(xy, float), np.asarray(xy, float))


def _lead_line(starts: list[np.ndarray]) -> Line:
    return Line(starts[0], starts[2])


def plan_loops(faces: SlabFaces, machine: Machine, pl: Placement) -> list[Loop]:
    """The closed cuts of one slab (holes first, then outers), with their samples and leads."""
    r = machine.kerf / 2
    polys = [_polygons(faces.wire, t) for t in (0.0, 0.5, 1.0)]
    loops: list[Loop] = []
    outers: list[Loop] = []
    for k, piece in enumerate(faces.wire):
        for j, side in enumerate([piece.outer, *piece.holes]):
            hole = j > 0
            us = sample_side(side, r, machine.tolerance)
            what = f"{faces.label}: piece {k}" + (f" hole {j - 1}" if hole else "")
            corners = side_corners(side) if side.bottom.degree == 3 else np.zeros(0)
            # a lead meets the side between corners (a corner's lines are set by its two faces)
            entries = us
            if len(corners):
                bad = on_corner(us, side.n, corners) | _swallowed(side, us, r)
                entries = np.r_[us[:-1][~bad[:-1]], us[-1]]
            found = _hole_lead(side, entries, r, polys) if hole else _outside_lead(side, entries, r, pl, polys)
            if found is None:
                if hole:
                    raise HotWireError(f"{what}: found no straight lead from a start hole to the side",
                                       hint="cut this slab from its sheet with a CNC", kind="lead")
                raise HotWireError(f"{what}: the wire cannot reach it from outside the block without cutting "
                                   "another piece (it sits inside a hole or behind another piece)",
                                   hint="cut this slab from its sheet with a CNC", kind="lead")
            u0, starts = found
            n = side.n
            u = np.unique(np.r_[np.mod(us[:-1] - u0, n), 0.0]) + u0  # start at u0, keep every sample
            u = np.r_[u, u0 + n]
            if len(corners):  # a corner exactly on its knot (its lap's copy of it)
                k = np.rint((u[:, None] - corners[None, :]) / n)
                near = np.abs(u[:, None] - corners[None, :] - k * n) <= 1e-9
                hit = near.any(axis=1)
                j = near.argmax(axis=1)[hit]
                u[hit] = corners[j] + k[hit, j] * n
            if len(corners):  # sharp corners: miters and crossings, each corner on one line
                b, t, fixed = _cornered_lines(side, u, r)
            else:
                b, t = _offset_lines(side, u, r)
                fixed = np.zeros(len(u), bool)
            held = None
            if r > 0 and side.bottom.degree != 1:
                free = ~fixed
                b[free], t[free], held = _held_lines(side, b[free], t[free], r)
            b[-1], t[-1] = b[0], t[0]
            lines = [Line(x, y) for x, y in zip(b, t)]
            loop = Loop(side, u, lines, [_lead_line(starts), lines[0]], hole, what, held)
            (loops if hole else outers).append(loop)
    return loops + outers


def placement(faces: SlabFaces, machine: Machine, block_x: float, block_y: float) -> Placement:
    box = faces.bbox()
    h = faces.thickness
    a = (machine.span - h) / 2 if machine.block_offset is None else float(machine.block_offset)
    if a < 0 or a + h > machine.span:
        raise HotWireError(f"{faces.label}: {_span_why(h, machine)}", hint=_span_hint(machine), kind="span")
    return Placement(float(box[0]), float(box[1]), float(box[2]), float(box[3]), machine.margin, block_x,
                     block_y, a, faces.z1, h, machine.span, machine.mirror_x, machine.lead_in)


def _span_why(h: float, machine: Machine) -> str:
    if machine.block_offset is None:
        return f"the towers are {machine.span:g} mm apart (--span), too close for a {h:g} mm thick block"
    return (f"a {h:g} mm block {machine.block_offset:g} mm from the left tower (--block-offset) does not fit "
            f"between towers {machine.span:g} mm apart (--span)")


def _span_hint(machine: Machine) -> str:
    if machine.block_offset is None:
        return "give a --span wider than the slabs are thick"
    return "leave --block-offset unset to centre the block, or widen --span"


def steepest_bevel(faces: SlabFaces) -> float:
    """The bevel (degrees, signed) farthest from vertical: the one that takes the wire farthest out."""
    lo, hi = faces.bevel_deg or (0.0, 0.0)
    return lo if abs(lo) > abs(hi) else hi


def machine_limits(faces: SlabFaces, machine: Machine) -> list[HotWireError]:
    """What keeps a slab of this size off ``machine`` whatever its shape, before any cut is planned.

    The block must fit between the towers, and the wire's path round the slab (its outline box grown
    by the kerf) within each axis's travel: the tower planes lie beyond both block faces, so a tower
    travels at least as far as the wire does at the faces. Each reason is a :class:`HotWireError`
    whose ``kind`` (``span``, ``travel_x``, ``travel_y``) is the same for every slab it stops.
    """
    out = []
    h = faces.thickness
    a = (machine.span - h) / 2 if machine.block_offset is None else machine.block_offset
    if a < 0 or a + h > machine.span:
        out.append(HotWireError(f"{faces.label}: {_span_why(h, machine)}", hint=_span_hint(machine), kind="span"))
    box = faces.bbox()
    for axis, name in ((0, "x"), (1, "y")):
        need = float(box[2 + axis] - box[axis]) + machine.kerf
        travel = machine.travel_x if axis == 0 else machine.travel_y
        if need > travel + 1e-9:
            what = "wide" if axis == 0 else "tall"
            out.append(HotWireError(
                f"{faces.label}: the wire's path round the slab is {need:.1f} mm {what} (the outline, "
                f"{need - machine.kerf:.1f} mm, and the {machine.kerf:g} mm kerf), more than the "
                f"{travel:g} mm {name.upper()} travel (--travel-{name})",
                hint="a machine with more travel, a thinner --kerf, or cut the slab from its sheet",
                kind=f"travel_{name}"))
    return out


def refusal_summary(refused: list[tuple[int, list[HotWireError]]], slabs: int) -> tuple[str, str | None]:
    """One line saying every distinct reason why slabs cannot be cut, and a hint.

    ``refused``: per slab (index, reasons). Reasons are grouped by kind; a kind that stops every
    one of the ``slabs`` slabs comes first (a machine limit: nothing else matters until it is
    changed), then the others, the most common first, each with the slabs it stops.
    """
    groups: dict[str, list[tuple[int, HotWireError]]] = {}
    for index, reasons in refused:
        for e in reasons:
            key = e.kind if e.kind != "other" else e.message
            groups.setdefault(key, []).append((index, e))
    machine_kinds = ("span", "travel_x", "travel_y", "below_0")

    def order(item):
        key, hits = item
        slabs_hit = {i for i, _ in hits}
        return (len(slabs_hit) < slabs, key not in machine_kinds, -len(slabs_hit), min(slabs_hit))

    parts, hint = [], None
    for key, hits in sorted(groups.items(), key=order):
        _, first = hits[0]
        idx = sorted({i for i, _ in hits})
        scope = ("every slab" if len(idx) == slabs and slabs > 1 else
                 f"slab{'s' if len(idx) > 1 else ''} {', '.join(str(i) for i in idx)}")
        why = first.message.split("): ", 1)[1] if first.message.startswith("slab ") and "): " in first.message \
            else first.message
        parts.append(f"{scope}: {why}")
        hint = hint or first.hint
    return "; ".join(parts), hint


def hotwire_program(faces: SlabFaces, machine: Machine | None = None, holes: list | None = None) -> Program:
    """The G-code that cuts one slab with ruled sides on a 4-axis hot wire.

    ``holes`` (registration holes through the slab, objects with ``x``, ``y``,
    ``diameter``) are listed in the header with their place on the machine, to
    drill along the wire after cutting.

    Raises
    ------
    HotWireError
        The slab is not ruled face to face (capped, split or curved: the
        message says why and to cut it from its sheet), a piece cannot be
        reached by a straight lead, or the towers would leave their travel.
    """
    machine = machine or Machine()
    limits = machine_limits(faces, machine)
    if limits:
        raise limits[0]
    if faces.wire_refusal is not None:
        raise HotWireError(faces.wire_refusal, kind="shape")
    if not faces.wire:
        raise HotWireError(f"{faces.label}: nothing to cut", kind="shape")
    pl = placement(faces, machine, machine.lead_in if machine.block_x is None else machine.block_x,
                   0.0 if machine.block_y is None else machine.block_y)
    loops = plan_loops(faces, machine, pl)
    w = _write(faces, machine, pl, loops, holes)
    # shift into the travel when the block's place was left to us
    dx = -w.bounds[0] if machine.block_x is None and w.bounds[0] < 0 else 0.0
    dy = -w.bounds[2] if machine.block_y is None and w.bounds[2] < 0 else 0.0
    if dx or dy:
        pl = replace(pl, block_x=pl.block_x + dx, block_y=pl.block_y + dy)
        w = _write(faces, machine, pl, loops, holes)
    _check_travel(faces, machine, w)
    return Program(faces, machine, pl, loops, "\n".join(w.lines) + "\n")


def _check_travel(faces: SlabFaces, machine: Machine, w: _Writer) -> None:
    x0, x1, y0, y1 = w.bounds
    hint = ("shorten the wire span (--span), give the block a place (--block-x, --block-y), "
            "or cut the slab from its sheet")
    if x0 < -1e-9 or y0 < -1e-9:
        raise HotWireError(f"{faces.label}: a tower would go to X/U {x0:.1f}, Y/V {y0:.1f} mm, below 0", hint=hint,
                           kind="below_0")
    if x1 > machine.travel_x + 1e-9:
        raise HotWireError(f"{faces.label}: the towers need X/U up to {x1:.1f} mm, the machine has "
                           f"{machine.travel_x:g} mm (a {steepest_bevel(faces):+.0f} deg bevel extended to the "
                           "towers)", hint=hint, kind="travel_x")
    if y1 > machine.travel_y + 1e-9:
        raise HotWireError(f"{faces.label}: the towers need Y/V up to {y1:.1f} mm, the machine has "
                           f"{machine.travel_y:g} mm", hint=hint, kind="travel_y")


def _write(faces: SlabFaces, machine: Machine, pl: Placement, loops: list[Loop], holes=None) -> _Writer:
    w = _Writer(machine, pl, faces.label)
    bw = (pl.xmax - pl.xmin) + 2 * pl.margin
    bh = (pl.ymax - pl.ymin) + 2 * pl.margin
    lo = faces.bevel_deg or (0.0, 0.0)
    w.comment(f"thicklayer hot-wire cut: {faces.label}, thickness {faces.thickness:.6g} mm, "
              + ("" if faces.stock is None else f"from the {faces.stock:.6g} mm stock, ")
              + f"bevel {lo[0]:+.1f} to {lo[1]:+.1f} deg")
    w.comment(f"machine: towers {machine.span:g} mm apart; left tower X/Y traces the top face z {faces.z1:g}, "
              f"right tower U/V the bottom face z {faces.z0:g}")
    w.comment(f"block: foam {bw:.1f} x {bh:.1f} x {faces.thickness:.6g} mm (outline + {pl.margin:g} mm), near edge at "
              f"X {_fixed(pl.block_x, 3)}, bottom at Y {_fixed(pl.block_y, 3)}, top face {pl.block_offset:.3f} mm from the left "
              f"tower, bottom face {pl.block_offset + pl.h:.3f} mm")
    w.comment(pl.header())
    w.comment(f"kerf {machine.kerf:g} mm [path {machine.kerf / 2:g} mm off the sides], feed {machine.feed:g} mm/min "
              f"at the foam, path tolerance {machine.tolerance:g} mm")
    limits_at = len(w.lines)  # the speed limits are said here once the moves are known
    twist = max(lp.side.twist_deg() for lp in loops)
    if machine.kerf > 0 and twist > 1.0:
        r = machine.kerf / 2
        held = max((lp.held_mm for lp in loops if lp.held_mm is not None), default=None)
        w.comment(f"the sides twist: their normal turns up to {twist:.0f} deg along a ruling, so the side moved by "
                  f"the kerf is not ruled (a wire on one ruling's offset would miss it by up to "
                  f"{r * (1 - math.cos(math.radians(twist) / 2)) / 2:.3f} mm)"
                  + ("" if held is None else f"; each wire line is held {r:g} mm from the side to within "
                     f"{held:.4f} mm at nine heights"))
    for k, hole in enumerate(holes or []):
        X, Y = pl.to_machine(np.array([[hole.x, hole.y]]))[0]
        w.comment(f"dowel hole {k}: {hole.diameter:g} mm through the block along the wire at X {_fixed(X, 2)} "
                  f"Y {_fixed(Y, 2)} [slab x {_fixed(hole.x, 2)} y {_fixed(hole.y, 2)}]: drill it after cutting")
    w.comment("start with the wire homed at X0 Y0 U0 V0, clear of the block")
    w.text("G21")
    w.text("G90")
    w.text("G93" if machine.feed_mode == "inverse-time" else "G94")
    y_safe = pl.ymax + pl.margin + pl.lead_in
    here = np.array(pl.to_slab(np.zeros((1, 2)))[0])  # home, in slab x, y
    heated = False
    for k, lp in enumerate(loops):
        start = lp.lead[0]
        if lp.hole:
            b, t = start.bottom, start.top
            tb, tt = pl.to_machine(np.vstack([b, t]))
            if heated:
                w.text("M5")
                heated = False
            w.comment(f"{lp.label}: drill a start hole through the block from X {_fixed(tt[0], 2)} Y {_fixed(tt[1], 2)} "
                      f"on the top face to X {_fixed(tb[0], 2)} Y {_fixed(tb[1], 2)} on the bottom face")
            w.text("M0 (unhook the wire: the towers move to the start hole)")
            _travel(w, here, start, y_safe, direct=True)
            w.text(f"M0 (thread the wire through the start hole of {_clean(lp.label)} and hook it again)")
        else:
            if k and loops[k - 1].hole:
                w.text("M5")
                heated = False
                w.text("M0 (unhook the wire: the towers move outside the block)")
                _travel(w, here, start, y_safe, direct=True)
                w.text("M0 (hook the wire again, outside the block)")
            else:
                _travel(w, here, start, y_safe)
        if not heated:
            w.text("M3" + (f" S{machine.power:g}" if machine.power is not None else ""))
            w.text(f"G4 P{machine.preheat:g}")
            heated = True
        w.comment(f"cut {k}: {lp.label} ({'hole' if lp.hole else 'outside'})")
        w.move(lp.lead[1], cutting=True)
        w.comment("loop")
        for ln in lp.lines[1:]:
            w.move(ln, cutting=True)
        w.comment("end loop")
        w.move(lp.lead[0], cutting=True)
        here = start
    if heated:
        w.text("M5")
    if loops[-1].hole:
        w.text("M0 (unhook the wire: the towers go home)")
        _travel(w, here, _flat(pl.to_slab(np.zeros((1, 2)))[0]), y_safe, direct=True)
    else:
        _travel(w, here, _flat(pl.to_slab(np.zeros((1, 2)))[0]), y_safe)
    w.text("G94")
    w.text("M2")
    said = (f"limits: the wire through the foam at most {machine.feed:g} mm/min on either block face, each tower "
            f"[X/Y, U/V] at most {machine.travel_feed:g} mm/min in every move")
    if w.slowed:
        said += (f"; {len(w.slowed)} cutting moves slowed to keep the towers within it [down to "
                 f"{min(w.slowed):.0f} mm/min at the foam]")
    w.lines.insert(limits_at, f"({_clean(said)})")
    return w


def _travel(w: _Writer, here, target: Line, y_safe: float, direct: bool = False) -> None:
    """Move outside the foam: up over the block, across, down to ``target`` (``direct``: wire unhooked)."""
    if not direct:
        cur = here.bottom if isinstance(here, Line) else np.asarray(here, float)
        w.move(_flat([cur[0], max(y_safe, cur[1])]), cutting=False)
        w.move(_flat([target.bottom[0], max(y_safe, target.bottom[1], target.top[1])]), cutting=False)
    w.move(target, cutting=False)


# -- reading back -----------------------------------------------------------------------
_WORD = re.compile(r"([A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


def parse_gcode(text: str) -> list[dict]:
    """Moves of a program: per ``G0``/``G1`` line, ``{"X", "Y", "U", "V", "F", "line", "cut"}``.

    ``cut`` is True between the ``(loop)`` and ``(end loop)`` comments (the
    closed cut around one side, lead-in and lead-out excluded). Coordinates are
    modal (a word left out keeps its value); everything in parentheses or after
    ``;`` is a comment.
    """
    pos = {"X": 0.0, "Y": 0.0, "U": 0.0, "V": 0.0}
    out = []
    cut = False
    loop = -1
    for n, raw in enumerate(text.splitlines(), 1):
        low = raw.strip().lower()
        if low == "(loop)":
            cut, loop = True, loop + 1
            out.append({**pos, "F": 0.0, "line": n, "cut": True, "loop": loop, "first": True})
            continue
        if low == "(end loop)":
            cut = False
            continue
        code = re.sub(r"\(.*?\)", "", raw.split(";")[0]).upper()
        words = dict((k, float(v)) for k, v in _WORD.findall(code))
        if words.get("G") in (0.0, 1.0) and any(a in words for a in "XYUV"):
            for a in "XYUV":
                if a in words:
                    pos[a] = words[a]
            out.append({**pos, "F": words.get("F", 0.0), "line": n, "cut": cut, "loop": loop if cut else -1,
                        "first": False})
    return out


def _miter_distance(side: RuledSide, q: np.ndarray, d: np.ndarray, r: float) -> np.ndarray:
    """Distances ``d`` (m,) of points ``q`` (m, 3) from the side, where a point lies beyond a convex corner
    (past the end of the face before it and before the start of the face after it: its nearest
    point of the side is the corner's ruling) taken to the nearer of the two faces' planes instead:
    what the wire keeps to going round the corner on its miter (:func:`_cornered_lines`; a polygon's
    :func:`_miter`). The wedge is taken ``r / 10`` wider on both sides, so that it holds the offsets
    of the faces' ends as the program rounds them: there the side's normal at the corner is the
    next face's, and the sign of the distance taken along it was the rounding's (a right-angled
    corner read as cut into). Near a convex corner the larger plane distance is the face's own."""
    out = d.copy()
    off = np.flatnonzero(np.abs(d - r) > 1e-6)  # the points already at r need no second look
    if not len(off):
        return out
    q = q[off]
    f = np.clip((q[:, 2] - side.z0) / (side.z1 - side.z0), 0.0, 1.0)
    for uc in side_corners(side):
        if not corner_convex(side, float(uc)):
            continue
        u = np.full(len(q), float(uc))
        e = side.point(u, f)
        w = q - e
        na, nb = side.normal(u - _EPS, f), side.normal(u, f)
        ta = e - side.point(u - 1e-3, f)  # along the face before, towards the corner
        tb = side.point(u + 1e-3, f) - e  # along the face after, away from it
        ta /= np.linalg.norm(ta, axis=1)[:, None]
        tb /= np.linalg.norm(tb, axis=1)[:, None]
        wedge = (np.einsum("ij,ij->i", w, ta) >= -0.1 * r) & (np.einsum("ij,ij->i", w, tb) <= 0.1 * r) & \
            (np.linalg.norm(w, axis=1) <= 4 * r / max(1.0 + float(np.min(np.einsum("ij,ij->i", na, nb))), 1e-3))
        # the material there is below both planes: the larger distance, signed, says which side
        gap = np.maximum(np.einsum("ij,ij->i", w, na), np.einsum("ij,ij->i", w, nb))
        out[off[wedge]] = gap[wedge]
    return out


def measure_program(text: str, sides: list[RuledSide], pl: Placement, r: float) -> dict:
    """Largest ``|d - r|`` (mm) of the wire's points inside the block from the side each loop cuts
    (beyond a convex corner, from the nearer of its two faces' planes: :func:`_miter_distance`)."""
    moves = parse_gcode(text)
    worst, count, outside = 0.0, 0, True
    by_loop: dict[int, list[np.ndarray]] = {}
    for m in moves:
        if m["cut"]:
            by_loop.setdefault(m["loop"], []).append(np.array([m["X"], m["Y"], m["U"], m["V"]]))
    for k, side in enumerate(sides):
        pos = np.array(by_loop.get(k, []))
        if len(pos) < 2:
            return {"max_mm": math.inf, "points": 0, "outside": False}
        s = np.arange(4) / 4
        a, b = pos[:-1], pos[1:]
        p = (a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]).reshape(-1, 4)
        left = pl.to_slab(p[:, :2])
        right = pl.to_slab(p[:, 2:])
        zs = np.linspace(side.z0, side.z1, 5)
        f = (zs - pl.z_right) / (pl.z_left - pl.z_right)
        q = (right[:, None, :] + f[None, :, None] * (left - right)[:, None, :]).reshape(-1, 2)
        q3 = np.c_[q, np.tile(zs, len(p))]
        _, _, d = side.project(q3)
        if r > 0:
            d = _miter_distance(side, q3, d, r)
        worst = max(worst, float(np.abs(d - r).max()))
        outside &= bool((d > 0).all()) if r > 0 else True
        count += len(q3)
    return {"max_mm": worst, "points": count, "outside": outside}

