"""Driving fusion speed on KITTI object frame 000000 (115,384 points), one core.

Rows (best of ``--repeats``; the machines are shared and noisy):

* projection + low level: ``project_points`` + ``depth_in_box`` (mean, and nearest mode) on the
  decoded messages, beside the devkit-style reference (``P2 · R0_rect · Tr_velo_to_cam`` as one
  ``(N, 4) @ (4, 4) @ (4, 3)`` product, in-image mask, mean depth in the box); goal ≥ 200
  frames/s;
* mid level: ``ground_removal`` (RANSAC) + ``clusters`` (DBSCAN in the camera's view on 0.15 m
  voxels) + ``box_match``; goal ≥ 10 frames/s (the LiDAR's rate); a row for DBSCAN on the whole
  ground-removed cloud (the study's setting) for comparison;
* D–S fusion: ``fusion.evidence`` on 100,000 random camera/LiDAR pairs over 3 classes, per rule,
  beside py-dempster-shafer (the test-only reference, on 2,000 pairs) with the ratio; goal
  ≥ 100,000 pairs/s;
* whole pipeline: the Runner over a recording of 20 copies of the frame (read, decode, TF,
  projection, low and mid level), frames/s;
* the driving simulator (:func:`bench_simulator`): whole ``simulate_driving`` calls writing a
  60 s day and night drive (seed 0, default 5 Hz images; day also at 10 Hz), CPU and wall
  seconds and file size; goal < 10 s for the day drive.

    .venv/bin/python benchmarks/driving.py [--repeats 5] [--kitti ../shared/recordings/kitti]
        [--sim-duration-s 60] [--no-simulator] [--simulator-only]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_KITTI = ROOT.parent / "shared" / "recordings" / "kitti"
Row = tuple[str, ...]


def per_second(repeats: int, count: int, func: Callable[[], Any]) -> float:
    """Items per second of ``func`` (which handles ``count`` items): the best of ``repeats``
    runs by this process's CPU time (one thread: one core's time, however busy the shared
    machine is); the wall-clock rate is printed in a column beside it."""
    func()  # warm (imports, caches)
    best_cpu = best_wall = float("inf")
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        func()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    WALL.append(count / best_wall)
    return count / max(best_cpu, 1e-9)


WALL: list[float] = []
"""Wall-clock rates of the :func:`per_second` calls, in call order."""


def _frame(messages: dict[str, Any], tf: Any, **inputs: Any) -> Any:
    from replay.module import ModuleFrame

    bound = {k: messages[v] if isinstance(v, str) else v for k, v in inputs.items()}
    return ModuleFrame(index=0, stamp_ns=messages["/lidar/points"].stamp_ns, inputs=bound, tf=tf)


def load_frame(recording: Path) -> tuple[dict[str, Any], Any]:
    from replay.sources import open_recording
    from replay.tf import TransformBuffer

    with open_recording([recording]) as rec:
        messages = {m.topic: m for m in rec.messages()}
    tf = TransformBuffer()
    tf.feed(messages["/tf_static"], static=True)
    return messages, tf


def bench_low_level(messages: dict[str, Any], tf: Any, repeats: int) -> list[Row]:
    from fusion.low_level import DepthInBoxModule, DepthInBoxParams
    from fusion.projection import ProjectPointsModule, camera_model_of

    project = ProjectPointsModule()
    frame = _frame(messages, tf, points="/lidar/points", camera_info="/camera/camera_info",
                   image="/camera/image/compressed")
    rows = []
    for stat in ("mean", "nearest_mode"):
        low = DepthInBoxModule(DepthInBoxParams(statistic=stat))

        def ours(low: DepthInBoxModule = low) -> Any:
            pts = project.step(frame)["points"]
            return low.step(_frame(messages, tf, points=pts, boxes="/ground_truth/detections",
                                   camera_info="/camera/camera_info"))
        rate = per_second(repeats * 20, 1, ours)
        rows.append((f"projection + low level ({stat})", f"{rate:,.0f} frames/s",
                     f"{WALL[-1]:,.0f}", "≥ 200", "ok" if rate >= 200 else "MISSED"))
    # the devkit-style reference: dense matrix products on the whole cloud
    camera = camera_model_of(messages["/camera/camera_info"])
    pose = tf.lookup("camera", "lidar", frame.stamp_ns).matrix
    box = messages["/ground_truth/detections"].data.boxes_xyxy()[0]
    cloud = messages["/lidar/points"].data

    def reference() -> float:
        xyz = cloud.xyz()
        rect = np.c_[xyz, np.ones(len(xyz), np.float32)] @ pose.T.astype(np.float32)
        uvw = rect @ camera.p.T.astype(np.float32)  # type: ignore[union-attr]
        uv = uvw[:, :2] / uvw[:, 2:]
        ok = ((rect[:, 2] > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width_px)
              & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height_px))
        inside = ok & (uv[:, 0] >= box[0]) & (uv[:, 0] < box[2]) & (uv[:, 1] >= box[1]) \
            & (uv[:, 1] < box[3])
        return float(rect[inside, 2].mean())
    ref = per_second(repeats * 20, 1, reference)
    rows.append(("  reference: devkit matrix products + mean", f"{ref:,.0f} frames/s",
                 f"{WALL[-1]:,.0f}", "", ""))
    return rows


def bench_mid_level(messages: dict[str, Any], tf: Any, repeats: int) -> list[Row]:
    from fusion.box_match import BoxMatchModule, BoxMatchParams
    from fusion.clusters import ClustersModule, ClustersParams, GroundRemovalModule

    ground = GroundRemovalModule()
    match = BoxMatchModule(BoxMatchParams(rule="centre_in_box"))
    rows = []
    for label, params, goal in (
            ("mid level (RANSAC + DBSCAN in view, 0.15 m voxels + match)",
             ClustersParams(fov_only=True, voxel_m=0.15), 10.0),
            ("  DBSCAN on the whole ground-removed cloud (study)", ClustersParams(), 0.0)):
        clusters = ClustersModule(params)

        def mid(clusters: ClustersModule = clusters) -> Any:
            rest = ground.step(_frame(messages, tf, points="/lidar/points"))["points"]
            boxes = clusters.step(_frame(messages, tf, points=rest,
                                         camera_info="/camera/camera_info"))["boxes"]
            return match.step(_frame(messages, tf, camera="/ground_truth/detections",
                                     objects=boxes, camera_info="/camera/camera_info"))
        rate = per_second(repeats if goal else 1, 1, mid)
        rows.append((label, f"{rate:,.1f} frames/s", f"{WALL[-1]:,.1f}",
                     f"≥ {goal:g}" if goal else "",
                     ("ok" if rate >= goal else "MISSED") if goal else ""))
    return rows


def bench_ds(repeats: int) -> list[Row]:
    from pyds import MassFunction

    from fusion import evidence as ev

    rng = np.random.default_rng(0)
    n, classes = 100_000, 3
    a = rng.dirichlet(np.ones(classes + 1), size=n)
    b = rng.dirichlet(np.ones(classes + 1), size=n)
    rows = []
    for rule in ev.RULES:
        rate = per_second(repeats, n, lambda rule=rule: ev.combine(a, b, rule=rule))
        rows.append((f"D–S {rule} (vectorised)", f"{rate:,.0f} pairs/s", f"{WALL[-1]:,.0f}",
                     "≥ 100,000", "ok" if rate >= 100_000 else "MISSED"))
    names = "cpb"
    m = 2_000

    def masses(row: np.ndarray) -> MassFunction:
        d = {names[i]: float(v) for i, v in enumerate(row[:-1])}
        d[names] = float(row[-1])
        return MassFunction(d)
    pa, pb = [masses(r) for r in a[:m]], [masses(r) for r in b[:m]]

    def reference() -> None:
        for x, y in zip(pa, pb, strict=True):
            x.combine_conjunctive(y)
    ref = per_second(1, m, reference)
    ours = float(rows[0][1].split()[0].replace(",", ""))
    rows.append(("  reference: py-dempster-shafer 0.7, Dempster", f"{ref:,.0f} pairs/s",
                 f"{WALL[-1]:,.0f}", f"ours ×{ours / ref:,.0f}", ""))
    return rows


def bench_pipeline(kitti: Path, tmp: Path, frames: int) -> list[Row]:
    from replay.config import pipeline_from_dict
    from replay.convert.kitti import kitti_to_mcap
    from replay.runner import Runner

    recording = tmp / "repeat.mcap"
    kitti_to_mcap(root=kitti / "object" / "training", out_path=recording,
                  frames=["000000"] * frames)
    info = {"points": "points", "camera_info": "info"}
    doc = {
        "pipeline": {"name": "bench", "recordings": [str(recording)], "driver": "points"},
        "sync": {"policy": "nearest", "max_diff_ms": 50},
        "streams": {"points": {"topic": "/lidar/points"}, "info": {"topic": "/camera/camera_info"},
                    "boxes": {"topic": "/ground_truth/detections"}},
        "tf": {"topics": ["/tf_static", "/tf"]},
        "modules": [
            {"name": "project", "type": "project_points", "inputs": info},
            {"name": "low", "type": "depth_in_box", "params": {"statistic": "nearest_mode"},
             "inputs": {"points": "project.points", "boxes": "boxes", "camera_info": "info"}},
            {"name": "ground", "type": "ground_removal", "inputs": {"points": "points"}},
            {"name": "clusters", "type": "clusters", "params": {"fov_only": True, "voxel_m": 0.15},
             "inputs": {"points": "ground.points", "camera_info": "info"}},
            {"name": "mid", "type": "box_match", "params": {"rule": "centre_in_box"},
             "inputs": {"camera": "boxes", "objects": "clusters.boxes", "camera_info": "info"}},
        ],
    }
    config = pipeline_from_dict(doc, source="bench")
    c0, t0 = time.process_time(), time.perf_counter()
    with Runner(config) as runner:
        summary = runner.run()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return [(f"whole pipeline, Runner, {frames} frames (read … mid level)",
             f"{summary.frames / cpu:,.1f} frames/s", f"{summary.frames / wall:,.1f}", "", "")]


def bench_simulator(*, duration_s: float = 60.0, tmp: Path | None = None) -> list[Row]:
    """Rows for ``simulate_driving``: a ``duration_s`` day and night drive (seed 0) at the
    default image rate and the day drive at 10 Hz images; CPU seconds of this process (one
    thread), wall seconds and file size. Each drive is written once (a run takes seconds)."""
    from replay.simulate.driving import simulate_driving

    rows: list[Row] = []
    with tempfile.TemporaryDirectory(dir=tmp) as folder:
        for scene, image_hz in (("day", 5), ("night", 5), ("day", 10)):
            out = Path(folder) / f"{scene}_{image_hz}.mcap"
            c0, t0 = time.process_time(), time.perf_counter()
            s = simulate_driving(scene=scene, seed=0, duration_s=duration_s, out=out,
                                 image_hz=image_hz)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            goal = "< 10 s" if (scene, image_hz) == ("day", 5) and duration_s == 60.0 else ""
            rows.append((f"simulator: {duration_s:g} s {scene} drive, {image_hz} Hz images",
                         f"{cpu:.1f} s", f"{wall:.1f} s", goal,
                         f"{s.size_bytes / 1e6:.0f} MB, {s.actors} actors"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--kitti", type=Path, default=DEFAULT_KITTI)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--sim-duration-s", type=float, default=60.0)
    ap.add_argument("--no-simulator", action="store_true", help="Skip the simulator rows.")
    ap.add_argument("--simulator-only", action="store_true", help="Only the simulator rows.")
    args = ap.parse_args()
    if args.simulator_only:
        print("driving simulator, one thread; CPU seconds of this process, wall beside")
        print(table(bench_simulator(duration_s=args.sim_duration_s),
                    ("what", "CPU", "wall", "goal", "")))
        return
    from replay.convert.kitti import kitti_to_mcap

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        recording = tmp / "000000.mcap"
        kitti_to_mcap(root=args.kitti / "object" / "training", out_path=recording,
                      frames=["000000"])
        messages, tf = load_frame(recording)
        n = messages["/lidar/points"].data.width
        rows = [*bench_low_level(messages, tf, args.repeats),
                *bench_mid_level(messages, tf, args.repeats),
                *bench_ds(args.repeats),
                *bench_pipeline(args.kitti, tmp, args.frames)]
        if not args.no_simulator:
            rows += bench_simulator(duration_s=args.sim_duration_s, tmp=tmp)
    print(f"KITTI object 000000: {n:,} points; one thread (OMP/OPENBLAS threads 1); rates by "
          "CPU time (best of runs), wall-clock beside")
    print(table(rows, ("what", "rate (CPU)", "wall", "goal", "")))


if __name__ == "__main__":
    main()
