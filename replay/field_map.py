"""Detections and tracks from any message type: a field mapping turns a message into
:class:`~replay.products.Boxes2D`, :class:`~replay.products.Boxes3D` or
:class:`~replay.products.Tracks`.

A mapping names paths into the message (dot-separated field names, ``name[i]`` for one element
of an array)::

    [inputs.dets]
    topic = "/object_pipeline/detection"
    type = "ros_yolo_msgs/msg/ObjectsInBoxes"    # optional: checked against the recording
    boxes = "objects_vector"                     # the list of objects (lists on the way walked)
    x = "roi.x_offset"                           # per object, relative to one element
    y = "roi.y_offset"
    w = "roi.width"
    h = "roi.height"
    label = "object.object_name"
    score = "object.probability"

2D boxes: ``x``, ``y``, ``w``, ``h`` (``anchor = "corner"``, the default, or ``"center"``) or
``x1``, ``y1``, ``x2``, ``y2``. 3D boxes: a centre (``center`` a point, or ``x``, ``y``, ``z``) and
a size (``size`` a vector, or ``l``, ``w``, ``h``), or the corners ``min`` and ``max``; a heading
by ``orientation`` (a quaternion) or ``yaw`` (radians), else 0. Every kind: ``label`` (a string or
an integer, ``label_names = { "1" = "car" }`` names integers), ``score``, ``id`` (an integer, or an
array of bytes such as a UUID: its first 8 bytes as an integer) and the message's ``frame_id``
and ``stamp`` (defaults ``header.frame_id``, ``header.stamp``). With ``id`` the product is
``Tracks`` (``tracks = false`` keeps it ``Boxes2D``/``Boxes3D`` with ids).

A path that does not fit the message type is one line naming the path, the type where it stops
and that type's fields. :func:`type_fields` lists every path of a type (``echo --fields``).
Mappings for common types ship in :data:`SHIPPED` (a topic of such a type needs only ``topic``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from replay.errors import ReplayError
from replay.products import Boxes2D, Boxes3D, Tracks

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "BOX_KEYS",
    "SHIPPED",
    "FieldMap",
    "FieldMapError",
    "field_map_from_table",
    "shipped_for",
    "type_fields",
]

F64 = npt.NDArray[np.float64]
Kind = Literal["2d", "3d"]

COMMON_KEYS = ("label", "score", "id")
KEYS_2D = ("x", "y", "w", "h", "x1", "y1", "x2", "y2")
KEYS_3D = ("center", "size", "x", "y", "z", "l", "w", "h", "min", "max", "orientation", "yaw")
BOX_KEYS = tuple(dict.fromkeys((*KEYS_2D, *KEYS_3D, *COMMON_KEYS)))
"""Every per-object key a mapping may give."""
TABLE_KEYS = ("kind", "boxes", "anchor", "label_names", "frame_id", "stamp", "tracks")
BASE, NAME, ARRAY = 1, 2, 3
"""rosbags' node types (``Nodetype``): a base value, a named message, a fixed array (4: a
sequence)."""
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(-?\d+)\])?$")


class FieldMapError(ReplayError):
    """A mapping does not fit its message type, or a message does not fit its mapping."""


# -- paths ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Step:
    name: str
    index: int | None


def _parse(path: str, where: str) -> tuple[_Step, ...]:
    if not path:
        return ()
    steps = []
    for part in path.split("."):
        m = _SEGMENT.match(part)
        if m is None:
            raise FieldMapError(f"{where}: {path!r} is not a field path (names joined by '.', "
                                "name[i] for one element of an array)")
        steps.append(_Step(m.group(1), None if m.group(2) is None else int(m.group(2))))
    return tuple(steps)


def _type_name(value: Any) -> str:
    return str(getattr(value, "__msgtype__", "") or type(value).__name__)


def _fields_of(value: Any) -> list[str]:
    names = getattr(value, "__dataclass_fields__", None)
    if names is not None:
        return list(names)
    fields_ = getattr(value, "_fields", None)
    if fields_ is not None:
        return list(fields_)
    return sorted(k for k in vars(value) if not k.startswith("_")) if hasattr(
        value, "__dict__") else []


def _is_list(value: Any) -> bool:
    return isinstance(value, list | tuple | np.ndarray) and not hasattr(value, "_fields")


def _get(value: Any, step: _Step, path: str, where: str) -> Any:
    if step.name not in _fields_of(value):
        raise FieldMapError(
            f"{where}: field path {path!r}: {_type_name(value)} has no field {step.name!r} "
            f"(fields: {', '.join(_fields_of(value)) or 'none'})")
    out = getattr(value, step.name)
    if step.index is not None:
        if not _is_list(out):
            raise FieldMapError(f"{where}: field path {path!r}: {step.name!r} is not an array")
        if not -len(out) <= step.index < len(out):
            return None
        out = out[step.index]
    return out


def _walk_list(value: Any, steps: Sequence[_Step], path: str, where: str) -> list[Any]:
    """The objects at ``steps``: every list met on the way (and at the end) is walked."""
    items = [value]
    for step in steps:
        nxt: list[Any] = []
        for item in items:
            got = _get(item, step, path, where)
            if got is None:
                continue
            nxt.extend(list(got) if _is_list(got) else [got])
        items = nxt
    if len(items) == 1 and _is_list(items[0]):
        return list(items[0])
    return items


def _walk_one(value: Any, steps: Sequence[_Step], path: str, where: str) -> Any:
    """The value at ``steps`` (a list met before the last step: its first element)."""
    out = value
    for i, step in enumerate(steps):
        out = _get(out, step, path, where)
        if out is None:
            return None
        if _is_list(out) and i < len(steps) - 1:
            if len(out) == 0:
                return None
            out = out[0]
    return out


# -- type fields (from a rosbags typestore) -------------------------------------------------------


def _norm(msgtype: str) -> str:
    if "/msg/" in msgtype or msgtype.count("/") != 1:
        return msgtype
    pkg, name = msgtype.split("/")
    return f"{pkg}/msg/{name}"


def type_fields(store: Typestore, msgtype: str, *, max_depth: int = 8) -> list[tuple[str, str]]:
    """Every field path of ``msgtype`` and its type (``[]`` after an array's name: the path into
    one element, as a mapping writes it relative to ``boxes``)."""
    defs: Mapping[str, Any] = store.fielddefs
    name = _norm(msgtype)
    if name not in defs:
        raise FieldMapError(f"unknown message type {msgtype!r} (not in the recording's or the "
                            "built-in definitions; --msg-path DIR adds .msg/.idl files)")
    out: list[tuple[str, str]] = []

    def visit(typ: str, prefix: str, depth: int) -> None:
        for fname, (node, spec) in defs[typ][1]:
            path = f"{prefix}{fname}"
            if node == BASE:
                out.append((path, str(spec[0])))
            elif node == NAME:
                out.append((path, str(spec)))
                if depth < max_depth:
                    visit(str(spec), path + ".", depth + 1)
            else:
                (sub_node, sub_spec), length = spec
                count = f"[{length}]" if node == ARRAY else "[]"
                if sub_node == BASE:
                    out.append((path + count, str(sub_spec[0])))
                else:
                    out.append((path + count, str(sub_spec)))
                    if depth < max_depth:
                        visit(str(sub_spec), path + "[].", depth + 1)

    visit(name, "", 0)
    return out


def _check_type_path(store: Typestore, msgtype: str, path: str, where: str,
                     *, start_list: bool = False) -> tuple[str, bool]:
    """Walk ``path`` through the type's definitions: the type reached and whether it is an
    array; a name not found is one line with the path and that type's fields."""
    defs: Mapping[str, Any] = store.fielddefs
    typ, is_list = _norm(msgtype), start_list
    for step in _parse(path, where):
        if typ not in defs:
            raise FieldMapError(f"{where}: field path {path!r}: {typ} has no fields "
                                f"(it is a {typ} value)")
        entries = dict(defs[typ][1])
        if step.name not in entries:
            raise FieldMapError(
                f"{where}: field path {path!r}: {typ} has no field {step.name!r} "
                f"(fields: {', '.join(entries) or 'none'})")
        node, spec = entries[step.name]
        if node == BASE:
            typ, is_list = str(spec[0]), False
        elif node == NAME:
            typ, is_list = str(spec), False
        else:
            (sub_node, sub_spec), _len = spec
            typ = str(sub_spec[0]) if sub_node == BASE else str(sub_spec)
            is_list = step.index is None
    return typ, is_list


