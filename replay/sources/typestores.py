"""Type stores: rosbags' built-in ROS1/ROS2 types plus the vision_msgs types they lack.

Readers prefer the schemas stored in a recording; these stores are the fallback for files that
store none (older ROS2 sqlite3 bags) and the source of schemas for the project's writers.
"""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "VISION_MSGS_ROS1",
    "VISION_MSGS_ROS2",
    "new_ros1_typestore",
    "new_ros2_typestore",
    "ros1_typestore",
    "ros2_typestore",
]

# vision_msgs 4.x (ROS2 Humble and later).
VISION_MSGS_ROS2: dict[str, str] = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": (
        "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n"
    ),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection2DArray": (
        "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n"
    ),
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": (
        "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n"
    ),
}

# vision_msgs 0.0.x (ROS1 Noetic), and the tf messages rosbags' Noetic store lacks.
VISION_MSGS_ROS1: dict[str, str] = {
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "tf/msg/tfMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "vision_msgs/msg/BoundingBox2D": (
        "geometry_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n"
    ),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "int64 id\nfloat64 score\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nsensor_msgs/Image source_img\n"
    ),
    "vision_msgs/msg/Detection2DArray": (
        "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n"
    ),
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nsensor_msgs/PointCloud2 source_cloud\n"
    ),
    "vision_msgs/msg/Detection3DArray": (
        "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n"
    ),
}


def _with(store_name: str, extra: dict[str, str]) -> Typestore:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(getattr(Stores, store_name))
    types = {}
    for name, text in extra.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def new_ros2_typestore() -> Typestore:
    """A fresh store (safe to register more types in): ROS2 Humble plus vision_msgs 4.x."""
    return _with("ROS2_HUMBLE", VISION_MSGS_ROS2)


def new_ros1_typestore() -> Typestore:
    """A fresh store: ROS1 Noetic plus tf2_msgs/TFMessage and vision_msgs 0.0.x."""
    return _with("ROS1_NOETIC", VISION_MSGS_ROS1)


@cache
def ros2_typestore() -> Typestore:
    """The shared (read-only by convention) ROS2 store of :func:`new_ros2_typestore`."""
    return new_ros2_typestore()


@cache
def ros1_typestore() -> Typestore:
    """The shared (read-only by convention) ROS1 store of :func:`new_ros1_typestore`."""
    return new_ros1_typestore()
