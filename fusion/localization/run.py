"""A recording replayed through one localization node: TF fed as it arrives, the node's timer
ticking on the recording's clock, every published estimate handed back."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError
from fusion.localization.geometry import rot_from_quat
from fusion.localization.measurements import RigidTransform
from fusion.localization.node import FilteredState, LocalizationNode
from fusion.localization.params import LocalizationConfig, SensorConfig
from replay.errors import TransformError
from replay.sources.base import Message
from replay.sources.columns import Columns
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


_KIND_OF = {w.replace("/msg/", "/"): kind for kind, ws in MSGTYPES.items() for w in ws}


def _column_order(recording: Recording, topics: list[str], tf_topics: list[str],
                  end_ns: int | None) -> npt.NDArray[np.int64] | None:
    """For every message of ``messages([*topics, *tf_topics])``, the index of its topic in
    that list, from the recording's index; ``None`` where the input topics cannot be read as
    columns (JSON/protobuf, a type without a columnar plan, an unknown message order)."""
    if not topics:
        return None
    for name in topics:
        msgtype = recording.topic(name).msgtype.replace("/msg/", "/")
        if msgtype not in _KIND_OF or not recording.reads_columns(name):
            return None
    every = [*topics, *tf_topics]
    ranks = recording.message_ranks(every, None, end_ns)
    if ranks is None:
        return None
    total = sum(len(r) for r in ranks.values())
    source = np.full(total, -1, np.int64)
    for i, name in enumerate(every):
        source[ranks[name]] = i
    if (source < 0).any():
        return None
    return source


class _Row:
    """One message of a columnar batch, as the values the node takes."""

    __slots__ = ("imu", "log_time_ns", "orientation_xyzw", "position_m", "stamp_ns", "values")

    def __init__(self, *, imu: bool, log_time_ns: int, stamp_ns: int, values: tuple[Any, ...],
                 position_m: tuple[float, float, float] | None,
                 orientation_xyzw: tuple[float, float, float, float] | None) -> None:
        self.imu = imu
        self.log_time_ns = log_time_ns
        self.stamp_ns = stamp_ns
        self.values = values
        self.position_m = position_m
        self.orientation_xyzw = orientation_xyzw

    def deliver(self, node: LocalizationNode, sensor: SensorConfig) -> None:
        v = self.values
        if self.imu:
            node.receive_imu(sensor, stamp_ns=self.stamp_ns, frame_id=v[0],
                             orientation_xyzw=v[1], orientation_covariance=v[2],
                             angular_velocity=v[3], angular_velocity_covariance=v[4],
                             linear_acceleration=v[5], linear_acceleration_covariance=v[6])
        else:
            node.receive_pose_twist(sensor, stamp_ns=self.stamp_ns, frame_id=v[0],
                                    child_frame_id=v[1], position_m=self.position_m,
                                    orientation_xyzw=self.orientation_xyzw,
                                    pose_covariance=v[2], linear_m_s=v[3], angular_rad_s=v[4],
                                    twist_covariance=v[5])


def _f64(cols: Columns, path: str) -> npt.NDArray[np.float64]:
    return np.asarray(cols[path], dtype=np.float64)


def _vectors(cols: Columns, path: str, axes: str) -> list[Any]:
    """The rows of the columns ``path.x``, ``path.y``, ... as tuples of floats."""
    return list(zip(*(_f64(cols, f"{path}.{a}").tolist() for a in axes), strict=True))


def _rows(cols: Columns, kind: str) -> list[_Row]:
    """A batch's messages as :class:`_Row` (columns read once per batch, no message objects;
    covariances are rows of the batch's array)."""
    n = len(cols)
    times = cols.log_time_ns.tolist()
    stamps = cols.stamp_ns.tolist()
    frames = cols["header.frame_id"].to_list()
    if kind == "imu":
        quats = _vectors(cols, "orientation", "xyzw")
        ori = _f64(cols, "orientation_covariance")
        gyro = _vectors(cols, "angular_velocity", "xyz")
        gyro_cov = _f64(cols, "angular_velocity_covariance")
        acc = _vectors(cols, "linear_acceleration", "xyz")
        acc_cov = _f64(cols, "linear_acceleration_covariance")
        return [_Row(imu=True, log_time_ns=times[i], stamp_ns=stamps[i], position_m=None,
                     orientation_xyzw=None,
                     values=(frames[i], quats[i], ori[i], gyro[i], gyro_cov[i], acc[i],
                             acc_cov[i]))
                for i in range(n)]
    children = cols["child_frame_id"].to_list() if kind == "odom" else [""] * n
    none: list[Any] = [None] * n
    positions, quats, pose_cov = none, none, none
    linear, angular, twist_cov = none, none, none
    if kind in ("odom", "pose"):
        positions = _vectors(cols, "pose.pose.position", "xyz")
        quats = _vectors(cols, "pose.pose.orientation", "xyzw")
        pose_cov = list(_f64(cols, "pose.covariance"))
    if kind in ("odom", "twist"):
        linear = _vectors(cols, "twist.twist.linear", "xyz")
        angular = _vectors(cols, "twist.twist.angular", "xyz")
        twist_cov = list(_f64(cols, "twist.covariance"))
    return [_Row(imu=False, log_time_ns=times[i], stamp_ns=stamps[i], position_m=positions[i],
                 orientation_xyzw=quats[i],
                 values=(frames[i], children[i], pose_cov[i], linear[i], angular[i],
                         twist_cov[i]))
            for i in range(n)]


