"""fusion-replay's replay core: readers, time, pipeline, CLI and the Rerun sink."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["Message", "Recording", "TopicInfo", "open_recording"]

if TYPE_CHECKING:
    from replay.sources import Recording, open_recording
    from replay.sources.base import Message, TopicInfo


def __getattr__(name: str) -> Any:
    # Imported on first use so that `import replay` stays cheap for the CLI.
    if name in {"open_recording", "Recording"}:
        from replay import sources

        return getattr(sources, name)
    if name in {"Message", "TopicInfo"}:
        from replay.sources import base

        return getattr(base, name)
    raise AttributeError(name)
