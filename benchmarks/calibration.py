"""Calibration speed: a solve of 6 sensors × 30 board locations per method (goal: under 2 s on
one core), the camera board detector on the real 1936 × 1216 images (goal: under 50 ms) and the
LiDAR / depth-camera board detector on the rig simulator's clouds (goal: well under the
LiDAR's 100 ms period).

The detections are the simulated rig's (``fusion.calibration.synthetic``, default noise); times
are the best of ``--repeat`` runs, wall and CPU (this machine is shared: CPU time is what one
core spends). Domhof et al.'s optimizer on the real 3-sensor × 29-location files took, on this
machine (run from a scratch folder, see tests/fusion/test_calibration_reference.py): MCPE
0.1 s, FCPE 11.2 s, PSE (known) 65.9 s, PSE (estimated) 277.5 s at its default tolerance.

    .venv/bin/python benchmarks/calibration.py [--repeat 3] [--json]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

from benchmarks._common import table  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared" / "recordings" / "calibration" / \
    "tudelft_example"


def _best(repeat: int, func: Callable[[], Any]) -> tuple[float, float]:
    wall, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        func()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    import cv2
    import numpy as np

    from fusion.calibration.image import detect_circles
    from fusion.calibration.real import real_detections
    from fusion.calibration.solver import SolveOptions, solve_extrinsics
    from fusion.calibration.synthetic import simulated_detections
    from replay.simulate.rig import rig_world

    cv2.setNumThreads(1)
    sim = simulated_detections(rig_world(seed=0, locations=30), seed=1)
    sigmas = {"lidar1": 0.001, "depth1": 0.002, **{f"camera{i}": 0.035 for i in range(1, 5)}}
    rows = []
    results: dict[str, Any] = {}
    for method in ("mcpe", "fcpe", "pse-known", "pse"):
        options = SolveOptions(method=method, sigmas=sigmas)  # type: ignore[arg-type]
        wall, cpu = _best(args.repeat, lambda o=options: solve_extrinsics(sim.detections, o))
        rows.append((f"solve {method}, 6 sensors × 30 locations", f"{wall:.3f}", f"{cpu:.3f}",
                     "2.0", "yes" if cpu < 2.0 else "NO"))
        results[f"solve_{method}"] = {"wall_s": wall, "cpu_s": cpu}
    if SHARED.is_dir():
        real = real_detections(SHARED)
        for method in ("mcpe", "fcpe", "pse-known"):
            options = SolveOptions(method=method,  # type: ignore[arg-type]
                                   sigmas={"lidar1": 1.0, "camera1": 1.0, "radar1": 1.0})
            wall, cpu = _best(args.repeat, lambda o=options: solve_extrinsics(real, o))
            rows.append((f"solve {method}, real 3 sensors × 29 (radar FOV)", f"{wall:.3f}",
                         f"{cpu:.3f}", "-", "-"))
            results[f"real_{method}"] = {"wall_s": wall, "cpu_s": cpu}
        for i in (1, 2):
            image = cv2.imread(str(SHARED / f"mono_example_image{i}.png"))
            detect_circles(image)
            wall, cpu = _best(max(args.repeat, 5), lambda im=image: detect_circles(im))
            rows.append((f"detect circles, real image {i} (1936 × 1216)", f"{wall * 1000:.1f} ms",
                         f"{cpu * 1000:.1f} ms", "50 ms", "yes" if cpu < 0.05 else "NO"))
            results[f"detect_image{i}"] = {"wall_s": wall, "cpu_s": cpu}
    from fusion.calibration.cloud import detect_board_in_cloud
    from replay.simulate.rig_render import DEPTH_SHAPE, depth_cloud, lidar_scan

    world = rig_world(seed=0, locations=16)
    rng = np.random.default_rng(3)
    scans = [lidar_scan(world, world.boards[i], rng) for i in range(16)]
    up = np.array([0.0, 0.0, 1.0])

    def lidar() -> None:
        for pts, _intensity, ring in scans:
            detect_board_in_cloud(pts, lines=ring.astype(np.int64),
                                  order=np.arctan2(pts[:, 1], pts[:, 0]), up=up)

    lidar()
    wall, cpu = _best(args.repeat, lidar)
    rows.append(("detect board, VLP-16 scan (per scan, 16 locations)",
                 f"{wall / 16 * 1000:.1f} ms", f"{cpu / 16 * 1000:.1f} ms", "100 ms",
                 "yes" if cpu / 16 < 0.1 else "NO"))
    results["detect_lidar_scan"] = {"wall_s": wall / 16, "cpu_s": cpu / 16}
    h, w = DEPTH_SHAPE
    clouds = [depth_cloud(world, world.boards[i], rng).reshape(-1, 3) for i in range(16)
              if world.depth_sees(i)]
    lines, cols = np.repeat(np.arange(h), w), np.tile(np.arange(w, dtype=np.float64), h)
    down = np.array([0.0, -1.0, 0.0])

    def depth() -> None:
        for cloud in clouds:
            detect_board_in_cloud(cloud, lines=lines, order=cols, up=down)

    wall, cpu = _best(args.repeat, depth)
    rows.append((f"detect board, depth cloud {w} × {h} (per cloud)",
                 f"{wall / len(clouds) * 1000:.1f} ms", f"{cpu / len(clouds) * 1000:.1f} ms",
                 "200 ms", "yes" if cpu / len(clouds) < 0.2 else "NO"))
    results["detect_depth_cloud"] = {"wall_s": wall / len(clouds), "cpu_s": cpu / len(clouds)}
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(table(rows, ("what", "wall (s)", "cpu (s)", "goal", "met")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
