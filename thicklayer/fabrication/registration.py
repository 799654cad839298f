"""Registration: dowel pins across the joints between slabs, and the holes for them.

Where the holes go
------------------
Every hole runs straight through its slab (a laser, a CNC or a drill press
makes a through hole; a hot wire does not, so its G-code lists them to drill
after cutting). A hole may only go where the slab has material *all through
its thickness* with at least ``wall`` mm of it around the hole: the slab's
material region is taken at five heights (its faces, and three between, from
the exact side patches), intersected, and shrunk by ``diameter / 2 + wall``.

Each joint between two stacked slabs gets ``count`` pins where both slabs
allow a hole. A pin is one layer height long and sits half in each slab (mid
of the lower slab to mid of the upper), so a hole can carry the pin of the
joint below and the pin of the joint above: a position that suits several
slabs in a row becomes one *column* of holes through all of them. Joints
keep the columns that continue, then add new ones, spread as far apart as
the region allows (the first two roughly across its widest span), at least
``diameter + wall`` apart centre to centre. A joint where fewer than
``count`` pins fit (a capped end slab, a narrow neck) is reported, not
refused.

Drilling
--------
:func:`drill` returns the part with the holes cut: the exact slab solids
(OCCT boolean with a cylinder per hole, volume checked against ``pi r^2 h``
per hole) and the union body and slab meshes (manifold3d, the cylinder
tessellated within the part's mesh tolerance). The STEP, STL and 3MF writers
of the returned part write the drilled slabs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..build import Part
from ..errors import InputError, RegistrationError
from .measure import inside


@dataclass(frozen=True)
class Hole:
    """One registration hole through one slab (build frame, mm)."""

    x: float
    y: float
    diameter: float
    slab: int  # Slab.index
    z0: float
    z1: float
    column: int


@dataclass(frozen=True)
class Dowel:
    """One pin across the joint between two slabs: from mid-lower slab to mid-upper slab (mm)."""

    x: float
    y: float
    diameter: float
    lower: int  # Slab.index below the joint
    upper: int
    z0: float
    z1: float

    @property
    def length(self) -> float:
        return self.z1 - self.z0


@dataclass
class Registration:
    """Where the dowels and their holes go.

    Attributes
    ----------
    diameter, wall : float, mm
    count : int
        Pins asked for per joint.
    holes : list of Hole
    dowels : list of Dowel
    notes : list of str
        Joints that got fewer pins than asked, and why.
    """

    diameter: float
    wall: float
    count: int
    holes: list[Hole] = field(default_factory=list)
    dowels: list[Dowel] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def by_slab(self) -> dict[int, list[Hole]]:
        out: dict[int, list[Hole]] = {}
        for h in self.holes:
            out.setdefault(h.slab, []).append(h)
        return out

    def to_dict(self) -> dict:
        return {"diameter_mm": self.diameter, "wall_mm": self.wall, "per_joint": self.count,
                "dowels": [{"x_mm": d.x, "y_mm": d.y, "lower": d.lower, "upper": d.upper,
                            "z0_mm": d.z0, "z1_mm": d.z1, "length_mm": d.length} for d in self.dowels],
                "holes": [{"x_mm": h.x, "y_mm": h.y, "slab": h.slab, "z0_mm": h.z0, "z1_mm": h.z1}
                          for h in self.holes],
                "notes": list(self.notes)}


# -- regions ---------------------------------------------------------------------------
def allowed_region(slab, diameter: float, wall: float, levels: int = 5):
    """Where a hole's centre may go in ``slab``: material through the thickness, ``d/2 + wall`` in
    (a manifold3d ``CrossSection``)."""
    from ..kernel.holes import allowed_region

    return allowed_region(slab, diameter, wall, levels)


def _candidates(region, step: float) -> np.ndarray:
    if region.is_empty():
        return np.zeros((0, 2))
    x0, y0, x1, y1 = region.bounds()
    xs = np.arange(x0 + 0.5 * ((x1 - x0) % step), x1 + 1e-9, step)
    ys = np.arange(y0 + 0.5 * ((y1 - y0) % step), y1 + 1e-9, step)
    g = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    polys = [np.asarray(p, float) for p in region.to_polygons()]
    return g[inside(g, polys)] if len(g) else g


def _spread(cands: np.ndarray, seeds: list[np.ndarray], count: int, spacing: float) -> list[np.ndarray]:
    """Pick up to ``count`` candidates far from each other and from ``seeds`` (farthest-point order)."""
    picked: list[np.ndarray] = []
    if not len(cands) or count <= 0:
        return picked
    ref = list(seeds)
    c = cands.copy()
    for _ in range(count):
        if not len(c):
            break
        if ref:
            d = np.min(np.linalg.norm(c[:, None, :] - np.array(ref)[None], axis=2), axis=1)
        else:
            d = np.linalg.norm(c - c.mean(axis=0), axis=1)  # the first: far from the middle
        k = int(np.argmax(d))
        if ref and d[k] < spacing:
            break
        picked.append(c[k])
        ref.append(c[k])
        c = c[np.linalg.norm(c - c[k], axis=1) >= spacing]
    return picked


# -- placing ---------------------------------------------------------------------------
def place_dowels(part, count: int = 2, diameter: float = 8.0, wall: float | None = None,
                 grid: float | None = None) -> Registration:
    """Dowel pins for every joint between stacked slabs of a part (see the module docstring).

    Parameters
    ----------
    part : thicklayer.build.Part
    count : int
        Pins per joint (2 fixes position and rotation).
    diameter : float, mm
        Hole diameter (the pin's, plus the fit you want).
    wall : float, mm, optional
        Least material around a hole; default: the diameter.
    grid : float, mm, optional
        Spacing of the candidate positions; default ``diameter / 4``.

    Raises
    ------
    InputError
        A count below 1, or a diameter or wall that is not a positive size.
    """
    if int(count) != count or count < 1:
        raise InputError(f"dowels: the count per joint must be a whole number >= 1, got {count!r}")
    if not (math.isfinite(diameter) and diameter > 0):
        raise InputError(f"dowels: the diameter must be a positive number of mm, got {diameter!r}")
    wall = diameter if wall is None else float(wall)
    if not (math.isfinite(wall) and wall >= 0):
        raise InputError(f"dowels: the wall must be 0 or more mm, got {wall!r}")
    step = grid or diameter / 4
    spacing = diameter + wall
    slabs = list(part.slabs)
    allowed = [allowed_region(s, diameter, wall) for s in slabs]
    reg = Registration(float(diameter), wall, int(count))
    columns: list[dict] = []  # {"p": (2,), "first": k, "last": k} over positions in part.slabs
    for k in range(len(slabs) - 1):
        lo, up = slabs[k], slabs[k + 1]
        if lo.z1 != up.z0:
            continue  # not stacked (an empty slab between)
        both = allowed[k] ^ allowed[k + 1]
        polys = [np.asarray(p, float) for p in both.to_polygons()] if not both.is_empty() else []
        ending = [c for c in columns if c["last"] == k]
        can = [c for c in ending if polys and inside(c["p"][None], polys)[0]]
        keep: list[dict] = []
        for p in _spread(np.array([c["p"] for c in can]) if can else np.zeros((0, 2)), [], count, spacing):
            keep.append(next(c for c in can if np.array_equal(c["p"], p)))
        for c in keep:
            c["last"] = k + 1
        used = [c["p"] for c in columns if c["first"] <= k <= c["last"]] + [c["p"] for c in keep]
        cands = _candidates(both, step)
        if len(cands) and used:
            d = np.min(np.linalg.norm(cands[:, None, :] - np.array(used)[None], axis=2), axis=1)
            cands = cands[d >= spacing]
        new = _spread(cands, [c["p"] for c in keep], count - len(keep), spacing)
        for p in new:
            columns.append({"p": np.asarray(p, float), "first": k, "last": k + 1})
        pins = [c["p"] for c in keep] + list(new)
        for p in pins:
            reg.dowels.append(Dowel(float(p[0]), float(p[1]), float(diameter), lo.index, up.index,
                                    0.5 * (lo.z0 + lo.z1), 0.5 * (up.z0 + up.z1)))
        if len(pins) < count:
            why = "no material through both slabs" if both.is_empty() else "not enough room"
            reg.notes.append(f"joint between {lo.name} and {up.name} (z {lo.z1:g} mm): {len(pins)} of {count} "
                             f"dowels ({why} for {diameter:g} mm holes with {wall:g} mm walls)")
    for j, c in enumerate(columns):
        for k in range(c["first"], c["last"] + 1):
            s = slabs[k]
            reg.holes.append(Hole(float(c["p"][0]), float(c["p"][1]), float(diameter), s.index, s.z0, s.z1, j))
    return reg


# -- drilling ----------------------------------------------------------------------------
def _segments(radius: float, tolerance: float) -> int:
    """Polygon sides of a cylinder whose chords sag at most ``tolerance`` (mm) inside the circle."""
    if tolerance >= radius:
        return 8
    return max(8, int(math.ceil(math.pi / math.acos(1 - tolerance / radius))))


def drill(part, registration: Registration):
    """The part with the registration holes cut from its slabs (solids, meshes) and union body.

    Returns a :class:`DrilledPart` (a :class:`thicklayer.build.Part`); the
    input part is left as it was.

    Raises
    ------
    RegistrationError
        A cut failed or removed another volume than the holes' (the message names the slab).
    """
    from ..kernel.holes import cut_solids, cylinders_body, drilled_body, drilled_mesh

    holes = registration.by_slab()
    tol = part.params.mesh_tolerance
    r = registration.diameter / 2
    seg = _segments(r, tol)
    slabs = []
    for s in part.slabs:
        hs = holes.get(s.index, [])
        if not hs:
            slabs.append(s)
            continue
        where = f"slab {s.index} ({s.name})"
        h = s.z1 - s.z0
        cylinders = [(x.x, x.y, s.z0 - 1.0, h + 2.0) for x in hs]
        solids, vols, before = cut_solids(s.solids, cylinders, r, where)
        removed = before - sum(vols)
        expected = len(hs) * math.pi * r * r * h
        if abs(removed - expected) > 1e-3 * expected + 1e-6 * before:
            raise RegistrationError(f"{where}: the dowel holes removed {removed:.6g} mm^3, "
                                    f"not {expected:.6g} mm^3 ({len(hs)} x pi r^2 h)",
                                    hint="a hole runs out of the material: report this shape")
        v, f = drilled_mesh(s.mesh_vertices, s.mesh_triangles, cylinders_body(cylinders, r, seg), where)
        slabs.append(replace(s, solids=solids, volume=float(sum(vols)), mesh_vertices=v, mesh_triangles=f))
    body = drilled_body(part.manifold, _columns(part, registration, seg) if registration.holes else None)
    return DrilledPart(part, slabs, body, registration)


def _columns(part, registration: Registration, seg: int):
    """One cylinder per column of holes, through every slab of the column (manifold3d).

    It runs 1 mm past a face of the part (the bottom of the lowest slab, the
    top of the highest) and 1 micrometre past a plane where another slab
    continues, so that no face of the cut lies on a face of the body (the
    hole's end there is blind: the next slab has no hole at that place).
    """
    from ..kernel.holes import cylinders_body

    r = registration.diameter / 2
    z_faces = [(s.z0, s.z1) for s in part.slabs]
    starts = {z0 for z0, _ in z_faces}
    ends = {z1 for _, z1 in z_faces}
    spans: dict[int, list[Hole]] = {}
    for h in registration.holes:
        spans.setdefault(h.column, []).append(h)
    cyl = []
    for hs in spans.values():
        z0, z1 = min(h.z0 for h in hs), max(h.z1 for h in hs)
        a = z0 - (1e-3 if z0 in ends else 1.0)
        b = z1 + (1e-3 if z1 in starts else 1.0)
        cyl.append((hs[0].x, hs[0].y, a, b - a))
    return cylinders_body(cyl, r, seg)


class DrilledPart(Part):
    """A part with registration holes: its slabs, body, meshes and exports include them.

    ``registration`` says where they are; meshes at another tolerance than
    the part's are re-tessellated from the undrilled part and drilled again.
    """

    def __init__(self, base: Part, slabs, body, registration: Registration):
        super().__init__(slabs, body, base.planes, base.sides, base.vertical, base.params,
                         dict(base.timings), base.frame)
        self.registration = registration
        self._base = base

    def _arrays(self, tolerance):
        from ..kernel.union import manifold_arrays

        if tolerance is None or tolerance == self.params.mesh_tolerance:
            return manifold_arrays(self.manifold)
        if tolerance not in self._mesh_cache:
            from ..build import remeshed_body

            seg = _segments(self.registration.diameter / 2, tolerance)
            body = remeshed_body(self._base, tolerance) - _columns(self._base, self.registration, seg)
            self._mesh_cache[tolerance] = manifold_arrays(body)
        return self._mesh_cache[tolerance]
