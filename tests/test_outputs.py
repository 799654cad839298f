"""Writing outputs (thicklayer.outputs): never over the input or a file thicklayer did not write, sets
replaced as sets, the umask followed, and a full disk named in the user's words.

Issue 13, section 2: 2.1 (an output over the input), 2.4 (stale and mixed sets), 2.8 (mode 0600),
2.9 (disk full without a file name). The commands run in-process on a small sphere.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from thicklayer import cli, outputs
from thicklayer.core.analytic import Sphere
from thicklayer.errors import ExportError, InputError

#: Sphere R 40 mm: N slabs, of which the N - 2 inner ones are cut by a hot wire (the end slabs are capped).
R = 40.0


@pytest.fixture(scope="module")
def sphere(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cloud") / "sphere.xyz"
    np.savetxt(path, Sphere(R).sample(4000, seed=11), fmt="%.7g")
    return path


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("thicklayer: error: "), err
    return lines[0]


def hidden(folder: Path) -> list[str]:
    """Temporary files or folders left in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and p.name != outputs.MANIFEST)


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name != outputs.MANIFEST)


@pytest.fixture
def umask():
    """Set the process umask for a test (restored after)."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


# -- 2.1: never over the input, never over a file thicklayer did not write ------------------------------
def test_sheets_refuses_a_folder_holding_its_input(capsys, sphere, tmp_path):
    """Issue 13 2.1. Before: `sheets DIR/sheets.csv -o DIR` replaced the cloud with the sheet list, exit 0."""
    cloud = tmp_path / "sheets.csv"
    cloud.write_text("x,y,z\n" + "".join(f"{x:.6g},{y:.6g},{z:.6g}\n" for x, y, z in np.loadtxt(sphere)))
    before = cloud.read_bytes()
    t = time.perf_counter()
    rc, _, err = run(capsys, "sheets", cloud, "--layer-height", 20, "-o", tmp_path)
    line = error_line(err)
    assert rc == cli.EXIT_CODES["input"] and str(cloud) in line and "input cloud" in line and "hint:" in line
    assert cloud.read_bytes() == before and listing(tmp_path) == ["sheets.csv"] and hidden(tmp_path) == []
    assert time.perf_counter() - t < 5  # refused before the build


@pytest.mark.parametrize("argv, foreign", [
    (["slice", "--layers", 3, "-o", "{d}/c.json"], "c.json"),
    (["build", "--layers", 3, "-o", "{d}/p.step"], "p.step"),
    (["build", "--layers", 3, "-o", "{d}/q.step", "--stl", "{d}/p.stl"], "p.stl"),
    (["build", "--layers", 3, "-o", "{d}/q.step", "--3mf", "{d}/p.3mf"], "p.3mf"),
    (["build", "--layers", 3, "-o", "{d}/q.step", "--report", "{d}/r.json"], "r.json"),
    (["assembly", "--layers", 3, "-o", "{d}/a.step"], "a.step"),
    (["assembly", "--layers", 3, "-o", "{d}/q.step", "--stl", "{d}/a.stl"], "a.stl"),
    (["assembly", "--layers", 3, "-o", "{d}/a.step", "--split"], "a_slabs/notes.txt"),
    (["sheets", "--layers", 3, "-o", "{d}/sheets"], "sheets/layer_000.dxf"),
    (["gcode", "--layers", 3, "-o", "{d}/nc"], "nc/notes.txt"),
    (["preview", "--layers", 3, "--no-part", "-o", "{d}/pics"], "pics/contours.png"),
])
def test_no_command_writes_over_a_file_it_did_not_write(capsys, sphere, tmp_path, argv, foreign):
    """Issue 13 2.1: an existing file that thicklayer did not write, under an output name or in an output
    folder, is left alone and the command refused before any heavy work. Before: replaced, exit 0."""
    f = tmp_path / foreign
    f.parent.mkdir(exist_ok=True)
    f.write_text("the user's own file\n")
    t = time.perf_counter()
    rc, _, err = run(capsys, argv[0], sphere, *[str(a).format(d=tmp_path) for a in argv[1:]])
    line = error_line(err)
    assert rc == cli.EXIT_CODES["input"], line
    assert "not write" in line or "not written by thicklayer" in line
    assert str(f if f.parent == tmp_path else f.parent) in line and "hint:" in line
    assert f.read_text() == "the user's own file\n"
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted({Path(foreign).parts[0], Path(foreign).name})
    assert time.perf_counter() - t < 5


def test_is_ours_knows_each_output_by_its_marker(tmp_path):
    from thicklayer.kernel.export import write_3mf, write_stl

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    ours = [write_stl(tmp_path / "a.stl", v, f), write_3mf(tmp_path / "a.3mf", v, f),
            outputs.write_json(tmp_path / "a.json", {"schema": "thicklayer.contours"}),
            outputs.write_json(tmp_path / "r.json", {"command": "build", "files": {}})]
    assert all(outputs.is_ours(p) for p in ours)
    foreign = {"b.stl": b"solid cube\n", "b.json": b'{"schema": "other"}', "c.json": b"[1, 2]",
               "b.step": b"ISO-10303-21;\nHEADER;\nFILE_NAME('x','',('me'),(''),'CAD','CAD','');",
               "b.3mf": b"PK not a zip", "b.csv": b"index,name\n"}
    for name, data in foreign.items():
        (tmp_path / name).write_bytes(data)
        assert not outputs.is_ours(tmp_path / name), name


def test_a_step_file_carries_the_marker(tmp_path):
    pytest.importorskip("OCP")
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox

    from thicklayer.kernel.export import write_step

    p = write_step(tmp_path / "box.step", [("layer_000", BRepPrimAPI_MakeBox(10.0, 10.0, 10.0).Shape())])
    assert outputs.is_ours(p) and "'thicklayer'" in p.read_text()[:2000]


# -- 2.4: sets replaced as sets --------------------------------------------------------------------------
def _set(folder: Path, names: list[str], text: str) -> list[Path]:
    with outputs.FileSet(folder) as fs:
        for n in names:
            fs.write_text(n, text)
    return fs.paths


def test_a_file_set_replaces_an_older_larger_set_whole(tmp_path, umask):
    umask(0o027)
    d = tmp_path / "out"
    _set(d, [f"layer_{k:03d}.dxf" for k in range(5)] + ["sheets.csv"], "old")
    assert len(listing(d)) == 6
    paths = _set(d, ["layer_000.dxf", "layer_001.dxf", "sheets.csv"], "new")
    assert listing(d) == ["layer_000.dxf", "layer_001.dxf", "sheets.csv"]
    assert all(p.read_text() == "new" for p in paths) and hidden(tmp_path) == [] and hidden(d) == []
    assert {oct(p.stat().st_mode & 0o777) for p in paths} == {oct(0o640)}
    assert oct(d.stat().st_mode & 0o777) == oct(0o750)  # a new folder follows the umask too


def test_a_file_set_refuses_a_folder_with_other_files_and_keeps_them(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    (d / "mine.txt").write_text("keep")
    with pytest.raises(InputError, match=r"mine\.txt.*not written|did not write.*mine\.txt"):
        _set(d, ["a.svg"], "x")
    assert listing(d) == ["mine.txt"] and (d / "mine.txt").read_text() == "keep" and hidden(tmp_path) == []


def test_a_failed_set_leaves_the_old_one(tmp_path):
    d = tmp_path / "out"
    _set(d, ["a.svg", "b.svg"], "old")
    with pytest.raises(KeyboardInterrupt):
        with outputs.FileSet(d) as fs:
            fs.write_text("a.svg", "new")
            raise KeyboardInterrupt
    with pytest.raises(ExportError, match=r"out/b\.svg: could not write"):
        with outputs.FileSet(d) as fs:
            fs.write_text("a.svg", "new")
            fs.write("b.svg", lambda tmp: 1 / 0)
    assert listing(d) == ["a.svg", "b.svg"] and {(d / n).read_text() for n in listing(d)} == {"old"}
    assert hidden(tmp_path) == []


_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from thicklayer.outputs import FileSet
    folder, gen = Path(sys.argv[1]), 0
    while True:
        gen += 1
        n = 2 + gen % 5
        with FileSet(folder) as fs:
            for k in range(n):
                fs.write_text(f"f{k}.txt", f"{gen} {n}\\n" * 2000)
                time.sleep(0.002)
""")


