"""``thicklayer info`` on unequal slabs: estimated counts for a few tolerances, or the plan at --tolerance."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest


def test_info_estimates_slab_counts_that_follow_the_sphere_sag(capsys, clouds):
    """On a sphere of radius R a chord between planes h apart, at a point whose normal is theta from the axis,
    sags h^2 / (8 R sin^2 theta): h(z) = sin(theta) sqrt(8 t R) and the count is the integral of dz / h,
    pi sqrt(R / 8 t), plus the thinnest slabs where that runs below them near the poles."""
    from test_cli import run

    rc, out, err = run(capsys, "info", clouds.sphere, "--json")
    assert rc == 0, err
    est = json.loads(out)["adaptive"]["estimated_slabs"]
    assert [e["tolerance_mm"] for e in est] == [0.25, 0.5, 1.0, 2.0]
    for e in est:
        exact = math.pi * math.sqrt(clouds.R / (8 * e["tolerance_mm"]))
        assert exact <= e["slabs"] <= exact + 6, (e, exact)
    counts = [e["slabs"] for e in est]
    assert counts == sorted(counts, reverse=True) and counts[0] > counts[-1]
    rc, out, err = run(capsys, "info", clouds.sphere)
    assert "--tolerance 0.5: about" in out


def test_info_with_tolerance_and_stock_prints_the_plan(capsys, clouds):
    from test_cli import run

    # (at 1 mm the 6 mm polar slab of this 40 mm sphere is estimated at p99 1.12 mm: refused, with
    # the thinner stock that would do; 1.5 mm is within what the stock can meet)
    rc, out, err = run(capsys, "info", clouds.sphere, "--tolerance", "1.5", "--stock", "6,9,12", "--json")
    assert rc == 0, err
    plan = json.loads(out)["adaptive"]
    th = np.diff(plan["planes_mm"])
    assert plan["tolerance_mm"] == 1.5 and set(np.round(th, 6)) <= {6.0, 9.0, 12.0}
    assert sum(plan["stock_count"].values()) == len(th) and th.sum() >= 2 * clouds.R - 1e-6
    assert all(s["estimate_mm"] <= 1.5 for s in plan["slabs"])
    rc, out, err = run(capsys, "info", clouds.sphere, "--tolerance", "1", "--stock", "6,9,12", "--json")
    assert rc != 0 and "even the thinnest, 6 mm" in err and "mm would meet it" in err, err


@pytest.mark.parametrize("argv, needle", [
    (["--tolerance", "0"], "--tolerance must be a positive number of mm"),
    (["--stock", "6,9"], "--stock needs --tolerance MM"),
    (["--tolerance", "1", "--stock", "6,x"], "--stock: 'x' is not a thickness in mm"),
])
def test_info_refuses_bad_tolerance_and_stock(capsys, clouds, argv, needle):
    from test_cli import one_error_line, run

    from thicklayer import cli

    rc, out, err = run(capsys, "info", clouds.sphere, *argv)
    assert rc == cli.EXIT_CODES["input"] and needle in one_error_line(err)


def test_plan_summary_does_not_claim_slabs_within_the_tolerance_that_are_not():
    """A slab already at the thinnest thickness whose figure stays beyond the tolerance (a base the sections
    miss in one partition of the floor but not the other) was summed up as 'each within p99 1 mm'."""
    from thicklayer.planning.adaptive import AdaptivePlan, SlabChoice

    slabs = [SlabChoice(0, 0.0, 3.0, 3.0, None, 11.4, 100, 0), SlabChoice(1, 3.0, 13.0, 10.0, None, 0.8, 300, 0),
             SlabChoice(2, 13.0, 16.0, 3.0, None, 2.1, 90, 0)]
    plan = AdaptivePlan(np.array([0.0, 3.0, 13.0, 16.0]), slabs, 1.0, 99.0, "slanted", None, 490, 0)
    first = plan.summary()[0]
    assert "each within" not in first and "except 2 slab(s) that even at 3 mm are not" in first
    assert "worst: slab 0, z 0 to 3 mm, p99 11.4 mm estimated" in first
    slabs[0].measured, slabs[2].measured = 0.9, 0.95  # measured within it after a build: the claim holds
    assert ", each within p99 1 mm of the cloud" in plan.summary()[0]
