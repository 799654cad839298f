"""Writing parts: STEP (AP214, mm, exact B-spline slabs, one named shape per slab), STL, 3MF.

Every output is written atomically by :func:`thicklayer.outputs.atomic_write`:
to a temporary file beside the target, flushed to disk, then renamed over it,
so a reader never sees half a file and a failed export leaves any previous file
as it was. Each file carries the :data:`~thicklayer.outputs.MARKER` in its header
(STEP originating system, STL header, 3MF ``Application`` metadata), by which
the command line knows a file it may replace.
"""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

import numpy as np

from ..errors import ExportError
from ..outputs import MARKER, atomic_write

__all__ = ["atomic_write", "write_step", "slab_document", "write_xcaf_step", "write_xcaf_file", "read_xcaf_step", "read_step", "write_stl",
           "write_3mf", "read_3mf", "label_name", "moved_z", "write_step_assembly", "read_step_assembly"]


# -- STEP -----------------------------------------------------------------------
def write_step(path, named_shapes: list[tuple[str, object]]) -> Path:
    """STEP AP214 in mm: one product per (name, TopoDS shape), exact geometry as built."""
    return write_xcaf_step(path, slab_document(named_shapes), "the slabs")


def slab_document(named_shapes: list[tuple[str, object]]):
    """An XCAF document of one free shape per (name, TopoDS shape), each labelled with its name."""
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    for name, shape in named_shapes:
        label = tool.AddShape(shape, False)
        TDataStd_Name.Set_s(label, TCollection_ExtendedString(name))
    return doc


def write_xcaf_step(path, doc, what: str) -> Path:
    """Write an XCAF document as STEP AP214 in mm, names kept, atomically; ``what`` names it in errors."""
    return atomic_write(path, lambda tmp: write_xcaf_file(doc, tmp, path, what))


def write_xcaf_file(doc, tmp, path, what: str) -> None:
    """Write an XCAF document as STEP AP214 in mm to ``tmp`` as it is (not atomically); ``path`` and
    ``what`` name it in errors."""
    from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static
    from OCP.STEPCAFControl import STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_AsIs
    from OCP.TCollection import TCollection_HAsciiString

    Interface_Static.SetCVal_s("write.step.schema", "AP214IS")
    Interface_Static.SetCVal_s("write.step.unit", "MM")
    Interface_Static.SetIVal_s("write.precision.mode", 0)
    writer = STEPCAFControl_Writer()
    writer.SetNameMode(True)
    if not writer.Transfer(doc, STEPControl_AsIs):
        raise ExportError(f"{path}: the STEP translator refused {what}")
    header = APIHeaderSection_MakeHeader(writer.ChangeWriter().Model())
    header.SetOriginatingSystem(TCollection_HAsciiString(MARKER))
    header.SetAuthorisation(TCollection_HAsciiString(MARKER))
    if writer.Write(str(tmp)) != IFSelect_RetDone:
        raise ExportError(f"{path}: the STEP writer failed")


def read_xcaf_step(path):
    """Read a STEP file into an XCAF document, names kept; returns (document, shape tool)."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPCAFControl import STEPCAFControl_Reader
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    reader = STEPCAFControl_Reader()
    reader.SetNameMode(True)
    if reader.ReadFile(str(path)) != IFSelect_RetDone:
        raise ExportError(f"{path}: not a readable STEP file")
    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    if not reader.Transfer(doc):
        raise ExportError(f"{path}: could not translate the STEP file")
    return doc, XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())


def label_name(label) -> str:
    """The TDataStd_Name of an XCAF label ("" if it has none)."""
    from OCP.TDataStd import TDataStd_Name

    name = TDataStd_Name()
    return name.Get().ToExtString() if label.FindAttribute(TDataStd_Name.GetID_s(), name) else ""


def read_step(path) -> list[tuple[str, object]]:
    """(name, TopoDS shape) of every top-level product of a STEP file."""
    from OCP.TDF import TDF_LabelSequence

    _doc, tool = read_xcaf_step(path)
    labels = TDF_LabelSequence()
    tool.GetFreeShapes(labels)
    return [(label_name(labels.Value(i)), tool.GetShape_s(labels.Value(i)))
            for i in range(1, labels.Length() + 1)]


def moved_z(shape, dz: float):
    """A copy of ``shape`` with its geometry moved by ``dz`` along z (no location left on it)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Trsf, gp_Vec

    t = gp_Trsf()
    t.SetTranslation(gp_Vec(0.0, 0.0, float(dz)))
    mk = BRepBuilderAPI_Transform(shape, t, True)
    if not mk.IsDone():
        raise ExportError(f"could not move a slab by {dz:g} mm for the STEP file")
    return mk.Shape()


