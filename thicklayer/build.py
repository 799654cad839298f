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
:mod:`thicklayer.kernel.plan`). One rule, :func:`thicklayer.core.planes.slab_planes`,
shared with ``slice_cloud`` (one section per slab), the CAD plugins and fabrication.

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
``Part.notes`` for what a build repaired or estimated. The built part is
checked against its cloud (:func:`check_part`: the share of the cloud it
leaves out, its bodies and handles against the cloud's own connectivity);
``Part.warnings`` says where it differs, and ``strict=True`` raises instead.

Outputs
-------
``export_step`` writes the exact B-spline solids (AP214, mm), one product per
slab named ``layer_000``...; a slab of several pieces (two bars of a torus on
its side, the pieces below and above a split) is one product holding those
solids. ``export_stl``/``export_3mf`` write the manifold3d union body.
Every file is written atomically.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .core.types import Cloud, Layer, SliceResult
from .errors import ContourError, InputError, LoftError, PartCheckError
from .planning.params import BuildParams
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
        ``layer_000``, ... (the STEP product name); when the part's slabs differ in thickness
        (or a tolerance or stock list chose them), ``layer_000_12mm``, ... (:func:`thicklayer.planning.adaptive.slab_name`), so that every
        file cut from it says its thickness.
    kinds : list of str
        How each solid was made: ``loft``, ``cap``, ``split`` or ``prism``.
    stock : float or None, mm
        The stock thickness it is cut from (a build with a stock list), else None.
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
    stock: float | None = None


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
        self.warnings: list[str] = []  # what makes the part suspect (build.check_part)
        self._deviation: tuple | None = None
        self._mesh_cache: dict[float, Any] = {}
        self._body_mesh: tuple | None = None
        self._shells: tuple | None = None
        self.adaptive = None  # the AdaptivePlan of a build to a tolerance or stock (thicklayer.planning)

    @property
    def layer_height(self) -> float | None:
        """The slabs' common thickness (mm); None when they differ (see :attr:`thicknesses`)."""
        th = self.thicknesses
        if not len(th):
            return 0.0
        return float(th[0]) if np.ptp(th) <= 1e-9 * max(1.0, float(th.max())) else None

    @property
    def thicknesses(self) -> np.ndarray:
        """(n,) float64 mm: each plane-to-plane thickness."""
        return np.diff(np.asarray(self.planes, float))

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

        if self._shells is None or self._shells[0] is not self.manifold:  # found once per body
            self._shells = (self.manifold, mesh_shells(*self._arrays(None)))
        return self._shells[1]

    @property
    def bodies(self) -> int:
        """Number of separate bodies of the union (its shells of positive volume)."""
        return sum(1 for s in self.shells if s["volume"] > 0)

    def _arrays(self, tolerance: float | None):
        from .kernel.union import manifold_arrays

        if tolerance is not None:
            from .planning.params import build_param_refusal

            why = build_param_refusal("mesh_tolerance", tolerance, "tolerance")
            if why:
                raise InputError(why, hint="leave tolerance out for the part's own mesh "
                                           f"({self.params.mesh_tolerance:g} mm)")
        if tolerance is None or tolerance == self.params.mesh_tolerance:
            # the body's mesh, read once and shared by STL, 3MF and deviation
            if self._body_mesh is None or self._body_mesh[0] is not self.manifold:
                self._body_mesh = (self.manifold, manifold_arrays(self.manifold))
            return self._body_mesh[1]
        if tolerance not in self._mesh_cache:
            self._mesh_cache[tolerance] = manifold_arrays(remeshed_body(self, tolerance))
        return self._mesh_cache[tolerance]

    def mesh(self, tolerance: float | None = None):
        """The union body as ``trimesh.Trimesh(process=False)`` (mm)."""
        from .kernel.mesh_tools import trimesh_of

        v, f = self._arrays(tolerance)
        return trimesh_of(v.copy(), f.copy())  # the cached arrays stay as they are

    def export_step(self, path) -> None:
        """STEP AP214 (mm): each slab's exact solids as one product named ``layer_000``, ... (atomic).

        ``path`` must end in ``.step`` or ``.stp`` (any case); another extension is refused
        (:class:`~thicklayer.errors.InputError`) before anything is written.
        """
        from .kernel.export import write_step

        _export_path(path, (".step", ".stp"), "export_step")
        t = time.perf_counter()
        if any(getattr(s.solids, "stored", False) for s in self.slabs):  # built on a cluster: a batch at a time
            from .distributed.building import write_step_batched

            write_step_batched(path, ((s.name, _slab_shape(s)) for s in self.slabs))
        else:
            write_step(path, [(s.name, _slab_shape(s)) for s in self.slabs])
        self.timings["step"] = time.perf_counter() - t

    def export_stl(self, path, tolerance: float | None = None) -> None:
        """Binary STL of the union body; ``tolerance`` (mm) re-tessellates the slabs (atomic).

        ``path`` must end in ``.stl``; ``tolerance`` is in the range of ``BuildParams.mesh_tolerance``.
        """
        from .kernel.export import write_stl

        _export_path(path, (".stl",), "export_stl")
        t = time.perf_counter()
        write_stl(path, *self._arrays(tolerance))
        self.timings["stl"] = time.perf_counter() - t

    def export_3mf(self, path, tolerance: float | None = None) -> None:
        """3MF (millimetre) of the union body; ``tolerance`` as for :meth:`export_stl` (atomic).

        ``path`` must end in ``.3mf``.
        """
        from .kernel.export import write_3mf

        _export_path(path, (".3mf",), "export_3mf")
        t = time.perf_counter()
        write_3mf(path, *self._arrays(tolerance))
        self.timings["3mf"] = time.perf_counter() - t

    def deviation(self, cloud):
        """Distances from the cloud's points (a Cloud or (n, 3) array, build frame) to the surface.

        Returns a :class:`~thicklayer.planning.deviation.DeviationReport`
        (overall and per-slab median, p95, max; the volume). Every point is counted.
        """
        from .planning.deviation import deviation_report

        if self._deviation is not None and self._deviation[0] is cloud and self._deviation[1] is self.manifold:
            return self._deviation[2]  # measured once (check_part), reported again
        t = time.perf_counter()
        if getattr(cloud, "on_cluster", False):  # measured by the workers (no per-point arrays here)
            from .distributed.checks import deviation_on_cluster

            rep = deviation_on_cluster(self, cloud)
        else:
            pts = cloud.points if isinstance(cloud, Cloud) else _build_frame_points(cloud)
            v, f = self._arrays(None)
            rep = deviation_report(pts, v, f, self.planes, [s.name for s in self.slabs], self.volume,
                                   [s.index for s in self.slabs])
        self.timings["deviation"] = time.perf_counter() - t
        if isinstance(cloud, Cloud) or getattr(cloud, "on_cluster", False):
            self._deviation = (cloud, self.manifold, rep)
        return rep


def _build_frame_points(points) -> np.ndarray:
    """An (n, 3) array of finite points (mm, build frame) for :meth:`Part.deviation`, else InputError."""
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        pts = None
    if pts is None or pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
        raise InputError(f"deviation: cloud must be a Cloud or an (n, 3) array of finite points (mm, build frame), "
                         f"got {type(points).__name__}" + (f" of shape {pts.shape}" if pts is not None else ""))
    return pts


def _export_path(path, suffixes: tuple[str, ...], method: str) -> None:
    """Refuse a path whose extension is not one of ``suffixes`` (a STEP file named ``.stl``)."""
    import os
    from pathlib import Path

    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"{method}: the path must be a str or a path, got {path!r}")
    suffix = Path(path).suffix
    if suffix.lower() not in suffixes:
        raise InputError(f"{method}({str(path)!r}): a {' or '.join(suffixes)} file was asked for, got "
                         f"{suffix or 'no extension'!r}",
                         hint=f"name it like {Path(path).stem or 'part'}{suffixes[0]}, or use the export_* "
                              "method of that format")


