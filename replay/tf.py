"""A transform buffer fed from ``/tf``, ``/tf_static`` and configured static transforms.

:class:`TransformBuffer` keeps, per child frame, its parent and either one static transform or a
time-ordered history of dynamic samples. ``lookup(target, source, time_ns)`` walks the tree up to
the common ancestor, interpolates every dynamic edge (linear in translation, slerp in rotation)
and returns the :class:`Transform` that maps points in ``source`` into ``target``
(``points_in_target = T.apply(points_in_source)``), the ``tf2`` convention.

Memory is bounded: a dynamic edge keeps only the samples of the last ``cache_ns`` behind its newest
sample (plus the one sample just before that boundary, so that every lookup inside the window
still interpolates). A lookup outside an edge's data by more than ``extrapolation_tolerance_ns``
raises :class:`~replay.errors.TransformError` naming the frames, the time and the available range;
within the tolerance the nearest sample is held (no linear extrapolation).
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from replay.errors import TransformError

if TYPE_CHECKING:
    from replay.products import Pose
    from replay.sources.base import Message

__all__ = ["StaticTransform", "Transform", "TransformBuffer", "normalize_frame"]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

DEFAULT_CACHE_NS = 10_000_000_000


def normalize_frame(frame_id: str) -> str:
    """Frame ids are compared without a leading ``/`` (ROS1 ``/base_link`` == ``base_link``)."""
    return frame_id.lstrip("/")


def _normalize_quat(q: Quat) -> Quat:
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-12:
        raise TransformError(f"invalid rotation quaternion {q!r} (norm {n})")
    return (x / n, y / n, z / n, w / n)


def _qmul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _qrot(q: Quat, v: Vec3) -> Vec3:
    # v' = v + 2 w (u × v) + 2 u × (u × v), u = (x, y, z)
    x, y, z, w = q
    vx, vy, vz = v
    cx = y * vz - z * vy
    cy = z * vx - x * vz
    cz = x * vy - y * vx
    ccx = y * cz - z * cy
    ccy = z * cx - x * cz
    ccz = x * cy - y * cx
    return (vx + 2.0 * (w * cx + ccx), vy + 2.0 * (w * cy + ccy), vz + 2.0 * (w * cz + ccz))


def _slerp(q0: Quat, q1: Quat, alpha: float) -> Quat:
    """Shortest-path spherical interpolation between unit quaternions."""
    dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if dot < 0.0:
        q1 = (-q1[0], -q1[1], -q1[2], -q1[3])
        dot = -dot
    if dot > 0.9999995:
        # Nearly identical: normalised lerp is exact to rounding here.
        q = tuple(a + alpha * (b - a) for a, b in zip(q0, q1, strict=True))
        return _normalize_quat((q[0], q[1], q[2], q[3]))
    theta = math.acos(min(dot, 1.0))
    sin_theta = math.sin(theta)
    w0 = math.sin((1.0 - alpha) * theta) / sin_theta
    w1 = math.sin(alpha * theta) / sin_theta
    return (
        w0 * q0[0] + w1 * q1[0],
        w0 * q0[1] + w1 * q1[1],
        w0 * q0[2] + w1 * q1[2],
        w0 * q0[3] + w1 * q1[3],
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Transform:
    """A rigid transform: ``p_out = R(rotation_xyzw) · p_in + translation_m``.

    Returned by :meth:`TransformBuffer.lookup` as the pose of the source frame in the target frame.
    Compose with ``@``: ``(a @ b).apply(p) == a.apply(b.apply(p))``.
    """

    translation_m: Vec3 = (0.0, 0.0, 0.0)
    rotation_xyzw: Quat = (0.0, 0.0, 0.0, 1.0)

    @classmethod
    def identity(cls) -> Transform:
        return cls()

    @classmethod
    def from_matrix(cls, matrix: npt.ArrayLike) -> Transform:
        """From a ``(4, 4)`` homogeneous matrix whose upper-left block is a rotation."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise TransformError(f"a transform matrix must be 4×4, got shape {m.shape}")
        r = m[:3, :3]
        # Shepperd's method: pick the largest diagonal combination for stability.
        trace = float(r[0, 0] + r[1, 1] + r[2, 2])
        if trace > 0.0:
            s = 2.0 * math.sqrt(trace + 1.0)
            q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            q = (s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s)
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            q = ((r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s)
        else:
            s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            q = ((r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s)
        quat = _normalize_quat((float(q[0]), float(q[1]), float(q[2]), float(q[3])))
        translation = (float(m[0, 3]), float(m[1, 3]), float(m[2, 3]))
        return cls(translation_m=translation, rotation_xyzw=quat)

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """The ``(4, 4) float64`` homogeneous matrix."""
        x, y, z, w = self.rotation_xyzw
        m = np.eye(4, dtype=np.float64)
        m[0, 0] = 1 - 2 * (y * y + z * z)
        m[0, 1] = 2 * (x * y - z * w)
        m[0, 2] = 2 * (x * z + y * w)
        m[1, 0] = 2 * (x * y + z * w)
        m[1, 1] = 1 - 2 * (x * x + z * z)
        m[1, 2] = 2 * (y * z - x * w)
        m[2, 0] = 2 * (x * z - y * w)
        m[2, 1] = 2 * (y * z + x * w)
        m[2, 2] = 1 - 2 * (x * x + y * y)
        m[:3, 3] = self.translation_m
        return m

    def apply(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Transform ``(N, 3)`` points (or one ``(3,)`` point); returns ``float64``."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise TransformError(f"points must have shape (N, 3) or (3,), got {p.shape}")
        m = self.matrix
        out: npt.NDArray[np.float64] = p @ m[:3, :3].T + m[:3, 3]
        return out

    def inverse(self) -> Transform:
        x, y, z, w = self.rotation_xyzw
        q_inv = (-x, -y, -z, w)
        tx, ty, tz = _qrot(q_inv, self.translation_m)
        return Transform(translation_m=(-tx, -ty, -tz), rotation_xyzw=q_inv)

    def __matmul__(self, other: Transform) -> Transform:
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        rx, ry, rz = _qrot(self.rotation_xyzw, other.translation_m)
        tx, ty, tz = self.translation_m
        return Transform(
            translation_m=(tx + rx, ty + ry, tz + rz),
            rotation_xyzw=_normalize_quat(_qmul(self.rotation_xyzw, other.rotation_xyzw)),
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class StaticTransform:
    """A static transform given in configuration: the pose of ``child`` in ``parent``."""

    parent: str
    child: str
    translation_m: Vec3
    rotation_xyzw: Quat


class _Edge:
    """The link from one child frame to its parent: static, or a history of samples."""

    __slots__ = ("parent", "quats", "stamps_ns", "static", "translations")

    def __init__(self, parent: str, static: Transform | None) -> None:
        self.parent = parent
        self.static = static
        self.stamps_ns: list[int] = []
        self.translations: list[Vec3] = []
        self.quats: list[Quat] = []


def _stamp_ns(stamp: Any) -> int:
    sec = getattr(stamp, "sec", None)
    if sec is None:  # old ROS1 style genpy Time
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    return int(sec) * 1_000_000_000 + int(stamp.nanosec)


class TransformBuffer:
    """The TF tree over time. Implements :class:`replay.module.TransformLookup`.

    Args:
        static: static transforms from configuration (valid at any time).
        cache_ns: how far behind its newest sample a dynamic edge keeps history.
        extrapolation_tolerance_ns: how far outside an edge's data a lookup may go (the nearest
            sample is held); further raises :class:`~replay.errors.TransformError`.
    """

    def __init__(
        self,
        *,
        static: Iterable[StaticTransform] = (),
        cache_ns: int = DEFAULT_CACHE_NS,
        extrapolation_tolerance_ns: int = 0,
    ) -> None:
        if cache_ns <= 0:
            raise TransformError(f"cache_ns must be positive, got {cache_ns}")
        if extrapolation_tolerance_ns < 0:
            raise TransformError(
                f"extrapolation_tolerance_ns must be >= 0, got {extrapolation_tolerance_ns}"
            )
        self.cache_ns = cache_ns
        self.extrapolation_tolerance_ns = extrapolation_tolerance_ns
        self._edges: dict[str, _Edge] = {}
        for st in static:
            self.add(
                st.parent, st.child, 0, st.translation_m, st.rotation_xyzw, static=True
            )

    # ------------------------------------------------------------------ filling
    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        translation: Iterable[float],
        rotation_xyzw: Iterable[float],
        *,
        static: bool = False,
    ) -> None:
        """Add the pose of ``child`` in ``parent`` at ``stamp_ns`` (ignored when ``static``).

        A child has one parent: a sample naming another parent replaces the child's edge (the
        newest tree wins, as in tf2).
        """
        parent = normalize_frame(parent)
        child = normalize_frame(child)
        if not parent or not child:
            raise TransformError(f"empty frame id in transform {parent!r} -> {child!r}")
        if parent == child:
            raise TransformError(f"transform from frame {child!r} to itself")
        tx, ty, tz = (float(v) for v in translation)
        qx, qy, qz, qw = (float(v) for v in rotation_xyzw)
        t: Vec3 = (tx, ty, tz)
        q = _normalize_quat((qx, qy, qz, qw))
        if not all(math.isfinite(v) for v in t):
            raise TransformError(f"non-finite translation {t!r} for {parent!r} -> {child!r}")
        edge = self._edges.get(child)
        if static:
            self._edges[child] = _Edge(parent, Transform(translation_m=t, rotation_xyzw=q))
            return
        if edge is None or edge.parent != parent or edge.static is not None:
            edge = _Edge(parent, None)
            self._edges[child] = edge
        stamps = edge.stamps_ns
        if not stamps or stamp_ns > stamps[-1]:
            stamps.append(stamp_ns)
            edge.translations.append(t)
            edge.quats.append(q)
        else:
            i = bisect_left(stamps, stamp_ns)
            if i < len(stamps) and stamps[i] == stamp_ns:  # same stamp: newest value wins
                edge.translations[i] = t
                edge.quats[i] = q
            else:
                stamps.insert(i, stamp_ns)
                edge.translations.insert(i, t)
                edge.quats.insert(i, q)
        # Keep the last sample at or before (newest - cache_ns), drop everything older.
        if len(stamps) > 2 and stamps[1] <= stamps[-1] - self.cache_ns:
            k = bisect_right(stamps, stamps[-1] - self.cache_ns) - 1
            del stamps[:k]
            del edge.translations[:k]
            del edge.quats[:k]

    def feed(self, message: Message, *, static: bool | None = None) -> int:
        """Add every transform of a ``tf2_msgs/msg/TFMessage`` (or ROS1 ``tf/tfMessage``).

        ``static`` defaults to whether the topic is a ``tf_static`` topic. Returns the number of
        transforms added.
        """
        if static is None:
            static = message.topic.rstrip("/").endswith("tf_static")
        try:
            transforms = message.data.transforms
        except AttributeError as err:
            raise TransformError(
                f"message on {message.topic!r} ({message.msgtype}) holds no transforms"
            ) from err
        for ts in transforms:
            tr = ts.transform.translation
            rot = ts.transform.rotation
            self.add(
                ts.header.frame_id,
                ts.child_frame_id,
                _stamp_ns(ts.header.stamp),
                (tr.x, tr.y, tr.z),
                (rot.x, rot.y, rot.z, rot.w),
                static=static,
            )
        return len(transforms)

    # ------------------------------------------------------------------ queries
    @property
    def frames(self) -> frozenset[str]:
        """Every frame named so far (children and parents)."""
        return frozenset(self._edges) | frozenset(e.parent for e in self._edges.values())

    def parent_of(self, frame: str) -> str | None:
        edge = self._edges.get(normalize_frame(frame))
        return None if edge is None else edge.parent

    def time_range_ns(self, child: str) -> tuple[int, int] | None:
        """The stamps held for the edge above ``child``; ``None`` for static or unknown edges."""
        edge = self._edges.get(normalize_frame(child))
        if edge is None or edge.static is not None or not edge.stamps_ns:
            return None
        return edge.stamps_ns[0], edge.stamps_ns[-1]

    def can_transform(self, target: str, source: str, time_ns: int) -> bool:
        try:
            self.lookup(target, source, time_ns)
        except TransformError:
            return False
        return True

    def lookup(self, target: str, source: str, time_ns: int) -> Transform:
        """The pose of ``source`` in ``target`` at ``time_ns``: maps source points to target."""
        target = normalize_frame(target)
        source = normalize_frame(source)
        if target == source:
            return Transform()
        known = self.frames
        for frame in (target, source):
            if frame not in known:
                shown = ", ".join(sorted(known)[:12]) or "none"
                raise TransformError(
                    f"cannot look up {source!r} in {target!r} at {_fmt_ns(time_ns)}: "
                    f"frame {frame!r} is unknown (known frames: {shown})"
                )
        source_chain = self._chain(source)
        target_chain = self._chain(target)
        target_set = {f: i for i, f in enumerate(target_chain)}
        common = next((f for f in source_chain if f in target_set), None)
        if common is None:
            raise TransformError(
                f"cannot look up {source!r} in {target!r} at {_fmt_ns(time_ns)}: no path "
                f"(root of {source!r} is {source_chain[-1]!r}, of {target!r} is "
                f"{target_chain[-1]!r})"
            )
        ctx = (target, source)
        t_common_source = Transform()
        for frame in source_chain[: source_chain.index(common)]:
            t_common_source = self._edge_at(frame, time_ns, ctx) @ t_common_source
        t_common_target = Transform()
        for frame in target_chain[: target_set[common]]:
            t_common_target = self._edge_at(frame, time_ns, ctx) @ t_common_target
        return t_common_target.inverse() @ t_common_source

    def lookup_pose(self, target: str, source: str, time_ns: int) -> Pose:
        """:meth:`lookup` as a :class:`replay.products.Pose` of ``source`` in ``target``."""
        from replay.products import Pose

        t = self.lookup(target, source, time_ns)
        return Pose(
            stamp_ns=time_ns,
            frame_id=normalize_frame(target),
            child_frame_id=normalize_frame(source),
            translation_m=t.translation_m,
            rotation_xyzw=t.rotation_xyzw,
        )

    # ------------------------------------------------------------------ internals
    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root."""
        chain = [frame]
        seen = {frame}
        edge = self._edges.get(frame)
        while edge is not None:
            frame = edge.parent
            if frame in seen:
                raise TransformError(f"the TF tree has a loop through {frame!r}")
            chain.append(frame)
            seen.add(frame)
            edge = self._edges.get(frame)
        return chain

    def _edge_at(self, child: str, time_ns: int, ctx: tuple[str, str]) -> Transform:
        """The pose of ``child`` in its parent at ``time_ns``."""
        edge = self._edges[child]
        if edge.static is not None:
            return edge.static
        stamps = edge.stamps_ns
        i = bisect_left(stamps, time_ns)
        if i < len(stamps) and stamps[i] == time_ns:
            return Transform(translation_m=edge.translations[i], rotation_xyzw=edge.quats[i])
        if i == 0 or i == len(stamps):
            gap = stamps[0] - time_ns if i == 0 else time_ns - stamps[-1]
            if gap > self.extrapolation_tolerance_ns:
                direction = "past" if i == 0 else "future"
                raise TransformError(
                    f"cannot look up {ctx[1]!r} in {ctx[0]!r} at {_fmt_ns(time_ns)}: "
                    f"extrapolation into the {direction} by {gap / 1e6:.3f} ms on "
                    f"{edge.parent!r} -> {child!r}, which has data from {_fmt_ns(stamps[0])} "
                    f"to {_fmt_ns(stamps[-1])} (tolerance "
                    f"{self.extrapolation_tolerance_ns / 1e6:.3f} ms)"
                )
            j = 0 if i == 0 else len(stamps) - 1
            return Transform(translation_m=edge.translations[j], rotation_xyzw=edge.quats[j])
        s0, s1 = stamps[i - 1], stamps[i]
        alpha = (time_ns - s0) / (s1 - s0)
        t0, t1 = edge.translations[i - 1], edge.translations[i]
        return Transform(
            translation_m=(
                t0[0] + alpha * (t1[0] - t0[0]),
                t0[1] + alpha * (t1[1] - t0[1]),
                t0[2] + alpha * (t1[2] - t0[2]),
            ),
            rotation_xyzw=_slerp(edge.quats[i - 1], edge.quats[i], alpha),
        )


def _fmt_ns(t_ns: int) -> str:
    return f"t={t_ns / 1e9:.9f} s"