def write_step_assembly(path, assembly_name: str, components: list[tuple[str, object, float]]) -> Path:
    """One STEP assembly (AP214, mm) named ``assembly_name``, atomically: per (name, shape, z0), a
    product of that name holding ``shape`` moved down by ``z0``, and a component of that name placing
    it back up by ``z0``."""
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
    for name, shape, z0 in components:
        local = moved_z(shape, -z0)
        label = tool.AddShape(local, False)
        TDataStd_Name.Set_s(label, TCollection_ExtendedString(name))
        t = gp_Trsf()
        t.SetTranslation(gp_Vec(0.0, 0.0, float(z0)))
        comp = tool.AddComponent(top, label, TopLoc_Location(t))
        TDataStd_Name.Set_s(comp, TCollection_ExtendedString(name))
    tool.UpdateAssemblies()

    return write_xcaf_step(path, doc, "the assembly")


def read_step_assembly(path) -> list[dict]:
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


# -- meshes ---------------------------------------------------------------------
def write_stl(path, vertices: np.ndarray, triangles: np.ndarray) -> Path:
    """Binary STL (mm) of a closed outward mesh."""
    v = np.asarray(vertices, float)
    f = np.asarray(triangles, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    rec = np.zeros(len(f), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]))
    rec["n"] = n
    rec["v"] = np.stack([a, b, c], axis=1)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(f"{MARKER} part, mm".encode().ljust(80, b" "))
            fh.write(struct.pack("<I", len(f)))
            fh.write(rec.tobytes())

    return atomic_write(path, write)


_CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>
"""
_RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
<Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>
"""


def write_3mf(path, vertices: np.ndarray, triangles: np.ndarray, name: str = "part") -> Path:
    """3MF (core spec, unit millimeter) with one mesh object."""
    v = np.asarray(vertices, float)
    f = np.asarray(triangles, np.int64)
    vx = "".join(f'<vertex x="{x:.9g}" y="{y:.9g}" z="{z:.9g}"/>' for x, y, z in v)
    tx = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in f)
    model = ('<?xml version="1.0" encoding="UTF-8"?>\n'
             '<model unit="millimeter" xml:lang="en-US" '
             'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">\n'
             f'<metadata name="Application">{MARKER}</metadata>\n'
             f'<resources><object id="1" type="model" name="{name}"><mesh>'
             f'<vertices>{vx}</vertices><triangles>{tx}</triangles></mesh></object></resources>\n'
             '<build><item objectid="1"/></build>\n</model>\n')

    def write(tmp: Path) -> None:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("[Content_Types].xml", _CONTENT_TYPES)
            z.writestr("_rels/.rels", _RELS)
            z.writestr("3D/3dmodel.model", model)

    return atomic_write(path, write)


def read_3mf(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, triangles) of every mesh object of a 3MF file, concatenated."""
    import xml.etree.ElementTree as ET

    ns = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("3D/3dmodel.model"))
    verts, tris, base = [], [], 0
    for mesh in root.iter(f"{{{ns['m']}}}mesh"):
        v = np.array([[float(e.get(k)) for k in "xyz"] for e in mesh.iter(f"{{{ns['m']}}}vertex")])
        t = np.array([[int(e.get(k)) for k in ("v1", "v2", "v3")] for e in mesh.iter(f"{{{ns['m']}}}triangle")])
        verts.append(v)
        tris.append(t + base)
        base += len(v)
    return np.vstack(verts), np.vstack(tris)
