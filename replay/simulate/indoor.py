"""The indoor simulator: a TurtleBot3 Waffle Pi-like robot, a 2D LiDAR that cannot see glass or
obstacles below its scan plane, two HC-SR04-like sonars and a depth camera, in a 2D world with
heights (after "Sensor Data Fusion for a Mobile Robot Using Neural Networks"). The world and the
robot's path are :mod:`replay.simulate.indoor_world`; this module casts the sensors and writes
the recording.

World
    Line segments, each with a material and a z range (floor to top). Boxes are four segments
    (their footprint is filled in the occupancy map). Which sensor sees which material:

    ========  =====  =====  ======  =====
    material  lidar  sonar  camera  truth
    ========  =====  =====  ======  =====
    wall      1      1      1       1
    glass     0      1      0.03    1
    low       1*     1      1       1
    mesh      0.5    0.8    0.6     1
    ========  =====  =====  ======  =====

    Numbers are the probability that one ray returns from the surface (otherwise it passes
    through). Heights matter too: a ray hits a segment only where its height at the hit lies in
    the segment's z range, so the LiDAR (a plane at z = 0.132 m) misses ``low`` obstacles (0.10 m
    tall) although the material is opaque (*). Ground truth sees every surface at any height.

Frames (REP 105 / the TurtleBot3 URDF)
    ``odom → base_footprint`` on ``/tf`` from drifting wheel odometry; static on ``/tf_static``:
    ``base_footprint → base_link`` (z 0.010), ``base_link → base_scan`` (-0.064, 0, 0.122),
    ``base_link → sonar_{left,right}_link`` (0.085, ±0.08, 0.102) yawed ±0.17 rad,
    ``base_link → camera_link`` (0.06, 0.015, 0.12) and ``camera_link →
    camera_depth_optical_frame`` (the optical rotation: z forward, x right, y down). ``map →
    odom`` is not on ``/tf`` (the robot does not know it); ground truth is ``/ground_truth/pose``
    (``base_footprint`` in ``map``; ``odom`` starts at the robot's start pose) and
    ``/ground_truth/tf``, the true ``map → odom`` at the odometry rate (what a perfect localiser
    would publish: add it to a pipeline's TF topics to see map-frame ground truth over the data).

Sensor conventions
    ``/scan``: 360 beams, ``angle_min`` 0, 1° steps, 0.12-3.5 m; a beam without a valid return
    (dropout, nothing in range) reads **0.0**, as the LDS-01 driver reports; consumers must treat
    anything outside [range_min, range_max] as invalid. Every beam is cast from the pose at the
    header stamp (``time_increment`` is 0: no motion skew to undo).
    ``/ground_truth/scan``: same beam geometry, every surface opaque at any height, the exact
    distance even beyond ``range_max``; ``inf`` only where no surface lies along the beam.
    ``/sonar/*``: Range, 30° cone (nearest echo of 9 rays), 0.02-4 m; no echo reads
    ``max_range`` (4.0); spikes to 4.0, random outliers and occasional 0.0.
    ``/camera/depth/points``: PointCloud2, float32 x, y, z in ``camera_depth_optical_frame``,
    80 × 24 pinhole rays over 87° × 58°, depth 0.3-10 m, σ = 0.002 + 0.003 z² m along the ray;
    the floor is not returned (a ray that reaches the floor first yields no point), invalid rays
    are dropped (``is_dense`` true).
    ``/ground_truth/sonar/*``: Range, the ideal sonar: the same nearest echo of the same rays at
    the same instant as ``/sonar/*``, without noise, spikes, outliers or dropouts; ``+inf`` when
    nothing is within 4 m (REP 117). Fusing it instead of the real sonar separates what sonar
    noise costs from what the one-range-per-cone geometry costs.
    ``/ground_truth/map``: OccupancyGrid (latched, one message) equal to the PGM/YAML written
    beside the recording; every obstacle material, glass and low ones included, is occupied.

Time: header stamps are simulation time from :data:`START_NS`; log time = stamp + a transport
delay with jitter. Everything is deterministic for a seed.
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from replay.errors import RecordingError
from replay.progress import long_step
from replay.simulate.errors import SimulationError
from replay.simulate.indoor_world import (
    FloatArray,
    IndoorWorld,
    OccupancyMap,
    Trajectory,
    drifting_odometry,
    lerp_samples,
    plan_trajectory,
)

__all__ = [
    "CAMERA_MOUNT",
    "LIDAR_MOUNT",
    "SONAR_MOUNTS",
    "START_NS",
    "TOPICS",
    "Mount",
    "SimulationSummary",
    "simulate_indoor",
    "write_map",
    "write_run",
]

Layout = Literal["train", "test", "random"]
Format = Literal["mcap", "bag"]



START_NS = 1_767_225_600 * 1_000_000_000
"""Simulation time zero (2026-01-01T00:00:00Z)."""

TOPICS: Mapping[str, str] = {
    "/scan": "sensor_msgs/msg/LaserScan",
    "/sonar/left": "sensor_msgs/msg/Range",
    "/sonar/right": "sensor_msgs/msg/Range",
    "/camera/depth/points": "sensor_msgs/msg/PointCloud2",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ground_truth/scan": "sensor_msgs/msg/LaserScan",
    "/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
    "/ground_truth/map": "nav_msgs/msg/OccupancyGrid",
    "/ground_truth/sonar/left": "sensor_msgs/msg/Range",
    "/ground_truth/sonar/right": "sensor_msgs/msg/Range",
    "/ground_truth/tf": "tf2_msgs/msg/TFMessage",
}
LATCHED_TOPICS = frozenset({"/tf_static", "/ground_truth/map"})
SAME_DELAY = "same"
"""A message logged with the delay of the one before it (draws no random number, so adding
ground-truth topics leaves every sensor message of a seed unchanged)."""

# Rates (Hz) and first-stamp phase (s) of every periodic stream.
SCAN_HZ = 5.0
SONAR_HZ = 15.0
CAMERA_HZ = 10.0
ODOM_HZ = 25.0
# Transport delay of each stream: (mean, std, min) in seconds.
DELAYS_S: Mapping[str, tuple[float, float, float]] = {
    "scan": (0.006, 0.0015, 0.001),
    "sonar": (0.002, 0.0005, 0.0005),
    "camera": (0.030, 0.005, 0.010),
    "odom": (0.003, 0.001, 0.0005),
    "truth": (0.0005, 0.0001, 0.0001),
}

BASE_LINK_Z_M = 0.010
LIDAR_RANGE_M = (0.12, 3.5)
SONAR_RANGE_M = (0.02, 4.0)
SONAR_FOV_RAD = math.radians(30.0)
SONAR_RAYS = 9
CAMERA_DEPTH_M = (0.3, 10.0)
CAMERA_FOV_RAD = (math.radians(87.0), math.radians(58.0))
CAMERA_GRID = (80, 24)  # columns, rows


@dataclass(frozen=True, slots=True, kw_only=True)
class Mount:
    """A fixed transform ``parent → child``: translation (m) and roll/pitch/yaw (rad)."""

    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        roll, pitch, yaw = self.rpy_rad
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        return (
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        )


FOOTPRINT_MOUNT = Mount(parent="base_footprint", child="base_link", xyz_m=(0.0, 0.0, BASE_LINK_Z_M))
LIDAR_MOUNT = Mount(parent="base_link", child="base_scan", xyz_m=(-0.064, 0.0, 0.122))
SONAR_MOUNTS: Mapping[str, Mount] = {
    "left": Mount(
        parent="base_link",
        child="sonar_left_link",
        xyz_m=(0.085, 0.08, 0.102),
        rpy_rad=(0.0, 0.0, 0.17),
    ),
    "right": Mount(
        parent="base_link",
        child="sonar_right_link",
        xyz_m=(0.085, -0.08, 0.102),
        rpy_rad=(0.0, 0.0, -0.17),
    ),
}
CAMERA_MOUNT = Mount(parent="base_link", child="camera_link", xyz_m=(0.06, 0.015, 0.12))
OPTICAL_MOUNT = Mount(
    parent="camera_link",
    child="camera_depth_optical_frame",
    xyz_m=(0.0, 0.0, 0.0),
    rpy_rad=(-math.pi / 2, 0.0, -math.pi / 2),
)
STATIC_MOUNTS: tuple[Mount, ...] = (
    FOOTPRINT_MOUNT,
    LIDAR_MOUNT,
    SONAR_MOUNTS["left"],
    SONAR_MOUNTS["right"],
    CAMERA_MOUNT,
    OPTICAL_MOUNT,
)


def _camera_rays() -> tuple[FloatArray, FloatArray]:
    """(R,) azimuth in camera_link, (R,) elevation slope, ordered row-major (rows of the image)."""
    cols, rows = CAMERA_GRID
    x_n = math.tan(CAMERA_FOV_RAD[0] / 2) * (2 * (np.arange(cols) + 0.5) / cols - 1)
    y_n = math.tan(CAMERA_FOV_RAD[1] / 2) * (2 * (np.arange(rows) + 0.5) / rows - 1)
    xn, yn = np.meshgrid(x_n, y_n)  # (rows, cols)
    azimuth = np.arctan2(-xn, 1.0)
    slope = -yn / np.sqrt(1.0 + xn**2)
    return azimuth.reshape(-1), slope.reshape(-1)


def _mount_pose(xy: FloatArray, yaw: float, mount: Mount) -> tuple[FloatArray, float, float]:
    """Sensor position (2,), yaw and height above the floor, for a robot at (xy, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    mx, my, mz = mount.xyz_m
    pos = xy + np.array([c * mx - s * my, s * mx + c * my])
    return pos, yaw + mount.rpy_rad[2], BASE_LINK_Z_M + mz


def _lidar_noise(true_m: FloatArray, rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """LDS-01-like: σ = 3 mm + 1 % of range, range-dependent dropouts; invalid reads 0.0."""
    lo, hi = LIDAR_RANGE_M
    noisy = true_m + rng.normal(0.0, 1.0, true_m.shape) * (
        0.003 + 0.01 * np.where(np.isfinite(true_m), true_m, 0.0)
    )
    dropout = rng.random(true_m.shape) < 0.01 + 0.03 * np.clip(true_m / hi, 0.0, 1.0)
    valid = np.isfinite(noisy) & (noisy >= lo) & (noisy <= hi) & ~dropout
    return np.where(valid, noisy, 0.0).astype(np.float32)


def _sonar_noise(true_m: float, rng: np.random.Generator) -> float:
    """HC-SR04-like: σ = 5 mm + 1 %, 6 % missed echoes (max), 4 % random, 1 % zero."""
    lo, hi = SONAR_RANGE_M
    draw = rng.random()
    if draw < 0.06:
        return hi
    if draw < 0.10:
        return float(rng.uniform(lo, hi))
    if draw < 0.11:
        return 0.0
    if not math.isfinite(true_m) or true_m > hi:
        return hi
    value = true_m + rng.normal(0.0, 0.005 + 0.01 * true_m)
    return float(min(max(value, lo), hi))


@dataclass(frozen=True, slots=True, kw_only=True)
class SimulationSummary:
    """What :func:`simulate_indoor` wrote."""

    path: Path
    map_pgm: Path
    map_yaml: Path
    layout: str
    seed: int
    duration_s: float
    fmt: str
    start_ns: int
    end_ns: int
    message_counts: Mapping[str, int] = field(default_factory=dict)
    size_bytes: int = 0


class _Msgs:
    """Builds typestore messages for one profile (ROS1 headers carry a ``seq``)."""

    def __init__(self, store: Any, *, ros1: bool) -> None:
        self.t = store.types
        self.ros1 = ros1
        self._seq: dict[str, int] = {}

    def stamp(self, stamp_ns: int) -> Any:
        return self.t["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        )

    def header(self, stamp_ns: int, frame_id: str, topic: str) -> Any:
        header = self.t["std_msgs/msg/Header"]
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return header(seq=seq, stamp=self.stamp(stamp_ns), frame_id=frame_id)
        return header(stamp=self.stamp(stamp_ns), frame_id=frame_id)

    def pose(self, x: float, y: float, z: float, q: Sequence[float]) -> Any:
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def transform(
        self,
        stamp_ns: int,
        *,
        parent: str,
        child: str,
        xyz: Sequence[float],
        q: Sequence[float],
        topic: str,
    ) -> Any:
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent, topic),
            child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](
                translation=self.t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    def tf(self, transforms: list[Any]) -> Any:
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def scan(self, stamp_ns: int, ranges: npt.NDArray[np.float32], topic: str) -> Any:
        return self.t["sensor_msgs/msg/LaserScan"](
            header=self.header(stamp_ns, "base_scan", topic),
            angle_min=0.0,
            angle_max=float(np.float32(math.radians(359.0))),
            angle_increment=float(np.float32(math.radians(1.0))),
            time_increment=0.0,
            scan_time=1.0 / SCAN_HZ,
            range_min=LIDAR_RANGE_M[0],
            range_max=LIDAR_RANGE_M[1],
            ranges=ranges.astype(np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )

    def range(self, stamp_ns: int, frame: str, value_m: float, topic: str) -> Any:
        cls = self.t["sensor_msgs/msg/Range"]
        return cls(
            header=self.header(stamp_ns, frame, topic),
            radiation_type=cls.ULTRASOUND,
            field_of_view=SONAR_FOV_RAD,
            min_range=SONAR_RANGE_M[0],
            max_range=SONAR_RANGE_M[1],
            range=value_m,
        )

    def cloud(self, stamp_ns: int, points: npt.NDArray[np.float32], topic: str) -> Any:
        field_cls = self.t["sensor_msgs/msg/PointField"]
        fields = [
            field_cls(name=name, offset=4 * i, datatype=field_cls.FLOAT32, count=1)
            for i, name in enumerate("xyz")
        ]
        data = np.ascontiguousarray(points, dtype="<f4").reshape(-1).view(np.uint8)
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, "camera_depth_optical_frame", topic),
            height=1,
            width=points.shape[0],
            fields=fields,
            is_bigendian=False,
            point_step=12,
            row_step=12 * points.shape[0],
            data=data.copy(),
            is_dense=True,
        )

    def odometry(
        self, stamp_ns: int, *, xy: FloatArray, yaw: float, v: float, w: float, topic: str
    ) -> Any:
        pose_cov = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]).reshape(-1)
        twist_cov = np.diag([1e-4, 1e6, 1e6, 1e6, 1e6, 1e-3]).reshape(-1)
        vec = self.t["geometry_msgs/msg/Vector3"]
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, "odom", topic),
            child_frame_id="base_footprint",
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(float(xy[0]), float(xy[1]), 0.0, _yaw_quaternion(yaw)),
                covariance=pose_cov,
            ),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.t["geometry_msgs/msg/Twist"](
                    linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w)
                ),
                covariance=twist_cov,
            ),
        )

    def pose_stamped(self, stamp_ns: int, xy: FloatArray, yaw: float, topic: str) -> Any:
        return self.t["geometry_msgs/msg/PoseStamped"](
            header=self.header(stamp_ns, "map", topic),
            pose=self.pose(float(xy[0]), float(xy[1]), 0.0, _yaw_quaternion(yaw)),
        )

    def grid(self, stamp_ns: int, grid: OccupancyMap, topic: str) -> Any:
        height, width = grid.cells.shape
        return self.t["nav_msgs/msg/OccupancyGrid"](
            header=self.header(stamp_ns, "map", topic),
            info=self.t["nav_msgs/msg/MapMetaData"](
                map_load_time=self.stamp(stamp_ns),
                resolution=grid.resolution_m,
                width=width,
                height=height,
                origin=self.pose(grid.origin_xy[0], grid.origin_xy[1], 0.0, (0.0, 0.0, 0.0, 1.0)),
            ),
            data=grid.cells.reshape(-1).astype(np.int8),
        )


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _schedule(duration_s: float) -> list[tuple[int, str]]:
    """Every (stamp offset ns, stream) of the run, in stamp order."""
    streams = [
        ("scan", SCAN_HZ, 0.013),
        ("sonar_left", SONAR_HZ, 0.004),
        ("sonar_right", SONAR_HZ, 0.004 + 0.5 / SONAR_HZ),
        ("camera", CAMERA_HZ, 0.027),
        ("odom", ODOM_HZ, 0.0),
    ]
    limit_ns = round(duration_s * 1e9)
    events: list[tuple[int, str]] = []
    for name, rate, phase in streams:
        period_ns = round(1e9 / rate)
        events += [(t, name) for t in range(round(phase * 1e9), limit_ns, period_ns)]
    events.sort()
    return events


