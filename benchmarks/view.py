"""``fusion-replay view X.mcap --rrd out.rrd`` beside Rerun's own ``rerun mcap convert``.

Whole processes as a user runs them (start-up, reading, writing the ``.rrd``), side by side in
one run on one generated recording: the simulated indoor robot (``fusion-replay simulate
indoor``, ROS2 MCAP: scans, depth clouds, sonars, odometry, ground truth, TF) for 300 s, about
54,000 messages. The best of ``--repeats`` runs of each; the ratio is ours over Rerun's.

    .venv/bin/python benchmarks/view.py [--duration-s 300] [--repeats 2] [--recording X.mcap]

Rerun's converter shows what its MCAP layers know (ROS2 CDR messages of common types, raw
schemas and channels); ``view`` adds what it is for: ROS1 bags and sqlite3 bags too, the TF tree
as named frames, the ``log_time``/``stamp``/``frame`` timelines, trajectories, covariance
ellipsoids, cones, plots by unit and the blueprint.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table

BIN = Path(sys.executable).parent


def _run(cmd: list[str]) -> float:
    """Wall time of one whole process (its output kept for a failure)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return wall


def _best(repeats: int, cmd: list[str]) -> float:
    return min(_run(cmd) for _ in range(repeats))


def _messages(path: Path) -> int:
    from replay import open_recording

    with open_recording(path) as rec:
        return sum(t.count for t in rec.topics)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration-s", type=float, default=300.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--recording", type=Path, default=None,
                        help="Use this recording instead of generating one.")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fr-bench-view-", dir=args.workdir))
    try:
        rec = args.recording
        if rec is None:
            rec = work / "indoor.mcap"
            t0 = time.perf_counter()
            _run([str(BIN / "fusion-replay"), "simulate", "indoor", "--layout", "test",
                  "--duration-s", str(args.duration_s), "--out", str(rec)])
            print(f"generated {rec.name} ({args.duration_s:g} s simulated) in "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
        n = _messages(rec)
        size_mb = rec.stat().st_size / 1e6
        print(f"recording: {n:,} messages, {size_mb:.1f} MB", flush=True)
        ours, theirs = work / "view.rrd", work / "rerun.rrd"
        view_cmd = [str(BIN / "fusion-replay"), "view", str(rec), "--rrd", str(ours)]
        rerun_cmd = [str(BIN / "rerun"), "mcap", "convert", str(rec), "-o", str(theirs)]
        rows = []
        results = []
        for label, cmd, out in (("rerun mcap convert X.mcap -o out.rrd", rerun_cmd, theirs),
                                ("fusion-replay view X.mcap --rrd out.rrd", view_cmd, ours)):
            wall = _best(args.repeats, cmd)
            results.append(wall)
            rows.append((label, f"{wall:.2f}", f"{n / wall:,.0f}",
                         f"{out.stat().st_size / 1e6:.1f}"))
        ratio = results[1] / results[0]
        print()
        print(table(rows, ("whole process", "wall s", "messages/s", ".rrd MB")))
        print(f"view / rerun's converter: {ratio:.2f}x the wall time (goal: at most 2x)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
