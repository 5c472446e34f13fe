"""A wheeled robot for localization studies: drifting wheel odometry, an IMU, ground truth.

The robot drives a smooth path of varying speed and turn rate over a plane. Its sensors:

* ``/odom`` (``nav_msgs/Odometry``, 50 Hz, ``odom`` → ``base_link``): the wheels' twist with a
  slip (a speed scale error, noise) and a turn-rate scale error and bias, and the pose dead
  reckoned from them, so its heading drifts;
* ``/imu/data`` (``sensor_msgs/Imu``, 100 Hz, ``imu_link``): orientation with noise and a slowly
  wandering yaw bias (an AHRS's), angular velocity with a constant bias and noise, and linear
  acceleration in the sensor frame with gravity, a bias and noise;
* ``/tf_static``: ``base_link`` → ``imu_link`` (a lever arm, the IMU level);
* ``/ground_truth/pose`` (``geometry_msgs/PoseStamped``, 50 Hz, ``odom``).

Every noise source draws from its own stream of ``seed``, so the recording is the same for a
seed on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from replay.errors import RecordingError
from replay.simulate.errors import SimulationError

__all__ = ["LOCALIZATION_TOPICS", "LocalizationSimSummary", "simulate_localization"]

START_NS = 1_767_225_600 * 1_000_000_000
GRAVITY_M_S2 = 9.80665
IMU_IN_BASE_M = (0.10, 0.05, 0.20)
LOCALIZATION_TOPICS: dict[str, str] = {
    "/odom": "nav_msgs/msg/Odometry",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
}
_RATE_HZ = 200.0  # the truth is integrated at this rate; the sensors sample it


@dataclass(frozen=True, slots=True, kw_only=True)
class LocalizationSimSummary:
    path: Path
    duration_s: float
    seed: int
    message_counts: dict[str, int]
    odometry_final_error_m: float


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def _truth(duration_s: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Speed and turn rate as slow random sums of sines, integrated exactly enough at 200 Hz."""
    n = int(duration_s * _RATE_HZ) + 1
    t = np.arange(n) / _RATE_HZ
    phases = rng.uniform(0, 2 * math.pi, size=4)
    v = 0.9 + 0.3 * np.sin(2 * math.pi * t / 23.0 + phases[0]) + 0.1 * np.sin(
        2 * math.pi * t / 7.0 + phases[1])
    w = 0.35 * np.sin(2 * math.pi * t / 31.0 + phases[2]) + 0.15 * np.sin(
        2 * math.pi * t / 11.0 + phases[3])
    ramp = np.clip(t / 2.0, 0.0, 1.0)  # start at rest
    v, w = v * ramp, w * ramp
    yaw = np.concatenate([[0.0], np.cumsum((w[1:] + w[:-1]) / 2.0) / _RATE_HZ])
    vx, vy = v * np.cos(yaw), v * np.sin(yaw)
    x = np.concatenate([[0.0], np.cumsum((vx[1:] + vx[:-1]) / 2.0) / _RATE_HZ])
    y = np.concatenate([[0.0], np.cumsum((vy[1:] + vy[:-1]) / 2.0) / _RATE_HZ])
    dv = np.gradient(v, 1.0 / _RATE_HZ)
    return {"t": t, "x": x, "y": y, "yaw": yaw, "v": v, "w": w, "dv": dv}


class _Msgs:
    def __init__(self, store: Any) -> None:
        self.t = store.types

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        return self.t["std_msgs/msg/Header"](
            stamp=self.t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                                       nanosec=stamp_ns % 1_000_000_000),
            frame_id=frame_id)

    def vec(self, x: float, y: float, z: float) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def quat(self, q: tuple[float, float, float, float]) -> Any:
        return self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def pose(self, x: float, y: float, yaw: float) -> Any:
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=self.quat(_yaw_quat(yaw)))


