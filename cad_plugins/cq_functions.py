"""thicklayer for CadQuery as plain functions, and ``extend(cls)`` to add them to a Workplane class.

Importing this module changes nothing in CadQuery; :mod:`cad_plugins.cq_thicklayer`
is the plugin that calls ``extend(cq.Workplane)`` on import.

Frame and units
---------------
Everything returned here is in the **input frame** in **mm**: the axes and origin
of the cloud file (or array), scaled to millimetres by ``units``. thicklayer
slices in its *build frame* (``axis`` turned onto +z, far-away clouds
recentred); the solids and wires are moved back with the cloud's rigid motion
(``Cloud.rotation``, ``Cloud.offset``, see ``Cloud.to_input_frame``), so they
sit on the scan they came from. These are global coordinates: the plugin
methods ignore the Workplane's plane, as a scan has its own frame.

Functions
---------
``slabs(cloud, ...)``               one ``cq.Solid`` per slab solid (``thicklayer.build_part``),
                                    labelled ``layer_000`` ... (``Shape.label``)
``contour_wires(cloud, ...)``       every layer's contours as exact B-spline ``cq.Wire``
``assembly(slabs_or_cloud, ...)``   a ``cq.Assembly`` of named, coloured slabs (STEP export)
``contour_edge(contour, z, cloud)`` one contour as an exact ``cq.Edge``
``volume(shape)``                   a shape's volume, integrated to a tolerance
"""

from __future__ import annotations

from typing import Any

import cadquery as cq
import numpy as np
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge
from OCP.gp import gp_Trsf

from thicklayer.core.arguments import as_cloud as core_as_cloud
from thicklayer.core.slicer import SliceParams, slice_cloud
from thicklayer.core.types import Cloud, Contour
from thicklayer.errors import LoftError
from thicklayer.kernel.occ import bspline_curve

#: Slab colours of :func:`assembly`, cycled (r, g, b in [0, 1]).
COLOURS = ((0.85, 0.65, 0.40), (0.55, 0.70, 0.85), (0.60, 0.80, 0.55), (0.85, 0.55, 0.55))


# ---------------------------------------------------------------------------
# inputs and frames
# ---------------------------------------------------------------------------

def as_cloud(cloud, units: str = "mm", axis="z") -> Cloud:
    """A :class:`~thicklayer.core.types.Cloud` from a path, an (n, 3) array (in ``units``) or a Cloud.

    ``units`` and ``axis`` apply to paths and arrays; a Cloud is taken as it is
    (:func:`thicklayer.core.arguments.as_cloud`).
    """
    return core_as_cloud(cloud, units=units, axis=axis)


def input_location(frame) -> cq.Location:
    """The rigid motion build frame -> input frame: ``p_input = R^T p_build + offset`` (mm).

    ``frame`` is a Cloud, or a frame dict (``Cloud.frame_dict()``, ``Part.frame``:
    ``rotation`` and ``offset_mm``).
    """
    if isinstance(frame, Cloud):
        r, o = np.asarray(frame.rotation, float).T, np.asarray(frame.offset, float)
    else:
        r, o = np.asarray(frame["rotation"], float).T, np.asarray(frame["offset_mm"], float)
    t = gp_Trsf()
    t.SetValues(*(float(v) for row in np.column_stack([r, o]) for v in row))
    return cq.Location(t)


# ---------------------------------------------------------------------------
# contours
# ---------------------------------------------------------------------------

def contour_edge(contour: Contour, z: float, cloud: Cloud | None = None) -> cq.Edge:
    """One contour at height ``z`` (mm, build frame) as an exact B-spline edge.

    A closed contour becomes a periodic ``Geom_BSplineCurve`` on its distinct
    poles (``contour.poles``) and the knots of its domain, each of multiplicity
    1; an open one, or a closed one with sharp corners (clamped, its seam at
    a corner), a clamped curve on all its control points. No
    re-approximation: the edge is the contour's own spline. With ``cloud`` the
    poles are first moved to the input frame (a rigid motion, exact for a
    B-spline); without it the edge is in the build frame.
    """
    k = int(contour.degree)
    # open, or closed with corners (clamped, seam at a corner): all the control points
    xy = contour.poles if contour.periodic else np.asarray(contour.control_points, float)
    p3 = np.column_stack([xy, np.full(len(xy), float(z))])
    if cloud is not None:
        p3 = cloud.to_input_frame(p3)
    t = np.asarray(contour.knots, float)
    if contour.periodic:
        knots, mults = t[k:k + len(p3) + 1], np.ones(len(p3) + 1, int)
    else:
        knots, mults = np.unique(t, return_counts=True)
    curve = bspline_curve(p3, knots, mults, k, bool(contour.periodic))
    mk = BRepBuilderAPI_MakeEdge(curve)
    if not mk.IsDone():
        raise LoftError(f"could not make an edge of the contour at z = {z:g} mm")
    return cq.Edge(mk.Edge())


