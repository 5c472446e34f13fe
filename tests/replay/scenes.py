"""Small recordings that reproduce what public field runs do, written with the project's writers.

* :func:`write_nav2_scene`: a Nav2/TurtleBot4-style MCAP — a ``/tf_static`` message that lists
  a child's edge before its parent's (``oakd_link``, ``shell_link``), ``map → odom →
  base_footprint`` on ``/tf``, sim-time header stamps (900 s) under wall-clock log times, a
  scan, ``/amcl_pose`` with covariance, a plan, markers, joint states, ``/cmd_vel``, odometry,
  a battery, an occupancy map and a custom detection message with ROIs.
* :func:`write_json_mcap`: a JSON-encoded MCAP with numeric state and text.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from replay.sources.writer import McapWriter

SHARED_RECORDINGS = [
    "ros1/embag_test.bag", "ros1/evo_tf_example.bag", "ros1/ica_op-office-2017-11-02-14-57-39.bag",
    "ros1/robot_localization_test1.bag", "ros1/ros_numpy_test.bag",
    "ros1/rosbagjs_example-lz4.bag", "indoor/cupoch_Mapping1.bag",
    "indoor/ica_sonar_filter_test.bag", "indoor/oko_slam_real_data_lidarandodom1.bag",
    "ros2/evo_tf_example_ros2_sqlite3", "ros2/rosbag2_cdr_test_mcap",
    "ros2/rosbag2_talker_sqlite3", "mcap/keelson_test_protobuf.mcap",
]
"""Every recording in ../shared/recordings (relative to it)."""

WALL_START_NS = 1_778_234_400 * 1_000_000_000  # 2026-05-08 10:00:00 UTC
SIM_START_NS = 900 * 1_000_000_000  # 00:15 after the simulator started
DURATION_S = 5.0
TF_STATIC_ORDER = (
    ("oakd_link", "oakd_rgb_camera_frame"),  # child's edge first, as Nav2 lists them
    ("base_link", "oakd_link"),
    ("shell_link", "rplidar_link"),
    ("base_link", "shell_link"),
    ("base_footprint", "base_link"),
)
DETECTION_MSG = """\
std_msgs/Header header
ObjectInBox[] objects
================================================================================
MSG: my_msgs/ObjectInBox
string object_name
float32 probability
sensor_msgs/RegionOfInterest roi
"""


def mk(store: Any, msgtype: str, **fields: Any) -> Any:
    """A typestore message of ``msgtype`` with defaults for the fields not given."""
    from rosbags.convert.converter import default_message

    return dataclasses.replace(default_message(store, msgtype), **fields)


def _time(store: Any, ns: int) -> Any:
    return mk(store, "builtin_interfaces/msg/Time", sec=ns // 1_000_000_000,
              nanosec=ns % 1_000_000_000)  # fmt: skip


def _header(store: Any, ns: int, frame: str) -> Any:
    return mk(store, "std_msgs/msg/Header", stamp=_time(store, ns), frame_id=frame)


def _vec(store: Any, x: float, y: float, z: float, typ: str = "geometry_msgs/msg/Vector3") -> Any:
    return mk(store, typ, x=x, y=y, z=z)


def _quat(store: Any, yaw: float) -> Any:
    return mk(store, "geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(yaw / 2),
              w=math.cos(yaw / 2))  # fmt: skip


def _pose(store: Any, x: float, y: float, yaw: float) -> Any:
    return mk(store, "geometry_msgs/msg/Pose",
              position=_vec(store, x, y, 0.0, "geometry_msgs/msg/Point"),
              orientation=_quat(store, yaw))  # fmt: skip


def _tf(store: Any, ns: int, parent: str, child: str, x: float, y: float, yaw: float) -> Any:
    return mk(store, "geometry_msgs/msg/TransformStamped", header=_header(store, ns, parent),
              child_frame_id=child,
              transform=mk(store, "geometry_msgs/msg/Transform",
                           translation=_vec(store, x, y, 0.0), rotation=_quat(store, yaw)))


def robot_xy_yaw(t_s: float) -> tuple[float, float, float]:
    """The scene's robot: an arc of radius 2 m at 0.4 m/s."""
    a = 0.2 * t_s
    return 2.0 * math.sin(a), 2.0 * (1.0 - math.cos(a)), a


