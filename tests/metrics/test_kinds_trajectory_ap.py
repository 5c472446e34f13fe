"""The ``trajectory`` and ``ap`` metric kinds: the experiment's numbers are those of
metrics.trajectory (evo's) and metrics.ap (pycocotools') on the same frames."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from metrics.ap import average_precision, coco_map
from metrics.experiment import ExperimentError, experiment_from_dict, run_experiment
from metrics.experiment.kinds.ap import ap_frames_of
from metrics.report import build_report, summarise
from metrics.results import find_results
from metrics.topics import read_recording_frames
from metrics.trajectory import TrajectorySettings, evaluate_trajectory
from metrics.trajectory_io import trajectory_from_recording
from replay.sources import open_recording
from tests.metrics.test_experiment_tracking import _tracks_recording


def _trajectory_doc(rec: Path, **settings: Any) -> dict[str, Any]:
    return {
        "experiment": {"name": "odom", "recordings": [str(rec)],
                       "bootstrap": {"resamples": 100}},
        "pipeline": {"driver": "scan", "sync": {"policy": "nearest", "max_diff_ms": 100},
                     "streams": {"scan": {"topic": "/scan"}, "odom": {"topic": "/odom"}}},
        "ground_truth": {"gt_pose": "/ground_truth/pose"},
        "metrics": {"ape": {"kind": "trajectory", "pred": "pose", "truth": "gt_pose",
                            "align": "se3", **settings}},
        "strategies": {
            "odom": {"label": "Wheel odometry", "outputs": {"pose": "odom"}},
            "odom_sim3": {"label": "Odometry, Sim(3)", "outputs": {"pose": "odom"}},
        },
        "report": {"baseline": "odom"},
    }


def test_trajectory_kind_equals_evaluate_trajectory(shipped_dir: Path, tmp_path: Path) -> None:
    rec = shipped_dir / "indoor_test.mcap"
    doc = _trajectory_doc(rec)
    doc["metrics"]["rpe"] = {"kind": "trajectory", "pred": "pose", "truth": "gt_pose",
                             "metric": "rpe", "delta": 0.2, "delta_unit": "metres"}
    run_experiment(experiment_from_dict(doc, source="o.toml", base_dir=tmp_path),
                   tmp_path / "out", rrd=False)
    result = next(r for r in find_results(tmp_path / "out") if r.strategy == "odom")
    # the estimate within the replayed frames (every frame here), as the kind cuts it
    with open_recording(rec) as r:
        ref = trajectory_from_recording(r, "/ground_truth/pose")
        est = trajectory_from_recording(r, "/odom")
        scans = [m.stamp_ns for m in r.messages(["/scan"])]
    assert est.stamps_s is not None
    keep = [i for i, t in enumerate(est.stamps_s)
            if scans[0] / 1e9 - 0.01 <= t <= scans[-1] / 1e9 + 0.01]
    for metric, settings in (("ape", TrajectorySettings(align="se3")),
                             ("rpe", TrajectorySettings(metric="rpe", delta=0.2,
                                                        delta_unit="metres"))):
        expected = evaluate_trajectory(ref, est.subset(keep), settings).error.stats
        for stat in ("rmse", "mean", "median", "std", "min", "max"):
            assert result.summary[f"{metric}/{stat}"] == pytest.approx(
                getattr(expected, stat), abs=1e-12), (metric, stat)
        assert result.summary[f"{metric}/n"] == expected.n
    # the report: per-pose errors resampled in blocks, N in poses, paired by stamp
    summary = summarise(find_results(tmp_path / "out"), resamples=100, baseline="odom")
    cell = summary.cells[("odom", "ape/rmse")]
    assert cell.value == pytest.approx(result.summary["ape/rmse"], abs=1e-12)
    assert cell.counts == {"poses": int(result.summary["ape/n"]), "recordings": 1}
    assert "blocks of" in cell.method
    same = summary.paired[("odom_sim3", "ape/rmse")]
    assert same.difference == 0.0 and same.p_value == 1.0  # the same estimate: no difference
    md = build_report([tmp_path / "out"], tmp_path / "report", resamples=50,
                      figures=False).markdown_table
    assert "APE RMSE (m)" in md and "root mean square of the APE (trans_part)" in md


def test_trajectory_table_errors_name_the_key(shipped_dir: Path, tmp_path: Path) -> None:
    doc = _trajectory_doc(shipped_dir / "indoor_test.mcap", align="affine")
    with pytest.raises(ExperimentError, match=r"metrics\.ape: unknown alignment 'affine'"):
        experiment_from_dict(doc, source="o.toml", base_dir=tmp_path)
    doc = _trajectory_doc(shipped_dir / "indoor_test.mcap")
    doc["metrics"]["ape"]["truth"] = "gt"
    with pytest.raises(ExperimentError, match=r"metrics\.ape\.truth: 'gt' is not a stream"):
        experiment_from_dict(doc, source="o.toml", base_dir=tmp_path)


def test_ap_kind_equals_metrics_ap(tmp_path: Path) -> None:
    rec = tmp_path / "scored.mcap"
    _tracks_recording(rec, 5, scored=True)
    doc = {
        "experiment": {"name": "ap", "recordings": [str(rec)], "bootstrap": {"resamples": 30}},
        "pipeline": {"driver": "truth", "sync": {"policy": "exact"},
                     "streams": {"dets": {"topic": "/tracks"}}},
        "ground_truth": {"truth": "/gt"},
        "metrics": {"voc": {"kind": "ap", "pred": "boxes", "truth": "truth"},
                    "coco": {"kind": "ap", "pred": "boxes", "truth": "truth", "style": "coco"}},
        "outputs": {"boxes": "dets"},
        "strategies": {"raw": {"label": "Detections"}},
    }
    run_experiment(experiment_from_dict(doc, source="a.toml", base_dir=tmp_path),
                   tmp_path / "out", rrd=False)
    saved = find_results(tmp_path / "out")[0].summary
    gt, pred = read_recording_frames(rec, gt_topic="/gt", pred_topic="/tracks")
    frames = ap_frames_of(gt, pred, "iou2d")
    assert saved["voc/mAP"] == pytest.approx(average_precision(frames).map, abs=1e-12)
    coco = coco_map(frames)
    assert saved["coco/mAP"] == pytest.approx(coco.map, abs=1e-12)
    assert saved["coco/AP50"] == pytest.approx(coco.ap50, abs=1e-12)
    assert saved["coco/person/AP"] == pytest.approx(coco.per_class["person"], abs=1e-12)
    assert 0.0 < saved["voc/mAP"] < 1.0
    # the report recomputes AP from the saved frames: the same point value, frames resampled
    summary = summarise(find_results(tmp_path / "out"), resamples=30)
    cell = summary.cells[("raw", "voc/mAP")]
    assert cell.value == pytest.approx(100 * saved["voc/mAP"], abs=1e-9)
    assert cell.counts["objects"] == sum(len(f.gt_classes) for f in frames)
    assert cell.counts["detections"] == sum(len(f.pred_classes) for f in frames)
    assert summary.cells[("raw", "coco/AP75")].value == pytest.approx(100 * coco.ap75, abs=1e-9)