def contour_wires(cloud, *, layer_height: float | None = None, layers: int | None = None,
                  z_values=None, units: str = "mm", axis="z", close_gaps: bool = True,
                  params: SliceParams | None = None, closed_only: bool = False,
                  z_start: float | None = None) -> list[cq.Wire]:
    """The contours of every layer as exact B-spline wires, input frame, mm.

    Parameters
    ----------
    cloud : str, path, (n, 3) array or Cloud
    layer_height : float, mm, optional
        One plane per slab that :func:`slabs` makes from the same arguments, at
        the middle of the slab's share of the part (``slice_cloud``'s planes,
        :func:`thicklayer.core.planes.slice_heights`).
    layers : int, optional
        Number of slabs of equal thickness instead.
    z_values : array of float, mm, optional
        Explicit plane heights in the build frame instead.
    units, axis
        Of the cloud file or array (see ``thicklayer.read_cloud``).
    close_gaps : bool
        Close contours left open by gaps in the scan, as the slabs do (and
        ``thicklayer build``); ``False`` shows them as open wires.
    params : SliceParams, optional
        Slicer parameters (then ``close_gaps`` is theirs).
    closed_only : bool
        Leave out open contours.
    z_start : float, mm, optional
        Height one slab plane passes through (build frame), as for :func:`slabs`.

    Returns
    -------
    list of cq.Wire
        Bottom layer first, in each layer the slicer's order (outer contours
        counter-clockwise seen along the build axis, holes clockwise). Each
        wire is one edge.
    """
    c = as_cloud(cloud, units, axis)
    params = params or SliceParams(close_gaps=close_gaps)
    result = slice_cloud(c, layer_height=layer_height, layers=layers, z_values=z_values, params=params,
                         z_start=z_start)
    return [cq.Wire.assembleEdges([contour_edge(ct, layer.z, c)])
            for layer in result.layers for ct in layer.contours if ct.closed or not closed_only]


# ---------------------------------------------------------------------------
# slabs
# ---------------------------------------------------------------------------

def build(cloud, *, layer_height: float | None = None, layers: int | None = None,
          sides: str = "slanted", units: str = "mm", axis="z", close_gaps: bool = True, **options: Any):
    """``thicklayer.build_part`` on a path, array or Cloud (its solids stay in the build frame).

    Gaps in the scan are closed unless ``close_gaps=False`` (or ``slice_params`` is given),
    as ``thicklayer build`` does.
    """
    from thicklayer.build import build_part

    options.setdefault("slice_params", SliceParams(close_gaps=close_gaps))
    return build_part(as_cloud(cloud, units, axis), layer_height=layer_height, layers=layers, sides=sides,
                      **options)


def part_solids_of(part, slab) -> list[cq.Solid]:
    """The solids of one slab of ``part``, moved to the input frame, each with its ``label``.

    A slab of one solid gives its solid the slab's name (``layer_003``); the
    solids of a slab of several are ``layer_003_0``, ``layer_003_1``, ...
    """
    loc = input_location(part.frame) if part.frame else cq.Location()
    out = []
    for j, solid in enumerate(slab.solids):
        moved = solid.moved(loc)
        moved.label = slab.name if len(slab.solids) == 1 else f"{slab.name}_{j}"
        out.append(moved)
    return out


def part_solids(part) -> list[cq.Solid]:
    """Every solid of every slab of a built Part (bottom first), input frame, labelled."""
    return [solid for slab in part.slabs for solid in part_solids_of(part, slab)]


