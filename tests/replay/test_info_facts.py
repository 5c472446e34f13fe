"""``info``: sizes, compression and chunks per file (against rosbags and the mcap reader), sim
time and mixed clocks, gaps, and recordings merged that do not belong together."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scenes import write_nav2_scene

from replay.cli import main
from replay.sources.writer import McapWriter


def _info(paths: list[Path], capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(["info", "--json", *map(str, paths)]) == 0
    doc: dict[str, Any] = json.loads(capsys.readouterr().out)
    return doc


@pytest.mark.shared
@pytest.mark.parametrize(("name", "compression", "chunks"), [
    ("ros1/rosbagjs_example-lz4.bag", {"lz4": 1}, 1),
    ("ros1/robot_localization_test1.bag", {"bz2": 10}, 10),
    ("indoor/oko_slam_real_data_lidarandodom1.bag", {"none": 2}, 2),
])
def test_bag_facts_match_rosbags(name: str, compression: dict[str, int], chunks: int,
                                 shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rosbags.rosbag1 import Reader

    path = shared_dir / name
    doc = _info([path], capsys)
    (f,) = doc["files"]
    assert f["size_bytes"] == path.stat().st_size
    assert f["compression"] == compression and f["chunks"] == chunks
    with Reader(path) as reader:
        assert len(reader.chunk_infos) == chunks
        assert f["messages"] == reader.message_count == doc["message_count"]


@pytest.mark.shared
def test_mcap_and_sqlite_facts(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mcap.reader import make_reader

    path = shared_dir / "mcap" / "keelson_test_protobuf.mcap"
    (f,) = _info([path], capsys)["files"]
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    assert f["chunks"] == len(summary.chunk_indexes) == 2
    assert f["compression"] == {"zstd": 2} and f["messages"] == summary.statistics.message_count
    (db,) = _info([shared_dir / "ros2" / "rosbag2_talker_sqlite3"], capsys)["files"]
    assert db["format"] == "ros2-sqlite3" and db["compression"] == {"none": 1}
    assert db["chunks"] is None and db["messages"] == 20


@pytest.mark.shared
def test_sim_time_and_mixed_clocks(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    clocks = _info([shared_dir / "ros1" / "embag_test.bag"], capsys)["clocks"]
    assert clocks["sim_time"] == ["/base_pose_ground_truth", "/base_scan"]
    assert list(clocks["skewed"]) == ["/luminar_pointcloud"]
    # the LiDAR's stamps are 238 days behind its log times
    assert round(-clocks["skewed"]["/luminar_pointcloud"] / 86400e9) == 238
    assert clocks["mixed"] and "mixed clocks" in clocks["notice"]
    doc = _info([shared_dir / "indoor" / "cupoch_Mapping1.bag"], capsys)
    assert doc["clocks"]["log_sim_time"] and any("use_sim_time" in n for n in doc["notes"])


def test_nav2_style_sim_stamps_under_wall_clock(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    path = write_nav2_scene(tmp_path / "nav2.mcap")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "start:       2026-05-08 10:00:00" in out
    clocks = [line for line in out.splitlines() if line.startswith("clocks:")]
    assert len(clocks) == 1 and "sim time (90" in clocks[0]


@pytest.mark.shared
def test_unrelated_recordings_merged(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = shared_dir / "indoor" / "oko_slam_real_data_lidarandodom1.bag"
    b = shared_dir / "ros1" / "evo_tf_example.bag"
    doc = _info([a, b], capsys)
    assert [Path(f["path"]).name for f in doc["files"]] == [a.name, b.name]
    first, second = doc["files"]
    assert first["end_ns"] < second["start_ns"]
    assert any("do not overlap" in n for n in doc["notes"])
    assert any("unrelated recordings" in n for n in doc["notes"])
    (gap,) = [g for g in doc["gaps"] if g["duration_ns"] > 86400e9]
    later = [t["first_ns"] for t in doc["topics"] if t["first_ns"] > first["end_ns"]]
    assert gap["after_ns"] + gap["duration_ns"] == min(later)  # the second's first message


def test_gaps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "gap.mcap"
    with McapWriter(path) as out:
        out.add_topic("/v", "std_msgs/msg/Float64")
        msg = out.typestore.types["std_msgs/msg/Float64"]
        times = [*np.arange(0, 5, 0.5), *np.arange(35, 40, 0.5)]
        for t in times:
            out.write("/v", round(1e18 + t * 1e9), msg(data=float(t)))
    doc = _info([path], capsys)
    assert doc["gaps"] == [{"after_ns": round(1e18 + 4.5e9), "duration_ns": round(30.5e9)}]
    assert main(["info", str(path)]) == 0
    assert "gaps:        30.5 s without messages after" in capsys.readouterr().out