def _make_folder(path: Path) -> None:
    """Create the folder ``path`` is written into (as the other outputs do)."""
    if path.parent.exists() and not path.parent.is_dir():
        raise SimulationError(f"{path}: {str(path.parent)!r} is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SimulationError(f"{path}: cannot create the folder {str(path.parent)!r} "
                              f"({err.strerror})") from None


def write_map(grid: OccupancyMap, prefix: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write ``PREFIX.pgm`` and ``PREFIX.yaml`` (each atomically); returns their paths."""
    base = Path(prefix)
    pgm = base.with_name(base.name + ".pgm")
    yaml = base.with_name(base.name + ".yaml")
    _make_folder(base)
    for path, payload in ((pgm, grid.pgm_bytes()), (yaml, grid.yaml_text(pgm.name).encode())):
        partial = path.with_name(path.name + ".partial")
        partial.write_bytes(payload)
        os.replace(partial, path)
    return pgm, yaml


def _delay_ns(stream: str, rng: np.random.Generator) -> int:
    mean, std, low = DELAYS_S[stream]
    return round(max(low, rng.normal(mean, std)) * 1e9)


def _generate(
    world: IndoorWorld,
    *,
    duration_s: float,
    seed: int | Sequence[int],
    msgs: _Msgs,
    grid: OccupancyMap,
    trajectory: Trajectory | None = None,
) -> Iterator[tuple[int, str, Any]]:
    """Yield (log time ns, topic, message) in log-time order (``trajectory``: the true motion,
    default the layout's waypoint loop)."""
    streams = np.random.SeedSequence(seed).spawn(6)
    rng_lidar, rng_sonar, rng_camera, rng_odom, rng_delay, rng_world = (
        np.random.default_rng(s) for s in streams
    )
    traj = trajectory if trajectory is not None else plan_trajectory(world, duration_s=duration_s)
    odom_xy, odom_yaw, odom_v, odom_w = drifting_odometry(traj, rng_odom)
    beam_angles = np.radians(np.arange(360.0))
    cam_az, cam_slope = _camera_rays()
    sonar_offsets = np.linspace(-SONAR_FOV_RAD / 2, SONAR_FOV_RAD / 2, SONAR_RAYS)

    static = msgs.tf(
        [
            msgs.transform(
                START_NS,
                parent=m.parent,
                child=m.child,
                xyz=m.xyz_m,
                q=m.quaternion_xyzw,
                topic="/tf_static",
            )
            for m in STATIC_MOUNTS
        ]
    )
    yield START_NS, "/tf_static", static
    yield START_NS, "/ground_truth/map", msgs.grid(START_NS, grid, "/ground_truth/map")

    pending: list[tuple[int, int, str, Any]] = []
    order = 0
    for offset_ns, stream in _schedule(duration_s):
        stamp_ns = START_NS + offset_ns
        t_s = np.array([offset_ns * 1e-9])
        pos_all, yaw_all = traj.at(t_s)
        pos, yaw = pos_all[0], float(yaw_all[0])
        out: list[tuple[str, str, Any]] = []
        if stream == "scan":
            origin, heading, z = _mount_pose(pos, yaw, LIDAR_MOUNT)
            angles = heading + beam_angles
            truth = world.cast(origin, angles, sensor="truth")
            seen = world.cast(origin, angles, sensor="lidar", z_m=z, rng=rng_world)
            ranges = _lidar_noise(seen, rng_lidar)
            out.append(("scan", "/scan", msgs.scan(stamp_ns, ranges, "/scan")))
            out.append(
                (
                    "truth",
                    "/ground_truth/scan",
                    msgs.scan(stamp_ns, truth.astype(np.float32), "/ground_truth/scan"),
                )
            )
        elif stream.startswith("sonar"):
            side = stream.removeprefix("sonar_")
            mount = SONAR_MOUNTS[side]
            origin, heading, z = _mount_pose(pos, yaw, mount)
            hits = world.cast(
                origin,
                heading + sonar_offsets,
                sensor="sonar",
                z_m=z,
                vertical_half_angle_rad=SONAR_FOV_RAD / 2,
                rng=rng_world,
            )
            nearest_m = float(np.min(hits))
            value = _sonar_noise(nearest_m, rng_sonar)
            topic = f"/sonar/{side}"
            out.append(("sonar", topic, msgs.range(stamp_ns, mount.child, value, topic)))
            # the ideal sonar: the same echo without noise, spikes or dropouts (REP 117: +inf
            # when nothing is within max_range); logged with the sonar's own delay
            ideal_m = nearest_m if nearest_m <= SONAR_RANGE_M[1] else math.inf
            topic = f"/ground_truth/sonar/{side}"
            out.append((SAME_DELAY, topic, msgs.range(stamp_ns, mount.child, ideal_m, topic)))
        elif stream == "camera":
            origin, heading, z = _mount_pose(pos, yaw, CAMERA_MOUNT)
            dist = world.cast(
                origin,
                heading + cam_az,
                sensor="camera",
                z_m=z,
                tan_elevation=cam_slope,
                rng=rng_world,
            )
            fwd = dist * np.cos(cam_az)
            keep = np.isfinite(dist)
            keep[keep] = (fwd[keep] >= CAMERA_DEPTH_M[0]) & (fwd[keep] <= CAMERA_DEPTH_M[1])
            d, az, sl, f = dist[keep], cam_az[keep], cam_slope[keep], fwd[keep]
            scale = 1.0 + rng_camera.normal(0.0, 1.0, f.shape) * (0.002 + 0.003 * f**2) / f
            cam_x, cam_y, cam_z = d * np.cos(az) * scale, d * np.sin(az) * scale, d * sl * scale
            points = np.stack([-cam_y, -cam_z, cam_x], axis=-1).astype(np.float32)
            topic = "/camera/depth/points"
            out.append(("camera", topic, msgs.cloud(stamp_ns, points, topic)))
        else:
            oxy_all, oyaw_all = lerp_samples(t_s, traj.dt_s, odom_xy, odom_yaw)
            oxy, oyaw = oxy_all[0], float(oyaw_all[0])
            idx = min(round(float(t_s[0]) / traj.dt_s), odom_v.size - 1)
            v, w = float(odom_v[idx]), float(odom_w[idx])
            out.append(
                (
                    "odom",
                    "/odom",
                    msgs.odometry(stamp_ns, xy=oxy, yaw=oyaw, v=v, w=w, topic="/odom"),
                )
            )
            tf = msgs.tf(
                [
                    msgs.transform(
                        stamp_ns,
                        parent="odom",
                        child="base_footprint",
                        xyz=(oxy[0], oxy[1], 0.0),
                        q=_yaw_quaternion(oyaw),
                        topic="/tf",
                    )
                ]
            )
            out.append(("odom", "/tf", tf))
            # the true map -> odom (what a perfect localiser would publish): ties the map-frame
            # ground truth to the odom-frame data in a TF tree
            yaw_mo = yaw - oyaw
            cos_mo, sin_mo = math.cos(yaw_mo), math.sin(yaw_mo)
            t_mo = (
                pos[0] - (cos_mo * oxy[0] - sin_mo * oxy[1]),
                pos[1] - (sin_mo * oxy[0] + cos_mo * oxy[1]),
            )
            map_odom = msgs.tf(
                [
                    msgs.transform(
                        stamp_ns,
                        parent="map",
                        child="odom",
                        xyz=(float(t_mo[0]), float(t_mo[1]), 0.0),
                        q=_yaw_quaternion(yaw_mo),
                        topic="/ground_truth/tf",
                    )
                ]
            )
            out.append((SAME_DELAY, "/ground_truth/tf", map_odom))
            topic = "/ground_truth/pose"
            out.append(("truth", topic, msgs.pose_stamped(stamp_ns, pos, yaw, topic)))
        log_ns = stamp_ns
        for delay_stream, topic, msg in out:
            if delay_stream != SAME_DELAY:  # ground truth riding on a sensor message draws none
                log_ns = stamp_ns + _delay_ns(delay_stream, rng_delay)
            heapq.heappush(pending, (log_ns, order, topic, msg))
            order += 1
        while pending and pending[0][0] <= stamp_ns:
            log_ns, _o, topic, msg = heapq.heappop(pending)
            yield log_ns, topic, msg
    while pending:
        log_ns, _o, topic, msg = heapq.heappop(pending)
        yield log_ns, topic, msg


def simulate_indoor(
    *,
    layout: str = "train",
    duration_s: float = 20.0,
    seed: int = 0,
    out: str | os.PathLike[str],
    fmt: Format = "mcap",
    map_out: str | os.PathLike[str] | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> SimulationSummary:
    """Simulate one run and write the recording (ROS2 MCAP or ROS1 bag) and its map.

    Args:
        layout: ``train``, ``test`` or ``random`` (a randomised training room drawn from
            ``seed``, :func:`random_world`).
        duration_s: simulated seconds (0 < duration ≤ 3600).
        seed: seeds every noise source; the same seed gives the same messages.
        out: the recording path (written atomically).
        fmt: ``mcap`` (ROS2 Humble CDR) or ``bag`` (ROS1 Noetic, lz4 chunks).
        map_out: prefix of the map_server PGM/YAML; default ``<out without suffix>_map``.
        overwrite: replace existing files.
        progress: show the progress (simulated seconds): a bar on a terminal, a status line
            every few seconds otherwise (:func:`replay.progress.long_step`).
    """
    if seed < 0:
        raise SimulationError(f"seed must be non-negative, got {seed}")
    world = IndoorWorld.for_layout(layout, seed=seed)
    return write_run(
        world,
        layout=layout,
        duration_s=duration_s,
        seed=seed,
        out=out,
        fmt=fmt,
        map_out=map_out,
        overwrite=overwrite,
        progress=progress,
    )


def write_run(
    world: IndoorWorld,
    *,
    layout: str,
    duration_s: float,
    seed: int,
    out: str | os.PathLike[str],
    trajectory: Trajectory | None = None,
    noise_entropy: Sequence[int] | None = None,
    fmt: Format = "mcap",
    map_out: str | os.PathLike[str] | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> SimulationSummary:
    """Simulate ``world`` for ``duration_s`` and write the recording and its map (what
    :func:`simulate_indoor` does for a named layout; ``layout`` names the run in the summary).

    ``trajectory``: the robot's true motion (default: the world's waypoint loop, as
    :func:`plan_trajectory`); ``noise_entropy``: what seeds the noise sources in place of
    ``seed`` alone (a :class:`numpy.random.SeedSequence` entropy, e.g. ``[seed, room, scene]``).
    """
    from replay.sources.writer import McapWriter, Ros1BagWriter

    if not (0.0 < duration_s <= 3600.0) or not math.isfinite(duration_s):
        raise SimulationError(f"duration must be in (0, 3600] s, got {duration_s}")
    if seed < 0:
        raise SimulationError(f"seed must be non-negative, got {seed}")
    if fmt not in ("mcap", "bag"):
        raise SimulationError(f"unknown format {fmt!r} (mcap or bag)")
    out_path = Path(out)
    prefix = Path(map_out) if map_out is not None else out_path.with_name(out_path.stem + "_map")
    _make_folder(prefix)
    grid = world.occupancy()
    writer: McapWriter | Ros1BagWriter
    try:
        if fmt == "mcap":
            writer = McapWriter(out_path, profile="ros2", overwrite=overwrite)
        else:
            writer = Ros1BagWriter(out_path, compression="lz4", overwrite=overwrite)
    except RecordingError as err:
        raise SimulationError(str(err)) from err
    msgs = _Msgs(writer.typestore, ros1=fmt == "bag")
    counts = dict.fromkeys(TOPICS, 0)
    last_ns = START_NS
    bar = long_step(f"simulate indoor {layout}", total=round(duration_s, 1), unit="sim s",
                    wanted=progress)
    with writer, bar:
        for topic, msgtype in TOPICS.items():
            writer.add_topic(topic, msgtype, latched=topic in LATCHED_TOPICS)
        shown = 0.0
        for log_ns, topic, msg in _generate(
            world,
            duration_s=duration_s,
            seed=seed if noise_entropy is None else list(noise_entropy),
            msgs=msgs,
            grid=grid,
            trajectory=trajectory,
        ):
            writer.write(topic, log_ns, msg)
            counts[topic] += 1
            last_ns = max(last_ns, log_ns)
            now = round((log_ns - START_NS) * 1e-9, 1)
            if now > shown:
                bar.update(min(now, round(duration_s, 1)) - shown)
                shown = now
    pgm, yaml = write_map(grid, prefix)
    return SimulationSummary(
        path=out_path,
        map_pgm=pgm,
        map_yaml=yaml,
        layout=layout,
        seed=seed,
        duration_s=duration_s,
        fmt=fmt,
        start_ns=START_NS,
        end_ns=last_ns,
        message_counts=counts,
        size_bytes=out_path.stat().st_size,
    )
