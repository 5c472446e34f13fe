"""Detection-level scores per class: precision, false-positive rate, miss rate, and the range
error of matched objects for fused detections that carry a distance.

Each frame is matched on its own (Hungarian on the similarity, pairs below the threshold never
match; with ``class_aware`` only same-class pairs match), as the LiDAR–camera fusion studies
tabulate it per class and scene:

* precision = TP / (TP + FP)
* false-positive rate = FP / (TP + FP) (the share of reported objects that are not there;
  detection has no true negatives)
* miss rate = FN / (TP + FN)
* range error = predicted range − true range over matched pairs where both carry a range:
  mean (signed), mean absolute, RMSE.

Ignored objects (``DetectionFrame.gt_ignore``, e.g. below a difficulty level) take part in the
matching, so the detections they absorb are no false positives, but count neither as hits nor
misses; ignored predictions (``pred_ignore``) are no false positives when unmatched.

Scenes combine by summing counts and error sums, never by averaging ratios.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from replay.lsap import linear_sum_assignment

__all__ = [
    "DetectionCounts",
    "DetectionFrame",
    "DetectionResult",
    "evaluate_detections",
    "format_detection_table",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
EPS = float(np.finfo("float").eps)


def _empty_f64() -> F64:
    return np.zeros(0, dtype=np.float64)


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectionFrame:
    """One frame: class labels ``(G,)`` / ``(P,)``, similarity ``(G, P)``, optional ranges (m).

    ``gt_range_m`` / ``pred_range_m`` are empty when unknown, ``nan`` where one object has none.
    """

    gt_classes: tuple[str, ...]
    pred_classes: tuple[str, ...]
    similarity: F64
    gt_range_m: F64 = field(default_factory=_empty_f64)
    pred_range_m: F64 = field(default_factory=_empty_f64)
    gt_ignore: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Ground-truth objects to ignore (empty: none): neither hit nor miss, and a prediction
    matched to one is neither a true nor a false positive (:mod:`metrics.difficulty`)."""
    pred_ignore: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Predictions not counted as false positives when unmatched (empty: none)."""

    def __post_init__(self) -> None:
        shape = (len(self.gt_classes), len(self.pred_classes))
        if self.similarity.shape != shape:
            raise MetricsError(f"similarity has shape {self.similarity.shape}, expected {shape}")
        if self.gt_range_m.size not in (0, shape[0]):
            raise MetricsError(
                f"gt_range_m has {self.gt_range_m.size} values for {shape[0]} objects"
            )
        if self.pred_range_m.size not in (0, shape[1]):
            raise MetricsError(
                f"pred_range_m has {self.pred_range_m.size} values for {shape[1]} objects"
            )
        for name, n in (("gt_ignore", shape[0]), ("pred_ignore", shape[1])):
            if getattr(self, name).size not in (0, n):
                raise MetricsError(f"{name} has {getattr(self, name).size} values for {n} "
                                   "objects")


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectionCounts:
    """Counts of one class (or all classes); the scores are properties."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    range_n: int = 0
    range_error_sum_m: float = 0.0
    range_abs_error_sum_m: float = 0.0
    range_sq_error_sum_m2: float = 0.0

    @property
    def precision(self) -> float:
        return self.tp / max(1, self.tp + self.fp)

    @property
    def fp_rate(self) -> float:
        return self.fp / max(1, self.tp + self.fp)

    @property
    def miss_rate(self) -> float:
        return self.fn / max(1, self.tp + self.fn)

    @property
    def recall(self) -> float:
        return self.tp / max(1, self.tp + self.fn)

    @property
    def range_mean_error_m(self) -> float:
        return self.range_error_sum_m / self.range_n if self.range_n else float("nan")

    @property
    def range_mae_m(self) -> float:
        return self.range_abs_error_sum_m / self.range_n if self.range_n else float("nan")

    @property
    def range_rmse_m(self) -> float:
        return (
            float(np.sqrt(self.range_sq_error_sum_m2 / self.range_n))
            if self.range_n
            else float("nan")
        )

    def __add__(self, other: DetectionCounts) -> DetectionCounts:
        return DetectionCounts(
            tp=self.tp + other.tp,
            fp=self.fp + other.fp,
            fn=self.fn + other.fn,
            range_n=self.range_n + other.range_n,
            range_error_sum_m=self.range_error_sum_m + other.range_error_sum_m,
            range_abs_error_sum_m=self.range_abs_error_sum_m + other.range_abs_error_sum_m,
            range_sq_error_sum_m2=self.range_sq_error_sum_m2 + other.range_sq_error_sum_m2,
        )

    def summary(self) -> dict[str, float | int]:
        return {
            "TP": self.tp, "FP": self.fp, "FN": self.fn,
            "precision": self.precision, "fp_rate": self.fp_rate, "miss_rate": self.miss_rate,
            "recall": self.recall, "range_n": self.range_n,
            "range_mean_error_m": self.range_mean_error_m, "range_mae_m": self.range_mae_m,
            "range_rmse_m": self.range_rmse_m,
        }  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectionResult:
    """Per-class counts, and per-frame per-class counts ``(T, C, 7)`` for bootstrapping."""

    classes: tuple[str, ...]
    per_class: dict[str, DetectionCounts]
    per_frame: F64

    @property
    def total(self) -> DetectionCounts:
        out = DetectionCounts()
        for c in self.per_class.values():
            out = out + c
        return out

    @staticmethod
    def combine(results: Iterable[DetectionResult]) -> DetectionResult:
        """Sum counts over scenes (classes are united)."""
        items = list(results)
        classes = tuple(sorted({c for r in items for c in r.classes}))
        per_class = {c: DetectionCounts() for c in classes}
        frames = []
        for r in items:
            for c, v in r.per_class.items():
                per_class[c] = per_class[c] + v
            block = np.zeros((r.per_frame.shape[0], len(classes), 7))
            for k, c in enumerate(r.classes):
                block[:, classes.index(c)] = r.per_frame[:, k]
            frames.append(block)
        per_frame = np.concatenate(frames) if frames else np.zeros((0, len(classes), 7))
        return DetectionResult(classes=classes, per_class=per_class, per_frame=per_frame)


