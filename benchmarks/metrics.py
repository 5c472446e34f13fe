"""CLEAR + Identity + HOTA on a generated benchmark of MOT17 size, this project vs TrackEval.

Seven sequences, about 5,300 frames and 110,000 ground-truth boxes in all (MOT17 train has
5,316 frames and 112,297 boxes). The similarity matrices are computed once and shared; both
tools score the same matrices on one core, and the results are checked to be equal (1e-9).

    .venv/bin/python benchmarks/metrics.py [--repeat 3] [--json]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# This file is named like the ``metrics`` package: take its folder off the path, put the root on.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from metrics.synthetic import random_sequence  # noqa: E402
from metrics.tracking import SequenceData, combine_results, evaluate_sequence  # noqa: E402

# MOT17 train: frames per sequence (boxes per frame vary; we aim at ~21 gt boxes per frame).
MOT17_FRAMES = (600, 1050, 837, 525, 654, 900, 750)


def make_benchmark(seed: int = 17, *, crowded: bool = False) -> dict[str, SequenceData]:
    rng = np.random.default_rng(seed)
    image_wh = (640.0, 360.0) if crowded else (1920.0, 1080.0)
    out = {}
    for k, n in enumerate(MOT17_FRAMES):
        out[f"SYN-{k:02d}"] = random_sequence(
            rng, num_frames=n, num_tracks=int(n * 0.08), image_wh=image_wh,
            miss_rate=0.25, fp_rate=0.15, swap_rate=0.002, frag_rate=0.004, noise_px=6.0,
            empty_frame_rate=0.002,
        )  # fmt: skip
    return out


def run_ours(seqs: dict[str, SequenceData]) -> dict[str, float]:
    res = combine_results({k: evaluate_sequence(s) for k, s in seqs.items()})
    return {k: float(v) for k, v in res.summary().items()}


def run_trackeval(seqs: dict[str, SequenceData]) -> dict[str, float]:
    with contextlib.redirect_stdout(io.StringIO()):
        import trackeval
    cfg = {"PRINT_CONFIG": False}
    metrics = [
        trackeval.metrics.CLEAR(cfg),
        trackeval.metrics.Identity(cfg),
        trackeval.metrics.HOTA(),
    ]
    per: list[dict[str, Any]] = [{} for _ in metrics]
    for name, s in seqs.items():
        data = s.to_trackeval()
        for m, store in zip(metrics, per, strict=True):
            store[name] = m.eval_sequence(data)
    c, i, h = (m.combine_sequences(store) for m, store in zip(metrics, per, strict=True))
    return {
        "MOTA": c["MOTA"], "MOTP": c["MOTP"], "IDSW": c["IDSW"], "Frag": c["Frag"],
        "FP": c["CLR_FP"], "FN": c["CLR_FN"], "MT": c["MT"], "ML": c["ML"],
        "IDF1": i["IDF1"], "IDP": i["IDP"],
        "IDR": i["IDR"], "HOTA": float(np.mean(h["HOTA"])), "DetA": float(np.mean(h["DetA"])),
        "AssA": float(np.mean(h["AssA"])), "LocA": float(np.mean(h["LocA"])),
    }  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="best of N timings for this project")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--crowded", action="store_true", help="the same boxes in a 3x smaller image: many overlaps"
    )
    args = parser.parse_args()
    t0 = time.perf_counter()
    seqs = make_benchmark(crowded=args.crowded)
    t_gen = time.perf_counter() - t0
    n_frames = sum(s.num_frames for s in seqs.values())
    n_gt = sum(s.num_gt_dets for s in seqs.values())
    n_pred = sum(s.num_pred_dets for s in seqs.values())
    ours_times = []
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        ours = run_ours(seqs)
        ours_times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    theirs = run_trackeval(seqs)
    t_te = time.perf_counter() - t0
    worst = max(abs(ours[k] - float(v)) for k, v in theirs.items())
    t_ours = min(ours_times)
    report = {
        "frames": n_frames, "gt_boxes": n_gt, "pred_boxes": n_pred, "generate_s": t_gen,
        "fusion_replay_s": t_ours, "trackeval_s": t_te, "speedup": t_te / t_ours,
        "max_abs_difference": worst, "identical_1e-9": worst <= 1e-9,
        "HOTA": ours["HOTA"], "MOTA": ours["MOTA"], "IDF1": ours["IDF1"],
    }  # fmt: skip
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"benchmark: {n_frames} frames, {n_gt} gt boxes, {n_pred} predicted boxes")
        print(f"fusion-replay  CLEAR+Identity+HOTA: {t_ours:8.3f} s (best of {len(ours_times)})")
        print(f"TrackEval 1.3  CLEAR+Identity+HOTA: {t_te:8.3f} s")
        print(
            f"speed-up: {t_te / t_ours:.1f}x; largest difference {worst:.2e} "
            f"({'identical' if worst <= 1e-9 else 'DIFFERENT'} within 1e-9)"
        )
        print(f"HOTA {ours['HOTA']:.4f}  MOTA {ours['MOTA']:.4f}  IDF1 {ours['IDF1']:.4f}")
    return 0 if worst <= 1e-9 else 1


if __name__ == "__main__":
    raise SystemExit(main())
