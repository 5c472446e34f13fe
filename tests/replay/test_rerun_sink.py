"""The Rerun sink: real recordings into ``.rrd`` files, verified with ``rerun rrd verify`` and
read back with ``rerun.chunk.RrdReader``."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from rrd_helpers import assert_verifies, load_rrd

from replay.products import (
    Boxes2D,
    Boxes3D,
    Grid,
    Points,
    Pose,
    RangeReading,
    Scalars,
    Scan,
    Text,
)
from replay.rerun_sink import (
    RerunSink,
    RerunSinkError,
    frame_entity,
    topic_entity,
)
from replay.sources.base import Message

pytestmark = pytest.mark.shared

OKO = ("indoor", "oko_slam_real_data_lidarandodom1.bag")
ROS_NUMPY = ("ros1", "ros_numpy_test.bag")
SONAR = ("indoor", "ica_sonar_filter_test.bag")


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _header_stamp_ns(data: Any, log_time_ns: int) -> int:
    header = getattr(data, "header", None)
    if header is None:
        return log_time_ns
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_bag(path: Path) -> Iterator[Message]:
    """Messages decoded by rosbags itself, wrapped like the project's readers wrap them."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        for conn, log_time_ns, raw in reader.messages():
            data = reader.deserialize(raw, conn.msgtype)
            yield Message(
                topic=conn.topic,
                msgtype=conn.msgtype,
                log_time_ns=log_time_ns,
                stamp_ns=_header_stamp_ns(data, log_time_ns),
                data=data,
            )


# --------------------------------------------------------------------------------------------
# real recordings
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=[1, 64], ids=["each-message", "batched"])
def oko_rrd(
    request: pytest.FixtureRequest, shared_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, list[Message]]:
    """The oko bag logged message by message (as for a live viewer) and in batches."""
    messages = list(read_bag(shared_dir.joinpath(*OKO)))
    path = tmp_path_factory.mktemp("rrd") / "oko.rrd"
    with RerunSink(rrd_path=path, recording_id="oko", batch_rows=request.param) as sink:
        frame = -1
        for msg in messages:
            if msg.topic == "/scan":
                frame += 1
                sink.set_frame(frame, stamp_ns=msg.stamp_ns, log_time_ns=msg.log_time_ns)
            assert sink.log_message(msg)
        sink.send_blueprint()
        assert sink.tf_frames == {"base_link": "odom"}
    return path, messages


def test_oko_rrd_verifies(oko_rrd: tuple[Path, list[Message]]) -> None:
    assert_verifies(oko_rrd[0])


def test_oko_scans_in_their_sensor_frame(oko_rrd: tuple[Path, list[Message]]) -> None:
    path, messages = oko_rrd
    scans = [m for m in messages if m.topic == "/scan"]
    data = load_rrd(path)
    scan = data[f"/{topic_entity('/scan')}"]
    assert scan.timelines == {"log_time", "stamp", "frame"}
    assert scan.rows("CoordinateFrame:frame") == [["base_scan"]]
    positions = scan.rows("Points3D:positions")
    assert len(positions) == len(scans) == 291

    # Every scan at its own stamp and log time, as nanosecond timestamps.
    stamps = scan.times_of("Points3D:positions", "stamp")
    log_times = scan.times_of("Points3D:positions", "log_time")
    frames = scan.times_of("Points3D:positions", "frame")
    assert stamps == [m.stamp_ns for m in scans]
    assert log_times == [m.log_time_ns for m in scans]
    assert frames == list(range(len(scans)))

    # The first scan's points are its valid beams in the scan frame.
    first = scans[0].data
    r = np.asarray(first.ranges, dtype=np.float64)
    a = first.angle_min + first.angle_increment * np.arange(r.size)
    ok = np.isfinite(r) & (r >= first.range_min) & (r <= first.range_max)
    got = np.asarray(positions[0], dtype=np.float64)
    assert got.shape == (int(ok.sum()), 3)
    np.testing.assert_allclose(got[:, 0], r[ok] * np.cos(a[ok]), atol=1e-5)
    np.testing.assert_allclose(got[:, 1], r[ok] * np.sin(a[ok]), atol=1e-5)
    np.testing.assert_array_equal(got[:, 2], 0.0)


