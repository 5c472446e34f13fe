"""Sensor messages into filter measurements, with robot_localization's semantics.

Odometry splits into a pose part (in ``world_frame``) and a twist part (in ``base_link_frame``);
an IMU into orientation, angular velocity and linear acceleration. Each part's 15-boolean mask
names what it measures in the sensor's own frame; the mask, values and covariance are rotated
into the filter's frames through TF (the mask by the row lengths of ``R · diag(mask)``).
IMU orientation is handled as the reference does: the mounting's roll, pitch and yaw offsets are
subtracted and the angle vector turned by the mounting yaw. ``_differential`` turns consecutive
poses into a velocity, ``_relative`` measures from the first pose, ``two_d_mode`` pins
z, roll, pitch and their rates to zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fusion.localization.filters import Measurement
from fusion.localization.geometry import (
    F64,
    clamp_rotation,
    rot_from_quat,
    rot_from_rpy,
    rot_z,
    rpy_from_rot,
)

__all__ = ["FrameLookup", "Preparer", "RigidTransform"]

# (rotation 3×3, translation 3): maps points of the source frame into the target frame.
RigidTransform = tuple[F64, F64]
FrameLookup = Callable[[str, str, int], RigidTransform | None]

_TWO_D = (2, 3, 4, 8, 9, 10, 14)
_EYE3 = np.eye(3)


def _mask_rows(rot: F64, mask3: F64) -> F64:
    """Which target axes a rotated mask touches (robot_localization's row-length test)."""
    m = rot * mask3  # R · diag(mask): column j scaled by mask[j]
    out: F64 = (np.sqrt((m * m).sum(axis=1)) >= 1e-6).astype(np.float64)
    return out


def _block_rot(rot: F64) -> F64:
    six = np.zeros((6, 6))
    six[:3, :3] = rot
    six[3:, 3:] = rot
    return six


@dataclass(slots=True)
class _TopicMemory:
    last_stamp_ns: int | None = None
    previous_pose: RigidTransform | None = None
    previous_covariance: F64 | None = None
    initial_pose: RigidTransform | None = None


@dataclass(slots=True)
class Preparer:
    """Turns message parts into :class:`Measurement` s; keeps the per-topic memory (last stamp,
    previous and initial pose) the reference keeps."""

    world_frame: str
    base_link_frame: str
    lookup: FrameLookup
    two_d_mode: bool = False
    gravity_m_s2: float = 9.80665
    memory: dict[str, _TopicMemory] = field(default_factory=dict)
    dropped_old: int = 0
    dropped_no_tf: dict[str, str] = field(default_factory=dict)

    def reset(self) -> None:
        self.memory.clear()
        self.dropped_old = 0
        self.dropped_no_tf.clear()

    # ------------------------------------------------------------------ helpers
    def _accept_stamp(self, topic: str, stamp_ns: int) -> _TopicMemory | None:
        mem = self.memory.get(topic)
        if mem is None:
            mem = self.memory[topic] = _TopicMemory()
        if mem.last_stamp_ns is not None and stamp_ns < mem.last_stamp_ns:
            self.dropped_old += 1
            return None
        return mem

    def _find(self, target: str, source: str, stamp_ns: int, topic: str) -> RigidTransform | None:
        if target == source or not source:
            return _EYE3, np.zeros(3)
        found = self.lookup(target, source, stamp_ns)
        if found is None:
            self.dropped_no_tf.setdefault(topic, f"{source} -> {target}")
        return found

    def _finish(
        self, topic: str, stamp_ns: int, values: F64, cov: F64, mask: F64, threshold: float
    ) -> Measurement | None:
        if self.two_d_mode:
            values[list(_TWO_D)] = 0.0
            for i in _TWO_D:
                cov[i, i] = 1e-6
            mask[list(_TWO_D)] = 1.0
        idx = tuple(int(i) for i in np.flatnonzero(mask))
        if not idx:
            return None
        sel = list(idx)
        return Measurement(
            topic=topic,
            time_s=stamp_ns * 1e-9,
            indices=idx,
            values=values[sel].copy(),
            covariance=cov[np.ix_(sel, sel)].copy(),
            rejection_threshold=threshold,
        )

    # ------------------------------------------------------------------ pose
    def pose(
        self,
        *,
        topic: str,
        stamp_ns: int,
        frame_id: str,
        position: tuple[float, float, float],
        quat_xyzw: tuple[float, float, float, float],
        covariance36: F64,
        mask: F64,
        target_frame: str,
        source_frame: str,
        differential: bool,
        relative: bool,
        imu: bool,
        threshold: float,
        state_body_rates: F64,
    ) -> Measurement | None:
        """A pose measurement (robot_localization's ``preparePose``)."""
        mem = self._accept_stamp(topic, stamp_ns)
        if mem is None:
            return None
        previous_stamp = mem.last_stamp_ns
        mem.last_stamp_ns = stamp_ns
        if not target_frame:
            target_frame = frame_id or self.world_frame
            pose_frame = target_frame
        else:
            pose_frame = target_frame if (differential and not imu) else frame_id
        qx, qy, qz, qw = quat_xyzw
        rot_meas = rot_from_quat(qx, qy, qz, qw) if (qx or qy or qz or qw) else _EYE3.copy()
        pos_meas = np.array(position, dtype=np.float64)
        target = self._find(target_frame, pose_frame, stamp_ns, topic)
        if target is None:
            return None
        t_rot, t_pos = target
        src: RigidTransform | None = None
        if source_frame != self.base_link_frame:
            src = self._find(source_frame, self.base_link_frame, stamp_ns, topic)
        pos_mask = mask[0:3].copy()
        ori_mask = mask[3:6].copy()
        mount_yaw = rpy_from_rot(t_rot)[2] if imu else 0.0
        mask_rot = rot_z(mount_yaw) if imu else t_rot
        new_mask = mask.copy()
        new_mask[0:3] = _mask_rows(mask_rot, pos_mask)
        new_mask[3:6] = _mask_rows(mask_rot, ori_mask)
        cov = np.array(covariance36, dtype=np.float64).reshape(6, 6)
        if src is not None:
            six = _block_rot(src[0])
            cov = six.T @ cov @ six
        six = _block_rot(mask_rot if imu else t_rot)
        cov_rot = six @ cov @ six.T
        if imu:
            r_off, p_off, y_off = rpy_from_rot(t_rot)
            r, p, y = rpy_from_rot(rot_meas)
            angles = np.array([clamp_rotation(r - r_off), clamp_rotation(p - p_off),
                               clamp_rotation(y - y_off)])
            angles = rot_z(y_off) @ angles
            rot_meas = rot_from_rpy(float(angles[0]), float(angles[1]), float(angles[2]))
            t_rot, t_pos = _EYE3, np.zeros(3)
        if differential:
            return self._differential(
                mem, topic, stamp_ns, previous_stamp, (rot_meas, pos_meas), (t_rot, t_pos),
                cov, cov_rot, six, new_mask, source_frame, threshold, state_body_rates,
            )
        if src is not None:
            pos_meas = rot_meas @ src[1] + pos_meas
            rot_meas = rot_meas @ src[0]
        if relative:
            if mem.initial_pose is None:
                mem.initial_pose = (rot_meas, pos_meas)
            i_rot, i_pos = mem.initial_pose
            pos_meas = i_rot.T @ (pos_meas - i_pos)
            rot_meas = i_rot.T @ rot_meas
        pos_meas = t_rot @ pos_meas + t_pos
        rot_meas = t_rot @ rot_meas
        values = np.zeros(15)
        values[0:3] = pos_meas
        values[3:6] = rpy_from_rot(rot_meas)
        full = np.zeros((15, 15))
        full[0:6, 0:6] = cov_rot
        return self._finish(topic, stamp_ns, values, full, new_mask, threshold)

    def _differential(
        self,
        mem: _TopicMemory,
        topic: str,
        stamp_ns: int,
        previous_stamp: int | None,
        current: RigidTransform,
        target: RigidTransform,
        cov: F64,
        cov_rot: F64,
        six: F64,
        mask: F64,
        source_frame: str,
        threshold: float,
        state_body_rates: F64,
    ) -> Measurement | None:
        out: Measurement | None = None
        if (mem.previous_pose is not None and mem.previous_covariance is not None
                and previous_stamp is not None):
            p_rot, p_pos = mem.previous_pose
            c_rot, c_pos = current
            d_rot = p_rot.T @ c_rot
            d_pos = p_rot.T @ (c_pos - p_pos)
            t_rot = target[0]
            d_pos = t_rot @ d_pos
            d_rot = t_rot @ d_rot
            dt = (stamp_ns - previous_stamp) * 1e-9
            if dt > 0.0:
                lin = d_pos / dt
                ang = np.array(rpy_from_rot(d_rot)) / dt
                twist_mask = np.zeros(15)
                twist_mask[6:12] = mask[0:6]
                prev_rot = six @ mem.previous_covariance @ six.T
                twist_cov = (cov_rot + prev_rot) * dt
                out = self.twist(
                    topic=topic + "_twist", stamp_ns=stamp_ns, frame_id=source_frame,
                    linear=lin, angular=ang, covariance36=twist_cov.reshape(36),
                    mask=twist_mask, target_frame=self.base_link_frame, threshold=threshold,
                    state_body_rates=state_body_rates,
                )
        mem.previous_pose = current
        mem.previous_covariance = cov
        return out

    # ------------------------------------------------------------------ twist
    def twist(
        self,
        *,
        topic: str,
        stamp_ns: int,
        frame_id: str,
        linear: F64 | tuple[float, float, float],
        angular: F64 | tuple[float, float, float],
        covariance36: F64,
        mask: F64,
        target_frame: str,
        threshold: float,
        state_body_rates: F64,
    ) -> Measurement | None:
        """A twist measurement (``prepareTwist``): rotated into ``target_frame``, with the lever
        arm's ``origin × ω`` added to the linear part."""
        mem = self._accept_stamp(topic, stamp_ns)
        if mem is None:
            return None
        mem.last_stamp_ns = stamp_ns
        target = self._find(target_frame, frame_id or target_frame, stamp_ns, topic)
        if target is None:
            return None
        t_rot, t_pos = target
        lin = np.asarray(linear, dtype=np.float64)
        ang = np.asarray(angular, dtype=np.float64)
        values = np.zeros(15)
        values[9:12] = t_rot @ ang
        values[6:9] = t_rot @ lin + np.cross(t_pos, state_body_rates)
        new_mask = mask.copy()
        new_mask[6:9] = _mask_rows(t_rot, mask[6:9])
        new_mask[9:12] = _mask_rows(t_rot, mask[9:12])
        six = _block_rot(t_rot)
        full = np.zeros((15, 15))
        full[6:12, 6:12] = six @ np.asarray(covariance36, dtype=np.float64).reshape(6, 6) @ six.T
        return self._finish(topic, stamp_ns, values, full, new_mask, threshold)

    # ------------------------------------------------------------------ acceleration
    def acceleration(
        self,
        *,
        topic: str,
        stamp_ns: int,
        frame_id: str,
        linear: tuple[float, float, float],
        covariance9: F64,
        orientation_xyzw: tuple[float, float, float, float] | None,
        mask: F64,
        relative: bool,
        remove_gravity: bool,
        threshold: float,
        state: F64,
        angular_acceleration: F64,
    ) -> Measurement | None:
        """An IMU's linear acceleration (``prepareAcceleration``) in ``base_link_frame``: gravity
        removed through the IMU's orientation (the state's when it reports none), then rotated,
        with the lever arm's tangential and centripetal terms."""
        mem = self._accept_stamp(topic, stamp_ns)
        if mem is None:
            return None
        mem.last_stamp_ns = stamp_ns
        target = self._find(self.base_link_frame, frame_id or self.base_link_frame, stamp_ns,
                            topic)
        if target is None:
            return None
        t_rot, t_pos = target
        acc = np.asarray(linear, dtype=np.float64).copy()
        if remove_gravity:
            g = np.array([0.0, 0.0, self.gravity_m_s2])
            if orientation_xyzw is None:
                basis = rot_from_rpy(float(state[3]), float(state[4]), float(state[5])) @ t_rot
                acc -= basis.T @ g
            else:
                att = rot_from_quat(*orientation_xyzw)
                acc -= (t_rot.T @ att.T @ g) if relative else (att.T @ g)
        rates = state[9:12]
        acc = t_rot @ acc + np.cross(t_pos, angular_acceleration) - np.cross(
            np.cross(t_pos, rates), rates
        )
        values = np.zeros(15)
        values[12:15] = acc
        new_mask = mask.copy()
        new_mask[12:15] = _mask_rows(t_rot, mask[12:15])
        full = np.zeros((15, 15))
        full[12:15, 12:15] = t_rot @ np.asarray(covariance9, dtype=np.float64).reshape(3, 3) @ (
            t_rot.T
        )
        return self._finish(topic, stamp_ns, values, full, new_mask, threshold)


def is_unset(covariance: F64) -> bool:
    """The IMU convention: a first covariance entry of -1 means "not provided"."""
    return bool(math.fabs(float(covariance[0]) + 1.0) < 1e-9)
