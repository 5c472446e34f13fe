"""Camera intrinsics by Zhang's method (``cv2.calibrateCameraExtended``) from views of a
checkerboard or a circle grid: the camera matrix and plumb-bob distortion, each parameter's
standard deviation, the reprojection error of every view; written as a ROS CameraInfo YAML
(``camera_calibration``'s format, read back by :func:`~fusion.calibration.image.read_intrinsics`).

Views come from an image topic of a recording or from image files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import Intrinsics
from fusion.calibration.errors import CalibrationError, DetectionError

__all__ = [
    "PATTERNS",
    "IntrinsicsResult",
    "Pattern",
    "calibrate_intrinsics",
    "camera_info_yaml",
    "find_pattern",
    "views_from_files",
    "views_from_recording",
]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
PatternKind = Literal["checkerboard", "circles", "acircles"]
PATTERNS: tuple[PatternKind, ...] = ("checkerboard", "circles", "acircles")


@dataclass(frozen=True, slots=True, kw_only=True)
class Pattern:
    """``cols × rows`` inner corners (checkerboard) or circles, ``spacing_m`` apart (for an
    asymmetric grid, the distance between neighbouring circles of one row over two)."""

    kind: PatternKind = "checkerboard"
    cols: int = 9
    rows: int = 6
    spacing_m: float = 0.06

    def __post_init__(self) -> None:
        if self.kind not in PATTERNS:
            raise CalibrationError(f"pattern must be one of {', '.join(PATTERNS)}, got "
                                   f"{self.kind!r}")
        if self.cols < 2 or self.rows < 2 or not self.spacing_m > 0:
            raise CalibrationError(f"pattern {self.cols} × {self.rows} at {self.spacing_m} m: "
                                   "needs at least 2 × 2 points and a spacing > 0")

    def object_points(self) -> npt.NDArray[np.float32]:
        """``(cols·rows, 3)`` the pattern's points in its plane (z = 0)."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        if self.kind == "acircles":
            x = (2 * i + j % 2) * self.spacing_m / 2
            y = j * self.spacing_m / 2
        else:
            x, y = i * self.spacing_m, j * self.spacing_m
        pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
        return pts.astype(np.float32)


@dataclass(frozen=True, slots=True, kw_only=True)
class IntrinsicsResult:
    intrinsics: Intrinsics
    rms_px: float
    """RMS reprojection error over every point of every view used."""
    per_view_px: F64
    """RMS reprojection error of each view used."""
    views: tuple[str, ...]
    """The views used, by name."""
    std_k: F64
    """Standard deviations of ``fx, fy, cx, cy`` (px)."""
    std_dist: F64
    """Standard deviations of ``k1, k2, p1, p2, k3``."""
    rejected: dict[str, str] = field(default_factory=dict)
    """Views without the pattern, by name, with the reason."""


def _gray(image: npt.NDArray[Any]) -> U8:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(img, dtype=np.uint8)


