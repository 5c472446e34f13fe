"""Readers against rosbags / mcap read directly, on every shared recording and on generated ones."""

from __future__ import annotations

import json
import math
import shutil
import sqlite3
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from replay import open_recording
from replay.errors import RecordingError, TopicNotFoundError
from replay.sources.views import LaserScanView, PointCloud2View

ROS1_BAGS = [
    "ros1/embag_test.bag",
    "ros1/robot_localization_test1.bag",
    "ros1/ros_numpy_test.bag",
    "ros1/evo_tf_example.bag",
    "ros1/ica_op-office-2017-11-02-14-57-39.bag",
    "ros1/rosbagjs_example-lz4.bag",
    "indoor/ica_sonar_filter_test.bag",
    "indoor/oko_slam_real_data_lidarandodom1.bag",
    "indoor/cupoch_Mapping1.bag",
]
ROS2_BAGS = ["ros2/evo_tf_example_ros2_sqlite3", "ros2/rosbag2_cdr_test_mcap"]


def same(ours: Any, ref: Any, where: str = "") -> None:
    """Recursive equality of our decoded data with rosbags' (every field rosbags has)."""
    if isinstance(ref, np.ndarray):
        theirs = np.asarray(ours)
        assert theirs.shape == ref.shape, where
        assert theirs.dtype.kind == ref.dtype.kind or ref.dtype == np.uint8, where
        np.testing.assert_array_equal(theirs.view(np.uint8) if ref.dtype == np.uint8 else theirs,
                                      ref, err_msg=where)
        return
    if isinstance(ref, list | tuple):
        assert len(ours) == len(ref), where
        for i, (a, b) in enumerate(zip(ours, ref, strict=True)):
            same(a, b, f"{where}[{i}]")
        return
    fields = getattr(type(ref), "__dataclass_fields__", None)
    if fields is not None:
        for name in fields:
            if name == "__msgtype__" or name.isupper():
                continue
            same(getattr(ours, name), getattr(ref, name), f"{where}.{name}")
        return
    if isinstance(ref, float) and math.isnan(ref):
        assert math.isnan(ours), where
        return
    assert ours == ref, f"{where}: {ours!r} != {ref!r}"


def rosbags_messages(path: Path) -> list[tuple[str, int, Any]]:
    from rosbags.highlevel import AnyReader

    from replay.sources.typestores import ros2_typestore

    with AnyReader([path], default_typestore=ros2_typestore()) as reader:
        return [
            (conn.topic, t, reader.deserialize(raw, conn.msgtype))
            for conn, t, raw in reader.messages()
        ]


@pytest.mark.parametrize("name", ROS1_BAGS + ROS2_BAGS)
def test_shared_recording_matches_rosbags(shared_dir: Path, name: str) -> None:
    path = shared_dir / name
    ref = rosbags_messages(path)
    with open_recording(path) as rec:
        counts = {t.name: t.count for t in rec.topics}
        ours = list(rec.messages())
    assert {k: v for k, v in counts.items() if v} == dict(Counter(t for t, _, _ in ref))
    assert [m.log_time_ns for m in ours] == sorted(m.log_time_ns for m in ours)
    # rosbags orders equal timestamps by connection; compare per topic in order.
    by_topic_ref: dict[str, list[tuple[int, Any]]] = {}
    for topic, t, data in ref:
        by_topic_ref.setdefault(topic, []).append((t, data))
    by_topic_ours: dict[str, list[tuple[int, Any]]] = {}
    for m in ours:
        by_topic_ours.setdefault(m.topic, []).append((m.log_time_ns, m.data))
    for topic, items in by_topic_ref.items():
        got = by_topic_ours[topic]
        assert [t for t, _ in got] == [t for t, _ in items], topic
        for i, ((_, a), (_, b)) in enumerate(zip(got, items, strict=True)):
            same(a, b, f"{topic}#{i}")


def test_hot_types_decode_as_views(shared_dir: Path) -> None:
    with open_recording(shared_dir / "ros1" / "embag_test.bag") as rec:
        msgs = {m.topic: m for m in rec.messages()}
    scan = msgs["/base_scan"]
    assert isinstance(scan.data, LaserScanView)
    assert scan.data.ranges.dtype == np.float32
    assert scan.data.ranges.shape == (90,)
    assert not scan.data.ranges.flags.writeable  # a view over the message bytes
    assert scan.stamp_ns == scan.data.header.stamp.ns
    cloud = msgs["/luminar_pointcloud"].data
    assert isinstance(cloud, PointCloud2View)
    assert cloud.points.dtype.names[:3] == ("x", "y", "z")
    xyz = cloud.xyz()
    assert xyz.shape == (cloud.width * cloud.height, 3)
    np.testing.assert_array_equal(xyz[:, 2], cloud.column("z"))


