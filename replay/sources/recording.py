"""``open_recording``: format detection, the merged timeline of several files, decoding."""

from __future__ import annotations

import heapq
import os
import warnings
from collections.abc import Iterable, Iterator, Sequence
from operator import itemgetter
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from replay.errors import (
    RecordingError,
    RecordingWarning,
    TopicNotFoundError,
    UnknownEncodingError,
    brief,
)
from replay.sources.base import (
    Attachment,
    Channel,
    Message,
    MetadataRecord,
    RawItem,
    RawMessage,
    ReaderBackend,
    SalvageReport,
    TopicInfo,
    Undecoded,
    make_message,
)
from replay.sources.columns import (
    Batch,
    Coalescer,
    ColumnDecodeError,
    Columns,
    Plan,
    batches_of,
    coalesced,
    concat_columns,
    decode_batch,
    empty_columns,
)
from replay.sources.decode import ChannelDecoder, DecoderFactory
from replay.sources.files import file_size, open_binary, os_reason, read_head
from replay.sources.mcap_backend import MAGIC as MCAP_MAGIC
from replay.sources.mcap_backend import McapBackend
from replay.sources.msg_path import active_msg_paths
from replay.sources.posefile import describe_pose_file
from replay.sources.ros1_backend import ROS1_MAGIC, Ros1Backend
from replay.sources.ros2_backend import (
    MessageDecompressing,
    Ros2SqliteBackend,
    decompress_file,
    make_tempdir,
    storage_files,
)

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["Recording", "open_recording"]

PathLike = str | os.PathLike[str]

_FORMAT_HELP = "expected a ROS1 .bag, a ROS2 bag directory or .db3 file, or an .mcap file"


def _open_file(
    path: Path, *, salvage: bool, in_bag: bool, bag_info: dict[str, Any] | None = None,
    tmp: list[Path] | None = None, notes: list[SalvageReport] | None = None,
) -> tuple[ReaderBackend, str | None]:
    """A backend for one storage file, and the ROS distribution where known."""
    _check_exists(path)
    if not path.is_file():
        raise RecordingError(path, "not a file")
    with open_binary(path) as f:
        if file_size(f, path) == 0:
            raise RecordingError(path, f"empty file ({_FORMAT_HELP})")
    if path.name.endswith(".zstd"):
        if tmp is None:
            raise RecordingError(path, "compressed storage outside a bag directory")
        if not tmp:
            tmp.append(make_tempdir())
        label = f"{path} (decompressed)"
        source = path
        path, reason = decompress_file(path, tmp[0], salvage=salvage)
        if reason and notes is not None:
            notes.append(SalvageReport(path=str(source), skipped_records=1, reason=reason))
    else:
        label = str(path)
    magic = read_head(path, 16)
    info = bag_info or {}
    distro = str(info["ros_distro"]) if info.get("ros_distro") else None
    message_mode = str(info.get("compression_mode", "")).lower() == "message"
    if magic.startswith(MCAP_MAGIC):
        backend = McapBackend(path, salvage=salvage, format_name="ros2-mcap" if in_bag else "mcap",
                              label=label)
        if in_bag and message_mode:
            return MessageDecompressing(backend), distro
        return backend, distro
    if magic.startswith(ROS1_MAGIC):
        return Ros1Backend(path, salvage=salvage, label=label), None
    if magic.startswith(b"SQLite format 3\x00"):
        sqlite = Ros2SqliteBackend(
            path, salvage=salvage, message_compression=message_mode, distro=distro, label=label
        )
        return sqlite, sqlite.distro
    if magic.startswith(b"#ROSBAG"):
        raise RecordingError(label, "unsupported ROS1 bag version (only V2.0 is read)", offset=0)
    pose_file = describe_pose_file(path)
    if pose_file is not None:
        raise RecordingError(label, pose_file)
    raise RecordingError(label, f"unknown recording format ({_FORMAT_HELP})", offset=0)


def _check_exists(path: Path) -> None:
    if "\x00" in str(path):
        raise RecordingError(repr(str(path)), "a path cannot hold a NUL character")
    try:
        path.stat()
    except FileNotFoundError:
        raise RecordingError(path, "no such file or directory") from None
    except OSError as err:
        raise RecordingError(path, f"cannot open ({os_reason(err)})") from err


