"""Ground truth and predictions stored as topics of a recording, so a replayed run can be scored
without exporting files.

Accepted per message: ``vision_msgs`` ``Detection2DArray`` / ``Detection3DArray`` (4.x field
names: ``detections[i].bbox.center.position.x``, ``.size_x``, ``.id`` the track id,
``.results[j].hypothesis.class_id`` / ``.score``; the ROS1 0.0.x names ``bbox.center.x`` and
``results[j].id`` also work), or the project's own products :class:`replay.products.Boxes2D` /
:class:`replay.products.Boxes3D`. Frames of ground truth and predictions are paired by stamp.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from metrics.detection import DetectionFrame
from metrics.errors import MetricsError
from metrics.similarity import center_similarity, iou_2d, iou_3d, iou_bev
from metrics.tracking import SequenceData, TrackingResult, evaluate_sequence, sequence_from_frames
from replay import open_recording
from replay.products import Boxes2D, Boxes3D, Tracks

__all__ = [
    "ObjectFrame",
    "detection_frames",
    "evaluate_recording",
    "frame_from_detection_array",
    "frame_from_message",
    "frame_from_product",
    "frames_from_messages",
    "read_recording_frames",
    "recording_sequences",
    "sequence_from_object_frames",
]

F64 = npt.NDArray[np.float64]
Kind = Literal["2d", "3d"]


@dataclass(frozen=True, slots=True, kw_only=True)
class ObjectFrame:
    """Objects of one stamp: ``boxes`` is ``(N, 4)`` x1, y1, x2, y2 pixels (2D) or ``(N, 7)``
    x, y, z, l, w, h, yaw metres/radians (3D); ``ids`` are track ids as text (``""`` = none)."""

    stamp_ns: int
    kind: Kind
    ids: tuple[str, ...]
    classes: tuple[str, ...]
    scores: F64
    boxes: F64
    ranges_m: F64
    """Distance of each object where known (``nan`` otherwise)."""

    def select(self, mask: npt.NDArray[np.bool_]) -> ObjectFrame:
        idx = np.flatnonzero(mask)
        return ObjectFrame(
            stamp_ns=self.stamp_ns, kind=self.kind, ids=tuple(self.ids[i] for i in idx),
            classes=tuple(self.classes[i] for i in idx), scores=self.scores[idx],
            boxes=self.boxes[idx], ranges_m=self.ranges_m[idx],
        )  # fmt: skip


def _stamp_ns(header: Any) -> int:
    stamp = header.stamp
    nsec: Any = getattr(stamp, "nanosec", None)
    if nsec is None:
        nsec = getattr(stamp, "nsec", 0)
    return int(stamp.sec) * 1_000_000_000 + int(nsec)


def _yaw_from_quaternion(q: Any) -> float:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _best_hypothesis(det: Any) -> tuple[str, float, Any]:
    best: tuple[str, float, Any] = ("", float("nan"), None)
    best_score = -np.inf
    for res in getattr(det, "results", ()) or ():
        hyp = getattr(res, "hypothesis", res)
        cls = getattr(hyp, "class_id", None)
        if cls is None:
            cls = getattr(hyp, "id", "")
        score = float(getattr(hyp, "score", np.nan))
        if best[2] is None or score > best_score:
            best = (str(cls), score, getattr(res, "pose", None))
            best_score = score
    return best


def _position_norm(pose: Any) -> float:
    if pose is None:
        return float("nan")
    p = getattr(getattr(pose, "pose", pose), "position", None)
    if p is None:
        return float("nan")
    v = np.array([float(p.x), float(p.y), float(p.z)])
    return float(np.linalg.norm(v)) if np.any(v != 0) else float("nan")


def frame_from_detection_array(msg: Any, *, kind: Kind, stamp_ns: int | None = None) -> ObjectFrame:
    """An :class:`ObjectFrame` from a decoded ``Detection2DArray`` or ``Detection3DArray``."""
    stamp = _stamp_ns(msg.header) if stamp_ns is None else stamp_ns
    ids, classes, scores, boxes, ranges = [], [], [], [], []
    for det in msg.detections:
        cls, score, pose = _best_hypothesis(det)
        bbox = det.bbox
        if kind == "2d":
            c = bbox.center
            pos = getattr(c, "position", c)
            cx, cy = float(pos.x), float(pos.y)
            w, h = float(bbox.size_x), float(bbox.size_y)
            boxes.append([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
            ranges.append(_position_norm(pose))
        else:
            p = bbox.center.position
            s = bbox.size
            centre = [float(p.x), float(p.y), float(p.z)]
            yaw = _yaw_from_quaternion(bbox.center.orientation)
            boxes.append([*centre, float(s.x), float(s.y), float(s.z), yaw])
            ranges.append(float(np.linalg.norm(centre)))
        ids.append(str(getattr(det, "id", getattr(det, "tracking_id", "")) or ""))
        classes.append(cls)
        scores.append(score)
    width = 4 if kind == "2d" else 7
    return ObjectFrame(
        stamp_ns=stamp, kind=kind, ids=tuple(ids), classes=tuple(classes),
        scores=np.asarray(scores, dtype=np.float64), ranges_m=np.asarray(ranges, dtype=np.float64),
        boxes=np.asarray(boxes, dtype=np.float64).reshape(len(boxes), width),
    )  # fmt: skip


def frame_from_product(product: Any) -> ObjectFrame:
    """An :class:`ObjectFrame` from :class:`replay.products.Boxes2D`, ``Boxes3D`` or
    ``Tracks`` (its boxes)."""
    if isinstance(product, Tracks):
        product = product.boxes
    if isinstance(product, Boxes2D):
        n = product.xyxy.shape[0]
        kind: Kind = "2d"
        boxes = product.xyxy.astype(np.float64).reshape(n, 4)
        ranges = product.ranges_m if product.ranges_m.size == n else np.full(n, np.nan)
    elif isinstance(product, Boxes3D):
        n = product.centers_m.shape[0]
        kind = "3d"
        boxes = np.concatenate(
            [
                product.centers_m.reshape(n, 3),
                product.sizes_m.reshape(n, 3),
                product.yaw_rad.reshape(n, 1),
            ],
            axis=1,
        ).astype(np.float64)
        ranges = np.linalg.norm(product.centers_m.reshape(n, 3), axis=1)
    else:
        raise MetricsError(f"not a box product: {type(product).__name__}")
    ids = tuple(str(int(i)) for i in product.ids) if product.ids.size == n else ("",) * n
    if len(product.labels) == n:
        classes = tuple(product.labels)
    elif product.class_ids.size == n:
        classes = tuple(str(int(c)) for c in product.class_ids)
    else:
        classes = ("",) * n
    scores = product.scores.astype(np.float64) if product.scores.size == n else np.full(n, np.nan)
    return ObjectFrame(
        stamp_ns=product.stamp_ns, kind=kind, ids=ids, classes=classes, scores=scores,
        boxes=boxes, ranges_m=np.asarray(ranges, dtype=np.float64),
    )  # fmt: skip


_KINDS: dict[str, Kind] = {
    "vision_msgs/msg/Detection2DArray": "2d",
    "vision_msgs/Detection2DArray": "2d",
    "vision_msgs/msg/Detection3DArray": "3d",
    "vision_msgs/Detection3DArray": "3d",
}


def frame_from_message(message: Any) -> ObjectFrame:
    """From a recording message (``.msgtype``, ``.data``, ``.stamp_ns``) or a box product."""
    msgtype = getattr(message, "msgtype", None)
    if msgtype is None:
        return frame_from_product(message)
    kind = _KINDS.get(str(msgtype))
    if kind is None:
        raise MetricsError(
            f"topic {getattr(message, 'topic', '?')}: cannot score {msgtype}; "
            f"expected one of {sorted(_KINDS)}"
        )
    return frame_from_detection_array(message.data, kind=kind)


def frames_from_messages(messages: Iterable[Any]) -> list[ObjectFrame]:
    return [frame_from_message(m) for m in messages]


def _similarity(gt: ObjectFrame, pred: ObjectFrame, similarity: str, threshold_m: float) -> F64:
    if similarity == "iou2d":
        if gt.kind != "2d" or pred.kind != "2d":
            raise MetricsError("similarity iou2d needs 2D boxes on both topics")
        return iou_2d(gt.boxes, pred.boxes, box_format="xyxy")
    if gt.kind != "3d" or pred.kind != "3d":
        raise MetricsError(f"similarity {similarity} needs 3D boxes on both topics")
    if similarity == "iou3d":
        return iou_3d(gt.boxes, pred.boxes)
    if similarity == "bev":
        return iou_bev(gt.boxes, pred.boxes)
    if similarity == "center":
        return center_similarity(gt.boxes[:, :3], pred.boxes[:, :3], match_distance_m=threshold_m)
    raise MetricsError(f"unknown similarity {similarity!r}")


def _align(
    gt: Sequence[ObjectFrame], pred: Sequence[ObjectFrame], tolerance_ns: int
) -> list[tuple[ObjectFrame | None, ObjectFrame | None]]:
    """Pairs by stamp: each prediction goes to the nearest gt stamp within the tolerance;
    predictions without one form frames of their own (all false positives)."""
    gt_sorted = sorted(gt, key=lambda f: f.stamp_ns)
    stamps = np.asarray([f.stamp_ns for f in gt_sorted], dtype=np.int64)
    pairs: dict[int, list[ObjectFrame | None]] = {
        int(s): [f, None] for s, f in zip(stamps, gt_sorted, strict=True)
    }
    if len(pairs) != len(gt_sorted):
        raise MetricsError("two ground-truth frames share a stamp")
    extra: list[tuple[ObjectFrame | None, ObjectFrame | None]] = []
    for p in pred:
        k = int(np.searchsorted(stamps, p.stamp_ns))
        best = None
        for j in (k - 1, k):
            if (
                0 <= j < stamps.size
                and abs(int(stamps[j]) - p.stamp_ns) <= tolerance_ns
                and (
                    best is None
                    or abs(int(stamps[j]) - p.stamp_ns) < abs(int(stamps[best]) - p.stamp_ns)
                )
            ):
                best = j
        if best is None:
            extra.append((None, p))
            continue
        slot = pairs[int(stamps[best])]
        if slot[1] is not None:
            raise MetricsError(
                f"two prediction frames match the ground-truth stamp {int(stamps[best])} ns"
            )
        slot[1] = p
    out = [(g, p) for g, p in pairs.values()] + extra
    return sorted(out, key=lambda gp: (gp[0] or gp[1]).stamp_ns)  # type: ignore[union-attr]


def _empty_like(kind: Kind, stamp_ns: int) -> ObjectFrame:
    width = 4 if kind == "2d" else 7
    return ObjectFrame(
        stamp_ns=stamp_ns, kind=kind, ids=(), classes=(), scores=np.zeros(0),
        boxes=np.zeros((0, width)), ranges_m=np.zeros(0),
    )  # fmt: skip


def _paired(
    gt: Sequence[ObjectFrame], pred: Sequence[ObjectFrame], tolerance_ns: int, cls: str | None
) -> list[tuple[ObjectFrame, ObjectFrame]]:
    kind: Kind = (gt[0].kind if gt else pred[0].kind) if (gt or pred) else "2d"
    out = []
    for g, p in _align(gt, pred, tolerance_ns):
        stamp = (g or p).stamp_ns  # type: ignore[union-attr]
        gg = g if g is not None else _empty_like(kind, stamp)
        pp = p if p is not None else _empty_like(kind, stamp)
        if cls is not None:
            gg = gg.select(np.asarray([c == cls for c in gg.classes], dtype=bool))
            pp = pp.select(np.asarray([c == cls for c in pp.classes], dtype=bool))
        out.append((gg, pp))
    return out


def sequence_from_object_frames(
    gt: Sequence[ObjectFrame],
    pred: Sequence[ObjectFrame],
    *,
    similarity: str = "iou2d",
    match_distance_m: float = 2.0,
    tolerance_ns: int = 0,
    cls: str | None = None,
) -> SequenceData:
    """The metric core's input; ``cls`` keeps only objects of that class (class-aware).

    Ground truth needs track ids; predictions without an id count as one-frame tracks.
    """
    gt_map: dict[str, int] = {}
    pred_map: dict[str, int] = {}
    g_ids, p_ids, sims = [], [], []
    anon = 0
    for t, (g, p) in enumerate(_paired(gt, pred, tolerance_ns, cls)):
        for i in g.ids:
            if not i:
                raise MetricsError(
                    f"ground-truth frame at {g.stamp_ns} ns has an object without a track id"
                )
        if len(set(g.ids)) != len(g.ids):
            raise MetricsError(f"ground-truth frame {t} ({g.stamp_ns} ns) repeats a track id")
        if len({i for i in p.ids if i}) != len([i for i in p.ids if i]):
            raise MetricsError(f"prediction frame {t} ({p.stamp_ns} ns) repeats a track id")
        g_ids.append([gt_map.setdefault(i, len(gt_map)) for i in g.ids])
        row = []
        for ident in p.ids:
            key = ident
            if not key:
                anon += 1
                key = f"\x00anon{anon}"
            row.append(pred_map.setdefault(key, len(pred_map)))
        p_ids.append(row)
        sims.append(_similarity(g, p, similarity, match_distance_m))
    return sequence_from_frames(gt_ids=g_ids, pred_ids=p_ids, similarity=sims)


def detection_frames(
    gt: Sequence[ObjectFrame],
    pred: Sequence[ObjectFrame],
    *,
    similarity: str = "iou2d",
    match_distance_m: float = 2.0,
    tolerance_ns: int = 0,
) -> list[DetectionFrame]:
    """Frames for :func:`metrics.detection.evaluate_detections`, with the objects' ranges."""
    return [
        DetectionFrame(
            gt_classes=g.classes,
            pred_classes=p.classes,
            similarity=_similarity(g, p, similarity, match_distance_m),
            gt_range_m=g.ranges_m,
            pred_range_m=p.ranges_m,
        )
        for g, p in _paired(gt, pred, tolerance_ns, None)
    ]


