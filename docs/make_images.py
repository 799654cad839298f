"""Make the README's pictures (docs/img/*.png) from real runs on the bundled sample.

    .venv/bin/python docs/make_images.py [CLOUD] [--axis y] [--layer-height 10] [--sides curved]
                                         [--sides-layer-height 20]

1. ``thicklayer preview`` on the cloud: ``contours.png``, ``votes.png``, ``deviation.png`` (``--sides``).
2. ``sides.png``: the cloud built with vertical, slanted and curved sides, cut by one vertical plane
   through its middle, against the cloud's points within 1 mm of that plane.

The PNGs are reduced to a 256-colour palette so that they stay small in the repository.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from thicklayer import cli, preview  # noqa: E402
from thicklayer.build import build_part  # noqa: E402
from thicklayer.core.io import read_cloud  # noqa: E402
from thicklayer.core.slicer import SliceParams, Slicer  # noqa: E402

IMG = ROOT / "docs" / "img"


def shrink(path: Path) -> None:
    """Re-save a PNG with an adaptive 256-colour palette (a third of the size, no visible loss)."""
    from PIL import Image

    with Image.open(path) as im:
        small = im.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE)
    small.save(path, optimize=True)


def sides_picture(cloud_path: str, axis: str, layer_height: float, out: Path) -> dict:
    """Build with each kind of side and draw one vertical section of each against the cloud."""
    cloud = read_cloud(cloud_path, axis=axis)
    slicer = Slicer(cloud, SliceParams(close_gaps=True))
    pts = cloud.points
    # the plane x = x0 through the middle of the cloud, seen as (y, z)
    x0 = float(np.median(pts[:, 0]))
    near = pts[np.abs(pts[:, 0] - x0) < 1.0][:, 1:]
    sections, figures, planes = {}, {}, None
    for sides in ("vertical", "slanted", "curved"):
        t = time.perf_counter()
        part = build_part(slicer, layer_height=layer_height, sides=sides)
        mesh = part.mesh()
        sections[sides] = preview.section_polylines(mesh.vertices, mesh.faces, [x0, 0, 0], [1, 0, 0], (1, 2))
        o = part.deviation(cloud).overall
        figures[sides] = {"median_mm": o["median"], "p95_mm": o["p95"], "max_mm": o["max"],
                          "seconds": time.perf_counter() - t}
        planes = part.planes
    titled = {f"{s}: median {f['median_mm']:.2f} mm, p95 {f['p95_mm']:.2f} mm": sections[s]
              for s, f in figures.items()}
    preview.render_sides(titled, near, planes, out,
                         title=f"{Path(cloud_path).name}, {layer_height:g} mm slabs, section x = {x0:.0f} mm: "
                               "part (orange), scan points within 1 mm (black)")
    return figures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cloud", nargs="?", default=str(ROOT / "samples" / "bunny.ply"))
    ap.add_argument("--axis", default="y")
    ap.add_argument("--layer-height", type=float, default=10.0)
    ap.add_argument("--sides", default="curved", help="sides of the part in deviation.png")
    ap.add_argument("--sides-layer-height", type=float, default=20.0)
    ap.add_argument("--sides-cloud", default=None,
                    help="cloud of sides.png (default: CLOUD); 'ellipsoid' makes a 120 x 90 x 100 mm "
                         "ellipsoid of 8000 points with 0.1 mm noise")
    a = ap.parse_args(argv)
    IMG.mkdir(parents=True, exist_ok=True)
    rc = cli.main(["preview", a.cloud, "--axis", a.axis, "--layer-height", str(a.layer_height),
                   "--sides", a.sides, "-o", str(IMG)])
    if rc:
        return rc
    sides_cloud, sides_axis = a.sides_cloud or a.cloud, a.axis
    if sides_cloud == "ellipsoid":
        import tempfile

        from thicklayer.core.analytic import Ellipsoid
        sides_cloud = str(Path(tempfile.mkdtemp()) / "ellipsoid.xyz")
        np.savetxt(sides_cloud, Ellipsoid(60.0, 45.0, 50.0).sample(8000, noise=0.1, seed=1))
        sides_axis = "z"
    figures = sides_picture(sides_cloud, sides_axis, a.sides_layer_height, IMG / "sides.png")
    for name in ("contours", "votes", "deviation", "sides"):
        shrink(IMG / f"{name}.png")
        print(f"{IMG / name}.png: {(IMG / f'{name}.png').stat().st_size / 1e3:.0f} kB")
    for sides, f in figures.items():
        print(f"{sides:>8}: median {f['median_mm']:.3f} mm, p95 {f['p95_mm']:.3f} mm, max {f['max_mm']:.3f} mm "
              f"({f['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
