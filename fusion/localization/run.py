"""A recording replayed through one localization node: TF fed as it arrives, the node's timer
ticking on the recording's clock, every published estimate handed back."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fusion.errors import FusionError
from fusion.localization.geometry import rot_from_quat
from fusion.localization.measurements import RigidTransform
from fusion.localization.node import FilteredState, LocalizationNode
from fusion.localization.params import LocalizationConfig, SensorConfig
from replay.errors import TransformError
from replay.sources.recording import Recording
from replay.tf import StaticTransform, TransformBuffer

__all__ = [
    "MSGTYPES",
    "LocalizeResult",
    "RawOdometry",
    "localize_recording",
    "parse_static_tf",
]

MSGTYPES: dict[str, tuple[str, ...]] = {
    "odom": ("nav_msgs/msg/Odometry",),
    "imu": ("sensor_msgs/msg/Imu",),
    "pose": ("geometry_msgs/msg/PoseWithCovarianceStamped",),
    "twist": ("geometry_msgs/msg/TwistWithCovarianceStamped",),
}


@dataclass(frozen=True, slots=True, kw_only=True)
class RawOdometry:
    """An odometry input's own poses, for comparison with the fused ones."""

    topic: str
    stamps_ns: list[int]
    positions_m: list[tuple[float, float, float]]
    rotations_xyzw: list[tuple[float, float, float, float]]


@dataclass(slots=True, kw_only=True)
class LocalizeResult:
    states: list[FilteredState]
    raw_odometry: dict[str, RawOdometry]
    duration_s: float
    received: int
    measurements: int
    dropped_old: int
    bad_covariance: int
    rejected: int
    missing_tf: dict[str, str] = field(default_factory=dict)

    @property
    def final(self) -> FilteredState | None:
        return self.states[-1] if self.states else None


def parse_static_tf(text: str) -> StaticTransform:
    """``"x y z yaw pitch roll parent child"`` or ``"x y z qx qy qz qw parent child"`` (the
    argument order of ``static_transform_publisher``)."""
    parts = text.split()
    if len(parts) not in (8, 9):
        raise FusionError(
            f"--static-tf {text!r}: expected 'x y z yaw pitch roll parent child' or "
            "'x y z qx qy qz qw parent child'"
        )
    try:
        nums = [float(p) for p in parts[:-2]]
    except ValueError as err:
        raise FusionError(f"--static-tf {text!r}: {err}") from err
    if not all(math.isfinite(v) for v in nums):
        raise FusionError(f"--static-tf {text!r}: values must be finite")
    parent, child = parts[-2].lstrip("/"), parts[-1].lstrip("/")
    if len(nums) == 6:
        yaw, pitch, roll = nums[3:6]
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        quat = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)
    else:
        n = math.sqrt(sum(v * v for v in nums[3:7]))
        if n == 0.0:
            raise FusionError(f"--static-tf {text!r}: the quaternion is zero")
        quat = (nums[3] / n, nums[4] / n, nums[5] / n, nums[6] / n)
    return StaticTransform(parent=parent, child=child, translation_m=(nums[0], nums[1], nums[2]),
                           rotation_xyzw=quat)


def check_topics(recording: Recording, config: LocalizationConfig, *, label: str) -> None:
    """Every configured input is a topic of the recording with the message type it needs."""
    topics = {t.name: t.msgtype for t in recording.topics}
    for sensor in config.sensors:
        msgtype = topics.get(sensor.topic)
        if msgtype is None:
            near = ", ".join(sorted(topics)[:10])
            raise FusionError(
                f"{sensor.name}: topic {sensor.topic!r} is not in {label} (topics: {near})"
            )
        wanted = MSGTYPES[sensor.kind]
        if msgtype.replace("/msg/", "/") not in {w.replace("/msg/", "/") for w in wanted}:
            raise FusionError(
                f"{sensor.name}: topic {sensor.topic!r} in {label} is {msgtype}, a {sensor.kind} "
                f"input needs {wanted[0]}"
            )


