"""The ``evidence`` metric kind: the class evidence of matched objects (the D–S study's table).

Per frame the strategy's image boxes (``pred``) are matched to the ground-truth image boxes
(``truth``) by IoU ≥ ``min_iou`` (gated, then Hungarian, :func:`metrics.distance.
match_to_truth`); for every matched object of a class in ``classes`` the box's mass function
is added up: a fused box's :class:`~replay.products.ClassEvidence` masses, else its class score
vector as ``ds_fusion`` turns it into masses (:func:`fusion.ds_fusion.class_masses` over
``frame``: the scores on their classes, the rest on Θ). The statistics are the means over the
matched objects, per true class: ``<class>/m_<mass>`` for each class of ``masses`` and
``<class>/m_theta`` (Θ, "uncertainty"), and ``<class>/n`` the objects averaged — the study's
table reads "probabilities pedestrian / car / uncertainty" of camera, LiDAR and fused
detections per class.

``sources = "fused"`` averages only boxes whose evidence says both sensors saw them
(``camera+lidar``), leaving out the single-sensor boxes ``ds_fusion`` passes through;
``difficulty`` + ``objects`` ignore ground truth below a level (:mod:`metrics.difficulty`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from fusion.detections import boxes2d_of
from fusion.ds_fusion import class_masses
from metrics.difficulty import difficulty_from_spec
from metrics.distance import match_to_truth
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup
from metrics.experiment.kinds.objects import check_difficulty, frame_ignores
from metrics.topics import ObjectFrame, frame_from_message
from replay.errors import FusionReplayError
from replay.products import Boxes2D

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "EvidenceKind", "EvidenceScorer", "box_masses"]

F64 = npt.NDArray[np.float64]
SOURCES = ("all", "fused")
DEFAULT_FRAME = ("Car", "Pedestrian", "Cyclist")


def _slug(name: str) -> str:
    return name.lower().replace(" ", "_")


def box_masses(boxes: Boxes2D, frame: Sequence[str]) -> tuple[F64, tuple[str, ...]]:
    """Mass functions ``(N, C + 1)`` of image boxes and their class names (Θ last): a fused
    box's evidence, else its class scores over ``frame`` as ``ds_fusion`` builds them."""
    if boxes.evidence is not None:
        return np.asarray(boxes.evidence.masses, np.float64), tuple(boxes.evidence.class_names)
    masses, _ = class_masses(boxes, tuple(frame), source="evidence: box scores")
    return masses, tuple(frame)


class EvidenceScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.truth_key = str(spec["truth"])
        self.min_iou = float(spec["min_iou"])
        self.classes = tuple(str(c) for c in spec["classes"])
        self.masses = tuple(str(c) for c in spec["masses"])
        self.frame = tuple(str(c) for c in spec["frame"])
        self.fused_only = spec.get("sources", "all") == "fused"
        self.difficulty = (difficulty_from_spec(spec["difficulty"], f"metric {self.name}")
                           if "difficulty" in spec else None)
        self.objects_key = str(spec.get("objects", ""))
        self._sum = np.zeros((len(self.classes), len(self.masses) + 1))
        self._n = np.zeros(len(self.classes))

    def update(self, result: FrameResult) -> None:
        idx, stamp = int(result.index), int(result.stamp_ns)
        truth, pred = lookup(result, self.truth_key), lookup(result, self.pred_key)
        if truth is None:
            self.rows.append((idx, stamp, "missing", 1.0))
            return
        try:
            gt = frame_from_message(truth)
            boxes = boxes2d_of(pred) if pred is not None else None
        except FusionReplayError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err
        if boxes is None or gt.kind != "2d":
            return
        try:
            masses, names = box_masses(boxes, self.frame)
        except FusionReplayError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err
        lower = [n.lower() for n in names]
        cols = [lower.index(m.lower()) if m.lower() in lower else -1 for m in self.masses]
        pairs = match_to_truth(boxes.xyxy, gt.boxes, min_iou=self.min_iou)
        if self.difficulty is not None:
            pred_frame = ObjectFrame(stamp_ns=stamp, kind="2d", ids=("",) * boxes.xyxy.shape[0],
                                     classes=boxes.labels, scores=boxes.scores,
                                     boxes=boxes.xyxy.reshape(-1, 4),
                                     ranges_m=np.zeros(0))  # fmt: skip
            ignored = frame_ignores(self.difficulty, result, self.objects_key, gt, pred_frame)[0]
            pairs = pairs[~ignored[pairs[:, 1]]] if pairs.size else pairs
        if self.fused_only and boxes.evidence is not None and pairs.size:
            both = np.asarray(["+" in s for s in boxes.evidence.sources], dtype=bool)
            pairs = pairs[both[pairs[:, 0]]]
        frame_sum = np.zeros_like(self._sum)
        frame_n = np.zeros_like(self._n)
        for i, j in pairs.tolist():
            cls = gt.classes[j]
            if cls not in self.classes:
                continue
            k = self.classes.index(cls)
            m = masses[i]
            frame_sum[k, :-1] += [m[c] if c >= 0 else 0.0 for c in cols]
            frame_sum[k, -1] += m[-1]
            frame_n[k] += 1
        self._sum += frame_sum
        self._n += frame_n
        for k, cls in enumerate(self.classes):
            if frame_n[k]:
                self.rows.append((idx, stamp, f"{cls}/n", float(frame_n[k])))
                for c, name in enumerate((*self.masses, "theta")):
                    self.rows.append((idx, stamp, f"{cls}/sum_m_{_slug(name)}",
                                      float(frame_sum[k, c])))

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for k, cls in enumerate(self.classes):
            n = float(self._n[k])
            for c, name in enumerate((*self.masses, "theta")):
                out[f"{cls}/m_{_slug(name)}"] = float(self._sum[k, c]) / n if n else math.nan
            out[f"{cls}/n"] = n
        return out


def _stats(table: Mapping[str, Any]) -> tuple[Stat, ...]:
    out: list[Stat] = []
    for cls in table["classes"]:
        for name in (*table["masses"], "theta"):
            label = "Θ" if name == "theta" else f"m({name})"
            better = "higher" if name.lower() == str(cls).lower() else "lower"
            out.append((f"{cls}/m_{_slug(name)}", f"{cls}: {label}", "", better))
        out.append((f"{cls}/n", f"{cls}: n", "count", "higher"))
    return tuple(out)


class EvidenceKind(MetricKind):
    name = "evidence"
    keys = ("kind", "pred", "truth", "min_iou", "classes", "masses", "frame", "sources",
            "difficulty", "objects", "label")  # fmt: skip
    stats = ()

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        key = f"metrics.{metric}"
        if table.get("truth") not in ctx.streams:
            raise ctx.error(f"{key}.truth",
                            f"{table.get('truth')!r} is not a stream or ground_truth name")
        thr = table.setdefault("min_iou", 0.5)
        if isinstance(thr, bool) or not isinstance(thr, int | float) or not 0 < thr <= 1:
            raise ctx.error(f"{key}.min_iou", f"must be in (0, 1], not {thr!r}")
        frame = table.setdefault("frame", list(DEFAULT_FRAME))
        for name, default in (("classes", ["Car", "Pedestrian"]),
                              ("masses", ["Pedestrian", "Car"]), ("frame", frame)):
            v = table.setdefault(name, default)
            if not isinstance(v, list) or not v or not all(isinstance(c, str) and c for c in v):
                raise ctx.error(f"{key}.{name}", "must be a non-empty array of class names")
        if table.setdefault("sources", "all") not in SOURCES:
            raise ctx.error(f"{key}.sources", f"must be one of {', '.join(SOURCES)}, not "
                            f"{table['sources']!r}")
        check_difficulty(ctx, key, table)

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return EvidenceScorer(spec, _stats(spec))

    def column_stats(self, table: Mapping[str, Any]) -> tuple[str, ...]:
        # per-class keys are checked as '<metric>/*/<stat>' patterns
        own = tuple(s[0] for s in _stats(table))
        return (*own, *sorted({f"*/{k.split('/', 1)[1]}" for k in own}))


KIND = EvidenceKind()
