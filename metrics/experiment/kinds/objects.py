"""What the ``tracking`` and ``detection`` kinds share: their table and the per-frame objects."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from metrics.difficulty import Difficulty, difficulty_from_spec, objects_by_id
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, MetricKind, Scorer, Stat, lookup
from metrics.similarity import SIMILARITIES
from metrics.topics import ObjectFrame, frame_from_message

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["ObjectKind", "ObjectScorer", "check_difficulty", "frame_ignores"]


def check_difficulty(ctx: CheckContext, key: str, table: dict[str, Any]) -> None:
    """Validate a table's ``difficulty`` (a preset name or table, :mod:`metrics.difficulty`)
    and its ``objects`` stream (``/ground_truth/objects``), in place."""
    if "difficulty" not in table:
        if "objects" in table:
            raise ctx.error(f"{key}.objects", "is used by difficulty, which is not set")
        return
    try:
        difficulty_from_spec(table["difficulty"], f"{key}.difficulty")
    except MetricsError as err:
        raise ctx.error(f"{key}.difficulty", str(err)) from err
    objects = table.get("objects")
    if objects is None or objects not in ctx.streams:
        raise ctx.error(f"{key}.objects", f"{objects!r} is not a stream or ground_truth name "
                        "(difficulty needs the /ground_truth/objects stream)")


def frame_ignores(difficulty: Difficulty, result: FrameResult, objects_key: str,
                  gt: ObjectFrame, pred: ObjectFrame) -> tuple[npt.NDArray[np.bool_],
                                                             npt.NDArray[np.bool_]]:
    """Which ground-truth objects and predictions of a frame ``difficulty`` ignores."""
    msg = lookup(result, objects_key)
    objects = objects_by_id(msg) if msg is not None else {}

    def heights(f: ObjectFrame) -> npt.NDArray[np.float64]:
        if f.kind == "2d":
            return np.asarray(f.boxes[:, 3] - f.boxes[:, 1], dtype=np.float64)
        return np.full(len(f.ids), np.inf)  # 3D boxes: no image height to filter on

    return (difficulty.ignored_truth(gt.ids, heights(gt), objects),
            difficulty.ignored_predictions(heights(pred)))


class ObjectScorer(Scorer):
    """Collects the ground-truth and predicted objects of each frame; frames pair by the
    runner's frame, not by stamp, so the pipeline's sync policy decides which messages belong
    together."""

    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.truth_key = str(spec["truth"])
        self.similarity = str(spec["similarity"])
        self.threshold = float(spec["threshold"])
        self.classes = tuple(str(c) for c in spec.get("classes", ()))
        self.frames: list[int] = []
        self.stamps: list[int] = []
        self.gt: list[ObjectFrame] = []
        self.pred: list[ObjectFrame] = []
        self._by_class: dict[str, dict[str, float]] = {}

    def _frame(self, obj: Any, index: int) -> ObjectFrame:
        try:
            f = frame_from_message(obj)
        except MetricsError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err
        if self.classes:
            f = f.select(np.asarray([c in self.classes for c in f.classes], dtype=bool))
        # the stamp becomes the frame's position: pairing by frame, stamps need not be unique
        return dataclasses.replace(f, stamp_ns=index)

    def update(self, result: FrameResult) -> None:
        truth, pred = lookup(result, self.truth_key), lookup(result, self.pred_key)
        idx, stamp = int(result.index), int(result.stamp_ns)
        if truth is None:
            self.rows.append((idx, stamp, "missing", 1.0))
            return
        t = len(self.gt)
        g = self._frame(truth, t)
        if pred is None:
            width = g.boxes.shape[1]
            p = ObjectFrame(stamp_ns=t, kind=g.kind, ids=(), classes=(), scores=np.zeros(0),
                            boxes=np.zeros((0, width)), ranges_m=np.zeros(0))  # fmt: skip
        else:
            p = self._frame(pred, t)
        self.gt.append(g)
        self.pred.append(p)
        self.frames.append(idx)
        self.stamps.append(stamp)
        self.on_frame(idx, stamp, g, p)

    def on_frame(self, index: int, stamp_ns: int, gt: ObjectFrame, pred: ObjectFrame) -> None:
        """A frame's objects were collected."""

    def match_distance_m(self) -> float:
        return self.threshold if self.similarity == "center" else 2.0

    def core_threshold(self) -> float:
        return 0.5 if self.similarity == "center" else self.threshold

    def stat_extras(self) -> dict[str, Any]:
        return {"core_threshold": self.core_threshold()}

    def by_class(self) -> Mapping[str, Mapping[str, float]]:
        return self._by_class

    def spec_extras(self, spec: dict[str, Any], params: Mapping[str, Any]) -> None:
        spec.setdefault("classes", {})[self.name] = sorted(self._by_class)


class ObjectKind(MetricKind):
    """``pred`` objects (boxes with ids/classes) against the ``truth`` stream's, matched by
    ``similarity`` above ``threshold`` (``center``: a distance in metres), ``classes`` kept."""

    class_flag: str
    """The boolean key of the kind's table (``per_class`` / ``class_aware``)."""
    class_flag_default: bool

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        key = f"metrics.{metric}"
        if table.get("truth") not in ctx.streams:
            raise ctx.error(f"{key}.truth",
                            f"{table.get('truth')!r} is not a stream or ground_truth name")
        sim = table.setdefault("similarity", "iou2d")
        if sim not in SIMILARITIES:
            raise ctx.error(f"{key}.similarity",
                            f"unknown similarity {sim!r} (allowed: {', '.join(SIMILARITIES)})")
        thr = table.setdefault("threshold", 2.0 if sim == "center" else 0.5)
        if not isinstance(thr, int | float) or isinstance(thr, bool) or thr <= 0 or (
                sim != "center" and thr > 1):  # fmt: skip
            raise ctx.error(f"{key}.threshold",
                            "must be in (0, 1] (for center: a distance in metres > 0)")
        classes = table.setdefault("classes", [])
        if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
            raise ctx.error(f"{key}.classes", "must be an array of class names")
        if not isinstance(table.setdefault(self.class_flag, self.class_flag_default), bool):
            raise ctx.error(f"{key}.{self.class_flag}", "must be true or false")
