"""Output paths checked before any work is done: one clear line for every fault.

An output file's folder must be a folder (made if missing) and the file must be writable; an
output folder must be a folder (made if missing) that accepts files. Each fault is an
:class:`~replay.errors.OutputError` naming the path and the system's reason, raised before a
recording is read, so a long run never fails at its end for a path it could have checked first.
Results go to ``<name>.partial`` and are renamed when complete (:func:`write_text_atomic`,
:func:`finish`). :func:`exclusive` locks an output folder against a second writer;
:func:`output_errors` turns a full disk met half-way into one line too.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from replay.errors import OutputError

__all__ = [
    "exclusive",
    "finish",
    "output_errors",
    "partial_of",
    "prepare_dir",
    "prepare_file",
    "write_text_atomic",
]


def _reason(err: OSError) -> str:
    text = err.strerror or type(err).__name__
    return text[:1].lower() + text[1:]


def partial_of(path: Path) -> Path:
    """Where ``path`` is written until it is complete."""
    return path.with_name(path.name + ".partial")


def _folder(path: Path, what: Path) -> None:
    """Make ``path`` a folder (and its parents); ``what`` is the output named in errors."""
    for parent in (path, *path.parents):
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(what, f"{parent} is a file, not a folder")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(what, f"cannot create the folder {path} ({_reason(err)})") from err


def prepare_file(path: Path) -> Path:
    """Check that the output file ``path`` can be written (its folder is made); returns its
    ``.partial`` name, which is created empty (the writer overwrites it)."""
    if "\x00" in str(path):
        raise OutputError(repr(str(path)), "a path cannot hold a NUL character")
    if path.is_dir():
        raise OutputError(path, "is a folder, not a file")
    _folder(path.parent, path)
    partial = partial_of(path)
    try:
        with partial.open("wb"):
            pass
    except OSError as err:
        raise OutputError(path, f"cannot write ({_reason(err)})") from err
    return partial


def prepare_dir(path: Path) -> None:
    """Check that the output folder ``path`` can hold files (it is made if missing)."""
    if "\x00" in str(path):
        raise OutputError(repr(str(path)), "a path cannot hold a NUL character")
    _folder(path, path)
    try:
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test-")
    except OSError as err:
        raise OutputError(path, f"cannot write into this folder ({_reason(err)})") from err
    os.close(fd)
    os.unlink(probe)


def finish(partial: Path, path: Path) -> None:
    """Rename the complete ``partial`` file to ``path``."""
    try:
        os.replace(partial, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            partial.unlink()
        raise OutputError(path, f"cannot write ({_reason(err)})") from err


def write_text_atomic(path: Path, text: str) -> None:
    """``text`` to ``path`` through its ``.partial`` name (a full disk is one error, and no
    half-written file is left under the real name)."""
    partial = partial_of(path)
    try:
        partial.write_text(text)
    except OSError as err:
        with contextlib.suppress(OSError):
            partial.unlink()
        raise OutputError(path, f"cannot write ({_reason(err)})") from err
    finish(partial, path)


_HELD: dict[Path, list[int]] = {}
"""Folders this process holds locked: path → [descriptor, depth] (the lock is re-entrant)."""


@contextlib.contextmanager
def exclusive(folder: Path, what: str) -> Iterator[None]:
    """Hold an exclusive lock on the output ``folder`` (a ``.lock`` file in it, ``flock``ed)
    while the body runs; a second process gets one :class:`OutputError` naming the folder and
    the process that holds it. The lock dies with its process, however that ends (Ctrl-C,
    ``kill -9``), so a rerun after an interruption resumes."""
    import fcntl
    import socket
    import time

    key = folder.resolve()
    held = _HELD.get(key)
    if held is not None:
        held[1] += 1
        try:
            yield
        finally:
            held[1] -= 1
        return
    lock = folder / ".lock"
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise OutputError(folder, f"cannot lock this folder ({_reason(err)})") from err
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise OutputError(folder, f"another {what} is writing this folder ({holder}); wait "
                                  "for it to finish or choose another output folder") from None
    except OSError as err:
        os.close(fd)
        raise OutputError(folder, f"cannot lock this folder ({_reason(err)})") from err
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}, since "
                  f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode(), 0)
    _HELD[key] = [fd, 1]
    try:
        yield
    finally:
        del _HELD[key]
        os.close(fd)


@contextlib.contextmanager
def output_errors(folder: Path) -> Iterator[None]:
    """Operating-system errors on paths under ``folder`` (a full disk, a read-only or vanished
    folder) become one :class:`OutputError` naming the path; others pass through."""
    root = folder.resolve()
    try:
        yield
    except OSError as err:
        name = err.filename if isinstance(err.filename, str) else None
        inside = name is not None and Path(name).resolve().is_relative_to(root)
        if not inside:
            raise
        raise OutputError(name, f"cannot write ({_reason(err)})") from err
