"""The driving topic contract in code: topic and frame names, the ground-truth object message
type, and the message builders the KITTI converter and the driving simulator share, so both
write the same topics, types and frames (``docs/driving.md`` documents the contract).

The per-frame arrays (``Detection2DArray``, ``Detection3DArray``, the ground-truth objects and
the embedding matrix) are serialised here straight to ROS2 CDR with :mod:`struct` — a drive
writes tens of thousands of them and rosbags' message objects cost ~50 µs per detection; the
bytes equal ``serialize_cdr`` of the same message (tested). Sensor messages (clouds, images,
CameraInfo, TF) go through the writer's typestore.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "CAMERA_FRAME",
    "CLASSES",
    "GT_OBJECT_MSGS",
    "LIDAR_FRAME",
    "TOPICS",
    "BoxSet2D",
    "BoxSet3D",
    "ObjectStates",
    "camera_info",
    "compressed_image",
    "encode_boxes_2d",
    "encode_boxes_3d",
    "encode_embeddings",
    "encode_objects",
    "point_cloud_xyzi",
    "quaternions_from_matrices",
    "raw_image",
    "register_driving_types",
    "tf_message",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

BASE_FRAME = "base_link"
ODOM_FRAME = "odom"
LIDAR_FRAME = "lidar"
CAMERA_FRAME = "camera"
CLASSES = ("Car", "Pedestrian", "Cyclist")
"""The classes every driving recording uses (KITTI names), in score-vector order."""

POINTS = "/lidar/points"
IMAGE = "/camera/image/compressed"
IMAGE_RAW = "/camera/image"
CAMERA_INFO = "/camera/camera_info"
TF = "/tf"
TF_STATIC = "/tf_static"
CAMERA_DETECTIONS = "/detections/camera"
CAMERA_EMBEDDINGS = "/detections/camera/embeddings"
LIDAR_DETECTIONS = "/detections/lidar"
LIDAR_DETECTIONS_2D = "/detections/lidar/boxes_2d"
GT_2D = "/ground_truth/detections"
GT_3D = "/ground_truth/detections_3d"
GT_OBJECTS = "/ground_truth/objects"

TOPICS: dict[str, str] = {
    POINTS: "sensor_msgs/msg/PointCloud2",
    IMAGE: "sensor_msgs/msg/CompressedImage",
    IMAGE_RAW: "sensor_msgs/msg/Image",
    CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    CAMERA_DETECTIONS: "vision_msgs/msg/Detection2DArray",
    CAMERA_EMBEDDINGS: "std_msgs/msg/Float32MultiArray",
    LIDAR_DETECTIONS: "vision_msgs/msg/Detection3DArray",
    LIDAR_DETECTIONS_2D: "vision_msgs/msg/Detection2DArray",
    GT_2D: "vision_msgs/msg/Detection2DArray",
    GT_3D: "vision_msgs/msg/Detection3DArray",
    GT_OBJECTS: "fusion_replay_msgs/msg/GroundTruthObjectArray",
}
"""Every topic of the contract and its type (a recording writes the ones it has data for)."""

GT_OBJECT_MSGS = {
    "fusion_replay_msgs/msg/GroundTruthObject": (
        "string id\n"
        "string class_id\n"
        "float32 truncation\n"
        "uint8 occlusion\n"
        "float32 visibility\n"
        "int32 lidar_points\n"
        "bool in_image\n"
    ),
    "fusion_replay_msgs/msg/GroundTruthObjectArray": (
        "std_msgs/Header header\nfusion_replay_msgs/GroundTruthObject[] objects\n"
    ),
}
"""``/ground_truth/objects``: per ground-truth object (``id`` = the track id of
``/ground_truth/detections_3d``) the KITTI truncation (0..1, share of the image box outside the
image), occlusion level (0 fully visible, 1 partly, 2 largely occluded, 3 unknown / not visible),
visible share of its image area (NaN when unknown, as for KITTI labels), LiDAR returns on it in
the frame's sweep (-1 unknown) and whether its box lies (partly) in the image."""


