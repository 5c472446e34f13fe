"""Copy a recording into another container, keeping its schemas: ``convert``, ``filter``,
``reindex``.

Every input the readers open (ROS1 bags, ROS2 bags with sqlite3 or MCAP storage, bare MCAP of
any encoding) can be written as

* ``mcap``: the raw messages and the recording's own schemas as they are (ROS1 messages in a
  ``ros1`` profile file, CDR in a ``ros2`` one; JSON and protobuf too); ``mcap_profile`` turns
  ROS1 into CDR or back instead;
* ``ros1``: a ROS1 ``.bag`` (ROS2 messages re-serialised, the header gaining ROS1's ``seq``);
* ``ros2``: a ROS2 bag directory with sqlite3 or MCAP storage (ROS1 messages re-serialised as
  CDR, the header losing ``seq``, ``tf/tfMessage`` renamed ``tf2_msgs/msg/TFMessage``).

Type conversions use the recording's own message definitions and rosbags' message converter
(the one ``rosbags-convert`` uses), so custom types convert too. JSON and protobuf messages have
no ROS form: writing them into a bag is an error naming the topic. The output is written under
a temporary name and renamed when complete; an existing output is never overwritten, an input
never touched. An MCAP output keeps each message's publish time and sequence, each channel's
metadata map (QoS profiles, latching), and the recording's attachments and metadata records;
a bag has no place for attachments or metadata records, so writing them into one warns that
they are left out.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from replay.convert.errors import ConversionError
from replay.errors import RecordingWarning
from replay.sources import Attachment, Channel, MetadataRecord, Recording

__all__ = ["FORMATS", "CopyReport", "copy_recording", "format_for"]

Format = Literal["mcap", "ros1", "ros2"]
FORMATS: tuple[str, ...] = ("mcap", "ros1", "ros2")
Convert = Callable[[bytes | memoryview], bytes | memoryview]
_RENAMES = {"tf/msg/tfMessage": "tf2_msgs/msg/TFMessage"}


@dataclass(slots=True, kw_only=True)
class CopyReport:
    """What was written."""

    out: Path
    format: str
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    attachments: int = 0
    metadata: int = 0
    converted: set[str] = field(default_factory=set)
    """Topics whose messages were re-serialised (ROS1 ↔ CDR)."""


def format_for(path: Path, default: str) -> str:
    """The output format a path asks for: ``.bag`` → ``ros1``, ``.mcap`` → ``mcap``, a name
    without a suffix (a bag directory) → ``ros2``; else ``default``."""
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "mcap"
    if not path.suffix:
        return "ros2"
    return default


# -- type stores ------------------------------------------------------------------------------


def _source_store(channel: Channel, probe: bytes | None) -> tuple[Any, bool]:
    """A typestore that holds the channel's type as the recording defines it, and ``True``;
    the standard definition and ``False`` where the recording stores none or the stored one
    does not decode ``probe`` (the channel's first message; placeholder definitions exist in
    the wild), as the readers do."""
    from rosbags.serde import SerdeError

    store = _schema_store(channel)
    if store is None:
        return _base_store(channel), False
    if probe is None:
        return store, True
    decode = store.deserialize_ros1 if channel.encoding == "ros1" else store.deserialize_cdr
    try:
        decode(probe, channel.msgtype)
    except (SerdeError, ValueError, IndexError, KeyError, UnicodeDecodeError, AssertionError):
        return _base_store(channel), False
    return store, True


def _base_store(channel: Channel) -> Any:
    from replay.sources.typestores import ros1_typestore, ros2_typestore

    store = ros1_typestore() if channel.encoding == "ros1" else ros2_typestore()
    if channel.msgtype not in store.fielddefs:
        raise ConversionError(f"topic {channel.topic}: no usable definition of "
                              f"{channel.msgtype} in the recording and not a standard type")
    return store


def _schema_store(channel: Channel) -> Any:
    """A typestore with the channel's own definitions, ``None`` when it stores none."""
    from rosbags.typesys import Stores, TypesysError, get_typestore

    from replay.sources.decode import _types_from_schema
    from replay.sources.typestores import ros1_typestore, ros2_typestore

    ros1 = channel.encoding == "ros1"
    base = ros1_typestore() if ros1 else ros2_typestore()
    if channel.schema:
        try:
            types = _types_from_schema(channel)
        except (TypesysError, UnicodeDecodeError, ValueError) as err:
            raise ConversionError(f"topic {channel.topic}: invalid schema for {channel.msgtype} "
                                  f"({err})") from None  # fmt: skip
        if channel.msgtype in types:
            # The recording's definitions win; standard types it leaves out (a schema that
            # names rcl_interfaces/Parameter without defining it) come from the distribution.
            store = get_typestore(Stores.EMPTY)
            store.register({**base.fielddefs, **types})
            return store
    return None


