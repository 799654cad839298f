"""Bad input a user types, found by trying it on the command line: one line, the option named, no output left.

What tests/test_cli.py, test_checks.py and test_io.py already cover is not repeated here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_cli import leftovers, one_error_line, run

from thicklayer import cli


def refused(capsys, tmp_path, *argv, code: str = "input") -> str:
    """Run ``thicklayer *argv``; it must fail with ``code``, in one line, leaving nothing in tmp_path."""
    rc, out, err = run(capsys, *argv)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES[code], err
    assert out == "" and leftovers(tmp_path) == [] and not (tmp_path / "c.json").exists()
    return line


@pytest.mark.parametrize("argv, needle", [
    (["--neighbours", "0"], "--neighbours must be 6 or more, got 0"),
    (["--attenuation", "0"], "--attenuation must be more than 0, got 0"),
    (["--smooth", "nan"], "--smooth must be 0 or more, got nan"),
    (["--band", "-1"], "--band must be more than 0 mm, got -1"),
    (["--reach", "-1"], "--reach must be more than 0, got -1"),
    (["--max-normal-z", "2"], "--max-normal-z must be above 0 and at most 1, got 2"),
])
def test_slicer_option_out_of_range(capsys, clouds, tmp_path, argv, needle):
    """Before: exit 70 'internal error: ValueError: zero-size array ...' (--neighbours 0), RuntimeWarnings and
    exit 70 (--attenuation 0, --smooth nan), or no contour at all and exit 0 (--band -1, --reach -1)."""
    line = refused(capsys, tmp_path, "slice", clouds.sphere, "-o", tmp_path / "c.json", "--layers", 3, *argv)
    assert needle in line and f"hint: leave {argv[0]} out for the default" in line


def test_more_neighbours_than_points(capsys, clouds, tmp_path):
    """Before: exit 70 'internal error: IndexError: index 6000 is out of bounds'."""
    line = refused(capsys, tmp_path, "slice", clouds.sphere, "-o", tmp_path / "c.json", "--layers", 3,
                   "--neighbours", 100_000)
    assert "sphere.xyz: --neighbours 100000 is more than the cloud's 6,000 points" in line and "hint:" in line


@pytest.mark.parametrize("argv, needle", [
    (["--layers", "100000"], "--layers 100000 is more than the 1,000 slabs"),
    (["--layer-height", "0.001"], "layer height 0.001 mm makes 79,9"),
    (["--layer-height", "1e-320"], "makes inf slabs"),
])
def test_too_many_slabs_are_refused_at_once(capsys, clouds, tmp_path, argv, needle):
    """Before: sliced for tens of minutes (--layers 100000, --layer-height 0.001) or 'out of memory'."""
    line = refused(capsys, tmp_path, "slice", clouds.sphere, "-o", tmp_path / "c.json", *argv)
    assert needle in line and "sphere.xyz" in line and "5-50 mm" in line


def test_ctrl_c_inside_an_import_is_an_interrupt(capsys, clouds, tmp_path, monkeypatch):
    """Ctrl-C while OCP initialises reaches Python as 'ImportError: initialization failed' (caused by the
    KeyboardInterrupt). Before: exit 70 'internal error: ImportError: initialization failed'."""
    import thicklayer.build

    def interrupted_import(*a, **k):
        raise ImportError("initialization failed") from KeyboardInterrupt()

    monkeypatch.setattr(thicklayer.build, "build_part", interrupted_import)
    line = refused(capsys, tmp_path, "build", clouds.sphere, "--layers", 3, "-o", tmp_path / "p.step",
                   code="interrupted")
    assert line == "thicklayer: error: interrupted"


def test_ctrl_c_while_writing_keeps_the_old_file_and_leaves_no_temporary(capsys, clouds, tmp_path, monkeypatch):
    """Ctrl-C half-way through the STL (its 80-byte header written). Before: the exporter's own temporary file
    (..p.stl.*.tmp.stl.*.tmp) was left beside p.stl."""
    from thicklayer.kernel import export

    class Interrupted:
        @staticmethod
        def pack(*a):
            raise KeyboardInterrupt

    (tmp_path / "p.stl").write_text("thicklayer part, mm: an earlier run's")  # a file thicklayer may replace
    monkeypatch.setattr(export, "struct", Interrupted)
    rc, _, err = run(capsys, "build", clouds.sphere, "--layers", 3, "-o", tmp_path / "p.step",
                     "--stl", tmp_path / "p.stl", "-q")
    assert rc == cli.EXIT_CODES["interrupted"] and one_error_line(err) == "thicklayer: error: interrupted"
    assert (tmp_path / "p.stl").read_text() == "thicklayer part, mm: an earlier run's" and leftovers(tmp_path) == []


@pytest.mark.parametrize("argv, needle", [
    (["--block-x", "nan"], "--block-x must be a number of mm, got nan"),
    (["--block-offset", "inf"], "--block-offset must be a number of mm, got inf"),
    (["--power", "nan"], "--power must be 0 or more, got nan"),
    (["--power", "-1"], "--power must be 0 or more, got -1"),
    (["--travel-feed", "0"], "--travel-feed must be a positive number"),
])
def test_gcode_machine_settings_named_as_options(capsys, clouds, tmp_path, argv, needle):
    """Before: --block-x/--block-offset nan wrote 'G1 Xnan ... Fnan' and --power nan/-1 'M3 Snan'/'M3 S-1' into
    G-code files, exit 0; --travel-feed 0 was refused as 'hot wire: travel_feed must be ...'."""
    line = refused(capsys, tmp_path, "gcode", clouds.sphere, "--layers", 4, "-o", tmp_path / "g", *argv)
    assert needle in line and "hint:" in line and not (tmp_path / "g").exists()


@pytest.mark.parametrize("axis, height", [("1e-300,0,0", 160.0), ("0,1e200,0", 120.0)])
def test_axis_of_tiny_or_huge_numbers(capsys, clouds, axis, height):
    """The direction is what counts. Before: '1e-300,0,0' was exit 70 'internal error' after RuntimeWarnings,
    '0,1e200,0' an overflow warning and a wrong build frame."""
    rc, out, err = run(capsys, "info", clouds.ellipsoid, f"--axis={axis}", "--json")
    assert rc == 0 and err == ""
    assert json.loads(out)["extent_mm"][2] == pytest.approx(height, rel=0.01)


def test_output_folder_without_write_permission(capsys, clouds, tmp_path, monkeypatch):
    """Before: 'thicklayer: error: .../.c.json.2utfwl1q.probe: cannot write (...)', naming a temporary file."""
    import tempfile

    real = tempfile.mkstemp

    def no_write(*a, dir=None, **k):
        if Path(dir) == tmp_path / "ro":
            raise PermissionError(13, "Permission denied", str(Path(dir) / ".c.json.x.probe"))
        return real(*a, dir=dir, **k)

    (tmp_path / "ro").mkdir()  # an existing folder that refuses writes (a missing one is made at write time)
    monkeypatch.setattr(tempfile, "mkstemp", no_write)
    line = refused(capsys, tmp_path, "slice", clouds.sphere, "-o", tmp_path / "ro" / "c.json", "--layers", 3,
                   code="output")
    assert f"-o {tmp_path / 'ro' / 'c.json'}: cannot write in {tmp_path / 'ro'} (Permission denied)" in line
    assert "probe" not in line and "hint: choose a folder you can write to" in line


@pytest.mark.parametrize("argv, hint", [
    (["slice", "x.xyz", "-o", "c.json", "--layer-height", "2,5"], "write decimals with a point: --layer-height 2.5"),
    (["slice", "x.xyz", "-o", "c.json", "--layer-height=2,5"], "write decimals with a point: --layer-height 2.5"),
    (["gcode", "x.xyz", "-o", "g", "--layers", "3", "--kerf", "0,8"], "write decimals with a point: --kerf 0.8"),
    (["slice", "x.xyz", "-o", "c.json", "--layers", "2,5"], "see 'thicklayer slice --help'"),  # not 2.5 slabs
])
def test_decimal_comma_gets_its_own_hint(capsys, tmp_path, argv, hint):
    """Before: '... unable to parse string as a number (hint: see 'thicklayer slice --help')'."""
    line = refused(capsys, tmp_path, *argv, code="usage")
    assert line.endswith(f"(hint: {hint})") and "Invalid value for '--" in line


@pytest.mark.parametrize("command, name", [("sheets", "part.dxf"), ("gcode", "cut.nc")])
def test_fabrication_output_named_like_a_file(capsys, clouds, tmp_path, command, name):
    """Before: exit 0 and a folder named part.dxf (cut.nc) full of DXF/SVG sheets (G-code files)."""
    line = refused(capsys, tmp_path, command, clouds.sphere, "--layers", 4, "-o", tmp_path / name)
    assert f"-o {tmp_path / name}: give a folder, not a file" in line and "hint: e.g. -o" in line
    assert not (tmp_path / name).exists()


def test_cloud_in_metres_read_as_millimetres(capsys, clouds, tmp_path):
    """Before: slice --layers 3 wrote 3 empty layers (exit 0, 'no surface crosses those planes steeply enough');
    build crashed with exit 70 'internal error: IndexError: list index out of range'."""
    for command, out in (("slice", "c.json"), ("build", "p.step")):
        line = refused(capsys, tmp_path, command, clouds.sphere_m, "--layers", 3, "-o", tmp_path / out)
        assert "sphere_m.xyz: the part is only 0.08 mm across (read as mm)" in line and "give --units m" in line
        assert not (tmp_path / out).exists()


@pytest.mark.parametrize("argv, planes", [(["--layers", "3", "--min-weight", "1e9", "--no-implicit-check"], 4), (["--layers", "1"], 2)])
def test_build_with_no_contour_says_so(capsys, clouds, tmp_path, argv, planes):
    """Every contour dropped (by --min-weight, the implicit check off: it would put the loops back), or one slab between the sphere's poles. Before: exit 70
    'internal error: IndexError: list index out of range' from the union of no slabs."""
    line = refused(capsys, tmp_path, "build", clouds.sphere, *argv, "-o", tmp_path / "p.step", code="method")
    assert f"no slab to build: none of the {planes} planes" in line and "use more layers" in line
    assert not (tmp_path / "p.step").exists()


def test_csv_with_a_text_column(capsys, tmp_path):
    """Before: 'scan.csv, line 2: bad number 'pt' (hint: check that the file is complete and in the format its
    extension says)': the file is complete; the column is the problem."""
    f = tmp_path / "scan.csv"
    f.write_text("x,y,z,label\n" + "".join(f"{i},{i % 7},{i % 5},pt\n" for i in range(200)))
    rc, _, err = run(capsys, "info", f)
    line = one_error_line(err)
    assert rc == cli.EXIT_CODES["input"] and "scan.csv, line 2: bad number 'pt' in column 4" in line
    assert "if column 4 is text (a name, a label), delete it" in line


