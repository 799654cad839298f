"""outputs.dumps_json: the text of ``json.dumps(data, indent=..., allow_nan=False)``, byte for byte, and its errors.

The command line writes every JSON document through it (the contours of ``slice`` among them), so a
reader, a diff or a hash of an output file sees the same file as with the standard library's encoder.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from thicklayer import outputs


def random_value(rng: np.random.Generator, depth: int = 0):
    kind = rng.integers(0, 11 if depth < 4 else 5)
    if kind == 0:
        return float(rng.normal() * 10.0 ** rng.integers(-8, 9))
    if kind == 1:
        return int(rng.integers(-10**6, 10**6))
    if kind == 2:
        return [None, True, False][rng.integers(0, 3)]
    if kind == 3:
        return "".join(rng.choice(list('ab, [ ]{"}\\é\n\u2603'), rng.integers(0, 6)))
    if kind == 4:
        return []
    if kind in (5, 6):  # a list of numbers (knots), sometimes with ints, bools or None among them
        xs = [float(x) for x in rng.normal(size=rng.integers(1, 6))]
        if rng.random() < 0.3:
            xs[rng.integers(0, len(xs))] = [1, True, None, -0.0][rng.integers(0, 4)]
        return xs if rng.random() < 0.8 else tuple(xs)
    if kind == 7:  # a list of lists of numbers (control points), sometimes ragged, empty or deeper
        rows = [[float(x) for x in rng.normal(size=2)] for _ in range(rng.integers(1, 5))]
        if rng.random() < 0.3:
            rows[rng.integers(0, len(rows))] = random_value(rng, depth + 1)
        return rows
    if kind == 8:
        return [random_value(rng, depth + 1) for _ in range(rng.integers(0, 4))]
    return {str(rng.integers(0, 100)) + "k": random_value(rng, depth + 1) for _ in range(rng.integers(0, 4))}


@pytest.mark.parametrize("indent", [None, 0, 1, 2])
def test_same_text_as_json_dumps_on_random_documents(indent):
    rng = np.random.default_rng(indent or 5)
    for _ in range(400):
        doc = {"layers": [random_value(rng) for _ in range(3)], "x": random_value(rng)}
        assert outputs.dumps_json(doc, indent) == json.dumps(doc, indent=indent, allow_nan=False)


def test_same_text_on_the_shapes_of_a_contours_file():
    rng = np.random.default_rng(3)
    contour = {"degree": 3, "knots": rng.normal(size=20).tolist(), "control_points": rng.normal(size=(16, 2)).tolist(),
               "closed": True, "hole": False, "parent": None, "residual_max_mm": None, "votes": 12}
    doc = {"schema": "thicklayer.contours", "layers": [{"index": 0, "z": 0.5, "contours": [contour, contour]},
                                                       {"index": 1, "z": 1.5, "contours": []}],
           "params": {"band": np.float64(0.25), "grid": [[1, 2], [3, 4]], "empty": {}, "deep": [[[1.0]], [[2.0]]]}}
    assert outputs.dumps_json(doc) == json.dumps(doc, indent=1, allow_nan=False)


@pytest.mark.parametrize("bad", [[1.0, math.nan], {"a": [[0.0, math.inf]]}, [np.int64(3)], {1: 2.0}, [{2: 1}],
                                 [1.0, {3}]])
def test_the_same_errors_and_conversions_as_json_dumps(bad):
    try:
        want = json.dumps(bad, indent=1, allow_nan=False)
    except (ValueError, TypeError) as e:
        with pytest.raises(type(e), match=str(e)[:20]):
            outputs.dumps_json(bad)
    else:
        assert outputs.dumps_json(bad) == want
