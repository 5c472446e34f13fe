"""Rule-based scan fusion (the baseline the network must beat) and helpers shared by fusion modules.

The rule, per beam, with per-sensor gating:

1. LiDAR: a finite range in ``[lidar_range_min_m, lidar_range_max_m]`` is kept; ``+inf`` or a
   range beyond ``lidar_range_max_m`` is "no return" (``+inf``); anything else is unknown (``nan``).
2. Camera (a per-beam scan from :func:`fusion.depth.points_to_scan`): a finite range in
   ``[camera_range_min_m, camera_range_max_m]`` is a valid reading; the nearest valid reading of
   LiDAR and camera wins (the camera's height band sees low obstacles the scan plane misses).
3. Each sonar (per-beam ranges from :func:`fusion.sonar.sonar_to_beams`, ``nan`` outside its cone):
   a sonar has no angular resolution, so its echo is usually the nearest thing the LiDAR already
   sees somewhere in the cone. The sonar overrides a beam only when its range (gated to
   ``[sonar_range_min_m, sonar_range_max_m]``) is shorter by more than ``sonar_margin_m`` than
   *every* LiDAR/camera range in its cone: then it has seen something the others cannot (glass,
   a low or thin obstacle), and every beam of the cone that reads farther takes the sonar's range.

Output ``(B,) float32``: the fused range, ``+inf`` for no return, ``nan`` where nothing is known.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.depth import rotation_matrix
from fusion.errors import FusionError
from fusion.sonar import sonar_to_beams
from replay.errors import TransformError
from replay.module import ModuleFrame
from replay.products import Product, RangeReading, Scan

__all__ = [
    "DEFAULT_SONAR_LEFT",
    "DEFAULT_SONAR_RIGHT",
    "RuleFusionModule",
    "RuleParams",
    "SonarMount",
    "as_scan",
    "fuse_rule",
    "sonar_beams_for_scan",
    "sonar_poses_for_scan",
]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarMount:
    """Where a sonar sits in the LiDAR frame (used when the TF tree does not know its frame)."""

    xy_m: tuple[float, float] = (0.0, 0.0)
    yaw_rad: float = 0.0
    fov_rad: float | None = None
    """Cone width; ``None`` takes the reading's ``field_of_view_rad``."""


DEFAULT_SONAR_LEFT = SonarMount(xy_m=(0.0, 0.05), yaw_rad=0.0)
"""Fallback mounts when the TF tree lacks the sonar frames: beside the LiDAR, facing forward."""
DEFAULT_SONAR_RIGHT = SonarMount(xy_m=(0.0, -0.05), yaw_rad=0.0)


def as_scan(obj: Any, stamp_ns: int | None = None) -> Scan:
    """A :class:`Scan` from a ``Scan`` product or a LaserScan message (``Message`` or its data)."""
    if isinstance(obj, Scan):
        return obj
    msg = obj.data if hasattr(obj, "data") and hasattr(obj, "topic") else obj
    stamp = int(getattr(obj, "stamp_ns", stamp_ns if stamp_ns is not None else 0))
    try:
        ranges = np.asarray(msg.ranges, dtype=np.float32)
        return Scan(
            stamp_ns=stamp,
            frame_id=str(msg.header.frame_id),
            angle_min_rad=float(msg.angle_min),
            angle_increment_rad=float(msg.angle_increment),
            ranges_m=ranges,
            range_min_m=float(msg.range_min),
            range_max_m=float(msg.range_max),
        )
    except AttributeError as err:
        raise FusionError(f"not a scan: {type(msg).__name__} ({err})") from err


def sonar_poses_for_scan(
    scan: Scan,
    readings: Sequence[RangeReading | None],
    mounts: Sequence[SonarMount],
    frame: ModuleFrame | None = None,
) -> list[tuple[tuple[float, float], float]]:
    """Each sonar's ``(xy_m, yaw_rad)`` in ``scan``'s frame: from ``frame.tf`` (pose of the
    reading's frame) when there is one, else from ``mounts``."""
    out: list[tuple[tuple[float, float], float]] = []
    for reading, mount in zip(readings, mounts, strict=True):
        xy, yaw = mount.xy_m, mount.yaw_rad
        if (
            reading is not None
            and frame is not None
            and frame.tf is not None
            and reading.frame_id != scan.frame_id
        ):
            try:
                pose = frame.tf.lookup_pose(scan.frame_id, reading.frame_id, reading.stamp_ns)
            except TransformError:
                pose = None
            if pose is not None:
                xy = (float(pose.translation_m[0]), float(pose.translation_m[1]))
                axis = rotation_matrix(pose.rotation_xyzw)[:, 0]
                yaw = math.atan2(float(axis[1]), float(axis[0]))
        out.append((xy, yaw))
    return out


