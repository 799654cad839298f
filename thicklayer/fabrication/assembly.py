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

from ..kernel.export import moved_z, read_step_assembly, write_step, write_step_assembly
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
        from ..kernel.occ import compound

        return compound(self.solids)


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
    where = f"{slab.name}: fusing its {len(shapes)} touching pieces"
    try:
        fused = occ.solids_of(occ.fuse(shapes, slab.name))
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


def write_assembly(path, slabs, assembly_name: str = "part", sheets: list[SheetSolids] | None = None) -> Path:
    """One STEP assembly: a component per slab, named and placed at its height (see the module docstring).

    ``sheets``: the slabs' :func:`sheet_solids`, if already made (else they are made here).
    """
    return write_step_assembly(path, assembly_name,
                               [(s.name, shape, s.z0) for s, shape in zip(slabs, _shapes(slabs, sheets))])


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
            write_step(fs.path(target.name), [(s.name, shape if in_place else moved_z(shape, -s.z0))])
    return targets


def read_assembly(path) -> list[dict]:
    """Components of a STEP assembly: name, product name, z offset (mm), and the placed shape."""
    return read_step_assembly(path)