def find_pattern(image: npt.NDArray[Any], pattern: Pattern) -> npt.NDArray[np.float32] | None:
    """The pattern's points ``(N, 2)`` in the image (row by row), sub-pixel; ``None``: not
    (wholly) seen."""
    import cv2

    gray = _gray(image)
    size = (pattern.cols, pattern.rows)
    if pattern.kind == "checkerboard":
        ok, corners = cv2.findChessboardCornersSB(
            gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
        if not ok:
            return None
    else:
        flags = cv2.CALIB_CB_SYMMETRIC_GRID if pattern.kind == "circles" \
            else cv2.CALIB_CB_ASYMMETRIC_GRID
        ok, corners = cv2.findCirclesGrid(gray, size, flags=flags)
        if not ok:
            return None
    return np.asarray(corners, dtype=np.float32).reshape(-1, 2)


def calibrate_intrinsics(views: Sequence[tuple[str, npt.NDArray[Any]]], pattern: Pattern, *,
                         source: str = "views", min_views: int = 3,
                         radial: int = 2) -> IntrinsicsResult:
    """Zhang's calibration from named images (all of one size); ``radial``: how many radial
    coefficients to fit (2: k1, k2 with k3 = 0, as ROS ``camera_calibration`` by default; 3:
    k3 too, which wide lenses need and plain ones overfit)."""
    if radial not in (2, 3):
        raise CalibrationError(f"radial coefficients must be 2 or 3, got {radial}")
    import cv2

    if not views:
        raise DetectionError(source, "no images")
    size = _gray(views[0][1]).shape[::-1]
    obj, img, names = [], [], []
    rejected: dict[str, str] = {}
    for name, image in views:
        gray = _gray(image)
        if gray.shape[::-1] != size:
            raise DetectionError(source, f"{name}: image {gray.shape[1]} × {gray.shape[0]}, the "
                                 f"others {size[0]} × {size[1]}")
        found = find_pattern(gray, pattern)
        if found is None:
            rejected[name] = f"no {pattern.cols} × {pattern.rows} {pattern.kind} found"
            continue
        obj.append(pattern.object_points())
        img.append(found)
        names.append(name)
    if len(names) < min_views:
        raise DetectionError(source, f"the {pattern.cols} × {pattern.rows} {pattern.kind} is in "
                             f"{len(names)} of {len(views)} images; calibration needs at least "
                             f"{min_views} views")
    try:
        calibrate: Any = cv2.calibrateCameraExtended
        (rms, k, dist, _rv, _tv, std_in, _std_ex, per_view) = calibrate(
            obj, img, size, None, None, flags=cv2.CALIB_FIX_K3 if radial == 2 else 0)
    except cv2.error as err:
        raise CalibrationError(f"{source}: calibrateCamera failed: "
                               f"{str(err).strip().splitlines()[-1]}") from err
    std = np.asarray(std_in, dtype=np.float64).ravel()
    dist5 = np.asarray(dist, dtype=np.float64).ravel()[:5]
    if not (np.isfinite(k).all() and np.isfinite(dist5).all() and math.isfinite(rms)):
        raise CalibrationError(f"{source}: calibrateCamera did not converge")
    intr = Intrinsics(width=int(size[0]), height=int(size[1]), k=np.asarray(k, np.float64),
                      dist=np.concatenate([dist5, np.zeros(5 - dist5.size)]))
    return IntrinsicsResult(intrinsics=intr, rms_px=float(rms),
                            per_view_px=np.asarray(per_view, np.float64).ravel(),
                            views=tuple(names), std_k=std[:4], std_dist=std[4:9],
                            rejected=rejected)


def _matrix(name: str, rows: int, cols: int, values: Sequence[float]) -> list[str]:
    data = ", ".join(f"{v:.10g}" for v in values)
    return [f"{name}:", f"  rows: {rows}", f"  cols: {cols}", f"  data: [{data}]"]


def camera_info_yaml(result: IntrinsicsResult, *, camera_name: str = "camera") -> str:
    """The ROS ``camera_calibration`` YAML (CameraInfo), with the per-view errors and the
    standard deviations as comments."""
    intr = result.intrinsics
    k = intr.k
    p = np.hstack([k, np.zeros((3, 1))])
    lines = [f"# Zhang calibration from {len(result.views)} views: RMS reprojection "
             f"{result.rms_px:.4f} px",
             "# std fx, fy, cx, cy (px): " + ", ".join(f"{v:.4g}" for v in result.std_k),
             "# std k1, k2, p1, p2, k3: " + ", ".join(f"{v:.4g}" for v in result.std_dist),
             "# per view (px): " + ", ".join(f"{n} {e:.3f}" for n, e in
                                             zip(result.views, result.per_view_px, strict=True)),
             f"image_width: {intr.width}", f"image_height: {intr.height}",
             f"camera_name: {camera_name}"]
    lines += _matrix("camera_matrix", 3, 3, k.ravel().tolist())
    lines.append("distortion_model: plumb_bob")
    lines += _matrix("distortion_coefficients", 1, 5, intr.dist[:5].tolist())
    lines += _matrix("rectification_matrix", 3, 3, np.eye(3).ravel().tolist())
    lines += _matrix("projection_matrix", 3, 4, p.ravel().tolist())
    return "\n".join(lines) + "\n"


def views_from_recording(path: str | os.PathLike[str], topic: str) -> list[tuple[str, U8]]:
    """Every image of ``topic`` (Image or CompressedImage), named by its index and stamp."""
    import cv2

    from fusion.projection import image_for_display
    from replay.sources import open_recording

    out = []
    with open_recording(path) as rec:
        names = {t.name for t in rec.topics}
        if topic not in names:
            raise DetectionError(path, f"no topic {topic!r} (image topics: " + ", ".join(
                sorted(t.name for t in rec.topics if t.msgtype.endswith("Image"))) + ")")
        for i, msg in enumerate(rec.messages(topics=[topic])):
            shown, fmt = image_for_display(msg)
            image: Any = shown
            if image is None:
                raise DetectionError(path, f"{topic} message {i}: not an image this tool reads "
                                     "(mono8, rgb8, bgr8, png, jpeg)")
            if fmt in ("png", "jpeg"):
                image = cv2.imdecode(np.asarray(image, np.uint8), cv2.IMREAD_GRAYSCALE)
            elif fmt == "rgb8":
                image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
            out.append((f"{i}@{msg.stamp_ns}", np.asarray(image, dtype=np.uint8)))
    return out


def views_from_files(paths: Sequence[str | os.PathLike[str]]) -> list[tuple[str, U8]]:
    """Image files (a folder stands for its .png/.jpg/.jpeg/.bmp files, sorted)."""
    import cv2

    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(f for f in p.iterdir()
                            if f.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp"))
        else:
            files.append(p)
    out = []
    for f in files:
        image = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DetectionError(f, "not an image (or cannot be read)")
        out.append((f.name, np.asarray(image, dtype=np.uint8)))
    return out
