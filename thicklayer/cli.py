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
to add its own commands to :data:`app` (``@app.command()``); it can reuse
:func:`with_options`, :data:`READING`, :data:`OUTPUT`, :func:`preflight`,
:func:`write_atomic`, :func:`progress_bars` and :func:`emit` from here. It must
keep its module import light (no CAD kernel at import time).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib
import importlib.util
import inspect
import json
import math
import os
import re
import sys
import tempfile
import time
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
                                      "(sign with '=': --axis=-y) or three numbers '0,1,0'. Default: z.")],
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

def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def fail(message: str, code: int, opts: Options | None = None) -> None:
    """Print ``thicklayer: error: message`` (one line) on stderr and exit with ``code``.

    With ``--json``, stdout also gets ``{"command", "error", "exit_code"}``.
    """
    message = _one_line(message)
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
        sys.stderr.write(f"thicklayer: WARNING: {_one_line(w)} (--strict makes this an error)\n")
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

def _read(cloud: Path, opts: Options, bars):
    from .core.io import read_cloud
    with bars.stage("reading"):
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


def _layer_height(cloud, opts: Options) -> float:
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


def _cloud_line(cloud) -> str:
    import numpy as np
    e = np.ptp(cloud.points, axis=0)
    return f"read {cloud.source}: {len(cloud):,} points, {e[0]:.1f} x {e[1]:.1f} x {e[2]:.1f} mm (build frame)"


def _size(path: Path) -> str:
    n = path.stat().st_size
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.0f} kB"


SidesOpt = Annotated[Sides, typer.Option("--sides", help="Slab sides: vertical (prisms, the staircase), "
                                         "slanted (ruled between the slab's contours) or curved (smooth "
                                         "through contours inside the slab).")]
VerticalOpt = Annotated[Vertical, typer.Option("--vertical", help="For --sides vertical: extrude the mid-height "
                                               "contour (mid) or one enclosing the whole slab (outer: cut "
                                               "oversize, sand to finish).")]

CloudArg = Annotated[Path, typer.Argument(metavar="CLOUD", show_default=False,
                                          help="Scan file: .ply .xyz .txt .csv .asc .pcd .las .laz .e57 or a "
                                               "Stanford .conf.")]


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------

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
    cluster_workers: Annotated[int, typer.Option(
        "--cluster-workers", min=1, max=1024, help="With --scheduler local: worker processes.")] = 2,
    worker_memory: Annotated[str, typer.Option(
        "--worker-memory", help="With --scheduler local: memory limit of each worker (Dask's units).")] = "3GiB",
    part_points: Annotated[int, typer.Option(
        "--part-points", min=1000, help="With --scheduler: about how many points each part of the cloud "
                                        "(one task) holds.")] = 400_000,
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
            cloud_ = _read(cloud, opts, bars)
            h = _layer_height(cloud_, opts)
            result = slice_cloud(cloud_, layer_height=h if opts.layers is None else None, layers=opts.layers,
                                 params=opts.slice_params(), progress=bars, z_start=opts.z_start)
        else:  # the workers read the file: this process never holds its points
            from .distributed.cluster import cluster_client, slice_cloud_on_cluster
            from .distributed.files import read_on_cluster
            with cluster_client(scheduler, cluster_workers, worker_memory) as client:
                cloud_ = read_on_cluster(cloud, client, units=opts.units, axis=opts.axis, part_points=part_points,
                                         progress=bars)
                h = _layer_height(cloud_, opts)
                result = slice_cloud_on_cluster(cloud_, layer_height=h if opts.layers is None else None,
                                                layers=opts.layers, params=opts.slice_params(), progress=bars,
                                                z_start=opts.z_start, client=client, part_points=part_points)
    doc = result.to_dict()
    write_json_atomic(out, doc)
    summary, lines = _slice_summary(result)
    summary = {"command": "slice", "source": str(cloud), "output": str(out), "layer_height_mm": h,
               "points": len(cloud_), "frame": doc["frame"], "params": doc["params"], **summary,
               "notes": result.notes, "timings_s": {**result.timings, "wall": time.perf_counter() - t0}}
    emit(opts, summary, [_cloud_line(cloud_)] + lines + [f"note: {n}" for n in result.notes] +
         [f"wrote {out} ({_size(out)}) in {time.perf_counter() - t0:.1f} s"])


