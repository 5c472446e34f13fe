"""Progress bars for long scans (a damaged or unindexed file read from the start).

The CLI turns them on (:func:`enable`); library use stays silent. Bars go to stderr through tqdm,
which hides them when stderr is not a terminal, and only files above :data:`MIN_BYTES` get one.
Every other bar (simulators, training) asks :func:`show_bar`: a bar only on a terminal, so a
captured log gets the command's one-line summary and no carriage-return updates.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["MIN_BYTES", "bytes_bar", "enable", "show_bar"]

MIN_BYTES = 64 << 20
_enabled = False


def enable(flag: bool = True) -> None:
    """Show progress bars from now on (the CLI calls this)."""
    global _enabled  # noqa: PLW0603 - one process-wide UI switch
    _enabled = flag


def show_bar(wanted: bool = True) -> bool:
    """Whether a progress bar is drawn: ``wanted`` and stderr is a terminal (never into a pipe,
    a file or a captured log, so never into ``--json`` output either)."""
    stream = sys.stderr
    return wanted and stream is not None and stream.isatty()


def _ignore(_n: int) -> None:
    return None


@contextmanager
def bytes_bar(desc: str, total_bytes: int) -> Iterator[Callable[[int], None]]:
    """A callback ``update(n_bytes)``; a no-op unless enabled and the file is large."""
    if not _enabled or total_bytes < MIN_BYTES:
        yield _ignore
        return
    from tqdm import tqdm

    with tqdm(total=total_bytes, unit="B", unit_scale=True, desc=desc, leave=False,
              disable=None) as bar:
        yield bar.update
