"""MCAP container reader: summary, chunk index, zero-copy message records, salvage.

Only the container is read here (the mcap idea); decoding lives in :mod:`replay.sources.decode`,
records are parsed by the bounds-checked functions of :mod:`replay.sources.mcap_records`, and
chunks are decompressed by :mod:`replay.sources.compression`. The file is memory-mapped; message
payloads are memoryviews into the map or into the decompressed chunk, so nothing is copied until
a decoder wants to.

Files with a summary and chunk index are read through the index (a time range reads only the
chunks it overlaps), once the summary is checked against what the spec requires of it: the
channel and schema records of every indexed channel, and statistics that agree with the message
indexes. A summary that falls short is not trusted: the file is read front to back, with one
:class:`~replay.errors.RecordingWarning` naming the file and what was missing (the official
conformance suite's invalid variants; ``docs/mcap_conformance.md``). Files without a summary
are scanned sequentially. A file cut before its
summary, or damaged anywhere, raises :class:`~replay.errors.RecordingError` (file and byte
offset) unless opened with ``salvage=True``: salvage scans the data section from the start (the
summary, where it can be read, only says where the next chunk starts after damage), keeps every
message whose record is intact, also of a chunk cut short or damaged part-way (what the
decompressor gives before the damage), and reports what it skipped. A chunk whose CRC fails is
kept, as its records parse, and said so in the report: the CRC cannot tell which bytes changed.
"""

from __future__ import annotations

import heapq
import itertools
import mmap
import os
import struct
import warnings
import zlib
from collections.abc import Callable, Iterator, Sequence
from operator import itemgetter
from pathlib import Path

import numpy as np
import numpy.typing as npt

from replay.errors import RecordingError, RecordingWarning
from replay.progress import bytes_bar
from replay.sources.base import (
    Attachment,
    BackendBase,
    Channel,
    MetadataRecord,
    RawItem,
    SalvageReport,
)
from replay.sources.columns import Batch
from replay.sources.compression import decompress, decompress_prefix
from replay.sources.files import file_size, open_binary, os_reason
from replay.sources.mcap_records import (
    FOOTER,
    MAGIC,
    MSG,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    REC,
    REC_MSG,
    U16,
    U32,
    U64,
    ChannelRec,
    ChunkIdx,
    McapDamageError,
    Schema,
    Statistics,
    parse_attachment,
    parse_attachment_index,
    parse_channel,
    parse_chunk,
    parse_chunk_index,
    parse_metadata,
    parse_metadata_index,
    parse_schema,
    parse_statistics,
    records,
    string,
)
from replay.sources.ros1_records import normalize_ros1_type

__all__ = ["MAGIC", "McapBackend"]

_DROP_EVERY = 64 << 20
"""A sequential scan drops the map's pages every this many bytes (see ``_drop_pages``)."""
_HINT = " (use --salvage to read every intact message)"

Unit = tuple[int, memoryview | bytes, int, int]
"""(record position, buffer, start, end): a chunk's records or one lone record, all intact."""


def _no_progress(_n: int) -> None:
    return None


class _IncompleteError(McapDamageError):
    """The summary lacks what the data section holds (internal: the reader falls back)."""


def _ids(ids: list[int]) -> str:
    shown = ", ".join(str(i) for i in ids[:5])
    return shown + (f" and {len(ids) - 5} more" if len(ids) > 5 else "")


