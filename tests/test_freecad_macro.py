"""The FreeCAD macro, run headless in Debian's real FreeCAD (``freecadcmd``), its STEP read back here.

Skipped only where ``freecadcmd`` is not installed (CI installs it: ``apt-get install
freecad-python3``). Each build uses a small analytic cloud at 10 mm layers (about 5 to 10 s).
Volumes are exact (``BRepGProp`` with a tolerance: the default Gauss rule is off by
several % on B-spline faces with many spans).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from thicklayer.core.analytic import Ellipsoid, Torus

ROOT = Path(__file__).resolve().parents[1]
MACRO = ROOT / "cad_plugins" / "freecad" / "ThickLayer.FCMacro"
FREECADCMD = shutil.which("freecadcmd") or shutil.which("FreeCADCmd")

pytestmark = [
    pytest.mark.freecad,
    pytest.mark.skipif(FREECADCMD is None, reason="freecadcmd is not installed (apt-get install freecad-python3)"),
]

#: Layer height per cloud (mm), chosen so that no plane grazes a tip of the part (a plane just
#: below the top meets a few votes only, and build_part refuses the open contour they give).
H = {"torus_z": 12.0, "torus_x": 12.0, "ellipsoid": 10.0}
TORUS = (55.0, 25.0)  # R, r (mm): exact volume 2 pi^2 R r^2


def _xyz(path: Path, pts: np.ndarray) -> Path:
    np.savetxt(path, pts, fmt="%.6f")
    return path


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    d = tmp_path_factory.mktemp("freecad_clouds")
    return {
        "torus_z": _xyz(d / "torus_z.xyz", Torus(*TORUS, axis="z").sample(12000, noise=0.05, seed=1)),
        "torus_x": _xyz(d / "torus_x.xyz", Torus(*TORUS, axis="x").sample(12000, noise=0.05, seed=2)),
        "ellipsoid": _xyz(d / "ellipsoid.xyz", Ellipsoid(80.0, 60.0, 45.0).sample(8000, seed=5)),
    }


def run_macro(env_vars: dict, macro: Path = MACRO, timeout: float = 120) -> tuple[int, str]:
    """Run the macro in freecadcmd; returns (exit code, its one ``ThickLayer:`` line)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("THICKLAYER_")}
    env.update({k: str(v) for k, v in env_vars.items()})
    p = subprocess.run([FREECADCMD, str(macro)], env=env, capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.startswith("ThickLayer:")]
    assert len(lines) == 1, f"expected one ThickLayer line, got {lines}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
    return p.returncode, lines[0]


def exact_volume(shape) -> float:
    from cad_plugins.cq_functions import volume

    return volume(shape)


def read_step(path: Path):
    import cadquery as cq

    solids = cq.importers.importStep(str(path)).solids().vals()
    return solids, sum(exact_volume(s) for s in solids)


def section_estimates(cloud_path: Path, h: float, axis: str = "z") -> tuple[float, float, int]:
    """Independent estimates from the slicer alone, at build_part's planes.

    Returns the prismatoid sum ``h/6 (A0 + 4 Am + A1)`` of the section areas, the
    mid-section prism sum ``h Am`` and the number of slabs with material.
    """
    from thicklayer.core.io import read_cloud
    from thicklayer.core.planes import slab_planes
    from thicklayer.core.slicer import SliceParams, Slicer

    cloud = read_cloud(cloud_path, axis=axis)
    z = cloud.points[:, 2]
    zs = slab_planes(float(z.min()), float(z.max()), h)
    slicer = Slicer(cloud, SliceParams(close_gaps=True))
    a = [layer.area for layer in slicer.slice_at(zs)]
    m = [layer.area for layer in slicer.slice_at(0.5 * (zs[:-1] + zs[1:]))]
    prismatoid = sum(h / 6 * (a[i] + 4 * m[i] + a[i + 1]) for i in range(len(m)))
    return prismatoid, sum(h * x for x in m), sum(1 for i in range(len(m)) if max(a[i], m[i], a[i + 1]) > 0)


