"""Localization fusion with robot_localization's semantics: the 15-state EKF and UKF over
odometry, IMU, pose and twist inputs, configured by robot_localization's own parameter files.

``params`` reads the files, ``measurements`` prepares messages (frames, masks, gravity),
``filters`` holds the EKF and UKF, ``node`` replays the node's queue and timer, ``run`` drives a
recording through it, ``modules`` makes pipeline modules of it, ``cli`` is ``localize``.
"""

from __future__ import annotations

from fusion.localization.filters import STATE_NAMES, Ekf, Measurement, Ukf
from fusion.localization.node import FilteredState, LocalizationNode
from fusion.localization.params import (
    LocalizationConfig,
    LocalizationParamsError,
    SensorConfig,
    read_params_file,
)

__all__ = [
    "STATE_NAMES",
    "Ekf",
    "FilteredState",
    "LocalizationConfig",
    "LocalizationNode",
    "LocalizationParamsError",
    "Measurement",
    "SensorConfig",
    "Ukf",
    "read_params_file",
]
