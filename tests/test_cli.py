"""The command line, driven for real: measured geometry, every error path, atomic writes, start-up cost.

Most tests call :func:`thicklayer.cli.main` in-process (fast; it is what the
console script calls); the start-up tests run the installed ``thicklayer``
script in a subprocess.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BSpline

from thicklayer import cli
from thicklayer.core.slicer import SliceParams
from thicklayer.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
KERNEL_MODULES = ("cadquery", "OCP", "manifold3d", "trimesh")


def run(capsys, *argv) -> tuple[int, str, str]:
    """Run ``thicklayer *argv`` in-process; (exit code, stdout, stderr)."""
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def run_json(capsys, *argv) -> dict:
    rc, out, err = run(capsys, *argv, "--json")
    assert rc == 0, err
    return json.loads(out)


def one_error_line(err: str) -> str:
    """The error output must be exactly one line starting with 'thicklayer: error:'."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("thicklayer: error: "), err
    return lines[0]


#: An earlier run's contours file (thicklayer replaces only files it wrote: thicklayer.outputs.is_ours).
PREVIOUS = '{"schema": "thicklayer.contours", "layers": []}\n'


def leftovers(folder: Path) -> list[str]:
    """Temporary files a write may have left behind."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def eval_contour(c: dict, n: int = 1000) -> np.ndarray:
    """Points of a contour from the JSON, exactly as the README's schema says."""
    k, t = c["degree"], np.asarray(c["knots"])
    spline = BSpline(t, np.asarray(c["control_points"]), k)
    return spline(np.linspace(t[k], t[-k - 1], n))


# ---------------------------------------------------------------------------
# slice: measured geometry
# ---------------------------------------------------------------------------

def test_slice_sphere_contours_match_the_truth(capsys, clouds, tmp_path):
    """Contours of a clean sphere, read back with scipy's BSpline, lie on the exact circles.

    Tolerance: a sphere is a quadric, so the surfels reproduce it exactly and
    the votes fall on the true circle; what remains is the cubic B-spline's
    approximation of a circle with ~2 mm between control points (error of
    order 1e-3 mm), the fairness term and the 7-digit text file. 0.05 mm is
    1/17 of the point spacing: a fit that used the votes wrongly (wrong z,
    wrong frame, a stray contour) is off by far more.
    """
    out = tmp_path / "c.json"
    summary = run_json(capsys, "slice", clouds.sphere, "-o", out, "--layer-height", 10)
    doc = json.loads(out.read_text())
    assert doc["schema"] == "thicklayer.contours" and doc["units"] == "mm"
    R = clouds.R
    height = np.ptp(np.loadtxt(clouds.sphere)[:, 2])  # just under 2 R: samples miss the exact poles
    # one layer per slab that build makes: ceil(height / h), the top one mid-way up what the top slab holds
    assert len(doc["layers"]) == int(np.ceil(height / 10)) == summary["contours"]
    for layer, s_layer in zip(doc["layers"], summary["layers"]):
        assert len(layer["contours"]) == 1
        c = layer["contours"][0]
        assert c["closed"] and not c["hole"]
        truth = np.sqrt(R**2 - layer["z"] ** 2)
        p = eval_contour(c)
        r = np.linalg.norm(p, axis=1)
        assert np.max(np.abs(r - truth)) < 0.05, (layer["z"], truth, r.min(), r.max())
        # counter-clockwise (the guarantee for outer contours): positive shoelace area
        assert 0.5 * np.sum(p[:-1, 0] * p[1:, 1] - p[1:, 0] * p[:-1, 1]) > 0
        # the --json summary measures the same curve
        s = s_layer["contours"][0]
        assert s["area_mm2"] == pytest.approx(np.pi * truth**2, rel=2e-3)
        assert s["length_mm"] == pytest.approx(2 * np.pi * truth, rel=2e-3)
        assert np.hypot(*s["centroid_mm"]) < 0.05


def test_slice_plane_heights_and_layer_count(capsys, clouds, tmp_path):
    """Planes at zmin + (i + 1/2) h: --layers N gives N planes spread over the measured height."""
    summary = run_json(capsys, "slice", clouds.sphere, "-o", tmp_path / "c.json", "--layers", 4)
    pts = np.loadtxt(clouds.sphere)
    zmin, zmax = pts[:, 2].min(), pts[:, 2].max()
    h = (zmax - zmin) / 4
    assert summary["layer_height_mm"] == pytest.approx(h)
    assert [L["z"] for L in summary["layers"]] == pytest.approx(zmin + (np.arange(4) + 0.5) * h)


def test_axis_turns_the_build_direction(capsys, clouds, tmp_path):
    """--axis x slices an 80 x 60 x 45 ellipsoid across x: sections are pi b c (1 - (x/a)^2)."""
    out = tmp_path / "e.json"
    summary = run_json(capsys, "slice", clouds.ellipsoid, "-o", out, "--axis", "x", "--layers", 4)
    rotation = np.asarray(summary["frame"]["rotation"])
    assert rotation @ [1, 0, 0] == pytest.approx([0, 0, 1])
    a, b, c = 80.0, 60.0, 45.0
    for layer in summary["layers"]:
        (contour,) = layer["contours"]
        truth = np.pi * b * c * (1 - (layer["z"] / a) ** 2)
        assert contour["area_mm2"] == pytest.approx(truth, rel=0.01), layer["z"]
    assert summary["points"] == 8000


