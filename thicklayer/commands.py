"""What the command-line modules share: options, the parsed :class:`Options`, errors, output and
progress, and the steps every command takes (read the cloud, pick the layer height, build the part).

:mod:`thicklayer.cli` defines the ``thicklayer`` app and its commands with these;
:mod:`thicklayer.fabrication.cli` adds ``sheets``, ``gcode`` and ``assembly`` with the same ones
(neither imports the other's commands). Light at import, like the command line: typer and the
standard library only; the core and the kernel load when a step runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import json
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Callable

import typer

from . import outputs

#: Command-line (usage) errors of the parser: typer's own since it vendors click, else click's.
CliError: type[Exception] = getattr(typer, "TyperException", None)
if CliError is None:  # pragma: no cover - typer versions built on an installed click
    import click

    CliError = click.ClickException

#: Exit codes: 0 success, 1 bad input (file or parameter), 2 bad command line,
#: 3 the method failed (contours or slabs), 4 an output could not be written,
#: 70 an internal error (a bug: rerun with --debug and report it), 130 interrupted.
EXIT_CODES = {"input": 1, "usage": 2, "method": 3, "output": 4, "internal": 70, "interrupted": 130}


class Sides(str, Enum):
    vertical = "vertical"
    slanted = "slanted"
    curved = "curved"


class Vertical(str, Enum):
    mid = "mid"
    outer = "outer"


# ---------------------------------------------------------------------------
# shared options, declared once and appended to the commands' signatures
# ---------------------------------------------------------------------------

def _opt(*decls: str, panel: str, **kw) -> Any:
    return typer.Option(*decls, rich_help_panel=panel, show_default=False, **kw)


def _reflow(doc: str | None) -> str:
    """Join the lines of each help paragraph (typer's rich help keeps them); ``\\b`` paragraphs stay."""
    paragraphs = inspect.cleandoc(doc or "").split("\n\n")
    return "\n\n".join(p if p.startswith("\b") else " ".join(p.split()) for p in paragraphs)


#: Reading options of every command that reads a cloud: (name, annotation, default).
READING = [
    ("units", Annotated[str, _opt("--units", panel="Reading", metavar="mm|cm|m|in",
                                  help="Length unit of the file's coordinates. Default: mm.")], "mm"),
    ("axis", Annotated[str, _opt("--axis", panel="Reading", metavar="x|y|z|VECTOR",
                                 help="Build direction in the file's frame; it becomes +z. 'x', 'y', 'z' "
                                      "(sign with '=': --axis=-y), three numbers '0,1,0', or 'auto': the "
                                      "direction needing the fewest slabs at --tolerance (or the least "
                                      "deviation at the layer height), the best candidates printed. Default: z.")],
     "z"),
]

#: Output options of every command.
OUTPUT = [
    ("quiet", Annotated[bool, _opt("--quiet", "-q", panel="Output",
                                   help="No progress bars and no summary; errors are still shown.")], False),
    ("json_out", Annotated[bool, _opt("--json", panel="Output",
                                      help="Print a machine-readable JSON summary to stdout instead of the "
                                           "human one.")], False),
    ("debug", Annotated[bool, _opt("--debug", panel="Output",
                                   help="Show the full traceback of an error.")], False),
]

#: Layer options: give one of them.
LAYERS = [
    ("layer_height", Annotated[float | None, _opt("--layer-height", panel="Layers", metavar="MM",
                                                  help="Slab thickness in mm (your stock: foam, plywood, "
                                                       "plate). Give this or --layers.")], None),
    ("layers", Annotated[int | None, _opt("--layers", panel="Layers", metavar="N",
                                          help="Number of slabs of equal thickness over the part's height. "
                                               "Give this or --layer-height.")], None),
    ("z_start", Annotated[float | None, _opt("--z-start", panel="Layers", metavar="MM",
                                             help="Put a slab boundary at this height (mm, build frame) "
                                                  "instead of at the part's bottom: moves every plane, e.g. "
                                                  "off a flat face that a note names.")], None),
]


#: The part's checks against its cloud (build, sheets, gcode, assembly).
CHECKS = [
    ("strict", Annotated[bool, _opt("--strict", panel="Checks",
                                    help="Fail (exit 3, nothing written) instead of warning when the part "
                                         "leaves out more than 1 % of the cloud, or falls apart into more "
                                         "bodies (or has other handles) than the cloud shows.")], False),
]


@dataclass(frozen=True)
class SlicerOption:
    """One command-line override of a :class:`~thicklayer.core.slicer.SliceParams` field."""

    field: str
    kind: type
    unit: str
    help: str
    default: str  # as documented; tests check it against SliceParams

    @property
    def flag(self) -> str:
        return "--" + self.field.replace("_", "-")

    def check(self, value) -> None:
        """Refuse a value outside the option's range (NaN, a negative distance, a zero width)."""
        from .core.limits import refusal

        why = None if self.kind is bool or value is None else \
            refusal(self.field, value, self.flag, "mm" if self.unit == "mm" else "")
        if why:
            from .errors import InputError
            raise InputError(why, hint=f"leave {self.flag} out for the default ({self.default})")


#: Every SliceParams field, its unit and its documented default ("derived: ..." when
#: SliceParams leaves it None and the slicer derives it from the cloud).
SLICER_OPTIONS = [
    SlicerOption("neighbours", int, "points", "Points per surfel fit (the paper's m).",
                 "derived: 20 (1 + 75 (noise/spacing)^2), 20 on clean scans, at most 80"),
    SlicerOption("attenuation", float, "", "Width of the Gaussian neighbour weights, as a fraction of "
                 "the neighbourhood radius.", "0.7"),
    SlicerOption("ridge", float, "", "Damping of the quadric's normal-direction terms.",
                 "derived: grows with noise / spacing"),
    SlicerOption("band", float, "mm", "Points within this distance (mm) of a slicing plane vote on it.",
                 "derived: the median surfel radius, 0.7 of it on noisy scans"),
    SlicerOption("reach", float, "surfel radii", "Votes farther than this many surfel radii from their "
                 "point are dropped.", "2.0"),
    SlicerOption("max_normal_z", float, "", "Near-horizontal surfels, |n_z| above this, do not vote.",
                 "0.995"),
    SlicerOption("separation", float, "mm", "Votes farther apart than this (mm) belong to different "
                 "contours.", "derived: 4 x the 90th-percentile point spacing, at least 1.5 mm"),
    SlicerOption("min_feature", float, "mm", "Contours smaller than this (mm) are dropped.",
                 "derived: the separation"),
    SlicerOption("min_weight", float, "", "Contours whose votes weigh less than this in total are dropped.",
                 "3.0"),
    SlicerOption("pole_spacing", float, "mm", "Arc length (mm) per B-spline control point.",
                 "derived: 2.5 x the point spacing, at least 1 mm, times 1 + 4 noise/spacing"),
    SlicerOption("smooth", float, "", "Fairness weight of the B-spline fit.", "0.0001"),
    SlicerOption("close_gaps", bool, "", "Close contours left open by gaps in the scan (an open base, "
                 "a shadow) across the gap; --no-close-gaps reports them open. build closes them unless "
                 "told not to (a slab needs a closed contour).", "off"),
    SlicerOption("voter_spacing", float, "mm", "Surfels are fitted, and votes cast, at one point per voxel "
                 "of this size (mm); their neighbourhoods still use every point.",
                 "derived: half the neighbourhood radius, spacing x sqrt(neighbours / pi) / 2"),
    SlicerOption("incidence_power", float, "", "Where the file records the scanner's view at each point "
                 "(merged range scans: a Stanford .conf, a range-image PLY, a PCD VIEWPOINT), points weigh "
                 "|normal . view| to this power in the surfel fits: grazing points sit off the surface; "
                 "0 weighs all alike.", "2.0"),
    SlicerOption("implicit_check", bool, "", "Check every plane's voted contours against the zero level of the "
                 "surfels' implicit surface: drop a contour that is not on the surface, and take the zero-level "
                 "loop where the votes miss it or leave it open (near-horizontal or sharp geometry); "
                 "--no-implicit-check slices on the votes alone.", "on"),
]


def _slicer_annotation(o: SlicerOption):
    text = f"{o.help} Default: {o.default}."
    if o.kind is bool:
        return Annotated[bool | None, _opt(f"{o.flag}/--no-{o.flag[2:]}", panel="Slicer", help=text)]
    metavar = {"mm": "MM", "points": "N"}.get(o.unit, "INT" if o.kind is int else "X")
    return Annotated[o.kind | None, _opt(o.flag, panel="Slicer", metavar=metavar, help=text)]


SLICER = [(o.field, _slicer_annotation(o), None) for o in SLICER_OPTIONS]
#: What --close-gaps does in the commands that build (build, sheets, gcode, assembly): on unless told not to.
CLOSE_GAPS_BUILD_HELP = ("Close contours left open by gaps in the scan (an open base, a shadow) across the gap: a "
                         "slab needs a closed contour. --no-close-gaps refuses to build a slab on an open contour "
                         "instead.")
#: The slicer options of the commands that build: --close-gaps on by default.
BUILDING_SLICER = [(o.field, _slicer_annotation(dataclasses.replace(o, help=CLOSE_GAPS_BUILD_HELP, default="on")
                                                if o.field == "close_gaps" else o), None)
                   for o in SLICER_OPTIONS]


@dataclass
class Options:
    """What the shared options resolve to, handed to a command as ``opts``."""

    units: str = "mm"
    axis: str = "z"
    quiet: bool = False
    json_out: bool = False
    debug: bool = False
    layer_height: float | None = None
    layers: int | None = None
    z_start: float | None = None
    slicer: dict[str, Any] = field(default_factory=dict)  # only the overrides given
    command: str = ""
    strict: bool = False
    warnings: list[str] = field(default_factory=list)  # the part's (build.check_part), printed by emit

    def slice_params(self):
        from .core.slicer import SliceParams
        return SliceParams(**self.slicer)


def with_options(*groups: list) -> Callable:
    """Give a command the shared options ``groups`` (READING, OUTPUT, LAYERS, SLICER).

    The decorated function takes ``opts: Options`` instead of them; it runs
    under :func:`guard`, so a :class:`~thicklayer.errors.ThickLayerError` or an
    ``OSError`` becomes one line on stderr and an exit code.
    """
    extra = [spec for group in groups for spec in group]
    slicer_fields = {o.field for o in SLICER_OPTIONS}

    def decorate(fn):
        sig = inspect.signature(fn, eval_str=True)
        own = [p for p in sig.parameters.values() if p.name != "opts"]
        added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=ann)
                 for name, ann, default in extra]

        @functools.wraps(fn)
        def command(**kwargs):
            opts = Options(command=fn.__name__.removesuffix("_command"))
            for name, _, _ in extra:
                value = kwargs.pop(name)
                if name in slicer_fields:
                    if value is not None:
                        opts.slicer[name] = value
                else:
                    setattr(opts, name, value)
            with guard(opts), outputs.outputs_of_command([kwargs.get("cloud")]):
                check_layer_options(opts)  # every option is checked before any file is touched
                for o in SLICER_OPTIONS:
                    o.check(opts.slicer.get(o.field))
                return fn(**kwargs, opts=opts)

        command.__doc__ = _reflow(fn.__doc__)
        command.__signature__ = sig.replace(parameters=own + added)
        command.__annotations__ = {p.name: p.annotation for p in own + added}
        return command

    return decorate