def _backends_for(
    path: Path, *, salvage: bool, tmp: list[Path], notes: list[SalvageReport]
) -> list[tuple[ReaderBackend, str | None]]:
    _check_exists(path)
    if path.is_dir() or path.name == "metadata.yaml":
        directory = path if path.is_dir() else path.parent
        files, info = storage_files(directory)
        opened: list[tuple[ReaderBackend, str | None]] = []
        try:
            for f in files:
                opened.append(_open_file(f, salvage=salvage, in_bag=True, bag_info=info,
                                         tmp=tmp, notes=notes))
        except BaseException:
            for backend, _distro in opened:
                backend.close()
            raise
        disagreement = metadata_disagreement(info, [b for b, _ in opened])
        if disagreement:
            warnings.warn(RecordingWarning(
                f"{directory}: {disagreement}; read by the storage files"),
                stacklevel=2)
        return opened
    return [_open_file(path, salvage=salvage, in_bag=False, tmp=tmp)]


def _int(value: object) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def metadata_disagreement(info: dict[str, Any], backends: Sequence[ReaderBackend]) -> str:
    """Where a ROS2 bag's ``metadata.yaml`` disagrees with its storage files (message count,
    topics and types, per-topic counts, time range), as one phrase; "" where it agrees or says
    nothing. The storage is what the reader reads."""
    if not info:
        return ""
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    firsts, lasts = [], []
    for backend in backends:
        for ch in backend.channels:
            counts[ch.topic] = counts.get(ch.topic, 0) + ch.count
            types.setdefault(ch.topic, ch.msgtype)
            if ch.count and ch.first_ns is not None and ch.last_ns is not None:
                firsts.append(ch.first_ns)
                lasts.append(ch.last_ns)
    problems = []
    total = _int(info.get("message_count"))
    if total is not None and total != sum(counts.values()):
        problems.append(f"message_count {total}, the storage holds {sum(counts.values())}")
    listed = info.get("topics_with_message_count")
    if isinstance(listed, list):
        said: dict[str, tuple[str, int | None]] = {}
        for entry in listed:
            meta = entry.get("topic_metadata") if isinstance(entry, dict) else None
            if isinstance(meta, dict) and isinstance(meta.get("name"), str):
                said[meta["name"]] = (str(meta.get("type", "")), _int(entry.get("message_count")))
        lacking = sorted(t for t in counts if counts[t] and t not in said)
        extra = sorted(t for t, (_ty, n) in said.items() if n and t not in counts)
        if lacking:
            problems.append(f"it lists no topic {', '.join(lacking[:3])}")
        if extra:
            problems.append(f"it lists topic {', '.join(extra[:3])}, which the storage lacks")
        for topic, (msgtype, n) in sorted(said.items()):
            if topic not in counts:
                continue
            if msgtype and msgtype != types[topic]:
                problems.append(f"topic {topic} has type {msgtype}, the storage "
                                f"{types[topic]}")
            elif n is not None and n != counts[topic]:
                problems.append(f"topic {topic} has {n} messages, the storage {counts[topic]}")
    start = info.get("starting_time")
    start_ns = _int(start.get("nanoseconds_since_epoch")) if isinstance(start, dict) else None
    span = info.get("duration")
    span_ns = _int(span.get("nanoseconds")) if isinstance(span, dict) else None
    if firsts and start_ns is not None and span_ns is not None and (
        start_ns, start_ns + span_ns) != (min(firsts), max(lasts)):
        problems.append(f"its time range is {start_ns}..{start_ns + span_ns} ns, the storage's "
                        f"{min(firsts)}..{max(lasts)} ns")
    if not problems:
        return ""
    shown = "; ".join(problems[:3]) + (f" (and {len(problems) - 3} more)" if len(problems) > 3
                                       else "")
    return f"metadata.yaml disagrees with the storage: {shown}"