def _slab_shape(slab: Slab):
    from .kernel.occ import compound

    return compound([s.wrapped for s in slab.solids])


def remeshed_body(part: Part, tolerance: float):
    """Union body at another tessellation tolerance (every slab re-tessellated from its sides)."""
    from .kernel.slabs import slab_mesh
    from .kernel.union import union

    meshes = [slab_mesh(s.plan, tolerance)[1:] for s in part.slabs]
    return union(meshes, [s.name for s in part.slabs], part.params.union_rel_tol,
                 [(s.z0, s.z1) for s in part.slabs])


# -- the entry point ---------------------------------------------------------------
def _given_planes(planes, extent: tuple[float, float], layer_height, layers, z_start) -> np.ndarray:
    """Explicit slab boundaries, checked: increasing, finite, covering the cloud's z extent."""
    if layer_height is not None or layers is not None or z_start is not None:
        raise InputError("with planes given, leave layer_height, layers and z_start unset")
    zs = np.asarray(planes, float).ravel()
    if len(zs) < 2 or not np.isfinite(zs).all() or np.any(np.diff(zs) <= 0):
        raise InputError("planes must be at least two finite heights (mm), increasing")
    if zs[0] > extent[0] + 1e-9 or zs[-1] < extent[1] - 1e-9:
        raise InputError(f"planes {zs[0]:.4g} to {zs[-1]:.4g} mm do not cover the cloud (z {extent[0]:.4g} to "
                         f"{extent[1]:.4g} mm)", hint="start at or below its lowest point, end at or above its highest")
    return zs


