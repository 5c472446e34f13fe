"""metrics.distance on hand-built scenes (expected values as arithmetic)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from metrics.distance import (
    distance_samples,
    distance_stats,
    frame_distance_sums,
    match_to_truth,
    pool_sums,
    truth_distances,
)
from metrics.errors import MetricsError


def test_truth_distances_nearest_point_and_centre() -> None:
    near, centre = truth_distances([[10.0, 0.0, 0.0], [0.0, 25.0, 0.0]],
                                   [[4.0, 2.0, 1.5], [1.0, 1.0, 2.0]],
                                   [0.0, math.pi / 2], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(near, [8.0, 24.5])
    np.testing.assert_allclose(centre, [10.0, 25.0])


def test_frame_sums_pool_and_stats() -> None:
    # frame 1: truths at 8 m (centre 10) and 24.5 m (centre 25); both estimated
    f1 = frame_distance_sums(estimated_m=[9.0, 23.5], truth_nearest_m=[8.0, 24.5],
                             truth_centre_m=[10.0, 25.0], pairs=[[0, 0], [1, 1]],
                             estimated_labels=["Car", "pedestrian"],
                             truth_labels=["Car", "Pedestrian"])
    # frame 2: one truth at 35 m without an estimate (nan), one estimate unmatched
    f2 = frame_distance_sums(estimated_m=[float("nan"), 3.0], truth_nearest_m=[35.0],
                             truth_centre_m=[36.0], pairs=[[0, 0]],
                             estimated_labels=["Car", "Car"], truth_labels=["Cyclist"])
    s = distance_stats(pool_sums([f1, f2]))
    assert s["distance/mae_m"] == pytest.approx((1.0 + 1.0) / 2)
    assert s["distance/rmse_m"] == pytest.approx(1.0)
    assert s["distance_centre/mae_m"] == pytest.approx((1.0 + 1.5) / 2)
    assert s["distance_centre/rmse_m"] == pytest.approx(math.sqrt((1.0 + 2.25) / 2))
    assert s["distance/coverage"] == pytest.approx(2 / 3)
    assert s["distance/mae_m@0-10m"] == pytest.approx(1.0)
    assert s["distance/coverage@20-30m"] == pytest.approx(1.0)
    assert s["distance/coverage@30-40m"] == 0.0 and math.isnan(s["distance/mae_m@30-40m"])
    assert math.isnan(s["distance/coverage@40-infm"])
    assert s["class/accuracy"] == pytest.approx(2 / 3)


def test_matching_samples_and_bad_pairs() -> None:
    pairs = match_to_truth([[0, 0, 10, 10], [50, 50, 60, 60], [100, 0, 110, 10]],
                           [[51, 50, 61, 60], [0, 0, 10, 10]], min_iou=0.5)
    assert pairs.tolist() == [[0, 1], [1, 0]]
    rows = distance_samples(estimated_m=[5.0, 7.0], truth_nearest_m=[6.0, 4.0, 9.0],
                            truth_centre_m=[7.0, 5.0, 10.0], pairs=[[0, 1], [1, 0]])
    np.testing.assert_allclose(rows[:, 3], [7.0, 5.0, np.nan])
    with pytest.raises(MetricsError, match="pairs index 2 estimates and 1 truths out of range"):
        frame_distance_sums(estimated_m=[1.0, 2.0], truth_nearest_m=[1.0], truth_centre_m=[1.0],
                            pairs=[[0, 3]])
    with pytest.raises(MetricsError, match="a box is paired twice"):
        frame_distance_sums(estimated_m=[1.0, 2.0], truth_nearest_m=[1.0, 2.0],
                            truth_centre_m=[1.0, 2.0], pairs=[[0, 0], [1, 0]])


def test_matching_gates_before_assigning() -> None:
    """A straddling box must not be paired by raw IoU and then dropped, taking its good pair
    with it (the assignment runs on the pairs above ``min_iou`` only)."""
    truth = [[0, 0, 10, 10], [10, 0, 20, 10]]  # X, Y side by side
    est = [[3, 0, 13, 10], [-4, 0, 6, 10]]  # A: 7 px on X, 3 on Y; B: 6 px on X
    # IoU(A, X) = 70 / 130 = 0.538, IoU(A, Y) = 30 / 170 = 0.176, IoU(B, X) = 60 / 140 = 0.429,
    # IoU(B, Y) = 0. On raw IoU the assignment A–Y + B–X (0.605) beats A–X + B–Y (0.538), and
    # both of its pairs are below 0.5: no match at all. Gated, A–X is the only candidate.
    assert match_to_truth(est, truth, min_iou=0.5).tolist() == [[0, 0]]
    assert match_to_truth(est, truth, min_iou=0.1).tolist() == [[0, 1], [1, 0]]
