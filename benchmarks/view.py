"""``fusion-replay view X.mcap --rrd out.rrd`` beside Rerun's own ``rerun mcap convert``.

Whole processes as a user runs them (start-up, reading, writing the ``.rrd``), side by side in
one run: the simulated indoor robot (``fusion-replay simulate indoor``, ROS2 MCAP: scans, depth
clouds, sonars, odometry, ground truth, TF) for ``--duration-s`` (300 s: about 54,000
messages), the shipped ``recordings/indoor_test.mcap`` and the shared MCAPs (``--shared``).
Three rows per recording: Rerun's converter, ``view`` (scans, ranges, IMU and ``/tf`` sent
as columns), and ``view`` logging every message on its own (``view_recording(...,
columnar=False)``, what ``view`` did before columns). Wall and CPU (user + system) time of
each child process, best of ``--repeats``; the ratios are ours over Rerun's.

    .venv/bin/python benchmarks/view.py [--duration-s 300] [--repeats 2] [--shared DIR]

Rerun's converter shows what its MCAP layers know (ROS2 CDR messages of common types, raw
schemas and channels); ``view`` adds what it is for: ROS1 bags and sqlite3 bags too, the TF tree
as named frames, the ``log_time``/``stamp``/``frame`` timelines, trajectories, covariance
ellipsoids, cones, plots by unit and the blueprint.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table

BIN = Path(sys.executable).parent


PER_MESSAGE = (
    "import sys; from pathlib import Path; from replay import open_recording; "
    "from replay.viewing import view_recording; "
    "rec = open_recording(sys.argv[1]); "
    "print(view_recording(rec, rrd_path=Path(sys.argv[2]), progress=False, columnar=False))"
)


def _run(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + system) time of one whole process (its output kept for a
    failure)."""
    before = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = os.times()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    cpu = (after.children_user - before.children_user) + (
        after.children_system - before.children_system)
    return wall, cpu


def _best(repeats: int, cmd: list[str]) -> tuple[float, float]:
    runs = [_run(cmd) for _ in range(repeats)]
    return min(r[0] for r in runs), min(r[1] for r in runs)


def _messages(path: Path) -> int:
    from replay import open_recording

    with open_recording(path) as rec:
        return sum(t.count for t in rec.topics)


def _compare(rec: Path, work: Path, repeats: int) -> list[tuple[str, ...]]:
    n = _messages(rec)
    size_mb = rec.stat().st_size / 1e6
    ours, fast, theirs = work / "view.rrd", work / "view-columns.rrd", work / "rerun.rrd"
    commands = (
        ("rerun mcap convert", [str(BIN / "rerun"), "mcap", "convert", str(rec), "-o",
                                str(theirs)], theirs),
        ("fusion-replay view (columns)", [str(BIN / "fusion-replay"), "view", str(rec),
                                          "--rrd", str(fast)], fast),
        ("view, every message on its own", [sys.executable, "-c", PER_MESSAGE, str(rec),
                                            str(ours)], ours),
    )
    rows = []
    base: tuple[float, float] | None = None
    for label, cmd, out in commands:
        wall, cpu = _best(repeats, cmd)
        if base is None:
            base = (wall, cpu)
        rows.append((f"{rec.name} ({n:,} msg, {size_mb:.1f} MB)", label, f"{wall:.2f}",
                     f"{cpu:.2f}", f"{wall / base[0]:.2f}x", f"{cpu / max(base[1], 1e-3):.2f}x",
                     f"{out.stat().st_size / 1e6:.1f}"))
        out.unlink()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration-s", type=float, default=300.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--recording", type=Path, action="append", default=[],
                        help="Also compare on this MCAP (repeatable).")
    parser.add_argument("--shared", type=Path, default=None,
                        help="The shared recordings folder: its MCAPs too (ros2/, mcap/).")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fr-bench-view-", dir=args.workdir))
    try:
        recordings = list(args.recording)
        shipped = Path(__file__).resolve().parents[1] / "recordings" / "indoor_test.mcap"
        if shipped.exists():
            recordings.append(shipped)
        if args.shared is not None:  # the real MCAPs (not the conformance suite's)
            recordings.extend(sorted([*(args.shared / "ros2").rglob("*.mcap"),
                                      *(args.shared / "mcap").glob("*.mcap")]))
        if args.duration_s > 0:
            rec = work / "indoor.mcap"
            t0 = time.perf_counter()
            _run([str(BIN / "fusion-replay"), "simulate", "indoor", "--layout", "test",
                  "--duration-s", str(args.duration_s), "--out", str(rec)])
            print(f"generated {rec.name} ({args.duration_s:g} s simulated) in "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
            recordings.append(rec)
        rows = []
        for rec in recordings:
            rows.extend(_compare(rec, work, args.repeats))
        print()
        print(table(rows, ("recording", "whole process", "wall s", "CPU s", "wall vs rerun",
                           "CPU vs rerun", ".rrd MB")))
        print("goal: view at most 1.0x rerun mcap convert's wall time")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
