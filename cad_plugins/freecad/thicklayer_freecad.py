"""ThickLayer inside FreeCAD: cloud -> contours -> a document of slabs -> STEP (and .FCStd).

Runs in FreeCAD's own Python (FreeCAD 0.20.2 on Debian: Python 3.11, numpy 1.24,
scipy 1.10). Reading and slicing are :mod:`thicklayer.core` (pure numpy/scipy);
every piece of geometry is made with FreeCAD's ``Part`` module: the contours
are ``Part.BSplineCurve`` built from their poles and knots (periodic, exact, no
re-approximation), the slab sides ``Part.makeLoft`` through them. CadQuery and
OCP are never imported in FreeCAD's process.

Frame: the document is in the cloud file's own frame and mm (the build frame is
mapped back with ``Cloud.to_input_frame``, a rigid motion applied to the poles,
so curves stay exact), so the slabs sit on a Points object made from the same file.

Use it through ``ThickLayer.FCMacro`` (GUI, or ``freecadcmd`` with the
``THICKLAYER_*`` environment variables); :func:`build_document` is the same
without any user interface.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

import FreeCAD
import numpy as np
import Part

from thicklayer.core.contours import point_in_polygon
from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.core.slicer import Slicer, plane_heights
from thicklayer.core.types import Cloud, Contour
from thicklayer.errors import InputError, LoftError, ThickLayerError

SIDES = ("vertical", "slanted", "curved")
UNITS = ("mm", "cm", "m", "in")

#: Environment variables of the headless macro, and what each holds.
ENVIRONMENT = {
    "THICKLAYER_CLOUD": "cloud file to read (required)",
    "THICKLAYER_OUT": "STEP file to write; the .FCStd document is saved beside it (required)",
    "THICKLAYER_LAYER_HEIGHT": "slab thickness, mm",
    "THICKLAYER_LAYERS": "number of slabs (instead of THICKLAYER_LAYER_HEIGHT)",
    "THICKLAYER_SIDES": "vertical | slanted | curved (default slanted)",
    "THICKLAYER_UNITS": "mm | cm | m | in, units of the file (default mm)",
    "THICKLAYER_AXIS": "build direction in the file's frame (default z)",
    "THICKLAYER_PATH": "folder holding the thicklayer package (optional)",
}

#: Slab colours, cycled (r, g, b in [0, 1]).
COLOURS = ((0.85, 0.65, 0.40), (0.55, 0.70, 0.85), (0.60, 0.80, 0.55), (0.85, 0.55, 0.55))


@dataclass
class Settings:
    """What to build.

    Attributes
    ----------
    layer_height : float, mm, or None
        Slab thickness (give this or ``layers``).
    layers : int or None
        Number of slabs over the part's height.
    sides : {"vertical", "slanted", "curved"}
    units : {"mm", "cm", "m", "in"}
        Units of the cloud's coordinates.
    axis : str
        Build direction in the cloud's frame (``"z"``, ``"-y"``, ``"0,1,0"``).
    curved_sections : int
        Contours sliced inside each slab for ``sides="curved"`` (1: mid-height).
    """

    layer_height: float | None = None
    layers: int | None = None
    sides: str = "slanted"
    units: str = "mm"
    axis: str = "z"
    curved_sections: int = 1

    def check(self) -> "Settings":
        if self.sides not in SIDES:
            raise InputError(f"sides must be one of {', '.join(SIDES)}, got {self.sides!r}")
        if self.units not in UNITS:
            raise InputError(f"units must be one of {', '.join(UNITS)}, got {self.units!r}")
        if (self.layer_height is None) == (self.layers is None):
            raise InputError("give a layer height (mm) or a number of layers, one of them")
        return self


def settings_from_env(env=None) -> tuple[str, str, Settings]:
    """Cloud path, STEP path and :class:`Settings` from ``THICKLAYER_*`` variables (see ``ENVIRONMENT``)."""
    env = os.environ if env is None else env
    cloud, out = env.get("THICKLAYER_CLOUD", ""), env.get("THICKLAYER_OUT", "")
    if not cloud:
        raise InputError("THICKLAYER_CLOUD is not set", hint="set it to the cloud file to slice")
    if not out:
        raise InputError("THICKLAYER_OUT is not set", hint="set it to the STEP file to write, e.g. part.step")
    if not out.lower().endswith((".step", ".stp")):
        raise InputError(f"THICKLAYER_OUT={out!r} is not a STEP file name", hint="end it in .step or .stp")

    def number(name, kind):
        text = env.get(name, "").strip()
        if not text:
            return None
        try:
            return kind(text)
        except ValueError:
            raise InputError(f"{name}={text!r} is not a {'whole ' if kind is int else ''}number") from None

    s = Settings(layer_height=number("THICKLAYER_LAYER_HEIGHT", float), layers=number("THICKLAYER_LAYERS", int),
                 sides=env.get("THICKLAYER_SIDES", "slanted").strip().lower() or "slanted",
                 units=env.get("THICKLAYER_UNITS", "mm").strip().lower() or "mm",
                 axis=env.get("THICKLAYER_AXIS", "z").strip() or "z")
    if s.layer_height is None and s.layers is None:
        raise InputError("set THICKLAYER_LAYER_HEIGHT (mm) or THICKLAYER_LAYERS")
    return cloud, out, s.check()


# ---------------------------------------------------------------------------
# curves
# ---------------------------------------------------------------------------

def bspline_curve(contour: Contour, z: float, cloud: Cloud) -> Part.BSplineCurve:
    """The contour at height ``z`` (build frame) as an exact ``Part.BSplineCurve`` in the input frame.

    A closed contour becomes a periodic curve on its distinct poles with the knots
    of its domain (all of multiplicity 1); an open one a clamped curve. Moving the
    poles rigidly to the input frame moves the curve exactly.
    """
    k = int(contour.degree)
    poles2 = contour.poles
    n = len(poles2)
    p3 = cloud.to_input_frame(np.column_stack([poles2, np.full(n, float(z))]))
    poles = [FreeCAD.Vector(*map(float, p)) for p in p3]
    curve = Part.BSplineCurve()
    if contour.closed:
        knots = [float(v) for v in np.asarray(contour.knots, float)[k:k + n + 1]]
        curve.buildFromPolesMultsKnots(poles, [1] * (n + 1), knots, True, k)
    else:
        knots, mults = np.unique(np.asarray(contour.knots, float), return_counts=True)
        curve.buildFromPolesMultsKnots(poles, [int(m) for m in mults], [float(v) for v in knots], False, k)
    return curve


def contour_wire(contour: Contour, z: float, cloud: Cloud) -> Part.Wire:
    return Part.Wire([bspline_curve(contour, z, cloud).toShape()])


# ---------------------------------------------------------------------------
# planning: which contours loft together (simple overlap pairing)
# ---------------------------------------------------------------------------

@dataclass
class Loft:
    """Sections ``[(z, contour), ...]`` (build frame, increasing z) lofted into one solid."""

    sections: list
    ruled: bool


@dataclass
class SolidPlan:
    """One solid of a slab: the union of ``adds`` minus the union of ``cuts``."""

    adds: list
    cuts: list = field(default_factory=list)


@dataclass
class SlabPlan:
    index: int
    z0: float
    z1: float
    solids: list
    contours: list  # [(z, contour), ...] shown in the layer's group

    @property
    def name(self) -> str:
        return f"layer_{self.index:03d}"


def _polygon(contour: Contour) -> np.ndarray:
    return contour.sample(256)


def overlaps(a: Contour, b: Contour) -> bool:
    """Do the regions of two closed contours (seen from +z) overlap?"""
    pa, pb = _polygon(a), _polygon(b)
    return bool(point_in_polygon(pa, pb).any() or point_in_polygon(pb, pa).any())


def slab_bounds(zmin: float, zmax: float, s: Settings) -> np.ndarray:
    """Slab boundary heights ``zmin + i h`` (i = 0..N), each from its integer index."""
    mids = plane_heights(zmin, zmax, s.layer_height, s.layers)
    h = (mids[1] - mids[0]) if len(mids) > 1 else 2 * (mids[0] - zmin)
    return zmin + np.arange(len(mids) + 1) * h


def section_heights(z0: float, z1: float, sides: str, curved_sections: int) -> list[float]:
    if sides == "vertical":
        return [0.5 * (z0 + z1)]
    if sides == "slanted":
        return [z0, z1]
    m = int(curved_sections)
    return [z0 + (z1 - z0) * j / (m + 1) for j in range(m + 2)]


def _components(planes: list[list[Contour]]) -> list[list[tuple[int, int]]]:
    """Groups of (plane, contour) linked by overlap between consecutive planes."""
    nodes = [(p, i) for p, cs in enumerate(planes) for i in range(len(cs))]
    parent = {n: n for n in nodes}

    def root(n):
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for p in range(len(planes) - 1):
        for i, a in enumerate(planes[p]):
            for j, b in enumerate(planes[p + 1]):
                if overlaps(a, b):
                    parent[root((p, i))] = root((p + 1, j))
    groups: dict = {}
    for n in nodes:
        groups.setdefault(root(n), []).append(n)
    return list(groups.values())


def _group_lofts(group, planes, zs, sides) -> list[Loft]:
    """The lofts of one overlap group: a chain when it is one contour per plane, else pairwise."""
    per_plane = {}
    for p, i in group:
        per_plane.setdefault(p, []).append(planes[p][i])
    if len(zs) == 1:  # vertical: the mid-height contour over the whole slab (z0, z1 set by the caller)
        return [Loft([(None, c), (None, c)], True) for c in per_plane[0]]
    if len(per_plane) == len(zs) and all(len(v) == 1 for v in per_plane.values()):
        return [Loft([(zs[p], per_plane[p][0]) for p in range(len(zs))], sides == "slanted")]
    lofts = []
    for p in range(len(zs) - 1):
        lower, upper = per_plane.get(p, []), per_plane.get(p + 1, [])
        paired_u = set()
        for a in lower:
            partners = [j for j, b in enumerate(upper) if overlaps(a, b)]
            paired_u.update(partners)
            for j in partners:
                lofts.append(Loft([(zs[p], a), (zs[p + 1], upper[j])], True))
            if not partners:  # the contour ends inside this interval: a flat top half-way up
                lofts.append(Loft([(zs[p], a), (0.5 * (zs[p] + zs[p + 1]), a)], True))
        for j, b in enumerate(upper):
            if j not in paired_u:
                lofts.append(Loft([(0.5 * (zs[p] + zs[p + 1]), b), (zs[p + 1], b)], True))
    return lofts


def plan_slabs(slicer: Slicer, s: Settings, progress=None) -> list[SlabPlan]:
    """Slice every height the slabs need (once each) and pair the contours up."""
    z = slicer.cloud.points[:, 2]
    bounds = slab_bounds(float(z.min()), float(z.max()), s)
    per_slab = [section_heights(bounds[i], bounds[i + 1], s.sides, s.curved_sections)
                for i in range(len(bounds) - 1)]
    heights = sorted({float(v) for zs in per_slab for v in zs})
    layers = {float(L.z): L for L in slicer.slice_at(heights)}
    plans = []
    for i, zs in enumerate(per_slab):
        z0, z1 = float(bounds[i]), float(bounds[i + 1])
        closed = [[c for c in layers[float(v)].contours if c.closed] for v in zs]
        solids = []
        for want_hole in (False, True):
            planes = [[c for c in cs if c.hole == want_hole] for cs in closed]
            for group in _components(planes):
                lofts = _group_lofts(group, planes, zs, s.sides)
                if len(zs) == 1:
                    lofts = [Loft([(z0, lf.sections[0][1]), (z1, lf.sections[1][1])], True) for lf in lofts]
                if want_hole:
                    _attach_hole(solids, group, planes, lofts)
                else:
                    solids.append(SolidPlan(lofts))
        plans.append(SlabPlan(i, z0, z1, solids,
                              [(float(v), c) for v, cs in zip(zs, closed) for c in cs]))
        if progress:
            progress("plan", i + 1, len(per_slab))
    return plans


def _attach_hole(solids: list[SolidPlan], group, planes, lofts) -> None:
    """Give a hole's lofts to the solid whose outer contours overlap it."""
    p, i = group[0]
    hole = planes[p][i]
    for sp in solids:
        if any(overlaps(hole, c) for lf in sp.adds for _, c in lf.sections):
            sp.cuts.extend(lofts)
            return


