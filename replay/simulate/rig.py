"""The calibration-rig simulator: the six-sensor rig of the study (a 16-line LiDAR, four
cameras and a depth camera on one frame) and a four-hole board moved through N locations.

Rig (``base_link``: x forward, y left, z up, on the ground)
    ``velodyne``: a VLP-16 (16 rings, -15..15° every 2°, 0.4° azimuth steps as at 1200 rpm,
    each revolution at its own azimuth phase, 5 Hz recorded, range σ 8 mm) 1.6 m up.
    ``camera1_optical`` … ``camera4_optical``: 640 × 480 pinhole cameras (f 600 px, plumb-bob
    distortion k1 -0.12, k2 0.05), yawed +40, +12, -12, -40° (left to
    right), 2 Hz, grey images with σ 2 grey levels of noise. ``depth_optical``: a depth camera,
    160 × 120 rays over 58° × 45°, range 0.3-10 m, σ 0.001 z² m along the ray, 5 Hz, an organised
    PointCloud2. Every sensor is placed a few centimetres and tenths of a degree off its nominal
    mount.

Board
    1.5 m × 1.0 m plate, four holes of 7.5 cm radius on a 24 cm square (Domhof et al.'s board),
    at N seeded locations, still for ``still_s`` at each, moving for ``move_s`` between. The
    ``sweep`` path (default) is an operator's session: passes across the rig's field of view at
    2.3-5.1 m, stopping at eight azimuths (-44..44°, the cameras and their overlaps), the board
    at another height and turned 8-25° another way at every stop; ``random`` puts it anywhere
    2.5-6 m in front (azimuth ±55°, tilted and turned up to ±20°). A location out of a camera's
    view (or the depth camera's range) is seen only by the others.

Topics
    ``/velodyne_points`` (PointCloud2: x, y, z, intensity, ring), ``/cameraN/image_raw``
    (mono8) with ``/cameraN/camera_info``, ``/cameraN/checkerboard/image_raw`` (8 views of a
    9 × 6 checkerboard of 6 cm squares for intrinsics, before the board run), ``/depth/points``,
    ``/tf_static`` (the nominal mounts: what a CAD model says), ``/ground_truth/tf_static`` (the
    true mounts), ``/ground_truth/board`` (PoseStamped: the board in ``base_link``, with the
    location index in ``header.frame_id`` as ``base_link#<i>``; ``#-1`` while moving).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from replay.simulate.errors import SimulationError

__all__ = [
    "BOARD_HOLE_RADIUS_M",
    "BOARD_SIZE_M",
    "BOARD_SPACING_M",
    "CAMERAS",
    "Camera",
    "Mount",
    "RigWorld",
    "rig_world",
]

F64 = npt.NDArray[np.float64]

BOARD_SPACING_M = 0.24
BOARD_HOLE_RADIUS_M = 0.075
BOARD_SIZE_M = (1.5, 1.0)
CAMERAS = ("camera1", "camera2", "camera3", "camera4")
OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Optical frame (x right, y down, z forward) axes in a body frame (x forward, z up)."""


def rot_rpy(roll: float, pitch: float, yaw: float) -> F64:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    out: F64 = rz @ ry @ rx
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class Mount:
    """A sensor frame's pose in ``base_link`` (``p_base = R p_sensor + t``)."""

    frame_id: str
    rotation: F64
    translation_m: F64


@dataclass(frozen=True, slots=True, kw_only=True)
class Camera:
    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    cx: float = 319.5
    cy: float = 239.5
    dist: tuple[float, float, float, float, float] = (-0.12, 0.05, 0.0005, -0.0003, 0.0)

    @property
    def k(self) -> F64:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def project(self, points: F64) -> F64:
        """``(..., 3)`` optical-frame points → ``(..., 2)`` distorted pixels."""
        x = points[..., 0] / points[..., 2]
        y = points[..., 1] / points[..., 2]
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=-1)


