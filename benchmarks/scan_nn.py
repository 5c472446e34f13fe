"""Fused scans per second of each network on 2 CPU threads (a benchmark, not a test).

Each network runs as the demo runs it, end to end from raw scans (:meth:`TrainedModel.fuse`:
the derived inputs ``cone_min``/``ratio`` and the neighbour context are computed, then the
network is evaluated only on its beams — the fusion FoV, 49 beams for LiDAR-Sonar, the camera's
85 beams for LiDAR-Camera-Sonar; the LiDAR passes through elsewhere), and for reference on all
360 beams. Columns (scans/s, the best of ``REPEATS`` timings of at least ``MIN_S`` each):

* ``batched fp32`` — ``fuse`` on ``BATCH`` scans per call;
* ``batched bf16`` — the network alone under bf16 autocast on the same batch's features;
* ``net fp32`` — the network alone, fp32, same batch (what ``fuse`` adds is the difference);
* ``single torch`` — ``fuse`` on one scan per call;
* ``single numpy`` — one scan: :func:`fusion.scan_nn.scan_inputs`, features, the numpy MLP.

A network that takes ``sonar_map`` (the default LiDAR-Sonar) also runs the stateful sonar
evidence grid once per scan; its rate is the last row (per-scan costs add: 1/total = 1/net +
1/grid). Weights are untrained (speed does not depend on them).
Run: ``python benchmarks/scan_nn.py`` (the study's robot fused at 0.2 Hz; our goal: >= 500
scans/s for the study's 50 x 80 network on its 85 beams, batched, 2 threads).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import torch

from fusion.scan_nn import (
    PRESETS,
    NNConfig,
    TrainedModel,
    build_model,
    make_features,
    scan_inputs,
)
from fusion.sonar import sonar_to_beams

BATCH = 256
REPEATS = 3
MIN_S = 0.4
ANGLES = np.deg2rad(np.arange(360.0))
SONARS = (((0.149, 0.08), 0.17), ((0.149, -0.08), -0.17))  # TurtleBot3 mounts in base_scan
CONE = np.abs(np.angle(np.exp(1j * ANGLES))) <= math.radians(24.7)  # 49 beams
CAMERA = np.abs(np.angle(np.exp(1j * ANGLES))) <= 0.75  # 85 beams


def rate(fn: Callable[[], object], scans_per_call: int) -> float:
    """Best scans/s over ``REPEATS`` timings."""
    fn()
    best = 0.0
    for _ in range(REPEATS):
        n, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < MIN_S:
            fn()
            n += 1
        best = max(best, n * scans_per_call / elapsed)
    return best


def scans(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    lidar = rng.uniform(0.2, 3.5, (n, 360)).astype(np.float32)
    lidar[rng.random(lidar.shape) < 0.1] = 0.0
    camera = np.where(CAMERA, rng.uniform(0.3, 4.0, (n, 360)), np.nan).astype(np.float32)
    sb = np.stack(
        [
            np.stack(
                [
                    sonar_to_beams(
                        float(r),
                        angles_rad=ANGLES,
                        sonar_xy_in_lidar_m=xy,
                        sonar_yaw_in_lidar_rad=yaw,
                        fov_rad=math.radians(30),
                    )
                    for r in rng.uniform(0.2, 3.5, n)
                ]
            )
            for xy, yaw in SONARS
        ],
        axis=1,
    ).astype(np.float32)
    # the sonar_map ranges a stateful grid would give (their cost is the "sonar_map grid" row)
    smap = np.where(rng.random((n, 360)) < 0.3, rng.uniform(0.2, 3.5, (n, 360)), np.inf)
    return {"lidar_m": lidar, "camera_m": camera, "sonar_beams_m": sb,
            "sonar_map_m": smap.astype(np.float32)}  # fmt: skip


def grid_rate() -> float:
    """Scans/s of the sonar evidence grid alone: both sonars' readings, the cast along the 360
    beams and the LiDAR scan, as a ``sonar_map`` network's module does once per scan."""
    from fusion.sonar_map import SonarEvidenceMap, SonarPose

    rng = np.random.default_rng(1)
    grid = SonarEvidenceMap()
    sonars = [SonarPose(xy_m=xy, yaw_rad=yaw, fov_rad=math.radians(30)) for xy, yaw in SONARS]
    lidar = rng.uniform(0.2, 3.5, 360)
    k = [0]

    def step() -> None:
        pose = (0.01 * k[0], 0.0, 0.002 * k[0])
        k[0] += 1
        for m in sonars:
            grid.update_sonar(float(rng.uniform(0.3, 3.0)), pose_xyyaw=pose, sonar=m)
        grid.cast(angles_rad=ANGLES, pose_xyyaw=pose)
        grid.update_lidar(lidar, angles_rad=ANGLES, pose_xyyaw=pose)

    return rate(step, 1)