def test_oko_tf_tree(oko_rrd: tuple[Path, list[Message]]) -> None:
    path, messages = oko_rrd
    transforms = [t for m in messages if m.topic == "/tf" for t in m.data.transforms]
    data = load_rrd(path)
    tf = data[f"/{frame_entity('base_link')}"]
    assert {"log_time", "stamp", "frame"} <= tf.timelines
    assert set(tf.rows("Transform3D:parent_frame")[0]) == {"odom"}
    parents = {p for row in tf.rows("Transform3D:parent_frame") for p in row}
    children = {c for row in tf.rows("Transform3D:child_frame") for c in row}
    assert (parents, children) == ({"odom"}, {"base_link"})
    translations = tf.rows("Transform3D:translation")
    assert len(translations) == len(transforms)
    last = transforms[-1].transform.translation
    np.testing.assert_allclose(translations[-1][0], [last.x, last.y, last.z], atol=1e-6)
    stamps = tf.times_of("Transform3D:translation", "stamp")
    assert stamps == [
        t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec for t in transforms
    ]
    # The root of the tree hangs below the entity root, statically.
    root = data["/tf_roots/odom"]
    assert root.static["Transform3D:parent_frame"] == [["tf#/"]]
    assert root.static["Transform3D:child_frame"] == [["odom"]]


def test_oko_odometry_and_twist_series(oko_rrd: tuple[Path, list[Message]]) -> None:
    path, messages = oko_rrd
    odom = [m for m in messages if m.topic == "/odom"]
    data = load_rrd(path)
    pose = data["/topics/odom"]
    assert pose.rows("CoordinateFrame:frame") == [["odom"]]
    assert len(pose.rows("Points3D:positions")) == len(odom)
    p = odom[-1].data.pose.pose.position
    np.testing.assert_allclose(pose.rows("Points3D:positions")[-1][0], [p.x, p.y, p.z], atol=1e-6)
    linear = data["/topics/odom/twist_linear_m_s"]
    angular = data["/topics/odom/twist_angular_rad_s"]
    rows = linear.rows("Scalars:scalars")
    assert len(rows) == len(angular.rows("Scalars:scalars")) == len(odom)
    tw = odom[-1].data.twist.twist
    np.testing.assert_allclose(rows[-1], [tw.linear.x, tw.linear.y, tw.linear.z], atol=1e-9)
    np.testing.assert_allclose(angular.rows("Scalars:scalars")[-1],
                               [tw.angular.x, tw.angular.y, tw.angular.z], atol=1e-9)
    # Metres per second and radians per second in their own plots, each named by topic
    assert linear.static["SeriesLines:names"] == [["odom vx", "odom vy", "odom vz"]]
    assert angular.static["SeriesLines:names"] == [["odom wx", "odom wy", "odom wz"]]
    colors = linear.static["SeriesLines:colors"][0] + angular.static["SeriesLines:colors"][0]
    assert len(set(colors)) == 6  # no two lines share a hue
    assert {"log_time", "stamp"} <= linear.timelines
    # The path grows one segment per message after the first
    assert len(data["/topics/odom/trajectory"].rows("LineStrips3D:strips")) == len(odom) - 1


def test_oko_blueprint_is_saved(oko_rrd: tuple[Path, list[Message]]) -> None:
    import rerun as rr

    assert len(rr.chunk.RrdReader(oko_rrd[0]).blueprints()) == 1


