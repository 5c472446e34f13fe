"""Reading the shared and shipped MCAPs (and, with ``--ros1``, the shared ROS1 bags), this tree
against another checkout (issue 27: checking the summary against what the spec requires, and a
bag's index against its chunks, must not slow the indexed path).

Each measurement is a fresh interpreter started in a scratch folder with ``PYTHONPATH`` set to
the tree under test (so ``import replay`` is that tree's), timing in-process (wall clock, or
CPU time with ``--clock cpu``): ``open`` (open and
close: summary, index, counts), ``raw`` (every raw message), ``decoded`` (every message
decoded), and ``view`` (the whole ``fusion-replay view --rrd`` process) where asked; best of
``--repeats``. A generated 20,000-scan MCAP (ROS2 bag, MCAP storage, written by rosbags) gives
the read loop something to chew on.

    .venv/bin/python benchmarks/mcap_read.py --baseline /tmp/base   # a checkout's root
    # e.g. git archive ab71a92 replay | tar -x -C /tmp/base
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FUSION_REPLAY_SHARED_RECORDINGS")
              or ROOT.parent / "shared" / "recordings")

CODE = """
import json, sys, time
clock = time.process_time if sys.argv[2] == "cpu" else time.perf_counter
import replay
from replay import open_recording
path = sys.argv[1]
t1 = clock()
with open_recording(path) as rec:
    rec.topics
t2 = clock()
n = 0
with open_recording(path) as rec:
    for _ in rec.raw_messages():
        n += 1
t3 = clock()
d = 0
with open_recording(path) as rec:
    try:
        for _ in rec.messages():
            d += 1
    except replay.errors.FusionReplayError:
        d = -1
t4 = clock()
print(json.dumps({"tree": replay.__file__, "open": t2 - t1, "raw": t3 - t2,
                  "decoded": t4 - t3, "messages": n}))
"""


def inputs(workdir: Path, scans: int, *, ros1: bool) -> list[Path]:
    paths = [SHARED / "mcap" / "keelson_test_protobuf.mcap",
             SHARED / "ros2" / "rosbag2_cdr_test_mcap",
             ROOT / "recordings" / "indoor_test.mcap",
             ROOT / "recordings" / "indoor_train.mcap"]
    if ros1:
        paths.extend(sorted((SHARED / "ros1").glob("*.bag")))
    found = [p for p in paths if p.exists()]
    if scans:
        from decode import write_scans

        bag = workdir / "scans"
        if not bag.exists():
            write_scans(bag, scans)
        found.append(bag)
    return found


def measure(tree: Path, path: Path, scratch: Path, clock: str) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", CODE, str(path), clock], capture_output=True,
                          text=True, check=True, cwd=scratch, env=env)
    doc: dict[str, float] = json.loads(proc.stdout.splitlines()[-1])
    if not str(doc["tree"]).startswith(str(tree)):
        raise SystemExit(f"{tree}: imported {doc['tree']} instead")
    return doc


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def view_time(tree: Path, path: Path, scratch: Path, clock: str) -> float:
    """The whole ``view --rrd`` process: wall time, or its CPU time (all threads)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = scratch / "view.rrd"
    out.unlink(missing_ok=True)
    t0, c0 = time.perf_counter(), _children_cpu_s()
    subprocess.run([sys.executable, "-m", "replay", "view", str(path), "--rrd", str(out)],
                   capture_output=True, check=True, cwd=scratch, env=env)
    return _children_cpu_s() - c0 if clock == "cpu" else time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", type=Path, required=True,
                        help="Root of the checkout to compare with (holds replay/).")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scans", type=int, default=20_000)
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="Time the in-process phases by wall clock or by this process's "
                        "CPU time (steadier on a shared, loaded machine).")
    parser.add_argument("--ros1", action="store_true", help="Also the shared ROS1 bags.")
    parser.add_argument("--view", action="store_true",
                        help="Also time 'view --rrd' of the shipped indoor_test.mcap.")
    args = parser.parse_args()
    trees = {"this tree": ROOT, "baseline": args.baseline.resolve()}
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        rows = []
        for path in inputs(scratch, args.scans, ros1=args.ros1):
            best: dict[str, dict[str, float]] = {}
            for _ in range(args.repeats):
                for name, tree in trees.items():  # interleaved: drift hits both alike
                    got = measure(tree, path, scratch, args.clock)
                    mine = best.setdefault(name, dict(got))
                    for key in ("open", "raw", "decoded"):
                        mine[key] = min(mine[key], got[key])
            ours, base = best["this tree"], best["baseline"]
            if ours["messages"] != base["messages"]:
                raise SystemExit(f"{path}: {ours['messages']} messages here, "
                                 f"{base['messages']} in the baseline")
            rows.append((path.name, str(int(ours["messages"])),
                         *(f"{ours[k] * 1e3:.1f} / {base[k] * 1e3:.1f} ({ours[k] / base[k]:.2f})"
                           for k in ("open", "raw", "decoded"))))
        print(table(rows, ("recording", "messages", "open ms (ratio)", "raw ms (ratio)",
                           "decoded ms (ratio)")))
        print(f"each cell ({args.clock} time): this tree / baseline (this / baseline), best of "
              f"{args.repeats}")
        if args.view:
            path = ROOT / "recordings" / "indoor_test.mcap"
            runs: dict[str, list[float]] = {name: [] for name in trees}
            for _ in range(args.repeats):
                for name, tree in trees.items():
                    runs[name].append(view_time(tree, path, scratch, args.clock))
            times = {name: min(v) for name, v in runs.items()}
            print(f"view --rrd {path.name} ({args.clock}, best of {args.repeats}): "
                  f"{times['this tree']:.2f} s here, "
                  f"{times['baseline']:.2f} s baseline "
                  f"({times['this tree'] / times['baseline']:.2f})")


if __name__ == "__main__":
    main()
