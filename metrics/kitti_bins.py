"""Where a tracker finds the KITTI ground truth: CLEAR MOT counts split by a property of the
ground-truth object (its occlusion level, its distance from the camera).

The sequence is scored as a whole, exactly as :func:`metrics.kitti.preprocess_kitti` and
:func:`metrics.tracking.evaluate_clear` score it (TrackEval's Kitti2DBox preprocessing and CLEAR
matching: Hungarian per frame with the bonus for keeping the previous frame's match); each
ground-truth box kept by the preprocessing then lands in one bin, and its outcome (matched, missed,
matched to another track than in its previous matched frame: an ID switch) is counted there.
Per bin: ``gt``, ``tp``, ``fn``, ``idsw`` and ``recall = tp / gt``. A false positive matches no
ground truth, so it has no occlusion level or true distance: false positives are counted for the
whole sequence only (``fp``), and precision and MOTA are whole-sequence figures.

Bins (:data:`OCCLUSION_BINS`, :data:`DISTANCE_BINS_M`): the label's ``occluded`` field (0 fully
visible, 1 partly, 2 largely occluded; 3 "unknown" never survives KITTI's preprocessing) and the
Euclidean distance from the camera's origin to the label's 3D location (``x y z`` of
``label_02``, the bottom centre of the box in the rectified camera frame) in ``[lo, hi)`` metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from metrics.kitti import CLASS_IDS, DISTRACTORS, MAX_OCCLUSION, MAX_TRUNCATION, KittiLabels
from metrics.tracking import SequenceData
from replay.lsap import linear_sum_assignment

__all__ = [
    "DISTANCE_BINS_M",
    "OCCLUSION_BINS",
    "BinCounts",
    "bin_of_truth",
    "clear_by_bin",
    "kept_truth",
    "pool_bins",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
EPS = float(np.finfo("float").eps)

OCCLUSION_BINS: tuple[str, ...] = ("occluded=0", "occluded=1", "occluded=2")
DISTANCE_EDGES_M: tuple[float, ...] = (0.0, 20.0, 40.0, math.inf)
DISTANCE_BINS_M: tuple[str, ...] = ("0-20m", "20-40m", ">40m")


@dataclass(frozen=True, slots=True, kw_only=True)
class BinCounts:
    """CLEAR counts of the ground truth of one bin (``fp``: the whole sequence's)."""

    gt: int
    tp: int
    fn: int
    idsw: int

    @property
    def recall(self) -> float:
        return self.tp / self.gt if self.gt else math.nan


def kept_truth(gt: KittiLabels, *, cls: str, num_frames: int) -> list[KittiLabels]:
    """Per frame, the ground-truth rows :func:`metrics.kitti.preprocess_kitti` keeps for
    ``cls``, in the order of its ``gt_ids`` (so row ``k`` of frame ``t`` is the sequence's
    ``gt_ids[t][k]``)."""
    if cls not in DISTRACTORS:
        raise MetricsError(f"KITTI evaluates 'car' and 'pedestrian', not {cls!r}")
    cls_id = CLASS_IDS[cls]
    gt = gt.rows((gt.classes != CLASS_IDS["dontcare"]) & (gt.ids >= 0))
    gt_c = gt.rows(np.isin(gt.classes, (cls_id, *DISTRACTORS[cls])))
    order = np.argsort(gt_c.frame, kind="stable")
    bounds = np.searchsorted(gt_c.frame[order], np.arange(num_frames + 1))
    out = []
    for t in range(num_frames):
        g = gt_c.rows(order[bounds[t] : bounds[t + 1]])
        keep = ((g.occlusion <= MAX_OCCLUSION) & (g.truncation.astype(np.int64) <= MAX_TRUNCATION)
                & (g.classes == cls_id))
        out.append(g.rows(keep))
    return out


def bin_of_truth(rows: KittiLabels, *, by: str) -> list[str]:
    """Each row's bin: ``by = "occlusion"`` or ``"distance"`` (see the module docstring)."""
    if by == "occlusion":
        return [OCCLUSION_BINS[int(o)] for o in rows.occlusion]
    if by == "distance":
        dist = np.linalg.norm(rows.location_in_camera_m, axis=1)
        idx = np.searchsorted(np.asarray(DISTANCE_EDGES_M), dist, side="right") - 1
        return [DISTANCE_BINS_M[int(i)] for i in np.clip(idx, 0, len(DISTANCE_BINS_M) - 1)]
    raise MetricsError(f"unknown bin kind {by!r} (occlusion, distance)")


def clear_by_bin(seq: SequenceData, bins: Sequence[Sequence[str]], *, threshold: float = 0.5
                 ) -> tuple[dict[str, BinCounts], int]:
    """CLEAR counts per bin (``bins[t][k]``: the bin of ground-truth box ``k`` of frame ``t``)
    and the sequence's false positives. The matching is TrackEval's CLEAR one (the counts over
    all bins sum to :func:`metrics.tracking.evaluate_clear`'s ``tp``, ``fn``, ``idsw``)."""
    if len(bins) != seq.num_frames:
        raise MetricsError(f"bins for {len(bins)} frames, the sequence has {seq.num_frames}")
    counts: dict[str, list[int]] = {}
    fp = 0
    prev_tid = np.full(seq.num_gt_ids, np.nan)  # previous frame's match of each gt id
    last_tid = np.full(seq.num_gt_ids, np.nan)  # last match ever (for ID switches)
    for t in range(seq.num_frames):
        gt_t, pred_t, sim = seq.gt_ids[t], seq.pred_ids[t], seq.similarity[t]
        if len(bins[t]) != gt_t.size:
            raise MetricsError(f"frame {t}: {len(bins[t])} bins for {gt_t.size} ground-truth boxes")
        for b in bins[t]:
            counts.setdefault(b, [0, 0, 0, 0])[0] += 1
        if gt_t.size == 0:
            fp += pred_t.size
            continue
        if pred_t.size == 0:
            for b in bins[t]:
                counts[b][2] += 1
            continue
        score = 1000.0 * (pred_t[np.newaxis, :] == prev_tid[gt_t[:, np.newaxis]]) + sim
        score[sim < threshold - EPS] = 0
        rows, cols = linear_sum_assignment(-score)
        ok = score[rows, cols] > 0 + EPS
        rows, cols = rows[ok], cols[ok]
        matched_gt, matched_pred = gt_t[rows], pred_t[cols]
        switched = ~np.isnan(last_tid[matched_gt]) & (matched_pred != last_tid[matched_gt])
        hit = np.zeros(gt_t.size, dtype=bool)
        hit[rows] = True
        for k, b in enumerate(bins[t]):
            counts[b][1 if hit[k] else 2] += 1
        for r, s in zip(rows.tolist(), switched.tolist(), strict=True):
            if s:
                counts[bins[t][r]][3] += 1
        prev_tid[:] = np.nan
        prev_tid[matched_gt] = matched_pred
        last_tid[matched_gt] = matched_pred
        fp += pred_t.size - rows.size
    return ({b: BinCounts(gt=c[0], tp=c[1], fn=c[2], idsw=c[3]) for b, c in counts.items()}, fp)


def pool_bins(parts: Sequence[dict[str, BinCounts]]) -> dict[str, BinCounts]:
    """Sum per-bin counts over sequences."""
    out: dict[str, list[int]] = {}
    for part in parts:
        for b, c in part.items():
            acc = out.setdefault(b, [0, 0, 0, 0])
            acc[0] += c.gt
            acc[1] += c.tp
            acc[2] += c.fn
            acc[3] += c.idsw
    return {b: BinCounts(gt=c[0], tp=c[1], fn=c[2], idsw=c[3]) for b, c in out.items()}
