"""Rendering for the rig simulator: camera images of the board (and of a checkerboard), ray-cast
VLP-16 scans and depth-camera clouds, and the run written as an MCAP
(:func:`simulate_rig`). See :mod:`replay.simulate.rig` for the rig, the board and the topics."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from replay.errors import RecordingError
from replay.simulate.errors import SimulationError
from replay.simulate.rig import (
    BOARD_HOLE_RADIUS_M,
    BOARD_SIZE_M,
    BOARD_SPACING_M,
    CAMERAS,
    Camera,
    RigWorld,
    rig_world,
    rot_rpy,
)

__all__ = ["RigSummary", "render_image", "simulate_rig"]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
START_NS = 1_700_000_000_000_000_000
LIDAR_HZ, CAMERA_HZ, DEPTH_HZ = 5.0, 2.0, 5.0
ELEVATIONS_DEG = np.arange(-15.0, 16.0, 2.0)
AZIMUTH_STEP_DEG = 0.4
LIDAR_SIGMA_M = 0.008
DEPTH_SHAPE = (120, 160)
DEPTH_FOV_DEG = (45.0, 58.0)


@cache
def _pixel_rays(camera: Camera, ss: int) -> F64:
    """``(H·ss, W·ss, 3)`` optical-frame rays of the sub-pixels (distortion inverted)."""
    h, w = camera.height * ss, camera.width * ss
    u = (np.arange(w) + 0.5) / ss - 0.5
    v = (np.arange(h) + 0.5) / ss - 0.5
    uu, vv = np.meshgrid(u, v)
    xd = (uu - camera.cx) / camera.fx
    yd = (vv - camera.cy) / camera.fy
    x, y = xd.copy(), yd.copy()
    k1, k2, p1, p2, k3 = camera.dist
    for _ in range(8):
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / rad, (yd - dy) / rad
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _hit_plane(origin: F64, dirs: F64, r: F64, t: F64) -> tuple[F64, F64, F64]:
    """Ray parameter, in-plane (u, v) of each ray against the plane of pose ``(r, t)``."""
    n = r[:, 2]
    denom = dirs @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((t - origin) @ n) / denom
    q = origin + dirs * s[..., None] - t
    return s, q @ r[:, 0], q @ r[:, 1]


def _board_mask(u: F64, v: F64) -> npt.NDArray[np.bool_]:
    """On the plate and not in a hole."""
    half_w, half_h = BOARD_SIZE_M[0] / 2, BOARD_SIZE_M[1] / 2
    inside = (np.abs(u) <= half_w) & (np.abs(v) <= half_h)
    h = BOARD_SPACING_M / 2
    for cu, cv in ((-h, h), (h, h), (-h, -h), (h, -h)):
        inside &= (u - cu) ** 2 + (v - cv) ** 2 > BOARD_HOLE_RADIUS_M**2
    return inside


def _board_distance(u: F64, v: F64) -> F64:
    """Signed distance (m) to the board's outline: positive on the plate, negative in a hole
    or off the plate."""
    half_w, half_h = BOARD_SIZE_M[0] / 2, BOARD_SIZE_M[1] / 2
    d = np.minimum(half_w - np.abs(u), half_h - np.abs(v))
    h = BOARD_SPACING_M / 2
    for cu, cv in ((-h, h), (h, h), (-h, -h), (h, -h)):
        d = np.minimum(d, np.hypot(u - cu, v - cv) - BOARD_HOLE_RADIUS_M)
    return d


_BACKGROUNDS: dict[tuple[int, str], F64] = {}


def _background(world: RigWorld, camera: str) -> F64:
    """The static scene (ground with a texture, a flat far field) seen by ``camera``."""
    key = (id(world), camera)
    if key not in _BACKGROUNDS:
        m = world.truth[camera]
        rays = _pixel_rays(world.camera, 1) @ m.rotation.T
        down = rays[..., 2] < -1e-9
        ground_s = -m.translation_m[2] / np.where(down, rays[..., 2], -1.0)
        gx = m.translation_m[0] + rays[..., 0] * ground_s
        gy = m.translation_m[1] + rays[..., 1] * ground_s
        _BACKGROUNDS[key] = np.where(down, 70.0 + 10.0 * np.sin(gx * 1.3) * np.cos(gy * 0.9),
                                     95.0)
    return _BACKGROUNDS[key]


def render_image(world: RigWorld, camera: str, board: tuple[F64, F64], rng: np.random.Generator,
                 *, noise: float = 2.0) -> U8:
    """A grey image of the board at pose ``board`` (base_link) seen by ``camera``; edges
    anti-aliased by each pixel's coverage of the plate (computed in the plate's bounding box)."""
    m = world.truth[camera]
    img = _background(world, camera).copy()
    r_b, t_b = board
    hw, hh = BOARD_SIZE_M[0] / 2, BOARD_SIZE_M[1] / 2
    corners = np.array([[sx * hw, sy * hh, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    cam_pts = (corners @ r_b.T + t_b - m.translation_m) @ m.rotation
    h, w = world.camera.height, world.camera.width
    if np.all(cam_pts[:, 2] > 0.05):
        px = world.camera.project(cam_pts)
        x0, y0 = np.floor(px.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 3
    else:
        x0, y0, x1, y1 = 0, 0, w, h
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 > x0 and y1 > y0:
        rays = _pixel_rays(world.camera, 1)[y0:y1, x0:x1] @ m.rotation.T
        s, u, v = _hit_plane(m.translation_m, rays, r_b, t_b)
        normal = r_b[:, 2]
        cos = np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1)
        pixel_m = np.abs(s) / world.camera.fx / np.maximum(cos, 0.2)
        with np.errstate(invalid="ignore"):
            cover = np.clip(0.5 + _board_distance(u, v) / pixel_m, 0.0, 1.0)
        cover = np.where(s > 0, np.nan_to_num(cover), 0.0)
        shade = abs(float(normal @ m.rotation[:, 2]))
        part = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = cover * (150.0 + 70.0 * shade) + (1.0 - cover) * part
    img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_checkerboard(camera: Camera, rng: np.random.Generator, *, square_m: float = 0.06,
                        cols: int = 10, rows: int = 7, ss: int = 2) -> U8:
    """A checkerboard (``cols × rows`` squares, so ``(cols-1) × (rows-1)`` inner corners) at a
    random pose 0.8-1.4 m in front of the camera."""
    tilt = rot_rpy(*np.radians(rng.uniform([-30, -30, -15], [30, 30, 15])))
    r = tilt @ np.diag([1.0, -1.0, -1.0])  # board x right, y up, z towards the camera
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(0.8, 1.4)])
    s, u, v = _hit_plane(np.zeros(3), _pixel_rays(camera, ss), r, t)
    u0, v0 = u + cols * square_m / 2, v + rows * square_m / 2
    on = (s > 0) & (u0 >= 0) & (u0 < cols * square_m) & (v0 >= 0) & (v0 < rows * square_m)
    black = (np.floor(u0 / square_m) + np.floor(v0 / square_m)) % 2 == 0
    img = np.where(on, np.where(black, 30.0, 215.0), 120.0)
    img = img.reshape(camera.height, ss, camera.width, ss).mean(axis=(1, 3))
    img = img + rng.normal(0.0, 1.5, img.shape)
    out: U8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return out


def _cast(origin: F64, dirs: F64, board: tuple[F64, F64]) -> tuple[F64, npt.NDArray[np.int8]]:
    """Range along each unit ray to the board (kind 1) or the ground (kind 2); inf: none."""
    s, u, v = _hit_plane(origin, dirs, *board)
    on = (s > 0) & _board_mask(u, v)
    g = np.where(dirs[..., 2] < -1e-9, -origin[2] / np.minimum(dirs[..., 2], -1e-9), np.inf)
    rng_m = np.where(on & (s < g), s, g)
    kind = np.where(on & (s < g), 1, np.where(np.isfinite(g), 2, 0)).astype(np.int8)
    return rng_m, kind


def _lidar_rays(phase_deg: float = 0.0) -> tuple[F64, npt.NDArray[np.uint16]]:
    el = np.radians(ELEVATIONS_DEG)
    az = np.radians(np.arange(0.0, 360.0, AZIMUTH_STEP_DEG) + phase_deg)
    ee, aa = np.meshgrid(el, az, indexing="ij")
    dirs = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], -1)
    ring = np.repeat(np.arange(el.size, dtype=np.uint16), az.size)
    return dirs.reshape(-1, 3), ring


def lidar_scan(world: RigWorld, board: tuple[F64, F64], rng: np.random.Generator) \
        -> tuple[F64, F64, npt.NDArray[np.uint16]]:
    """Points in the LiDAR frame, intensity and ring of one revolution (no return: dropped).

    Each revolution starts at its own azimuth phase: the sensor's firing clock is not locked to
    its rotation (a VLP-16 fires every 55.296 µs, a non-integer number of times per turn)."""
    m = world.truth["lidar"]
    dirs, ring = _lidar_rays(float(rng.uniform(0.0, AZIMUTH_STEP_DEG)))
    rng_m, kind = _cast(m.translation_m, dirs @ m.rotation.T, board)
    ok = (kind > 0) & (rng_m < 100.0) & (rng_m > 0.5)
    r = rng_m[ok] + rng.normal(0.0, LIDAR_SIGMA_M, int(ok.sum()))
    pts = dirs[ok] * r[:, None]
    return pts, np.where(kind[ok] == 1, 100.0, 20.0), ring[ok]


def depth_cloud(world: RigWorld, board: tuple[F64, F64], rng: np.random.Generator) -> F64:
    """``(H, W, 3)`` organised cloud in the depth optical frame; nan where no valid return."""
    m = world.truth["depth"]
    h, w = DEPTH_SHAPE
    fy = (h / 2) / math.tan(math.radians(DEPTH_FOV_DEG[0] / 2))
    fx = (w / 2) / math.tan(math.radians(DEPTH_FOV_DEG[1] / 2))
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64) + 0.5 - w / 2,
                         np.arange(h, dtype=np.float64) + 0.5 - h / 2)
    rays: F64 = np.stack([uu / fx, vv / fy, np.ones_like(uu)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rng_m, kind = _cast(m.translation_m, rays @ m.rotation.T, board)
    z = rng_m * rays[..., 2]
    ok = (kind == 1) & (z > 0.3) & (z < 10.0)
    noise = rng.normal(0.0, 1.0, rng_m.shape) * 0.001 * np.where(ok, z * z, 0.0)
    range_m: F64 = np.where(ok, rng_m + noise, np.nan)
    return rays * range_m[..., None]


@dataclass(frozen=True, slots=True, kw_only=True)
class RigSummary:
    path: Path
    seed: int
    locations: int
    seen: dict[str, list[int]]
    """Per sensor, the locations it sees."""
    message_counts: dict[str, int] = field(default_factory=dict)
    size_bytes: int = 0


def _board_at(world: RigWorld, t_s: float, still_s: float, move_s: float) \
        -> tuple[tuple[F64, F64], int]:
    """Board pose at run time ``t_s`` and the location index (-1 while moving)."""
    period = still_s + move_s
    i = min(int(t_s // period), len(world.boards) - 1)
    phase = t_s - i * period
    if phase <= still_s or i + 1 >= len(world.boards):
        return world.boards[i], i
    a = (phase - still_s) / move_s
    (r0, t0), (r1, t1) = world.boards[i], world.boards[i + 1]
    rel = r0.T @ r1
    angle = math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1) / 2)))
    if angle < 1e-9:
        r = r0
    else:
        axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
        axis /= np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        th = a * angle
        r = r0 @ (np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k))
    return (r, (1 - a) * t0 + a * t1), -1


def _events(duration_s: float) -> Iterator[tuple[float, str]]:
    ticks = []
    for offset_s, name, hz in ((0.0, "lidar", LIDAR_HZ), (0.013, "camera", CAMERA_HZ),
                               (0.027, "depth", DEPTH_HZ)):
        ticks += [(k / hz + offset_s, name) for k in range(int(duration_s * hz) + 1)
                  if k / hz + offset_s <= duration_s]
    return iter(sorted(ticks))


def simulate_rig(*, out: str | os.PathLike[str], seed: int = 0, locations: int = 12,
                 still_s: float = 1.5, move_s: float = 1.0, overwrite: bool = False,
                 checkerboard_views: int = 8, board_path: str = "sweep") -> RigSummary:
    """Simulate the board run and write it to ``out`` (ROS2 MCAP)."""
    from replay.simulate.rig_messages import RigMessages
    from replay.sources.writer import McapWriter

    if not (0.2 <= still_s <= 60 and 0.2 <= move_s <= 60):
        raise SimulationError(f"still_s and move_s must be in [0.2, 60] s, got {still_s}, "
                              f"{move_s}")
    world = rig_world(seed=seed, locations=locations, path=board_path)
    try:
        writer = McapWriter(out, profile="ros2", overwrite=overwrite)
    except RecordingError as err:
        raise SimulationError(str(err)) from err
    rng = np.random.default_rng(seed + 1)
    msgs = RigMessages(writer.typestore)
    counts: dict[str, int] = {}

    def put(topic: str, t_ns: int, msg: Any) -> None:
        writer.write(topic, t_ns, msg)
        counts[topic] = counts.get(topic, 0) + 1

    with writer:
        for topic, msgtype, latched in msgs.topics():
            writer.add_topic(topic, msgtype, latched=latched)
        put("/tf_static", START_NS, msgs.tf(START_NS, world.nominal))
        put("/ground_truth/tf_static", START_NS, msgs.tf(START_NS, world.truth))
        for k in range(checkerboard_views):
            t_ns = START_NS + k * 100_000_000
            for cam in CAMERAS:
                img = render_checkerboard(world.camera, rng)
                put(f"/{cam}/checkerboard/image_raw", t_ns,
                    msgs.image(t_ns, world.nominal[cam].frame_id, img))
        run0 = START_NS + 1_000_000_000
        duration = locations * (still_s + move_s) - move_s
        from replay.progress import long_step

        events = list(_events(duration))
        bar = long_step("simulate rig", total=len(events), unit="tick")
        for t_s, kind in events:
            bar.update(1)
            t_ns = run0 + round(t_s * 1e9)
            board, index = _board_at(world, t_s, still_s, move_s)
            if kind == "lidar":
                pts, inten, ring = lidar_scan(world, board, rng)
                put("/velodyne_points", t_ns, msgs.lidar(t_ns, pts, inten, ring))
                put("/ground_truth/board", t_ns, msgs.board(t_ns, board, index))
            elif kind == "depth":
                put("/depth/points", t_ns, msgs.organised(t_ns, depth_cloud(world, board, rng)))
            else:
                for cam in CAMERAS:
                    frame = world.nominal[cam].frame_id
                    put(f"/{cam}/image_raw", t_ns,
                        msgs.image(t_ns, frame, render_image(world, cam, board, rng)))
                    put(f"/{cam}/camera_info", t_ns, msgs.camera_info(t_ns, frame, world.camera))
        bar.close()
    seen = {"lidar": [i for i in range(locations) if world.lidar_sees(i)],
            "depth": [i for i in range(locations) if world.depth_sees(i)]}
    for cam in CAMERAS:
        seen[cam] = [i for i in range(locations) if world.camera_sees(cam, i)]
    path = Path(out)
    return RigSummary(path=path, seed=seed, locations=locations, seen=seen,
                      message_counts=counts, size_bytes=path.stat().st_size)