def test_units_scale_to_millimetres(capsys, clouds, tmp_path):
    """The sphere written in metres and read with --units m gives the mm sphere's contours."""
    s_m = run_json(capsys, "slice", clouds.sphere_m, "--units", "m", "-o", tmp_path / "m.json", "--layers", 3)
    s_mm = run_json(capsys, "slice", clouds.sphere, "-o", tmp_path / "mm.json", "--layers", 3)
    for a, b in zip(s_m["layers"], s_mm["layers"]):
        assert a["z"] == pytest.approx(b["z"], abs=1e-3)
        assert a["contours"][0]["area_mm2"] == pytest.approx(b["contours"][0]["area_mm2"], rel=1e-4)


def test_slicer_overrides_reach_the_slicer(capsys, clouds, tmp_path):
    out = tmp_path / "c.json"
    summary = run_json(capsys, "slice", clouds.sphere, "-o", out, "--layers", 2, "--neighbours", 30,
                       "--separation", 6.5, "--band", 2.5, "--close-gaps", "--pole-spacing", 3)
    params = json.loads(out.read_text())["params"]
    assert params == summary["params"]
    assert params["neighbours"] == 30 and params["separation"] == 6.5 and params["band"] == 2.5
    assert params["close_gaps"] is True and params["pole_spacing"] == 3.0
    # 3 mm between poles on a circle of length ~2 pi 34.6 mm: about 72 distinct poles
    c = summary["layers"][0]["contours"][0]
    assert 60 <= c["control_points"] - 3 <= 80


def test_every_slice_param_has_an_option_with_its_true_default():
    """Each SliceParams field has a --flag, and the default the help states is SliceParams' own."""
    fields = {f.name: f.default for f in dataclasses.fields(SliceParams)}
    options = {o.field: o for o in cli.SLICER_OPTIONS}
    assert set(options) == set(fields)
    for name, default in fields.items():
        documented = options[name].default
        if default is None:
            assert documented.startswith("derived"), name
        elif isinstance(default, bool):
            assert documented == ("on" if default else "off"), name
        else:
            assert float(documented) == default, name


def test_quiet_prints_nothing_and_human_summary_says_where(capsys, clouds, tmp_path):
    out = tmp_path / "c.json"
    rc, stdout, stderr = run(capsys, "slice", clouds.sphere, "-o", out, "--layers", 2, "-q")
    assert rc == 0 and stdout == "" and stderr == ""
    rc, stdout, stderr = run(capsys, "slice", clouds.sphere, "-o", out, "--layers", 2)
    assert rc == 0 and stderr == ""  # not a terminal: no progress bars
    assert f"wrote {out}" in stdout and "2 layers: 2 contours (2 closed, 0 open)" in stdout


# ---------------------------------------------------------------------------
# info
# ---------------------------------------------------------------------------

def test_info_measures_count_bounds_spacing(capsys, clouds):
    d = run_json(capsys, "info", clouds.sphere)
    pts = np.loadtxt(clouds.sphere)
    assert d["points"] == clouds.n
    assert d["bounds_input_mm"]["min"] == pytest.approx(pts.min(axis=0).tolist())
    assert d["bounds_input_mm"]["max"] == pytest.approx(pts.max(axis=0).tolist())
    # area-uniform random points (a Poisson process of density rho on the surface) have a median
    # nearest-neighbour distance of sqrt(ln 2 / (pi rho)); the median of 6000 distances is good to ~1%
    rho = clouds.n / (4 * np.pi * clouds.R**2)
    assert d["spacing_mm"] == pytest.approx(np.sqrt(np.log(2) / (np.pi * rho)), rel=0.05)
    assert d["noise_mm"] < 0.01  # clean samples of a smooth surface
    assert 5 <= d["suggested_layer_height_mm"] <= 80 / 3
    assert d["suggested_layers"] == int(np.floor(np.ptp(pts[:, 2]) / d["suggested_layer_height_mm"]))


def test_info_noise_and_units_guess(capsys, clouds):
    d = run_json(capsys, "info", clouds.noisy)
    assert d["noise_mm"] == pytest.approx(0.1, rel=0.2)  # the 0.1 mm noise that was added
    d = run_json(capsys, "info", clouds.sphere_m)  # metres read as mm: 0.08 mm across
    assert "probably metres" in d["units_guess"]
    d = run_json(capsys, "info", clouds.sphere_m, "--units", "m")
    assert max(d["extent_mm"]) == pytest.approx(80, rel=0.01)
    rc, out, _ = run(capsys, "info", clouds.sphere, "--axis", "y")
    assert rc == 0 and "6,000" in out and "along y" in out and "try --layer-height" in out


def test_suggested_layer_height_stays_in_the_thick_layer_range():
    assert cli.suggest_layer_height(164.7) == 20  # the bunny: ~8 slabs
    assert cli.suggest_layer_height(1000) == 50  # never thicker than 50 mm stock
    assert cli.suggest_layer_height(30) == 5  # never thinner than 5 mm stock...
    assert cli.suggest_layer_height(12) == 4  # ...unless that leaves fewer than three slabs
    assert cli.suggest_layer_height(100, spacing_mm=3) == 12  # four spacings at least


# ---------------------------------------------------------------------------
# errors: one line, a hint, the right exit code, no output left behind
# ---------------------------------------------------------------------------

def test_missing_file(capsys, tmp_path):
    rc, out, err = run(capsys, "slice", tmp_path / "nope.ply", "-o", tmp_path / "c.json", "--layers", 3)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and out == ""
    assert "nope.ply" in line and "no such file" in line and "hint:" in line
    assert not (tmp_path / "c.json").exists() and leftovers(tmp_path) == []


