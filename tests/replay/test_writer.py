"""Round trips through the recording writers, read back with rosbags and the mcap reader."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.typesys import Stores, get_typestore

from replay.errors import RecordingError
from replay.sources.writer import McapWriter, Ros1BagWriter


def _scan(store: Any, stamp_ns: int, ranges: list[float], *, ros1: bool) -> Any:
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    header_cls = t["std_msgs/msg/Header"]
    header = (
        header_cls(seq=7, stamp=stamp, frame_id="base_scan")
        if ros1
        else header_cls(stamp=stamp, frame_id="base_scan")
    )
    return t["sensor_msgs/msg/LaserScan"](
        header=header,
        angle_min=0.0,
        angle_max=1.0,
        angle_increment=0.5,
        time_increment=0.0,
        scan_time=0.2,
        range_min=0.12,
        range_max=3.5,
        ranges=np.array(ranges, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )


def _range(store: Any, value: float) -> Any:
    t = store.types
    header_cls = t["std_msgs/msg/Header"]
    stamp = t["builtin_interfaces/msg/Time"](sec=1, nanosec=2)
    fields = {"stamp": stamp, "frame_id": "sonar"}
    if "seq" in header_cls.__dataclass_fields__:
        fields["seq"] = 0
    return t["sensor_msgs/msg/Range"](
        header=header_cls(**fields),
        radiation_type=0,
        field_of_view=0.5,
        min_range=0.02,
        max_range=4.0,
        range=value,
    )


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("profile", ["ros2", "ros1"])
def test_mcap_round_trip(tmp_path: Path, profile: str, compression: str) -> None:
    path = tmp_path / "out.mcap"
    ros1 = profile == "ros1"
    with McapWriter(path, profile=profile, compression=compression) as out:  # type: ignore[arg-type]
        store = out.typestore
        out.add_topic("/scan", "sensor_msgs/msg/LaserScan")
        out.add_topic("/sonar", "sensor_msgs/msg/Range", latched=True)
        for k in range(5):
            out.write("/scan", 1_000 + k, _scan(store, 10**9 + k, [k, k + 0.5, 2.0], ros1=ros1))
        raw = store.serialize_ros1 if ros1 else store.serialize_cdr
        out.write_raw("/sonar", 2_000, raw(_range(store, 1.25), "sensor_msgs/msg/Range"))
        assert not path.exists()  # still the partial file
    assert path.exists()
    assert not path.with_name("out.mcap.partial").exists()

    stores = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert summary.statistics.message_count == 6
        assert summary.chunk_indexes  # chunked and indexed: seeking works
        assert reader.get_header().profile == profile
        seen: list[tuple[str, int, Any]] = []
        for schema, channel, message in reader.iter_messages(topics=["/scan", "/sonar"]):
            assert schema is not None
            assert schema.encoding == ("ros1msg" if ros1 else "ros2msg")
            assert channel.message_encoding == ("ros1" if ros1 else "cdr")
            msgtype = {"/scan": "sensor_msgs/msg/LaserScan", "/sonar": "sensor_msgs/msg/Range"}[
                channel.topic
            ]
            decode = stores.deserialize_ros1 if ros1 else stores.deserialize_cdr
            seen.append((channel.topic, message.log_time, decode(message.data, msgtype)))
            if channel.topic == "/sonar":
                key = "latching" if ros1 else "offered_qos_profiles"
                assert key in channel.metadata
    scans = [m for topic, _t, m in seen if topic == "/scan"]
    assert [t for topic, t, _m in seen if topic == "/scan"] == [1_000 + k for k in range(5)]
    assert [s.header.stamp.nanosec for s in scans] == list(range(5))
    np.testing.assert_array_equal(scans[3].ranges, np.array([3.0, 3.5, 2.0], dtype=np.float32))
    assert scans[0].header.frame_id == "base_scan"
    sonar = next(m for topic, _t, m in seen if topic == "/sonar")
    assert sonar.range == pytest.approx(1.25)


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_ros1_bag_round_trip(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "out.bag"
    with Ros1BagWriter(path, compression=compression) as out:  # type: ignore[arg-type]
        store = out.typestore
        out.add_topic("/scan", "sensor_msgs/msg/LaserScan")
        out.add_topic("/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
        out.write("/scan", 5_000, _scan(store, 42, [1.0, 2.0], ros1=True))
        out.write("/tf_static", 5_001, store.types["tf2_msgs/msg/TFMessage"](transforms=[]))
    store = get_typestore(Stores.ROS1_NOETIC)
    with Bag1Reader(path) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert set(topics) == {"/scan", "/tf_static"}
        assert getattr(topics["/tf_static"].ext, "latching", None) == 1
        assert topics["/tf_static"].digest == "94810edda583a504dfda3829e70d7eec"
        messages = list(reader.messages(connections=[topics["/scan"]]))
    assert len(messages) == 1
    _conn, log_ns, raw = messages[0]
    assert log_ns == 5_000
    scan: Any = store.deserialize_ros1(raw, "sensor_msgs/msg/LaserScan")
    assert scan.header.seq == 7
    assert scan.header.stamp.nanosec == 42
    np.testing.assert_array_equal(scan.ranges, np.array([1.0, 2.0], dtype=np.float32))


@pytest.mark.parametrize("kind", ["mcap", "bag"])
def test_exception_leaves_no_file(tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"out.{kind}"
    writer = McapWriter(path) if kind == "mcap" else Ros1BagWriter(path)

    def fail_midway() -> None:
        with writer as out:
            out.add_topic("/sonar", "sensor_msgs/msg/Range")
            out.write("/sonar", 1, _range(out.typestore, 1.0))
            assert path.with_name(path.name + ".partial").exists()
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        fail_midway()
    assert list(tmp_path.iterdir()) == []


def test_errors_are_recording_errors(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    with McapWriter(path) as out:
        with pytest.raises(RecordingError, match="not added"):
            out.write_raw("/nope", 1, b"")
        with pytest.raises(RecordingError, match="not in the typestore"):
            out.add_topic("/x", "nope_msgs/msg/Nothing")
        out.add_topic("/sonar", "sensor_msgs/msg/Range")
        with pytest.raises(RecordingError, match="added twice"):
            out.add_topic("/sonar", "sensor_msgs/msg/Range")
    with pytest.raises(RecordingError, match="already exists"):
        McapWriter(path)
    with pytest.raises(RecordingError, match="--overwrite"):
        McapWriter(path)
    Ros1BagWriter(tmp_path / "missing" / "out.bag").close()  # the folder is made
    assert (tmp_path / "missing" / "out.bag").is_file()
    (tmp_path / "file").write_text("")
    with pytest.raises(RecordingError, match="is a file, not a folder"):
        McapWriter(tmp_path / "file" / "out.mcap")
    McapWriter(path, overwrite=True).close()
    assert path.exists()
