"""Shared fixtures: small generated clouds on disk and the installed ``thicklayer`` command.

Keep this file small; fixtures that only one test file needs live in that file.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from thicklayer.core.analytic import Ellipsoid, Sphere

ROOT = Path(__file__).resolve().parents[1]

#: The generated sphere: radius (mm), point count, seed.
SPHERE_R, SPHERE_N, SPHERE_SEED = 40.0, 6000, 3


def _write_xyz(path: Path, pts: np.ndarray, scale: float = 1.0) -> Path:
    np.savetxt(path, pts * scale, fmt="%.7g", header="x y z", comments="# ")
    return path


@pytest.fixture(scope="session")
def clouds(tmp_path_factory) -> SimpleNamespace:
    """Generated clouds written as .xyz text (mm unless the name says otherwise).

    * ``sphere``: clean sphere, R = ``SPHERE_R`` mm at the origin, ``SPHERE_N``
      area-uniform points (fixed seed);
    * ``sphere_m``: the same points in metres;
    * ``noisy``: the same sphere with 0.1 mm Gaussian noise along the normal;
    * ``ellipsoid``: semi-axes 80, 60, 45 mm (x, y, z), 8000 points.
    """
    d = tmp_path_factory.mktemp("clouds")
    sphere = Sphere(SPHERE_R)
    pts = sphere.sample(SPHERE_N, seed=SPHERE_SEED)
    return SimpleNamespace(
        dir=d,
        R=SPHERE_R,
        n=SPHERE_N,
        sphere=_write_xyz(d / "sphere.xyz", pts),
        sphere_m=_write_xyz(d / "sphere_m.xyz", pts, 1e-3),
        noisy=_write_xyz(d / "noisy.xyz", sphere.sample(SPHERE_N, noise=0.1, seed=SPHERE_SEED)),
        ellipsoid=_write_xyz(d / "ellipsoid.xyz", Ellipsoid(80.0, 60.0, 45.0).sample(8000, seed=5)),
    )


@pytest.fixture(scope="session")
def thicklayer_cmd() -> list[str]:
    """The installed console script (``pip install -e .``), as an argv prefix."""
    script = Path(sys.executable).with_name("thicklayer")
    if script.exists():
        return [str(script)]
    found = shutil.which("thicklayer")
    if found:
        return [found]
    pytest.fail("the 'thicklayer' command is not installed: run pip install -e '.[test]'")


@pytest.fixture(scope="session")
def shelf_points() -> np.ndarray:
    """Two stacked open cylinders (r 30 mm for z 0-10, r 20 mm for z 10-20) and the flat shelf
    between them at z 10 (0.05 mm of noise): a face that a plane at z 10 runs through."""
    rng = np.random.default_rng(4)
    parts = []
    for r, z0 in ((30.0, 0.0), (20.0, 10.0)):
        th = rng.uniform(0, 2 * np.pi, 15_000)
        parts.append(np.column_stack([r * np.cos(th), r * np.sin(th), rng.uniform(z0, z0 + 10.0, 15_000)]))
    rho, phi = np.sqrt(rng.uniform(20.0 ** 2, 30.0 ** 2, 8_000)), rng.uniform(0, 2 * np.pi, 8_000)
    parts.append(np.column_stack([rho * np.cos(phi), rho * np.sin(phi), 10.0 + rng.normal(0, 0.05, 8_000)]))
    return np.vstack(parts)
