"""The exception root of fusion-replay and the errors of the ``replay`` package.

Every error the tool raises on purpose derives from :class:`FusionReplayError`; each package has
its own subclass (``ReplayError`` here, ``fusion.errors.FusionError``,
``metrics.errors.MetricsError``). The CLI prints ``str(err)`` as one line and exits with status 2.
"""

from __future__ import annotations

import re

__all__ = [
    "WARNING_PREFIX",
    "ConfigError",
    "FusionReplayError",
    "ModuleConfigError",
    "OutputError",
    "RecordingError",
    "RecordingWarning",
    "ReplayError",
    "TopicNotFoundError",
    "TransformError",
    "UnknownEncodingError",
    "UnknownModuleError",
    "brief",
    "one_line",
]


class RecordingWarning(UserWarning):
    """A recording read, but not the way its index says (one line: the file and why); the CLI
    prints it as a ``fusion-replay: warning:`` line."""


WARNING_PREFIX = "fusion-replay: warning: "
"""How the CLI starts a line that warns (the command goes on; errors start
``fusion-replay: error:``)."""

_BREAKS = re.compile(r"\s*[\r\n]+\s*")


def one_line(text: str) -> str:
    """``text`` on one line: line breaks become a space, and any other character that is not
    printable (a vertical tab, a file separator, U+2028…, which ``str.splitlines`` and
    terminals also break on) is written as an escape."""
    text = _BREAKS.sub(" ", text).strip()
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


def brief(err: BaseException, limit: int = 200) -> str:
    """A third-party error's message on one line and at most ``limit`` characters (a schema
    parser may quote a whole schema), or its class name when it has none."""
    text = one_line(str(err)) or type(err).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _restore(cls: type[FusionReplayError], message: str, state: dict[str, object]) -> Exception:
    err = cls.__new__(cls)
    Exception.__init__(err, message)
    err.__dict__.update(state)
    return err


class FusionReplayError(Exception):
    """Root of every error fusion-replay raises on purpose.

    Subclasses build their message from facts (``RecordingError(path, reason, offset=...)``);
    pickling keeps the message and those facts, so an error raised in a worker process (``compare
    --jobs N``, Ray) reaches the parent as itself.
    """

    def __reduce__(self) -> tuple[object, ...]:
        return (_restore, (type(self), str(self), dict(self.__dict__)))


class ReplayError(FusionReplayError):
    """An error of the replay package (readers, time, pipeline, CLI)."""


class RecordingError(ReplayError):
    """A recording cannot be opened or read: names the file and, where known, the byte offset."""

    def __init__(self, path: object, reason: str, *, offset: int | None = None) -> None:
        self.path = str(path)
        self.reason = one_line(reason)
        self.offset = offset
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{self.path}{where}: {self.reason}")


class UnknownEncodingError(RecordingError):
    """A message encoding no decoder reads (the messages still read undecoded)."""


class TopicNotFoundError(RecordingError):
    """A topic was asked for that the recording does not hold."""

    def __init__(self, path: object, topic: str, available: list[str]) -> None:
        shown = ", ".join(sorted(available)[:12]) + (" …" if len(available) > 12 else "")
        super().__init__(path, f"topic {topic!r} is not in the recording (topics: {shown})")
        self.topic = topic


class ConfigError(ReplayError):
    """A pipeline or experiment file is invalid: names the file and the key at fault."""

    def __init__(self, source: object, key: str, reason: str) -> None:
        self.source = str(source)
        self.key = key
        super().__init__(f"{self.source}: {key}: {reason}")


class OutputError(ReplayError):
    """An output (file or folder) cannot be written: names the path and why."""

    def __init__(self, path: object, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class TransformError(ReplayError):
    """A transform lookup failed (unknown frame, no path, extrapolation beyond tolerance)."""


class ModuleConfigError(ReplayError):
    """A module parameter is invalid: names the module, the key and the allowed values.

    Raised by the registry while building a module and by modules validating their ``Params``.
    """

    def __init__(self, module: str, key: str, reason: str) -> None:
        self.module = module
        self.key = key
        self.reason = reason
        super().__init__(f"module {module!r}: {key}: {reason}")


class UnknownModuleError(ReplayError):
    """No module of that name is registered."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.name = name
        super().__init__(f"unknown module {name!r} (known: {', '.join(sorted(known))})")