class _Lookup:
    """TF lookups for the preparer: the nearest sample beyond an edge's data (the reference
    falls back to the latest transform), cached while the tree is static."""

    def __init__(self, buffer: TransformBuffer) -> None:
        self.buffer = buffer
        self.cache: dict[tuple[str, str], RigidTransform | None] = {}
        self.dynamic = False

    def __call__(self, target: str, source: str, stamp_ns: int) -> RigidTransform | None:
        key = (target, source)
        if not self.dynamic and key in self.cache:
            return self.cache[key]
        try:
            t = self.buffer.lookup(target, source, stamp_ns)
        except TransformError:
            found: RigidTransform | None = None
        else:
            found = (rot_from_quat(*t.rotation_xyzw), np.array(t.translation_m, dtype=np.float64))
        if not self.dynamic:
            self.cache[key] = found
        return found


def localize_recording(
    recording: Recording,
    config: LocalizationConfig,
    *,
    static_transforms: Sequence[StaticTransform] = (),
    tf_topics: Sequence[str] = ("/tf", "/tf_static"),
    on_progress: Callable[[int], None] | None = None,
    end_ns: int | None = None,
) -> LocalizeResult:
    """Replay ``recording`` (up to log time ``end_ns``, exclusive) through a node built from
    ``config``; returns what it published."""
    buffer = TransformBuffer(static=static_transforms, extrapolation_tolerance_ns=10**18)
    lookup = _Lookup(buffer)
    node = LocalizationNode(config, lookup)
    by_topic: dict[str, list[SensorConfig]] = {}
    for s in config.sensors:
        by_topic.setdefault(s.topic, []).append(s)
    present = {t.name for t in recording.topics}
    tf_wanted = [t for t in tf_topics if t in present]
    raw: dict[str, RawOdometry] = {
        s.topic: RawOdometry(topic=s.topic, stamps_ns=[], positions_m=[], rotations_xyzw=[])
        for s in config.sensors if s.kind == "odom"
    }
    period_ns = round(1e9 / config.frequency_hz)
    states: list[FilteredState] = []
    next_tick = 0
    first_ns: int | None = None
    last_ns = 0
    for msg in recording.messages([*by_topic, *tf_wanted], end=end_ns):
        t = msg.log_time_ns
        if first_ns is None:
            first_ns = t
            next_tick = t + period_ns
        while t > next_tick:
            out = node.tick(next_tick)
            if out is not None:
                states.append(out)
            next_tick += period_ns
        last_ns = t
        if msg.topic in tf_wanted:
            static = msg.topic.rstrip("/").endswith("tf_static")
            buffer.feed(msg, static=static)
            if not static:
                lookup.dynamic = True
            continue
        for sensor in by_topic[msg.topic]:
            node.receive(sensor, msg.data)
        odo = raw.get(msg.topic)
        if odo is not None:
            p = msg.data.pose.pose
            odo.stamps_ns.append(msg.stamp_ns if msg.stamp_ns is not None else t)
            odo.positions_m.append((float(p.position.x), float(p.position.y),
                                    float(p.position.z)))
            q = p.orientation
            odo.rotations_xyzw.append((float(q.x), float(q.y), float(q.z), float(q.w)))
        if on_progress is not None:
            on_progress(t)
    if first_ns is not None:
        out = node.tick(last_ns)
        if out is not None:
            states.append(out)
    duration = 0.0 if first_ns is None else (last_ns - first_ns) * 1e-9
    return LocalizeResult(
        states=states,
        raw_odometry=raw,
        duration_s=duration,
        received=node.counts.received,
        measurements=node.counts.measurements,
        dropped_old=node.preparer.dropped_old,
        bad_covariance=node.counts.bad_covariance,
        rejected=node.filter.rejected,
        missing_tf=dict(node.preparer.dropped_no_tf),
    )

