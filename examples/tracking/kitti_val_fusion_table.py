"""Per-class MOTA / HOTA / IDF1 of the kitti_val_fusion.toml strategies over the split (TrackEval's
combination of the sequences), 95 % intervals resampling sequences (not frames), the paired
difference UKF-DeepSORT − DeepSORT on the same resampled sequences, and where each source finds
the ground truth: recall per occlusion level and per distance bin (:mod:`metrics.kitti_bins`),
with the paired difference fused − camera per bin. Reads a `compare` folder's KITTI result files
(tracks-mot.kitti.txt).

    .venv/bin/python examples/tracking/kitti_val_fusion_table.py out/kitti-val/fusion \
        ../shared/recordings/kitti/tracking/training/label_02 --resamples 1000
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from metrics.kitti import KittiLabels, load_kitti_sequence, read_kitti_labels
from metrics.kitti_bins import (
    DISTANCE_BINS_M,
    OCCLUSION_BINS,
    BinCounts,
    bin_of_truth,
    clear_by_bin,
    kept_truth,
    pool_bins,
)
from metrics.tracking import TrackingResult, combine_results, evaluate_sequence

KEYS = ("MOTA", "HOTA", "IDF1")
CLASSES = ("car", "pedestrian")
SOURCES = ("cam", "lidar", "lidar50", "ds", "ds50")
TRACKERS = ("sort", "bytetrack", "ocsort", "deepsort", "ukf_deepsort")
BINS = (*OCCLUSION_BINS, *DISTANCE_BINS_M)


def _split(strategy: str) -> tuple[str, str]:
    src, _, trk = strategy.partition("_")
    return src, trk


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("compare_dir", type=Path)
    ap.add_argument("labels", type=Path)
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    per: dict[tuple[str, str], dict[str, TrackingResult]] = {}
    bins: dict[tuple[str, str], dict[str, dict[str, BinCounts]]] = {}
    labels_cache: dict[str, KittiLabels] = {}
    for res in sorted(args.compare_dir.glob("results/*/*/result.json")):
        key = json.loads(res.read_text())["key"]
        rec, strategy = key["recording"], key["strategy"]
        trk = res.parent / "tracks-mot.kitti.txt"
        gt_path = args.labels / f"{rec}.txt"
        gt = labels_cache.setdefault(rec, read_kitti_labels(gt_path))
        for cls in CLASSES:
            seq = load_kitti_sequence(gt_path, trk, cls=cls)
            per.setdefault((strategy, cls), {})[rec] = evaluate_sequence(seq)
            rows = kept_truth(gt, cls=cls, num_frames=seq.num_frames)
            part: dict[str, BinCounts] = {}
            for by in ("occlusion", "distance"):
                counts, _ = clear_by_bin(seq, [bin_of_truth(r, by=by) for r in rows])
                part.update(counts)
            bins.setdefault((strategy, cls), {})[rec] = part
    recs = sorted({r for d in per.values() for r in d})
    rng = np.random.default_rng(args.seed)
    draws = [rng.integers(0, len(recs), len(recs)) for _ in range(args.resamples)]
    everything = list(range(len(recs)))

    def pooled(d: dict[str, TrackingResult], idx: Sequence[int] | np.ndarray) -> dict[str, float]:
        s = combine_results([d[recs[i]] for i in idx]).summary()
        return {k: 100 * float(s[k]) for k in (*KEYS, "Rcll", "Prcn")}

    def recall(d: dict[str, dict[str, BinCounts]], idx: Sequence[int] | np.ndarray
               ) -> dict[str, float]:
        p = pool_bins([d[recs[i]] for i in idx])
        return {b: 100 * p[b].recall if b in p else float("nan") for b in BINS}

    def interval(values: Sequence[float], fmt: str) -> str:
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return "–"
        lo, hi = np.percentile(v, [2.5, 97.5])
        return f"[{lo:{fmt}}, {hi:{fmt}}]"

    def order(kv: tuple[tuple[str, str], object]) -> tuple[int, int, int]:
        (name, cls), _ = kv
        src, trk = _split(name)
        return CLASSES.index(cls), TRACKERS.index(trk), SOURCES.index(src)

    boot = {k: [pooled(d, b) for b in draws] for k, d in per.items()}
    print("| strategy | class | " + " | ".join(f"{k} [95 %]" for k in KEYS)
          + " | recall | precision |")
    print("|---|---|" + "---:|" * (len(KEYS) + 2))
    for (name, cls), d in sorted(per.items(), key=order):
        point = pooled(d, everything)
        cells = [f"{point[k]:.1f} {interval([b[k] for b in boot[(name, cls)]], '.1f')}"
                 for k in KEYS]
        cells += [f"{point['Rcll']:.1f}", f"{point['Prcn']:.1f}"]
        print(f"| {name} | {cls} | " + " | ".join(cells) + " |")

    print()
    print("| source | class | " + " | ".join(f"Δ{k} UKF-DeepSORT − DeepSORT [95 %]" for k in KEYS)
          + " |")
    print("|---|---|" + "---:|" * len(KEYS))
    for src in SOURCES:
        for cls in CLASSES:
            a, b = per.get((f"{src}_ukf_deepsort", cls)), per.get((f"{src}_deepsort", cls))
            if a is None or b is None:
                continue
            pa, pb = pooled(a, everything), pooled(b, everything)
            cells = []
            for k in KEYS:
                diffs = [x[k] - y[k] for x, y in zip(boot[(f"{src}_ukf_deepsort", cls)],
                                                      boot[(f"{src}_deepsort", cls)], strict=True)]
                cells.append(f"{pa[k] - pb[k]:+.2f} {interval(diffs, '+.2f')}")
            print(f"| {src} | {cls} | " + " | ".join(cells) + " |")

    print()
    print("Recall (%) per ground-truth bin; last rows: ground-truth boxes per bin.")
    print()
    print("| strategy | class | " + " | ".join(BINS) + " |")
    print("|---|---|" + "---:|" * len(BINS))
    for (name, cls), bd in sorted(bins.items(), key=order):
        r = recall(bd, everything)
        print(f"| {name} | {cls} | " + " | ".join(f"{r[b]:.1f}" for b in BINS) + " |")
    for cls in CLASSES:
        any_d = next(d for (_, c), d in bins.items() if c == cls)
        p = pool_bins(list(any_d.values()))
        print(f"| *ground truth* | {cls} | "
              + " | ".join(str(p[b].gt if b in p else 0) for b in BINS) + " |")

    print()
    print("Recall difference (points) fused − camera per bin, paired on the same resampled "
          "sequences [95 %]:")
    print()
    print("| tracker | class | fused | " + " | ".join(BINS) + " |")
    print("|---|---|---|" + "---:|" * len(BINS))
    for cls in CLASSES:
        for trk in TRACKERS:
            for fused in ("ds", "ds50"):
                fa, ca = bins.get((f"{fused}_{trk}", cls)), bins.get((f"cam_{trk}", cls))
                if fa is None or ca is None:
                    continue
                ra, rb = recall(fa, everything), recall(ca, everything)
                boots = [(recall(fa, idx), recall(ca, idx)) for idx in draws]
                cells = [f"{ra[k] - rb[k]:+.1f} {interval([x[k] - y[k] for x, y in boots], '+.1f')}"
                         for k in BINS]
                print(f"| {trk} | {cls} | {fused} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
