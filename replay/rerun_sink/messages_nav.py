"""Poses, velocities, paths and states → Rerun: the navigation and state message types.

Poses (``PoseStamped``, ``PoseWithCovarianceStamped``, ``Odometry``, unstamped ``Pose``,
turtlesim's ``Pose``, ``TransformStamped``, ``PointStamped``) are drawn as a marker (position and
heading) plus a growing ``trajectory`` line, covariances as 1σ ellipsoids; ``PoseArray`` as
heading arrows; twists, accelerations and wrenches as arrows in their frame (stamped ones) and
series named with their units; ``Path`` and ``PolygonStamped`` as lines; ``JointState`` as
series per joint; ``CameraInfo`` as the camera's ``Pinhole`` (and its numbers as text); ROS
logs (``/rosout``) as text.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import rerun as rr

from replay.rerun_sink.draw import arrow, covariance_ellipsoid, pose_arrows, trajectory
from replay.rerun_sink.stream import SinkStream, xyz, xyzw
from replay.sources.base import Message

__all__ = ["NAV_CONVERTERS"]


def _frame(data: Any) -> str:
    header = getattr(data, "header", None)
    return str(getattr(header, "frame_id", "")) if header is not None else ""


def _series(out: SinkStream, msg: Message, entity: str, names: tuple[str, ...],
            values: tuple[float, ...]) -> None:  # fmt: skip
    out.series(entity, names, values, log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns,
               frame_index=out.frame_index)  # fmt: skip


def _pose(out: SinkStream, entity: str, frame: str, position: Any, orientation: Any) -> None:
    t = xyz(position)
    out.pose_marker(entity, frame_id=frame, translation_m=t, rotation_xyzw=xyzw(orientation))
    trajectory(out, entity, frame_id=frame, position_m=t)


def on_pose_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    p = msg.data.pose
    _pose(out, entity, _frame(msg.data), p.position, p.orientation)


def on_pose(out: SinkStream, msg: Message, entity: str) -> None:
    _pose(out, entity, "", msg.data.position, msg.data.orientation)


def on_pose_with_covariance_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    frame = _frame(d)
    _pose(out, entity, frame, d.pose.pose.position, d.pose.pose.orientation)
    covariance_ellipsoid(out, entity, frame_id=frame, center_m=xyz(d.pose.pose.position),
                         covariance=d.pose.covariance)  # fmt: skip


def on_odometry(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    frame = _frame(d)
    pose = d.pose.pose
    _pose(out, entity, frame, pose.position, pose.orientation)
    cov = getattr(d.pose, "covariance", None)
    if cov is not None:
        covariance_ellipsoid(out, entity, frame_id=frame, center_m=xyz(pose.position),
                             covariance=cov)  # fmt: skip
    twist = d.twist.twist
    _series(out, msg, f"{entity}/twist_linear_m_s", ("vx", "vy", "vz"), xyz(twist.linear))
    _series(out, msg, f"{entity}/twist_angular_rad_s", ("wx", "wy", "wz"), xyz(twist.angular))


def on_transform_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    t = msg.data.transform
    _pose(out, entity, _frame(msg.data), t.translation, t.rotation)


def on_point_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    _point(out, entity, _frame(msg.data), msg.data.point)


def on_point(out: SinkStream, msg: Message, entity: str) -> None:
    _point(out, entity, "", msg.data)


def _point(out: SinkStream, entity: str, frame: str, point: Any) -> None:
    p = xyz(point)
    out.points(entity, frame, np.asarray([p], dtype=np.float32), None)
    trajectory(out, entity, frame_id=frame, position_m=p)


def on_turtlesim_pose(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    theta = float(d.theta)
    t = (float(d.x), float(d.y), 0.0)
    q = (0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0))
    out.pose_marker(entity, frame_id="", translation_m=t, rotation_xyzw=q)
    trajectory(out, entity, frame_id="", position_m=t)
    _series(out, msg, f"{entity}/linear_velocity_m_s", ("v",), (float(d.linear_velocity),))
    _series(out, msg, f"{entity}/angular_velocity_rad_s", ("w",), (float(d.angular_velocity),))


def on_pose_array(out: SinkStream, msg: Message, entity: str) -> None:
    poses = list(msg.data.poses)
    pose_arrows(out, entity, frame_id=_frame(msg.data),
                positions_m=[xyz(p.position) for p in poses],
                rotations_xyzw=[xyzw(p.orientation) for p in poses])  # fmt: skip


# -- velocities and forces --------------------------------------------------------------------


def _twist(out: SinkStream, msg: Message, entity: str, twist: Any, frame: str | None) -> None:
    lin, ang = xyz(twist.linear), xyz(twist.angular)
    _series(out, msg, f"{entity}/linear_m_s", ("vx", "vy", "vz"), lin)
    _series(out, msg, f"{entity}/angular_rad_s", ("wx", "wy", "wz"), ang)
    if frame is not None:
        arrow(out, f"{entity}/velocity", frame_id=frame, vector=lin, label="v")


def on_twist(out: SinkStream, msg: Message, entity: str) -> None:
    _twist(out, msg, entity, msg.data, None)


def on_twist_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    _twist(out, msg, entity, msg.data.twist, _frame(msg.data))


def on_twist_with_covariance_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    _twist(out, msg, entity, msg.data.twist.twist, _frame(msg.data))


def on_accel_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    a = msg.data.accel
    _series(out, msg, f"{entity}/linear_m_s2", ("ax", "ay", "az"), xyz(a.linear))
    _series(out, msg, f"{entity}/angular_rad_s2", ("x", "y", "z"), xyz(a.angular))
    arrow(out, f"{entity}/acceleration", frame_id=_frame(msg.data), vector=xyz(a.linear),
          color=(240, 80, 200), label="a")  # fmt: skip


def _wrench(out: SinkStream, msg: Message, entity: str, w: Any, frame: str | None) -> None:
    force, torque = xyz(w.force), xyz(w.torque)
    _series(out, msg, f"{entity}/force_n", ("fx", "fy", "fz"), force)
    _series(out, msg, f"{entity}/torque_nm", ("tx", "ty", "tz"), torque)
    if frame is not None:
        arrow(out, f"{entity}/force", frame_id=frame, vector=force, color=(230, 60, 60),
              label="F")  # fmt: skip


def on_wrench(out: SinkStream, msg: Message, entity: str) -> None:
    _wrench(out, msg, entity, msg.data, None)


def on_wrench_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    _wrench(out, msg, entity, msg.data.wrench, _frame(msg.data))


def on_vector3_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    v = xyz(msg.data.vector)
    _series(out, msg, f"{entity}/vector", ("x", "y", "z"), v)
    arrow(out, f"{entity}/arrow", frame_id=_frame(msg.data), vector=v)


# -- lines ------------------------------------------------------------------------------------


def on_path(out: SinkStream, msg: Message, entity: str) -> None:
    poses = list(msg.data.poses)
    pts = np.asarray([xyz(p.pose.position) for p in poses], dtype=np.float32).reshape(-1, 3)
    out.ensure_frame(entity, _frame(msg.data))
    out.static_once(entity, "path", lambda: rr.LineStrips3D.from_fields(
        colors=[(80, 220, 120)], radii=rr.Radius.ui_points(2.0)))  # fmt: skip
    out.row(entity, rr.LineStrips3D, strips=[pts] if pts.shape[0] else [])  # empty: no line


def on_polygon_stamped(out: SinkStream, msg: Message, entity: str) -> None:
    pts = np.asarray([xyz(p) for p in msg.data.polygon.points], dtype=np.float32).reshape(-1, 3)
    out.ensure_frame(entity, _frame(msg.data))
    if pts.shape[0]:
        pts = np.concatenate([pts, pts[:1]], axis=0)
    out.static_once(entity, "polygon", lambda: rr.LineStrips3D.from_fields(
        colors=[(200, 200, 80)]))  # fmt: skip
    out.row(entity, rr.LineStrips3D, strips=[pts])


# -- states and text ----------------------------------------------------------------------------


def on_joint_state(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    names = tuple(str(n) for n in d.name)
    for field, label in (("position", "position"), ("velocity", "velocity"),
                         ("effort", "effort")):  # fmt: skip
        values = np.asarray(getattr(d, field, ()), dtype=np.float64).reshape(-1)
        if values.size == 0:
            continue
        columns = names if len(names) == values.size else tuple(
            f"joint {i}" for i in range(values.size)
        )
        _series(out, msg, f"{entity}/{label}", columns, tuple(values.tolist()))


def on_camera_info(out: SinkStream, msg: Message, entity: str) -> None:
    """The numbers as text (when they change) and the camera's ``Pinhole`` in its frame: K, or
    P's left 3x3 where K is zero (a rectified camera given by P alone)."""
    d = msg.data
    k = np.asarray(d.k if hasattr(d, "k") else d.K, dtype=np.float64).reshape(-1)
    p = np.asarray(d.p if hasattr(d, "p") else d.P, dtype=np.float64).reshape(-1)
    model = k.reshape(3, 3) if k.size == 9 and k[0] > 0.0 else (
        p.reshape(3, 4)[:, :3] if p.size == 12 else None)
    if model is not None:
        out.pinhole(_frame(d), image_from_camera=model, width=int(d.width),
                    height=int(d.height))
    if k.size != 9:
        k = model.reshape(-1) if model is not None else np.zeros(9)
    text = (f"{int(d.width)}x{int(d.height)} {getattr(d, 'distortion_model', '')} "
            f"fx={k[0]:.1f} fy={k[4]:.1f} cx={k[2]:.1f} cy={k[5]:.1f}")
    if out.text_changed(entity, text):
        out.stream.log(entity, rr.TextLog(text))