def _column_events(
    recording: Recording, topics: list[str], tf_topics: list[str],
    order: npt.NDArray[np.int64], end_ns: int | None,
) -> Iterator[tuple[int, str, Message | None, _Row | None]]:
    """The input topics' messages from their columnar batches and the TF topics' message by
    message, in the order ``order`` gives (that of :meth:`Recording.messages`)."""
    kinds = [_KIND_OF[recording.topic(t).msgtype.replace("/msg/", "/")] for t in topics]
    batches = [recording.batches(t, None, end_ns) for t in topics]
    pending: list[list[_Row]] = [[] for _ in topics]
    at = [0] * len(topics)
    tf_messages = recording.messages(tf_topics, end=end_ns) if tf_topics else iter(())
    count = len(topics)
    for index in order.tolist():
        if index >= count:
            msg = next(tf_messages)
            yield msg.log_time_ns, msg.topic, msg, None
            continue
        rows = pending[index]
        j = at[index]
        if j == len(rows):
            cols = next(batches[index])
            rows = pending[index] = _rows(cols, kinds[index])
            j = 0
        at[index] = j + 1
        row = rows[j]
        yield row.log_time_ns, topics[index], None, row


def localize_recording(
    recording: Recording,
    config: LocalizationConfig,
    *,
    static_transforms: Sequence[StaticTransform] = (),
    tf_topics: Sequence[str] = ("/tf", "/tf_static"),
    on_progress: Callable[[int], None] | None = None,
    end_ns: int | None = None,
    columns: bool = True,
) -> LocalizeResult:
    """Replay ``recording`` (up to log time ``end_ns``, exclusive) through a node built from
    ``config``; returns what it published.

    With ``columns`` (the default) the input topics are read as columnar batches where the
    recording can (:meth:`~replay.sources.recording.Recording.batches`: ROS1 and CDR topics
    whose message order the index tells), merged with the TF topics in exactly the order of
    :meth:`~replay.sources.recording.Recording.messages`; else, and for other recordings,
    message by message. Both give the same result."""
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
    events: Iterator[tuple[int, str, Message | None, _Row | None]]
    order = _column_order(recording, [*by_topic], tf_wanted, end_ns) if columns else None
    if order is None:
        events = ((m.log_time_ns, m.topic, m, None)
                  for m in recording.messages([*by_topic, *tf_wanted], end=end_ns))
    else:
        events = _column_events(recording, [*by_topic], tf_wanted, order, end_ns)
    for t, topic, msg, row in events:
        if first_ns is None:
            first_ns = t
            next_tick = t + period_ns
        while t > next_tick:
            out = node.tick(next_tick)
            if out is not None:
                states.append(out)
            next_tick += period_ns
        last_ns = t
        if msg is not None and topic in tf_wanted:
            static = topic.rstrip("/").endswith("tf_static")
            buffer.feed(msg, static=static)
            if not static:
                lookup.dynamic = True
            continue
        odo = raw.get(topic)
        if msg is not None:
            for sensor in by_topic[topic]:
                node.receive(sensor, msg.data)
            if odo is not None:
                p = msg.data.pose.pose
                odo.stamps_ns.append(msg.stamp_ns if msg.stamp_ns is not None else t)
                odo.positions_m.append((float(p.position.x), float(p.position.y),
                                        float(p.position.z)))
                q = p.orientation
                odo.rotations_xyzw.append((float(q.x), float(q.y), float(q.z), float(q.w)))
        elif row is not None:
            for sensor in by_topic[topic]:
                row.deliver(node, sensor)
            if odo is not None and row.position_m is not None and row.orientation_xyzw:
                odo.stamps_ns.append(row.stamp_ns)
                odo.positions_m.append(row.position_m)
                odo.rotations_xyzw.append(row.orientation_xyzw)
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

