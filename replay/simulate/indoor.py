"""The indoor simulator: a TurtleBot3 Waffle Pi-like robot, a 2D LiDAR that cannot see glass or
obstacles below its scan plane, two HC-SR04-like sonars and a depth camera, in a 2D world with
heights (after "Sensor Data Fusion for a Mobile Robot Using Neural Networks").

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
import itertools
import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from replay.errors import RecordingError
from replay.progress import show_bar
from replay.simulate.errors import SimulationError

__all__ = [
    "CAMERA_MOUNT",
    "LAYOUTS",
    "LIDAR_MOUNT",
    "SONAR_MOUNTS",
    "START_NS",
    "TOPICS",
    "IndoorWorld",
    "Mount",
    "OccupancyMap",
    "Segment",
    "SimulationSummary",
    "Trajectory",
    "plan_trajectory",
    "random_world",
    "simulate_indoor",
    "write_map",
    "write_run",
]

FloatArray = npt.NDArray[np.float64]
Material = Literal["wall", "glass", "low", "mesh"]
SensorKind = Literal["lidar", "sonar", "camera", "truth"]
Layout = Literal["train", "test", "random"]
Format = Literal["mcap", "bag"]

MATERIALS: tuple[Material, ...] = ("wall", "glass", "low", "mesh")
VISIBILITY: Mapping[SensorKind, Mapping[Material, float]] = {
    "lidar": {"wall": 1.0, "glass": 0.0, "low": 1.0, "mesh": 0.5},
    "sonar": {"wall": 1.0, "glass": 1.0, "low": 1.0, "mesh": 0.8},
    "camera": {"wall": 1.0, "glass": 0.03, "low": 1.0, "mesh": 0.6},
    "truth": {"wall": 1.0, "glass": 1.0, "low": 1.0, "mesh": 1.0},
}
"""Probability that one ray of a sensor returns from a material (else it passes through)."""

DEFAULT_TOP_M: Mapping[Material, float] = {"wall": 2.0, "glass": 2.0, "low": 0.10, "mesh": 1.8}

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
ROBOT_RADIUS_M = 0.22
MAP_RESOLUTION_M = 0.05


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


@dataclass(frozen=True, slots=True, kw_only=True)
class Segment:
    """A vertical surface standing on the floor line from ``start_xy`` to ``end_xy`` (map, m)."""

    start_xy: tuple[float, float]
    end_xy: tuple[float, float]
    material: Material
    z_min_m: float = 0.0
    z_max_m: float = 2.0


@dataclass(frozen=True, slots=True, kw_only=True)
class OccupancyMap:
    """A map_server-style grid: ``cells[row, col]`` with row 0 at ``origin_xy`` (lowest y);
    values 100 occupied, 0 free, -1 unknown."""

    cells: npt.NDArray[np.int8]
    origin_xy: tuple[float, float]
    resolution_m: float

    def cell_of(self, points_xy: FloatArray) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
        """(rows, cols) of map points (N, 2); may fall outside the grid."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        cols = np.floor((pts[:, 0] - self.origin_xy[0]) / self.resolution_m).astype(np.intp)
        rows = np.floor((pts[:, 1] - self.origin_xy[1]) / self.resolution_m).astype(np.intp)
        return rows, cols

    def pgm_bytes(self) -> bytes:
        """The P5 PGM map_server loads (0 occupied, 254 free, 205 unknown; top row = max y)."""
        image: npt.NDArray[np.uint8] = np.full(self.cells.shape, 205, dtype=np.uint8)
        image[self.cells == 0] = 254
        image[self.cells == 100] = 0
        height, width = int(image.shape[0]), int(image.shape[1])
        header = f"P5\n# fusion-replay indoor simulator\n{width} {height}\n255\n".encode()
        return header + np.flipud(image).tobytes()

    def yaml_text(self, image_name: str) -> str:
        """The map_server YAML for the PGM named ``image_name`` (relative to the YAML)."""
        return (
            f"image: {image_name}\n"
            "mode: trinary\n"
            f"resolution: {self.resolution_m}\n"
            f"origin: [{self.origin_xy[0]:.3f}, {self.origin_xy[1]:.3f}, 0.0]\n"
            "negate: 0\n"
            "occupied_thresh: 0.65\n"
            "free_thresh: 0.196\n"
        )


