"""STEP for fabrication: one assembly with every slab named and placed at its height, or one file per slab.

The assembly (AP214, mm) has one top product, ``assembly_name``, with one
component per slab: the component and the product it instantiates are both
named after the slab (``layer_000``, ...); the product's geometry is the
slab's exact solids moved down to stand on z = 0 (its bottom face), and the
component's placement lifts it back by ``z0``. So a CAD program shows the part
stacked as built, and every slab is also a part of its own that sits on its
bottom face.

With ``split``, every slab goes to its own file (``<stem>_<name>.step`` in the
folder ``<stem>_slabs`` beside the assembly), standing on z = 0 as a CAM
operator loads a plate (``in_place`` keeps the build-frame heights instead).
Every file is written atomically, and the slab files replace an earlier run's
as a set (:class:`~thicklayer.outputs.FileSet`): a run with fewer slabs leaves
none of the old ones, an interrupted run leaves the old set whole.

A slab's product holds one solid per physical piece of the sheet (the
``solids`` of the sheet list): where contours split or merge inside a slab the
builder makes the pieces below and above the step as separate solids that
touch on its plane; they are fused here into one solid (:func:`sheet_solids`),
so a CAD program shows one body where the shop cuts one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..kernel.export import label_name, read_xcaf_step, write_step, write_xcaf_step
from ..outputs import FileSet

#: A fused sheet must hold the volume of the pieces it was fused from this closely (relative, + 1 mm^3):
#: touching pieces only share faces (adaptive integrals 7e-8 to 5e-7 apart on split slabs).
FUSE_REL_TOL = 1e-5
#: Within this (relative) by OCCT's quick Gauss rule the fused volume is taken as it is; the quick rule
#: was 2e-4 to 7e-4 off the adaptive integral on the split slabs of a torus on its side. A fuse that
#: drops or doubles a piece is off by the piece.
QUICK_REL_TOL = 2e-3


@dataclass
class SheetSolids:
    """The solids of one slab as the shop sees them: one per physical piece."""

    solids: list  # TopoDS_Solid
    note: str | None = None  # why touching pieces were left unfused, if they were

    def shape(self):
        """One solid, or a compound of the separate pieces."""
        if len(self.solids) == 1:
            return self.solids[0]
        from OCP.BRep import BRep_Builder
        from OCP.TopoDS import TopoDS_Compound

        comp = TopoDS_Compound()
        b = BRep_Builder()
        b.MakeCompound(comp)
        for s in self.solids:
            b.Add(comp, s)
        return comp


def sheet_solids(slab) -> SheetSolids:
    """The slab's solids with the pieces that touch (a split or merge step inside it) fused into one.

    A slab whose solids are already one per solid of its plan (separate pieces) is returned as it is;
    else all its solids are fused (OCCT, seconds per slab), and the result is kept if every solid is
    valid and they hold the pieces' volume. If not, the pieces stay as they were and ``note`` says so.
    """
    from ..errors import LoftError
    from ..kernel import occ

    shapes = [s.wrapped for s in slab.solids]
    plan = getattr(slab, "plan", None)
    if plan is None or len(shapes) <= max(1, len(plan.specs)):
        return SheetSolids(shapes)
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse

    where = f"{slab.name}: fusing its {len(shapes)} touching pieces"
    try:
        fused = occ.solids_of(occ._boolean(BRepAlgoAPI_Fuse(), shapes[:1], shapes[1:], slab.name))
        if not fused or len(fused) > len(plan.specs):
            raise LoftError(f"it made {len(fused)} solids of {len(plan.specs)} pieces")
        for f in fused:
            occ.check_solid(f, slab.name, "")
        want = float(slab.volume)  # the pieces' volume, from the build
        held = sum(occ.volume(f) for f in fused)
        if abs(held - want) > QUICK_REL_TOL * want:  # OCCT's quick rule may be off: integrate properly
            held = sum(occ.volume(f, precise=True) for f in fused)
        if abs(held - want) > FUSE_REL_TOL * want + 1.0:
            raise LoftError(f"the fused solids hold {held:.6g} mm^3, the pieces {want:.6g} mm^3")
    except LoftError as e:
        return SheetSolids(shapes, f"{where} failed ({e.message}): they are written as {len(shapes)} solids")
    return SheetSolids(fused)


def _shapes(slabs, sheets):
    return [s.shape() for s in sheets] if sheets is not None else [sheet_solids(s).shape() for s in slabs]


def _moved(shape, dz: float):
    """A copy of ``shape`` with its geometry moved by ``dz`` along z (no location left on it)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Trsf, gp_Vec

    from ..errors import ExportError

    t = gp_Trsf()
    t.SetTranslation(gp_Vec(0.0, 0.0, float(dz)))
    mk = BRepBuilderAPI_Transform(shape, t, True)
    if not mk.IsDone():
        raise ExportError(f"could not move a slab by {dz:g} mm for the STEP file")
    return mk.Shape()


