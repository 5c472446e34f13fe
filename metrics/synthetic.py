"""Generated tracking scenarios: moving boxes, a noisy tracker with misses, false positives,
id swaps, fragmentations and empty frames. Used by the parity tests and the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from metrics.similarity import iou_2d
from metrics.tracking import SequenceData, sequence_from_frames

__all__ = ["BoxScenario", "random_box_scenario", "random_sequence"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True, kw_only=True)
class BoxScenario:
    """Per frame: gt ids and ``(G, 4)`` xywh boxes, predicted ids and boxes."""

    gt_ids: tuple[I64, ...]
    gt_xywh: tuple[F64, ...]
    pred_ids: tuple[I64, ...]
    pred_xywh: tuple[F64, ...]

    def to_sequence(self) -> SequenceData:
        sims = [
            iou_2d(g, p, box_format="xywh")
            for g, p in zip(self.gt_xywh, self.pred_xywh, strict=True)
        ]
        return sequence_from_frames(gt_ids=self.gt_ids, pred_ids=self.pred_ids, similarity=sims)


def random_box_scenario(
    rng: np.random.Generator,
    *,
    num_frames: int = 60,
    num_tracks: int = 8,
    image_wh: tuple[float, float] = (640.0, 480.0),
    miss_rate: float = 0.15,
    fp_rate: float = 0.1,
    swap_rate: float = 0.02,
    frag_rate: float = 0.03,
    noise_px: float = 4.0,
    empty_frame_rate: float = 0.03,
) -> BoxScenario:
    """Tracks with random lifetimes and motion; a tracker that misses, drifts, swaps and splits."""
    w_img, h_img = image_wh
    starts = rng.integers(0, max(1, num_frames - 5), num_tracks)
    lengths = rng.integers(1, num_frames + 1, num_tracks)
    pos = rng.uniform([0, 0], [w_img * 0.8, h_img * 0.7], (num_tracks, 2))
    size = rng.uniform([20, 40], [80, 160], (num_tracks, 2))
    vel = rng.normal(0.0, 3.0, (num_tracks, 2))
    pred_of_track = np.arange(num_tracks, dtype=np.int64) + 100
    next_pred = 100 + num_tracks
    gt_ids_l, gt_box_l, pr_ids_l, pr_box_l = [], [], [], []
    for t in range(num_frames):
        alive = (starts <= t) & (t < starts + lengths)
        pos += vel
        # Objects bounce off the image borders, so they stay in view and cross each other.
        limit = np.array([w_img, h_img]) - size
        out = (pos < 0) | (pos > limit)
        vel[out] = -vel[out]
        pos = np.clip(pos, 0.0, limit)
        idx = np.flatnonzero(alive)
        gt_box = np.concatenate([pos[idx], size[idx]], axis=1)
        if rng.random() < empty_frame_rate:
            idx = idx[:0]
            gt_box = gt_box[:0]
        # Tracker: swaps and fragmentations change the id a track maps to.
        if idx.size >= 2 and rng.random() < swap_rate * idx.size:
            a, b = rng.choice(idx, 2, replace=False)
            pred_of_track[[a, b]] = pred_of_track[[b, a]]
        for k in idx:
            if rng.random() < frag_rate:
                pred_of_track[k] = next_pred
                next_pred += 1
        seen = rng.random(idx.size) >= miss_rate
        p_idx = idx[seen]
        p_box = gt_box[seen] + rng.normal(0.0, noise_px, (p_idx.size, 4))
        p_box[:, 2:] = np.maximum(p_box[:, 2:], 2.0)
        p_ids = pred_of_track[p_idx]
        n_fp = rng.poisson(fp_rate * max(1, idx.size))
        if n_fp:
            fp_box = np.concatenate(
                [
                    rng.uniform([0, 0], [w_img, h_img], (n_fp, 2)),
                    rng.uniform([20, 40], [80, 160], (n_fp, 2)),
                ],
                axis=1,
            )
            fp_ids = np.arange(next_pred, next_pred + n_fp, dtype=np.int64)
            next_pred += n_fp
            p_box = np.concatenate([p_box, fp_box])
            p_ids = np.concatenate([p_ids, fp_ids])
        if rng.random() < empty_frame_rate:
            p_box = p_box[:0]
            p_ids = p_ids[:0]
        gt_ids_l.append(idx.astype(np.int64) + 1)
        gt_box_l.append(gt_box.astype(np.float64))
        pr_ids_l.append(p_ids.astype(np.int64))
        pr_box_l.append(p_box.astype(np.float64))
    return BoxScenario(
        gt_ids=tuple(gt_ids_l),
        gt_xywh=tuple(gt_box_l),
        pred_ids=tuple(pr_ids_l),
        pred_xywh=tuple(pr_box_l),
    )


def random_sequence(rng: np.random.Generator, **kwargs: Any) -> SequenceData:
    """A :func:`random_box_scenario` turned into ids and 2D IoU similarities."""
    return random_box_scenario(rng, **kwargs).to_sequence()
