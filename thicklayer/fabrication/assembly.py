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
"""

from __future__ import annotations

from pathlib import Path

from ..kernel.export import label_name, read_xcaf_step, write_step, write_xcaf_step
from ..outputs import FileSet


def _slab_shape(slab):
    from ..build import _slab_shape as shape

    return shape(slab)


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


def write_assembly(path, slabs, assembly_name: str = "part") -> Path:
    """One STEP assembly: a component per slab, named and placed at its height (see the module docstring)."""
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
    for s in slabs:
        local = _moved(_slab_shape(s), -s.z0)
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


def write_split(path, slabs, in_place: bool = False) -> list[Path]:
    """One STEP file per slab (product named after the slab), standing on z = 0 unless ``in_place``.

    The files replace the folder's earlier set as a set (InputError if the folder holds other files)."""
    targets = split_paths(path, slabs)
    with FileSet(split_folder(path)) as fs:
        for s, target in zip(slabs, targets):
            shape = _slab_shape(s)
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
