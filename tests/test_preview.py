"""Pictures: headless PNGs of contours, votes and deviation, and the ``thicklayer preview`` command."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from thicklayer import cli, preview
from thicklayer.core.analytic import Sphere
from thicklayer.core.io import cloud_from_array
from thicklayer.core.slicer import slice_cloud
from thicklayer.core.types import Layer, Votes


@pytest.fixture(scope="module")
def sliced():
    cloud = cloud_from_array(Sphere(40.0).sample(4000, seed=1))
    return cloud, slice_cloud(cloud, layers=5, keep_votes=True)


def read_png(path):
    from matplotlib.image import imread
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return imread(path)


def colour_fraction(img, rgb, tol=0.12) -> float:
    """Fraction of pixels within ``tol`` of the colour ``rgb`` (0-1 floats)."""
    return float(np.mean(np.all(np.abs(img[..., :3] - np.asarray(rgb)) < tol, axis=-1)))


def test_contours_picture(sliced, tmp_path):
    cloud, result = sliced
    img = read_png(preview.render_contours(cloud.points, result.layers, tmp_path / "c.png"))
    assert img.shape[:2] == (600, 640)  # 6.4 x 6.0 in at DPI 100
    from matplotlib import colormaps
    lowest = colormaps["viridis"](0.05)[:3]  # the bottom layer's colour
    assert colour_fraction(img, lowest) > 1e-4


def test_votes_picture_shows_the_chosen_layers(sliced, tmp_path):
    _, result = sliced
    chosen = preview.pick_layers(result.layers, 4)
    assert [L.index for L in chosen] == [0, 1, 3, 4]  # evenly spread over 5 layers
    img = read_png(preview.render_votes(result.layers, tmp_path / "v.png", count=4))
    assert img.shape[:2] == (740, 800)
    assert colour_fraction(img, (0.86, 0.08, 0.24)) > 1e-4  # crimson contours are drawn


def test_votes_picture_without_votes(tmp_path):
    layers = [Layer(0, 0.0, [], Votes.empty()), Layer(1, 5.0, [], None)]
    assert preview.pick_layers(layers) == []
    read_png(preview.render_votes(layers, tmp_path / "none.png"))


def _uv_sphere(r=30.0, n=24):
    th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False), indexing="ij")
    v = r * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    idx = np.arange(n * 2 * n).reshape(n, 2 * n)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return v, faces


def test_deviation_picture_uses_a_diverging_scale_for_signed_values(tmp_path):
    v, f = _uv_sphere()
    dev = v[:, 2] / 30.0  # -1 at the bottom .. +1 at the top, mm
    img = read_png(preview.render_deviation(v, f, dev, tmp_path / "d.png", limit=1.0))
    assert img.shape[:2] == (600, 680)
    from matplotlib import colormaps
    top = np.asarray(colormaps["coolwarm"](1.0)[:3])
    # shaded faces are darker versions of the colour: look for red-dominant pixels
    reds = (img[..., 0] > 0.45) & (img[..., 0] > 1.6 * img[..., 2]) & (img[..., 1] < 0.6 * img[..., 0])
    assert reds.mean() > 1e-3, top
    d2 = read_png(preview.render_deviation(v, f, np.abs(dev), tmp_path / "d2.png"))  # unsigned: magma
    assert d2.shape == img.shape


def test_rendering_is_headless(tmp_path):
    """No display, a GUI backend asked for in the environment: still renders, never loads pyplot."""
    code = ("import sys, numpy as np; from thicklayer import preview; "
            "from thicklayer.core.types import Layer; "
            f"preview.render_contours(np.random.default_rng(0).normal(size=(500, 3)), [], r'{tmp_path / 'h.png'}'); "
            "print('matplotlib.pyplot' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "TkAgg"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False" and (tmp_path / "h.png").stat().st_size > 1000


def test_preview_command(capsys, clouds, tmp_path):
    out = tmp_path / "pics"
    rc = cli.main(["preview", str(clouds.sphere), "--layers", "4", "-o", str(out), "--json", "--no-part"])
    stdout, err = capsys.readouterr()
    assert rc == 0, err
    summary = json.loads(stdout)
    assert set(summary["pictures"]) == {"contours", "votes"}
    for path in summary["pictures"].values():
        read_png(out / os.path.basename(path))
    assert summary["plan_layers"] == [0, 1, 2, 3]
    from thicklayer.outputs import MANIFEST  # the folder's list of its files

    assert sorted(p.name for p in out.iterdir() if p.name != MANIFEST) == \
        sorted(os.path.basename(p) for p in summary["pictures"].values())


@pytest.mark.parametrize("target, needle", [("pic.png", "give a folder"), ("afile", "not a folder")])
def test_preview_refuses_a_file_as_folder(capsys, clouds, tmp_path, target, needle):
    (tmp_path / "afile").write_text("x")
    rc = cli.main(["preview", str(clouds.sphere), "--layers", "4", "-o", str(tmp_path / target)])
    _, err = capsys.readouterr()
    assert rc == cli.EXIT_CODES["input"] and needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.skipif(importlib.util.find_spec("thicklayer.build") is None, reason="no builder yet")
def test_preview_draws_the_part_coloured_by_deviation(capsys, clouds, tmp_path):
    rc = cli.main(["preview", str(clouds.sphere), "--layer-height", "20", "-o", str(tmp_path), "--json",
                   "--sides", "vertical"])
    stdout, err = capsys.readouterr()
    assert rc == 0, err
    summary = json.loads(stdout)
    img = read_png(tmp_path / "deviation.png")
    assert img.shape[:2] == (600, 680)
    # 20 mm prisms on a 40 mm sphere are off by millimetres: the scale reaches past 2 mm
    assert summary["deviation"]["overall"]["max"] > 2.0
    assert summary["deviation"]["overall"]["count"] == clouds.n


def test_deviation_from_cloud_points_colours_the_near_faces(tmp_path):
    """Per-point distances are carried to the faces next to those points."""
    v, f = _uv_sphere()
    pts = Sphere(30.0).sample(3000, seed=2)
    dist = np.where(pts[:, 2] > 20, 1.0, 0.0)  # only the top cap is off, by half the scale
    img = read_png(preview.render_deviation(v, f, dist, tmp_path / "p.png", points=pts, limit=2.0))
    from matplotlib import colormaps
    dark = np.asarray(colormaps["magma_r"](0.5)[:3])  # a magenta, unlike text or the light faces
    h = img.shape[0]
    top, bottom = img[: h // 3], img[2 * h // 3:]
    near = lambda part: np.mean(np.all(np.abs(part[..., :3] - dark) < 0.15, axis=-1))  # noqa: E731
    assert near(top) > 0.01 and near(bottom) < 0.001


def test_section_polylines_of_a_sphere_are_its_great_circle():
    v, f = _uv_sphere(r=30.0, n=48)
    (loop,) = preview.section_polylines(v, f, [0, 0, 0], [1, 0, 0], axes=(1, 2))
    assert np.allclose(loop[0], loop[-1])  # closed, first point repeated
    r = np.linalg.norm(loop, axis=1)
    # chords of a 48 x 96 UV sphere: the cut lies between the inscribed polygon and the circle
    assert r.max() <= 30.0 + 1e-9 and r.min() > 30.0 * np.cos(np.pi / 47) - 1e-6
    assert preview.section_polylines(v, f, [0, 0, 99], [0, 0, 1]) == []


def test_sides_picture(tmp_path):
    t = np.linspace(0, 2 * np.pi, 50)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]], float) * 20
    img = read_png(preview.render_sides({"a": [square], "b": [np.column_stack([20 * np.cos(t), 20 * np.sin(t)])]},
                                        np.zeros((0, 2)), [-20, 0, 20], tmp_path / "s.png"))
    assert img.shape[:2] == (430, 640)
