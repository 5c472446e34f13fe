"""Rotations as robot_localization and tf2 write them: fixed-axis roll-pitch-yaw (Z·Y·X)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = [
    "F64",
    "canonical_rpy",
    "clamp_rotation",
    "rot_from_quat",
    "rot_from_rpy",
    "rot_z",
    "rpy_from_quat",
    "rpy_from_rot",
]

F64 = npt.NDArray[np.float64]

_PI = math.pi
_TAU = 2.0 * math.pi


def clamp_rotation(angle: float) -> float:
    """``angle`` wrapped into [-π, π] (the filter keeps roll, pitch and yaw there)."""
    while angle > _PI:
        angle -= _TAU
    while angle < -_PI:
        angle += _TAU
    return angle


def rot_from_rpy(roll: float, pitch: float, yaw: float) -> F64:
    """``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` (tf2's ``setRPY``)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    sy, cy = math.sin(yaw), math.cos(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ],
        dtype=np.float64,
    )


def rot_z(yaw: float) -> F64:
    return rot_from_rpy(0.0, 0.0, yaw)


def rot_from_quat(x: float, y: float, z: float, w: float) -> F64:
    """The rotation of a quaternion (normalised first; the zero quaternion is the identity)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0 or not math.isfinite(n):
        return np.eye(3, dtype=np.float64)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def rpy_from_rot(r: F64) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a rotation matrix (tf2's ``getRPY``, first solution)."""
    r20 = float(r[2, 0])
    if abs(r20) >= 1.0:
        yaw = 0.0
        if r20 < 0.0:
            pitch = _PI / 2.0
            roll = math.atan2(float(r[0, 1]), float(r[0, 2]))
        else:
            pitch = -_PI / 2.0
            roll = math.atan2(-float(r[0, 1]), -float(r[0, 2]))
        return roll, pitch, yaw
    pitch = -math.asin(r20)
    cp = math.cos(pitch)
    roll = math.atan2(float(r[2, 1]) / cp, float(r[2, 2]) / cp)
    yaw = math.atan2(float(r[1, 0]) / cp, float(r[0, 0]) / cp)
    return roll, pitch, yaw


def rpy_from_quat(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """:func:`rpy_from_rot` of :func:`rot_from_quat`, in scalars (the hot path of IMU data)."""
    n = x * x + y * y + z * z + w * w
    if n == 0.0 or not math.isfinite(n):
        return 0.0, 0.0, 0.0
    s = 2.0 / n
    r20 = s * (x * z - y * w)
    if abs(r20) >= 1.0:
        return rpy_from_rot(rot_from_quat(x, y, z, w))
    pitch = -math.asin(r20)
    roll = math.atan2(s * (y * z + x * w), 1.0 - s * (x * x + y * y))
    yaw = math.atan2(s * (x * y + z * w), 1.0 - s * (y * y + z * z))
    return roll, pitch, yaw


def canonical_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The roll, pitch, yaw :func:`rpy_from_rot` gives for ``rot_from_rpy(roll, pitch, yaw)``
    (angles outside the principal ranges folded back), in scalars."""
    if -_PI / 2 < pitch < _PI / 2 and -_PI <= roll <= _PI and -_PI <= yaw <= _PI:
        return roll, pitch, yaw
    return rpy_from_rot(rot_from_rpy(roll, pitch, yaw))