_ROS1_LEVELS: Mapping[int, str] = {1: "DEBUG", 2: "INFO", 4: "WARN", 8: "ERROR", 16: "CRITICAL"}
_ROS2_LEVELS: Mapping[int, str] = {10: "DEBUG", 20: "INFO", 30: "WARN", 40: "ERROR",
                                   50: "CRITICAL"}  # fmt: skip


def on_log(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    level = int(getattr(d, "level", 2))
    name = _ROS2_LEVELS.get(level) or _ROS1_LEVELS.get(level) or "INFO"
    out.stream.log(entity, rr.TextLog(f"[{d.name}] {d.msg}", level=name))


NAV_CONVERTERS = {
    "geometry_msgs/msg/PoseStamped": on_pose_stamped,
    "geometry_msgs/msg/Pose": on_pose,
    "geometry_msgs/msg/PoseWithCovarianceStamped": on_pose_with_covariance_stamped,
    "geometry_msgs/msg/PoseArray": on_pose_array,
    "geometry_msgs/msg/TransformStamped": on_transform_stamped,
    "geometry_msgs/msg/PointStamped": on_point_stamped,
    "geometry_msgs/msg/Point": on_point,
    "geometry_msgs/msg/Twist": on_twist,
    "geometry_msgs/msg/TwistStamped": on_twist_stamped,
    "geometry_msgs/msg/TwistWithCovarianceStamped": on_twist_with_covariance_stamped,
    "geometry_msgs/msg/AccelStamped": on_accel_stamped,
    "geometry_msgs/msg/Wrench": on_wrench,
    "geometry_msgs/msg/WrenchStamped": on_wrench_stamped,
    "geometry_msgs/msg/Vector3Stamped": on_vector3_stamped,
    "geometry_msgs/msg/PolygonStamped": on_polygon_stamped,
    "nav_msgs/msg/Odometry": on_odometry,
    "nav_msgs/msg/Path": on_path,
    "sensor_msgs/msg/JointState": on_joint_state,
    "sensor_msgs/msg/CameraInfo": on_camera_info,
    "turtlesim/msg/Pose": on_turtlesim_pose,
    "rosgraph_msgs/msg/Log": on_log,
    "rcl_interfaces/msg/Log": on_log,
}
"""ROS2-style type name → converter (joined into ``MESSAGE_CONVERTERS``)."""