# ---------------------------------------------------------------------------
# solids
# ---------------------------------------------------------------------------

def loft_solid(loft: Loft, cloud: Cloud, where: str) -> Part.Shape:
    wires = [contour_wire(c, z, cloud) for z, c in loft.sections]
    for (z, _), w in zip(loft.sections, wires):
        if not Part.Face(w).isValid():
            raise LoftError(f"{where}: the contour at z = {z:.2f} mm (build frame) crosses itself",
                            hint="try another layer height, or a larger pole spacing to smooth the contours")
    try:
        shape = Part.makeLoft(wires, True, loft.ruled, False)
    except Exception as exc:  # Part.OCCError and friends
        raise LoftError(f"{where}: FreeCAD's loft failed ({exc})",
                        hint="try sides='slanted' or another layer height") from None
    solids = shape.Solids
    if len(solids) != 1 or not solids[0].isValid():
        raise LoftError(f"{where}: the loft is not one valid solid ({len(solids)} solids)",
                        hint="try sides='slanted' or another layer height")
    return solids[0]


def plan_solids(plan: SolidPlan, cloud: Cloud, where: str) -> list[Part.Shape]:
    """The solid(s) of one SolidPlan: lofts fused, holes cut."""
    adds = [loft_solid(lf, cloud, where) for lf in plan.adds]
    shape = adds[0] if len(adds) == 1 else adds[0].fuse(adds[1:]).removeSplitter()
    if plan.cuts:
        cuts = [loft_solid(lf, cloud, where + " (hole)") for lf in plan.cuts]
        shape = shape.cut(cuts).removeSplitter()
    out = list(shape.Solids)
    if not out or not all(s.isValid() for s in out):
        raise LoftError(f"{where}: the union of lofts is empty or invalid", hint="try another layer height")
    return out


