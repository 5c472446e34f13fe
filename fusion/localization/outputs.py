"""What ``localize`` writes: the fused ``nav_msgs/Odometry`` (and TF) as MCAP, a TUM trajectory,
a summary; each under a temporary name until complete."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fusion.localization.node import FilteredState
from fusion.localization.params import LocalizationConfig
from replay.outputs import write_text_atomic

__all__ = ["FILTERED_TOPIC", "tum_text", "write_filtered_mcap", "write_summary"]

FILTERED_TOPIC = "/odometry/filtered"


def tum_text(states: Sequence[FilteredState]) -> str:
    """``stamp_s x y z qx qy qz qw`` per line (the TUM trajectory format evo reads)."""
    lines = []
    for s in states:
        x, y, z = s.position_m
        qx, qy, qz, qw = s.rotation_xyzw
        lines.append(
            f"{s.stamp_ns / 1e9:.9f} {x:.9f} {y:.9f} {z:.9f} {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}"
        )
    return "\n".join(lines) + ("\n" if lines else "")


def write_filtered_mcap(
    path: Path, states: Sequence[FilteredState], config: LocalizationConfig
) -> None:
    """The estimates as ``/odometry/filtered`` and, with ``publish_tf``, the ``world →
    base_link`` transform on ``/tf`` (ROS2 CDR)."""
    from replay.sources.writer import McapWriter

    writer = McapWriter(path, profile="ros2", overwrite=True)
    try:
        t: Any = writer.typestore.types
        writer.add_topic(FILTERED_TOPIC, "nav_msgs/msg/Odometry")
        if config.publish_tf:
            writer.add_topic("/tf", "tf2_msgs/msg/TFMessage")
        vec = t["geometry_msgs/msg/Vector3"]
        for s in states:
            stamp = t["builtin_interfaces/msg/Time"](sec=s.stamp_ns // 1_000_000_000,
                                                      nanosec=s.stamp_ns % 1_000_000_000)
            header = t["std_msgs/msg/Header"](stamp=stamp, frame_id=s.frame_id)
            x, y, z = s.position_m
            qx, qy, qz, qw = s.rotation_xyzw
            quat = t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)
            pose = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z), orientation=quat)
            st = s.state
            twist = t["geometry_msgs/msg/Twist"](
                linear=vec(x=float(st[6]), y=float(st[7]), z=float(st[8])),
                angular=vec(x=float(st[9]), y=float(st[10]), z=float(st[11])))
            msg = t["nav_msgs/msg/Odometry"](
                header=header, child_frame_id=s.child_frame_id,
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose, covariance=s.covariance[0:6, 0:6].reshape(36).copy()),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=twist, covariance=s.covariance[6:12, 6:12].reshape(36).copy()),
            )
            writer.write(FILTERED_TOPIC, s.stamp_ns, msg)
            if config.publish_tf:
                tf = t["geometry_msgs/msg/TransformStamped"](
                    header=header, child_frame_id=s.child_frame_id,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=vec(x=x, y=y, z=z), rotation=quat))
                writer.write("/tf", s.stamp_ns, t["tf2_msgs/msg/TFMessage"](transforms=[tf]))
    except BaseException:
        writer.abort()
        raise
    writer.close()


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    write_text_atomic(path, json.dumps(summary, indent=2) + "\n")
