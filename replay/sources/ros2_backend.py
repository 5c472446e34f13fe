"""ROS2 bags: a directory with ``metadata.yaml``, or a single ``.db3`` / ``.mcap`` storage file.

The storage files are the truth: topics and types come from the sqlite3 ``topics`` table (or
the MCAP channels), not from ``metadata.yaml``, whose QoS text may disagree with the storage
(``ros2 bag play`` plays such bags; rosbags 0.11.9 yields nothing from them). The metadata is
used only to list the storage files and the compression mode.

sqlite3 files are opened read-only and immutable, so nothing (no ``-wal``/``-shm``) is written
next to the recording. File-compressed bags are decompressed into a temporary directory.
"""

from __future__ import annotations

import sqlite3
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from replay.errors import RecordingError, brief
from replay.sources import compression
from replay.sources.base import (
    Attachment,
    BackendBase,
    Channel,
    MetadataRecord,
    RawItem,
    SalvageReport,
)
from replay.sources.files import list_dir, read_head, read_text

__all__ = ["Ros2SqliteBackend", "read_bag_metadata", "storage_files"]


def _yaml_error(err: Exception) -> str:
    """One line from ruamel's multi-line messages: the problem and where."""
    problem = getattr(err, "problem", None) or getattr(err, "context", None)
    mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return (brief(ValueError(problem)) if problem else brief(err)) + where


