"""Raw messages as columns → Rerun: one converter per type, each sending a whole batch with
``send_columns`` (the time columns and one row per message), instead of one call per message.

Each converter draws exactly what its per-message twin in :mod:`replay.rerun_sink.messages`
draws (same entities, components, values and times; tests compare the two ``.rrd`` files);
they are used where the sink writes a file only (roots of the TF forest are linked when it
closes), see :meth:`replay.rerun_sink.RerunSink.log_columns`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from replay.rerun_sink.stream import (
    TF_PATH_MIN_M,
    TIMELINE_FRAME,
    TIMELINE_LOG_TIME,
    TIMELINE_STAMP,
    TRAJECTORY,
    RerunSinkError,
    SinkStream,
    frame_entity,
    strips_array,
)
from replay.sources.columns import Columns, Ragged, Strings

__all__ = ["COLUMN_CONVERTERS", "ColumnConverter"]

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]

ColumnConverter = Callable[[SinkStream, Columns, str, I64], None]
"""``(stream, columns, topic entity, frame index of each message)``."""


def _indexes(out: SinkStream, log_time_ns: I64, stamp_ns: I64, frames: I64) -> list[Any]:
    indexes = []
    if out.timelines != "stamp":
        indexes.append(rr.TimeColumn(TIMELINE_LOG_TIME,
                                     timestamp=log_time_ns.astype("datetime64[ns]")))
    if out.timelines != "log":
        indexes.append(rr.TimeColumn(TIMELINE_STAMP, timestamp=stamp_ns.astype("datetime64[ns]")))
    indexes.append(rr.TimeColumn(TIMELINE_FRAME, sequence=frames))
    return indexes


def _frames_at(out: SinkStream, entity: str, frame_ids: list[str], cols: Columns,
               frames: I64, stamps: I64 | None = None) -> None:
    """``ensure_frame`` at the times of each message whose frame differs from the one before
    (as the per-message converters call it for every message)."""
    stamp_ns = cols.stamp_ns if stamps is None else stamps
    last = None
    for i, frame_id in enumerate(frame_ids):
        if frame_id == last:
            continue
        last = frame_id
        out.set_times(log_time_ns=int(cols.log_time_ns[i]), stamp_ns=int(stamp_ns[i]),
                      frame_index=int(frames[i]))
        out.ensure_frame(entity, frame_id)


def _send(out: SinkStream, entity: str, archetype: Any, indexes: list[Any],
          lengths: npt.ArrayLike, **fields: Any) -> None:
    columns = archetype.columns(**fields).partition(np.asarray(lengths, dtype=np.int64))
    out.recording.send_columns(entity, indexes=indexes, columns=columns)


# --------------------------------------------------------------------------------------------


def _laser_scans(out: SinkStream, cols: Columns, entity: str, frames: I64) -> None:
    _frames_at(out, entity, cols["header.frame_id"].to_list(), cols, frames)
    ranges: Ragged = cols["ranges"]
    angle_min = cols["angle_min"]
    angle_inc = cols["angle_increment"]
    range_min = cols["range_min"].astype(np.float64)
    range_max = cols["range_max"].astype(np.float64)
    lengths = ranges.lengths
    grid = ranges.as_2d()
    pieces: list[npt.NDArray[np.float32]] = []
    counts = np.zeros(len(cols), np.int64)
    uniform = (grid is not None and (angle_min == angle_min[0]).all()
               and (angle_inc == angle_inc[0]).all())
    if uniform and grid is not None:
        r = np.asarray(grid, dtype=np.float32)
        cos, sin = _trig(out, float(angle_min[0]), float(angle_inc[0]), r.shape[1])
        ok = np.isfinite(r)
        lo = range_min > 0.0
        hi = range_max > 0.0
        ok &= ~lo[:, None] | (r >= range_min[:, None].astype(np.float32))
        ok &= ~hi[:, None] | (r <= range_max[:, None].astype(np.float32))
        rows, beams = np.nonzero(ok)
        rv = r[rows, beams].astype(np.float64)
        pts = np.zeros((len(rv), 3), np.float32)
        pts[:, 0] = rv * cos[beams]
        pts[:, 1] = rv * sin[beams]
        counts = np.bincount(rows, minlength=len(cols)).astype(np.int64)
        positions = pts
    else:
        for i in range(len(cols)):
            r = np.asarray(ranges[i], dtype=np.float32).reshape(-1)
            cos, sin = _trig(out, float(angle_min[i]), float(angle_inc[i]), int(lengths[i]))
            ok = np.isfinite(r)
            if range_min[i] > 0.0:
                ok &= r >= np.float32(range_min[i])
            if range_max[i] > 0.0:
                ok &= r <= np.float32(range_max[i])
            rv = r[ok].astype(np.float64)
            p = np.zeros((rv.shape[0], 3), dtype=np.float32)
            p[:, 0] = rv * cos[ok]
            p[:, 1] = rv * sin[ok]
            pieces.append(p)
            counts[i] = len(p)
        positions = np.concatenate(pieces) if pieces else np.zeros((0, 3), np.float32)
    _send(out, entity, rr.Points3D, _indexes(out, cols.log_time_ns, cols.stamp_ns, frames),
          counts, positions=positions)


def _trig(out: SinkStream, angle_min: float, angle_inc: float, n: int) -> tuple[F64, F64]:
    key = (angle_min, angle_inc, n)
    trig = out.scan_angles.get(key)
    if trig is None:
        a = key[0] + key[1] * np.arange(key[2], dtype=np.float64)
        trig = (np.cos(a), np.sin(a))
        out.scan_angles[key] = trig
    return trig


def _ranges(out: SinkStream, cols: Columns, entity: str, frames: I64) -> None:
    _frames_at(out, entity, cols["header.frame_id"].to_list(), cols, frames)
    r = cols["range"].astype(np.float64)
    valid = np.isfinite(r) & (cols["min_range"].astype(np.float64) <= r) & (
        r <= cols["max_range"].astype(np.float64))
    shown = np.where(valid, r, np.nan)
    fov = cols["field_of_view"].astype(np.float64)
    verts_all = []
    tris = None
    for i, fov_rad in enumerate(fov.tolist()):
        cone = out.cone_shape(round(fov_rad, 6))
        tris = cone[1]
        scale = shown[i] if math.isfinite(shown[i]) and shown[i] > 0.0 else 0.0
        verts_all.append(cone[0] * np.float32(scale))
    if tris is not None:
        tri = tris
        out.static_once(entity, "cone", lambda: rr.Mesh3D.from_fields(
            triangle_indices=tri, albedo_factor=[80, 160, 255, 110]))  # fmt: skip
    indexes = _indexes(out, cols.log_time_ns, cols.stamp_ns, frames)
    if verts_all:
        _send(out, entity, rr.Mesh3D, indexes, [len(v) for v in verts_all],
              vertex_positions=np.concatenate(verts_all))
    series = f"{entity}/range_m"
    out.series_entities.setdefault(series, 1)
    out.send_scalars(series, indexes, shown[:, None], ())


def _imus(out: SinkStream, cols: Columns, entity: str, frames: I64) -> None:
    indexes = _indexes(out, cols.log_time_ns, cols.stamp_ns, frames)
    for name, field in (("angular_velocity_rad_s", "angular_velocity"),
                        ("linear_acceleration_m_s2", "linear_acceleration")):
        values = np.stack([cols[f"{field}.{a}"].astype(np.float64) for a in "xyz"], axis=1)
        series = f"{entity}/{name}"
        out.series_entities.setdefault(series, 3)
        out.send_scalars(series, indexes, values, ("x", "y", "z"))


def _transforms(out: SinkStream, cols: Columns, entity: str, frames: I64) -> None:
    """``/tf`` (not ``/tf_static``, which stays per message): every transform of the batch,
    grouped by child frame."""
    del entity
    offsets = cols.lists["transforms"]
    owner = np.repeat(np.arange(len(cols)), np.diff(offsets))
    if not len(owner):
        return
    parents_s: Strings = cols["transforms.header.frame_id"]
    children_s: Strings = cols["transforms.child_frame_id"]
    parents = [p.lstrip("/") for p in parents_s.to_list()]
    children = [c.lstrip("/") for c in children_s.to_list()]
    for child, parent in zip(children, parents, strict=True):
        if child and parent and child != parent:
            out.declared_parents.setdefault(child, parent)
    stamps = (cols["transforms.header.stamp.sec"].astype(np.int64) * 1_000_000_000
              + cols["transforms.header.stamp.nanosec"].astype(np.int64))
    translation = np.stack([cols[f"transforms.transform.translation.{a}"].astype(np.float64)
                            for a in "xyz"], axis=1)
    rotation = np.stack([cols[f"transforms.transform.rotation.{a}"].astype(np.float64)
                         for a in "xyzw"], axis=1)
    norm = np.sqrt((rotation * rotation).sum(axis=1))
    bad = (norm < 1e-12) | ~np.isfinite(norm)
    quats = np.where(bad[:, None], np.array([0.0, 0.0, 0.0, 1.0]),
                     rotation / np.where(bad, 1.0, norm)[:, None])
    log_ns = cols.log_time_ns[owner]
    frame_ns = frames[owner]
    groups: dict[str, list[int]] = {}
    for i, (child, parent) in enumerate(zip(children, parents, strict=True)):
        if not parent or not child or parent == child:
            raise RerunSinkError(f"transform {parents_s[i]!r} → {children_s[i]!r} needs two "
                                 "distinct frame names")
        groups.setdefault(child, []).append(i)
    for child, picked in groups.items():
        rows = np.asarray(picked)
        kinds = {parents[i] for i in picked}
        if len(kinds) > 1 or child in out.tf_rooted:
            for i in picked:  # a frame that changes parent: the per-message path, as it was
                out.frame_index = int(frame_ns[i])
                out.log_transform(parent_frame=parents[i], child_frame=child,
                                  translation_m=translation[i].tolist(),
                                  rotation_xyzw=rotation[i].tolist(),
                                  stamp_ns=int(stamps[i]), log_time_ns=int(log_ns[i]))
            continue
        parent = parents[picked[0]]
        indexes = _indexes(out, log_ns[rows], stamps[rows], frame_ns[rows])
        _send(out, frame_entity(child), rr.Transform3D, indexes, np.ones(len(rows), np.int64),
              translation=translation[rows], quaternion=quats[rows],
              parent_frame=[parent] * len(rows), child_frame=[child] * len(rows))
        if child not in out.tf_parents:
            out.frame_axes(child)
        out.tf_parents[child] = parent
        _tf_paths(out, child, parent, translation[rows], log_ns[rows], stamps[rows],
                  frame_ns[rows])
        if not out.has_parent(parent) and parent not in out.tf_rooted:
            out.root(parent)


def _tf_paths(out: SinkStream, child: str, parent: str, points: F64, log_ns: I64,
              stamps: I64, frames: I64) -> None:
    """``SinkStream._tf_path`` for many transforms of one child: the path once the frame has
    moved past :data:`TF_PATH_MIN_M`, one segment per finite position."""
    entity = "tf_paths/" + rr.escape_entity_path_part(child)
    first = out.tf_first.setdefault(child, tuple(points[0].tolist()))
    key = f"{entity}/trajectory@{parent}"
    start = 0
    if key not in out.trails:
        moved = next((i for i, p in enumerate(points.tolist())
                      if not math.dist(first, p) <= TF_PATH_MIN_M), None)
        if moved is None:
            return
        start = moved
        out.trails[key] = (first[0], first[1], first[2])
    path = f"{entity}/trajectory"
    finite = np.flatnonzero(np.isfinite(points[start:]).all(axis=1)) + start
    if not len(finite):
        return
    prev = np.asarray(out.trails[key], dtype=np.float64)
    chain = np.vstack([prev[None, :], points[finite]])
    last = chain[-1].tolist()
    out.trails[key] = (last[0], last[1], last[2])
    i0 = int(finite[0])
    out.set_times(log_time_ns=int(log_ns[i0]), stamp_ns=int(stamps[i0]),
                  frame_index=int(frames[i0]))
    out.ensure_frame(path, parent)
    out.trajectory_entities.add(path)
    out.static_once(path, "trail", lambda: rr.LineStrips3D.from_fields(
        colors=[(255, 190, 40)], radii=rr.Radius.ui_points(2.0)))  # fmt: skip
    segments = np.stack([chain[:-1], chain[1:]], axis=1)  # (n, 2, 3)
    indexes = _indexes(out, log_ns[finite], stamps[finite], frames[finite])
    strips = strips_array(list(segments))
    columns = rr.LineStrips3D.columns(strips=strips).partition(np.ones(len(finite), np.int64))
    out.recording.send_columns(path, indexes=indexes, columns=columns)


def _poses(out: SinkStream, cols: Columns, entity: str, frames: I64, prefix: str,
           covariance: str | None) -> None:
    """``pose_marker`` + ``trajectory`` (+ the covariance ellipsoid) of every message."""
    frame_ids = cols["header.frame_id"].to_list()
    _frames_at(out, entity, frame_ids, cols, frames)
    position = np.stack([cols[f"{prefix}.position.{a}"].astype(np.float64) for a in "xyz"],
                        axis=1)
    x, y, z, w = (cols[f"{prefix}.orientation.{a}"].astype(np.float64) for a in "xyzw")
    n = x * x + y * y + z * z + w * w
    flat = n < 1e-12
    s = 2.0 / np.where(flat, 1.0, n)
    heading = np.stack([np.where(flat, 1.0, 1.0 - s * (y * y + z * z)),
                        np.where(flat, 0.0, s * (x * y + z * w)),
                        np.where(flat, 0.0, s * (x * z - y * w))], axis=1)
    indexes = _indexes(out, cols.log_time_ns, cols.stamp_ns, frames)
    ones = np.ones(len(cols), np.int64)
    _send(out, entity, rr.Points3D, indexes, ones, positions=position)
    _send(out, entity, rr.Arrows3D, indexes, ones, origins=position, vectors=heading * 0.3)
    if len(set(frame_ids)) == 1:
        _trajectory(out, entity, frame_ids[0], position, cols, frames)
    else:
        for i, frame_id in enumerate(frame_ids):
            out.set_times(log_time_ns=int(cols.log_time_ns[i]), stamp_ns=int(cols.stamp_ns[i]),
                          frame_index=int(frames[i]))
            out.trajectory(entity, frame_id=frame_id, position_m=position[i].tolist())
    if covariance is not None:
        _ellipsoids(out, entity, frame_ids, position, cols[covariance], cols, frames)


def _trajectory(out: SinkStream, entity: str, frame_id: str, points: F64, cols: Columns,
                frames: I64) -> None:
    """``SinkStream.trajectory`` for every row (one frame): a segment from the previous
    finite position to each finite one."""
    path = f"{entity}/{TRAJECTORY}"
    finite = np.flatnonzero(np.isfinite(points).all(axis=1))
    if not len(finite):
        return
    key = f"{path}@{frame_id}"
    prev = out.trails.get(key)
    last = points[finite[-1]].tolist()
    out.trails[key] = (last[0], last[1], last[2])
    i0 = int(finite[0])
    out.set_times(log_time_ns=int(cols.log_time_ns[i0]), stamp_ns=int(cols.stamp_ns[i0]),
                  frame_index=int(frames[i0]))
    out.ensure_frame(path, frame_id)
    out.trajectory_entities.add(path)
    chain = points[finite]
    if prev is None:
        if len(finite) == 1:
            return
        finite = finite[1:]
    else:
        chain = np.vstack([np.asarray(prev, dtype=np.float64)[None, :], chain])
    out.static_once(path, "trail", lambda: rr.LineStrips3D.from_fields(
        colors=[(255, 190, 40)], radii=rr.Radius.ui_points(2.0)))  # fmt: skip
    segments = np.stack([chain[:-1], chain[1:]], axis=1)
    columns = rr.LineStrips3D.columns(strips=strips_array(list(segments))).partition(
        np.ones(len(finite), np.int64))
    out.recording.send_columns(path, indexes=_indexes(
        out, cols.log_time_ns[finite], cols.stamp_ns[finite], frames[finite]), columns=columns)


def _ellipsoids(out: SinkStream, entity: str, frame_ids: list[str], centers: F64,
                covariances: npt.NDArray[np.float64], cols: Columns, frames: I64) -> None:
    from replay.rerun_sink.draw import ELLIPSOID_CACHE, ellipsoid_shape

    cov = np.ascontiguousarray(covariances, dtype=np.float64)
    shapes = []
    keep = []
    for i in range(len(cov)):
        key = (cov[i].tobytes(), 1.0)
        if key in out.ellipsoids:
            shape = out.ellipsoids[key]
        else:
            shape = ellipsoid_shape(cov[i], 1.0)
            if len(out.ellipsoids) >= ELLIPSOID_CACHE:
                out.ellipsoids.clear()
            out.ellipsoids[key] = shape
        if shape is not None:
            shapes.append(shape)
            keep.append(i)
    if not keep:
        return
    rows = np.asarray(keep)
    path = f"{entity}/covariance"
    stamps = cols.stamp_ns
    last = None
    for i in keep:
        if frame_ids[i] != last:
            last = frame_ids[i]
            out.set_times(log_time_ns=int(cols.log_time_ns[i]), stamp_ns=int(stamps[i]),
                          frame_index=int(frames[i]))
            out.ensure_frame(path, frame_ids[i])
    out.static_once(path, "ellipsoid 1", lambda: rr.Ellipsoids3D.from_fields(
        colors=[(120, 200, 255, 90)], fill_mode=rr.components.FillMode.Solid,
        labels=["1σ"], show_labels=False))  # fmt: skip
    _send(out, path, rr.Ellipsoids3D,
          _indexes(out, cols.log_time_ns[rows], stamps[rows], frames[rows]),
          np.ones(len(rows), np.int64), centers=centers[rows],
          half_sizes=np.concatenate([h for h, _q in shapes]),
          quaternions=np.concatenate([q for _h, q in shapes]))


def _pose_stamped(out: SinkStream, cols: Columns, entity: str, frames: I64) -> None:
    _poses(out, cols, entity, frames, "pose", None)


def _odometry(out: SinkStream, cols: Columns, entity: str, frames: I64) -> None:
    _poses(out, cols, entity, frames, "pose.pose", "pose.covariance")
    indexes = _indexes(out, cols.log_time_ns, cols.stamp_ns, frames)
    for name, field, axes in (("twist_linear_m_s", "twist.twist.linear", ("vx", "vy", "vz")),
                              ("twist_angular_rad_s", "twist.twist.angular",
                               ("wx", "wy", "wz"))):
        values = np.stack([cols[f"{field}.{a}"].astype(np.float64) for a in "xyz"], axis=1)
        series = f"{entity}/{name}"
        out.series_entities.setdefault(series, 3)
        out.send_scalars(series, indexes, values, axes)


COLUMN_CONVERTERS: Mapping[str, ColumnConverter] = {
    "sensor_msgs/msg/LaserScan": _laser_scans,
    "sensor_msgs/msg/Range": _ranges,
    "sensor_msgs/msg/Imu": _imus,
    "geometry_msgs/msg/PoseStamped": _pose_stamped,
    "nav_msgs/msg/Odometry": _odometry,
    "tf2_msgs/msg/TFMessage": _transforms,
    "tf/msg/tfMessage": _transforms,
}
"""ROS2-style type name → columnar converter; other types are logged message by message."""