def test_images_clouds_and_grid(shared_dir: Path, tmp_path: Path) -> None:
    messages = {m.topic: m for m in read_bag(shared_dir.joinpath(*ROS_NUMPY))}
    path = tmp_path / "ros_numpy.rrd"
    with RerunSink(rrd_path=path) as sink:
        logged = {t: sink.log_message(m) for t, m in messages.items()}
    assert logged == {
        "/image": True,
        "/pointcloud": True,
        "/occupancygrid": True,
        "/compressedimage": True,
        "/vector3": True,  # the geometry primitives: numbers as series, points and poses
        "/point": True,
        "/quaternion": True,
        "/transform": True,
        "/pose": True,
    }
    assert_verifies(path)
    data = load_rrd(path)
    v = messages["/vector3"].data
    assert data["/topics/vector3/values"].rows("Scalars:scalars") == [[v.x, v.y, v.z]]
    assert data["/topics/vector3/values"].static["SeriesLines:names"] == [
        ["vector3 x", "vector3 y", "vector3 z"]]
    p = messages["/point"].data
    np.testing.assert_allclose(data["/topics/point"].rows("Points3D:positions")[0],
                               [[p.x, p.y, p.z]])  # fmt: skip
    pose = messages["/pose"].data.position
    np.testing.assert_allclose(data["/topics/pose"].rows("Points3D:positions")[0],
                               [[pose.x, pose.y, pose.z]])  # fmt: skip

    # Image rgb8 360x240: the buffer holds the pixels row by row.
    img = messages["/image"].data
    image = data["/topics/image"]
    fmt = image.rows("Image:format")[0][0]
    assert (fmt["width"], fmt["height"]) == (360, 240)
    buffer = np.asarray(image.rows("Image:buffer")[0][0], dtype=np.uint8)
    np.testing.assert_array_equal(buffer, np.asarray(img.data, dtype=np.uint8))

    # CompressedImage png → EncodedImage with the same bytes.
    enc = data["/topics/compressedimage"]
    assert enc.rows("EncodedImage:media_type") == [["image/png"]]
    blob = bytes(np.asarray(enc.rows("EncodedImage:blob")[0][0], dtype=np.uint8))
    assert blob == np.asarray(messages["/compressedimage"].data.data, dtype=np.uint8).tobytes()

    # PointCloud2 x,y,z,r,g,b: points and colours decoded field by field.
    cloud = messages["/pointcloud"].data
    raw = np.asarray(cloud.data, dtype=np.uint8).tobytes()
    offsets = {f.name: (f.offset, f.datatype) for f in cloud.fields}
    n = cloud.width * cloud.height

    def column(name: str) -> np.ndarray[Any, Any]:
        offset, datatype = offsets[name]
        dtype = {7: np.float32, 8: np.float64, 2: np.uint8}[datatype]
        return np.ndarray(shape=(n,), dtype=dtype, buffer=raw, offset=offset,
                          strides=(cloud.point_step,))

    expected_xyz = np.stack([column("x"), column("y"), column("z")], axis=-1)
    pts = data["/topics/pointcloud"]
    got = np.asarray(pts.rows("Points3D:positions")[0], dtype=np.float32)
    np.testing.assert_allclose(got, expected_xyz[np.isfinite(expected_xyz).all(axis=1)])
    colors = np.asarray(pts.rows("Points3D:colors")[0], dtype=np.uint64)
    rgb = np.stack([column("r"), column("g"), column("b")], axis=-1).astype(np.uint64)
    packed = (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | 255
    np.testing.assert_array_equal(colors, packed)
    assert "CoordinateFrame:frame" not in pts.temporal  # empty frame_id: implicit frame

    # OccupancyGrid 30x30 → a 30x30 grey image; resolution 0 → no plane.
    grid = data["/topics/occupancygrid"]
    gfmt = grid.rows("Image:format")[0][0]
    assert (gfmt["width"], gfmt["height"]) == (30, 30)
    assert "/topics/occupancygrid/plane" not in data


def test_sonar_ranges_as_scalars_and_cones(shared_dir: Path, tmp_path: Path) -> None:
    messages = list(read_bag(shared_dir.joinpath(*SONAR)))
    path = tmp_path / "sonar.rrd"
    with RerunSink(rrd_path=path) as sink:
        for i, msg in enumerate(messages):
            sink.set_frame(i // 3, stamp_ns=msg.stamp_ns, log_time_ns=msg.log_time_ns)
            sink.log_message(msg)
    assert_verifies(path)
    data = load_rrd(path)
    for side in ("m", "r1", "l1"):
        topic = f"/water_uavcan_master/ultrasonic_{side}"
        mine = [m for m in messages if m.topic == topic]
        entity = data[f"/{topic_entity(topic)}"]
        assert entity.rows("CoordinateFrame:frame") == [[f"ultrasonic_{side}"]]
        scalars = data[f"/{topic_entity(topic)}/range_m"].rows("Scalars:scalars")
        assert len(scalars) == len(mine) == 199
        valid = [m.data.min_range <= m.data.range <= m.data.max_range for m in mine]
        cones = entity.rows("Mesh3D:vertex_positions")
        # one cone per reading; an invalid one collapses to its apex (nothing drawn)
        assert len(cones) == len(mine)
        for value, msg, ok, cone in zip(scalars, mine, valid, cones, strict=True):
            extent = np.abs(np.asarray(cone, dtype=np.float64)).max()
            if ok:
                assert value[0] == pytest.approx(msg.data.range, rel=1e-6)
                np.testing.assert_allclose(np.asarray(cone)[1:, 0], msg.data.range, rtol=1e-6)
            else:
                assert math.isnan(value[0]) and extent == 0.0
        # the triangles and colour are static, once
        assert len(entity.static["Mesh3D:triangle_indices"]) == 1
        assert entity.static["Mesh3D:albedo_factor"] == [[0x50A0FF6E]]
    # ultrasonic_l1 reports inf throughout: every cone collapsed
    l1 = data["/topics/water_uavcan_master/ultrasonic_l1"].rows("Mesh3D:vertex_positions")
    assert l1 and all(np.abs(np.asarray(c)).max() == 0.0 for c in l1)


# --------------------------------------------------------------------------------------------
# products, series, prefixes
# --------------------------------------------------------------------------------------------


def _products(stamp_ns: int) -> dict[str, object]:
    return {
        "scan": Scan(stamp_ns=stamp_ns, frame_id="laser", angle_min_rad=0.0,
                     angle_increment_rad=math.pi / 2,
                     ranges_m=np.array([1.0, np.nan, 2.0, np.inf], dtype=np.float32),
                     range_min_m=0.1, range_max_m=5.0),
        "range": RangeReading(stamp_ns=stamp_ns, frame_id="sonar", range_m=0.5,
                              field_of_view_rad=0.5, min_range_m=0.05, max_range_m=2.0),
        "points": Points(stamp_ns=stamp_ns, frame_id="lidar",
                         points=np.array([[1, 2, 3], [4, 5, 6]], dtype=np.float32),
                         colors=np.array([[255, 0, 0], [0, 255, 0]], dtype=np.uint8)),
        "grid": Grid(stamp_ns=stamp_ns, frame_id="map", resolution_m=0.5,
                     origin_xy_m=(-1.0, -2.0),
                     probability=np.array([[0.0, 1.0, np.nan], [0.5, 0.0, 0.0]],
                                          dtype=np.float32)),
        "boxes2d": Boxes2D(stamp_ns=stamp_ns, frame_id="camera",
                           xyxy=np.array([[10.0, 20.0, 30.0, 60.0]]),
                           ids=np.array([7]), labels=("person",),
                           scores=np.array([0.9]), ranges_m=np.array([3.5])),
        "boxes3d": Boxes3D(stamp_ns=stamp_ns, frame_id="base_link",
                           centers_m=np.array([[1.0, 2.0, 0.5]]),
                           sizes_m=np.array([[4.0, 2.0, 1.0]]),
                           yaw_rad=np.array([math.pi / 2])),
        "pose": Pose(stamp_ns=stamp_ns, frame_id="map", child_frame_id="base_link",
                     translation_m=(1.0, 2.0, 0.0),
                     rotation_xyzw=(0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))),
        "scalars": Scalars(stamp_ns=stamp_ns, values={"error_m": 0.25, "count": 3.0}),
        "text": Text(stamp_ns=stamp_ns, text="hello", level="WARN"),
    }


def test_every_product_type(tmp_path: Path) -> None:
    path = tmp_path / "products.rrd"
    stamp = 1_700_000_000_000_000_000
    with RerunSink(rrd_path=path, prefix="strategies/rule") as sink:
        sink.set_frame(4, stamp_ns=stamp, log_time_ns=stamp + 1000)
        for entity, product in _products(stamp).items():
            sink.log_product(entity, product, frame_index=4, stamp_ns=stamp)
        counts = sink.counts
    assert counts == {
        "Scan": 1, "RangeReading": 1, "Points": 1, "Grid": 1, "Boxes2D": 1, "Boxes3D": 1,
        "Pose": 1, "Scalars": 1, "Text": 1,
    }
    assert_verifies(path)
    data = load_rrd(path)
    base = "/strategies/rule"

    scan = data[f"{base}/scan"]
    assert scan.rows("CoordinateFrame:frame") == [["laser"]]
    np.testing.assert_allclose(scan.rows("Points3D:positions")[0], [[1, 0, 0], [-2, 0, 0]],
                               atol=1e-6)
    assert scan.timelines == {"log_time", "stamp", "frame"}
    assert scan.times_of("Points3D:positions", "frame") == [4]
    assert scan.times_of("Points3D:positions", "log_time") == [stamp + 1000]

    assert data[f"{base}/range/range_m"].rows("Scalars:scalars") == [[0.5]]
    cone = np.asarray(data[f"{base}/range"].rows("Mesh3D:vertex_positions")[0])
    np.testing.assert_allclose(cone[1:, 0], 0.5, rtol=1e-6)
    np.testing.assert_allclose(np.hypot(cone[1:, 1], cone[1:, 2]), 0.5 * math.tan(0.25),
                               rtol=1e-5)

    pts = data[f"{base}/points"]
    np.testing.assert_allclose(pts.rows("Points3D:positions")[0], [[1, 2, 3], [4, 5, 6]])
    assert pts.rows("Points3D:colors")[0] == [0xFF0000FF, 0x00FF00FF]

    grid = data[f"{base}/grid"]
    fmt = grid.rows("Image:format")[0][0]
    assert (fmt["width"], fmt["height"]) == (3, 2)
    # north up: the image's first row is the grid's last row
    assert list(grid.rows("Image:buffer")[0][0]) == [127, 255, 255, 255, 0, 205]
    plane = data[f"{base}/grid/plane"]
    assert plane.rows("CoordinateFrame:frame") == [["map"]]
    np.testing.assert_allclose(
        np.asarray(plane.rows("Mesh3D:vertex_positions")[0], dtype=float),
        np.array([[-1, -2, 0], [0.5, -2, 0], [0.5, -1, 0], [-1, -1, 0]], dtype=float),
    )

    b2 = data[f"{base}/boxes2d"]
    np.testing.assert_allclose(b2.rows("Boxes2D:half_sizes")[0], [[10.0, 20.0]])
    np.testing.assert_allclose(b2.rows("Boxes2D:centers")[0], [[20.0, 40.0]])
    assert b2.rows("Boxes2D:labels") == [["person #7 0.90 3.50 m"]]

    b3 = data[f"{base}/boxes3d"]
    assert b3.rows("CoordinateFrame:frame") == [["base_link"]]
    np.testing.assert_allclose(b3.rows("Boxes3D:half_sizes")[0], [[2.0, 1.0, 0.5]])
    np.testing.assert_allclose(b3.rows("Boxes3D:quaternions")[0],
                               [[0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)]],
                               atol=1e-6)

    pose = data[f"{base}/pose"]
    assert pose.rows("CoordinateFrame:frame") == [["map"]]
    np.testing.assert_allclose(pose.rows("Arrows3D:vectors")[0], [[0.0, 0.3, 0.0]], atol=1e-6)

    assert data[f"{base}/scalars/error_m"].rows("Scalars:scalars") == [[0.25]]
    assert data[f"{base}/scalars/count"].rows("Scalars:scalars") == [[3.0]]
    text = data[f"{base}/text"]
    assert (text.rows("TextLog:text"), text.rows("TextLog:level")) == ([["hello"]], [["WARN"]])


