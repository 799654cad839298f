"""Union of stacked slab meshes (kernel.union): closedness check, glue on shared planes, checks."""

from __future__ import annotations

import numpy as np
import pytest
from manifold3d import Error, Manifold

from thicklayer.errors import LoftError
from thicklayer.kernel.union import _glue, check_closed, manifold_arrays, mesh_volume, union


def box(x0, y0, z0, x1, y1, z1, n=4):
    """Closed outward box mesh whose top and bottom caps are the same (n x n grid) triangles in
    (x, y), so that two boxes stacked on one plane share their cap triangles exactly."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cap = np.column_stack([gx.ravel(), gy.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    up = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])  # counter-clockwise from +z
    nb = len(cap)
    v = np.vstack([np.column_stack([cap, np.full(nb, z0)]), np.column_stack([cap, np.full(nb, z1)])])
    f = [up[:, ::-1], up + nb]
    # the walls: the cap grid's boundary, counter-clockwise seen from +z
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    r1 = np.roll(ring, -1)
    f += [np.column_stack([ring, r1, r1 + nb]), np.column_stack([ring, r1 + nb, ring + nb])]
    return v, np.vstack(f).astype(np.int64)


def test_box_is_closed_with_its_volume():
    v, f = box(0, 0, 0, 3, 2, 5)
    check_closed(f, "box")
    assert mesh_volume(v, f) == pytest.approx(30.0, rel=1e-12)
    assert union([(v, f)], ["box"], 1e-9).genus() == 0


@pytest.mark.parametrize("damage", ["flip", "drop", "twice"])
def test_check_closed_refuses_open_or_misoriented_meshes(damage):
    _, f = box(0, 0, 0, 1, 1, 1)
    if damage == "flip":
        f = f.copy()
        f[3] = f[3, ::-1]
    elif damage == "drop":
        f = f[1:]
    else:
        f = np.vstack([f, f[:1]])
    with pytest.raises(LoftError, match="not a closed oriented surface"):
        check_closed(f, "layer_007")


def _reference_glue(meshes):
    """The glue as first written (np.unique over rows), to compare the fast one against."""
    v = np.vstack([m[0] for m in meshes])
    offs = np.cumsum([0] + [len(m[0]) for m in meshes])
    f = np.vstack([m[1] + o for m, o in zip(meshes, offs[:-1])])
    v, inv = np.unique(v, axis=0, return_inverse=True)
    f = inv.ravel()[f]
    _, idx, cnt = np.unique(np.sort(f, axis=1), axis=0, return_inverse=True, return_counts=True)
    return v, f[cnt[idx.ravel()] == 1]


def _triangle_set(v, f):
    """Oriented triangles as a sorted array of their corner coordinates, each rotated to start at
    its lexicographically smallest corner (independent of vertex and triangle order)."""
    t = v[f]
    rots = np.stack([np.roll(t, -s, axis=1).reshape(len(t), 9) for s in range(3)], axis=1)
    first = np.array([min(range(3), key=lambda s, r=r: tuple(r[s])) for r in rots])
    best = rots[np.arange(len(t)), first]
    return best[np.lexsort(best.T[::-1])]


@pytest.mark.parametrize("packed", [True, False])
def test_glue_equals_the_reference_and_keeps_the_first_order(packed, monkeypatch):
    if not packed:
        monkeypatch.setattr("thicklayer.kernel.union.PACKED_INDEX_LIMIT", 0)
    h = 2.0
    meshes = [box(0, 0, k * h, 4, 3, (k + 1) * h, n=3) for k in range(4)]
    v, f = _glue(meshes)
    rv, rf = _reference_glue(meshes)
    assert len(v) == len(rv) and len(f) == len(rf)
    assert np.array_equal(_triangle_set(v, f), _triangle_set(rv, rf))
    # the first mesh's vertices come first, in their own order
    assert np.array_equal(v[: len(meshes[0][0])], meshes[0][0])
    # 4 boxes of 3 x 3 cap cells: the 3 inner planes lose 2 x 18 triangles each
    assert len(f) == sum(len(m[1]) for m in meshes) - 3 * 36
    check_closed(f, "glued")


def test_stacked_boxes_glue_into_one_watertight_body():
    h = 2.5
    meshes = [box(0, 0, k * h, 4, 3, (k + 1) * h) for k in range(5)]
    planes = [(k * h, (k + 1) * h) for k in range(5)]
    body = union(meshes, [f"layer_{k:03d}" for k in range(5)], 1e-9, planes)
    assert body.status() == Error.NoError
    assert body.genus() == 0
    assert body.volume() == pytest.approx(4 * 3 * 12.5, rel=1e-12)
    v, f = manifold_arrays(body)
    check_closed(f, "body")
    assert not (np.isclose(v[:, 2], h) & (np.abs(v[:, 0] - 2) < 1.9) & (np.abs(v[:, 1] - 1.5) < 1.4)).any()


def test_stacked_rings_make_genus_one():
    """Square rings (a box less a box) stacked three high: the boolean path (their caps are not
    the same triangles), one body of genus 1 whose volume is the rings' sum."""
    ring = Manifold.cube((10, 10, 2)) - Manifold.cube((4, 4, 2)).translate((3, 3, 0))
    meshes = [manifold_arrays(ring.translate((0, 0, 2.0 * k))) for k in range(3)]
    body = union(meshes, ["a", "b", "c"], 1e-9, [(2.0 * k, 2.0 * k + 2) for k in range(3)])
    assert body.genus() == 1
    assert body.volume() == pytest.approx(3 * 2 * (100 - 16), rel=1e-9)
    assert len(body.decompose()) == 1


def test_overlapping_slabs_fail_the_volume_check():
    meshes = [box(0, 0, 0, 2, 2, 2), box(0, 0, 1, 2, 2, 3)]
    with pytest.raises(LoftError, match="slabs overlap or a face went missing"):
        union(meshes, ["a", "b"], 1e-6, [(0, 2), (1, 3)])