def row(
    cfg: NNConfig, mask: np.ndarray, big: dict[str, np.ndarray], one: dict[str, np.ndarray]
) -> tuple[float, ...]:
    """The five rates of one network on the ``mask`` beams."""
    m = TrainedModel(config=cfg, model=build_model(cfg, seed=0).eval())
    npm = m.to_numpy()
    xy = [s[0] for s in SONARS]
    inp = scan_inputs(cfg, **big, angles_rad=ANGLES, sonar_xy_m=xy)
    sel = {k: (v[:, mask] if v.ndim == 2 else v[:, mask, :]) for k, v in inp.items()}
    feats = make_features(cfg, **{k: v for k, v in sel.items() if k != "angles_rad"})
    x = torch.from_numpy(feats.reshape(-1, feats.shape[-1]))

    def batched() -> None:
        m.fuse(**big, angles_rad=ANGLES, fov_mask=mask, sonar_xy_m=xy)

    def single() -> None:
        m.fuse(**one, angles_rad=ANGLES, fov_mask=mask, sonar_xy_m=xy)

    def net() -> None:
        with torch.inference_mode():
            m.forward_normalised(x)

    def bf16() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            m.forward_normalised(x)

    def single_np() -> None:
        d = scan_inputs(cfg, **one, angles_rad=ANGLES, sonar_xy_m=xy)
        s = {k: (v[mask] if v.ndim == 1 else v[mask, :]) for k, v in d.items()}
        s.pop("angles_rad", None)
        np.clip(npm(make_features(cfg, **s)), 0, 1)

    return (rate(batched, BATCH), rate(bf16, BATCH), rate(net, BATCH), rate(single, 1),
            rate(single_np, 1))  # fmt: skip


def main() -> None:
    torch.set_num_threads(2)
    torch.set_flush_denormal(True)
    rng = np.random.default_rng(0)
    big = scans(rng, BATCH)
    one = {k: v[0] for k, v in scans(rng, 1).items()}
    head = ("network", "beams", "batched fp32", "batched bf16", "net fp32", "single torch",
            "single numpy")  # fmt: skip
    print("  ".join(f"{h:>12s}" if i else f"{h:26s}" for i, h in enumerate(head)),
          f"  (scans/s, 2 threads, best of {REPEATS})")  # fmt: skip
    for name, cfg in PRESETS.items():
        own = CAMERA if "camera" in cfg.inputs else CONE
        for mask in (own, np.ones(360, dtype=bool)):
            rates = row(cfg, mask, big, one)
            print(f"{name:26s}  {int(mask.sum()):12d}  "
                  + "  ".join(f"{r:12.0f}" for r in rates), flush=True)  # fmt: skip
    print(f"{'sonar_map grid (per scan)':26s}  {360:12d}  {grid_rate():12.0f}   (the stateful "
          "grid a sonar_map network adds per scan; the rows above take its ranges as given)")


if __name__ == "__main__":
    main()
