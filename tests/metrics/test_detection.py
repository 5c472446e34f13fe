"""Detection-level scores per class and scene, and bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from metrics.bootstrap import bootstrap_detection, bootstrap_tracking
from metrics.detection import (
    DetectionFrame,
    DetectionResult,
    evaluate_detections,
    format_detection_table,
)
from metrics.errors import MetricsError
from metrics.synthetic import random_sequence
from metrics.tracking import combine_results, evaluate_sequence


def _frame(
    gt: list[str], pred: list[str], sim: list[list[float]], **kw: np.ndarray
) -> DetectionFrame:
    return DetectionFrame(
        gt_classes=tuple(gt),
        pred_classes=tuple(pred),
        similarity=np.asarray(sim, dtype=float) if gt else np.zeros((0, len(pred))),
        **kw,
    )


def test_per_class_counts_and_rates() -> None:
    frames = [
        # car matched; pedestrian missed (IoU 0.3 < 0.5); a false car.
        _frame(["car", "pedestrian"], ["car", "pedestrian", "car"], [[0.8, 0, 0], [0, 0.3, 0]]),
        # A class mix-up: with class-aware matching it is one FP and one FN.
        _frame(["car"], ["pedestrian"], [[0.9]]),
        _frame([], ["car"], []),
    ]
    res = evaluate_detections(frames)
    car, ped = res.per_class["car"], res.per_class["pedestrian"]
    assert (car.tp, car.fp, car.fn) == (1, 2, 1)
    assert (ped.tp, ped.fp, ped.fn) == (0, 2, 1)
    assert car.precision == pytest.approx(1 / 3)
    assert car.fp_rate == pytest.approx(2 / 3)
    assert car.miss_rate == pytest.approx(1 / 2)
    blind = evaluate_detections(frames, class_aware=False)
    assert blind.total.tp == 2  # the mix-up now matches
    table = format_detection_table({"scene-a": res, "scene-b": blind})
    assert "ALL" in table and "Prec%" in table
    combined = DetectionResult.combine([res, blind])
    assert combined.per_class["car"].tp == car.tp + blind.per_class["car"].tp


def test_range_error_of_matched_objects() -> None:
    frames = [
        _frame(
            ["car", "car"],
            ["car", "car"],
            [[0.9, 0], [0, 0.7]],
            gt_range_m=np.array([10.0, 20.0]),
            pred_range_m=np.array([10.5, np.nan]),
        ),
        _frame(["car"], ["car"], [[0.6]], gt_range_m=np.array([5.0]), pred_range_m=np.array([4.0])),
    ]
    c = evaluate_detections(frames).per_class["car"]
    assert c.range_n == 2
    assert c.range_mean_error_m == pytest.approx((0.5 - 1.0) / 2)
    assert c.range_mae_m == pytest.approx((0.5 + 1.0) / 2)
    assert c.range_rmse_m == pytest.approx(np.sqrt((0.25 + 1.0) / 2))


def test_ignored_objects_and_predictions() -> None:
    """An ignored object absorbs the detection on it (no FP) and is never a miss; an ignored
    prediction is no FP when unmatched, but still a TP when it matches a kept object."""
    frames = [
        # car 0 kept and found; car 1 ignored and found; car 2 ignored, missed; a small ghost
        _frame(["car", "car", "car"], ["car", "car", "car"],
               [[0.9, 0, 0], [0, 0.8, 0], [0, 0, 0]],
               gt_ignore=np.array([False, True, True]),
               pred_ignore=np.array([False, False, True])),
        # a kept car found by a prediction marked ignorable (small): still a TP
        _frame(["car"], ["car"], [[0.7]], pred_ignore=np.array([True])),
    ]
    car = evaluate_detections(frames).per_class["car"]
    assert (car.tp, car.fp, car.fn) == (2, 0, 0)
    plain = evaluate_detections([_frame(["car", "car", "car"], ["car", "car", "car"],
                                        [[0.9, 0, 0], [0, 0.8, 0], [0, 0, 0]])])
    assert (plain.per_class["car"].tp, plain.per_class["car"].fp,
            plain.per_class["car"].fn) == (2, 1, 1)
    with pytest.raises(MetricsError, match="gt_ignore has 1 values for 3 objects"):
        _frame(["car"] * 3, [], [[], [], []], gt_ignore=np.array([True]))


def test_detection_validation() -> None:
    with pytest.raises(MetricsError, match="shape"):
        _frame(["car"], ["car"], [[0.5, 0.5]])
    with pytest.raises(MetricsError, match="threshold"):
        evaluate_detections([], threshold=0.0)


def test_bootstrap_over_sequences_and_frames() -> None:
    rng = np.random.default_rng(0)
    seqs = {f"s{k}": random_sequence(rng, num_frames=30, num_tracks=6) for k in range(5)}
    point = combine_results({k: evaluate_sequence(s) for k, s in seqs.items()}).summary()
    ci = bootstrap_tracking(seqs, n_resamples=200, seed=1)
    assert set(ci) >= {"HOTA", "MOTA", "IDF1"}
    for name, c in ci.items():
        assert c.value == pytest.approx(float(point[name]))
        assert c.low <= c.high
        assert c.std >= 0
    assert ci["HOTA"].low < ci["HOTA"].value < ci["HOTA"].high
    again = bootstrap_tracking(seqs, n_resamples=200, seed=1)
    assert again["HOTA"] == ci["HOTA"]  # seeded: reproducible
    frames = bootstrap_tracking(
        seqs["s0"], unit="frame", n_resamples=30, seed=2, metrics=["MOTA", "HOTA"]
    )
    assert frames["MOTA"].std > 0
    assert "±" in str(frames["MOTA"])
    with pytest.raises(MetricsError, match="at least 2 sequences"):
        bootstrap_tracking(seqs["s0"], unit="sequence")


def test_bootstrap_detection() -> None:
    frames = [_frame(["car"], ["car"], [[0.9 if k % 3 else 0.1]]) for k in range(30)]
    res = evaluate_detections(frames)
    ci = bootstrap_detection(res.per_frame, n_resamples=300, seed=0)
    assert ci["precision"].value == pytest.approx(res.total.precision)
    assert ci["miss_rate"].value == pytest.approx(10 / 30)  # one frame in three misses
    assert 0.0 <= ci["precision"].low <= ci["precision"].value <= ci["precision"].high <= 1.0
