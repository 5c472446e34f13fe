"""The robot_localization node replayed: callbacks prepare measurements into a time-ordered
queue, a timer at ``frequency`` integrates every queued measurement stamped up to now and
publishes the state.

Replaying a recording, the clock is the recording's log time (``rosbag play --clock``): a message
is received at its log time and measured at its header stamp. A measurement older than the
filter's last one is corrected without prediction, one older than its own topic's previous
message is dropped (the reference without ``smooth_lagged_data``). With no measurement for
``sensor_timeout`` the state is predicted to the timer's time.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from fusion.errors import FusionError
from fusion.localization.filters import Ekf, FilterBase, Measurement, Ukf
from fusion.localization.geometry import F64
from fusion.localization.measurements import FrameLookup, Merger, Preparer, is_unset
from fusion.localization.params import LocalizationConfig, SensorConfig

__all__ = ["FilteredState", "LocalizationNode", "make_filter"]


@dataclass(frozen=True, slots=True, kw_only=True)
class FilteredState:
    """One published estimate (robot_localization's ``/odometry/filtered``)."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    state: F64  # (15,) x y z roll pitch yaw, body velocities and rates, accelerations
    covariance: F64  # (15, 15)

    @property
    def position_m(self) -> tuple[float, float, float]:
        return float(self.state[0]), float(self.state[1]), float(self.state[2])

    @property
    def rotation_xyzw(self) -> tuple[float, float, float, float]:
        r, p, y = (float(v) for v in self.state[3:6])
        cr, sr = math.cos(r / 2), math.sin(r / 2)
        cp, sp = math.cos(p / 2), math.sin(p / 2)
        cy, sy = math.cos(y / 2), math.sin(y / 2)
        return (
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        )


def make_filter(config: LocalizationConfig) -> FilterBase:
    q = np.array(config.process_noise_covariance, dtype=np.float64).reshape(15, 15)
    p0 = np.array(config.initial_estimate_covariance, dtype=np.float64).reshape(15, 15)
    dynamic = config.dynamic_process_noise_covariance
    if config.filter_type == "ukf":
        return Ukf(process_noise=q, initial_covariance=p0, alpha=config.alpha,
                   kappa=config.kappa, beta=config.beta, dynamic_process_noise=dynamic)
    return Ekf(process_noise=q, initial_covariance=p0, dynamic_process_noise=dynamic)


def _split(sensor: SensorConfig) -> dict[str, F64]:
    """The reference's per-part masks: pose, twist (and, for IMUs, acceleration)."""
    mask = np.array(sensor.config, dtype=np.float64)
    parts: dict[str, F64] = {}
    if sensor.kind == "odom":
        pose = mask.copy()
        pose[6:15] = 0.0
        twist = mask.copy()
        twist[0:6] = 0.0
        twist[12:15] = 0.0
        parts = {"pose": pose, "twist": twist}
    elif sensor.kind == "pose":
        pose = mask.copy()
        pose[6:15] = 0.0
        parts = {"pose": pose}
    elif sensor.kind == "twist":
        twist = mask.copy()
        twist[0:6] = 0.0
        twist[12:15] = 0.0
        parts = {"twist": twist}
    else:
        pose = np.zeros(15)
        pose[3:6] = mask[3:6]
        twist = np.zeros(15)
        twist[9:12] = mask[9:12]
        acc = np.zeros(15)
        acc[12:15] = mask[12:15]
        parts = {"pose": pose, "twist": twist, "acceleration": acc}
    return {k: v for k, v in parts.items() if v.any()}


def _stamp_ns(header: object) -> int:
    stamp = header.stamp  # type: ignore[attr-defined]
    sec = getattr(stamp, "sec", None)
    if sec is None:
        sec = stamp.secs
        nsec = stamp.nsecs
    else:
        nsec = getattr(stamp, "nanosec", None)
        if nsec is None:
            nsec = stamp.nsec
    return int(sec) * 1_000_000_000 + int(nsec)


def _xyz(v: object) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)  # type: ignore[attr-defined]


