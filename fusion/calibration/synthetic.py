"""Board detections of the simulated rig (:mod:`replay.simulate.rig`) without rendering: the
true centres seen by each sensor plus Gaussian noise, for solver tests and benchmarks.

Cameras report the true centres projected with distortion plus pixel noise, and the 3D centres
of a PnP on those noisy pixels (as the image detector would); LiDAR and depth camera report the
true centres plus noise per axis.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import DetectionSet, Intrinsics, SensorDetections
from fusion.calibration.image import board_pose_pnp
from replay.simulate.rig import CAMERAS, RigWorld

__all__ = ["DEFAULT_NOISE", "SimulatedRig", "simulated_detections"]

F64 = npt.NDArray[np.float64]
DEFAULT_NOISE: Mapping[str, float] = {"lidar": 0.001, "lidar_range": 0.0005, "depth": 0.002,
                                      "depth_range": 0.0001, "pixels": 0.035}
"""Standard deviations of one location's centres, as the detectors deliver them on the rig
simulator's sensors after averaging a still period (``calibrate detect`` on 3 seeds × 30
locations): LiDAR across its rays (m; its sparse rings make the centres uncertain sideways and
vertically; measured 0.6-1.5 mm per axis) and along them (``lidar_range``; 0.3-0.6 mm), depth
camera across (m; 1.3-2.6 mm) and along its rays (``depth_range`` × z², m; 1.2-1.6 mm), camera
image centres (px; 0.02-0.03 px per axis with the hole outlines fitted)."""

def _ray_noise(points: F64, across: float, along: float | F64,
               rng: np.random.Generator) -> F64:
    """Noise ``across`` perpendicular to each point's ray and ``along`` it."""
    d = points / np.linalg.norm(points, axis=-1, keepdims=True)
    iso = rng.normal(0.0, across, points.shape)
    iso -= np.sum(iso * d, axis=-1, keepdims=True) * d
    out: F64 = iso + d * rng.normal(0.0, 1.0, (*points.shape[:-1], 1)) * along
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class SimulatedRig:
    detections: DetectionSet
    truth: Mapping[str, tuple[F64, F64]]
    """True pose ``(R, t)`` of every sensor in base_link, by sensor name."""
    noise: Mapping[str, float] = field(default_factory=dict)


def simulated_detections(world: RigWorld, *, noise: Mapping[str, float] | None = None,
                         seed: int = 0) -> SimulatedRig:
    """Noisy detections of every location by every sensor that sees it (names ``lidar1``,
    ``camera1`` … ``camera4``, ``depth1``)."""
    sig = {**DEFAULT_NOISE, **(noise or {})}
    rng = np.random.default_rng(seed)
    n = len(world.boards)
    cam = world.camera
    intr = Intrinsics(width=cam.width, height=cam.height, k=cam.k, dist=np.array(cam.dist))
    sensors = []
    truth = {}
    for key, name, kind in (("lidar", "lidar1", "lidar"), ("depth", "depth1", "depth")):
        pts = np.full((n, 4, 3), np.nan)
        sees = world.lidar_sees if key == "lidar" else world.depth_sees
        for i in range(n):
            if sees(i):
                c = world.in_sensor(key, world.board_centres(i))
                along = sig[f"{kind}_range"] * (c[:, 2:3] ** 2 if kind == "depth" else 1.0)
                pts[i] = c + _ray_noise(c, sig[kind], along, rng)
        sensors.append(SensorDetections(name=name, kind=kind, points=pts,  # type: ignore[arg-type]
                                        source="simulated", frame_id=world.truth[key].frame_id))
        truth[name] = (world.truth[key].rotation, world.truth[key].translation_m)
    for c_name in CAMERAS:
        pts = np.full((n, 4, 3), np.nan)
        px = np.full((n, 4, 2), np.nan)
        for i in range(n):
            if world.camera_sees(c_name, i):
                uv = cam.project(world.in_sensor(c_name, world.board_centres(i)))
                uv = uv + rng.normal(0.0, sig["pixels"], uv.shape)
                px[i] = uv
                pts[i] = board_pose_pnp(uv, intr).centres_in_camera
        sensors.append(SensorDetections(name=c_name, kind="camera", points=pts, pixels=px,
                                        intrinsics=intr, source="simulated",
                                        frame_id=world.truth[c_name].frame_id))
        truth[c_name] = (world.truth[c_name].rotation, world.truth[c_name].translation_m)
    order = ["lidar1", *CAMERAS, "depth1"]
    by_name = {s.name: s for s in sensors}
    dets = DetectionSet(sensors=tuple(by_name[o] for o in order))
    return SimulatedRig(detections=dets, truth=truth, noise=sig)
