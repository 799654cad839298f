"""The slab volume check when the mid-height section is not a section of the slab that is built.

A slanted slab is ruled between its planes' contours; its mid-height section is sliced only for the
prismatoid estimate ``h/6 (A0 + 4 Am + A1)`` the volume check compares against. On a plane through
a near-horizontal face the slicer's section is set by the scan's noise and can gain or lose a loop
(the scanned rocker arm's 3 mm slab by a flat face got a second hole there: the check refused a
sound slab at +43.8 %: its mid-height section's outline had lost a fifth of its area and held a second
hole). Here the sampler gives the mid-height section of a tube such a shrunk outline and stray hole.
"""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.core.types import Contour
from thicklayer.errors import LoftError
from thicklayer.kernel.plan import Planner
from thicklayer.kernel.slabs import build_slabs
from thicklayer.planning.params import BuildParams


def circle(r: float, cx: float = 0.0, cy: float = 0.0, hole: bool = False, parent=None, n: int = 64) -> Contour:
    t = np.arange(n) / n * 2 * np.pi * (-1 if hole else 1)
    p = 3 * r / (2 + np.cos(2 * np.pi / n)) * np.c_[np.cos(t), np.sin(t)] + [cx, cy]
    return Contour(3, np.arange(-3, n + 4, dtype=float), np.vstack([p, p[:3]]), True, hole, parent)


def tube(z: float) -> list[Contour]:
    """A tube of outer radius 20 mm at z 0 narrowing by 1 mm per mm, around a bore of 6 mm."""
    r = 20.0 - z
    return [circle(r), circle(6.0, hole=True, parent=0)]


def planned(stray: float | None, h: float = 3.0):
    """Planned slabs of the tube, three of ``h`` mm from z -h; ``stray``: the radius of a loop the
    section half-way through the middle slab gains (at y = 10.5 mm), its outline shrunk to 15 mm
    (None: sound sections)."""
    zs = np.array([-h, 0.0, h, 2 * h])

    def sampler(zv):
        out = []
        for z in np.asarray(zv, float):
            cs = tube(z)
            if stray is not None and 0 < z < h:  # only between the middle slab's planes
                cs = [circle(15.0), cs[1], circle(stray, 0.0, 10.5, hole=True, parent=0)]
            out.append(cs)
        return out

    planner = Planner(zs, sampler(zs), "slanted", "mid", BuildParams(), sampler, extent=(-h, 2 * h))
    return planner, planner.plan()


@pytest.mark.parametrize("stray", [3.0, 4.0])
def test_a_stray_loop_in_the_mid_section_does_not_refuse_a_sound_slab(stray):
    params = BuildParams()
    planner, plans = planned(stray)
    exact = np.pi * 3.0 / 3 * (20 ** 2 + 20 * 17 + 17 ** 2) - np.pi * 36 * 3.0  # frustum minus bore
    # the estimate from that section is short by more than the check allows a ruled slab (30 %)
    assert plans[1].prismatoid < exact / 1.35
    built = build_slabs(plans, params)  # refused on the old code: "a twisted or wrongly matched loft"
    assert abs(built[1].volume / exact - 1) < 0.01
    note = " ".join(built[1].plan.notes)
    assert "mid-height section (z = 1.5 mm) holds 1 outer contour(s) and 2 hole(s)" in note, note
    assert "frustum" in note


def test_a_twisted_or_wrong_slab_is_still_refused_with_a_sound_mid_section():
    # the same tube without the stray loop checks against the prismatoid as before (no alternative)
    _, plans = planned(None)
    assert plans[1].alternative is None
    built = build_slabs(plans, BuildParams())
    assert not any("frustum" in n for n in built[1].plan.notes)
    # and a slab whose volume agrees with neither estimate is refused
    _, plans = planned(4.0)
    plans[1].alternative = (plans[1].alternative[0] * 1.5, plans[1].alternative[1])
    with pytest.raises(LoftError, match="twisted or wrongly matched"):
        build_slabs(plans, BuildParams())
