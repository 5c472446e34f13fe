"""The one reader of KITTI files: labels (tracking ``label_02`` and object ``label_2``),
calibration (both key spellings), AB3DMOT-format detections, Velodyne scans and PNG headers.

Label rows: ``frame id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rot_y [score]``
(tracking); object rows are the same without ``frame id``. Boxes live in the rectified camera
frame (x right, y down, z forward), ``x, y, z`` the **bottom** centre, ``h w l`` in metres.

AB3DMOT detections (PointRCNN, one file per class and sequence):
``frame,type_id,x1,y1,x2,y2,score,h,w,l,x,y,z,rot_y,alpha`` with type 1 Pedestrian, 2 Car,
3 Cyclist; they are read into the same columns as labels (track id ``-1``, truncation and
occlusion unknown: ``-1``).

Every malformed input raises :class:`KittiFormatError`, one line naming the file, the line (or
the calibration key) and the value at fault. ``metrics.kitti`` uses these readers and turns the
error into its own ``FormatError``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from replay.convert.errors import ConversionError

__all__ = [
    "CLASS_IDS",
    "CLASS_NAMES",
    "DETECTION_TYPES",
    "KittiCalibration",
    "KittiFormatError",
    "KittiLabels",
    "kitti_calibration",
    "png_size",
    "read_ab3dmot_detections",
    "read_kitti_calib",
    "read_kitti_labels",
    "read_velodyne",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

CLASS_IDS = {
    "car": 1, "van": 2, "truck": 3, "pedestrian": 4, "person": 5, "person_sitting": 5,
    "cyclist": 6, "tram": 7, "misc": 8, "dontcare": 9, "car_2": 1,
}  # fmt: skip
"""TrackEval's KITTI class ids, keyed by the lower-case type name."""
CLASS_NAMES = {
    1: "Car", 2: "Van", 3: "Truck", 4: "Pedestrian", 5: "Person_sitting", 6: "Cyclist",
    7: "Tram", 8: "Misc", 9: "DontCare",
}  # fmt: skip
"""The KITTI spelling of each class id."""
DETECTION_TYPES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
"""AB3DMOT's ``type_id`` column."""


class KittiFormatError(ConversionError):
    """A malformed or missing KITTI file; ``line`` (1-based) or ``key`` say where."""

    def __init__(self, path: object, reason: str, *, line: int | None = None,
                 key: str | None = None) -> None:
        self.path = str(path)
        self.line = line
        self.key = key
        self.reason = reason
        where = f":{line}" if line is not None else ""
        super().__init__(f"{self.path}{where}: {reason}")


@dataclass(frozen=True, slots=True, kw_only=True)
class KittiLabels:
    """The rows of one label (or detection) file as columns; ``line`` is the 1-based line."""

    path: str
    frame: I64
    ids: I64
    classes: I64
    type_names: npt.NDArray[np.str_]
    truncation: F64
    occlusion: I64
    alpha: F64
    bbox_xyxy: F64
    dims_hwl_m: F64
    location_in_camera_m: F64
    """Bottom centre of the box in the rectified camera frame."""
    rot_y_rad: F64
    score: F64
    line: I64

    def rows(self, mask: npt.NDArray[np.bool_] | I64) -> KittiLabels:
        return KittiLabels(
            path=self.path, frame=self.frame[mask], ids=self.ids[mask],
            classes=self.classes[mask], type_names=self.type_names[mask],
            truncation=self.truncation[mask], occlusion=self.occlusion[mask],
            alpha=self.alpha[mask], bbox_xyxy=self.bbox_xyxy[mask],
            dims_hwl_m=self.dims_hwl_m[mask],
            location_in_camera_m=self.location_in_camera_m[mask], rot_y_rad=self.rot_y_rad[mask],
            score=self.score[mask], line=self.line[mask],
        )  # fmt: skip

    @property
    def centre_in_camera_m(self) -> F64:
        """``(N, 3)`` box centres (the label's bottom centre raised by half the height)."""
        out = self.location_in_camera_m.copy()
        out[:, 1] -= self.dims_hwl_m[:, 0] / 2
        return out


def _text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise KittiFormatError(path, f"cannot read: {err}") from err


