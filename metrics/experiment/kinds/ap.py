"""The ``ap`` metric kind: average precision of scored detections (:mod:`metrics.ap`).

::

    [metrics.ap]
    kind = "ap"
    pred = "boxes"            # scored detections (a product or a stream), every box a score
    truth = "truth"
    similarity = "iou2d"      # iou2d, iou3d or bev
    style = "voc"             # "voc": mAP at iou_threshold; "coco": mAP over IoU 0.50:0.95,
                              # AP50 and AP75 (pycocotools' matching, 101 recall points)
    iou_threshold = 0.5       # voc
    interpolation = "all-point"   # voc: all-point (VOC2010+) or voc11 (VOC2007)
    classes = ["Car", "Pedestrian"]   # optional: only these classes

Frames pair by the runner's frame, as for the ``detection`` kind. ``tracks.parquet`` keeps each
frame's objects (role ``gt``: class in ``group``), detections (``pred``: score in ``value``)
and IoUs (``sim``), so the report recomputes AP on resampled frames.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, Scorer, Stat
from metrics.experiment.kinds.objects import ObjectKind, ObjectScorer
from metrics.topics import ObjectFrame

__all__ = ["KIND", "APKind", "APScorer", "ap_frames_of"]

STYLES = ("voc", "coco")


def ap_frames_of(gt: Sequence[ObjectFrame], pred: Sequence[ObjectFrame],
                 similarity: str) -> list[Any]:
    """One :class:`~metrics.ap.APFrame` per collected frame."""
    from metrics.ap import APFrame
    from metrics.topics import _similarity

    out = []
    for g, p in zip(gt, pred, strict=True):
        if not np.isfinite(p.scores).all():
            raise MetricsError("a detection without a score (AP ranks detections by score)")
        out.append(APFrame(gt_classes=g.classes, pred_classes=p.classes, pred_scores=p.scores,
                           iou=_similarity(g, p, similarity, 0.0)))  # fmt: skip
    return out


def ap_scores(frames: Sequence[Any], params: Mapping[str, Any],
              classes: Sequence[str] | None = None) -> tuple[dict[str, float],
                                                             dict[str, float]]:
    """(mAP and the style's other scores, per-class AP) of AP frames."""
    from metrics.ap import average_precision, coco_map

    if str(params.get("style", "voc")) == "coco":
        res = coco_map(frames, classes=classes)
        return {"mAP": res.map, "AP50": res.ap50, "AP75": res.ap75}, dict(res.per_class)
    voc = average_precision(frames, iou_threshold=float(params.get("iou_threshold", 0.5)),
                            matching="voc",
                            interpolation=str(params.get("interpolation", "all-point")),  # type: ignore[arg-type]
                            classes=classes)  # fmt: skip
    return {"mAP": voc.map}, {c: a.ap for c, a in voc.per_class.items()}


def _one_class(frames: Sequence[ObjectFrame]) -> list[ObjectFrame]:
    """Class-agnostic AP: every object and detection of one class, ``object``."""
    import dataclasses

    return [dataclasses.replace(f, classes=("object",) * len(f.classes)) for f in frames]


class APScorer(ObjectScorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.params = dict(spec)
        self._tracks: list[tuple[str, int, str, int, int, float]] = []

    def on_frame(self, index: int, stamp_ns: int, gt: ObjectFrame, pred: ObjectFrame) -> None:
        self.rows.append((index, stamp_ns, "n_gt", float(len(gt.classes))))
        self.rows.append((index, stamp_ns, "n_pred", float(len(pred.classes))))

    def summary(self) -> dict[str, float]:
        if not self.gt:
            return {s: math.nan for s, *_ in self.stat_specs()}
        gt, pred = self.gt, self.pred
        if not bool(self.params.get("class_aware", True)):
            gt, pred = _one_class(gt), _one_class(pred)
        try:
            frames = ap_frames_of(gt, pred, self.similarity)
        except MetricsError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err
        for t, f in enumerate(frames):
            fr = self.frames[t]
            self._tracks += [(c, fr, "gt", i, -1, math.nan) for i, c in enumerate(f.gt_classes)]
            self._tracks += [(c, fr, "pred", j, -1, float(s))
                             for j, (c, s) in enumerate(zip(f.pred_classes, f.pred_scores,
                                                            strict=True))]  # fmt: skip
            self._tracks += [("", fr, "sim", int(i), int(j), float(f.iou[i, j]))
                             for i, j in zip(*np.nonzero(f.iou > 0), strict=True)]
        scores, per_class = ap_scores(frames, self.params, self.classes or None)
        self._by_class = {c: {"AP": float(v)} for c, v in per_class.items()}
        return {k: float(v) for k, v in scores.items()}

    def stat_specs(self) -> tuple[Stat, ...]:
        if str(self.params.get("style", "voc")) == "coco":
            return (("mAP", "mAP@[.5:.95]", "fraction", "higher"),
                    ("AP50", "AP50", "fraction", "higher"), ("AP75", "AP75", "fraction", "higher"))
        t = float(self.params.get("iou_threshold", 0.5))
        return (("mAP", f"mAP@{t:g}", "fraction", "higher"),)

    def stat_extras(self) -> dict[str, Any]:
        p = self.params
        return {"style": p.get("style", "voc"), "iou_threshold": float(p.get("iou_threshold", 0.5)),
                "interpolation": p.get("interpolation", "all-point"),
                "class_aware": bool(p.get("class_aware", True)),
                "similarity": self.similarity, "classes": list(self.classes)}  # fmt: skip

    def definitions(self) -> dict[str, str]:
        p = self.params
        if str(p.get("style", "voc")) == "coco":
            how = ("COCO-style AP (pycocotools' matching, 101 recall points) of "
                   f"{self.similarity}, averaged over the classes with objects")
            return {"mAP": f"{how} and IoU 0.50:0.05:0.95 (x 100)",
                    "AP50": f"{how} at IoU 0.5 (x 100)", "AP75": f"{how} at IoU 0.75 (x 100)"}
        return {"mAP": (f"VOC AP ({p.get('interpolation', 'all-point')} interpolation) at "
                        f"{self.similarity} > {float(p.get('iou_threshold', 0.5)):g}, averaged "
                        "over the classes with objects (x 100)")}

    def tracks(self) -> list[tuple[str, int, str, int, int, float]]:
        return self._tracks


class APKind(ObjectKind):
    name = "ap"
    keys = ("kind", "pred", "truth", "similarity", "threshold", "style", "iou_threshold",
            "interpolation", "classes", "class_aware", "label")  # fmt: skip
    stats = (("mAP", "mAP", "fraction", "higher"),)
    class_flag = "class_aware"
    class_flag_default = True

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        key = f"metrics.{metric}"
        if table.setdefault("similarity", "iou2d") not in ("iou2d", "iou3d", "bev"):
            raise ctx.error(f"{key}.similarity", "AP needs iou2d, iou3d or bev")
        super().check(ctx, metric, table)
        if table.setdefault("style", "voc") not in STYLES:
            raise ctx.error(f"{key}.style", f"must be voc or coco, not {table['style']!r}")
        t = table.setdefault("iou_threshold", 0.5)
        if not isinstance(t, int | float) or isinstance(t, bool) or not 0 <= t <= 1:
            raise ctx.error(f"{key}.iou_threshold", "must be in [0, 1]")
        if table.setdefault("interpolation", "all-point") not in ("all-point", "voc11"):
            raise ctx.error(f"{key}.interpolation", "must be all-point or voc11")

    def column_stats(self, table: Mapping[str, Any]) -> tuple[str, ...]:
        return ("mAP", "AP50", "AP75") if table.get("style") == "coco" else ("mAP",)

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return APScorer(spec, self.stats)


KIND = APKind()