@dataclass(frozen=True, slots=True, kw_only=True)
class RigWorld:
    """True and nominal mounts, the camera model and the board's locations (in base_link)."""

    truth: Mapping[str, Mount]
    nominal: Mapping[str, Mount]
    camera: Camera
    boards: tuple[tuple[F64, F64], ...]
    """Board poses ``(R, t)`` in base_link: x right, y up as seen from the front, z out of
    the face, origin at the centre of the four holes."""
    seed: int

    def board_centres(self, index: int) -> F64:
        """``(4, 3)`` hole centres (TL, TR, BL, BR) of location ``index`` in base_link."""
        r, t = self.boards[index]
        h = BOARD_SPACING_M / 2
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [-h, -h, 0.0], [h, -h, 0.0]])
        out: F64 = local @ r.T + t
        return out

    def in_sensor(self, sensor: str, points_in_base: F64) -> F64:
        m = self.truth[sensor]
        out: F64 = (points_in_base - m.translation_m) @ m.rotation
        return out

    def camera_sees(self, camera: str, index: int, *, margin_px: float = 20.0) -> bool:
        """All four holes (with their rims) inside the image, the board facing the camera."""
        c = self.in_sensor(camera, self.board_centres(index))
        if np.any(c[:, 2] < 0.5):
            return False
        r, t = self.boards[index]
        m = self.truth[camera]
        if float(r[:, 2] @ (m.translation_m - t)) <= 0:
            return False
        px = self.camera.project(c)
        rim = self.camera.fx * BOARD_HOLE_RADIUS_M / float(c[:, 2].min()) + margin_px
        w, h = self.camera.width, self.camera.height
        return bool(np.all((px[:, 0] > rim) & (px[:, 0] < w - rim) & (px[:, 1] > rim)
                           & (px[:, 1] < h - rim)))

    def depth_sees(self, index: int) -> bool:
        c = self.in_sensor("depth", self.board_centres(index))
        if np.any(c[:, 2] < 0.3) or np.any(np.linalg.norm(c, axis=1) > 10.0):
            return False
        ax, ay = np.arctan2(c[:, 0], c[:, 2]), np.arctan2(c[:, 1], c[:, 2])
        return bool(np.all(np.abs(ax) < math.radians(26)) and np.all(np.abs(ay) < math.radians(19)))

    def lidar_sees(self, index: int) -> bool:
        c = self.in_sensor("lidar", self.board_centres(index))
        el = np.degrees(np.arctan2(c[:, 2], np.linalg.norm(c[:, :2], axis=1)))
        return bool(np.all(np.abs(el) < 13.0) and np.all(np.linalg.norm(c, axis=1) < 30.0))


NAMES = {"lidar": "velodyne", "camera1": "camera1_optical", "camera2": "camera2_optical",
         "camera3": "camera3_optical", "camera4": "camera4_optical", "depth": "depth_optical"}


def _nominal_mounts() -> dict[str, Mount]:
    out = {"lidar": Mount(frame_id=NAMES["lidar"], rotation=np.eye(3),
                          translation_m=np.array([0.0, 0.0, 1.6]))}
    for cam, yaw, y in zip(CAMERAS, (40.0, 12.0, -12.0, -40.0), (0.45, 0.15, -0.15, -0.45),
                           strict=True):
        out[cam] = Mount(frame_id=NAMES[cam],
                         rotation=rot_rpy(0.0, math.radians(4.0), math.radians(yaw)) @ OPTICAL,
                         translation_m=np.array([0.2, y, 1.4]))
    out["depth"] = Mount(frame_id=NAMES["depth"],
                         rotation=rot_rpy(0.0, math.radians(6.0), 0.0) @ OPTICAL,
                         translation_m=np.array([0.25, 0.0, 1.2]))
    return out


PATHS = ("sweep", "random")
SWEEP_AZIMUTHS_DEG = (-44.0, -30.0, -16.0, -5.0, 5.0, 16.0, 30.0, 44.0)
SWEEP_DISTANCES_M = (3.0, 4.2, 2.6, 3.6, 4.8)


