"""The ``distance`` metric kind: object distances of driving strategies against the truth.

A strategy's camera boxes carry an estimated distance (``Boxes2D.ranges_m``, or a
``Detection2DArray``'s hypothesis pose); each frame they are matched to the ground-truth image
boxes (``truth``, ids per object) by IoU ≥ ``min_iou`` (gated, then Hungarian), and each
ground-truth object's true distance is that from the sensor (the estimated boxes' frame, the
camera) to the nearest point of its 3D box in ``truth_3d`` (joined by id), and to its centre;
the sensor's origin comes from the runner's TF. Scoring is :mod:`metrics.distance`'s:

* ``mae_m``, ``rmse_m`` (against the nearest box point), ``centre_mae_m``, ``centre_rmse_m``
  (against the centre), over the ground-truth objects that got a distance;
* ``coverage`` — the share of ground-truth objects that got a distance;
* ``class_accuracy`` — the share of matched objects whose estimated class is the true one;
* each also per band of the true nearest distance (``mae_m@0-10m``, …, ``@40-infm``; edges
  ``bands_m``) and per class (``<metric>/<class>/<stat>``) in the summary and the long table.

``classes`` keeps the ground truth of those classes; ``difficulty`` + ``objects`` ignore the
ground truth below a level (:mod:`metrics.difficulty`): an estimate matched to an ignored
object counts nowhere. Frames without a 3D ground truth (the simulator writes it at the LiDAR
ticks) are skipped and counted as ``missing``. ``samples.parquet`` gets, per scored object,
the estimate (``pred_m``, NaN for none) and the true nearest distance (``truth_m``): the
report's error-against-distance figure. ``objects-<metric>.csv`` lists every scored object:
frame, id, true class, the estimated class, position in the sensor frame (camera: x right,
y down, z the depth; NaN where the boxes carry no position) and distance, and the truth's
centre in the sensor frame (KITTI's label ``z`` is its depth), nearest and centre distances.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from metrics.difficulty import difficulty_from_spec
from metrics.distance import (
    DEFAULT_BANDS_M,
    distance_samples,
    distance_stats,
    frame_distance_sums,
    match_to_truth,
    pool_sums,
    truth_distances,
)
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup
from metrics.experiment.kinds.objects import check_difficulty, frame_ignores
from metrics.topics import ObjectFrame, frame_from_message
from replay.errors import TransformError

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "OBJECT_COLUMNS", "DistanceKind", "DistanceScorer"]

_RENAME = {
    "distance/mae_m": "mae_m", "distance/rmse_m": "rmse_m",
    "distance_centre/mae_m": "centre_mae_m", "distance_centre/rmse_m": "centre_rmse_m",
    "distance/coverage": "coverage", "class/accuracy": "class_accuracy",
}  # fmt: skip


def _renamed(stats: Mapping[str, float]) -> dict[str, float]:
    out = {}
    for k, v in stats.items():
        base, _, band = k.partition("@")
        out[_RENAME[base] + (f"@{band}" if band else "")] = float(v)
    return out


OBJECT_COLUMNS = ("frame", "stamp_ns", "id", "class", "est_class", "est_x_m", "est_y_m",
                  "est_z_m", "est_range_m", "true_x_m", "true_y_m", "true_z_m",
                  "true_nearest_m", "true_centre_m")
"""The columns of ``objects-<metric>.csv``."""


def _positions(pred: Any, n: int) -> npt.NDArray[np.float64]:
    """``(n, 3)`` estimated positions of a Boxes2D product (NaN where it has none)."""
    pos = getattr(pred, "positions_m", None)
    if pos is not None and np.shape(pos) == (n, 3):
        return np.asarray(pos, dtype=np.float64)
    return np.full((n, 3), np.nan)


def _frame_id(obj: Any) -> str:
    data = getattr(obj, "data", obj)
    header = getattr(data, "header", None)
    return str(getattr(header, "frame_id", "") if header is not None
               else getattr(data, "frame_id", "")).lstrip("/")


class DistanceScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.truth_key = str(spec["truth"])
        self.truth_3d_key = str(spec["truth_3d"])
        self.min_iou = float(spec["min_iou"])
        self.bands = (*(float(b) for b in spec["bands_m"]), math.inf)
        self.classes = tuple(str(c) for c in spec.get("classes", ()))
        self.sensor_frame = str(spec.get("sensor_frame", ""))
        self.difficulty = (difficulty_from_spec(spec["difficulty"], f"metric {self.name}")
                           if "difficulty" in spec else None)
        self.objects_key = str(spec.get("objects", ""))
        self._sums: list[dict[str, float]] = []
        self._class_sums: dict[str, list[dict[str, float]]] = {}
        self._samples: list[tuple[int, int, float, float]] = []
        self._by_class: dict[str, dict[str, float]] = {}
        self._objects: list[str] = [",".join(OBJECT_COLUMNS)]

    def _frame(self, obj: Any) -> ObjectFrame:
        try:
            return frame_from_message(obj)
        except MetricsError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err

    def update(self, result: FrameResult) -> None:
        idx, stamp = int(result.index), int(result.stamp_ns)
        t2, t3, p = (lookup(result, k) for k in (self.truth_key, self.truth_3d_key, self.pred_key))
        if t2 is None or t3 is None:
            self.rows.append((idx, stamp, "missing", 1.0))
            return
        gt, gt3 = self._frame(t2), self._frame(t3)
        if gt.kind != "2d" or gt3.kind != "3d":
            raise MetricsError(f"metric {self.name}: truth must hold image boxes and truth_3d "
                               f"3D boxes (got {gt.kind} and {gt3.kind})")
        pred = self._frame(p) if p is not None else ObjectFrame(
            stamp_ns=stamp, kind="2d", ids=(), classes=(), scores=np.zeros(0),
            boxes=np.zeros((0, 4)), ranges_m=np.zeros(0))  # fmt: skip
        if pred.kind != "2d":
            raise MetricsError(f"metric {self.name}: {self.pred_key} must be image boxes")
        sensor = self.sensor_frame or (_frame_id(p) if p is not None else "") or _frame_id(t2)
        frame_3d = _frame_id(t3)
        if result.tf is None:
            raise MetricsError(f"metric {self.name}: the runner has no TF (set [tf] topics)")
        try:
            origin = result.tf.lookup_pose(frame_3d, sensor, stamp).translation_m
            to_sensor = result.tf.lookup(sensor, frame_3d, stamp).matrix
        except TransformError as err:
            raise MetricsError(f"metric {self.name}: no transform from {sensor!r} to "
                               f"{frame_3d!r} at {stamp} ns ({err})") from err
        where = {ident: k for k, ident in enumerate(gt3.ids)}
        keep = np.asarray([i in where and (not self.classes or c in self.classes)
                           for i, c in zip(gt.ids, gt.classes, strict=True)], dtype=bool)
        if self.difficulty is not None:
            keep &= ~frame_ignores(self.difficulty, result, self.objects_key, gt, pred)[0]
        pairs = match_to_truth(pred.boxes, gt.boxes, min_iou=self.min_iou)
        kept = np.flatnonzero(keep)
        new_index = np.full(len(gt.ids), -1)
        new_index[kept] = np.arange(kept.size)
        pairs = pairs[keep[pairs[:, 1]]] if pairs.size else pairs
        pairs = np.stack([pairs[:, 0], new_index[pairs[:, 1]]], axis=1) if pairs.size else pairs
        rows3 = [where[gt.ids[k]] for k in kept]
        b3 = gt3.boxes[rows3] if rows3 else np.zeros((0, 7))
        near, centre = truth_distances(b3[:, :3], b3[:, 3:6], b3[:, 6], origin)
        labels = tuple(gt.classes[k] for k in kept)
        sums = frame_distance_sums(estimated_m=pred.ranges_m, truth_nearest_m=near,
                                   truth_centre_m=centre, pairs=pairs, bands_m=self.bands,
                                   estimated_labels=pred.classes, truth_labels=labels)
        self._sums.append(sums)
        self.rows.extend((idx, stamp, k, v) for k, v in sums.items())
        for cls in sorted(set(labels)):
            sel = np.asarray([c == cls for c in labels], dtype=bool)
            sub = np.full(sel.size, -1)
            sub[sel] = np.arange(int(sel.sum()))
            cp = pairs[sel[pairs[:, 1]]] if pairs.size else pairs
            cp = np.stack([cp[:, 0], sub[cp[:, 1]]], axis=1) if cp.size else cp
            self._class_sums.setdefault(cls, []).append(frame_distance_sums(
                estimated_m=pred.ranges_m, truth_nearest_m=near[sel], truth_centre_m=centre[sel],
                pairs=cp, bands_m=self.bands, estimated_labels=pred.classes,
                truth_labels=tuple(c for c in labels if c == cls)))
        rows = distance_samples(estimated_m=pred.ranges_m, truth_nearest_m=near,
                                truth_centre_m=centre, pairs=pairs)
        self._samples.extend((idx, int(k), float(est), float(tn))
                             for k, tn, _, est in rows.tolist())  # fmt: skip
        positions = _positions(p, len(pred.ids))
        centres_s = b3[:, :3] @ to_sensor[:3, :3].T + to_sensor[:3, 3]
        by_truth = {int(j): int(i) for i, j in pairs.tolist()}
        for k, g in enumerate(kept.tolist()):
            i = by_truth.get(k, -1)
            est = positions[i] if i >= 0 else np.full(3, np.nan)
            rng = float(pred.ranges_m[i]) if i >= 0 and i < pred.ranges_m.size else math.nan
            self._objects.append(",".join([
                str(idx), str(stamp), gt.ids[g], labels[k], pred.classes[i] if i >= 0 else "",
                *(f"{v:.4f}" for v in (*est, rng, *centres_s[k], near[k], centre[k]))]))

    def summary(self) -> dict[str, float]:
        for cls, frames in sorted(self._class_sums.items()):
            self._by_class[cls] = _renamed(distance_stats(pool_sums(frames), self.bands))
            self._by_class[cls]["n"] = pool_sums(frames).get("n_truth", 0.0)
        if not self._sums:
            return {stat: math.nan for stat, *_ in self.stats}
        total = pool_sums(self._sums)
        out = _renamed(distance_stats(total, self.bands))
        out["n"] = total.get("n_truth", 0.0)
        out["n_covered"] = total.get("n_covered", 0.0)
        return out

    def by_class(self) -> Mapping[str, Mapping[str, float]]:
        return self._by_class

    def samples(self) -> list[tuple[int, int, float, float]]:
        return self._samples

    def spec_extras(self, spec: dict[str, Any], params: Mapping[str, Any]) -> None:
        spec.setdefault("distance_classes", {})[self.name] = sorted(self._by_class)

    def files(self) -> dict[str, bytes]:
        return {f"objects-{self.name}.csv": ("\n".join(self._objects) + "\n").encode()}


class DistanceKind(MetricKind):
    name = "distance"
    keys = ("kind", "pred", "truth", "truth_3d", "min_iou", "bands_m", "classes", "sensor_frame",
            "difficulty", "objects", "label")  # fmt: skip
    stats = (
        ("mae_m", "MAE", "m", "lower"),
        ("rmse_m", "RMSE", "m", "lower"),
        ("centre_mae_m", "MAE (centre)", "m", "lower"),
        ("coverage", "Coverage", "fraction", "higher"),
        ("class_accuracy", "Class acc.", "fraction", "higher"),
        ("n", "Objects", "count", "higher"),
    )

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        key = f"metrics.{metric}"
        for name in ("truth", "truth_3d"):
            if table.get(name) not in ctx.streams:
                raise ctx.error(f"{key}.{name}",
                                f"{table.get(name)!r} is not a stream or ground_truth name")
        thr = table.setdefault("min_iou", 0.5)
        if isinstance(thr, bool) or not isinstance(thr, int | float) or not 0 < thr <= 1:
            raise ctx.error(f"{key}.min_iou", f"must be in (0, 1], not {thr!r}")
        bands = table.setdefault("bands_m", [b for b in DEFAULT_BANDS_M if math.isfinite(b)])
        if (not isinstance(bands, list) or len(bands) < 1
                or not all(isinstance(b, int | float) and not isinstance(b, bool)
                           and math.isfinite(b) for b in bands)
                or any(b >= c for b, c in itertools.pairwise(bands))):
            raise ctx.error(f"{key}.bands_m", "must be increasing finite edges in metres, the "
                            f"last band open (e.g. [0, 10, 20, 30, 40]), not {bands!r}")
        classes = table.setdefault("classes", [])
        if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
            raise ctx.error(f"{key}.classes", "must be an array of class names")
        if not isinstance(table.get("sensor_frame", ""), str):
            raise ctx.error(f"{key}.sensor_frame", "must be a frame name")
        check_difficulty(ctx, key, table)

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return DistanceScorer(spec, self.stats)


KIND = DistanceKind()
