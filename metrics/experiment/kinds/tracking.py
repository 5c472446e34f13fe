"""The ``tracking`` metric kind: CLEAR MOT, Identity and HOTA of tracked objects.

By default the ``pred`` objects are scored against the ``truth`` stream's frame by frame.
``preprocess = "kitti"`` scores them as TrackEval's KITTI benchmark does
(:func:`metrics.kitti.preprocess_kitti`) against the sequence's label file ``kitti_labels``
(a path; ``{dir}``, ``{stem}``, ``{name}`` of the recording): DontCare regions and the van /
person-sitting distractors absorb the tracks on them, ground truth occluded above 2 or
truncated is left out together with the tracks matched to it, and unmatched tracks lower than
25 px or inside a DontCare region are dropped — car and pedestrian only (KITTI has no cyclist
tracking class), tracks taken from the KITTI result lines of the collected ``Tracks``.

``difficulty`` + ``objects`` (:mod:`metrics.difficulty`, the driving recordings'
``/ground_truth/objects``) ignore the ground truth below a level the same way: per frame the
tracks are matched to all ground truth (Hungarian on the similarity, pairs below the threshold
never match), tracks matched to ignored objects and unmatched tracks lower than the level's
``min_height_px`` are dropped, then the ignored objects.

``result_files`` (default true): when ``pred`` is a ``Tracks`` product, the job's tracks are
written beside its results as ``tracks-<metric>.kitti.txt`` (KITTI tracking) and
``tracks-<metric>.mot.txt`` (MOTChallenge; :mod:`metrics.experiment.kinds.track_files`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from metrics.difficulty import difficulty_from_spec
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, Scorer, Stat, lookup
from metrics.experiment.kinds.objects import (
    ObjectKind,
    ObjectScorer,
    check_difficulty,
    frame_ignores,
)
from metrics.experiment.kinds.track_files import TrackCollector
from metrics.kitti import preprocess_kitti, read_kitti_labels
from metrics.results import file_sha256
from metrics.topics import ObjectFrame, frame_similarity, sequence_from_object_frames
from metrics.tracking import SequenceData, combine_results, evaluate_sequence, sequence_from_frames

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "KITTI_CLASSES", "TrackingKind", "TrackingScorer", "check_kitti_labels"]

PREPROCESS = ("none", "kitti")
KITTI_CLASSES = {"car": "Car", "pedestrian": "Pedestrian"}
"""TrackEval's KITTI classes and the recordings' class names."""


def check_kitti_labels(ctx: CheckContext, key: str, table: dict[str, Any], *,
                       required: bool) -> None:
    """Resolve a table's ``kitti_labels`` path template against the experiment's folder."""
    labels = table.get("kitti_labels")
    if labels is None:
        if required:
            raise ctx.error(f"{key}.kitti_labels", "is required (the sequence's label_02 file; "
                            "{dir}, {stem}, {name} of the recording)")
        return
    if not isinstance(labels, str) or not labels:
        raise ctx.error(f"{key}.kitti_labels", "must be a path")
    table["kitti_labels"] = labels if Path(labels).is_absolute() or labels.startswith("{") \
        else str((ctx.base_dir / labels).resolve())


def labels_for_recording(spec: dict[str, Any], recording: Path, name: str) -> dict[str, Any]:
    if "kitti_labels" not in spec:
        return spec
    path = str(spec["kitti_labels"]).format(dir=str(recording.parent), stem=recording.stem,
                                            name=name)
    return {**spec, "kitti_labels": path}


def labels_hashable(spec: Mapping[str, Any]) -> Mapping[str, Any]:
    path = Path(str(spec.get("kitti_labels", "")))
    if "kitti_labels" in spec and path.is_file():
        return {**spec, "kitti_labels": {"sha256": file_sha256(path)}}
    return spec


class TrackingScorer(ObjectScorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat], ctx: JobContext) -> None:
        super().__init__(spec, stats)
        self.per_class = bool(spec.get("per_class", False))
        self.preprocess = str(spec.get("preprocess", "none"))
        self.kitti_labels = str(spec.get("kitti_labels", ""))
        self.result_files = bool(spec.get("result_files", True))
        self.difficulty = (difficulty_from_spec(spec["difficulty"], f"metric {self.name}")
                           if "difficulty" in spec else None)
        self.objects_key = str(spec.get("objects", ""))
        self._result: FrameResult | None = None
        self.collector = TrackCollector(ctx.recording_path, self.name)
        self._tracks: list[tuple[str, int, str, int, int, float]] = []

    def update(self, result: FrameResult) -> None:
        self._result = result
        super().update(result)
        self.collector.add(int(result.index), int(result.stamp_ns),
                           lookup(result, self.pred_key))

    def on_frame(self, index: int, stamp_ns: int, gt: ObjectFrame, pred: ObjectFrame) -> None:
        if self.difficulty is not None and self._result is not None:
            gt, pred = self._without_ignored(gt, pred)
            self.gt[-1], self.pred[-1] = gt, pred
        self.rows.append((index, stamp_ns, "n_gt", float(len(gt.ids))))
        self.rows.append((index, stamp_ns, "n_pred", float(len(pred.ids))))

    def _without_ignored(self, gt: ObjectFrame, pred: ObjectFrame
                         ) -> tuple[ObjectFrame, ObjectFrame]:
        """The frame's objects without the ignored ground truth and the tracks it absorbs."""
        from scipy.optimize import linear_sum_assignment

        if self.difficulty is None or self._result is None:
            return gt, pred
        g_ign, p_small = frame_ignores(self.difficulty, self._result, self.objects_key, gt,
                                       pred)
        drop = np.zeros(len(pred.ids), dtype=bool)
        matched = np.zeros(len(pred.ids), dtype=bool)
        if (g_ign.any() or p_small.any()) and len(gt.ids) and len(pred.ids):
            sim = frame_similarity(gt, pred, self.similarity, self.match_distance_m())
            score = np.where(sim >= self.core_threshold() - 1e-12, sim, 0.0)
            rows, cols = linear_sum_assignment(-score)
            ok = score[rows, cols] > 0
            matched[cols[ok]] = True
            drop[cols[ok][g_ign[rows[ok]]]] = True  # tracks on ignored objects
        drop |= p_small & ~matched  # small tracks on nothing
        return gt.select(~g_ign), pred.select(~drop)

    def groups(self) -> Sequence[str | None]:
        if not self.per_class:
            return [None]
        return sorted({c for f in (*self.gt, *self.pred) for c in f.classes})

    def _sequences(self) -> list[tuple[str | None, SequenceData]]:
        if self.preprocess == "kitti":
            return self._kitti_sequences()
        out: list[tuple[str | None, SequenceData]] = []
        for cls in self.groups():
            try:
                out.append((cls, sequence_from_object_frames(
                    self.gt, self.pred, similarity=self.similarity,
                    match_distance_m=self.match_distance_m(), cls=cls)))  # fmt: skip
            except MetricsError as err:
                raise MetricsError(f"metric {self.name}: {err}") from err
        return out

    def _kitti_sequences(self) -> list[tuple[str | None, SequenceData]]:
        """TrackEval's KITTI preprocessing per class, over the runner's frames."""
        if self.frames and not self.collector:
            raise MetricsError(f"metric {self.name}: preprocess = 'kitti' needs Tracks in "
                               f"{self.pred_key!r} (got none)")
        gt = read_kitti_labels(self.kitti_labels)
        numbers = self.collector.frame_numbers()
        missing = [i for i in self.frames if i not in numbers]
        if missing:
            raise MetricsError(f"metric {self.name}: frame {missing[0]} has no Tracks in "
                               f"{self.pred_key!r} (preprocess = 'kitti' scores every frame)")
        kitti_frames = [numbers[i] for i in self.frames]
        num_frames = max(kitti_frames, default=-1) + 1
        gt = gt.rows(gt.frame < num_frames)
        pred = self.collector.kitti_labels()
        wanted = [c.lower() for c in self.classes] if self.classes else list(KITTI_CLASSES)
        out: list[tuple[str | None, SequenceData]] = []
        for cls in (c for c in KITTI_CLASSES if c in wanted):
            seq = preprocess_kitti(gt, pred, cls=cls, num_frames=num_frames,
                                   similarity=self.similarity, threshold=self.threshold)
            out.append((KITTI_CLASSES[cls], sequence_from_frames(
                gt_ids=[seq.gt_ids[k] for k in kitti_frames],
                pred_ids=[seq.pred_ids[k] for k in kitti_frames],
                similarity=[seq.similarity[k] for k in kitti_frames])))  # fmt: skip
        return out

    def summary(self) -> dict[str, float]:
        results = []
        sequences = self._sequences()
        for cls, seq in sequences:
            # KITTI: a group per class always (two sequences never share a group's ids)
            group = "all" if cls is None or not (self.per_class or self.preprocess == "kitti") \
                else cls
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
            if cls is not None and self.per_class:
                self._by_class[cls] = {k: float(v) for k, v in res.summary().items()}
        if not results or not self.gt:
            return {stat: math.nan for stat, *_ in self.stats}
        return {k: float(v) for k, v in combine_results(results).summary().items()}

    def tracks(self) -> list[tuple[str, int, str, int, int, float]]:
        return self._tracks

    def files(self) -> dict[str, bytes]:
        return self.collector.files() if self.result_files else {}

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
            "label", "preprocess", "kitti_labels", "result_files", "difficulty",
            "objects")  # fmt: skip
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

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        super().check(ctx, metric, table)
        key = f"metrics.{metric}"
        if table.setdefault("preprocess", "none") not in PREPROCESS:
            raise ctx.error(f"{key}.preprocess", f"must be one of {', '.join(PREPROCESS)}, not "
                            f"{table['preprocess']!r}")
        check_kitti_labels(ctx, key, table, required=table["preprocess"] == "kitti")
        if table["preprocess"] == "kitti":
            unknown = [c for c in table["classes"] if c.lower() not in KITTI_CLASSES]
            if unknown:
                raise ctx.error(f"{key}.classes", f"KITTI's tracking benchmark has car and "
                                f"pedestrian only, not {unknown[0]!r}")
        if not isinstance(table.setdefault("result_files", True), bool):
            raise ctx.error(f"{key}.result_files", "must be true or false")
        check_difficulty(ctx, key, table)
        if "difficulty" in table and table["preprocess"] == "kitti":
            raise ctx.error(f"{key}.difficulty", "KITTI preprocessing has its own filters")

    def for_recording(self, spec: dict[str, Any], recording: Path, name: str) -> dict[str, Any]:
        return labels_for_recording(spec, recording, name)

    def hashable(self, spec: Mapping[str, Any]) -> Mapping[str, Any]:
        return labels_hashable(spec)

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return TrackingScorer(spec, self.stats, ctx)


KIND = TrackingKind()