AMCL_COVARIANCE = (0.09, 0.04)
"""``/amcl_pose`` x and y variances (m²): the 1σ ellipsoid's half sizes are their roots."""


def write_nav2_scene(path: Path, *, sim_time: bool = True) -> Path:
    """The Nav2-style MCAP described in the module docstring."""
    from rosbags.typesys import get_types_from_msg

    with McapWriter(path, profile="ros2") as out:
        store = out.typestore
        store.register(get_types_from_msg(DETECTION_MSG, "my_msgs/msg/ObjectsInBoxes"))
        t = store.types
        topics = {
            "/tf_static": "tf2_msgs/msg/TFMessage", "/tf": "tf2_msgs/msg/TFMessage",
            "/scan": "sensor_msgs/msg/LaserScan",
            "/amcl_pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
            "/plan": "nav_msgs/msg/Path", "/cmd_vel": "geometry_msgs/msg/Twist",
            "/odom": "nav_msgs/msg/Odometry", "/joint_states": "sensor_msgs/msg/JointState",
            "/markers": "visualization_msgs/msg/MarkerArray", "/map": "nav_msgs/msg/OccupancyGrid",
            "/battery_state": "sensor_msgs/msg/BatteryState",
            "/oakd/detections": "my_msgs/msg/ObjectsInBoxes",
        }
        for topic, msgtype in topics.items():
            out.add_topic(topic, msgtype, latched=topic in ("/tf_static", "/map"))
        stamp0 = SIM_START_NS if sim_time else WALL_START_NS

        def stamp(log_ns: int) -> int:
            return stamp0 + (log_ns - WALL_START_NS)

        log0 = WALL_START_NS
        statics = [_tf(store, stamp0, p, c, 0.05 * (i + 1), 0.0, 0.0)
                   for i, (p, c) in enumerate(TF_STATIC_ORDER)]
        out.write("/tf_static", log0, t["tf2_msgs/msg/TFMessage"](transforms=statics))
        grid = np.zeros((40, 40), dtype=np.int8)
        grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
        grid[10:14, 25:29] = -1
        out.write("/map", log0, mk(
            store, "nav_msgs/msg/OccupancyGrid", header=_header(store, stamp0, "map"),
            info=mk(store, "nav_msgs/msg/MapMetaData", resolution=0.1, width=40, height=40,
                    origin=_pose(store, -1.0, -1.0, 0.0)),
            data=grid.reshape(-1)))
        plan = [mk(store, "geometry_msgs/msg/PoseStamped", header=_header(store, stamp0, "map"),
                   pose=_pose(store, *robot_xy_yaw(s))) for s in np.linspace(0.0, 10.0, 21)]
        out.write("/plan", log0 + 1, mk(store, "nav_msgs/msg/Path",
                                        header=_header(store, stamp0, "map"), poses=plan))
        steps = round(DURATION_S * 10)
        for k in range(steps):
            log_ns = log0 + 10_000_000 + k * 100_000_000
            st = stamp(log_ns)
            x, y, yaw = robot_xy_yaw(k * 0.1)
            out.write("/tf", log_ns, t["tf2_msgs/msg/TFMessage"](transforms=[
                _tf(store, st, "map", "odom", 0.01 * k, 0.0, 0.0),
                _tf(store, st, "odom", "base_footprint", x, y, yaw),
            ]))
            out.write("/cmd_vel", log_ns + 1, mk(store, "geometry_msgs/msg/Twist",
                                                 linear=_vec(store, 0.4, 0.0, 0.0),
                                                 angular=_vec(store, 0.0, 0.0, 0.2)))
            out.write("/odom", log_ns + 2, mk(
                store, "nav_msgs/msg/Odometry", header=_header(store, st, "odom"),
                child_frame_id="base_footprint",
                pose=mk(store, "geometry_msgs/msg/PoseWithCovariance",
                        pose=_pose(store, x, y, yaw), covariance=np.zeros(36)),
                twist=mk(store, "geometry_msgs/msg/TwistWithCovariance",
                         twist=mk(store, "geometry_msgs/msg/Twist",
                                  linear=_vec(store, 0.4, 0.0, 0.0),
                                  angular=_vec(store, 0.0, 0.0, 0.2)),
                         covariance=np.zeros(36))))
            out.write("/joint_states", log_ns + 3, mk(
                store, "sensor_msgs/msg/JointState", header=_header(store, st, "base_link"),
                name=["left_wheel_joint", "right_wheel_joint"],
                position=np.array([0.1 * k, 0.12 * k]), velocity=np.array([1.0, 1.2]),
                effort=np.zeros(0)))
            if k % 2 == 0:
                ranges = np.full(90, 2.5, dtype=np.float32)
                ranges[::9] = np.inf
                out.write("/scan", log_ns + 4, mk(
                    store, "sensor_msgs/msg/LaserScan", header=_header(store, st, "rplidar_link"),
                    angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / 90,
                    range_min=0.15, range_max=12.0, ranges=ranges,
                    intensities=np.zeros(0, dtype=np.float32)))
            if k % 5 == 0:
                cov = np.zeros(36)
                cov[0], cov[7] = AMCL_COVARIANCE
                cov[35] = 0.01
                out.write("/amcl_pose", log_ns + 5, mk(
                    store, "geometry_msgs/msg/PoseWithCovarianceStamped",
                    header=_header(store, st, "map"),
                    pose=mk(store, "geometry_msgs/msg/PoseWithCovariance",
                            pose=_pose(store, x, y, yaw), covariance=cov)))
                out.write("/battery_state", log_ns + 6, mk(
                    store, "sensor_msgs/msg/BatteryState", header=_header(store, st, ""),
                    voltage=16.2 - 0.01 * k, percentage=0.8, current=-1.5,
                    cell_voltage=np.zeros(0, dtype=np.float32),
                    cell_temperature=np.zeros(0, dtype=np.float32), location="", serial_number=""))
                boxes = [mk(store, "my_msgs/msg/ObjectInBox", object_name="person",
                            probability=0.9,
                            roi=mk(store, "sensor_msgs/msg/RegionOfInterest", x_offset=10 + k,
                                   y_offset=20, width=50, height=120))]
                out.write("/oakd/detections", log_ns + 7, mk(
                    store, "my_msgs/msg/ObjectsInBoxes",
                    header=_header(store, st, "oakd_rgb_camera_frame"), objects=boxes))
        color = mk(store, "std_msgs/msg/ColorRGBA", r=1.0, g=0.2, b=0.2, a=1.0)
        markers = [
            mk(store, "visualization_msgs/msg/Marker", header=_header(store, stamp0, "map"),
               ns="goal", id=0, type=1, action=0, pose=_pose(store, 2.0, 2.0, 0.0),
               scale=_vec(store, 0.4, 0.4, 0.4), color=color),
            mk(store, "visualization_msgs/msg/Marker", header=_header(store, stamp0, "map"),
               ns="route", id=1, type=4, action=0, pose=_pose(store, 0.0, 0.0, 0.0),
               scale=_vec(store, 0.05, 0.0, 0.0), color=color,
               points=[_vec(store, 0.0, 0.0, 0.0, "geometry_msgs/msg/Point"),
                       _vec(store, 1.0, 1.0, 0.0, "geometry_msgs/msg/Point")]),
            mk(store, "visualization_msgs/msg/Marker", header=_header(store, stamp0, "map"),
               ns="label", id=2, type=9, action=0, pose=_pose(store, 2.0, 2.0, 0.5),
               scale=_vec(store, 0.0, 0.0, 0.2), color=color, text="goal"),
        ]
        out.write("/markers", log0 + 2, mk(store, "visualization_msgs/msg/MarkerArray",
                                           markers=markers))
    return path


def write_json_mcap(path: Path, *, count: int = 20) -> Path:
    """A JSON MCAP: ``/robot/state`` (numbers nested and in a list, a mode string) at 10 Hz."""
    from mcap.writer import Writer

    schema = {"type": "object", "properties": {"battery_v": {"type": "number"}}}
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="tests")
        sid = writer.register_schema(name="robot.State", encoding="jsonschema",
                                     data=json.dumps(schema).encode())
        cid = writer.register_channel(topic="/robot/state", message_encoding="json",
                                      schema_id=sid)
        for i in range(count):
            ns = WALL_START_NS + i * 100_000_000
            body = {"battery_v": 12.0 - 0.01 * i, "pose": {"x": 0.1 * i, "y": 0.0},
                    "wheels": [{"speed": 1.0}, {"speed": 1.5}],
                    "mode": "auto" if i < 10 else "manual"}
            writer.add_message(channel_id=cid, log_time=ns, publish_time=ns,
                               data=json.dumps(body).encode())
        writer.finish()
    return path
