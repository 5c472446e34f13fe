"""Board locations accumulated from per-message detections (hand-built streams), the rig file of
``calibrate detect`` and the detection modules on single messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.accumulate import AccumulateParams, accumulate, reason_key
from fusion.calibration.detect import load_rig_config
from fusion.calibration.geometry import BOARD, matrix_of_rotvec
from replay.errors import ConfigError
from replay.products import BoardDetection

NS = 1_000_000_000
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "calibration" / "rig.toml"


def _board_at(t_s: float) -> np.ndarray:
    """Centres of a board still at A (0-1.5 s), moving (1.5-2.5 s), still at B (2.5-4 s)."""
    a, b = np.array([4.0, 0.5, 0.0]), np.array([3.0, -1.0, 0.3])
    f = min(max((t_s - 1.5) / 1.0, 0.0), 1.0)
    r = matrix_of_rotvec([0.0, -np.pi / 2, 0.0])
    return BOARD.centres_in_board @ r.T + (1 - f) * a + f * b


def _lidar(t_s: float, **kw: object) -> BoardDetection:
    return BoardDetection(stamp_ns=round(t_s * NS), frame_id="velodyne", sensor="lidar1",
                          kind="lidar", centres_m=_board_at(t_s), **kw)  # type: ignore[arg-type]


def _camera(t_s: float) -> BoardDetection:
    k = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    c = _board_at(t_s)[:, [1, 2, 0]] * np.array([-1.0, -1.0, 1.0])  # into an optical frame
    px = (c[:, :2] / c[:, 2:]) * 600.0 + np.array([320.0, 240.0])
    return BoardDetection(stamp_ns=round(t_s * NS), frame_id="cam", sensor="camera1",
                          kind="camera", centres_m=c, centres_px=px, width_px=640,
                          height_px=480, camera_k=k, camera_d=np.zeros(5))


def test_two_still_periods_make_two_locations() -> None:
    lidar = [_lidar(k * 0.2) for k in range(21)]  # 0.0 … 4.0 s at 5 Hz
    camera = [_camera(0.1 + k * 0.5) for k in range(8)]  # 0.1 … 3.6 s at 2 Hz
    acc = accumulate(camera + lidar, AccumulateParams(still_s=1.0))
    assert len(acc.locations) == 2
    first, second = acc.locations
    assert first.sensors == {"lidar1": 8, "camera1": 3}  # 0.0-1.4 s; 0.1, 0.6, 1.1 s
    assert second.sensors == {"lidar1": 8, "camera1": 3}  # 2.6-4.0 s; 2.6, 3.1, 3.6 s
    lidar1 = acc.detections.sensor("lidar1")
    assert np.allclose(lidar1.points[0], _board_at(0.0))
    assert np.allclose(lidar1.points[1], _board_at(3.0))
    cam = acc.detections.sensor("camera1")
    assert cam.pixels is not None and cam.intrinsics is not None
    assert np.allclose(cam.points[1], _camera(3.0).centres_m, atol=1e-6)  # PnP on the mean
    # 1.6-2.4 s: 5 LiDAR scans of the moving board; 1.6 and 2.1 s: 2 images
    assert acc.rejected == {"lidar1: board moving or still too briefly": 5,
                            "camera1: board moving or still too briefly": 2}
    assert acc.messages == {"lidar1": 21, "camera1": 8}


def test_bad_detections_are_counted_by_reason() -> None:
    bad = _board_at(0.4)
    bad[1] += np.array([0.0, 0.1, 0.0])  # one centre 10 cm off: wrong spacing
    lidar = [_lidar(k * 0.2) for k in range(8)]
    lidar[2] = _lidar(0.4, reason="")
    lidar[2] = BoardDetection(stamp_ns=lidar[2].stamp_ns, frame_id="velodyne", sensor="lidar1",
                              kind="lidar", centres_m=bad)
    lidar[5] = BoardDetection(stamp_ns=lidar[5].stamp_ns, frame_id="velodyne", sensor="lidar1",
                              kind="lidar", reason="2 hole crossings on the plate (need 3)")
    camera = [_camera(0.1 + k * 0.5) for k in range(3)]
    acc = accumulate(lidar + camera)
    assert acc.rejected == {"lidar1: wrong spacing": 1, "lidar1: N hole crossings on the plate": 1}
    assert acc.locations[0].sensors == {"lidar1": 6, "camera1": 3}


def test_a_location_seen_by_one_sensor_is_dropped() -> None:
    lidar = [_lidar(k * 0.2) for k in range(21)]
    camera = [_camera(0.1 + k * 0.5) for k in range(3)]  # only the first location
    acc = accumulate(lidar + camera)
    assert len(acc.locations) == 1
    assert acc.rejected["lidar1: location seen by fewer than 2 sensors"] == 8
    assert acc.detections.n_locations == 1


def test_reason_keys() -> None:
    assert reason_key("2 hole crossings on the plate (need 3)") == "N hole crossings on the plate"
    assert reason_key("wrong spacing: sides 0.1, 0.2 m") == "wrong spacing"
    assert reason_key("PnP reprojection 1.52 px > 1 px") == "PnP reprojection N px > N px"


def test_the_example_rig_file(tmp_path: Path) -> None:
    cfg, params = load_rig_config(EXAMPLE, [tmp_path / "rig.mcap"])
    assert cfg.recordings == ((tmp_path / "rig.mcap").resolve(),)
    assert {m.type for m in cfg.modules} == {"board_cloud", "board_camera"}
    assert params.still_s == 1.0
    _cfg, params = load_rig_config(EXAMPLE, [tmp_path / "rig.mcap"], overrides={"still_s": 2.5})
    assert params.still_s == 2.5


def test_bad_rig_files(tmp_path: Path) -> None:
    text = EXAMPLE.read_text()
    bad = tmp_path / "rig.toml"
    bad.write_text(text.replace("still_s = 1.0", "still_seconds = 1.0"))
    with pytest.raises(ConfigError, match=r"calibration\.still_seconds: unknown key \(allowed: "):
        load_rig_config(bad, [tmp_path / "x.mcap"])
    bad.write_text(text.replace("still_s = 1.0", "still_s = -1.0"))
    with pytest.raises(ConfigError, match="still_s: must be > 0"):
        load_rig_config(bad, [tmp_path / "x.mcap"])
    head = text.split("[[modules]]")[0]
    bad.write_text(head)
    with pytest.raises(ConfigError, match="modules: no board detection module"):
        load_rig_config(bad, [tmp_path / "x.mcap"])
    with pytest.raises(ConfigError, match="no such file"):
        load_rig_config(tmp_path / "none.toml", [tmp_path / "x.mcap"])