@dataclass
class Report:
    """What :func:`build_document` made."""

    layers: int = 0
    solids: int = 0
    contours: int = 0
    objects: list = field(default_factory=list)  # the slab features, in order
    seconds: float = 0.0


def build_document(doc, cloud: Cloud, s: Settings, progress=None) -> Report:
    """Slice ``cloud`` and add a group per layer (contour wires and slab solids) to ``doc``."""
    t = time.perf_counter()
    s.check()
    plans = plan_slabs(Slicer(cloud), s, progress)
    rep = Report(layers=len(plans))
    for plan in plans:
        group = doc.addObject("App::DocumentObjectGroup", plan.name)
        for k, (z, c) in enumerate(plan.contours):
            obj = doc.addObject("Part::Feature", f"{plan.name}_contour_{k:02d}")
            obj.Shape = contour_wire(c, z, cloud)
            obj.Label = f"{plan.name}_contour_{k:02d} (z={z:.2f} mm{', hole' if c.hole else ''})"
            group.addObject(obj)
            rep.contours += 1
        n = 0
        for sp in plan.solids:
            for solid in plan_solids(sp, cloud, f"{plan.name} ({plan.z0:.2f}-{plan.z1:.2f} mm)"):
                obj = doc.addObject("Part::Feature", f"{plan.name}_slab_{n}")
                obj.Shape = solid
                group.addObject(obj)
                if FreeCAD.GuiUp:
                    obj.ViewObject.ShapeColor = COLOURS[plan.index % len(COLOURS)]
                rep.objects.append(obj)
                n += 1
        rep.solids += n
        if progress:
            progress("slabs", plan.index + 1, len(plans))
    doc.recompute()
    rep.seconds = time.perf_counter() - t
    return rep


