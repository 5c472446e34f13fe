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
        [--kitti ../shared/recordings/kitti] [--hour-frames 36000]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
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


def bench_2d(n: int, repeats: int) -> list[tuple[str, ...]]:
    frames = synthetic(n)
    rows = []
    img = np.zeros((1080, 1920, 3), np.uint8)
    bm_frames = _boxmot_rows(frames)
    ours: dict[str, tuple[Callable[[], Any], float]] = {
        "SORT": (SortTracker, 3000.0),
        "OC-SORT": (lambda: OcSortTracker(OcSortParams(det_thresh=0.6)), 0.0),
        "ByteTrack": (lambda: ByteTracker(ByteTrackParams()), 3000.0),
        "DeepSORT (128-D)": (DeepSortTracker, 1000.0),
        "UKF-DeepSORT (128-D)": (lambda: DeepSortTracker(DeepSortParams(ukf=True,
                                                                        motion_iou=True)), 0.0),
    }
    rates = {}
    for name, (make, goal) in ours.items():
        use = frames if "UKF" not in name else frames[: max(50, n // 10)]
        wall, cpu = _rate(repeats, make, lambda t, d: t.step(d), use)
        rates[name] = cpu
        rows.append((name, f"{wall:,.0f}", f"{cpu:,.0f}", f">= {goal:,.0f}" if goal else "-",
                     ""))
    try:
        from boxmot.trackers.box.bytetrack.tracker import ByteTrack
        from boxmot.trackers.box.ocsort.tracker import OcSort
    except ImportError as err:
        rows.append(("boxmot", "not installed", "-", "-", str(err)))
        return rows
    refs = {
        "boxmot ByteTrack": (lambda: ByteTrack(track_thresh=0.5, track_buffer=30), "ByteTrack"),
        "boxmot OC-SORT": (lambda: OcSort(det_thresh=0.6), "OC-SORT"),
    }
    for name, (make, mine) in refs.items():
        wall, cpu = _rate(repeats, make, lambda t, d: t.update(d, img), bm_frames)
        rows.append((name, f"{wall:,.0f}", f"{cpu:,.0f}", "-",
                     f"{mine} here: x{rates[mine] / cpu:.1f} (CPU)"))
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
    rows = []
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
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--kitti", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared/recordings/kitti")
    ap.add_argument("--kitti-repeats", type=int, default=20)
    ap.add_argument("--hour-frames", type=int, default=36_000)
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args()
    print(table(bench_2d(args.frames, args.repeats),
                ("tracker (30 detections/frame)", "frames/s (wall)", "frames/s (CPU)", "goal",
                 "vs boxmot")))
    print()
    if args.kitti.is_dir():
        frames = kitti_3d(args.kitti) * args.kitti_repeats
        wall, cpu = _rate(args.repeats, Ab3dmotTracker, lambda t, d: t.step(d), frames)
        print(table([("AB3DMOT-style 3D, KITTI 0012", f"{wall:,.0f}", f"{cpu:,.0f}",
                      ">= 2,000")], ("tracker", "frames/s (wall)", "frames/s (CPU)", "goal")))
        print()
    if not args.skip_memory:
        print(table(memory_hour(args.hour_frames),
                    ("tracker", "frames", "traced heap after each tenth (MiB)", "end")))


if __name__ == "__main__":
    main()
