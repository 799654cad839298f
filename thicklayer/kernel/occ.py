"""OCCT calls: B-spline side faces, planar caps, sewing, the optional fuse, checks, BRep transport.

Every call is checked (``IsDone``, ``BRepCheck_Analyzer``, the count and type
of what came out, the volume against the estimate of the sections) and a
failure raises :class:`~thicklayer.errors.LoftError` naming the slab and what
to try. Nothing here is skipped silently.
"""

from __future__ import annotations

import io

import numpy as np
from OCP.BRep import BRep_Tool
from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse
from OCP.BRepBuilderAPI import (
    BRepBuilderAPI_MakeEdge,
    BRepBuilderAPI_MakeFace,
    BRepBuilderAPI_MakeSolid,
    BRepBuilderAPI_MakeWire,
    BRepBuilderAPI_Sewing,
)
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.BRepLib import BRepLib
from OCP.Geom import Geom_BSplineCurve, Geom_BSplineSurface
from OCP.gp import gp_Dir, gp_Pln, gp_Pnt
from OCP.GProp import GProp_GProps
from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
from OCP.TColgp import TColgp_Array1OfPnt, TColgp_Array2OfPnt
from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal
from OCP.TopAbs import TopAbs_SHELL, TopAbs_SOLID
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Shape
from OCP.TopTools import TopTools_ListOfShape

from ..errors import LoftError
from ..planning.patches import PieceSpec, SidePatch, SolidSpec, retry_hint


# -- geometry ----------------------------------------------------------------
def _reals(values) -> TColStd_Array1OfReal:
    a = TColStd_Array1OfReal(1, len(values))
    for i, v in enumerate(values):
        a.SetValue(i + 1, float(v))
    return a


def _ints(values) -> TColStd_Array1OfInteger:
    a = TColStd_Array1OfInteger(1, len(values))
    for i, v in enumerate(values):
        a.SetValue(i + 1, int(v))
    return a