def test_sigkill_while_sets_are_replaced_never_leaves_a_mix(tmp_path):
    """Issue 13 2.4: a process replacing a set of 2 to 6 files over and over, killed with SIGKILL at random
    moments: the folder always holds one whole set (every file of one generation, all of its files)."""
    d = tmp_path / "set"
    _set(d, ["f0.txt", "f1.txt"], "0 2\n")
    rng = np.random.default_rng(13)
    generations = set()
    for _ in range(8):
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(d)])
        time.sleep(0.25 + rng.uniform(0, 0.3))
        p.send_signal(signal.SIGKILL)
        p.wait()
        files = listing(d)
        contents = {(d / f).read_text() for f in files}
        assert len(contents) == 1, files  # one generation
        gen, n = map(int, contents.pop().split("\n")[0].split())
        assert files == [f"f{k}.txt" for k in range(n)]
        generations.add(gen)
    assert len(generations) > 1  # the kills did land at different moments
    leftovers = hidden(tmp_path)
    _set(d, ["f0.txt"], "last")  # a later write sweeps what the killed writers left behind
    assert hidden(tmp_path) == [] and listing(d) == ["f0.txt"], leftovers


def test_sheets_again_with_fewer_slabs_leaves_no_old_sheet(capsys, sphere, tmp_path, umask):
    """Issue 13 2.4 and 2.8. Before: layer_002/003 of the first run stayed beside the second run's two sheets,
    and every file had mode 0600 whatever the umask."""
    umask(0o002)
    d = tmp_path / "sheets"
    assert run(capsys, "sheets", sphere, "--layers", 3, "-o", d)[0] == 0
    assert listing(d) == sorted([f"layer_00{k}.{e}" for k in range(3) for e in ("dxf", "svg")]
                                + ["sheets.csv", "sheets.json"])
    rc, out, err = run(capsys, "sheets", sphere, "--layers", 2, "-o", d, "--json")
    assert rc == 0, err
    assert listing(d) == ["layer_000.dxf", "layer_000.svg", "layer_001.dxf", "layer_001.svg", "sheets.csv",
                          "sheets.json"]
    assert sorted(json.loads(out)["files"]["dxf"]) == [str(d / "layer_000.dxf"), str(d / "layer_001.dxf")]
    assert {oct(p.stat().st_mode & 0o777) for p in d.iterdir()} == {oct(0o664)} and hidden(tmp_path) == []


