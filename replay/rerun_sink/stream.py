"""The recording stream with its timelines, TF frames and row buffers, and the entity paths.

:class:`SinkStream` is what the message and product converters draw on; the sink and its scoped
views share one.
"""

from __future__ import annotations

import functools
import math
import sys
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from replay.errors import ReplayError
from replay.sources.base import Message

__all__ = [
    "GRID_UNKNOWN_GREY",
    "LIVE_SERIES_FLUSH_ROWS",
    "ROOT_FRAME",
    "SERIES_FLUSH_ROWS",
    "TIMELINE_FRAME",
    "TIMELINE_LOG_TIME",
    "TIMELINE_MODES",
    "TIMELINE_STAMP",
    "RerunSinkError",
    "SinkStream",
    "Times",
    "escape_path",
    "frame_entity",
    "join_path",
    "strips_array",
    "topic_entity",
    "viewer_executable",
]

TIMELINE_LOG_TIME = "log_time"
TIMELINE_STAMP = "stamp"
TIMELINE_FRAME = "frame"
TIMELINE_MODES = ("both", "log", "stamp")
"""``--timeline``: raw messages and products on ``log_time`` and ``stamp``, or on one of them."""
SERIES_FLUSH_ROWS = 4096
"""Buffered rows per entity before they are sent with ``send_columns`` (file only)."""
BATCH_FLUSH_BYTES = 1 << 20
"""Buffered array bytes per entity (scans, clouds, cones) before they are sent (file only)."""
LIVE_SERIES_FLUSH_ROWS = 32
"""The same with a live viewer, so that plots follow the replay."""

ROOT_FRAME = "tf#/"
"""Rerun's implicit frame of the entity root: tree roots of the TF forest hang below it."""

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

_CONE_SEGMENTS = 16
TRAJECTORY = "trajectory"
"""The child entity of a pose topic that holds its path (one segment per message)."""
_TRAIL_COLOR = (255, 190, 40)
FRAME_AXES_M = 0.2
"""Length of the axes drawn for every TF frame."""
TF_PATH_MIN_M = 0.01
"""A dynamic TF frame's path is drawn once it has moved this far from where it started."""
SERIES_COLORS: tuple[tuple[int, int, int], ...] = (
    (230, 75, 60), (70, 170, 70), (60, 120, 230), (240, 170, 30), (160, 90, 220),
    (30, 190, 200), (220, 90, 160), (140, 140, 140), (180, 200, 60),
)
"""Series colours, cycled per column (x red, y green, z blue for the first entity)."""
GRID_UNKNOWN_GREY = 205
"""The grey of unknown cells in grid images (as map_server's 205)."""


class RerunSinkError(ReplayError):
    """The Rerun sink cannot be set up, write its output, or log a value it was given."""