def build_part_reference(cloud_path: Path, h: float, sides: str):
    """``build_part`` at the same settings (the cloud is at the origin: build frame = input frame)."""
    from thicklayer.build import build_part
    from thicklayer.core.io import read_cloud

    return build_part(read_cloud(cloud_path), layer_height=h, sides=sides)


@pytest.fixture(scope="module")
def built(tmp_path_factory, shapes):
    """``built(name, sides)``: run the macro once per cloud and sides; (solids, exact volume, line)."""
    out_dir = tmp_path_factory.mktemp("freecad_out")
    cache = {}

    def get(name: str, sides: str):
        if (name, sides) not in cache:
            out = out_dir / f"{name}_{sides}.step"
            code, line = run_macro({"THICKLAYER_CLOUD": shapes[name], "THICKLAYER_OUT": out,
                                    "THICKLAYER_LAYER_HEIGHT": H[name], "THICKLAYER_SIDES": sides})
            assert code == 0, line
            assert line.startswith(f"ThickLayer: wrote {out}"), line
            assert out.stat().st_size > 0
            assert out.with_suffix(".FCStd").stat().st_size > 0
            solids, volume = read_step(out)
            assert solids and all(s.isValid() for s in solids)
            cache[name, sides] = solids, volume, line
        return cache[name, sides]

    return get


TORUS_VOLUME = 2 * math.pi**2 * TORUS[0] * TORUS[1] ** 2


# -- builds ----------------------------------------------------------------------------------
def test_torus_with_holes_slanted(built, shapes):
    """Upright torus: every section an annulus (outer loft minus hole loft), capped ends."""
    solids, volume, line = built("torus_z", "slanted")
    prismatoid, _, slabs = section_estimates(shapes["torus_z"], H["torus_z"])
    assert len(solids) == slabs
    assert all(len(s.Faces()) >= 4 for s in solids)  # outer side, hole side, two caps
    # ruled sides cut the chords of a convex section profile: a little under the surface's volume
    assert 0.92 * prismatoid < volume < 1.005 * prismatoid
    assert 0.92 < volume / TORUS_VOLUME < 1.0


def test_torus_curved_follows_the_surface(built, shapes):
    solids, volume, _ = built("torus_z", "curved")
    prismatoid, _, slabs = section_estimates(shapes["torus_z"], H["torus_z"])
    assert len(solids) == slabs
    # within 3 %: the two end slabs are capped (ruled to the last contour the bisection finds)
    assert volume == pytest.approx(prismatoid, rel=0.03)
    assert volume == pytest.approx(TORUS_VOLUME, rel=0.03)


def test_torus_on_its_side_splits_and_merges(built, shapes):
    """Lying torus: the section splits in two and merges again (unions of ruled lofts there)."""
    solids, volume, _ = built("torus_x", "slanted")
    prismatoid, _, slabs = section_estimates(shapes["torus_x"], H["torus_x"])
    assert len(solids) > slabs  # the slabs below and above the hole hold two solids
    assert 0.88 * prismatoid < volume < 1.02 * prismatoid


def test_ellipsoid_vertical_is_exactly_the_mid_section_prisms(built, shapes):
    solids, volume, _ = built("ellipsoid", "vertical")
    _, prisms, slabs = section_estimates(shapes["ellipsoid"], H["ellipsoid"])
    assert volume == pytest.approx(prisms, rel=2e-3)


