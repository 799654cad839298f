"""Make ``samples/bunny.ply`` from the Stanford bunny range scans.

The ten range images listed in ``bun.conf`` are merged with
:func:`thicklayer.read_cloud` (``p' = R(q)^-1 p + t``), scaled from metres to
millimetres and kept in their original frame (up = +y, no recentring). A
voxel grid then keeps, in each occupied cube of ``VOXEL_MM``, the one scan
point nearest the cube's centre: deterministic (no random numbers), even
density, about 40,000 points. The result is written as binary little-endian
float32 PLY with ``x y z`` only.

Usage::

    python samples/make_bunny_sample.py [DATA_DIR] [OUT]

``DATA_DIR`` defaults to ``../shared/data`` next to the project root (it holds
``bunny-scans/bun.conf``); ``OUT`` defaults to ``samples/bunny.ply``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from thicklayer.core.io import read_cloud  # noqa: E402

VOXEL_MM = 1.42


def voxel_subsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (increasing) of the point nearest each occupied voxel's centre.

    Parameters
    ----------
    points : (n, 3) float64, mm
    voxel : float, mm
        Edge of the cubic cells (aligned with the origin).

    Returns
    -------
    (m,) int64
    """
    ijk = np.floor(points / voxel).astype(np.int64)
    dist = np.linalg.norm(points - (ijk + 0.5) * voxel, axis=1)
    _, cell = np.unique(ijk, axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    order = np.lexsort((dist, cell))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    return np.sort(order[first])


def write_ply_xyz(path: Path, points: np.ndarray, comments: list[str]) -> None:
    """Write (n, 3) points as binary little-endian float32 PLY (x y z only)."""
    head = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
            f"element vertex {len(points)}", "property float x", "property float y", "property float z",
            "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode("ascii"))
        f.write(np.ascontiguousarray(points, dtype="<f4").tobytes())


def main(argv: list[str]) -> None:
    data = Path(argv[1]) if len(argv) > 1 else ROOT.parent / "shared" / "data"
    out = Path(argv[2]) if len(argv) > 2 else ROOT / "samples" / "bunny.ply"
    cloud = read_cloud(data / "bunny-scans" / "bun.conf", units="m", axis="z", recenter=False, outliers=False)
    keep = voxel_subsample(cloud.points, VOXEL_MM)
    pts = cloud.points[keep]
    write_ply_xyz(out, pts, [
        "Stanford bunny: the 10 range scans of bun.conf merged, in mm, original frame (up = +y)",
        f"voxel subsample {VOXEL_MM} mm (point nearest each voxel centre) of {len(cloud):,} points",
        "Source: Stanford 3D Scanning Repository, Stanford Computer Graphics Laboratory",
        "Research use and redistribution with credit; no commercial use (see samples/README.md)",
    ])
    print(f"{out}: {len(pts):,} of {len(cloud):,} points, {out.stat().st_size:,} bytes")


if __name__ == "__main__":
    main(sys.argv)
