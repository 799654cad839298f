"""Hot-wire G-code, read back by a reader written here and measured against the slabs' ruled sides.

The parts are built from analytic plane contours (no slicing, a few seconds):
wobbly ellipses that shift, grow and turn from plane to plane (bevels from
-20 to +38 degrees, twisted rulings), one with a through hole, a second piece
beside it that ends inside the top slab (a cap), and a one-slab prism with
polygon sides (``vertical="outer"``). The reader below knows only the G-code
words and the placement the module docstring documents; distances are to a
dense grid of the exact ruled surface, which can only overestimate them.
"""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest
from scipy.spatial import cKDTree

from thicklayer.core.types import Contour, Layer
from thicklayer.errors import InputError
from thicklayer.fabrication.faces import part_faces
from thicklayer.fabrication.hotwire import HotWireError, Machine, hotwire_program
from thicklayer.fabrication.measure import RuledSide

KERF = 1.0
SPAN, BLOCK_OFFSET, BLOCK_X, BLOCK_Y = 300.0, 100.0, 40.0, 60.0


def wobbly(cx, cy, rx, ry, rot=0.0, wob=0.15, hole=False, n=24) -> Contour:
    """A periodic cubic through-ish points of a three-lobed ellipse (outer ccw, hole cw)."""
    t = np.arange(n) / n * 2 * np.pi
    r = 1 + wob * np.cos(3 * t)
    x, y = rx * r * np.cos(t), ry * r * np.sin(t)
    p = np.c_[cx + x * np.cos(rot) - y * np.sin(rot), cy + x * np.sin(rot) + y * np.cos(rot)]
    if hole:
        p = p[::-1]
    return Contour(3, np.arange(-3, n + 4, dtype=float), np.vstack([p, p[:3]]), True, hole)


@functools.cache
def skewed_part():
    """Three 12 mm slabs: a skewed wobbly piece with a hole; beside it a piece that ends in the top slab."""
    from thicklayer.build import build_part

    layers = []
    for i in range(4):
        cs = [wobbly(3 * i, 0, 40 + 5 * i, 25 - 2 * i, rot=0.1 * i),
              wobbly(3 * i + 5, 2, 8 + i, 6, rot=0.2 * i, wob=0.0, hole=True)]
        if i < 3:
            cs.append(wobbly(110 + 2 * i, 10, 14 - i, 10, rot=-0.15 * i, wob=0.1))
        layers.append(Layer(i, 12.0 * i, cs))
    return build_part(layers, sides="slanted")


@functools.cache
def polygon_part():
    """One 15 mm slab with vertical polygon sides (vertical="outer" prisms: corners at every vertex)."""
    from thicklayer.build import build_part

    layers = [Layer(0, 0.0, [wobbly(0, 0, 30, 20, wob=0.1)]), Layer(1, 15.0, [wobbly(4, 2, 33, 18, rot=0.2)])]
    return build_part(layers, sides="vertical", vertical="outer")


# -- a G-code reader written for the test ---------------------------------------------------
def read_gcode(text: str) -> list[dict]:
    """Every G0/G1 move: X Y U V (modal), F, the G93/G94 mode in force, and which loop it is in.

    Loops are the moves between the documented ``(loop)`` and ``(end loop)``
    comments; the position at ``(loop)`` opens the loop. ``hooked`` is False
    between an ``M0 (unhook ...)`` pause and the next pause.
    """
    pos = dict(X=0.0, Y=0.0, U=0.0, V=0.0)
    mode, loop, in_loop, hooked, moves = "G94", -1, False, True, []
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("M0"):  # a pause: the operator unhooks the wire, or hooks (threads) it again
            hooked = "unhook" not in line
            continue
        if line == "(loop)":
            loop, in_loop = loop + 1, True
            moves.append(dict(pos, F=None, mode=mode, loop=loop, opens=True, hooked=hooked))
            continue
        if line == "(end loop)":
            in_loop = False
            continue
        code = re.sub(r"\([^)]*\)", " ", line).split(";")[0].upper()
        words = re.findall(r"([A-Z])([-+]?\d*\.?\d+)", code.replace(" ", ""))
        gs = [float(v) for k, v in words if k == "G"]
        if 93 in gs:
            mode = "G93"
        if 94 in gs:
            mode = "G94"
        if any(g in (0, 1) for g in gs):
            for k, v in words:
                if k in pos:
                    pos[k] = float(v)
            f = next((float(v) for k, v in words if k == "F"), None)
            moves.append(dict(pos, F=f, mode=mode, loop=loop if in_loop else None, opens=False, hooked=hooked))
    return moves


