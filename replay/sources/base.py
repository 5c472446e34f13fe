"""Plain types shared by every reader: topics, messages, salvage reports.

Readers never import each other; they share these types only (the rosbags ``interfaces`` idea).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, NamedTuple, Protocol

from replay.sources._fast import fast_constructor

__all__ = [
    "Attachment",
    "BackendBase",
    "Channel",
    "Message",
    "MetadataRecord",
    "RawItem",
    "RawMessage",
    "ReaderBackend",
    "SalvageReport",
    "TopicInfo",
    "Undecoded",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class TopicInfo:
    """One topic of a recording (merged over every file that holds it)."""

    name: str
    msgtype: str
    """ROS2-style type name (``sensor_msgs/msg/LaserScan``), also for ROS1 recordings."""
    count: int
    encoding: str
    """Message encoding: ``cdr``, ``ros1``, ``json`` or ``protobuf``."""
    first_ns: int | None
    last_ns: int | None

    @property
    def rate_hz(self) -> float | None:
        """Mean rate over the topic's own span, ``None`` for fewer than two messages."""
        if self.count < 2 or self.first_ns is None or self.last_ns is None:
            return None
        span_ns = self.last_ns - self.first_ns
        return (self.count - 1) * 1e9 / span_ns if span_ns > 0 else None


@dataclass(frozen=True, slots=True, kw_only=True)
class Message:
    """One decoded message.

    ``data`` keeps the ROS field names (``data.ranges``, ``data.header.stamp``); hot sensor types
    are typed numpy views (see :mod:`replay.sources.views`), the rest rosbags' generic classes,
    JSON as attribute namespaces, protobuf as protobuf messages.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    stamp_ns: int
    """The header stamp where the message has one, else the log time."""
    data: Any
    publish_time_ns: int = 0
    """When the message was published (MCAP's ``publish_time``; ROS bags: the log time)."""
    sequence: int = 0
    """The publisher's sequence number (MCAP's ``sequence``; 0 where the format has none)."""


def _message_constructor() -> Any:
    return fast_constructor(Message)


make_message = _message_constructor()
"""``make_message(topic, msgtype, log_time_ns, stamp_ns, data, publish_time_ns, sequence)``:
the readers' fast path."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Channel:
    """A stream inside one file: what a backend knows before decoding anything."""

    id: int
    topic: str
    msgtype: str
    encoding: str
    schema_encoding: str
    """``ros2msg``, ``ros2idl``, ``ros1msg``, ``jsonschema``, ``protobuf`` or ``""`` (no schema)."""
    schema: bytes
    count: int
    first_ns: int | None
    last_ns: int | None
    metadata: Mapping[str, str] = field(default_factory=lambda: _NO_METADATA, hash=False)
    """The channel's metadata map, read-only (MCAP; empty for the other formats)."""


_NO_METADATA: Mapping[str, str] = MappingProxyType({})


class RawMessage(NamedTuple):
    """An undecoded message as a backend yields it, in log-time order."""

    channel: Channel
    log_time_ns: int
    data: bytes | memoryview
    publish_time_ns: int
    sequence: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Undecoded:
    """The payload of a message whose encoding no decoder reads (``Recording.messages(...,
    undecodable="raw")``): its bytes as recorded."""

    encoding: str
    data: bytes

    @property
    def text(self) -> str:
        """The bytes as text: UTF-8 where they are, else hex."""
        try:
            text = self.data.decode()
        except UnicodeDecodeError:
            return self.data.hex(" ")
        return text if all(c.isprintable() or c in "\t\n\r" for c in text) else (
            self.data.hex(" "))


@dataclass(frozen=True, slots=True, kw_only=True)
class Attachment:
    """A file attached to a recording (an MCAP attachment record)."""

    name: str
    media_type: str
    log_time_ns: int
    create_time_ns: int
    data: bytes


@dataclass(frozen=True, slots=True, kw_only=True)
class MetadataRecord:
    """A named string map stored in a recording (an MCAP metadata record)."""

    name: str
    metadata: Mapping[str, str] = field(hash=False)


@dataclass(slots=True, kw_only=True)
class SalvageReport:
    """What ``--salvage`` had to skip in one file (filled in while reading)."""

    path: str
    skipped_bytes: int = 0
    skipped_records: int = 0
    reason: str = ""

    @property
    def damaged(self) -> bool:
        return self.skipped_bytes > 0 or self.skipped_records > 0 or bool(self.reason)


RawItem = tuple[Channel, int, bytes | memoryview, int, int]
"""What a backend yields: channel, log time (ns), payload, publish time (ns), sequence. Plain
tuples: this is the hot loop."""


class BackendBase:
    """What the format backends share: the channels by id (``_channel_objs``, built as the
    backend reads its index or scans the file) and the salvage report (``None`` unless salvaging),
    exposed as :class:`ReaderBackend` asks."""

    _channel_objs: dict[int, Channel]
    _salvage: SalvageReport | None

    @property
    def channels(self) -> tuple[Channel, ...]:
        return tuple(self._channel_objs.values())

    @property
    def salvage(self) -> SalvageReport | None:
        return self._salvage

    def attachments(self) -> tuple[Attachment, ...]:
        """The file's attachments (none but in MCAP)."""
        return ()

    def metadata(self) -> tuple[MetadataRecord, ...]:
        """The file's metadata records (none but in MCAP)."""
        return ()


class ReaderBackend(Protocol):
    """What a format backend offers the recording: channels and raw messages."""

    path: str
    format: str

    @property
    def channels(self) -> tuple[Channel, ...]: ...

    @property
    def salvage(self) -> SalvageReport | None: ...

    def raw_messages(
        self,
        channel_ids: frozenset[int] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RawItem]: ...

    def attachments(self) -> tuple[Attachment, ...]: ...

    def metadata(self) -> tuple[MetadataRecord, ...]: ...

    def close(self) -> None: ...
