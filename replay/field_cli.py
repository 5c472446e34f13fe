"""What ``echo --fields`` and ``echo --map`` print: a message type's field paths (to write a
mapping with) and a topic's messages through a mapping (to try one before the pipeline uses it)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

from replay.errors import ReplayError
from replay.field_map import FieldMap, field_map_from_table, shipped_for, type_fields

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from replay.sources import Recording

__all__ = ["field_lines", "map_from_options", "mapped_lines"]


def _builtin_store(msgtype: str) -> Typestore:
    from replay.sources.msg_path import active_msg_paths, store_with
    from replay.sources.typestores import ros1_typestore, ros2_typestore

    paths = active_msg_paths()
    candidates = ([store_with(False, None, paths), store_with(True, None, paths)] if paths
                  else [ros2_typestore(), ros1_typestore()])
    name = msgtype if "/msg/" in msgtype else msgtype.replace("/", "/msg/", 1)
    for store in candidates:
        if name in store.fielddefs:
            return store
    raise ReplayError(f"unknown message type {msgtype!r}: not a built-in ROS type (give a "
                      "recording that embeds it, or its .msg/.idl folder with --msg-path DIR)")


def field_lines(what: str, rec: Recording | None) -> Iterator[str]:
    """``what`` (a type, or a topic of ``rec``): its type, then one line per field path."""
    store: Typestore | None
    if rec is not None and what.startswith("/"):
        msgtype, store = rec.typestore(what)
    elif rec is not None:
        topic = next((t.name for t in rec.topics if t.msgtype.replace("/msg/", "/") ==
                      what.replace("/msg/", "/")), None)
        msgtype, store = rec.typestore(topic) if topic else (what, _builtin_store(what))
    else:
        msgtype, store = what, _builtin_store(what)
    if store is None:
        raise ReplayError(f"{what}: not a ROS message type (JSON and protobuf channels list "
                          "their fields with echo --json)")
    rows = type_fields(store, msgtype)
    width = max((len(p) for p, _ in rows), default=0)
    yield msgtype
    for path, typ in rows:
        yield f"  {path:<{width}}  {typ}"
    shipped = shipped_for(msgtype)
    if shipped:
        keys = " ".join(f"{k}={v!r}" for k, v in shipped.items() if k != "label_names")
        yield f"shipped mapping: {keys}"


def map_from_options(options: Sequence[str], msgtype: str, *, where: str) -> FieldMap:
    """A mapping from ``KEY=PATH`` options over the type's shipped one."""
    table: dict[str, Any] = dict(shipped_for(msgtype) or {})
    for opt in options:
        if opt == "shipped":
            continue
        key, eq, value = opt.partition("=")
        if not eq:
            raise ReplayError(f"--map {opt!r}: expected KEY=PATH (boxes=objects, x=roi.x_offset)")
        table[key.strip()] = (value.strip().lower() == "true") if key.strip() == "tracks" else (
            value.strip())
    if not set(table) & {"x", "x1", "center", "min"}:
        raise ReplayError(f"{where}: no shipped mapping for {msgtype}; give --map KEY=PATH "
                          f"(fusion-replay echo --fields {msgtype} lists its fields)")
    return field_map_from_table(table, where=where, msgtype=msgtype)


def mapped_lines(rec: Recording, topic: str, options: Sequence[str],
                 limit: int | None) -> Iterator[str]:
    """Each message of ``topic`` as the boxes (or tracks) its mapping makes."""
    from replay.products import Tracks

    msgtype, store = rec.typestore(topic)
    fmap = map_from_options(options, msgtype, where=f"--map ({topic})")
    if store is not None:
        fmap.check(store, msgtype)
    for n, msg in enumerate(rec.messages(topics=[topic])):
        if limit is not None and n >= limit:
            break
        product = fmap.apply(msg.data, stamp_ns=msg.stamp_ns)
        boxes = product.boxes if isinstance(product, Tracks) else product
        yield (f"--- {topic}  {type(product).__name__}  stamp {msg.stamp_ns}  "
               f"frame {boxes.frame_id!r}  {len(boxes.labels) or _count(boxes)} boxes")
        for i in range(_count(boxes)):
            yield "  " + _box_line(boxes, i)


def _count(boxes: Any) -> int:
    arr = getattr(boxes, "xyxy", None)
    return int((arr if arr is not None else boxes.centers_m).shape[0])


def _box_line(boxes: Any, i: int) -> str:
    parts = []
    if boxes.ids.size:
        parts.append(f"id {int(boxes.ids[i])}")
    if boxes.labels:
        parts.append(f"{boxes.labels[i]!r}")
    if boxes.scores.size:
        parts.append(f"score {float(boxes.scores[i]):.3f}")
    if hasattr(boxes, "xyxy"):
        x1, y1, x2, y2 = (float(v) for v in boxes.xyxy[i])
        parts.append(f"xyxy [{x1:.1f}, {y1:.1f}, {x2:.1f}, {y2:.1f}]")
    else:
        c, s = boxes.centers_m[i], boxes.sizes_m[i]
        parts.append(f"center [{c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}] m  size "
                     f"[{s[0]:.3f}, {s[1]:.3f}, {s[2]:.3f}] m  yaw {float(boxes.yaw_rad[i]):.3f}")
    return "  ".join(parts)
