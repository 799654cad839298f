"""Vertical through holes in slabs (registration dowels): where a slab has material, and the cuts.

The kernel side of :mod:`thicklayer.fabrication.registration`: a slab's
material region at a height (manifold3d cross-sections of its exact side
patches), cylinders cut from its OCCT solids (CadQuery) and from its meshes
and the union body (manifold3d). A cylinder is given as ``(x, y, z_bottom,
length)`` (mm, axis along +z).
"""

from __future__ import annotations

import numpy as np
from manifold3d import CrossSection, Error, JoinType, Manifold, OpType

from ..errors import LoftError, RegistrationError
from .occ import volume as occ_volume
from .union import manifold_arrays, to_manifold

Cylinder = tuple[float, float, float, float]  # x, y, z of the bottom, length (mm)


def slab_region(slab, z: float, per_pole: int = 4) -> CrossSection:
    """Material of the slab at ``z``: the pieces that span it (older plans: minus their cut pieces)."""
    add, cut = [], []
    for spec in slab.plan.specs:
        for piece in spec.adds:
            if piece.z0 - 1e-9 <= z <= piece.z1 + 1e-9:
                polys = [piece.outer.curve_points(z, per_pole)] + [h.curve_points(z, per_pole) for h in piece.holes]
                add.append(CrossSection([np.asarray(p, float) for p in polys]))
        for piece in getattr(spec, "cuts", []):
            if piece.z0 - 1e-9 <= z <= piece.z1 + 1e-9:
                cut.append(CrossSection([np.asarray(piece.outer.curve_points(z, per_pole), float)]))
    reg = CrossSection.batch_boolean(add, OpType.Add) if add else CrossSection()
    if cut:
        reg = reg - CrossSection.batch_boolean(cut, OpType.Add)
    return reg


def allowed_region(slab, diameter: float, wall: float, levels: int = 5) -> CrossSection:
    """Where a hole's centre may go in ``slab``: material through the thickness, ``d/2 + wall`` in."""
    zs = np.linspace(slab.z0, slab.z1, levels)
    reg = None
    for z in zs:
        r = slab_region(slab, float(z), 4)
        reg = r if reg is None else reg ^ r
        if reg.is_empty():
            return reg
    return reg.offset(-(diameter / 2 + wall), JoinType.Round, 2.0, 0)


def cut_solids(solids: list, cylinders: list[Cylinder], radius: float, where: str) -> tuple[list, list[float], float]:
    """Cut the cylinders from CadQuery solids: (the solids after the cut, each one's volume, the volume
    before), volumes in mm^3 by OCCT's adaptive integral. A solid no cylinder's box reaches is kept as
    it is. RegistrationError (naming ``where``) if a cut fails or leaves an invalid solid."""
    import cadquery as cq

    r = radius
    tools = [cq.Solid.makeCylinder(r, length, cq.Vector(x, y, z), cq.Vector(0, 0, 1)) for x, y, z, length in cylinders]
    tool = cq.Compound.makeCompound(tools)
    out, vols, before = [], [], 0.0
    for sol in solids:
        v0 = occ_volume(sol.wrapped, precise=True)
        before += v0
        bb = sol.BoundingBox()
        if not any(bb.xmin - r <= x <= bb.xmax + r and bb.ymin - r <= y <= bb.ymax + r for x, y, _, _ in cylinders):
            out.append(sol)
            vols.append(v0)
            continue
        try:
            cut = sol.cut(tool)
        except Exception as e:  # OCCT's StdFail / Standard_Failure come through as plain exceptions
            raise RegistrationError(f"{where}: cutting the dowel holes failed ({type(e).__name__})",
                                    hint="try another --dowel-diameter or fewer --dowels") from e
        if not cut.isValid():
            raise RegistrationError(f"{where}: cutting the dowel holes left an invalid solid",
                                    hint="try another --dowel-diameter")
        for piece in cut.Solids():
            out.append(piece)
            vols.append(occ_volume(piece.wrapped, precise=True))
    return out, vols, before


def cylinders_body(cylinders: list[Cylinder], radius: float, segments: int) -> Manifold:
    """The union of the cylinders as a manifold3d body, each a prism of ``segments`` sides."""
    cyl = [Manifold.cylinder(length, radius, radius, segments).translate((x, y, z)) for x, y, z, length in cylinders]
    return Manifold.batch_boolean(cyl, OpType.Add)


def drilled_mesh(vertices: np.ndarray, triangles: np.ndarray, tool: Manifold,
                 where: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, triangles) of a closed mesh with ``tool`` cut from it (manifold3d)."""
    return manifold_arrays(to_manifold(vertices, triangles, where) - tool)


def drilled_body(body: Manifold, tool: Manifold | None) -> Manifold:
    """The union body with ``tool`` cut from it (if any); LoftError if the result is not clean."""
    if tool is not None:
        body = body - tool
    if body.status() != Error.NoError:
        raise LoftError(f"cutting the dowel holes from the part's body failed ({body.status().name})",
                        hint="try another --dowel-diameter")
    return body
