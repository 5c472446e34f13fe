"""The indoor study's four strategies over whole recordings, and what truth beams hit.

The four strategies of the indoor study over whole recordings (the batch path the networks are
trained and checked on), and what each truth beam hits in the simulated room.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError
from fusion.indoor.frames import STRATEGIES, IndoorFrames
from fusion.rule import RuleParams, fuse_rule
from fusion.scan_nn import NNConfig, ScanReadings, TrainedModel
from replay.simulate.indoor_world import IndoorWorld

__all__ = [
    "beam_materials",
    "fuse_all",
    "materials_on_beams",
    "network_mask",
    "predict_frames",
    "rule_scans",
    "scan_readings",
    "sonar_xy",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I8 = npt.NDArray[np.int8]
Bool = npt.NDArray[np.bool_]


def materials_on_beams(
    world: IndoorWorld, pose_xyyaw: Sequence[float], angles_rad: F64, truth_m: F32
) -> I8:
    """``(B,)`` what each beam of a truth scan hits in the simulated ``world``: the index into
    :data:`replay.simulate.indoor_world.MATERIALS` (``wall, glass, low, mesh``), ``-1`` where
    the cast from ``pose_xyyaw`` (the scan frame in ``map``) disagrees with the recorded truth by
    more than 2 cm (or the pose is unknown)."""
    out = np.full(np.shape(angles_rad), -1, dtype=np.int8)
    x, y, yaw = (float(v) for v in pose_xyyaw)
    if not math.isfinite(x):
        return out
    dist, seg = world.cast_hits((x, y), angles_rad + yaw, sensor="truth")
    ok = (seg >= 0) & (np.abs(dist - truth_m) <= 0.02)
    out[ok] = world.materials[seg[ok]].astype(np.int8)
    return out


def beam_materials(frames: IndoorFrames, layout: str, *, seed: int = 0) -> I8:
    """``(S, B)`` :func:`materials_on_beams` of every scan from its true pose in the simulated
    ``layout``. ``seed``: the simulation seed, which draws the room of the ``random`` layout."""
    world = IndoorWorld.for_layout(layout, seed=seed)
    angles = frames.angles_rad
    return np.stack([
        materials_on_beams(world, frames.pose_truth_xyyaw[i], angles, frames.truth_m[i])
        for i in range(frames.n_scans)
    ]).reshape(frames.truth_m.shape)  # fmt: skip


def rule_scans(frames: IndoorFrames, params: RuleParams | None = None) -> F32:
    """``(S, B)`` the rule-based fusion of every scan (both sonars and the camera)."""
    lidar = frames.lidar_for_fusion()
    return np.stack(
        [
            fuse_rule(
                lidar[i],
                sonars_m=[frames.sonar_beams_m[i, 0], frames.sonar_beams_m[i, 1]],
                camera_m=frames.camera_m[i],
                params=params,
            )
            for i in range(frames.n_scans)
        ]
    ).astype(np.float32)


def fuse_all(
    frames: IndoorFrames,
    models: Mapping[str, TrainedModel],
    *,
    strategies: Sequence[str] = STRATEGIES,
) -> dict[str, F32]:
    """``(S, B)`` fused ranges of each strategy (``models`` keyed ``lidar_sonar`` …)."""
    out: dict[str, F32] = {}
    for name in strategies:
        if name == "lidar":
            out[name] = frames.lidar_for_fusion()
        elif name == "rule":
            out[name] = rule_scans(frames)
        else:
            model = models.get(name)
            if model is None:
                raise FusionError(f"strategy {name!r} needs a model (have {sorted(models)})")
            out[name] = predict_frames(model, frames)
    return out


def network_mask(frames: IndoorFrames, config: NNConfig) -> Bool:
    """Where a network is evaluated (and trained): the camera's view when it takes the camera,
    else the sonar cones; the LiDAR passes through elsewhere."""
    return frames.camera_fov_mask if "camera" in config.inputs else frames.fov_mask


def scan_readings(frames: IndoorFrames) -> ScanReadings:
    """Every scan's raw readings as the networks take them."""
    return ScanReadings.of(
        lidar_m=frames.lidar_m, sonar_beams_m=frames.sonar_beams_m, camera_m=frames.camera_m,
        angles_rad=frames.angles_rad, sonar_xy_m=sonar_xy(frames), sonar_map_m=frames.sonar_map_m,
    )  # fmt: skip


def predict_frames(model: TrainedModel, frames: IndoorFrames) -> F32:
    """``(S, B)`` the network's fused scans (evaluated on :func:`network_mask`, LiDAR
    elsewhere)."""
    return model.fuse(scan_readings(frames), fov_mask=network_mask(frames, model.config))


def sonar_xy(frames: IndoorFrames) -> F64:
    """``(K, 2)`` the sonars' positions in ``base_scan`` (from ``/tf_static``)."""
    return np.array([m.xy_m for m in frames.sonar_mounts], dtype=np.float64).reshape(-1, 2)
