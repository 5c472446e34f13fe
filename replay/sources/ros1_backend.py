"""ROS1 ``.bag`` (format 2.0) reader: the bag's index, or a record scan for salvage.

Chunk compression none, bz2 and lz4. Every record goes through the bounds-checked reader of
:mod:`replay.sources.ros1_records` and every chunk through :mod:`replay.sources.compression`.

An indexed bag is read through its index (connection and chunk-info records at ``index_pos``,
the index data records after each chunk), in rosbags' order: time, then chunk position, then
offset. A bag whose index is missing or damaged (cut, or never indexed, as a crashed ``rosbag
record`` leaves it) raises unless opened with ``salvage=True``, which scans every record from
the start (the index, where it can be read, only says where the next chunk starts after a
damaged record), keeps every message whose record is intact, also from a chunk cut short or
damaged part-way, and reports what it skipped.

An index that is whole but disagrees with the chunks (the bag header's counts, a chunk info's
counts against its index data records, a connection record of the index against the one in the
chunk that first uses it) is not trusted: the bag is read front to back by its chunks, with one
warning naming the file and the disagreement (damage found then still raises).
"""

from __future__ import annotations

import contextlib
import itertools
import mmap
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from replay.errors import RecordingError, RecordingWarning
from replay.progress import bytes_bar
from replay.sources.base import BackendBase, Channel, RawItem, SalvageReport
from replay.sources.columns import Batch
from replay.sources.compression import KINDS, Prefix, decompress, decompress_prefix
from replay.sources.files import file_size, open_binary
from replay.sources.ros1_records import (
    IDX_DTYPE,
    OP_BAGHEADER,
    OP_CHUNK,
    OP_CHUNK_INFO,
    OP_CONNECTION,
    OP_IDXDATA,
    OP_MSGDATA,
    ROS1_MAGIC,
    DamageError,
    Record,
    normalize_ros1_type,
    read_fields,
    read_record,
)

__all__ = ["ROS1_MAGIC", "Ros1Backend", "normalize_ros1_type"]

_HINT = " (use --salvage to read every intact message)"
_NO_INDEX = "the bag index is missing or damaged (the file was cut or never indexed)"
I64 = npt.NDArray[np.int64]
_MSG_FIELDS = {
    "conn": [("conn_len", "<u4"), ("conn_name", "S5"), ("conn", "<u4")],
    "op": [("op_len", "<u4"), ("op_name", "S3"), ("op", "u1")],
    "time": [("time_len", "<u4"), ("time_name", "S5"), ("sec", "<u4"), ("nsec", "<u4")],
}
_MSG_HEADERS = [np.dtype([f for name in names for f in _MSG_FIELDS[name]])
                for names in itertools.permutations(_MSG_FIELDS)]
"""The headers rosbag writes for a message data record: its three fields in any order (C++
rosbag sorts them by name, Python rosbag writes time, conn, op)."""
_MSG_HEADER_BYTES = _MSG_HEADERS[0].itemsize
_MSG_TEMPLATE: dict[str, object] = {"conn_len": 9, "conn_name": b"conn=", "op_len": 4,
                                    "op_name": b"op=", "op": 2, "time_len": 13,
                                    "time_name": b"time="}


class _DisagreeError(DamageError):
    """The index is whole but disagrees with the chunks (internal: the reader scans)."""


@dataclass(slots=True)
class _Conn:
    id: int
    topic: str
    msgtype: str
    msgdef: str


@dataclass(slots=True)
class _Chunk:
    start: int
    compression: str
    size: int
    """Decompressed size, as the chunk header gives it."""
    data: int
    stop: int
    """End of the chunk's data in the file (clipped to the file for a cut chunk)."""


def _connection(buf: bytes | memoryview, rec: Record) -> _Conn:
    """A connection record (its data is a second field list: type, definition, ...)."""
    cid = rec.u32("conn")
    topic = rec.text("topic")
    body = Record(rec.start, rec.op, read_fields(buf, rec.data, rec.end, rec.start), 0, 0)
    return _Conn(cid, topic, normalize_ros1_type(body.text("type")),
                 body.text("message_definition") if "message_definition" in body.fields else "")


