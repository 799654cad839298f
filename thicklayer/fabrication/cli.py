"""Fabrication commands: ``sheets``, ``gcode``, ``assembly`` (registered into ``thicklayer`` by :func:`register`).

Light at import (typer and the standard library only), as the main command
line requires; each command loads the core and the kernel when it runs. They
build the part as ``thicklayer build`` does (same slicer options, gaps closed
unless ``--no-close-gaps``), optionally drill registration holes
(``--dowels``), and write their files atomically.

The options, the parsed options and the shared steps come from
:mod:`thicklayer.commands`; this module never imports :mod:`thicklayer.cli`
(which calls :func:`register`). (No ``from __future__ import annotations``
here: the commands' annotations are evaluated inside :func:`register`.)
"""


import math
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer


class FeedMode(str, Enum):
    inverse_time = "inverse-time"
    xy = "xy"


def _o(*decls: str, panel: str, **kw) -> Any:
    return typer.Option(*decls, rich_help_panel=panel, show_default=False, **kw)


#: Registration options, shared by the three commands: (name, annotation, default).
DOWELS = [
    ("dowels", Annotated[int, _o("--dowels", panel="Registration", metavar="N", min=0,
                                 help="Dowel pins per joint between slabs (2 fixes position and turn), in holes "
                                      "through the slabs where both have material. Default: 0 (none).")], 0),
    ("dowel_diameter", Annotated[float, _o("--dowel-diameter", panel="Registration", metavar="MM",
                                           help="Diameter of the dowel holes, mm. Default: 8.")], 8.0),
    ("dowel_wall", Annotated[float | None, _o("--dowel-wall", panel="Registration", metavar="MM",
                                              help="Least material around a dowel hole, mm (keeps holes out of "
                                                   "thin walls). Default: the diameter.")], None),
]

#: Unequal slabs, as ``thicklayer build`` takes them: (name, annotation, default).
ADAPTIVE = [
    ("tolerance", Annotated[float | None, _o("--tolerance", panel="Layers", metavar="MM",
                                             help="Unequal slabs instead of --layer-height: as few as can be, each "
                                                  "within this 99th-percentile distance (mm) of the cloud's points "
                                                  "between its planes, measured on the built part.")], None),
    ("stock", Annotated[str | None, _o("--stock", panel="Layers", metavar="MM,MM,...",
                                       help="The sheet thicknesses you have (mm), e.g. 6,9,12,18,25: every slab "
                                            "is one of them. With --tolerance the fewest slabs that meet it; with "
                                            "--layers N the most accurate N.")], None),
]

#: What a G-code cut must keep to (mm, beyond the kerf); slabs read back farther off are named.
CUT_TOLERANCE_MM = 0.05

OutDir = Annotated[Path, typer.Option("--output", "-o", metavar="DIR", show_default=False,
                                      help="Folder for the files (created if missing).")]


def _positive(value: float | None, flag: str, zero_ok: bool = False) -> None:
    from ..errors import InputError

    if value is None:
        return
    ok = math.isfinite(value) and (value >= 0 if zero_ok else value > 0)
    if not ok:
        raise InputError(f"{flag} must be {'0 or more' if zero_ok else 'a positive number'}, got {value:g}")


def _machine(**settings):
    """The hot-wire :class:`Machine`, its settings checked first under the options' names (--travel-feed;
    the path's ``tolerance`` is --path-tolerance, --tolerance being the slabs')."""
    from ..errors import InputError
    from .hotwire import Machine, machine_refusal

    refused = machine_refusal(settings, lambda field: "--path-tolerance" if field == "tolerance" else
                              "--" + field.replace("_", "-"), label="")
    if refused:
        raise InputError(*refused)
    return Machine(**settings)


def _folder(path: Path, base, names: list[str]) -> Path:
    """Check an output folder before any heavy work: a folder (new, empty, or an earlier run's set, whose
    files are replaced as a set), not holding the input, with room to write beside it."""
    from ..errors import InputError
    from ..outputs import FileSet

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"-o {p}: exists and is not a folder", hint="give a new or existing folder")
    if not p.exists() and p.suffix.lower() in (".dxf", ".svg", ".nc", ".gcode", ".ngc", ".csv", ".json"):
        raise InputError(f"-o {p}: give a folder, not a file", hint=f"e.g. -o {p.with_suffix('')}")
    FileSet(p, "-o").check()
    return p


