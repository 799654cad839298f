"""The building API: point cloud (or contours) -> thick slabs -> one part -> STEP/STL/3MF.

>>> from thicklayer.core.io import read_cloud
>>> part = build_part(read_cloud("scan.ply"), layer_height=12.0, sides="curved")   # doctest: +SKIP
>>> part.export_step("part.step"); part.export_stl("part.stl")                    # doctest: +SKIP
>>> print(part.deviation(cloud).table())                                          # doctest: +SKIP

Planes
------
Plane ``i`` is at ``z_start + i * h``, computed once from its integer index,
so the face two stacked slabs share is the same plane to the last bit. Planes
run from the last one at or below the cloud's lowest point to the first at or
above its highest; the slabs that hold the part's ends are capped (see
:mod:`thicklayer.kernel.plan`).

Sides
-----
``"vertical"``: prisms, the staircase of an ordinary slicer; ``vertical="mid"``
extrudes the mid-height contour, ``vertical="outer"`` a contour enclosing the
slab's sections (cut oversize, sand to finish). ``"slanted"``: the ruled
surface between the bottom and top contours (what a 4-axis hot wire or a
tilted laser cuts). ``"curved"``: a C2 surface through the plane contours and
intermediate contours where the surface turns fast (``BuildParams.curved_sections``),
cut at the planes, so the sides are tangent-continuous across slabs (except
where contours split or merge).

Topology
--------
Holes run through every slab; contours that split or merge between two
planes are matched by overlap and built as pieces below and above the height
where they change; contours that end inside a slab are capped flat where they
vanish. See :mod:`thicklayer.kernel.plan` for the details, and
``Part.notes`` for what a build repaired or estimated.

Outputs
-------
``export_step`` writes the exact B-spline solids (AP214, mm), one product per
slab named ``layer_000``...; a slab of several pieces (two bars of a torus on
its side, the pieces below and above a split) is one product holding those
solids. ``export_stl``/``export_3mf`` write the manifold3d union body.
Every file is written atomically.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .core.types import Cloud, Layer, SliceResult
from .errors import ContourError, InputError
from .kernel.params import BuildParams
from .progress import ProgressFn, report

Sides = Literal["vertical", "slanted", "curved"]
Vertical = Literal["mid", "outer"]

__all__ = ["build_part", "Part", "Slab", "BuildParams"]


@dataclass
class Slab:
    """One slab of a part.

    Attributes
    ----------
    index : int
    z0, z1 : float, mm
        Bottom and top planes.
    solids : list of cadquery.Solid
        Exact B-spline solids between the planes (one per separate piece).
    volume : float, mm^3
        Kernel volume of the solids.
    prismatoid_volume : float, mm^3
        ``h/6 (A0 + 4 Am + A1)`` of the slab's sections, which ``volume`` was checked against.
    name : str
        ``layer_000``, ... (the STEP product name).
    kinds : list of str
        How each solid was made: ``loft``, ``cap``, ``split`` or ``prism``.
    """

    index: int
    z0: float
    z1: float
    solids: list
    volume: float
    prismatoid_volume: float
    name: str
    kinds: list[str] = field(default_factory=list)
    mesh_vertices: np.ndarray = field(default=None, repr=False)
    mesh_triangles: np.ndarray = field(default=None, repr=False)
    plan: Any = field(default=None, repr=False)


class Part:
    """A built part: its slabs (exact solids) and their union (a watertight mesh body).

    Attributes
    ----------
    slabs : list of Slab
    sides, vertical : str
    layer_height : float, mm
    planes : (n + 1,) float64, mm
    params : BuildParams
    timings : dict of str to float, s
        Time per stage (slicing, planning, kernel, union, and the exports run so far).
    notes : list of str
        What was repaired or estimated on the way (contours that crossed
        themselves, cap sides made vertical, volume estimates that do not
        hold where contours split or end). Empty for a clean build.
    """

    def __init__(self, slabs: list[Slab], body, planes: np.ndarray, sides: str, vertical: str,
                 params: BuildParams, timings: dict[str, float], frame: dict[str, Any] | None = None,
                 notes: list[str] | None = None):
        self.slabs = slabs
        self.manifold = body
        self.planes = planes
        self.sides, self.vertical, self.params = sides, vertical, params
        self.timings = timings
        self.frame = frame or {}
        self.notes = notes or []
        self._mesh_cache: dict[float, Any] = {}
        self._body_mesh: tuple | None = None

    @property
    def layer_height(self) -> float:
        return float(self.planes[1] - self.planes[0]) if len(self.planes) > 1 else 0.0

    @property
    def volume(self) -> float:
        """Sum of the slabs' exact kernel volumes, mm^3."""
        return float(sum(s.volume for s in self.slabs))

    @property
    def genus(self) -> int:
        """Genus of the union body (0 for a sphere, 1 for a torus)."""
        return int(self.manifold.genus())

    @property
    def shells(self) -> list[dict]:
        """The union body's closed shells (:func:`thicklayer.kernel.union.mesh_shells`): outer
        surfaces of its bodies (positive volume) and of its sealed voids (negative)."""
        from .kernel.union import mesh_shells

        return mesh_shells(*self._arrays(None))

    @property
    def bodies(self) -> int:
        """Number of separate bodies of the union (its shells of positive volume)."""
        return sum(1 for s in self.shells if s["volume"] > 0)

    def _arrays(self, tolerance: float | None):
        from .kernel.union import manifold_arrays

        if tolerance is None or tolerance == self.params.mesh_tolerance:
            # the body's mesh, read once and shared by STL, 3MF and deviation
            if self._body_mesh is None or self._body_mesh[0] is not self.manifold:
                self._body_mesh = (self.manifold, manifold_arrays(self.manifold))
            return self._body_mesh[1]
        if tolerance not in self._mesh_cache:
            self._mesh_cache[tolerance] = manifold_arrays(_remesh(self, tolerance))
        return self._mesh_cache[tolerance]

    def mesh(self, tolerance: float | None = None):
        """The union body as ``trimesh.Trimesh(process=False)`` (mm)."""
        import trimesh

        v, f = self._arrays(tolerance)
        return trimesh.Trimesh(v.copy(), f.copy(), process=False)  # the cached arrays stay as they are

    def export_step(self, path) -> None:
        """STEP AP214 (mm): each slab's exact solids as one product named ``layer_000``, ... (atomic)."""
        from .kernel.export import write_step

        t = time.perf_counter()
        write_step(path, [(s.name, _slab_shape(s)) for s in self.slabs])
        self.timings["step"] = time.perf_counter() - t

    def export_stl(self, path, tolerance: float | None = None) -> None:
        """Binary STL of the union body; ``tolerance`` (mm) re-tessellates the slabs (atomic)."""
        from .kernel.export import write_stl

        t = time.perf_counter()
        write_stl(path, *self._arrays(tolerance))
        self.timings["stl"] = time.perf_counter() - t

    def export_3mf(self, path, tolerance: float | None = None) -> None:
        """3MF (millimetre) of the union body; ``tolerance`` as for :meth:`export_stl` (atomic)."""
        from .kernel.export import write_3mf

        t = time.perf_counter()
        write_3mf(path, *self._arrays(tolerance))
        self.timings["3mf"] = time.perf_counter() - t

    def deviation(self, cloud):
        """Distances from the cloud's points (a Cloud or (n, 3) array, build frame) to the surface.

        Returns a :class:`~thicklayer.kernel.deviation.DeviationReport`
        (overall and per-slab median, p95, max; the volume). Every point is counted.
        """
        from .kernel.deviation import deviation_report

        pts = cloud.points if isinstance(cloud, Cloud) else np.asarray(cloud, float)
        t = time.perf_counter()
        v, f = self._arrays(None)
        rep = deviation_report(pts, v, f, self.planes, [s.name for s in self.slabs], self.volume)
        self.timings["deviation"] = time.perf_counter() - t
        return rep