def _build_adaptive(source, tolerance, stock, *, layer_height, layers, sides, vertical, params, progress, z_start,
                    slice_params, planes, rounds: int, relief_rounds: int = 0, scheduler=None,
                    cluster=None) -> Part:
    """``build_part`` to a tolerance and/or a stock list: plan, build, measure, replan the slabs that fail."""
    from .planning.adaptive import AdaptivePlanner, slicer_sampler

    if layer_height is not None or planes is not None:
        raise InputError("give either a layer height (or planes) or a tolerance / stock list, not both",
                         hint="layer_height alone builds equal slabs; tolerance picks the thicknesses")
    if tolerance is not None and layers is not None:
        raise InputError("give a tolerance or a slab count (layers) with the stock, not both",
                         hint="tolerance: the fewest slabs that meet it; layers: the most accurate of that many")
    if tolerance is None and layers is None:
        raise InputError("a stock list needs a tolerance (mm) or a slab count (layers)",
                         hint="e.g. tolerance=0.5, or layers=12")
    if int(rounds) != rounds or rounds < 0:
        raise InputError(f"verify_rounds must be a whole number >= 0, got {rounds}")
    if int(relief_rounds) != relief_rounds or relief_rounds < 0:
        raise InputError(f"relief_rounds must be a whole number >= 0, got {relief_rounds}")
    if isinstance(source, Cloud):
        from .core.slicer import SliceParams, Slicer

        source = Slicer(source, slice_params or SliceParams(close_gaps=True), progress)
    if not hasattr(source, "slice_at"):
        raise InputError("a tolerance or stock list needs the cloud (or a Slicer): contours at fixed planes "
                         "cannot be measured between them")
    if getattr(source.cloud, "on_cluster", False):  # the planner measures the points here
        from .distributed.building import adaptive_refusal

        adaptive_refusal(source.cloud)

    sampler = slicer_sampler(source)
    t = time.perf_counter()
    report(progress, "adaptive planning", 0, 1)
    planner = AdaptivePlanner(sampler, source.cloud.points, sides, tolerance, stock, z_start=z_start)
    plan = planner.plan(count=layers)
    spent = time.perf_counter() - t
    for done in range(int(rounds) + 1):
        part = build_part(source, planes=plan.planes, sides=sides, vertical=vertical, params=params,
                          progress=progress, scheduler=scheduler, cluster=cluster)
        if tolerance is None:
            break
        t = time.perf_counter()
        rep = part.deviation(planner.points)
        part.timings.pop("deviation", None)
        failed = planner.verify(plan, rep.distances, tolerance)
        if not failed or done == rounds:
            if failed:
                bad = [s for s in plan.slabs if s.measured is not None and s.measured > tolerance]
                plan.notes.append("after {} round(s) {} still measure beyond the tolerance: {}".format(
                    done, "slab" if len(bad) == 1 else f"{len(bad)} slabs", "; ".join(
                        f"slab {s.index} (z {s.z0:.4g} to {s.z1:.4g} mm) p{plan.quantile:g} {s.measured:.3g} mm"
                        for s in bad[:4])))
            spent += time.perf_counter() - t
            break
        plan = planner.plan()
        plan.rounds = done + 1
        spent += time.perf_counter() - t
    if tolerance is not None and not failed:
        part, plan, spent = _relieved(source, planner, part, plan, tolerance, relief_rounds, spent, dict(
            sides=sides, vertical=vertical, params=params, progress=progress, scheduler=scheduler, cluster=cluster))
    part.adaptive = plan
    from .planning.adaptive import slab_name

    for k, slab in enumerate(part.slabs):  # its thickness and stock, in every output made from it
        slab.stock = plan.stock_of(slab.z0, slab.z1)
        slab.name = slab_name(k, slab.z1 - slab.z0)  # even where the plan made them all equal
    part.timings["adaptive_planning"] = spent
    part.notes += plan.notes
    return part