def simulate_localization(
    out: str | Path, *, duration_s: float = 120.0, seed: int = 0, overwrite: bool = False
) -> LocalizationSimSummary:
    """Write the recording (MCAP, ROS2 CDR) to ``out``."""
    from replay.sources.writer import McapWriter

    if not duration_s > 2.0:
        raise SimulationError(f"--duration-s must exceed 2 s, got {duration_s}")
    streams = np.random.SeedSequence(seed).spawn(6)
    rng_path, rng_odom, rng_imu, rng_bias, rng_delay, rng_drift = (
        np.random.default_rng(s) for s in streams)
    truth = _truth(duration_s, rng_path)
    out_path = Path(out)
    try:
        writer = McapWriter(out_path, profile="ros2", overwrite=overwrite)
    except RecordingError as err:
        raise SimulationError(str(err)) from err
    msgs = _Msgs(writer.typestore)
    t = msgs.t
    counts = dict.fromkeys(LOCALIZATION_TOPICS, 0)
    events: list[tuple[int, str, Any]] = []
    # The IMU mounting.
    mount = t["geometry_msgs/msg/TransformStamped"](
        header=msgs.header(START_NS, "base_link"), child_frame_id="imu_link",
        transform=t["geometry_msgs/msg/Transform"](
            translation=msgs.vec(*IMU_IN_BASE_M), rotation=msgs.quat((0.0, 0.0, 0.0, 1.0))))
    events.append((START_NS, "/tf_static", t["tf2_msgs/msg/TFMessage"](transforms=[mount])))
    # Wheel odometry: slip and scale errors, dead reckoning.
    speed_scale = 1.0 + rng_bias.normal(0.0, 0.02)
    turn_scale = 1.0 + rng_bias.normal(0.0, 0.04)
    turn_bias = rng_bias.normal(0.0, 0.01)
    gyro_bias = rng_bias.normal(0.0, 0.004, size=3)
    accel_bias = rng_bias.normal(0.0, 0.05, size=3)
    step_odom = round(_RATE_HZ / 50.0)
    ox = oy = oyaw = 0.0
    last_t = 0.0
    pose_cov = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]).reshape(-1)
    twist_cov = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 2e-3]).reshape(-1)
    odom_final = (0.0, 0.0)
    for i in range(0, truth["t"].shape[0], step_odom):
        ts = float(truth["t"][i])
        slip = 1.0 + 0.03 * rng_odom.standard_normal()
        v_m = float(truth["v"][i]) * speed_scale * slip + 0.01 * rng_odom.standard_normal()
        w_m = (float(truth["w"][i]) * turn_scale + turn_bias
               + 0.01 * rng_odom.standard_normal())
        dt = ts - last_t
        oyaw += w_m * dt
        ox += v_m * math.cos(oyaw) * dt
        oy += v_m * math.sin(oyaw) * dt
        last_t = ts
        stamp = START_NS + round(ts * 1e9)
        msg = t["nav_msgs/msg/Odometry"](
            header=msgs.header(stamp, "odom"), child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=msgs.pose(ox, oy, oyaw),
                                                          covariance=pose_cov),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=msgs.vec(v_m, 0.0, 0.0),
                                                   angular=msgs.vec(0.0, 0.0, w_m)),
                covariance=twist_cov))
        delay = round(abs(rng_delay.normal(0.003, 0.001)) * 1e9)
        events.append((stamp + delay, "/odom", msg))
        gt = t["geometry_msgs/msg/PoseStamped"](
            header=msgs.header(stamp, "odom"),
            pose=msgs.pose(float(truth["x"][i]), float(truth["y"][i]), float(truth["yaw"][i])))
        events.append((stamp, "/ground_truth/pose", gt))
        odom_final = (ox - float(truth["x"][i]), oy - float(truth["y"][i]))
    # The IMU (level, so its axes are the body's; the lever arm adds ω × (ω × r) and α × r).
    step_imu = round(_RATE_HZ / 100.0)
    yaw_drift = 0.0
    rx, ry = IMU_IN_BASE_M[0], IMU_IN_BASE_M[1]
    dw = np.gradient(truth["w"], 1.0 / _RATE_HZ)
    for i in range(0, truth["t"].shape[0], step_imu):
        ts = float(truth["t"][i])
        yaw_drift += rng_drift.normal(0.0, 2e-4)
        w = float(truth["w"][i])
        a_fwd = float(truth["dv"][i])
        a_lat = float(truth["v"][i]) * w
        # acceleration of the IMU's point: the base's plus α × r + ω × (ω × r) (planar).
        ax = a_fwd - float(dw[i]) * ry - w * w * rx
        ay = a_lat + float(dw[i]) * rx - w * w * ry
        acc = np.array([ax, ay, GRAVITY_M_S2]) + accel_bias + rng_imu.normal(0, 0.05, 3)
        gyro = np.array([0.0, 0.0, w]) + gyro_bias + rng_imu.normal(0, 0.01, 3)
        yaw_m = float(truth["yaw"][i]) + yaw_drift + rng_imu.normal(0, 0.01)
        roll_m, pitch_m = rng_imu.normal(0, 0.005, 2)
        cr, sr = math.cos(roll_m / 2), math.sin(roll_m / 2)
        cp, sp = math.cos(pitch_m / 2), math.sin(pitch_m / 2)
        cy, sy = math.cos(yaw_m / 2), math.sin(yaw_m / 2)
        q = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
             cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)
        stamp = START_NS + round(ts * 1e9)
        msg = t["sensor_msgs/msg/Imu"](
            header=msgs.header(stamp, "imu_link"), orientation=msgs.quat(q),
            orientation_covariance=np.diag([1e-4, 1e-4, 4e-4]).reshape(-1),
            angular_velocity=msgs.vec(*(float(v) for v in gyro)),
            angular_velocity_covariance=np.diag([1e-4] * 3).reshape(-1),
            linear_acceleration=msgs.vec(*(float(v) for v in acc)),
            linear_acceleration_covariance=np.diag([2.5e-3] * 3).reshape(-1))
        delay = round(abs(rng_delay.normal(0.002, 0.0005)) * 1e9)
        events.append((stamp + delay, "/imu/data", msg))
    events.sort(key=lambda e: e[0])
    with writer:
        for topic, msgtype in LOCALIZATION_TOPICS.items():
            writer.add_topic(topic, msgtype, latched=topic == "/tf_static")
        for log_ns, topic, msg in events:
            writer.write(topic, log_ns, msg)
            counts[topic] += 1
    return LocalizationSimSummary(path=out_path, duration_s=duration_s, seed=seed,
                                  message_counts=counts,
                                  odometry_final_error_m=math.hypot(*odom_final))
