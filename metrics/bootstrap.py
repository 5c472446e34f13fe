"""Bootstrap confidence intervals for the headline tracking and detection metrics.

Over sequences: each sequence is scored once and resampled sets are combined with the
reference tools' rules (sums, HOTA's weighting), so a resample costs a few additions. Over
frames: frames are resampled with replacement and kept in time order (repeats adjacent), ids
are relabelled to those present, and the sequence is scored again.

Sequences are the better unit where there are several: resampling frames repeats frames, which
leaves detection scores unbiased but nudges association scores (AssA, IDF1) upwards, so frame
intervals of those are approximate.

The point estimate is the metric of the full data; ``std`` is the bootstrap standard error
(the "± 0.02" of a paper table); ``low``/``high`` the percentile interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from metrics.errors import MetricsError
from metrics.tracking import (
    SequenceData,
    TrackingResult,
    combine_results,
    evaluate_sequence,
    sequence_from_frames,
)

__all__ = [
    "HEADLINE_METRICS",
    "ConfidenceInterval",
    "bootstrap_detection",
    "bootstrap_tracking",
]

HEADLINE_METRICS = (
    "HOTA",
    "DetA",
    "AssA",
    "LocA",
    "MOTA",
    "MOTP",
    "IDF1",
    "IDP",
    "IDR",
    "Rcll",
    "Prcn",
)


@dataclass(frozen=True, slots=True, kw_only=True)
class ConfidenceInterval:
    """A metric's point estimate, bootstrap standard error and percentile interval."""

    value: float
    std: float
    low: float
    high: float
    confidence: float
    n_resamples: int
    n_undefined: int = 0
    """Resamples whose statistic is undefined (NaN: e.g. a ratio whose denominator no drawn
    unit has); the interval and the standard error are over the others."""

    def __str__(self) -> str:
        return f"{self.value:.4f} ± {self.std:.4f} [{self.low:.4f}, {self.high:.4f}]"


def _interval(value: float, samples: np.ndarray, confidence: float) -> ConfidenceInterval:  # type: ignore[type-arg]
    tail = (1.0 - confidence) / 2.0
    defined = samples[~np.isnan(samples)]
    if defined.size:
        lo, hi = np.quantile(defined, [tail, 1.0 - tail])
        std = float(np.std(defined, ddof=1)) if defined.size > 1 else 0.0
    else:
        lo = hi = std = math.nan
    return ConfidenceInterval(
        value=float(value), std=std, low=float(lo), high=float(hi), confidence=confidence,
        n_resamples=int(samples.size), n_undefined=int(samples.size - defined.size),
    )  # fmt: skip


def _check(n_resamples: int, confidence: float) -> None:
    if n_resamples < 2:
        raise MetricsError(f"need at least 2 bootstrap resamples, got {n_resamples}")
    if not 0.0 < confidence < 1.0:
        raise MetricsError(f"confidence must be in (0, 1), got {confidence}")


def _resample_frames(seq: SequenceData, idx: np.ndarray) -> SequenceData:  # type: ignore[type-arg]
    idx = np.sort(idx)
    return sequence_from_frames(
        gt_ids=[seq.gt_ids[i] for i in idx],
        pred_ids=[seq.pred_ids[i] for i in idx],
        similarity=[seq.similarity[i] for i in idx],
    )


def bootstrap_tracking(
    sequences: Mapping[str, SequenceData] | SequenceData,
    *,
    unit: Literal["sequence", "frame"] = "sequence",
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    threshold: float = 0.5,
    metrics: Sequence[str] = HEADLINE_METRICS,
) -> dict[str, ConfidenceInterval]:
    """Bootstrap intervals of tracking metrics (keys of :meth:`TrackingResult.summary`)."""
    _check(n_resamples, confidence)
    seqs = {"sequence": sequences} if isinstance(sequences, SequenceData) else dict(sequences)
    if not seqs:
        raise MetricsError("no sequences to bootstrap")
    rng = np.random.default_rng(seed)
    results = {k: evaluate_sequence(s, threshold=threshold) for k, s in seqs.items()}
    point = combine_results(results).summary()
    unknown = [m for m in metrics if m not in point]
    if unknown:
        raise MetricsError(f"unknown metrics {unknown}; known: {sorted(point)}")
    samples = np.zeros((n_resamples, len(metrics)))
    if unit == "sequence":
        if len(seqs) < 2:
            raise MetricsError(
                "bootstrapping over sequences needs at least 2 sequences; use unit='frame'"
            )
        items = list(results.values())
        for b in range(n_resamples):
            pick = rng.integers(0, len(items), len(items))
            s = combine_results([items[i] for i in pick]).summary()
            samples[b] = [float(s[m]) for m in metrics]
    elif unit == "frame":
        for b in range(n_resamples):
            parts: list[TrackingResult] = []
            for seq in seqs.values():
                if seq.num_frames == 0:
                    continue
                idx = rng.integers(0, seq.num_frames, seq.num_frames)
                parts.append(evaluate_sequence(_resample_frames(seq, idx), threshold=threshold))
            s = combine_results(parts).summary()
            samples[b] = [float(s[m]) for m in metrics]
    else:
        raise MetricsError(f"unit must be 'sequence' or 'frame', not {unit!r}")
    return {m: _interval(float(point[m]), samples[:, k], confidence) for k, m in enumerate(metrics)}


def bootstrap_detection(
    per_frame: np.ndarray,  # type: ignore[type-arg]
    *,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, ConfidenceInterval]:
    """Intervals of precision, FP rate and miss rate (all classes) from
    :attr:`metrics.detection.DetectionResult.per_frame`, resampling frames."""
    _check(n_resamples, confidence)
    counts = np.asarray(per_frame, dtype=np.float64).sum(axis=1)[:, :3]  # (T, [tp, fp, fn])
    if counts.shape[0] == 0:
        raise MetricsError("no frames to bootstrap")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, counts.shape[0], (n_resamples, counts.shape[0]))
    sums = counts[idx].sum(axis=1)  # (B, 3)

    def scores(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray) -> dict[str, np.ndarray]:  # type: ignore[type-arg]
        return {
            "precision": tp / np.maximum(1, tp + fp),
            "fp_rate": fp / np.maximum(1, tp + fp),
            "miss_rate": fn / np.maximum(1, tp + fn),
        }

    total = counts.sum(axis=0)
    point = scores(*(np.asarray([v]) for v in total))
    boot = scores(sums[:, 0], sums[:, 1], sums[:, 2])
    return {k: _interval(float(point[k][0]), boot[k], confidence) for k in boot}
