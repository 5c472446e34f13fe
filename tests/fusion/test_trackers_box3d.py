"""3D GIoU/IoU of the 3D tracker (``fusion.trackers.box3d``) on boxes whose intersection,
union and enclosing hull are written as arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.trackers.box3d import giou_3d, giou_pairs, iou_3d


def _box(x: float, y: float, *, l: float = 4.0, w: float = 2.0, h: float = 1.0,  # noqa: E741
         z: float = 0.0, yaw: float = 0.0) -> list[float]:
    return [x, y, z, l, w, h, yaw]


def test_offset_boxes() -> None:
    a, b = np.array([_box(0, 0)]), np.array([_box(1, 0.5)])
    inter = 3.0 * 1.5 * 1.0  # overlap 3 m × 1.5 m, heights equal
    union = 2 * 8.0 - inter
    hull = (5.0 * 2.5 - 2 * 0.5 * 1.0 * 0.5) * 1.0  # the two cut corners of the 5 × 2.5 box
    assert iou_3d(a, b)[0, 0] == pytest.approx(inter / union, abs=1e-12)
    assert giou_3d(a, b)[0, 0] == pytest.approx(inter / union - (hull - union) / hull, abs=1e-12)


def test_identical_touching_far_and_turned() -> None:
    a = np.array([_box(0, 0)])
    b = np.array([_box(0, 0), _box(4, 0), _box(10, 0), _box(0, 0, yaw=np.pi / 2, l=2, w=4),
                  _box(0, 0, z=0.5)])
    g = giou_3d(a, b)[0]
    assert g[0] == pytest.approx(1.0, abs=1e-12)
    assert g[1] == pytest.approx(0.0, abs=1e-12)  # side by side: the hull is the union
    assert g[2] == pytest.approx(16.0 / 28.0 - 1.0, abs=1e-12)  # hull 14 m × 2 m
    assert g[3] == pytest.approx(1.0, abs=1e-12)  # the same box turned by 90° with l, w swapped
    inter, union, hull = 4.0, 12.0, 8.0 * 1.5  # half the height overlaps
    assert g[4] == pytest.approx(inter / union - (hull - union) / hull, abs=1e-12)


def test_pairs_are_the_matrix_entries() -> None:
    rng = np.random.default_rng(3)
    a = np.c_[rng.uniform(-4, 4, (5, 2)), rng.uniform(0, 1, 5), rng.uniform(0.5, 4, (5, 3)),
              rng.uniform(-3, 3, 5)]
    b = a[::-1] + rng.normal(0, 0.3, a.shape)
    full = giou_3d(a, b)
    i, j = np.array([4, 0, 2, 2]), np.array([1, 3, 2, 0])
    assert np.array_equal(giou_pairs(a[i], b[j]), full[i, j])
    assert ((full >= -1) & (full <= 1)).all()