def _xyzw(q: object) -> tuple[float, float, float, float]:
    return float(q.x), float(q.y), float(q.z), float(q.w)  # type: ignore[attr-defined]


@dataclass(slots=True)
class _Counts:
    received: int = 0
    measurements: int = 0
    published: int = 0
    bad_covariance: int = 0


class LocalizationNode:
    """One ``ekf_localization_node`` / ``ukf_localization_node``, driven by the caller's clock."""

    def __init__(self, config: LocalizationConfig, lookup: FrameLookup) -> None:
        self.config = config
        self.filter = make_filter(config)
        self.preparer = Preparer(
            world_frame=config.world,
            base_link_frame=config.base_link_frame,
            lookup=lookup,
            two_d_mode=config.two_d_mode,
            gravity_m_s2=config.gravitational_acceleration,
        )
        self.masks = {s.name: _split(s) for s in config.sensors}
        # Parts of one message (same stamp, disjoint variables) go in as one update where that
        # is the same update: the EKF's measurement model is linear, so without gates and
        # two_d_mode's shared pins one joint update equals the reference's one after another.
        self._merge = config.filter_type == "ekf" and not config.two_d_mode
        self._parts: list[Measurement] = []
        self._merger = Merger()
        self._gyro_covs: dict[bytes, F64] = {}
        self.counts = _Counts()
        self._queue: list[tuple[float, int, Measurement]] = []
        self._seq = 0
        self._last_published_ns: int | None = None
        self._last_rates = np.zeros(3)
        self._last_diff_s: float | None = None
        self.angular_acceleration = np.zeros(3)

    def reset(self) -> None:
        self.filter.reset()
        self.preparer.reset()
        self.counts = _Counts()
        self._queue.clear()
        self._seq = 0
        self._last_published_ns = None
        self._last_rates = np.zeros(3)
        self._last_diff_s = None
        self.angular_acceleration = np.zeros(3)

    # ------------------------------------------------------------------ callbacks
    def _enqueue(self, m: Measurement | None) -> None:
        if m is None:
            return
        self.counts.measurements += 1
        if self._merge and math.isinf(m.rejection_threshold):
            self._parts.append(m)
            return
        self._push(m)

    def _push(self, m: Measurement) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (m.time_s, self._seq, m))

    def _end_message(self) -> None:
        if self._parts:
            self._push(self._merger(self._parts))
            self._parts = []

    def receive(self, sensor: SensorConfig, msg: object) -> None:
        """A message of ``sensor``'s topic arrives (odometry, IMU, pose or twist)."""
        masks = self.masks[sensor.name]
        if not masks:
            self.counts.received += 1
            return
        header = msg.header  # type: ignore[attr-defined]
        stamp = _stamp_ns(header)
        frame = str(header.frame_id)
        if sensor.kind == "imu":
            self.receive_imu(
                sensor, stamp_ns=stamp, frame_id=frame,
                orientation_xyzw=_xyzw(msg.orientation),  # type: ignore[attr-defined]
                orientation_covariance=np.asarray(msg.orientation_covariance, dtype=np.float64),  # type: ignore[attr-defined]
                angular_velocity=_xyz(msg.angular_velocity),  # type: ignore[attr-defined]
                angular_velocity_covariance=np.asarray(msg.angular_velocity_covariance,  # type: ignore[attr-defined]
                                                       dtype=np.float64),
                linear_acceleration=_xyz(msg.linear_acceleration),  # type: ignore[attr-defined]
                linear_acceleration_covariance=np.asarray(msg.linear_acceleration_covariance,  # type: ignore[attr-defined]
                                                          dtype=np.float64),
            )
            return
        position = quat = linear = angular = None
        pose_cov = twist_cov = None
        if "pose" in masks:
            pwc = msg.pose  # type: ignore[attr-defined]
            pose_cov = np.asarray(pwc.covariance, dtype=np.float64)
            position = _xyz(pwc.pose.position)
            quat = _xyzw(pwc.pose.orientation)
        if "twist" in masks:
            twc = msg.twist  # type: ignore[attr-defined]
            twist_cov = np.asarray(twc.covariance, dtype=np.float64)
            linear = _xyz(twc.twist.linear)
            angular = _xyz(twc.twist.angular)
        self.receive_pose_twist(
            sensor, stamp_ns=stamp, frame_id=frame,
            child_frame_id=str(getattr(msg, "child_frame_id", "")),
            position_m=position, orientation_xyzw=quat, pose_covariance=pose_cov,
            linear_m_s=linear, angular_rad_s=angular, twist_covariance=twist_cov,
        )

    def receive_pose_twist(
        self, sensor: SensorConfig, *, stamp_ns: int, frame_id: str, child_frame_id: str,
        position_m: tuple[float, float, float] | None,
        orientation_xyzw: tuple[float, float, float, float] | None,
        pose_covariance: F64 | None, linear_m_s: tuple[float, float, float] | None,
        angular_rad_s: tuple[float, float, float] | None, twist_covariance: F64 | None,
    ) -> None:
        """An odometry, pose or twist message arrives as its values (the header's frames as
        sent; the pose and twist parts may be ``None`` where ``sensor`` does not use them)."""
        self.counts.received += 1
        masks = self.masks[sensor.name]
        if not masks:
            return
        frame = frame_id.lstrip("/")
        rates = self.filter.state[9:12].copy()
        prep = self.preparer
        if "pose" in masks:
            cov = pose_covariance
            if cov is None or position_m is None or orientation_xyzw is None:
                raise FusionError(f"{sensor.name}: a pose part is needed and was not given")
            if not np.isfinite(cov).all():
                self.counts.bad_covariance += 1
            else:
                child = child_frame_id.lstrip("/")
                source = child if (sensor.pose_use_child_frame and child) else (
                    self.config.base_link_frame)
                self._enqueue(prep.pose(
                    topic=f"{sensor.name}_pose", stamp_ns=stamp_ns, frame_id=frame,
                    position=position_m, quat_xyzw=orientation_xyzw,
                    covariance36=cov, mask=masks["pose"], target_frame=self.config.world,
                    source_frame=source, differential=sensor.differential,
                    relative=sensor.relative,
                    threshold=sensor.pose_rejection_threshold, state_body_rates=rates,
                ))
        if "twist" in masks:
            cov = twist_covariance
            if cov is None or linear_m_s is None or angular_rad_s is None:
                raise FusionError(f"{sensor.name}: a twist part is needed and was not given")
            if not np.isfinite(cov).all():
                self.counts.bad_covariance += 1
                self._end_message()
                return
            twist_frame = frame
            if sensor.kind == "odom":
                twist_frame = child_frame_id.lstrip("/")
            self._enqueue(prep.twist(
                topic=f"{sensor.name}_twist", stamp_ns=stamp_ns, frame_id=twist_frame,
                linear=linear_m_s, angular=angular_rad_s,
                covariance36=cov, mask=masks["twist"], target_frame=self.config.base_link_frame,
                threshold=sensor.twist_rejection_threshold, state_body_rates=rates,
            ))
        self._end_message()

    def receive_imu(
        self, sensor: SensorConfig, *, stamp_ns: int, frame_id: str,
        orientation_xyzw: tuple[float, float, float, float], orientation_covariance: F64,
        angular_velocity: tuple[float, float, float], angular_velocity_covariance: F64,
        linear_acceleration: tuple[float, float, float],
        linear_acceleration_covariance: F64,
    ) -> None:
        """An IMU message arrives as its values (rad/s, m/s², the header's frame as sent)."""
        self.counts.received += 1
        masks = self.masks[sensor.name]
        if not masks:
            return
        frame = frame_id.lstrip("/")
        rates = self.filter.state[9:12].copy()
        prep = self.preparer
        base = self.config.base_link_frame
        ori_cov = orientation_covariance
        gyro_cov = angular_velocity_covariance
        acc_cov = linear_acceleration_covariance
        orientation = orientation_xyzw
        has_orientation = not is_unset(ori_cov)
        if "pose" in masks and has_orientation:
            if not np.isfinite(ori_cov).all():
                self.counts.bad_covariance += 1
            else:
                self._enqueue(prep.imu_orientation(
                    topic=f"{sensor.name}_pose", stamp_ns=stamp_ns, frame_id=frame,
                    quat_xyzw=orientation, covariance9=ori_cov, mask=masks["pose"],
                    differential=sensor.differential, relative=sensor.relative,
                    threshold=sensor.pose_rejection_threshold, state_body_rates=rates,
                ))
        if "twist" in masks and not is_unset(gyro_cov):
            if not np.isfinite(gyro_cov).all():
                self.counts.bad_covariance += 1
            else:
                cov = self._gyro_covariance(gyro_cov)
                self._enqueue(prep.twist(
                    topic=f"{sensor.name}_twist", stamp_ns=stamp_ns, frame_id=frame,
                    linear=(0.0, 0.0, 0.0), angular=angular_velocity,
                    covariance36=cov, mask=masks["twist"], target_frame=base,
                    threshold=sensor.twist_rejection_threshold, state_body_rates=rates,
                ))
        if "acceleration" in masks and not is_unset(acc_cov):
            if not np.isfinite(acc_cov).all():
                self.counts.bad_covariance += 1
            else:
                self._enqueue(prep.acceleration(
                    topic=f"{sensor.name}_acceleration", stamp_ns=stamp_ns, frame_id=frame,
                    linear=linear_acceleration,
                    covariance9=acc_cov,
                    orientation_xyzw=orientation if has_orientation else None,
                    mask=masks["acceleration"], relative=sensor.relative,
                    remove_gravity=sensor.remove_gravitational_acceleration,
                    threshold=sensor.linear_acceleration_rejection_threshold,
                    state=self.filter.state, angular_acceleration=self.angular_acceleration,
                ))
        self._end_message()

    def _gyro_covariance(self, gyro_cov: F64) -> F64:
        """The 36-entry twist covariance of an IMU's 3×3 angular velocity covariance (kept per
        covariance: drivers send the same one in every message; read-only)."""
        key = gyro_cov.tobytes()
        found = self._gyro_covs.get(key)
        if found is None:
            six = np.zeros((6, 6))
            six[3:, 3:] = gyro_cov.reshape(3, 3)
            found = six.reshape(36)
            found.flags.writeable = False
            if len(self._gyro_covs) > 1024:
                self._gyro_covs.clear()
            self._gyro_covs[key] = found
        return found

    # ------------------------------------------------------------------ the timer
    def tick(self, now_ns: int) -> FilteredState | None:
        """One timer period: integrate what is due, publish the estimate (``None`` before the
        first measurement, or when the stamp would repeat the last one published)."""
        now_s = now_ns * 1e-9
        f = self.filter
        queue = self._queue
        predict_now = self.config.predict_to_current_time
        if queue:
            while queue and queue[0][0] <= now_s:
                _, _, m = heapq.heappop(queue)
                f.process(m)
        elif f.initialized and now_s - f.last_measurement_time_s >= self.config.timeout_s:
            predict_now = True
        if f.initialized and predict_now:
            f.predict_to(now_s)
        if f.initialized:
            rates = f.state[9:12].copy()
            if self._last_diff_s is not None and now_s > self._last_diff_s:
                self.angular_acceleration = (rates - self._last_rates) / (now_s - self._last_diff_s)
            self._last_rates = rates
            self._last_diff_s = now_s
        if not f.initialized:
            return None
        stamp_ns = round(f.last_measurement_time_s * 1e9)
        if self._last_published_ns is not None and stamp_ns <= self._last_published_ns:
            return None
        self._last_published_ns = stamp_ns
        self.counts.published += 1
        return FilteredState(
            stamp_ns=stamp_ns,
            frame_id=self.config.world,
            child_frame_id=self.config.child_frame,
            state=f.state.copy(),
            covariance=f.covariance.copy(),
        )

    def flush(self) -> FilteredState | None:
        """Integrate everything still queued (the end of a replay) and publish."""
        if not self._queue:
            return None
        last = max(t for t, _, _ in self._queue)
        return self.tick(math.ceil(last * 1e9))