def test_z_start_far_from_the_part(capsys, clouds, tmp_path):
    """Before: exit 0 with planes off by the rounding of 1e17 (2 layers 16 mm apart at --layer-height 10)."""
    line = refused(capsys, tmp_path, "slice", clouds.sphere, "--layer-height", 10, "--z-start", 1e17,
                   "-o", tmp_path / "c.json")
    assert "sphere.xyz: --z-start 1e+17 mm is more than a kilometre from the part (z -40" in line
    assert "hint: give a height in or near the part" in line


def test_assembly_in_place_without_split(capsys, clouds, tmp_path):
    """Before: --in-place without --split was silently ignored (exit 0, the assembly written)."""
    line = refused(capsys, tmp_path, "assembly", clouds.sphere, "--layers", 4, "--in-place", "-o", tmp_path / "p.step")
    assert "--in-place places the slab files of --split" in line and "hint: add --split" in line
    assert not (tmp_path / "p.step").exists()


@pytest.mark.parametrize("command", ["slice", "build"])
def test_random_points_in_a_box_are_refused(capsys, tmp_path, command):
    """50,000 random points filling a 100 mm cube: refused before any slicing or building.

    Before: sliced into contours of nothing and built into a "part" with exit 0.
    """
    pts = np.random.default_rng(5).uniform(0.0, 100.0, (50_000, 3))
    src = tmp_path / "cube.xyz"
    np.savetxt(src, pts, fmt="%.4f")
    out = tmp_path / ("c.json" if command == "slice" else "p.step")
    line = refused(capsys, tmp_path, command, src, "-o", out, "--layer-height", 10)
    assert "cube.xyz: 50,000 points that do not sample a surface" in line and "hint:" in line
    assert [p.name for p in tmp_path.iterdir()] == ["cube.xyz"]