def register_driving_types(store: Any) -> None:
    """Add the ground-truth object types to a (fresh, writer-owned) typestore."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for name, text in GT_OBJECT_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)


# ---------------------------------------------------------------------------------------------
# Box sets: what one array message carries.


@dataclass(frozen=True, slots=True, kw_only=True)
class BoxSet2D:
    """Image boxes ``(N, 4)`` x1, y1, x2, y2 (px); ``scores (N, C)`` per class of
    ``class_names`` (NaN: no hypothesis written); ``ids`` ("" for detections); optional
    ``centres_in_camera_m (N, 3)`` written as each hypothesis's pose (zeros: unknown)."""

    xyxy_px: F64
    scores: F64
    class_names: tuple[str, ...]
    ids: tuple[str, ...] = ()
    centres_in_camera_m: F64 | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class BoxSet3D:
    """Oriented boxes: ``centres_m (N, 3)``, ``sizes_lwh_m (N, 3)``, ``quats_xyzw (N, 4)``;
    scores and ids as in :class:`BoxSet2D`."""

    centres_m: F64
    sizes_lwh_m: F64
    quats_xyzw: F64
    scores: F64
    class_names: tuple[str, ...]
    ids: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True, kw_only=True)
class ObjectStates:
    """Per ground-truth object: see :data:`GT_OBJECT_MSGS`."""

    ids: tuple[str, ...]
    class_names: tuple[str, ...]
    truncation: F64
    occlusion: npt.NDArray[np.int64]
    visibility: F64
    lidar_points: npt.NDArray[np.int64]
    in_image: npt.NDArray[np.bool_]


def one_hot(labels: Sequence[str]) -> tuple[F64, tuple[str, ...]]:
    """Scores for ground truth: 1 for each object's class, no other hypothesis."""
    names = tuple(dict.fromkeys(labels))
    scores = np.full((len(labels), len(names)), np.nan)
    for i, label in enumerate(labels):
        scores[i, names.index(label)] = 1.0
    return scores, names


# ---------------------------------------------------------------------------------------------
# CDR (little-endian, XCDR1 as rosbags writes it): alignment counts from the byte after the
# 4-byte encapsulation header.

_HEAD = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")


class _Fmt:
    """Builds the ``struct`` format of one CDR element that starts ``pos`` bytes (mod 8) into
    the payload; padding is explicit, so one ``pack`` call writes the element."""

    __slots__ = ("parts", "pos", "start")

    def __init__(self, pos: int) -> None:
        self.parts: list[str] = []
        self.pos = self.start = pos

    def align(self, n: int) -> None:
        pad = -self.pos % n
        if pad:
            self.parts.append(f"{pad}x")
            self.pos += pad

    def add(self, code: str, size: int, align: int) -> None:
        self.align(align)
        self.parts.append(code)
        self.pos += size

    def string(self, n: int) -> None:
        self.add("I", 4, 4)
        self.parts.append(f"{n + 1}s")
        self.pos += n + 1

    def zeros(self, n: int) -> None:
        self.parts.append(f"{n}x")
        self.pos += n

    def done(self) -> tuple[struct.Struct, int]:
        return struct.Struct("<" + "".join(self.parts)), self.pos - self.start


def _header_results(f: _Fmt, frame_len: int, class_lens: tuple[int, ...]) -> None:
    f.add("iI", 8, 4)
    f.string(frame_len)
    f.add("I", 4, 4)
    for n in class_lens:
        f.string(n)
        f.add("8d", 64, 8)  # score, pose position and orientation
        f.zeros(36 * 8)  # covariance


@functools.cache
def _det2d(pos8: int, frame_len: int, class_lens: tuple[int, ...],
           id_len: int) -> tuple[struct.Struct, int]:
    f = _Fmt(pos8)
    _header_results(f, frame_len, class_lens)
    f.add("5d", 40, 8)
    f.string(id_len)
    return f.done()