def test_series_with_send_columns_and_scoped_strategies(tmp_path: Path) -> None:
    path = tmp_path / "series.rrd"
    stamps = 1_000_000_000 + np.arange(50, dtype=np.int64) * 100_000_000
    errors = np.linspace(0.0, 1.0, 50)
    with RerunSink(rrd_path=path) as sink:
        for name in ("ekf", "rule"):
            scoped = sink.scoped(f"strategies/{name}")
            assert scoped.prefix == f"strategies/{name}"
            scoped.log_series("error_m", stamps, errors * (2 if name == "rule" else 1),
                              frame_indices=np.arange(50), names=("error",))
            scoped.log_product("pose", _products(int(stamps[0]))["pose"], frame_index=0,
                               stamp_ns=int(stamps[0]))
        sink.send_blueprint(strategies=("ekf", "rule"))
    assert_verifies(path)
    data = load_rrd(path)
    for name, factor in (("ekf", 1), ("rule", 2)):
        series = data[f"/strategies/{name}/error_m"]
        got = np.asarray([row[0] for row in series.rows("Scalars:scalars")], dtype=float)
        np.testing.assert_allclose(got, errors * factor)
        assert series.timelines == {"stamp", "frame"}
        assert series.times_of("Scalars:scalars", "frame") == list(range(50))
        assert f"/strategies/{name}/pose" in data


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(RerunSinkError, match="no output"):
        RerunSink()
    with pytest.raises(RerunSinkError, match="does not exist"):
        RerunSink(rrd_path=tmp_path / "missing" / "x.rrd")
    with RerunSink(rrd_path=tmp_path / "e.rrd") as sink:
        with pytest.raises(RerunSinkError, match="cannot log a product of type int"):
            sink.log_product("x", 3, frame_index=None, stamp_ns=0)
        bad = SimpleNamespace(header=SimpleNamespace(frame_id="cam"), height=1, width=1,
                              encoding="yuv422", is_bigendian=0, step=2, data=b"ab")
        with pytest.raises(RerunSinkError, match="yuv422"):
            sink.log_message(Message(topic="/cam", msgtype="sensor_msgs/msg/Image",
                                     log_time_ns=0, stamp_ns=0, data=bad))
        with pytest.raises(RerunSinkError, match="2 times"):
            sink.log_series("s", [0, 1], [1.0, 2.0, 3.0])
        with pytest.raises(RerunSinkError, match="distinct"):
            sink.log_transform(parent_frame="a", child_frame="/a", translation_m=(0, 0, 0),
                               rotation_xyzw=(0, 0, 0, 1), stamp_ns=0)


