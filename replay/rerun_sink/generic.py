"""Messages without a dedicated converter: numbers as series, text as text, ROIs as boxes.

Any decoded message — a rosbags class (custom types from the recording's own definitions), a
typed view, a JSON object, a protobuf message — is walked field by field:

* numbers (and small fixed arrays, element by element) become one multi-column series per topic
  at ``topics/<topic>/values`` named by their flattened field paths (``pose.position.x``,
  ``wheels[1].speed``), with a unit appended where the field name says it (``voltage`` → ``V``);
* strings become one ``TextLog`` line at ``topics/<topic>/text`` when they change;
* a list of elements that carry a region of interest (``roi`` with ``x_offset``, ``y_offset``,
  ``width``, ``height``) is drawn as ``Boxes2D`` at ``topics/<topic>/roi`` (a 2D view), and a
  list of elements with ``min``/``max`` corners as ``Boxes3D`` at the topic in the header frame
  — the custom detection messages of many camera pipelines — labelled with the elements' name,
  score and id fields.

Headers, stamps, constants (ALL_CAPS names), byte blobs and long arrays are left out; a message
left with nothing to show is reported as not shown.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import rerun as rr

from replay.rerun_sink.stream import SinkStream
from replay.sources.base import Message

__all__ = ["UNIT_HINTS", "flatten", "show_generic"]

MAX_ARRAY = 16
"""Arrays up to this length are shown element by element; longer ones are left out."""
MAX_SERIES = 48
"""Columns per topic at most (the first ones in field order)."""
MAX_DEPTH = 6
MAX_TEXT_BYTES = 65536
"""Byte fields up to this size are read as text (JSON inside is walked like fields)."""

UNIT_HINTS: Mapping[str, str] = {
    "voltage": "V", "current": "A", "charge": "Ah", "capacity": "Ah",
    "design_capacity": "Ah", "percentage": "fraction", "temperature": "°C",
    "fluid_pressure": "Pa", "illuminance": "lx", "relative_humidity": "fraction",
    "range": "m", "min_range": "m", "max_range": "m", "altitude": "m", "field_of_view": "rad",
    "latitude": "°", "longitude": "°", "heading": "rad", "yaw": "rad", "pitch": "rad",
    "roll": "rad", "theta": "rad", "speed": "m/s", "linear_velocity": "m/s",
    "angular_velocity": "rad/s",
}
"""Field name → unit shown in the series name (names that say their unit need none)."""

_SKIP = frozenset({"header", "stamp", "seq", "frame_id", "child_frame_id", "timestamp"})
_LABEL_FIELDS = ("object_name", "class_name", "label_name", "name", "label", "class_id",
                 "class", "type")
_SCORE_FIELDS = ("probability", "score", "confidence", "prob")
_ID_FIELDS = ("id", "track_id", "tracking_id", "object_id")


def _fields(value: Any) -> Iterator[tuple[str, Any]] | None:
    """``(name, value)`` of a message-like object, ``None`` for a leaf."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return ((f.name, getattr(value, f.name)) for f in dataclasses.fields(value))
    names = getattr(value, "_fields", None)  # the typed views (NamedTuples)
    if isinstance(names, tuple) and isinstance(value, tuple):
        return zip(names, value, strict=True)
    if isinstance(names, tuple) and not isinstance(value, type):  # a lazy view (LaserScanView)
        return ((n, getattr(value, n)) for n in names)
    descriptor = getattr(value, "DESCRIPTOR", None)  # protobuf: every field, set or not
    if descriptor is not None and hasattr(value, "ListFields"):
        return (_pb_field(value, f.name) for f in descriptor.fields)
    if isinstance(value, dict):
        return ((str(k), v) for k, v in value.items())
    if hasattr(value, "__dict__") and not callable(value):
        return ((k, v) for k, v in vars(value).items() if not k.startswith("_"))
    return None


def _pb_field(message: Any, name: str) -> tuple[str, Any]:
    v = getattr(message, name)
    if not isinstance(v, str | bytes | int | float) and not hasattr(v, "DESCRIPTOR"):
        try:
            v = list(v)  # a repeated field
        except TypeError:
            return name, None
    return name, v