@functools.cache
def _det3d(pos8: int, frame_len: int, class_lens: tuple[int, ...],
           id_len: int) -> tuple[struct.Struct, int]:
    f = _Fmt(pos8)
    _header_results(f, frame_len, class_lens)
    f.add("10d", 80, 8)
    f.string(id_len)
    return f.done()


@functools.cache
def _obj(pos8: int, id_len: int, class_len: int) -> tuple[struct.Struct, int]:
    f = _Fmt(pos8)
    f.string(id_len)
    f.string(class_len)
    f.add("f", 4, 4)
    f.add("B", 1, 1)
    f.add("fi?", 9, 4)
    return f.done()


def _array(stamp_ns: int, frame_id: str, n: int) -> bytearray:
    f = _Fmt(0)
    f.add("iI", 8, 4)
    f.string(len(frame_id.encode()))
    f.add("I", 4, 4)
    fmt, _size = f.done()
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    raw = frame_id.encode()
    return bytearray(_HEAD + fmt.pack(sec, nsec, len(raw) + 1, raw + b"\x00", n))


@functools.lru_cache(maxsize=4096)
def _enc(text: str) -> tuple[int, bytes]:
    """A CDR string's length field (bytes + NUL) and its bytes with the NUL."""
    raw = text.encode()
    return len(raw) + 1, raw + b"\x00"


def _hypotheses(row: list[float], names: list[tuple[int, bytes]],
                pos: Sequence[float]) -> tuple[tuple[int, ...], list[object]]:
    lens: list[int] = []
    args: list[object] = []
    x, y, z = pos
    for k, v in enumerate(row):
        if v != v:  # noqa: PLR0124 - NaN: no hypothesis
            continue
        size, raw = names[k]
        lens.append(size - 1)
        args += (size, raw, v, x, y, z, 0.0, 0.0, 0.0, 1.0)
    return tuple(lens), args


def encode_boxes_2d(stamp_ns: int, frame_id: str, boxes: BoxSet2D) -> bytes:
    """A ``vision_msgs/msg/Detection2DArray`` (every detection's header = the array's)."""
    n = boxes.xyxy_px.shape[0]
    b = _array(stamp_ns, frame_id, n)
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    f_size, f_raw = _enc(frame_id)
    names = [_enc(c) for c in boxes.class_names]
    ids = [_enc(i) for i in boxes.ids] if boxes.ids else [_enc("")] * n
    zero = [0.0, 0.0, 0.0]
    centres = [zero] * n if boxes.centres_in_camera_m is None else (
        boxes.centres_in_camera_m.tolist())
    scores, xyxy = boxes.scores.tolist(), boxes.xyxy_px.tolist()
    pos = len(b) - 4
    for i in range(n):
        lens, hyp = _hypotheses(scores[i], names, centres[i])
        i_size, i_raw = ids[i]
        fmt, size = _det2d(pos % 8, f_size - 1, lens, i_size - 1)
        x1, y1, x2, y2 = xyxy[i]
        b += fmt.pack(sec, nsec, f_size, f_raw, len(lens), *hyp, (x1 + x2) / 2, (y1 + y2) / 2,
                      0.0, x2 - x1, y2 - y1, i_size, i_raw)
        pos += size
    return bytes(b)


def encode_boxes_3d(stamp_ns: int, frame_id: str, boxes: BoxSet3D) -> bytes:
    """A ``vision_msgs/msg/Detection3DArray``; each hypothesis's pose is the box centre."""
    n = boxes.centres_m.shape[0]
    b = _array(stamp_ns, frame_id, n)
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    f_size, f_raw = _enc(frame_id)
    names = [_enc(c) for c in boxes.class_names]
    ids = [_enc(i) for i in boxes.ids] if boxes.ids else [_enc("")] * n
    c, s, q = boxes.centres_m.tolist(), boxes.sizes_lwh_m.tolist(), boxes.quats_xyzw.tolist()
    scores = boxes.scores.tolist()
    pos = len(b) - 4
    for i in range(n):
        lens, hyp = _hypotheses(scores[i], names, c[i])
        i_size, i_raw = ids[i]
        fmt, size = _det3d(pos % 8, f_size - 1, lens, i_size - 1)
        b += fmt.pack(sec, nsec, f_size, f_raw, len(lens), *hyp, *c[i], *q[i], *s[i], i_size,
                      i_raw)
        pos += size
    return bytes(b)


