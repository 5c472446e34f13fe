"""``visualization_msgs/Marker`` and ``MarkerArray`` → Rerun, one entity per marker.

A marker lives at ``topics/<topic>/<ns>/<id>`` in its own ``header.frame_id``; ``ADD``/``MODIFY``
replace it, ``DELETE`` clears it, ``DELETEALL`` clears the topic's markers. Arrows, cubes, spheres,
cylinders, line strips and lists, cube and sphere lists, points, text and triangle lists are
drawn (points of list types are placed by the marker's pose, as RViz does); mesh resources are
counted as not shown (no file is fetched). Lifetimes are not applied: a marker stays until it
is replaced or deleted.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from replay.rerun_sink.draw import transform_points
from replay.rerun_sink.stream import SinkStream, _quat_rotate_x, escape_path, xyz, xyzw
from replay.sources.base import Message

__all__ = ["MARKER_CONVERTERS", "MARKER_TYPES"]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

MARKER_TYPES: Mapping[int, str] = {
    0: "arrow", 1: "cube", 2: "sphere", 3: "cylinder", 4: "line_strip", 5: "line_list",
    6: "cube_list", 7: "sphere_list", 8: "points", 9: "text", 10: "mesh", 11: "triangle_list",
}
_DELETE, _DELETEALL = 2, 3
_SOLID = rr.components.FillMode.Solid


def _rgba(c: Any) -> tuple[int, int, int, int]:
    vals = (float(c.r), float(c.g), float(c.b), float(c.a))
    r, g, b, a = (round(255 * min(max(v, 0.0), 1.0)) for v in vals)
    return (r, g, b, a or 255)  # alpha 0 (often left unset) is drawn opaque, not hidden


def _colors(m: Any, n: int) -> list[tuple[int, int, int, int]] | tuple[int, int, int, int]:
    cs = list(getattr(m, "colors", ()) or ())
    if n and len(cs) == n:
        return [_rgba(c) for c in cs]
    return _rgba(m.color)


def _points(m: Any) -> F64:
    pts = np.asarray([xyz(p) for p in m.points], dtype=np.float64).reshape(-1, 3)
    return transform_points(pts, xyz(m.pose.position), xyzw(m.pose.orientation))


def _draw(m: Any) -> Any | None:
    """The archetype of one marker, ``None`` for what is not drawn (mesh, unknown types)."""
    kind = MARKER_TYPES.get(int(m.type))
    pos, rot = xyz(m.pose.position), xyzw(m.pose.orientation)
    sx, sy, sz = xyz(m.scale)
    if kind == "arrow":
        pts = _points(m)
        if pts.shape[0] >= 2:
            origin, vector = pts[0], pts[1] - pts[0]
        else:
            h = _quat_rotate_x(rot)
            origin, vector = np.asarray(pos), np.asarray(h) * sx
        return rr.Arrows3D(origins=[origin], vectors=[vector], colors=[_rgba(m.color)],
                           radii=[max(sy, 1e-3) / 2.0])  # fmt: skip
    if kind in ("cube", "sphere", "cylinder"):
        color = [_rgba(m.color)]
        if kind == "cube":
            return rr.Boxes3D(centers=[pos], half_sizes=[(sx / 2, sy / 2, sz / 2)],
                              quaternions=[rot], colors=color, fill_mode=_SOLID)
        if kind == "sphere":
            return rr.Ellipsoids3D(centers=[pos], half_sizes=[(sx / 2, sy / 2, sz / 2)],
                                   quaternions=[rot], colors=color,
                                   fill_mode=_SOLID)  # fmt: skip
        return rr.Cylinders3D(centers=[pos], lengths=[sz], radii=[sx / 2], quaternions=[rot],
                              colors=color, fill_mode=_SOLID)
    if kind in ("line_strip", "line_list"):
        pts = _points(m)
        strips = [pts] if kind == "line_strip" else [pts[i:i + 2]
                                                     for i in range(0, pts.shape[0] - 1, 2)]
        return rr.LineStrips3D(strips, colors=[_rgba(m.color)], radii=[max(sx, 1e-3) / 2])
    if kind == "cube_list":
        pts = _points(m)
        return rr.Boxes3D(centers=pts, half_sizes=[(sx / 2, sy / 2, sz / 2)] * len(pts),
                          quaternions=[rot] * len(pts), colors=_colors(m, len(pts)),
                          fill_mode=_SOLID)  # fmt: skip
    if kind in ("sphere_list", "points"):
        pts = _points(m)
        return rr.Points3D(pts, colors=_colors(m, len(pts)), radii=max(sx, 1e-3) / 2)
    if kind == "text":
        return rr.Points3D([pos], labels=[str(m.text)], colors=[_rgba(m.color)],
                           radii=rr.Radius.ui_points(1.0), show_labels=True)  # fmt: skip
    if kind == "triangle_list":
        pts = _points(m).astype(np.float32)
        n = pts.shape[0] - pts.shape[0] % 3
        return rr.Mesh3D(vertex_positions=pts[:n],
                         triangle_indices=np.arange(n, dtype=np.uint32).reshape(-1, 3),
                         albedo_factor=_rgba(m.color))  # fmt: skip
    return None


def _marker_entity(entity: str, m: Any) -> str:
    ns = escape_path(str(getattr(m, "ns", "") or "")) or "_"
    return f"{entity}/{ns}/{int(m.id)}"


def log_marker(out: SinkStream, entity: str, m: Any) -> bool:
    """Log one marker below the topic's ``entity``; ``False`` when it is not drawn."""
    action = int(m.action)
    if action == _DELETEALL:
        out.clear(entity, recursive=True)
        return True
    path = _marker_entity(entity, m)
    if action == _DELETE:
        out.clear(path)
        return True
    archetype = _draw(m)
    if archetype is None:
        out.count(f"marker {MARKER_TYPES.get(int(m.type), int(m.type))} not shown")
        return False
    out.ensure_frame(path, str(m.header.frame_id))
    out.stream.log(path, archetype)
    return True


def _on_marker(out: SinkStream, msg: Message, entity: str) -> None:
    log_marker(out, entity, msg.data)


def _on_marker_array(out: SinkStream, msg: Message, entity: str) -> None:
    for m in msg.data.markers:
        log_marker(out, entity, m)


MARKER_CONVERTERS: Mapping[str, Callable[[SinkStream, Message, str], None]] = {
    "visualization_msgs/msg/Marker": _on_marker,
    "visualization_msgs/msg/MarkerArray": _on_marker_array,
}
