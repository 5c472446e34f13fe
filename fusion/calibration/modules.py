"""Board detection as pipeline modules, one per modality, each emitting a
:class:`~replay.products.BoardDetection` per new message (logged to Rerun over its image or in
its cloud's frame):

* ``board_camera`` — inputs ``image`` (Image or CompressedImage) and ``camera_info``: the four
  circles (:func:`~fusion.calibration.image.detect_circles`, sub-pixel), the board pose by PnP
  from the CameraInfo, hence the 3D centres; with the optional ``depth`` (a depth image
  registered to the camera), the 3D centres from the plate's plane in it instead;
* ``board_stereo`` — inputs ``left``, ``right`` (rectified images) and their ``left_info``,
  ``right_info``: the circles in both, triangulated with the CameraInfos' ``P``;
* ``board_cloud`` — input ``points`` (PointCloud2): a LiDAR's (``kind = "lidar"``, scan lines
  from its ``ring`` field or, without one, its beams' elevations) or a depth camera's organised
  cloud (``kind = "depth"``, scan lines = image rows) through
  :func:`~fusion.calibration.cloud.detect_board_in_cloud`;
* ``board_radar`` — input ``targets`` (PointCloud2 of radar detections with a strength field)
  and optionally ``board`` (another sensor's detection): the strongest reflector near where that
  board's reflector is (through TF), or in a region of interest.

A module handed the same message again (a sensor slower than the pipeline's driver) emits
nothing, so every message is detected once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.calibration.cloud import CloudParams, detect_board_in_cloud, hole_circles
from fusion.calibration.detections import Intrinsics
from fusion.calibration.errors import DetectionError
from fusion.calibration.geometry import BOARD, board_reason
from fusion.calibration.image import (
    board_pose_pnp,
    centres_from_depth,
    detect_circles,
    intrinsics_from_camera_info,
    read_intrinsics,
    triangulate_stereo,
)
from fusion.depth import rotation_matrix
from fusion.errors import FusionError, ModuleConfigError
from fusion.projection import cloud_columns, image_for_display
from replay.errors import TransformError
from replay.module import ModuleFrame
from replay.products import BoardDetection, Product

__all__ = [
    "BoardCameraModule",
    "BoardCameraParams",
    "BoardCloudModule",
    "BoardCloudParams",
    "BoardRadarModule",
    "BoardRadarParams",
    "BoardStereoModule",
    "BoardStereoParams",
    "cloud_field",
]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_field(value: Any, name: str) -> npt.NDArray[Any] | None:
    """One field ``(N,)`` of a PointCloud2 message (``None`` when it has no such field)."""
    cloud = getattr(value, "data", value)
    by_name = {str(f.name): f for f in getattr(cloud, "fields", ())}
    f = by_name.get(name)
    if f is None or int(f.datatype) not in _DTYPES:
        return None
    n = int(cloud.width) * int(cloud.height)
    step = int(cloud.point_step)
    dtype = np.dtype((">" if bool(cloud.is_bigendian) else "<") + _DTYPES[int(f.datatype)])
    raw = np.frombuffer(cloud.data, dtype=np.uint8)
    if raw.size < n * step:
        return None
    rows = raw[: n * step].reshape(n, step)[:, int(f.offset): int(f.offset) + dtype.itemsize]
    out: npt.NDArray[Any] = np.ascontiguousarray(rows).view(dtype).reshape(n)
    return out


def _stamp(value: Any, fallback: int) -> int:
    return int(getattr(value, "stamp_ns", fallback))


def _gray(value: Any, where: str) -> U8:
    """A grey image of an Image or CompressedImage message."""
    import cv2

    image, fmt = image_for_display(value)
    if image is None:
        data = getattr(value, "data", None)
        enc = getattr(data, "encoding", None)
        raise FusionError(f"{where}: cannot read the image (encoding {enc!r}; mono8, rgb8, bgr8, "
                          "png or jpeg)")
    if fmt in ("png", "jpeg"):
        decoded = cv2.imdecode(np.asarray(image, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
        if decoded is None:
            raise FusionError(f"{where}: the compressed image does not decode")
        return np.asarray(decoded, dtype=np.uint8)
    if fmt == "rgb8":
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY), np.uint8)
    if fmt == "bgr8":
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY), np.uint8)
    return np.ascontiguousarray(image, dtype=np.uint8)


def _depth_m(value: Any, where: str) -> F64:
    """``(H, W)`` depth in m of a ``sensor_msgs/Image`` (16UC1 / mono16 in mm, 32FC1 in m);
    0 where there is none."""
    msg = getattr(value, "data", value)
    enc = str(getattr(msg, "encoding", "")).upper()
    kinds = {"16UC1": ("u2", 0.001), "MONO16": ("u2", 0.001), "32FC1": ("f4", 1.0)}
    if enc not in kinds:
        raise FusionError(f"{where}: depth image encoding {enc.lower()!r} (16UC1 in mm or "
                          "32FC1 in m)")
    code, scale = kinds[enc]
    dtype = np.dtype((">" if bool(getattr(msg, "is_bigendian", False)) else "<") + code)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < w * dtype.itemsize or raw.size < h * step:
        raise FusionError(f"{where}: depth image of {raw.size} bytes for {w}×{h} (step {step})")
    rows = raw[: h * step].reshape(h, step)[:, : w * dtype.itemsize]
    out = np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(np.float64) * scale
    return np.where(np.isfinite(out), out, 0.0)


class _PerMessage:
    """What the detection modules share: each message is detected once (a sensor slower than
    the pipeline's driver hands the same message to several frames)."""

    _last_stamp: int | None = None

    def reset(self) -> None:
        self._last_stamp = None

    def _fresh(self, frame: ModuleFrame, name: str) -> tuple[Any, int] | None:
        msg = frame.get(name)
        if msg is None:
            return None
        stamp = _stamp(msg, frame.stamp_ns)
        if stamp == self._last_stamp:
            return None
        self._last_stamp = stamp
        return msg, stamp


def _xyz(msg: Any, where: str) -> tuple[F64, str]:
    x, y, z, frame_id = cloud_columns(msg, source=where)
    return np.stack([x, y, z], axis=1).astype(np.float64), frame_id


def _frame_of(value: Any) -> str:
    data = getattr(value, "data", value)
    return str(getattr(getattr(data, "header", None), "frame_id", "") or "").lstrip("/")


# -- camera -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardCameraParams:
    """``sensor``: the name in the detections (``camera1``, …); ``intrinsics_file``: a
    ``camera_calibration`` INI/YAML used instead of the CameraInfo; PnP solutions whose centres
    reproject worse than ``max_reprojection_px`` are rejected; ``with_image`` carries the image
    for the Rerun view."""

    sensor: str = "camera1"
    intrinsics_file: str = ""
    min_radius_px: float = 4.0
    max_radius_px: float = 120.0
    max_reprojection_px: float = 1.0
    with_image: bool = True
    tolerance: float = 0.25
    """With a ``depth`` input: the board test's relative tolerance on the 3D centres."""

    def __post_init__(self) -> None:
        if not self.sensor:
            raise ModuleConfigError("board_camera", "sensor", "must name the sensor")
        if not 0 < self.min_radius_px < self.max_radius_px:
            raise ModuleConfigError("board_camera", "min_radius_px",
                                    "needs 0 < min_radius_px < max_radius_px")
        if not 0 < self.tolerance < 1:
            raise ModuleConfigError("board_camera", "tolerance", f"must be in (0, 1), got "
                                    f"{self.tolerance!r}")


def _outline_px(intr: Intrinsics, rotation: F64, translation: F64) -> F64:
    t = np.linspace(0.0, 2 * math.pi, 33)
    r = BOARD.hole_radius_m
    ring = np.stack([r * np.cos(t), r * np.sin(t), np.zeros_like(t)], axis=1)
    pts = BOARD.centres_in_board[:, None, :] + ring[None]
    return intr.project(pts @ rotation.T + translation)


class BoardCameraModule(_PerMessage):
    """Inputs ``image``, ``camera_info``, optional ``depth``; output ``board``."""

    name: ClassVar[str] = "board_camera"
    inputs: ClassVar[tuple[str, ...]] = ("image", "camera_info", "depth")
    optional_inputs: ClassVar[tuple[str, ...]] = ("camera_info", "depth")
    outputs: ClassVar[tuple[str, ...]] = ("board",)
    Params = BoardCameraParams

    def __init__(self, params: BoardCameraParams | None = None) -> None:
        self.params = params or BoardCameraParams()
        self._file: Intrinsics | None = None
        if self.params.intrinsics_file:
            self._file = read_intrinsics(self.params.intrinsics_file)
        self.reset()

    def reset(self) -> None:
        _PerMessage.reset(self)
        self._intrinsics: Intrinsics | None = self._file

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        info = frame.get("camera_info")
        if info is not None and self._file is None:
            self._intrinsics = intrinsics_from_camera_info(getattr(info, "data", info))
        fresh = self._fresh(frame, "image")
        if fresh is None:
            return {}
        msg, stamp = fresh
        p = self.params
        where = f"{self.name} {p.sensor} ({getattr(msg, 'topic', 'image')})"
        gray = _gray(msg, where)
        shown, fmt = image_for_display(msg) if p.with_image else (None, "")
        base: dict[str, Any] = {"stamp_ns": stamp, "frame_id": _frame_of(msg), "sensor": p.sensor,
                                "kind": "camera", "image": shown, "image_format": fmt}
        base["height_px"], base["width_px"] = gray.shape[:2]
        intr = self._intrinsics
        if intr is None:
            return {"board": BoardDetection(**base, reason="no intrinsics (no CameraInfo yet)")}
        base.update(camera_k=intr.k, camera_d=intr.dist)
        det = detect_circles(gray, min_radius_px=p.min_radius_px, max_radius_px=p.max_radius_px)
        if det.centres_px is None:
            return {"board": BoardDetection(**base, reason=det.reason)}
        try:
            pnp = board_pose_pnp(det.centres_px, intr, edges_px=det.edges_px)
        except DetectionError as err:
            return {"board": BoardDetection(**base, centres_px=det.centres_px,
                                            reason=f"PnP failed: {err.reason}")}
        if pnp.reprojection_px > p.max_reprojection_px:
            return {"board": BoardDetection(
                **base, centres_px=det.centres_px,
                reason=f"PnP reprojection {pnp.reprojection_px:.2f} px > "
                       f"{p.max_reprojection_px:g} px")}
        centres_px = pnp.centres_px if pnp.centres_px is not None else det.centres_px
        outline = _outline_px(intr, pnp.rotation, pnp.translation_m)
        depth = frame.get("depth")
        if depth is not None and det.radii_px is not None:
            # 3D centres from the registered depth image; without camera_k the accumulation
            # averages them (as a stereo camera's) instead of solving PnP on the mean pixels
            del base["camera_k"], base["camera_d"]
            depth_m = _depth_m(depth, where)
            if depth_m.shape != gray.shape[:2]:
                raise FusionError(f"{where}: the depth image is {depth_m.shape[1]}×"
                                  f"{depth_m.shape[0]}, the image {gray.shape[1]}×"
                                  f"{gray.shape[0]} (it must be registered to the camera)")
            found = centres_from_depth(centres_px, det.radii_px, depth_m, intr)
            reason = found if isinstance(found, str) else board_reason(found, BOARD,
                                                                       tolerance=p.tolerance)
            if isinstance(found, str) or reason is not None:
                return {"board": BoardDetection(**base, centres_px=centres_px,
                                                reason=str(reason))}
            return {"board": BoardDetection(**base, centres_m=found, centres_px=centres_px,
                                            outline_px=outline)}
        return {"board": BoardDetection(
            **base, centres_m=pnp.centres_in_camera, centres_px=centres_px, outline_px=outline)}


# -- stereo -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardStereoParams:
    """``sensor``: the name in the detections; the triangulated centres must pass the board
    test (spacing within ``tolerance``, planar)."""

    sensor: str = "stereo1"
    tolerance: float = 0.25
    min_radius_px: float = 4.0
    max_radius_px: float = 120.0


class BoardStereoModule(_PerMessage):
    """Inputs ``left``, ``right``, ``left_info``, ``right_info`` (rectified pair); output
    ``board`` (3D centres in the left camera's frame)."""

    name: ClassVar[str] = "board_stereo"
    inputs: ClassVar[tuple[str, ...]] = ("left", "right", "left_info", "right_info")
    outputs: ClassVar[tuple[str, ...]] = ("board",)
    Params = BoardStereoParams

    def __init__(self, params: BoardStereoParams | None = None) -> None:
        self.params = params or BoardStereoParams()
        self.reset()

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        right, li, ri = frame.get("right"), frame.get("left_info"), frame.get("right_info")
        if right is None or li is None or ri is None:
            return {}
        fresh = self._fresh(frame, "left")
        if fresh is None:
            return {}
        left, stamp = fresh
        p = self.params
        base: dict[str, Any] = {"stamp_ns": stamp, "frame_id": _frame_of(left),
                                "sensor": p.sensor, "kind": "camera"}
        found = []
        for msg in (left, right):
            det = detect_circles(_gray(msg, f"{self.name} {p.sensor}"),
                                 min_radius_px=p.min_radius_px, max_radius_px=p.max_radius_px)
            if det.centres_px is None:
                return {"board": BoardDetection(**base, reason=det.reason)}
            found.append(det.centres_px)
        p_left, p_right = (np.asarray(getattr(getattr(i, "data", i), "p", None)
                                      if hasattr(getattr(i, "data", i), "p")
                                      else getattr(i, "data", i).P, np.float64).reshape(3, 4)
                           for i in (li, ri))
        centres = triangulate_stereo(found[0], found[1], p_left, p_right)
        reason = board_reason(centres, BOARD, tolerance=p.tolerance)
        if reason is not None:
            return {"board": BoardDetection(**base, centres_px=found[0], reason=reason)}
        return {"board": BoardDetection(**base, centres_m=centres, centres_px=found[0])}


# -- LiDAR and depth camera ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardCloudParams(CloudParams):
    """The cloud detector's parameters (:class:`~fusion.calibration.cloud.CloudParams`) and:
    ``sensor``, the name in the detections; ``kind``, ``lidar`` or ``depth``; ``up``, the
    sensor frame's up direction (default: +z for a LiDAR, -y for a depth camera's optical
    frame); ``ring_field``, a LiDAR's ring field (absent: rings from the beams' elevations);
    ``with_plate``, ``with_cloud``: carry the plate's points, the whole cloud for the Rerun
    view."""

    sensor: str = "lidar1"
    kind: str = "lidar"
    up: tuple[float, float, float] | None = None
    ring_field: str = "ring"
    with_plate: bool = True
    with_cloud: bool = True

    def __post_init__(self) -> None:
        CloudParams.__post_init__(self)
        if self.kind not in ("lidar", "depth"):
            raise ModuleConfigError("board_cloud", "kind",
                                    f"{self.kind!r} is not one of lidar, depth")
        if self.up is not None and (len(self.up) != 3 or not any(self.up)):
            raise ModuleConfigError("board_cloud", "up", "must be a non-zero 3-vector")

    def detector(self) -> CloudParams:
        names = [f.name for f in fields(CloudParams)]
        return CloudParams(**{n: getattr(self, n) for n in names})


def _rings_from_elevation(xyz: F64) -> npt.NDArray[np.int64]:
    """Scan lines of a LiDAR cloud without a ring field: its beams' elevations, rounded to
    0.1° and merged where they differ by less than 0.3°."""
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    levels = np.unique(np.round(el[np.isfinite(el)], 1))
    if not levels.size:
        return np.zeros(len(xyz), np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(levels) > 0.3) + 1])
    edges = levels[starts]
    out: npt.NDArray[np.int64] = np.clip(np.searchsorted(edges, np.round(el, 1), side="right")
                                         - 1, 0, None).astype(np.int64)
    return out