class Recording:
    """One or more recordings opened together as one timeline (log-time order)."""

    def __init__(self, paths: Sequence[Path], *, salvage: bool = False,
                 msg_paths: Sequence[Path] = ()) -> None:
        self.paths = tuple(paths)
        self.msg_paths = active_msg_paths(tuple(msg_paths))
        """Folders of .msg/.idl definitions in force (``--msg-path``, ``msg_paths=``)."""
        self.salvaging = salvage
        """Opened with ``salvage=True`` (damaged messages are skipped and counted)."""
        self._tmp: list[Path] = []
        self._notes: list[SalvageReport] = []
        self._backends: list[ReaderBackend] = []
        self._decoders: list[DecoderFactory] = []
        try:
            for path in self.paths:
                for backend, distro in _backends_for(path, salvage=salvage, tmp=self._tmp,
                                                     notes=self._notes):
                    self._backends.append(backend)
                    self._decoders.append(DecoderFactory(backend.path, distro=distro,
                                                        msg_paths=self.msg_paths))
        except BaseException:
            self.close()
            raise
        self.topics = self._merge_topics()
        self._by_name = {t.name: t for t in self.topics}

    def _merge_topics(self) -> tuple[TopicInfo, ...]:
        merged: dict[str, dict[str, Any]] = {}
        for backend in self._backends:
            for ch in backend.channels:
                entry = merged.get(ch.topic)
                if entry is None:
                    merged[ch.topic] = {
                        "msgtype": ch.msgtype, "count": ch.count, "encoding": ch.encoding,
                        "first": ch.first_ns, "last": ch.last_ns, "path": backend.path,
                    }
                    continue
                if entry["msgtype"] != ch.msgtype:
                    raise RecordingError(
                        backend.path,
                        f"topic {ch.topic} has type {ch.msgtype} here but {entry['msgtype']} "
                        f"in {entry['path']}",
                    )
                entry["count"] += ch.count
                for key, pick, value in (("first", min, ch.first_ns), ("last", max, ch.last_ns)):
                    if value is not None:
                        entry[key] = value if entry[key] is None else pick(entry[key], value)
        return tuple(
            TopicInfo(
                name=name, msgtype=e["msgtype"], count=e["count"], encoding=e["encoding"],
                first_ns=e["first"], last_ns=e["last"],
            )
            for name, e in sorted(merged.items())
        )

    # -- summary -----------------------------------------------------------------------------

    @property
    def format(self) -> str:
        """The storage format (``ros1``, ``ros2-sqlite3``, ``ros2-mcap``, ``mcap``; joined by
        ``+`` when files of several formats are opened together)."""
        names = list(dict.fromkeys(b.format for b in self._backends))
        return "+".join(names)

    @property
    def start_ns(self) -> int | None:
        firsts = [t.first_ns for t in self.topics if t.first_ns is not None and t.count]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [t.last_ns for t in self.topics if t.last_ns is not None and t.count]
        return max(lasts) if lasts else None

    @property
    def duration_ns(self) -> int:
        start, end = self.start_ns, self.end_ns
        return 0 if start is None or end is None else end - start

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics)

    @property
    def channels(self) -> tuple[Channel, ...]:
        """Every channel of every file (topic, type, encoding, schema), in file order."""
        return tuple(ch for backend in self._backends for ch in backend.channels)

    @property
    def attachments(self) -> tuple[Attachment, ...]:
        """The attachments of every file (MCAP attachment records), in file order."""
        return tuple(a for backend in self._backends for a in backend.attachments())

    @property
    def metadata(self) -> tuple[MetadataRecord, ...]:
        """The metadata records of every file (MCAP), in file order."""
        return tuple(m for backend in self._backends for m in backend.metadata())

    @property
    def salvage_reports(self) -> tuple[SalvageReport, ...]:
        """What ``salvage=True`` skipped, per file (complete once messages were read)."""
        reports = [b.salvage for b in self._backends if b.salvage is not None]
        return (*self._notes, *reports)

    def topic(self, name: str) -> TopicInfo:
        info = self._by_name.get(name)
        if info is None:
            raise TopicNotFoundError(self._label, name, list(self._by_name))
        return info

    @property
    def _label(self) -> str:
        return ", ".join(str(p) for p in self.paths)

    # -- reading -----------------------------------------------------------------------------

    def _selection(self, topics: Iterable[str] | None) -> frozenset[str] | None:
        if topics is None:
            return None
        wanted = frozenset([topics] if isinstance(topics, str) else topics)
        for name in sorted(wanted):
            self.topic(name)
        return wanted

    def raw_messages(
        self,
        topics: Iterable[str] | None = None,
        start: int | None = None,
        end: int | None = None,
    ) -> Iterator[RawMessage]:
        """Undecoded messages in log-time order (``start`` inclusive, ``end`` exclusive, ns)."""
        wanted = self._selection(topics)
        streams = []
        for backend in self._backends:
            ids = None if wanted is None else frozenset(
                ch.id for ch in backend.channels if ch.topic in wanted
            )
            if ids is not None and not ids:
                continue
            streams.append(backend.raw_messages(ids, start, end))
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams, key=itemgetter(1))
        return map(RawMessage._make, merged)

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start: int | None = None,
        end: int | None = None,
        *,
        undecodable: str = "refuse",
    ) -> Iterator[Message]:
        """Decoded messages in log-time order (``start`` inclusive, ``end`` exclusive, ns).

        A message encoding no decoder reads raises (``undecodable="refuse"``) or, with
        ``undecodable="raw"``, its messages come with :class:`Undecoded` data (the bytes).
        """
        wanted = self._selection(topics)
        streams = []
        for backend, factory in zip(self._backends, self._decoders, strict=True):
            channels = [c for c in backend.channels if wanted is None or c.topic in wanted]
            if not channels:
                continue
            report = backend.salvage
            decoders: dict[int, ChannelDecoder | None] = {}
            for c in channels:
                try:
                    decoders[c.id] = factory.for_channel(c)
                except UnknownEncodingError:
                    if undecodable != "raw":
                        raise
                    decoders[c.id] = _undecoded(c)
                except RecordingError as err:
                    if report is None:
                        raise
                    decoders[c.id] = None  # its messages are skipped and counted
                    report.reason = report.reason or err.reason
            ids = None if wanted is None else frozenset(decoders)
            streams.append(
                _decoded(backend.raw_messages(ids, start, end), decoders, backend.path, report)
            )
        if len(streams) == 1:
            return streams[0]
        return heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def batches(
        self, topic: str, start: int | None = None, end: int | None = None
    ) -> Iterator[Columns]:
        """The messages of ``topic`` as :class:`~replay.sources.columns.Columns`, one batch
        per MCAP chunk (or of up to 4,096 messages / 16 MiB from other storage), in the order
        of :meth:`messages` (``start`` inclusive, ``end`` exclusive, ns). Memory is bounded by
        a batch, not by the recording. CDR and ROS1 messages only."""
        holders, chosen, cdr, path = self._column_setup(topic)
        source: Iterator[Batch] | None = None
        if len(holders) == 1:
            backend, channels = holders[0]
            columnar = getattr(backend, "column_batches", None)
            if columnar is not None:
                source = columnar(frozenset(c.id for c in channels), start, end)
        if source is None:
            source = batches_of((raw[1], raw[2]) for raw in self.raw_messages(topic, start, end))
        report = holders[0][0].salvage if len(holders) == 1 and self.salvaging else None
        for batch in coalesced(source):
            yield from _decode_batch(chosen, batch, cdr=cdr, topic=topic, path=path,
                                     report=report)

    def message_ranks(
        self, topics: Sequence[str], start: int | None = None, end: int | None = None
    ) -> dict[str, npt.NDArray[np.int64]] | None:
        """For each of ``topics``, the position of each of its messages in
        ``messages(topics, start, end)`` (as ``enumerate`` would count them), from the MCAP
        message indexes alone; ``None`` where those cannot tell (several files, no index,
        overlapping chunks, salvage)."""
        if len(self._backends) != 1 or not topics:
            return None
        backend = self._backends[0]
        order_of = getattr(backend, "message_order", None)
        if order_of is None:
            return None
        wanted = set(topics)
        for name in wanted:
            self.topic(name)
        ids = {c.id: c.topic for c in backend.channels if c.topic in wanted}
        found = order_of(frozenset(ids), start, end)
        if found is None:
            return None
        cids, _times = found
        out: dict[str, npt.NDArray[np.int64]] = {}
        for name in topics:
            mine = [cid for cid, topic in ids.items() if topic == name]
            out[name] = np.flatnonzero(np.isin(cids, mine)).astype(np.int64)
        return out

    def topic_batches(
        self, topics: Sequence[str], start: int | None = None, end: int | None = None
    ) -> Iterator[Columns]:
        """:meth:`batches` of several topics, reading each MCAP chunk once for all of them
        (an interleaved recording holds every topic in every chunk): batches of different
        topics interleave, each topic's come in its order."""
        if not topics:
            return
        prepared = [self._column_setup(t) for t in topics]
        grouped = None
        if len(self._backends) == 1 and all(len(p[0]) == 1 for p in prepared):
            backend = self._backends[0]
            reader = getattr(backend, "grouped_column_batches", None)
            if reader is not None:
                groups = [frozenset(c.id for c in p[0][0][1]) for p in prepared]
                grouped = reader(groups, start, end)
        if grouped is None:
            for topic in topics:
                yield from self.batches(topic, start, end)
            return
        joiners = [Coalescer() for _ in topics]
        report = None
        for index, batch in grouped:
            (_holders, candidates, cdr, path) = prepared[index]
            for ready in joiners[index].add(batch):
                yield from _decode_batch(candidates, ready, cdr=cdr, topic=topics[index],
                                         path=path, report=report)
        for index, joiner in enumerate(joiners):
            (_holders, candidates, cdr, path) = prepared[index]
            for ready in joiner.flush():
                yield from _decode_batch(candidates, ready, cdr=cdr, topic=topics[index],
                                         path=path, report=report)

    def reads_columns(self, topic: str) -> bool:
        """Whether :meth:`batches` can read ``topic`` (a CDR or ROS1 topic whose definition
        columns can hold)."""
        try:
            self._column_setup(topic)
        except RecordingError:
            return False
        return True

    def _column_setup(
        self, topic: str
    ) -> tuple[list[tuple[ReaderBackend, list[Channel]]], list[Plan], bool, str]:
        """The backends and channels holding ``topic``, its plans (tried in order) and
        whether it is CDR, and the file that errors name."""
        self.topic(topic)
        holders = []
        plans: list[tuple[tuple[Plan, ...], bool]] = []
        for backend, factory in zip(self._backends, self._decoders, strict=True):
            channels = [c for c in backend.channels if c.topic == topic]
            if channels:
                holders.append((backend, channels))
                plans.extend(factory.column_plans(c) for c in channels)
        candidates, cdr = plans[0]
        if any(p != plans[0] for p in plans[1:]):
            raise RecordingError(self._label, f"topic {topic}: its channels define "
                                              f"{candidates[0].msgtype} differently; read it "
                                              "with messages()")
        return holders, list(candidates), cdr, holders[0][0].path

    def columns(self, topic: str, start: int | None = None, end: int | None = None) -> Columns:
        """All messages of ``topic`` in ``[start, end)`` as one
        :class:`~replay.sources.columns.Columns` (:meth:`batches` joined)."""
        parts = list(self.batches(topic, start, end))
        if not parts:
            _holders, plans, cdr, _path = self._column_setup(topic)
            return empty_columns(plans[0], topic=topic, cdr=cdr)
        return concat_columns(parts)

    def decoder(self, topic: str) -> ChannelDecoder:
        """The decoder of a topic (of its first channel), e.g. to decode raw payloads."""
        self.topic(topic)
        for backend, factory in zip(self._backends, self._decoders, strict=True):
            for ch in backend.channels:
                if ch.topic == topic:
                    return factory.safe(factory.for_channel(ch))
        raise TopicNotFoundError(self._label, topic, list(self._by_name))

    def typestore(self, topic: str) -> tuple[str, Typestore | None]:
        """The topic's message type (ROS2 spelling for ROS types) and the type store its
        messages decode with (``None`` for JSON and protobuf channels)."""
        self.topic(topic)
        for backend, factory in zip(self._backends, self._decoders, strict=True):
            for ch in backend.channels:
                if ch.topic == topic:
                    return factory.for_channel(ch).msgtype, factory.store_of(ch)
        raise TopicNotFoundError(self._label, topic, list(self._by_name))

    def close(self) -> None:
        for backend in self._backends:
            backend.close()
        self._backends_closed = True
        import shutil

        for tmp in self._tmp:
            shutil.rmtree(tmp, ignore_errors=True)
        self._tmp.clear()

    def __enter__(self) -> Recording:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _decoded(
    raws: Iterator[RawItem], decoders: dict[int, ChannelDecoder | None], path: str,
    report: SalvageReport | None,
) -> Iterator[Message]:
    """Decoded messages; a payload that does not decode raises naming the file, topic and log
    time, or, salvaging, is skipped and counted."""
    by_channel = {
        cid: None if d is None else (d.topic, d.msgtype, d.decode, d.stamp)
        for cid, d in decoders.items()
    }
    for channel, log_ns, payload, pub_ns, seq in raws:
        entry = by_channel[channel.id]
        if entry is None:
            if report is not None:
                report.skipped_records += 1
                report.skipped_bytes += len(payload)
            continue
        topic, msgtype, decode, stamp_of = entry
        try:
            data = decode(payload)
            stamp = stamp_of(data) if stamp_of is not None else None
        except RecordingError as err:
            if report is None:
                raise
            _skipped(report, payload, err)
            continue
        except Exception as err:  # any decoder failing on damaged bytes: views, rosbags, pb
            failure = RecordingError(
                path, f"topic {topic}: cannot decode the {msgtype} message at log time "
                      f"{log_ns} ({brief(err)})",
            )
            if report is None:
                raise failure from err
            _skipped(report, payload, failure)
            continue
        yield make_message(topic, msgtype, log_ns, log_ns if stamp is None else stamp, data,
                           pub_ns, seq)


