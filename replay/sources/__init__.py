"""Readers: ROS1 bags, ROS2 bags (sqlite3 and MCAP storage) and bare MCAP of every profile."""

from __future__ import annotations

from replay.sources.base import (
    Attachment,
    Channel,
    Message,
    MetadataRecord,
    RawMessage,
    SalvageReport,
    TopicInfo,
    Undecoded,
)
from replay.sources.recording import Recording, open_recording

__all__ = [
    "Attachment",
    "Channel",
    "Message",
    "MetadataRecord",
    "RawMessage",
    "Recording",
    "SalvageReport",
    "TopicInfo",
    "Undecoded",
    "open_recording",
]