class BoardCloudModule(_PerMessage):
    """Input ``points`` (PointCloud2); output ``board``."""

    name: ClassVar[str] = "board_cloud"
    inputs: ClassVar[tuple[str, ...]] = ("points",)
    outputs: ClassVar[tuple[str, ...]] = ("board",)
    Params = BoardCloudParams

    def __init__(self, params: BoardCloudParams | None = None) -> None:
        self.params = params or BoardCloudParams()
        self._detector = self.params.detector()
        self.reset()

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        fresh = self._fresh(frame, "points")
        if fresh is None:
            return {}
        msg, stamp = fresh
        p = self.params
        where = f"{self.name} {p.sensor}: points"
        xyz, frame_id = _xyz(msg, where)
        cloud = getattr(msg, "data", msg)
        if p.kind == "lidar":
            ring = cloud_field(msg, p.ring_field)
            lines = ring.astype(np.int64) if ring is not None else _rings_from_elevation(xyz)
            order = np.arctan2(xyz[:, 1], xyz[:, 0])
            up = np.array(p.up if p.up is not None else (0.0, 0.0, 1.0))
        else:
            h, w = int(cloud.height), int(cloud.width)
            if h < 2:
                raise FusionError(f"{where}: kind 'depth' needs an organised cloud (height > 1, "
                                  f"got {h} × {w})")
            lines = np.repeat(np.arange(h, dtype=np.int64), w)
            order = np.tile(np.arange(w, dtype=np.float64), h)
            up = np.array(p.up if p.up is not None else (0.0, -1.0, 0.0))
        det = detect_board_in_cloud(xyz, lines=lines, order=order, up=up, params=self._detector)
        base: dict[str, Any] = {"stamp_ns": stamp, "frame_id": frame_id, "sensor": p.sensor,
                                "kind": p.kind}
        if p.with_cloud:
            base["cloud_m"] = np.asarray(xyz[np.isfinite(xyz).all(axis=1)], dtype=np.float32)
        if det.centres is None or det.normal is None:
            return {"board": BoardDetection(**base, reason=det.reason)}
        return {"board": BoardDetection(
            **base, centres_m=det.centres, edges_m=det.edges,
            plate_m=det.plate if p.with_plate else np.zeros((0, 3)),
            outline_m=hole_circles(det.centres, det.normal, BOARD.hole_radius_m))}