def check_layer_options(opts: Options) -> None:
    """Refuse a --layer-height, --layers or --z-start that is not a finite number of its range."""
    from .errors import InputError
    if opts.layer_height is not None and opts.layers is not None:
        raise InputError(f"both --layer-height {opts.layer_height:g} and --layers {opts.layers} were given",
                         hint="give one of them: the other follows from the part's height")
    if opts.layer_height is not None and not (math.isfinite(opts.layer_height) and opts.layer_height > 0):
        raise InputError(f"--layer-height must be a positive number of mm, got {opts.layer_height:g}",
                         hint="the slab thickness, e.g. --layer-height 10")
    if opts.layers is not None and opts.layers < 1:
        raise InputError(f"--layers must be an integer >= 1, got {opts.layers}", hint="e.g. --layers 10")
    if opts.z_start is not None and not math.isfinite(opts.z_start):
        raise InputError(f"--z-start must be a finite number of mm, got {opts.z_start:g}",
                         hint="a height in the build frame, e.g. --z-start 2.5")


# ---------------------------------------------------------------------------
# errors, output, progress
# ---------------------------------------------------------------------------

def one_line(text: str) -> str:
    return " ".join(str(text).split())


def fail(message: str, code: int, opts: Options | None = None) -> None:
    """Print ``thicklayer: error: message`` (one line) on stderr and exit with ``code``.

    With ``--json``, stdout also gets ``{"command", "error", "exit_code"}``.
    """
    message = one_line(message)
    sys.stderr.write(f"thicklayer: error: {message}\n")
    sys.stderr.flush()
    if opts is not None and opts.json_out:
        sys.stdout.write(json.dumps({"command": opts.command, "error": message, "exit_code": code}) + "\n")
        sys.stdout.flush()
    raise typer.Exit(code)