def _check_adaptive(opts, base) -> None:
    """--tolerance and --stock as ``build`` checks them, before any file is read; the stock in mm
    goes to ``opts.stock_mm``."""
    from ..errors import InputError

    if opts.tolerance is not None and not (math.isfinite(opts.tolerance) and opts.tolerance > 0):
        raise InputError(f"--tolerance must be a positive number of mm, got {opts.tolerance:g}",
                         hint="the largest deviation a slab may have, e.g. --tolerance 0.5")
    opts.stock_mm = base.parse_stock(opts.stock)


def _part(cloud: Path, opts, sides, vertical, bars, base):
    """Read, slice, build (and drill): (cloud, part, registration or None)."""
    opts.slicer.setdefault("close_gaps", True)
    opts.sides = getattr(sides, "value", sides)  # what --axis auto compares directions by
    cloud_ = base.read_input(cloud, opts, bars)
    tolerance, stock = opts.tolerance, opts.stock_mm
    h = base.layer_height_for(cloud_, opts) if tolerance is None and stock is None else \
        base.adaptive_checks(cloud_, opts, tolerance, stock)
    from ..core.slicer import Slicer

    slicer = Slicer(cloud_, opts.slice_params(), bars)
    part = base.build_from_options(slicer, h, opts, sides, vertical, bars, tolerance=tolerance, stock=stock)
    reg = None
    if opts.dowels:
        from .registration import drill, place_dowels

        with bars.stage("dowels"):
            reg = place_dowels(part, opts.dowels, opts.dowel_diameter, opts.dowel_wall)
            part = drill(part, reg)
    return cloud_, part, reg


def _check_dowels(opts) -> None:
    _positive(opts.dowel_diameter, "--dowel-diameter")
    _positive(opts.dowel_wall, "--dowel-wall", zero_ok=True)