def test_talker_bag_with_disagreeing_qos_yields_all(shared_dir: Path) -> None:
    """rosbags 0.11.9 yields nothing here; the storage file is the truth (20 messages)."""
    path = shared_dir / "ros2" / "rosbag2_talker_sqlite3"
    db = sqlite3.connect(f"file:{path / 'talker.db3'}?mode=ro&immutable=1", uri=True)
    expected = db.execute("SELECT COUNT(*) FROM messages").fetchone()[0]
    with open_recording(path) as rec:
        msgs = list(rec.messages())
        assert rec.topic("/topic").count == 10
        assert rec.topic("/rosout").count == 10
    assert len(msgs) == expected == 20
    texts = [m.data.data for m in msgs if m.topic == "/topic"]
    assert texts == [f"Hello, world! {i}" for i in range(10)]
    logs = [m.data for m in msgs if m.topic == "/rosout"]
    assert logs[0].name == "minimal_publisher"
    assert logs[0].msg == "Publishing: 'Hello, world! 0'"


def test_ros1_and_ros2_tf_bags_agree(shared_dir: Path) -> None:
    with open_recording(shared_dir / "ros1" / "evo_tf_example.bag") as rec1:
        one = [(m.topic, m.data) for m in rec1.messages()]
    with open_recording(shared_dir / "ros2" / "evo_tf_example_ros2_sqlite3") as rec2:
        two = [(m.topic, m.data) for m in rec2.messages()]
    assert len(one) == len(two) == 518
    for (t1, d1), (t2, d2) in zip(one, two, strict=True):
        assert t1 == t2
        for a, b in zip(d1.transforms, d2.transforms, strict=True):
            assert a.child_frame_id == b.child_frame_id
            assert a.header.stamp == b.header.stamp
            assert a.transform == b.transform


def test_protobuf_mcap_matches_mcap_decoder(shared_dir: Path) -> None:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = shared_dir / "mcap" / "keelson_test_protobuf.mcap"
    with path.open("rb") as f:
        ref = [
            (ch.topic, m.log_time, dec)
            for _s, ch, m, dec in make_reader(f, decoder_factories=[DecoderFactory()])
            .iter_decoded_messages(log_time_order=True)
        ]
    with open_recording(path) as rec:
        ours = list(rec.messages())
        assert len(rec.topics) == 649
    assert len(ours) == len(ref) == 2172
    assert sorted((m.topic, m.log_time_ns) for m in ours) == sorted((t, n) for t, n, _ in ref)
    ref_by_key = {(t, n): d for t, n, d in ref}
    for m in ours:
        theirs = ref_by_key[(m.topic, m.log_time_ns)]
        assert m.data.SerializeToString() == theirs.SerializeToString()
        assert m.data.timestamp.seconds == theirs.timestamp.seconds
        assert m.data.value == theirs.value


def test_cdr_mcap_bag_every_primitive(shared_dir: Path) -> None:
    with open_recording(shared_dir / "ros2" / "rosbag2_cdr_test_mcap") as rec:
        basic = [m.data for m in rec.messages(topics=["/test_topic"])]
    assert len(basic) == 3
    assert {type(b.int64_value) for b in basic} == {int}


# -- generated recordings -------------------------------------------------------------------