_CLI_NAMES = {"sides", "vertical", "layer_height", "layers", "z_start", "units", "axis", "mesh_tolerance"} \
    | {o.field for o in SLICER_OPTIONS}
_PY_SETTING = re.compile(r"\b([a-z_]+)=(?:'([^']*)'|\"([^\"]*)\"|(True|False|[\w.+-]+))")
#: A parameter named alone (``layer_height must be ...``, ``SliceParams.band``): a name with an
#: underscore, or any name after ``SliceParams.`` / ``BuildParams.``.
_PY_NAME = re.compile(r"(?<![\w./\\-])(?:(?:SliceParams|BuildParams)\.([a-z_]+)|([a-z]+_[a-z_]+))(?![\w/\\-]|\.\w)")


def cli_terms(message: str) -> str:
    """Say the library's ``close_gaps=True`` / ``sides='slanted'`` / ``layer_height`` as the options a user types.

    The library names its Python parameters; this maps those that are
    options of the command line (``z_start=3`` -> ``--z-start 3``,
    ``layer_height`` -> ``--layer-height``) and leaves every other word.
    """
    def option(m: re.Match) -> str:
        name = m.group(1)
        if name not in _CLI_NAMES:
            return m.group(0)
        value = next(g for g in m.groups()[1:] if g is not None)
        flag = "--" + name.replace("_", "-")
        if value in ("True", "False"):
            return flag if value == "True" else f"--no-{flag[2:]}"
        return f"{flag} {value}"

    def name(m: re.Match) -> str:
        field = m.group(1) or m.group(2)
        return "--" + field.replace("_", "-") if field in _CLI_NAMES else m.group(0)
    return _PY_NAME.sub(name, _PY_SETTING.sub(option, message))


