"""The ``thicklayer`` command line: ``slice``, ``build``, ``preview``, ``info``.

Start-up is light: this module imports typer and the standard library only;
the core (numpy/scipy) loads when a command runs, the CAD kernel only in
``build`` (and in ``preview`` when it draws the part). ``thicklayer --help``
and ``thicklayer slice`` never load cadquery, OCP or manifold3d.

Conventions every command follows
---------------------------------
* Progress bars go to stderr, only when stderr is a terminal and ``--quiet``
  is not given. The human summary goes to stdout; ``--json`` replaces it by
  one JSON document.
* An error is one line on stderr, ``thicklayer: error: <what> (hint: <what
  to do>)``, and a non-zero exit code (see :data:`EXIT_CODES`); ``--debug``
  shows the traceback instead.
* Output files are written atomically (a temporary file in the same folder,
  then ``os.replace``; a folder of files as a set), by :mod:`thicklayer.outputs`:
  a failed or interrupted run leaves no partial file and keeps an older file of
  the same name intact. A command never writes over its input or over a file
  thicklayer did not write. Missing output folders are created.
* SIGTERM (a plain ``kill``) ends a command as Ctrl-C does; no worker process
  outlives it.

Extension point
---------------
A module ``thicklayer.fabrication.cli`` that defines ``register(app)`` gets
to add its own commands to :data:`app` (``@app.command()``); it builds them
from :mod:`thicklayer.commands` (:func:`with_options`, :data:`READING`,
:data:`OUTPUT`, :func:`preflight`, :func:`write_atomic`, :func:`progress_bars`,
:func:`emit`, ...), as this module does, and never imports this module. It must
keep its module import light (no CAD kernel at import time).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import importlib.util
import json
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from . import outputs
from .commands import (  # noqa: F401  (thicklayer.cli.X, as before)
    BUILDING_SLICER,
    CHECKS,
    EXIT_CODES,
    LAYERS,
    OUTPUT,
    READING,
    SLICER,
    SLICER_OPTIONS,
    CliError,
    CloudArg,
    Options,
    Sides,
    SidesOpt,
    Vertical,
    VerticalOpt,
    adaptive_checks,
    build_from_options,
    check_tolerance,
    cli_terms,
    cloud_line,
    emit,
    explain,
    layer_height_for,
    one_line,
    parse_stock,
    preflight,
    progress_bars,
    read_input,
    suggest_layer_height,
    thickness_text,
    with_options,
    write_json_atomic,
)

app = typer.Typer(
    name="thicklayer",
    help="Raw 3D scan (point cloud) straight to thick-layer parts: contours, slabs with "
         "vertical, slanted or curved sides, STEP/STL/3MF.\n\n"
         "Start with [bold]thicklayer info CLOUD[/bold], then [bold]thicklayer build[/bold]. "
         "Every command has --help with a worked example.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
)


def contour_summary(contour) -> dict[str, Any]:
    """Measured geometry of one contour: area, length, centroid, bounding box (mm)."""
    import numpy as np
    p = contour.sample(2000)
    d = contour.to_dict()
    out = {k: d[k] for k in ("closed", "hole", "parent", "votes", "residual_median_mm", "residual_max_mm")}
    out.update(area_mm2=d["area_mm2"], length_mm=contour.length(), centroid_mm=p.mean(axis=0).tolist(),
               bbox_mm={"min": p.min(axis=0).tolist(), "max": p.max(axis=0).tolist()},
               control_points=len(contour.control_points))
    if not np.isfinite(out["length_mm"]):
        out["length_mm"] = None
    return out


def _slice_summary(result) -> tuple[dict[str, Any], list[str]]:
    layers = [{"index": L.index, "z": L.z, "area_mm2": L.area,
               "contours": [contour_summary(c) for c in L.contours]} for L in result.layers]
    n = sum(len(L.contours) for L in result.layers)
    n_open = sum(not c.closed for L in result.layers for c in L.contours)
    empty = [L.index for L in result.layers if not L.contours]
    lines = [f"sliced {len(layers)} layers: {n} contours ({n - n_open} closed, {n_open} open)"]
    if empty:
        lines.append(f"  no contour on layer(s) {', '.join(map(str, empty))} (no surface crosses those planes "
                     "steeply enough: a flat top or bottom, or a hole in the scan)")
    if n_open:
        lines.append("  open contours come from gaps in the scan; --close-gaps closes them")
    return {"layers": layers, "contours": n, "open_contours": n_open, "empty_layers": empty}, lines


def _size(path: Path) -> str:
    n = path.stat().st_size
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.0f} kB"


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------

def _no_auto_axis(opts) -> None:
    """--axis auto compares directions on the cloud in this process: refused with --scheduler."""
    if opts.axis.strip().lower() == "auto":
        from .errors import InputError
        raise InputError("--axis auto needs the cloud in this process (it compares the build directions on it); "
                         "with --scheduler the workers read it",
                         hint="give the axis (x, y, z, -z, or three numbers), e.g. the one 'thicklayer build --axis "
                              "auto' chooses on a subsampled copy")


# the options of a run on a Dask cluster, shared by slice and build (with --scheduler)
ClusterWorkers = Annotated[int, typer.Option(
    "--cluster-workers", min=1, max=1024, help="With --scheduler local: worker processes.")]
WorkerMemory = Annotated[str, typer.Option(
    "--worker-memory", help="With --scheduler local: memory limit of each worker (Dask's units).")]
PartPoints = Annotated[int, typer.Option(
    "--part-points", min=1000, help="With --scheduler: about how many points each part of the cloud "
                                    "(one task) holds.")]


@app.command("slice")
@with_options(LAYERS, READING, SLICER, OUTPUT)
def slice_command(
    cloud: CloudArg,
    output: Annotated[Path, typer.Option("--output", "-o", metavar="CONTOURS.json", show_default=False,
                                         help="Where to write the contours (JSON, schema in the README).")],
    opts: Options,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", metavar="local|tcp://HOST:PORT", show_default=False,
        help="Slice on a Dask cluster: 'local' starts one on this machine for the run, tcp://HOST:PORT "
             "uses a running scheduler. Same contours as without (the default: in this process).")] = None,
    cluster_workers: ClusterWorkers = 2,
    worker_memory: WorkerMemory = "3GiB",
    part_points: PartPoints = 400_000,
):
    """Slice a point cloud into smooth B-spline contours, one set per layer.

    One plane per slab that 'thicklayer build' makes with the same options, at mid-height of the slab
    (zmin + (i + 1/2) x layer height), or, in an end slab the part only partly fills, at the middle of
    the part inside it; in the build frame (z along --axis, mm). The JSON gives, per layer, its height z and for each contour its degree,
    knots and control points (x, y in mm), so that scipy.interpolate.BSpline(knots, control_points,
    degree) traces it.

    [bold]Example[/bold] (the bundled bunny, up = +y, 10 mm slabs):

    \b
      thicklayer slice samples/bunny.ply --axis y --layer-height 10 -o out/contours.json
    """
    t0 = time.perf_counter()
    out = preflight(output, (".json",), "-o")
    with progress_bars(opts) as bars:
        if scheduler is None:
            from .core.slicer import slice_cloud
            cloud_ = read_input(cloud, opts, bars)
            h = layer_height_for(cloud_, opts)
            result = slice_cloud(cloud_, layer_height=h if opts.layers is None else None, layers=opts.layers,
                                 params=opts.slice_params(), progress=bars, z_start=opts.z_start)
        else:  # the workers read the file: this process never holds its points
            _no_auto_axis(opts)
            from .distributed.cluster import cluster_client, slice_cloud_on_cluster
            from .distributed.files import read_on_cluster
            with cluster_client(scheduler, cluster_workers, worker_memory) as client:
                cloud_ = read_on_cluster(cloud, client, units=opts.units, axis=opts.axis, part_points=part_points,
                                         progress=bars)
                h = layer_height_for(cloud_, opts)
                result = slice_cloud_on_cluster(cloud_, layer_height=h if opts.layers is None else None,
                                                layers=opts.layers, params=opts.slice_params(), progress=bars,
                                                z_start=opts.z_start, client=client, part_points=part_points)
    doc = result.to_dict()
    write_json_atomic(out, doc)
    summary, lines = _slice_summary(result)
    summary = {"command": "slice", "source": str(cloud), "output": str(out), "layer_height_mm": h,
               "points": len(cloud_), "frame": doc["frame"], "params": doc["params"], **summary,
               "notes": result.notes, "timings_s": {**result.timings, "wall": time.perf_counter() - t0}}
    emit(opts, summary, [cloud_line(cloud_)] + lines + [f"note: {n}" for n in result.notes] +
         [f"wrote {out} ({_size(out)}) in {time.perf_counter() - t0:.1f} s"])


@app.command("info")
@with_options(READING, OUTPUT)
def info_command(
    cloud: CloudArg,
    opts: Options,
    tolerance: Annotated[float | None, typer.Option(
        "--tolerance", metavar="MM", show_default=False, rich_help_panel="Layers",
        help="Also plan unequal slabs to this 99th-percentile deviation on the cloud's contours, as build "
             "--tolerance starts from (not built: estimated figures).")] = None,
    stock: Annotated[str | None, typer.Option(
        "--stock", metavar="MM,MM,...", show_default=False, rich_help_panel="Layers",
        help="With --tolerance: every slab one of these thicknesses (mm); the plan says how many of each.")] = None,
):
    """Describe a cloud: points, bounds, a units guess, spacing, noise and a layer height to start from,
    with estimated slab counts for a few tolerances (or, with --tolerance, the plan build would start from).

    Bounds are given in the file's frame (scaled to mm) and in the build frame (z along --axis).
    Spacing is the median nearest-neighbour distance; noise the median scatter of the points about
    local quadratic fits (both mm).

    [bold]Example[/bold]:

    \b
      thicklayer info samples/bunny.ply --axis y
    """
    from .errors import InputError
    check_tolerance(tolerance)
    stock_mm = parse_stock(stock)
    if stock_mm is not None and tolerance is None:
        raise InputError("--stock needs --tolerance MM here (the plan of the fewest stock slabs within it)")
    opts.tolerance = tolerance
    with progress_bars(opts) as bars:
        cloud_ = read_input(cloud, opts, bars)
        from .core.io import describe_cloud
        with bars.stage("statistics"):
            d = describe_cloud(cloud_)
        from .planning.adaptive import plan_lines
        d["adaptive"], plan_text = plan_lines(cloud_, tolerance, stock_mm, bars)
    height = d["extent_mm"][2]
    h = suggest_layer_height(height, d["spacing_mm"] or 0.0)
    d.update(command="info", axis=opts.axis, suggested_layer_height_mm=h,
             suggested_layers=max(1, int(math.floor(height / h + 1e-9))))
    lo, hi = d["bounds_input_mm"]["min"], d["bounds_input_mm"]["max"]
    e = d["extent_mm"]

    def mm(v):
        return "n/a" if v is None else f"{v:.3g} mm"

    lines = [
        f"{cloud}",
        f"  points        {d['points']:,}" + ("  (with normals)" if d["normals"] else "")
        + ("  (with the scanner's view directions: grazing points weigh less)" if d.get("views") else ""),
        f"  bounds (file) x {lo[0]:.4g} .. {hi[0]:.4g}   y {lo[1]:.4g} .. {hi[1]:.4g}   "
        f"z {lo[2]:.4g} .. {hi[2]:.4g} mm",
        f"  size (build)  {e[0]:.4g} x {e[1]:.4g} x {e[2]:.4g} mm, height {e[2]:.4g} mm along {opts.axis}",
        f"  units         {d['units_guess']}",
        f"  spacing       {mm(d['spacing_mm'])} (median nearest neighbour)",
        f"  noise         {mm(d['noise_mm'])} (median scatter about local fits)",
        f"  layer height  try --layer-height {h:g} ({d['suggested_layers']} slabs)",
    ] + [f"  {line}" for line in plan_text] + [f"  note          {n}" for n in d["notes"]]
    emit(opts, d, lines)


@app.command("build")
@with_options(LAYERS, READING, BUILDING_SLICER, CHECKS, OUTPUT)
def build_command(
    cloud: CloudArg,
    output: Annotated[Path, typer.Option("--output", "-o", metavar="PART.step", show_default=False,
                                         help="STEP file to write (AP214, mm, exact B-spline slabs, one "
                                              "product per slab).")],
    opts: Options,
    sides: SidesOpt = Sides.slanted,
    vertical: VerticalOpt = Vertical.mid,
    stl: Annotated[Path | None, typer.Option("--stl", metavar="PART.stl", show_default=False,
                                             help="Also write a binary STL of the united part.")] = None,
    three_mf: Annotated[Path | None, typer.Option("--3mf", metavar="PART.3mf", show_default=False,
                                                  help="Also write a 3MF (mm) of the united part.")] = None,
    report: Annotated[Path | None, typer.Option("--report", metavar="REPORT.json", show_default=False,
                                                help="Write the deviation report (per slab and overall "
                                                     "median, p95, max distance from the cloud, mm) and the "
                                                     "build's figures as JSON.")] = None,
    mesh_tolerance: Annotated[float | None, typer.Option(
        "--mesh-tolerance", metavar="MM", show_default=False,
        help="Chord tolerance (mm) of the STL/3MF tessellation. Default: 0.01, the part's own "
             "mesh, which the deviation is measured on.")] = None,
    tolerance: Annotated[float | None, typer.Option(
        "--tolerance", metavar="MM", show_default=False, rich_help_panel="Layers",
        help="Unequal slabs instead of --layer-height: as few as can be, each within this 99th-percentile "
             "distance (mm) of the cloud's points between its planes, measured on the built part.")] = None,
    stock: Annotated[str | None, typer.Option(
        "--stock", metavar="MM,MM,...", show_default=False, rich_help_panel="Layers",
        help="The sheet thicknesses you have (mm), e.g. 6,9,12,18,25: every slab is one of them. With "
             "--tolerance the fewest slabs that meet it; with --layers N the most accurate N.")] = None,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", metavar="local|tcp://HOST:PORT", show_default=False,
        help="Read, slice, loft and check on a Dask cluster: 'local' starts one on this machine for the run, "
             "tcp://HOST:PORT uses a running scheduler. The workers read the file; the part is the one built "
             "without from the same contours (the votes alone, as slice --scheduler).")] = None,
    cluster_workers: ClusterWorkers = 2,
    worker_memory: WorkerMemory = "3GiB",
    part_points: PartPoints = 400_000,
):
    """Build a thick-layer part from a point cloud: slice, loft the slabs, unite them, write STEP
    (and STL, 3MF), and measure how far the part is from the cloud.

    The part is in the build frame (z along --axis, mm); the report gives the rotation and offset back
    to the file's frame. Open contours (gaps in the scan) are closed across the gap unless
    --no-close-gaps is given, in which case a slab on an open contour is refused.

    [bold]Example[/bold] (the bundled bunny, up = +y, 10 mm slabs with curved sides):

    \b
      thicklayer build samples/bunny.ply --axis y --layer-height 10 \\
          --sides curved -o out/bunny.step --stl out/bunny.stl --report out/report.json
    """
    t0 = time.perf_counter()
    from .planning.params import build_param_refusal
    why = build_param_refusal("mesh_tolerance", mesh_tolerance, "--mesh-tolerance")
    if mesh_tolerance is not None and why:
        from .errors import InputError
        raise InputError(why, hint="e.g. --mesh-tolerance 0.05")
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        from .errors import InputError
        raise InputError(f"--tolerance must be a positive number of mm, got {tolerance:g}",
                         hint="the largest deviation a slab may have, e.g. --tolerance 0.5")
    stock_mm = parse_stock(stock)  # before any file is touched
    opts.tolerance, opts.sides = tolerance, sides.value  # what --axis auto compares directions by
    targets = {"step": preflight(output, (".step", ".stp"), "-o")}
    for key, path, suffix, flag in (("stl", stl, ".stl", "--stl"), ("3mf", three_mf, ".3mf", "--3mf"),
                                    ("report", report, ".json", "--report")):
        if path is not None:
            targets[key] = preflight(path, (suffix,), flag)
    opts.slicer.setdefault("close_gaps", True)
    cluster = contextlib.nullcontext()
    if scheduler is not None:  # checked, and the cluster reached (or started), before the cloud is read
        _no_auto_axis(opts)
        from .distributed.building import cluster_arguments
        from .distributed.cluster import cluster_client
        cluster_arguments(scheduler, {"workers": cluster_workers})
        cluster = cluster_client(scheduler, cluster_workers, worker_memory)
    with progress_bars(opts) as bars, cluster as client:
        if client is None:
            cloud_ = read_input(cloud, opts, bars)
        else:  # the workers read the file: this process holds its points only for --tolerance / --stock
            from .distributed.files import read_on_cluster
            cloud_ = read_on_cluster(cloud, client, units=opts.units, axis=opts.axis, part_points=part_points,
                                     progress=bars)
            if tolerance is not None or stock_mm is not None:
                from .distributed.building import adaptive_refusal
                adaptive_refusal(cloud_)
                cloud_ = cloud_.gather()
        h = layer_height_for(cloud_, opts) if tolerance is None and stock_mm is None else \
            adaptive_checks(cloud_, opts, tolerance, stock_mm)
        if client is None:
            from .core.slicer import Slicer
            slicer = Slicer(cloud_, opts.slice_params(), bars)
        else:
            from .distributed.cluster import ClusterSlicer
            slicer = ClusterSlicer(cloud_, opts.slice_params(), client=client, part_points=part_points, progress=bars)
        part = build_from_options(slicer, h, opts, sides, vertical, bars, tolerance=tolerance, stock=stock_mm,
                                  scheduler=client)
        files = {k: str(v) for k, v in targets.items()}
        with outputs.together():  # every file in place at the end, or none
            with bars.stage("step"):
                part.export_step(targets["step"])
            if "stl" in targets:
                with bars.stage("stl"):
                    part.export_stl(targets["stl"], tolerance=mesh_tolerance)
            if "3mf" in targets:
                with bars.stage("3mf"):
                    part.export_3mf(targets["3mf"], tolerance=mesh_tolerance)
            with bars.stage("deviation"):
                deviation = part.deviation(cloud_)
            summary = build_summary(part, deviation, slicer, cloud_, files, time.perf_counter() - t0)
            if "report" in targets:
                write_json_atomic(targets["report"], summary, indent=2)
    o = deviation.overall
    lines = [cloud_line(cloud_),
             f"built {len(part.slabs)} slabs of {thickness_text(part)} with {sides.value} sides: "
             f"volume {part.volume / 1e3:,.1f} cm^3" + _topology(summary)]
    if part.adaptive is not None:
        lines += [f"  {line}" for line in part.adaptive.summary()]
    lines += [f"wrote {files[k]} ({_size(targets[k])})" for k in ("step", "stl", "3mf") if k in targets]
    lines += [f"distance from the cloud's {o['count']:,} points to the part: median {o['median']:.3f} mm, "
              f"p95 {o['p95']:.3f} mm, max {o['max']:.3f} mm"]
    if o.get("outside_planes"):
        lines.append(f"  {o['outside_planes']:,} of them lie beyond the first or last plane (not in any slab)")
    if o.get("outside_slabs", 0) > o.get("outside_planes", 0):
        lines.append(f"  {o['outside_slabs'] - o.get('outside_planes', 0):,} of them lie in slabs the part left out "
                     "(no contour to build them on)")
    # what the build repaired or estimated (a cap guessed, a side made ruled, a contour not built)
    lines += [f"note: {n}" for n in part.notes]
    lines += ["", deviation.table(), ""]
    if "report" in targets:
        lines.append(f"wrote {files['report']}")
    lines.append(f"done in {time.perf_counter() - t0:.1f} s")
    emit(opts, summary, lines)


def _stock_of(part, slab) -> float | None:
    return getattr(slab, "stock", None)  # set from the plan by build_part (AdaptivePlan.stock_of)


def _topology(summary: dict[str, Any]) -> str:
    bodies, genus = summary.get("bodies"), summary.get("genus")
    if bodies and bodies > 1:
        return f", in {bodies} separate bodies (a neck thinner than a slab, or a missing contour, parts them)"
    return f", genus {genus}" if genus is not None else ""


def build_summary(part, deviation, slicer, cloud, files: dict[str, str], wall: float) -> dict[str, Any]:
    """What ``build --report`` writes and ``build --json`` prints."""
    try:
        genus = part.genus
    except Exception:  # the union body may not offer it; the figure is informative only
        genus = None
    try:
        bodies = part.bodies
    except Exception:
        bodies = None
    return {
        "command": "build",
        "source": cloud.source,
        "points": len(cloud),
        "files": files,
        "sides": part.sides,
        "vertical": part.vertical,
        "layer_height_mm": part.layer_height,
        "planes_mm": [float(z) for z in part.planes],
        "frame": part.frame or cloud.frame_dict(),
        "axis_auto": [s.to_dict() for s in cloud.axis_choice] if hasattr(cloud, "axis_choice") else None,
        "volume_mm3": part.volume,
        "bodies": bodies,
        "genus": genus,
        "slabs": [{"index": s.index, "name": s.name, "z0": s.z0, "z1": s.z1, "thickness_mm": s.z1 - s.z0,
                   "stock_mm": _stock_of(part, s), "volume_mm3": s.volume,
                   "prismatoid_volume_mm3": s.prismatoid_volume, "kinds": list(s.kinds)} for s in part.slabs],
        "adaptive": part.adaptive.to_dict() if part.adaptive is not None else None,
        "deviation": deviation.to_dict(),
        "slicer_params": slicer.resolved,
        "build_params": part.params.to_dict(),
        "notes": list(part.notes),
        "warnings": list(getattr(part, "warnings", [])),
        "timings_s": {**part.timings, "wall": wall},
    }


#: Triangles above which the preview re-tessellates the part coarser (mm chord) before drawing it.
PREVIEW_MAX_FACES, PREVIEW_MESH_TOLERANCE = 150_000, 0.25


@app.command("preview")
@with_options(LAYERS, READING, SLICER, OUTPUT)
def preview_command(
    cloud: CloudArg,
    output: Annotated[Path, typer.Option("--output", "-o", metavar="DIR", show_default=False,
                                         help="Folder for the PNG pictures (created if missing).")],
    opts: Options,
    count: Annotated[int, typer.Option("--plan-layers", metavar="N", min=1, max=12,
                                       help="How many layers to show in plan view with their votes.")] = 4,
    part: Annotated[bool, typer.Option("--part/--no-part", help="Also build the part and draw it coloured by "
                                       "its deviation from the cloud (needs the CAD kernel; slower).")] = True,
    sides: SidesOpt = Sides.slanted,
    vertical: VerticalOpt = Vertical.mid,
):
    """Render PNG pictures: the contours of every layer over the cloud in 3D, a few layers in plan view
    with their votes, and the part coloured by its deviation from the cloud.

    Writes DIR/contours.png, DIR/votes.png and (unless --no-part) DIR/deviation.png. The contours are
    cut at mid-slab; the part is built as 'thicklayer build' would (gaps closed unless --no-close-gaps).
    Rendering is headless (matplotlib, Agg): no display needed.

    [bold]Example[/bold]:

    \b
      thicklayer preview samples/bunny.ply --axis y --layer-height 10 -o out/preview
    """
    from .errors import InputError
    t0 = time.perf_counter()
    folder = Path(output)
    if folder.suffix.lower() == ".png":
        raise InputError(f"-o {folder}: give a folder, not a file", hint=f"e.g. -o {folder.parent / 'preview'}")
    if folder.exists() and not folder.is_dir():
        raise InputError(f"-o {folder}: exists and is not a folder", hint="give a new or existing folder")
    names = ("contours", "votes", "deviation") if part else ("contours", "votes")
    pngs = outputs.FileSet(folder, "-o")
    pngs.check()  # a new or empty folder, or an earlier preview's: not one with other files
    targets = {name: folder / f"{name}.png" for name in names}
    if part:
        opts.slicer.setdefault("close_gaps", True)
    extra: dict[str, Any] = {}
    with progress_bars(opts) as bars, pngs:  # the pictures replace an earlier preview's as a set
        cloud_ = read_input(cloud, opts, bars)
        h = layer_height_for(cloud_, opts)
        from .core.planes import slice_heights
        from .core.slicer import Slicer
        z = cloud_.points[:, 2]
        zs = slice_heights(float(z.min()), float(z.max()), h if opts.layers is None else None, opts.layers,
                           opts.z_start)
        slicer = Slicer(cloud_, opts.slice_params(), bars)
        layers = slicer.slice_at(zs, keep_votes=True)
        from . import preview
        with bars.stage("drawing"):
            pngs.write("contours.png", lambda tmp: preview.render_contours(
                cloud_.points, layers, tmp, title=f"{Path(cloud).name}: {len(layers)} layers of {h:.3g} mm, "
                                                  "contours at mid-slab"))
            shown = preview.pick_layers(layers, count)
            pngs.write("votes.png", lambda tmp: preview.render_votes(layers, tmp, count=count))
        if part:
            built = build_from_options(slicer, h, opts, sides, vertical, bars)
            with bars.stage("deviation"):
                deviation = built.deviation(cloud_)
            with bars.stage("drawing"):
                mesh = built.mesh()
                if len(mesh.faces) > PREVIEW_MAX_FACES:
                    mesh = built.mesh(tolerance=PREVIEW_MESH_TOLERANCE)
                o = deviation.overall
                pngs.write("deviation.png", lambda tmp: preview.render_deviation(
                    mesh.vertices, mesh.faces, deviation.distances, tmp, points=cloud_.points,
                    title=f"{len(built.slabs)} slabs, {sides.value} sides: median {o['median']:.2f} mm, "
                          f"p95 {o['p95']:.2f} mm, max {o['max']:.2f} mm from the cloud"))
            extra["deviation"] = deviation.to_dict()
    from .core.types import SliceResult
    summary, lines = _slice_summary(SliceResult(layers))
    pictures = {k: str(v) for k, v in targets.items()}
    summary = {"command": "preview", "source": str(cloud), "output": str(folder), "pictures": pictures,
               "plan_layers": [L.index for L in shown], "layer_height_mm": h, **summary, **extra,
               "params": slicer.resolved, "timings_s": {"wall": time.perf_counter() - t0}}
    emit(opts, summary, [cloud_line(cloud_)] + lines +
         [f"wrote {p} ({_size(Path(p))})" for p in pictures.values()] +
         [f"done in {time.perf_counter() - t0:.1f} s"])


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------

def _register_plugins(target: typer.Typer = app) -> None:
    """Let ``thicklayer.fabrication.cli`` add its commands (``register(app)``), if it exists."""
    try:
        spec = importlib.util.find_spec("thicklayer.fabrication.cli")
    except (ImportError, ValueError):
        spec = None
    if spec is not None:
        importlib.import_module("thicklayer.fabrication.cli").register(target)


_register_plugins()


def _usage_hint(argv: list[str], message: str = "") -> str:
    m = re.search(r"Invalid value for '(--[\w-]+)'", message)
    if m and "valid number" in message:  # a decimal comma: --layer-height 2,5
        values = [b for a, b in zip(argv, argv[1:]) if a == m.group(1)]
        values += [a.split("=", 1)[1] for a in argv if a.startswith(m.group(1) + "=")]
        comma = next((v for v in values if re.fullmatch(r"[+-]?\d*,\d+", v)), None)
        if comma is not None:
            return f"write decimals with a point: {m.group(1)} {comma.replace(',', '.')}"
    names = [a for a in argv if not a.startswith("-")]
    command = names[0] if names and names[0] in {c.name for c in typer.main.get_command(app).commands.values()} else ""
    return f"see 'thicklayer {command} --help'".replace("  ", " ")


@functools.cache
def _quiet_children() -> None:
    """Worker processes forked by a command leave Ctrl-C and SIGTERM to the command (which ends them)
    instead of each printing its own traceback, and die with it (:mod:`thicklayer.children`)."""
    from .children import as_worker
    if hasattr(os, "register_at_fork"):
        parent = [os.getpid()]
        os.register_at_fork(before=lambda: parent.__setitem__(0, os.getpid()),
                            after_in_child=lambda: as_worker(parent[0]))


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM does what Ctrl-C does while a command runs (then the previous handler is back)."""
    import signal

    from .children import terminate_as_interrupt
    try:
        previous = signal.signal(signal.SIGTERM, terminate_as_interrupt)
    except ValueError:  # not the main thread: leave SIGTERM alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (the console script exits with it)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    _quiet_children()
    command = typer.main.get_command(app)
    try:
        with _sigterm_as_interrupt():
            rv = command.main(args=argv, prog_name="thicklayer", standalone_mode=False)
    except CliError as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # plain 'thicklayer': the help is printed, no error
            sys.stdout.flush()
            return 0
        code = getattr(exc, "exit_code", EXIT_CODES["usage"])
        hint = f" (hint: {_usage_hint(argv, exc.format_message())})" if code == EXIT_CODES["usage"] else ""
        message = f"{one_line(exc.format_message())}{hint}"
        sys.stderr.write(f"thicklayer: error: {message}\n")
        sys.stderr.flush()
        options = argv[:argv.index("--")] if "--" in argv else argv
        if "--json" in options:  # the error as a JSON document too, as for every other error
            ctx = getattr(exc, "ctx", None)
            name = ctx.info_name if ctx is not None and ctx.parent is not None else ""
            sys.stdout.write(json.dumps({"command": name or "", "error": message, "exit_code": code}) + "\n")
            sys.stdout.flush()
        return code
    except typer.Abort:
        sys.stderr.write("thicklayer: interrupted\n")
        return EXIT_CODES["interrupted"]
    return rv if isinstance(rv, int) else 0


def console() -> None:
    """The ``thicklayer`` console script: :func:`main`, and the process ends with its code.

    The process ends at once (``os._exit``) after flushing its output: by then its files are
    written or cleaned up and its children gone. A normal interpreter shutdown while a surfel
    fit's threads are still inside a native library can crash an interrupted run (exit -11 after
    the 'interrupted' line), and on a finished one it only tears down numpy and scipy (about 0.1 s
    of a 3 s slice). Tests call :func:`main`.
    """
    code = main()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # (a closed pipe: the code Python's own shutdown gives then)
            code = code or 120
    os._exit(code)


if __name__ == "__main__":  # python -m thicklayer.cli
    console()