def slabs(cloud, *, layer_height: float | None = None, layers: int | None = None,
          sides: str = "slanted", units: str = "mm", axis="z", close_gaps: bool = True,
          **options: Any) -> list[cq.Solid]:
    """One ``cq.Solid`` per slab solid (bottom slab first), input frame, mm.

    Parameters
    ----------
    cloud : str, path, (n, 3) array or Cloud
    layer_height : float, mm
        Slab thickness (or give ``layers``).
    layers : int
        Number of slabs of equal thickness over the part's height.
    sides : {"vertical", "slanted", "curved"}
    units, axis
        Of the cloud file or array (see ``thicklayer.read_cloud``).
    close_gaps : bool
        Close contours left open by gaps in the scan (default, as ``thicklayer
        build``); ``False`` refuses a slab on an open contour.
    **options
        Passed on to ``thicklayer.build_part`` (``vertical``, ``params``,
        ``z_start``, ``slice_params``, ``progress``; ``tolerance=0.5`` and/or
        ``stock=[6, 9, 12]`` instead of ``layer_height`` for unequal slabs, as
        ``thicklayer build --tolerance / --stock``, or explicit ``planes``).
        Unequal slabs' labels say their thickness (``layer_003_12mm``).
    """
    part = build(cloud, layer_height=layer_height, layers=layers, sides=sides, units=units,
                 axis=axis, close_gaps=close_gaps, **options)
    return part_solids(part)


def _layer_of(label: str, default: int) -> int:
    parts = label.split("_")
    return int(parts[1]) if len(parts) > 1 and parts[0] == "layer" and parts[1].isdigit() else default


def assembly(source, *, name: str = "thicklayer", layer_height: float | None = None,
             layers: int | None = None, sides: str = "slanted", units: str = "mm", axis="z",
             **options: Any) -> cq.Assembly:
    """A ``cq.Assembly`` of the slabs, named ``layer_000`` ... and coloured per layer.

    ``source`` is the Workplane that ``thicklayer_slabs`` returned, a list of
    its solids, a ``Part`` that ``thicklayer.build_part`` built (moved to the
    input frame here), or a cloud (path, array, Cloud), built here with the
    other arguments. ``assembly(...).export("part.step")`` writes STEP with one
    named, coloured product per slab solid (the solids' ``label``).
    """
    if isinstance(source, cq.Workplane):
        solids = [v for v in source.vals() if isinstance(v, cq.Shape)]
    elif isinstance(source, (list, tuple)):
        solids = list(source)
    else:
        part = source if hasattr(source, "slabs") else build(
            source, layer_height=layer_height, layers=layers, sides=sides, units=units, axis=axis, **options)
        solids = part_solids(part)
    assy = cq.Assembly(name=name)
    for i, solid in enumerate(solids):
        label = getattr(solid, "label", "") or f"solid_{i:03d}"
        assy.add(solid, name=label, color=cq.Color(*COLOURS[_layer_of(label, i) % len(COLOURS)]))
    return assy


def volume(shape, tolerance: float = 1e-6) -> float:
    """Volume of a CadQuery shape, mm^3, integrated to ``tolerance`` (relative).

    ``Shape.Volume()`` uses OCCT's fixed Gauss rule, which is several % off on
    B-spline faces with many spans (a slab side); this refines until it holds.
    """
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    g = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape.wrapped, g, float(tolerance))
    return float(g.Mass())


# ---------------------------------------------------------------------------
# Workplane methods
# ---------------------------------------------------------------------------

def thicklayer_slabs(self: cq.Workplane, cloud, *, layer_height: float | None = None,
                     layers: int | None = None, sides: str = "slanted", units: str = "mm", axis="z",
                     close_gaps: bool = True, **options: Any) -> cq.Workplane:
    """Workplane method: a new Workplane whose stack holds one solid per slab solid (see :func:`slabs`).

    The solids are in the cloud's input frame (global coordinates, mm); the
    current plane and stack are not used.
    """
    return self.newObject(slabs(cloud, layer_height=layer_height, layers=layers, sides=sides,
                                units=units, axis=axis, close_gaps=close_gaps, **options))


def thicklayer_contours(self: cq.Workplane, cloud, *, layer_height: float | None = None,
                        layers: int | None = None, z_values=None, units: str = "mm", axis="z",
                        close_gaps: bool = True, params: SliceParams | None = None,
                        closed_only: bool = False, z_start: float | None = None) -> cq.Workplane:
    """Workplane method: a new Workplane whose stack holds every contour as a wire (see :func:`contour_wires`)."""
    return self.newObject(contour_wires(cloud, layer_height=layer_height, layers=layers, z_values=z_values,
                                        units=units, axis=axis, close_gaps=close_gaps, params=params,
                                        closed_only=closed_only, z_start=z_start))


#: What :func:`extend` adds to a Workplane class.
METHODS = {"thicklayer_slabs": thicklayer_slabs, "thicklayer_contours": thicklayer_contours}


def extend(cls: type = cq.Workplane) -> type:
    """Add ``thicklayer_slabs`` and ``thicklayer_contours`` to ``cls`` (a Workplane class); returns it."""
    for method_name, fn in METHODS.items():
        setattr(cls, method_name, fn)
    return cls
