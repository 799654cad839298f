"""The fabrication commands, driven for real on the generated sphere (R 40 mm, 20 mm slabs).

Each command builds the part from the cloud (a few seconds); the files are
read back and checked against the sphere: contours on the sheets at the
sphere's section radius, G-code cut measured and within tolerance, STEP
slabs named at their heights, and the errors one line with an exit code.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import ezdxf
import numpy as np
import pytest
from test_fabrication_hotwire import read_gcode

from thicklayer import cli
from thicklayer.errors import InputError
from thicklayer.fabrication.hotwire import Machine

H = 20.0


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("thicklayer: error: "), err
    return lines[0]


def test_commands_are_registered_with_examples(capsys):
    names = {c.name for c in cli.app.registered_commands}
    assert {"sheets", "gcode", "assembly"} <= names
    for command in ("sheets", "gcode", "assembly"):
        rc, out, _ = run(capsys, command, "--help")
        assert rc == 0 and "Example" in out and f"thicklayer {command} " in out
        for flag in ("--layer-height", "--axis", "--dowels", "--json"):
            assert flag in out


def test_gcode_writes_measured_programs_and_skips_the_caps(capsys, clouds, tmp_path):
    rc, out, err = run(capsys, "gcode", clouds.sphere, "--layer-height", H, "--kerf", 0.8, "--span", 400,
                       "-o", tmp_path / "nc", "--json")
    assert rc == 0, err
    s = json.loads(out)
    assert [p["name"] for p in s["programs"]] == ["layer_001", "layer_002"]
    assert [k["name"] for k in s["skipped"]] == ["layer_000", "layer_003"]  # capped ends
    assert all("ends inside" in k["why"] for k in s["skipped"])
    assert s["deviation_max_mm"] <= 0.05 and all(p["outside"] for p in s["programs"])
    for p in s["programs"]:
        text = Path(p["file"]).read_text()
        moves = read_gcode(text)
        assert len(moves) == p["moves"] + text.count("(loop)")  # the reader also counts each loop's opening
        P = np.array([[m["X"], m["Y"], m["U"], m["V"]] for m in moves])
        assert P.min() >= 0 and P[:, [0, 2]].max() <= 1000 and P[:, [1, 3]].max() <= 500
        assert "G93" in text and text.rstrip().endswith("M2")
        # a sphere's slab: the towers trace circles, the left (top face) smaller on the upper slab
        loop = P[[m["loop"] == 0 for m in moves]]
        r_left, r_right = [np.ptp(loop[:, k]) / 2 for k in (0, 2)]
        assert (r_left < r_right) == (p["name"] == "layer_002")


def test_sheets_with_dowels_and_polylines(capsys, clouds, tmp_path):
    rc, out, err = run(capsys, "sheets", clouds.sphere, "--layer-height", H, "--dowels", 2,
                       "--dowel-diameter", 6, "--dxf-approx", 0.05, "-o", tmp_path / "sheets", "--json")
    assert rc == 0, err
    s = json.loads(out)
    assert len(s["files"]["dxf"]) == len(s["files"]["svg"]) == 4
    doc = json.loads((tmp_path / "sheets" / "sheets.json").read_text())
    assert doc["registration"]["diameter_mm"] == 6 and len(doc["registration"]["dowels"]) == 2  # one joint fits
    assert doc["dxf"] == {"approx_mm": 0.05, "arcs": False}
    for row in doc["slabs"][1:3]:  # the lofts: contours at the sphere's section radius
        dxf = ezdxf.readfile(tmp_path / "sheets" / f"{row['name']}.dxf")
        for layer, z in (("BOTTOM", row["z0_mm"]), ("TOP", row["z1_mm"])):
            (e,) = [e for e in dxf.modelspace() if e.dxf.layer == layer]
            assert e.dxftype() == "LWPOLYLINE"
            pts = np.array(e.get_points("xy"))
            r = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
            assert r == pytest.approx(math.sqrt(40.0 ** 2 - z ** 2), abs=0.6)
        assert len([e for e in dxf.modelspace() if e.dxf.layer == "DOWELS"]) == row["dowel_holes"] == 2


def test_assembly_split_and_drilled_stl(capsys, clouds, tmp_path):
    import trimesh

    from thicklayer.fabrication.assembly import read_assembly

    rc, out, err = run(capsys, "assembly", clouds.sphere, "--layer-height", H, "--split", "--dowels", 2,
                       "--dowel-diameter", 6, "--stl", tmp_path / "s.stl", "-o", tmp_path / "s.step", "--json")
    assert rc == 0, err
    s = json.loads(out)
    comps = read_assembly(tmp_path / "s.step")
    assert [c["name"] for c in comps] == [x["name"] for x in s["slabs"]]
    assert [c["z"] for c in comps] == pytest.approx([x["z0"] for x in s["slabs"]])
    assert sorted(p.name for p in (tmp_path / "s_slabs").glob("s_layer_*.step")) == [f"s_layer_00{k}.step"
                                                                                       for k in range(4)]
    mesh = trimesh.load(tmp_path / "s.stl", process=False)
    holes = sum(math.pi * 9 * (h["z1_mm"] - h["z0_mm"]) for h in s["registration"]["holes"])
    assert mesh.volume == pytest.approx(sum(x["volume_mm3"] for x in s["slabs"]), rel=0.002)
    assert holes > 0


@pytest.mark.parametrize("argv, needle", [
    (["gcode", "--sides", "curved"], "hot wire cuts ruled sides"),
    (["gcode", "--kerf", "-1"], "kerf"),
    (["sheets", "--dxf-arcs"], "--dxf-approx"),
    (["sheets", "--dxf-approx", "0"], "chord tolerance"),
    (["assembly", "--dowels", "2", "--dowel-diameter", "0"], "--dowel-diameter"),
])
def test_bad_options_fail_in_one_line_before_building(capsys, clouds, tmp_path, argv, needle):
    out = tmp_path / ("x.step" if argv[0] == "assembly" else "d")
    rc, _, err = run(capsys, argv[0], clouds.sphere, "--layer-height", H, *argv[1:], "-o", out)
    assert rc == cli.EXIT_CODES["input"] and needle in one_error_line(err)
    assert not any(tmp_path.iterdir()) or argv[0] != "assembly"


@pytest.mark.parametrize("field, value", [("block_offset", "nan"), ("block_x", "inf"), ("block_y", "-inf"),
                                          ("power", "nan"), ("power", "-0.5")])
def test_gcode_refuses_machine_settings_in_the_words_of_machine(capsys, clouds, tmp_path, field, value):
    """One check for both: the command's line is Machine's refusal from Python with the option's name.
    Before: Machine took these values from Python, only the command refused them."""
    with pytest.raises(InputError) as e:
        Machine(**{field: float(value)})
    option = "--" + field.replace("_", "-")
    rc, _, err = run(capsys, "gcode", clouds.sphere, "--layer-height", H, option, value, "-o", tmp_path / "g")
    expected = str(e.value).removeprefix("hot wire: ").replace(field, option)
    assert rc == cli.EXIT_CODES["input"] and one_error_line(err).startswith(f"thicklayer: error: {expected}")
    assert not (tmp_path / "g").exists()


def test_gcode_that_cuts_nothing_says_every_reason_the_machine_limit_first(capsys, clouds, tmp_path):
    """Before: 'no slab can be cut by this hot wire; first: slab 0 ...: a contour ends inside it', the one
    reason of slab 0, though the towers 5 mm apart and the 20 mm travel stop every slab."""
    rc, out, err = run(capsys, "gcode", clouds.sphere, "--layer-height", H, "--kerf", 500, "--travel-x", 20,
                       "--travel-y", 20, "--span", 5, "-o", tmp_path / "nc", "--json")
    line = one_error_line(err)
    assert rc != 0 and json.loads(out)["exit_code"] == rc
    assert "every slab: the towers are 5 mm apart (--span)" in line, line
    why = line.split("no slab can be cut by this hot wire: ", 1)[1]
    parts = [p.split(": ", 1) for p in why.split(" (hint: ")[0].split("; ")]
    scopes = [scope for scope, _ in parts]
    # the three machine limits stop all four slabs and come first; the capped ends stop slabs 0 and 3
    assert scopes == ["every slab"] * 3 + ["slabs 0, 3"]
    assert "--span" in parts[0][1] and "--travel-x" in parts[1][1] and "--travel-y" in parts[2][1]
    assert "500 mm kerf" in parts[1][1] and "ends inside" in parts[3][1]
    assert "(hint: give a --span wider than the slabs are thick)" in line
    assert not (tmp_path / "nc").exists() or not any((tmp_path / "nc").iterdir())


def test_close_gaps_help_says_what_the_commands_do(capsys, tmp_path):
    """Before: sheets, gcode and assembly said '--close-gaps ... Default: off' but closed the gaps. Here a
    sphere with a 25 degree wedge missing (every section open): closed by default, refused with
    --no-close-gaps, and the help says so."""
    import re

    from thicklayer.core.analytic import Sphere

    for command in ("sheets", "gcode", "assembly"):
        rc, out, _ = run(capsys, command, "--help")
        text = re.sub(r"[\s│]+", " ", out)
        (said,) = re.findall(r"--close-gaps --no-close-gaps <bool> (.*?Default: \w+)", text)
        assert rc == 0 and said.endswith("Default: on") and "refuses" in said, said
    p = Sphere(40.0).sample(2500, seed=3)
    a = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    cloud = tmp_path / "wedge.xyz"
    np.savetxt(cloud, p[(a < 0) | (a > 25)], fmt="%.7g")
    rc, _, err = run(capsys, "sheets", cloud, "--layer-height", 30, "--no-close-gaps", "-o", tmp_path / "a")
    assert rc == cli.EXIT_CODES["method"] and "contour is open" in one_error_line(err)
    rc, out, err = run(capsys, "sheets", cloud, "--layer-height", 30, "-o", tmp_path / "b", "--json")
    assert rc == 0 and json.loads(out)["slabs"] == 3, err


def test_output_folder_that_is_a_file(capsys, clouds, tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    rc, _, err = run(capsys, "sheets", clouds.sphere, "--layer-height", H, "-o", f)
    assert rc == cli.EXIT_CODES["input"] and "not a folder" in one_error_line(err)