# -- radar --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardRadarParams:
    """``sensor``: the name (``radar1``); ``dims``: 2 (range and azimuth: the reflector on the
    radar's plane) or 3; ``strength_field``: the field ranking the targets (RCS, intensity,
    SNR); with a ``board`` input, only targets within ``gate_m`` of where that board's
    reflector is (``radar_offset_m`` behind its centre) count; ``roi_m`` limits the targets to
    a box ``(x_min, x_max, y_min, y_max, z_min, z_max)`` in the radar frame."""

    sensor: str = "radar1"
    dims: int = 2
    strength_field: str = "rcs"
    gate_m: float = 0.5
    roi_m: tuple[float, float, float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.dims not in (2, 3):
            raise ModuleConfigError("board_radar", "dims", f"must be 2 or 3, got {self.dims}")
        if not self.gate_m > 0:
            raise ModuleConfigError("board_radar", "gate_m", "must be > 0")


class BoardRadarModule(_PerMessage):
    """Inputs ``targets`` (PointCloud2), optional ``board``; output ``board`` (one reflector)."""

    name: ClassVar[str] = "board_radar"
    inputs: ClassVar[tuple[str, ...]] = ("targets", "board")
    optional_inputs: ClassVar[tuple[str, ...]] = ("board",)  # or ``roi_m``
    outputs: ClassVar[tuple[str, ...]] = ("board",)
    Params = BoardRadarParams

    def __init__(self, params: BoardRadarParams | None = None) -> None:
        self.params = params or BoardRadarParams()
        self.reset()

    def _predicted(self, frame: ModuleFrame, board: BoardDetection, radar_frame: str,
                   stamp: int) -> F64 | None:
        """Where the other sensor's board puts the reflector, in the radar frame."""
        if not board.found or board.centres_m.shape[0] != 4:
            return None
        c = board.centres_m
        mean = c.mean(axis=0)
        normal = np.linalg.svd(c - mean)[2][2]
        if normal @ mean < 0:
            normal = -normal
        target: F64 = mean + BOARD.radar_offset_m * normal
        if board.frame_id == radar_frame:
            return target
        if frame.tf is None:
            raise FusionError(f"{self.name} {self.params.sensor}: no TF tree to move the board "
                              f"from {board.frame_id!r} into {radar_frame!r}")
        try:
            pose = frame.tf.lookup_pose(radar_frame, board.frame_id, stamp)
        except TransformError as err:
            raise FusionError(f"{self.name} {self.params.sensor}: no transform from "
                              f"{board.frame_id!r} to {radar_frame!r}: {err}") from err
        out = rotation_matrix(pose.rotation_xyzw) @ target + np.asarray(pose.translation_m)
        return np.asarray(out, dtype=np.float64)

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        fresh = self._fresh(frame, "targets")
        if fresh is None:
            return {}
        msg, stamp = fresh
        p = self.params
        where = f"{self.name} {p.sensor}: targets"
        xyz, frame_id = _xyz(msg, where)
        strength = cloud_field(msg, p.strength_field)
        if strength is None:
            raise FusionError(f"{where}: no field {p.strength_field!r} to rank the targets by "
                              "(set strength_field)")
        ok = np.isfinite(xyz).all(axis=1) & np.isfinite(strength)
        if p.roi_m is not None:
            lo, hi = np.array(p.roi_m[0::2]), np.array(p.roi_m[1::2])
            ok &= np.all((xyz >= lo) & (xyz <= hi), axis=1)
        kind = "radar" if p.dims == 2 else "radar3d"
        base: dict[str, Any] = {"stamp_ns": stamp, "frame_id": frame_id, "sensor": p.sensor,
                                "kind": kind}
        board = frame.get("board")
        if isinstance(board, BoardDetection):
            predicted = self._predicted(frame, board, frame_id, stamp)
            if predicted is None:
                return {"board": BoardDetection(**base, reason="the other sensor saw no board")}
            d = xyz - predicted
            if p.dims == 2:  # the radar measures no elevation
                d = np.stack([np.hypot(xyz[:, 0], xyz[:, 1]) - np.hypot(*predicted[:2]),
                              np.hypot(xyz[:, 0], xyz[:, 1])
                              * (np.arctan2(xyz[:, 1], xyz[:, 0])
                                 - math.atan2(predicted[1], predicted[0]))], axis=1)
            ok &= np.linalg.norm(d, axis=1) < p.gate_m
        if not ok.any():
            return {"board": BoardDetection(**base, reason="no radar target near the board")}
        best = int(np.flatnonzero(ok)[np.argmax(strength[ok])])
        point = xyz[best].copy()
        if p.dims == 2:
            point[2] = 0.0
        return {"board": BoardDetection(**base, centres_m=point[None, :])}