def _slab_shape(slab: Slab):
    if len(slab.solids) == 1:
        return slab.solids[0].wrapped
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    comp = TopoDS_Compound()
    b = BRep_Builder()
    b.MakeCompound(comp)
    for s in slab.solids:
        b.Add(comp, s.wrapped)
    return comp


def _remesh(part: Part, tolerance: float):
    """Union body at another tessellation tolerance (every slab re-tessellated from its sides)."""
    from .kernel.slabs import slab_mesh
    from .kernel.union import union

    meshes = [slab_mesh(s.plan, tolerance)[1:] for s in part.slabs]
    return union(meshes, [s.name for s in part.slabs], part.params.union_rel_tol,
                 [(s.z0, s.z1) for s in part.slabs])


# -- the entry point ---------------------------------------------------------------
def _planes(zmin: float, zmax: float, layer_height, layers, z_start) -> np.ndarray:
    if (layer_height is None) == (layers is None):
        raise InputError("give exactly one of layer_height (mm) or layers (a count)")
    if layers is not None:
        if int(layers) != layers or layers < 1:
            raise InputError(f"layers must be a whole number >= 1, got {layers}")
        base = zmin if z_start is None else float(z_start)
        h = (zmax - min(base, zmin)) / int(layers)
    else:
        h = float(layer_height)
        if not (h > 0 and math.isfinite(h)):
            raise InputError(f"layer_height must be a positive number of mm, got {layer_height}")
    if h > zmax - zmin + 1e-9 and layers is None:
        raise InputError(f"layer height {h:g} mm is larger than the part ({zmax - zmin:.4g} mm tall)",
                         hint=f"use at most {zmax - zmin:.4g} mm")
    from .core.slicer import slab_boundaries

    return slab_boundaries(zmin, zmax, h, zmin if z_start is None else float(z_start))