# -- the mapping ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class FieldMap:
    """A validated mapping of one message type to boxes (see the module docstring)."""

    where: str
    """Where the mapping was given (file and key), for error messages."""
    kind: Kind
    boxes: str
    paths: Mapping[str, str]
    anchor: Literal["corner", "center"] = "corner"
    label_names: Mapping[str, str] = field(default_factory=dict)
    frame_id: str = "header.frame_id"
    stamp: str = "header.stamp"
    tracks: bool = False
    msgtype: str = ""

    def __post_init__(self) -> None:
        keys = set(self.paths)
        if self.kind == "2d":
            ok = {"x", "y", "w", "h"} <= keys or {"x1", "y1", "x2", "y2"} <= keys
            need = "x, y, w, h (or x1, y1, x2, y2)"
        else:
            centre = {"x", "y", "z"} <= keys or "center" in keys
            size = {"l", "w", "h"} <= keys or "size" in keys
            ok = (centre and size) or {"min", "max"} <= keys
            need = "center (or x, y, z) and size (or l, w, h), or min and max"
        if not ok:
            raise FieldMapError(f"{self.where}: a {self.kind.upper()} mapping needs {need} "
                                f"(given: {', '.join(sorted(keys)) or 'none'})")
        for key, path in {**self.paths, "boxes": self.boxes, "frame_id": self.frame_id,
                          "stamp": self.stamp}.items():
            _parse(path, f"{self.where}.{key}")

    @property
    def product(self) -> str:
        return "tracks" if self.tracks else "boxes"

    def check(self, store: Typestore, msgtype: str) -> None:
        """Every path exists in ``msgtype`` (one line naming the first that does not)."""
        if self.msgtype and _norm(self.msgtype) != _norm(msgtype):
            raise FieldMapError(f"{self.where}.type: the mapping is for {self.msgtype}, the topic "
                                f"holds {msgtype}")
        typ, is_list = _check_type_path(store, msgtype, self.boxes, f"{self.where}.boxes")
        for key in ("frame_id", "stamp"):
            path = getattr(self, key)
            if path:
                _check_type_path(store, msgtype, path, f"{self.where}.{key}")
        for key, path in self.paths.items():
            _check_type_path(store, typ, path, f"{self.where}.{key}")
        del is_list

    # -- applying -----------------------------------------------------------------------------

    def _num(self, obj: Any, key: str) -> float:
        path = self.paths[key]
        v = _walk_one(obj, _parse(path, key), path, f"{self.where}.{key}")
        try:
            return float(v) if v is not None else math.nan
        except (TypeError, ValueError):
            raise FieldMapError(f"{self.where}.{key}: field path {path!r} is a "
                                f"{_type_name(v)}, not a number") from None

    def _vec(self, obj: Any, key: str, names: str) -> tuple[float, ...]:
        path = self.paths[key]
        v = _walk_one(obj, _parse(path, key), path, f"{self.where}.{key}")
        if v is None:
            return (math.nan,) * len(names)
        if _is_list(v):
            vals = [float(x) for x in v][: len(names)]
            return tuple(vals + [math.nan] * (len(names) - len(vals)))
        return tuple(float(_get(v, _Step(c, None), path, f"{self.where}.{key}"))
                     for c in names)

    def _label(self, obj: Any) -> str:
        path = self.paths.get("label")
        if path is None:
            return ""
        v = _walk_one(obj, _parse(path, "label"), path, f"{self.where}.label")
        if v is None:
            return ""
        text = v.decode(errors="replace") if isinstance(v, bytes) else str(
            int(v) if isinstance(v, int | np.integer) else v)
        return self.label_names.get(text, text)

    def _id(self, obj: Any) -> int:
        path = self.paths["id"]
        v = _walk_one(obj, _parse(path, "id"), path, f"{self.where}.id")
        if v is not None and not _is_list(v) and hasattr(v, "uuid"):
            v = v.uuid
        if v is None:
            raise FieldMapError(f"{self.where}.id: field path {path!r} is empty")
        if _is_list(v) or isinstance(v, bytes):
            raw = bytes(np.asarray(v, dtype=np.uint8).tobytes())[:8]
            return int.from_bytes(raw.ljust(8, b"\0"), "little", signed=True)
        return int(v)

    def _stamp_ns(self, msg: Any, fallback_ns: int) -> int:
        if not self.stamp:
            return fallback_ns
        st = _walk_one(msg, _parse(self.stamp, "stamp"), self.stamp, f"{self.where}.stamp")
        if st is None:
            return fallback_ns
        sec = getattr(st, "sec", getattr(st, "secs", None))
        if sec is None:
            return int(float(st) * 1e9)
        nsec = getattr(st, "nanosec", getattr(st, "nsec", 0))
        return int(sec) * 1_000_000_000 + int(nsec)

    def objects(self, msg: Any) -> list[Any]:
        """The message's objects (the ``boxes`` path's elements)."""
        steps = _parse(self.boxes, "boxes")
        if not steps:
            return [msg]
        return _walk_list(msg, steps, self.boxes, f"{self.where}.boxes")

    def apply(self, msg: Any, *, stamp_ns: int = 0) -> Boxes2D | Boxes3D | Tracks:
        """The message's boxes (``stamp_ns``: used where the message has no stamp)."""
        objs = self.objects(msg)
        n = len(objs)
        labels = tuple(self._label(o) for o in objs)
        scores = np.asarray([self._num(o, "score") for o in objs], np.float64) if (
            "score" in self.paths) else np.zeros(0)
        ids = np.asarray([self._id(o) for o in objs], np.int64) if "id" in self.paths else (
            np.zeros(0, np.int64))
        frame = ""
        if self.frame_id:
            got = _walk_one(msg, _parse(self.frame_id, "frame_id"), self.frame_id,
                            f"{self.where}.frame_id")
            frame = "" if got is None else str(got)
        stamp = self._stamp_ns(msg, stamp_ns)
        label_t = labels if any(labels) else ()
        boxes: Boxes2D | Boxes3D
        if self.kind == "2d":
            boxes = Boxes2D(stamp_ns=stamp, frame_id=frame, xyxy=self._xyxy(objs), ids=ids,
                            scores=scores, labels=label_t)
        else:
            centers, sizes, yaw = self._boxes3d(objs)
            boxes = Boxes3D(stamp_ns=stamp, frame_id=frame, centers_m=centers, sizes_m=sizes,
                            yaw_rad=yaw, ids=ids, scores=scores, labels=label_t)
        if not self.tracks:
            return boxes
        zeros = np.zeros(n, np.int64)
        return Tracks(stamp_ns=stamp, frame_id=frame, boxes=boxes, ages=zeros, hits=zeros,
                      time_since_update=zeros, states=("confirmed",) * n)

    def _xyxy(self, objs: Sequence[Any]) -> F64:
        out = np.zeros((len(objs), 4), np.float64)
        corners = {"x1", "y1", "x2", "y2"} <= set(self.paths)
        for i, o in enumerate(objs):
            if corners:
                out[i] = [self._num(o, k) for k in ("x1", "y1", "x2", "y2")]
                continue
            x, y, w, h = (self._num(o, k) for k in ("x", "y", "w", "h"))
            if self.anchor == "center":
                x, y = x - w / 2, y - h / 2
            out[i] = (x, y, x + w, y + h)
        return out

    def _boxes3d(self, objs: Sequence[Any]) -> tuple[F64, F64, F64]:
        n = len(objs)
        centers, sizes, yaw = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
        p = self.paths
        for i, o in enumerate(objs):
            if "min" in p and "max" in p and "center" not in p and "x" not in p:
                lo = np.asarray(self._vec(o, "min", "xyz"))
                hi = np.asarray(self._vec(o, "max", "xyz"))
                centers[i], sizes[i] = (lo + hi) / 2, np.abs(hi - lo)
            else:
                centers[i] = self._vec(o, "center", "xyz") if "center" in p else [
                    self._num(o, k) for k in ("x", "y", "z")]
                sizes[i] = self._vec(o, "size", "xyz") if "size" in p else [
                    self._num(o, k) for k in ("l", "w", "h")]
            if "orientation" in p:
                qx, qy, qz, qw = self._vec(o, "orientation", "xyzw")
                yaw[i] = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            elif "yaw" in p:
                yaw[i] = self._num(o, "yaw")
        return centers, sizes, yaw