def _header(store: Any, *, seq: int, sec: int, nanosec: int, frame_id: str) -> Any:
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    if store.fielddefs["std_msgs/msg/Header"][1][0][0] == "seq":
        return t["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _scan(store: Any, i: int) -> Any:
    t = store.types
    header = _header(store, seq=i, sec=100 + i // 10, nanosec=(i % 10) * 100_000_000,
                     frame_id="base_scan")
    ranges = np.linspace(0.1, 3.5, 360, dtype=np.float32) + np.float32(i)
    return t["sensor_msgs/msg/LaserScan"](
        header=header, angle_min=0.0, angle_max=6.25, angle_increment=0.015625,
        time_increment=0.0, scan_time=0.25, range_min=0.125, range_max=3.5,
        ranges=ranges, intensities=np.zeros(0, dtype=np.float32),
    )


def _odom(store: Any, i: int) -> Any:
    t = store.types
    header = _header(store, seq=i, sec=100, nanosec=i * 1000, frame_id="odom")
    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(i), y=2.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        covariance=np.arange(36, dtype=np.float64),
    )
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](
            linear=t["geometry_msgs/msg/Vector3"](x=0.5, y=0.0, z=0.0),
            angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.1),
        ),
        covariance=np.zeros(36, dtype=np.float64),
    )
    return t["nav_msgs/msg/Odometry"](header=header, child_frame_id="base_footprint",
                                      pose=pose, twist=twist)


def write_ros1(path: Path, compression: str, n: int = 30) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    writer = Writer(path)
    writer.chunk_threshold = 16 * 1024
    if compression != "none":
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    with writer:
        scan = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        for i in range(n):
            writer.write(scan, 1_000 + i * 10, store.serialize_ros1(_scan(store, i), scan.msgtype))
            writer.write(odom, 1_005 + i * 10, store.serialize_ros1(_odom(store, i), odom.msgtype))


def write_ros2(path: Path, storage: str, n: int = 30) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Writer(path, version=8, storage_plugin=plugin) as writer:
        scan = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        for i in range(n):
            writer.write(scan, 1_000 + i * 10, store.serialize_cdr(_scan(store, i), scan.msgtype))
            writer.write(odom, 1_005 + i * 10, store.serialize_cdr(_odom(store, i), odom.msgtype))


