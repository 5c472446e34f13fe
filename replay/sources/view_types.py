"""The view types: NamedTuples with the ROS messages' field names (``header.stamp.sec``).

:mod:`replay.sources.views` parses serialised messages into them (and holds the lazy
``LaserScanView``); they are re-exported there, where users import them from.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

__all__ = [
    "POINTFIELD_DTYPES",
    "BoundingBox2DView",
    "BoundingBox3DView",
    "CompressedImageView",
    "Detection2DArrayView",
    "Detection2DView",
    "Detection3DArrayView",
    "Detection3DView",
    "HeaderView",
    "ImageView",
    "ImuView",
    "ObjectHypothesisView",
    "ObjectHypothesisWithPoseView",
    "OdometryView",
    "Point2DView",
    "PointCloud2View",
    "PointFieldView",
    "Pose2DView",
    "PoseView",
    "PoseWithCovarianceView",
    "QuaternionView",
    "RangeView",
    "TFMessageView",
    "TimeView",
    "TransformStampedView",
    "TransformView",
    "TwistView",
    "TwistWithCovarianceView",
    "Vector3View",
]


class TimeView(NamedTuple):
    sec: int
    nanosec: int

    @property
    def ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


class HeaderView(NamedTuple):
    stamp: TimeView
    frame_id: str
    seq: int | None = None
    """ROS1 only (``None`` for ROS2 messages, whose Header has no ``seq``)."""


class Vector3View(NamedTuple):
    x: float
    y: float
    z: float


class QuaternionView(NamedTuple):
    x: float
    y: float
    z: float
    w: float


class PoseView(NamedTuple):
    position: Vector3View
    orientation: QuaternionView


class PoseWithCovarianceView(NamedTuple):
    pose: PoseView
    covariance: F64


class TwistView(NamedTuple):
    linear: Vector3View
    angular: Vector3View


class TwistWithCovarianceView(NamedTuple):
    twist: TwistView
    covariance: F64


class TransformView(NamedTuple):
    translation: Vector3View
    rotation: QuaternionView


class TransformStampedView(NamedTuple):
    header: HeaderView
    child_frame_id: str
    transform: TransformView


class RangeView(NamedTuple):
    header: HeaderView
    radiation_type: int
    field_of_view: float
    min_range: float
    max_range: float
    range: float


class PointFieldView(NamedTuple):
    name: str
    offset: int
    datatype: int
    count: int  # type: ignore[assignment]  # the ROS field name shadows tuple.count


POINTFIELD_DTYPES: Mapping[int, str] = {
    1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8",
}
"""``sensor_msgs/PointField`` datatype codes as numpy dtype codes."""


class PointCloud2View(NamedTuple):
    header: HeaderView
    height: int
    width: int
    fields: tuple[PointFieldView, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: U8
    is_dense: bool

    @property
    def dtype(self) -> np.dtype[Any]:  # type: ignore[override]
        """The structured dtype of one point (field offsets and ``point_step`` honoured)."""
        order = ">" if self.is_bigendian else "<"
        names, formats, offsets = [], [], []
        for field in self.fields:
            code = POINTFIELD_DTYPES.get(field.datatype)
            if code is None:
                continue
            names.append(field.name)
            base = np.dtype(order + code)
            formats.append(base if field.count <= 1 else (base, (field.count,)))
            offsets.append(field.offset)
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": self.point_step}
        )

    @property
    def points(self) -> npt.NDArray[np.void]:
        """All points as a structured array ``(height * width,)`` over the message bytes."""
        n = self.height * self.width
        if n == 0 or self.point_step == 0:
            return np.zeros(0, dtype=self.dtype)
        if self.row_step == self.width * self.point_step:
            return np.frombuffer(self.data, dtype=self.dtype, count=n)
        rows = [
            np.frombuffer(self.data, dtype=self.dtype, count=self.width, offset=r * self.row_step)
            for r in range(self.height)
        ]
        return np.concatenate(rows)

    def column(self, name: str) -> npt.NDArray[Any]:
        """One field of every point (a strided view, no copy)."""
        return self.points[name]

    def xyz(self, *, finite_only: bool = False) -> F32:
        """``(N, 3) float32`` coordinates (copied into a compact array)."""
        pts = self.points
        out = np.empty((pts.shape[0], 3), dtype=np.float32)
        for i, axis in enumerate("xyz"):
            out[:, i] = pts[axis]
        if finite_only:
            out = out[np.isfinite(out).all(axis=1)]
        return out


class ImageView(NamedTuple):
    header: HeaderView
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: U8

    def array(self) -> npt.NDArray[Any]:
        """The pixels as ``(H, W)`` or ``(H, W, C)`` (a view where the layout allows)."""
        channels, code = _IMAGE_ENCODINGS.get(self.encoding.lower(), (None, None))
        if channels is None or code is None:
            return self.data.reshape(self.height, self.step)
        dtype = np.dtype((">" if self.is_bigendian else "<") + code)
        row = np.frombuffer(self.data, dtype=np.uint8).reshape(self.height, self.step)
        pixels = row[:, : self.width * channels * dtype.itemsize].view(dtype)
        return pixels.reshape(self.height, self.width, channels) if channels > 1 else pixels


_IMAGE_ENCODINGS: dict[str, tuple[int, str]] = {
    "rgb8": (3, "u1"), "bgr8": (3, "u1"), "rgba8": (4, "u1"), "bgra8": (4, "u1"),
    "mono8": (1, "u1"), "8uc1": (1, "u1"), "8uc3": (3, "u1"), "mono16": (1, "u2"),
    "16uc1": (1, "u2"), "32fc1": (1, "f4"), "rgb16": (3, "u2"), "bgr16": (3, "u2"),
}


class CompressedImageView(NamedTuple):
    header: HeaderView
    format: str
    data: U8


class ImuView(NamedTuple):
    header: HeaderView
    orientation: QuaternionView
    orientation_covariance: F64
    angular_velocity: Vector3View
    angular_velocity_covariance: F64
    linear_acceleration: Vector3View
    linear_acceleration_covariance: F64


class OdometryView(NamedTuple):
    header: HeaderView
    child_frame_id: str
    pose: PoseWithCovarianceView
    twist: TwistWithCovarianceView


class TFMessageView(NamedTuple):
    transforms: tuple[TransformStampedView, ...]


class ObjectHypothesisView(NamedTuple):
    class_id: str
    score: float


class ObjectHypothesisWithPoseView(NamedTuple):
    hypothesis: ObjectHypothesisView
    pose: PoseWithCovarianceView


class Point2DView(NamedTuple):
    x: float
    y: float


class Pose2DView(NamedTuple):
    position: Point2DView
    theta: float


class BoundingBox2DView(NamedTuple):
    center: Pose2DView
    size_x: float
    size_y: float


class BoundingBox3DView(NamedTuple):
    center: PoseView
    size: Vector3View


class Detection2DView(NamedTuple):
    header: HeaderView
    results: tuple[ObjectHypothesisWithPoseView, ...]
    bbox: BoundingBox2DView
    id: str


class Detection3DView(NamedTuple):
    header: HeaderView
    results: tuple[ObjectHypothesisWithPoseView, ...]
    bbox: BoundingBox3DView
    id: str


class Detection2DArrayView(NamedTuple):
    """vision_msgs 4.x ``Detection2DArray``, with array accessors for scoring."""

    header: HeaderView
    detections: tuple[Detection2DView, ...]

    def boxes_xyxy(self) -> F64:
        """``(N, 4)`` pixel boxes ``x1, y1, x2, y2`` from centre and size."""
        out = np.zeros((len(self.detections), 4), dtype=np.float64)
        for i, d in enumerate(self.detections):
            cx, cy = d.bbox.center.position.x, d.bbox.center.position.y
            hx, hy = d.bbox.size_x / 2, d.bbox.size_y / 2
            out[i] = (cx - hx, cy - hy, cx + hx, cy + hy)
        return out


class Detection3DArrayView(NamedTuple):
    """vision_msgs 4.x ``Detection3DArray``."""

    header: HeaderView
    detections: tuple[Detection3DView, ...]

    def centers_sizes(self) -> tuple[F64, F64]:
        """``(N, 3)`` box centres and ``(N, 3)`` sizes, in the header's frame."""
        centers = np.array([(d.bbox.center.position.x, d.bbox.center.position.y,
                             d.bbox.center.position.z) for d in self.detections],
                           dtype=np.float64).reshape(-1, 3)
        sizes = np.array([(d.bbox.size.x, d.bbox.size.y, d.bbox.size.z)
                          for d in self.detections], dtype=np.float64).reshape(-1, 3)
        return centers, sizes