def test_unknown_extension(capsys, tmp_path):
    f = tmp_path / "scan.foo"
    f.write_text("1 2 3\n")
    rc, _, err = run(capsys, "info", f)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "scan.foo" in line and "'.foo'" in line and ".ply" in line


def test_malformed_file_names_file_and_line(capsys, tmp_path):
    f = tmp_path / "bad.xyz"
    rows = [f"{x} {x + 1} {x + 2}" for x in range(200)]
    rows[57] = "1.0 2.0 abc"
    f.write_text("\n".join(rows) + "\n")
    rc, _, err = run(capsys, "info", f)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "bad.xyz" in line and "line 58" in line


def test_truncated_ply(capsys, tmp_path):
    f = tmp_path / "cut.ply"
    header = "ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n" \
             "property float y\nproperty float z\nend_header\n"
    f.write_bytes(header.encode() + np.zeros((10, 3), "<f4").tobytes())
    rc, _, err = run(capsys, "info", f)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "cut.ply" in line and "truncated" in line


@pytest.mark.parametrize("units", ["furlong", "MM2", ""])
def test_bad_units(capsys, clouds, units):
    rc, _, err = run(capsys, "info", clouds.sphere, "--units", units)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "units" in line and "mm, cm, m, in" in line


@pytest.mark.parametrize("axis", ["w", "0,0,0", "1,2", "nan,0,1"])
def test_bad_axis(capsys, clouds, axis):
    rc, _, err = run(capsys, "info", clouds.sphere, f"--axis={axis}")
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "axis" in line and "'0,1,0'" in line


def test_signed_and_vector_axes_work(capsys, clouds):
    d = run_json(capsys, "info", clouds.ellipsoid, "--axis=-y")
    assert d["extent_mm"][2] == pytest.approx(120, rel=0.01)  # b = 60 along the build axis
    d = run_json(capsys, "info", clouds.ellipsoid, "--axis", "1,0,0")
    assert d["extent_mm"][2] == pytest.approx(160, rel=0.01)


def test_layer_height_larger_than_the_part(capsys, clouds, tmp_path):
    out = tmp_path / "c.json"
    out.write_text(PREVIOUS)
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", out, "--layer-height", 500)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"]
    height = np.ptp(np.loadtxt(clouds.sphere)[:, 2])
    assert "500 mm is larger than the part" in line and f"({height:.4g} mm)" in line and "hint:" in line
    assert out.read_text() == PREVIOUS and leftovers(tmp_path) == []