def build_part(source, *, layer_height: float | None = None, layers: int | None = None,
               sides: Sides = "slanted", vertical: Vertical = "mid", params: BuildParams | None = None,
               progress: ProgressFn = None, z_start: float | None = None, slice_params=None) -> Part:
    """Build a thick-layer part from a point cloud.

    Parameters
    ----------
    source : Cloud, Slicer, SliceResult or list of Layer
        A cloud (sliced here), a :class:`~thicklayer.core.slicer.Slicer`
        (any object with ``slice_at(z_values) -> list[Layer]`` and a
        ``cloud``), or contours already sliced at the slab planes (their
        heights are the planes; ``sides`` "vertical" or "slanted" only, and
        without contours between the planes the volume check uses a frustum
        estimate and end caps are guessed: half-size contour at mid-slab).
    layer_height : float, mm
        Slab thickness (5 to 50 mm is the working range). Or give ``layers``.
    layers : int
        Number of slabs over the cloud's height.
    sides : "vertical", "slanted" or "curved"
    vertical : "mid" or "outer"
        For ``sides="vertical"``: prisms of the mid-height contour, or of a
        contour enclosing every section of the slab (``outer_margin`` oversize).
    params : BuildParams, optional
        Tolerances, timeouts, mesh tolerance (see :class:`BuildParams`).
    progress : callable(stage, done, total), optional
    z_start : float, mm, optional
        Height one plane passes through (default: the cloud's lowest point).
    slice_params : SliceParams, optional
        For the slicer made when ``source`` is a cloud (default: defaults
        with ``close_gaps=True``, since a solid needs closed contours).

    Returns
    -------
    Part

    Raises
    ------
    InputError
        Bad parameters or a source that cannot be used.
    LoftError
        A slab could not be built or failed a check; the message names the layer.
    """
    from .kernel.plan import Planner
    from .kernel.slabs import build_slabs
    from .kernel.union import union

    params = params or BuildParams()
    if sides not in ("vertical", "slanted", "curved"):
        raise InputError(f"sides must be 'vertical', 'slanted' or 'curved', got {sides!r}")
    if vertical not in ("mid", "outer"):
        raise InputError(f"vertical must be 'mid' or 'outer', got {vertical!r}")
    timings: dict[str, float] = {}
    t = time.perf_counter()
    frame: dict[str, Any] = {}
    if isinstance(source, Cloud):
        from .core.slicer import SliceParams, Slicer

        # a solid needs closed contours: close the gaps an open scan leaves unless told otherwise
        source = Slicer(source, slice_params or SliceParams(close_gaps=True), progress)
    if hasattr(source, "slice_at"):
        cloud = source.cloud
        frame = cloud.frame_dict() if hasattr(cloud, "frame_dict") else {}
        z = np.asarray(cloud.points, float)[:, 2]
        extent = (float(z.min()), float(z.max()))
        zs = _planes(*extent, layer_height, layers, z_start)

        def sampler(z_values):
            return [layer.contours for layer in source.slice_at(np.asarray(z_values, float))]

        getattr(source, "surfels", None)  # fitted once, before the planes are timed
        t_planes = time.perf_counter()
        plane_layers = source.slice_at(zs)
        section_time = (time.perf_counter() - t_planes) / len(zs)  # what the planner's sections will take
        planes = [layer.contours for layer in plane_layers]
        plane_notes = [n for layer in plane_layers for n in getattr(layer, "notes", [])]
    else:
        lays = source.layers if isinstance(source, SliceResult) else list(source)
        if not lays or not all(isinstance(x, Layer) for x in lays):
            raise InputError("source must be a Cloud, a Slicer, a SliceResult or a list of Layer")
        if isinstance(source, SliceResult):
            frame = dict(source.frame)
        if layer_height is not None or layers is not None or z_start is not None:
            raise InputError("with contours given, the planes are their layers' heights: "
                             "leave layer_height, layers and z_start unset")
        zs = np.array([x.z for x in lays], float)
        if len(zs) < 2 or np.any(np.diff(zs) <= 0):
            raise InputError("the layers must be at least two, at increasing heights")
        planes = [x.contours for x in lays]
        plane_notes = [n for x in lays for n in x.notes]
        sampler = None
        extent = None
        section_time = None
    timings["slicing"] = time.perf_counter() - t
    t = time.perf_counter()
    report(progress, "planning", 0, 1)
    planner = Planner(zs, planes, sides, vertical, params, sampler, extent=extent, progress=progress,
                      section_time=section_time)
    plans = planner.plan()
    report(progress, "planning", planner.work, planner.work)  # done: the sections it sliced
    timings["planning"] = time.perf_counter() - t
    t = time.perf_counter()
    built = build_slabs(plans, params, progress)
    timings["kernel"] = time.perf_counter() - t
    if not built:
        raise ContourError(f"no slab to build: none of the {len(zs)} planes (z {zs[0]:.4g} to {zs[-1]:.4g} mm) "
                           "has a closed contour that makes one",
                           hint="slice the cloud (thicklayer slice) to see its contours; use more layers (the "
                                "end planes of a closed scan cut nothing); check the units and any slicer option")
    import cadquery as cq

    t = time.perf_counter()
    slabs = [Slab(b.plan.index, b.plan.z0, b.plan.z1, [cq.Solid(s) for s in b.shapes], b.volume,
                  b.plan.prismatoid, f"layer_{k:03d}", [s.kind for s in b.plan.specs],
                  b.vertices, b.triangles, b.plan) for k, b in enumerate(built)]
    body = union([(s.mesh_vertices, s.mesh_triangles) for s in slabs], [s.name for s in slabs],
                 params.union_rel_tol, [(s.z0, s.z1) for s in slabs])
    timings["union"] = time.perf_counter() - t
    withdrawn = {n for b in built for n in b.plan.withdrawn}  # fuses the kernel refused (kernel.slabs)
    notes = plane_notes + [n for n in planner.notes if n not in withdrawn] + [n for b in built for n in b.plan.notes] \
        + void_notes(body)
    return Part(slabs, body, zs, sides, vertical, params, timings, frame, notes)


def void_notes(body) -> list[str]:
    """One note per sealed void of the union body (an inner shell, of negative volume).

    A void no hole leads to is what two caps of one hole make, one in each
    of two slabs (a cavity open to below whose end the sections missed in
    the slab under it), and a print or a cut part would trap it. A scan of
    a closed hollow object has one by right; either way the note says where
    it is. (A tenth of a second on a body of three million triangles.)
    """
    from .kernel.union import body_shells

    notes = []
    for shell in body_shells(body):
        v = shell["volume"]
        if v < 0:
            lo, hi = shell["bounds"]
            notes.append(f"the part encloses a sealed void of {-v:.4g} mm^3 at x {lo[0]:.4g} to {hi[0]:.4g}, "
                         f"y {lo[1]:.4g} to {hi[1]:.4g}, z {lo[2]:.4g} to {hi[2]:.4g} mm: a hole capped in two "
                         "slabs, or a cavity the scan shows closed")
    return notes