def test_other_hot_types(tmp_path: Path) -> None:
    """Types the shared recordings lack, as rosbags-shaped namespaces with ROS field names."""

    def ns(**kw: Any) -> SimpleNamespace:
        return SimpleNamespace(**kw)

    header = ns(frame_id="cam", stamp=ns(sec=1, nanosec=0))
    vec = ns(x=1.0, y=2.0, z=3.0)
    quat = ns(x=0.0, y=0.0, z=0.0, w=1.0)
    msgs = [
        ("/imu", "sensor_msgs/msg/Imu",
         ns(header=header, angular_velocity=vec, linear_acceleration=ns(x=0.0, y=0.0, z=9.8),
            orientation=quat)),
        ("/dets", "vision_msgs/msg/Detection2DArray",
         ns(header=header, detections=[ns(
             bbox=ns(center=ns(position=ns(x=50.0, y=40.0), theta=0.0), size_x=20.0,
                     size_y=10.0),
             results=[ns(hypothesis=ns(class_id="car", score=0.5))], id="3")])),
        ("/dets3d", "vision_msgs/msg/Detection3DArray",
         ns(header=header, detections=[ns(
             bbox=ns(center=ns(position=vec, orientation=quat), size=ns(x=2.0, y=4.0, z=6.0)),
             results=[ns(id="7", score=0.25)])])),
        ("/goal", "geometry_msgs/msg/PoseStamped",
         ns(header=ns(frame_id="/map", stamp=header.stamp), pose=ns(position=vec,
                                                                     orientation=quat))),
        ("/chatter", "std_msgs/msg/String", ns(data="hi there")),
        ("/depth", "sensor_msgs/msg/Image",
         ns(header=header, height=2, width=2, encoding="16UC1", is_bigendian=0, step=4,
            data=np.array([1, 0, 2, 0, 3, 0, 4, 0], dtype=np.uint8))),
        ("/mono", "sensor_msgs/msg/Image",
         ns(header=header, height=1, width=2, encoding="mono8", is_bigendian=0, step=4,
            data=np.array([9, 8, 0, 0], dtype=np.uint8))),
        ("/tf_static", "tf2_msgs/msg/TFMessage",
         ns(transforms=[ns(header=ns(frame_id="base_link", stamp=ns(sec=0, nanosec=0)),
                           child_frame_id="cam", transform=ns(translation=vec,
                                                              rotation=quat))])),
    ]
    path = tmp_path / "hot.rrd"
    with RerunSink(rrd_path=path) as sink:
        for topic, msgtype, payload in msgs:
            assert sink.log_message(Message(topic=topic, msgtype=msgtype, log_time_ns=5,
                                            stamp_ns=1_000_000_000, data=payload))
    assert_verifies(path)
    data = load_rrd(path)
    assert data["/topics/imu/angular_velocity_rad_s"].rows("Scalars:scalars") == [[1.0, 2.0, 3.0]]
    assert data["/topics/imu/linear_acceleration_m_s2"].rows("Scalars:scalars") == [
        [0.0, 0.0, 9.8]]
    d2 = data["/topics/dets"]
    np.testing.assert_allclose(d2.rows("Boxes2D:centers")[0], [[50.0, 40.0]])
    assert d2.rows("Boxes2D:labels") == [["car #3 0.50"]]
    d3 = data["/topics/dets3d"]
    np.testing.assert_allclose(d3.rows("Boxes3D:half_sizes")[0], [[1.0, 2.0, 3.0]])
    assert d3.rows("Boxes3D:labels") == [["7 0.25"]]
    assert d3.rows("CoordinateFrame:frame") == [["cam"]]
    assert data["/topics/goal"].rows("CoordinateFrame:frame") == [["map"]]
    assert data["/topics/chatter"].rows("TextLog:text") == [["hi there"]]
    depth = data["/topics/depth"]
    assert depth.rows("DepthImage:meter") == [[1000.0]]
    assert list(np.asarray(depth.rows("DepthImage:buffer")[0][0], dtype=np.uint8)) == [
        1, 0, 2, 0, 3, 0, 4, 0]
    assert list(data["/topics/mono"].rows("Image:buffer")[0][0]) == [9, 8]
    cam = data["/tf/cam"]
    assert cam.static["Transform3D:parent_frame"] == [["base_link"]]
    assert data["/tf_roots/base_link"].static["Transform3D:child_frame"] == [["base_link"]]