def _knots_mults(full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vals, mults = np.unique(np.asarray(full, float), return_counts=True)
    return vals, mults


def _u_knots(n_u: int):
    return _reals(np.arange(n_u + 1, dtype=float)), _ints(np.ones(n_u + 1, int))


def side_surface(patch: SidePatch) -> Geom_BSplineSurface:
    """The exact B-spline surface of a side patch (periodic in u, clamped in v)."""
    p3 = patch.poles3d()
    n_v, n_u, _ = p3.shape
    poles = TColgp_Array2OfPnt(1, n_u, 1, n_v)
    for j in range(n_v):
        for i in range(n_u):
            x, y, z = p3[j, i]
            poles.SetValue(i + 1, j + 1, gp_Pnt(float(x), float(y), float(z)))
    vk, vm = _knots_mults(patch.v_knots)
    if patch.u_knots is not None:  # closed clamped in u (its first and last columns equal): corners kept
        uv, umult = _knots_mults(patch.u_knots)
        return Geom_BSplineSurface(poles, _reals(uv), _reals(vk), _ints(umult), _ints(vm), patch.u_degree,
                                   patch.v_degree, False, False)
    uk, um = _u_knots(n_u)
    return Geom_BSplineSurface(poles, uk, _reals(vk), um, _ints(vm), patch.u_degree, patch.v_degree,
                               True, False)


def bspline_curve(poles3d: np.ndarray, knots, mults, degree: int, periodic: bool) -> Geom_BSplineCurve:
    """An OCCT B-spline curve on poles (n, 3), distinct knots and their multiplicities, as given
    (for a periodic curve: the n distinct poles and n + 1 knots)."""
    arr = TColgp_Array1OfPnt(1, len(poles3d))
    for i, (x, y, z) in enumerate(poles3d):
        arr.SetValue(i + 1, gp_Pnt(float(x), float(y), float(z)))
    return Geom_BSplineCurve(arr, _reals(knots), _ints(mults), int(degree), bool(periodic))


def section_curve(poles2d: np.ndarray, z: float, u_degree: int, u_knots=None) -> Geom_BSplineCurve:
    """The exact B-spline curve of a section's poles at height ``z``: periodic, or closed clamped
    on ``u_knots`` (a cornered row)."""
    n = len(poles2d)
    p3 = np.column_stack([np.asarray(poles2d, float), np.full(n, float(z))])
    if u_knots is not None:
        vals, mults = _knots_mults(u_knots)
        return bspline_curve(p3, vals, mults, u_degree, False)
    return bspline_curve(p3, np.arange(n + 1, dtype=float), np.ones(n + 1, int), u_degree, True)


def _wire(patch: SidePatch, top: bool):
    z = patch.z1 if top else patch.z0
    edge = BRepBuilderAPI_MakeEdge(section_curve(patch.row(z), z, patch.u_degree, patch.u_knots))
    if not edge.IsDone():
        raise LoftError(f"could not make the section edge at z = {z:g} mm")
    wire = BRepBuilderAPI_MakeWire(edge.Edge())
    if not wire.IsDone():
        raise LoftError(f"could not make the section wire at z = {z:g} mm")
    return wire.Wire()


def _cap(piece: PieceSpec, top: bool):
    z = piece.z1 if top else piece.z0
    plane = gp_Pln(gp_Pnt(0.0, 0.0, z), gp_Dir(0.0, 0.0, 1.0))
    mk = BRepBuilderAPI_MakeFace(plane, _wire(piece.outer, top), True)
    for h in piece.holes:
        mk.Add(_wire(h, top))
    if not mk.IsDone():
        raise LoftError(f"{piece.label}: could not make the flat cap at z = {z:g} mm")
    return mk.Face()


def _side_face(patch: SidePatch, tol: float):
    mk = BRepBuilderAPI_MakeFace(side_surface(patch), tol)
    if not mk.IsDone():
        raise LoftError(f"could not make a side face between z = {patch.z0:g} and {patch.z1:g} mm")
    return mk.Face()


# -- checks ------------------------------------------------------------------
def volume(shape: TopoDS_Shape, precise: bool = False) -> float:
    """Volume (mm^3). OCCT's default Gauss rule is fast but can be off by a few tenths of a
    percent on B-spline faces with many knot spans; ``precise`` integrates adaptively to 1e-7."""
    g = GProp_GProps()
    if precise:
        BRepGProp.VolumeProperties_s(shape, g, 1e-7, True)
    else:
        BRepGProp.VolumeProperties_s(shape, g)
    return float(g.Mass())


def _count(shape: TopoDS_Shape, kind) -> int:
    ex = TopExp_Explorer(shape, kind)
    n = 0
    while ex.More():
        n += 1
        ex.Next()
    return n


def solids_of(shape: TopoDS_Shape) -> list:
    out = []
    ex = TopExp_Explorer(shape, TopAbs_SOLID)
    while ex.More():
        out.append(TopoDS.Solid_s(ex.Current()))
        ex.Next()
    return out


def check_solid(shape: TopoDS_Shape, where: str, hint: str) -> float:
    """Valid, one closed solid, positive volume; returns the volume (mm^3)."""
    if shape.IsNull():
        raise LoftError(f"{where}: the kernel returned nothing", hint=hint)
    if _count(shape, TopAbs_SOLID) != 1:
        raise LoftError(f"{where}: expected exactly one solid, the kernel made {_count(shape, TopAbs_SOLID)}",
                        hint=hint)
    if not BRepCheck_Analyzer(shape).IsValid():
        raise LoftError(f"{where}: the kernel made an invalid solid", hint=hint)
    for sh in _shells(shape):
        if not BRep_Tool.IsClosed_s(sh):
            raise LoftError(f"{where}: the solid's shell is not closed", hint=hint)
    v = volume(shape)
    if not v > 0:
        raise LoftError(f"{where}: the solid has volume {v:g} mm^3 (inside out or empty)", hint=hint)
    return v


def _shells(shape):
    ex = TopExp_Explorer(shape, TopAbs_SHELL)
    while ex.More():
        yield TopoDS.Shell_s(ex.Current())
        ex.Next()


# -- solids ------------------------------------------------------------------
def piece_solid(piece: PieceSpec, sew_tolerance: float, rel_tol: float, abs_tol: float):
    """Sew a piece's side faces and flat caps into a solid and check it.

    The kernel's volume must match the exact volume of the piece as specified
    (``PieceSpec.volume``, integrated from the B-spline sides) within
    ``rel_tol`` (plus ``abs_tol`` mm^3): a face built inside out or a shell
    sewn wrong shows there.
    """
    hint = retry_hint([piece], "another layer height, or check the contours of this layer")
    sew = BRepBuilderAPI_Sewing(sew_tolerance)
    for patch in [piece.outer, *piece.holes]:
        sew.Add(_side_face(patch, sew_tolerance))
    sew.Add(_cap(piece, top=False))
    sew.Add(_cap(piece, top=True))
    sew.Perform()
    shells = list(_shells(sew.SewedShape()))
    if len(shells) != 1:
        raise LoftError(f"{piece.label}: sewing the sides and caps gave {len(shells)} shells, not one",
                        hint=hint)
    mk = BRepBuilderAPI_MakeSolid(shells[0])
    if not mk.IsDone():
        raise LoftError(f"{piece.label}: could not close the sewn shell into a solid", hint=hint)
    solid = mk.Solid()
    if not BRepLib.OrientClosedSolid_s(solid) or volume(solid) < 0:
        # OrientClosedSolid can leave a closed shell inward (its classification point fell on
        # the wrong side); a closed shell whose volume is negative is simply reversed
        solid = TopoDS.Solid_s(solid.Reversed())
    v = check_solid(solid, piece.label, hint)
    expected = piece.volume()
    if abs(v - expected) > rel_tol * abs(expected) + abs_tol:  # OCCT's quick rule may be off: integrate properly
        v = volume(solid, precise=True)
    if abs(v - expected) > rel_tol * abs(expected) + abs_tol:
        raise LoftError(f"{piece.label}: kernel volume {v:.6g} mm^3 differs from the volume of its "
                        f"B-spline sides {expected:.6g} mm^3 by {100 * (v / expected - 1):+.2f} %", hint=hint)
    return solid


def _boolean(op, shapes: list, tools: list, where: str):
    args, tls = TopTools_ListOfShape(), TopTools_ListOfShape()
    for s in shapes:
        args.Append(s)
    for t in tools:
        tls.Append(t)
    op.SetArguments(args)
    op.SetTools(tls)
    op.SetFuzzyValue(1e-6)
    op.SetRunParallel(False)
    op.Build()
    if not op.IsDone():
        raise LoftError(f"{where}: the boolean operation failed",
                        hint="try another layer height or z_start so the planes miss the split")
    unify = ShapeUpgrade_UnifySameDomain(op.Shape(), True, True, False)
    unify.Build()
    return unify.Shape()


def spec_solid(spec: SolidSpec, sew_tolerance: float, rel_tol: float, abs_tol: float,
               fuse: bool = False) -> list:
    """The solid(s) of one SolidSpec, each with its volume (mm^3), every piece built and checked.

    The pieces only touch, on planes (where contours split or merge, where a
    hole ends); with ``fuse=False`` they are returned as separate solids, each
    with the exact volume of its specification (an OCCT fuse of B-spline
    solids takes seconds per slab), else fused into one (volume by OCCT's
    adaptive integral, checked against the pieces').
    """
    solids = [piece_solid(p, sew_tolerance, rel_tol, abs_tol) for p in spec.adds]
    vols = [p.volume() for p in spec.adds]
    if getattr(spec, "fuse_overlapping", False):
        return [fused_solid(spec, solids, vols, abs_tol)]
    if len(solids) == 1 or not fuse:
        return list(zip(solids, vols))
    shape = _boolean(BRepAlgoAPI_Fuse(), solids[:1], solids[1:], spec.label)
    out = solids_of(shape)
    if not out:
        raise LoftError(f"{spec.label}: fusing its pieces left nothing", hint="use fuse_splits=False")
    fused = []
    for s in out:
        check_solid(s, spec.label, "use fuse_splits=False")
        fused.append(volume(s, precise=True))
    if abs(sum(fused) - sum(vols)) > rel_tol * sum(vols) + abs_tol:
        raise LoftError(f"{spec.label}: fusing its pieces gave {sum(fused):.6g} mm^3, they hold "
                        f"{sum(vols):.6g} mm^3", hint="use fuse_splits=False")
    return list(zip(out, fused))


def fused_solid(spec: SolidSpec, solids: list, vols: list[float], abs_tol: float):
    """The one solid of pieces that overlap (:class:`thicklayer.kernel.plan.FusedSpec`) with its
    volume (adaptive integral): valid, one solid, between the largest piece's volume and their sum
    (the volume is checked against the mesh union's where the mesh is made, kernel.slabs)."""
    hint = "the contour inside the slab is left out"
    shape = _boolean(BRepAlgoAPI_Fuse(), solids[:1], solids[1:], spec.label)
    out = solids_of(shape)
    if len(out) != 1:
        raise LoftError(f"{spec.label}: fusing its pieces made {len(out)} solids, not one", hint=hint)
    check_solid(out[0], spec.label, hint)
    v = volume(out[0], precise=True)
    if not max(vols) - abs_tol <= v <= sum(vols) + abs_tol:
        raise LoftError(f"{spec.label}: fusing its pieces gave {v:.6g} mm^3, outside [{max(vols):.6g}, "
                        f"{sum(vols):.6g}] mm^3", hint=hint)
    return out[0], v


def fuse(shapes: list, where: str):
    """OCCT fuse of ``shapes`` (the first against the rest; see :func:`_boolean`); LoftError naming
    ``where`` if it fails."""
    return _boolean(BRepAlgoAPI_Fuse(), shapes[:1], shapes[1:], where)


def compound(shapes: list):
    """One shape of ``shapes``: the shape itself if it is alone, else a compound holding them."""
    if len(shapes) == 1:
        return shapes[0]
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    comp = TopoDS_Compound()
    b = BRep_Builder()
    b.MakeCompound(comp)
    for s in shapes:
        b.Add(comp, s)
    return comp


def cq_solids(shapes: list) -> list:
    """CadQuery ``Solid`` wrappers of OCCT solids."""
    import cadquery as cq

    return [cq.Solid(s) for s in shapes]


# -- transport -------------------------------------------------------------------
def to_bytes(shape: TopoDS_Shape) -> bytes:
    from OCP.BinTools import BinTools

    buf = io.BytesIO()
    BinTools.Write_s(shape, buf)
    return buf.getvalue()


def from_bytes(data: bytes) -> TopoDS_Shape:
    from OCP.BinTools import BinTools

    shape = TopoDS_Shape()
    BinTools.Read_s(shape, io.BytesIO(data))
    return shape
