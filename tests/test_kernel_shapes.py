"""The kernel's catalogue of analytic shapes, and slabs built on them checked against the truth.

``AnalyticSlicer`` stands in for the core's Slicer: its contours are periodic
B-splines fitted to the *exact* sections of an analytic surface, so what the
tests measure is the slab building, not the slicing. Every mode is built on a
sphere, an upright torus (a hole in every slab) and a torus on its side
(contours that split and merge), and the part's surface is compared with
points sampled on the true surface.
"""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.build import build_part
from thicklayer.core.analytic import Sphere, Torus
from thicklayer.core.bspline import fit_closed_bspline
from thicklayer.core.types import Cloud, Layer
from thicklayer.planning.params import BuildParams


class AnalyticSlicer:
    """``slice_at`` with contours fitted to a surface's exact sections (a Slicer stand-in)."""

    def __init__(self, shape, n_points: int = 4000, spacing: float = 0.5):
        self.shape = shape
        self.spacing = spacing
        lo, hi = shape.z_range()
        pts = shape.sample(n_points, seed=0)
        # make the cloud reach the true extremes so the planes span the whole shape
        pts = np.vstack([pts, [[0.0, 0.0, lo], [0.0, 0.0, hi]]]) if isinstance(shape, Sphere) else pts
        self.cloud = Cloud(pts)

    def slice_at(self, z_values) -> list[Layer]:
        lo, hi = self.shape.z_range()
        out = []
        for i, z in enumerate(np.atleast_1d(np.asarray(z_values, float))):
            contours = []
            if lo + 1e-6 < z < hi - 1e-6:
                for pts, hole in self.shape.section_loops(float(z), n=None, spacing=self.spacing):
                    if len(pts) < 24:
                        continue
                    c = fit_closed_bspline(pts, n_poles=max(12, len(pts) // 3))
                    c.hole = hole
                    contours.append(c)
            out.append(Layer(i, float(z), contours))
        return out


#: name -> (surface, layer height mm, true genus)
SHAPES = {
    "sphere": (Sphere(40.0), 8.0, 0),
    "torus_upright": (Torus(30.0, 12.0, "z"), 3.0, 1),
    # 4.5 mm: no plane falls on the saddle heights +-(R - r), where the section is a figure of eight
    "torus_side": (Torus(30.0, 12.0, "x"), 4.5, 1),
}

#: sides -> bound (mm) on the deviation of the true surface's points from the part, end slabs aside
BOUNDS = {"vertical": 4.5, "slanted": 0.6, "curved": 0.06}


def _truth_volume(shape) -> float:
    if isinstance(shape, Sphere):
        return 4.0 / 3.0 * np.pi * shape.R ** 3
    return 2 * np.pi ** 2 * shape.R * shape.r ** 2


@pytest.fixture(scope="module")
def parts():
    built = {}
    for name, (shape, h, _) in SHAPES.items():
        slicer = AnalyticSlicer(shape)
        for sides in ("vertical", "slanted", "curved"):
            built[name, sides] = build_part(slicer, layer_height=h, sides=sides,
                                            params=BuildParams())
    return built


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("sides", ["vertical", "slanted", "curved"])
def test_part_is_closed_valid_with_the_right_genus(parts, name, sides):
    part = parts[name, sides]
    shape, h, genus = SHAPES[name]
    assert part.genus == genus
    assert part.mesh().is_watertight
    for slab in part.slabs:
        assert slab.solids, slab.name
        for s in slab.solids:
            assert s.isValid()
    assert part.volume == pytest.approx(sum(s.volume for s in part.slabs))
    assert part.manifold.volume() == pytest.approx(part.volume, rel=2e-3)


@pytest.mark.parametrize("name", list(SHAPES))
@pytest.mark.parametrize("sides", ["vertical", "slanted", "curved"])
def test_deviation_from_the_true_surface(parts, name, sides):
    part = parts[name, sides]
    shape = SHAPES[name][0]
    pts = shape.sample(6000, seed=11)
    rep = part.deviation(pts)
    assert rep.overall["count"] == len(pts)
    inner = [s["index"] for s in rep.per_slab[1:-1]]
    figures = rep.subset(inner)
    bound = BOUNDS[sides]
    if name == "torus_side" and sides != "vertical":
        # the slabs where the two bars merge into one: pieces below and above the split height
        split = [s.index for s in part.slabs if "split" in s.kinds]
        figures = rep.subset([i for i in inner if i not in split])
        assert rep.subset(split)["max"] < 0.35 * SHAPES[name][1] + bound
    assert figures["max"] < bound, figures
    truth = _truth_volume(shape)
    rel = {"vertical": 0.03, "slanted": 0.02, "curved": 0.003}[sides]
    assert part.volume == pytest.approx(truth, rel=rel)


def test_holes_run_through_every_slab_of_the_upright_torus(parts):
    part = parts["torus_upright", "slanted"]
    for slab in part.slabs:
        # every slab of the upright torus is a ring: its solid has an inner side
        assert len(slab.solids) == 1
        faces = slab.solids[0].Faces()
        assert len(faces) >= 4, slab.name  # outer side, inner side, two caps


def test_torus_on_its_side_splits_and_merges_without_losing_pieces(parts):
    part = parts["torus_side", "slanted"]
    kinds = [s.kinds for s in part.slabs]
    assert sum("split" in k for k in kinds) == 2  # one split, one merge
    # between them every slab holds the two bars
    middle = [len(s.solids) for s in part.slabs if s.kinds == ["loft", "loft"]]
    assert middle and all(n == 2 for n in middle)
    assert len(part.manifold.decompose()) == 1


def _slopes(part, z: float, width: float = 3.0):
    """dr/dz of the part's side just below and just above height ``z`` (quadratic fits to mesh vertices)."""
    from thicklayer.kernel.union import manifold_arrays

    v, _ = manifold_arrays(part.manifold)
    r = np.hypot(v[:, 0], v[:, 1])
    out = []
    for lo, hi in ((z - width, z), (z, z + width)):
        m = (v[:, 2] >= lo) & (v[:, 2] <= hi)
        deg = min(2, len(np.unique(v[m, 2])) - 1)
        c = np.polyfit(v[m, 2] - z, r[m], deg)
        out.append(c[-2])
    return out


def test_curved_sides_are_tangent_continuous_across_planes(parts):
    curved, slanted = parts["sphere", "curved"], parts["sphere", "slanted"]
    for slab in curved.slabs[2:-2]:
        below, above = _slopes(curved, slab.z0)
        assert below == pytest.approx(above, abs=0.01 + 0.01 * abs(below)), slab.name
    # a ruled side kinks at the planes (the check above would see it)
    kinks = [abs(np.subtract(*_slopes(slanted, s.z0, s.z1 - s.z0))) for s in slanted.slabs[2:-2]]
    assert max(kinks) > 0.05


def test_ends_are_capped_flat_near_the_poles(parts):
    part = parts["sphere", "slanted"]
    first, last = part.slabs[0], part.slabs[-1]
    assert first.kinds == ["cap"] and last.kinds == ["cap"]
    # the cap sits inside the end slab, close to the pole
    bb = first.solids[0].BoundingBox()
    assert first.z0 - 1e-9 <= bb.zmin < first.z0 + 0.5 * (first.z1 - first.z0)


def test_split_pieces_can_be_fused_into_one_exact_solid():
    shape, h, _ = SHAPES["torus_side"]
    part = build_part(AnalyticSlicer(shape), layer_height=h, sides="slanted",
                      params=BuildParams(fuse_splits=True))
    split = [s for s in part.slabs if "split" in s.kinds]
    assert split and all(len(s.solids) == 1 and s.solids[0].isValid() for s in split)
    assert part.genus == 1
