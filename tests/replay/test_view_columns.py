"""``view`` sends scans, ranges, IMU and ``/tf`` as columns: the ``.rrd`` holds the same
entities, components, values and times as logging every message on its own (read back through
Rerun's chunk reader and compared row by row in time order)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from rrd_helpers import EntityData, load_rrd
from test_columns import _write_all_types

from replay.sources import open_recording
from replay.viewing import view_recording


def _nan_safe(value: Any) -> Any:
    """NaN as a marker, so that lists holding NaN compare equal."""
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, list | tuple):
        return [_nan_safe(v) for v in value]
    if isinstance(value, dict):
        return {k: _nan_safe(v) for k, v in value.items()}
    return value


def _rows(ent: EntityData, component: str) -> list[Any]:
    return _nan_safe(ent.rows(component))


def _same_rrd(a: Path, b: Path) -> int:
    left, right = load_rrd(a), load_rrd(b)
    assert sorted(left) == sorted(right)
    compared = 0
    for entity in sorted(left):
        x, y = left[entity], right[entity]
        if entity == "/__properties":
            continue  # the recording's start time: when it was made
        assert _nan_safe(x.static) == _nan_safe(y.static), entity
        assert x.timelines == y.timelines, entity
        assert sorted(x.temporal) == sorted(y.temporal), entity
        for component in x.temporal:
            assert _rows(x, component) == _rows(y, component), (entity, component)
            for timeline in x.timelines:
                key = f"{component}@{timeline}"
                if key in x.times:
                    assert x.times_of(component, timeline) == y.times_of(component, timeline), (
                        entity, component, timeline)
            compared += len(x.temporal[component])
    return compared


def _view(path: Path, out: Path, *, columnar: bool, **kwargs: Any) -> str:
    with open_recording(path) as rec:
        return view_recording(rec, rrd_path=out, progress=False, columnar=columnar, **kwargs)


def test_columns_and_messages_make_the_same_rrd(shipped_dir: Path, tmp_path: Path) -> None:
    path = shipped_dir / "indoor_test.mcap"
    fast = _view(path, tmp_path / "fast.rrd", columnar=True)
    slow = _view(path, tmp_path / "slow.rrd", columnar=False)
    assert fast.split(" into ")[0] == slow.split(" into ")[0]  # the same counts
    assert _same_rrd(tmp_path / "fast.rrd", tmp_path / "slow.rrd") > 5000


def test_a_ros1_bag_by_columns_makes_the_same_rrd(shared_dir: Path, tmp_path: Path) -> None:
    # ROS1 bags give their message order and batches from the bag's index (bz2 chunks here).
    path = shared_dir / "ros1" / "robot_localization_test1.bag"
    fast = _view(path, tmp_path / "fast.rrd", columnar=True)
    slow = _view(path, tmp_path / "slow.rrd", columnar=False)
    assert fast.split(" into ")[0] == slow.split(" into ")[0]
    assert _same_rrd(tmp_path / "fast.rrd", tmp_path / "slow.rrd") > 60000


def test_every_columnar_type_and_a_time_range(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    _write_all_types(path, ros1=False)
    with open_recording(path) as rec:
        times = [r.log_time_ns for r in rec.raw_messages(["/imu"])]
    shown = ["/scan", "/range", "/imu", "/tf", "/odom", "/fix", "/pose"]
    cut = {"start_ns": times[7], "end_ns": times[31], "topics": shown, "timeline": "log"}
    for name, kwargs in (("whole", {"topics": shown}), ("cut", cut)):
        _view(path, tmp_path / f"{name}-fast.rrd", columnar=True, **kwargs)
        _view(path, tmp_path / f"{name}-slow.rrd", columnar=False, **kwargs)
        assert _same_rrd(tmp_path / f"{name}-fast.rrd", tmp_path / f"{name}-slow.rrd") > 100


def test_a_frame_that_changes_parent_is_drawn_as_before(tmp_path: Path) -> None:
    from replay.sources.writer import McapWriter

    path = tmp_path / "tf.mcap"
    with McapWriter(path) as writer:
        t = writer.typestore.types
        writer.add_topic("/tf", "tf2_msgs/msg/TFMessage")
        for i in range(30):
            ns = 10**18 + i * 10**8
            stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            tr = t["geometry_msgs/msg/TransformStamped"](
                header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="odom" if i < 15 else "map"),
                child_frame_id="base",
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=0.1 * i, y=np.nan if i == 20
                                                               else 0.0, z=0.0),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=2.0)))
            writer.write("/tf", ns, t["tf2_msgs/msg/TFMessage"](transforms=[tr]))
    _view(path, tmp_path / "fast.rrd", columnar=True)
    _view(path, tmp_path / "slow.rrd", columnar=False)
    assert _same_rrd(tmp_path / "fast.rrd", tmp_path / "slow.rrd") > 30