def test_many_laserscans_log_one_row_each(shared_dir: Path, tmp_path: Path) -> None:
    """log_message rate for LaserScans into an .rrd (the pipeline benchmark logs 20,000)."""
    scans = [m for m in read_bag(shared_dir.joinpath(*OKO)) if m.topic == "/scan"]
    n = 3000
    path = tmp_path / "bench.rrd"
    with RerunSink(rrd_path=path) as sink:
        start = time.perf_counter()
        for i in range(n):
            src = scans[i % len(scans)]
            t = src.log_time_ns + (i // len(scans)) * 100_000_000_000
            sink.set_frame(i, stamp_ns=t, log_time_ns=t)
            sink.log_message(Message(topic="/scan", msgtype=src.msgtype, log_time_ns=t,
                                     stamp_ns=t, data=src.data))
        sink.flush()
        elapsed = time.perf_counter() - start
    print(f"LaserScan log_message: {n / elapsed:,.0f} msg/s ({n} scans, {elapsed:.2f} s)")
    assert len(load_rrd(path)["/topics/scan"].rows("Points3D:positions")) == n


@pytest.mark.parametrize("parts", [OKO, ROS_NUMPY, SONAR], ids=["oko", "ros_numpy", "sonar"])
def test_project_readers_log_the_same_as_rosbags(
    parts: tuple[str, str], shared_dir: Path, tmp_path: Path
) -> None:
    """The project's typed views and rosbags' classes give the same recording."""
    import replay

    path = shared_dir.joinpath(*parts)
    contents = []
    for name, messages in (
        ("rosbags", read_bag(path)),
        ("project", replay.open_recording(path).messages()),
    ):
        rrd = tmp_path / f"{name}.rrd"
        with RerunSink(rrd_path=rrd, recording_id=name) as sink:
            for i, msg in enumerate(messages):
                sink.set_frame(i, stamp_ns=msg.stamp_ns, log_time_ns=msg.log_time_ns)
                sink.log_message(msg)
        data = load_rrd(rrd)
        contents.append(
            {
                entity: (
                    ent.static,
                    {c: ent.rows(c) for c in ent.temporal},
                    {c: ent.times_of(*c.split("@")) for c in ent.times if "@" in c},
                )
                for entity, ent in data.items()
                if entity != "/__properties"
            }
        )
    assert len(contents[0]) > 1
    assert _nan_safe(contents[0]) == _nan_safe(contents[1])


def _nan_safe(value: Any) -> Any:
    """The same structure with NaN replaced by a marker (NaN != NaN)."""
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, dict):
        return {k: _nan_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_nan_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _nan_safe(value.tolist())
    return value


def test_log_frame_logs_each_message_once(shared_dir: Path, tmp_path: Path) -> None:
    from replay.sync import Frame

    messages = list(read_bag(shared_dir.joinpath(*OKO)))
    scans = [m for m in messages if m.topic == "/scan"][:3]
    odom = next(m for m in messages if m.topic == "/odom")
    frames = [
        Frame(index=i, stamp_ns=scan.stamp_ns, messages={"scan": scan, "odom": odom})
        for i, scan in enumerate(scans)
    ]
    path = tmp_path / "frames.rrd"
    with RerunSink(rrd_path=path) as sink:
        assert [sink.log_frame(f) for f in frames] == [2, 1, 1]
    data = load_rrd(path)
    assert data["/topics/scan"].times_of("Points3D:positions", "frame") == [0, 1, 2]
    assert data["/topics/odom"].times_of("Points3D:positions", "frame") == [0]
    assert data["/topics/scan"].times_of("Points3D:positions", "stamp") == [
        s.stamp_ns for s in scans
    ]


def test_blueprint_keeps_images_out_of_3d_views(tmp_path: Path) -> None:
    from replay.rerun_sink import default_blueprint, strategy_blueprint

    bp: Any = default_blueprint(image_entities=["topics/camera/image", "topics/map"])
    view3d, side = bp.root_container.contents
    assert "- /topics/camera/image" in view3d.contents and "+ /**" in view3d.contents
    images = [v for v in side.contents if v.origin in ("/topics/camera/image", "/topics/map")]
    assert len(images) == 2 and all(v.contents == ["+ $origin"] for v in images)
    bp = strategy_blueprint(strategies=["a", "b"], image_entities=["strategies/a/modules/m/map"],
                            labels={"a": "Strategy A"})
    views = list(bp.root_container.contents)
    assert [v.name for v in views] == ["Strategy A", "b"]
    assert all("- /strategies/a/modules/m/map" in v.contents for v in views)


def test_frames_outside_the_tf_tree_are_shown_and_warned(tmp_path: Path) -> None:
    path = tmp_path / "lonely.rrd"
    with RerunSink(rrd_path=path) as sink:
        sink.log_transform(parent_frame="odom", child_frame="base_link",
                           translation_m=(0, 0, 0), rotation_xyzw=(0, 0, 0, 1), stamp_ns=1)
        sink.set_frame(0, stamp_ns=1)
        sink.log_product("truth", Pose(stamp_ns=1, frame_id="map", child_frame_id="robot",
                                       translation_m=(1.0, 2.0, 0.0),
                                       rotation_xyzw=(0.0, 0.0, 0.0, 1.0)), frame_index=0,
                         stamp_ns=1)
        sink.log_product("scan", Scan(stamp_ns=1, frame_id="base_link", angle_min_rad=0.0,
                                      angle_increment_rad=0.1,
                                      ranges_m=np.ones(4, np.float32), range_min_m=0.1,
                                      range_max_m=5.0), frame_index=0, stamp_ns=1)
    assert_verifies(path)
    entities = load_rrd(path)
    assert "/tf_roots/map" in entities  # linked to the root instead of failing the view
    assert "/tf_roots/base_link" not in entities  # in the tree: no link
    log = entities["/tf_roots"].static["TextLog:text"]
    assert log == [["TF: frames not linked to the tree of odom, shown at the origin: map (truth); "
                    "place them with --attach map=PARENT or a [[tf.static]] entry of the "
                    "pipeline"]]