def outline_box(faces, margin) -> tuple[float, float, float, float]:
    """The slab's outline box from a dense sampling of its face curves (independent of Curve.bbox)."""
    pts = np.vstack([c.sample(200) for c in faces.curves() if not c.hole])
    (x0, y0), (x1, y1) = pts.min(axis=0), pts.max(axis=0)
    return x0 - margin, y0 - margin, x1 + margin, y1 + margin


def to_slab(XY: np.ndarray, faces, machine: Machine, block_x: float, block_y: float) -> np.ndarray:
    """Machine X, Y -> slab x, y by the documented placement (half a turn about the vertical)."""
    x0, y0, x1, _ = outline_box(faces, machine.margin)
    x = XY[:, 0] - block_x + x0 if machine.mirror_x else x1 + block_x - XY[:, 0]
    return np.c_[x, XY[:, 1] - block_y + y0]


def wire_points(moves, faces, machine, zs, steps=4, block=(BLOCK_X, BLOCK_Y)) -> np.ndarray:
    """Points (m, 3) of the wire inside the block, ``steps`` per move, at heights ``zs``."""
    P = np.array([[m["X"], m["Y"], m["U"], m["V"]] for m in moves])
    s = np.arange(steps) / steps
    P = (P[:-1, None, :] + s[None, :, None] * (P[1:] - P[:-1])[:, None, :]).reshape(-1, 4)
    left, right = to_slab(P[:, :2], faces, machine, *block), to_slab(P[:, 2:], faces, machine, *block)
    z_left = faces.z1 + machine.block_offset  # W = block_offset + (z1 - z); left tower at W = 0
    z_right = z_left - machine.span
    f = (np.asarray(zs) - z_right) / (z_left - z_right)
    xy = right[:, None, :] + f[None, :, None] * (left - right)[:, None, :]
    return np.c_[xy.reshape(-1, 2), np.tile(zs, len(P))]