def _text_payload(raw: bytes) -> Any:
    """A byte field that holds UTF-8 text: its JSON value (an object or array), else the text;
    ``None`` for binary data."""
    if not raw or len(raw) > MAX_TEXT_BYTES:
        return None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        return None
    if not all(c.isprintable() or c in "\n\r\t" for c in text):
        return None
    stripped = text.strip()
    if stripped[:1] in ("{", "["):
        try:
            parsed = json.loads(stripped)
        except ValueError:
            return stripped
        if isinstance(parsed, dict | list):
            return parsed
    return stripped or None


def _unit(name: str) -> str:
    leaf = name.rsplit(".", 1)[-1].split("[", 1)[0]
    unit = UNIT_HINTS.get(leaf)
    return f"{name} ({unit})" if unit else name


def flatten(
    value: Any, prefix: str = "", depth: int = 0
) -> tuple[list[tuple[str, float]], list[tuple[str, str]]]:
    """The numbers and strings of a message, with flattened field names."""
    numbers: list[tuple[str, float]] = []
    texts: list[tuple[str, str]] = []
    _walk(value, prefix, depth, numbers, texts)
    return numbers, texts


def _walk(value: Any, name: str, depth: int, numbers: list[tuple[str, float]],
          texts: list[tuple[str, str]]) -> None:  # fmt: skip
    if len(numbers) >= MAX_SERIES or depth > MAX_DEPTH:
        return
    if isinstance(value, bool | np.bool_):
        numbers.append((name or "value", float(value)))
        return
    if isinstance(value, int | float | np.integer | np.floating):
        numbers.append((name or "value", float(value)))
        return
    if isinstance(value, str):
        if value:
            texts.append((name or "text", value))
        return
    if isinstance(value, bytes | bytearray | memoryview):
        payload = _text_payload(bytes(value))
        if isinstance(payload, str):
            texts.append((name or "text", payload))
        elif payload is not None:
            _walk(payload, name, depth + 1, numbers, texts)
        return
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "biuf" and 0 < value.size <= MAX_ARRAY and value.dtype != np.uint8:
            for i, v in enumerate(value.reshape(-1).tolist()):
                numbers.append((f"{name}[{i}]", float(v)))
        return
    if isinstance(value, list | tuple) and not hasattr(value, "_fields"):
        if 0 < len(value) <= MAX_ARRAY:
            for i, v in enumerate(value):
                _walk(v, f"{name}[{i}]", depth + 1, numbers, texts)
        return
    items = _fields(value)
    if items is None:
        return
    for key, v in items:
        if key in _SKIP or (key.isupper() and key.replace("_", "").isalnum()):
            continue
        if key.startswith("__"):
            continue
        _walk(v, f"{name}.{key}" if name else key, depth + 1, numbers, texts)


# -- detection-like messages ----------------------------------------------------------------------


def _get(value: Any, name: str) -> Any:
    if isinstance(value, dict):
        return value.get(name)
    return getattr(value, name, None)


def _is_roi(value: Any) -> bool:
    return value is not None and all(
        isinstance(_get(value, k), int | float | np.integer | np.floating)
        for k in ("x_offset", "y_offset", "width", "height")
    )


def _is_point(value: Any) -> bool:
    return value is not None and all(
        isinstance(_get(value, k), int | float | np.integer | np.floating) for k in "xyz"
    )


def _find(value: Any, names: tuple[str, ...], kinds: type | tuple[type, ...],
          depth: int = 0) -> Any:  # fmt: skip
    """The first field called one of ``names`` of type ``kinds``, searched one level deep."""
    for n in names:
        v = _get(value, n)
        if isinstance(v, kinds) and not isinstance(v, bool):
            return v
    if depth == 0:
        items = _fields(value)
        for _key, sub in items or ():
            if _fields(sub) is not None and not isinstance(sub, list | tuple | str):
                found = _find(sub, names, kinds, depth + 1)
                if found is not None:
                    return found
    return None