@pytest.mark.slow  # two builds and two hot-wire read-backs: 10 to 25 s
def test_gcode_again_with_fewer_programs_leaves_no_old_one(capsys, sphere, tmp_path):
    d = tmp_path / "nc"
    assert run(capsys, "gcode", sphere, "--layers", 4, "--span", 400, "-o", d)[0] == 0
    assert listing(d) == ["layer_001.nc", "layer_002.nc"]  # the end slabs are capped: no wire cuts them
    assert run(capsys, "gcode", sphere, "--layers", 3, "--span", 400, "-o", d)[0] == 0
    assert listing(d) == ["layer_001.nc"] and hidden(tmp_path) == []


def test_assembly_split_again_with_fewer_slabs(capsys, sphere, tmp_path, umask):
    """Issue 13 2.4 and 2.8 for assembly --split: the slab files are one set, in PART_slabs/."""
    umask(0o022)
    a = tmp_path / "a.step"
    assert run(capsys, "assembly", sphere, "--layer-height", 20, "--split", "-o", a)[0] == 0
    assert listing(tmp_path / "a_slabs") == [f"a_layer_00{k}.step" for k in range(4)]
    assert run(capsys, "assembly", sphere, "--layer-height", 40, "--split", "-o", a, "--stl", tmp_path / "a.stl")[0] == 0
    assert listing(tmp_path / "a_slabs") == ["a_layer_000.step", "a_layer_001.step"]
    modes = {oct(p.stat().st_mode & 0o777) for p in [a, tmp_path / "a.stl", *(tmp_path / "a_slabs").iterdir()]}
    assert modes == {oct(0o644)} and hidden(tmp_path) == []


# -- 2.8: the umask -------------------------------------------------------------------------------------
@pytest.mark.parametrize("mask", [0o077, 0o027, 0o002])
def test_atomic_write_follows_the_umask(tmp_path, umask, mask):
    umask(mask)
    p = outputs.write_text(tmp_path / "a.json", "{}")
    assert oct(p.stat().st_mode & 0o777) == oct(0o666 & ~mask)


# -- 2.9: a full disk ------------------------------------------------------------------------------------
@pytest.fixture
def disk_full(monkeypatch):
    """Every output's flush to disk fails as on a full disk (ENOSPC, no file name, as the kernel reports it)."""
    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "fsync", fsync)


