"""``.rrd`` files through the ``rerun`` command-line tool: verify one, merge several."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

from replay.rerun_sink.stream import RerunSinkError, viewer_executable

__all__ = ["merge_rrds", "verify_rrd"]


def _rerun_cli() -> str:
    beside = viewer_executable()
    if beside is not None:
        return beside
    found = shutil.which("rerun")
    if found is None:
        raise RerunSinkError("the rerun command-line tool is not installed")
    return found


def verify_rrd(path: str | Path, *, timeout_s: float = 120.0) -> None:
    """Run ``rerun rrd verify PATH``; raise :class:`RerunSinkError` with its output if it fails."""
    try:
        proc = subprocess.run(
            [_rerun_cli(), "rrd", "verify", str(path)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        raise RerunSinkError(f"{path}: rerun rrd verify did not run: {err}") from err
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise RerunSinkError(f"{path}: rerun rrd verify failed: {' | '.join(tail)}")


def merge_rrds(parts: Sequence[str | Path], out: str | Path, *, timeout_s: float = 300.0) -> Path:
    """``rerun rrd merge PARTS -o OUT`` (written under a temporary name, then renamed)."""
    target = Path(out)
    tmp = target.with_name(target.name + ".partial.rrd")
    cmd = [_rerun_cli(), "rrd", "merge", *(str(p) for p in parts), "-o", str(tmp)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                              check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise RerunSinkError(f"{target}: rerun rrd merge did not run: {err}") from err
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise RerunSinkError(f"{target}: rerun rrd merge failed: {' | '.join(tail)}")
    tmp.replace(target)
    return target
