"""Writers for recordings: ROS1/ROS2 MCAP and ROS1 ``.bag``, written atomically.

Both writers share one small interface (:class:`RecordingWriter`)::

    with McapWriter("run.mcap", profile="ros2") as out:
        out.add_topic("/scan", "sensor_msgs/msg/LaserScan")
        out.write("/scan", log_time_ns, scan)          # a rosbags typestore message
        out.write_raw("/scan", log_time_ns, cdr_bytes)  # already serialised

Messages are rosbags typestore objects (ROS2 Humble for ``profile="ros2"``, ROS1 Noetic for
``"ros1"`` and for :class:`Ros1BagWriter`); :attr:`typestore` gives the store to build them with.
Output goes to ``path + ".partial"`` and is renamed to ``path`` only when the writer closes
without an exception; on an exception the partial file is removed, so a file at ``path`` is
always complete (summary, indexes and all).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal, Protocol, Self

from replay.errors import RecordingError
from replay.sources.typestores import new_ros1_typestore, new_ros2_typestore

__all__ = [
    "LATCHED_QOS_ROS2",
    "McapWriter",
    "RecordingWriter",
    "Ros1BagWriter",
    "open_writer",
]

Profile = Literal["ros2", "ros1"]
McapCompression = Literal["zstd", "lz4", "none"]
BagCompression = Literal["none", "bz2", "lz4"]

LATCHED_QOS_ROS2 = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n"
    "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false\n"
)
"""``offered_qos_profiles`` of a transient-local (latched) ROS2 publisher, as rosbag2 writes it."""


class RecordingWriter(Protocol):
    """What every recording writer offers."""

    path: Path

    @property
    def typestore(self) -> Any: ...

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> None: ...

    def write(self, topic: str, log_time_ns: int, msg: object) -> None: ...

    def write_raw(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None: ...

    def close(self) -> None: ...

    def abort(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


def _typestore(profile: Profile) -> Any:
    """A fresh typestore with the project's extra types (vision_msgs; ROS1 also
    ``tf2_msgs/msg/TFMessage``, whose generated md5 equals ROS1's ``94810edda583…``)."""
    return new_ros2_typestore() if profile == "ros2" else new_ros1_typestore()


def _prepare(path: str | os.PathLike[str], *, overwrite: bool) -> tuple[Path, Path]:
    final = Path(path)
    partial = final.with_name(final.name + ".partial")
    if final.exists() and not overwrite:
        raise RecordingError(final, "already exists (choose another --out, or --overwrite "
                                    "where the command has it)")
    if final.parent.exists() and not final.parent.is_dir():
        raise RecordingError(final, f"{str(final.parent)!r} is a file, not a folder")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(final, f"cannot create the folder {str(final.parent)!r} "
                                    f"({err.strerror})") from None
    with contextlib.suppress(FileNotFoundError):
        partial.unlink()
    return final, partial


