"""Decoders per channel: typed views for hot types, rosbags for the rest, JSON and protobuf.

CDR and ROS1 messages decode with a rosbags typestore built from the schemas stored in the file
(``ros2msg``, ``ros2idl``, ``ros1msg``), not with ``mcap_ros2``'s decoder (measured ~20x slower).
Files that store no schema fall back to rosbags' built-in types for the bag's ROS distribution.
A stored definition that does not fit the data (a test fixture with placeholder definitions, say)
is replaced by the built-in one when that decodes the message.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from replay.errors import RecordingError, UnknownEncodingError, brief
from replay.sources.base import Channel
from replay.sources.columns import ColumnDecodeError, Plan, plan_for
from replay.sources.msg_path import store_with
from replay.sources.ros1_backend import normalize_ros1_type
from replay.sources.typestores import VISION_MSGS_ROS2, ros1_typestore, ros2_typestore
from replay.sources.views import HOT_TYPES, LAZY_TYPES, Buffer, parser_for

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["ChannelDecoder", "DecoderFactory"]

_IDL_SEP = "=" * 80 + "\n"


@dataclass(frozen=True, slots=True)
class ChannelDecoder:
    """How one channel's payloads become data and a stamp."""

    topic: str
    msgtype: str
    decode: Callable[[Buffer], Any]
    stamp: Callable[[Any], int | None] | None
    """Header stamp in ns from decoded data (``None`` for none); ``None`` when the type has
    no header."""
    view: bool
    """True when the zero-copy view parser is used."""


def _field_type(fielddefs: Mapping[str, Any], msgtype: str, name: str) -> str | None:
    """The message type of ``msgtype``'s field ``name`` (a nested message), else ``None``."""
    for field_name, (_node, spec) in fielddefs.get(msgtype, ((), ()))[1]:
        if field_name == name:
            return spec if isinstance(spec, str) else None
    return None


def _stamped_header(fielddefs: Mapping[str, Any], msgtype: str) -> bool:
    """The type's first field is a ``header`` whose ``stamp`` has ``sec`` and ``nanosec`` (a
    damaged or unusual schema may name a header without them: its messages get no stamp)."""
    fields = fielddefs.get(msgtype, ((), ()))[1]
    if not fields or fields[0][0] != "header":
        return False
    header = _field_type(fielddefs, msgtype, "header")
    stamp = _field_type(fielddefs, header, "stamp") if header else None
    names = {f for f, _ in fielddefs.get(stamp, ((), ()))[1]} if stamp else set()
    return {"sec", "nanosec"} <= names


def _header_stamp(data: Any) -> int | None:
    stamp = data.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _view_stamp(data: Any) -> int | None:
    stamp = data.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec  # type: ignore[no-any-return]


def _lazy_stamp(data: Any) -> int | None:
    return data.stamp_ns  # type: ignore[no-any-return]


def _json_stamp(data: Any) -> int | None:
    """``header.stamp`` of a JSON message written the ROS way, else ``None``."""
    stamp = getattr(getattr(data, "header", None), "stamp", None)
    if stamp is None:
        return None
    sec = getattr(stamp, "sec", getattr(stamp, "secs", None))
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsec", 0))
    if not isinstance(sec, int | float) or not isinstance(nsec, int | float):
        return None
    return int(sec) * 1_000_000_000 + int(nsec)


def _namespace(value: Any) -> Any:
    if isinstance(value, dict):
        return SimpleNamespace(**{str(k): _namespace(v) for k, v in value.items()})
    if isinstance(value, list):
        return [_namespace(v) for v in value]
    return value


def _distro_store(distro: str | None, ros1: bool) -> Typestore:
    from rosbags.typesys import Stores, get_typestore

    if ros1:
        return ros1_typestore()
    name = f"ROS2_{(distro or '').upper()}"
    if distro and hasattr(Stores, name) and name != "ROS2_HUMBLE":
        from rosbags.typesys import get_types_from_msg

        store = get_typestore(getattr(Stores, name))
        types = {}
        for typ, text in VISION_MSGS_ROS2.items():
            if typ not in store.fielddefs:
                types.update(get_types_from_msg(text, typ))
        store.register(types)
        return store
    return ros2_typestore()


def _types_from_schema(channel: Channel) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    text = channel.schema.decode()
    if channel.schema_encoding in {"ros2msg", "ros1msg"}:
        return dict(get_types_from_msg(text, channel.msgtype))
    if channel.schema_encoding == "ros2idl":
        types: dict[str, Any] = {}
        if text.startswith(_IDL_SEP + "IDL: "):
            for part in text.split(_IDL_SEP)[1:]:
                _hdr, idl = part.split("\n", 1)
                types.update(get_types_from_idl(idl))
        else:
            types.update(get_types_from_idl(text))
        return types
    return {}


