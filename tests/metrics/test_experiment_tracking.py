"""Experiments with ``tracking`` and ``detection`` metrics: generated tracks checked against
:mod:`metrics.tracking` computed directly, and the KITTI 0012 PointRCNN detections per class."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from metrics.detection import DetectionFrame, evaluate_detections
from metrics.experiment import experiment_from_dict, run_experiment
from metrics.report import build_report
from metrics.results import find_results
from metrics.synthetic import random_box_scenario
from metrics.topics import detection_frames, read_recording_frames, recording_sequences
from metrics.tracking import combine_results, evaluate_sequence
from replay.convert.errors import ConversionError
from replay.convert.kitti import kitti_tracking_to_mcap

HEADLINE = ("MOTA", "MOTP", "IDF1", "HOTA", "DetA", "AssA", "IDSW", "FP", "FN")


def _det2d_array(store: Any, stamp_ns: int, ids: list[str], xywh: np.ndarray,
                 scores: list[float] | None = None) -> Any:
    t = store.types
    sec, nsec = divmod(stamp_ns, 10**9)
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="cam")
    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))
    dets = []
    for k, (ident, (x, y, w, h)) in enumerate(zip(ids, xywh, strict=True)):
        score = 0.9 if scores is None else scores[k]
        hyp = t["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id="person", score=score),
            pose=pose)
        centre = t["vision_msgs/msg/Pose2D"](
            position=t["vision_msgs/msg/Point2D"](x=float(x + w / 2), y=float(y + h / 2)),
            theta=0.0)
        bbox = t["vision_msgs/msg/BoundingBox2D"](center=centre, size_x=float(w),
                                                  size_y=float(h))
        dets.append(t["vision_msgs/msg/Detection2D"](header=header, results=[hyp], bbox=bbox,
                                                     id=ident))
    return t["vision_msgs/msg/Detection2DArray"](header=header, detections=dets)


def _tracks_recording(path: Path, seed: int, *, scored: bool = False) -> None:
    """Generated tracks (``random_box_scenario``); ``scored``: each prediction a score of its
    own (0.1 … 1.0 in steps of 0.01, so some tie)."""
    from replay.sources.writer import McapWriter

    sc = random_box_scenario(np.random.default_rng(seed), num_frames=20, num_tracks=4)
    rng = np.random.default_rng(seed + 1000)
    with McapWriter(path) as out:
        out.add_topic("/gt", "vision_msgs/msg/Detection2DArray")
        out.add_topic("/tracks", "vision_msgs/msg/Detection2DArray")
        for k, (gi, gb, pi, pb) in enumerate(
                zip(sc.gt_ids, sc.gt_xywh, sc.pred_ids, sc.pred_xywh, strict=True)):
            stamp = 10**9 + k * 10**8
            out.write("/gt", stamp, _det2d_array(out.typestore, stamp, [str(i) for i in gi], gb))
            scores = [float(v) for v in np.round(rng.uniform(0.1, 1.0, len(pi)), 2)]
            out.write("/tracks", stamp, _det2d_array(out.typestore, stamp, [str(i) for i in pi],
                                                     pb, scores if scored else None))


def _tracking_doc(recordings: list[Path]) -> dict[str, Any]:
    return {
        "experiment": {"name": "trk", "recordings": [str(p) for p in recordings],
                       "bootstrap": {"resamples": 20}},
        "pipeline": {"driver": "truth", "sync": {"policy": "exact"},
                     "streams": {"tracks": {"topic": "/tracks"}}},
        "ground_truth": {"truth": "/gt"},
        "metrics": {"mot": {"kind": "tracking", "pred": "boxes", "truth": "truth",
                            "similarity": "iou2d", "threshold": 0.5}},
        "outputs": {"boxes": "trk.boxes"},
        "strategies": {
            "tracker": {"label": "Tracker", "modules": [
                {"name": "trk", "type": "detections_2d", "inputs": {"detections": "tracks"}}]},
            "no_ids": {"label": "Ids dropped", "base": "tracker",
                       "set": {"trk.keep_ids": False}},
        },
    }


def test_tracking_metric_matches_the_metric_core_and_combines_the_trackeval_way(
        tmp_path: Path) -> None:
    recs = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    for seed, p in enumerate(recs):
        _tracks_recording(p, seed + 3)
    config = experiment_from_dict(_tracking_doc(recs), source="t.toml", base_dir=tmp_path)
    out = tmp_path / "out"
    run_experiment(config, out, rrd=False)
    results = {(r.recording, r.strategy): r for r in find_results(out)}
    direct = {p.stem: evaluate_sequence(recording_sequences(
        p, gt_topic="/gt", pred_topic="/tracks")["all"]) for p in recs}
    for rec, res in direct.items():
        expected = res.summary()
        saved = results[(rec, "tracker")].summary
        for key in HEADLINE:
            assert saved[f"mot/{key}"] == pytest.approx(float(expected[key]), abs=1e-12), key
    # without ids every prediction is a one-frame track: detection scores same, IDSW differ
    a_noid = results[("a", "no_ids")].summary
    assert a_noid["mot/FP"] == results[("a", "tracker")].summary["mot/FP"]
    assert a_noid["mot/IDF1"] < results[("a", "tracker")].summary["mot/IDF1"]

    rep = build_report([out], tmp_path / "report", resamples=20)
    combined = combine_results(list(direct.values())).summary()
    md = (tmp_path / "report" / "summary.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| Tracker |"))
    assert f"{100 * float(combined['HOTA']):.1f}" in row
    assert f"{100 * float(combined['MOTA']):.1f}" in row
    assert f"| {int(combined['IDSW'])}" in row or f"**{int(combined['IDSW'])}**" in row
    # a combination of ratios, not their mean (the two differ on these recordings)
    mean_mota = np.mean([float(r.summary()["MOTA"]) for r in direct.values()])
    assert float(combined["MOTA"]) != pytest.approx(mean_mota, abs=1e-6)
    assert "IDSW ↓" in rep.markdown_table and "HOTA (%) ↑" in rep.markdown_table
    first = {n: (tmp_path / "report" / n).read_bytes() for n in ("summary.md", "summary.tex")}
    build_report([out], tmp_path / "report2", resamples=20, figures=False)
    assert {n: (tmp_path / "report2" / n).read_bytes() for n in first} == first


def _kitti(shared_dir: Path, out: Path) -> Path:
    k = shared_dir / "kitti" / "tracking"
    dets = [k / "detections_pointrcnn" / f"pointrcnn_{c}_val_0012.txt"
            for c in ("Car", "Pedestrian", "Cyclist")]
    summary = kitti_tracking_to_mcap(labels_path=k / "training" / "label_02" / "0012.txt",
                                     detections_paths=dets, out_path=out)
    assert summary.frames == 78
    assert summary.detections == 385
    return out


def test_converter_refuses_to_write_next_to_the_dataset(shared_dir: Path) -> None:
    k = shared_dir / "kitti" / "tracking"
    with pytest.raises(ConversionError, match="outside the dataset"):
        kitti_tracking_to_mcap(
            labels_path=k / "training" / "label_02" / "0012.txt",
            detections_paths=[k / "detections_pointrcnn" / "pointrcnn_Car_val_0012.txt"],
            out_path=k / "training" / "x.mcap")


def test_kitti_pointrcnn_detection_experiment_per_class(shared_dir: Path,
                                                        tmp_path: Path) -> None:
    rec = _kitti(shared_dir, tmp_path / "kitti" / "0012.mcap")
    doc = {
        "experiment": {"name": "kitti", "recordings": [str(rec)],
                       "bootstrap": {"resamples": 50}},
        "pipeline": {"driver": "truth", "sync": {"policy": "exact"},
                     "streams": {"detections": {"topic": "/detections/lidar/boxes_2d"}}},
        "ground_truth": {"truth": "/ground_truth/detections"},
        "metrics": {"det": {"kind": "detection", "pred": "boxes", "truth": "truth",
                            "classes": ["Car", "Pedestrian", "Cyclist"]}},
        "outputs": {"boxes": "dets.boxes"},
        "strategies": {
            "all": {"label": "All detections", "modules": [
                {"name": "dets", "type": "detections_2d",
                 "inputs": {"detections": "detections"}}]},
            "score2": {"label": "Score >= 2", "base": "all", "set": {"dets.min_score": 2.0}},
        },
    }
    config = experiment_from_dict(doc, source="kitti.toml", base_dir=tmp_path)
    out = tmp_path / "out"
    run_experiment(config, out, rrd=False)
    saved = {r.strategy: r.summary for r in find_results(out)}
    gt, pred = read_recording_frames(rec, gt_topic="/ground_truth/detections",
                                     pred_topic="/detections/lidar/boxes_2d")
    frames = detection_frames(gt, pred)
    for name, min_score in (("all", -np.inf), ("score2", 2.0)):
        kept = [DetectionFrame(gt_classes=f.gt_classes,
                               pred_classes=tuple(c for c, k in zip(f.pred_classes, keep,
                                                                    strict=True) if k),
                               similarity=f.similarity[:, keep], gt_range_m=f.gt_range_m,
                               pred_range_m=f.pred_range_m[keep])
                for f, p in zip(frames, pred, strict=True)
                for keep in [p.scores >= min_score]]
        res = evaluate_detections(kept, classes=("Car", "Pedestrian", "Cyclist"))
        for cls, c in res.per_class.items():
            assert saved[name][f"det/{cls}/TP"] == c.tp, (name, cls)
            assert saved[name][f"det/{cls}/FP"] == c.fp, (name, cls)
            assert saved[name][f"det/{cls}/precision"] == pytest.approx(c.precision)
        assert saved[name]["det/miss_rate"] == pytest.approx(res.total.miss_rate)
    assert saved["score2"]["det/precision"] > saved["all"]["det/precision"]
    assert saved["score2"]["det/miss_rate"] > saved["all"]["det/miss_rate"]

    build_report([out], tmp_path / "r1", resamples=50, figures=False)
    build_report([out], tmp_path / "r2", resamples=50, figures=False)
    for name in ("classes-det.md", "classes-det.tex", "summary.md", "summary.tex", "long.csv"):
        assert (tmp_path / "r1" / name).read_bytes() == (tmp_path / "r2" / name).read_bytes()
    tex = (tmp_path / "r1" / "classes-det.tex").read_text()
    assert tex.isascii() and r"\toprule" in tex and r"\textbf{95.0}" in tex
    md = (tmp_path / "r1" / "classes-det.md").read_text()
    car = next(line for line in md.splitlines() if line.startswith("| Car |"))
    assert f"| {int(saved['all']['det/Car/TP'] or 0)} |" in car.replace("**", "")