def export_step(report: Report, step_path: str) -> str:
    """Write the slab solids (named ``layer_000_slab_0``, ...) to STEP; returns the absolute path."""
    import Import

    if not report.objects:
        raise ThickLayerError("no slab was made: every layer came out empty",
                              hint="check the units and axis, or use a smaller layer height")
    step_path = os.path.abspath(step_path)
    folder = os.path.dirname(step_path)
    if not os.path.isdir(folder):
        raise ThickLayerError(f"cannot write {step_path}: folder {folder} does not exist")
    Import.export(report.objects, step_path)
    if not os.path.isfile(step_path) or os.path.getsize(step_path) == 0:
        raise ThickLayerError(f"FreeCAD did not write {step_path}")
    return step_path


def save_beside(doc, step_path: str) -> str:
    """Save ``doc`` as the ``.FCStd`` beside the STEP file; returns its path."""
    fcstd = os.path.splitext(os.path.abspath(step_path))[0] + ".FCStd"
    doc.saveAs(fcstd)
    return fcstd


# ---------------------------------------------------------------------------
# entry points
# ---------------------------------------------------------------------------

def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def run_headless(env=None) -> int:
    """The ``freecadcmd`` path: inputs from the environment, one line out, exit code back."""
    try:
        cloud_path, out, s = settings_from_env(env)
        cloud = read_cloud(cloud_path, units=s.units, axis=s.axis)
        doc = FreeCAD.newDocument("ThickLayer")
        rep = build_document(doc, cloud, s)
        export_step(rep, out)
        fcstd = save_beside(doc, out)
    except Exception as exc:
        name = "" if isinstance(exc, ThickLayerError) else f"{type(exc).__name__}: "
        sys.stdout.write(f"ThickLayer: error: {name}{_one_line(exc)}\n")
        return 1
    sys.stdout.write(f"ThickLayer: wrote {out} and {fcstd}: {rep.solids} solids in {rep.layers} layers, "
                     f"{rep.contours} contours, {s.sides} sides, in {rep.seconds:.1f} s\n")
    return 0


