"""Helpers shared by the benchmarks: timing, peak memory of a child process, tables."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any


def best_of(repeats: int, func: Callable[[], Any]) -> tuple[float, Any]:
    """Fastest wall time of ``repeats`` runs (these machines are noisy) and the last result."""
    best = float("inf")
    result: Any = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = func()
        best = min(best, time.perf_counter() - t0)
    return best, result


def child_peak_rss_mib(code: str) -> tuple[float, dict[str, Any]]:
    """Run ``code`` in a fresh interpreter; its peak RSS (MiB) and the JSON it prints last."""
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    doc: dict[str, Any] = json.loads(lines[-1])
    return float(doc["peak_rss_mib"]), doc


# VmHWM, not ru_maxrss: Linux carries ru_maxrss over fork+exec from the parent, which would
# report the benchmark driver's own size for a small child.
PEAK_SNIPPET = (
    "import json\n"
    "def _peak():\n"
    "    for line in open('/proc/self/status'):\n"
    "        if line.startswith('VmHWM:'):\n"
    "            return int(line.split()[1]) / 1024\n"
    "    raise RuntimeError('no VmHWM in /proc/self/status')\n"
)


def table(rows: list[tuple[str, ...]], header: tuple[str, ...]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(header, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines.extend("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)
    return "\n".join(lines)