def _relieved(source, planner, part: Part, plan, tolerance: float, rounds: int, spent: float, kw: dict):
    """Measured relief: a build within the tolerance whose slabs measured under their estimates
    is planned again with the estimate relieved there (:meth:`AdaptivePlanner.relieve`); the new
    plan, if it has fewer slabs, is built and measured, and kept only if every slab is within the
    tolerance (else the build before it stays, and the next round plans again with the slabs it
    failed penalised). Returns (part, plan, time spent planning and measuring)."""
    retry = False
    for _ in range(int(rounds)):
        t = time.perf_counter()
        if not retry and not planner.relieve(plan, tolerance):
            break
        retry = False
        new = planner.plan()
        spent += time.perf_counter() - t
        if len(new.slabs) >= len(plan.slabs):
            break
        try:
            got = build_part(source, planes=new.planes, **kw)
        except LoftError:  # the kernel refused the thicker slabs: the measured build stays
            break
        t = time.perf_counter()
        rep = got.deviation(planner.points)
        got.timings.pop("deviation", None)
        state = planner.floor_state()
        failed = planner.verify(new, rep.distances, tolerance)
        spent += time.perf_counter() - t
        if failed:  # not kept; planned again with its failing slabs penalised (the reliefs elsewhere kept)
            planner.restore_floor(state)
            retry = True
            continue
        new.rounds = plan.rounds
        new.relieved = plan.relieved + 1
        new.notes.append(f"measured relief: {len(plan.slabs)} slabs measured under their estimates were "
                         f"replanned as {len(new.slabs)}, built and measured within the tolerance")
        part, plan = got, new
    return part, plan, spent