def read_recording_frames(
    path: str | Path | Sequence[str | Path], *, gt_topic: str, pred_topic: str
) -> tuple[list[ObjectFrame], list[ObjectFrame]]:
    """The ground-truth and prediction frames of two topics of a recording."""
    gt_frames: list[ObjectFrame] = []
    pred_frames: list[ObjectFrame] = []
    with open_recording(path) as rec:
        for msg in rec.messages([gt_topic, pred_topic]):
            (gt_frames if msg.topic == gt_topic else pred_frames).append(frame_from_message(msg))
    if not gt_frames:
        raise MetricsError(f"{path}: no messages on the ground-truth topic {gt_topic}")
    return gt_frames, pred_frames


def recording_sequences(
    path: str | Path | Sequence[str | Path],
    *,
    gt_topic: str,
    pred_topic: str,
    similarity: str = "iou2d",
    match_distance_m: float = 2.0,
    tolerance_ns: int = 0,
    per_class: bool = False,
) -> dict[str, SequenceData]:
    """The metric core's input of a recording: key ``"all"``, or one per class."""
    gt_frames, pred_frames = read_recording_frames(path, gt_topic=gt_topic, pred_topic=pred_topic)
    classes: list[str | None] = [None]
    if per_class:
        classes = [*sorted({c for f in gt_frames + pred_frames for c in f.classes})]
    return {
        "all" if cls is None else cls: sequence_from_object_frames(
            gt_frames, pred_frames, similarity=similarity, match_distance_m=match_distance_m,
            tolerance_ns=tolerance_ns, cls=cls,
        )
        for cls in classes
    }  # fmt: skip


def evaluate_recording(
    path: str | Path | Sequence[str | Path],
    *,
    gt_topic: str,
    pred_topic: str,
    similarity: str = "iou2d",
    threshold: float | None = None,
    tolerance_ns: int = 0,
    per_class: bool = False,
) -> dict[str, TrackingResult]:
    """Score ``pred_topic`` against ``gt_topic`` of a recording; key ``"all"`` or per class.

    ``threshold`` is the similarity threshold (default 0.5), or for ``center`` the match
    distance in metres (default 2).
    """
    core_thr = 0.5 if similarity == "center" or threshold is None else threshold
    match_m = threshold if (similarity == "center" and threshold is not None) else 2.0
    seqs = recording_sequences(
        path, gt_topic=gt_topic, pred_topic=pred_topic, similarity=similarity,
        match_distance_m=match_m, tolerance_ns=tolerance_ns, per_class=per_class,
    )  # fmt: skip
    return {k: evaluate_sequence(s, threshold=core_thr) for k, s in seqs.items()}
