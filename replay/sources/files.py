"""Opening the user's files: read-only, every operating-system error as one RecordingError.

Readers open, stat, list and read through these helpers only, so an unreadable file, a folder
where a file belongs or a vanished path fails with the path and the system's reason, never
with a raw ``OSError``. Nothing here creates anything.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

from replay.errors import RecordingError

__all__ = ["file_size", "list_dir", "open_binary", "os_reason", "read_head", "read_text"]


def os_reason(err: OSError) -> str:
    """``permission denied`` from ``PermissionError(13, 'Permission denied')``."""
    text = err.strerror or type(err).__name__
    return text[:1].lower() + text[1:]


def open_binary(path: Path) -> BinaryIO:
    """``path`` opened for reading bytes."""
    try:
        return path.open("rb")
    except OSError as err:
        raise RecordingError(path, f"cannot open ({os_reason(err)})") from err


def read_head(path: Path, n: int) -> bytes:
    """The first ``n`` bytes of ``path`` (fewer if it is shorter)."""
    with open_binary(path) as f:
        try:
            return f.read(n)
        except OSError as err:
            raise RecordingError(path, f"cannot read ({os_reason(err)})") from err


def read_text(path: Path) -> str:
    """A UTF-8 text file's contents."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise RecordingError(path, f"not UTF-8 text (byte {err.start})") from err
    except OSError as err:
        raise RecordingError(path, f"cannot read ({os_reason(err)})") from err


def list_dir(path: Path) -> list[Path]:
    """The entries of a directory, sorted by name."""
    try:
        return sorted(path.iterdir())
    except OSError as err:
        raise RecordingError(path, f"cannot list ({os_reason(err)})") from err


def file_size(f: BinaryIO, path: Path) -> int:
    """Size in bytes of an open file."""
    try:
        return os.fstat(f.fileno()).st_size
    except OSError as err:
        raise RecordingError(path, f"cannot stat ({os_reason(err)})") from err
