"""Similarity matrices: TrackEval's 2D IoU, oriented BEV / 3D IoU, centre distance."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

from metrics.errors import MetricsError
from metrics.similarity import center_similarity, iou_2d, iou_3d, iou_bev

with contextlib.redirect_stdout(io.StringIO()):
    trackeval = pytest.importorskip("trackeval")


@pytest.mark.parametrize("box_format", ["xywh", "xyxy"])
def test_iou_2d_equals_trackeval(box_format: str) -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 50, (12, 4))
    b = rng.uniform(0, 50, (9, 4))
    a[3, 2] = 0.0  # a degenerate box
    if box_format == "xyxy":
        a[:, 2:] = a[:, :2] + a[:, 2:]
        b[:, 2:] = b[:, :2] + b[:, 2:]
    expected = trackeval.datasets._base_dataset._BaseDataset._calculate_box_ious(
        a.copy(), b.copy(), box_format="xywh" if box_format == "xywh" else "x0y0x1y1"
    )
    np.testing.assert_array_equal(iou_2d(a, b, box_format=box_format), expected)  # type: ignore[arg-type]


def test_iou_2d_hand_values() -> None:
    # Two 10 x 10 boxes overlapping by 5 x 10: IoU = 50 / (100 + 100 - 50).
    assert iou_2d([[0, 0, 10, 10]], [[5, 0, 15, 10]])[0, 0] == pytest.approx(50 / 150)
    assert iou_2d(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)
    with pytest.raises(MetricsError, match="shape"):
        iou_2d([[0, 0, 1]], [[0, 0, 1, 1]])


def test_bev_without_yaw_equals_axis_aligned_iou() -> None:
    rng = np.random.default_rng(4)
    n, m = 7, 6
    a = np.column_stack([rng.uniform(0, 8, (n, 3)), rng.uniform(1, 4, (n, 3)), np.zeros(n)])
    b = np.column_stack([rng.uniform(0, 8, (m, 3)), rng.uniform(1, 4, (m, 3)), np.zeros(m)])

    def xyxy(x: np.ndarray) -> np.ndarray:
        return np.column_stack(
            [
                x[:, 0] - x[:, 3] / 2,
                x[:, 1] - x[:, 4] / 2,
                x[:, 0] + x[:, 3] / 2,
                x[:, 1] + x[:, 4] / 2,
            ]
        )

    np.testing.assert_allclose(iou_bev(a, b), iou_2d(xyxy(a), xyxy(b)), atol=1e-12)


def test_rotated_boxes() -> None:
    square = [0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]
    turned = [0.0, 0.0, 0.0, 2.0, 2.0, 1.0, np.pi / 4]
    # A square and the same square turned 45°: the overlap is a regular octagon of side
    # 2 (sqrt 2 - 1), area 2 (1 + sqrt 2) s^2 = 8 (sqrt 2 - 1).
    octagon = 8 * (np.sqrt(2) - 1)
    assert iou_bev([square], [turned])[0, 0] == pytest.approx(octagon / (8 - octagon), abs=1e-12)
    # A 4 x 2 box turned 90° about its centre overlaps itself in a 2 x 2 square.
    long = [0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.0]
    long_turned = [0.0, 0.0, 0.0, 4.0, 2.0, 1.0, np.pi / 2]
    assert iou_bev([long], [long_turned])[0, 0] == pytest.approx(4 / 12, abs=1e-12)
    # 3D: half the height overlaps: 4 x 0.5 over 8 + 8 - 2.
    raised = [0.0, 0.0, 0.5, 4.0, 2.0, 1.0, 0.0]
    assert iou_3d([long], [raised])[0, 0] == pytest.approx(4 / 12, abs=1e-12)
    assert iou_3d([long], [[20.0, 0, 0, 4, 2, 1, 0]])[0, 0] == 0.0


def test_center_similarity() -> None:
    sim = center_similarity(
        [[0.0, 0.0, 0.0]], [[2.0, 0.0, 0.0], [1.0, 0.0, 0.0], [9.0, 0, 0]], match_distance_m=2.0
    )
    np.testing.assert_allclose(sim, [[0.5, 0.75, 0.0]])
    with pytest.raises(MetricsError):
        center_similarity([[0.0, 0.0]], [[0.0, 0.0]], match_distance_m=0.0)