@pytest.mark.parametrize("argv, needle", [
    (["--layer-height=-5"], "positive"),
    (["--layers", "0"], "integer >= 1"),
    (["--layers", "3", "--layer-height", "10"], "both"),
    ([], "try --layer-height"),
])
def test_bad_layer_options(capsys, clouds, tmp_path, argv, needle):
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", tmp_path / "c.json", *argv)
    assert rc == cli.EXIT_CODES["input"] and needle in one_error_line(err)
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output(capsys, clouds, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    target = blocker / "sub" / "c.json"
    t = time.perf_counter()
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", target, "--layers", 3)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["output"] and str(blocker) in line and "cannot write" in line
    assert time.perf_counter() - t < 5  # refused before slicing, not after


def test_output_with_wrong_extension_or_a_folder(capsys, clouds, tmp_path):
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", tmp_path / "c.txt", "--layers", 3)
    assert rc == cli.EXIT_CODES["input"] and ".json" in one_error_line(err)
    (tmp_path / "d.json").mkdir()
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", tmp_path / "d.json", "--layers", 3)
    assert rc == cli.EXIT_CODES["input"] and "is a folder" in one_error_line(err)


def test_failed_write_leaves_no_partial_file(capsys, clouds, tmp_path, monkeypatch):
    """A crash half-way through writing keeps the old file and leaves no temporary file."""
    out = tmp_path / "c.json"
    out.write_text(PREVIOUS)

    def half_write(self, text, *a, **k):  # writes part of the file, then the disk fills up
        with open(self, "w") as fh:
            fh.write(text[:100])
        raise OSError(28, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", half_write)
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", out, "--layers", 2)
    monkeypatch.undo()
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["output"] and "No space left on device" in line
    assert out.read_text() == PREVIOUS and leftovers(tmp_path) == []


def test_written_file_is_complete_and_readable_by_others(capsys, clouds, tmp_path):
    out = tmp_path / "c.json"
    run_json(capsys, "slice", clouds.sphere, "-o", out, "--layers", 2)
    json.loads(out.read_text())
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    assert leftovers(tmp_path) == []


def test_internal_error_is_one_line_and_debug_shows_it(capsys, clouds, tmp_path, monkeypatch):
    import thicklayer.core.slicer as slicer

    def broken(*a, **k):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(slicer, "slice_cloud", broken)
    rc, _, err = run(capsys, "slice", clouds.sphere, "-o", tmp_path / "c.json", "--layers", 2)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["internal"] and "ZeroDivisionError: boom" in line and "--debug" in line
    with pytest.raises(ZeroDivisionError):
        cli.main(["slice", str(clouds.sphere), "-o", str(tmp_path / "c.json"), "--layers", "2", "--debug"])


def test_errors_with_json_are_machine_readable_too(capsys, tmp_path):
    rc, out, err = run(capsys, "info", tmp_path / "none.ply", "--json")
    doc = json.loads(out)
    assert doc == {"command": "info", "error": one_error_line(err).removeprefix("thicklayer: error: "),
                   "exit_code": rc} and rc == cli.EXIT_CODES["input"]


def test_every_error_has_a_hint():
    message, code = cli.explain(InputError("cloud.ply: something without a hint"), "slice")
    assert message.endswith("(hint: see 'thicklayer slice --help')") and code == cli.EXIT_CODES["input"]
    message, code = cli.explain(OSError(13, "Permission denied", "/root/x.json"))
    assert "/root/x.json: cannot write (Permission denied) (hint:" in message and code == cli.EXIT_CODES["output"]


def test_hints_speak_command_line():
    assert cli.cli_terms("try sides='slanted', close_gaps=True or layer_height=5") == \
        "try --sides slanted, --close-gaps or --layer-height 5"
    assert cli.cli_terms("close_gaps=False") == "--no-close-gaps"
    assert cli.cli_terms("z_start=3 and tolerance=0.1") == "--z-start 3 and tolerance=0.1"  # no --tolerance here
    # a parameter named alone, in the library's words, is said as its option; file names stay
    assert cli.cli_terms("layer_height must be a positive number; SliceParams.band too; not noise_tail") == \
        "--layer-height must be a positive number; --band too; not noise_tail"
    assert cli.cli_terms("scans/layer_height.xyz: z_start_mm") == "scans/layer_height.xyz: z_start_mm"


def test_debug_shows_the_traceback(thicklayer_cmd, tmp_path):
    p = subprocess.run(thicklayer_cmd + ["info", str(tmp_path / "none.ply"), "--debug"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "Traceback" in p.stderr and "InputError" in p.stderr


def test_debug_reraises_the_library_error(clouds, tmp_path):
    with pytest.raises(InputError, match="larger than the part"):
        cli.main(["slice", str(clouds.sphere), "-o", str(tmp_path / "c.json"), "--layer-height", "900",
                  "--debug"])


@pytest.mark.parametrize("argv, needle", [
    (["slice", "--bogus"], "No such option"),
    (["info"], "Missing argument"),
    (["frobnicate"], "No such command"),
    (["slice", "x.ply", "--layers", "three", "-o", "c.json"], "--layers"),
])
def test_usage_errors_are_one_line_with_a_hint(capsys, argv, needle):
    rc, _, err = run(capsys, *argv)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["usage"] and needle in line and "--help" in line


# ---------------------------------------------------------------------------
# help, start-up cost, extension point
# ---------------------------------------------------------------------------

COMMANDS = ["slice", "build", "preview", "info"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help_with_a_worked_example(capsys, command):
    if command not in {c.name for c in cli.app.registered_commands}:
        pytest.skip(f"{command} is not registered yet")
    rc, out, _ = run(capsys, command, "--help")
    assert rc == 0
    assert "Example" in out and re.search(rf"thicklayer {command} \S+", out), out
    for flag in ("--units", "--axis", "--quiet", "--json", "--debug"):
        assert flag in out


def test_help_is_fast_and_loads_no_cad_kernel(thicklayer_cmd):
    """`thicklayer --help` answers in under 1 s (best of 3, on a shared machine) without the kernel."""
    times = []
    for _ in range(3):
        t = time.perf_counter()
        p = subprocess.run(thicklayer_cmd + ["--help"], capture_output=True, text=True, timeout=60,
                           env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1"})
        times.append(time.perf_counter() - t)
        assert p.returncode == 0 and "slice" in p.stdout
    assert min(times) < 1.0, times
    assert _imported(p.stderr) & set(KERNEL_MODULES) == set()
    assert "scipy" not in _imported(p.stderr)  # not even the core's heavy half


def test_slice_loads_no_cad_kernel(thicklayer_cmd, clouds, tmp_path):
    p = subprocess.run(thicklayer_cmd + ["slice", str(clouds.sphere), "-o", str(tmp_path / "c.json"),
                                         "--layers", "2", "-q"],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1"})
    assert p.returncode == 0, p.stderr[-2000:]
    mods = _imported(p.stderr)
    assert "scipy" in mods  # the probe works
    assert mods & set(KERNEL_MODULES) == set()


def _imported(importtime_log: str) -> set[str]:
    """Top-level package names in a ``-X importtime`` log."""
    names = re.findall(r"^import time:\s+\d+ \|\s+\d+ \|\s*([\w.]+)", importtime_log, re.M)
    return {n.split(".")[0] for n in names}


def test_python_m_and_import_stay_light():
    code = ("import sys, thicklayer, thicklayer.cli; "
            f"print([m for m in {KERNEL_MODULES!r} + ('scipy', 'matplotlib') if m in sys.modules])")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr


def test_fabrication_commands_register_when_present(monkeypatch):
    """thicklayer.fabrication.cli.register(app) may add commands (the fabrication team's hook)."""
    import importlib.machinery
    import types

    import typer

    mod = types.ModuleType("thicklayer.fabrication.cli")
    mod.__spec__ = importlib.machinery.ModuleSpec(mod.__name__, None)

    def register(app):
        @app.command("gcode")
        def gcode():
            """Write G-code."""

    mod.register = register
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    fresh = typer.Typer()
    cli._register_plugins(fresh)
    assert [c.name for c in fresh.registered_commands] == ["gcode"]


# ---------------------------------------------------------------------------
# build: measured geometry of the part and its files
# ---------------------------------------------------------------------------

needs_builder = pytest.mark.skipif(importlib.util.find_spec("thicklayer.build") is None,
                                   reason="the builder (thicklayer.build) is not there yet")


@pytest.fixture(scope="module")
def built(tmp_path_factory, clouds):
    """The clean sphere built through the command line with each kind of side (10 mm slabs)."""
    out = {}
    for sides in ("vertical", "slanted", "curved"):
        d = tmp_path_factory.mktemp(sides)
        argv = ["build", str(clouds.sphere), "--layer-height", "10", "--sides", sides, "-o", str(d / "p.step"),
                "--stl", str(d / "p.stl"), "--3mf", str(d / "p.3mf"), "--report", str(d / "r.json"), "--json"]
        from contextlib import redirect_stdout
        from io import StringIO
        buf = StringIO()
        with redirect_stdout(buf):
            rc = cli.main(argv)
        assert rc == 0, buf.getvalue()
        out[sides] = (d, json.loads(buf.getvalue()))
    return out


def _sphere_r(z, R=40.0):
    return np.sqrt(np.clip(R**2 - np.asarray(z) ** 2, 0, None))


@needs_builder
def test_build_report_matches_the_summary_and_the_files(built):
    d, summary = built["curved"]
    assert json.loads((d / "r.json").read_text()) == summary
    assert summary["files"] == {k: str(d / n) for k, n in
                                (("step", "p.step"), ("stl", "p.stl"), ("3mf", "p.3mf"), ("report", "r.json"))}
    assert len(summary["slabs"]) == 8 and summary["planes_mm"] == pytest.approx(np.arange(-40, 41, 10), abs=0.05)
    assert summary["deviation"]["overall"]["count"] == 6000
    assert summary["bodies"] == 1 and summary["genus"] == 0  # one sphere-like body
    assert summary["slicer_params"]["close_gaps"] is True  # build closes gaps by default
    assert leftovers(d) == []


def test_build_summary_says_when_the_part_falls_apart():
    assert cli._topology({"bodies": 1, "genus": 0}) == ", genus 0"
    assert "in 2 separate bodies" in cli._topology({"bodies": 2, "genus": -1})


@needs_builder
def test_build_volume_and_deviation_follow_the_sides(built):
    """Curved sides follow a sphere closely, slanted ones to the chord sag, vertical ones to the step."""
    R = 40.0
    dev = {s: built[s][1]["deviation"] for s in built}
    med = {s: dev[s]["overall"]["median"] for s in dev}
    assert med["curved"] < med["slanted"] < med["vertical"]
    # curved: a C2 surface through the plane and mid-slab contours of a quadric; the residue is the
    # contours' own error (< 0.05 mm, see the slice test) plus the tessellation (0.01 mm)
    assert med["curved"] < 0.05
    assert built["curved"][1]["volume_mm3"] == pytest.approx(4 / 3 * np.pi * R**3, rel=0.005)
    for s in dev["slanted"]["per_slab"][2:6]:  # away from the poles' caps
        # a ruled side between the circles at z0 and z1 is the chord of the sphere's meridian:
        # it sags at most R (1 - cos(a / 2)) below the arc of angle a between them
        a = abs(np.arcsin(s["z1"] / R) - np.arcsin(s["z0"] / R))
        assert s["max"] <= R * (1 - np.cos(a / 2)) + 0.05
    # vertical: the union of prisms of the mid contours is a staircase in the (r, z) half-plane; the
    # cloud's farthest point in a slab is as far from it as the meridian's farthest point
    planes = np.asarray(built["vertical"][1]["planes_mm"])
    r_mid = _sphere_r(0.5 * (planes[:-1] + planes[1:]))
    stair = [(0.0, planes[0])]
    for i, r in enumerate(r_mid):
        stair += [(r, planes[i]), (r, planes[i + 1])]
    stair = np.array(stair + [(0.0, planes[-1])])
    for s in dev["vertical"]["per_slab"][2:6]:
        z = np.linspace(s["z0"], s["z1"], 2001)
        meridian = np.column_stack([_sphere_r(z), z])
        expected = _polyline_distance(meridian, stair).max()
        assert s["max"] == pytest.approx(expected, abs=0.1), (s["z0"], expected)


def _polyline_distance(pts: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance from 2D points (n, 2) to a polyline (m, 2)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", pts[:, None] - a, ab) / np.maximum((ab**2).sum(1), 1e-300), 0, 1)
    foot = a + t[..., None] * ab
    return np.linalg.norm(pts[:, None] - foot, axis=2).min(axis=1)


@needs_builder
def test_build_files_read_back(built):
    import trimesh

    d, summary = built["curved"]
    volume = summary["volume_mm3"]
    import cadquery as cq
    shape = cq.importers.importStep(str(d / "p.step"))
    solids = shape.solids().vals()
    assert len(solids) == 8
    assert sum(s.Volume() for s in solids) == pytest.approx(volume, rel=1e-3)
    mesh = trimesh.load(d / "p.stl", process=False)
    n = (d / "p.stl").stat().st_size
    assert n == 84 + 50 * len(mesh.faces)  # binary STL, complete
    mesh.merge_vertices()
    assert mesh.is_watertight and mesh.volume == pytest.approx(volume, rel=0.005)
    import zipfile
    with zipfile.ZipFile(d / "p.3mf") as z:
        model = z.read("3D/3dmodel.model").decode()
    assert 'unit="millimeter"' in model
    umask = os.umask(0)
    os.umask(umask)
    assert all((d / f).stat().st_mode & 0o777 == 0o666 & ~umask for f in ("p.step", "p.stl", "p.3mf"))


@needs_builder
def test_build_refuses_bad_outputs_before_slicing(capsys, clouds, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for argv, code, needle in (
        (["-o", tmp_path / "p.step", "--stl", blocker / "p.stl"], "output", "cannot write"),
        (["-o", tmp_path / "p.stl"], "input", ".step or .stp"),
        (["-o", tmp_path / "p.step", "--3mf", tmp_path / "p.obj"], "input", ".3mf"),
        (["-o", tmp_path / "p.step", "--mesh-tolerance", 0], "input", "--mesh-tolerance"),
    ):
        t = time.perf_counter()
        rc, _, err = run(capsys, "build", clouds.sphere, "--layer-height", 10, *argv)
        assert rc == cli.EXIT_CODES[code] and needle in one_error_line(err)
        assert time.perf_counter() - t < 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    rc, _, err = run(capsys, "build", clouds.sphere, "--layer-height", 10, "-o", tmp_path / "p.step",
                     "--sides", "wavy")
    assert rc == cli.EXIT_CODES["usage"] and "--sides" in one_error_line(err)


@needs_builder
def test_build_open_scan_needs_closed_gaps(capsys, tmp_path):
    """A sphere scanned with a 24 mm strip missing: build closes the gaps, or refuses (exit 3)."""
    from thicklayer.core.analytic import Sphere
    pts = Sphere(40.0).sample(6000, seed=4)
    np.savetxt(tmp_path / "full.xyz", pts)
    pts = pts[~((np.abs(pts[:, 1]) < 12) & (pts[:, 0] > 0))]  # 24 mm: wider than any separation
    f = tmp_path / "open.xyz"
    np.savetxt(f, pts)
    rc, _, err = run(capsys, "build", f, "--layer-height", 20, "-o", tmp_path / "p.step", "--no-close-gaps")
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["method"] and "open" in line
    assert "close_gaps" not in line  # hints name the option to type, not the library's keyword
    assert not (tmp_path / "p.step").exists() and leftovers(tmp_path) == []
    closed = run_json(capsys, "build", f, "--layer-height", 20, "-o", tmp_path / "p.step")
    full = run_json(capsys, "build", tmp_path / "full.xyz", "--layer-height", 20, "-o", tmp_path / "f.step")
    # closing a 24 mm gap across circles of radius >= 34 mm bridges an arc the fit knows both ends and
    # tangents of: the part is the one the complete scan gives, to a fraction of the strip's share
    # (about 10 % of the surface); near the poles, where the strip takes a wider angle, the open
    # contours stop earlier and the caps end lower: measured -1.2 %, allowed 2 %
    assert closed["volume_mm3"] == pytest.approx(full["volume_mm3"], rel=0.02)


def test_mesh_tolerance_default_is_the_builders():
    from thicklayer.planning.params import BuildParams
    opt = next(p for p in cli.typer.main.get_command(cli.app).commands["build"].params
               if p.name == "mesh_tolerance")
    assert f"Default: {BuildParams().mesh_tolerance:g}," in opt.help


# ---------------------------------------------------------------------------
# progress bars on a terminal
# ---------------------------------------------------------------------------

def test_progress_bars_on_a_terminal(thicklayer_cmd, clouds, tmp_path):
    """With stderr a terminal, every stage gets a bar; stdout keeps the summary."""
    import pty

    master, slave = pty.openpty()
    p = subprocess.Popen(thicklayer_cmd + ["slice", str(clouds.sphere), "-o", str(tmp_path / "c.json"),
                                           "--layers", "3"],
                         stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL,
                         env={**os.environ, "TERM": "xterm", "COLUMNS": "100"})
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    with p.stdout:
        stdout = p.stdout.read().decode()
    assert p.wait(timeout=120) == 0
    bars = re.sub(r"\x1b\[[0-9;?]*[a-zA-Z]", "", b"".join(chunks).decode(errors="replace"))
    for label in ("reading the cloud", "fitting surfels", "voting + fitting contours"):
        assert label in bars
    assert "3/3" in bars and "━" in bars
    assert "wrote" in stdout and "━" not in stdout


# ---------------------------------------------------------------------------
# the README is what runs
# ---------------------------------------------------------------------------

README = (ROOT / "README.md").read_text()


def _readme_commands() -> list[str]:
    """The shell lines of the README's first two code blocks (the two commands)."""
    blocks = re.findall(r"```sh\n(.*?)```", README, re.S)
    return [b.strip() for b in blocks[:2]]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1].strip() == _readme_commands()[1]


def test_readme_documents_every_option():
    group = cli.typer.main.get_command(cli.app)
    missing = []
    for name, command in group.commands.items():
        for param in command.params:
            for flag in param.opts + getattr(param, "secondary_opts", []):
                documented = re.search(rf"[`/]{re.escape(flag)}(?![\w-])", README)  # `--flag or `--a/--no-a`
                if flag.startswith("--") and flag != "--help" and not documented:
                    missing.append(f"{name} {flag}")
    assert missing == []


@needs_builder
@pytest.mark.slow
def test_readme_first_command_builds_the_sample(thicklayer_cmd, tmp_path):
    """The README's first command, minus the install, run from a copy of its working directory."""
    first = _readme_commands()[0]
    argv = first.split("&& .venv/bin/thicklayer ", 1)[1].split()
    (tmp_path / "samples").symlink_to(ROOT / "samples")
    t = time.perf_counter()
    p = subprocess.run(thicklayer_cmd + argv, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    wall = time.perf_counter() - t
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    for f in ("out/bunny.step", "out/bunny.stl"):
        assert f"wrote {f}" in p.stdout and (tmp_path / f).stat().st_size > 10_000
    o = report["deviation"]["overall"]
    assert f"median {o['median']:.3f} mm" in p.stdout
    sides = argv[argv.index("--sides") + 1]
    h = float(argv[argv.index("--layer-height") + 1])
    assert report["sides"] == sides and report["layer_height_mm"] == h
    assert o["count"] == report["points"] and 40_000 <= o["count"] <= 40_263  # isolated points dropped
    # the bunny stands ~155 mm tall: about 16 slabs of 10 mm; most of the scan within a millimetre
    assert 14 <= len(report["slabs"]) <= 18 and o["median"] < 1.0
    assert wall < 240  # leaves the install more than a minute of the 5 the README promises


@needs_builder
def test_build_prints_and_reports_what_it_left_out(capsys, tmp_path):
    """A small sphere that lives between two planes is not built: build says so, in text and JSON."""
    from thicklayer.core.analytic import Sphere

    # planes at z -30, -14, 2, 18 (and 34): the small sphere spans z 6 to 14, inside one slab
    pts = np.vstack([Sphere(30.0).sample(30000, seed=3), Sphere(4.0).sample(3000, seed=4) + [45.0, 0.0, 10.0]])
    f = tmp_path / "two.xyz"
    np.savetxt(f, pts)
    args = ("build", f, "--layer-height", 16, "--sides", "curved", "-o", tmp_path / "p.step")
    rc, out, _ = run(capsys, *args)
    assert rc == 0
    printed = [ln for ln in out.splitlines() if ln.startswith("note: ") and "lie on neither plane" in ln]
    assert len(printed) == 1
    report = run_json(capsys, *args)
    assert [n for n in report["notes"] if "lie on neither plane" in n] == [printed[0][len("note: "):]]


def test_info_says_when_the_file_has_scanner_views(capsys, tmp_path):
    """A PCD with a sensor VIEWPOINT: info reports the views (they weigh grazing points down)."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3))
    pts = 20 * pts / np.linalg.norm(pts, axis=1, keepdims=True)
    head = ["VERSION 0.7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", f"WIDTH {len(pts)}",
            "HEIGHT 1", "VIEWPOINT 0 0 300 1 0 0 0", f"POINTS {len(pts)}", "DATA ascii"]
    with_view = tmp_path / "viewed.pcd"
    with_view.write_text("\n".join(head + [" ".join(f"{v:.5f}" for v in p) for p in pts]) + "\n")
    no_view = tmp_path / "plain.pcd"
    no_view.write_text(with_view.read_text().replace("VIEWPOINT 0 0 300 1 0 0 0", "VIEWPOINT 0 0 0 1 0 0 0"))
    assert run_json(capsys, "info", str(with_view))["views"] is True
    assert run_json(capsys, "info", str(no_view))["views"] is False
    rc, out, _ = run(capsys, "info", str(with_view))
    assert rc == 0 and "view directions" in out
    rc, out, _ = run(capsys, "info", str(no_view))
    assert rc == 0 and "view directions" not in out


def test_slice_names_a_plane_that_runs_through_a_flat_face(capsys, tmp_path, shelf_points):
    """Two stacked open cylinders with a flat shelf between them at z 10: one plane (--layers 1)
    at z 10 runs through the shelf, and slice says so (text and --json)."""
    path = tmp_path / "shelf.xyz"
    np.savetxt(path, shelf_points, fmt="%.5f")
    d = run_json(capsys, "slice", str(path), "--layers", "1", "-o", str(tmp_path / "c.json"))
    assert len(d["notes"]) == 1 and "plane z 10.00 mm runs through a near-horizontal face" in d["notes"][0]
    rc, out, _ = run(capsys, "slice", str(path), "--layers", "1", "-o", str(tmp_path / "c.json"))
    assert rc == 0 and "note: plane z 10.00 mm runs through" in out
    saved = json.loads((tmp_path / "c.json").read_text())
    assert saved["layers"][0]["notes"] == d["notes"]


def test_z_start_moves_the_planes_off_a_flat_face(capsys, tmp_path, shelf_points):
    """The flat-face note's advice works from the command line: --z-start moves the planes.

    The shelf at z 10: --layer-height 5 builds with a plane at z 10 (the note), --z-start 2.5
    moves every plane by 2.5 mm (planes_mm) and the note goes; slice moves its mid-planes too.
    """
    path = tmp_path / "shelf.xyz"
    np.savetxt(path, shelf_points, fmt="%.5f")
    out = tmp_path / "p.step"
    d = run_json(capsys, "build", str(path), "--layer-height", "5", "-o", str(out))
    assert any("runs through a near-horizontal face" in n for n in d["notes"])
    assert np.abs(np.array(d["planes_mm"]) - 10.0).min() < 0.01  # the cloud starts at z 0.0004
    d = run_json(capsys, "build", str(path), "--layer-height", "5", "--z-start", "2.5", "-o", str(out))
    assert not any("near-horizontal face" in n for n in d["notes"])
    k = (np.array(d["planes_mm"]) - 2.5) / 5.0
    assert np.allclose(k, np.round(k), atol=1e-9)  # every boundary at 2.5 + 5 i
    s = run_json(capsys, "slice", str(path), "--layer-height", "5", "--z-start", "2.5",
                 "-o", str(tmp_path / "c.json"))
    saved = json.loads((tmp_path / "c.json").read_text())
    # one plane per slab of the build: mid-slab 2.5 + (i + 1/2) 5, and in the end slabs (-2.5..2.5,
    # 17.5..22.5) the middle of the part inside them (z 0.0004 to 20.0)
    zs, z = np.array(d["planes_mm"]), np.round(shelf_points[:, 2], 5)  # as written to the file
    expected = 0.5 * (np.maximum(zs[:-1], z.min()) + np.minimum(zs[1:], z.max()))
    assert np.allclose([L["z"] for L in saved["layers"]], expected, rtol=0, atol=1e-5)
    assert [round(L["z"], 6) for L in saved["layers"]][1:4] == [5.0, 10.0, 15.0] and len(expected) == 5
    assert len(s["notes"]) == 1 and "plane z 10.00 mm" in s["notes"][0]  # that one runs through the shelf


# ---------------------------------------------------------------------------
# numeric options, plain 'thicklayer', --json with a usage error
# ---------------------------------------------------------------------------

#: Where each command writes (relative to the test's folder): a folder or a file in a folder.
OUTPUTS = {"slice": "out/c.json", "build": "out/p.step", "preview": "out", "sheets": "out", "gcode": "out",
           "assembly": "out/p.step", "info": None}

#: Options for which 0 and -1 mean nothing (a count, a length, a speed, a tolerance).
MEANINGLESS_BELOW_ONE = {"--layer-height", "--layers", "--mesh-tolerance", "--neighbours", "--band",
                         "--attenuation", "--separation", "--pole-spacing", "--reach", "--feed", "--travel-feed",
                         "--span", "--travel-x", "--travel-y", "--tolerance", "--path-tolerance", "--dowel-diameter", "--dxf-approx",
                         "--plan-layers"}


def _numeric_options() -> list[tuple[str, str, type]]:
    """(command, option, int or float) for every numeric option of every command."""
    import typer
    found = []
    for name, command in typer.main.get_command(cli.app).commands.items():
        for p in command.params:
            kind = {"float": float, "int": int}.get(str(p.bare_type()) if hasattr(p, "bare_type") else "")
            if kind is not None and p.opts:
                found.append((name, p.opts[0], kind))
    return found


def test_every_command_has_numeric_options_to_check():
    got = {(c, o) for c, o, _ in _numeric_options()}
    for command in ("build", "sheets", "gcode", "assembly", "slice", "preview"):
        assert (command, "--z-start") in got and (command, "--layer-height") in got
    assert ("gcode", "--kerf") in got and ("build", "--mesh-tolerance") in got


@pytest.mark.parametrize("command, option, kind", _numeric_options())
def test_a_number_that_is_not_finite_is_refused_before_any_work(capsys, tmp_path, command, option, kind):
    """Every numeric option of every command, given nan or inf (a float) or -1 and 0 where they are
    meaningless: exit 1 or 2, one error line that names the option, nothing written, and before the
    cloud is read (the cloud here is not one: a late check would name the file instead). Before:
    --z-start nan in build, sheets, gcode, assembly was an internal error (exit 70) after the output
    folder had been made."""
    cloud = tmp_path / "bad.xyz"
    cloud.write_text("not a cloud\n")
    base = [command, cloud] + (["-o", tmp_path / OUTPUTS[command]] if OUTPUTS[command] else [])
    if option not in ("--layer-height", "--layers") and command != "info":  # info takes no layer height
        base += ["--layer-height", "10"]
    values = ["nan", "inf", "-inf"] if kind is float else []
    values += ["0", "-1"] if option in MEANINGLESS_BELOW_ONE else []
    for value in values:
        rc, out, err = run(capsys, *base, option, value)
        line = one_error_line(err)
        assert rc in (cli.EXIT_CODES["input"], cli.EXIT_CODES["usage"]) and option in line, line
        assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.xyz"], line



@pytest.mark.parametrize("command", ["build", "sheets", "gcode", "assembly", "slice", "preview"])
def test_z_start_nan_is_an_input_error_and_leaves_no_folder(capsys, clouds, tmp_path, command):
    """The issue's case, on a real cloud: --z-start nan is exit 1 with one line, no output folder."""
    target = tmp_path / "new" / (OUTPUTS[command].removeprefix("out").lstrip("/") or "")
    rc, out, err = run(capsys, command, clouds.sphere, "--layer-height", "10", "--z-start", "nan",
                       "-o", target, "--json")
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "--z-start must be a finite number of mm, got nan" in line
    assert json.loads(out) == {"command": command, "error": line.removeprefix("thicklayer: error: "),
                               "exit_code": rc}
    assert not (tmp_path / "new").exists()


def test_plain_thicklayer_shows_the_help(capsys):
    """'thicklayer' alone printed the help and then 'thicklayer: error:  (hint: ...)', exit 2."""
    rc, out, err = run(capsys)
    assert rc == 0 and err == "" and "Usage: thicklayer" in out and "build" in out


@pytest.mark.parametrize("argv, command, needle", [
    (["build", "--json"], "build", "Missing argument 'CLOUD'"),
    (["slice", "x.ply", "--layers", "three", "-o", "c.json", "--json"], "slice", "--layers"),
    (["frobnicate", "--json"], "", "No such command"),
    (["--json"], "", "No such option: --json"),
])
def test_a_usage_error_with_json_prints_the_json_error(capsys, argv, command, needle):
    """The README: with --json, stdout also gets {"command", "error", "exit_code"}; a usage error
    printed none."""
    rc, out, err = run(capsys, *argv)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["usage"] and needle in line
    assert json.loads(out) == {"command": command, "error": line.removeprefix("thicklayer: error: "),
                               "exit_code": rc}


def test_library_messages_reach_the_user_as_options(capsys, clouds, tmp_path):
    """The library names layers=1 and z_start; the command line says --layers 1 and --z-start."""
    rc, _, err = run(capsys, "slice", clouds.sphere, "--layers", "1", "--z-start", "0", "-o", tmp_path / "c.json")
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "--layers 1 cannot have a plane at --z-start 0 mm" in line
    assert "z_start" not in line and "layers=" not in line