def _counts_from_row(row: F64) -> DetectionCounts:
    return DetectionCounts(
        tp=int(row[0]), fp=int(row[1]), fn=int(row[2]), range_n=int(row[3]),
        range_error_sum_m=float(row[4]), range_abs_error_sum_m=float(row[5]),
        range_sq_error_sum_m2=float(row[6]),
    )  # fmt: skip


def evaluate_detections(
    frames: Sequence[DetectionFrame],
    *,
    threshold: float = 0.5,
    class_aware: bool = True,
    classes: Sequence[str] | None = None,
) -> DetectionResult:
    """Per-class TP/FP/FN and range errors; a prediction's class decides where its FP counts,
    a ground-truth object's class where its TP or FN counts."""
    if not EPS < threshold <= 1.0:
        raise MetricsError(f"similarity threshold must be in (0, 1], got {threshold}")
    names = (
        tuple(classes)
        if classes
        else tuple(sorted({c for f in frames for c in (*f.gt_classes, *f.pred_classes)}))
    )
    index = {c: k for k, c in enumerate(names)}
    per_frame = np.zeros((len(frames), len(names), 7))
    for t, f in enumerate(frames):
        g_cls = np.asarray([index.get(c, -1) for c in f.gt_classes], dtype=np.int64)
        p_cls = np.asarray([index.get(c, -1) for c in f.pred_classes], dtype=np.int64)
        score = f.similarity.astype(np.float64, copy=True)
        score[score < threshold - EPS] = 0
        if class_aware and score.size:
            score[g_cls[:, None] != p_cls[None, :]] = 0
        rows = cols = np.zeros(0, dtype=np.int64)
        if score.size:
            r, c = linear_sum_assignment(-score)
            ok = score[r, c] > 0 + EPS
            rows, cols = r[ok], c[ok]
        g_ign = f.gt_ignore if f.gt_ignore.size else np.zeros(g_cls.size, dtype=bool)
        p_ign = f.pred_ignore if f.pred_ignore.size else np.zeros(p_cls.size, dtype=bool)
        matched_g = g_ign.copy()  # ignored objects are never missed
        matched_p = p_ign.copy()  # ignored predictions are never false positives
        matched_g[rows] = True
        matched_p[cols] = True
        counted = ~g_ign[rows]  # a pair on an ignored object counts for nothing
        rows, cols = rows[counted], cols[counted]
        block = per_frame[t]
        np.add.at(block[:, 0], g_cls[rows][g_cls[rows] >= 0], 1)
        unmatched_p = p_cls[~matched_p]
        np.add.at(block[:, 1], unmatched_p[unmatched_p >= 0], 1)
        unmatched_g = g_cls[~matched_g]
        np.add.at(block[:, 2], unmatched_g[unmatched_g >= 0], 1)
        if f.gt_range_m.size and f.pred_range_m.size and rows.size:
            err = f.pred_range_m[cols] - f.gt_range_m[rows]
            ok = np.isfinite(err) & (g_cls[rows] >= 0)
            k = g_cls[rows][ok]
            e = err[ok]
            np.add.at(block[:, 3], k, 1)
            np.add.at(block[:, 4], k, e)
            np.add.at(block[:, 5], k, np.abs(e))
            np.add.at(block[:, 6], k, e * e)
    totals = per_frame.sum(axis=0)
    per_class = {c: _counts_from_row(totals[k]) for c, k in index.items()}
    return DetectionResult(classes=names, per_class=per_class, per_frame=per_frame)


def format_detection_table(results: Mapping[str, DetectionResult]) -> str:
    """Rows per scene and class, then the classes over all scenes: precision / FP rate / miss
    rate in percent, and the range error (m) where ranges were given."""
    header = ("scene", "class", "TP", "FP", "FN", "Prec%", "FPR%", "Miss%", "RangeME", "RangeRMSE")
    rows: list[tuple[str, ...]] = [header]

    def add(scene: str, cls: str, c: DetectionCounts) -> None:
        me = f"{c.range_mean_error_m:.3f}" if c.range_n else "-"
        rmse = f"{c.range_rmse_m:.3f}" if c.range_n else "-"
        rows.append((
            scene, cls, str(c.tp), str(c.fp), str(c.fn), f"{100 * c.precision:.1f}",
            f"{100 * c.fp_rate:.1f}", f"{100 * c.miss_rate:.1f}", me, rmse,
        ))  # fmt: skip

    for scene, r in results.items():
        for cls, c in r.per_class.items():
            add(scene, cls, c)
    if len(results) > 1:
        combined = DetectionResult.combine(results.values())
        for cls, c in combined.per_class.items():
            add("ALL", cls, c)
        add("ALL", "all", combined.total)
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    return "\n".join(
        " ".join(
            v.ljust(w) if i < 2 else v.rjust(w)
            for i, (v, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in rows
    )
