"""``Recording.columns`` against the per-message decode, field by field, on every shared and
shipped recording, on generated ones of every listed type (ROS1 and CDR), and on damage."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scenes import SHARED_RECORDINGS

from replay.errors import RecordingError
from replay.sources import open_recording
from replay.sources.columns import Columns, Plan, Ragged, Strings, _Block, _Msgs, _Seq, _String
from replay.sources.writer import McapWriter, Ros1BagWriter

SHIPPED = ["indoor_test.mcap", "indoor_train.mcap"]


def _leaf(obj: Any, rel: str) -> Any:
    for part in rel.split(".") if rel else ():
        obj = getattr(obj, part)
    return obj


def _compare(plan: Plan, rows: list[Any], cols: Columns, prefix: str, where: str) -> None:
    """Every column of ``plan`` against the decoded objects ``rows`` (one per column row)."""
    for op in plan.ops:
        if isinstance(op, _Block):
            for item in op.items:
                rel = item.path[len(prefix):]
                want = np.array([np.asarray(_leaf(r, rel)) for r in rows])
                got = cols.fields[item.path]
                assert got.shape[0] == len(rows), (where, item.path)
                if want.size:
                    np.testing.assert_array_equal(got, want.reshape(got.shape),
                                                  err_msg=f"{where} {item.path}")
        elif isinstance(op, _String):
            rel = op.path[len(prefix):] if op.path != prefix[:-1] else ""
            got_s = cols.fields[op.path]
            assert isinstance(got_s, Strings)
            assert got_s.to_list() == [_leaf(r, rel) for r in rows], (where, op.path)
        elif isinstance(op, _Seq):
            rel = op.path[len(prefix):]
            got_r = cols.fields[op.path]
            assert isinstance(got_r, Ragged) and len(got_r) == len(rows), (where, op.path)
            for i, r in enumerate(rows):
                value = _leaf(r, rel)
                want_a = np.frombuffer(value, np.uint8) if isinstance(value, bytes) else (
                    np.asarray(value))
                np.testing.assert_array_equal(got_r[i], want_a.reshape(-1),
                                              err_msg=f"{where} {op.path}[{i}]")
        else:
            assert isinstance(op, _Msgs)
            rel = op.path[len(prefix):]
            children = [list(_leaf(r, rel)) for r in rows]
            offsets = cols.lists[op.path]
            np.testing.assert_array_equal(np.diff(offsets), [len(c) for c in children],
                                          err_msg=f"{where} {op.path}")
            _compare(op.plan, [c for cs in children for c in cs], cols, op.path + ".", where)


WINDOW = 1500
"""A topic with more messages is compared over a window of this many (the time range cut
the same way by both readers), to keep the test fast."""


def _check_recording(path: Path) -> int:
    """Compare every CDR/ROS1 topic; returns how many topics were compared."""
    compared = 0
    with open_recording(path) as rec:
        for topic in rec.topics:
            if topic.encoding not in {"cdr", "ros1"} or not topic.count:
                continue
            start = end = None
            if topic.count > WINDOW and topic.first_ns is not None and topic.last_ns:
                span = (topic.last_ns - topic.first_ns) * WINDOW // topic.count
                start = topic.first_ns + (topic.last_ns - topic.first_ns - span) // 2
                end = start + span
            cols = rec.columns(topic.name, start, end)
            msgs = list(rec.messages([topic.name], start, end))
            where = f"{path.name} {topic.name}"
            assert len(cols) == len(msgs), where
            np.testing.assert_array_equal(cols.log_time_ns, [m.log_time_ns for m in msgs])
            np.testing.assert_array_equal(cols.stamp_ns, [m.stamp_ns for m in msgs])
            plan = _plan_of(rec, topic.name, set(cols.fields))
            _compare(plan, [m.data for m in msgs], cols, "", where)
            compared += 1
    return compared


def _plan_of(rec: Any, topic: str, paths: set[str] | None = None) -> Plan:
    """The plan the columns were read with (the first whose fields they hold)."""
    for backend, factory in zip(rec._backends, rec._decoders, strict=True):
        for ch in backend.channels:
            if ch.topic == topic:
                plans: tuple[Plan, ...] = factory.column_plans(ch)[0]
                return next((p for p in plans if paths is None or set(p.paths()) == paths),
                            plans[-1])
    raise AssertionError(topic)


@pytest.mark.parametrize("name", SHARED_RECORDINGS)
def test_columns_equal_messages_on_shared_recordings(name: str, shared_dir: Path) -> None:
    path = shared_dir / name
    compared = _check_recording(path)
    assert compared > 0 or name.startswith("mcap/keelson")


@pytest.mark.parametrize("name", SHIPPED)
def test_columns_equal_messages_on_shipped_recordings(name: str, shipped_dir: Path) -> None:
    assert _check_recording(shipped_dir / name) >= 5


# --------------------------------------------------------------------------------------------
# Every listed type, both encodings, written here


def _write_all_types(path: Path, *, ros1: bool) -> None:
    rng = np.random.default_rng(3)
    writer: Any = Ros1BagWriter(path) if ros1 else McapWriter(path, chunk_size=4096)
    t = writer.typestore.types
    real_write = writer.write

    def write(topic: str, msgtype: str, ns: int, msg: Any) -> None:
        if topic not in writer._topics:
            writer.add_topic(topic, msgtype)
        real_write(topic, ns, msg)

    writer.write = write

    def header(ns: int, frame: str) -> Any:
        stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if ros1:
            return t["std_msgs/msg/Header"](seq=ns % 1000, stamp=stamp, frame_id=frame)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec(x: float, y: float, z: float) -> Any:
        return t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def point(x: float, y: float, z: float) -> Any:
        return t["geometry_msgs/msg/Point"](x=x, y=y, z=z)

    def quat(w: float) -> Any:
        return t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sqrt(1 - w * w)), w=w)

    def pose(i: int) -> Any:
        return t["geometry_msgs/msg/Pose"](position=point(i, -i, 0.5 * i), orientation=quat(0.6))

    def cov(n: int) -> Any:
        return rng.standard_normal(n)

    with writer:
        for i in range(40):
            ns = 1_700_000_000_000_000_000 + i * 37_000_001
            frame = "f" * (i % 5)  # frame ids of every length: CDR padding differs
            beams = 5 + i % 3
            writer.write("/scan", "sensor_msgs/msg/LaserScan", ns, t["sensor_msgs/msg/LaserScan"](
                header=header(ns, frame), angle_min=-1.0, angle_max=1.0, angle_increment=0.1,
                time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=9.0,
                ranges=rng.uniform(0, 9, beams).astype(np.float32),
                intensities=rng.uniform(0, 9, i % 2 * beams).astype(np.float32)))
            fields = [t["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
                      for k, n in enumerate("xyz"[: 1 + i % 3])]
            pts = 1 + i % 4
            writer.write("/points", "sensor_msgs/msg/PointCloud2", ns,
                         t["sensor_msgs/msg/PointCloud2"](
                             header=header(ns, frame), height=1, width=pts, fields=fields,
                             is_bigendian=False, point_step=12, row_step=12 * pts,
                             data=rng.integers(0, 255, 12 * pts).astype(np.uint8),
                             is_dense=bool(i % 2)))
            writer.write("/image", "sensor_msgs/msg/Image", ns, t["sensor_msgs/msg/Image"](
                header=header(ns, frame), height=2, width=1 + i % 3, encoding="mono8"[: 1 + i % 5],
                is_bigendian=0, step=1 + i % 3,
                data=rng.integers(0, 255, 2 * (1 + i % 3)).astype(np.uint8)))
            writer.write("/jpeg", "sensor_msgs/msg/CompressedImage", ns,
                         t["sensor_msgs/msg/CompressedImage"](
                             header=header(ns, frame), format="jpeg"[: i % 4],
                             data=rng.integers(0, 255, i % 7).astype(np.uint8)))
            info_fields: dict[str, Any] = {
                "header": header(ns, frame), "height": 480, "width": 640,
                "distortion_model": "plumb_bob", "binning_x": 0, "binning_y": 0,
                "roi": t["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=1, y_offset=2, height=3, width=4, do_rectify=bool(i % 2)),
            }
            if ros1:
                info_fields.update(D=cov(i % 6), K=cov(9), R=cov(9), P=cov(12))
            else:
                info_fields.update(d=cov(i % 6), k=cov(9), r=cov(9), p=cov(12))
            writer.write("/camera_info", "sensor_msgs/msg/CameraInfo", ns,
                         t["sensor_msgs/msg/CameraInfo"](**info_fields))
            writer.write("/imu", "sensor_msgs/msg/Imu", ns, t["sensor_msgs/msg/Imu"](
                header=header(ns, frame), orientation=quat(0.8), orientation_covariance=cov(9),
                angular_velocity=vec(1, 2, 3), angular_velocity_covariance=cov(9),
                linear_acceleration=vec(4, 5, 6), linear_acceleration_covariance=cov(9)))
            writer.write("/odom", "nav_msgs/msg/Odometry", ns, t["nav_msgs/msg/Odometry"](
                header=header(ns, "odom"), child_frame_id="base"[: i % 5],
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose(i), covariance=cov(36)),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](linear=vec(i, 0, 0), angular=vec(0, 0, 1)),
                    covariance=cov(36))))
            writer.write("/pose", "geometry_msgs/msg/PoseStamped", ns,
                         t["geometry_msgs/msg/PoseStamped"](header=header(ns, frame), pose=pose(i)))
            transforms = [
                t["geometry_msgs/msg/TransformStamped"](
                    header=header(ns + k, "map"[: k + 1]),
                    child_frame_id=f"c{k}" + "x" * (i % 3),
                    transform=t["geometry_msgs/msg/Transform"](translation=vec(k, i, 0),
                                                               rotation=quat(0.6)))
                for k in range(i % 4)
            ]
            writer.write("/tf", "tf2_msgs/msg/TFMessage", ns,
                         t["tf2_msgs/msg/TFMessage"](transforms=transforms))
            writer.write("/range", "sensor_msgs/msg/Range", ns, t["sensor_msgs/msg/Range"](
                header=header(ns, frame), radiation_type=i % 2, field_of_view=0.5,
                min_range=0.1, max_range=4.0, range=float(i) / 10))
            writer.write("/fix", "sensor_msgs/msg/NavSatFix", ns, t["sensor_msgs/msg/NavSatFix"](
                header=header(ns, frame),
                status=t["sensor_msgs/msg/NavSatStatus"](status=i % 3 - 1, service=1),
                latitude=48.1 + i, longitude=11.5, altitude=500.0,
                position_covariance=cov(9), position_covariance_type=i % 4))
            if not ros1:
                _write_detections(writer, t, ns, i, header(ns, frame), pose, cov)


def _write_detections(writer: Any, t: Any, ns: int, i: int, head: Any, pose: Any,
                      cov: Any) -> None:
    def results(n: int) -> list[Any]:
        return [t["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id="car"[: k + 1],
                                                             score=0.1 * k),
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose(k), covariance=cov(36)))
            for k in range(n)]

    dets2 = [t["vision_msgs/msg/Detection2D"](
        header=head, results=results(k % 3),
        bbox=t["vision_msgs/msg/BoundingBox2D"](
            center=t["vision_msgs/msg/Pose2D"](
                position=t["vision_msgs/msg/Point2D"](x=k, y=2.0 * k), theta=0.1),
            size_x=3.0, size_y=4.0),
        id=str(k) * (i % 3)) for k in range(i % 4)]
    writer.write("/det2d", "vision_msgs/msg/Detection2DArray", ns,
                 t["vision_msgs/msg/Detection2DArray"](header=head, detections=dets2))
    dets3 = [t["vision_msgs/msg/Detection3D"](
        header=head, results=results(k % 2),
        bbox=t["vision_msgs/msg/BoundingBox3D"](
            center=pose(k), size=t["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0)),
        id="d" * k) for k in range(i % 3)]
    writer.write("/det3d", "vision_msgs/msg/Detection3DArray", ns,
                 t["vision_msgs/msg/Detection3DArray"](header=head, detections=dets3))


@pytest.mark.parametrize("ros1", [False, True], ids=["cdr", "ros1"])
def test_columns_equal_messages_for_every_listed_type(ros1: bool, tmp_path: Path) -> None:
    path = tmp_path / ("all.bag" if ros1 else "all.mcap")
    _write_all_types(path, ros1=ros1)
    assert _check_recording(path) == (11 if ros1 else 13)


def test_batches_are_chunks_and_ranges_cut_like_messages(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    _write_all_types(path, ros1=False)
    with open_recording(path) as rec:
        every = rec.columns("/odom")
        lo, hi = int(every.log_time_ns[5]), int(every.log_time_ns[30])
        part = rec.columns("/odom", lo, hi)
        want = [m.log_time_ns for m in rec.messages(["/odom"], lo, hi)]
        np.testing.assert_array_equal(part.log_time_ns, want)
        np.testing.assert_array_equal(part["pose.pose.position.x"],
                                      every["pose.pose.position.x"][5:30])
        assert sum(len(b) for b in rec.batches("/odom")) == 40
        for topic in ("/odom", "/tf", "/det3d", "/points"):
            none = rec.columns(topic, 0, 1)  # before the recording: no message
            assert len(none) == 0 and set(none.fields) == set(rec.columns(topic).fields)
        assert none["fields.name"].to_list() == [] and none["data"].as_2d() is not None


def test_a_damaged_message_is_named(tmp_path: Path) -> None:
    from replay.sources.columns import Batch, decode_batch

    path = tmp_path / "all.mcap"
    _write_all_types(path, ros1=False)
    with open_recording(path) as rec:
        plan = _plan_of(rec, "/scan")
        raws = [bytes(r.data) for r in rec.raw_messages(["/scan"])][:3]
    raws[1] = raws[1][:30]  # cut inside the ranges
    buf = b"".join(raws)
    ends = np.cumsum([len(r) for r in raws])
    batch = Batch(buf=buf, starts=ends - [len(r) for r in raws], ends=ends,
                  log_time_ns=np.arange(3, dtype=np.int64))
    from replay.sources.columns import ColumnDecodeError

    with pytest.raises(ColumnDecodeError) as info:
        decode_batch(plan, batch, cdr=True, topic="/scan")
    assert info.value.message == 1


def test_json_topics_are_refused_in_one_line(tmp_path: Path) -> None:
    from scenes import write_json_mcap

    path = write_json_mcap(tmp_path / "j.mcap")
    with open_recording(path) as rec:
        topic = rec.topics[0].name
        with pytest.raises(RecordingError, match="columns read CDR and ROS1 messages only"):
            rec.columns(topic)
