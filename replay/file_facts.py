"""What ``info`` says about each storage file: size, compression, chunks, span and gaps.

Read from each file's own index (an MCAP summary, a ROS1 bag's chunk infos, a ROS2 bag's
metadata and its sqlite3 tables) without decoding messages, so ``info`` stays fast; plus the
notes ``info`` adds about recordings opened together (spans that do not overlap).
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from replay.clocks import describe_span
from replay.errors import FusionReplayError

__all__ = [
    "DEFAULT_GAP_S",
    "FileFacts",
    "Gap",
    "file_facts",
    "merge_notes",
    "recording_files",
    "timeline_gaps",
]

DEFAULT_GAP_S = 10.0
"""Stretches without any message longer than this are reported as gaps."""
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_ROS1_MAGIC = b"#ROSBAG V2.0\n"


@dataclass(frozen=True, slots=True, kw_only=True)
class Gap:
    after_ns: int
    duration_ns: int


@dataclass(slots=True, kw_only=True)
class FileFacts:
    """One storage file (an ``.mcap``, a ``.bag``, a ``.db3``)."""

    path: str
    format: str
    size_bytes: int
    compression: dict[str, int] = field(default_factory=dict)
    """Compression → number of chunks (``none`` for uncompressed ones); for ROS2 sqlite3
    bags the bag's ``compression_format``/``compression_mode``."""
    chunks: int | None = None
    messages: int | None = None
    start_ns: int | None = None
    end_ns: int | None = None
    gaps: list[Gap] = field(default_factory=list)
    indexed: bool = True
    """False for an MCAP without a summary or a bag without index (``reindex`` it)."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "format": self.format, "size_bytes": self.size_bytes,
            "compression": dict(self.compression), "chunks": self.chunks,
            "messages": self.messages, "start_ns": self.start_ns, "end_ns": self.end_ns,
            "indexed": self.indexed,
            "gaps": [{"after_ns": g.after_ns, "duration_ns": g.duration_ns} for g in self.gaps],
        }


def recording_files(paths: Sequence[Path]) -> list[tuple[Path, dict[str, Any]]]:
    """The storage files behind ``paths`` (a ROS2 bag directory's files, with its metadata)."""
    from replay.sources.ros2_backend import storage_files

    out: list[tuple[Path, dict[str, Any]]] = []
    for p in paths:
        if p.is_dir() or p.name == "metadata.yaml":
            files, info = storage_files(p if p.is_dir() else p.parent)
            out.extend((f, info) for f in files)
        else:
            out.append((p, {}))
    return out


def _gaps(spans: list[tuple[int, int]], gap_ns: int) -> list[Gap]:
    """Gaps between time ranges (chunks), longer than ``gap_ns``."""
    gaps: list[Gap] = []
    reach: int | None = None
    for start, end in sorted(spans):
        if reach is not None and start - reach > gap_ns:
            gaps.append(Gap(after_ns=reach, duration_ns=start - reach))
        reach = end if reach is None else max(reach, end)
    return gaps


def _mcap(path: Path, facts: FileFacts, gap_ns: int) -> None:
    """Chunks, compression, messages and span from the summary (footer → chunk indexes →
    each chunk's header, and the statistics), every length checked by the project's record
    parsers: a file without an intact summary leaves ``indexed`` false."""
    import mmap

    from replay.sources.mcap_records import (
        FOOTER,
        MAGIC,
        OP_CHUNK,
        OP_CHUNK_INDEX,
        OP_FOOTER,
        OP_STATISTICS,
        REC,
        McapDamageError,
        parse_chunk,
        parse_chunk_index,
        records,
    )

    stats = struct.Struct("<QHIIIIQQ")
    try:
        with (path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m,
              memoryview(m) as buf):
            size = len(buf)
            tail = size - len(MAGIC) - 9 - FOOTER.size
            if tail < len(MAGIC) or buf[size - len(MAGIC):] != MAGIC:
                facts.indexed = False
                return
            op, _length = REC.unpack_from(buf, tail)
            summary_start = FOOTER.unpack_from(buf, tail + 9)[0] if op == OP_FOOTER else 0
            if not len(MAGIC) < summary_start <= tail:
                facts.indexed = False
                return
            spans: list[tuple[int, int]] = []
            for op, start, stop in records(buf, summary_start, tail):
                if op == OP_CHUNK_INDEX:
                    index = parse_chunk_index(buf, start, stop)
                    spans.append((index.start_ns, index.end_ns))
                    at = index.offset
                    if at + 9 > size or buf[at] != OP_CHUNK:
                        raise McapDamageError(start, "a chunk index points to no chunk")
                    (length,) = struct.unpack_from("<Q", buf, at + 1)
                    kind = parse_chunk(buf, at + 9, min(at + 9 + length, size)).compression
                    kind = kind or "none"
                    facts.compression[kind] = facts.compression.get(kind, 0) + 1
                elif op == OP_STATISTICS and stop - start >= stats.size:
                    count, *_rest, first, last = stats.unpack_from(buf, start)
                    facts.messages = int(count)
                    if count:
                        facts.start_ns, facts.end_ns = int(first), int(last)
    except (McapDamageError, OSError, ValueError, struct.error):
        facts.compression.clear()
        facts.messages = facts.start_ns = facts.end_ns = None
        facts.indexed = False
        return
    facts.chunks = len(spans)
    facts.gaps = _gaps(spans, gap_ns)


def _ros1(path: Path, facts: FileFacts, gap_ns: int) -> None:
    """Chunks, compression, messages and span from the bag's index (bag header → chunk info
    records → each chunk's header), read with the project's bounds-checked record reader: a
    damaged index leaves ``indexed`` false (``info --salvage`` or ``reindex`` read the rest)."""
    import mmap

    from replay.sources.ros1_records import (
        OP_BAGHEADER,
        OP_CHUNK,
        OP_CHUNK_INFO,
        ROS1_MAGIC,
        DamageError,
        read_record,
    )

    try:
        with (path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m,
              memoryview(m) as buf):
            size = len(buf)
            header = read_record(buf, len(ROS1_MAGIC), size)
            index_pos = header.u64("index_pos") if header.op == OP_BAGHEADER else 0
            if not header.end <= index_pos < size:
                facts.indexed = False
                return
            spans: list[tuple[int, int]] = []
            pos, messages = index_pos, 0
            while pos < size:
                rec = read_record(buf, pos, size)
                if rec.end > size:
                    raise DamageError(pos, "an index record runs past the end")
                if rec.op == OP_CHUNK_INFO:
                    spans.append((rec.time("start_time"), rec.time("end_time")))
                    messages += sum(
                        int.from_bytes(buf[i + 4:i + 8], "little")
                        for i in range(rec.data, rec.end - 7, 8)
                    )
                    chunk = read_record(buf, rec.u64("chunk_pos"), size)
                    kind = chunk.text("compression") if chunk.op == OP_CHUNK else "?"
                    facts.compression[kind] = facts.compression.get(kind, 0) + 1
                pos = rec.end
    except (DamageError, OSError, ValueError):
        facts.compression.clear()
        facts.indexed = False
        return
    facts.chunks = len(spans)
    facts.messages = messages
    if spans:
        facts.start_ns = min(s for s, _ in spans)
        facts.end_ns = max(e for _, e in spans)
    facts.gaps = _gaps(spans, gap_ns)


def _sqlite(path: Path, facts: FileFacts, info: dict[str, Any], gap_ns: int) -> None:
    fmt = str(info.get("compression_format") or "")
    mode = str(info.get("compression_mode") or "")
    facts.compression = {f"{fmt} ({mode.lower()})" if fmt else "none": 1}
    # A plain "file:" URI would cut the name at "#" or "?" and let sqlite create that file.
    uri = path.resolve().as_uri() + "?mode=ro&immutable=1"
    try:
        con = sqlite3.connect(uri, uri=True)
    except sqlite3.Error:
        facts.indexed = False
        return
    try:
        count, first, last = con.execute(
            "SELECT COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
        facts.messages = int(count)
        facts.start_ns, facts.end_ns = first, last
        rows = con.execute(
            "SELECT prev, gap FROM (SELECT LAG(timestamp) OVER (ORDER BY timestamp) AS prev, "
            "timestamp - LAG(timestamp) OVER (ORDER BY timestamp) AS gap FROM messages) "
            "WHERE gap > ? ORDER BY prev", (gap_ns,)).fetchall()
        facts.gaps = [Gap(after_ns=int(p), duration_ns=int(g)) for p, g in rows]
    except sqlite3.Error:
        facts.indexed = False
    finally:
        con.close()


def file_facts(path: Path, info: dict[str, Any] | None = None, *,
               gap_s: float = DEFAULT_GAP_S) -> FileFacts:  # fmt: skip
    """The facts of one storage file (``info``: its ROS2 bag's metadata, if any)."""
    gap_ns = round(gap_s * 1e9)
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            magic = f.read(16)
    except OSError as err:
        raise FusionReplayError(f"{path}: cannot read ({err.strerror})") from None
    if path.name.endswith(".zstd"):
        facts = FileFacts(path=str(path), format="zstd", size_bytes=size,
                          compression={"zstd (file)": 1})
    elif magic.startswith(_MCAP_MAGIC):
        facts = FileFacts(path=str(path), format="mcap", size_bytes=size)
        _mcap(path, facts, gap_ns)
    elif magic.startswith(_ROS1_MAGIC):
        facts = FileFacts(path=str(path), format="ros1", size_bytes=size)
        _ros1(path, facts, gap_ns)
    elif magic.startswith(b"SQLite format 3\x00"):
        facts = FileFacts(path=str(path), format="ros2-sqlite3", size_bytes=size)
        _sqlite(path, facts, info or {}, gap_ns)
    else:
        facts = FileFacts(path=str(path), format="?", size_bytes=size, indexed=False)
    return facts


EXACT_GAPS_MAX_BYTES = 512 << 20
"""Up to this much data, gaps come from every message's log time; beyond, from the chunk
indexes (a gap inside one chunk is then missed)."""


def timeline_gaps(rec: Any, files: Sequence[FileFacts], *,
                  gap_s: float = DEFAULT_GAP_S) -> list[Gap]:  # fmt: skip
    """Stretches of the recording's timeline without any message longer than ``gap_s``."""
    gap_ns = round(gap_s * 1e9)
    if sum(f.size_bytes for f in files) > EXACT_GAPS_MAX_BYTES:
        return sorted((g for f in files for g in f.gaps), key=lambda g: g.after_ns)
    gaps: list[Gap] = []
    prev: int | None = None
    for raw in rec.raw_messages():
        t = raw.log_time_ns
        if prev is not None and t - prev > gap_ns:
            gaps.append(Gap(after_ns=prev, duration_ns=t - prev))
        prev = t if prev is None else max(prev, t)
    return gaps


def merge_notes(spans: Sequence[tuple[str, int | None, int | None]]) -> list[str]:
    """Notes on recordings opened together (``(name, start, end)`` per path): spans that do
    not overlap, and how much of the merged duration is the time between them."""
    known = sorted((s, e, n) for n, s, e in spans if s is not None and e is not None)
    if len(known) < 2:
        return []
    notes = []
    total = max(e for _, e, _ in known) - known[0][0]
    apart = 0
    for (_s0, e0, n0), (s1, _e1, n1) in pairwise(known):
        if s1 > e0:
            apart += s1 - e0
            notes.append(f"{n1} starts {describe_span(s1 - e0)} after {n0} ends: they do not "
                         "overlap")  # fmt: skip
    if apart and total and apart > total / 2:
        notes.append(f"the merged duration is mostly time between unrelated recordings "
                     f"({describe_span(apart)} of {describe_span(total)}); open them apart "
                     "unless they belong together")  # fmt: skip
    return notes