@pytest.mark.parametrize("shape, sides", [("torus_z", "slanted"), ("torus_z", "curved"), ("torus_x", "slanted")])
def test_matches_build_part(built, shapes, shape, sides):
    """Same planes and pairing as build_part: slab by slab, the same solids where contours loft one
    to one; where they end inside a slab (caps) or split/merge, both are estimates (build_part
    accepts 35 % off the prismatoid there), so only loosely."""
    solids, volume, _ = built(shape, sides)
    part = build_part_reference(shapes[shape], H[shape], sides)
    count: dict = {}
    vol: dict = {}
    for s in solids:
        k = int((s.BoundingBox().center.z - part.planes[0]) // H[shape])
        count[k] = count.get(k, 0) + 1
        vol[k] = vol.get(k, 0.0) + exact_volume(s)
    assert set(count) == {slab.index for slab in part.slabs}
    for slab in part.slabs:
        ref = sum(exact_volume(s) for s in slab.solids)
        if set(slab.kinds) <= {"loft", "prism"}:
            assert count[slab.index] == len(slab.solids), slab.name
            assert vol[slab.index] == pytest.approx(ref, rel=0.01), slab.name
        else:
            assert vol[slab.index] == pytest.approx(ref, rel=0.25), (slab.name, slab.kinds)
    assert volume == pytest.approx(sum(exact_volume(s) for slab in part.slabs for s in slab.solids), rel=0.04)


# -- failures: exit 1 and one clear line -----------------------------------------------------
@pytest.mark.parametrize("env, message", [
    ({}, "THICKLAYER_CLOUD is not set"),
    ({"THICKLAYER_CLOUD": "x.ply"}, "THICKLAYER_OUT is not set"),
    ({"THICKLAYER_CLOUD": "{missing}", "THICKLAYER_OUT": "{out}", "THICKLAYER_LAYER_HEIGHT": "10"}, "missing.xyz"),
    ({"THICKLAYER_CLOUD": "{cloud}", "THICKLAYER_OUT": "{out}", "THICKLAYER_LAYER_HEIGHT": "10",
      "THICKLAYER_SIDES": "wavy"}, "sides must be one of vertical, slanted, curved"),
    ({"THICKLAYER_CLOUD": "{cloud}", "THICKLAYER_OUT": "{out}", "THICKLAYER_LAYER_HEIGHT": "-2"},
     "layer height must be a positive number"),
    ({"THICKLAYER_CLOUD": "{cloud}", "THICKLAYER_OUT": "{out}"}, "THICKLAYER_LAYER_HEIGHT"),
])
def test_failures_exit_1_with_one_line(tmp_path, shapes, env, message):
    fill = {"missing": tmp_path / "missing.xyz", "out": tmp_path / "o.step", "cloud": shapes["ellipsoid"]}
    code, line = run_macro({k: v.format(**fill) for k, v in env.items()})
    assert code == 1
    assert line.startswith("ThickLayer: error: ") and message in line, line
    assert not (tmp_path / "o.step").exists()


# -- how the macro finds thicklayer ----------------------------------------------------------
@pytest.fixture
def installed_macro(tmp_path) -> Path:
    """The macro as a user installs it in FreeCAD's macro folder: its two files, nothing else."""
    d = tmp_path / "Macro"
    d.mkdir()
    for name in ("ThickLayer.FCMacro", "thicklayer_freecad.py"):
        shutil.copy(MACRO.parent / name, d / name)
    return d / "ThickLayer.FCMacro"


def test_finds_thicklayer_through_its_own_location():
    """In the repository (or site-packages) the macro's ../.. holds thicklayer: no variable needed."""
    code, line = run_macro({})
    assert (code, line) == (1, "ThickLayer: error: THICKLAYER_CLOUD is not set (hint: set it to the cloud file to slice)")


def test_finds_thicklayer_through_thicklayer_path(installed_macro):
    code, line = run_macro({"THICKLAYER_PATH": ROOT}, macro=installed_macro)
    assert code == 1 and "THICKLAYER_CLOUD is not set" in line, line  # got as far as reading the variables


def test_says_where_to_point_when_thicklayer_is_not_found(installed_macro):
    code, line = run_macro({}, macro=installed_macro)
    assert code == 1 and "thicklayer not found: set THICKLAYER_PATH" in line, line


def test_freecad_numpy_is_not_shadowed(tmp_path, installed_macro):
    """A THICKLAYER_PATH that also holds another numpy (a venv's site-packages) must not replace FreeCAD's."""
    site = tmp_path / "site-packages"
    (site / "numpy").mkdir(parents=True)
    (site / "numpy" / "__init__.py").write_text("raise ImportError('the wrong numpy was imported')\n")
    (site / "thicklayer").symlink_to(ROOT / "thicklayer")
    code, line = run_macro({"THICKLAYER_PATH": site}, macro=installed_macro)
    assert code == 1 and "THICKLAYER_CLOUD is not set" in line, line


# -- seams -------------------------------------------------------------------------------------
SEAM_SCRIPT = """
import sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {macro_dir!r})
import numpy as np
import thicklayer_freecad as tf
from thicklayer.core.bspline import fit_closed_bspline
t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
a = fit_closed_bspline(np.c_[60 * np.cos(t), 25 * np.sin(t)], n_poles=60)
for phase in (0.0, np.pi / 2, np.pi):  # the same upper curve, its seam a quarter and half a turn on
    b = fit_closed_bspline(np.c_[30 + 15 * np.cos(t + phase), 12 * np.sin(t + phase)], n_poles=40)
    print("VOLUME", tf.loft_solid(tf.Loft([(0.0, a), (10.0, b)], True), None, "seam test").Volume)
"""


def test_ruled_loft_does_not_depend_on_where_the_seams_are(tmp_path):
    """A split-like slab (a small ellipse above one end of a large one): the same solid wherever
    the upper curve's seam is. Lofting the seams as given twists the side (here +3 % and +5 %
    of volume for seams a quarter and half a turn off), and two such lofts of a split fused
    into four pieces on the lying torus; OCCT calls the twisted solids valid."""
    script = tmp_path / "seam.py"
    script.write_text(SEAM_SCRIPT.format(root=str(ROOT), macro_dir=str(MACRO.parent)))
    env = {k: v for k, v in os.environ.items() if not k.startswith("THICKLAYER_")}
    p = subprocess.run([FREECADCMD, str(script)], env=env, capture_output=True, text=True, timeout=120)
    vol = [float(ln.split()[1]) for ln in p.stdout.splitlines() if ln.startswith("VOLUME")]
    assert len(vol) == 3, p.stdout[-2000:] + p.stderr[-2000:]
    # seams move by whole spans of the 40-pole upper curve (1/40 turn at most off the best):
    # the volumes agree to 0.1 %; the prismatoid of the two ellipses bounds them from above
    assert max(vol) - min(vol) < 1e-3 * min(vol)
    prismatoid = 10 / 6 * math.pi * (60 * 25 + 4 * 37.5 * 18.5 + 15 * 12)
    assert 0.9 * prismatoid < min(vol) < prismatoid


# -- the sample ------------------------------------------------------------------------------
def test_freecad_example_on_the_bunny(tmp_path):
    """samples/freecad_example.sh: the real scan, slanted 20 mm slabs, checked against its sections."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("THICKLAYER_")}
    p = subprocess.run(["bash", str(ROOT / "samples" / "freecad_example.sh"), str(tmp_path)], env=env,
                       capture_output=True, text=True, timeout=300)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("ThickLayer:")]
    assert p.returncode == 0, lines or p.stderr[-2000:]
    assert lines[0].startswith("ThickLayer: wrote ")
    solids, volume = read_step(tmp_path / "bunny_slabs.step")
    assert solids and all(s.isValid() for s in solids)
    assert (tmp_path / "bunny_slabs.FCStd").stat().st_size > 0

    from thicklayer.core.io import read_cloud

    bunny = ROOT / "samples" / "bunny.ply"
    prismatoid, _, _ = section_estimates(bunny, 20.0, axis="y")
    assert volume == pytest.approx(prismatoid, rel=0.10)
    cloud = read_cloud(bunny, axis="y")
    # the scan's frame: up is +y, so the slabs stack along y over the cloud's y range
    import cadquery as cq

    bb = cq.Compound.makeCompound(solids).BoundingBox()
    y = cloud.to_input_frame(cloud.points)[:, 1]
    assert y.min() - 20.0 <= bb.ymin and bb.ymax <= y.max() + 20.0  # end slabs are capped inside
    assert bb.ylen > 0.8 * (y.max() - y.min())


# -- unequal slabs: a tolerance and a stock list ---------------------------------------------
def test_tolerance_and_stock_give_named_stock_slabs(tmp_path):
    """THICKLAYER_TOLERANCE / THICKLAYER_STOCK: every slab one of the stock thicknesses, the STEP's
    product names say it, and each named thickness is the solid's own height (end slabs capped: at most)."""
    import re

    from thicklayer.core.analytic import Sphere

    cloud = _xyz(tmp_path / "ball.xyz", Sphere(25.0).sample(1500, seed=5))
    out = tmp_path / "ball.step"
    code, line = run_macro({"THICKLAYER_CLOUD": cloud, "THICKLAYER_OUT": out, "THICKLAYER_TOLERANCE": "1.0",
                            "THICKLAYER_STOCK": "6,9,12"})
    assert code == 0, line
    assert "each within p99 1 mm of the cloud, estimated" in line, line
    names = re.findall(r"PRODUCT\('(layer_\d{3}_[0-9.]+mm)_slab_0'", out.read_text(errors="replace"))
    assert len(names) >= 4, names
    mm = [float(re.fullmatch(r"layer_\d{3}_([0-9.]+)mm", n).group(1)) for n in names]
    assert set(mm) <= {6.0, 9.0, 12.0} and sum(mm) >= 50.0  # the stack covers the ball's 50 mm
    solids, _ = read_step(out)
    assert len(solids) == len(names)
    heights = [b.zlen for b in sorted((s.BoundingBox() for s in solids), key=lambda b: b.zmin)]  # bottom first
    assert heights[1:-1] == pytest.approx(mm[1:-1], abs=1e-4)  # a slab between two others fills its thickness
    assert heights[0] <= mm[0] + 1e-4 and heights[-1] <= mm[-1] + 1e-4  # the end ones are capped


@pytest.mark.parametrize("env, message", [
    ({"THICKLAYER_TOLERANCE": "0"}, "tolerance must be a positive number of mm"),
    ({"THICKLAYER_TOLERANCE": "1", "THICKLAYER_LAYER_HEIGHT": "10"}, "not both"),
    ({"THICKLAYER_STOCK": "6,x", "THICKLAYER_TOLERANCE": "1"}, "THICKLAYER_STOCK='6,x' is not a list"),
    ({"THICKLAYER_STOCK": "6,9"}, "give a tolerance (mm) or a number of layers"),
])
def test_bad_tolerance_or_stock_exit_1_with_one_line(tmp_path, shapes, env, message):
    code, line = run_macro({"THICKLAYER_CLOUD": shapes["ellipsoid"], "THICKLAYER_OUT": tmp_path / "o.step", **env})
    assert code == 1 and line.startswith("ThickLayer: error: ") and message in line, line
    assert not (tmp_path / "o.step").exists()


@pytest.mark.slow  # ranking, planning and a FreeCAD build: 33 s on the loaded shared machine
def test_axis_auto_with_tolerance_and_stock_builds_along_the_library_choice(tmp_path, shapes):
    """THICKLAYER_AXIS=auto with a tolerance and a stock list: a real build whose direction is the one
    ``thicklayer.planning.orientation.read_auto`` picks (printed), every slab a stock thickness."""
    import re

    from thicklayer.planning.orientation import read_auto

    cloud = _xyz(tmp_path / "egg.xyz", Ellipsoid(50.0, 35.0, 25.0).sample(3000, seed=3))
    out = tmp_path / "auto.step"
    code, line = run_macro({"THICKLAYER_CLOUD": cloud, "THICKLAYER_OUT": out,
                            "THICKLAYER_TOLERANCE": "1.5", "THICKLAYER_STOCK": "6,12", "THICKLAYER_AXIS": "auto"},
                           timeout=240)
    assert code == 0, line
    _, ranking = read_auto(cloud, tolerance=1.5)
    got = re.search(r"axis auto: (\S+) \(of (\d+) directions", line)
    assert got and got.group(1) == ranking[0].axis_text and int(got.group(2)) == len(ranking), line
    names = re.findall(r"PRODUCT\('(layer_\d{3}_[0-9.]+mm)_slab_0'", out.read_text(errors="replace"))
    assert len(names) >= 4 and {float(n.split("_")[2][:-2]) for n in names} <= {6.0, 12.0}, names
    solids, volume = read_step(out)
    assert len(solids) == len(names) and all(s.isValid() for s in solids)
    ellipsoid = 4 / 3 * math.pi * 50 * 35 * 25
    assert 0.9 * ellipsoid < volume < 1.05 * ellipsoid  # the whole part, whichever way it was built


def test_dialog_settings_path(tmp_path):
    """settings_from_form (what the dialog's OK does, and the scripted path) in FreeCAD's own Python:
    a tolerance with a stock list, a layer height, and the refusals, each one clear line."""
    script = tmp_path / "form.py"
    script.write_text(f"""
import os, sys
sys.path[:0] = [{str(ROOT)!r}, {str(MACRO.parent)!r}]
import thicklayer_freecad as tf
def show(values):
    try:
        s = tf.settings_from_form(values)
        print("OK", s.layer_height, s.tolerance, s.stock, s.axis, s.sides)
    except Exception as exc:
        print("ERR", type(exc).__name__, str(exc).splitlines()[0].split(" (hint:")[0])
show({{"slabs": "tolerance", "tolerance": 0.5, "stock": "6, 9,12", "axis": "auto", "sides": "curved"}})
show({{"slabs": "layer height", "layer_height": 8.0, "tolerance": 0.5, "stock": "6"}})
show({{"slabs": "tolerance", "tolerance": 0.5, "stock": "6,x"}})
show({{"slabs": "tolerance", "tolerance": 0.0}})
show({{"slabs": "thickness"}})
show({{"slabs": "tolerance", "tolerance": 1.0, "colour": "red"}})
sys.stdout.flush()
os._exit(0)
""")
    p = subprocess.run([FREECADCMD, str(script)], capture_output=True, text=True, timeout=120)
    got = [ln for ln in p.stdout.splitlines() if ln.startswith(("OK", "ERR"))]
    assert got == [
        "OK None 0.5 (6.0, 9.0, 12.0) auto curved",
        "OK 8.0 None None z slanted",  # a layer height: the tolerance and stock fields are not used
        "ERR InputError stock='6,x' is not a list of thicknesses in mm",
        "ERR InputError tolerance must be a positive number of mm, got 0",
        "ERR InputError slabs must be 'layer height' or 'tolerance', got 'thickness'",
        "ERR InputError unknown setting(s) colour",
    ], p.stdout[-2000:] + p.stderr[-2000:]


def test_the_dialog_offscreen_takes_a_tolerance_stock_and_axis_auto(tmp_path):
    """The real Qt dialog (offscreen, in freecadcmd): by default a layer height; switched to
    'tolerance' the layer height is greyed out and OK gives the tolerance, the stock and axis auto."""
    script = tmp_path / "dialog.py"
    script.write_text(f"""
import os, sys
sys.path[:0] = [{str(ROOT)!r}, {str(MACRO.parent)!r}]
try:
    from PySide import QtGui
except ImportError:
    print("NO PYSIDE")
    sys.stdout.flush()
    os._exit(0)
app = QtGui.QApplication.instance() or QtGui.QApplication([])
import thicklayer_freecad as tf
dlg, values = tf._dialog(QtGui, "/tmp/x.step")
find = lambda kind, name: dlg.findChild(kind, name)
s, step = values()
print("A", s.layer_height, s.tolerance, s.stock, s.axis, step)
find(QtGui.QComboBox, "slabs").setCurrentIndex(1)
find(QtGui.QDoubleSpinBox, "tolerance").setValue(0.75)
find(QtGui.QLineEdit, "stock").setText("6, 12")
find(QtGui.QLineEdit, "axis").setText("auto")
s, _ = values()
print("B", s.layer_height, s.tolerance, s.stock, s.axis, find(QtGui.QDoubleSpinBox, "layer_height").isEnabled())
sys.stdout.flush()
os._exit(0)
""")
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = subprocess.run([FREECADCMD, str(script)], capture_output=True, text=True, timeout=120, env=env)
    if "NO PYSIDE" in p.stdout.splitlines():
        pytest.skip("FreeCAD's PySide is not installed (the dialog needs it)")
    got = [ln for ln in p.stdout.splitlines() if ln.startswith(("A ", "B "))]
    assert got == ["A 10.0 None None z /tmp/x.step", "B None 0.75 (6.0, 12.0) auto False"], \
        p.stdout[-2000:] + p.stderr[-2000:]