def viewer_executable() -> str | None:
    """The ``rerun`` viewer installed beside this Python (a venv's ``bin/``), else ``None``
    (Rerun then looks on ``PATH``)."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else None


# --------------------------------------------------------------------------------------------
# Entity paths
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8192)
def escape_path(path: str) -> str:
    """Each ``/``-separated part of ``path`` escaped for Rerun (empty parts dropped)."""
    parts = [p for p in path.split("/") if p]
    return "/".join(rr.escape_entity_path_part(p) for p in parts)


def topic_entity(topic: str) -> str:
    """``/camera/image_raw`` → ``topics/camera/image_raw`` (each part escaped)."""
    escaped = escape_path(topic)
    return f"topics/{escaped}" if escaped else "topics/_"


def _frame_name(frame_id: str) -> str:
    return frame_id.lstrip("/")


def frame_entity(frame_id: str) -> str:
    """The entity that holds the TF transform of child frame ``frame_id``: ``tf/<frame>``."""
    return "tf/" + rr.escape_entity_path_part(_frame_name(frame_id) or "_")


def _root_link_entity(frame_id: str) -> str:
    return "tf_roots/" + rr.escape_entity_path_part(_frame_name(frame_id) or "_")


def join_path(prefix: str, entity: str) -> str:
    """``prefix/entity`` without doubled or dangling slashes."""
    prefix = prefix.strip("/")
    entity = entity.strip("/")
    if not prefix:
        return entity
    return f"{prefix}/{entity}" if entity else prefix


# --------------------------------------------------------------------------------------------
# Small numeric helpers
# --------------------------------------------------------------------------------------------


def _ts(ns: int) -> np.datetime64:
    return np.datetime64(int(ns), "ns")


def _quat_rotate_x(q_xyzw: Sequence[float]) -> tuple[float, float, float]:
    """The body x axis of quaternion ``q`` (x, y, z, w) in the parent frame."""
    x, y, z, w = (float(v) for v in q_xyzw)
    n = x * x + y * y + z * z + w * w
    if n < 1e-12:
        return (1.0, 0.0, 0.0)
    s = 2.0 / n
    return (1.0 - s * (y * y + z * z), s * (x * y + z * w), s * (x * z - y * w))


def _quat_matrix(q_xyzw: Sequence[float]) -> F64:
    x, y, z, w = (float(v) for v in q_xyzw)
    n = x * x + y * y + z * z + w * w
    if n < 1e-12:
        return np.eye(3)
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def normalised_quat(q_xyzw: Sequence[float]) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12 or not math.isfinite(n):
        return (0.0, 0.0, 0.0, 1.0)
    return (x / n, y / n, z / n, w / n)


def xyz(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def xyzw(q: Any) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def stamp_to_ns(stamp: Any) -> int:
    """A ROS1 or ROS2 time (or integer nanoseconds) as integer nanoseconds."""
    if isinstance(stamp, int | np.integer):
        return int(stamp)
    sec: Any = getattr(stamp, "sec", None)
    if sec is None:
        sec = getattr(stamp, "secs", 0)
    nsec: Any = getattr(stamp, "nanosec", None)
    if nsec is None:
        nsec = getattr(stamp, "nsecs", 0)
    return int(sec) * 1_000_000_000 + int(nsec)


def _legend(entity: str, names: Sequence[str]) -> list[str]:
    """Series names prefixed with their topic (``turtle1/cmd_vel vx``), so that one plot of
    several topics tells them apart."""
    if not entity.startswith("topics/"):
        return list(names)
    topic = entity.removeprefix("topics/").rsplit("/", 1)[0]
    return [f"{topic} {n}" for n in names]


# --------------------------------------------------------------------------------------------
# Buffered rows, sent with send_columns
# --------------------------------------------------------------------------------------------

def strips_array(strips: Sequence[npt.ArrayLike]) -> Any:
    """Line strips as the Arrow array of Rerun's ``LineStrip3D`` component, built from one flat
    array (Rerun's own conversion walks every strip in Python)."""
    import pyarrow as pa  # type: ignore[import-untyped]

    dtype = rr.components.LineStrip3DBatch([]).as_arrow_array().type
    arrays = [np.asarray(st, dtype=np.float32).reshape(-1, 3) for st in strips]
    offsets = np.zeros(len(arrays) + 1, dtype=np.int32)
    np.cumsum([a.shape[0] for a in arrays], out=offsets[1:])
    flat = np.concatenate(arrays) if arrays else np.zeros((0, 3), dtype=np.float32)
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1), type=pa.float32()),
                                               type=dtype.value_type)  # fmt: skip
    return pa.ListArray.from_arrays(pa.array(offsets, type=pa.int32()), points, type=dtype)


@dataclass(slots=True)
class _Rows:
    """Rows of one archetype at one entity waiting for ``send_columns``, each with its own
    times; per field, one array (or list) of the row's instances per row."""

    archetype: Any
    entity: str
    fields: tuple[str, ...]
    with_frame: bool
    names: tuple[str, ...] = ()
    """Series names (scalar rows only)."""
    log_time_ns: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    frame: list[int] = field(default_factory=list)
    values: list[list[Any]] = field(default_factory=list)
    nbytes: int = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class Times:
    """The times a product is logged at (its series rows keep them)."""

    log_time_ns: int
    stamp_ns: int
    frame_index: int | None