def _element_label(el: Any) -> str:
    parts = []
    label = _find(el, _LABEL_FIELDS, (str, int, np.integer))
    if label is not None and label != "":
        parts.append(str(label))
    ident = _find(el, _ID_FIELDS, (int, np.integer, str))
    if ident is not None and ident != "":
        parts.append(f"#{ident}")
    score = _find(el, _SCORE_FIELDS, (float, np.floating))
    if score is not None and math.isfinite(float(score)):
        parts.append(f"{float(score):.2f}")
    return " ".join(parts)


def _box_lists(data: Any) -> Iterator[tuple[str, list[Any]]]:
    """Top-level list fields whose elements carry an ROI or min/max corners."""
    for key, value in _fields(data) or ():
        if isinstance(value, list | tuple) and value and not hasattr(value, "_fields"):
            first = value[0]
            if _is_roi(_get(first, "roi")) or (_is_point(_get(first, "min"))
                                               and _is_point(_get(first, "max"))):
                yield key, list(value)


def show_boxes(out: SinkStream, msg: Message, entity: str) -> bool:
    """Detection-like lists as boxes; ``False`` when the message has none."""
    lists = list(_box_lists(msg.data))
    if not lists:
        return False
    frame = str(_get(_get(msg.data, "header"), "frame_id") or "")
    for _key, elements in lists:
        labels = [_element_label(el) for el in elements]
        rois = [_get(el, "roi") for el in elements]
        if all(_is_roi(r) for r in rois):
            xywh = np.asarray([[float(r.x_offset), float(r.y_offset), float(r.width),
                                float(r.height)] for r in rois], dtype=np.float64)  # fmt: skip
            path = f"{entity}/roi"
            out.image(path, rr.Boxes2D(array=xywh.reshape(-1, 4), array_format=rr.Box2DFormat.XYWH,
                                       labels=labels))  # fmt: skip
        mins = [_get(el, "min") for el in elements]
        maxs = [_get(el, "max") for el in elements]
        if all(_is_point(p) for p in (*mins, *maxs)):
            lo = np.asarray([[float(p.x), float(p.y), float(p.z)] for p in mins])
            hi = np.asarray([[float(p.x), float(p.y), float(p.z)] for p in maxs])
            out.ensure_frame(entity, frame)
            out.stream.log(entity, rr.Boxes3D(centers=(lo + hi) / 2.0,
                                              half_sizes=np.abs(hi - lo) / 2.0, labels=labels))
    return True


_LAT = ("lat", "latitude")
_LON = ("lon", "lng", "longitude")


def _geo(out: SinkStream, entity: str, numbers: list[tuple[str, float]]) -> None:
    """A message with a latitude and a longitude (an AIS report, a GPS fix) on the map."""
    leaves = {n.rsplit(".", 1)[-1]: v for n, v in numbers}
    lat = next((leaves[k] for k in _LAT if k in leaves), None)
    lon = next((leaves[k] for k in _LON if k in leaves), None)
    if lat is None or lon is None or not (-90 <= lat <= 90 and -180 <= lon <= 180):
        return
    path = f"{entity}/geo"
    out.stream.log(path, rr.GeoPoints(lat_lon=[[lat, lon]], radii=rr.Radius.ui_points(4.0)))
    out.geo_entities.add(path)


def show_generic(out: SinkStream, msg: Message, entity: str) -> bool:
    """Boxes, numbers and text of a message without a converter; ``False`` if none."""
    if show_boxes(out, msg, entity):
        return True
    numbers, texts = flatten(msg.data)
    if not numbers and not texts:
        return False
    if numbers:
        _geo(out, entity, numbers)
        names = tuple(_unit(n) for n, _ in numbers)
        out.series(f"{entity}/values", names, tuple(v for _, v in numbers),
                   log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns,
                   frame_index=out.frame_index)  # fmt: skip
    if texts:
        line = texts[0][1] if len(texts) == 1 else "; ".join(f"{k}: {v}" for k, v in texts)
        if out.text_changed(f"{entity}/text", line):
            out.stream.log(f"{entity}/text", rr.TextLog(line[:2000]))
    return True
