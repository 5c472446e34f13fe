"""Typed products that fusion modules emit and the Rerun sink and metrics consume.

Plain numpy arrays inside; shape, unit and frame are in the names. Every product carries the
stamp of the frame that produced it and the coordinate frame it is expressed in.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = [
    "BoardDetection",
    "BoxMatches",
    "Boxes2D",
    "Boxes3D",
    "ClassEvidence",
    "Grid",
    "ImagePoints",
    "Points",
    "Pose",
    "Product",
    "RangeReading",
    "Scalars",
    "Scan",
    "Text",
    "Tracks",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


def _empty_i64() -> I64:
    return np.zeros(0, dtype=np.int64)


def _empty_f64() -> F64:
    return np.zeros(0, dtype=np.float64)


def _empty_matrix() -> F64:
    return np.zeros((0, 0), dtype=np.float64)


def _empty_xyz() -> F64:
    return np.zeros((0, 3), dtype=np.float64)


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassEvidence:
    """Dempster–Shafer class evidence of ``N`` boxes over the frame ``class_names`` (``C``).

    ``masses`` is ``(N, C + 1)``: the mass of each singleton class, then of Θ (the whole frame,
    "don't know"). ``belief`` and ``plausibility`` are those of the box's chosen (pignistic)
    class, ``conflict`` Dempster's K of the combination (0 for a single-sensor box), ``sources``
    per box ``"camera+lidar"``, ``"camera"`` or ``"lidar"`` (single-sensor boxes pass through with
    their own evidence).
    """

    class_names: tuple[str, ...]
    masses: F64
    belief: F64
    plausibility: F64
    conflict: F64
    sources: tuple[str, ...]

    @property
    def single_sensor(self) -> npt.NDArray[np.bool_]:
        """Per box: True where only one sensor saw it."""
        return np.asarray(["+" not in s for s in self.sources], dtype=bool)


@dataclass(frozen=True, slots=True, kw_only=True)
class Scan:
    """A planar range scan: beam ``i`` points at ``angle_min_rad + i * angle_increment_rad``.

    ``ranges_m`` is ``(N,) float32``; invalid beams are ``nan`` (or ``inf`` for no return).
    """

    stamp_ns: int
    frame_id: str
    angle_min_rad: float
    angle_increment_rad: float
    ranges_m: F32
    range_min_m: float
    range_max_m: float

    @property
    def angles_rad(self) -> F64:
        n = self.ranges_m.shape[0]
        return self.angle_min_rad + self.angle_increment_rad * np.arange(n, dtype=np.float64)

    def points_in_frame(self) -> F32:
        """Valid returns as ``(M, 3) float32`` points in ``frame_id`` (z = 0)."""
        r = self.ranges_m.astype(np.float64)
        a = self.angles_rad
        ok = np.isfinite(r)
        out = np.zeros((int(ok.sum()), 3), dtype=np.float32)
        out[:, 0] = r[ok] * np.cos(a[ok])
        out[:, 1] = r[ok] * np.sin(a[ok])
        return out


@dataclass(frozen=True, slots=True, kw_only=True)
class RangeReading:
    """One range of a cone sensor (ultrasonic, IR): ``range_m`` may be ``nan`` when invalid."""

    stamp_ns: int
    frame_id: str
    range_m: float
    field_of_view_rad: float
    min_range_m: float
    max_range_m: float


@dataclass(frozen=True, slots=True, kw_only=True)
class Points:
    """A point set ``(N, 3) float32`` in ``frame_id``; optional ``(N, 3) uint8`` colours."""

    stamp_ns: int
    frame_id: str
    points: F32
    colors: npt.NDArray[np.uint8] | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Grid:
    """An occupancy grid: ``probability`` is ``(H, W) float32`` in 0..1, ``nan`` unknown.

    Cell ``(row, col)`` has its lower-left corner at
    ``origin_xy_m + (col, row) * resolution_m`` in ``frame_id`` (map_server convention).
    """

    stamp_ns: int
    frame_id: str
    resolution_m: float
    origin_xy_m: tuple[float, float]
    probability: F32


@dataclass(frozen=True, slots=True, kw_only=True)
class Boxes2D:
    """Axis-aligned image boxes ``(N, 4) float64`` as ``x1, y1, x2, y2`` pixels."""

    stamp_ns: int
    frame_id: str
    xyxy: F64
    ids: I64 = field(default_factory=_empty_i64)
    class_ids: I64 = field(default_factory=_empty_i64)
    scores: F64 = field(default_factory=_empty_f64)
    labels: tuple[str, ...] = ()
    ranges_m: F64 = field(default_factory=_empty_f64)
    """Estimated distance per box where a fusion gives one (empty otherwise)."""
    class_names: tuple[str, ...] = ()
    """Columns of ``class_scores``."""
    class_scores: F64 = field(default_factory=_empty_matrix)
    """``(N, C)`` score of every class per box (a detector's class score vector); empty when
    only the best class is known."""
    positions_m: F64 = field(default_factory=_empty_xyz)
    """``(N, 3)`` estimated 3D position of each box's object in ``frame_id`` (the camera's
    optical frame), ``nan`` rows for boxes without one; empty when nothing estimated any.
    ``ranges_m`` is then the norm of each row (the distance from the camera)."""
    evidence: ClassEvidence | None = None
    """Fused class evidence (``ds_fusion``); ``None`` otherwise."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Boxes3D:
    """Oriented 3D boxes: centres and sizes ``(N, 3) float64`` (l, w, h), yaw ``(N,)`` about z."""

    stamp_ns: int
    frame_id: str
    centers_m: F64
    sizes_m: F64
    yaw_rad: F64
    ids: I64 = field(default_factory=_empty_i64)
    class_ids: I64 = field(default_factory=_empty_i64)
    scores: F64 = field(default_factory=_empty_f64)
    labels: tuple[str, ...] = ()
    class_names: tuple[str, ...] = ()
    """Columns of ``class_scores``."""
    class_scores: F64 = field(default_factory=_empty_matrix)
    """``(N, C)`` score of every class per box; empty when only the best class is known."""
    evidence: ClassEvidence | None = None
    """Fused class evidence (``ds_fusion``); ``None`` otherwise."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Pose:
    """A pose of ``child_frame_id`` in ``frame_id``: translation and quaternion ``x, y, z, w``."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class Scalars:
    """Named scalar values of one frame (a rate, an error, a count)."""

    stamp_ns: int
    values: Mapping[str, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class Text:
    """A line of text for the log view."""

    stamp_ns: int
    text: str
    level: str = "INFO"


@dataclass(frozen=True, slots=True, kw_only=True)
class ImagePoints:
    """Points projected into an image (``frame_id`` is the camera's optical frame).

    ``uv_px`` ``(N, 2) float32`` pixel coordinates (x right, y down, pixel centres at integer +
    0.5 … as the camera model gives them), ``depth_m`` ``(N,) float32`` the depth along the
    optical axis (z in ``frame_id``), ``indices`` ``(N,) int64`` each point's row in the source
    cloud (``source_frame_id``). ``image`` optionally carries the camera image for display: 1-D
    encoded bytes when ``image_format`` is ``png``/``jpeg``, else ``(H, W[, C])`` pixels in that
    encoding (``rgb8``, ``bgr8``, ``mono8``).
    """

    stamp_ns: int
    frame_id: str
    source_frame_id: str
    width_px: int
    height_px: int
    uv_px: F32
    depth_m: F32
    indices: I64 = field(default_factory=_empty_i64)
    image: npt.NDArray[np.uint8] | None = None
    image_format: str = ""


@dataclass(frozen=True, slots=True, kw_only=True)
class BoxMatches:
    """Camera boxes matched to 3D boxes (LiDAR detections or clusters) in the image.

    ``projected_xyxy`` ``(M, 4)`` is each 3D box's image box (its 8 corners, clipped at the
    camera's near plane, projected; ``nan`` rows for boxes out of view). ``pairs`` ``(K, 2)``
    holds ``(camera index, object index)``; ``pair_scores`` the matching score (IoU × centre
    probability), ``pair_iou`` the IoU; ``unmatched_camera`` and ``unmatched_objects`` the rest.
    ``camera`` carries, for matched boxes, the matched object's position and distance
    (``positions_m``, ``ranges_m``; ``nan`` for unmatched ones).
    """

    stamp_ns: int
    frame_id: str
    camera: Boxes2D
    objects: Boxes3D
    projected_xyxy: F64
    objects_in_camera_m: F64
    """``(M, 3)`` each 3D box's reference point in ``frame_id`` (its centre, or its point
    nearest the camera, as the matcher was asked)."""
    pairs: I64
    pair_scores: F64
    pair_iou: F64
    unmatched_camera: I64
    unmatched_objects: I64


@dataclass(frozen=True, slots=True, kw_only=True)
class Tracks:
    """A tracker's reported tracks of one frame.

    ``boxes`` carries the boxes with ``ids`` (track ids), ``labels`` (class), ``scores`` (the
    last matched detection's score); per track ``ages`` (frames since birth), ``hits``
    (matched detections), ``time_since_update`` (frames since the last match), ``states``
    (``tentative``, ``confirmed`` or ``lost``) and ``trails``: the track's recent centres,
    oldest first, ``(K, 2)`` pixels for image boxes or ``(K, 3)`` metres in ``frame_id``.
    """

    stamp_ns: int
    frame_id: str
    boxes: Boxes2D | Boxes3D
    ages: I64 = field(default_factory=_empty_i64)
    hits: I64 = field(default_factory=_empty_i64)
    time_since_update: I64 = field(default_factory=_empty_i64)
    states: tuple[str, ...] = ()
    trails: tuple[F64, ...] = ()

    @property
    def ids(self) -> I64:
        return self.boxes.ids

    def __len__(self) -> int:
        return int(self.boxes.ids.shape[0])


def _empty_uv() -> F64:
    return np.zeros((0, 2), dtype=np.float64)


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardDetection:
    """A calibration board seen by one sensor: the four hole centres (or a radar's reflector).

    ``centres_m`` ``(K, 3)`` in ``frame_id`` (K = 4: TL, TR, BL, BR as the sensor sees the
    board; 1 for a radar), empty ``(0, 3)`` when the board was not found, with ``reason`` saying
    why. Cameras add the centres in pixels ``centres_px`` ``(4, 2)``, the image size and the
    intrinsics used (``camera_k`` ``(3, 3)``, plumb-bob ``camera_d``). For display: ``outline_m``
    ``(4, M, 3)`` (or ``outline_px`` ``(4, M, 2)``) the fitted hole circles, ``edges_m`` the hole
    edges a LiDAR or depth camera found, ``plate_m`` the plate's points, ``image`` the camera
    image (as :class:`ImagePoints` carries it).
    """

    stamp_ns: int
    frame_id: str
    sensor: str
    kind: str
    """``lidar``, ``depth``, ``camera``, ``radar`` (2D) or ``radar3d``."""
    centres_m: F64 = field(default_factory=_empty_xyz)
    reason: str = ""
    centres_px: F64 = field(default_factory=_empty_uv)
    width_px: int = 0
    height_px: int = 0
    camera_k: F64 = field(default_factory=_empty_matrix)
    camera_d: F64 = field(default_factory=_empty_f64)
    outline_m: F64 = field(default_factory=_empty_xyz)
    outline_px: F64 = field(default_factory=_empty_uv)
    edges_m: F64 = field(default_factory=_empty_xyz)
    plate_m: F64 = field(default_factory=_empty_xyz)
    cloud_m: F32 = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float32))
    image: npt.NDArray[np.uint8] | None = None
    image_format: str = ""

    @property
    def found(self) -> bool:
        return bool(self.centres_m.shape[0] > 0)


Product = (Scan | RangeReading | Points | Grid | Boxes2D | Boxes3D | Pose | Scalars | Text
           | ImagePoints | BoxMatches | Tracks | BoardDetection)