def _os_message(exc: OSError) -> str:
    name = exc.filename or "an output file"
    what = exc.strerror or type(exc).__name__
    return f"{name}: cannot write ({what}) (hint: choose a folder you can write to, or free some space)"


@contextlib.contextmanager
def guard(opts: Options | None = None):
    """Turn the errors a user can meet into one line and an exit code (re-raise with ``--debug``)."""
    opts = opts or Options()
    try:
        yield
    except (typer.Exit, typer.Abort, CliError):
        raise
    except (Exception, KeyboardInterrupt) as exc:
        if opts.debug:
            raise
        fail(*explain(exc, opts.command), opts)


def explain(exc: BaseException, command: str = "") -> tuple[str, int]:
    """The one-line message (with a hint) and the exit code for an exception."""
    from .errors import ContourError, ExportError, LoftError, ThickLayerError
    cause: BaseException | None = exc
    while cause is not None and not isinstance(cause, KeyboardInterrupt):  # e.g. an import it broke
        cause = cause.__cause__ or cause.__context__
    if cause is not None:
        return "interrupted", EXIT_CODES["interrupted"]
    if isinstance(exc, ThickLayerError):
        if isinstance(exc, ExportError):
            code = EXIT_CODES["output"]
        elif isinstance(exc, (ContourError, LoftError)):
            code = EXIT_CODES["method"]
        else:
            code = EXIT_CODES["input"]
        message = cli_terms(str(exc))
        if not exc.hint:
            message += f" (hint: see 'thicklayer {command} --help')".replace("  ", " ")
        return message, code
    if isinstance(exc, OSError):
        return _os_message(exc), EXIT_CODES["output"]
    if isinstance(exc, MemoryError):
        return "out of memory (hint: subsample the cloud or use fewer layers)", EXIT_CODES["input"]
    return (f"internal error: {type(exc).__name__}: {exc} (hint: rerun with --debug and report it)",
            EXIT_CODES["internal"])