def write_mcap(path: Path, profile: str, n: int = 30, *, chunk_size: int = 4096,
               offset_ns: int = 0) -> None:
    from mcap.writer import CompressionType, Writer
    from rosbags.typesys import Stores, get_typestore

    with path.open("wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=profile, library="test")
        if profile in {"ros2", "ros1"}:
            ros1 = profile == "ros1"
            store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
            ids = {}
            for topic, typ in (("/scan", "sensor_msgs/msg/LaserScan"),
                               ("/odom", "nav_msgs/msg/Odometry")):
                text = store.generate_msgdef(typ, ros_version=1 if ros1 else 2)[0]
                name = typ.replace("/msg/", "/") if ros1 else typ
                sid = writer.register_schema(name=name, encoding="ros1msg" if ros1 else "ros2msg",
                                             data=text.encode())
                ids[topic] = writer.register_channel(topic=topic, schema_id=sid,
                                                     message_encoding="ros1" if ros1 else "cdr")
            ser = store.serialize_ros1 if ros1 else store.serialize_cdr
            for i in range(n):
                t = offset_ns + 1_000 + i * 10
                writer.add_message(ids["/scan"], log_time=t, publish_time=t, sequence=i,
                                   data=ser(_scan(store, i), "sensor_msgs/msg/LaserScan"))
                writer.add_message(ids["/odom"], log_time=t + 5, publish_time=t + 5, sequence=i,
                                   data=ser(_odom(store, i), "nav_msgs/msg/Odometry"))
        elif profile == "json":
            schema = {"type": "object", "properties": {"value": {"type": "number"}}}
            sid = writer.register_schema(name="Sample", encoding="jsonschema",
                                         data=json.dumps(schema).encode())
            cid = writer.register_channel(topic="/json", schema_id=sid, message_encoding="json")
            for i in range(n):
                body = {"value": i * 0.5, "header": {"stamp": {"sec": 7, "nanosec": i}},
                        "tags": ["a", {"deep": i}]}
                writer.add_message(cid, log_time=offset_ns + 1_000 + i * 10,
                                   publish_time=0, data=json.dumps(body).encode())
        writer.finish()


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_generated_ros1(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "gen.bag"
    write_ros1(path, compression)
    ref = rosbags_messages(path)
    with open_recording(path) as rec:
        assert rec.format == "ros1"
        ours = list(rec.messages())
    assert len(ours) == len(ref) == 60
    for m, (topic, t, data) in zip(ours, ref, strict=True):
        assert (m.topic, m.log_time_ns) == (topic, t)
        same(m.data, data, topic)
    assert ours[0].data.header.seq == 0
    assert ours[2].data.header.seq == 1


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_generated_ros2(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "bag"
    write_ros2(path, storage)
    ref = rosbags_messages(path)
    with open_recording(path) as rec:
        assert rec.format == ("ros2-sqlite3" if storage == "sqlite3" else "ros2-mcap")
        ours = list(rec.messages())
    assert len(ours) == len(ref) == 60
    for m, (topic, t, data) in zip(ours, ref, strict=True):
        assert (m.topic, m.log_time_ns) == (topic, t)
        same(m.data, data, topic)
    # A single storage file opens too.
    single = next(p for p in path.iterdir() if p.suffix in {".db3", ".mcap"})
    with open_recording(single) as rec:
        assert rec.message_count == 60


@pytest.mark.parametrize("profile", ["ros2", "ros1"])
def test_generated_bare_mcap(tmp_path: Path, profile: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path / "gen.mcap"
    write_mcap(path, profile)
    store = get_typestore(Stores.ROS1_NOETIC if profile == "ros1" else Stores.ROS2_HUMBLE)
    with open_recording(path) as rec:
        assert rec.topic("/scan").count == 30
        assert rec.topic("/scan").msgtype == "sensor_msgs/msg/LaserScan"
        msgs = list(rec.messages())
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
    scans = [m for m in msgs if m.topic == "/scan"]
    for i, m in enumerate(scans):
        same(m.data, _scan(store, i), f"scan {i}")
    odoms = [m for m in msgs if m.topic == "/odom"]
    for i, m in enumerate(odoms):
        same(m.data, _odom(store, i), f"odom {i}")
        assert m.stamp_ns == 100 * 10**9 + i * 1000


def test_json_mcap(tmp_path: Path) -> None:
    path = tmp_path / "j.mcap"
    write_mcap(path, "json", n=5)
    with open_recording(path) as rec:
        msgs = list(rec.messages())
        assert rec.topic("/json").encoding == "json"
    assert [m.data.value for m in msgs] == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert msgs[3].data.tags[1].deep == 3
    assert msgs[3].stamp_ns == 7 * 10**9 + 3


def test_time_range_and_topic_selection(tmp_path: Path) -> None:
    path = tmp_path / "gen.mcap"
    write_mcap(path, "ros2", n=100, chunk_size=2048)
    with open_recording(path) as rec:
        sel = list(rec.messages(topics=["/scan"], start=1_200, end=1_300))
        assert [m.log_time_ns for m in sel] == list(range(1_200, 1_300, 10))
        with pytest.raises(TopicNotFoundError, match="/nope"):
            list(rec.messages(topics=["/nope"]))


def test_several_files_merge_into_one_timeline(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.bag"
    write_mcap(a, "ros2", n=20)
    write_ros1(b, "lz4", n=20)
    with open_recording([a, b]) as rec:
        assert rec.topic("/scan").count == 40
        assert rec.format == "mcap+ros1"
        times = [m.log_time_ns for m in rec.messages()]
    assert len(times) == 80
    assert times == sorted(times)


def test_overlapping_chunks_are_merged_in_time_order(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "o.mcap"
    with path.open("wb") as f:
        writer = Writer(f, chunk_size=200)
        writer.start(profile="", library="test")
        sid = writer.register_schema(name="S", encoding="jsonschema", data=b"{}")
        cid = writer.register_channel(topic="/x", schema_id=sid, message_encoding="json")
        # Written out of order, so chunks overlap in time.
        for i in [5, 1, 9, 3, 7, 2, 8, 0, 6, 4] * 3:
            writer.add_message(cid, log_time=i, publish_time=i, data=json.dumps({"i": i}).encode())
        writer.finish()
    with open_recording(path) as rec:
        times = [m.log_time_ns for m in rec.messages()]
    assert times == sorted(times)
    assert len(times) == 30


# -- bad input ------------------------------------------------------------------------------


def test_missing_random_empty(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such file"):
        open_recording(tmp_path / "missing.bag")
    rnd = tmp_path / "random.bin"
    rnd.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(RecordingError, match="unknown recording format") as err:
        open_recording(rnd)
    assert str(rnd) in str(err.value)
    empty = tmp_path / "empty.mcap"
    empty.touch()
    with pytest.raises(RecordingError, match="empty file"):
        open_recording(empty)
    notbag = tmp_path / "dir"
    notbag.mkdir()
    with pytest.raises(RecordingError, match="no ROS2 storage files"):
        open_recording(notbag)


def test_truncated_mcap_and_salvage(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    write_mcap(full, "ros2", n=200, chunk_size=4096)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(RecordingError, match="truncated") as err:
        open_recording(cut)
    assert str(cut) in str(err.value)
    with open_recording(cut, salvage=True) as rec:
        msgs = list(rec.messages())
        (report,) = rec.salvage_reports
    assert 0 < len(msgs) < 400
    assert report.damaged
    assert report.skipped_bytes > 0
    # Every salvaged message is intact and equals the full file's.
    with open_recording(full) as rec:
        ref = {m.log_time_ns: m for m in rec.messages()}
    for m in msgs:
        np.testing.assert_array_equal(
            getattr(m.data, "ranges", np.zeros(0)), getattr(ref[m.log_time_ns].data, "ranges",
                                                            np.zeros(0)))


def test_corrupted_mcap_chunk_crc(tmp_path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "c.mcap"
    with path.open("wb") as f:
        writer = Writer(f, chunk_size=1024, compression=CompressionType.NONE)
        writer.start(profile="", library="test")
        sid = writer.register_schema(name="S", encoding="jsonschema", data=b"{}")
        cid = writer.register_channel(topic="/x", schema_id=sid, message_encoding="json")
        for i in range(200):
            writer.add_message(cid, log_time=i, publish_time=i,
                               data=json.dumps({"value": i}).encode())
        writer.finish()
    raw = bytearray(path.read_bytes())
    pos = raw.index(b'{"value": 50}')
    raw[pos + 10] = ord("9")
    path.write_bytes(bytes(raw))
    with open_recording(path) as rec, pytest.raises(RecordingError, match="CRC") as err:
        list(rec.messages())
    assert "at byte" in str(err.value)
    # Salvage keeps the chunk as its records parse: the CRC cannot say which bytes changed,
    # and every other message of the chunk is intact. The report says so; nothing is skipped.
    with open_recording(path, salvage=True) as rec:
        values = [m.data.value for m in rec.messages()]
        (report,) = rec.salvage_reports
    assert values == [90 if i == 50 else i for i in range(200)]
    assert report.skipped_records == 0
    assert report.damaged
    assert "CRC" in report.reason


def test_truncated_ros1_and_salvage(tmp_path: Path) -> None:
    full = tmp_path / "full.bag"
    write_ros1(full, "none", n=400)
    data = full.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="index is missing or damaged"):
        open_recording(cut)
    with open_recording(cut, salvage=True) as rec:
        msgs = list(rec.messages())
        (report,) = rec.salvage_reports
        assert rec.topic("/scan").count == sum(m.topic == "/scan" for m in msgs)
    assert 0 < len(msgs) < 800
    assert report.skipped_bytes > 0
    ref = {(m.topic, m.log_time_ns): m.data for m in open_recording(full).messages()}
    for m in msgs:
        same(m.data, ref[(m.topic, m.log_time_ns)], m.topic)


def test_missing_schema_names_topic(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "noschema.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="test")
        cid = writer.register_channel(topic="/custom", schema_id=0, message_encoding="cdr")
        writer.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00abcd")
        writer.finish()
    with open_recording(path) as rec, pytest.raises(RecordingError, match=r"/custom.*schema"):
        list(rec.messages())


def test_nothing_written_next_to_recording(shared_dir: Path, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(shared_dir / "ros2" / "rosbag2_talker_sqlite3", bag)
    before = sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in bag.iterdir())
    with open_recording(bag) as rec:
        list(rec.messages())
    after = sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in bag.iterdir())
    assert before == after


def test_vision_msgs_views_equal_rosbags(tmp_path: Path) -> None:
    from replay.sources.views import Detection2DArrayView, Detection3DArrayView
    from replay.sources.writer import McapWriter

    path = tmp_path / "det.mcap"
    with McapWriter(path, profile="ros2") as writer:
        store = writer.typestore
        t = store.types
        writer.add_topic("/det2d", "vision_msgs/msg/Detection2DArray")
        writer.add_topic("/det3d", "vision_msgs/msg/Detection3DArray")
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.5, w=0.5),
        )
        hyp = t["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id="car", score=0.75),
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                          covariance=np.arange(36.0)),
        )
        sent = []
        for i in range(4):
            header = _header(store, seq=0, sec=5, nanosec=i, frame_id="cam")
            d2 = [t["vision_msgs/msg/Detection2D"](
                header=header, results=[hyp] * (k % 2 + 1),
                bbox=t["vision_msgs/msg/BoundingBox2D"](
                    center=t["vision_msgs/msg/Pose2D"](
                        position=t["vision_msgs/msg/Point2D"](x=10.0 * k, y=20.0), theta=0.1),
                    size_x=4.0, size_y=6.0),
                id=f"track{k}") for k in range(i)]
            d3 = [t["vision_msgs/msg/Detection3D"](
                header=header, results=[hyp],
                bbox=t["vision_msgs/msg/BoundingBox3D"](
                    center=pose, size=t["geometry_msgs/msg/Vector3"](x=4.0, y=2.0, z=1.5)),
                id=str(k)) for k in range(i)]
            m2 = t["vision_msgs/msg/Detection2DArray"](header=header, detections=d2)
            m3 = t["vision_msgs/msg/Detection3DArray"](header=header, detections=d3)
            writer.write("/det2d", 100 + i, m2)
            writer.write("/det3d", 100 + i, m3)
            sent.append((m2, m3))
    with open_recording(path) as rec:
        msgs = list(rec.messages())
    two = [m.data for m in msgs if m.topic == "/det2d"]
    three = [m.data for m in msgs if m.topic == "/det3d"]
    assert all(isinstance(d, Detection2DArrayView) for d in two)
    assert all(isinstance(d, Detection3DArrayView) for d in three)
    for (m2, m3), a, b in zip(sent, two, three, strict=True):
        same(a, m2, "det2d")
        same(b, m3, "det3d")
    np.testing.assert_array_equal(two[3].boxes_xyxy()[1], [8.0, 17.0, 12.0, 23.0])
    centers, sizes = three[2].centers_sizes()
    assert centers.shape == (2, 3) and sizes[0].tolist() == [4.0, 2.0, 1.5]


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("mode", ["file", "message"])
def test_compressed_ros2_bags(tmp_path: Path, storage: str, mode: str) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bag"
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    writer = Writer(path, version=8, storage_plugin=plugin)
    writer.set_compression(getattr(CompressionMode, mode.upper()), CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        for i in range(10):
            writer.write(conn, 1_000 + i, store.serialize_cdr(_scan(store, i), conn.msgtype))
    before = sorted(p.name for p in path.iterdir())
    with open_recording(path) as rec:
        msgs = list(rec.messages())
    assert len(msgs) == 10
    for i, m in enumerate(msgs):
        same(m.data, _scan(store, i), f"scan {i}")
    assert sorted(p.name for p in path.iterdir()) == before  # decompressed elsewhere


@pytest.mark.parametrize("chunked", [False, True])
def test_unindexed_out_of_order_mcap_is_read_in_time_order(tmp_path: Path, chunked: bool) -> None:
    """No chunk index (unchunked, or the summary left out): a sequential read must still yield
    log-time order, across records and chunks."""
    from mcap.writer import IndexType, Writer

    path = tmp_path / "u.mcap"
    times = [5, 1, 9, 3, 7, 2, 8, 0, 6, 4] * 4
    with path.open("wb") as f:
        writer = Writer(f, use_chunking=chunked, chunk_size=120, use_summary_offsets=False,
                        repeat_channels=False, repeat_schemas=False,
                        index_types=IndexType.NONE)
        writer.start(profile="", library="test")
        sid = writer.register_schema(name="S", encoding="jsonschema", data=b"{}")
        a = writer.register_channel(topic="/a", schema_id=sid, message_encoding="json")
        b = writer.register_channel(topic="/b", schema_id=sid, message_encoding="json")
        for k, t in enumerate(times):
            writer.add_message(a if k % 2 else b, log_time=t, publish_time=t,
                               data=json.dumps({"k": k}).encode())
        writer.finish()
    with open_recording(path) as rec:
        backend = rec._backends[0]
        assert not backend._indexed and not backend._sequential_sorted  # the path under test
        msgs = list(rec.messages())
        only_a = [m.data.k for m in rec.messages(topics=["/a"], start=2, end=8)]
    assert [m.log_time_ns for m in msgs] == sorted(times)
    # Stable: equal times keep file order.
    assert [m.data.k for m in msgs if m.log_time_ns == 5] == [k for k, t in enumerate(times)
                                                               if t == 5]
    assert only_a == [k for k, t in sorted(enumerate(times), key=lambda kt: kt[1])
                      if k % 2 and 2 <= t < 8]