def _kind_of(table: Mapping[str, Any], where: str) -> Kind:
    kind = table.get("kind")
    if kind is not None:
        if kind not in ("2d", "3d"):
            raise FieldMapError(f"{where}.kind: {kind!r} (allowed: 2d, 3d)")
        return "2d" if kind == "2d" else "3d"
    keys = set(table)
    if keys & {"center", "size", "min", "max", "z", "l", "orientation", "yaw"}:
        return "3d"
    return "2d"


def field_map_from_table(table: Mapping[str, Any], *, where: str,
                         msgtype: str = "") -> FieldMap:
    """A :class:`FieldMap` from a TOML table (``topic``, ``type``, ``clock``, ``offset_ms``
    are the caller's; unknown keys are refused)."""
    paths: dict[str, str] = {}
    for key, value in table.items():
        if key in ("topic", "type", "clock", "offset_ms"):
            continue
        if key not in BOX_KEYS and key not in TABLE_KEYS:
            raise FieldMapError(f"{where}.{key}: unknown key (allowed: topic, type, clock, "
                                f"offset_ms, {', '.join(TABLE_KEYS)}, {', '.join(BOX_KEYS)})")
        if key in BOX_KEYS:
            if not isinstance(value, str) or not value:
                raise FieldMapError(f"{where}.{key}: must be a field path (a string)")
            paths[key] = value
    for key in ("boxes", "frame_id", "stamp", "anchor"):
        if key in table and not isinstance(table[key], str):
            raise FieldMapError(f"{where}.{key}: must be a string")
    anchor = table.get("anchor", "corner")
    if anchor not in ("corner", "center"):
        raise FieldMapError(f"{where}.anchor: {anchor!r} (allowed: corner, center)")
    names = table.get("label_names", {})
    if not isinstance(names, Mapping) or not all(isinstance(v, str) for v in names.values()):
        raise FieldMapError(f"{where}.label_names: must be a table of strings "
                            "({ \"1\" = \"car\" })")
    tracks = table.get("tracks", "id" in paths)
    if not isinstance(tracks, bool):
        raise FieldMapError(f"{where}.tracks: must be true or false")
    if tracks and "id" not in paths:
        raise FieldMapError(f"{where}.tracks: tracks need an id path")
    return FieldMap(
        where=where, kind=_kind_of({**table, **paths}, where), boxes=str(table.get("boxes", "")),
        paths=paths, anchor="center" if anchor == "center" else "corner",
        label_names={str(k): v for k, v in names.items()},
        frame_id=str(table.get("frame_id", "header.frame_id")),
        stamp=str(table.get("stamp", "header.stamp")), tracks=tracks,
        msgtype=str(table.get("type", msgtype) or ""))