def read_kitti_labels(path: str | Path, *, tracking: bool = True) -> KittiLabels:
    """Parse a tracking (``label_02``) or, with ``tracking=False``, an object (``label_2``) file.

    Object files have no frame or track id: ``frame`` is 0 and ``ids`` the row index.
    """
    p = Path(path)
    text = _text(p)
    lead = 2 if tracking else 0
    need = lead + 15
    nums: list[list[float]] = []
    head: list[tuple[int, int, int]] = []
    names: list[str] = []
    lines: list[int] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) not in (need, need + 1):
            raise KittiFormatError(p, f"expected {need} or {need + 1} fields, got {len(parts)}",
                                   line=n)
        name = parts[lead].lower()
        if name not in CLASS_IDS:
            raise KittiFormatError(p, f"unknown object type {parts[lead]!r}", line=n)
        try:
            frame = int(parts[0]) if tracking else 0
            ident = int(parts[1]) if tracking else len(lines)
            vals = [float(x) for x in parts[lead + 1 :]]
        except ValueError as err:
            raise KittiFormatError(p, f"not a number: {err}", line=n) from err
        if max(abs(frame), abs(ident)) > 2**53:
            raise KittiFormatError(p, f"frame {frame} or id {ident} is beyond ±2^53", line=n)
        if len(vals) == 14:
            vals.append(1.0)
        head.append((frame, ident, CLASS_IDS[name]))
        names.append(parts[lead])
        nums.append(vals)
        lines.append(n)
    arr = np.asarray(nums, dtype=np.float64).reshape(len(nums), 15)
    h = np.asarray(head, dtype=np.int64).reshape(len(head), 3)
    return KittiLabels(
        path=str(p), frame=h[:, 0], ids=h[:, 1], classes=h[:, 2],
        type_names=np.asarray(names, dtype=np.str_).reshape(len(names)),
        truncation=arr[:, 0], occlusion=arr[:, 1].astype(np.int64), alpha=arr[:, 2],
        bbox_xyxy=arr[:, 3:7].copy(), dims_hwl_m=arr[:, 7:10].copy(),
        location_in_camera_m=arr[:, 10:13].copy(), rot_y_rad=arr[:, 13].copy(),
        score=arr[:, 14].copy(), line=np.asarray(lines, dtype=np.int64),
    )  # fmt: skip


def read_ab3dmot_detections(path: str | Path) -> KittiLabels:
    """AB3DMOT-format detections (comma-separated, 15 fields) as label columns."""
    p = Path(path)
    rows: list[list[float]] = []
    names: list[str] = []
    lines: list[int] = []
    for n, raw in enumerate(_text(p).splitlines(), start=1):
        if not raw.strip():
            continue
        parts = [s.strip() for s in raw.split(",")]
        if len(parts) != 15:
            raise KittiFormatError(p, f"expected 15 comma-separated fields, got {len(parts)}",
                                   line=n)
        try:
            vals = [float(x) for x in parts]
        except ValueError as err:
            raise KittiFormatError(p, f"not a number: {err}", line=n) from err
        name = DETECTION_TYPES.get(int(vals[1])) if vals[1].is_integer() else None
        if name is None:
            raise KittiFormatError(p, f"unknown type id {parts[1]} (1 Pedestrian, 2 Car, "
                                   "3 Cyclist)", line=n)
        if not vals[0].is_integer() or vals[0] < 0:
            raise KittiFormatError(p, f"frame {parts[0]} is not a frame number", line=n)
        rows.append(vals)
        names.append(name)
        lines.append(n)
    a = np.asarray(rows, dtype=np.float64).reshape(len(rows), 15)
    count = a.shape[0]
    return KittiLabels(
        path=str(p), frame=a[:, 0].astype(np.int64), ids=np.full(count, -1, dtype=np.int64),
        classes=np.asarray([CLASS_IDS[s.lower()] for s in names], dtype=np.int64),
        type_names=np.asarray(names, dtype=np.str_).reshape(count),
        truncation=np.full(count, -1.0), occlusion=np.full(count, -1, dtype=np.int64),
        alpha=a[:, 14].copy(), bbox_xyxy=a[:, 2:6].copy(), dims_hwl_m=a[:, 7:10].copy(),
        location_in_camera_m=a[:, 10:13].copy(), rot_y_rad=a[:, 13].copy(),
        score=a[:, 6].copy(), line=np.asarray(lines, dtype=np.int64),
    )  # fmt: skip


