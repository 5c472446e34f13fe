"""ROS1 ``.bag`` (format 2.0) reader: rosbags for indexed bags, a record scanner for salvage.

Chunk compression none, bz2 and lz4. A bag cut before its index (or never indexed, as a crashed
``rosbag record`` leaves it) is damaged: it raises unless opened with ``salvage=True``, which scans
the records from the start, reads every intact chunk and reports what it skipped.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from replay.errors import RecordingError
from replay.sources.base import Channel, RawItem, SalvageReport

__all__ = ["ROS1_MAGIC", "Ros1Backend", "normalize_ros1_type"]

ROS1_MAGIC = b"#ROSBAG V2.0\n"
OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
_U32 = struct.Struct("<I")


def normalize_ros1_type(name: str) -> str:
    """``sensor_msgs/LaserScan`` → ``sensor_msgs/msg/LaserScan`` (rosbags' convention)."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def _fields(buf: bytes | memoryview, pos: int, end: int) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    while pos < end:
        (n,) = _U32.unpack_from(buf, pos)
        item = bytes(buf[pos + 4 : pos + 4 + n])
        key, sep, value = item.partition(b"=")
        if not sep:
            raise ValueError("header field without '='")
        out[key.decode()] = value
        pos += 4 + n
    return out


@dataclass(slots=True)
class _Conn:
    id: int
    topic: str
    msgtype: str
    msgdef: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


class Ros1Backend:
    """Reads one ROS1 bag."""

    format = "ros1"

    def __init__(self, path: Path, *, salvage: bool = False) -> None:
        self.path = str(path)
        self._salvage: SalvageReport | None = None
        self._reader: Any = None
        self._chunks: list[tuple[int, bytes]] = []
        self._index: list[tuple[int, int, int, int]] = []
        from rosbags.rosbag1 import Reader, ReaderError

        try:
            reader = Reader(path)
            reader.open()
        except ReaderError as err:
            if not salvage:
                hint = " (use --salvage to read every intact message)"
                raise RecordingError(path, f"{_reason(err)}{hint}") from None
            self._salvage = SalvageReport(path=self.path)
            self._conns = self._scan(path)
            self._salvage.reason = self._salvage.reason or f"index unusable: {_reason(err)}"
        except (struct.error, ValueError, UnicodeDecodeError, EOFError) as err:
            raise RecordingError(path, f"corrupted bag ({err})") from None
        else:
            self._reader = reader
            self._conns = {}
            for conn in reader.connections:
                entries = reader.indexes.get(conn.id, [])
                self._conns[conn.id] = _Conn(
                    conn.id,
                    conn.topic,
                    conn.msgtype,
                    conn.msgdef.data,
                    len(entries),
                    entries[0].time if entries else None,
                    entries[-1].time if entries else None,
                )
            self._rosbags_conns = {c.id: c for c in reader.connections}
            if salvage:
                self._salvage = SalvageReport(path=self.path)
        self._channel_objs = {
            cid: Channel(
                id=cid,
                topic=c.topic,
                msgtype=c.msgtype,
                encoding="ros1",
                schema_encoding="ros1msg",
                schema=c.msgdef.encode(),
                count=c.count,
                first_ns=c.first_ns,
                last_ns=c.last_ns,
            )
            for cid, c in sorted(self._conns.items())
        }

    @property
    def channels(self) -> tuple[Channel, ...]:
        return tuple(self._channel_objs.values())

    @property
    def salvage(self) -> SalvageReport | None:
        return self._salvage

    def raw_messages(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]:
        channels = self._channel_objs
        if self._reader is not None:
            from rosbags.rosbag1 import ReaderError

            wanted = [
                c for cid, c in self._rosbags_conns.items()
                if channel_ids is None or cid in channel_ids
            ]
            if not wanted:
                return
            try:
                for conn, time_ns, data in self._reader.messages(wanted, start_ns, end_ns):
                    yield (channels[conn.id], time_ns, data)
            except (ReaderError, struct.error, ValueError, OSError) as err:
                raise RecordingError(self.path, f"corrupted bag data ({_reason(err)})") from None
            return
        for time_ns, _order, chunk_no, offset in self._index:
            cid, data = self._message_at(chunk_no, offset)
            if channel_ids is not None and cid not in channel_ids:
                continue
            if (start_ns is not None and time_ns < start_ns) or (
                end_ns is not None and time_ns >= end_ns
            ):
                continue
            yield (channels[cid], time_ns, data)

    # -- salvage -----------------------------------------------------------------------------

    def _scan(self, path: Path) -> dict[int, _Conn]:
        """Scan records from the start; index every message of every intact chunk."""
        report = self._salvage
        if report is None:  # pragma: no cover - only called in salvage mode
            raise RecordingError(path, "internal: scan without salvage report")
        data = path.read_bytes()
        if not data.startswith(ROS1_MAGIC):
            raise RecordingError(path, "not a ROS1 bag (bad magic)", offset=0)
        conns: dict[int, _Conn] = {}
        pos = len(ROS1_MAGIC)
        size = len(data)
        order = 0
        while pos < size:
            start = pos
            try:
                (hlen,) = _U32.unpack_from(data, pos)
                header = _fields(data, pos + 4, pos + 4 + hlen)
                pos += 4 + hlen
                (dlen,) = _U32.unpack_from(data, pos)
                body_start = pos + 4
                pos = body_start + dlen
                if pos > size or pos + 0 < body_start:
                    raise ValueError("record runs past the end of the file")
                op = header["op"][0]
            except (struct.error, ValueError, KeyError, IndexError, UnicodeDecodeError):
                report.skipped_bytes += size - start
                report.reason = report.reason or f"file ends inside a record at byte {start}"
                break
            if op == OP_CONNECTION:
                self._add_conn(conns, header, data, body_start, pos)
            elif op == OP_CHUNK:
                try:
                    chunk = _decompress(header, data[body_start:pos])
                except (OSError, ValueError, RuntimeError) as err:
                    report.skipped_bytes += pos - start
                    report.skipped_records += 1
                    report.reason = report.reason or f"corrupted chunk at byte {start} ({err})"
                    continue
                chunk_no = len(self._chunks)
                self._chunks.append((start, chunk))
                order = self._index_chunk(conns, chunk, chunk_no, order, start)
        self._index.sort()
        for t, _o, chunk_no, offset in self._index:
            cid = self._cid_at(chunk_no, offset)
            conn = conns[cid]
            conn.count += 1
            conn.first_ns = t if conn.first_ns is None else conn.first_ns
            conn.last_ns = t
        return conns

    def _add_conn(
        self, conns: dict[int, _Conn], header: dict[str, bytes], buf: bytes | memoryview,
        start: int, end: int,
    ) -> None:
        (cid,) = _U32.unpack_from(header["conn"])
        body = _fields(buf, start, end)
        conns.setdefault(
            cid,
            _Conn(
                cid,
                header["topic"].decode(),
                normalize_ros1_type(body["type"].decode()),
                body.get("message_definition", b"").decode(),
            ),
        )

    def _index_chunk(
        self, conns: dict[int, _Conn], chunk: bytes, chunk_no: int, order: int, where: int
    ) -> int:
        report = self._salvage
        pos = 0
        size = len(chunk)
        while pos < size:
            rec = pos
            try:
                (hlen,) = _U32.unpack_from(chunk, pos)
                header = _fields(chunk, pos + 4, pos + 4 + hlen)
                pos += 4 + hlen
                (dlen,) = _U32.unpack_from(chunk, pos)
                body = pos + 4
                pos = body + dlen
                if pos > size:
                    raise ValueError("record runs past the chunk")
                op = header["op"][0]
            except (struct.error, ValueError, KeyError, IndexError, UnicodeDecodeError):
                if report is not None:
                    report.skipped_bytes += size - rec
                    report.reason = report.reason or f"damaged chunk at byte {where}"
                break
            if op == OP_CONNECTION:
                self._add_conn(conns, header, chunk, body, pos)
            elif op == OP_MSGDATA:
                (cid,) = _U32.unpack_from(header["conn"])
                secs, nsecs = struct.unpack("<II", header["time"])
                if cid not in conns:
                    if report is not None:
                        report.skipped_records += 1
                    continue
                order += 1
                self._index.append((secs * 1_000_000_000 + nsecs, order, chunk_no, rec))
        return order

    def _cid_at(self, chunk_no: int, offset: int) -> int:
        chunk = self._chunks[chunk_no][1]
        (hlen,) = _U32.unpack_from(chunk, offset)
        header = _fields(chunk, offset + 4, offset + 4 + hlen)
        return int(_U32.unpack_from(header["conn"])[0])

    def _message_at(self, chunk_no: int, offset: int) -> tuple[int, memoryview]:
        chunk = self._chunks[chunk_no][1]
        (hlen,) = _U32.unpack_from(chunk, offset)
        header = _fields(chunk, offset + 4, offset + 4 + hlen)
        pos = offset + 4 + hlen
        (dlen,) = _U32.unpack_from(chunk, pos)
        cid = int(_U32.unpack_from(header["conn"])[0])
        return cid, memoryview(chunk)[pos + 4 : pos + 4 + dlen]

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        self._chunks.clear()


def _decompress(header: dict[str, bytes], body: bytes) -> bytes:
    compression = header.get("compression", b"none").decode()
    if compression == "none":
        return body
    if compression == "bz2":
        return bz2.decompress(body)
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(body))
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _reason(err: BaseException) -> str:
    parts: list[str] = []

    def flat(value: object) -> None:
        if isinstance(value, tuple | list):
            for item in value:
                flat(item)
        else:
            parts.append(str(value).rstrip("."))

    flat(err.args or (type(err).__name__,))
    text = ": ".join(p for p in parts if p)
    if "index looks damaged" in text or "not indexed" in text:
        return "the bag index is missing or damaged (the file was cut or never indexed)"
    return text

