"""MCPE, FCPE, PSE (known and estimated covariances) on the simulated six-sensor rig: each
method's rotation and translation error against the truth, per sensor, over several seeds, as a
Markdown table.

    .venv/bin/python examples/calibration/compare_methods.py --seeds 5 --out out/calib_compare.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from fusion.calibration.result import calibration_of, pose_errors
from fusion.calibration.solver import SolveOptions, solve_extrinsics
from fusion.calibration.synthetic import DEFAULT_NOISE, simulated_detections
from metrics.calibration import CalibrationScore, SensorError, methods_summary
from metrics.report.tables import markdown_table
from replay.simulate.rig import rig_world

METHODS = ("mcpe", "fcpe", "pse-known", "pse")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--locations", type=int, default=30)
    ap.add_argument("--scale", type=float, default=1.0, help="Multiply the default noise.")
    ap.add_argument("--path", choices=("sweep", "random"), default="sweep",
                    help="The board's path (simulate rig --path).")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    noise = {k: v * args.scale for k, v in DEFAULT_NOISE.items()}
    sigmas = {"lidar1": noise["lidar"], "depth1": noise["depth"] + noise["depth_range"] * 16,
              **{f"camera{i}": noise["pixels"] for i in range(1, 5)}}
    errors: dict[str, list[SensorError]] = {m: [] for m in METHODS}
    px: dict[str, dict[str, float]] = {m: {} for m in METHODS}
    wall: dict[str, float] = dict.fromkeys(METHODS, 0.0)
    for seed in range(args.seeds):
        world = rig_world(seed=seed, locations=args.locations, path=args.path)
        sim = simulated_detections(world, seed=seed + 100, noise=noise)
        for m in METHODS:
            sol = solve_extrinsics(sim.detections, SolveOptions(
                method=m, sigmas=sigmas))  # type: ignore[arg-type]
            calib = calibration_of(sol, sim.detections)
            for name, e in pose_errors(calib, sim.truth).items():
                errors[m].append(SensorError(name=f"{name}#{seed}", frame_id=name,
                                             rotation_deg=e.rotation_deg,
                                             translation_mm=e.translation_mm))
            px[m].update({f"{k}#{seed}": v for k, v in calib.reprojection_px.items()})
            wall[m] += sol.wall_s / args.seeds
    scores = [CalibrationScore(method=m, reference="lidar1", sensors=tuple(errors[m]),
                               reprojection_px=px[m], rmse_m={}, wall_s=wall[m])
              for m in METHODS]
    text = (f"Simulated rig ({args.path} path), {args.locations} locations, {args.seeds} seeds, "
            f"noise × {args.scale:g} (LiDAR {noise['lidar'] * 1000:.1f} mm across rays, "
            f"{noise['lidar_range'] * 1000:.1f} mm along; {noise['pixels']:.3f} px); errors of "
            "the 5 sensors against the truth, reference lidar1.\n\n"
            + markdown_table(methods_summary(scores, scope=f"{args.seeds} seeds")))
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
