"""Typed zero-copy views of the hot sensor message types.

A view parses the fixed fields of a serialised message (CDR or ROS1) with :mod:`struct` and maps
every numeric array onto the message bytes with :func:`numpy.frombuffer`: nothing is copied, and
the arrays are read-only. Field names are those of the ROS message (``scan.ranges``,
``scan.header.stamp.sec``), and every value equals what rosbags' deserialiser returns.

A parser is used only when the schema stored in the recording has exactly the standard field
layout (:func:`parser_for` checks it); any other definition of the same type name decodes through
rosbags' generic path.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from replay.sources.typestores import ros1_typestore, ros2_typestore
from replay.sources.view_types import (
    BoundingBox2DView,
    BoundingBox3DView,
    CompressedImageView,
    Detection2DArrayView,
    Detection2DView,
    Detection3DArrayView,
    Detection3DView,
    HeaderView,
    ImageView,
    ImuView,
    ObjectHypothesisView,
    ObjectHypothesisWithPoseView,
    OdometryView,
    Point2DView,
    PointCloud2View,
    PointFieldView,
    Pose2DView,
    PoseView,
    PoseWithCovarianceView,
    QuaternionView,
    RangeView,
    TFMessageView,
    TimeView,
    TransformStampedView,
    TransformView,
    TwistView,
    TwistWithCovarianceView,
    Vector3View,
)

__all__ = [
    "LAZY_TYPES",
    "CompressedImageView",
    "Detection2DArrayView",
    "Detection3DArrayView",
    "HeaderView",
    "ImageView",
    "ImuView",
    "LaserScanView",
    "OdometryView",
    "PointCloud2View",
    "PointFieldView",
    "RangeView",
    "TFMessageView",
    "TimeView",
    "parser_for",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
Buffer = bytes | memoryview
T = TypeVar("T")


class LaserScanView:
    """``sensor_msgs/LaserScan`` over the message bytes, decoded as it is read.

    Building one reads only the stamp, the frame id and the two array lengths, and checks that
    the message holds them (a damaged message still fails where it is decoded); ``header``,
    the seven scalars (``angle_min`` … ``range_max``, one struct call for all on first use) and
    ``ranges`` / ``intensities`` (read-only float32 views on the bytes) are made on first access.
    """

    __slots__ = (
        "_at",
        "_be",
        "_buf",
        "_fixed",
        "_frame",
        "_header",
        "_intensities",
        "_m",
        "_n",
        "_nsec",
        "_ranges",
        "_sec",
        "_seq",
    )  # fmt: skip

    _fields = ("header", "angle_min", "angle_max", "angle_increment", "time_increment",
               "scan_time", "range_min", "range_max", "ranges", "intensities")
    """The ROS field names, in order (as a NamedTuple view has them)."""

    _buf: Buffer
    _be: bool
    _at: int
    """Offset of the fixed block (seven float32 and the ranges' length)."""
    _n: int
    _m: int
    _sec: int
    _nsec: int
    _frame: str
    _seq: int | None
    _header: HeaderView | None
    _fixed: tuple[float, ...] | None
    _ranges: F32 | None
    _intensities: F32 | None

    @property
    def header(self) -> HeaderView:
        header = self._header
        if header is None:
            header = self._header = _tnew(HeaderView, (_tnew(TimeView, (self._sec, self._nsec)),
                                                       self._frame, self._seq))
        return header

    @property
    def stamp_ns(self) -> int:
        """The header stamp in ns (no header object made)."""
        return self._sec * 1_000_000_000 + self._nsec

    def _scalars(self) -> tuple[float, ...]:
        fixed = self._fixed
        if fixed is None:
            fixed = self._fixed = (_SCAN_FIXED_BE if self._be else _SCAN_FIXED).unpack_from(
                self._buf, self._at)[:7]
        return fixed

    @property
    def angle_min(self) -> float:
        return self._scalars()[0]

    @property
    def angle_max(self) -> float:
        return self._scalars()[1]

    @property
    def angle_increment(self) -> float:
        return self._scalars()[2]

    @property
    def time_increment(self) -> float:
        return self._scalars()[3]

    @property
    def scan_time(self) -> float:
        return self._scalars()[4]

    @property
    def range_min(self) -> float:
        return self._scalars()[5]

    @property
    def range_max(self) -> float:
        return self._scalars()[6]

    @property
    def ranges(self) -> F32:
        ranges = self._ranges
        if ranges is None:
            ranges = self._ranges = np.frombuffer(self._buf, _F4BE if self._be else _F4LE,
                                                  self._n, self._at + 32)
        return ranges

    @property
    def intensities(self) -> F32:
        values = self._intensities
        if values is None:
            values = self._intensities = np.frombuffer(
                self._buf, _F4BE if self._be else _F4LE, self._m, self._at + 36 + 4 * self._n)
        return values

    def angles(self) -> F64:
        """Beam angles in the scan frame, ``(N,) float64`` radians."""
        return self.angle_min + self.angle_increment * np.arange(self._n, dtype=np.float64)

    def __repr__(self) -> str:
        return (f"LaserScanView(header={self.header!r}, angle_min={self.angle_min!r}, "
                f"angle_increment={self.angle_increment!r}, beams={self._n})")

    def __reduce__(self) -> tuple[Any, ...]:
        # The bytes travel (a memoryview of a chunk does not pickle); the copy is a view again.
        return (_scan_from_state, (bytes(self._buf), self._be, self._at, self._n, self._m,
                                   self._sec, self._nsec, self._frame, self._seq))


def _scan_from_state(buf: Buffer, be: bool, at: int, n: int, m: int, sec: int, nsec: int,
                     frame: str, seq: int | None) -> LaserScanView:
    scan = _onew(LaserScanView)
    scan._buf, scan._be, scan._at, scan._n, scan._m = buf, be, at, n, m
    scan._sec, scan._nsec, scan._frame, scan._seq = sec, nsec, frame, seq
    scan._header = scan._fixed = scan._ranges = scan._intensities = None
    return scan


# --------------------------------------------------------------------------------------------
# Cursor over one serialised message.

_U32_LE = struct.Struct("<I")
_LE = {
    c: struct.Struct("<" + c)
    for c in ("I", "i", "B", "f", "d", "II", "iI", "7f", "3d", "4d", "5d")
}
_BE = {c: struct.Struct(">" + c) for c in _LE}


class _Cursor:
    """Reads CDR (aligned, encapsulation header) or ROS1 (packed) primitives."""

    __slots__ = ("buf", "cdr", "order", "pos", "st")

    def __init__(self, buf: Buffer, *, cdr: bool) -> None:
        self.buf = buf
        self.cdr = cdr
        if cdr:
            little = buf[1] & 1 == 1
            self.pos = 4
        else:
            little = True
            self.pos = 0
        self.order = "<" if little else ">"
        self.st = _LE if little else _BE

    def align(self, n: int) -> None:
        if self.cdr:
            self.pos += -(self.pos - 4) % n

    def unpack(self, code: str, size: int, align: int) -> tuple[Any, ...]:
        if self.cdr:
            self.pos += -(self.pos - 4) % align
        values = self.st[code].unpack_from(self.buf, self.pos)
        self.pos += size
        return values

    def u32(self) -> int:
        return int(self.unpack("I", 4, 4)[0])

    def u8(self) -> int:
        value = self.buf[self.pos]
        self.pos += 1
        return int(value)

    def string(self) -> str:
        n = self.u32()
        start = self.pos
        self.pos += n
        end = start + n - 1 if self.cdr and n > 0 else start + n
        return bytes(self.buf[start:end]).decode()

    def header(self) -> HeaderView:
        if self.cdr:
            sec, nanosec = self.unpack("iI", 8, 4)
            return _Header(_Time(sec, nanosec), self.string(), None)
        seq, sec, nanosec = self.unpack("I", 4, 4)[0], *self.unpack("iI", 8, 4)
        return _Header(_Time(sec, nanosec), self.string(), seq)

    def array(self, code: str, count: int) -> npt.NDArray[Any]:
        dtype = _DTYPES[self.order + code]
        self.align(dtype.itemsize)
        arr = np.frombuffer(self.buf, dtype=dtype, count=count, offset=self.pos)
        self.pos += count * dtype.itemsize
        return arr

    def sequence(self, code: str) -> npt.NDArray[Any]:
        return self.array(code, self.u32())

    def vector3(self) -> Vector3View:
        return _Vector3(*self.unpack("3d", 24, 8))

    def quaternion(self) -> QuaternionView:
        return _Quaternion(*self.unpack("4d", 32, 8))


_DTYPES = {
    order + code: np.dtype(order + code)
    for order in "<>"
    for code in ("f4", "f8", "u1", "i1", "u2", "i2", "u4", "i4", "u8", "i8")
}
_F4LE = _DTYPES["<f4"]
_F4BE = _DTYPES[">f4"]
_U32_BE = struct.Struct(">I")
_onew = object.__new__
_tnew = tuple.__new__
_CDR_HEAD = struct.Struct("<iII")
_ROS1_HEAD = struct.Struct("<IiII")
_SCAN_FIXED = struct.Struct("<7fI")
_SCAN_FIXED_BE = struct.Struct(">7fI")


def _cdr_le_header(buf: Buffer) -> tuple[HeaderView, int]:
    """The Header of a little-endian CDR message and the (4-aligned) offset after it."""
    sec, nanosec, n = _CDR_HEAD.unpack_from(buf, 4)
    pos = 16 + n
    frame_id = bytes(buf[16 : pos - 1]).decode() if n else ""
    return _tnew(HeaderView, (_tnew(TimeView, (sec, nanosec)), frame_id, None)), pos + -pos % 4


def _laserscan(buf: Buffer, cdr: bool) -> LaserScanView:
    """The lazy scan view; the stamp, frame id and array lengths are read and checked here, so
    a damaged message fails where it is decoded, as every other view does."""
    size = len(buf)
    if cdr and buf[1] == 1:
        # The common case, little-endian CDR.
        sec, nsec, n = _CDR_HEAD.unpack_from(buf, 4)
        pos = 16 + n
        if pos > size:
            raise ValueError(f"frame_id of {n} bytes runs past the message ({size} bytes)")
        frame = bytes(buf[16 : pos - 1]).decode() if n else ""
        at = pos + -pos % 4
        be, seq = False, None
    elif not cdr:
        seq, sec, nsec, n = _ROS1_HEAD.unpack_from(buf, 0)
        at = 16 + n
        if at > size:
            raise ValueError(f"frame_id of {n} bytes runs past the message ({size} bytes)")
        frame = bytes(buf[16:at]).decode()
        be = False
    else:
        c = _Cursor(buf, cdr=cdr)
        head = c.header()
        sec, nsec, frame, seq = head.stamp.sec, head.stamp.nanosec, head.frame_id, None
        c.align(4)
        at, be = c.pos, c.order == ">"
    (n_ranges,) = (_U32_BE if be else _U32_LE).unpack_from(buf, at + 28)
    end = at + 32 + 4 * n_ranges
    (n_int,) = (_U32_BE if be else _U32_LE).unpack_from(buf, end)
    if end + 4 + 4 * n_int > size:
        raise ValueError(f"{n_ranges} ranges and {n_int} intensities run past the message "
                         f"({size} bytes)")
    scan = _onew(LaserScanView)
    scan._buf, scan._be, scan._at, scan._n, scan._m = buf, be, at, n_ranges, n_int
    scan._sec, scan._nsec, scan._frame, scan._seq = sec, nsec, frame, seq
    scan._header = scan._fixed = scan._ranges = scan._intensities = None
    return scan


def _laserscan_cdr(buf: Buffer) -> LaserScanView:
    return _laserscan(buf, True)


def _laserscan_ros1(buf: Buffer) -> LaserScanView:
    return _laserscan(buf, False)


def _range(buf: Buffer, cdr: bool) -> RangeView:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    radiation = c.u8()
    fov, min_r, max_r, rng = (c.unpack("f", 4, 4)[0] for _ in range(4))
    return _Range(header, radiation, fov, min_r, max_r, rng)


def _pointcloud2(buf: Buffer, cdr: bool) -> PointCloud2View:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    height, width = c.unpack("II", 8, 4)
    fields = []
    for _ in range(c.u32()):
        name = c.string()
        offset = c.u32()
        datatype = c.u8()
        fields.append(_PointField(name, offset, datatype, c.u32()))
    is_bigendian = bool(c.u8())
    point_step, row_step = c.unpack("II", 8, 4)
    data = c.sequence("u1")
    is_dense = bool(c.u8())
    return _PointCloud2(
        header, height, width, tuple(fields), is_bigendian, point_step, row_step, data, is_dense
    )


def _image(buf: Buffer, cdr: bool) -> ImageView:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    height, width = c.unpack("II", 8, 4)
    encoding = c.string()
    is_bigendian = c.u8()
    step = c.u32()
    return _Image(header, height, width, encoding, is_bigendian, step, c.sequence("u1"))


def _compressed_image(buf: Buffer, cdr: bool) -> CompressedImageView:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    fmt = c.string()
    return _CompressedImage(header, fmt, c.sequence("u1"))


def _imu(buf: Buffer, cdr: bool) -> ImuView:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    orientation = c.quaternion()
    orientation_cov = c.array("f8", 9)
    angular = c.vector3()
    angular_cov = c.array("f8", 9)
    linear = c.vector3()
    return _Imu(
        header, orientation, orientation_cov, angular, angular_cov, linear, c.array("f8", 9)
    )


_STR_LEN = struct.Struct("<I")
_POSE7 = struct.Struct("<7d")
_TWIST6 = struct.Struct("<6d")
_F8LE = _DTYPES["<f8"]


def _odometry(buf: Buffer, cdr: bool) -> OdometryView:
    if cdr and buf[1] == 1:
        # Little-endian CDR fast path: two struct calls and two array views.
        header, pos = _cdr_le_header(buf)
        (m,) = _STR_LEN.unpack_from(buf, pos)
        child = bytes(buf[pos + 4 : pos + 3 + m]).decode() if m else ""
        pos += 4 + m
        pos += -(pos - 4) % 8
        px, py, pz, qx, qy, qz, qw = _POSE7.unpack_from(buf, pos)
        pose_cov = np.frombuffer(buf, _F8LE, 36, pos + 56)
        pos += 56 + 288
        lx, ly, lz, ax, ay, az = _TWIST6.unpack_from(buf, pos)
        twist_cov = np.frombuffer(buf, _F8LE, 36, pos + 48)
        return _tnew(OdometryView, (
            header,
            child,
            _tnew(PoseWithCovarianceView, (
                _tnew(PoseView, (_tnew(Vector3View, (px, py, pz)),
                                 _tnew(QuaternionView, (qx, qy, qz, qw)))),
                pose_cov,
            )),
            _tnew(TwistWithCovarianceView, (
                _tnew(TwistView, (_tnew(Vector3View, (lx, ly, lz)),
                                  _tnew(Vector3View, (ax, ay, az)))),
                twist_cov,
            )),
        ))
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    child = c.string()
    pose = _Pose(c.vector3(), c.quaternion())
    pose_cov = c.array("f8", 36)
    twist = _Twist(c.vector3(), c.vector3())
    twist_cov = c.array("f8", 36)
    return _Odometry(
        header,
        child,
        _PoseWithCovariance(pose, pose_cov),
        _TwistWithCovariance(twist, twist_cov),
    )


def _tfmessage(buf: Buffer, cdr: bool) -> TFMessageView:
    c = _Cursor(buf, cdr=cdr)
    transforms = []
    for _ in range(c.u32()):
        header = c.header()
        child = c.string()
        transforms.append(
            _TransformStamped(header, child, _Transform(c.vector3(), c.quaternion()))
        )
    return _TFMessage(tuple(transforms))


def _maker(cls: type[T]) -> Callable[..., T]:
    """Positional constructor without the NamedTuple ``__new__`` wrapper (a third the cost)."""
    new = tuple.__new__

    def make(*values: Any) -> T:
        return new(cls, values)  # type: ignore[type-var]

    return make


_Time = _maker(TimeView)
_Header = _maker(HeaderView)
_Vector3 = _maker(Vector3View)
_Quaternion = _maker(QuaternionView)
_Range = _maker(RangeView)
_PointField = _maker(PointFieldView)
_PointCloud2 = _maker(PointCloud2View)
_Image = _maker(ImageView)
_CompressedImage = _maker(CompressedImageView)
_Imu = _maker(ImuView)
_Pose = _maker(PoseView)
_Twist = _maker(TwistView)
_PoseWithCovariance = _maker(PoseWithCovarianceView)
_TwistWithCovariance = _maker(TwistWithCovarianceView)
_Odometry = _maker(OdometryView)
_Transform = _maker(TransformView)
_TransformStamped = _maker(TransformStampedView)
_TFMessage = _maker(TFMessageView)

def _hypotheses(c: _Cursor) -> tuple[ObjectHypothesisWithPoseView, ...]:
    out = []
    for _ in range(c.u32()):
        class_id = c.string()
        (score,) = c.unpack("d", 8, 8)
        pose = _tnew(PoseView, (c.vector3(), c.quaternion()))
        cov = c.array("f8", 36)
        out.append(_tnew(ObjectHypothesisWithPoseView, (
            _tnew(ObjectHypothesisView, (class_id, score)),
            _tnew(PoseWithCovarianceView, (pose, cov)),
        )))
    return tuple(out)


def _detection2d_array(buf: Buffer, cdr: bool) -> Detection2DArrayView:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    detections = []
    for _ in range(c.u32()):
        det_header = c.header()
        results = _hypotheses(c)
        x, y, theta, sx, sy = c.unpack("5d", 40, 8)
        bbox = _tnew(BoundingBox2DView, (
            _tnew(Pose2DView, (_tnew(Point2DView, (x, y)), theta)), sx, sy))
        detections.append(_tnew(Detection2DView, (det_header, results, bbox, c.string())))
    return _tnew(Detection2DArrayView, (header, tuple(detections)))


def _detection3d_array(buf: Buffer, cdr: bool) -> Detection3DArrayView:
    c = _Cursor(buf, cdr=cdr)
    header = c.header()
    detections = []
    for _ in range(c.u32()):
        det_header = c.header()
        results = _hypotheses(c)
        center = _tnew(PoseView, (c.vector3(), c.quaternion()))
        bbox = _tnew(BoundingBox3DView, (center, c.vector3()))
        detections.append(_tnew(Detection3DView, (det_header, results, bbox, c.string())))
    return _tnew(Detection3DArrayView, (header, tuple(detections)))


_PARSERS: dict[str, Callable[[Buffer, bool], Any]] = {
    "vision_msgs/msg/Detection2DArray": _detection2d_array,
    "vision_msgs/msg/Detection3DArray": _detection3d_array,
    "sensor_msgs/msg/LaserScan": _laserscan,
    "sensor_msgs/msg/Range": _range,
    "sensor_msgs/msg/PointCloud2": _pointcloud2,
    "sensor_msgs/msg/Image": _image,
    "sensor_msgs/msg/CompressedImage": _compressed_image,
    "sensor_msgs/msg/Imu": _imu,
    "nav_msgs/msg/Odometry": _odometry,
    "tf2_msgs/msg/TFMessage": _tfmessage,
    "tf/msg/tfMessage": _tfmessage,
}

HOT_TYPES = frozenset(_PARSERS)
LAZY_TYPES = frozenset({"sensor_msgs/msg/LaserScan"})
"""Views that decode on access and carry ``stamp_ns`` (the header is made only when read)."""


def _layout(fielddefs: dict[str, Any], msgtype: str) -> Any:
    """The field layout of ``msgtype`` with nested types expanded (constants and names of
    nested types ignored), comparable across type stores."""
    if msgtype not in fielddefs:
        return None
    _consts, fields = fielddefs[msgtype]
    return tuple((name, _node(fielddefs, int(kind), spec)) for name, (kind, spec) in fields)


def _node(fielddefs: dict[str, Any], kind: int, spec: Any) -> Any:
    # rosbags Nodetype: BASE=1 (name, bound), NAME=2 (type name), ARRAY=3 / SEQUENCE=4
    # ((subkind, subspec), length).
    if kind == 1:
        return ("base", spec[0], spec[1])
    if kind == 2:
        return ("msg", _layout(fielddefs, spec))
    (subkind, subspec), length = spec
    return ("array" if kind == 3 else "seq", _node(fielddefs, int(subkind), subspec), length)


def parser_for(
    msgtype: str, fielddefs: dict[str, Any], *, ros1: bool
) -> Callable[[Buffer], Any] | None:
    """A zero-copy parser for ``msgtype`` if the recording's definition is the standard one."""
    parse = _PARSERS.get(msgtype)
    if parse is None:
        return None
    if msgtype == "tf/msg/tfMessage" and not ros1:
        return None  # tf/tfMessage exists only in ROS1
    if msgtype.startswith("vision_msgs/") and ros1:
        return None  # the vision_msgs views read the 4.x (ROS2) layout
    reference = (ros1_typestore() if ros1 else ros2_typestore()).fielddefs
    ref_type = "tf2_msgs/msg/TFMessage" if msgtype == "tf/msg/tfMessage" else msgtype
    expected = _layout(reference, ref_type)
    if expected is None or _layout(fielddefs, msgtype) != expected:
        return None
    if parse is _laserscan:
        return _laserscan_ros1 if ros1 else _laserscan_cdr  # one call less a message
    cdr = not ros1
    return lambda buf: parse(buf, cdr)
