"""Depth camera to a LiDAR-like scan: transform, height band, orthographic projection, per-beam min.

The camera's points are moved into the LiDAR frame (``base_scan``: x forward, z up, the scan
plane is z = 0), only those with ``z_min_m <= z <= z_max_m`` are kept (the study kept −8 cm …
+3 cm), and each is projected straight down onto the scan plane. A point at planar angle
``atan2(y, x)`` falls into the beam whose centre is nearest; a beam's range is the smallest
planar distance ``hypot(x, y)`` of its points. Beams outside the camera's field of view, or
with no point, are ``nan``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError, ModuleConfigError
from replay.module import ModuleFrame, TransformLookup
from replay.products import Pose, Product, Scan
from replay.sources.view_types import POINTFIELD_DTYPES
from replay.tf import Transform

__all__ = [
    "DepthToScanModule",
    "DepthToScanParams",
    "beams_in_fov",
    "cloud_in_frame",
    "fill_gaps",
    "points_to_scan",
    "rotation_matrix",
    "transform_points",
    "xyz_from_pointcloud2",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]



def rotation_matrix(rotation_xyzw: tuple[float, float, float, float]) -> F64:
    """The ``(3, 3)`` rotation matrix of a quaternion ``x, y, z, w`` (normalised first)."""
    x, y, z, w = (float(v) for v in rotation_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0 or not math.isfinite(n):
        raise FusionError(f"invalid quaternion {rotation_xyzw!r}")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform_points(points: npt.ArrayLike, pose: Pose) -> F32:
    """Points ``(N, 3)`` given in ``pose.child_frame_id``, returned in ``pose.frame_id``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rot = rotation_matrix(pose.rotation_xyzw)
    out = p @ rot.T + np.asarray(pose.translation_m, dtype=np.float64)
    return out.astype(np.float32)


def beams_in_fov(angles_rad: npt.ArrayLike, fov_rad: tuple[float, float] | None) -> B:
    """Which beams lie in ``fov_rad = (lo, hi)`` (radians, wraps through ±π); all when ``None``."""
    a = np.asarray(angles_rad, dtype=np.float64)
    if fov_rad is None:
        return np.ones(a.shape, dtype=bool)
    lo, hi = float(fov_rad[0]), float(fov_rad[1])
    width = hi - lo
    if width >= 2 * math.pi:
        return np.ones(a.shape, dtype=bool)
    if width < 0:
        raise FusionError(f"fov (lo, hi) needs lo <= hi, got {fov_rad!r}")
    rel = np.mod(a - lo, 2 * math.pi)
    return (rel <= width + 1e-9) | (rel >= 2 * math.pi - 1e-9)


def points_to_scan(
    points_in_lidar: npt.ArrayLike,
    *,
    angle_min_rad: float,
    angle_increment_rad: float,
    n_beams: int,
    z_min_m: float = -0.08,
    z_max_m: float = 0.03,
    fov_rad: tuple[float, float] | None = None,
    range_min_m: float = 0.0,
    range_max_m: float = math.inf,
) -> F32:
    """Per-beam ranges ``(n_beams,) float32`` of the points in the band (``nan``: none / no FoV).

    Points with planar distance outside ``[range_min_m, range_max_m]`` or non-finite coordinates
    are ignored. A scan that covers the full circle wraps (beam ``n_beams`` is beam 0).
    """
    if n_beams <= 0 or not angle_increment_rad > 0:
        raise FusionError(f"bad beam geometry: n_beams={n_beams}, increment={angle_increment_rad}")
    p = np.asarray(points_in_lidar, dtype=np.float64).reshape(-1, 3)
    out = np.full(n_beams, np.nan, dtype=np.float32)
    keep = np.isfinite(p).all(axis=1) & (p[:, 2] >= z_min_m) & (p[:, 2] <= z_max_m)
    p = p[keep]
    d = np.hypot(p[:, 0], p[:, 1])
    ok = (d >= range_min_m) & (d <= range_max_m) & (d > 0)
    p, d = p[ok], d[ok]
    if d.size == 0:
        return out
    idx = np.floor((np.arctan2(p[:, 1], p[:, 0]) - angle_min_rad) / angle_increment_rad + 0.5)
    full_circle = n_beams * angle_increment_rad >= 2 * math.pi - 1e-6
    if full_circle:
        idx = np.mod(idx, n_beams)
    else:
        # angles may be reported in (-π, π] while the scan spans e.g. [0, 2π): try one turn.
        turn = 2 * math.pi / angle_increment_rad
        idx = np.where(idx < -0.5, idx + np.round(turn), idx)
        idx = np.where(idx >= n_beams, idx - np.round(turn), idx)
    inside = (idx >= 0) & (idx < n_beams)
    ib = idx[inside].astype(np.int64)
    db = d[inside]
    if ib.size:
        mins = np.full(n_beams, np.inf)
        np.minimum.at(mins, ib, db)
        hit = np.isfinite(mins)
        out[hit] = mins[hit]
    angles = angle_min_rad + angle_increment_rad * np.arange(n_beams)
    out[~beams_in_fov(angles, fov_rad)] = np.nan
    return out


