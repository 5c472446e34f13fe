"""Fused scans per second of each network on 2 CPU threads (a benchmark, not a test).

Each network is evaluated as the demo runs it: only on its beams (the fusion FoV: 49 beams for
LiDAR-Sonar, the camera's 85 beams for LiDAR-Camera-Sonar; the LiDAR passes through elsewhere,
:meth:`fusion.scan_nn.TrainedModel.fuse`), and for reference on all 360 beams. Batched: 256 scans
per call; single: one scan per call. Paths: torch fp32 (``inference_mode``), torch bf16 autocast
(batched), numpy (single scan). Weights are untrained (speed does not depend on them).
Run: ``python benchmarks/scan_nn.py`` (the study's robot fused at 0.2 Hz; goal ≥ 500 scans/s for
the 50 × 80 network).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch

from fusion.scan_nn import PRESETS, TrainedModel, build_model, make_features

BEAMS = {"lidar-sonar": 49, "lidar-camera-sonar": 85, "study-lidar-sonar": 49,
         "study-lidar-camera-sonar": 85}  # fmt: skip


def rate(fn: Callable[[], object], scans_per_call: int, min_s: float = 1.0) -> float:
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_s:
        fn()
        n += 1
    return n * scans_per_call / (time.perf_counter() - t0)


def main() -> None:
    torch.set_num_threads(2)
    torch.set_flush_denormal(True)
    rng = np.random.default_rng(0)
    head = ("network", "beams", "batched fp32", "batched bf16", "single torch", "single numpy")
    print("  ".join(f"{h:>13s}" if i else f"{h:26s}" for i, h in enumerate(head)),
          "  (scans/s, 2 threads)")  # fmt: skip
    for name, cfg in PRESETS.items():
        m = TrainedModel(config=cfg, model=build_model(cfg, seed=0).eval())
        for beams in (BEAMS[name], 360):
            big = {s: rng.uniform(0.2, 3.5, (256, beams)).astype(np.float32) for s in cfg.inputs}
            kw_big = {f"{s}_m": v for s, v in big.items()}
            kw_one = {f"{s}_m": v[0] for s, v in big.items()}
            feats = make_features(cfg, **kw_big)
            x_big = torch.from_numpy(feats.reshape(-1, feats.shape[-1]))
            npm = m.to_numpy()

            def bf16(x: torch.Tensor = x_big, mod: TrainedModel = m) -> None:
                with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                    mod.forward_normalised(x)

            def single_np(
                mod: TrainedModel = m, kw: dict[str, np.ndarray] = kw_one, net: object = npm
            ) -> None:
                np.clip(net(make_features(mod.config, **kw)), 0, 1)  # type: ignore[operator]

            def batched(mod: TrainedModel = m, kw: dict[str, np.ndarray] = kw_big) -> None:
                mod.predict(**kw)

            def single(mod: TrainedModel = m, kw: dict[str, np.ndarray] = kw_one) -> None:
                mod.predict(**kw)

            r_b = rate(batched, 256)
            r_h = rate(bf16, 256)
            r_s = rate(single, 1)
            r_n = rate(single_np, 1)
            print(f"{name:26s}  {beams:13d}  {r_b:13.0f}  {r_h:13.0f}  {r_s:13.0f}  {r_n:13.0f}",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