def write_assembly(path, slabs, assembly_name: str = "part", sheets: list[SheetSolids] | None = None) -> Path:
    """One STEP assembly: a component per slab, named and placed at its height (see the module docstring).

    ``sheets``: the slabs' :func:`sheet_solids`, if already made (else they are made here).
    """
    from OCP.gp import gp_Trsf, gp_Vec
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.TopLoc import TopLoc_Location
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    top = tool.NewShape()
    TDataStd_Name.Set_s(top, TCollection_ExtendedString(assembly_name))
    for s, shape in zip(slabs, _shapes(slabs, sheets)):
        local = _moved(shape, -s.z0)
        label = tool.AddShape(local, False)
        TDataStd_Name.Set_s(label, TCollection_ExtendedString(s.name))
        t = gp_Trsf()
        t.SetTranslation(gp_Vec(0.0, 0.0, float(s.z0)))
        comp = tool.AddComponent(top, label, TopLoc_Location(t))
        TDataStd_Name.Set_s(comp, TCollection_ExtendedString(s.name))
    tool.UpdateAssemblies()

    return write_xcaf_step(path, doc, "the assembly")


def split_folder(path) -> Path:
    """The folder of :func:`write_split`'s files: ``<stem>_slabs`` beside ``path``."""
    p = Path(path)
    return p.with_name(f"{p.stem}_slabs")


def split_paths(path, slabs) -> list[Path]:
    """Where :func:`write_split` puts each slab: ``<stem>_slabs/<stem>_<name>.step`` beside ``path``."""
    p = Path(path)
    return [split_folder(p) / f"{p.stem}_{s.name}{p.suffix or '.step'}" for s in slabs]


def write_split(path, slabs, in_place: bool = False, sheets: list[SheetSolids] | None = None) -> list[Path]:
    """One STEP file per slab (product named after the slab), standing on z = 0 unless ``in_place``.

    The files replace the folder's earlier set as a set (InputError if the folder holds other files)."""
    targets = split_paths(path, slabs)
    with FileSet(split_folder(path)) as fs:
        for s, target, shape in zip(slabs, targets, _shapes(slabs, sheets)):
            write_step(fs.path(target.name), [(s.name, shape if in_place else _moved(shape, -s.z0))])
    return targets


def read_assembly(path) -> list[dict]:
    """Components of a STEP assembly: name, product name, z offset (mm), and the placed shape."""
    from OCP.TDF import TDF_Label, TDF_LabelSequence
    from OCP.XCAFDoc import XCAFDoc_ShapeTool

    _doc, tool = read_xcaf_step(path)
    name = label_name

    free = TDF_LabelSequence()
    tool.GetFreeShapes(free)
    out = []
    for i in range(1, free.Length() + 1):
        asm = free.Value(i)
        comps = TDF_LabelSequence()
        XCAFDoc_ShapeTool.GetComponents_s(asm, comps, False)
        for j in range(1, comps.Length() + 1):
            comp = comps.Value(j)
            ref = TDF_Label()
            XCAFDoc_ShapeTool.GetReferredShape_s(comp, ref)
            loc = XCAFDoc_ShapeTool.GetLocation_s(comp)
            dz = loc.Transformation().TranslationPart().Z()
            out.append({"assembly": name(asm), "name": name(comp), "product": name(ref), "z": float(dz),
                        "shape": XCAFDoc_ShapeTool.GetShape_s(comp)})
    return out
