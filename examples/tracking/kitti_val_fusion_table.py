"""Per-class MOTA / HOTA / IDF1 of the kitti_val_fusion.toml strategies over the split (TrackEval's
combination of the sequences), 95 % intervals resampling sequences (not frames), and the paired
difference UKF-DeepSORT − DeepSORT on the same resampled sequences, from a `compare` folder's
KITTI result files (tracks-mot.kitti.txt).

    .venv/bin/python examples/tracking/kitti_val_fusion_table.py out/kitti-val/fusion \
        ../shared/recordings/kitti/tracking/training/label_02 --resamples 1000
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from metrics.kitti import load_kitti_sequence
from metrics.tracking import combine_results, evaluate_sequence

KEYS = ("MOTA", "HOTA", "IDF1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("compare_dir", type=Path)
    ap.add_argument("labels", type=Path)
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    per: dict[tuple[str, str], dict[str, object]] = {}
    for res in sorted(args.compare_dir.glob("results/*/*/result.json")):
        key = json.loads(res.read_text())["key"]
        trk = res.parent / "tracks-mot.kitti.txt"
        for cls in ("car", "pedestrian"):
            seq = load_kitti_sequence(args.labels / f"{key['recording']}.txt", trk, cls=cls)
            per.setdefault((key["strategy"], cls), {})[key["recording"]] = evaluate_sequence(seq)
    recs = sorted({r for d in per.values() for r in d})
    rng = np.random.default_rng(args.seed)
    draws = [rng.integers(0, len(recs), len(recs)) for _ in range(args.resamples)]

    def pooled(d: dict[str, object], idx: list[int] | np.ndarray) -> dict[str, float]:
        s = combine_results([d[recs[i]] for i in idx]).summary()  # type: ignore[misc]
        return {k: 100 * float(s[k]) for k in KEYS}

    boot: dict[tuple[str, str], list[dict[str, float]]] = {
        k: [pooled(d, b) for b in draws] for k, d in per.items()}
    print("| strategy | class | " + " | ".join(f"{k} [95 %]" for k in KEYS) + " |")
    print("|---|---|" + "---:|" * len(KEYS))
    for (name, cls), d in sorted(per.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        point = pooled(d, list(range(len(recs))))
        cells = []
        for k in KEYS:
            lo, hi = np.percentile([b[k] for b in boot[(name, cls)]], [2.5, 97.5])
            cells.append(f"{point[k]:.1f} [{lo:.1f}, {hi:.1f}]")
        print(f"| {name} | {cls} | " + " | ".join(cells) + " |")
    print()
    print("| source | class | " + " | ".join(f"Δ{k} UKF-DeepSORT − DeepSORT [95 %]" for k in KEYS)
          + " |")
    print("|---|---|" + "---:|" * len(KEYS))
    for src in ("cam", "lidar", "ds"):
        for cls in ("car", "pedestrian"):
            a, b = per.get((f"{src}_ukf_deepsort", cls)), per.get((f"{src}_deepsort", cls))
            if a is None or b is None:
                continue
            pa, pb = pooled(a, list(range(len(recs)))), pooled(b, list(range(len(recs))))
            cells = []
            for k in KEYS:
                diffs = [x[k] - y[k] for x, y in zip(boot[(f"{src}_ukf_deepsort", cls)],
                                                      boot[(f"{src}_deepsort", cls)], strict=True)]
                lo, hi = np.percentile(diffs, [2.5, 97.5])
                cells.append(f"{pa[k] - pb[k]:+.2f} [{lo:+.2f}, {hi:+.2f}]")
            print(f"| {src} | {cls} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
