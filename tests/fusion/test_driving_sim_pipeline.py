"""The driving modules run unchanged on a simulated drive: projection of the cloud, box
matching of the LiDAR detections (against their own image boxes and against the camera's
detections) and D–S fusion, through the Runner."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from replay.config import pipeline_from_dict
from replay.products import Boxes2D, BoxMatches, ImagePoints
from replay.runner import Runner
from replay.simulate.driving import simulate_driving


def test_fusion_modules_on_a_simulated_drive(tmp_path: Path) -> None:
    from fusion.box_match import iou_matrix
    from fusion.detections import boxes2d_of

    rec = simulate_driving(scene="day", seed=4, duration_s=2.0, out=tmp_path / "d.mcap").path
    info = {"camera_info": "info"}
    doc = {
        "pipeline": {"name": "sim", "recordings": [str(rec)], "driver": "lidar"},
        "sync": {"policy": "exact"},
        "streams": {"lidar": {"topic": "/detections/lidar"},
                    "lidar_2d": {"topic": "/detections/lidar/boxes_2d"},
                    "camera": {"topic": "/detections/camera"},
                    "points": {"topic": "/lidar/points"},
                    "info": {"topic": "/camera/camera_info"}},
        "tf": {"topics": ["/tf_static", "/tf"]},
        "modules": [
            {"name": "project", "type": "project_points",
             "inputs": {"points": "points", **info}},
            {"name": "own", "type": "box_match",
             "inputs": {"camera": "lidar_2d", "objects": "lidar", **info}},
            {"name": "match", "type": "box_match",
             "inputs": {"camera": "camera", "objects": "lidar", **info}},
            {"name": "ds", "type": "ds_fusion", "inputs": {"matches": "match.matches"}},
        ],
    }
    with Runner(pipeline_from_dict(doc, source="sim")) as runner:
        results = list(runner.frames())
    assert len(results) == 20  # the LiDAR's 10 Hz
    fused_pairs = 0
    for r in results:
        points = r.products["project.points"]
        assert isinstance(points, ImagePoints) and points.uv_px.shape[0] > 1000
        own = r.products["own.matches"]
        assert isinstance(own, BoxMatches)
        mine = boxes2d_of(r.frame.messages["lidar_2d"])
        assert mine is not None
        # the module's projection of the 3D detections equals the recorded image boxes
        assert own.pairs.shape[0] == mine.xyxy.shape[0]
        iou = iou_matrix(mine.xyxy[own.pairs[:, 0]], own.projected_xyxy[own.pairs[:, 1]])
        assert np.all(np.diag(iou) > 0.99)
        fused = r.products["ds.boxes"]
        assert isinstance(fused, Boxes2D) and fused.evidence is not None
        fused_pairs += sum(s == "camera+lidar" for s in fused.evidence.sources)
    assert fused_pairs > 50
