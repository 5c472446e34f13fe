"""The ``scan_nn`` module: a trained network fusing each LiDAR scan with the sonars (and camera).

The ``scan_nn`` module: a trained network fusing a LiDAR scan with the sonars (and camera) frame
by frame, with the sonar evidence grid as its state when the network takes it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.depth import beams_in_fov, rotation_matrix
from fusion.errors import FusionError, ModuleConfigError
from fusion.rule import (
    DEFAULT_SONAR_LEFT,
    DEFAULT_SONAR_RIGHT,
    SonarMount,
    as_scan,
    sonar_beams_for_scan,
    sonar_poses_for_scan,
)
from fusion.scan_nn.features import ScanReadings
from fusion.scan_nn.network import TrainedModel
from fusion.sonar_map import SonarEvidenceMap, SonarPose
from replay.errors import TransformError
from replay.module import ModuleFrame
from replay.products import Product, Scan

__all__ = ["ScanNNModule", "ScanNNParams"]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True, kw_only=True)
class ScanNNParams:
    """Parameters of :class:`ScanNNModule`."""

    model_path: str
    inputs: tuple[str, ...] | None = None
    """Expected network inputs (checked at load); ``None`` accepts the saved ones."""
    sonar_left: SonarMount = DEFAULT_SONAR_LEFT
    sonar_right: SonarMount = DEFAULT_SONAR_RIGHT
    fov_rad: tuple[float, float] | None = None
    """Evaluate the network only on these beams (``(lo, hi)`` in the scan frame, e.g. the fusion
    FoV); the LiDAR passes through elsewhere. ``None``: every beam."""
    odom_frame: str = "odom"
    """For a network that takes ``sonar_map``: the odometry frame its evidence grid lives in
    (the LiDAR's pose in it comes from the frame's TF at the scan's stamp)."""


class ScanNNModule:
    """Inputs ``lidar`` (Scan or LaserScan), ``sonar_left``/``sonar_right`` (filtered
    RangeReadings), ``camera`` (Scan on the LiDAR's beams); output ``fused`` (Scan).

    A network that takes ``sonar_map`` makes the module stateful: it keeps the sonar evidence
    grid of :mod:`fusion.sonar_map` across frames (:meth:`reset` clears it), fed as
    :func:`fusion.sonar_map.sonar_map_ranges` feeds it, with the LiDAR's pose in
    ``params.odom_frame`` from the frame's TF (``tf`` topics in the pipeline are required)."""

    name: ClassVar[str] = "scan_nn"
    inputs: ClassVar[tuple[str, ...]] = ("lidar", "sonar_left", "sonar_right", "camera")
    optional_inputs: ClassVar[tuple[str, ...]] = ("sonar_left", "sonar_right", "camera")
    outputs: ClassVar[tuple[str, ...]] = ("fused",)
    Params = ScanNNParams

    def __init__(self, params: ScanNNParams) -> None:
        self.params = params
        if not params.model_path:
            raise ModuleConfigError(self.name, "model_path", "a trained model file is required")
        self.model = TrainedModel.load(params.model_path, inputs=params.inputs)
        self._grid: SonarEvidenceMap | None = None
        self.reset()

    @classmethod
    def from_model(cls, model: TrainedModel, params: ScanNNParams | None = None) -> ScanNNModule:
        """A module around an in-memory model (no file)."""
        self = cls.__new__(cls)
        self.params = params if params is not None else ScanNNParams(model_path="")
        self.model = model
        self._grid = None
        self.reset()
        return self

    def reset(self) -> None:
        """Clear the sonar evidence grid (the only state; the sonar filters are upstream)."""
        self._grid = SonarEvidenceMap() if "sonar_map" in self.model.config.inputs else None

    def _sonar_map(
        self,
        scan: Scan,
        readings: list[Any],
        mounts: list[SonarMount],
        frame: ModuleFrame,
    ) -> F32:
        """Feed this frame's readings to the grid, cast it along the beams, then add the scan."""
        grid = self._grid
        if grid is None:
            raise FusionError(f"{self.name}: the sonar map was not initialised (call reset())")
        if frame.tf is None:
            raise FusionError(
                f"{self.name}: the network takes sonar_map, which needs the robot's pose in "
                f"{self.params.odom_frame!r}: give the pipeline its TF topics (tf.topics)"
            )
        try:
            pose = frame.tf.lookup_pose(self.params.odom_frame, scan.frame_id, scan.stamp_ns)
        except TransformError:
            pose = None
        if pose is None:
            xyyaw = (math.nan, math.nan, math.nan)
        else:
            axis = _rotation_x_axis(pose.rotation_xyzw)
            xyyaw = (float(pose.translation_m[0]), float(pose.translation_m[1]),
                     math.atan2(axis[1], axis[0]))  # fmt: skip
        poses = sonar_poses_for_scan(scan, readings, mounts, frame)
        for reading, mount, (xy, yaw) in zip(readings, mounts, poses, strict=True):
            if reading is None:
                continue
            fov = mount.fov_rad if mount.fov_rad is not None else reading.field_of_view_rad
            grid.update_sonar(
                float(reading.range_m), pose_xyyaw=xyyaw,
                sonar=SonarPose(xy_m=xy, yaw_rad=yaw, fov_rad=float(fov)),
            )  # fmt: skip
        out = grid.cast(angles_rad=scan.angles_rad, pose_xyyaw=xyyaw)
        r = scan.ranges_m
        ok = np.isfinite(r) & (r >= scan.range_min_m) & (r <= scan.range_max_m)
        grid.update_lidar(np.where(ok, r, np.nan), angles_rad=scan.angles_rad, pose_xyyaw=xyyaw)
        return out

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        lidar = frame.get("lidar")
        if lidar is None:
            return {}
        scan = as_scan(lidar, frame.stamp_ns)
        sonar_beams = None
        readings = [frame.get("sonar_left"), frame.get("sonar_right")]
        mounts = [self.params.sonar_left, self.params.sonar_right]
        if "sonar" in self.model.config.inputs:
            sonar_beams = np.stack(sonar_beams_for_scan(scan, readings, mounts, frame))
        camera = None
        if "camera" in self.model.config.inputs and frame.get("camera") is not None:
            camera = as_scan(frame.get("camera")).ranges_m
            if camera.shape != scan.ranges_m.shape:
                n_cam, n_lidar = camera.shape[0], scan.ranges_m.shape[0]
                raise FusionError(f"{self.name}: camera has {n_cam} beams, LiDAR {n_lidar}")
        sonar_map = (
            self._sonar_map(scan, readings, mounts, frame)
            if "sonar_map" in self.model.config.inputs
            else None
        )
        fused = self.model.fuse(
            ScanReadings.of(
                lidar_m=scan.ranges_m, sonar_beams_m=sonar_beams, camera_m=camera,
                angles_rad=scan.angles_rad, sonar_map_m=sonar_map,
                sonar_xy_m=[xy for xy, _yaw in sonar_poses_for_scan(scan, readings, mounts, frame)],
            ),
            fov_mask=beams_in_fov(scan.angles_rad, self.params.fov_rad),
        )  # fmt: skip
        return {"fused": dataclasses.replace(scan, ranges_m=fused)}


def _rotation_x_axis(rotation_xyzw: tuple[float, float, float, float]) -> tuple[float, float]:
    """The x and y components of the rotated x axis (for the yaw of a pose)."""
    r = rotation_matrix(rotation_xyzw)
    return float(r[0, 0]), float(r[1, 0])