def sonar_beams_for_scan(
    scan: Scan,
    readings: Sequence[RangeReading | None],
    mounts: Sequence[SonarMount],
    frame: ModuleFrame | None = None,
) -> list[F32]:
    """Each reading spread onto ``scan``'s beams (``nan`` outside the cone / missing reading).

    The mount comes from ``frame.tf`` (pose of the reading's frame in the scan's frame) when
    there is one, else from ``mounts`` (:func:`sonar_poses_for_scan`).
    """
    out: list[F32] = []
    angles = scan.angles_rad
    poses = sonar_poses_for_scan(scan, readings, mounts, frame)
    for reading, mount, (xy, yaw) in zip(readings, mounts, poses, strict=True):
        if reading is None:
            out.append(np.full(angles.shape, np.nan, dtype=np.float32))
            continue
        fov = mount.fov_rad if mount.fov_rad is not None else reading.field_of_view_rad
        out.append(
            sonar_to_beams(
                reading.range_m,
                angles_rad=angles,
                sonar_xy_in_lidar_m=xy,
                sonar_yaw_in_lidar_rad=yaw,
                fov_rad=fov,
            )
        )
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class RuleParams:
    """Gates of :func:`fuse_rule` (defaults: TurtleBot3 LDS-01, HC-SR04, a RealSense-like
    camera)."""

    lidar_range_min_m: float = 0.12
    lidar_range_max_m: float = 3.5
    camera_range_min_m: float = 0.1
    camera_range_max_m: float = 3.5
    sonar_range_min_m: float = 0.02
    sonar_range_max_m: float = 3.0
    sonar_margin_m: float = 0.1
    sonar_left: SonarMount = DEFAULT_SONAR_LEFT
    sonar_right: SonarMount = DEFAULT_SONAR_RIGHT


def _gate(r: F32, lo: float, hi: float, *, beyond_is_no_return: bool) -> F32:
    out = np.where(np.isfinite(r) & (r >= lo) & (r <= hi), r, np.nan).astype(np.float32)
    if beyond_is_no_return:
        out[np.isposinf(r) | (np.isfinite(r) & (r > hi))] = np.inf
    return out


def fuse_rule(
    lidar_m: npt.ArrayLike,
    *,
    sonars_m: Sequence[npt.ArrayLike] = (),
    camera_m: npt.ArrayLike | None = None,
    params: RuleParams | None = None,
) -> F32:
    """The rule-based fused ranges ``(B,) float32`` (see the module docstring)."""
    p = params if params is not None else RuleParams()
    lidar = np.asarray(lidar_m, dtype=np.float32)
    fused = _gate(lidar, p.lidar_range_min_m, p.lidar_range_max_m, beyond_is_no_return=True)
    if camera_m is not None:
        cam = _gate(
            np.asarray(camera_m, dtype=np.float32),
            p.camera_range_min_m,
            p.camera_range_max_m,
            beyond_is_no_return=False,
        )
        if cam.shape != fused.shape:
            raise FusionError(f"camera has {cam.shape[0]} beams, LiDAR {fused.shape[0]}")
        take = np.isfinite(cam) & ~(fused <= cam)
        fused = np.where(take, cam, fused)
    for sonar_in in sonars_m:
        sonar = np.asarray(sonar_in, dtype=np.float32)
        if sonar.shape != fused.shape:
            raise FusionError(f"sonar has {sonar.shape[0]} beams, LiDAR {fused.shape[0]}")
        cone = ~np.isnan(sonar)
        s = _gate(sonar, p.sonar_range_min_m, p.sonar_range_max_m, beyond_is_no_return=False)
        if not np.isfinite(s).any():
            continue
        seen = fused[cone & np.isfinite(fused)]
        cone_min = float(seen.min()) if seen.size else math.inf
        override = np.isfinite(s) & (s < cone_min - p.sonar_margin_m) & ~(fused <= s)
        fused = np.where(override, s, fused)
    return fused.astype(np.float32)


class RuleFusionModule:
    """Inputs ``lidar`` (Scan or LaserScan), ``sonar_left``/``sonar_right`` (filtered
    :class:`RangeReading`), ``camera`` (Scan on the LiDAR's beams); output ``fused`` (Scan)."""

    name: ClassVar[str] = "rule_fusion"
    inputs: ClassVar[tuple[str, ...]] = ("lidar", "sonar_left", "sonar_right", "camera")
    optional_inputs: ClassVar[tuple[str, ...]] = ("sonar_left", "sonar_right", "camera")
    outputs: ClassVar[tuple[str, ...]] = ("fused",)
    Params = RuleParams

    def __init__(self, params: RuleParams | None = None) -> None:
        self.params = params if params is not None else RuleParams()

    def reset(self) -> None:
        """Stateless."""

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        lidar = frame.get("lidar")
        if lidar is None:
            return {}
        scan = as_scan(lidar, frame.stamp_ns)
        sonars = sonar_beams_for_scan(
            scan,
            [frame.get("sonar_left"), frame.get("sonar_right")],
            [self.params.sonar_left, self.params.sonar_right],
            frame,
        )
        camera = frame.get("camera")
        cam = as_scan(camera).ranges_m if camera is not None else None
        fused = fuse_rule(scan.ranges_m, sonars_m=sonars, camera_m=cam, params=self.params)
        return {"fused": dataclasses.replace(scan, ranges_m=fused)}