class IndoorWorld:
    """A layout: segments with materials and heights, room bounds, the robot's waypoint loop."""

    def __init__(
        self,
        *,
        name: str,
        segments: Sequence[Segment],
        bounds_m: tuple[float, float, float, float],
        waypoints_xy: Sequence[tuple[float, float]],
        filled_boxes_m: Sequence[tuple[float, float, float, float]] = (),
    ) -> None:
        if not segments:
            raise SimulationError(f"layout {name!r} has no segments")
        if len(waypoints_xy) < 3:
            raise SimulationError(f"layout {name!r} needs at least 3 waypoints")
        self.name = name
        self.segments = tuple(segments)
        self.bounds_m = bounds_m
        self.waypoints_xy = tuple(waypoints_xy)
        self.filled_boxes_m = tuple(filled_boxes_m)
        self._a = np.array([s.start_xy for s in self.segments], dtype=np.float64)
        self._b = np.array([s.end_xy for s in self.segments], dtype=np.float64)
        self._zmin = np.array([s.z_min_m for s in self.segments], dtype=np.float64)
        self._zmax = np.array([s.z_max_m for s in self.segments], dtype=np.float64)
        self.materials = np.array([MATERIALS.index(s.material) for s in self.segments])

    @classmethod
    def for_layout(cls, layout: str, *, seed: int = 0) -> IndoorWorld:
        """The ``train`` or ``test`` layout, or the ``random`` room drawn from ``seed``."""
        factory = LAYOUTS.get(layout)
        if factory is None:
            raise SimulationError(f"unknown layout {layout!r} (choose from {', '.join(LAYOUTS)})")
        return factory(seed)

    def mask(self, material: Material) -> npt.NDArray[np.bool_]:
        """Which segments are of ``material``."""
        return np.asarray(self.materials == MATERIALS.index(material))

    def cast(
        self,
        origins_xy: npt.ArrayLike,
        angles_rad: npt.ArrayLike,
        *,
        sensor: SensorKind,
        z_m: float | npt.ArrayLike = 0.0,
        tan_elevation: npt.ArrayLike | None = None,
        vertical_half_angle_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> FloatArray:
        """Horizontal distance (m) along each ray to the first surface the sensor sees; ``inf``
        where none. See :meth:`cast_hits`."""
        return self.cast_hits(
            origins_xy,
            angles_rad,
            sensor=sensor,
            z_m=z_m,
            tan_elevation=tan_elevation,
            vertical_half_angle_rad=vertical_half_angle_rad,
            rng=rng,
        )[0]

    def cast_hits(
        self,
        origins_xy: npt.ArrayLike,
        angles_rad: npt.ArrayLike,
        *,
        sensor: SensorKind,
        z_m: float | npt.ArrayLike = 0.0,
        tan_elevation: npt.ArrayLike | None = None,
        vertical_half_angle_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> tuple[FloatArray, npt.NDArray[np.intp]]:
        """Cast rays (vectorised over rays × segments).

        Args:
            origins_xy: (R, 2) or (2,) ray origins in the map frame.
            angles_rad: (R,) ray headings in the map frame.
            sensor: whose visibility applies (``truth``: every surface opaque, any height).
            z_m: the sensor height above the floor, scalar or (R,).
            tan_elevation: (R,) slope of 3D rays (camera); a ray whose height at a hit is outside
                the segment's z range misses it, and one that reaches the floor first stops.
            vertical_half_angle_rad: for a cone (sonar): the segment is hit where its z range
                meets the cone's vertical extent at that distance. 0 with no ``tan_elevation``
                means a plane at ``z_m`` (LiDAR).
            rng: draws the partial returns (glass for the camera, mesh); ``None`` uses a fixed
                generator (seed 0).

        Returns:
            (R,) horizontal distance to the hit (``inf`` for none) and (R,) index of the hit
            segment (-1 for none).
        """
        angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        origins = np.broadcast_to(np.asarray(origins_xy, dtype=np.float64), (angles.size, 2))
        dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
        ex, ey = (self._b - self._a)[None, :, 0], (self._b - self._a)[None, :, 1]
        wx = self._a[None, :, 0] - origins[:, 0:1]
        wy = self._a[None, :, 1] - origins[:, 1:2]
        denom = dx * ey - dy * ex
        parallel = np.abs(denom) < 1e-12
        safe = np.where(parallel, 1.0, denom)
        t = (wx * ey - wy * ex) / safe
        u = (wx * dy - wy * dx) / safe
        ok = (~parallel) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
        if sensor != "truth":
            z = np.broadcast_to(np.asarray(z_m, dtype=np.float64).reshape(-1, 1), (angles.size, 1))
            if tan_elevation is not None:
                slope = np.asarray(tan_elevation, dtype=np.float64).reshape(-1, 1)
                z_hit = z + t * slope
                ok &= (z_hit >= self._zmin[None, :]) & (z_hit <= self._zmax[None, :])
                descending = slope < 0.0
                t_floor = np.where(descending, z / np.where(descending, -slope, 1.0), np.inf)
                ok &= t < t_floor
            else:
                spread = t * math.tan(vertical_half_angle_rad)
                ok &= (z + spread >= self._zmin[None, :]) & (z - spread <= self._zmax[None, :])
            chance = np.array([VISIBILITY[sensor][MATERIALS[m]] for m in self.materials])
            if np.any(chance < 1.0):
                gen = rng if rng is not None else np.random.default_rng(0)
                ok &= gen.random(t.shape) < chance[None, :]
        dist = np.where(ok, t, np.inf)
        index = np.argmin(dist, axis=1)
        best = dist[np.arange(angles.size), index]
        return best, np.where(np.isfinite(best), index, -1).astype(np.intp)

    def clearance(self, points_xy: npt.ArrayLike) -> FloatArray:
        """(N,) distance (m) from each point to the nearest segment."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        e = self._b - self._a
        length2 = np.maximum(np.sum(e * e, axis=1), 1e-12)
        w = pts[:, None, :] - self._a[None, :, :]
        u = np.clip(np.sum(w * e[None, :, :], axis=2) / length2[None, :], 0.0, 1.0)
        nearest = self._a[None, :, :] + u[:, :, None] * e[None, :, :]
        return np.asarray(np.min(np.linalg.norm(pts[:, None, :] - nearest, axis=2), axis=1))

    def occupancy(
        self, *, resolution_m: float = MAP_RESOLUTION_M, margin_m: float = 0.5
    ) -> OccupancyMap:
        """Rasterise: inside the room bounds free, every segment (and box footprint) occupied,
        the margin outside unknown."""
        xmin, ymin, xmax, ymax = self.bounds_m
        origin = (xmin - margin_m, ymin - margin_m)
        width = math.ceil((xmax - xmin + 2 * margin_m) / resolution_m)
        height = math.ceil((ymax - ymin + 2 * margin_m) / resolution_m)
        cells = np.full((height, width), -1, dtype=np.int8)
        xs = origin[0] + (np.arange(width) + 0.5) * resolution_m
        ys = origin[1] + (np.arange(height) + 0.5) * resolution_m
        inside_x = (xs > xmin) & (xs < xmax)
        inside_y = (ys > ymin) & (ys < ymax)
        cells[np.ix_(inside_y, inside_x)] = 0
        grid = OccupancyMap(cells=cells, origin_xy=origin, resolution_m=resolution_m)
        for x0, y0, x1, y1 in self.filled_boxes_m:
            fill_x = (xs >= x0) & (xs <= x1)
            fill_y = (ys >= y0) & (ys <= y1)
            cells[np.ix_(fill_y, fill_x)] = 100
        for seg in self.segments:
            a, b = np.array(seg.start_xy), np.array(seg.end_xy)
            steps = max(2, math.ceil(np.linalg.norm(b - a) / (resolution_m / 4)) + 1)
            pts = a[None, :] + np.linspace(0.0, 1.0, steps)[:, None] * (b - a)[None, :]
            rows, cols = grid.cell_of(pts)
            keep = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
            cells[rows[keep], cols[keep]] = 100
        return grid


def _box(
    corners_m: tuple[float, float, float, float], material: Material, *, top_m: float | None = None
) -> list[Segment]:
    x0, y0, x1, y1 = corners_m
    top = DEFAULT_TOP_M[material] if top_m is None else top_m
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return [
        Segment(start_xy=corners[i], end_xy=corners[(i + 1) % 4], material=material, z_max_m=top)
        for i in range(4)
    ]


def _seg(x0: float, y0: float, x1: float, y1: float, material: Material) -> Segment:
    return Segment(
        start_xy=(x0, y0), end_xy=(x1, y1), material=material, z_max_m=DEFAULT_TOP_M[material]
    )


def _train_world() -> IndoorWorld:
    """An 8 m × 6 m room: a pillar in the middle, a glass panel before the east wall and one
    beside the pillar, low boxes at the north and west ends, a mesh curtain at the south."""
    boxes: list[tuple[float, float, float, float, Material]] = [
        (3.6, 2.6, 4.4, 3.4, "wall"),  # pillar
        (6.15, 5.15, 6.45, 5.45, "low"),  # low box ahead of the northward leg
        (0.55, 4.35, 0.85, 4.65, "low"),  # low box ahead of the westward leg
        (5.2, 1.0, 5.5, 1.2, "low"),  # low box just right of the eastward leg
    ]
    segments = [
        _seg(0.0, 0.0, 8.0, 0.0, "wall"),
        _seg(8.0, 0.0, 8.0, 6.0, "wall"),
        _seg(8.0, 6.0, 0.0, 6.0, "wall"),
        _seg(0.0, 6.0, 0.0, 0.0, "wall"),
        _seg(7.3, 0.8, 7.3, 2.4, "glass"),
        _seg(4.4, 3.0, 5.4, 3.0, "glass"),
        _seg(0.5, 0.6, 2.5, 0.6, "mesh"),
    ]
    for x0, y0, x1, y1, material in boxes:
        segments += _box((x0, y0, x1, y1), material)
    return IndoorWorld(
        name="train",
        segments=segments,
        bounds_m=(0.0, 0.0, 8.0, 6.0),
        waypoints_xy=[(4.0, 1.5), (6.3, 1.5), (6.3, 4.5), (1.5, 4.5), (1.5, 1.5)],
        filled_boxes_m=[(x0, y0, x1, y1) for x0, y0, x1, y1, _m in boxes],
    )


def _test_world() -> IndoorWorld:
    """A 9 m × 7 m office: glass panels ahead of the eastward and northward legs, a glass-walled
    meeting box in the middle, low boxes, a mesh curtain ahead of the westward leg."""
    boxes: list[tuple[float, float, float, float, Material]] = [
        (1.3, 0.45, 1.7, 0.75, "low"),  # low box ahead of the southward leg
        (6.0, 0.9, 6.4, 1.15, "low"),  # low box just right of the eastward leg
        (7.9, 3.3, 8.3, 3.7, "low"),  # low box beside the northward leg
        (2.6, 5.95, 2.9, 6.25, "low"),  # low box beside the westward leg
    ]
    segments = [
        _seg(0.0, 0.0, 9.0, 0.0, "wall"),
        _seg(9.0, 0.0, 9.0, 7.0, "wall"),
        _seg(9.0, 7.0, 0.0, 7.0, "wall"),
        _seg(0.0, 7.0, 0.0, 0.0, "wall"),
        _seg(8.3, 0.5, 8.3, 2.5, "glass"),  # ahead of the eastward leg, wall 0.7 m behind
        _seg(6.5, 6.3, 8.5, 6.3, "glass"),  # ahead of the northward leg
        # meeting box: glass on three sides, a wall on the west
        _seg(3.5, 2.7, 5.5, 2.7, "glass"),
        _seg(5.5, 2.7, 5.5, 4.3, "glass"),
        _seg(5.5, 4.3, 3.5, 4.3, "glass"),
        _seg(3.5, 4.3, 3.5, 2.7, "wall"),
        _seg(0.7, 4.5, 0.7, 6.5, "mesh"),  # curtain ahead of the westward leg
    ]
    for x0, y0, x1, y1, material in boxes:
        segments += _box((x0, y0, x1, y1), material)
    return IndoorWorld(
        name="test",
        segments=segments,
        bounds_m=(0.0, 0.0, 9.0, 7.0),
        waypoints_xy=[(4.5, 1.5), (7.5, 1.5), (7.5, 5.5), (1.5, 5.5), (1.5, 1.5)],
        filled_boxes_m=[(x0, y0, x1, y1) for x0, y0, x1, y1, _m in boxes],
    )


def _point_segment_distance(points_xy: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """(N,) distance from each point to the segment ``a``–``b``."""
    e = b - a
    u = np.clip(((points_xy - a) @ e) / max(float(e @ e), 1e-12), 0.0, 1.0)
    return np.asarray(np.linalg.norm(points_xy - (a + u[:, None] * e), axis=1))


def random_world(seed: int) -> IndoorWorld:
    """A randomised training room (layout ``random``; the room is drawn from ``seed``).

    A room of random size (6.5-10 m × 5-8 m) with a rectangular waypoint loop 1.2-1.8 m inside
    its walls (either direction, random start leg), and, drawn at random and kept only where the
    robot's planned path stays clear of them (robot radius + 8 cm):

    * glass panels in front of walls (0.2-1.1 m before them, 60 % parallel, else turned up to
      ±23°), mostly where a leg of the loop heads; most walls get one, some two;
    * a glass box inside the loop (each side glass with probability 0.75, else wall), sometimes
      a free-standing oblique glass panel instead or as well;
    * 2-5 low boxes (10 cm tall) ahead of and beside the legs;
    * 0-2 mesh curtains, 0-1 pillar.

    The ``train`` and ``test`` layouts are fixed rooms, unaffected by this; ``test`` is never
    drawn (it is a different room). Deterministic for a seed.
    """
    rng = np.random.default_rng(np.random.SeedSequence([0x1D00, seed]))
    width = float(rng.uniform(6.5, 10.0))
    height = float(rng.uniform(5.0, 8.0))
    inset = float(rng.uniform(1.2, min(1.8, height / 2 - 1.0)))
    x0, y0, x1, y1 = inset, inset, width - inset, height - inset
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    if rng.random() < 0.5:
        corners = corners[::-1]
    start = int(rng.integers(4))
    corners = corners[start:] + corners[:start]
    first, second = np.array(corners[0]), np.array(corners[1])
    mid = (float(first[0] + second[0]) / 2, float(first[1] + second[1]) / 2)
    waypoints = [mid, *corners[1:], corners[0]]
    probe = IndoorWorld(
        name="random",
        segments=[_seg(0.0, 0.0, 1.0, 0.0, "wall")],
        bounds_m=(0.0, 0.0, width, height),
        waypoints_xy=waypoints,
    )
    perimeter = 2 * (x1 - x0) + 2 * (y1 - y0)
    path = plan_trajectory(probe, duration_s=perimeter / 0.15).xy
    clear_m = ROBOT_RADIUS_M + 0.08

    def free(segs: Sequence[Segment]) -> bool:
        return all(
            float(np.min(_point_segment_distance(path, np.array(s.start_xy), np.array(s.end_xy))))
            > clear_m
            and all(0.02 <= v <= lim - 0.02 for v, lim in zip(
                (*s.start_xy, *s.end_xy), (width, height, width, height), strict=True))
            for s in segs
        )  # fmt: skip

    segments = [
        _seg(0.0, 0.0, width, 0.0, "wall"),
        _seg(width, 0.0, width, height, "wall"),
        _seg(width, height, 0.0, height, "wall"),
        _seg(0.0, height, 0.0, 0.0, "wall"),
    ]
    filled: list[tuple[float, float, float, float]] = []

    def place(segs: Sequence[Segment], box: tuple[float, float, float, float] | None) -> bool:
        if not free(segs):
            return False
        segments.extend(segs)
        if box is not None:
            filled.append(box)
        return True

    def panel(center: FloatArray, direction: float, length: float, material: Material) -> Segment:
        half = 0.5 * length * np.array([math.cos(direction), math.sin(direction)])
        a, b = center - half, center + half
        return _seg(float(a[0]), float(a[1]), float(b[0]), float(b[1]), material)

    # glass in front of the walls: (point on the wall, direction along it, inward normal)
    walls = [  # (start, unit vector along, inward normal, length)
        (np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), width),
        (np.array([width, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), height),
        (np.array([0.0, height]), np.array([1.0, 0.0]), np.array([0.0, -1.0]), width),
        (np.array([0.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]), height),
    ]
    for w_start, w_dir, inward, span in walls:
        along = math.atan2(float(w_dir[1]), float(w_dir[0]))
        for _k in range(int(rng.choice([0, 1, 1, 2]))):
            for _try in range(8):
                offset = float(rng.uniform(0.2, min(1.1, inset - clear_m - 0.05)))
                turn = 0.0 if rng.random() < 0.6 else float(rng.uniform(-0.4, 0.4))
                length = float(rng.uniform(1.0, min(3.0, span - 1.0)))
                if rng.random() < 0.7:  # where a leg heads: the loop's corner ± 0.8 m
                    at = (inset if rng.random() < 0.5 else span - inset) + rng.uniform(-0.8, 0.8)
                else:
                    at = span * rng.uniform(0.15, 0.85)
                center = w_start + w_dir * at + offset * inward
                if place([panel(center, along + turn, length, "glass")], None):
                    break
    # a glass box (or a free-standing oblique panel) inside the loop
    if rng.random() < 0.8:
        for _try in range(12):
            bw = float(rng.uniform(0.8, max(0.9, x1 - x0 - 1.6)))
            bh = float(rng.uniform(0.6, max(0.7, y1 - y0 - 1.6)))
            cx = float(rng.uniform(x0 + 0.5 * bw + 0.5, x1 - 0.5 * bw - 0.5))
            cy = float(rng.uniform(y0 + 0.5 * bh + 0.5, y1 - 0.5 * bh - 0.5))
            box = (cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2)
            sides = _box(box, "glass")
            sides = [
                s if rng.random() < 0.75 else _seg(*s.start_xy, *s.end_xy, "wall") for s in sides
            ]
            if place(sides, None):
                break
    if rng.random() < 0.5:
        for _try in range(12):
            center = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            seg = panel(center, float(rng.uniform(0, math.pi)), float(rng.uniform(0.8, 2.0)),
                        "glass")  # fmt: skip
            if place([seg], None):
                break
    # low boxes ahead of and beside the legs
    for _k in range(int(rng.integers(2, 6))):
        for _try in range(20):
            leg = int(rng.integers(4))
            a, b = np.array(corners[leg]), np.array(corners[(leg + 1) % 4])
            heading = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
            normal = np.array([-heading[1], heading[0]])
            if rng.random() < 0.4:  # ahead, beyond the corner
                c = b + heading * rng.uniform(0.5, 1.0) + normal * rng.uniform(-0.4, 0.4)
            else:  # beside the leg
                c = a + (b - a) * rng.uniform(0.1, 0.9) + normal * rng.choice([-1, 1]) * (
                    clear_m + rng.uniform(0.1, 0.35))  # fmt: skip
            sx, sy = rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.4)
            box = (float(c[0] - sx / 2), float(c[1] - sy / 2), float(c[0] + sx / 2),
                   float(c[1] + sy / 2))  # fmt: skip
            if place(_box(box, "low"), box):
                break
    # mesh curtains before walls, maybe a pillar
    for _k in range(int(rng.integers(0, 3))):
        w_start, w_dir, inward, span = walls[int(rng.integers(4))]
        along = math.atan2(float(w_dir[1]), float(w_dir[0]))
        for _try in range(8):
            center = (
                w_start + w_dir * span * rng.uniform(0.2, 0.8) + rng.uniform(0.15, 0.6) * inward
            )
            if place([panel(center, along, float(rng.uniform(1.0, 2.0)), "mesh")], None):
                break
    if rng.random() < 0.5:
        for _try in range(12):
            c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            r = float(rng.uniform(0.2, 0.45))
            box = (float(c[0] - r), float(c[1] - r), float(c[0] + r), float(c[1] + r))
            if place(_box(box, "wall"), box):
                break
    return IndoorWorld(
        name="random",
        segments=segments,
        bounds_m=(0.0, 0.0, width, height),
        waypoints_xy=waypoints,
        filled_boxes_m=filled,
    )


LAYOUTS: Mapping[str, Callable[[int], IndoorWorld]] = {
    "train": lambda _seed: _train_world(),
    "test": lambda _seed: _test_world(),
    "random": random_world,
}
"""Layout name → factory of the world for a seed (``train`` and ``test`` are fixed rooms; the
seed only draws the ``random`` room, :func:`random_world`)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory:
    """The true motion of ``base_footprint`` in ``map``, sampled every ``dt_s``."""

    dt_s: float
    xy: FloatArray
    """(N, 2) position in the map frame."""
    yaw_rad: FloatArray
    """(N,) heading, unwrapped (continuous)."""
    v_mps: FloatArray
    w_radps: FloatArray

    @classmethod
    def stationary(
        cls, xy: tuple[float, float], yaw_rad: float, *, duration_s: float, dt_s: float = 0.01
    ) -> Trajectory:
        """A robot standing still at ``xy`` facing ``yaw_rad`` (as plan_trajectory samples)."""
        steps = math.ceil(duration_s / dt_s) + 2
        return cls(
            dt_s=dt_s,
            xy=np.tile(np.asarray(xy, dtype=np.float64), (steps, 1)),
            yaw_rad=np.full(steps, float(yaw_rad)),
            v_mps=np.zeros(steps),
            w_radps=np.zeros(steps),
        )

    def at(self, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Interpolated (M, 2) position and (M,) yaw at times ``t_s`` from the start (held at
        the ends)."""
        xy, yaw = _lerp(np.asarray(t_s, dtype=np.float64), self.dt_s, self.xy, self.yaw_rad)
        return xy, yaw


def _lerp(t_s: FloatArray, dt_s: float, *columns: FloatArray) -> list[FloatArray]:
    """Linear interpolation of regularly sampled arrays (first axis: samples every ``dt_s``)."""
    n = columns[0].shape[0]
    pos = np.clip(t_s.reshape(-1) / dt_s, 0.0, n - 1.0)
    lo = np.minimum(np.floor(pos).astype(np.intp), n - 2)
    frac = pos - lo
    out = []
    for col in columns:
        f = frac.reshape((-1,) + (1,) * (col.ndim - 1))
        out.append(col[lo] * (1.0 - f) + col[lo + 1] * f)
    return out


def plan_trajectory(
    world: IndoorWorld, *, duration_s: float, dt_s: float = 0.01, v_max_mps: float = 0.22
) -> Trajectory:
    """Differential-drive pure pursuit around the layout's waypoint loop (repeated)."""
    loop = np.array([*world.waypoints_xy, world.waypoints_xy[0]], dtype=np.float64)
    dense: list[FloatArray] = []
    for a, b in itertools.pairwise(loop):
        n = max(2, int(np.linalg.norm(b - a) / 0.02))
        dense.append(a[None, :] + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    path = np.concatenate(dense)
    count = path.shape[0]
    lookahead = 15  # points of 2 cm: 0.3 m
    steps = math.ceil(duration_s / dt_s) + 2
    xy = np.empty((steps, 2))
    yaw = np.empty(steps)
    v = np.empty(steps)
    w = np.empty(steps)
    pos = path[0].copy()
    heading = math.atan2(*(path[1] - path[0])[::-1])
    progress = 0
    for k in range(steps):
        window = (progress + np.arange(40)) % count
        progress = int(window[np.argmin(np.linalg.norm(path[window] - pos, axis=1))])
        target = path[(progress + lookahead) % count]
        to_target = target - pos
        alpha = math.atan2(to_target[1], to_target[0]) - heading
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        dist = max(float(np.hypot(*to_target)), 1e-6)
        speed = v_max_mps * max(0.15, math.cos(alpha)) ** 2
        omega = float(np.clip(2.0 * speed * math.sin(alpha) / dist, -1.2, 1.2))
        xy[k], yaw[k], v[k], w[k] = pos, heading, speed, omega
        pos = pos + speed * dt_s * np.array([math.cos(heading), math.sin(heading)])
        heading += omega * dt_s
    return Trajectory(dt_s=dt_s, xy=xy, yaw_rad=yaw, v_mps=v, w_radps=w)


def _drifting_odometry(
    traj: Trajectory, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Wheel odometry: scale errors, a gyro-like yaw bias and noise, integrated from (0, 0, 0)."""
    n = traj.yaw_rad.size
    v_meas = traj.v_mps * (1.0 + rng.normal(0.0, 0.01)) + rng.normal(0.0, 0.004, n)
    w_meas = (
        traj.w_radps * (1.0 + rng.normal(0.0, 0.02))
        + rng.normal(0.0, 0.004)
        + rng.normal(0.0, 0.01, n)
    )
    yaw = np.concatenate([[0.0], np.cumsum(w_meas[:-1] * traj.dt_s)])
    x = np.concatenate([[0.0], np.cumsum(v_meas[:-1] * np.cos(yaw[:-1]) * traj.dt_s)])
    y = np.concatenate([[0.0], np.cumsum(v_meas[:-1] * np.sin(yaw[:-1]) * traj.dt_s)])
    return np.stack([x, y], axis=-1), yaw, v_meas, w_meas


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


def write_map(grid: OccupancyMap, prefix: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write ``PREFIX.pgm`` and ``PREFIX.yaml`` (each atomically); returns their paths."""
    base = Path(prefix)
    pgm = base.with_name(base.name + ".pgm")
    yaml = base.with_name(base.name + ".yaml")
    if not base.parent.is_dir():
        raise SimulationError(f"{base}: folder {str(base.parent)!r} does not exist")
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
    odom_xy, odom_yaw, odom_v, odom_w = _drifting_odometry(traj, rng_odom)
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
            oxy_all, oyaw_all = _lerp(t_s, traj.dt_s, odom_xy, odom_yaw)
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
        progress: show a tqdm progress bar (simulated seconds) when stderr is a terminal.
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
    if not prefix.parent.is_dir():
        raise SimulationError(f"{prefix}: folder {str(prefix.parent)!r} does not exist")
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
    from tqdm import tqdm

    bar = tqdm(
        total=round(duration_s, 1),
        unit="sim s",
        disable=not show_bar(progress),
        leave=False,
        desc=f"indoor {layout}",
    )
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
