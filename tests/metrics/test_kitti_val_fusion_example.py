"""``examples/tracking/kitti_val_fusion.toml``: five sources × five 2D trackers, and its LiDAR score
threshold (PointRCNN logit ≥ 0, probability ≥ 0.5) on the real sequence 0012."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.kitti import read_kitti_labels
from metrics.results import find_results
from replay.convert.kitti import kitti_to_mcap

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tracking" / "kitti_val_fusion.toml"


def test_lidar_threshold_keeps_the_positive_boxes(tmp_path: Path, shared_dir: Path) -> None:
    kitti = shared_dir / "kitti" / "tracking"
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    kitti_to_mcap(root=kitti / "training", out_path=recordings / "0012.mcap", sequence="0012",
                  detections_paths=sorted((kitti / "detections_pointrcnn").glob("*_0012.txt")),
                  camera_paths=[(kitti / "detections" / "rrc" / c / "0012.txt", c)
                                for c in ("Car", "Pedestrian")])
    text = EXAMPLE.read_text().replace("@KITTI_RECORDINGS@", str(recordings)).replace(
        "@KITTI_LABELS@", str(kitti / "training" / "label_02"))
    config = experiment_from_dict(tomllib.loads(text), source=str(EXAMPLE), base_dir=tmp_path)
    names = {s.name for s in config.strategies}
    assert names == {f"{src}_{trk}" for src in ("cam", "lidar", "lidar50", "ds", "ds50")
                     for trk in ("sort", "bytetrack", "ocsort", "deepsort", "ukf_deepsort")}
    run_experiment(config, tmp_path / "out", rrd=False, strategies=["lidar_sort", "lidar50_sort"])
    scores = {}
    for r in find_results(tmp_path / "out"):
        scores[r.strategy] = read_kitti_labels(r.path / "tracks-mot.kitti.txt").score
    # SORT reports a track only in a frame its detection updated it, with that detection's score
    # (the logit through the logistic function): below 0.5 only without the threshold.
    assert scores["lidar50_sort"].size > 0 and np.all(scores["lidar50_sort"] >= 0.5)
    assert np.any(scores["lidar_sort"] < 0.5)
    assert scores["lidar_sort"].size > scores["lidar50_sort"].size