# -- shipped mappings -----------------------------------------------------------------------------

_AUTOWARE_LABELS = {"0": "unknown", "1": "car", "2": "truck", "3": "bus", "4": "trailer",
                    "5": "motorcycle", "6": "bicycle", "7": "pedestrian"}
_AUTOWARE_3D = {"boxes": "objects", "center": "kinematics.pose_with_covariance.pose.position",
                "orientation": "kinematics.pose_with_covariance.pose.orientation",
                "size": "shape.dimensions", "label": "classification.label",
                "score": "classification.probability", "label_names": _AUTOWARE_LABELS}
_DERIVED_LABELS = {"0": "unknown", "1": "unknown_small", "2": "unknown_medium",
                   "3": "unknown_big", "4": "pedestrian", "5": "bike", "6": "car",
                   "7": "truck", "8": "motorcycle", "9": "other_vehicle", "10": "barrier",
                   "11": "sign"}
_DERIVED = {"boxes": "objects", "id": "id", "center": "pose.position",
            "orientation": "pose.orientation", "size": "shape.dimensions",
            "label": "classification", "label_names": _DERIVED_LABELS}

SHIPPED: dict[str, dict[str, Any]] = {
    "vision_msgs/msg/Detection2DArray": {
        "boxes": "detections", "x": "bbox.center.position.x", "y": "bbox.center.position.y",
        "w": "bbox.size_x", "h": "bbox.size_y", "anchor": "center",
        "label": "results.hypothesis.class_id", "score": "results.hypothesis.score"},
    "vision_msgs/msg/Detection3DArray": {
        "boxes": "detections", "center": "bbox.center.position",
        "orientation": "bbox.center.orientation", "size": "bbox.size",
        "label": "results.hypothesis.class_id", "score": "results.hypothesis.score"},
    "ros_yolo_msgs/msg/ObjectsInBoxes": {
        "boxes": "objects_vector", "x": "roi.x_offset", "y": "roi.y_offset", "w": "roi.width",
        "h": "roi.height", "label": "object.object_name", "score": "object.probability"},
    "object_msgs/msg/ObjectsInBoxes": {
        "boxes": "objects_vector", "x": "roi.x_offset", "y": "roi.y_offset", "w": "roi.width",
        "h": "roi.height", "label": "object.object_name", "score": "object.probability"},
    "object_pipeline_msgs/msg/ObjectsInBoxes3D": {
        "boxes": "objects_in_boxes", "min": "min", "max": "max"},
    "object_pipeline_msgs/msg/TrackedObjects": {
        "boxes": "tracked_objects", "x": "roi.x_offset", "y": "roi.y_offset", "w": "roi.width",
        "h": "roi.height", "id": "id"},
    "object_analytics_msgs/msg/ObjectsInBoxes3D": {
        "boxes": "objects_in_boxes", "min": "min", "max": "max"},
    "object_analytics_msgs/msg/TrackedObjects": {
        "boxes": "tracked_objects", "x": "roi.x_offset", "y": "roi.y_offset", "w": "roi.width",
        "h": "roi.height", "id": "id"},
    "autoware_perception_msgs/msg/DetectedObjects": _AUTOWARE_3D,
    "autoware_perception_msgs/msg/TrackedObjects": {**_AUTOWARE_3D, "id": "object_id"},
    "autoware_auto_perception_msgs/msg/DetectedObjects": _AUTOWARE_3D,
    "autoware_auto_perception_msgs/msg/TrackedObjects": {**_AUTOWARE_3D, "id": "object_id"},
    "derived_object_msgs/msg/ObjectArray": _DERIVED,
    "derived_object_msgs/msg/ObjectWithCovarianceArray": {
        **_DERIVED, "center": "pose.pose.position", "orientation": "pose.pose.orientation"},
}
"""Mappings that ship, by message type (ROS2 spelling; ROS1 ``pkg/Type`` is the same)."""


def shipped_for(msgtype: str) -> Mapping[str, Any] | None:
    """The shipped mapping of ``msgtype``, else ``None``."""
    return SHIPPED.get(_norm(msgtype))


def shipped_types() -> Iterator[str]:
    return iter(sorted(SHIPPED))
