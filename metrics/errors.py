"""Errors of the ``metrics`` package."""

from __future__ import annotations

from replay.errors import FusionReplayError

__all__ = ["FormatError", "MetricsError", "MetricsWarning"]


class MetricsError(FusionReplayError):
    """An error while scoring or reading ground truth / predictions."""


class FormatError(MetricsError):
    """A malformed line in a benchmark file: names the file and the line number."""

    def __init__(self, path: object, line: int | None, reason: str) -> None:
        self.path = str(path)
        self.line = line
        where = f":{line}" if line is not None else ""
        super().__init__(f"{self.path}{where}: {reason}")


class MetricsWarning(UserWarning):
    """Something scored that the user should know about (one line; the CLI prints it as
    ``fusion-replay: warning: ...``)."""
