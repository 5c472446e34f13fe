"""Progress of long steps: a bar on a terminal, a periodic one-line status otherwise.

The CLI turns them on (:func:`enable`); library use stays silent. :func:`long_step` is what every
long step (simulators, training, convert, the runner, compare's post-processing, report) uses:
on a terminal a tqdm bar on stderr; when stderr is a file, a pipe or a captured log, one line
``fusion-replay: DESC: N/TOTAL UNIT (P %), S s`` every :data:`STATUS_EVERY_S` seconds and no
carriage-return updates, so a redirected log says the command is alive without filling with
bars. Long scans of damaged or unindexed files use :func:`bytes_bar` (files above
:data:`MIN_BYTES` only).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["MIN_BYTES", "STATUS_EVERY_S", "Progress", "bytes_bar", "enable", "long_step",
           "show_bar"]

MIN_BYTES = 64 << 20
def _status_every_s() -> float:
    try:
        return float(os.environ.get("FUSION_REPLAY_STATUS_S", "10"))
    except ValueError:
        return 10.0


STATUS_EVERY_S = _status_every_s()
"""Seconds between two status lines when stderr is not a terminal (``FUSION_REPLAY_STATUS_S``;
the test suite sets it out of reach, so a slow machine does not change what a test reads)."""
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


class Progress:
    """One long step's progress: ``update(n)`` as work is done (see the module docstring)."""

    def __init__(self, *, desc: str, total: float | None, unit: str, mode: str) -> None:
        self.desc, self.total, self.unit, self.n = desc, total, unit, 0.0
        self._mode = mode
        self._postfix = ""
        self._bar: Any = None
        self._t0 = self._last = time.monotonic()
        if mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit=unit, desc=desc, leave=False)

    def update(self, n: float = 1) -> None:
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
            return
        if self._mode != "status":
            return
        now = time.monotonic()
        if now - self._last >= STATUS_EVERY_S:
            self._last = now
            self.status()

    def set_postfix(self, **values: str) -> None:
        """Figures shown after the count (the bar's postfix; the end of a status line)."""
        if self._bar is not None:
            self._bar.set_postfix(**values)
        self._postfix = ", ".join(f"{k} {v}" for k, v in values.items())

    def status(self) -> None:
        """Write the one-line status now (status mode only)."""
        if self._mode != "status":
            return
        done = f"{self.n:g}"
        if self.total:
            done += f"/{self.total:g} {self.unit} ({100.0 * self.n / self.total:.0f} %)"
        else:
            done += f" {self.unit}"
        elapsed = time.monotonic() - self._t0
        extra = f", {self._postfix}" if self._postfix else ""
        sys.stderr.write(f"fusion-replay: {self.desc}: {done}, {elapsed:.0f} s{extra}\n")
        sys.stderr.flush()

    @contextmanager
    def external(self) -> Iterator[None]:
        """Lines written meanwhile (a per-item line on stderr) go above the bar, not through
        it."""
        if self._bar is None:
            yield
            return
        from tqdm import tqdm

        with tqdm.external_write_mode(file=sys.stderr):
            yield

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def long_step(desc: str, *, total: float | None = None, unit: str = "it",
             wanted: bool = True) -> Progress:  # fmt: skip
    """A :class:`Progress` for one long step: a bar on a terminal, status lines otherwise,
    nothing when not ``wanted`` or when the CLI did not :func:`enable` progress."""
    mode = "off"
    if wanted and _enabled:
        mode = "bar" if show_bar() else "status"
    return Progress(desc=desc, total=total, unit=unit, mode=mode)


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
