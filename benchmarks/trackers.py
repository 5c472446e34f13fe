"""Tracker speed, tracker only, one core (BLAS and OpenMP pinned to one thread).

Rows (best of ``--repeats``; the machines are shared and noisy):

* 2D trackers on one synthetic sequence of ``--frames`` frames with 30 detections a frame
  (objects at constant velocity with noise, 10 % missed, scores uniform in 0.05..1, objects
  leaving and entering): SORT, OC-SORT, ByteTrack, DeepSORT with 128-D embeddings (gallery
  budget 100), UKF-DeepSORT — beside boxmot 25.0.0's ByteTrack and OC-SORT on the same arrays
  (the ratio is ours / boxmot's frames per second). Goals: SORT and ByteTrack ≥ 3,000 frames/s,
  DeepSORT ≥ 1,000 frames/s, ahead of boxmot;
* the 3D tracker (AB3DMOT-style, the three classes) on KITTI 0012's PointRCNN detections
  (78 frames, replayed ``--kitti-repeats`` times); goal ≥ 2,000 frames/s;
* memory over a one-hour drive at 10 Hz (36,000 frames, objects coming and going, 30 a frame):
  the traced Python heap after each tenth, which stays flat when dead tracks are dropped.

    .venv/bin/python benchmarks/trackers.py [--frames 2000] [--repeats 3] \\
        [--kitti ../shared/recordings/kitti] [--hour-frames 36000] [--before REV]

Each speed row is timed in a fresh process of its own. ``--before REV`` also times the trackers
of git revision ``REV`` (its ``fusion/`` and ``replay/``, from ``git archive``) on the same
input: the two sides' processes alternate, ``--rounds`` times each, and each side keeps its
best, so load from other work on a shared machine hits both alike; the table gives both and
their ratio.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
# a child timing another revision imports that revision's packages (``--root DIR``)
_ROOT = Path(sys.argv[sys.argv.index("--root") + 1]) if "--root" in sys.argv else \
    Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_ROOT))
from _common import table  # noqa: E402

from fusion.trackers.ab3dmot import Ab3dmotTracker  # noqa: E402
from fusion.trackers.bytetrack import ByteTracker, ByteTrackParams  # noqa: E402
from fusion.trackers.core import Detections  # noqa: E402
from fusion.trackers.deepsort import DeepSortParams, DeepSortTracker  # noqa: E402
from fusion.trackers.sort import OcSortParams, OcSortTracker, SortTracker  # noqa: E402


def synthetic(frames: int, *, objects: int = 30, dim: int = 128, seed: int = 0
              ) -> list[Detections]:
    """``objects`` boxes a frame; each lives 200 frames on average, then a new one replaces it."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(100, 1800, (objects, 2))
    vel = rng.normal(0, 3, (objects, 2))
    size = rng.uniform(30, 120, (objects, 2))
    emb = rng.normal(size=(objects, dim)).astype(np.float32)
    out = []
    for _ in range(frames):
        renew = rng.uniform(size=objects) < 1 / 200
        pos[renew] = rng.uniform(100, 1800, (int(renew.sum()), 2))
        emb[renew] = rng.normal(size=(int(renew.sum()), dim))
        pos += vel
        vel[(pos < 0) | (pos > 1900)] *= -1
        keep = rng.uniform(size=objects) > 0.1
        b = np.c_[pos, pos + size] + rng.normal(0, 1.5, (objects, 4))
        e = emb + rng.normal(0, 0.05, emb.shape).astype(np.float32)
        out.append(Detections(boxes=b[keep], scores=rng.uniform(0.05, 1, objects)[keep],
                              labels=("Car",) * int(keep.sum()), embeddings=e[keep]))
    return out