def encode_objects(stamp_ns: int, frame_id: str, objects: ObjectStates) -> bytes:
    """A ``fusion_replay_msgs/msg/GroundTruthObjectArray``."""
    n = len(objects.ids)
    b = _array(stamp_ns, frame_id, n)
    trunc, occ = objects.truncation.tolist(), objects.occlusion.tolist()
    vis, pts, inside = (objects.visibility.tolist(), objects.lidar_points.tolist(),
                        objects.in_image.tolist())
    pos = len(b) - 4
    for i in range(n):
        i_size, i_raw = _enc(objects.ids[i])
        c_size, c_raw = _enc(objects.class_names[i])
        fmt, size = _obj(pos % 8, i_size - 1, c_size - 1)
        b += fmt.pack(i_size, i_raw, c_size, c_raw, trunc[i], int(occ[i]), vis[i], int(pts[i]),
                      bool(inside[i]))
        pos += size
    return bytes(b)


def encode_embeddings(matrix: F32) -> bytes:
    """A ``std_msgs/msg/Float32MultiArray`` holding an ``(N, D)`` matrix, row-major, dims
    labelled ``detections`` and ``embedding``."""
    n, d = matrix.shape
    b = bytearray(_HEAD)
    b += _U32.pack(2)
    for label, size, stride in (("detections", n, n * d), ("embedding", d, d)):
        raw = label.encode()
        b += _U32.pack(len(raw) + 1) + raw + b"\x00"
        b += bytes(-(len(b) - 4) % 4)
        b += struct.pack("<II", size, stride)
    b += struct.pack("<II", 0, n * d)  # data_offset, then the data's length
    b += np.ascontiguousarray(matrix, dtype="<f4").tobytes()
    return bytes(b)


# ---------------------------------------------------------------------------------------------
# Sensor messages, through the typestore.


def _stamp(t: Any, stamp_ns: int) -> Any:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def _hdr(t: Any, stamp_ns: int, frame_id: str) -> Any:
    return t["std_msgs/msg/Header"](stamp=_stamp(t, stamp_ns), frame_id=frame_id)


def point_cloud_xyzi(store: Any, stamp_ns: int, frame_id: str, points: F32) -> Any:
    """``sensor_msgs/msg/PointCloud2`` of ``(N, 4) float32`` x, y, z, intensity (dense)."""
    t = store.types
    field = t["sensor_msgs/msg/PointField"]
    fields = [field(name=name, offset=4 * i, datatype=field.FLOAT32, count=1)
              for i, name in enumerate(("x", "y", "z", "intensity"))]
    data = np.ascontiguousarray(points, dtype="<f4").reshape(-1).view(np.uint8)
    n = points.shape[0]
    return t["sensor_msgs/msg/PointCloud2"](
        header=_hdr(t, stamp_ns, frame_id), height=1, width=n, fields=fields,
        is_bigendian=False, point_step=16, row_step=16 * n, data=data, is_dense=True)


def compressed_image(store: Any, stamp_ns: int, frame_id: str, fmt: str, data: bytes) -> Any:
    t = store.types
    return t["sensor_msgs/msg/CompressedImage"](
        header=_hdr(t, stamp_ns, frame_id), format=fmt,
        data=np.frombuffer(data, dtype=np.uint8))


def raw_image(store: Any, stamp_ns: int, frame_id: str, rgb: npt.NDArray[np.uint8]) -> Any:
    """``sensor_msgs/msg/Image`` rgb8 from an ``(H, W, 3)`` array."""
    t = store.types
    h, w = rgb.shape[:2]
    return t["sensor_msgs/msg/Image"](
        header=_hdr(t, stamp_ns, frame_id), height=h, width=w, encoding="rgb8",
        is_bigendian=0, step=3 * w, data=np.ascontiguousarray(rgb).reshape(-1))


