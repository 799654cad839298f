"""Same results before and after a performance change: slice a few random clouds, compare two dumps.

Clouds: two noisy ellipsoids, a torus lying on its side, a clean sphere, a capped cylinder (flat
ends), a turned box (corners, flat faces), and a noisy 54k-point ellipsoid with 100 planes. Every
contour's knots and control points must agree to 1e-9 mm, and every layer's contour count, notes,
closed / hole / parent flags and vote counts exactly::

    python bench/identity.py dump before.json      # on the old code (e.g. PYTHONPATH=an export of it)
    python bench/identity.py dump after.json
    python bench/identity.py compare before.json after.json    # exit 1 on any difference
"""
import json
import sys

import numpy as np

from thicklayer.core.analytic import Cylinder, Ellipsoid, Sphere, Torus
from thicklayer.core.slicer import slice_cloud


def clouds():
    rng = np.random.default_rng(7)
    out = []
    for i in range(2):
        a, b, c = rng.uniform(20, 60, 3)
        out.append((f"ell{i}", Ellipsoid(a, b, c).sample(12000, noise=0.1, seed=i), 30))
    out.append(("torus", Torus(rng.uniform(30, 50), rng.uniform(8, 15), axis="x").sample(15000, noise=0.05, seed=3), 30))
    out.append(("sphere-clean", Sphere(25.0).sample(8000, seed=4), 20))
    out.append(("cyl-capped", Cylinder(20.0, 30.0, capped=True).sample(12000, noise=0.02, seed=5), 25))
    # a rotated box (corners, flat faces): points uniform on its six faces
    g = np.random.default_rng(6)
    size = np.array([40.0, 25.0, 30.0])
    face = g.integers(0, 6, 15000)
    p = g.uniform(-0.5, 0.5, (15000, 3)) * size
    ax = face % 3
    p[np.arange(15000), ax] = np.where(face < 3, -0.5, 0.5) * size[ax]
    th = 0.4
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1.0]])
    out.append(("box", p @ rot.T + g.normal(0, 0.01, p.shape), 20))
    # 54k points, 0.1 mm noise, 100 planes
    out.append(("ell54k", Ellipsoid(80.0, 60.0, 45.0).sample(54000, noise=0.1, seed=1), 100))
    return out


def dump(path):
    doc = {}
    for name, pts, n in clouds():
        r = slice_cloud(pts, layers=n)
        doc[name] = r.to_dict()["layers"]
        print(name, sum(len(L.contours) for L in r.layers), "contours", flush=True)
    json.dump(doc, open(path, "w"))


def differences(name: str, La: dict, Lb: dict) -> list[str]:
    """What differs between two dumps of one layer (empty: the same to 1e-9 mm)."""
    where = f"{name} z {La['z']:.3f}"
    if len(La["contours"]) != len(Lb["contours"]) or La.get("notes") != Lb.get("notes"):
        return [f"{where}: {len(La['contours'])} / {len(Lb['contours'])} contours, or other notes"]
    out = []
    for ca, cb in zip(La["contours"], Lb["contours"]):
        out += [f"{where}: {k} {ca[k]} / {cb[k]}" for k in ("closed", "hole", "parent", "degree", "votes")
                if ca[k] != cb[k]]
        for k in ("knots", "control_points"):
            x, y = np.asarray(ca[k]), np.asarray(cb[k])
            if x.shape != y.shape:
                out.append(f"{where}: {k} of shapes {x.shape} / {y.shape}")
            elif x.size and float(np.abs(x - y).max()) > 1e-9:
                out.append(f"{where}: {k} differ by {float(np.abs(x - y).max()):.3g}")
        out += [f"{where}: {k} {ca[k]} / {cb[k]}" for k in ("area_mm2", "residual_median_mm", "residual_max_mm")
                if (ca[k] is None) != (cb[k] is None) or (ca[k] is not None and abs(ca[k] - cb[k]) > 1e-9)]
    return out


def compare(a, b) -> int:
    A, B = json.load(open(a)), json.load(open(b))
    found = [d for name in A for La, Lb in zip(A[name], B[name], strict=True) for d in differences(name, La, Lb)]
    print("\n".join(found + [f"differences: {len(found)}"]))
    return len(found)


if __name__ == "__main__":
    if sys.argv[1] == "dump":
        dump(sys.argv[2])
    else:
        sys.exit(1 if compare(sys.argv[2], sys.argv[3]) else 0)