_CALIB_KEYS = {
    "P0": "P0", "P1": "P1", "P2": "P2", "P3": "P3",
    "R0_rect": "R0_rect", "R_rect": "R0_rect",
    "Tr_velo_to_cam": "Tr_velo_to_cam", "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_imu_to_velo": "Tr_imu_to_velo", "Tr_imu_velo": "Tr_imu_to_velo",
}  # fmt: skip
_SPELLINGS = {
    "P2": "P2", "R0_rect": "R0_rect (or R_rect)",
    "Tr_velo_to_cam": "Tr_velo_to_cam (or Tr_velo_cam)",
}  # fmt: skip


def read_kitti_calib(path: str | Path) -> dict[str, F64]:
    """Calibration with either key style (object ``P2:``/``R0_rect:``/``Tr_velo_to_cam:`` or
    tracking devkit ``R_rect``/``Tr_velo_cam`` without colons); returns ``P0..P3`` (3x4),
    ``R0_rect`` (3x3), ``Tr_velo_to_cam`` and ``Tr_imu_to_velo`` (3x4) under the object-format
    names, for the keys the file has.
    """
    p = Path(path)
    out: dict[str, F64] = {}
    for n, raw in enumerate(_text(p).splitlines(), start=1):
        parts = raw.replace(":", " ", 1).split()
        if not parts:
            continue
        key = _CALIB_KEYS.get(parts[0])
        if key is None:
            raise KittiFormatError(p, f"unknown calibration key {parts[0]!r}", line=n,
                                   key=parts[0])
        try:
            vals = np.asarray([float(x) for x in parts[1:]], dtype=np.float64)
        except ValueError as err:
            raise KittiFormatError(p, f"{parts[0]}: not a number: {err}", line=n,
                                   key=parts[0]) from err
        shape = (3, 3) if key == "R0_rect" else (3, 4)
        if vals.size != shape[0] * shape[1]:
            raise KittiFormatError(
                p, f"{parts[0]} needs {shape[0] * shape[1]} numbers, got {vals.size}", line=n,
                key=parts[0])
        out[key] = vals.reshape(shape)
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class KittiCalibration:
    """What a recording needs from a calibration file: ``P2`` and the LiDAR → rectified camera
    transform ``R0_rect · Tr_velo_to_cam``."""

    path: str
    p2: F64
    """``(3, 4)`` projection of the rectified camera-0 frame into image 2."""
    r0_rect: F64
    tr_velo_to_cam: F64

    @property
    def lidar_to_camera(self) -> F64:
        """``(4, 4)``: points in the Velodyne frame → the rectified camera frame."""
        r = np.eye(4)
        r[:3, :3] = self.r0_rect
        t = np.eye(4)
        t[:3, :] = self.tr_velo_to_cam
        out: F64 = r @ t
        return out

    def same_as(self, other: KittiCalibration) -> bool:
        return bool(np.array_equal(self.p2, other.p2)
                    and np.array_equal(self.r0_rect, other.r0_rect)
                    and np.array_equal(self.tr_velo_to_cam, other.tr_velo_to_cam))


def kitti_calibration(path: str | Path) -> KittiCalibration:
    """Read a calibration file that must hold ``P2``, ``R0_rect`` and ``Tr_velo_to_cam`` (either
    spelling); a missing key raises :class:`KittiFormatError` naming it."""
    calib = read_kitti_calib(path)
    for key, spelled in _SPELLINGS.items():
        if key not in calib:
            raise KittiFormatError(path, f"missing calibration key {spelled}", key=key)
    return KittiCalibration(path=str(path), p2=calib["P2"], r0_rect=calib["R0_rect"],
                            tr_velo_to_cam=calib["Tr_velo_to_cam"])


def read_velodyne(path: str | Path) -> F32:
    """A KITTI Velodyne scan: ``(N, 4) float32`` x, y, z (m, Velodyne frame), reflectance."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise KittiFormatError(p, f"cannot read: {err}") from err
    if len(raw) % 16:
        raise KittiFormatError(p, f"{len(raw)} bytes is not a whole number of 16-byte points "
                               "(float32 x, y, z, reflectance): truncated file?")
    pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 4)
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise KittiFormatError(p, f"point {bad} is not finite: {pts[bad].tolist()}")
    return pts.astype(np.float32)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: str | Path, data: bytes) -> tuple[int, int]:
    """``(width, height)`` from a PNG's IHDR chunk; anything else raises naming ``path``."""
    if len(data) < 24 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise KittiFormatError(path, "not a PNG image (no PNG signature and IHDR header)")
    width, height = struct.unpack(">II", data[16:24])
    if width == 0 or height == 0:
        raise KittiFormatError(path, f"PNG of size {width}x{height}")
    return int(width), int(height)