def _rate(repeats: int, make: Callable[[], Any], feed: Callable[[Any, Any], Any],
          frames: list[Any]) -> tuple[float, float]:
    """Frames per second of wall time and per second of this process's CPU time (best of
    ``repeats``; on a shared machine the second tells what one core does when it is ours)."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        tracker = make()
        for f in frames[:5]:  # imports, first allocations
            feed(tracker, f)
        tracker = make()
        t0, c0 = time.perf_counter(), time.process_time()
        for f in frames:
            feed(tracker, f)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return len(frames) / best_wall, len(frames) / best_cpu


def _boxmot_rows(frames: list[Detections]) -> list[np.ndarray]:
    return [np.c_[d.boxes, d.scores, np.zeros(len(d))].astype(np.float32) for d in frames]


GOALS = {"SORT": 3000.0, "ByteTrack": 3000.0, "DeepSORT (128-D)": 1000.0,
         "AB3DMOT-style 3D, KITTI 0012": 2000.0}
ROWS = ("SORT", "OC-SORT", "ByteTrack", "DeepSORT (128-D)", "UKF-DeepSORT (128-D)",
        "AB3DMOT-style 3D, KITTI 0012", "boxmot ByteTrack", "boxmot OC-SORT")
BOXMOT_OF = {"boxmot ByteTrack": "ByteTrack", "boxmot OC-SORT": "OC-SORT"}


def time_row(name: str, args: argparse.Namespace) -> tuple[float, float] | str:
    """Frames per second (wall, CPU) of one row in this process, or why it cannot run."""
    # what the trackers import on first use, loaded before the clock starts (a long run's
    # steady state)
    import filterpy.kalman  # noqa: F401
    import scipy.linalg
    import scipy.optimize  # noqa: F401

    if name.startswith("AB3DMOT"):
        if not args.kitti.is_dir():
            return f"no KITTI at {args.kitti}"
        frames3 = kitti_3d(args.kitti) * args.kitti_repeats
        return _rate(args.repeats, Ab3dmotTracker, lambda t, d: t.step(d), frames3)
    frames = synthetic(args.frames)
    if name.startswith("boxmot"):
        try:
            from boxmot.trackers.box.bytetrack.tracker import ByteTrack
            from boxmot.trackers.box.ocsort.tracker import OcSort
        except ImportError as err:
            return f"boxmot not installed ({err})"
        img = np.zeros((1080, 1920, 3), np.uint8)
        make_ref: Callable[[], Any] = (lambda: ByteTrack(track_thresh=0.5, track_buffer=30)) \
            if name == "boxmot ByteTrack" else (lambda: OcSort(det_thresh=0.6))
        return _rate(args.repeats, make_ref, lambda t, d: t.update(d, img), _boxmot_rows(frames))
    ours: dict[str, Callable[[], Any]] = {
        "SORT": SortTracker,
        "OC-SORT": lambda: OcSortTracker(OcSortParams(det_thresh=0.6)),
        "ByteTrack": lambda: ByteTracker(ByteTrackParams()),
        "DeepSORT (128-D)": DeepSortTracker,
        "UKF-DeepSORT (128-D)": lambda: DeepSortTracker(DeepSortParams(ukf=True,
                                                                       motion_iou=True)),
    }
    use = frames if "UKF" not in name else frames[: max(50, args.frames // 10)]
    return _rate(args.repeats, ours[name], lambda t, d: t.step(d), use)


def _child(name: str, root: Path, args: argparse.Namespace) -> tuple[float, float] | str:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--row", name, "--root", str(root),
           "--frames", str(args.frames), "--repeats", str(args.repeats), "--kitti",
           str(args.kitti), "--kitti-repeats", str(args.kitti_repeats)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("ROW ")]
    if proc.returncode or not lines:
        return f"failed: {proc.stderr.strip().splitlines()[-1:] or proc.returncode}"
    got = json.loads(lines[-1][4:])
    return got if isinstance(got, str) else (float(got[0]), float(got[1]))


def _before_tree(rev: str, into: Path) -> Path:
    """``fusion/`` and ``replay/`` of git revision ``rev`` under ``into``."""
    repo = Path(__file__).resolve().parents[1]
    archive = subprocess.run(["git", "-C", str(repo), "archive", rev, "fusion", "replay"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def bench_speed(args: argparse.Namespace) -> list[tuple[str, ...]]:
    """Each row's best CPU (and wall) frames per second over ``--rounds`` fresh processes per
    side, the sides alternating; with ``--before``, both sides and the ratio."""
    sides = {"now": _ROOT}
    tmp = tempfile.TemporaryDirectory(prefix="trackers-before-")
    if args.before:
        sides = {"before": _before_tree(args.before, Path(tmp.name)), "now": _ROOT}
    best: dict[tuple[str, str], tuple[float, float] | str] = {}
    for k in range(args.rounds):
        for name in ROWS:
            if name.startswith("boxmot") and k and isinstance(best.get((name, "now")), str):
                continue
            order = list(sides) if k % 2 == 0 else list(sides)[::-1]
            for side in order if not name.startswith("boxmot") else ["now"]:
                got = _child(name, sides[side], args)
                old = best.get((name, side))
                if isinstance(got, str):
                    best.setdefault((name, side), got)
                elif old is None or isinstance(old, str) or got[1] > old[1]:
                    best[(name, side)] = got
    tmp.cleanup()
    rows: list[tuple[str, ...]] = []
    for name in ROWS:
        now = best[(name, "now")]
        if isinstance(now, str):
            rows.append((name, *(["-"] * (3 if args.before else 1)), "-", "-", now))
            continue
        cells = [f"{now[1]:,.0f} ({now[0]:,.0f})"]
        if args.before and not name.startswith("boxmot"):
            was = best[(name, "before")]
            cells = ([f"{was[1]:,.0f} ({was[0]:,.0f})", *cells, f"x{now[1] / was[1]:.2f}"]
                     if not isinstance(was, str) else [was, *cells, "-"])
        elif args.before:
            cells = ["-", *cells, "-"]
        goal = f">= {GOALS[name]:,.0f}" if name in GOALS else "-"
        ref = BOXMOT_OF.get(name)
        note = ""
        mine = best.get((ref, "now")) if ref else None
        if mine is not None and not isinstance(mine, str):
            note = f"{ref} here: x{mine[1] / now[1]:.1f} (CPU)"
        rows.append((name, *cells, goal, note))
    return rows


def kitti_3d(kitti: Path) -> list[Detections]:
    d = kitti / "tracking" / "detections_pointrcnn"
    rows = np.concatenate([np.loadtxt(d / f"pointrcnn_{c}_val_0012.txt", delimiter=",")
                           for c in ("Car", "Pedestrian", "Cyclist")])
    types = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
    out = []
    for f in range(int(rows[:, 0].max()) + 1):
        r = rows[rows[:, 0] == f]
        h, w, length, x, y, z, ry = (r[:, i] for i in range(7, 14))
        out.append(Detections(boxes=np.c_[z, -x, -y + h / 2, length, w, h, -ry - np.pi / 2],
                              scores=r[:, 6], labels=tuple(types[int(t)] for t in r[:, 1])))
    return out


def memory_hour(frames: int) -> list[tuple[str, ...]]:
    """Traced heap of each tracker after every tenth of the drive (MiB)."""
    rows: list[tuple[str, ...]] = []
    for name, make in (("SORT", SortTracker), ("ByteTrack", ByteTracker),
                       ("DeepSORT (128-D)", DeepSortTracker)):
        chunk = synthetic(frames // 10, seed=1)
        tracker = make()
        tracemalloc.start()
        marks = []
        for part in range(10):
            rng = np.random.default_rng(part)
            shift = rng.uniform(-200, 200, 2)  # new objects each tenth: ids keep growing
            for d in chunk:
                tracker.step(Detections(boxes=d.boxes + np.r_[shift, shift], scores=d.scores,
                                        labels=d.labels, embeddings=d.embeddings))
            gc.collect()
            marks.append(tracemalloc.get_traced_memory()[0] / 2**20)
        tracemalloc.stop()
        rows.append((name, f"{frames:,}", " ".join(f"{m:.2f}" for m in marks),
                     f"{len(tracker.table)} alive, last id {int(tracker.table['ids'].max())}"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3, help="timed runs in each process")
    ap.add_argument("--rounds", type=int, default=2, help="processes per row and side")
    ap.add_argument("--kitti", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared/recordings/kitti")
    ap.add_argument("--kitti-repeats", type=int, default=20)
    ap.add_argument("--hour-frames", type=int, default=36_000)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--before", metavar="REV", default="",
                    help="also time the trackers of this git revision, side by side")
    ap.add_argument("--row", help=argparse.SUPPRESS)  # a child: time this row, print JSON
    ap.add_argument("--root", type=Path, help=argparse.SUPPRESS)  # a child: import from here
    args = ap.parse_args()
    if args.row:
        print("ROW " + json.dumps(time_row(args.row, args)))
        return
    fps = "frames/s CPU (wall)"
    head = ("tracker (2D: 30 detections/frame)",
            *((f"{args.before}: {fps}", f"now: {fps}", "now / before") if args.before
              else (fps,)), "goal", "vs boxmot")
    print(table(bench_speed(args), head))
    print()
    if not args.skip_memory:
        print(table(memory_hour(args.hour_frames),
                    ("tracker", "frames", "traced heap after each tenth (MiB)", "end")))


if __name__ == "__main__":
    main()