def xyz_from_pointcloud2(cloud: Any) -> F32:
    """``(N, 3) float32`` x, y, z of a PointCloud2 (a typed view with ``xyz()`` or a raw message).

    Points with a non-finite coordinate are dropped.
    """
    xyz_fn = getattr(cloud, "xyz", None)
    if callable(xyz_fn):
        xyz = np.asarray(xyz_fn(), dtype=np.float32).reshape(-1, 3)
    else:
        fields = {f.name: f for f in cloud.fields}
        missing = [k for k in ("x", "y", "z") if k not in fields]
        if missing:
            raise FusionError(f"PointCloud2 has no field(s) {missing} (fields: {sorted(fields)})")
        n = int(cloud.width) * int(cloud.height)
        step = int(cloud.point_step)
        buf = np.frombuffer(bytes(cloud.data), dtype=np.uint8)
        if buf.size < n * step:
            raise FusionError(f"PointCloud2 data holds {buf.size} bytes, needs {n * step}")
        order = ">" if bool(cloud.is_bigendian) else "<"
        cols = []
        for key in ("x", "y", "z"):
            f = fields[key]
            code = POINTFIELD_DTYPES.get(int(f.datatype))
            if code is None:
                raise FusionError(f"PointCloud2 field {key!r} has unknown datatype {f.datatype}")
            dtype = np.dtype(order + code)
            start = int(f.offset)
            rows = buf[: n * step].reshape(n, step)[:, start : start + dtype.itemsize]
            cols.append(np.ascontiguousarray(rows).view(dtype).reshape(n).astype(np.float32))
        xyz = np.stack(cols, axis=1) if cols else np.zeros((0, 3), dtype=np.float32)
    return xyz[np.isfinite(xyz).all(axis=1)]


@dataclass(frozen=True, slots=True, kw_only=True)
class DepthToScanParams:
    """Parameters of :class:`DepthToScanModule` (beam geometry: TurtleBot3's LDS, 360 × 1°)."""

    target_frame: str = "base_scan"
    angle_min_rad: float = 0.0
    angle_increment_rad: float = 2 * math.pi / 360
    n_beams: int = 360
    z_min_m: float = -0.08
    z_max_m: float = 0.03
    fov_rad: tuple[float, float] | None = (-0.75, 0.75)
    """The camera's horizontal field of view in the LiDAR frame; ``None``: every beam."""
    range_min_m: float = 0.1
    range_max_m: float = 10.0
    fill_gaps_beams: int = 0
    """Beams with no point take the nearest range of their ±k neighbours (a depth camera's
    columns can be sparser than the LiDAR's beams); 0 keeps the gaps."""
    fixed_frame: str | None = None
    """Compensate the robot's motion between the cloud and the scan: the points move into this
    frame (e.g. ``odom``) at the cloud's stamp and out of it into ``target_frame`` at the LiDAR
    scan's stamp (the frame's, without ``lidar``), which stamps the output; the height band is
    cut there (:func:`cloud_in_frame`). ``None``: ``target_frame`` at the cloud's stamp."""


def cloud_in_frame(
    tf: TransformLookup,
    points: npt.ArrayLike,
    *,
    cloud_frame: str,
    cloud_stamp_ns: int,
    target_frame: str,
    stamp_ns: int,
    fixed_frame: str,
) -> F64:
    """Points ``(N, 3)`` taken in ``cloud_frame`` at ``cloud_stamp_ns``, in ``target_frame`` as it
    was at ``stamp_ns``: through ``fixed_frame`` (cloud → fixed at the cloud's stamp, fixed →
    target at ``stamp_ns``), so the motion in between is compensated."""
    poses = (tf.lookup_pose(target_frame, fixed_frame, stamp_ns),
             tf.lookup_pose(fixed_frame, cloud_frame, cloud_stamp_ns))  # fmt: skip
    fixed_in_target, cloud_in_fixed = (
        Transform(translation_m=p.translation_m, rotation_xyzw=p.rotation_xyzw) for p in poses
    )
    return (fixed_in_target @ cloud_in_fixed).apply(points)


