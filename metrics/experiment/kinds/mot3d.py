"""The ``mot3d`` metric kind: AB3DMOT's 3D-MOT measures (sAMOTA, AMOTA, AMOTP) per class.

The job's ``Tracks`` (``pred``) become a KITTI tracking result file (3D tracks taken into the
camera through the recording's ``/tf_static`` and ``CameraInfo``;
:mod:`metrics.experiment.kinds.track_files`), scored per class against the sequence's label
file ``kitti_labels`` (``{dir}``, ``{stem}``, ``{name}`` of the recording) by
:func:`metrics.mot3d.evaluate_3dmot` — AB3DMOT's evaluation script's definitions: 40 score
thresholds at recalls 1/40 … 1, min height 25 px, occlusion ≤ 2, truncation 0, DontCare
regions, van / person-sitting neighbours; 3D IoU ≥ 0.25 for 3D tracks (``similarity =
"auto"`` or ``"iou3d"``), 2D IoU ≥ 0.5 for image tracks (``"iou2d"``). Per class
(``classes``: car, pedestrian, cyclist) ``sAMOTA``, ``AMOTA``, ``AMOTP`` and the best
single-threshold ``MOTA``; the overall values are the means over the classes with ground
truth. The tracks are written beside the results (``tracks-<metric>.kitti.txt``, ``.mot.txt``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup
from metrics.experiment.kinds.track_files import TrackCollector
from metrics.experiment.kinds.tracking import (
    check_kitti_labels,
    labels_for_recording,
    labels_hashable,
)
from metrics.kitti import read_kitti_labels
from metrics.mot3d import evaluate_3dmot
from replay.products import Boxes3D

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "Mot3dKind", "Mot3dScorer"]

CLASSES = ("car", "pedestrian", "cyclist")
SIMILARITIES = ("auto", "iou3d", "iou2d")


class Mot3dScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat], ctx: JobContext) -> None:
        super().__init__(spec, stats)
        self.kitti_labels = str(spec["kitti_labels"])
        self.classes = tuple(str(c).lower() for c in spec["classes"])
        self.similarity = str(spec["similarity"])
        self.collector = TrackCollector(ctx.recording_path, self.name)
        self._by_class: dict[str, dict[str, float]] = {}

    def update(self, result: FrameResult) -> None:
        self.collector.add(int(result.index), int(result.stamp_ns), lookup(result, self.pred_key))

    def summary(self) -> dict[str, float]:
        if not self.collector:
            raise MetricsError(f"metric {self.name}: no Tracks in {self.pred_key!r} to score")
        gt = read_kitti_labels(self.kitti_labels)
        tracks = self.collector.kitti_labels()
        numbers = self.collector.frame_numbers()
        num_frames = max(numbers.values()) + 1
        three_d = any(isinstance(t.boxes, Boxes3D) for _, _, t in self.collector.frames)
        iou3d = three_d if self.similarity == "auto" else self.similarity == "iou3d"
        if iou3d and not three_d:
            raise MetricsError(f"metric {self.name}: similarity 'iou3d' needs 3D tracks")
        gt = gt.rows(gt.frame < num_frames)
        for cls in self.classes:
            r = evaluate_3dmot(gt, tracks, cls=cls, num_frames=num_frames, iou3d=iou3d)
            self._by_class[cls] = {"sAMOTA": r.samota, "AMOTA": r.amota, "AMOTP": r.amotp,
                                   "MOTA": r.best.mota, "n_gt": float(r.all_tracks.n_gt)}
        scored = [v for v in self._by_class.values() if v["n_gt"] > 0]
        out = {k: (sum(v[k] for v in scored) / len(scored) if scored else math.nan)
               for k in ("sAMOTA", "AMOTA", "AMOTP", "MOTA")}
        out["n_gt"] = float(sum(v["n_gt"] for v in self._by_class.values()))
        return out

    def by_class(self) -> Mapping[str, Mapping[str, float]]:
        return self._by_class

    def files(self) -> dict[str, bytes]:
        return self.collector.files()


class Mot3dKind(MetricKind):
    name = "mot3d"
    keys = ("kind", "pred", "kitti_labels", "classes", "similarity", "label")
    stats = (
        ("sAMOTA", "sAMOTA", "fraction", "higher"),
        ("AMOTA", "AMOTA", "fraction", "higher"),
        ("AMOTP", "AMOTP", "fraction", "higher"),
        ("MOTA", "MOTA (best threshold)", "fraction", "higher"),
    )

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        key = f"metrics.{metric}"
        check_kitti_labels(ctx, key, table, required=True)
        classes = table.setdefault("classes", list(CLASSES))
        if not isinstance(classes, list) or not classes or not all(
                isinstance(c, str) and c.lower() in CLASSES for c in classes):
            raise ctx.error(f"{key}.classes", f"must be some of {', '.join(CLASSES)}, not "
                            f"{classes!r}")
        if table.setdefault("similarity", "auto") not in SIMILARITIES:
            raise ctx.error(f"{key}.similarity", f"must be one of {', '.join(SIMILARITIES)}, "
                            f"not {table['similarity']!r}")

    def for_recording(self, spec: dict[str, Any], recording: Path, name: str) -> dict[str, Any]:
        return labels_for_recording(spec, recording, name)

    def hashable(self, spec: Mapping[str, Any]) -> Mapping[str, Any]:
        return labels_hashable(spec)

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return Mot3dScorer(spec, self.stats, ctx)

    def column_stats(self, table: Mapping[str, Any]) -> tuple[str, ...]:
        return (*(s[0] for s in self.stats), *(f"*/{s[0]}" for s in self.stats))


KIND = Mot3dKind()