@dataclass(slots=True)
class SinkStream:
    """One recording stream and everything a sink and its scoped views share: the current
    frame and times, the TF frames seen, buffered rows, caches. Converters draw with its
    methods; :class:`~replay.rerun_sink.RerunSink` is the public face."""

    recording: rr.RecordingStream
    """The recording stream; :attr:`stream` is the same with the current times set on it."""
    rrd_path: Path | None
    frame_index: int | None = None
    frame_stamp_ns: int | None = None
    frame_log_time_ns: int | None = None
    frame_timeline_on: bool = False
    now_log_time_ns: int = 0
    now_stamp_ns: int = 0
    now_frame_index: int | None = None
    entity_frames: dict[str, str] = field(default_factory=dict)
    tf_parents: dict[str, str] = field(default_factory=dict)
    tf_rooted: set[str] = field(default_factory=set)
    defer_roots: bool = False
    """Link frames without a parent to the entity root only when the sink closes (a file: the
    static link then holds for the whole recording, and a frame whose parent comes later is
    never a root, without reading the TF tree first)."""
    pending_roots: set[str] = field(default_factory=set)
    declared_parents: dict[str, str] = field(default_factory=dict)
    """Child → parent of every frame with a parent somewhere in the recording (declared before
    logging): never linked as roots, so that no frame is ever both a root and a child."""
    frame_users: dict[str, set[str]] = field(default_factory=dict)
    """Frame → the topics (or product entities) whose data are drawn in it."""
    current_topic: str = ""
    timelines: str = "both"
    """Timelines rows are logged on: ``both`` (``log_time`` and ``stamp``), ``log`` or
    ``stamp`` (the ``frame`` sequence whenever there is a frame)."""
    image_entities: set[str] = field(default_factory=set)
    """Entities holding 2D images: kept out of 3D views, each shown in a 2D view."""
    pinholes: dict[str, str] = field(default_factory=dict)
    """Camera frame → the 2D image frame its ``Pinhole`` (from the first CameraInfo) defines."""
    image_frames: dict[str, str] = field(default_factory=dict)
    """Entity of 2D data (images, image boxes) → the camera frame (``header.frame_id``)."""
    camera_images: dict[str, str] = field(default_factory=dict)
    """Entity of 2D data → the pinhole image frame it is placed in (shown in 3D and in that
    camera's 2D view, which projects the clouds)."""
    cloud_entities: set[str] = field(default_factory=set)
    """Entities holding raw point clouds (projected into the camera views)."""
    batch_rows: int = 1
    series_rows: int = 4096
    cloud_stride: int = 1
    """Point clouds keep every n-th point (``--decimate-clouds``; 1 keeps them whole)."""
    rows: dict[tuple[Any, str], _Rows] = field(default_factory=dict)
    times_pending: bool = False
    static_logged: set[tuple[str, str]] = field(default_factory=set)
    """(entity, what) of the static parts (colours, sizes, mesh indices) logged once."""
    styled: set[str] = field(default_factory=set)
    series_entities: dict[str, int] = field(default_factory=dict)
    """Every scalar entity and its column count (the blueprint groups them by unit)."""
    trails: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """The last position of every trajectory entity (the next segment starts there)."""
    trajectory_entities: set[str] = field(default_factory=set)
    geo_entities: set[str] = field(default_factory=set)
    """Entities holding ``GeoPoints`` (shown in a map view)."""
    tf_first: dict[str, tuple[float, ...]] = field(default_factory=dict)
    """The first translation of every dynamic TF child (its path starts there)."""
    last_text: dict[str, str] = field(default_factory=dict)
    """The last text logged per entity by converters that log text only when it changes."""
    """Entities drawn with all their history up to the time cursor (growing lines)."""
    last_logged: dict[str, tuple[int, int]] = field(default_factory=dict)
    scan_angles: dict[tuple[float, float, int], tuple[F64, F64]] = field(default_factory=dict)
    cones: dict[float, tuple[F32, npt.NDArray[np.uint32]]] = field(default_factory=dict)
    ellipsoids: dict[tuple[bytes, float], tuple[F64, F64] | None] = field(default_factory=dict)
    """Covariance (bytes, sigma) → ellipsoid half sizes and quaternion (``None``: not drawn)."""
    counts: dict[str, int] = field(default_factory=dict)
    topic_entities: dict[str, str] = field(default_factory=dict)
    """Topic → its entity path (escaping every part is dear per message)."""
    closed: bool = False

    # -- time ------------------------------------------------------------------------------

    def set_times(self, *, log_time_ns: int, stamp_ns: int, frame_index: int | None) -> None:
        """The times of what is logged next (``frame_index`` ``None``: off the frame line).

        Rows (:meth:`row`) carry these times in their own columns; the recording stream gets
        them only when something is logged on it directly (:attr:`stream`)."""
        self.now_log_time_ns = int(log_time_ns)
        self.now_stamp_ns = int(stamp_ns)
        self.now_frame_index = frame_index
        self.times_pending = True

    @property
    def stream(self) -> rr.RecordingStream:
        """The recording stream, at the times of the last :meth:`set_times`."""
        if self.times_pending:
            self._apply_times()
        return self.recording

    def _apply_times(self) -> None:
        self.times_pending = False
        stream = self.recording
        log_time_ns, stamp_ns, frame_index = (self.now_log_time_ns, self.now_stamp_ns,
                                              self.now_frame_index)  # fmt: skip
        if self.timelines != "stamp":
            stream.set_time(TIMELINE_LOG_TIME, timestamp=_ts(log_time_ns))
        if self.timelines != "log":
            stream.set_time(TIMELINE_STAMP, timestamp=_ts(stamp_ns))
        if frame_index is not None:
            stream.set_time(TIMELINE_FRAME, sequence=int(frame_index))
            self.frame_timeline_on = True
        elif self.frame_timeline_on:
            stream.disable_timeline(TIMELINE_FRAME)
            self.frame_timeline_on = False

    def text_changed(self, entity: str, text: str) -> bool:
        """Whether ``text`` differs from the last one noted for ``entity`` (and note it)."""
        if self.last_text.get(entity) == text:
            return False
        self.last_text[entity] = text
        return True

    def count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    # -- frames and TF ---------------------------------------------------------------------

    def ensure_frame(self, entity: str, frame_id: str) -> None:
        """Log ``CoordinateFrame(frame_id)`` on ``entity`` when it is new or changed."""
        name = _frame_name(frame_id)
        if not name:
            return
        frames = self.entity_frames
        self.frame_users.setdefault(name, set()).add(self.current_topic or entity)
        if frames.get(entity) != name:
            self.stream.log(entity, rr.CoordinateFrame(name))
            frames[entity] = name
            if not self.has_parent(name) and name not in self.tf_rooted:
                # Not (yet) in the TF tree: hang it below the entity root, so that its data is
                # shown instead of the view failing on an unreachable frame. A transform that
                # arrives later replaces the link (see log_transform); frames still unlinked
                # when the sink closes get a warning in the log view.
                self.root(name)

    def log_transform(
        self,
        *,
        parent_frame: str,
        child_frame: str,
        translation_m: Sequence[float],
        rotation_xyzw: Sequence[float],
        stamp_ns: int,
        log_time_ns: int | None = None,
        static: bool = False,
    ) -> None:
        """Log one TF edge ``parent_frame → child_frame`` at ``tf/<child_frame>``."""
        parent = _frame_name(parent_frame)
        child = _frame_name(child_frame)
        if not parent or not child or parent == child:
            raise RerunSinkError(
                f"transform {parent_frame!r} → {child_frame!r} needs two distinct frame names"
            )
        self.set_times(
            log_time_ns=stamp_ns if log_time_ns is None else log_time_ns,
            stamp_ns=stamp_ns,
            frame_index=self.frame_index,
        )
        translation = [float(v) for v in translation_m]
        quaternion = normalised_quat(rotation_xyzw)
        if static:
            self.stream.log(
                frame_entity(child),
                rr.Transform3D(translation=translation, quaternion=rr.Quaternion(xyzw=quaternion),
                               parent_frame=parent, child_frame=child),
                static=True,
            )  # fmt: skip
        else:
            self.row(frame_entity(child), rr.Transform3D,
                     translation=np.array([translation], dtype=np.float64),
                     quaternion=np.array([quaternion], dtype=np.float64),
                     parent_frame=[parent], child_frame=[child])  # fmt: skip
        if child not in self.tf_parents:
            self.frame_axes(child)
        self.tf_parents[child] = parent
        if not static:
            self._tf_path(parent, child, translation_m)
        if child in self.tf_rooted:
            # No longer a root: drop its static link to the entity root. (Only where the tree
            # was not declared up front, see RerunSink.declare_tf; the viewer may still see
            # the frame defined twice.)
            self.stream.log(_root_link_entity(child), rr.Clear(recursive=False), static=True)
            self.tf_rooted.discard(child)
        if not self.has_parent(parent) and parent not in self.tf_rooted:
            # A tree root: hang it below the entity root so that the default view shows it.
            self.root(parent)

    def root(self, frame: str) -> None:
        """Link ``frame`` to the entity root (static), now, or at :meth:`link_roots` when the
        roots are deferred (a file: only frames that never got a parent are linked)."""
        if self.defer_roots:
            self.pending_roots.add(frame)
            return
        self.recording.log(_root_link_entity(frame),
                           rr.Transform3D(parent_frame=ROOT_FRAME, child_frame=frame),
                           static=True)  # fmt: skip
        self.tf_rooted.add(frame)

    def link_roots(self) -> None:
        """Link the deferred roots that have no parent by now (before the sink closes)."""
        pending, self.pending_roots = self.pending_roots, set()
        self.defer_roots = False
        for frame in sorted(pending):
            if not self.has_parent(frame) and frame not in self.tf_rooted:
                self.root(frame)

    def frame_axes(self, frame: str) -> None:
        """The frame's axes (x red, y green, z blue, 0.2 m), once, at ``tf_axes/<frame>``."""
        length = FRAME_AXES_M
        self.stream.log(
            "tf_axes/" + rr.escape_entity_path_part(frame),
            rr.CoordinateFrame(frame),
            rr.Arrows3D(origins=np.zeros((3, 3)), vectors=np.eye(3) * length,
                        colors=[(230, 60, 60), (60, 200, 60), (60, 110, 240)],
                        labels=[frame, "", ""], show_labels=False),
            static=True,
        )

    def _tf_path(self, parent: str, child: str, translation_m: Sequence[float]) -> None:
        """The path of a moving frame in its parent (``tf_paths/<child>/trajectory``), drawn
        once it has moved more than :data:`TF_PATH_MIN_M` (a joint turning in place has none)."""
        entity = "tf_paths/" + rr.escape_entity_path_part(child)
        p = tuple(float(v) for v in translation_m)
        first = self.tf_first.setdefault(child, p)
        key = f"{entity}/trajectory@{parent}"
        if key not in self.trails:
            if math.dist(first, p) <= TF_PATH_MIN_M:
                return
            self.trails[key] = (first[0], first[1], first[2])
        self.trajectory(entity, frame_id=parent, position_m=p)

    def trajectory(self, entity: str, *, frame_id: str, position_m: Sequence[float]) -> None:
        """Extend the path of ``entity`` by a segment to ``position_m`` (in ``frame_id``).

        The blueprint shows ``<entity>/trajectory`` with all its history up to the time
        cursor, so the line grows as the replay advances and shrinks when stepping back, from
        one segment per message (not the whole path again at every message)."""
        path = f"{entity}/{TRAJECTORY}"
        p = (float(position_m[0]), float(position_m[1]), float(position_m[2]))
        if not all(math.isfinite(v) for v in p):
            return
        key = f"{path}@{frame_id}"
        prev = self.trails.get(key)
        self.trails[key] = p
        self.ensure_frame(path, frame_id)
        self.trajectory_entities.add(path)
        if prev is None:
            return
        self.static_once(path, "trail", lambda: rr.LineStrips3D.from_fields(
            colors=[_TRAIL_COLOR], radii=rr.Radius.ui_points(2.0)))  # fmt: skip
        self.row(path, rr.LineStrips3D, strips=[np.array([prev, p], dtype=np.float64)])

    def has_parent(self, frame: str) -> bool:
        """Whether ``frame`` is a child in the TF tree (logged or declared)."""
        return frame in self.tf_parents or frame in self.declared_parents

    def log_tf_message(self, msg: Message) -> None:
        """Log every transform of a ``tf2_msgs/TFMessage`` (``/tf_static`` as static).

        Every child of the message counts as having a parent before any edge is logged, so a
        message that lists a child's edge before its parent's (as Nav2's ``/tf_static`` does)
        never makes that parent a root."""
        static = msg.topic.rstrip("/").endswith("tf_static")
        transforms = list(msg.data.transforms)
        for tr in transforms:
            child = _frame_name(str(tr.child_frame_id))
            parent = _frame_name(str(tr.header.frame_id))
            if child and parent and child != parent:
                self.declared_parents.setdefault(child, parent)
        for tr in transforms:
            stamp = getattr(tr.header, "stamp", None)
            stamp_ns = stamp_to_ns(stamp) if stamp is not None else msg.stamp_ns
            t = tr.transform
            self.log_transform(
                parent_frame=str(tr.header.frame_id),
                child_frame=str(tr.child_frame_id),
                translation_m=xyz(t.translation),
                rotation_xyzw=xyzw(t.rotation),
                stamp_ns=stamp_ns,
                log_time_ns=msg.log_time_ns,
                static=static,
            )

    # -- drawing ---------------------------------------------------------------------------

    def scan_points(
        self,
        entity: str,
        *,
        frame_id: str,
        ranges_m: npt.ArrayLike,
        angle_min_rad: float,
        angle_increment_rad: float,
        range_min_m: float,
        range_max_m: float,
    ) -> None:
        """A scan's valid returns as ``Points3D`` in its frame (z = 0)."""
        r = np.asarray(ranges_m, dtype=np.float32).reshape(-1)
        key = (float(angle_min_rad), float(angle_increment_rad), int(r.shape[0]))
        trig = self.scan_angles.get(key)
        if trig is None:
            a = key[0] + key[1] * np.arange(key[2], dtype=np.float64)
            trig = (np.cos(a), np.sin(a))
            self.scan_angles[key] = trig
        ok = np.isfinite(r)
        if range_min_m > 0.0:
            ok &= r >= range_min_m
        if range_max_m > 0.0:
            ok &= r <= range_max_m
        rv = r[ok].astype(np.float64)
        pts = np.zeros((rv.shape[0], 3), dtype=np.float32)
        pts[:, 0] = rv * trig[0][ok]
        pts[:, 1] = rv * trig[1][ok]
        self.ensure_frame(entity, frame_id)
        self.row(entity, rr.Points3D, positions=pts)

    def points(self, entity: str, frame_id: str, pts: F32, colors: U8 | None) -> None:
        """A point cloud (every ``cloud_stride``-th point) in its frame."""
        self.ensure_frame(entity, frame_id)
        if self.cloud_stride > 1:
            pts = pts[:: self.cloud_stride]
            colors = colors[:: self.cloud_stride] if colors is not None else None
        if colors is None:
            self.row(entity, rr.Points3D, positions=np.asarray(pts, dtype=np.float32))
        else:
            self.row(entity, rr.Points3D, positions=np.asarray(pts, dtype=np.float32),
                     colors=np.asarray(colors, dtype=np.uint8))  # fmt: skip

    def cone(
        self, entity: str, *, frame_id: str, range_m: float, field_of_view_rad: float
    ) -> None:
        """A range sensor's cone along +x (collapsed to its apex, so not drawn, while the range
        is invalid). The triangles and colour are static, logged once per entity."""
        self.ensure_frame(entity, frame_id)
        cone = self.cone_shape(round(float(field_of_view_rad), 6))
        tris = cone[1]
        self.static_once(entity, "cone", lambda: rr.Mesh3D.from_fields(
            triangle_indices=tris, albedo_factor=[80, 160, 255, 110]))  # fmt: skip
        valid = math.isfinite(range_m) and range_m > 0.0
        self.row(entity, rr.Mesh3D,
                 vertex_positions=cone[0] * np.float32(range_m if valid else 0.0))

    def cone_shape(self, key: float) -> tuple[F32, npt.NDArray[np.uint32]]:
        """The unit cone (vertices, triangles) of field of view ``key`` (rad, 6 decimals)."""
        cone = self.cones.get(key)
        if cone is None:
            half = max(min(key / 2.0, 1.5), 1e-3)
            ang = np.linspace(0.0, 2.0 * math.pi, _CONE_SEGMENTS, endpoint=False)
            verts = np.zeros((_CONE_SEGMENTS + 1, 3), dtype=np.float32)
            verts[1:, 0] = 1.0
            verts[1:, 1] = math.tan(half) * np.cos(ang)
            verts[1:, 2] = math.tan(half) * np.sin(ang)
            idx = np.arange(1, _CONE_SEGMENTS + 1, dtype=np.uint32)
            tris = np.stack([np.zeros_like(idx), idx, np.roll(idx, -1)], axis=-1)
            cone = (verts, tris)
            self.cones[key] = cone
        return cone

    def pose_marker(
        self,
        entity: str,
        *,
        frame_id: str,
        translation_m: Sequence[float],
        rotation_xyzw: Sequence[float],
        arrow_m: float = 0.3,
    ) -> None:
        """A position (a trail over time) and a heading arrow."""
        self.ensure_frame(entity, frame_id)
        t = [float(v) for v in translation_m]
        hx, hy, hz = _quat_rotate_x(rotation_xyzw)
        heading = [hx * arrow_m, hy * arrow_m, hz * arrow_m]
        origin = np.array([t], dtype=np.float64)
        self.row(entity, rr.Points3D, positions=origin)
        self.row(entity, rr.Arrows3D, origins=origin,
                 vectors=np.array([heading], dtype=np.float64))

    def image(self, entity: str, image: Any, *, frame_id: str = "") -> None:
        """A 2D image archetype, given a 2D view; kept out of the 3D views unless its camera
        frame ``frame_id`` has a pinhole (:meth:`pinhole`), which places it in 3D."""
        self.stream.log(entity, image)
        self.image_entities.add(entity)
        self.in_camera(entity, frame_id)

    def in_camera(self, entity: str, frame_id: str) -> None:
        """Note that ``entity`` holds 2D data (an image, image boxes) of camera ``frame_id``:
        placed in that camera's image frame once it has a pinhole."""
        camera = _frame_name(frame_id)
        if camera and entity not in self.image_frames:
            self.image_frames[entity] = camera
            self._place_images(camera)

    def pinhole(self, frame_id: str, *, image_from_camera: F64, width: int,
                height: int) -> None:
        """The camera model of ``frame_id`` as a static ``Pinhole`` (``camera_xyz`` RDF, the
        ROS optical frame) at ``tf/<frame>/pinhole``: its child frame ``<frame>/image`` is the
        2D space of that camera's images, which the viewer then shows in 3D, and into which a
        2D view projects the 3D data (the clouds, through the TF tree). Only the first model
        of a frame is logged (the sink logs every CameraInfo's numbers as text too)."""
        camera = _frame_name(frame_id)
        if not camera or camera in self.pinholes or width <= 0 or height <= 0:
            return
        k = np.asarray(image_from_camera, dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(k)) or k[0, 0] <= 0.0 or k[1, 1] <= 0.0:
            return
        image_frame = f"{camera}/image"
        self.pinholes[camera] = image_frame
        self.frame_users.setdefault(camera, set()).add(self.current_topic or camera)
        self.recording.log(
            frame_entity(camera) + "/pinhole",
            rr.Pinhole(image_from_camera=k, resolution=[int(width), int(height)],
                       camera_xyz=rr.ViewCoordinates.RDF, parent_frame=camera,
                       child_frame=image_frame, image_plane_distance=1.0),
            static=True,
        )
        if not self.has_parent(camera) and camera not in self.tf_rooted:
            self.root(camera)
        self._place_images(camera)

    def _place_images(self, camera: str) -> None:
        """Put the images of ``camera`` (seen so far) in its pinhole's image frame, static (so
        that an image logged before its CameraInfo is placed too)."""
        image_frame = self.pinholes.get(camera)
        if image_frame is None:
            return
        for entity, frame in self.image_frames.items():
            if frame == camera and entity not in self.camera_images:
                self.camera_images[entity] = image_frame
                self.recording.log(entity, rr.CoordinateFrame(image_frame), static=True)

    def grid(
        self,
        entity: str,
        *,
        frame_id: str,
        grey_bottom_up: U8,
        resolution_m: float,
        origin_xyz_m: Sequence[float],
        origin_xyzw: Sequence[float],
    ) -> None:
        """An occupancy grid: an ``Image`` (north up) and a textured plane in its frame."""
        image = np.ascontiguousarray(np.flipud(grey_bottom_up))
        self.image(entity, rr.Image(image, color_model=rr.ColorModel.L))
        height, width = grey_bottom_up.shape
        if resolution_m <= 0.0 or width == 0 or height == 0 or not _frame_name(frame_id):
            return
        w_m, h_m = width * resolution_m, height * resolution_m
        corners = np.array([[0.0, 0.0, 0.0], [w_m, 0.0, 0.0], [w_m, h_m, 0.0], [0.0, h_m, 0.0]])
        corners = corners @ _quat_matrix(origin_xyzw).T + np.asarray(origin_xyz_m, dtype=float)
        plane = f"{entity}/plane"
        self.ensure_frame(plane, frame_id)
        self.stream.log(
            plane,
            rr.Mesh3D(
                vertex_positions=corners.astype(np.float32),
                triangle_indices=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
                vertex_texcoords=np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float32),
                albedo_texture=np.repeat(image[:, :, None], 3, axis=2),
            ),
        )

    # -- series ----------------------------------------------------------------------------

    def row(self, entity: str, archetype: Any, *, times: tuple[int, int, int | None] | None
            = None, names: tuple[str, ...] = (), **fields: Any) -> None:
        """One row of ``archetype`` (its ``fields``: an array or list of the row's instances
        each) at ``entity``, at ``times`` (log time, stamp, frame) or the current ones.

        Rows of one entity and archetype are sent together with ``send_columns``, each with
        its own times, when ``batch_rows`` (``series_rows`` for scalars) or
        :data:`BATCH_FLUSH_BYTES` are reached, before a :meth:`clear` of the entity, and at
        :meth:`flush`."""
        if times is None:
            log_time_ns, stamp_ns, frame_index = (self.now_log_time_ns, self.now_stamp_ns,
                                                  self.now_frame_index)  # fmt: skip
        else:
            log_time_ns, stamp_ns, frame_index = times
        key = (archetype, entity)
        buf = self.rows.get(key)
        with_frame = frame_index is not None
        field_names = tuple(fields)
        if buf is None or buf.with_frame != with_frame or buf.names != names or (
                buf.fields != field_names):
            if buf is not None:
                self.flush_rows(key)
            buf = _Rows(archetype=archetype, entity=entity, fields=field_names,
                        with_frame=with_frame, names=names,
                        values=[[] for _ in fields])  # fmt: skip
            self.rows[key] = buf
        buf.log_time_ns.append(log_time_ns)
        buf.stamp_ns.append(stamp_ns)
        if with_frame:
            buf.frame.append(frame_index)  # type: ignore[arg-type]
        nbytes = buf.nbytes
        for column, value in zip(buf.values, fields.values(), strict=True):
            column.append(value)
            nbytes += value.nbytes if isinstance(value, np.ndarray) else 16
        buf.nbytes = nbytes
        limit = self.series_rows if archetype is rr.Scalars else self.batch_rows
        if len(buf.log_time_ns) >= limit or nbytes >= BATCH_FLUSH_BYTES:
            self.flush_rows(key)

    def static_once(self, entity: str, what: str, make: Any) -> None:
        """Log ``make()`` (the parts of an entity that never change: colours, sizes, mesh
        indices) as static data at ``entity``, the first time only."""
        key = (entity, what)
        if key not in self.static_logged:
            self.static_logged.add(key)
            self.recording.log(entity, make(), static=True)

    def clear(self, entity: str, *, recursive: bool = False) -> None:
        """Clear ``entity`` (and its children when ``recursive``) at the current times: its
        buffered rows go out first, and its frame is logged again with its next data (a
        clear empties every component, the ``CoordinateFrame`` too)."""
        inside = entity.rstrip("/") + "/"
        for key in [k for k in self.rows
                    if k[1] == entity or (recursive and k[1].startswith(inside))]:
            self.flush_rows(key)
        for e in [e for e in self.entity_frames
                  if e == entity or (recursive and e.startswith(inside))]:
            del self.entity_frames[e]
        self.stream.log(entity, rr.Clear(recursive=recursive))

    def series(
        self,
        entity: str,
        names: tuple[str, ...],
        values: Sequence[float],
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_index: int | None,
    ) -> None:
        """One row of a scalar series (buffered, sent with ``send_columns``)."""
        self.series_entities.setdefault(entity, len(values))
        self.row(entity, rr.Scalars, times=(log_time_ns, stamp_ns, frame_index), names=names,
                 scalars=values)  # fmt: skip

    def _indexes(self, buf: _Rows) -> list[rr.TimeColumn]:
        indexes = []
        if self.timelines != "stamp":
            indexes.append(rr.TimeColumn(
                TIMELINE_LOG_TIME, timestamp=np.asarray(buf.log_time_ns).astype("datetime64[ns]")
            ))  # fmt: skip
        if self.timelines != "log":
            indexes.append(rr.TimeColumn(
                TIMELINE_STAMP, timestamp=np.asarray(buf.stamp_ns).astype("datetime64[ns]")
            ))  # fmt: skip
        if buf.with_frame:
            indexes.append(rr.TimeColumn(TIMELINE_FRAME, sequence=np.asarray(buf.frame)))
        return indexes

    def flush_rows(self, key: tuple[Any, str]) -> None:
        """Send the buffered rows of ``key`` (archetype, entity) with ``send_columns``."""
        buf = self.rows.pop(key, None)
        if buf is None or not buf.log_time_ns:
            return
        indexes = self._indexes(buf)
        if buf.archetype is rr.Scalars:
            values = np.asarray(buf.values[0], dtype=np.float64).reshape(len(buf.log_time_ns), -1)
            self.send_scalars(buf.entity, indexes, values, buf.names)
            return
        columns: list[Any] = []
        for name, rows in zip(buf.fields, buf.values, strict=True):
            lengths = [len(v) for v in rows]
            if isinstance(rows[0], np.ndarray) and all(isinstance(v, np.ndarray) for v in rows):
                data: Any = np.concatenate(rows, axis=0)
            elif name == "strips":
                data = strips_array([st for v in rows for st in v])
            else:
                data = [item for v in rows for item in v]
            columns.extend(buf.archetype.columns(**{name: data}).partition(lengths))
        self.recording.send_columns(buf.entity, indexes=indexes, columns=columns)

    def send_scalars(
        self, entity: str, indexes: list[rr.TimeColumn], values: F64, names: tuple[str, ...]
    ) -> None:
        """A whole scalar column ``(N,)`` or ``(N, K)`` with ``send_columns``."""
        if entity not in self.styled:
            k = int(values.shape[1])
            if k > 1:
                # Distinct hues per column, shifted by a hash of the entity (the same in every
                # process writing parts of one recording) so that entities sharing a plot
                # rarely share colours. One column keeps the viewer's colour per entity.
                shift = zlib.crc32(entity.encode())
                colors = [SERIES_COLORS[(shift + i) % len(SERIES_COLORS)] for i in range(k)]
                self.stream.log(entity, rr.SeriesLines(names=_legend(entity, names) or None,
                                                       colors=colors), static=True)  # fmt: skip
            elif names:
                self.stream.log(entity, rr.SeriesLines(names=_legend(entity, names)),
                                static=True)  # fmt: skip
            self.styled.add(entity)
            self.series_entities.setdefault(entity, k)
        column = values[:, 0] if values.shape[1] == 1 else values
        self.recording.send_columns(entity, indexes=indexes,
                                    columns=rr.Scalars.columns(scalars=column))  # fmt: skip

    def flush(self) -> None:
        """Send every buffered row and flush the stream."""
        for key in list(self.rows):
            self.flush_rows(key)
        self.recording.flush()
