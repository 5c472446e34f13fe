"""The ``track_stats`` metric kind: a tracker's tracks without ground truth (tracks, lengths,
fragmentations, the id-switch proxy of :mod:`metrics.track_stats`).

``pred`` is a ``Tracks`` product or a mapped stream of tracks (``[inputs.NAME]`` with an ``id``,
e.g. a recorded tracker's output); ``min_length`` (frames, default 3) and ``iou_threshold``
(default 0.5) set the short-track and id-switch rules; ``classes`` keeps those labels only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup
from metrics.track_stats import track_stats
from replay.products import Boxes2D, Tracks

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "TrackStatsKind", "TrackStatsScorer"]

STATS: tuple[Stat, ...] = (
    ("tracks", "Tracks", "count", "lower"),
    ("mean_length", "Mean length", "frames", "higher"),
    ("short_tracks", "Short tracks", "count", "lower"),
    ("fragmentations", "Frag.", "count", "lower"),
    ("id_switches", "ID sw. (proxy)", "count", "lower"),
    ("per_frame", "Tracks / frame", "", "higher"),
)


class TrackStatsScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.min_length = int(spec.get("min_length", 3))
        self.iou_threshold = float(spec.get("iou_threshold", 0.5))
        self.classes = tuple(str(c) for c in spec.get("classes", ()))
        self.ids: list[npt.NDArray[np.int64]] = []
        self.boxes: list[npt.NDArray[np.float64]] = []

    def update(self, result: FrameResult) -> None:
        obj = lookup(result, self.pred_key)
        idx, stamp = int(result.index), int(result.stamp_ns)
        if obj is None:
            ids, boxes = np.zeros(0, np.int64), np.zeros((0, 4))
        else:
            if not isinstance(obj, Tracks):
                raise MetricsError(f"metric {self.name}: {self.pred_key} is a "
                                   f"{type(obj).__name__}, not tracks (map a stream with an id, "
                                   "or bind a tracker's tracks)")
            b = obj.boxes
            ids = np.asarray(b.ids, np.int64)
            boxes = np.asarray(b.xyxy, np.float64).reshape(-1, 4) if isinstance(
                b, Boxes2D) else np.zeros((0, 4))
            if self.classes and len(b.labels) == ids.size:
                keep = np.asarray([c in self.classes for c in b.labels], bool)
                ids = ids[keep]
                boxes = boxes[keep] if boxes.shape[0] == keep.size else boxes
        self.ids.append(ids)
        self.boxes.append(boxes)
        self.rows.append((idx, stamp, "tracks", float(ids.size)))

    def summary(self) -> dict[str, float]:
        s = track_stats(self.ids, self.boxes, min_length=self.min_length,
                        iou_threshold=self.iou_threshold).as_dict()
        return {k: s[k] for k, *_ in self.stats}

    def definitions(self) -> dict[str, str]:
        return {
            "tracks": "distinct track ids",
            "mean_length": "frames per track (frames where its id is reported)",
            "short_tracks": f"tracks reported on fewer than {self.min_length} frames",
            "fragmentations": "times a track disappears and returns with the same id",
            "id_switches": "boxes of consecutive frames matched by IoU ≥ "
                           f"{self.iou_threshold:g} whose ids differ (no ground truth)",
            "per_frame": "tracks reported per frame",
        }


class TrackStatsKind(MetricKind):
    """Tracks without ground truth (:mod:`metrics.track_stats`)."""

    name = "track_stats"
    keys = ("kind", "pred", "label", "min_length", "iou_threshold", "classes")
    stats = STATS

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        n = table.get("min_length", 3)
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ctx.error(f"metrics.{metric}.min_length", "must be an integer ≥ 1")
        t = table.get("iou_threshold", 0.5)
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0 < t <= 1:
            raise ctx.error(f"metrics.{metric}.iou_threshold", "must be in (0, 1]")
        classes = table.get("classes", [])
        if not isinstance(classes, list) or not all(isinstance(c, str) for c in classes):
            raise ctx.error(f"metrics.{metric}.classes", "must be an array of strings")

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return TrackStatsScorer(spec, self.stats)


KIND = TrackStatsKind()