@pytest.mark.parametrize("argv, target", [
    (["slice", "--layers", 3, "-o", "{d}/c.json"], "-o {d}/c.json"),
    (["preview", "--layers", 3, "--no-part", "-o", "{d}/pics"], "{d}/pics/contours.png"),
    (["build", "--layers", 3, "-o", "{d}/p.step"], "-o {d}/p.step"),
    (["gcode", "--layers", 3, "--span", 400, "-o", "{d}/nc"], "{d}/nc/layer_001.nc"),
    (["sheets", "--layers", 2, "-o", "{d}/sh"], "{d}/sh/layer_000.dxf"),
])
def test_a_full_disk_names_the_output_and_says_what_to_do(capsys, sphere, tmp_path, disk_full, argv, target):
    """Issue 13 2.9. Before: `error: : cannot write (No space left on device)` (no name) from slice, preview,
    gcode, gcode leaving a partial set, and build naming its hidden temporary file with 'see --help'."""
    rc, _, err = run(capsys, argv[0], sphere, *[str(a).format(d=tmp_path) for a in argv[1:]])
    line = error_line(err)
    assert rc == cli.EXIT_CODES["output"], line
    assert target.format(d=tmp_path) + ": cannot write (No space left on device" in line, line
    assert "free some space" in line and ".tmp" not in line and "--help" not in line
    assert [p.name for p in tmp_path.rglob("*")] == []  # nothing written, not a partial set


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc to name a descriptor's file")
def test_a_full_disk_keeps_the_earlier_set(capsys, sphere, tmp_path, monkeypatch):
    d = tmp_path / "pics"
    assert run(capsys, "preview", sphere, "--layers", 3, "--no-part", "-o", d)[0] == 0
    before = {p.name: p.read_bytes() for p in d.iterdir()}

    def fsync(fd):  # the second picture of the new set does not fit
        if "votes.png" in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "fsync", fsync)
    rc, _, err = run(capsys, "preview", sphere, "--layers", 4, "--no-part", "-o", d)
    assert rc == cli.EXIT_CODES["output"] and f"{d}/votes.png: cannot write" in error_line(err)
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before and hidden(tmp_path) == []


def _mount_tmpfs(path: Path, size: str) -> bool:
    if sys.platform != "linux" or os.geteuid() != 0:
        return False
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 kB tmpfs (Linux, as root); skipped where it cannot be mounted."""
    mnt = tmp_path / "tiny"
    if not _mount_tmpfs(mnt, "64k"):
        pytest.skip("cannot mount a tmpfs here")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_build_on_a_really_full_disk(capsys, sphere, tiny_disk):
    """The STEP writer (OCCT) only says it failed: the message still names the target and the full disk."""
    rc, _, err = run(capsys, "build", sphere, "--layers", 3, "-o", tiny_disk / "p.step")
    line = error_line(err)
    assert rc == cli.EXIT_CODES["output"] and f"-o {tiny_disk}/p.step: cannot write (No space left" in line, line
    assert "free some space" in line and ".tmp" not in line and list(tiny_disk.iterdir()) == []


def test_ctrl_c_while_outputs_are_put_in_place_waits_for_the_last(tmp_path, monkeypatch):
    """The renames that put a command's files in place run to the end before an interrupt acts: all new."""
    real = os.replace

    def replace(a, b):  # Ctrl-C right after the first file is in place
        real(a, b)
        if Path(b).name == "a.json":
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(outputs.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        with outputs.together():
            outputs.write_text(tmp_path / "a.json", "1")
            outputs.write_text(tmp_path / "b.json", "2")
            with outputs.FileSet(tmp_path / "set") as fs:
                fs.write_text("c.txt", "3")
    assert [(tmp_path / n).read_text() for n in ("a.json", "b.json", "set/c.txt")] == ["1", "2", "3"]
    assert hidden(tmp_path) == []


def test_a_refused_cloud_leaves_no_empty_output_folder(tmp_path):
    """The output folder is made when a file is written, not when the path is checked: a cloud
    refused at the door leaves nothing behind, and a good run still creates nested folders."""
    import numpy as np

    from thicklayer import cli
    from thicklayer.core.analytic import Sphere

    bad = tmp_path / "bad.xyz"
    bad.write_text("x y z\n")
    for args in (["build", str(bad), "--layer-height", "5", "-o", str(tmp_path / "b" / "c" / "p.step")],
                 ["slice", str(bad), "--layer-height", "5", "-o", str(tmp_path / "s" / "c.json")]):
        assert cli.main(args + ["-q"]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.xyz"]
    good = tmp_path / "good.xyz"
    np.savetxt(good, Sphere(20.0).sample(3000, seed=1))
    out = tmp_path / "new" / "deeper" / "c.json"
    assert cli.main(["slice", str(good), "--layers", "3", "-o", str(out), "-q"]) == 0
    assert out.is_file()
