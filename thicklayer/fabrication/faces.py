"""What a slab is made of, read from the builder's plan: face curves, inner ends, ruled sides, bevels.

numpy only. The one place that reads :class:`thicklayer.kernel.plan.SlabPlan`
(through ``Slab.plan``); the sheet, G-code and dowel writers use what this
module returns.

A slab's plan is a list of solid specs; each is the union of *add* pieces
minus *cut* pieces (holes that do not run through), and each piece is an
outer side patch and hole side patches between two heights (the slab's planes
for a one-to-one loft; an inner height where a contour vanishes, a *cap*, or
where contours split or merge). The end rows of a patch are the exact face
curves (:class:`~.curves.Curve`). So:

* the **bottom** face of the slab is bounded by the end rows at ``z0`` of
  the pieces that start there (outers counter-clockwise, holes clockwise),
  holes of cut pieces that start there included;
* the **top** face likewise at ``z1``;
* **inside** ends are the piece ends strictly between the planes (cap
  heights, split steps): a CNC or the operator needs them, a sheet shows them
  on their own layer with their height.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .curves import Curve
from .measure import RuledSide

#: Two heights closer than this (mm) are the same plane (plane heights are bit-identical).
Z_EPS = 1e-9


@dataclass
class InnerEnd:
    """A piece end strictly inside the slab."""

    curve: Curve
    why: str  # "cap" (a contour vanishes here) or "split" (contours split or merge here)
    top: bool  # the piece ends here going up (its top) or starts here (its bottom)


@dataclass
class WirePiece:
    """A piece a 4-axis hot wire cuts in one pass: ruled sides from ``z0`` to ``z1``.

    ``outer`` and every hole are single ruled spans (two rows, equal u paired),
    exactly the slab's sides as the builder made them.
    """

    outer: RuledSide
    holes: list[RuledSide]
    label: str


@dataclass
class SlabFaces:
    """The fabrication view of one slab (build frame, mm).

    Attributes
    ----------
    index : int
    name : str
        ``layer_000``, ... (as in the STEP file).
    z0, z1 : float, mm
    bottom, top : list of Curve
        Face boundaries at ``z0`` and ``z1``: outers counter-clockwise, holes clockwise.
    inside : list of InnerEnd
    bevel_deg : (float, float) or None
        Smallest and largest side angle from vertical, degrees, positive where
        the side leans away from the material going up (the top face overhangs
        the bottom one); None for a slab without sides.
    wire : list of WirePiece
        Pieces a hot wire can cut, when every piece of the slab is one (else empty).
    wire_refusal : str or None
        Why the slab cannot be cut by a hot wire in one pass, or None.
    kinds : list of str
    stock : float or None, mm
        The stock thickness the slab is cut from (a build with a stock list), else None.
    """

    index: int
    name: str
    z0: float
    z1: float
    bottom: list[Curve] = field(default_factory=list)
    top: list[Curve] = field(default_factory=list)
    inside: list[InnerEnd] = field(default_factory=list)
    bevel_deg: tuple[float, float] | None = None
    wire: list[WirePiece] = field(default_factory=list)
    wire_refusal: str | None = None
    kinds: list[str] = field(default_factory=list)
    stock: float | None = None

    @property
    def thickness(self) -> float:
        return self.z1 - self.z0

    @property
    def material(self) -> str:
        """What the slab is cut from, for labels and headers: ``12 mm thick, from the 12 mm stock``."""
        from ..planning.adaptive import thickness_text

        out = f"{thickness_text(self.thickness)} mm thick"
        return out if self.stock is None else out + f", from the {thickness_text(self.stock)} mm stock"

    @property
    def label(self) -> str:
        return f"slab {self.index} ({self.name}, z {self.z0:g} to {self.z1:g} mm)"

    def curves(self) -> list[Curve]:
        return self.bottom + self.top + [e.curve for e in self.inside]

    def bbox(self) -> np.ndarray:
        """``[xmin, ymin, xmax, ymax]`` (mm) of both faces and the inner ends."""
        boxes = np.array([c.bbox() for c in self.curves() if not c.hole])
        if not len(boxes):
            return np.zeros(4)
        return np.r_[boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)]

    def face_area(self, top: bool) -> float:
        """Material area of the bottom (or top) face, mm^2."""
        return float(sum(-c.area if c.hole else c.area for c in (self.top if top else self.bottom)))


def _row(patch, z: float) -> Curve:
    """The patch's section at ``z`` as a face curve: a cornered side (SidePatch.u_knots) keeps its
    own knots (its corners exact, every row of the patch on the same knots, so that equal u pairs
    the rulings as in the part), else the uniform periodic row (or the polygon)."""
    if getattr(patch, "u_knots", None) is not None:
        return Curve(np.asarray(patch.row(z), float), 3, bool(patch.hole), float(z),
                     np.asarray(patch.u_knots, float))
    return Curve(np.asarray(patch.periodic_row(z), float), int(patch.u_degree), bool(patch.hole), float(z))


def _flip(c: Curve) -> Curve:
    """A cut piece's outer side bounds a hole of the slab: run it clockwise, mark it a hole."""
    r = c.reversed()
    return Curve(r.poles, r.degree, True, r.z, r.knots)