def main(found: str | None = None) -> None:
    """Entry point of ``ThickLayer.FCMacro``: the dialog in the GUI, the environment in ``freecadcmd``."""
    if FreeCAD.GuiUp and not os.environ.get("THICKLAYER_CLOUD"):
        run_gui()
        return
    code = run_headless()
    sys.stdout.flush()
    sys.stderr.flush()
    if not FreeCAD.GuiUp:
        os._exit(code)  # freecadcmd would exit 0 whatever happened


def points_cloud(obj, units: str, axis: str) -> Cloud:
    """A Cloud from a FreeCAD ``Points::Feature`` (its points in document coordinates)."""
    pts = np.array([(p.x, p.y, p.z) for p in obj.Points.Points], float)
    if not len(pts):
        raise InputError(f"{obj.Label}: the Points object has no points")
    return cloud_from_array(pts, units=units, axis=axis, source=obj.Label)


# ---------------------------------------------------------------------------
# GUI (only imported where FreeCAD.GuiUp)
# ---------------------------------------------------------------------------

CLOUD_FILTER = "Point clouds (*.ply *.xyz *.csv *.txt *.asc *.pcd *.las *.laz *.conf);;All files (*)"


def _dialog(QtGui, default_step: str):
    """The options dialog: layer height, sides, units, axis, STEP file. Returns (dialog, read-back)."""
    dlg = QtGui.QDialog()
    dlg.setWindowTitle("ThickLayer")
    form = QtGui.QFormLayout(dlg)
    height = QtGui.QDoubleSpinBox()
    height.setRange(0.1, 10000.0)
    height.setDecimals(2)
    height.setSuffix(" mm")
    height.setValue(10.0)
    sides = QtGui.QComboBox()
    sides.addItems(list(SIDES))
    sides.setCurrentIndex(SIDES.index("slanted"))
    units = QtGui.QComboBox()
    units.addItems(list(UNITS))
    axis = QtGui.QLineEdit("z")
    axis.setToolTip("Build direction in the cloud's frame: x, y, z, -y or three numbers 0,1,0")
    step = QtGui.QLineEdit(default_step)
    browse = QtGui.QPushButton("...")
    row = QtGui.QHBoxLayout()
    row.addWidget(step)
    row.addWidget(browse)

    def pick():
        path, _ = QtGui.QFileDialog.getSaveFileName(dlg, "STEP file", step.text(), "STEP (*.step *.stp)")
        if path:
            step.setText(path)

    browse.clicked.connect(pick)
    form.addRow("Layer height", height)
    form.addRow("Sides", sides)
    form.addRow("Units of the cloud", units)
    form.addRow("Build axis", axis)
    form.addRow("STEP file", row)
    buttons = QtGui.QDialogButtonBox(QtGui.QDialogButtonBox.Ok | QtGui.QDialogButtonBox.Cancel)
    buttons.accepted.connect(dlg.accept)
    buttons.rejected.connect(dlg.reject)
    form.addRow(buttons)

    def values():
        s = Settings(layer_height=height.value(), sides=sides.currentText(), units=units.currentText(),
                     axis=axis.text().strip() or "z")
        return s.check(), step.text().strip()

    return dlg, values


