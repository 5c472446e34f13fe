"""Calibration speed: a solve of 6 sensors × 30 board locations per method (goal: under 2 s on
one core), the camera board detector on the real 1936 × 1216 images (goal: under 50 ms) and the
LiDAR / depth-camera board detector on the rig simulator's clouds (goal: well under the
LiDAR's 100 ms period).

In-process rows: the solver and detectors alone, best of ``--repeat`` runs, wall and CPU (this
machine is shared: CPU time is what one core spends). The detections are the simulated rig's
(``fusion.calibration.synthetic``, default noise).

Whole-process rows: ``fusion-replay calibrate solve`` as a child process (start-up, reading,
solving, writing the folder), wall and the child's CPU: on a table of those 6 × 30 detections
and on the real 3-sensor × 29-location files of Domhof et al.'s example; with
``--reference-cmd``, Domhof et al.'s optimizer (GPL, never part of this project: run it from a
scratch folder) is timed on the same real files in the same run, and the ratio given. The
command is a template with ``{mode}`` (the tool's mode: 2 MCPE, 3 FCPE, 1 PSE known, 0 PSE
estimated), ``{out}``, ``{lidar}``, ``{camera}``, ``{radar}``; e.g. with the runner kept in
the scratch folder (see tests/fusion/test_calibration_reference.py)::

    .venv/bin/python benchmarks/calibration.py [--repeat 3] [--json] \
        [--reference-cmd "/work/scratch/calib/venv/bin/python /work/scratch/calib/run_ref.py \
         {mode} {out} --lidar {lidar} --camera {camera} --radar {radar}"] \
        [--reference-methods mcpe,fcpe,pse-known]

The tool's PSE with estimated covariances took 277.5 s on this machine (once, at its default
tolerance): it is left out of the default ``--reference-methods``.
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
import resource  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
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


ROOT = Path(__file__).resolve().parents[1]
FUSION_REPLAY = ROOT / ".venv" / "bin" / "fusion-replay"
TOOL_MODES = {"mcpe": 2, "fcpe": 3, "pse-known": 1, "pse": 0}
UNIT_SIGMAS = ["--sigma", "lidar1=1", "--sigma", "camera1=1", "--sigma", "radar1=1"]


def _process(argv: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of one child process (its exit status must be 0)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{shlex.join(argv)}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _best_process(repeat: int, argv: list[str]) -> tuple[float, float]:
    runs = [_process(argv) for _ in range(repeat)]
    return min(r[0] for r in runs), min(r[1] for r in runs)


def whole_process_rows(args: argparse.Namespace, tmp: Path, sim: Any) \
        -> tuple[list[tuple[str, ...]], dict[str, Any]]:
    """``calibrate solve`` as a process on the simulated table and the real files, and the
    reference tool on the real files when ``--reference-cmd`` is given."""
    from fusion.calibration.detections import write_detections

    rows: list[tuple[str, ...]] = []
    results: dict[str, Any] = {}
    table_path = write_detections(tmp / "sim6x30.parquet", sim.detections)
    known = ["--sigma", "lidar1=0.001", "--sigma", "depth1=0.002",
             *[a for i in range(1, 5) for a in ("--sigma", f"camera{i}=0.035")]]
    for method in ("mcpe", "fcpe", "pse-known", "pse"):
        argv = [str(FUSION_REPLAY), "calibrate", "solve", str(table_path), "--method", method,
                *(known if method == "pse-known" else []), "--out", str(tmp / f"sim_{method}")]
        wall, cpu = _best_process(args.repeat, argv)
        rows.append((f"process: calibrate solve {method}, 6 × 30 table", f"{wall:.2f}",
                     f"{cpu:.2f}", "2.0", "yes" if cpu < 2.0 else "NO", ""))
        results[f"process_sim_{method}"] = {"wall_s": wall, "cpu_s": cpu}
    if not SHARED.is_dir():
        return rows, results
    files = {"lidar": SHARED / "lidar.csv", "camera": SHARED / "camera.csv",
             "radar": SHARED / "radar.csv"}
    wanted = [m.strip() for m in args.reference_methods.split(",") if m.strip()]
    for method in ("mcpe", "fcpe", "pse-known", "pse"):
        argv = [str(FUSION_REPLAY), "calibrate", "solve", "--lidar", str(files["lidar"]),
                "--camera", str(files["camera"]), "--radar", str(files["radar"]),
                "--method", method, *(UNIT_SIGMAS if method == "pse-known" else []),
                "--out", str(tmp / f"real_{method}")]
        wall, cpu = _best_process(args.repeat, argv)
        results[f"process_real_{method}"] = {"wall_s": wall, "cpu_s": cpu}
        ratio = ""
        if args.reference_cmd and method in wanted:
            ref_argv = shlex.split(args.reference_cmd.format(
                mode=TOOL_MODES[method], out=tmp / f"tool_{method}.json",
                **{k: str(v) for k, v in files.items()}))
            ref_wall, ref_cpu = _process(ref_argv)  # once: minutes for FCPE and PSE
            rows.append((f"process: reference tool mode {TOOL_MODES[method]} ({method}), "
                         "real 3 × 29", f"{ref_wall:.2f}", f"{ref_cpu:.2f}", "-", "-", ""))
            results[f"tool_real_{method}"] = {"wall_s": ref_wall, "cpu_s": ref_cpu}
            ratio = f"{ref_cpu / cpu:.1f}× faster (CPU)"
        rows.append((f"process: calibrate solve {method}, real 3 × 29", f"{wall:.2f}",
                     f"{cpu:.2f}", "-", "-", ratio))
    return rows, results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--reference-cmd", default="",
                    help="Command template running Domhof et al.'s optimizer (see above).")
    ap.add_argument("--reference-methods", default="mcpe,fcpe,pse-known")
    ap.add_argument("--no-process", action="store_true", help="In-process rows only.")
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
    rows: list[tuple[str, ...]] = []
    results: dict[str, Any] = {}
    for method in ("mcpe", "fcpe", "pse-known", "pse"):
        options = SolveOptions(method=method, sigmas=sigmas)  # type: ignore[arg-type]
        wall, cpu = _best(args.repeat, lambda o=options: solve_extrinsics(sim.detections, o))
        rows.append((f"solve {method}, 6 sensors × 30 locations", f"{wall:.3f}", f"{cpu:.3f}",
                     "2.0", "yes" if cpu < 2.0 else "NO", ""))
        results[f"solve_{method}"] = {"wall_s": wall, "cpu_s": cpu}
    if SHARED.is_dir():
        real = real_detections(SHARED)
        for method in ("mcpe", "fcpe", "pse-known"):
            options = SolveOptions(method=method,  # type: ignore[arg-type]
                                   sigmas={"lidar1": 1.0, "camera1": 1.0, "radar1": 1.0})
            wall, cpu = _best(args.repeat, lambda o=options: solve_extrinsics(real, o))
            rows.append((f"solve {method}, real 3 sensors × 29 (radar FOV)", f"{wall:.3f}",
                         f"{cpu:.3f}", "-", "-", ""))
            results[f"real_{method}"] = {"wall_s": wall, "cpu_s": cpu}
        for i in (1, 2):
            image = cv2.imread(str(SHARED / f"mono_example_image{i}.png"))
            detect_circles(image)
            wall, cpu = _best(max(args.repeat, 5), lambda im=image: detect_circles(im))
            rows.append((f"detect circles, real image {i} (1936 × 1216)", f"{wall * 1000:.1f} ms",
                         f"{cpu * 1000:.1f} ms", "50 ms", "yes" if cpu < 0.05 else "NO", ""))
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
                 "yes" if cpu / 16 < 0.1 else "NO", ""))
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
                 "200 ms", "yes" if cpu / len(clouds) < 0.2 else "NO", ""))
    results["detect_depth_cloud"] = {"wall_s": wall / len(clouds), "cpu_s": cpu / len(clouds)}
    if not args.no_process:
        with tempfile.TemporaryDirectory() as tmp:
            more_rows, more = whole_process_rows(args, Path(tmp), sim)
        rows += more_rows
        results.update(more)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(table(rows, ("what", "wall (s)", "cpu (s)", "goal", "met", "vs reference")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
