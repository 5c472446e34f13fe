"""Reading a whole recording back in tests: messages by topic, and a TF buffer over it."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from replay.sources.recording import open_recording
from replay.tf import TransformBuffer


def read_topics(path: Path) -> dict[str, list[Any]]:
    """topic -> decoded messages (the project's reader) in log-time order."""
    out: dict[str, list[Any]] = defaultdict(list)
    with open_recording(path) as rec:
        for m in rec.messages():
            out[m.topic].append(m)
    return dict(out)


def tf_buffer(msgs: dict[str, list[Any]]) -> TransformBuffer:
    """Every ``/tf_static`` and ``/tf`` message of a recording, none dropped."""
    buf = TransformBuffer(cache_ns=10**12)
    for topic in ("/tf_static", "/tf"):
        for m in msgs.get(topic, []):
            buf.feed(m)
    return buf
