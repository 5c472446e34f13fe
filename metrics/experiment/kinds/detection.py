"""The ``detection`` metric kind: precision, false-positive and miss rates (and range errors)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from metrics.detection import evaluate_detections
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import JobContext, Scorer, Stat
from metrics.experiment.kinds.objects import ObjectKind, ObjectScorer
from metrics.results import DETECTION_FIELDS
from metrics.topics import detection_frames

__all__ = ["KIND", "RANGE_STATS", "DetectionKind", "DetectionScorer"]

RANGE_STATS: tuple[Stat, ...] = (
    ("range_mae_m", "Range MAE", "m", "lower"),
    ("range_rmse_m", "Range RMSE", "m", "lower"),
)
"""Added to a ``detection`` result whose boxes carry ranges."""


class DetectionScorer(ObjectScorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.class_aware = bool(spec.get("class_aware", True))

    def summary(self) -> dict[str, float]:
        if not self.gt:
            return {stat: math.nan for stat, *_ in self.stats}
        try:
            frames = detection_frames(self.gt, self.pred, similarity=self.similarity,
                                      match_distance_m=self.match_distance_m())  # fmt: skip
        except MetricsError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err
        res = evaluate_detections(frames, threshold=self.core_threshold(),
                                  class_aware=self.class_aware,
                                  classes=self.classes or None)  # fmt: skip
        for t, block in enumerate(res.per_frame):
            for k, cls in enumerate(res.classes):
                for j, fld in enumerate(DETECTION_FIELDS):
                    self.rows.append((self.frames[t], self.stamps[t], f"{fld}@{cls}",
                                      float(block[k, j])))  # fmt: skip
        for cls, c in res.per_class.items():
            self._by_class[cls] = {k: float(v) for k, v in c.summary().items()}
        return {k: float(v) for k, v in res.total.summary().items()}

    def stat_specs(self) -> tuple[Stat, ...]:
        ranged = any(v.get("range_n", 0.0) > 0 for v in self._by_class.values())
        return (*self.stats, *RANGE_STATS) if ranged else self.stats

    def definitions(self) -> dict[str, str]:
        how = (f"a detection matches an object of {'its' if self.class_aware else 'any'} class "
               f"by {self.similarity} {'within' if self.similarity == 'center' else '>='} "
               f"{self.threshold:g}{' m' if self.similarity == 'center' else ''}")
        return {
            "precision": f"TP / (TP + FP) over every frame; {how} (x 100)",
            "fp_rate": f"FP / (TP + FP): the share of detections matching no object; {how} "
                       "(x 100)",
            "miss_rate": f"FN / (TP + FN): the share of objects no detection matches; {how} "
                         "(x 100)",
            "range_mae_m": "mean |estimated - true range| of the matched objects with ranges",
            "range_rmse_m": "root mean square range error of the matched objects with ranges",
        }


class DetectionKind(ObjectKind):
    name = "detection"
    keys = ("kind", "pred", "truth", "similarity", "threshold", "class_aware", "classes",
            "label")  # fmt: skip
    stats = (
        ("precision", "Precision", "fraction", "higher"),
        ("fp_rate", "FP rate", "fraction", "lower"),
        ("miss_rate", "Miss rate", "fraction", "lower"),
    )
    class_flag = "class_aware"
    class_flag_default = True

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return DetectionScorer(spec, self.stats)

    def column_stats(self, table: Mapping[str, Any]) -> tuple[str, ...]:
        overall = (*(s[0] for s in self.stats), *(s[0] for s in RANGE_STATS))
        per_class = ("precision", "fp_rate", "miss_rate", "TP", "FP", "FN", "range_mae_m")
        return (*overall, *(f"*/{s}" for s in per_class))


KIND = DetectionKind()