@app.command("info")
@with_options(READING, OUTPUT)
def info_command(cloud: CloudArg, opts: Options):
    """Describe a cloud: points, bounds, a units guess, spacing, noise and a layer height to start from.

    Bounds are given in the file's frame (scaled to mm) and in the build frame (z along --axis).
    Spacing is the median nearest-neighbour distance; noise the median scatter of the points about
    local quadratic fits (both mm).

    [bold]Example[/bold]:

    \b
      thicklayer info samples/bunny.ply --axis y
    """
    with progress_bars(opts) as bars:
        cloud_ = _read(cloud, opts, bars)
        from .core.io import describe_cloud
        with bars.stage("statistics"):
            d = describe_cloud(cloud_)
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
    ] + [f"  note          {n}" for n in d["notes"]]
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
    from .kernel.params import build_param_refusal
    why = build_param_refusal("mesh_tolerance", mesh_tolerance, "--mesh-tolerance")
    if mesh_tolerance is not None and why:
        from .errors import InputError
        raise InputError(why, hint="e.g. --mesh-tolerance 0.05")
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        from .errors import InputError
        raise InputError(f"--tolerance must be a positive number of mm, got {tolerance:g}",
                         hint="the largest deviation a slab may have, e.g. --tolerance 0.5")
    stock_mm = parse_stock(stock)  # before any file is touched
    targets = {"step": preflight(output, (".step", ".stp"), "-o")}
    for key, path, suffix, flag in (("stl", stl, ".stl", "--stl"), ("3mf", three_mf, ".3mf", "--3mf"),
                                    ("report", report, ".json", "--report")):
        if path is not None:
            targets[key] = preflight(path, (suffix,), flag)
    opts.slicer.setdefault("close_gaps", True)
    with progress_bars(opts) as bars:
        cloud_ = _read(cloud, opts, bars)
        h = _layer_height(cloud_, opts) if tolerance is None and stock_mm is None else \
            _adaptive_checks(cloud_, opts, tolerance, stock_mm)
        from .core.slicer import Slicer
        slicer = Slicer(cloud_, opts.slice_params(), bars)
        part = _build(slicer, h, opts, sides, vertical, bars, tolerance=tolerance, stock=stock_mm)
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
    lines = [_cloud_line(cloud_),
             f"built {len(part.slabs)} slabs of {_thickness_text(part)} with {sides.value} sides: "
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


def _build(slicer, h: float, opts: Options, sides: Sides, vertical: Vertical, bars, tolerance=None, stock=None):
    with interrupt_after():  # load the CAD kernel whole, before any of it is used
        import cadquery  # noqa: F401
        import manifold3d  # noqa: F401

        from .kernel import occ  # noqa: F401
    from .build import build_part
    if tolerance is not None or stock is not None:
        part = build_part(slicer, layers=opts.layers, tolerance=tolerance, stock=stock, sides=sides.value,
                          vertical=vertical.value, progress=bars, z_start=opts.z_start, strict=opts.strict)
    else:
        part = build_part(slicer, layer_height=h if opts.layers is None else None, layers=opts.layers,
                          sides=sides.value, vertical=vertical.value, progress=bars, z_start=opts.z_start,
                          strict=opts.strict)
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


def _adaptive_checks(cloud, opts: Options, tolerance: float | None, stock: list[float] | None) -> None:
    """--tolerance / --stock against the other layer options, and the cloud's own checks."""
    from .errors import InputError
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"--tolerance must be a positive number of mm, got {tolerance:g}", hint="e.g. --tolerance 0.5")
    if opts.layer_height is not None:
        raise InputError("give --layer-height (equal slabs) or --tolerance / --stock (thicknesses chosen), not both")
    if tolerance is not None and opts.layers is not None:
        raise InputError("give --tolerance or --layers with --stock, not both",
                         hint="--tolerance: the fewest slabs that meet it; --layers N: the most accurate N")
    if tolerance is None and opts.layers is None:
        raise InputError("--stock needs --tolerance MM (the fewest slabs within it) or --layers N")
    from dataclasses import replace
    _layer_height(cloud, replace(opts, layers=opts.layers or 1))  # the cloud's checks (units, ...)


def _thickness_text(part) -> str:
    if part.layer_height is not None:
        return f"{part.layer_height:.3g} mm"
    th = part.thicknesses
    return f"{th.min():.3g} to {th.max():.3g} mm"


def _stock_of(part, slab) -> float | None:
    plan = part.adaptive
    if plan is None or not plan.stock:
        return None
    return next((c.stock for c in plan.slabs if abs(c.z0 - slab.z0) < 1e-9 and abs(c.z1 - slab.z1) < 1e-9), None)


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
        cloud_ = _read(cloud, opts, bars)
        h = _layer_height(cloud_, opts)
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
            built = _build(slicer, h, opts, sides, vertical, bars)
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
    emit(opts, summary, [_cloud_line(cloud_)] + lines +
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
        message = f"{_one_line(exc.format_message())}{hint}"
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


if __name__ == "__main__":  # python -m thicklayer.cli
    sys.exit(main())