def _undecoded(channel: Channel) -> ChannelDecoder:
    encoding = channel.encoding

    def keep(buf: bytes | memoryview) -> Undecoded:
        return Undecoded(encoding=encoding, data=bytes(buf))

    return ChannelDecoder(channel.topic, channel.msgtype, keep, None, False)


def _skipped(report: SalvageReport, payload: bytes | memoryview, err: RecordingError) -> None:
    report.skipped_records += 1
    report.skipped_bytes += len(payload)
    report.reason = report.reason or err.reason



def _decode_batch(plans: list[Plan], batch: Batch, *, cdr: bool, topic: str, path: str,
                  report: SalvageReport | None) -> Iterator[Columns]:
    """The batch's columns with the first plan that fits (as the per-message decoder, a
    fallback definition once taken is kept: ``plans`` loses the ones before it); a message
    that fits none raises naming the file, topic and log time or, salvaging, is skipped and
    counted (the others are decoded one by one)."""
    failure: ColumnDecodeError | None = None
    for i, plan in enumerate(plans):
        try:
            columns = decode_batch(plan, batch, cdr=cdr, topic=topic)
        except ColumnDecodeError as err:
            failure = failure or err
            continue
        del plans[:i]
        yield columns
        return
    failure = failure or ColumnDecodeError("no definition to read")
    index = failure.message if failure.message is not None else 0
    log_ns = int(batch.log_time_ns[index]) if len(batch.log_time_ns) else 0
    error = RecordingError(path, f"topic {topic}: cannot decode the {plans[0].msgtype} "
                                 f"message at log time {log_ns} ({failure.reason})")
    if report is None:
        raise error from None
    for i in range(len(batch.starts)):
        one = Batch(buf=batch.buf, starts=batch.starts[i : i + 1], ends=batch.ends[i : i + 1],
                    log_time_ns=batch.log_time_ns[i : i + 1])
        for plan in plans:
            try:
                yield decode_batch(plan, one, cdr=cdr, topic=topic)
                break
            except ColumnDecodeError as err:
                reason = err.reason
        else:
            _skipped(report, memoryview(batch.buf)[int(one.starts[0]) : int(one.ends[0])],
                     RecordingError(path, f"topic {topic}: {reason}"))


def open_recording(paths: PathLike | Sequence[PathLike], *, salvage: bool = False,
                   msg_paths: Sequence[Path] = ()) -> Recording:
    """Open one recording, or several as one timeline; detects the format of each.

    ``paths``: a ROS1 ``.bag``, a ROS2 bag directory (or its ``metadata.yaml``, or one ``.db3`` /
    ``.mcap`` storage file), a bare ``.mcap`` of any profile, or a list of these. With
    ``salvage=True`` damaged files are read as far as they are intact; see
    :attr:`Recording.salvage_reports`. ``msg_paths``: folders of .msg/.idl definitions for
    types the files do not embed (:mod:`replay.sources.msg_path`; ``--msg-path`` adds to them).
    """
    items = [Path(paths)] if isinstance(paths, str | os.PathLike) else [Path(p) for p in paths]
    if not items:
        raise RecordingError("<none>", "no recording given")
    return Recording(items, salvage=salvage, msg_paths=msg_paths)