def slab_faces(slab) -> SlabFaces:
    """The fabrication view of a built :class:`thicklayer.build.Slab` (needs ``slab.plan``)."""
    from ..errors import InputError

    plan = getattr(slab, "plan", None)
    if plan is None:
        raise InputError(f"slab {slab.index} ({slab.name}): it carries no plan to read its faces from",
                         hint="build the part with thicklayer.build.build_part")
    out = SlabFaces(slab.index, slab.name, float(slab.z0), float(slab.z1), kinds=list(slab.kinds),
                    stock=getattr(slab, "stock", None))
    z0, z1 = out.z0, out.z1
    bevels: list[np.ndarray] = []
    refusal = None
    wire: list[WirePiece] = []
    for spec in plan.specs:
        cuts = list(getattr(spec, "cuts", []))  # older plans cut blind holes; newer ones split the piece
        inner: dict[float, list[tuple[Curve, bool]]] = {}
        for piece, is_cut in [(p, False) for p in spec.adds] + [(p, True) for p in cuts]:
            sides = [piece.outer] + list(piece.holes)
            for k, patch in enumerate(sides):
                a = _row(patch, piece.z0)
                b = _row(patch, piece.z1)
                if is_cut and k == 0:  # a cut piece's outer side bounds a hole of the slab
                    a, b = _flip(a), _flip(b)
                for c, zc, is_top in ((a, piece.z0, False), (b, piece.z1, True)):
                    if abs(zc - z0) <= Z_EPS and not is_top:
                        out.bottom.append(c)
                    elif abs(zc - z1) <= Z_EPS and is_top:
                        out.top.append(c)
                    else:
                        inner.setdefault(round(zc, 9), []).append((c, is_top))
                bevels.append(_bevels(patch, flip=is_cut and k == 0))
        why = "split" if spec.kind == "split" else "cap"
        for ends in inner.values():
            out.inside += [InnerEnd(c, why, top) for c, top in _uncancelled(ends)]
        why = _wire_refusal(spec, z0, z1)
        if why is not None:
            refusal = refusal or f"{out.label}: {why}"
        else:
            p = spec.adds[0]
            wire.append(WirePiece(_ruled(p.outer, z0, z1), [_ruled(h, z0, z1) for h in p.holes], p.label))
    b = np.concatenate([x for x in bevels if x.size]) if bevels else np.zeros(0)
    out.bevel_deg = (float(b.min()), float(b.max())) if b.size else None
    out.wire_refusal = refusal
    out.wire = wire if refusal is None else []
    return out


def _uncancelled(ends: list[tuple[Curve, bool]]) -> list[tuple[Curve, bool]]:
    """Curves at one inner height, less those where one piece ends and the next starts on the same
    curve (stacked pieces touch there: no face)."""
    keep = [True] * len(ends)
    for i, (c, top) in enumerate(ends):
        for j in range(i + 1, len(ends)):
            d, other = ends[j]
            if keep[i] and keep[j] and top != other and c.poles.shape == d.poles.shape \
                    and np.allclose(c.poles, d.poles, rtol=0, atol=1e-9):
                keep[i] = keep[j] = False
    return [e for e, k in zip(ends, keep) if k]


def _ruled(patch, z0: float, z1: float) -> RuledSide:
    return RuledSide(_row(patch, z0), _row(patch, z1))


def _wire_refusal(spec, z0: float, z1: float) -> str | None:
    """None if a hot wire cuts this solid exactly in one pass, else why not (one clause)."""
    if spec.kind == "cap":
        return "a contour ends inside it (a capped end): cut it from its sheet with a CNC, not the hot wire"
    if spec.kind == "split":
        return "its contours split or merge inside it: cut it from its sheet with a CNC, not the hot wire"
    if getattr(spec, "cuts", None) or len(spec.adds) != 1:
        return "it has a blind hole (a hole that ends inside the slab): cut it from its sheet with a CNC"
    p = spec.adds[0]
    if abs(p.z0 - z0) > Z_EPS or abs(p.z1 - z1) > Z_EPS:
        return "a side does not run from face to face"
    for patch in [p.outer, *p.holes]:
        if patch.v_degree != 1 or len(patch.poles) != 2:
            return "its sides are curved in z (sides='curved'): a wire cuts ruled sides; build with sides='slanted'"
    return None


def _bevels(patch, flip: bool = False, per_span: int = 8) -> np.ndarray:
    """Side angles from vertical (degrees) along the patch, positive leaning away from the material going up.

    Per v span of a ruled patch (or 8 steps of a curved one), at ``per_span``
    samples per u span: ``atan((C(z_b) - C(z_a)) . n / (z_b - z_a))``, ``n`` the
    in-plane normal away from the material (right of the running direction).
    """
    zs = patch.z_rows() if patch.v_degree == 1 else np.linspace(patch.z0, patch.z1, 9)
    if len(zs) < 2 or patch.z1 - patch.z0 <= Z_EPS:
        return np.zeros(0)
    out = []
    for za, zb in zip(zs[:-1], zs[1:]):
        ca, cb = _row(patch, za), _row(patch, zb)
        u = np.arange(ca.n * per_span) / per_span
        pa, pb = ca.points(u), cb.points(u)
        d = 0.5 * (ca.points(u, 1) + cb.points(u, 1))
        nrm = np.c_[d[:, 1], -d[:, 0]] / np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
        lean = np.einsum("ij,ij->i", pb - pa, nrm) / (zb - za)
        out.append(np.degrees(np.arctan(-lean if flip else lean)))
    return np.concatenate(out)


def part_faces(part) -> list[SlabFaces]:
    """:func:`slab_faces` of every slab of a part, bottom to top."""
    return [slab_faces(s) for s in part.slabs]
