"""Readers: ROS1 bags, ROS2 bags (sqlite3 and MCAP storage) and bare MCAP of every profile."""

from __future__ import annotations

from replay.sources.base import Channel, Message, RawMessage, SalvageReport, TopicInfo
from replay.sources.recording import Recording, open_recording

__all__ = [
    "Channel",
    "Message",
    "RawMessage",
    "Recording",
    "SalvageReport",
    "TopicInfo",
    "open_recording",
]