def _chunk_counts(buf: bytes | memoryview, info: Record) -> dict[int, int]:
    """Messages per connection that a chunk info record lists (connections with none are
    left out, as the index data records leave them out)."""
    n = info.u32("count")
    if info.end - info.data != 8 * n or info.u32("ver") != 1:
        raise info.damage(f"{_NO_INDEX}: a chunk info record of {n} connections has "
                          f"{info.end - info.data} bytes")
    pairs = np.frombuffer(buf, dtype="<u4", count=2 * n, offset=info.data).reshape(n, 2)
    return {int(c): int(k) for c, k in pairs.tolist() if k}


class Ros1Backend(BackendBase):
    """Reads one ROS1 bag."""

    format = "ros1"

    def __init__(self, path: Path, *, salvage: bool = False, label: str | None = None) -> None:
        self.path = label or str(path)
        """The file as errors and reports name it (``label``: a decompressed copy's source)."""
        self._salvage: SalvageReport | None = SalvageReport(path=self.path) if salvage else None
        self._conns: dict[int, _Conn] = {}
        self._chunks: list[_Chunk] = []
        self._cached: tuple[int, bytes | memoryview] = (-1, b"")
        self._file = open_binary(path)
        try:
            size = file_size(self._file, path)
            if size < len(ROS1_MAGIC) + 8:
                raise RecordingError(self.path, "not a ROS1 bag (too short)", offset=0)
            self._map: mmap.mmap | None = mmap.mmap(self._file.fileno(), 0,
                                                    access=mmap.ACCESS_READ)
            self._buf = memoryview(self._map)
            if bytes(self._buf[: len(ROS1_MAGIC)]) != ROS1_MAGIC:
                raise RecordingError(self.path, "not a ROS1 bag (bad magic)", offset=0)
            if salvage:
                entries = self._scan()
            else:
                try:
                    entries = self._read_index()
                    self._check_connections(entries)
                except _DisagreeError as err:
                    warnings.warn(RecordingWarning(
                        f"{self.path}: {err.reason} (byte {err.offset}); read front to back "
                        "by its chunks instead"), stacklevel=2)
                    self._conns.clear()
                    self._chunks.clear()
                    self._cached = (-1, b"")
                    entries = self._scan()
                except DamageError as err:
                    raise RecordingError(self.path, err.reason + _HINT, offset=err.offset) from None
        except BaseException:
            self.close()
            raise
        self._index(entries)

    # -- the index -----------------------------------------------------------------------------

    def _read_index(self) -> list[tuple[I64, I64, I64, I64]]:
        """(time, chunk, offset, connection) arrays from the bag's index records."""
        buf = self._buf
        size = len(buf)
        header = read_record(buf, len(ROS1_MAGIC), size)
        if header.op != OP_BAGHEADER:
            raise DamageError(len(ROS1_MAGIC), "the bag does not start with a bag header record")
        index_pos = header.u64("index_pos")
        conn_count, chunk_count = header.u32("conn_count"), header.u32("chunk_count")
        if index_pos == 0 or not header.end <= index_pos < size:
            raise DamageError(len(ROS1_MAGIC), _NO_INDEX)
        infos: list[Record] = []
        pos = index_pos
        while pos < size:
            rec = read_record(buf, pos, size)
            if rec.end > size:
                raise DamageError(pos, f"{_NO_INDEX}: an index record runs past the end")
            if rec.op == OP_CONNECTION:
                conn = _connection(buf, rec)
                self._conns.setdefault(conn.id, conn)
            elif rec.op == OP_CHUNK_INFO:
                infos.append(rec)
            else:
                raise DamageError(pos, f"{_NO_INDEX}: a record of op {rec.op} in the index")
            pos = rec.end
        if len(self._conns) != conn_count or len(infos) != chunk_count:
            raise _DisagreeError(index_pos, f"the index holds {len(self._conns)} connections and "
                                            f"{len(infos)} chunks, the bag header gives "
                                            f"{conn_count} and {chunk_count}")
        counts = {info.u64("chunk_pos"): _chunk_counts(buf, info) for info in infos}
        entries: list[tuple[I64, I64, I64, I64]] = []
        for chunk_no, chunk_pos in enumerate(sorted(counts)):
            if not len(ROS1_MAGIC) <= chunk_pos < index_pos:
                raise DamageError(index_pos, f"{_NO_INDEX}: a chunk at byte {chunk_pos}")
            found = list(self._chunk_index(chunk_no, chunk_pos, index_pos))
            listed = {int(conn[0]): int(times.size) for times, _c, _o, conn in found}
            if listed != counts[chunk_pos]:
                raise _DisagreeError(chunk_pos, "the chunk's index data records disagree with "
                                                "its chunk info")
            entries.extend(found)
        return entries

    def _check_connections(self, entries: list[tuple[I64, I64, I64, I64]]) -> None:
        """Compare each connection record of the index with the one in the chunk of the
        connection's first message (where ``rosbag record`` writes it): the chunks that hold a
        first message are decompressed and their records walked, the rest is not touched."""
        first: dict[int, int] = {}
        for _times, chunks, _offsets, conns in entries:
            if chunks.size:
                cid, chunk_no = int(conns[0]), int(chunks.min())
                first[cid] = min(first.get(cid, chunk_no), chunk_no)
        for chunk_no in sorted(set(first.values()), reverse=True):  # chunk 0 stays cached
            chunk = self._chunks[chunk_no]
            content = self._content(chunk_no)
            # A connection's record precedes its first message: the walk stops once every
            # connection first used here has shown its record (at the end of the chunk where
            # one has none here: a writer may put it in an earlier chunk).
            waiting = {cid for cid, no in first.items() if no == chunk_no}
            pos, end = 0, len(content)
            while pos < end and waiting:
                try:
                    rec = read_record(content, pos, end)
                except DamageError as err:
                    raise DamageError(chunk.start, f"chunk at byte {chunk.start}: {err.reason} "
                                                   f"(chunk data byte {err.offset})") from None
                if rec.op == OP_CONNECTION:
                    conn = _connection(content, rec)
                    waiting.discard(conn.id)
                    known = self._conns.get(conn.id)
                    if known is None or (known.topic, known.msgtype) != (conn.topic,
                                                                          conn.msgtype):
                        said = "none" if known is None else f"{known.topic} ({known.msgtype})"
                        raise _DisagreeError(chunk.start, f"the index's connection {conn.id} is "
                                                          f"{said}, the chunk's {conn.topic} "
                                                          f"({conn.msgtype})")
                pos = max(rec.end, pos + 1)

    def _chunk_index(
        self, chunk_no: int, chunk_pos: int, limit: int
    ) -> Iterator[tuple[I64, I64, I64, I64]]:
        """The chunk's record, then its index data records (one per connection)."""
        buf = self._buf
        rec = read_record(buf, chunk_pos, limit)
        if rec.op != OP_CHUNK or rec.end > limit:
            raise DamageError(chunk_pos, f"{_NO_INDEX}: no chunk where the index says one starts")
        self._chunks.append(self._chunk_of(rec, rec.end))
        pos = rec.end
        while pos < limit:
            idx = read_record(buf, pos, limit)
            if idx.op != OP_IDXDATA:
                break
            count, cid = idx.u32("count"), idx.u32("conn")
            if idx.end > limit or idx.end - idx.data != count * IDX_DTYPE.itemsize:
                raise DamageError(pos, f"an index data record of {count} entries has "
                                  f"{idx.end - idx.data} bytes")
            if cid not in self._conns:
                raise DamageError(pos, f"an index data record of unknown connection {cid}")
            table = np.frombuffer(buf, dtype=IDX_DTYPE, count=count, offset=idx.data)
            times = table["sec"].astype(np.int64) * 1_000_000_000 + table["nsec"]
            yield (times, np.full(count, chunk_no, np.int64),
                   table["offset"].astype(np.int64), np.full(count, cid, np.int64))
            del table
            pos = idx.end

    def _chunk_of(self, rec: Record, stop: int) -> _Chunk:
        compression = rec.text("compression")
        if compression not in KINDS:
            raise DamageError(rec.start, f"a chunk of unsupported compression {compression!r}")
        return _Chunk(rec.start, compression, rec.u32("size"), rec.data, stop)

    def _index(self, entries: list[tuple[I64, I64, I64, I64]]) -> None:
        """Sort the entries (time, chunk, offset) and count each connection's messages."""
        if entries:
            times, chunks, offsets, conns = (np.concatenate(col) for col in zip(*entries,
                                                                               strict=True))
        else:
            times = chunks = offsets = conns = np.zeros(0, np.int64)
        order = np.lexsort((offsets, chunks, times))
        self._times, self._chunk_nos = times[order], chunks[order]
        self._offsets, self._conn_ids = offsets[order], conns[order]
        self._channel_objs: dict[int, Channel] = {}
        for cid, c in sorted(self._conns.items()):
            mine = np.flatnonzero(self._conn_ids == cid)
            self._channel_objs[cid] = Channel(
                id=cid,
                topic=c.topic,
                msgtype=c.msgtype,
                encoding="ros1",
                schema_encoding="ros1msg",
                schema=c.msgdef.encode(),
                count=int(mine.size),
                first_ns=int(self._times[mine[0]]) if mine.size else None,
                last_ns=int(self._times[mine[-1]]) if mine.size else None,
            )

    # -- reading -------------------------------------------------------------------------------

    def raw_messages(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]:
        keep = np.ones(self._times.size, dtype=bool)
        if channel_ids is not None:
            keep &= np.isin(self._conn_ids, np.fromiter(channel_ids, np.int64))
        if start_ns is not None:
            keep &= self._times >= start_ns
        if end_ns is not None:
            keep &= self._times < end_ns
        channels = self._channel_objs
        columns = (self._times[keep].tolist(), self._chunk_nos[keep].tolist(),
                   self._offsets[keep].tolist(), self._conn_ids[keep].tolist())
        for time_ns, chunk_no, offset, cid in zip(*columns, strict=True):
            yield (channels[cid], time_ns, self._message_at(chunk_no, offset, cid, time_ns),
                   time_ns, 0)

    def column_batches(
        self, channel_ids: frozenset[int], start_ns: int | None, end_ns: int | None,
    ) -> Iterator[Batch] | None:
        """The messages on ``channel_ids`` in ``[start_ns, end_ns)`` as batches, in the order
        of :meth:`raw_messages` (one batch per run of messages in one chunk, over the chunk's
        decompressed bytes: no payload is copied); ``None`` when salvaging."""
        if self._salvage is not None:
            return None
        keep = np.isin(self._conn_ids, np.fromiter(channel_ids, np.int64))
        if start_ns is not None:
            keep &= self._times >= start_ns
        if end_ns is not None:
            keep &= self._times < end_ns
        return self._batches(self._times[keep], self._chunk_nos[keep], self._offsets[keep],
                             self._conn_ids[keep])

    def grouped_column_batches(
        self, groups: Sequence[frozenset[int]], start_ns: int | None, end_ns: int | None,
    ) -> Iterator[tuple[int, Batch]] | None:
        """:meth:`column_batches` of several connection groups (topics) at once, each chunk
        decompressed once for all: (group index, batch), run by run of one chunk; each group's
        batches in its order. ``None`` when salvaging."""
        if self._salvage is not None:
            return None
        union = frozenset().union(*groups)
        keep = np.isin(self._conn_ids, np.fromiter(union, np.int64))
        if start_ns is not None:
            keep &= self._times >= start_ns
        if end_ns is not None:
            keep &= self._times < end_ns
        return self._grouped(list(groups), self._times[keep], self._chunk_nos[keep],
                             self._offsets[keep], self._conn_ids[keep])

    def _grouped(self, groups: list[frozenset[int]], times: I64, chunk_nos: I64, offsets: I64,
                 conns: I64) -> Iterator[tuple[int, Batch]]:
        n = len(times)
        if not n:
            return
        members = [np.isin(conns, np.fromiter(ids, np.int64)) for ids in groups]
        bounds = [0, *(np.flatnonzero(np.diff(chunk_nos)) + 1).tolist(), n]
        for a, b in itertools.pairwise(bounds):
            chunk_no = int(chunk_nos[a])
            for index, member in enumerate(members):
                mine = np.flatnonzero(member[a:b]) + a
                if len(mine):
                    yield index, self._chunk_batch(chunk_no, times[mine], offsets[mine],
                                                   conns[mine])

    def _batches(self, times: I64, chunk_nos: I64, offsets: I64, conns: I64) -> Iterator[Batch]:
        n = len(times)
        if not n:
            return
        bounds = [0, *(np.flatnonzero(np.diff(chunk_nos)) + 1).tolist(), n]
        for a, b in itertools.pairwise(bounds):
            yield self._chunk_batch(int(chunk_nos[a]), times[a:b], offsets[a:b], conns[a:b])

    def _chunk_batch(self, chunk_no: int, times: I64, offsets: I64, conns: I64) -> Batch:
        """Messages of one chunk: where a record has the header rosbag writes (``conn``,
        ``op``, ``time``, in that order) matching the index, its data is located with array
        operations; any other record is read (and checked) as :meth:`raw_messages` reads it."""
        content = self._content(chunk_no)
        u8 = np.frombuffer(content, np.uint8)
        size = len(u8)
        m = len(offsets)
        header = _MSG_HEADER_BYTES
        fits = offsets + 4 + header + 4 <= size
        pos = np.where(fits, offsets, 0)
        rows = u8[pos[:, None] + np.arange(4 + header + 4)]
        raw = rows[:, 4 : 4 + header].copy()
        matched = np.zeros(m, bool)
        for layout in _MSG_HEADERS:
            got = raw.view(layout).reshape(m)
            expected = np.zeros(m, layout)
            for name, value in _MSG_TEMPLATE.items():
                expected[name] = value
            expected["conn"] = conns
            expected["sec"] = times // 1_000_000_000
            expected["nsec"] = times % 1_000_000_000
            matched |= got == expected
        hlen = rows[:, :4].copy().view("<u4").reshape(m)
        dlen = rows[:, 4 + header :].copy().view("<u4").reshape(m).astype(np.int64)
        starts = offsets + 4 + header + 4
        ends = starts + dlen
        good = fits & (hlen == header) & matched & (ends <= size)
        if not good.all():
            starts, ends = starts.copy(), ends.copy()
            for i in np.flatnonzero(~good).tolist():
                starts[i], ends[i] = self._message_span(chunk_no, int(offsets[i]),
                                                        int(conns[i]), int(times[i]))
        return Batch(buf=content, starts=starts, ends=ends, log_time_ns=times)

    def message_order(
        self, channel_ids: frozenset[int], start_ns: int | None, end_ns: int | None,
    ) -> tuple[I64, I64] | None:
        """The connection of every message on ``channel_ids`` in ``[start_ns, end_ns)`` in the
        order :meth:`raw_messages` yields them, and their log times, from the bag's index alone
        (no chunk is read); ``None`` when salvaging (damaged chunks may lose messages)."""
        if self._salvage is not None:
            return None
        keep = np.isin(self._conn_ids, np.fromiter(channel_ids, np.int64))
        if start_ns is not None:
            keep &= self._times >= start_ns
        if end_ns is not None:
            keep &= self._times < end_ns
        return self._conn_ids[keep], self._times[keep]

    def _content(self, chunk_no: int) -> bytes | memoryview:
        """The decompressed records of a chunk (the last one read is kept)."""
        if self._cached[0] == chunk_no:
            return self._cached[1]
        chunk = self._chunks[chunk_no]
        data = self._file_bytes(chunk.data, chunk.stop)
        if self._salvage is not None:
            content = self._recover(chunk, data).data
        else:
            content = decompress(chunk.compression, data, size=chunk.size, path=self.path,
                                 offset=chunk.start)
        self._cached = (chunk_no, content)
        return content

    def _file_bytes(self, start: int, stop: int) -> bytes:
        if self._map is None:
            raise RecordingError(self.path, "the bag is closed")
        return self._map[start:stop]

    def _recover(self, chunk: _Chunk, data: bytes | memoryview) -> Prefix:
        try:
            whole = decompress(chunk.compression, data, size=chunk.size, path=self.path,
                               offset=chunk.start)
        except RecordingError:
            return decompress_prefix(chunk.compression, data, size=chunk.size)
        return Prefix(whole, "", True)

    def _message_at(self, chunk_no: int, offset: int, cid: int, time_ns: int) -> memoryview:
        start, end = self._message_span(chunk_no, offset, cid, time_ns)
        return memoryview(self._content(chunk_no))[start:end]

    def _message_span(self, chunk_no: int, offset: int, cid: int,
                      time_ns: int) -> tuple[int, int]:
        """Where the data of the message the index puts at ``offset`` lies in its chunk's
        content (checked against the index)."""
        content = self._content(chunk_no)
        chunk = self._chunks[chunk_no]
        try:
            rec = read_record(content, offset, len(content))
            while rec.op == OP_CONNECTION and rec.end <= len(content):
                rec = read_record(content, rec.end, len(content))
            if rec.op != OP_MSGDATA or rec.end > len(content):
                raise DamageError(offset, "the index points to no message record")
            if rec.u32("conn") != cid or rec.time("time") != time_ns:
                raise DamageError(offset, "the message record does not match the index")
        except DamageError as err:
            raise RecordingError(
                self.path, f"chunk data byte {err.offset}: {err.reason}{_HINT}",
                offset=chunk.start,
            ) from None
        return rec.data, rec.end

    # -- salvage -------------------------------------------------------------------------------

    def _scan(self) -> list[tuple[I64, I64, I64, I64]]:
        """Every record from the start: connections, and every intact message of every chunk.

        The file is memory-mapped and chunks are decompressed again when read (one is kept),
        so salvaging a large bag does not hold it in memory.
        """
        buf = self._buf
        size = len(buf)
        hints = self._chunk_hints()
        known_chunks = frozenset(hints)
        found: list[tuple[int, int, int, int]] = []
        pos = len(ROS1_MAGIC)
        verb = "scanning" if self._salvage is None else "salvaging"
        with bytes_bar(f"{verb} {Path(self.path).name}", size) as update:
            while pos < size:
                start = pos
                pos = self._scan_record(pos, hints, known_chunks, found)
                update(pos - start)
        known = [f for f in found if f[3] in self._conns]
        if len(known) < len(found):
            self._skip(0, f"{len(found) - len(known)} messages of connections never defined",
                       records=len(found) - len(known))
        if not known:
            return []
        table = np.asarray(known, dtype=np.int64)
        return [(table[:, 0], table[:, 1], table[:, 2], table[:, 3])]

    def _scan_record(self, pos: int, hints: list[int], known: frozenset[int],
                     found: list[tuple[int, int, int, int]]) -> int:
        """Read the record at ``pos``; the position of the next one."""
        buf = self._buf
        size = len(buf)
        try:
            rec = self._read_top(pos, known)
            if rec.op == OP_CHUNK:
                chunk = self._chunk_of(rec, min(rec.end, size))
            elif rec.end > size:
                raise DamageError(pos, f"the file ends inside a record (op {rec.op})")
            elif rec.op == OP_CONNECTION:
                conn = _connection(buf, rec)
                self._conns.setdefault(conn.id, conn)
        except DamageError as err:
            if err.skip_to is not None and pos < err.skip_to <= size:
                resume = err.skip_to
            else:
                resume = next((h for h in hints if h > pos), size)
            self._skip(resume - pos, f"{err.reason} at byte {err.offset}")
            return resume
        if rec.op == OP_CHUNK:
            self._chunks.append(chunk)
            self._scan_chunk(len(self._chunks) - 1, found, cut=rec.end > size)
        elif rec.op not in (OP_CONNECTION, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK_INFO):
            self._skip(rec.end - pos, f"a record of unknown op {rec.op} at byte {pos}")
        return min(rec.end, size)

    def _read_top(self, pos: int, hints: frozenset[int]) -> Record:
        """The record at ``pos``. Where the index says a chunk starts, a record whose op field
        is damaged (missing, or another op) but whose other fields are a chunk's is the chunk:
        its messages are intact."""
        buf, size = self._buf, len(self._buf)
        try:
            rec: Record | None = read_record(buf, pos, size)
        except DamageError:
            if pos not in hints:
                raise
            rec = None
        if pos in hints and (rec is None or rec.op != OP_CHUNK):
            as_chunk = read_record(buf, pos, size, expect=OP_CHUNK)
            if {"compression", "size"} <= as_chunk.fields.keys():
                self._skip(0, f"a chunk's op field is damaged at byte {pos}", records=0)
                return as_chunk
            skip_to = as_chunk.end
        else:
            skip_to = None
        if rec is None:
            raise DamageError(pos, "a record without a one-byte 'op' field", skip_to=skip_to)
        return rec

    def _scan_chunk(self, chunk_no: int, found: list[tuple[int, int, int, int]], *, cut: bool
                    ) -> None:
        """Index every intact message record of a chunk, also of one cut short or damaged
        part-way (what the decompressor gives before the damage)."""
        chunk = self._chunks[chunk_no]
        got = self._recover(chunk, self._file_bytes(chunk.data, chunk.stop))
        content = got.data
        end = len(content)
        where = f"chunk at byte {chunk.start}"
        reason = f"{where}: {got.reason}" if got.reason else ""
        pos = 0
        while pos < end:
            try:
                rec = read_record(content, pos, end)
                if rec.end > end:
                    raise DamageError(pos, "a record runs past the chunk's data")
                if rec.op == OP_CONNECTION:
                    conn = _connection(content, rec)
                    self._conns.setdefault(conn.id, conn)
                elif rec.op == OP_MSGDATA:
                    found.append((rec.time("time"), chunk_no, pos, rec.u32("conn")))
            except DamageError as err:
                text = f"{where}: {err.reason} (chunk data byte {err.offset})"
                if err.skip_to is not None and pos < err.skip_to <= end:
                    self._skip(err.skip_to - pos, text)
                    pos = err.skip_to
                    continue
                reason = reason or text
                break
            pos = rec.end
        # What the chunk should have held: its declared size, unless the stream is whole and
        # only the size field disagrees (then the output is all there is).
        expected = end if got.ended and not cut else max(chunk.size, end)
        if expected > pos or reason:
            self._skip(expected - pos, reason or f"{where}: damaged")

    def _chunk_hints(self) -> list[int]:
        """Chunk positions from the index, where it can be read (to resume after damage)."""
        buf = self._buf
        size = len(buf)
        hints: set[int] = set()
        try:
            header = read_record(buf, len(ROS1_MAGIC), size)
            pos = header.u64("index_pos") if header.op == OP_BAGHEADER else 0
            while len(ROS1_MAGIC) < pos < size:
                rec = read_record(buf, pos, size)
                if rec.op == OP_CHUNK_INFO:
                    hints.add(rec.u64("chunk_pos"))
                pos = rec.end
        except DamageError:
            pass
        return sorted(hints)

    def _skip(self, nbytes: int, reason: str, *, records: int = 1) -> None:
        report = self._salvage
        if report is None:  # a scan of a bag whose index disagrees: damage still raises
            raise RecordingError(self.path, reason)
        report.skipped_bytes += max(nbytes, 0)
        report.skipped_records += records
        report.reason = report.reason or reason

    def close(self) -> None:
        self._chunks.clear()
        self._cached = (-1, b"")
        buf = getattr(self, "_buf", None)
        if buf is not None:
            with contextlib.suppress(BufferError):
                buf.release()
            self._buf = None  # type: ignore[assignment]
        if getattr(self, "_map", None) is not None:
            # Views handed out may still point into the map; the OS frees it after them.
            with contextlib.suppress(BufferError):
                self._map.close()  # type: ignore[union-attr]
            self._map = None
        self._file.close()

