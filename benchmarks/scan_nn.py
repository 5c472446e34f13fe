"""Fused scans per second of each preset network on 2 CPU threads (not a test).

Batched: 256 scans × 360 beams per call; single: one scan per call. Paths: torch fp32
(``inference_mode``), torch bf16 autocast (batched), and the numpy export (single scan).
Weights are untrained (speed does not depend on them). Run: ``python benchmarks/scan_nn.py``.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from fusion.scan_nn import PRESETS, TrainedModel, build_model, make_features

BEAMS = 360


def rate(fn: object, scans_per_call: int, min_s: float = 1.0) -> float:
    call = fn  # type: ignore[assignment]
    call()  # type: ignore[operator]
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_s:
        call()  # type: ignore[operator]
        n += 1
    return n * scans_per_call / (time.perf_counter() - t0)


def main() -> None:
    torch.set_num_threads(2)
    torch.set_flush_denormal(True)
    rng = np.random.default_rng(0)
    print(f"{'preset':28s} {'batched fp32':>13s} {'batched bf16':>13s} {'single torch':>13s} "
          f"{'single numpy':>13s}   (scans/s, 2 threads)")  # fmt: skip
    for name, cfg in PRESETS.items():
        m = TrainedModel(config=cfg, model=build_model(cfg, seed=0).eval())
        big = {s: rng.uniform(0.2, 3.5, (256, BEAMS)).astype(np.float32) for s in cfg.inputs}
        one = {s: v[0] for s, v in big.items()}
        kw_big = {f"{s}_m": v for s, v in big.items()}
        kw_one = {f"{s}_m": v for s, v in one.items()}
        x_big = torch.from_numpy(make_features(cfg, **kw_big).reshape(-1, 2 * len(cfg.inputs)))

        def bf16(x: torch.Tensor = x_big, mod: TrainedModel = m) -> None:
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                mod.forward_normalised(x)

        npm = m.to_numpy()

        def single_np(
            mod: TrainedModel = m, kw: dict[str, np.ndarray] = kw_one, net: object = npm
        ) -> None:
            np.clip(net(make_features(mod.config, **kw)), 0, 1)  # type: ignore[operator]

        r_b = rate(lambda mod=m, kw=kw_big: mod.predict(**kw), 256)
        r_h = rate(bf16, 256)
        r_s = rate(lambda mod=m, kw=kw_one: mod.predict(**kw), 1)
        r_n = rate(single_np, 1)
        print(f"{name:28s} {r_b:13.0f} {r_h:13.0f} {r_s:13.0f} {r_n:13.0f}")


if __name__ == "__main__":
    main()