def fill_gaps(ranges: F32, k: int) -> F32:
    """``nan`` beams take the nearest finite range among their ±``k`` neighbours (no wrap)."""
    out = ranges.copy()
    hole = np.isnan(ranges)
    if k <= 0 or not hole.any():
        return out
    pad = np.pad(ranges, k, constant_values=np.nan)
    stack = np.stack([pad[j : j + ranges.shape[0]] for j in range(2 * k + 1)])
    with np.errstate(invalid="ignore"):
        near = np.where(np.isnan(stack), np.inf, stack).min(axis=0)
    fill = hole & np.isfinite(near)
    out[fill] = near[fill]
    return out


class DepthToScanModule:
    """Input ``points`` (a PointCloud2 message; bound to an ``every`` stream, the newest of the
    frame's), optional ``lidar`` (a scan whose beam geometry is used instead of the params');
    output ``scan`` (:class:`~replay.products.Scan` in ``target_frame``). Needs ``frame.tf``
    unless the cloud is already in ``target_frame``."""

    name: ClassVar[str] = "depth_to_scan"
    inputs: ClassVar[tuple[str, ...]] = ("points", "lidar")
    optional_inputs: ClassVar[tuple[str, ...]] = ("lidar",)
    frame_params: ClassVar[tuple[str, ...]] = ("target_frame", "fixed_frame")
    """Parameters naming recording frames (checked against the recording before a run)."""
    outputs: ClassVar[tuple[str, ...]] = ("scan",)
    Params = DepthToScanParams

    def __init__(self, params: DepthToScanParams | None = None) -> None:
        self.params = params if params is not None else DepthToScanParams()
        if self.params.z_min_m > self.params.z_max_m:
            raise ModuleConfigError(self.name, "z_min_m", "must be <= z_max_m")
        if self.params.n_beams <= 0:
            raise ModuleConfigError(self.name, "n_beams", "must be > 0")

    def reset(self) -> None:
        """Stateless."""

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        message = frame.get("points")
        if isinstance(message, tuple | list):  # an ``every`` stream: the newest cloud
            message = message[-1] if message else None
        if message is None:
            return {}
        p = self.params
        cloud = message.data
        stamp_ns = int(getattr(message, "stamp_ns", frame.stamp_ns))
        xyz = xyz_from_pointcloud2(cloud)
        source = str(cloud.header.frame_id)
        lidar = frame.get("lidar")
        if p.fixed_frame is not None:
            if frame.tf is None:
                raise FusionError(f"{self.name}: fixed_frame {p.fixed_frame!r} needs TF")
            scan_ns = int(getattr(lidar, "stamp_ns", frame.stamp_ns))
            moved = cloud_in_frame(
                frame.tf, xyz, cloud_frame=source, cloud_stamp_ns=stamp_ns,
                target_frame=p.target_frame, stamp_ns=scan_ns, fixed_frame=p.fixed_frame,
            )  # fmt: skip
            band = (moved[:, 2] >= p.z_min_m) & (moved[:, 2] <= p.z_max_m)
            xyz, stamp_ns = np.asarray(moved[band], dtype=np.float32), scan_ns
        elif source != p.target_frame:
            if frame.tf is None:
                raise FusionError(f"{self.name}: no TF to move {source!r} into {p.target_frame!r}")
            xyz = transform_points(xyz, frame.tf.lookup_pose(p.target_frame, source, stamp_ns))
        angle_min, inc, n = p.angle_min_rad, p.angle_increment_rad, p.n_beams
        if lidar is not None:
            scan = lidar.data if hasattr(lidar, "data") else lidar
            angle_min = float(getattr(scan, "angle_min_rad", getattr(scan, "angle_min", angle_min)))
            inc = float(
                getattr(scan, "angle_increment_rad", getattr(scan, "angle_increment", inc))
            )
            n = int(np.asarray(getattr(scan, "ranges_m", getattr(scan, "ranges", []))).shape[0])
        ranges = points_to_scan(
            xyz,
            angle_min_rad=angle_min,
            angle_increment_rad=inc,
            n_beams=n,
            z_min_m=p.z_min_m,
            z_max_m=p.z_max_m,
            fov_rad=p.fov_rad,
            range_min_m=p.range_min_m,
            range_max_m=p.range_max_m,
        )
        if p.fill_gaps_beams > 0:
            inside = beams_in_fov(angle_min + inc * np.arange(n), p.fov_rad)
            ranges = np.where(inside, fill_gaps(ranges, p.fill_gaps_beams), np.nan).astype(
                np.float32
            )
        return {
            "scan": Scan(
                stamp_ns=stamp_ns,
                frame_id=p.target_frame,
                angle_min_rad=angle_min,
                angle_increment_rad=inc,
                ranges_m=ranges,
                range_min_m=p.range_min_m,
                range_max_m=p.range_max_m,
            )
        }