def _target_store(src: Any, msgtype: str, target: str, *, to_ros2: bool) -> Any:
    """``src``'s types with the target ROS version's header, plus ``target`` (a rename)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    header = get_typestore(Stores.ROS2_HUMBLE if to_ros2 else Stores.ROS1_NOETIC).fielddefs[
        "std_msgs/msg/Header"]
    store = get_typestore(Stores.EMPTY)
    store.register({**src.fielddefs, "std_msgs/msg/Header": header})
    if target not in store.fielddefs:
        text = src.generate_msgdef(msgtype, ros_version=2 if to_ros2 else 1)[0]
        types = dict(get_types_from_msg(text, target))
        types.pop("std_msgs/msg/Header", None)
        store.register(types)
    return store


def _converter(channel: Channel, probe: bytes | None, *,
               to_ros2: bool) -> tuple[str, Any, Convert]:  # fmt: skip
    """(target type, target store, bytes converter) for one ROS channel."""
    from rosbags.convert.converter import generate_message_converter

    if channel.encoding not in ("ros1", "cdr"):
        raise ConversionError(
            f"topic {channel.topic} holds {channel.encoding} messages ({channel.msgtype}), "
            "which have no ROS form: write it to MCAP, or leave it out with --topic")
    src, _own = _source_store(channel, probe)
    from_ros2 = channel.encoding == "cdr"
    target = _RENAMES.get(channel.msgtype, channel.msgtype) if to_ros2 else channel.msgtype
    if from_ros2 == to_ros2 and target == channel.msgtype:
        return target, src, bytes
    dst = _target_store(src, channel.msgtype, target, to_ros2=to_ros2)
    convert = generate_message_converter(src, dst, channel.msgtype, target, {},
                                         src_is2=from_ros2, dst_is2=to_ros2)  # fmt: skip
    return target, dst, convert


# -- writers --------------------------------------------------------------------------------------


class _Out:
    """One output container: ``register`` a channel once, ``write`` raw payloads."""

    converted: set[str]

    def register(self, channel: Channel, probe: bytes | None) -> tuple[Any, Convert]:
        raise NotImplementedError

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview, *,
              publish_time_ns: int, sequence: int) -> None:
        raise NotImplementedError

    def extras(self, attachments: Iterable[Attachment],
               metadata: Iterable[MetadataRecord]) -> bool:
        """Write the attachments and metadata records; ``False`` where the format has none."""
        return False

    def close(self) -> None:
        raise NotImplementedError


class _McapOut(_Out):
    def __init__(self, path: Path, profile: str, *, compression: str, to: str | None) -> None:
        from mcap.writer import CompressionType, Writer

        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}
        if compression not in kinds:
            raise ConversionError(f"unknown compression {compression!r} (zstd, lz4, none)")
        self._file = path.open("wb")
        self._writer = Writer(self._file, compression=kinds[compression])
        self._writer.start(profile=profile, library="fusion-replay")
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._to = to
        self.converted = set()

    def register(self, channel: Channel, probe: bytes | None) -> tuple[Any, Convert]:
        convert: Convert = bytes
        encoding, schema_encoding = channel.encoding, channel.schema_encoding
        schema = channel.schema
        msgtype = channel.msgtype
        wants = {"ros1": "ros1", "ros2": "cdr"}.get(self._to or "", encoding)
        if encoding in ("ros1", "cdr") and (wants != encoding
                                            or not _source_store(channel, probe)[1]):
            to_ros2 = wants == "cdr"
            msgtype, store, convert = _converter(channel, probe, to_ros2=to_ros2)
            schema = store.generate_msgdef(msgtype, ros_version=2 if to_ros2 else 1)[0].encode()
            encoding, schema_encoding = wants, "ros2msg" if to_ros2 else "ros1msg"
            if wants != channel.encoding:
                self.converted.add(channel.topic)
        name = msgtype.replace("/msg/", "/") if encoding == "ros1" else msgtype
        key = (name, schema_encoding, bytes(schema))
        sid = self._schemas.get(key)
        if sid is None and not any(key):
            sid = 0  # a schemaless channel stays schemaless
        elif sid is None:
            sid = self._writer.register_schema(name=name, encoding=schema_encoding,
                                               data=bytes(schema))  # fmt: skip
            self._schemas[key] = sid
        cid = self._writer.register_channel(topic=channel.topic, message_encoding=encoding,
                                            schema_id=sid,
                                            metadata=dict(channel.metadata))  # fmt: skip
        return cid, convert

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview, *,
              publish_time_ns: int, sequence: int) -> None:
        self._writer.add_message(channel_id=handle, log_time=log_time_ns, data=bytes(data),
                                 publish_time=publish_time_ns, sequence=sequence)

    def extras(self, attachments: Iterable[Attachment],
               metadata: Iterable[MetadataRecord]) -> bool:
        for a in attachments:
            self._writer.add_attachment(create_time=a.create_time_ns, log_time=a.log_time_ns,
                                        name=a.name, media_type=a.media_type, data=a.data)
        for m in metadata:
            self._writer.add_metadata(name=m.name, data=dict(m.metadata))
        return True

    def close(self) -> None:
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._file.close()


class _RosbagOut(_Out):
    """A ROS1 bag (rosbags' writer) or a ROS2 bag directory (sqlite3 or MCAP storage)."""

    def __init__(self, path: Path, *, ros2: bool, storage: str, compression: str | None) -> None:
        self._ros2 = ros2
        self.converted = set()
        if ros2:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self._writer: Any = Writer(path, version=8, storage_plugin=plugin)
        else:
            from rosbags.rosbag1 import Writer as Writer1

            self._writer = Writer1(path)
            if compression in ("bz2", "lz4"):
                self._writer.set_compression(Writer1.CompressionFormat[compression.upper()])
        self._writer.open()
        self._conns: dict[tuple[str, str], Any] = {}

    def register(self, channel: Channel, probe: bytes | None) -> tuple[Any, Convert]:
        msgtype, store, convert = _converter(channel, probe, to_ros2=self._ros2)
        if convert is not bytes:
            self.converted.add(channel.topic)
        key = (channel.topic, msgtype)
        conn = self._conns.get(key)
        if conn is None:
            if self._ros2:
                conn = self._writer.add_connection(channel.topic, msgtype, typestore=store,
                                                   serialization_format="cdr")  # fmt: skip
            else:
                msgdef, md5 = store.generate_msgdef(msgtype, ros_version=1)
                if channel.encoding == "ros1" and channel.schema:
                    msgdef = channel.schema.decode()  # the recording's own text
                conn = self._writer.add_connection(channel.topic, msgtype, msgdef=msgdef,
                                                   md5sum=md5, callerid="/fusion_replay")
            self._conns[key] = conn
        return conn, convert

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview, *,
              publish_time_ns: int, sequence: int) -> None:
        self._writer.write(handle, log_time_ns, bytes(data))

    def close(self) -> None:
        self._writer.close()