class McapBackend(BackendBase):
    """Reads one MCAP file (or one file of a ROS2 bag with MCAP storage)."""

    def __init__(
        self, path: Path, *, salvage: bool = False, format_name: str = "mcap",
        label: str | None = None,
    ) -> None:
        self.path = label or str(path)
        """The file as errors and reports name it (``label``: a decompressed copy's source)."""
        self.format = format_name
        self._salvage_mode = salvage
        self._salvage: SalvageReport | None = SalvageReport(path=self.path) if salvage else None
        self.profile = ""
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, ChannelRec] = {}
        self._chunks: list[ChunkIdx] = []
        self._hints: list[int] = []
        self._known: dict[int, int] = {}
        self._orphans: dict[int, int] = {}
        self._indexed = False
        self._data_offset = 0
        self._summary_start = 0
        self._stats: Statistics | None = None
        self._attachment_index: list[int] = []
        self._metadata_index: list[int] = []
        self._extras: tuple[list[int], list[int]] | None = None
        """Offsets of the attachment and metadata records (found by a scan or an index)."""
        self._fell_back = ""
        """Why the summary was not used (empty: it was, or there is none)."""
        self._sequential_sorted = True
        self._progress: Callable[[int], None] = _no_progress
        self._file = open_binary(path)
        self._map: mmap.mmap | None = None
        try:
            size = file_size(self._file, path)
            if size < len(MAGIC) or os.pread(self._file.fileno(), len(MAGIC), 0) != MAGIC:
                raise RecordingError(self.path, "not an MCAP file (bad magic)", offset=0)
            self._map = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
            self._buf = memoryview(self._map)
            try:
                if salvage:
                    self._hints = self._chunk_hints()
                    self._scan()
                else:
                    try:
                        indexed = self._read_summary()
                    except _IncompleteError as err:
                        self._fall_back(err.reason)
                    else:
                        if not indexed:
                            self._scan()
            except McapDamageError as err:
                raise RecordingError(self.path, err.reason + _HINT, offset=err.offset) from None
        except OSError as err:
            self.close()
            raise RecordingError(self.path, f"cannot read ({os_reason(err)})") from err
        except BaseException:
            self.close()
            raise
        self._channel_objs = self._make_channels()

    # -- opening -----------------------------------------------------------------------------

    def _read_header(self) -> int:
        """The header record (profile); where the data section starts."""
        buf = self._buf
        pos = len(MAGIC)
        if pos + 9 > len(buf):
            raise McapDamageError(pos, "the file ends before its header record")
        op, length = REC.unpack_from(buf, pos)
        stop: int = pos + 9 + length
        if op != OP_HEADER:
            raise McapDamageError(pos, f"the first record is not a header (opcode {op})")
        if stop > len(buf):
            raise McapDamageError(pos, "the header record runs past the end of the file")
        self.profile, _ = string(buf, pos + 9, stop)
        return stop

    def _footer(self) -> int | None:
        """The summary's offset from an intact footer (0: none), ``None`` without a footer."""
        buf = self._buf
        size = len(buf)
        tail = size - len(MAGIC) - 9 - FOOTER.size
        if tail < len(MAGIC) or bytes(buf[size - len(MAGIC) :]) != MAGIC:
            return None
        op, _length = REC.unpack_from(buf, tail)
        if op != OP_FOOTER:
            return None
        summary_start: int = FOOTER.unpack_from(buf, tail + 9)[0]
        return summary_start

    def _read_summary(self) -> bool:
        """Read the summary section; ``False`` when there is none, or it has no chunk index."""
        buf = self._buf
        size = len(buf)
        data_start = self._read_header()
        tail = size - len(MAGIC) - 9 - FOOTER.size
        summary_start = self._footer()
        if summary_start is None:
            if tail >= len(MAGIC) and bytes(buf[size - len(MAGIC) :]) == MAGIC:
                raise McapDamageError(tail, "the MCAP footer is damaged")
            raise McapDamageError(size, "MCAP is truncated: its footer and summary are missing")
        if summary_start == 0:
            return False
        if not data_start <= summary_start <= tail:
            raise McapDamageError(tail, f"the footer places the summary at byte {summary_start}, "
                                        "outside the file")
        self._data_offset, self._summary_start = data_start, summary_start
        for op, start, stop in records(buf, summary_start, tail):
            if op == OP_SCHEMA:
                schema = parse_schema(buf, start, stop)
                self._schemas[schema.id] = schema
            elif op == OP_CHANNEL:
                channel = parse_channel(buf, start, stop)
                self._channels[channel.id] = channel
            elif op == OP_CHUNK_INDEX:
                chunk = parse_chunk_index(buf, start, stop)
                if not data_start <= chunk.offset <= summary_start - 9 - chunk.length:
                    raise McapDamageError(start, f"a chunk index points to byte {chunk.offset}, "
                                                 "outside the data section")
                self._chunks.append(chunk)
            elif op == OP_STATISTICS:
                self._stats = parse_statistics(buf, start, stop)
            elif op == OP_ATTACHMENT_INDEX:
                self._attachment_index.append(parse_attachment_index(buf, start, stop).offset)
            elif op == OP_METADATA_INDEX:
                self._metadata_index.append(parse_metadata_index(buf, start, stop).offset)
        if not self._chunks:
            self._schemas.clear()
            self._channels.clear()
            return False
        self._check_summary()
        self._indexed = True
        self._chunks.sort(key=lambda c: (c.start_ns, c.offset))
        self._index_times(self._stats)
        self._drop_pages()
        return True

    def _check_summary(self) -> None:
        """Raise :class:`_IncompleteError` where the summary lacks a schema or channel that the spec
        says it MUST repeat for indexed chunks, or its statistics count more than it lists."""
        indexed = sorted({cid for c in self._chunks for cid in c.index_offsets})
        lacking = [cid for cid in indexed if cid not in self._channels]
        if lacking:
            raise _IncompleteError(0, f"the summary lacks the channel records of channel "
                                 f"{_ids(lacking)} (its chunk index lists them)")
        stats = self._stats
        if stats is not None and stats.channel_count > len(self._channels):
            raise _IncompleteError(0, f"the summary lists {len(self._channels)} of the "
                                 f"{stats.channel_count} channels its statistics count")
        schemaless = sorted({c.schema_id for c in self._channels.values()
                             if c.schema_id and c.schema_id not in self._schemas})
        if schemaless:
            raise _IncompleteError(0, f"the summary lacks the schema records of schema "
                                 f"{_ids(schemaless)} (its channels use them)")

    def _fall_back(self, why: str) -> None:
        """Read the data section front to back: the summary cannot be trusted (``why``)."""
        warnings.warn(RecordingWarning(f"{self.path}: {why}; read front to back instead"),
                      stacklevel=2)
        self._fell_back = why
        self._schemas.clear()
        self._channels.clear()
        self._chunks.clear()
        self._stats = None
        self._attachment_index.clear()
        self._metadata_index.clear()
        self._scan()

    def _chunk_hints(self) -> list[int]:
        """Chunk offsets from the summary, where it can be read (salvage resumes there); the
        chunks' and their message indexes' offsets go to ``_known`` (position → opcode)."""
        try:
            start = self._footer()
            tail = len(self._buf) - len(MAGIC) - 9 - FOOTER.size
            if start:
                for op, s, e in records(self._buf, start, tail):
                    if op == OP_CHUNK_INDEX:
                        chunk = parse_chunk_index(self._buf, s, e)
                        self._known[chunk.offset] = OP_CHUNK
                        for off in chunk.index_offsets.values():
                            self._known[off] = OP_MESSAGE_INDEX
        except McapDamageError:
            pass
        return sorted(p for p, op in self._known.items() if op == OP_CHUNK)

    def _known_opcode(self, pos: int, op: int, stop: int, record: bool) -> int:
        """The opcode of the record at ``pos``: the summary's where the record's own is damaged
        but its content has the summary's structure (a flipped opcode byte would otherwise
        turn a message index into a message, or a chunk into the end of the data)."""
        expected = self._known.get(pos)
        if expected is None or expected == op or stop > len(self._buf):
            return op
        buf = self._buf
        if expected == OP_MESSAGE_INDEX:
            n = U32.unpack_from(buf, pos + 11)[0] if stop - pos >= 15 else -1
            fits = n == stop - pos - 15 and n % 16 == 0
        else:
            try:
                fits = parse_chunk(buf, pos + 9, stop).declared_stop == stop
            except McapDamageError:
                fits = False
        if not fits:
            return op
        self._damaged(pos, 0, f"a record's opcode {op} where the summary has {expected}",
                      record=record, records=0)
        return expected

    def _index_times(self, stats: Statistics | None) -> None:
        """Per-channel counts and first/last log times from the message index records."""
        have_index = all(c.index_length > 0 or not c.index_offsets for c in self._chunks)
        if have_index and any(c.index_offsets for c in self._chunks):
            for chunk in self._chunks:
                if not chunk.index_offsets:
                    continue
                # A chunk's message indexes follow it: one pread for all of them.
                base = min(chunk.index_offsets.values())
                stop = chunk.offset + chunk.length + chunk.index_length
                if not chunk.offset + chunk.length <= base < stop <= len(self._buf):
                    raise McapDamageError(chunk.offset, "the chunk's message indexes lie outside "
                                                        "the file")
                block = self._pread(base, stop - base)
                for cid, off in chunk.index_offsets.items():
                    self._count_index(block, off - base, off, cid)
            total = sum(c.count for c in self._channels.values())
            if stats is not None and stats.message_count != total:
                raise _IncompleteError(0, f"the message indexes list {total} messages, the "
                                     f"statistics {stats.message_count}")
            return
        # No message indexes: one pass over the chunks (a message on a channel the summary does
        # not list makes the reader fall back).
        self._channel_objs = self._make_channels()
        for chunk in self._chunks:
            try:
                content = self._chunk_content(chunk.offset)
            except RecordingError as err:
                raise McapDamageError(chunk.offset, err.reason) from None
            for chan, log_ns, *_rest in self._chunk_messages(content, None, None, None):
                channel = self._channels[chan.id]
                channel.count += 1
                channel.first_ns = log_ns if channel.first_ns is None else min(
                    channel.first_ns, log_ns)
                channel.last_ns = log_ns if channel.last_ns is None else max(
                    channel.last_ns, log_ns)
        total = sum(c.count for c in self._channels.values())
        if stats is not None and stats.message_count != total:
            raise _IncompleteError(0, f"the chunks hold {total} messages, the statistics count "
                                 f"{stats.message_count}")

    def _count_index(self, block: bytes, at: int, offset: int, cid: int) -> None:
        """Count one message index record (``block[at:]``, file ``offset``)."""
        if not 0 <= at <= len(block) - 15:
            raise McapDamageError(offset, "a message index record runs past its chunk's indexes")
        op, length = REC.unpack_from(block, at)
        (nbytes,) = struct.unpack_from("<I", block, at + 9 + 2)
        if op != OP_MESSAGE_INDEX or 6 + nbytes > length or at + 9 + length > len(block):
            raise McapDamageError(offset, "not a message index record where the chunk index "
                                          "says one is")
        entries = np.frombuffer(block, dtype="<u8", count=nbytes // 16 * 2, offset=at + 15)
        times = entries[0::2]
        channel = self._channels.get(cid)
        if channel is None or times.size == 0:
            return
        channel.count += int(times.size)
        lo, hi = int(times.min()), int(times.max())
        channel.first_ns = lo if channel.first_ns is None else min(channel.first_ns, lo)
        channel.last_ns = hi if channel.last_ns is None else max(channel.last_ns, hi)

    def _scan(self) -> None:
        """Sequential pass over a file without a usable summary: channels, counts, times, and
        where the attachments and metadata records are."""
        self._indexed = False
        self._extras = ([], [])
        with bytes_bar(f"scanning {Path(self.path).name}", len(self._buf)) as update:
            self._progress = update
            for _ in self._iter_sequential(None, None, None, count_only=True):
                pass
        self._progress = _no_progress
        lost = {cid: n for cid, n in self._orphans.items() if cid not in self._channels}
        if lost:
            cid = min(lost)
            self._damaged(0, 0, f"{sum(lost.values())} messages on channels no channel record "
                                f"defines (first: channel {cid})", record=True,
                          records=sum(lost.values()))

    def _make_channels(self) -> dict[int, Channel]:
        out = {}
        for cid, rec in sorted(self._channels.items()):
            schema = self._schemas.get(rec.schema_id)
            msgtype = schema.name if schema else ""
            if rec.message_encoding == "ros1":
                msgtype = normalize_ros1_type(msgtype)
            out[cid] = Channel(
                id=cid,
                topic=rec.topic,
                msgtype=msgtype,
                encoding=rec.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                schema=schema.data if schema else b"",
                count=rec.count,
                first_ns=rec.first_ns,
                last_ns=rec.last_ns,
                metadata=rec.metadata,
            )
        return out

    # -- attachments and metadata -------------------------------------------------------------

    @property
    def fell_back(self) -> str:
        """Why the summary was not used and the file was read front to back ("": it was)."""
        return self._fell_back

    def _extra_offsets(self) -> tuple[list[int], list[int]]:
        """Where the attachment and metadata records are: from the scan, from the summary's
        indexes where its statistics confirm them, else from a walk over the data section's
        records (each record's header only: chunks are skipped, not read)."""
        if self._extras is not None:
            return self._extras
        stats = self._stats
        if stats is not None and (stats.attachment_count, stats.metadata_count) == (
            len(self._attachment_index), len(self._metadata_index)
        ):
            self._extras = (sorted(self._attachment_index), sorted(self._metadata_index))
            return self._extras
        found: tuple[list[int], list[int]] = ([], [])
        pos, stop = self._data_offset, self._summary_start or len(self._buf)
        while pos + 9 <= stop:
            op, length = REC.unpack_from(self._pread(pos, 9))
            if op in (OP_DATA_END, OP_FOOTER):
                break
            if op in (OP_ATTACHMENT, OP_METADATA):
                found[op == OP_METADATA].append(pos)
            pos += 9 + length
        self._extras = found
        return found

    def _record_at(self, offset: int, opcode: int) -> tuple[bytes, int]:
        """The content of the record at ``offset``, which must have ``opcode``."""
        op, length = REC.unpack_from(self._pread(offset, 9))
        if op != opcode:
            raise RecordingError(self.path, f"no record of opcode {opcode} where the summary "
                                            f"says one is (opcode {op})", offset=offset)
        return self._pread(offset + 9, length), length

    def attachments(self) -> tuple[Attachment, ...]:
        out = []
        for offset in self._extra_offsets()[0]:
            content, length = self._record_at(offset, OP_ATTACHMENT)
            try:
                rec = parse_attachment(content, 0, length)
            except McapDamageError as err:
                raise RecordingError(self.path, f"attachment: {err.reason}",
                                     offset=offset) from None
            out.append(Attachment(name=rec.name, media_type=rec.media_type,
                                  log_time_ns=rec.log_ns, create_time_ns=rec.create_ns,
                                  data=rec.data))
        return tuple(out)

    def metadata(self) -> tuple[MetadataRecord, ...]:
        out = []
        for offset in self._extra_offsets()[1]:
            content, length = self._record_at(offset, OP_METADATA)
            try:
                rec = parse_metadata(content, 0, length)
            except McapDamageError as err:
                raise RecordingError(self.path, f"metadata: {err.reason}",
                                     offset=offset) from None
            out.append(MetadataRecord(name=rec.name, metadata=rec.metadata))
        return tuple(out)

    # -- reading -----------------------------------------------------------------------------

    def _pread(self, offset: int, size: int) -> bytes:
        """``size`` bytes at ``offset``, read with pread (no page of the map is touched)."""
        if offset < 0 or size < 0 or offset + size > len(self._buf):
            raise McapDamageError(offset, f"a record of {size} bytes runs past the end of the "
                                          "file")
        data = os.pread(self._file.fileno(), size, offset)
        if len(data) != size:
            raise McapDamageError(offset, "the file is shorter than when it was opened")
        return data

    def _chunk_content(self, offset: int) -> tuple[memoryview, int, int]:
        """Decompressed records of the chunk record at ``offset``: (buffer, start, end).

        The record is read with pread, not through the map: no page faults in the hot loop,
        and the messages' views keep only their own chunk alive.
        """
        op, length = REC.unpack_from(self._pread(offset, 9))
        if op != OP_CHUNK:
            raise McapDamageError(offset, "no chunk record where the chunk index says one is")
        record = memoryview(self._pread(offset + 9, length))
        return self._decompress(record, 0, length, offset)

    def _decompress(
        self, buf: memoryview, pos: int, stop: int, offset: int
    ) -> tuple[memoryview, int, int]:
        """Decompress the chunk record whose content is ``buf[pos:stop]`` (file ``offset``),
        strictly: any damage raises."""
        head = parse_chunk(buf, pos, stop)
        if head.declared_stop > stop:
            raise McapDamageError(offset, f"the chunk's records run {head.declared_stop - stop} "
                                          "bytes past it")
        out = memoryview(decompress(head.compression, buf[head.data : head.declared_stop],
                                    size=head.size, path=self.path, offset=offset))
        if head.crc and zlib.crc32(out) != head.crc:
            raise RecordingError(self.path, "chunk CRC mismatch (corrupted data)" + _HINT,
                                 offset=offset)
        return out, 0, len(out)

    def _chunk_messages(
        self,
        content: tuple[memoryview, int, int],
        wanted: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> list[RawItem]:
        """The chunk's messages (channel, log time, payload view), stably sorted by log time."""
        data, begin, stop = content
        channels = self._channel_objs
        out: list[RawItem] = []
        append = out.append
        body = MSG.size
        last = -1
        ordered = True
        filtered = wanted is not None or start_ns is not None or end_ns is not None
        lo = -1 if start_ns is None else start_ns
        hi = 1 << 64 if end_ns is None else end_ns
        # The hot loop: records parsed inline (one struct call for the record header and the
        # message header together), no generator in between.
        rec_msg = REC_MSG.unpack_from
        rec = REC.unpack_from
        pos = begin
        while pos < stop:
            if pos + 9 > stop:
                raise McapDamageError(pos)
            if data[pos] != OP_MESSAGE:
                (_op, length) = rec(data, pos)
                pos += 9 + length
                continue
            _op, length, cid, seq, log_ns, pub = rec_msg(data, pos)
            s, e = pos + 9, pos + 9 + length
            if e > stop:
                raise McapDamageError(pos)
            pos = e
            if filtered and (
                (wanted is not None and cid not in wanted) or log_ns < lo or log_ns >= hi
            ):
                continue
            channel = channels.get(cid)
            if channel is None:
                raise _IncompleteError(s, f"a message on channel {cid}, which no channel record "
                                     "defines")
            if log_ns < last:
                ordered = False
            last = log_ns
            append((channel, log_ns, data[s + body : e], pub, seq))
        if pos > stop:
            raise McapDamageError(stop)
        if not ordered:
            out.sort(key=itemgetter(1))  # stable: equal times keep file order
        return out

    def raw_messages(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]:
        if not self._indexed:
            if self._sequential_sorted:
                yield from self._iter_sequential(channel_ids, start_ns, end_ns, count_only=False)
            else:
                yield from self._iter_unsorted(channel_ids, start_ns, end_ns)
            return
        chunks = [
            c
            for c in self._chunks
            if (start_ns is None or c.end_ns >= start_ns)
            and (end_ns is None or c.start_ns < end_ns)
            and (channel_ids is None or not c.index_offsets or channel_ids & c.index_offsets.keys())
        ]
        overlapping = any(b.start_ns < a.end_ns for a, b in itertools.pairwise(chunks))
        if not overlapping:
            for chunk in chunks:
                yield from self._load_chunk(chunk, channel_ids, start_ns, end_ns)
            return
        # Overlapping chunks: merge lazily, loading a chunk when its start time comes up.
        heap: list[tuple[int, int, int, int, RawItem | None]] = [
            (c.start_ns, 0, i, 0, None) for i, c in enumerate(chunks)
        ]
        heapq.heapify(heap)
        while heap:
            _t, kind, idx, _j, item = heapq.heappop(heap)
            if kind == 0:
                loaded = self._load_chunk(chunks[idx], channel_ids, start_ns, end_ns)
                for j, raw in enumerate(loaded):
                    heapq.heappush(heap, (raw[1], 1, idx, j, raw))
            elif item is not None:
                yield item

    def _load_chunk(
        self,
        chunk: ChunkIdx,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> list[RawItem]:
        try:
            content = self._chunk_content(chunk.offset)
            return self._chunk_messages(content, channel_ids, start_ns, end_ns)
        except McapDamageError as err:
            raise RecordingError(self.path, f"chunk at byte {chunk.offset}: {err.reason}{_HINT}",
                                 offset=chunk.offset) from None
        except struct.error:
            raise RecordingError(self.path, f"chunk at byte {chunk.offset}: a message record is "
                                            f"cut off{_HINT}", offset=chunk.offset) from None

    # -- columnar reading ----------------------------------------------------------------------

    def column_batches(
        self,
        channel_ids: frozenset[int],
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[Batch] | None:
        """The channels' messages chunk by chunk as :class:`~replay.sources.columns.Batch`es,
        found through the chunks' message indexes (no record is parsed in Python); ``None``
        where that cannot give the order ``raw_messages`` gives (no index, chunks without
        message indexes, overlapping chunks, salvage)."""
        chunks = self._column_chunks(channel_ids, start_ns, end_ns)
        if chunks is None:
            return None
        return self._column_batches(chunks, channel_ids, start_ns, end_ns)

    def _column_chunks(
        self, channel_ids: frozenset[int], start_ns: int | None, end_ns: int | None,
    ) -> list[ChunkIdx] | None:
        """The chunks holding the channels' messages in the range, in reading order; ``None``
        where their message indexes cannot give ``raw_messages``' order."""
        if not self._indexed or self._salvage_mode:
            return None
        chunks = [
            c for c in self._chunks
            if (start_ns is None or c.end_ns >= start_ns)
            and (end_ns is None or c.start_ns < end_ns)
        ]
        if any(not c.index_offsets or c.index_length <= 0 for c in chunks):
            return None
        chunks = [c for c in chunks if channel_ids & c.index_offsets.keys()]
        if any(b.start_ns < a.end_ns for a, b in itertools.pairwise(chunks)):
            return None
        return chunks

    def _column_batches(
        self, chunks: list[ChunkIdx], channel_ids: frozenset[int], start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[Batch]:
        for chunk in chunks:
            try:
                batch = self._chunk_batch(chunk, channel_ids, start_ns, end_ns)
            except McapDamageError as err:
                raise RecordingError(self.path, f"chunk at byte {chunk.offset}: {err.reason}"
                                                f"{_HINT}", offset=chunk.offset) from None
            if batch is not None:
                yield batch

    def _index_entries(
        self, chunk: ChunkIdx, channel_ids: frozenset[int], start_ns: int | None,
        end_ns: int | None,
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(channel ids, log times, record offsets in the decompressed chunk) of the chunk's
        messages on ``channel_ids`` in ``[start_ns, end_ns)``, from its message indexes."""
        base = min(chunk.index_offsets.values())
        stop = chunk.offset + chunk.length + chunk.index_length
        if not chunk.offset + chunk.length <= base < stop <= len(self._buf):
            raise McapDamageError(chunk.offset, "the chunk's message indexes lie outside the "
                                                "file")
        block = self._pread(base, stop - base)
        cid_parts, times_parts, offset_parts = [], [], []
        for cid in sorted(channel_ids & chunk.index_offsets.keys()):
            at = chunk.index_offsets[cid] - base
            if not 0 <= at <= len(block) - 15:
                raise McapDamageError(base + at, "a message index record runs past its chunk's "
                                                 "indexes")
            op, length = REC.unpack_from(block, at)
            (nbytes,) = U32.unpack_from(block, at + 11)
            if op != OP_MESSAGE_INDEX or 6 + nbytes > length or at + 15 + nbytes > len(block):
                raise McapDamageError(base + at, "not a message index record where the chunk "
                                                 "index says one is")
            entries = np.frombuffer(block, "<u8", nbytes // 16 * 2, at + 15).reshape(-1, 2)
            times_parts.append(entries[:, 0])
            offset_parts.append(entries[:, 1])
            cid_parts.append(np.full(len(entries), cid, np.int64))
        if not cid_parts:
            empty = np.zeros(0, np.int64)
            return empty, empty, empty
        cids = np.concatenate(cid_parts)
        times = np.concatenate(times_parts).astype(np.int64)
        offsets = np.concatenate(offset_parts).astype(np.int64)
        keep = np.ones(len(times), bool)
        if start_ns is not None:
            keep &= times >= start_ns
        if end_ns is not None:
            keep &= times < end_ns
        if not keep.all():
            cids, times, offsets = cids[keep], times[keep], offsets[keep]
        return cids, times, offsets

    def message_order(
        self, channel_ids: frozenset[int], start_ns: int | None, end_ns: int | None,
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]] | None:
        """The channel of every message on ``channel_ids`` in ``[start_ns, end_ns)`` in the
        order ``raw_messages`` yields them, and their log times, from the message indexes
        alone (no chunk is read); ``None`` where :meth:`column_batches` is."""
        chunks = self._column_chunks(channel_ids, start_ns, end_ns)
        if chunks is None:
            return None
        cid_parts, time_parts = [], []
        for chunk in chunks:
            try:
                cids, times, offsets = self._index_entries(chunk, channel_ids, start_ns, end_ns)
            except McapDamageError as err:
                raise RecordingError(self.path, f"chunk at byte {chunk.offset}: {err.reason}"
                                                f"{_HINT}", offset=chunk.offset) from None
            order = np.lexsort((offsets, times))
            cid_parts.append(cids[order])
            time_parts.append(times[order])
        if not cid_parts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(cid_parts), np.concatenate(time_parts)

    def _chunk_batch(
        self, chunk: ChunkIdx, channel_ids: frozenset[int], start_ns: int | None,
        end_ns: int | None,
    ) -> Batch | None:
        _cids, times, offsets = self._index_entries(chunk, channel_ids, start_ns, end_ns)
        if not len(times):
            return None
        content = self._chunk_content(chunk.offset)
        return self._batch_of(chunk, content, channel_ids, times, offsets)

    def _batch_of(
        self, chunk: ChunkIdx, content: tuple[memoryview, int, int],
        channel_ids: frozenset[int], times: npt.NDArray[np.int64],
        offsets: npt.NDArray[np.int64],
    ) -> Batch:
        """The batch of the records at ``offsets`` of the decompressed chunk, each checked
        against its index entry (opcode, length, channel, log time)."""
        order = np.lexsort((offsets, times))  # by log time, then file order (stable)
        times, offsets = times[order], offsets[order]
        data, _s, size = content
        u8 = np.frombuffer(data, np.uint8)
        if offsets.min() < 0 or offsets.max() + 9 + MSG.size > size:
            raise McapDamageError(chunk.offset, "a message index entry points outside its chunk")
        head = u8[offsets[:, None] + np.arange(9 + MSG.size)]
        lengths = head[:, 1:9].copy().view("<u8").reshape(-1).astype(np.int64)
        cids = head[:, 9:11].copy().view("<u2").reshape(-1)
        logged = head[:, 15:23].copy().view("<u8").reshape(-1).astype(np.int64)
        ends = offsets + 9 + lengths
        foreign = (cids != next(iter(channel_ids)) if len(channel_ids) == 1
                   else ~np.isin(cids, list(channel_ids)))
        bad = ((head[:, 0] != OP_MESSAGE) | (lengths < MSG.size) | (ends > size) | foreign
               | (logged != times))
        if bad.any():
            at = int(offsets[int(np.argmax(bad))])
            raise McapDamageError(chunk.offset, f"the message index disagrees with the record at "
                                                f"chunk data byte {at}")
        return Batch(buf=data, starts=offsets + 9 + MSG.size, ends=ends, log_time_ns=times)

    def grouped_column_batches(
        self,
        groups: Sequence[frozenset[int]],
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[tuple[int, Batch]] | None:
        """:meth:`column_batches` of several channel groups (topics) at once, each chunk read
        and decompressed once for all: (group index, batch), chunk by chunk; each group's
        batches in its order. ``None`` where :meth:`column_batches` of all together is."""
        union = frozenset().union(*groups)
        chunks = self._column_chunks(union, start_ns, end_ns)
        if chunks is None:
            return None
        return self._grouped(chunks, list(groups), union, start_ns, end_ns)

    def _grouped(
        self, chunks: list[ChunkIdx], groups: list[frozenset[int]], union: frozenset[int],
        start_ns: int | None, end_ns: int | None,
    ) -> Iterator[tuple[int, Batch]]:
        for chunk in chunks:
            try:
                cids, times, offsets = self._index_entries(chunk, union, start_ns, end_ns)
                if not len(times):
                    continue
                content = self._chunk_content(chunk.offset)
                found = []
                for index, ids in enumerate(groups):
                    mine = (cids == next(iter(ids))) if len(ids) == 1 else np.isin(cids, list(ids))
                    if mine.any():
                        found.append((index, self._batch_of(chunk, content, ids, times[mine],
                                                            offsets[mine])))
            except McapDamageError as err:
                raise RecordingError(self.path, f"chunk at byte {chunk.offset}: {err.reason}"
                                                f"{_HINT}", offset=chunk.offset) from None
            yield from found

    # -- sequential reading (no summary, or salvage) -------------------------------------------

    def _iter_sequential(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
        *,
        count_only: bool,
    ) -> Iterator[RawItem]:
        """Every intact record from the start of the file, in file order (sorted per chunk).

        With ``count_only`` it fills in the channel table and counts (and, salvaging, the
        report) and yields nothing.
        """
        pending: list[tuple[int, int, int, memoryview | bytes, int, int]] = []
        order = 0
        # Per record of the data section (a chunk or a lone message): its time span, to tell
        # whether yielding sorted per record is globally sorted.
        span = [1 << 64, -1]
        prev_max = -1

        def handle(op: int, data: memoryview | bytes, s: int, e: int) -> None:
            nonlocal order
            if op == OP_SCHEMA:
                schema = parse_schema(data, s, e)
                self._schemas.setdefault(schema.id, schema)
            elif op == OP_CHANNEL:
                channel = parse_channel(data, s, e)
                self._channels.setdefault(channel.id, channel)
            elif op in (OP_ATTACHMENT, OP_METADATA):
                if count_only and data is self._buf and self._extras is not None:
                    self._extras[op == OP_METADATA].append(s - 9)
            elif op == OP_MESSAGE:
                if e - s < MSG.size:
                    raise McapDamageError(s, "a message record too short for its header")
                cid, seq, log_ns, pub = MSG.unpack_from(data, s)
                order += 1
                if count_only:
                    span[0] = min(span[0], log_ns)
                    span[1] = max(span[1], log_ns)
                    rec = self._channels.get(cid)
                    if rec is None:
                        self._orphans[cid] = self._orphans.get(cid, 0) + 1
                        return
                    rec.count += 1
                    rec.first_ns = log_ns if rec.first_ns is None else min(rec.first_ns, log_ns)
                    rec.last_ns = log_ns if rec.last_ns is None else max(rec.last_ns, log_ns)
                    return
                if channel_ids is not None and cid not in channel_ids:
                    return
                if (start_ns is not None and log_ns < start_ns) or (
                    end_ns is not None and log_ns >= end_ns
                ):
                    return
                pending.append((log_ns, order, cid, data[s + MSG.size : e], pub, seq))

        for _unit, data, s0, e0 in self._units(record=count_only):
            for op, s, e in records(data, s0, e0):
                try:
                    handle(op, data, s, e)
                except McapDamageError as err:
                    self._damaged(s - 9, e - s + 9, f"{err.reason} (opcode {op})",
                                  record=count_only)
            if count_only and span[1] >= 0:
                if span[0] < prev_max:
                    self._sequential_sorted = False
                prev_max = max(prev_max, span[1])
                span[0], span[1] = 1 << 64, -1
            if pending and not count_only:
                pending.sort()
                for log_ns, _o, cid, payload, pub, seq in pending:
                    channel = self._channel_objs.get(cid)
                    if channel is not None:
                        yield (channel, log_ns, payload, pub, seq)
                    elif self._salvage is None:
                        raise RecordingError(self.path, f"a message on channel {cid}, which no "
                                                        "channel record defines")
                pending.clear()

    def _iter_unsorted(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]:
        """Messages of a file without an index whose records are not in time order: an index
        of (log time, record, offset) is built in one pass (24 bytes a message), then the
        messages are read in stably sorted order, one decompressed chunk kept at a time."""
        from array import array

        times, units, offsets = array("q"), array("q"), array("q")
        for unit, data, s0, e0 in self._units(record=False):
            for op, s, e in records(data, s0, e0):
                if op == OP_MESSAGE and e - s >= MSG.size:
                    times.append(MSG.unpack_from(data, s)[2])
                    units.append(unit)
                    offsets.append(s)
        order = np.argsort(np.frombuffer(times, dtype=np.int64), kind="stable")
        channels = self._channel_objs
        cached: tuple[int, memoryview | bytes] = (-1, b"")
        for i in order.tolist():
            log_ns = times[i]
            if (start_ns is not None and log_ns < start_ns) or (
                end_ns is not None and log_ns >= end_ns
            ):
                continue
            unit = units[i]
            if cached[0] != unit:
                cached = (unit, self._unit_data(unit))
            data = cached[1]
            s = offsets[i]
            cid = U16.unpack_from(data, s)[0]
            channel = channels.get(cid)
            if channel is None or (channel_ids is not None and cid not in channel_ids):
                continue
            (length,) = U64.unpack_from(data, s - 8)
            _cid, seq, _log, pub = MSG.unpack_from(data, s)
            yield (channel, log_ns, data[s + MSG.size : s + length], pub, seq)

    def _units(self, *, record: bool) -> Iterator[Unit]:
        """Each chunk's intact records, and each intact lone record, of the data section.

        Damage raises (strict) or, salvaging, is skipped: the rest of a damaged chunk, or the
        bytes up to where the summary says the next chunk starts (the end of the file when it
        cannot say). ``record`` fills in the report (the counting pass only).
        """
        buf = self._buf
        size = len(buf)
        pos = self._data_start(record)
        while pos < size:
            if pos + 9 > size:
                self._damaged(pos, size - pos, "the file ends inside a record header",
                              record=record)
                return
            if bytes(buf[pos : pos + len(MAGIC)]) == MAGIC:
                return
            op, length = REC.unpack_from(buf, pos)
            stop = pos + 9 + length
            op = self._known_opcode(pos, op, stop, record)
            if op in (OP_FOOTER, OP_DATA_END):
                return
            if op == OP_MESSAGE_INDEX and stop <= size:
                resume = stop  # the scan needs no message index
            elif op == OP_CHUNK:
                unit, resume = self._chunk_unit(pos, stop, record=record)
                if unit is not None:
                    yield unit
            elif stop > size:
                resume = self._resume(pos)
                self._damaged(pos, resume - pos, f"a record (opcode {op}) of {length} bytes "
                                                 "runs past the end of the file", record=record)
            else:
                resume = stop
                yield pos, buf, pos, stop
            if pos // _DROP_EVERY != resume // _DROP_EVERY:
                self._drop_pages()
            self._progress(resume - pos)
            pos = resume

    def _data_start(self, record: bool) -> int:
        """Where the data section starts: after the header, or (salvaging a damaged header)
        after the header's bytes."""
        try:
            return self._read_header()
        except McapDamageError as err:
            if not self._salvage_mode:
                raise
            buf = self._buf
            length = REC.unpack_from(buf, len(MAGIC))[1] if len(buf) >= len(MAGIC) + 9 else 0
            stop = len(MAGIC) + 9 + length
            resume = stop if stop <= len(buf) else self._resume(len(MAGIC))
            self._damaged(len(MAGIC), resume - len(MAGIC), err.reason, record=record)
            return resume

    def _resume(self, pos: int) -> int:
        """Where salvage goes on after damage at ``pos``: the next chunk the summary knows of
        (the end of the file when it knows of none)."""
        return next((h for h in self._hints if h > pos), len(self._buf))

    def _chunk_unit(self, pos: int, stop: int, *, record: bool) -> tuple[Unit | None, int]:
        """The intact records of the chunk record at ``pos`` (declared to end at ``stop``), and
        where the next record starts."""
        buf = self._buf
        size = len(buf)
        try:
            head = parse_chunk(buf, pos + 9, min(stop, size))
        except McapDamageError as err:
            resume = stop if stop <= size else self._resume(pos)
            self._damaged(pos, resume - pos, f"chunk at byte {pos}: {err.reason}", record=record)
            return None, resume
        cut = head.stop < head.declared_stop
        if stop <= size:
            resume = stop
        elif head.declared_stop <= size:
            resume = head.declared_stop  # the chunk's length field is damaged, not its records
        else:
            resume = size
        data = buf[head.data : head.stop]
        if not self._salvage_mode:
            if cut or head.declared_stop != stop:
                raise McapDamageError(pos, f"chunk at byte {pos} is cut off or its lengths "
                                           "disagree")
            content, s0, e0 = self._decompress(buf, pos + 9, stop, pos)
            return (pos, content, s0, self._intact_end(content, e0, pos)), resume
        try:
            whole = decompress(head.compression, data, size=head.size, path=self.path,
                               offset=pos)
            got, reason, ended = whole, "", True
        except RecordingError:
            prefix = decompress_prefix(head.compression, data, size=head.size)
            got, reason, ended = prefix.data, prefix.reason, prefix.ended
        content = memoryview(got)
        where = f"chunk at byte {pos}"
        if not reason and head.crc and zlib.crc32(content) != head.crc and record:
            report = self._salvage
            if report is not None and not report.reason:
                report.reason = f"{where} fails its CRC: its records are kept as they parse"
        end = self._intact_end(content, len(content), pos)
        expected = len(content) if ended and not cut else max(head.size, len(content))
        if expected > end or reason:
            self._damaged(pos, expected - end,
                          f"{where}: {reason or 'a record runs past the chunk'}", record=record)
        return (pos, content, 0, end), resume

    def _intact_end(self, data: memoryview | bytes, end: int, offset: int) -> int:
        """Where the last whole record of ``data[:end]`` ends (strict: all must be whole)."""
        pos = 0
        while pos + 9 <= end:
            stop = pos + 9 + REC.unpack_from(data, pos)[1]
            if stop > end:
                break
            pos = stop
        if pos != end and not self._salvage_mode:
            raise McapDamageError(offset, f"chunk at byte {offset}: a record runs past the "
                                          f"chunk (chunk data byte {pos})")
        return pos

    def _unit_data(self, unit: int) -> memoryview | bytes:
        buf = self._buf
        op, length = REC.unpack_from(buf, unit)
        if op == OP_CHUNK:
            found, _resume = self._chunk_unit(unit, unit + 9 + length, record=False)
            if found is not None:
                return found[1]
        return buf

    def _drop_pages(self) -> None:
        """Drop the map's pages from this process's resident set (the summary and message
        indexes touch a page per chunk). The map is read-only and file-backed: anything read
        later faults back in from the page cache, so this only keeps memory flat."""
        if self._map is not None and len(self._map):
            self._map.madvise(mmap.MADV_DONTNEED)

    def _damaged(self, offset: int, nbytes: int, reason: str, *, record: bool,
                 records: int = 1) -> None:
        if not self._salvage_mode or self._salvage is None:
            raise RecordingError(self.path, reason + _HINT, offset=offset)
        if not record:
            return
        if not self._salvage.reason or "fails its CRC" in self._salvage.reason:
            self._salvage.reason = f"{reason} at byte {offset}"
        self._salvage.skipped_bytes += max(nbytes, 0)
        self._salvage.skipped_records += records

    def close(self) -> None:
        buf = getattr(self, "_buf", None)
        if buf is not None:
            try:
                buf.release()
                if self._map is not None:
                    self._map.close()
            except BufferError:
                # Views handed out to decoded messages still point into the map; the OS
                # releases it when the last of them goes.
                pass
            self._buf = None  # type: ignore[assignment]
        self._file.close()