def register(app: typer.Typer) -> None:
    """Add ``sheets``, ``gcode`` and ``assembly`` to the ``thicklayer`` app."""
    from .. import commands as base

    slicer = base.BUILDING_SLICER

    @app.command("sheets")
    @base.with_options(base.LAYERS, ADAPTIVE, base.READING, slicer, DOWELS, base.CHECKS, base.OUTPUT)
    def sheets_command(
        cloud: base.CloudArg,
        output: OutDir,
        opts: base.Options,
        sides: base.SidesOpt = base.Sides.slanted,
        vertical: base.VerticalOpt = base.Vertical.mid,
        dxf_approx: Annotated[float | None, typer.Option(
            "--dxf-approx", metavar="MM", show_default=False,
            help="Write the DXF contours as polylines within this chord tolerance (mm) of the exact B-splines, "
                 "for CAM that rejects splines. Default: exact SPLINE entities.")] = None,
        dxf_arcs: Annotated[bool, typer.Option(
            "--dxf-arcs", help="With --dxf-approx: circular arcs (polyline bulges) instead of line segments.")] = False,
    ):
        """Write cut sheets: per slab a DXF and an SVG with its bottom and top contours (and holes) on named
        layers, in mm, labelled with the slab's index, thickness and bevel range; and the sheet list
        (sheets.csv, sheets.json): index, thickness, outline box, face areas, volume.

        Layers: BOTTOM, BOTTOM_HOLES, TOP, TOP_HOLES, INSIDE (where a piece ends inside the slab), DOWELS,
        LABEL. Drawings are seen from above in the build frame (z along --axis). Contours are exact
        B-splines (DXF SPLINE, SVG cubic Beziers) unless --dxf-approx asks for polylines or arcs; a contour's
        sharp corners stay sharp in every form (a vertex of the curve; the label says how many).

        [bold]Example[/bold] (the bundled bunny, up = +y, 12 mm plywood, two dowels per joint):

        \b
          thicklayer sheets samples/bunny.ply --axis y --layer-height 12 --dowels 2 -o out/sheets
        """
        from .sheets import SheetOptions, write_sheets

        t0 = time.perf_counter()
        sheet_opts = SheetOptions(dxf_approx, dxf_arcs)
        _check_dowels(opts)
        _check_adaptive(opts, base)
        folder = _folder(output, base, ["sheets.csv", "sheets.json"])
        with base.progress_bars(opts) as bars:
            cloud_, part, reg = _part(cloud, opts, sides, vertical, bars, base)
            from .faces import part_faces

            faces = part_faces(part)
            with bars.stage("export"):
                extra = {"source": str(cloud), "sides": part.sides, "layer_height_mm": part.layer_height,
                         "adaptive": part.adaptive.to_dict() if part.adaptive is not None else None,
                         "frame": part.frame, "dxf": "spline" if dxf_approx is None else
                         {"approx_mm": dxf_approx, "arcs": dxf_arcs}}
                if reg is not None:
                    extra["registration"] = reg.to_dict()
                files = write_sheets(folder, faces, [s.volume for s in part.slabs], sheet_opts,
                                     reg.by_slab() if reg else None, extra)
        from .sheets import thickness_groups

        groups = thickness_groups(faces)
        summary = {"command": "sheets", "source": str(cloud), "output": str(folder), "slabs": len(faces),
                   "files": files, "by_thickness": groups, "registration": reg.to_dict() if reg else None,
                   "timings_s": {**part.timings, "wall": time.perf_counter() - t0}}
        lines = _built_lines(base, cloud_, part) + [
                 f"wrote {len(files['dxf'])} DXF and {len(files['svg'])} SVG sheets and {', '.join(files['list'])} "
                 f"to {folder}"]
        if len(groups) > 1 or any(g["stock_mm"] is not None for g in groups):  # what to buy: sheets per thickness
            lines.append("sheets: " + ", ".join(f"{g['slabs']} x {g['thickness_mm']:g} mm"
                                                + ("" if g["stock_mm"] is None else " stock") for g in groups))
        _finish(base, opts, summary, lines, reg, t0)

    @app.command("gcode")
    @base.with_options(base.LAYERS, ADAPTIVE, base.READING, slicer, DOWELS, base.CHECKS, base.OUTPUT)
    def gcode_command(
        cloud: base.CloudArg,
        output: OutDir,
        opts: base.Options,
        sides: base.SidesOpt = base.Sides.slanted,
        kerf: Annotated[float, _o("--kerf", panel="Cut", metavar="MM",
                                  help="Width the hot wire melts away, mm; the path runs half of it off the "
                                       "slab's sides. Default: 1.")] = 1.0,
        feed: Annotated[float, _o("--feed", panel="Cut", metavar="MM/MIN",
                                  help="Wire speed through the foam (on the faster block face), mm/min. "
                                       "Default: 300.")] = 300.0,
        travel_feed: Annotated[float, _o("--travel-feed", panel="Cut", metavar="MM/MIN",
                                         help="Speed of moves outside the foam, and the fastest a tower moves "
                                              "at all: a cut that would need a tower faster is slowed, mm/min. "
                                              "Default: 1000.")] = 1000.0,
        lead_in: Annotated[float, _o("--lead-in", panel="Cut", metavar="MM",
                                     help="Straight run before the wire enters the block (and after it leaves), "
                                          "mm. Default: 5.")] = 5.0,
        margin: Annotated[float, _o("--margin", panel="Cut", metavar="MM",
                                    help="Foam around the slab's outline on each side of the block, mm. "
                                         "Default: 5.")] = 5.0,
        path_tolerance: Annotated[float, _o("--path-tolerance", panel="Cut", metavar="MM",
                                            help="Largest distance of the machine's interpolated path from the "
                                                 "ideal one on the block faces, mm. Default: 0.01.")] = 0.01,
        feed_mode: Annotated[FeedMode, _o("--feed-mode", panel="Cut",
                                          help="inverse-time: G93, F = 1 / minutes per move; xy: G94 with F "
                                               "for the left tower's XY path. Default: inverse-time.")]
        = FeedMode.inverse_time,
        preheat: Annotated[float, _o("--preheat", panel="Cut", metavar="S",
                                     help="Dwell after the wire is switched on (M3), s. Default: 2.")] = 2.0,
        power: Annotated[float | None, _o("--power", panel="Cut", metavar="S",
                                          help="S word of the M3 that heats the wire. Default: none.")] = None,
        span: Annotated[float, _o("--span", panel="Machine", metavar="MM",
                                  help="Distance between the tower planes where X/Y and U/V are measured, mm. "
                                       "Default: 1000.")] = 1000.0,
        travel_x: Annotated[float, _o("--travel-x", panel="Machine", metavar="MM",
                                      help="X (and U) travel of the towers, mm. Default: 1000.")] = 1000.0,
        travel_y: Annotated[float, _o("--travel-y", panel="Machine", metavar="MM",
                                      help="Y (and V) travel of the towers, mm. Default: 500.")] = 500.0,
        block_offset: Annotated[float | None, _o("--block-offset", panel="Machine", metavar="MM",
                                                 help="From the left tower plane to the block's top face, mm. "
                                                      "Default: the block centred between the towers.")] = None,
        block_x: Annotated[float | None, _o("--block-x", panel="Machine", metavar="MM",
                                            help="X of the block's near edge, mm. Default: as near as fits.")]
        = None,
        block_y: Annotated[float | None, _o("--block-y", panel="Machine", metavar="MM",
                                            help="Y of the block's bottom, mm. Default: 0, or higher if the "
                                                 "towers need it.")] = None,
        mirror_x: Annotated[bool, _o("--mirror-x", panel="Machine",
                                     help="Your machine's X runs towards you (X, Y, left-to-right wire "
                                          "left-handed): place the slab so that it is not cut mirrored.")] = False,
    ):
        """Write 4-axis hot-wire G-code, one file per slab with ruled sides (--sides slanted or vertical).

        The slab stands with its thickness along the wire: the left tower (X/Y) traces its top contour, the
        right tower (U/V) its bottom contour, at matching points of the builder's own ruling (equal
        arc-length parameter, corners and knots kept), the wire's line offset half the kerf off the sides
        and extended from the block faces to the tower planes. A sharp corner is passed at both faces on one
        line (a miter round a convex corner, where the offsets cross in a concave one). Each loop has a straight lead-in and
        lead-out; holes are cut first from a drilled start hole (the program pauses with M0 to thread the
        wire). Feed is set at the foam. Every file is read back and its cut measured against the slab's
        ruled sides; the summary gives the largest deviation. Slabs a wire cannot cut in one pass (a
        contour ending or splitting inside the slab) or not within the machine's travel are listed with
        the reason and skipped: cut them from their sheets, or change --span / --block-offset.

        [bold]Example[/bold] (the bundled bunny, 25 mm foam, 1 mm kerf, towers 600 mm apart):

        \b
          thicklayer gcode samples/bunny.ply --axis y --layer-height 25 --kerf 1 --span 600 -o out/gcode
        """
        from ..errors import InputError
        from .faces import part_faces
        from .hotwire import HotWireError, hotwire_program, machine_limits, refusal_summary

        t0 = time.perf_counter()
        if sides == base.Sides.curved:
            raise InputError("a hot wire cuts ruled sides: --sides curved cannot be cut by it",
                             hint="use --sides slanted")
        _check_dowels(opts)
        _check_adaptive(opts, base)
        machine = _machine(span=span, travel_x=travel_x, travel_y=travel_y, block_offset=block_offset,
                           block_x=block_x, block_y=block_y, margin=margin, kerf=kerf, feed=feed,
                           travel_feed=travel_feed, lead_in=lead_in, tolerance=path_tolerance,
                           feed_mode=feed_mode.value, preheat=preheat, power=power, mirror_x=mirror_x)
        folder = _folder(output, base, [])
        with base.progress_bars(opts) as bars:
            cloud_, part, reg = _part(cloud, opts, sides, base.Vertical.mid, bars, base)
            holes = reg.by_slab() if reg else {}
            programs, skipped, refused = [], [], []
            all_faces = part_faces(part)
            with bars.stage("gcode"):
                for f in all_faces:
                    # every reason, the machine's limits first (they stop a slab whatever its shape)
                    reasons = machine_limits(f, machine)
                    if f.wire_refusal is not None:
                        reasons.append(HotWireError(f.wire_refusal, kind="shape"))
                    if not reasons:
                        try:
                            programs.append(hotwire_program(f, machine, holes.get(f.index, [])))
                        except HotWireError as e:  # beyond the machine, or no lead: say so, cut the others
                            reasons.append(e)
                    if reasons:
                        refused.append((f.index, reasons))
                        skipped.append({"slab": f.index, "name": f.name, "why": str(reasons[0]),
                                        "reasons": [str(e) for e in reasons]})
            if not programs:
                if not refused:
                    raise HotWireError(f"{cloud}: no slab to cut")
                why, hint = refusal_summary(refused, len(all_faces))
                raise HotWireError(f"no slab can be cut by this hot wire: {why}",
                                   hint=hint or "cut the slabs from their sheets (thicklayer sheets)")
            written = []
            from ..outputs import FileSet

            with bars.stage("export"), FileSet(folder, "-o") as programs_set:  # replaces an earlier set whole
                for p in programs:
                    staged = programs_set.path(f"{p.faces.name}.nc")
                    target = folder / staged.name
                    base.write_atomic(staged, lambda tmp, p=p: tmp.write_text(p.text, encoding="ascii"))
                    back = staged.read_text(encoding="ascii")
                    dev = p.deviation(back)
                    written.append({"slab": p.faces.index, "name": p.faces.name, "file": str(target),
                                    "thickness_mm": p.faces.thickness, "stock_mm": p.faces.stock,
                                    "moves": sum(1 for ln in back.splitlines() if ln.startswith("G1")),
                                    "deviation_mm": dev["max_mm"], "outside": dev["outside"],
                                    "twist_deg": p.twist_deg(),
                                    "block_mm": p.block_size(), "bevel_deg": list(p.faces.bevel_deg or (0, 0))})
        worst = max(w["deviation_mm"] for w in written)
        summary = {"command": "gcode", "source": str(cloud), "output": str(folder), "machine": machine.to_dict(),
                   "programs": written, "skipped": skipped, "deviation_max_mm": worst,
                   "registration": reg.to_dict() if reg else None,
                   "timings_s": {**part.timings, "wall": time.perf_counter() - t0}}
        lines = _built_lines(base, cloud_, part) + [
                 f"wrote {len(written)} G-code files to {folder}; read back, the cut is within {worst:.4f} mm of "
                 f"the ruled sides (kerf {kerf:g} mm aside)"]
        lines += [f"  {w['name']}: the cut is {w['deviation_mm']:.3f} mm off its ruled sides: they twist (the normal "
                  f"turns {w['twist_deg']:.0f} deg along a ruling), which a {kerf:g} mm kerf cannot follow exactly; "
                  "a thinner wire (--kerf) or thinner slabs follow it closer"
                  for w in written if w["deviation_mm"] > CUT_TOLERANCE_MM]
        lines += [f"  skipped {s['name']}: {'; '.join(r.split('): ', 1)[-1] for r in s['reasons'])}"
                  for s in skipped]
        _finish(base, opts, summary, lines, reg, t0)

    @app.command("assembly")
    @base.with_options(base.LAYERS, ADAPTIVE, base.READING, slicer, DOWELS, base.CHECKS, base.OUTPUT)
    def assembly_command(
        cloud: base.CloudArg,
        output: Annotated[Path, typer.Option("--output", "-o", metavar="PART.step", show_default=False,
                                             help="STEP assembly to write (AP214, mm).")],
        opts: base.Options,
        sides: base.SidesOpt = base.Sides.slanted,
        vertical: base.VerticalOpt = base.Vertical.mid,
        split: Annotated[bool, typer.Option("--split", help="Also write one STEP file per slab, "
                                            "PART_slabs/PART_layer_000.step, ..., each standing on z = 0 (the "
                                            "folder's files are replaced as a set).")] = False,
        in_place: Annotated[bool, typer.Option("--in-place", help="With --split: keep each slab at its "
                                               "height instead of standing it on z = 0.")] = False,
        stl: Annotated[Path | None, typer.Option("--stl", metavar="PART.stl", show_default=False,
                                                 help="Also write a binary STL of the united part (with its "
                                                      "dowel holes).")] = None,
    ):
        """Write the STEP assembly: one component per slab, named layer_000, ..., placed at its height,
        each slab's product standing on its bottom face; with --split also one STEP file per slab, the
        form a CAM operator loads one at a time. With --dowels the holes are cut from the slabs first.

        [bold]Example[/bold]:

        \b
          thicklayer assembly samples/bunny.ply --axis y --layer-height 12 --dowels 2 --split -o out/bunny.step
        """
        from ..outputs import FileSet, together
        from .assembly import sheet_solids, split_folder, write_assembly, write_split

        t0 = time.perf_counter()
        _check_dowels(opts)
        _check_adaptive(opts, base)
        if in_place and not split:
            from ..errors import InputError
            raise InputError("--in-place places the slab files of --split; without --split there are none "
                             "(the assembly always keeps each slab at its height)",
                             hint="add --split, or drop --in-place")
        target = base.preflight(output, (".step", ".stp"), "-o")
        stl_target = base.preflight(stl, (".stl",), "--stl") if stl is not None else None
        if split:
            FileSet(split_folder(target), "-o").check()  # new, empty or an earlier --split's: replaced as a set
        with base.progress_bars(opts) as bars:
            cloud_, part, reg = _part(cloud, opts, sides, vertical, bars, base)
            with together():  # the assembly, the slab files and the STL in place together, or none
                with bars.stage("step"):
                    sheets = [sheet_solids(s) for s in part.slabs]  # touching pieces of a slab fused into one
                    files = [str(write_assembly(target, part.slabs, target.stem, sheets))]
                    if split:
                        files += [str(p) for p in write_split(target, part.slabs, in_place, sheets)]
                if stl_target is not None:
                    with bars.stage("stl"):
                        part.export_stl(stl_target)
                        files.append(str(stl_target))
        summary = {"command": "assembly", "source": str(cloud), "files": files,
                   "slabs": [{"index": s.index, "name": s.name, "z0": s.z0, "z1": s.z1, "thickness_mm": s.z1 - s.z0,
                              "stock_mm": s.stock, "volume_mm3": s.volume,
                              "solids": len(sh.solids)} for s, sh in zip(part.slabs, sheets)],
                   "registration": reg.to_dict() if reg else None,
                   "timings_s": {**part.timings, "wall": time.perf_counter() - t0}}
        lines = _built_lines(base, cloud_, part) + [
                 f"wrote {files[0]} ({len(part.slabs)} named slabs at their heights)"]
        if split:
            lines.append(f"wrote {len(part.slabs)} slab files to {Path(files[1]).parent}: {Path(files[1]).name} ... "
                         f"{Path(files[len(part.slabs)]).name}")
        if stl_target is not None:
            lines.append(f"wrote {stl_target}")
        lines += [f"  {sh.note}" for sh in sheets if sh.note]
        _finish(base, opts, summary, lines, reg, t0)


def _built_lines(base, cloud, part) -> list[str]:
    lines = [base.cloud_line(cloud),
             f"built {len(part.slabs)} slabs of {base.thickness_text(part)} with {part.sides} sides"]
    if part.adaptive is not None:  # the plan: the count, what decides it, the stock, what is not chased
        lines += [f"  {line}" for line in part.adaptive.summary()]
    return lines


def _finish(base, opts, summary: dict, lines: list[str], reg, t0: float) -> None:
    """Add the dowel lines and the time, and print (human lines, or the summary with --json)."""
    if reg is not None:
        lines.append(f"dowels: {len(reg.dowels)} pins of {reg.diameter:g} mm in {len(reg.holes)} through holes")
        lines += [f"  {n}" for n in reg.notes]
    lines.append(f"done in {time.perf_counter() - t0:.1f} s")
    base.emit(opts, summary, lines)
