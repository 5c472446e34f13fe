"""The study protocol of the indoor simulator: stationary scenes, what the sensors see in them,
train and test rooms apart, determinism; the moving-robot layouts stay byte-identical."""

from __future__ import annotations

import csv
import hashlib
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from replay.cli import main
from replay.simulate import SimulationError, simulate_indoor
from replay.simulate.indoor import BASE_LINK_Z_M, CAMERA_MOUNT, LIDAR_MOUNT, TOPICS
from replay.simulate.study import (
    FRONT_X_M,
    KIND_CYCLE,
    MIN_BEHIND_M,
    SPLITS,
    STUDY_WINDOW_RAD,
    simulate_study,
    study_room,
    study_scene,
    study_scenes,
)

STORE = get_typestore(Stores.ROS2_HUMBLE)


def _read(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = defaultdict(list)
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None
            out[channel.topic].append(STORE.deserialize_cdr(message.data, schema.name))
    return dict(out)


@pytest.fixture(scope="module")
def one_room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The nine scenes of test room 0 (every kind), 1 s each."""
    folder = tmp_path_factory.mktemp("study")
    simulate_study(split="test", out_dir=folder, rooms=1, scenes=9, duration_s=1.0)
    return folder


def test_scenes_are_fixed_and_follow_the_protocol() -> None:
    for split, (rooms, per_room) in SPLITS.items():
        scenes = study_scenes(split)
        assert len(scenes) == rooms * per_room
        assert [s.name for s in scenes] == [s.name for s in study_scenes(split)]
        counts = Counter(s.kind for s in scenes)
        # the study's thirds: glass, what only the camera (and sonar) sees, plain boards
        assert counts["glass"] == counts["plain_wall"] == len(scenes) // 3
        assert counts["insect_mesh"] == counts["curtain_mesh"] == counts["low_box"]
        for s in scenes:
            assert s.kind == KIND_CYCLE[s.index % 9]
            assert s.split in s.name and f"_r{s.room}_s{s.index:02d}_" in s.name
            assert 0.2 <= s.distance_m <= 1.5
            assert abs(s.bearing_rad) <= math.radians(15) and abs(s.turn_rad) <= math.radians(30)
            assert s.behind_m >= s.distance_m + MIN_BEHIND_M
            c, sn = math.cos(s.robot_yaw_rad), math.sin(s.robot_yaw_rad)
            front = np.array(s.robot_xy) + FRONT_X_M * np.array([c, sn])
            ray = s.robot_yaw_rad + s.bearing_rad
            hit = float(s.world.cast(front, [ray], sensor="truth")[0])
            # the obstacle stands at the drawn distance (a curtain's folds: ±3 cm)
            assert hit == pytest.approx(s.distance_m, abs=0.031)
    # a scene depends only on (split, room, index): asking for fewer rooms gives the same ones
    alone, among = study_scene("test", 1, 4), study_scenes("test", rooms=2, scenes=5)[-1]
    assert alone.name == among.name and alone.world.segments == among.world.segments
    assert alone.robot_xy == among.robot_xy


def test_training_rooms_are_not_the_test_rooms() -> None:
    train = {study_room("train", k).bounds_m for k in range(SPLITS["train"][0])}
    test = {study_room("test", k).bounds_m for k in range(SPLITS["test"][0])}
    assert len(train) == SPLITS["train"][0] and len(test) == SPLITS["test"][0]
    assert not train & test


def test_same_seed_same_bytes_other_seed_other_noise_same_scene(tmp_path: Path,
                                                                 one_room: Path) -> None:
    again = simulate_study(split="test", out_dir=tmp_path / "a", rooms=1, scenes=2,
                           duration_s=1.0)  # fmt: skip
    other = simulate_study(split="test", out_dir=tmp_path / "b", rooms=1, scenes=2,
                           duration_s=1.0, seed=1)  # fmt: skip
    for a, b in zip(again, other, strict=True):
        assert a.path.read_bytes() == (one_room / a.path.name).read_bytes()
        assert b.path.read_bytes() != a.path.read_bytes()
        assert b.map_pgm.read_bytes() == a.map_pgm.read_bytes()  # same room and obstacle


def test_scenes_csv_describes_every_recording(one_room: Path) -> None:
    with (one_room / "scenes.csv").open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    scenes = study_scenes("test", rooms=1, scenes=9)
    assert [r["name"] for r in rows] == [s.name for s in scenes]
    for row, s in zip(rows, scenes, strict=True):
        assert (one_room / f"{row['name']}.mcap").exists()
        assert row["kind"] == s.kind
        assert float(row["distance_m"]) == pytest.approx(s.distance_m, abs=5e-4)


def test_the_robot_stands_still_and_every_topic_is_there(one_room: Path) -> None:
    msgs = _read(one_room / "study_test_r0_s00_glass.mcap")
    assert set(msgs) == set(TOPICS)
    assert len(msgs["/scan"]) == 5  # 1 s at 5 Hz
    poses = {(round(m.pose.position.x, 9), round(m.pose.position.y, 9)) for m in
             msgs["/ground_truth/pose"]}  # fmt: skip
    assert len(poses) == 1
    assert all(m.twist.twist.linear.x == pytest.approx(0.0, abs=0.02) for m in msgs["/odom"])


def _study_window() -> Any:
    wrapped = np.angle(np.exp(1j * np.radians(np.arange(360.0))))
    return (wrapped >= STUDY_WINDOW_RAD[0]) & (wrapped <= STUDY_WINDOW_RAD[1])


def test_the_study_window_is_60_beams_about_the_heading() -> None:
    window = _study_window()
    assert window.sum() == 61 and window[0] and window[30] and window[330] and not window[31]


def _obstacle_beams(scene: Any) -> Any:
    """Which of the 360 beams meet the obstacle first (every surface opaque)."""
    c, sn = math.cos(scene.robot_yaw_rad), math.sin(scene.robot_yaw_rad)
    origin = np.array(scene.robot_xy) + LIDAR_MOUNT.xyz_m[0] * np.array([c, sn])
    angles = scene.robot_yaw_rad + np.radians(np.arange(360.0))
    _dist, seg = scene.world.cast_hits(origin, angles, sensor="truth")
    return seg >= len(study_room(scene.split, scene.room).segments)


def test_what_each_sensor_sees_of_each_obstacle(one_room: Path) -> None:
    for s in study_scenes("test", rooms=1, scenes=9):
        msgs = _read(one_room / f"{s.name}.mcap")
        lidar = np.stack([np.asarray(m.ranges) for m in msgs["/scan"]])
        truth = np.stack([np.asarray(m.ranges) for m in msgs["/ground_truth/scan"]])
        near = _obstacle_beams(s)
        assert (near & _study_window()).sum() >= 5, s.name  # it stands in the study's window
        share = (np.abs(lidar - truth) < 0.1)[:, near].mean()
        sonar = np.median([m.range for m in msgs["/ground_truth/sonar/left"]
                           + msgs["/ground_truth/sonar/right"]])  # fmt: skip
        # every kind is heard by the sonar within a few cm of the drawn distance (the nearest
        # echo of a cone may come from a turned obstacle's nearer end)
        assert sonar <= s.distance_m + 0.05, s.name
        if s.kind in ("glass", "low_box"):
            assert share == 0.0, s.name  # glass is transparent, the box below the scan plane
        elif s.kind in ("insect_mesh", "curtain_mesh"):
            assert 0.2 < share < 0.8, s.name  # mesh returns about half of the beams
        else:
            assert share > 0.9, s.name  # plain boards: all but the dropouts
        # the depth camera: of its points in the obstacle's direction, those on the obstacle
        # (glass returns 3 % of the rays; the others most, unless nearer than its 0.3 m)
        xyz = np.concatenate([np.frombuffer(bytes(m.data), dtype="<f4").reshape(-1, 3)
                              for m in msgs["/camera/depth/points"]])  # fmt: skip
        if s.kind == "low_box":  # rays over the box see the room: keep those below its top
            xyz = xyz[BASE_LINK_Z_M + CAMERA_MOUNT.xyz_m[2] - xyz[:, 1] < 0.10]
        on = _on_obstacle(s, xyz)
        if s.kind == "glass":
            assert on.size > 100 and on.mean() < 0.06, s.name
        elif s.distance_m > 0.35:
            assert on.mean() > (0.3 if "mesh" in s.kind else 0.9), s.name


def _on_obstacle(scene: Any, points_optical: Any) -> Any:
    """For camera points whose direction meets the obstacle: whether each lies on it."""
    cx, cy, _cz = CAMERA_MOUNT.xyz_m
    c, sn = math.cos(scene.robot_yaw_rad), math.sin(scene.robot_yaw_rad)
    origin = np.array(scene.robot_xy) + np.array([c * cx - sn * cy, sn * cx + c * cy])
    x, z = points_optical[:, 0].astype(float), points_optical[:, 2].astype(float)
    azimuth = scene.robot_yaw_rad + np.arctan2(-x, z)
    dist, seg = scene.world.cast_hits(origin, azimuth, sensor="truth")
    n_room = len(study_room(scene.split, scene.room).segments)
    toward = seg >= n_room
    return np.abs(np.hypot(x, z)[toward] - dist[toward]) < 0.05


def test_moving_robot_layouts_are_unchanged(tmp_path: Path, shipped_dir: Path) -> None:
    """The shipped recordings are what the simulator writes today (byte for byte)."""
    for layout in ("train", "test"):
        out = simulate_indoor(layout=layout, duration_s=15.0, seed=0,
                              out=tmp_path / f"{layout}.mcap")  # fmt: skip
        shipped = shipped_dir / f"indoor_{layout}.mcap"
        assert hashlib.sha256(out.path.read_bytes()).digest() == hashlib.sha256(
            shipped.read_bytes()).digest()  # fmt: skip
        assert out.map_pgm.read_bytes() == (shipped_dir / f"indoor_{layout}_map.pgm").read_bytes()


def test_cli_and_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["simulate", "indoor", "--protocol", "study", "--layout", "test", "--rooms", "1",
            "--scenes", "1", "--duration-s", "0.5", "--out", str(tmp_path / "s")]  # fmt: skip
    assert main(args) == 0
    assert "1 study test scenes" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [
        "scenes.csv", "study_test_r0_s00_glass.mcap", "study_test_r0_s00_glass_map.pgm",
        "study_test_r0_s00_glass_map.yaml"]  # fmt: skip
    before = (tmp_path / "s" / "study_test_r0_s00_glass.mcap").read_bytes()
    assert main(args) == 2
    assert "exists (--overwrite replaces it)" in capsys.readouterr().err
    assert (tmp_path / "s" / "study_test_r0_s00_glass.mcap").read_bytes() == before
    assert main([*args[:5], "random", *args[6:]]) == 2
    assert "--layout must be train or test" in capsys.readouterr().err
    assert main(["simulate", "indoor", "--scenes", "2", "--out", str(tmp_path / "x.mcap")]) == 2
    assert "need --protocol study" in capsys.readouterr().err
    assert main(["simulate", "indoor", "--duration-s", "1", "--out", str(tmp_path)]) == 2
    assert "is a folder; --out names the recording" in capsys.readouterr().err
    with pytest.raises(SimulationError, match="unknown study split"):
        study_scenes("garage")
    with pytest.raises(SimulationError, match="rooms and scenes must be >= 1"):
        simulate_study(split="test", out_dir=tmp_path / "y", scenes=0)
    with pytest.raises(SimulationError, match="capture lasts"):
        simulate_study(split="test", out_dir=tmp_path / "y", duration_s=0.0)
    assert not (tmp_path / "y").exists()


def test_a_recording_name_gives_its_scene() -> None:
    from replay.simulate.study import scene_from_name

    scene = study_scene("test", 2, 5)
    found = scene_from_name(scene.name)
    assert found is not None and found.world.segments == scene.world.segments
    assert scene_from_name("indoor_test") is None
    with pytest.raises(SimulationError, match="is a curtain_mesh, not a glass"):
        scene_from_name("study_test_r2_s05_glass")