class SurfaceGrid:
    """The exact ruled side sampled every ~0.1 mm, extended 30 % beyond both faces along its rulings
    with its normals."""

    def __init__(self, side: RuledSide):
        c0, c1 = side.bottom, side.top
        length = np.linalg.norm(np.diff(c0.sample(64), axis=0), axis=1).sum()
        nu = int(length / 0.1)
        u = np.linspace(0, side.n, nu, endpoint=False)
        h = side.z1 - side.z0
        t = np.linspace(-0.3, 1.3, int(1.6 * h / 0.1))
        p0, p1 = c0.points(u), c1.points(u)
        xy = (1 - t)[None, :, None] * p0[:, None, :] + t[None, :, None] * p1[:, None, :]
        z = np.broadcast_to(side.z0 + t * h, xy.shape[:2])
        d0, d1 = c0.points(u, 1), c1.points(u, 1)
        su = (1 - t)[None, :, None] * d0[:, None, :] + t[None, :, None] * d1[:, None, :]
        st = np.broadcast_to((p1 - p0)[:, None, :], su.shape)
        n = np.cross(np.c_[su.reshape(-1, 2), np.zeros(su.size // 2)],
                     np.c_[st.reshape(-1, 2), np.full(st.size // 2, h)])
        self.normal = n / np.linalg.norm(n, axis=1)[:, None]
        self.points = np.c_[xy.reshape(-1, 2), z.ravel()]
        self.u = np.repeat(u, len(t))
        self.tree = cKDTree(self.points)
        self.side = side

    def distance(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the tangent plane at the nearest grid point (the surface bends away from it by
        well under 1e-3 mm over a grid step) and the u there."""
        _, k = self.tree.query(q)
        d = np.abs(np.einsum("ij,ij->i", q - self.points[k], self.normal[k]))
        return d, self.u[k]


def section_polygon(side: RuledSide, z: float) -> np.ndarray:
    t = (z - side.z0) / (side.z1 - side.z0)
    u = np.linspace(0, side.n, 40 * side.n, endpoint=False)
    return (1 - t) * side.bottom.points(u) + t * side.top.points(u)


def inside(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    x, y = pts[:, 0:1], pts[:, 1:2]
    xs, ys = poly[None, :, 0], poly[None, :, 1]
    xn, yn = np.roll(xs, -1, axis=1), np.roll(ys, -1, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = ((ys > y) != (yn > y)) & (x < (xn - xs) * (y - ys) / (yn - ys) + xs)
    return c.sum(axis=1) % 2 == 1


def machine(**kw) -> Machine:
    base = dict(span=SPAN, block_offset=BLOCK_OFFSET, block_x=BLOCK_X, block_y=BLOCK_Y, kerf=KERF, feed=300.0)
    return Machine(**{**base, **kw})


# -- the tests -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def programs():
    faces = part_faces(skewed_part())
    m = machine()
    return faces, m, [hotwire_program(f, m) for f in faces[:2]]


def test_cut_surface_is_the_ruled_side_within_0_05_mm_plus_kerf(programs):
    """Every wire point inside the block, between and at the G-code's positions, is kerf/2 +- 0.05 mm
    from the ruled side its loop cuts, on the air side; the loops go all the way round."""
    faces, m, progs = programs
    r = m.kerf / 2
    for f, prog in zip(faces, progs):
        moves = read_gcode(prog.text)
        loops = sorted({mv["loop"] for mv in moves if mv["loop"] is not None})
        # documented order: every hole first, then the outsides, piece by piece
        sides = [(h, True) for p in f.wire for h in p.holes] + [(p.outer, False) for p in f.wire]
        assert len(loops) == len(sides) == 3  # piece 0 (hole and outside) and piece 1
        for k, (side, hole) in zip(loops, sides):
            lm = [mv for mv in moves if mv["loop"] == k]
            zs = np.linspace(f.z0, f.z1, 5)
            q = wire_points(lm, f, m, zs)
            d, u = SurfaceGrid(side).distance(q)
            assert np.abs(d - r).max() <= 0.05, (f.name, k, np.abs(d - r).max())
            for z in zs:  # on the air side: outside an outer side, inside a hole
                at = q[np.isclose(q[:, 2], z)]
                assert (inside(at[:, :2], section_polygon(side, z)) == hole).all()
            us = np.sort(u)
            gap = np.diff(np.r_[us, us[0] + side.n]).max()  # all the way round: no gap over 1 mm
            mm_per_u = np.linalg.norm(np.diff(side.bottom.sample(16), axis=0), axis=1).sum() / side.n
            assert gap * mm_per_u < 1.0, (f.name, k, gap * mm_per_u)


def test_left_tower_traces_the_top_and_the_wire_reaches_the_tower_planes(programs):
    """At W = 0 the wire is on the top contour's side of the block, at W = span on the bottom's:
    for a slanted slab the two towers trace different curves, apart by the bevel extended to them."""
    faces, m, progs = programs
    f, prog = faces[1], progs[1]
    lm = [mv for mv in read_gcode(prog.text) if mv["loop"] == 1]  # the outside of piece 0
    XY, UV = np.array([[mv["X"], mv["Y"]] for mv in lm]), np.array([[mv["U"], mv["V"]] for mv in lm])
    z_left = f.z1 + m.block_offset
    side = f.wire[0].outer
    # the line through the towers, evaluated at the faces, gives the kerf-offset face curves
    for z, curve in ((f.z1, side.top), (f.z0, side.bottom)):
        frac = (z - (z_left - m.span)) / m.span
        xy = to_slab(UV + frac * (XY - UV), f, m, BLOCK_X, BLOCK_Y)
        from thicklayer.fabrication.measure import curve_distance
        d = curve_distance(curve, xy)
        assert d.min() > 0.3 and d.max() < 1.5  # about kerf / 2 / cos(bevel) off the face curve
    assert np.abs(XY - UV).max() > 10  # the towers do not move alike on a slanted slab


def test_feed_is_set_at_the_foam_and_travel_stays_outside_the_block(programs):
    faces, m, progs = programs
    f, prog = faces[0], progs[0]
    moves = [mv for mv in read_gcode(prog.text) if not mv["opens"]]
    assert all(mv["mode"] == "G93" for mv in moves)
    P = np.array([[mv["X"], mv["Y"], mv["U"], mv["V"]] for mv in moves])
    z_left = f.z1 + m.block_offset

    def face(z):
        frac = (z - (z_left - m.span)) / m.span
        return P[:, 2:] + frac * (P[:, :2] - P[:, 2:])  # machine X, Y where the wire crosses that face

    fb, ft = face(f.z0), face(f.z1)
    x0, y0, x1, y1 = outline_box(f, m.margin)
    bw, bh = x1 - x0, y1 - y0
    in_block = [((p[:, 0] > BLOCK_X + 1e-6) & (p[:, 0] < BLOCK_X + bw - 1e-6) &
                 (p[:, 1] > BLOCK_Y + 1e-6) & (p[:, 1] < BLOCK_Y + bh - 1e-6)) for p in (fb, ft)]
    cutting = np.array([mv["loop"] is not None for mv in moves])
    for k in range(1, len(moves)):
        minutes = 1.0 / moves[k]["F"]
        face_dist = max(np.linalg.norm(fb[k] - fb[k - 1]), np.linalg.norm(ft[k] - ft[k - 1]))
        inside_now = in_block[0][k] or in_block[1][k] or in_block[0][k - 1] or in_block[1][k - 1]
        if not moves[k]["hooked"]:
            continue  # the wire is off the machine: the towers may pass over the block
        if cutting[k]:  # at the feed, unless a tower would then outrun the travel feed (then at that)
            tower = max(np.linalg.norm(P[k, :2] - P[k - 1, :2]), np.linalg.norm(P[k, 2:] - P[k - 1, 2:]))
            assert face_dist / minutes <= m.feed * 1.002 + 0.5
            assert face_dist / minutes == pytest.approx(m.feed, rel=2e-3, abs=0.5) or \
                tower / minutes == pytest.approx(m.travel_feed, rel=2e-3, abs=0.5)
        elif inside_now:  # lead-in and lead-out: also at the foam feed
            assert face_dist / minutes <= m.feed * 1.002 + 0.5
        else:  # travel: outside the block on both faces, at the travel feed of the faster tower
            tower = max(np.linalg.norm(P[k, :2] - P[k - 1, :2]), np.linalg.norm(P[k, 2:] - P[k - 1, 2:]))
            assert tower / minutes == pytest.approx(m.travel_feed, rel=2e-3, abs=0.5)
    assert (P >= 0).all() and np.abs(P[-1]).max() == 0  # in the travel, and home at the end


def test_holes_are_cut_first_from_a_threaded_start_hole(programs):
    _, _, progs = programs
    text = progs[0].text
    assert text.index("(thread the wire") < text.index("(cut 0:") < text.index("(cut 1:")
    first_cut = text.index("(cut 0:")
    assert "hole" in text[first_cut:text.index("\n", first_cut)]
    assert text.count("M3") == 2 and text.count("M5") == 2  # off while the wire is unhooked


def test_kerf_zero_follows_the_side_itself(programs):
    faces, _, _ = programs
    m = machine(kerf=0.0)
    prog = hotwire_program(faces[0], m)
    moves = [mv for mv in read_gcode(prog.text) if mv["loop"] == 1]
    q = wire_points(moves, faces[0], m, np.linspace(faces[0].z0, faces[0].z1, 5))
    d, _ = SurfaceGrid(faces[0].wire[0].outer).distance(q)
    assert d.max() <= 0.05
    assert prog.deviation()["max_mm"] <= 0.02  # the module's own read-back agrees


def test_mirrored_machine_cuts_the_same_slab(programs):
    faces, _, _ = programs
    m = machine(mirror_x=True, block_x=80.0)
    prog = hotwire_program(faces[1], m)
    moves = [mv for mv in read_gcode(prog.text) if mv["loop"] == 1]
    q = wire_points(moves, faces[1], m, np.linspace(faces[1].z0, faces[1].z1, 3), block=(80.0, BLOCK_Y))
    d, _ = SurfaceGrid(faces[1].wire[0].outer).distance(q)
    assert np.abs(d - m.kerf / 2).max() <= 0.05


def test_polygon_sides_keep_their_corners():
    (f,) = part_faces(polygon_part())
    assert f.wire and f.wire[0].outer.bottom.degree == 1
    m = machine()
    prog = hotwire_program(f, m)
    moves = [mv for mv in read_gcode(prog.text) if mv["loop"] == 0]
    q = wire_points(moves, f, m, np.linspace(f.z0, f.z1, 3), steps=8)
    d, _ = SurfaceGrid(f.wire[0].outer).distance(q)
    assert np.abs(d - m.kerf / 2).max() <= 0.05
    assert f.bevel_deg == pytest.approx((0.0, 0.0), abs=1e-9)


def test_slabs_a_wire_cannot_cut_are_refused_with_one_line():
    faces = part_faces(skewed_part())
    top = faces[2]
    assert top.wire_refusal is not None and "ends inside" in top.wire_refusal
    with pytest.raises(HotWireError) as e:
        hotwire_program(top, machine())
    assert "\n" not in str(e.value) and top.name in str(e.value) and "CNC" in str(e.value)


def test_machine_limits_are_checked_and_named():
    faces = part_faces(skewed_part())
    with pytest.raises(HotWireError) as e:  # the outline fits, the side's slant extended to the towers not
        hotwire_program(faces[1], machine(span=1000.0, block_offset=None, block_x=None, block_y=None,
                                          travel_x=180.0))
    msg = str(e.value)
    assert "\n" not in msg and faces[1].name in msg and "--span" in msg and e.value.kind == "travel_x"
    with pytest.raises(HotWireError) as e:  # the path round the 164.5 mm outline does not fit at all
        hotwire_program(faces[1], machine(span=1000.0, block_offset=None, travel_x=150.0))
    assert "165.5 mm wide" in str(e.value) and "--travel-x" in str(e.value) and e.value.kind == "travel_x"
    with pytest.raises(HotWireError):
        hotwire_program(faces[1], machine(span=10.0, block_offset=None))  # the block does not fit
    with pytest.raises(ValueError):
        Machine(feed=0)


@pytest.mark.parametrize("field, value, words", [
    *[(f, v, "must be a number of mm") for f in ("block_offset", "block_x", "block_y")
      for v in (float("nan"), float("inf"), -float("inf"))],
    *[("power", v, "must be 0 or more") for v in (float("nan"), float("inf"), -1.0)],
    *[(f, v, "must be 0 or more") for f in ("margin", "kerf", "lead_in", "preheat") for v in ("5", None)],
    *[("decimals", v, "must be a whole number from 2 to 6") for v in (float("nan"), 4.0, "4")],
])
def test_bad_machine_from_python_is_refused_naming_field_and_value(field, value, words):
    """Before: the positions, the power and the decimals were checked only by the gcode command: Machine took
    block_x=nan and wrote 'G1 Xnan', power=-1 'M3 S-1', decimals=4.0 failed later in a format string;
    margin='5' or kerf=None was a TypeError from math.isfinite."""
    with pytest.raises(InputError) as e:
        Machine(**{field: value})
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"hot wire: {field} {words}, got {value!r}")
    if field.startswith("block_"):
        assert e.value.hint == f"leave {field} out for the default"


def test_machine_at_the_edges_of_its_ranges_still_cuts():
    """Zeros where 0 is allowed and numpy numbers: built, and the program has no nan. Before: decimals=np.int64(3)
    passed the check and then failed in numpy (10 ** -3 of integers)."""
    m = machine(block_offset=np.float64(BLOCK_OFFSET), block_y=np.float64(BLOCK_Y), margin=0.0, lead_in=0.0,
                preheat=0.0, power=0, decimals=np.int64(3))
    prog = hotwire_program(part_faces(skewed_part())[1], m)
    assert "nan" not in prog.text.lower() and "inf" not in prog.text.lower() and "M3 S0" in prog.text
    assert prog.deviation()["max_mm"] <= 0.05


def test_automatic_placement_keeps_every_axis_in_its_travel():
    faces = part_faces(skewed_part())
    prog = hotwire_program(faces[1], Machine(span=SPAN, kerf=KERF))
    P = np.array([[mv["X"], mv["Y"], mv["U"], mv["V"]] for mv in read_gcode(prog.text)])
    assert P.min() >= 0 and P[:, [0, 2]].min() < 1.0  # as near as fits
    assert prog.deviation()["max_mm"] <= 0.05


def test_twist_sets_what_a_kerf_can_keep_to(programs):
    """Where the normal turns along a ruling, the side moved by the kerf is not ruled: the fitted wire
    splits the bow, r (1 - cos(twist / 2)) / 2, and the read-back deviation stays within it (+ tolerance)."""
    faces, m, progs = programs
    (flat,) = part_faces(polygon_part())
    assert flat.wire[0].outer.twist_deg() < 1e-4  # a prism is developable (arccos near 1: ~1e-6 deg)
    r = m.kerf / 2
    for prog in progs:
        twist = prog.twist_deg()
        assert twist > 1.0  # the skewed slabs do twist
        bound = r * (1 - np.cos(np.radians(twist) / 2)) / 2
        assert prog.deviation()["max_mm"] <= bound + m.tolerance + 0.005
        assert f"turns up to {twist:.0f} deg along a ruling" in prog.text


def move_speeds(text: str, m: Machine, faces) -> list[dict]:
    """Per G1 move of a program (read here, from the words alone): its minutes, each axis's speed, the
    wire's speed on the two block faces (mm/min) and whether either face's crossing is in the block at
    either end. G93: a move takes 1 / F minutes; G94: F is the speed along the left tower's XY path (the
    UV path where XY stands still)."""
    moves = [mv for mv in read_gcode(text) if not mv["opens"]]
    z_left = faces.z1 + m.block_offset
    x0, y0, x1, y1 = outline_box(faces, m.margin)

    def crossings(mv):
        out = []
        for z in (faces.z0, faces.z1):
            frac = (z - (z_left - m.span)) / m.span
            out.append(np.array([mv["U"] + frac * (mv["X"] - mv["U"]), mv["V"] + frac * (mv["Y"] - mv["V"])]))
        return out

    def in_block(p):
        return m.block_x < p[0] < m.block_x + x1 - x0 and m.block_y < p[1] < m.block_y + y1 - y0

    out, prev = [], dict(X=0.0, Y=0.0, U=0.0, V=0.0)
    for mv in moves:
        d = {a: mv[a] - prev[a] for a in "XYUV"}
        if mv["mode"] == "G93":
            minutes = 1.0 / mv["F"]
        else:
            xy = np.hypot(d["X"], d["Y"])
            minutes = (xy if xy > 1e-9 else np.hypot(d["U"], d["V"])) / mv["F"]
        face = max(np.linalg.norm(a - b) for a, b in zip(crossings(mv), crossings(prev)))
        foam = any(in_block(p) for p in crossings(mv) + crossings(prev))
        out.append(dict(minutes=minutes, axes={a: abs(d[a]) / minutes for a in "XYUV"}, face=face / minutes,
                        foam=foam, line=mv))
        prev = mv
    return out


LONG = dict(span=1000.0, block_offset=494.0, block_x=320.0, block_y=160.0)


@pytest.mark.parametrize("kw", [dict(), dict(feed_mode="xy"), LONG, dict(LONG, feed=600.0, travel_feed=700.0)])
def test_no_move_takes_an_axis_beyond_the_machine_limits(kw):
    """Read with the reader here: no axis of any move runs faster than the travel feed (the fastest a tower
    moves), the wire never crosses a face faster than the feed, and the header says both. Before: the
    lead-in turned the wire from upright to the side's slant, so the towers, the slant extended to them,
    ran at up to several times the feed, and the loop's moves were paced at the foam alone: a tower at
    1,271 mm/min on the first two machines here, 3,705 and 7,410 mm/min on the 1 m spans."""
    faces = part_faces(skewed_part())
    m = machine(**kw)
    for f in faces[:2]:
        text = hotwire_program(f, m).text
        speeds = move_speeds(text, m, f)
        fastest = max(max(s["axes"].values()) for s in speeds)
        assert fastest <= m.travel_feed * (1 + 1e-4), (f.name, fastest)
        assert (f"(limits: the wire through the foam at most {m.feed:g} mm/min on either block face, each tower "
                f"[X/Y, U/V] at most {m.travel_feed:g} mm/min in every move") in text
        foam = [s for s in speeds if s["line"]["hooked"] and s["foam"]]
        # (the coordinates are rounded to 1e-4 mm: a short move reads up to 0.2 % off, as in the test above)
        assert len(foam) > 50 and max(s["face"] for s in foam) <= m.feed * 1.002 + 0.5


def test_no_negative_zero_is_written():
    """Before: the automatic placement shifts the block so that the lowest X is 0, which came out as
    X-0.0000 (a -1e-14 rounded)."""
    faces = part_faces(skewed_part())
    for f in faces[:2]:
        for m in (Machine(span=SPAN, kerf=KERF), machine(), machine(mirror_x=True, block_x=80.0)):
            text = hotwire_program(f, m).text
            assert not re.search(r"-0\.0*(?![0-9])", text), re.search(r".*-0\.0*(?![0-9]).*", text).group(0)


def test_travel_refusal_names_the_bevel_farthest_from_vertical():
    """Before: the message named the largest signed bevel (+40 here) though the -59 deg side is the one
    the wire's line takes farthest out."""
    from thicklayer.build import build_part

    layers = [Layer(0, 0.0, [wobbly(0, 0, 30, 30, wob=0.0)]), Layer(1, 12.0, [wobbly(15, 0, 25, 25, wob=0.0)])]
    (f,) = part_faces(build_part(layers, sides="slanted"))
    lo, hi = f.bevel_deg
    assert lo < -50 and 35 < hi < -lo
    with pytest.raises(HotWireError) as e:
        hotwire_program(f, Machine(span=1000.0, kerf=KERF, travel_x=200.0))
    assert f"a {lo:+.0f} deg bevel" in e.value.message and e.value.kind == "travel_x"
