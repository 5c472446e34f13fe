"""Decoded messages as plain data (dicts, lists, numbers, strings) for ``echo`` and tests.

Whatever a reader decoded — a rosbags class, a typed numpy view, a JSON namespace, a protobuf
message — becomes the same plain tree with the ROS field names. Constants (ALL_CAPS) are left
out; numpy arrays become lists (``uint8`` ones and byte strings become base64 text in JSON,
see :func:`to_json`); non-finite floats become ``"nan"``, ``"inf"``, ``"-inf"`` in JSON.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
from typing import Any

import numpy as np

__all__ = ["plain", "to_json", "to_text"]


def _is_constant(name: str) -> bool:
    return name.isupper() and name.replace("_", "").isalnum()


def plain(value: Any, *, bytes_as: str = "list") -> Any:
    """``value`` as plain data; ``bytes_as="base64"`` turns byte blobs into base64 text."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes | bytearray | memoryview):
        raw = bytes(value)
        return base64.b64encode(raw).decode("ascii") if bytes_as == "base64" else list(raw)
    if isinstance(value, np.ndarray):
        if value.dtype == np.uint8 and bytes_as == "base64":
            return base64.b64encode(value.tobytes()).decode("ascii")
        if value.dtype.names:
            return [plain(v, bytes_as=bytes_as) for v in value.tolist()]
        return value.tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name), bytes_as=bytes_as)
                for f in dataclasses.fields(value)
                if not _is_constant(f.name) and not f.name.startswith("__")}
    names = getattr(value, "_fields", None)
    if isinstance(names, tuple) and isinstance(value, tuple):
        return {n: plain(v, bytes_as=bytes_as) for n, v in zip(names, value, strict=True)}
    if isinstance(names, tuple) and not isinstance(value, type):  # a lazy view (LaserScanView)
        return {n: plain(getattr(value, n), bytes_as=bytes_as) for n in names}
    if isinstance(value, list | tuple):
        return [plain(v, bytes_as=bytes_as) for v in value]
    if isinstance(value, dict):
        return {str(k): plain(v, bytes_as=bytes_as) for k, v in value.items()}
    if hasattr(value, "DESCRIPTOR") and hasattr(value, "ListFields"):
        from google.protobuf.json_format import MessageToDict

        return MessageToDict(value, preserving_proto_field_name=True)
    if hasattr(value, "__dict__"):
        return {k: plain(v, bytes_as=bytes_as) for k, v in vars(value).items()
                if not k.startswith("_") and not _is_constant(k)}
    return str(value)


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def to_json(doc: Any) -> str:
    """One line of strict JSON (non-finite floats as strings)."""
    return json.dumps(_finite(doc), separators=(",", ":"), ensure_ascii=False)


def to_text(value: Any, *, indent: int = 0, max_items: int = 16) -> list[str]:
    """``value`` (plain data) as indented ``name: value`` lines, the way ``ros2 topic echo``
    prints; lists longer than ``max_items`` are shortened (``... (N values)``)."""
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        for k, v in value.items():
            if isinstance(v, dict | list) and v and not _flat_list(v):
                lines.append(f"{pad}{k}:")
                lines.extend(to_text(v, indent=indent + 1, max_items=max_items))
            else:
                lines.append(f"{pad}{k}: {_scalar(v, max_items)}")
        return lines
    if isinstance(value, list):
        shown = value[:max_items]
        for v in shown:
            if isinstance(v, dict):
                inner = to_text(v, indent=indent + 1, max_items=max_items)
                lines.append(f"{pad}- {inner[0].strip()}" if inner else f"{pad}- {{}}")
                lines.extend(inner[1:])
            else:
                lines.append(f"{pad}- {_scalar(v, max_items)}")
        if len(value) > max_items:
            lines.append(f"{pad}... ({len(value)} items)")
        return lines
    return [f"{pad}{_scalar(value, max_items)}"]


def _flat_list(v: Any) -> bool:
    return isinstance(v, list) and all(not isinstance(x, dict | list) for x in v)


def _scalar(v: Any, max_items: int) -> str:
    if isinstance(v, list):
        if len(v) > max_items:
            head = ", ".join(_scalar(x, max_items) for x in v[:max_items])
            return f"[{head}, ...] ({len(v)} values)"
        return "[" + ", ".join(_scalar(x, max_items) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, dict):
        return "{}"
    return str(v)