class _Writer:
    """What both writers share: the partial file renamed on success, the typestore, the topics,
    serialisation errors and closed-writer checks. A writer implements the five ``_`` hooks."""

    def __init__(self, path: str | os.PathLike[str], *, profile: Profile, overwrite: bool) -> None:
        self.path, self._partial = _prepare(path, overwrite=overwrite)
        self._store = _typestore(profile)
        self._topics: dict[str, tuple[Any, str]] = {}
        self._open = False

    # -- hooks -----------------------------------------------------------------------------

    def _register(self, topic: str, msgtype: str, *, latched: bool) -> Any:
        """Register a topic with the container; its handle (channel id, connection)."""
        raise NotImplementedError

    def _serialize(self, msg: object, msgtype: str) -> bytes | memoryview:
        raise NotImplementedError

    def _append(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        """Write the summary/index and close the partial file."""
        raise NotImplementedError

    def _discard(self) -> None:
        """Close the partial file without finishing it."""
        raise NotImplementedError

    # -- the interface ---------------------------------------------------------------------

    @property
    def typestore(self) -> Any:
        """The rosbags typestore the messages are built with and serialised by."""
        return self._store

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> None:
        """Register a topic; ``msgtype`` is the ROS2-style name (``sensor_msgs/msg/Range``)."""
        self._check_open()
        if topic in self._topics:
            raise RecordingError(self.path, f"topic {topic!r} was added twice")
        if msgtype not in self._store.types:
            raise RecordingError(self.path, f"message type {msgtype!r} is not in the typestore")
        self._topics[topic] = (self._register(topic, msgtype, latched=latched), msgtype)

    def write(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Serialise ``msg`` (a typestore message of the topic's type) and write it."""
        _handle, msgtype = self._topic(topic)
        try:
            data = self._serialize(msg, msgtype)
        except (AttributeError, TypeError, ValueError, KeyError) as err:
            reason = f"cannot serialise a {msgtype} on {topic}: {err}"
            raise RecordingError(self.path, reason) from err
        self.write_raw(topic, log_time_ns, data)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Write an already-serialised message (CDR for ROS2, the ROS1 wire format for ROS1)."""
        handle, _msgtype = self._topic(topic)
        if log_time_ns < 0:
            raise RecordingError(self.path, f"negative log time {log_time_ns} on {topic}")
        self._append(handle, int(log_time_ns), data)

    def close(self) -> None:
        """Write the summary and indexes, then rename the partial file to its final name."""
        if not self._open:
            return
        self._open = False
        self._finish()
        os.replace(self._partial, self.path)

    def abort(self) -> None:
        """Discard everything written so far (the partial file is removed)."""
        if self._open:
            self._open = False
            self._discard()
        with contextlib.suppress(FileNotFoundError):
            self._partial.unlink()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _check_open(self) -> None:
        if not self._open:
            raise RecordingError(self.path, "the writer is closed")

    def _topic(self, topic: str) -> tuple[Any, str]:
        self._check_open()
        found = self._topics.get(topic)
        if found is None:
            raise RecordingError(self.path, f"topic {topic!r} was not added before writing")
        return found


class McapWriter(_Writer):
    """A chunked, indexed MCAP file of ROS2 (CDR) or ROS1 messages."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        profile: Profile = "ros2",
        compression: McapCompression = "zstd",
        chunk_size: int = 1024 * 1024,
        overwrite: bool = False,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if profile not in ("ros2", "ros1"):
            raise RecordingError(path, f"unknown MCAP profile {profile!r} (ros2 or ros1)")
        kinds = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in kinds:
            raise RecordingError(path, f"unknown compression {compression!r} (zstd, lz4, none)")
        super().__init__(path, profile=profile, overwrite=overwrite)
        self.profile: Profile = profile
        self._file: IO[bytes] = self._partial.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._writer.start(profile=profile, library="fusion-replay")
        self._open = True
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}

    def _register(self, topic: str, msgtype: str, *, latched: bool) -> int:
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            version = 2 if self.profile == "ros2" else 1
            msgdef, _md5 = self._store.generate_msgdef(msgtype, ros_version=version)
            name = msgtype if self.profile == "ros2" else msgtype.replace("/msg/", "/")
            schema_id = self._writer.register_schema(
                name=name,
                encoding="ros2msg" if self.profile == "ros2" else "ros1msg",
                data=msgdef.encode(),
            )
            self._schemas[msgtype] = schema_id
        metadata: dict[str, str] = {}
        if latched:
            if self.profile == "ros2":
                metadata["offered_qos_profiles"] = LATCHED_QOS_ROS2
            else:
                metadata["latching"] = "1"
        channel_id = self._writer.register_channel(
            topic=topic,
            message_encoding="cdr" if self.profile == "ros2" else "ros1",
            schema_id=schema_id,
            metadata=metadata,
        )
        self._sequence[channel_id] = 0
        return channel_id

    def _serialize(self, msg: object, msgtype: str) -> bytes | memoryview:
        if self.profile == "ros2":
            data: bytes | memoryview = self._store.serialize_cdr(msg, msgtype)
        else:
            data = self._store.serialize_ros1(msg, msgtype)
        return data

    def _append(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        sequence = self._sequence[handle]
        self._sequence[handle] = sequence + 1
        self._writer.add_message(
            channel_id=handle,
            log_time=log_time_ns,
            data=bytes(data),
            publish_time=log_time_ns,
            sequence=sequence,
        )

    def _finish(self) -> None:
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._file.close()

    def _discard(self) -> None:
        self._file.close()


class Ros1BagWriter(_Writer):
    """A ROS1 ``.bag`` (format 2.0) of ROS1 Noetic messages, uncompressed or bz2/lz4 chunks."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: BagCompression = "none",
        overwrite: bool = False,
    ) -> None:
        from rosbags.rosbag1 import Writer, WriterError

        if compression not in ("none", "bz2", "lz4"):
            raise RecordingError(path, f"unknown compression {compression!r} (none, bz2, lz4)")
        super().__init__(path, profile="ros1", overwrite=overwrite)
        self._writer: Any = Writer(self._partial)
        if compression == "bz2":
            self._writer.set_compression(Writer.CompressionFormat.BZ2)
        elif compression == "lz4":
            self._writer.set_compression(Writer.CompressionFormat.LZ4)
        try:
            self._writer.open()
        except WriterError as err:
            raise RecordingError(self.path, str(err)) from err
        self._open = True

    def _register(self, topic: str, msgtype: str, *, latched: bool) -> Any:
        from rosbags.rosbag1 import WriterError

        try:
            return self._writer.add_connection(
                topic,
                msgtype,
                typestore=self._store,
                callerid="/fusion_replay",
                latching=1 if latched else None,
            )
        except WriterError as err:
            raise RecordingError(self.path, str(err)) from err

    def _serialize(self, msg: object, msgtype: str) -> bytes | memoryview:
        data: bytes | memoryview = self._store.serialize_ros1(msg, msgtype)
        return data

    def _append(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        from rosbags.rosbag1 import WriterError

        try:
            self._writer.write(handle, log_time_ns, data)
        except WriterError as err:
            raise RecordingError(self.path, str(err)) from err

    def _finish(self) -> None:
        self._writer.close()

    def _discard(self) -> None:
        bio = getattr(self._writer, "bio", None)
        if bio is not None:
            bio.close()


def open_writer(
    path: str | os.PathLike[str],
    *,
    fmt: Literal["mcap", "bag"] = "mcap",
    profile: Profile = "ros2",
    overwrite: bool = False,
) -> McapWriter | Ros1BagWriter:
    """An MCAP writer (``fmt="mcap"``, either profile) or a ROS1 bag writer (``fmt="bag"``)."""
    if fmt == "mcap":
        return McapWriter(path, profile=profile, overwrite=overwrite)
    if fmt == "bag":
        if profile != "ros1":
            raise RecordingError(path, "a .bag holds ROS1 messages only (profile='ros1')")
        return Ros1BagWriter(path, overwrite=overwrite, compression="lz4")
    raise RecordingError(path, f"unknown format {fmt!r} (mcap or bag)")