def read_bag_metadata(directory: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag directory (empty if absent), with
    the keys the reader uses checked for their types."""
    meta_path = directory / "metadata.yaml"
    if not meta_path.is_file():
        return {}
    text = read_text(meta_path)
    from ruamel.yaml import YAML

    try:
        doc = YAML(typ="safe").load(text)
    except Exception as err:  # any failure of the YAML parser on a damaged file
        raise RecordingError(meta_path, f"invalid metadata.yaml: {_yaml_error(err)}") from err
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise RecordingError(meta_path, "missing key rosbag2_bagfile_information")
    names = info.get("relative_file_paths")
    if names is not None and (
        not isinstance(names, list) or not all(isinstance(n, str) for n in names)
    ):
        raise RecordingError(meta_path, "relative_file_paths must be a list of file names, not "
                                        f"{_yaml_kind(names)}")
    for name in names or []:
        if not name or "\x00" in name or Path(name).is_absolute():
            raise RecordingError(meta_path, f"relative_file_paths: {name!r} is not a file name "
                                            "inside the bag directory")
    for key in ("compression_mode", "compression_format", "ros_distro", "storage_identifier"):
        value = info.get(key)
        if value is not None and not isinstance(value, str):
            raise RecordingError(meta_path, f"{key} must be a string, not {_yaml_kind(value)}")
    return info


def _yaml_kind(value: object) -> str:
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean",
            int: "an integer", float: "a number"}.get(type(value), type(value).__name__)


def storage_files(directory: Path) -> tuple[list[Path], dict[str, Any]]:
    """Storage files of a bag directory in order, and its metadata."""
    info = read_bag_metadata(directory)
    names = info.get("relative_file_paths") or []
    if names:
        files = [directory / str(n) for n in names]
        missing = [f for f in files if not f.exists()]
        if missing:
            raise RecordingError(missing[0], "storage file listed in metadata.yaml is missing")
    else:
        files = [
            p for p in list_dir(directory)
            if p.suffix in {".db3", ".mcap"} or p.name.endswith((".db3.zstd", ".mcap.zstd"))
        ]
    if not files:
        raise RecordingError(directory, "no ROS2 storage files (.db3, .mcap) in this directory")
    return files, info


def decompress_file(path: Path, workdir: Path, *, salvage: bool = False) -> tuple[Path, str]:
    """A ``.zstd`` file-compressed storage file, decompressed into ``workdir``; and, salvaging
    a damaged one, why its output stops early."""
    out = workdir / path.name.removesuffix(".zstd")
    return out, compression.decompress_file(path, out, salvage=salvage)


def _text(value: object) -> str | None:
    """A TEXT value (fetched as bytes) as a string; ``None`` for anything else."""
    if isinstance(value, bytes):
        try:
            return value.decode()
        except UnicodeDecodeError:
            return None
    return value if isinstance(value, str) else None


_GOOD_ROW = ("typeof(topic_id) = 'integer' AND typeof(timestamp) = 'integer' "
             "AND typeof(data) = 'blob'")
"""A message row as rosbag2 writes it (a damaged storage may hold NULL or text instead)."""


class Ros2SqliteBackend(BackendBase):
    """One sqlite3 storage file of a ROS2 bag.

    Opened read-only and immutable through an escaped ``file:`` URI, so any path (spaces,
    ``#``, ``%``, ``?``, unicode) names the file itself and nothing is written beside it. Rows
    whose topic id, timestamp or data is not of the type rosbag2 writes are an error naming the
    row, or, salvaging, skipped and counted.
    """

    format = "ros2-sqlite3"

    def __init__(
        self,
        path: Path,
        *,
        salvage: bool = False,
        message_compression: bool = False,
        distro: str | None = None,
        label: str | None = None,
    ) -> None:
        self.path = label or str(path)
        """The file as errors and reports name it (``label``: a decompressed copy's source)."""
        self._salvage = SalvageReport(path=self.path) if salvage else None
        self._decompress = message_compression
        self.distro = distro
        if read_head(path, 16) != b"SQLite format 3\x00":
            raise RecordingError(self.path, "not an sqlite3 file (bad magic)", offset=0)
        uri = path.resolve().as_uri() + "?mode=ro&immutable=1"
        try:
            self._db = sqlite3.connect(uri, uri=True, check_same_thread=False)
            # Text comes back as bytes and is decoded here: a damaged storage may hold text
            # that is not UTF-8, which sqlite3 would raise on while fetching.
            self._db.text_factory = bytes
            self._channel_objs = self._read_tables()
        except (sqlite3.Error, UnicodeDecodeError) as err:  # sqlite3 decodes its messages too
            self.close()
            raise RecordingError(self.path, f"corrupted sqlite3 storage ({brief(err)})") from err
        except BaseException:
            self.close()
            raise

    def _read_tables(self) -> dict[int, Channel]:
        db = self._db
        tables = {_text(r[0]) for r in db.execute("SELECT name FROM sqlite_master")}
        if not {"topics", "messages"} <= tables:
            raise RecordingError(self.path, "not a ROS2 bag (no topics/messages tables)")
        if "schema" in tables and self.distro is None:
            row = db.execute("SELECT ros_distro FROM schema").fetchone()
            self.distro = _text(row[0]) if row else None
        defs: dict[str, tuple[str, str]] = {}
        if "message_definitions" in tables:
            for row in db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                typ, enc, text = (_text(v) for v in row)
                if typ is not None and enc is not None and text is not None:
                    defs[typ] = (enc, text)
        stats: dict[int, tuple[int, int, int]] = {}
        bad = 0
        first_bad: int | None = None
        for tid, good, n, lo, hi, row_id in db.execute(
            f"SELECT topic_id, {_GOOD_ROW}, COUNT(*), MIN(timestamp), MAX(timestamp), MIN(id) "
            "FROM messages GROUP BY topic_id, 2"
        ):
            if good:
                stats[tid] = (n, lo, hi)
            else:
                bad += n
                first_bad = row_id if first_bad is None else min(first_bad, row_id)
        channels: dict[int, Channel] = {}
        for i, (tid, *texts) in enumerate(db.execute(
            "SELECT id, name, type, serialization_format FROM topics ORDER BY id"
        )):
            name, typ, fmt = (_text(v) for v in texts)
            if not isinstance(tid, int) or name is None or typ is None or fmt is None:
                self._bad_rows(f"topics row {i + 1}: id, name, type or serialization_format "
                               "is not of the type rosbag2 writes", 1)
                continue
            count, lo, hi = stats.get(tid, (0, None, None))
            enc, text = defs.get(typ, ("", ""))
            channels[tid] = Channel(
                id=tid, topic=name, msgtype=typ, encoding=fmt,
                schema_encoding=enc if text else "", schema=text.encode(),
                count=count, first_ns=lo, last_ns=hi,
            )
        orphans = sum(n for tid, (n, _lo, _hi) in stats.items() if tid not in channels)
        if bad:
            self._bad_rows(self._describe_row(first_bad), bad)
        if orphans:
            self._bad_rows("messages of a topic id the topics table lacks", orphans)
        return channels

    def _describe_row(self, row_id: int | None) -> str:
        row = self._db.execute(
            "SELECT typeof(topic_id), typeof(timestamp), typeof(data) FROM messages WHERE id = ?",
            (row_id,),
        ).fetchone()
        if row is None:
            return f"message row {row_id} is damaged"
        wanted = ("integer", "integer", "blob")
        kinds = [_text(k) for k in row]
        wrong = [f"{col} is {kind}" for col, kind, want in
                 zip(("topic_id", "timestamp", "data"), kinds, wanted, strict=True) if kind != want]
        return f"message row {row_id}: {', '.join(wrong)}"

    def _bad_rows(self, reason: str, n: int) -> None:
        if self._salvage is None:
            raise RecordingError(self.path, f"{reason} ({n} such rows; use --salvage to skip "
                                            "them)")
        self._salvage.skipped_records += n
        self._salvage.reason = self._salvage.reason or reason

    def raw_messages(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]:
        where, args = [_GOOD_ROW], []
        if channel_ids is not None:
            if not channel_ids:
                return
            where.append(f"topic_id IN ({','.join('?' * len(channel_ids))})")
            args.extend(sorted(channel_ids))
        if start_ns is not None:
            where.append("timestamp >= ?")
            args.append(start_ns)
        if end_ns is not None:
            where.append("timestamp < ?")
            args.append(end_ns)
        sql = "SELECT topic_id, timestamp, data, id FROM messages WHERE " + " AND ".join(where)
        sql += " ORDER BY timestamp, id"
        channels = self._channel_objs
        try:
            for tid, stamp, data, row_id in self._db.execute(sql, args):
                channel = channels.get(tid)
                if channel is None:
                    continue  # counted when the file was opened
                if self._decompress:
                    payload = _decompressed(self.path, self._salvage, channel, data,
                                            f"message row {row_id}")
                    if payload is None:
                        continue
                    yield (channel, stamp, payload, stamp, 0)
                else:
                    yield (channel, stamp, data, stamp, 0)
        except (sqlite3.Error, UnicodeDecodeError) as err:  # sqlite3 decodes its messages too
            if self._salvage is None:
                raise RecordingError(
                    self.path, f"corrupted sqlite3 storage ({brief(err)}; use --salvage)"
                ) from err
            self._salvage.reason = self._salvage.reason or str(err)

    def close(self) -> None:
        db = getattr(self, "_db", None)
        if db is not None:
            db.close()


def _decompressed(path: str, report: SalvageReport | None, channel: Channel,
                  data: bytes | memoryview, where: str) -> bytes | memoryview | None:
    """A message-compressed payload; ``None`` (salvage) for one that does not decompress."""
    try:
        return compression.decompress("zstd", data, size=None, path=path, offset=None,
                                      what=f"topic {channel.topic}: {where}")
    except RecordingError as err:
        if report is None:
            raise
        report.skipped_records += 1
        report.skipped_bytes += len(data)
        report.reason = report.reason or err.reason
        return None


class MessageDecompressing:
    """A backend whose payloads are zstd-compressed one by one (``compression_mode: message``
    in a ROS2 bag with MCAP storage); everything else passes through."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.path: str = inner.path
        self.format: str = inner.format

    @property
    def channels(self) -> tuple[Channel, ...]:
        return tuple(self._inner.channels)

    @property
    def salvage(self) -> SalvageReport | None:
        report: SalvageReport | None = self._inner.salvage
        return report

    def raw_messages(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]:
        report = self._inner.salvage
        for n, (channel, log_ns, payload, pub_ns, seq) in enumerate(
            self._inner.raw_messages(channel_ids, start_ns, end_ns)
        ):
            out = _decompressed(self.path, report, channel, payload,
                                f"message {n} (log time {log_ns})")
            if out is not None:
                yield channel, log_ns, out, pub_ns, seq

    def attachments(self) -> tuple[Attachment, ...]:
        return tuple(self._inner.attachments())

    def metadata(self) -> tuple[MetadataRecord, ...]:
        return tuple(self._inner.metadata())

    def close(self) -> None:
        self._inner.close()


def make_tempdir() -> Path:
    """A private temporary directory for decompressed storage files."""
    return Path(tempfile.mkdtemp(prefix="fusion-replay-"))