def build_part(source, *, layer_height: float | None = None, layers: int | None = None,
               sides: Sides = "slanted", vertical: Vertical = "mid", params: BuildParams | None = None,
               progress: ProgressFn = None, z_start: float | None = None, slice_params=None,
               tolerance: float | None = None, stock=None, planes=None, verify_rounds: int = 1, relief_rounds: int = 2,
               strict: bool = False, scheduler=None, cluster: dict | None = None) -> Part:
    """Build a thick-layer part from a point cloud.

    Parameters
    ----------
    source : Cloud, (n, 3) array, path, Slicer, SliceResult or list of Layer
        A cloud (sliced here; an array of points in mm or a scan file's path
        is made one first, see :func:`~thicklayer.core.arguments.as_cloud`),
        a :class:`~thicklayer.core.slicer.Slicer`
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
        The planes are :func:`~thicklayer.core.planes.slab_planes`, the same
        rule as ``slice_cloud``'s (one section per slab).
    slice_params : SliceParams, optional
        For the slicer made when ``source`` is a cloud (default: defaults
        with ``close_gaps=True``, since a solid needs closed contours).
    tolerance : float, mm, optional
        Instead of ``layer_height``: unequal slabs, as few as can be, each
        within this 99th-percentile distance of the cloud's points between
        its planes (:mod:`thicklayer.planning.adaptive`); the build is
        measured and slabs that fail are planned again (``verify_rounds``).
        ``Part.adaptive`` holds the plan (thicknesses, stock, what decides the
        count, the deviation with one slab fewer, points not chased).
    stock : sequence of float, mm, optional
        Every slab one of these thicknesses; with ``tolerance`` the fewest
        slabs that meet it, with ``layers`` the most accurate of that many.
    planes : (n + 1,) array of float, mm, optional
        Explicit slab boundaries (increasing, from at or below the cloud's
        lowest point to at or above its highest) instead of ``layer_height``.
    verify_rounds : int
        With ``tolerance``: builds after the first, each replanning the slabs
        whose measured deviation exceeds it.
    relief_rounds : int
        With ``tolerance``, after a build within it: replans where slabs
        measured under their estimates, keeping a plan of fewer slabs only
        when its build measures within the tolerance too (at most this many
        more builds; 0: the estimate's plan, verified).
    strict : bool
        Raise :class:`~thicklayer.errors.PartCheckError` instead of returning a
        part that :func:`check_part` finds suspect (one that leaves out a share of
        the cloud, or whose bodies or handles are not the cloud's). Without it
        the part comes back with ``Part.warnings`` saying so.
    scheduler : ``"local"``, ``"tcp://HOST:PORT"`` or a ``distributed.Client``, optional
        Loft and check the slabs as tasks on a Dask cluster (:mod:`thicklayer.distributed.building`):
        the same part, whose slabs' solids are kept as BRep bytes in a spool file rather than as
        shapes in this process. Slicing and planning stay here. Default: all in this process.
    cluster : dict, optional
        With ``scheduler``: ``workers`` and ``memory_limit`` (for ``"local"``, default 2 and
        ``"3GiB"``), ``slabs_per_task``.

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

    if params is None:
        params = BuildParams()
    elif not isinstance(params, BuildParams):
        raise InputError(f"params must be a BuildParams or None, got a {type(params).__name__}",
                         hint="e.g. BuildParams(mesh_tolerance=0.05)")
    if progress is not None and not callable(progress):
        raise InputError(f"progress must be a function (stage, done, total) or None, got {progress!r}")
    if scheduler is not None or cluster is not None:  # checked before any slicing
        from .distributed.building import (
            build_sliced_on_cluster,
            cluster_arguments,
            slices_on_cluster,
        )

        cluster = cluster_arguments(scheduler, cluster)
        if slices_on_cluster(source):  # a cloud (or its file): sliced on the cluster too
            return build_sliced_on_cluster(build_part, source, scheduler, cluster, slice_params, progress, dict(
                layer_height=layer_height, layers=layers, sides=sides, vertical=vertical, params=params,
                z_start=z_start, tolerance=tolerance, stock=stock, planes=planes, verify_rounds=verify_rounds,
                strict=strict))
    if tolerance is not None or stock is not None:
        part = _build_adaptive(source, tolerance, stock, layer_height=layer_height, layers=layers, sides=sides,
                               vertical=vertical, params=params, progress=progress, z_start=z_start,
                               slice_params=slice_params, planes=planes, rounds=verify_rounds,
                               relief_rounds=relief_rounds, scheduler=scheduler, cluster=cluster)
        if strict and part.warnings:  # the last build's own checks (check_part), raised as a plain build would
            raise PartCheckError("the part does not match the cloud: " + "; and ".join(part.warnings),
                                 hint="see the notes; try another tolerance, or build without the strict check "
                                      "to keep the part with these warnings")
        return part
    if sides not in ("vertical", "slanted", "curved"):
        raise InputError(f"sides must be 'vertical', 'slanted' or 'curved', got {sides!r}")
    if vertical not in ("mid", "outer"):
        raise InputError(f"vertical must be 'mid' or 'outer', got {vertical!r}")
    timings: dict[str, float] = {}
    t = time.perf_counter()
    frame: dict[str, Any] = {}
    from .core.planes import slab_planes
    from .core.slicer import SliceParams, Slicer

    if slice_params is not None and not isinstance(slice_params, SliceParams):
        raise InputError(f"slice_params must be a SliceParams or None, got a {type(slice_params).__name__}")
    if not (hasattr(source, "slice_at") or isinstance(source, SliceResult) or _layer_list(source)):
        from .core.arguments import as_cloud

        try:
            source = as_cloud(source, name="source")
        except InputError as exc:
            if "must be a thicklayer Cloud" not in exc.message:
                raise  # a path or an array the reader refused: its own message
            raise InputError(f"source must be a Cloud, an (n, 3) array of points (mm), the path of a scan "
                             f"file, a Slicer, a SliceResult or a list of Layer; {exc.message.split('; ')[-1]}",
                             hint=exc.hint) from None
    if isinstance(source, Cloud):
        cloud = source
        z = np.asarray(cloud.points, float)[:, 2]
        if planes is None:  # before any slicing (given planes are checked below)
            zs = slab_planes(float(z.min()), float(z.max()), layer_height, layers, z_start)
        # a solid needs closed contours: close the gaps an open scan leaves unless told otherwise
        source = Slicer(source, slice_params or SliceParams(close_gaps=True), progress)
    if hasattr(source, "slice_at"):
        cloud = source.cloud
        frame = cloud.frame_dict() if hasattr(cloud, "frame_dict") else {}
        z = np.asarray(cloud.points, float)[:, 2]
        extent = (float(z.min()), float(z.max()))
        zs = slab_planes(*extent, layer_height, layers, z_start) if planes is None else \
            _given_planes(planes, extent, layer_height, layers, z_start)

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
        if isinstance(source, SliceResult):
            frame = dict(source.frame)
        if layer_height is not None or layers is not None or z_start is not None or planes is not None:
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
    if scheduler is None:
        built = build_slabs(plans, params, progress)
    else:
        from .distributed.building import build_slabs_on_cluster

        built = build_slabs_on_cluster(plans, params, progress, scheduler=scheduler, **cluster)
    timings["kernel"] = time.perf_counter() - t
    if not built:
        raise ContourError(f"no slab to build: none of the {len(zs)} planes (z {zs[0]:.4g} to {zs[-1]:.4g} mm) "
                           "has a closed contour that makes one",
                           hint="slice the cloud (thicklayer slice) to see its contours; use more layers (the "
                                "end planes of a closed scan cut nothing); check the units and any slicer option")
    from .kernel.occ import cq_solids

    t = time.perf_counter()
    slabs = [Slab(b.plan.index, b.plan.z0, b.plan.z1, b.shapes if getattr(b.shapes, "stored", False)
                  else cq_solids(b.shapes), b.volume,
                  b.plan.prismatoid, f"layer_{k:03d}", [s.kind for s in b.plan.specs],
                  b.vertices, b.triangles, b.plan) for k, b in enumerate(built)]
    if np.ptp(np.diff(zs)) > 1e-9 * max(1.0, float(np.max(np.diff(zs)))):  # unequal: each name says its thickness
        from .planning.adaptive import slab_name

        for k, s in enumerate(slabs):
            s.name = slab_name(k, s.z1 - s.z0)
    body = union([(s.mesh_vertices, s.mesh_triangles) for s in slabs], [s.name for s in slabs],
                 params.union_rel_tol, [(s.z0, s.z1) for s in slabs])
    timings["union"] = time.perf_counter() - t
    withdrawn = {n for b in built for n in b.plan.withdrawn}  # fuses the kernel refused (kernel.slabs)
    notes = plane_notes + [n for n in planner.notes if n not in withdrawn] + [n for b in built for n in b.plan.notes]
    part = Part(slabs, body, zs, sides, vertical, params, timings, frame, notes)
    part.notes += void_notes(body, part.shells)  # the shells once, for the notes, the checks and the summary
    check_part(part, source if sampler is not None else None, planes, strict)
    return part


def _layer_list(source) -> bool:
    """Whether ``source`` is a non-empty list or tuple of :class:`~thicklayer.core.types.Layer`."""
    return isinstance(source, (list, tuple)) and len(source) > 0 and all(isinstance(x, Layer) for x in source)


def void_notes(body, shells: list[dict] | None = None) -> list[str]:
    """One note per sealed void of the union body (an inner shell, of negative volume).

    A void no hole leads to is what two caps of one hole make, one in each
    of two slabs (a cavity open to below whose end the sections missed in
    the slab under it), and a print or a cut part would trap it. A scan of
    a closed hollow object has one by right; either way the note says where
    it is. (A tenth of a second on a body of three million triangles.)
    ``shells``: the body's :func:`~thicklayer.kernel.union.mesh_shells`, if already found.
    """
    from .kernel.union import body_shells

    notes = []
    for shell in body_shells(body) if shells is None else shells:
        v = shell["volume"]
        if v < 0:
            lo, hi = shell["bounds"]
            notes.append(f"the part encloses a sealed void of {-v:.4g} mm^3 at x {lo[0]:.4g} to {hi[0]:.4g}, "
                         f"y {lo[1]:.4g} to {hi[1]:.4g}, z {lo[2]:.4g} to {hi[2]:.4g} mm: a hole capped in two "
                         "slabs, or a cavity the scan shows closed")
    return notes


#: Share of the cloud a part may leave out (:func:`check_part`) before it is suspect: a few
#: stray points (noise, a scanner's outliers) are not a missing piece.
LEFT_OUT_SHARE = 0.01


def _left_out_warnings(part: Part, left: int, n: int, nowhere: int, z_lo: float, z_hi: float, far_lo: float,
                       far_hi: float) -> list[str]:
    """check_part's first warning (the share of the cloud left out) from its counts: ``left`` of ``n``
    points left out, ``nowhere`` in no slab, the heights of those left out and the distances they
    were held to (of those in a slab)."""
    share = left / n if n else 0.0
    if not share > LEFT_OUT_SHARE:
        return []
    far_text = "" if not far_lo <= far_hi else f"{far_lo:.3g} mm" if far_hi - far_lo < 1e-9 else \
        f"{far_lo:.3g} to {far_hi:.3g} mm"
    return [f"the part leaves out {left:,} of the cloud's {n:,} points "
            f"({100 * share:.1f} %, z {z_lo:.4g} to {z_hi:.4g} mm): farther than "
            f"{far_text or 'half a slab plus the separation'} from it (half their slab's thickness "
            "plus the slicer's separation), or in no slab "
            f"({nowhere:,} points, {len(part.slabs)} slabs on {len(part.planes) - 1} plane intervals)"]


def check_part(part: Part, slicer, planes: list | None = None, strict: bool = False) -> list[str]:
    """What makes a built part suspect, in ``part.warnings`` (and raised under ``strict``).

    * **The share of the cloud it leaves out**: points farther from the part
      than half their own slab's thickness plus the slicer's separation (a vertical-sided slab, the
      staircase, lies up to half a slab from a gently sloping surface; points
      within the separation are one surface to the slicer), and points in no
      slab of the part (beyond the end planes, or in a slab left out) farther
      than the separation. Above ``LEFT_OUT_SHARE`` of the cloud, a part is
      missing (a piece the contours did not catch).
    * **Its topology against the cloud's**: the union's closed shells (bodies
      and sealed voids, :attr:`Part.shells`) and their handles (the sum of their
      genera) against the components and cycles of the cloud's own graph over
      the slabs (:func:`thicklayer.core.topology.cloud_topology`, linked at the
      slicer's separation). A part that falls apart where the cloud does not,
      or closes a ring the cloud has open (or opens one), is named; the plane
      contours' graph (:func:`~thicklayer.core.topology.contour_topology`)
      tells whether the slicer's contours had already lost the connection.

    ``slicer``: the Slicer the part was built from (its cloud, tree and
    separation); None (contours given) checks nothing.
    """
    sep = getattr(getattr(slicer, "params", None), "separation", None)
    if slicer is None or not hasattr(slicer, "cloud") or sep is None:
        return []
    from .core.topology import cloud_topology, contour_topology
    from .errors import PartCheckError
    from .planning.deviation import left_out_counts

    cloud = slicer.cloud
    sep = float(sep)
    if getattr(cloud, "on_cluster", False):  # counted by the workers; no topology check (a note says so)
        from .distributed.checks import NO_TOPOLOGY_NOTE, check_on_cluster

        rep, got = check_on_cluster(part, slicer, sep)
        part._deviation = (cloud, part.manifold, rep)
        part.warnings = _left_out_warnings(part, **got)
        if NO_TOPOLOGY_NOTE not in part.notes:
            part.notes.append(NO_TOPOLOGY_NOTE)
        if strict and part.warnings:
            raise PartCheckError("the part does not match the cloud: " + "; and ".join(part.warnings),
                                 hint="see the notes; try another layer height or z_start, or build without the "
                                      "strict check to keep the part with these warnings")
        return part.warnings
    pts = np.asarray(cloud.points, float)
    rep = part.deviation(cloud)
    # half of each point's own slab (unequal slabs: a thin one is held to its own thickness)
    half = 0.5 * np.array([s.z1 - s.z0 for s in part.slabs] + [0.0])
    warnings = _left_out_warnings(part, n=len(rep.distances),
                                  **left_out_counts(rep.distances, rep.slab_of_point, pts[:, 2], half, sep))
    shells = part.shells
    bodies = sum(1 for s in shells if s["volume"] > 0)
    handles = sum(int(s["genus"]) for s in shells)
    want = cloud_topology(pts, part.planes, sep, tree=getattr(slicer, "tree", None))
    if len(shells) != want.components or handles != want.handles:
        seen = contour_topology(planes) if planes is not None else None
        why = ""
        if seen is not None and seen.components > want.components:
            why = (f"; the contours on the planes make {seen.components} separate pieces: a plane lost "
                   "(part of) a section the cloud has")
        warnings.append(f"the part is {bodies} bod{'y' if bodies == 1 else 'ies'} with {len(shells) - bodies} "
                        f"sealed void(s) and {handles} handle(s) (genus), but the cloud, linked at its "
                        f"separation {sep:.3g} mm over the slabs, is {want.components} closed surface(s) with "
                        f"{want.handles} handle(s){why}")
    part.warnings = warnings
    if strict and warnings:
        raise PartCheckError("the part does not match the cloud: " + "; and ".join(warnings),
                             hint="see the notes; try another layer height or z_start, or build without the "
                                  "strict check to keep the part with these warnings")
    return warnings