def _facing(centre: F64) -> F64:
    """Board axes (x right, y up, z out of the face) facing the rig's origin, upright."""
    to_rig = -centre[:2] / np.linalg.norm(centre[:2])
    face = math.atan2(to_rig[1], to_rig[0])
    z = np.array([math.cos(face), math.sin(face), 0.0])
    y = np.array([0.0, 0.0, 1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


def _random_boards(rng: np.random.Generator, locations: int) -> list[tuple[F64, F64]]:
    boards = []
    for i in range(locations):
        az = math.radians(rng.uniform(-55.0, 55.0)) if i % 3 else math.radians(
            rng.uniform(-15.0, 15.0))
        dist = rng.uniform(2.5, 6.0)
        centre = np.array([dist * math.cos(az), dist * math.sin(az), rng.uniform(1.0, 1.9)])
        tilt = rot_rpy(*np.radians([rng.uniform(-20, 20), rng.uniform(-20, 20),
                                    rng.uniform(-10, 10)]))
        boards.append((_facing(centre) @ tilt, centre))
    return boards


def _sweep_boards(rng: np.random.Generator, locations: int) -> list[tuple[F64, F64]]:
    """What an operator does: walk the board across the rig's field of view in passes (left to
    right, then back, each pass at another distance), stopping at eight azimuths that cover the
    cameras and their overlaps, holding it at another height and turned another way at every
    stop (pitched and yawed 8-25° either way, rolled up to 10°)."""
    boards = []
    k = len(SWEEP_AZIMUTHS_DEG)
    for i in range(locations):
        lap, stop = divmod(i, k)
        az_deg = SWEEP_AZIMUTHS_DEG[stop if lap % 2 == 0 else k - 1 - stop]
        az = math.radians(az_deg + rng.uniform(-3.0, 3.0))
        dist = SWEEP_DISTANCES_M[lap % len(SWEEP_DISTANCES_M)] + rng.uniform(-0.3, 0.3)
        reach = math.tan(math.radians(9.0)) * dist - 0.2  # the LiDAR's rings stay on it
        height = 1.45 + reach * math.sin(1.9 * i + 0.7 * lap)
        centre = np.array([dist * math.cos(az), dist * math.sin(az), height])
        pitch = math.copysign(rng.uniform(8.0, 25.0), math.sin(2.3 * i + 1.0))
        yaw = math.copysign(rng.uniform(8.0, 25.0), math.cos(1.7 * i))
        tilt = rot_rpy(*np.radians([pitch, yaw, rng.uniform(-10.0, 10.0)]))
        boards.append((_facing(centre) @ tilt, centre))
    return boards


def rig_world(*, seed: int = 0, locations: int = 12, path: str = "sweep") -> RigWorld:
    """The rig with its true mounts (nominal ones moved by a few cm and tenths of a degree)
    and ``locations`` board poses along ``path`` (``sweep``: an operator's passes across the
    field of view; ``random``: anywhere in front, 2.5-6 m), all drawn from ``seed``."""
    if not 1 <= locations <= 500:
        raise SimulationError(f"locations must be in 1..500, got {locations}")
    if seed < 0:
        raise SimulationError(f"seed must be non-negative, got {seed}")
    if path not in PATHS:
        raise SimulationError(f"board path must be one of {', '.join(PATHS)}, got {path!r}")
    rng = np.random.default_rng(seed)
    nominal = _nominal_mounts()
    truth = {}
    for name, m in nominal.items():
        err = rot_rpy(*np.radians(rng.normal(0.0, 0.8, 3)))
        truth[name] = Mount(frame_id=m.frame_id, rotation=m.rotation @ err,
                            translation_m=m.translation_m + rng.normal(0.0, 0.03, 3))
    boards = _sweep_boards(rng, locations) if path == "sweep" else _random_boards(rng, locations)
    return RigWorld(truth=truth, nominal=nominal, camera=Camera(), boards=tuple(boards), seed=seed)