def preflight(path: str | os.PathLike, suffixes: tuple[str, ...], what: str) -> Path:
    """Check an output path before any heavy work: extension, folder (created), writable.

    Parameters
    ----------
    path : path-like
        Where the output will go.
    suffixes : tuple of str
        Accepted extensions, lower case with the dot (``(".step", ".stp")``).
    what : str
        The option that named it, for the message (``"-o"``, ``"--stl"``).

    Returns
    -------
    Path

    Raises
    ------
    InputError
        Wrong extension, or the path is a folder.
    OSError
        The folder cannot be created.
    ExportError
        The folder cannot be written to.
    """
    from .errors import InputError
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise InputError(f"{what} {p}: expected a {' or '.join(suffixes)} file, got "
                         f"{p.suffix or 'no extension'!r}", hint=f"name it like {p.stem or 'part'}{suffixes[0]}")
    if p.is_dir():
        raise InputError(f"{what} {p}: is a folder", hint=f"give a file name, e.g. {p / ('part' + suffixes[0])}")
    outputs.check_target(p, what)  # not the input, not a file thicklayer did not write
    # the folder is made when the file is written (outputs.atomic_write), not now: a run refused
    # later (a bad cloud) leaves no empty folder behind. Probe the nearest folder that exists.
    folder = p.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        from .errors import ExportError
        raise ExportError(f"{what} {p}: cannot write in {p.parent} ({folder} is a file, not a folder)",
                          hint="choose another output path")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=folder)
    except OSError as exc:  # name the output, not the probe
        from .errors import ExportError
        raise ExportError(f"{what} {p}: cannot write in {p.parent} ({exc.strerror or type(exc).__name__})",
                          hint="choose a folder you can write to, or free some space") from None
    os.close(fd)
    os.unlink(probe)
    return p


#: Write one file atomically (``write(tmp)`` fills a temporary sibling, then it replaces ``path``).
write_atomic = outputs.atomic_write


def write_json_atomic(path: str | os.PathLike, data: Any, indent: int | None = 1) -> Path:
    """:func:`write_atomic` for a JSON document (strict JSON: no NaN)."""
    return outputs.write_json(path, data, indent=indent)