def _probe(rec: Recording, channel: Channel) -> bytes | None:
    """The first payload of a ROS channel (to check its stored definition against)."""
    if channel.encoding not in ("ros1", "cdr") or not channel.count:
        return None
    for raw in rec.raw_messages(topics=[channel.topic]):
        if raw.channel == channel:
            return bytes(raw.data)
    return None


def _discard(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists():
        path.unlink()


def copy_recording(
    rec: Recording,
    out: Path,
    *,
    fmt: str,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    storage: str = "sqlite3",
    compression: str | None = None,
    mcap_profile: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> CopyReport:
    """Write the messages of ``rec`` (``topics``, ``start_ns`` ≤ log time < ``end_ns``) to
    ``out`` as ``fmt`` (``mcap``, ``ros1`` or ``ros2``); see the module docstring."""
    from rosbags.rosbag1 import WriterError as Writer1Error
    from rosbags.rosbag2 import WriterError as Writer2Error
    from rosbags.serde import SerdeError

    if fmt not in FORMATS:
        raise ConversionError(f"unknown output format {fmt!r} (mcap, ros1, ros2)")
    if out.exists():
        raise ConversionError(f"{out}: already exists (choose another --out)")
    if out.parent.exists() and not out.parent.is_dir():
        raise ConversionError(f"{out}: {out.parent} is a file, not a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConversionError(f"{out}: cannot create the folder {out.parent} "
                              f"({err.strerror})") from None
    wanted = None if topics is None else set(topics)
    for t in sorted(wanted or ()):
        rec.topic(t)
    channels = [c for c in rec.channels if wanted is None or c.topic in wanted]
    encodings = {c.encoding for c in channels}
    partial = out.with_name(out.name + ".partial")
    _discard(partial)
    # A ROS2 bag names its storage file after its folder: it is written as
    # <out>.partial/<out name>/ so the finished bag holds <out name>.db3 (or .mcap), never a
    # ".partial" name, and the staging folder is removed once the bag is moved into place.
    staged = partial / out.name if fmt == "ros2" else partial
    if fmt == "ros2":
        partial.mkdir()
    writer: _Out
    if fmt == "mcap":
        target = {"ros1": "ros1", "ros2": "cdr"}.get(mcap_profile or "")
        kinds = {target} if target and encodings <= {"ros1", "cdr"} else encodings
        profile = {frozenset({"ros1"}): "ros1", frozenset({"cdr"}): "ros2"}.get(
            frozenset(kinds), "")
        writer = _McapOut(partial, profile, compression=compression or "zstd", to=mcap_profile)
    else:
        try:
            writer = _RosbagOut(staged, ros2=fmt == "ros2", storage=storage,
                                compression=compression)  # fmt: skip
        except BaseException:
            _discard(partial)  # no staging folder left behind
            raise
    report = CopyReport(out=out, format=fmt)
    handles: dict[tuple[str, str, str, bytes], tuple[Any, Convert]] = {}
    try:
        for channel in channels:  # register every channel, the empty ones too
            key = (channel.topic, channel.msgtype, channel.encoding, channel.schema)
            if key not in handles:
                handles[key] = writer.register(channel, _probe(rec, channel))
        for raw in rec.raw_messages(topics=None if wanted is None else sorted(wanted),
                                    start=start_ns, end=end_ns):  # fmt: skip
            ch = raw.channel
            handle, convert = handles[(ch.topic, ch.msgtype, ch.encoding, ch.schema)]
            try:
                payload = convert(raw.data)
            except (SerdeError, ValueError, IndexError, KeyError, TypeError) as err:
                raise ConversionError(f"topic {ch.topic} at log time {raw.log_time_ns}: cannot "
                                      f"convert {ch.msgtype} ({err})") from None  # fmt: skip
            writer.write(handle, raw.log_time_ns, payload, publish_time_ns=raw.publish_time_ns,
                         sequence=raw.sequence)
            report.messages += 1
            report.topics[ch.topic] = report.topics.get(ch.topic, 0) + 1
            if progress is not None:
                progress(1)
        attachments, metadata = rec.attachments, rec.metadata
        if writer.extras(attachments, metadata):
            report.attachments, report.metadata = len(attachments), len(metadata)
        elif attachments or metadata:
            warnings.warn(RecordingWarning(
                f"{out}: a {fmt} recording cannot hold attachments or metadata records: "
                f"{len(attachments)} attachment(s) and {len(metadata)} metadata record(s) left "
                "out"),
                stacklevel=2)
        writer.close()
    except (Writer1Error, Writer2Error, OSError) as err:
        _discard(partial)
        raise ConversionError(f"{out}: cannot write ({err})") from None
    except BaseException:
        with contextlib.suppress(Exception):  # the original error is the one to report
            writer.close()
        _discard(partial)
        raise
    report.converted = set(writer.converted)
    os.replace(staged, out)
    if staged != partial:
        _discard(partial)
    return report
