"""The driving simulator's detector rates measured on drives against the configured profiles
(not a speed benchmark: the figures of ``docs/driving.md``'s rate table).

For each scene: one drive (seed 0), its camera and LiDAR detections matched to the ground truth
class-agnostically (camera IoU ≥ 0.5, LiDAR centre distance < 1 m; gated before the Hungarian
assignment), then per class the miss rate and the class accuracy of the matched at the
reference conditions (camera: box ≥ 30 px, ≥ 70 % visible; LiDAR: ≥ 25 returns on a car,
≥ 10 on a pedestrian or cyclist, ≤ 80 m), with a KITTI-"moderate"-like filter (camera: box ≥
25 px, occlusion ≤ 1, truncation ≤ 0.3; LiDAR: ≤ 50 m, ≥ 5 returns) and over all ground truth,
beside the configured rate; and the share of unmatched detections.

    .venv/bin/python benchmarks/driving_rates.py [--duration-s 60] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table

Counts = dict[str, int]


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=2)
    union = np.prod(a[:, 2:] - a[:, :2], 1)[:, None] + np.prod(b[:, 2:] - b[:, :2], 1)[None]
    return np.asarray(inter / (union - inter + 1e-12))


def _match(benefit: np.ndarray) -> np.ndarray:
    """Per ground-truth row the matched detection (-1): Hungarian on a gated benefit."""
    out = np.full(benefit.shape[0], -1)
    if benefit.size:
        r, c = linear_sum_assignment(-benefit)
        ok = benefit[r, c] > 0
        out[r[ok]] = c[ok]
    return out


def _count(s: Counts, keys: tuple[str, ...], cls: str, matched: int, scores: np.ndarray) -> None:
    from replay.simulate.driving_detectors import CLASSES

    for key in keys:
        s[f"{key}/{cls}/n"] += 1
        if matched < 0:
            s[f"{key}/{cls}/miss"] += 1
        else:
            s[f"{key}/{cls}/correct"] += int(CLASSES[int(np.argmax(scores[matched]))] == cls)


def camera_counts(msgs: dict[str, list[Any]]) -> Counts:
    s: Counts = defaultdict(int)
    for gm, dm, om in zip(msgs["/ground_truth/detections"], msgs["/detections/camera"],
                          msgs["/ground_truth/objects"], strict=True):
        objects = {o.id: o for o in om.data.objects}
        g, d = gm.data.boxes_xyxy(), dm.data.boxes_xyxy()
        scores = np.array([[h.hypothesis.score for h in x.results]
                           for x in dm.data.detections]).reshape(-1, 3)
        iou = _iou(g, d) if len(g) and len(d) else np.zeros((len(g), len(d)))
        m = _match(np.where(iou >= 0.5, iou, 0.0))
        s["det"] += len(d)
        s["unmatched"] += len(d) - int((m >= 0).sum())
        for i, x in enumerate(gm.data.detections):
            o = objects[x.id]
            h = g[i, 3] - g[i, 1]
            keys = ["all"]
            if h >= 30 and o.visibility * (1 - o.truncation) >= 0.7:
                keys.append("ref")
            if h >= 25 and o.occlusion <= 1 and o.truncation <= 0.3:
                keys.append("mod")
            _count(s, tuple(keys), x.results[0].hypothesis.class_id, int(m[i]), scores)
    return s


def lidar_counts(msgs: dict[str, list[Any]]) -> Counts:
    s: Counts = defaultdict(int)
    objects_at = {m.stamp_ns: m for m in msgs["/ground_truth/objects"]}
    for gm, dm in zip(msgs["/ground_truth/detections_3d"], msgs["/detections/lidar"],
                      strict=True):
        objects = {o.id: o for o in objects_at[gm.stamp_ns].data.objects}
        xy = [(x.bbox.center.position.x, x.bbox.center.position.y) for x in dm.data.detections]
        d = np.array(xy).reshape(-1, 2)
        scores = np.array([[h.hypothesis.score for h in x.results]
                           for x in dm.data.detections]).reshape(-1, 3)
        g = np.array([(x.bbox.center.position.x, x.bbox.center.position.y)
                      for x in gm.data.detections]).reshape(-1, 2)
        dist = np.linalg.norm(g[:, None] - d[None], axis=2)
        m = _match(np.where(dist < 1.0, 10.0 - dist, 0.0))
        s["det"] += len(d)
        s["unmatched"] += len(d) - int((m >= 0).sum())
        for i, x in enumerate(gm.data.detections):
            cls = x.results[0].hypothesis.class_id
            points, rng_m = objects[x.id].lidar_points, float(np.hypot(*g[i]))
            keys = ["all"]
            if points >= (25 if cls == "Car" else 10) and rng_m <= 80:
                keys.append("ref")
            if points >= 5 and rng_m <= 50:
                keys.append("mod")
            _count(s, tuple(keys), cls, int(m[i]), scores)
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "replay"))
    from recording_helpers import read_topics

    from replay.simulate.driving import simulate_driving
    from replay.simulate.driving_detectors import CLASSES, detector_profile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene in ("day", "night"):
            path = simulate_driving(scene=scene, seed=args.seed, duration_s=args.duration_s,
                                    image_hz=0, points=False, out=Path(tmp) / f"{scene}.mcap")
            msgs = read_topics(path.path)
            for sensor, count in (("camera", camera_counts), ("lidar", lidar_counts)):
                s = count(msgs)
                prof = detector_profile(sensor, scene)
                rows.append((scene, sensor, "unmatched share", "", "", "",
                             f"{100 * s['unmatched'] / max(s['det'], 1):.2f} %", ""))
                for cls in CLASSES:
                    c = prof.classes[cls]
                    n = s[f"ref/{cls}/n"]
                    hits = n - s[f"ref/{cls}/miss"]
                    cells = [f"{100 * s[f'{k}/{cls}/miss'] / max(s[f'{k}/{cls}/n'], 1):.2f}"
                             for k in ("ref", "mod", "all")]
                    se = 1.96 * np.sqrt(c.miss_rate * (1 - c.miss_rate) / max(n, 1))
                    rows.append((scene, sensor, cls, f"{n}", *cells,
                                 f"{100 * c.miss_rate:.2f} ± {100 * se:.2f} "
                                 f"(acc {100 * s[f'ref/{cls}/correct'] / max(hits, 1):.1f} / "
                                 f"{100 * c.class_accuracy:.1f})"))
    print(f"{args.duration_s:g} s drives, seed {args.seed}: miss rate % (reference, moderate, "
          "all) and class accuracy % at reference, measured / configured")
    print(table(rows, ("scene", "sensor", "class", "n ref", "ref", "moderate", "all",
                       "configured")))


if __name__ == "__main__":
    main()
