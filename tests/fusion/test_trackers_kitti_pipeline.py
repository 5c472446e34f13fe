"""The trackers end to end on the converted KITTI 0012 recording (``convert kitti``, the
``examples/tracking/kitti_0012_run.toml`` pipeline, ``Runner``): the same tracks as on the
detection files, and the 3D tracks, taken back into the camera through the recording's TF and
CameraInfo, scored by the AB3DMOT measures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from metrics.mot3d import evaluate_3dmot_files
from metrics.track_results import KittiCamera, camera_of_recording, write_kitti_tracking
from replay.config import load_pipeline
from replay.products import Tracks
from replay.runner import Runner
from tests.fusion.tracker_helpers import KITTI_CLASSES, kitti_tracks

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tracking" / "kitti_0012_run.toml"


@pytest.fixture(scope="module")
def run(shared_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Any], Path]:
    from replay.convert.kitti import kitti_to_mcap

    base = tmp_path_factory.mktemp("kitti_pipeline")
    k = shared_dir / "kitti" / "tracking"
    kitti_to_mcap(root=k / "training", out_path=base / "rec" / "0012.mcap", sequence="0012",
                  detections_paths=[k / "detections_pointrcnn" / f"pointrcnn_{c}_val_0012.txt"
                                    for c in KITTI_CLASSES])
    toml = base / "run.toml"
    toml.write_text(EXAMPLE.read_text().replace("@KITTI_RECORDINGS@", str(base / "rec")))
    with Runner(load_pipeline(toml)) as runner:
        results = list(runner.frames())
    return results, base / "rec" / "0012.mcap"


@pytest.mark.shared
def test_every_tracker_every_frame(run: tuple[list[Any], Path]) -> None:
    results, _ = run
    assert len(results) == 78
    names = ("sort", "bytetrack", "ocsort", "deepsort", "ukf_deepsort", "ab3dmot")
    for r in results:
        for n in names:
            assert isinstance(r.products[f"{n}.tracks"], Tracks)
    last = results[-1].products["ab3dmot.tracks"]
    assert last.frame_id == "lidar"


@pytest.mark.shared
@pytest.mark.parametrize("name", ["sort", "bytetrack", "ocsort", "deepsort"])
def test_2d_tracks_equal_the_detection_file_run(shared_dir: Path, run: tuple[list[Any], Path],
                                                name: str) -> None:
    results, _ = run
    direct = kitti_tracks(shared_dir, name)
    for r, (_, t) in zip(results, direct, strict=False):
        p = r.products[f"{name}.tracks"]
        assert p.ids.tolist() == t.ids.tolist()
        np.testing.assert_allclose(p.boxes.xyxy, t.boxes.xyxy, atol=1e-6)


@pytest.mark.shared
def test_3d_tracks_through_tf_and_camera_info(shared_dir: Path, run: tuple[list[Any], Path],
                                              tmp_path: Path) -> None:
    results, rec = run
    camera = camera_of_recording(rec)
    frames = [(r.index, r.products["ab3dmot.tracks"]) for r in results]
    path = write_kitti_tracking(tmp_path / "0012.txt", frames, camera=camera)
    gt = shared_dir / "kitti/tracking/training/label_02/0012.txt"
    file_run = write_kitti_tracking(
        tmp_path / "file.txt", kitti_tracks(shared_dir, "ab3dmot")[:78],
        camera=KittiCamera.z_up_camera(camera.P, camera.image_wh))
    for cls in ("car", "pedestrian", "cyclist"):
        a = evaluate_3dmot_files(gt, path, cls=cls, num_frames=78)
        b = evaluate_3dmot_files(gt, file_run, cls=cls, num_frames=78)
        # the LiDAR frame is tilted against the camera by a fraction of a degree; boxes yawed
        # about the LiDAR's z overlap a little differently
        assert a.samota == pytest.approx(b.samota, abs=0.02), cls
        assert a.all_tracks.tp == pytest.approx(b.all_tracks.tp, abs=2), cls