def run_gui() -> None:
    """Selected Points object (or a cloud file asked for) -> dialog -> slabs in a document -> STEP."""
    import FreeCADGui
    from PySide import QtCore, QtGui

    selected = [o for o in FreeCADGui.Selection.getSelection() if o.isDerivedFrom("Points::Feature")]
    path = ""
    if not selected:
        path, _ = QtGui.QFileDialog.getOpenFileName(None, "ThickLayer: cloud to slice", "", CLOUD_FILTER)
        if not path:
            return
    base = os.path.splitext(path)[0] if path else os.path.join(os.path.expanduser("~"), selected[0].Name)
    dlg, values = _dialog(QtGui, base + "_slabs.step")
    if not dlg.exec_():
        return
    QtGui.QApplication.setOverrideCursor(QtCore.Qt.WaitCursor)
    try:
        s, step = values()
        if not step.lower().endswith((".step", ".stp")):
            raise InputError(f"{step!r} is not a STEP file name", hint="end it in .step or .stp")
        if selected:
            cloud = points_cloud(selected[0], s.units, s.axis)
            doc = selected[0].Document
        else:
            cloud = read_cloud(path, units=s.units, axis=s.axis)
            doc = FreeCAD.newDocument("ThickLayer")
        rep = build_document(doc, cloud, s)
        step = export_step(rep, step)
        fcstd = save_beside(doc, step) if not selected else "(not saved: the Points object's document)"
        FreeCADGui.SendMsgToActiveView("ViewFit")
    except Exception as exc:
        QtGui.QApplication.restoreOverrideCursor()
        QtGui.QMessageBox.critical(None, "ThickLayer", _one_line(exc))
        return
    QtGui.QApplication.restoreOverrideCursor()
    QtGui.QMessageBox.information(None, "ThickLayer",
                                  f"{rep.solids} slab solids in {rep.layers} layers ({rep.seconds:.1f} s).\n"
                                  f"STEP: {step}\nDocument: {fcstd}")
