"""Sensor messages into filter measurements, with robot_localization's semantics.

Odometry splits into a pose part (in ``world_frame``) and a twist part (in ``base_link_frame``);
an IMU into orientation, angular velocity and linear acceleration. Each part's 15-boolean mask
names what it measures in the sensor's own frame; the mask, values and covariance are rotated
into the filter's frames through TF (the mask by the row lengths of ``R · diag(mask)``).
IMU orientation is handled as the reference does: the mounting's roll, pitch and yaw offsets are
subtracted and the angle vector turned by the mounting yaw. ``_differential`` turns consecutive
poses into a velocity, ``_relative`` measures from the first pose, ``two_d_mode`` pins
z, roll, pitch and their rates to zero.

What depends only on the transform (the rotated mask, the rotation of a covariance) is computed
once per transform and covariance and reused while the TF tree is static: most drivers send the
same covariance in every message.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fusion.localization.filters import Measurement
from fusion.localization.geometry import (
    F64,
    canonical_rpy,
    clamp_rotation,
    rot_from_quat,
    rot_from_rpy,
    rot_z,
    rpy_from_quat,
    rpy_from_rot,
)

__all__ = [
    "IDENTITY", "FrameLookup", "Merger", "Preparer", "RigidTransform", "is_unset", "merge",
]

# (rotation 3×3, translation 3): maps points of the source frame into the target frame.
RigidTransform = tuple[F64, F64]
FrameLookup = Callable[[str, str, int], RigidTransform | None]
I64 = npt.NDArray[np.int64]

IDENTITY: RigidTransform = (np.eye(3), np.zeros(3))
_TWO_D = np.array([2, 3, 4, 8, 9, 10, 14])
_EYE3 = IDENTITY[0]


def is_unset(covariance: F64) -> bool:
    """The IMU convention: a first covariance entry of -1 means "not provided"."""
    return bool(math.fabs(float(covariance[0]) + 1.0) < 1e-9)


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
    _masks: dict[tuple[bytes, bytes, int], I64] = field(default_factory=dict)
    _covs: dict[tuple[bytes, bytes, bytes, int], F64] = field(default_factory=dict)
    _mounts: dict[bytes, tuple[float, float, float, F64]] = field(default_factory=dict)
    _orientation_covs: dict[bytes, F64] = field(default_factory=dict)

    def reset(self) -> None:
        self.memory.clear()
        self.dropped_old = 0
        self.dropped_no_tf.clear()
        self._masks.clear()
        self._covs.clear()
        self._mounts.clear()
        self._orientation_covs.clear()

    # ------------------------------------------------------------------ helpers
    def accept(self, topic: str, stamp_ns: int) -> _TopicMemory | None:
        """The topic's memory when ``stamp_ns`` is not older than its previous message (which
        it then becomes); ``None`` (dropped) otherwise."""
        mem = self.memory.get(topic)
        if mem is None:
            mem = self.memory[topic] = _TopicMemory()
        if mem.last_stamp_ns is not None and stamp_ns < mem.last_stamp_ns:
            self.dropped_old += 1
            return None
        return mem

    def find(self, target: str, source: str, stamp_ns: int, topic: str) -> RigidTransform | None:
        if target == source or not source:
            return IDENTITY
        found = self.lookup(target, source, stamp_ns)
        if found is None:
            self.dropped_no_tf.setdefault(topic, f"{source} -> {target}")
        return found

    def _indices(self, rot: F64, mask: F64, offset: int) -> I64:
        """Global state indices a block's mask turns into under ``rot``."""
        key = (rot.tobytes(), mask.tobytes(), offset)
        found = self._masks.get(key)
        if found is None:
            n = mask.shape[0]
            rows = np.concatenate([_mask_rows(rot, mask[i:i + 3]) for i in range(0, n, 3)])
            found = (np.flatnonzero(rows) + offset).astype(np.int64)
            if len(self._masks) > 4096:
                self._masks.clear()
            self._masks[key] = found
        return found

    def _rotated_cov(self, rot: F64, cov: F64, sel: I64, offset: int) -> F64:
        """``(R · C · Rᵀ)[sel, sel]`` for a 3×3 block ``R`` applied per 3 axes of ``cov``."""
        key = (rot.tobytes(), cov.tobytes(), sel.tobytes(), offset)
        found = self._covs.get(key)
        if found is None:
            n = cov.shape[0]
            big = _block_rot(rot) if n == 6 else rot
            full = big @ cov @ big.T
            local = sel - offset
            found = full[np.ix_(local, local)]
            if len(self._covs) > 4096:
                self._covs.clear()
            self._covs[key] = found
        return found

    def _make(self, topic: str, stamp_ns: int, idx: I64, values: F64, cov: F64,
              threshold: float) -> Measurement | None:
        """A measurement of ``values``/``cov`` at ``idx`` (two_d_mode's pins added)."""
        if self.two_d_mode:
            full_v = np.zeros(15)
            full_c = np.zeros((15, 15))
            full_v[idx] = values
            full_c[np.ix_(idx, idx)] = cov
            full_v[_TWO_D] = 0.0
            full_c[_TWO_D, _TWO_D] = 1e-6
            mask = np.zeros(15, dtype=bool)
            mask[idx] = True
            mask[_TWO_D] = True
            idx = np.flatnonzero(mask)
            values = full_v[idx]
            cov = full_c[np.ix_(idx, idx)]
        if idx.shape[0] == 0:
            return None
        return Measurement(topic=topic, time_s=stamp_ns * 1e-9, indices=idx, values=values,
                           covariance=cov, rejection_threshold=threshold)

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
        threshold: float,
        state_body_rates: F64,
    ) -> Measurement | None:
        """A pose measurement (robot_localization's ``preparePose``, not an IMU's)."""
        mem = self.accept(topic, stamp_ns)
        if mem is None:
            return None
        previous_stamp = mem.last_stamp_ns
        mem.last_stamp_ns = stamp_ns
        if not target_frame:
            target_frame = frame_id or self.world_frame
            pose_frame = target_frame
        else:
            pose_frame = target_frame if differential else frame_id
        qx, qy, qz, qw = quat_xyzw
        rot_meas = rot_from_quat(qx, qy, qz, qw)
        pos_meas = np.array(position, dtype=np.float64)
        target = self.find(target_frame, pose_frame, stamp_ns, topic)
        if target is None:
            return None
        t_rot, t_pos = target
        src: RigidTransform | None = None
        if source_frame != self.base_link_frame:
            src = self.find(source_frame, self.base_link_frame, stamp_ns, topic)
        cov = np.asarray(covariance36, dtype=np.float64).reshape(6, 6)
        if src is not None:
            six = _block_rot(src[0])
            cov = six.T @ cov @ six
        idx = self._indices(t_rot, mask[0:6], 0)
        if differential:
            return self._differential(
                mem, topic, stamp_ns, previous_stamp, (rot_meas, pos_meas), t_rot, cov,
                mask, source_frame, threshold, state_body_rates,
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
        values6 = np.empty(6)
        values6[0:3] = pos_meas
        values6[3:6] = rpy_from_rot(rot_meas)
        cov_sel = self._rotated_cov(t_rot, cov, idx, 0)
        return self._make(topic, stamp_ns, idx, values6[idx], cov_sel, threshold)

    def imu_orientation(
        self,
        *,
        topic: str,
        stamp_ns: int,
        frame_id: str,
        quat_xyzw: tuple[float, float, float, float],
        covariance9: F64,
        mask: F64,
        differential: bool,
        relative: bool,
        threshold: float,
        state_body_rates: F64,
    ) -> Measurement | None:
        """An IMU's orientation: the mounting's roll, pitch, yaw subtracted, the angle vector
        turned by the mounting yaw, the mask and covariance turned by that yaw only."""
        mem = self.accept(topic, stamp_ns)
        if mem is None:
            return None
        previous_stamp = mem.last_stamp_ns
        mem.last_stamp_ns = stamp_ns
        target = self.find(self.base_link_frame, frame_id or self.base_link_frame, stamp_ns,
                           topic)
        if target is None:
            return None
        mount = self._mounting(target[0])
        r_off, p_off, y_off, yaw_rot = mount
        r, p, y = rpy_from_quat(*quat_xyzw)
        a0 = clamp_rotation(r - r_off)
        a1 = clamp_rotation(p - p_off)
        a2 = clamp_rotation(y - y_off)
        cy, sy = math.cos(y_off), math.sin(y_off)
        roll, pitch, yaw = cy * a0 - sy * a1, sy * a0 + cy * a1, a2
        cov6 = self._orientation_cov6(np.asarray(covariance9, dtype=np.float64))
        if not (differential or relative):
            idx = self._indices(yaw_rot, mask[0:6], 0)
            values6 = np.zeros(6)
            values6[3:6] = canonical_rpy(roll, pitch, yaw)
            cov_sel = self._rotated_cov(yaw_rot, cov6, idx, 0)
            return self._make(topic, stamp_ns, idx, values6[idx], cov_sel, threshold)
        rot_meas = rot_from_rpy(roll, pitch, yaw)
        if differential:
            return self._differential(
                mem, topic, stamp_ns, previous_stamp, (rot_meas, np.zeros(3)), _EYE3, cov6,
                mask, self.base_link_frame, threshold, state_body_rates, cov_rot=yaw_rot,
            )
        if relative:
            if mem.initial_pose is None:
                mem.initial_pose = (rot_meas, np.zeros(3))
            rot_meas = mem.initial_pose[0].T @ rot_meas
        idx = self._indices(yaw_rot, mask[0:6], 0)
        values6 = np.zeros(6)
        values6[3:6] = rpy_from_rot(rot_meas)
        cov_sel = self._rotated_cov(yaw_rot, cov6, idx, 0)
        return self._make(topic, stamp_ns, idx, values6[idx], cov_sel, threshold)

    def _orientation_cov6(self, covariance9: F64) -> F64:
        """The 6×6 pose covariance of an orientation's 3×3 one (kept per covariance, read-only:
        drivers send the same one in every message)."""
        key = covariance9.tobytes()
        found = self._orientation_covs.get(key)
        if found is None:
            found = np.zeros((6, 6))
            found[3:, 3:] = covariance9.reshape(3, 3)
            found.flags.writeable = False
            if len(self._orientation_covs) > 1024:
                self._orientation_covs.clear()
            self._orientation_covs[key] = found
        return found

    def _mounting(self, t_rot: F64) -> tuple[float, float, float, F64]:
        key = t_rot.tobytes()
        found = self._mounts.get(key)
        if found is None:
            r_off, p_off, y_off = rpy_from_rot(t_rot)
            found = self._mounts[key] = (r_off, p_off, y_off, rot_z(y_off))
        return found

    def _differential(
        self,
        mem: _TopicMemory,
        topic: str,
        stamp_ns: int,
        previous_stamp: int | None,
        current: RigidTransform,
        t_rot: F64,
        cov: F64,
        mask: F64,
        source_frame: str,
        threshold: float,
        state_body_rates: F64,
        *,
        cov_rot: F64 | None = None,
    ) -> Measurement | None:
        """Consecutive poses as a body velocity (``_differential``), covariance ``(Cₖ + Cₖ₋₁)·dt``
        as the reference computes it."""
        out: Measurement | None = None
        rot6 = _block_rot(t_rot if cov_rot is None else cov_rot)
        if (mem.previous_pose is not None and mem.previous_covariance is not None
                and previous_stamp is not None):
            p_rot, p_pos = mem.previous_pose
            c_rot, c_pos = current
            d_rot = t_rot @ (p_rot.T @ c_rot)
            d_pos = t_rot @ (p_rot.T @ (c_pos - p_pos))
            dt = (stamp_ns - previous_stamp) * 1e-9
            if dt > 0.0:
                lin = d_pos / dt
                ang = np.array(rpy_from_rot(d_rot)) / dt
                twist_mask = np.zeros(15)
                twist_mask[6:12] = mask[0:6]
                twist_cov = (rot6 @ cov @ rot6.T + rot6 @ mem.previous_covariance @ rot6.T) * dt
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
        mem = self.accept(topic, stamp_ns)
        if mem is None:
            return None
        mem.last_stamp_ns = stamp_ns
        target = self.find(target_frame, frame_id or target_frame, stamp_ns, topic)
        if target is None:
            return None
        t_rot, t_pos = target
        idx = self._indices(t_rot, mask[6:12], 6)
        values6 = np.empty(6)
        values6[3:6] = t_rot @ np.asarray(angular, dtype=np.float64)
        lin = t_rot @ np.asarray(linear, dtype=np.float64)
        if any(t_pos.tolist()):  # (a list: cheaper than ndarray.any on 3 values)
            ox, oy, oz = t_pos.tolist()
            wx, wy, wz = state_body_rates.tolist()
            lin = lin + np.array([oy * wz - oz * wy, oz * wx - ox * wz, ox * wy - oy * wx])
        values6[0:3] = lin
        cov = np.asarray(covariance36, dtype=np.float64).reshape(6, 6)
        cov_sel = self._rotated_cov(t_rot, cov, idx, 6)
        return self._make(topic, stamp_ns, idx, values6[idx - 6], cov_sel, threshold)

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
        mem = self.accept(topic, stamp_ns)
        if mem is None:
            return None
        mem.last_stamp_ns = stamp_ns
        target = self.find(self.base_link_frame, frame_id or self.base_link_frame, stamp_ns,
                           topic)
        if target is None:
            return None
        t_rot, t_pos = target
        ax, ay, az = linear
        if remove_gravity:
            g = self.gravity_m_s2
            if orientation_xyzw is None:
                basis = rot_from_rpy(float(state[3]), float(state[4]), float(state[5])) @ t_rot
                gx, gy, gz = (float(v) for v in basis[2] * g)
            else:
                x, y, z, w = orientation_xyzw
                n = x * x + y * y + z * z + w * w
                if n > 0.0 and abs(n - 1.0) > 1e-12:
                    s = 1.0 / math.sqrt(n)
                    x, y, z, w = x * s, y * s, z * s, w * s
                # Rᵀ·(0, 0, g) is g times the attitude matrix's last row.
                gx = 2.0 * (x * z - y * w) * g
                gy = 2.0 * (y * z + x * w) * g
                gz = (1.0 - 2.0 * (x * x + y * y)) * g
                if relative:
                    gx, gy, gz = (float(v) for v in t_rot.T @ np.array([gx, gy, gz]))
            ax, ay, az = ax - gx, ay - gy, az - gz
        acc = t_rot @ np.array([ax, ay, az])
        if any(t_pos.tolist()):  # (a list: cheaper than ndarray.any on 3 values)
            ox, oy, oz = t_pos.tolist()
            aa = angular_acceleration
            wx, wy, wz = state[9:12].tolist()
            tx, ty, tz = aa.tolist()
            cx, cy, cz = oy * wz - oz * wy, oz * wx - ox * wz, ox * wy - oy * wx  # o × ω
            acc = acc + np.array([
                (oy * tz - oz * ty) - (cy * wz - cz * wy),
                (oz * tx - ox * tz) - (cz * wx - cx * wz),
                (ox * ty - oy * tx) - (cx * wy - cy * wx),
            ])
        idx = self._indices(t_rot, mask[12:15], 12)
        cov = np.asarray(covariance9, dtype=np.float64).reshape(3, 3)
        cov_sel = self._rotated_cov(t_rot, cov, idx, 12)
        return self._make(topic, stamp_ns, idx, acc[idx - 12], cov_sel, threshold)


def merge(parts: list[Measurement]) -> Measurement:
    """Same-time measurements with disjoint indices and no gates as one (block-diagonal noise):
    for a linear measurement model the same update as one after the other."""
    if len(parts) == 1:
        return parts[0]
    idx = np.concatenate([p.indices for p in parts])
    values = np.concatenate([p.values for p in parts])
    n = idx.shape[0]
    cov = np.zeros((n, n))
    k = 0
    for p in parts:
        m = p.indices.shape[0]
        cov[k:k + m, k:k + m] = p.covariance
        k += m
    return Measurement(topic="+".join(p.topic for p in parts), time_s=parts[0].time_s,
                       indices=idx, values=values, covariance=cov)


class Merger:
    """:func:`merge` with the joined indices and block-diagonal covariance kept per combination
    of parts: the preparer hands out the same (cached) index and covariance arrays for every
    message of a topic while TF and the covariances stay the same, so only the values are
    joined per message. The cache holds the parts' arrays, so their ids stay theirs."""

    def __init__(self) -> None:
        self._cache: dict[tuple[int, ...], tuple[list[F64 | I64], I64, F64]] = {}

    def __call__(self, parts: list[Measurement]) -> Measurement:
        if len(parts) == 1:
            return parts[0]
        key = tuple(id(a) for p in parts for a in (p.indices, p.covariance))
        found = self._cache.get(key)
        if found is None:
            joined = merge(parts)
            if len(self._cache) > 1024:
                self._cache.clear()
            keep: list[F64 | I64] = [a for p in parts for a in (p.indices, p.covariance)]
            found = self._cache[key] = (keep, joined.indices, joined.covariance)
        return Measurement(topic="+".join(p.topic for p in parts), time_s=parts[0].time_s,
                           indices=found[1], values=np.concatenate([p.values for p in parts]),
                           covariance=found[2])