def emit(opts: Options, summary: dict[str, Any], lines: list[str]) -> None:
    """Print the result: ``summary`` as JSON with ``--json``, else ``lines`` (unless ``--quiet``);
    then the part's warnings, loud, on stderr (also with ``--quiet``; in the JSON as ``warnings``)."""
    if opts.warnings:
        summary = {**summary, "warnings": list(opts.warnings)}
    if opts.json_out:
        sys.stdout.write(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    elif not opts.quiet:
        sys.stdout.write("\n".join(lines) + "\n")
    sys.stdout.flush()
    for w in opts.warnings:
        sys.stderr.write(f"thicklayer: WARNING: {one_line(w)} (--strict makes this an error)\n")
    sys.stderr.flush()


_STAGE_LABELS = {
    "reading": "reading the cloud",
    "surfels": "fitting surfels",
    "voting": "voting",
    "contours": "voting + fitting contours",
    "fitting": "fitting contours",
    "planning": "planning slabs",
    "slabs": "lofting slabs (CAD kernel)",
    "lofting": "lofting slabs (CAD kernel)",
    "union": "uniting slabs",
    "export": "writing files",
    "step": "writing STEP",
    "stl": "writing STL",
    "3mf": "writing 3MF",
    "deviation": "measuring the deviation",
    "drawing": "drawing pictures",
    "statistics": "spacing and noise",
}


class _Bars:
    """A progress callback ``(stage, done, total)`` drawing one rich bar per stage on stderr.

    A stage's clock starts when the previous stage ended (a stage may report
    for the first time only when it is done, e.g. one chunk of surfels).
    """

    def __init__(self, progress):
        self._progress = progress
        self._tasks: dict[str, Any] = {}
        self._since = progress.get_time()

    def __call__(self, stage: str, done: int, total: int) -> None:
        total = max(int(total), 1)
        if stage not in self._tasks:
            for other in self._tasks.values():  # a new stage means the previous ones are over
                self._finish(other)
            self._tasks[stage] = task = self._progress.add_task(_STAGE_LABELS.get(stage, stage), total=total)
            self._progress.tasks[-1].start_time = self._since  # backdate to the end of the last stage
        else:
            task = self._tasks[stage]
        self._progress.update(task, completed=int(done), total=total)
        if done >= total:
            self._since = self._progress.get_time()

    def _finish(self, task) -> None:
        t = next(t for t in self._progress.tasks if t.id == task)
        if not t.finished:
            self._progress.update(task, completed=t.total)

    @contextlib.contextmanager
    def stage(self, name: str):
        """A stage without its own reports (e.g. reading): a bar that fills when it ends."""
        self(name, 0, 1)
        yield
        self(name, 1, 1)


class _NoBars:
    def __call__(self, stage: str, done: int, total: int) -> None:
        pass

    @contextlib.contextmanager
    def stage(self, name: str):
        yield


@contextlib.contextmanager
def progress_bars(opts: Options):
    """Yield a progress callback: rich bars on stderr if it is a terminal and not ``--quiet``."""
    if opts.quiet or not sys.stderr.isatty():
        yield _NoBars()
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    with Progress(TextColumn("{task.description:<28}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=Console(stderr=True), transient=False) as progress:
        yield _Bars(progress)


# ---------------------------------------------------------------------------
# pieces the commands share
# ---------------------------------------------------------------------------

def read_input(cloud: Path, opts: Options, bars):
    from .core.io import read_cloud
    with bars.stage("reading"):
        if opts.axis.strip().lower() == "auto":  # the direction that needs the fewest slabs (planning.orientation)
            from .planning.orientation import read_auto
            got, ranking = read_auto(cloud, opts.units, tolerance=getattr(opts, "tolerance", None),
                                     layer_height=opts.layer_height, layers=opts.layers,
                                     sides=getattr(opts, "sides", "slanted"))
            opts.axis = ranking[0].axis_text
            return got
        return read_cloud(cloud, units=opts.units, axis=opts.axis)


def _axis_name(axis: str) -> str:
    return axis.strip() or "z"


def suggest_layer_height(extent_mm: float, spacing_mm: float = 0.0) -> float:
    """A starting layer height for thick-layer stock, mm.

    About a tenth of the part's height, rounded to 1, 2, 2.5 or 5 times a
    power of ten, kept within the thick-layer range 5-50 mm, but never more
    than a third of the height (at least three slabs) and never below four
    point spacings (a plane's band needs points on both sides).
    """
    if not extent_mm > 0:
        return 1.0
    raw = extent_mm / 10
    mag = 10 ** math.floor(math.log10(raw))
    nice = min((f * mag for f in (1, 2, 2.5, 5, 10)), key=lambda v: abs(math.log(v / raw)))
    h = min(max(nice, 5.0), 50.0, extent_mm / 3)
    return float(round(max(h, 4 * spacing_mm), 2))


def layer_height_for(cloud, opts: Options) -> float:
    """Check --layer-height / --layers (and --neighbours) against the cloud; refuse when neither is given."""
    import numpy as np

    from .core.checks import check_layer_height
    from .core.limits import neighbours_refusal
    from .errors import InputError
    size = float(np.ptp(cloud.points, axis=0).max())
    if size < 2.0:  # io's units guess says "probably metres" below this
        raise InputError(f"{cloud.source}: the part is only {size:.3g} mm across (read as {opts.units}); "
                         "thick layers are 5-50 mm", hint="are the coordinates in metres? give --units m")
    too_many = neighbours_refusal(opts.slicer.get("neighbours"), len(cloud), "--neighbours")
    if too_many:
        raise InputError(f"{cloud.source}: {too_many[0]}", hint=too_many[1])
    if opts.layer_height is None and opts.layers is None:
        extent = float(np.ptp(cloud.points[:, 2]))
        h = suggest_layer_height(extent)
        raise InputError(f"{cloud.source}: give the slab thickness: --layer-height MM or --layers N",
                         hint=f"this part is {extent:.4g} mm tall along {_axis_name(opts.axis)}; "
                              f"try --layer-height {h:g} (about {max(1, round(extent / h))} slabs)")
    h = check_layer_height(cloud, opts.layer_height, opts.layers, axis_name=_axis_name(opts.axis))
    from .core.planes import slab_planes
    z = cloud.points[:, 2]
    try:  # the planes slice and build will cut (a --z-start far off, --layers 1 with a plane inside)
        slab_planes(float(z.min()), float(z.max()), opts.layer_height, opts.layers, opts.z_start)
    except InputError as exc:
        raise InputError(f"{cloud.source}: {exc.message}", hint=exc.hint) from None
    return h


def cloud_line(cloud) -> str:
    import numpy as np
    e = np.ptp(cloud.points, axis=0)
    return "\n".join([f"read {cloud.source}: {len(cloud):,} points, {e[0]:.1f} x {e[1]:.1f} x {e[2]:.1f} mm "
                      "(build frame)"] + getattr(cloud, "axis_lines", []))  # what --axis auto chose, and why


SidesOpt = Annotated[Sides, typer.Option("--sides", help="Slab sides: vertical (prisms, the staircase), "
                                         "slanted (ruled between the slab's contours) or curved (smooth "
                                         "through contours inside the slab).")]
VerticalOpt = Annotated[Vertical, typer.Option("--vertical", help="For --sides vertical: extrude the mid-height "
                                               "contour (mid) or one enclosing the whole slab (outer: cut "
                                               "oversize, sand to finish).")]

CloudArg = Annotated[Path, typer.Argument(metavar="CLOUD", show_default=False,
                                          help="Scan file: .ply .xyz .txt .csv .asc .pcd .las .laz .e57 or a "
                                               "Stanford .conf.")]


@contextlib.contextmanager
def interrupt_after():
    """Hold Ctrl-C until the block ends, then raise it: an interrupt inside a C extension's
    initialisation (OCP takes seconds to import) surfaces as an ImportError or crashes the process."""
    import signal
    caught = []
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    except ValueError:  # not the main thread: nothing to hold
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def build_from_options(slicer, h: float, opts: Options, sides: Sides, vertical: Vertical, bars, tolerance=None, stock=None,
                       scheduler=None, cluster=None):
    with interrupt_after():  # load the CAD kernel whole, before any of it is used
        from .kernel import load

        load()
    from .build import build_part
    if tolerance is not None or stock is not None:
        part = build_part(slicer, layers=opts.layers, tolerance=tolerance, stock=stock, sides=sides.value,
                          vertical=vertical.value, progress=bars, z_start=opts.z_start, strict=opts.strict,
                          scheduler=scheduler, cluster=cluster)
    else:
        part = build_part(slicer, layer_height=h if opts.layers is None else None, layers=opts.layers,
                          sides=sides.value, vertical=vertical.value, progress=bars, z_start=opts.z_start,
                          strict=opts.strict, scheduler=scheduler, cluster=cluster)
    opts.warnings = list(part.warnings)
    return part


def parse_stock(text: str | None) -> list[float] | None:
    """``--stock 6,9,12`` as thicknesses in mm (None when not given); a clear error for a bad entry."""
    if text is None:
        return None
    from .errors import InputError
    out = []
    for item in text.split(","):
        try:
            v = float(item)
        except ValueError:
            raise InputError(f"--stock: {item.strip()!r} is not a thickness in mm",
                             hint="give thicknesses separated by commas, e.g. --stock 6,9,12,18,25") from None
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"--stock: thicknesses must be positive numbers of mm, got {item.strip()}",
                             hint="e.g. --stock 6,9,12,18,25")
        out.append(v)
    return out


def check_tolerance(tolerance: float | None) -> None:
    """--tolerance, when given, a positive number of mm."""
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        from .errors import InputError
        raise InputError(f"--tolerance must be a positive number of mm, got {tolerance:g}", hint="e.g. --tolerance 0.5")


def adaptive_checks(cloud, opts: Options, tolerance: float | None, stock: list[float] | None) -> None:
    """--tolerance / --stock against the other layer options, and the cloud's own checks."""
    from .errors import InputError
    check_tolerance(tolerance)
    if opts.layer_height is not None:
        raise InputError("give --layer-height (equal slabs) or --tolerance / --stock (thicknesses chosen), not both")
    if tolerance is not None and opts.layers is not None:
        raise InputError("give --tolerance or --layers with --stock, not both",
                         hint="--tolerance: the fewest slabs that meet it; --layers N: the most accurate N")
    if tolerance is None and opts.layers is None:
        raise InputError("--stock needs --tolerance MM (the fewest slabs within it) or --layers N")
    from dataclasses import replace
    layer_height_for(cloud, replace(opts, layers=opts.layers or 1))  # the cloud's checks (units, ...)


def thickness_text(part) -> str:
    """The slabs' thickness in words: one figure for equal slabs, the range for unequal ones."""
    if part.layer_height is not None:
        return f"{part.layer_height:.3g} mm"
    th = part.thicknesses
    return f"{th.min():.3g} to {th.max():.3g} mm"