def camera_info(store: Any, stamp_ns: int, frame_id: str, *, width: int, height: int,
                p: F64) -> Any:
    """A rectified pinhole camera: ``P`` (3x4) as given, ``K`` its left 3x3, no distortion
    (``plumb_bob`` with zeros), ``R`` identity."""
    t = store.types
    return t["sensor_msgs/msg/CameraInfo"](
        header=_hdr(t, stamp_ns, frame_id), height=height, width=width,
        distortion_model="plumb_bob", d=np.zeros(5), k=np.asarray(p[:, :3], float).reshape(9),
        r=np.eye(3).reshape(9), p=np.asarray(p, float).reshape(12), binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))


def tf_message(store: Any, stamp_ns: int,
               edges: Sequence[tuple[str, str, Sequence[float], Sequence[float]]]) -> Any:
    """``tf2_msgs/msg/TFMessage`` of ``(parent, child, xyz, quat_xyzw)`` poses of the child."""
    t = store.types
    out = []
    for parent, child, xyz, q in edges:
        out.append(t["geometry_msgs/msg/TransformStamped"](
            header=_hdr(t, stamp_ns, parent), child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](
                    x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                rotation=t["geometry_msgs/msg/Quaternion"](
                    x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))))
    return t["tf2_msgs/msg/TFMessage"](transforms=out)


def quaternions_from_matrices(rot: F64) -> F64:
    """``(N, 3, 3)`` rotation matrices (nearly orthonormal) → ``(N, 4)`` unit quaternions xyzw,
    orthonormalised first (polar decomposition); Shepperd's method per matrix."""
    u, _s, vt = np.linalg.svd(np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3))
    r = u @ vt
    r = np.where(np.linalg.det(r)[:, None, None] < 0, -r, r)
    d0, d1, d2 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    cand = np.stack([d0 + d1 + d2, d0, d1, d2], axis=1)
    pick = np.argmax(cand, axis=1)
    q = np.empty((r.shape[0], 4))
    for k in range(4):
        m = pick == k
        if not m.any():
            continue
        rr = r[m]
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + rr[:, 0, 0] + rr[:, 1, 1] + rr[:, 2, 2])
            q[m] = np.stack([(rr[:, 2, 1] - rr[:, 1, 2]) / s, (rr[:, 0, 2] - rr[:, 2, 0]) / s,
                             (rr[:, 1, 0] - rr[:, 0, 1]) / s, s / 4], axis=1)
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + rr[:, 0, 0] - rr[:, 1, 1] - rr[:, 2, 2])
            q[m] = np.stack([s / 4, (rr[:, 0, 1] + rr[:, 1, 0]) / s,
                             (rr[:, 0, 2] + rr[:, 2, 0]) / s, (rr[:, 2, 1] - rr[:, 1, 2]) / s],
                            axis=1)
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + rr[:, 1, 1] - rr[:, 0, 0] - rr[:, 2, 2])
            q[m] = np.stack([(rr[:, 0, 1] + rr[:, 1, 0]) / s, s / 4,
                             (rr[:, 1, 2] + rr[:, 2, 1]) / s, (rr[:, 0, 2] - rr[:, 2, 0]) / s],
                            axis=1)
        else:
            s = 2.0 * np.sqrt(1.0 + rr[:, 2, 2] - rr[:, 0, 0] - rr[:, 1, 1])
            q[m] = np.stack([(rr[:, 0, 2] + rr[:, 2, 0]) / s, (rr[:, 1, 2] + rr[:, 2, 1]) / s,
                             s / 4, (rr[:, 1, 0] - rr[:, 0, 1]) / s], axis=1)
    q = np.where(q[:, 3:4] < 0, -q, q)
    out: F64 = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out
