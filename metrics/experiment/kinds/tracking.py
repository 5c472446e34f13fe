"""The ``tracking`` metric kind: CLEAR MOT, Identity and HOTA of tracked objects."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from metrics.errors import MetricsError
from metrics.experiment.kinds.base import JobContext, Scorer, Stat
from metrics.experiment.kinds.objects import ObjectKind, ObjectScorer
from metrics.topics import ObjectFrame, sequence_from_object_frames
from metrics.tracking import combine_results, evaluate_sequence

__all__ = ["KIND", "TrackingKind", "TrackingScorer"]


class TrackingScorer(ObjectScorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.per_class = bool(spec.get("per_class", False))
        self._tracks: list[tuple[str, int, str, int, int, float]] = []

    def on_frame(self, index: int, stamp_ns: int, gt: ObjectFrame, pred: ObjectFrame) -> None:
        self.rows.append((index, stamp_ns, "n_gt", float(len(gt.ids))))
        self.rows.append((index, stamp_ns, "n_pred", float(len(pred.ids))))

    def groups(self) -> Sequence[str | None]:
        if not self.per_class:
            return [None]
        return sorted({c for f in (*self.gt, *self.pred) for c in f.classes})

    def summary(self) -> dict[str, float]:
        results = []
        for cls in self.groups():
            try:
                seq = sequence_from_object_frames(
                    self.gt, self.pred, similarity=self.similarity,
                    match_distance_m=self.match_distance_m(), cls=cls)  # fmt: skip
            except MetricsError as err:
                raise MetricsError(f"metric {self.name}: {err}") from err
            group = "all" if cls is None else cls
            for t, (gi, pi, sim) in enumerate(zip(seq.gt_ids, seq.pred_ids, seq.similarity,
                                                  strict=True)):  # fmt: skip
                f = self.frames[t]
                self._tracks.extend((group, f, "gt", k, int(v), math.nan)
                                    for k, v in enumerate(gi))  # fmt: skip
                self._tracks.extend((group, f, "pred", k, int(v), math.nan)
                                    for k, v in enumerate(pi))  # fmt: skip
                for a, b in zip(*np.nonzero(sim > 0), strict=True):
                    self._tracks.append((group, f, "sim", int(a), int(b), float(sim[a, b])))
            res = evaluate_sequence(seq, threshold=self.core_threshold())
            results.append(res)
            if cls is not None:
                self._by_class[cls] = {k: float(v) for k, v in res.summary().items()}
        if not results or not self.gt:
            return {stat: math.nan for stat, *_ in self.stats}
        return {k: float(v) for k, v in combine_results(results).summary().items()}

    def tracks(self) -> list[tuple[str, int, str, int, int, float]]:
        return self._tracks

    def definitions(self) -> dict[str, str]:
        how = f"{self.similarity} >= {self.core_threshold():g} matches"
        return {
            "MOTA": f"1 - (FN + FP + IDSW) / objects (CLEAR MOT; {how}; x 100)",
            "MOTP": f"mean similarity of the matched pairs (CLEAR MOT; {how}; x 100)",
            "IDF1": "2 IDTP / (2 IDTP + IDFP + IDFN) of the best one-to-one id mapping (x 100)",
            "HOTA": "sqrt(DetA x AssA) averaged over similarity thresholds 0.05 ... 0.95 "
                    "(TrackEval; x 100)",
            "DetA": "TP / (TP + FN + FP) averaged over the thresholds (HOTA; x 100)",
            "AssA": "association accuracy of the matches averaged over the thresholds (HOTA; "
                    "x 100)",
            "IDSW": f"identity switches (CLEAR MOT; {how})",
            "FP": f"predicted boxes matching no object (CLEAR MOT; {how})",
            "FN": f"objects no predicted box matches (CLEAR MOT; {how})",
        }


class TrackingKind(ObjectKind):
    name = "tracking"
    keys = ("kind", "pred", "truth", "similarity", "threshold", "per_class", "classes",
            "label")  # fmt: skip
    stats = (
        ("MOTA", "MOTA", "fraction", "higher"),
        ("MOTP", "MOTP", "fraction", "higher"),
        ("IDF1", "IDF1", "fraction", "higher"),
        ("HOTA", "HOTA", "fraction", "higher"),
        ("DetA", "DetA", "fraction", "higher"),
        ("AssA", "AssA", "fraction", "higher"),
        ("IDSW", "IDSW", "count", "lower"),
        ("FP", "FP", "count", "lower"),
        ("FN", "FN", "count", "lower"),
    )
    class_flag = "per_class"
    class_flag_default = False

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return TrackingScorer(spec, self.stats)


KIND = TrackingKind()
