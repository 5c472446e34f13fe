"""``ekf_localization`` and ``ukf_localization``: the localization node as pipeline modules.

Bind each input the parameter file configures (``odom0``, ``imu0``, ``pose0``, ``twist0``, ...)
to an ``every = true`` stream, so the module sees every message; the node's timer ticks at the
file's ``frequency`` on the messages' log times, and each frame outputs the newest estimate as a
``Pose`` (world → base_link) and the state and its variances as ``Scalars``. The stream bound
decides the topic; the file's topic names are not used here. ``params_path`` is relative to the
experiment file in ``compare`` (as every ``*_path`` parameter) and to the working folder in
``run``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from fusion.errors import ModuleConfigError
from fusion.localization.filters import STATE_NAMES
from fusion.localization.geometry import rot_from_quat
from fusion.localization.measurements import RigidTransform
from fusion.localization.node import FilteredState, LocalizationNode
from fusion.localization.params import LocalizationParamsError, read_params_file
from replay.errors import TransformError
from replay.module import ModuleFrame, TransformLookup
from replay.products import Pose, Product, Scalars

__all__ = ["EkfLocalizationModule", "LocalizationModuleParams", "UkfLocalizationModule"]

_INPUTS = tuple(f"{kind}{i}" for kind in ("odom", "imu", "pose", "twist") for i in range(4))


@dataclass(frozen=True, slots=True, kw_only=True)
class LocalizationModuleParams:
    """``params_path``: a robot_localization parameter file (any layout ``localize`` reads);
    ``node``: which node of it, when it holds several filter nodes."""

    params_path: str = ""
    node: str = ""


class _FrameLookup:
    def __init__(self) -> None:
        self.tf: TransformLookup | None = None

    def __call__(self, target: str, source: str, stamp_ns: int) -> RigidTransform | None:
        if self.tf is None:
            return None
        try:
            pose = self.tf.lookup_pose(target, source, stamp_ns)
        except TransformError:
            return None
        return rot_from_quat(*pose.rotation_xyzw), np.array(pose.translation_m, dtype=np.float64)


class _LocalizationModule:
    name: ClassVar[str] = ""
    filter_type: ClassVar[str] = "ekf"
    inputs: ClassVar[tuple[str, ...]] = _INPUTS
    optional_inputs: ClassVar[tuple[str, ...]] = _INPUTS
    outputs: ClassVar[tuple[str, ...]] = ("pose", "state")
    Params = LocalizationModuleParams

    def __init__(self, params: LocalizationModuleParams | None = None) -> None:
        self.params = params or LocalizationModuleParams()
        if not self.params.params_path:
            raise ModuleConfigError(self.name, "params_path",
                                    "give a robot_localization parameter file")
        try:
            read = read_params_file(Path(self.params.params_path),
                                    node=self.params.node or None)
        except LocalizationParamsError as err:
            raise ModuleConfigError(self.name, "params_path", str(err)) from err
        self.config = dataclasses.replace(read.config, filter_type=self.filter_type)
        self.sensors = {s.name: s for s in self.config.sensors}
        self._lookup = _FrameLookup()
        self._period_ns = round(1e9 / self.config.frequency_hz)
        self.reset()

    def reset(self) -> None:
        self.node = LocalizationNode(self.config, self._lookup)
        self._next_tick: int | None = None
        self._latest: FilteredState | None = None

    def _advance(self, now_ns: int) -> None:
        if self._next_tick is None:
            self._next_tick = now_ns + self._period_ns
        while now_ns > self._next_tick:
            out = self.node.tick(self._next_tick)
            if out is not None:
                self._latest = out
            self._next_tick += self._period_ns

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        self._lookup.tf = frame.tf
        batch: list[tuple[int, str, Any]] = []
        for name, given in frame.inputs.items():
            sensor = self.sensors.get(name)
            if sensor is None:
                raise ModuleConfigError(
                    self.name, f"inputs.{name}",
                    f"{self.params.params_path} configures no {name} "
                    f"(it has {', '.join(self.sensors) or 'none'})",
                )
            messages = given if isinstance(given, tuple | list) else (given,)
            for message in messages:
                if message is not None:
                    batch.append((int(message.log_time_ns), name, message))
        batch.sort(key=lambda item: item[0])
        for log_ns, name, message in batch:
            self._advance(log_ns)
            self.node.receive(self.sensors[name], message.data)
        self._advance(frame.stamp_ns)
        out = self.node.tick(frame.stamp_ns)
        if out is not None:
            self._latest = out
        latest = self._latest
        if latest is None:
            return {}
        values = {n: float(v) for n, v in zip(STATE_NAMES, latest.state, strict=True)}
        for i, n in enumerate(STATE_NAMES[:6]):
            values[f"var_{n}"] = float(latest.covariance[i, i])
        values["position_sigma_m"] = math.sqrt(max(float(np.trace(latest.covariance[0:3, 0:3])),
                                                   0.0))
        return {
            "pose": Pose(stamp_ns=latest.stamp_ns, frame_id=latest.frame_id,
                         child_frame_id=latest.child_frame_id,
                         translation_m=latest.position_m, rotation_xyzw=latest.rotation_xyzw),
            "state": Scalars(stamp_ns=latest.stamp_ns, values=values),
        }


class EkfLocalizationModule(_LocalizationModule):
    """robot_localization's EKF (``ekf_localization_node``) over the bound inputs."""

    name: ClassVar[str] = "ekf_localization"
    filter_type: ClassVar[str] = "ekf"


class UkfLocalizationModule(_LocalizationModule):
    """robot_localization's UKF (``ukf_localization_node``) over the bound inputs."""

    name: ClassVar[str] = "ukf_localization"
    filter_type: ClassVar[str] = "ukf"