class DecoderFactory:
    """Builds (and caches) the decoder of every channel of one file."""

    def __init__(self, path: str, *, distro: str | None = None,
                 msg_paths: tuple[Path, ...] = ()) -> None:
        self.path = path
        self.distro = distro
        self.msg_paths = msg_paths
        """Folders of the user's .msg/.idl definitions (:mod:`replay.sources.msg_path`)."""
        self._store: Typestore | None = None
        self._cache: dict[int, ChannelDecoder] = {}
        self._plans: dict[int, tuple[tuple[Plan, ...], bool]] = {}
        self._stores: dict[int, tuple[Typestore, Typestore, str]] = {}

    def store_of(self, channel: Channel) -> Typestore | None:
        """The type store the channel's messages decode with (``None``: not a ROS encoding)."""
        self.for_channel(channel)
        cached = self._stores.get(channel.id)
        return cached[0] if cached is not None else None

    def for_channel(self, channel: Channel) -> ChannelDecoder:
        """The channel's decoder; a schema that cannot be used raises :class:`RecordingError`
        naming the file and topic, whatever the schema parser (rosbags, protobuf) raised."""
        cached = self._cache.get(channel.id)
        if cached is None:
            try:
                cached = self._build(channel)
            except RecordingError:
                raise
            except Exception as err:  # third-party schema parsers fail in many ways on damage
                raise RecordingError(
                    self.path, f"topic {channel.topic}: unusable schema for "
                               f"{channel.msgtype or '(no type name)'} ({brief(err)})",
                ) from err
            self._cache[channel.id] = cached
        return cached

    def safe(self, decoder: ChannelDecoder) -> ChannelDecoder:
        """The same decoder, raising :class:`RecordingError` for a payload it cannot decode
        (for callers that decode raw payloads themselves; ``Recording.messages`` does this in
        its loop)."""
        inner, path, topic = decoder.decode, self.path, decoder.topic

        def decode(buf: Buffer) -> Any:
            try:
                return inner(buf)
            except RecordingError:
                raise
            except Exception as err:  # any decoder failing on damaged bytes
                raise RecordingError(
                    path, f"topic {topic}: cannot decode a {decoder.msgtype} message "
                          f"({brief(err)})"
                ) from err

        return ChannelDecoder(decoder.topic, decoder.msgtype, decode, decoder.stamp, decoder.view)

    # -- building ----------------------------------------------------------------------------

    def _file_store(self) -> Typestore:
        if self._store is None:
            from rosbags.typesys import Stores, get_typestore

            self._store = get_typestore(Stores.EMPTY)
        return self._store

    def _build(self, channel: Channel) -> ChannelDecoder:
        encoding = channel.encoding
        if encoding in {"cdr", "ros1"}:
            return self._build_ros(channel, ros1=encoding == "ros1")
        if encoding == "json":
            def decode_json(buf: Buffer) -> Any:
                try:
                    return _namespace(json.loads(bytes(buf)))
                except (ValueError, UnicodeDecodeError) as err:
                    raise RecordingError(
                        self.path, f"topic {channel.topic}: invalid JSON message ({brief(err)})"
                    ) from None

            return ChannelDecoder(channel.topic, channel.msgtype, decode_json, _json_stamp, False)
        if encoding == "protobuf":
            return self._build_protobuf(channel)
        raise UnknownEncodingError(
            self.path, f"topic {channel.topic}: cannot decode message encoding {encoding!r} "
                       "(cdr, ros1, json and protobuf decode; echo --raw prints the bytes)",
        )

    def _build_protobuf(self, channel: Channel) -> ChannelDecoder:
        if channel.schema_encoding != "protobuf" or not channel.schema:
            raise RecordingError(
                self.path, f"topic {channel.topic}: missing protobuf schema for {channel.msgtype}"
            )
        from mcap.records import Schema
        from mcap_protobuf.decoder import DecoderFactory as PbFactory

        schema = Schema(id=1, name=channel.msgtype, encoding="protobuf", data=channel.schema)
        try:
            decode = PbFactory().decoder_for("protobuf", schema)
        except (ValueError, TypeError, KeyError) as err:
            raise RecordingError(
                self.path, f"topic {channel.topic}: invalid protobuf schema ({brief(err)})"
            ) from None
        if decode is None:
            raise RecordingError(self.path, f"topic {channel.topic}: cannot decode protobuf")
        pb_decode = decode

        def decode_pb(buf: Buffer) -> Any:
            return pb_decode(bytes(buf))

        return ChannelDecoder(channel.topic, channel.msgtype, decode_pb, None, False)

    def column_plans(self, channel: Channel) -> tuple[tuple[Plan, ...], bool]:
        """The columnar plans of a channel's type, from the same definitions its per-message
        decoder reads (the file's, then the distribution's where they differ), and whether it
        is CDR; :class:`RecordingError` for an encoding or a type columns cannot read."""
        if channel.encoding not in {"cdr", "ros1"}:
            raise RecordingError(
                self.path, f"topic {channel.topic}: columns read CDR and ROS1 messages only "
                           f"(this topic's encoding is {channel.encoding or 'unknown'})")
        cached = self._plans.get(channel.id)
        if cached is not None:
            return cached
        ros1 = channel.encoding == "ros1"
        store, fallback, msgtype = self._ros_store(channel, ros1=ros1)
        plans: list[Plan] = []
        try:
            plans.append(plan_for(msgtype, store.fielddefs))
            if store is not fallback and msgtype in fallback.fielddefs:
                backup = plan_for(msgtype, fallback.fielddefs)
                if backup != plans[0]:
                    plans.append(backup)
        except ColumnDecodeError as err:
            if not plans:
                raise RecordingError(self.path, f"topic {channel.topic}: {err.reason}") from None
        cached = tuple(plans), not ros1
        self._plans[channel.id] = cached
        return cached

    def _ros_store(self, channel: Channel, *, ros1: bool) -> tuple[Typestore, Typestore, str]:
        """The store with the channel's type (from its schema, else the distribution's), the
        distribution's store, and the type name (built once per channel)."""
        cached = self._stores.get(channel.id)
        if cached is None:
            cached = self._stores[channel.id] = self._find_store(channel, ros1=ros1)
        return cached

    def _find_store(self, channel: Channel, *, ros1: bool) -> tuple[Typestore, Typestore, str]:
        from rosbags.typesys import TypesysError

        msgtype = normalize_ros1_type(channel.msgtype) if ros1 else channel.msgtype
        fallback = (store_with(ros1, self.distro, self.msg_paths) if self.msg_paths
                    else _distro_store(self.distro, ros1))
        store: Typestore | None = None
        if channel.schema:
            try:
                types = _types_from_schema(channel)
            except (TypesysError, UnicodeDecodeError, ValueError) as err:
                raise RecordingError(
                    self.path, f"topic {channel.topic}: invalid schema for {msgtype} ({brief(err)})"
                ) from None
            if msgtype in types:
                store = self._register(types)
        if store is None:
            if msgtype not in fallback.fielddefs:
                raise RecordingError(
                    self.path,
                    f"topic {channel.topic}: missing schema for {msgtype} (the recording "
                    "stores none and it is not a standard ROS type; give its .msg/.idl "
                    "folder with --msg-path DIR)",
                )
            store = fallback
        return store, fallback, msgtype

    def _build_ros(self, channel: Channel, *, ros1: bool) -> ChannelDecoder:
        from rosbags.serde import SerdeError

        store, fallback, msgtype = self._ros_store(channel, ros1=ros1)
        fielddefs = store.fielddefs
        has_header = _stamped_header(fielddefs, msgtype)
        stamp = _header_stamp if has_header else None
        if msgtype in HOT_TYPES:
            parse = parser_for(msgtype, fielddefs, ros1=ros1)
            if parse is not None:
                view_stamp = (_lazy_stamp if msgtype in LAZY_TYPES else _view_stamp) if (
                    has_header) else None
                return ChannelDecoder(channel.topic, msgtype, parse, view_stamp, True)

        primary = store.deserialize_ros1 if ros1 else store.deserialize_cdr
        backup = fallback.deserialize_ros1 if ros1 else fallback.deserialize_cdr
        can_fall_back = store is not fallback and msgtype in fallback.fielddefs
        state = {"use_backup": False}
        path, topic = self.path, channel.topic

        def decode_ros(buf: Buffer) -> Any:
            raw = bytes(buf) if isinstance(buf, memoryview) else buf
            if not state["use_backup"]:
                try:
                    return primary(raw, msgtype)
                except (SerdeError, ValueError, IndexError, UnicodeDecodeError) as err:
                    if not can_fall_back:
                        raise RecordingError(
                            path, f"topic {topic}: cannot decode {msgtype} ({brief(err)})"
                        ) from None
                    state["use_backup"] = True
            try:
                return backup(raw, msgtype)
            except (SerdeError, ValueError, IndexError, UnicodeDecodeError) as err:
                raise RecordingError(
                    path, f"topic {topic}: cannot decode {msgtype} ({brief(err)})"
                ) from None

        return ChannelDecoder(channel.topic, msgtype, decode_ros, stamp, False)

    def _register(self, types: dict[str, Any]) -> Typestore:
        from rosbags.typesys import Stores, TypesysError, get_typestore

        store = self._file_store()
        try:
            store.register(types)
        except TypesysError:
            # Two channels of this file define a type differently: give this one its own store.
            own = get_typestore(Stores.EMPTY)
            own.register(types)
            return own
        return store
