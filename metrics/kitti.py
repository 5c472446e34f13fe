"""KITTI tracking ``label_02`` and object ``label_2`` files, calibration, and TrackEval's KITTI
preprocessing (``Kitti2DBox.get_preprocessed_seq_data``). The files are read by the one KITTI
reader, :mod:`replay.convert.kitti_files`; its errors become :class:`FormatError` here.

Tracking rows: ``frame id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rot_y [score]``;
object rows are the same without ``frame id``. Boxes are in the rectified camera frame
(x right, y down, z forward; ``x, y, z`` the bottom centre). For 3D similarities they are turned
into z-up boxes ``x, y, z, l, w, h, yaw`` (x forward, y left) by :func:`boxes_z_up`.

Preprocessing, per evaluated class (car or pedestrian): gt of the class and its distractor
(van for car, person-sitting for pedestrian) are matched to predictions of the class; predictions
matched to a distractor, truncated (> 0) or occluded (> 2) gt are removed; unmatched predictions
lower than 25 px or more than half inside a DontCare region are removed; then only the class's
unoccluded, untruncated gt is kept. As in TrackEval, rows with a negative track id (other than
DontCare regions) take no part in tracking evaluation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from metrics.errors import FormatError, MetricsError
from metrics.similarity import center_similarity, iou_2d, iou_3d, iou_bev
from metrics.track_files import MAX_FRAMES, check_frames, check_nonempty, check_overlap, check_sizes
from metrics.tracking import SequenceData, sequence_from_frames
from replay.convert.kitti_files import CLASS_IDS, KittiFormatError, KittiLabels
from replay.convert.kitti_files import read_kitti_calib as _read_calib
from replay.convert.kitti_files import read_kitti_labels as _read_labels
from replay.lsap import linear_sum_assignment

__all__ = [
    "CLASS_IDS",
    "KittiLabels",
    "boxes_z_up",
    "check_kitti_labels",
    "kitti_similarity",
    "load_kitti_sequence",
    "preprocess_kitti",
    "read_kitti_calib",
    "read_kitti_labels",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
EPS = float(np.finfo("float").eps)

DISTRACTORS = {"car": (2,), "pedestrian": (5,)}
MAX_OCCLUSION = 2
MAX_TRUNCATION = 0
MIN_HEIGHT_PX = 25.0


def read_kitti_labels(path: str | Path, *, tracking: bool = True) -> KittiLabels:
    """Parse a tracking (``label_02``) or, with ``tracking=False``, an object (``label_2``) file
    (:func:`replay.convert.kitti_files.read_kitti_labels`; errors as :class:`FormatError`)."""
    try:
        return _read_labels(path, tracking=tracking)
    except KittiFormatError as err:
        raise FormatError(err.path, err.line, err.reason) from err


def read_kitti_calib(path: str | Path) -> dict[str, F64]:
    """Calibration with either key style, under the object-format names
    (:func:`replay.convert.kitti_files.read_kitti_calib`; errors as :class:`FormatError`)."""
    try:
        return _read_calib(path)
    except KittiFormatError as err:
        raise FormatError(err.path, err.line, err.reason) from err


def boxes_z_up(labels: KittiLabels) -> F64:
    """``(N, 7)`` boxes ``x, y, z, l, w, h, yaw`` with z up, x forward, y left, centre.

    KITTI's ``rot_y = 0`` points the length along the camera's x (right), i.e. the z-up
    frame's −y: ``yaw = −rot_y − π/2``.
    """
    loc = labels.location_in_camera_m
    h, w, length = labels.dims_hwl_m[:, 0], labels.dims_hwl_m[:, 1], labels.dims_hwl_m[:, 2]
    return np.stack(
        [loc[:, 2], -loc[:, 0], -loc[:, 1] + h / 2, length, w, h,
         -labels.rot_y_rad - np.pi / 2], axis=1,
    )


def kitti_similarity(
    gt: KittiLabels, pred: KittiLabels, *, similarity: str, threshold: float
) -> F64:
    """``(G, P)`` similarity: ``iou2d`` (image boxes), ``iou3d``, ``bev``, or ``center``
    (``threshold`` is then the match distance in metres)."""
    if similarity == "iou2d":
        return iou_2d(gt.bbox_xyxy, pred.bbox_xyxy, box_format="xyxy")
    if similarity == "iou3d":
        return iou_3d(boxes_z_up(gt), boxes_z_up(pred))
    if similarity == "bev":
        return iou_bev(boxes_z_up(gt), boxes_z_up(pred))
    if similarity == "center":
        return center_similarity(
            boxes_z_up(gt)[:, :3], boxes_z_up(pred)[:, :3], match_distance_m=threshold
        )
    raise MetricsError(f"unknown similarity {similarity!r}")


def _ioa(boxes: F64, regions: F64) -> F64:
    """Intersection over the area of ``boxes`` (TrackEval ``do_ioa``)."""
    mn = np.minimum(boxes[:, np.newaxis, :], regions[np.newaxis, :, :])
    mx = np.maximum(boxes[:, np.newaxis, :], regions[np.newaxis, :, :])
    inter = np.maximum(mn[..., 2] - mx[..., 0], 0) * np.maximum(mn[..., 3] - mx[..., 1], 0)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    out = np.zeros_like(inter)
    ok = area > 0 + EPS
    out[ok, :] = inter[ok, :] / area[ok][:, np.newaxis]
    return np.asarray(out, dtype=np.float64)


def _by_frame(labels: KittiLabels, num_frames: int) -> list[I64]:
    order = np.argsort(labels.frame, kind="stable")
    bounds = np.searchsorted(labels.frame[order], np.arange(num_frames + 1))
    return [order[bounds[t] : bounds[t + 1]] for t in range(num_frames)]


def preprocess_kitti(
    gt: KittiLabels,
    pred: KittiLabels,
    *,
    cls: str,
    num_frames: int,
    similarity: str = "iou2d",
    threshold: float = 0.5,
) -> SequenceData:
    """TrackEval's KITTI preprocessing for ``cls`` (``car`` or ``pedestrian``)."""
    if cls not in DISTRACTORS:
        raise MetricsError(f"KITTI evaluates 'car' and 'pedestrian', not {cls!r}")
    for table in (gt, pred):
        bad = np.flatnonzero((table.frame < 0) | (table.frame >= num_frames))
        if bad.size:
            i = int(bad[0])
            raise FormatError(
                table.path,
                int(table.line[i]),
                f"frame {int(table.frame[i])} outside 0..{num_frames - 1}",
            )
    cls_id = CLASS_IDS[cls]
    distractors = DISTRACTORS[cls]
    dontcare = gt.rows(gt.classes == CLASS_IDS["dontcare"])
    gt = gt.rows((gt.classes != CLASS_IDS["dontcare"]) & (gt.ids >= 0))
    pred = pred.rows(pred.ids >= 0)
    _check_unique(gt)
    _check_unique(pred)
    g_frames = _by_frame(gt.rows(np.isin(gt.classes, (cls_id, *distractors))), num_frames)
    gt_c = gt.rows(np.isin(gt.classes, (cls_id, *distractors)))
    pred_c = pred.rows(pred.classes == cls_id)
    p_frames = _by_frame(pred_c, num_frames)
    dc_frames = _by_frame(dontcare, num_frames)
    gt_ids: list[I64] = []
    pred_ids: list[I64] = []
    sims: list[F64] = []
    for t in range(num_frames):
        g = g_frames[t]
        p = p_frames[t]
        gt_t = gt_c.rows(g)
        pr_t = pred_c.rows(p)
        sim = kitti_similarity(gt_t, pr_t, similarity=similarity, threshold=threshold)
        match_thr = 0.5  # TrackEval's preprocessing match threshold, for every similarity
        to_remove = np.zeros(p.size, dtype=bool)
        unmatched = np.ones(p.size, dtype=bool)
        if g.size and p.size:
            score = sim.copy()
            score[score < match_thr - EPS] = 0
            rows, cols = linear_sum_assignment(-score)
            ok = score[rows, cols] > 0 + EPS
            rows, cols = rows[ok], cols[ok]
            bad = (
                np.isin(gt_t.classes[rows], distractors)
                | (gt_t.occlusion[rows] > MAX_OCCLUSION + EPS)
                | (gt_t.truncation[rows].astype(np.int64) > MAX_TRUNCATION + EPS)
            )
            to_remove[cols[bad]] = True
            unmatched[cols] = False
        boxes = pr_t.bbox_xyxy
        too_small = (boxes[:, 3] - boxes[:, 1]) <= MIN_HEIGHT_PX + EPS
        regions = dontcare.bbox_xyxy[dc_frames[t]]
        inside = (
            np.any(_ioa(boxes, regions) > 0.5 + EPS, axis=1)
            if regions.size
            else np.zeros(p.size, bool)
        )
        to_remove |= unmatched & (too_small | inside)
        keep_g = (
            (gt_t.occlusion <= MAX_OCCLUSION)
            & (gt_t.truncation.astype(np.int64) <= MAX_TRUNCATION)
            & (gt_t.classes == cls_id)
        )
        gt_ids.append(gt_t.ids[keep_g])
        pred_ids.append(pr_t.ids[~to_remove])
        sims.append(sim[keep_g][:, ~to_remove])
    return sequence_from_frames(gt_ids=gt_ids, pred_ids=pred_ids, similarity=sims)


def check_kitti_labels(labels: KittiLabels, *, truth: bool, max_frames: int = MAX_FRAMES
                       ) -> None:
    """The checks every parsed file passes (:mod:`metrics.track_files`): frames 0 to
    ``max_frames``; no negative 2D box (``truth``; predictions: a warning) or 3D size."""
    check_frames(labels.path, labels.frame, labels.line, first=0, max_frames=max_frames)
    box = labels.bbox_xyxy
    check_sizes(labels.path, box[:, 2] - box[:, 0], box[:, 3] - box[:, 1], labels.line,
                "a 2D box", refuse=truth)
    dims = labels.dims_hwl_m
    for col, name in ((0, "height"), (1, "width"), (2, "length")):
        # -1 and -1000 are KITTI's "not given" (DontCare rows, 2D-only trackers).
        value = dims[:, col]
        bad = ~np.isfinite(value) | ((value < 0) & ~np.isin(value, (-1.0, -1000.0)))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FormatError(labels.path, int(labels.line[i]),
                              f"3D {name} {dims[i, col]:g} m: sizes must be ≥ 0 (or -1, -1000: "
                              "not given)")


def _check_unique(table: KittiLabels) -> None:
    if table.ids.size == 0:
        return
    key = table.frame * (int(table.ids.max()) + 1) + table.ids
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    dup = np.flatnonzero(counts > 1)
    if dup.size:
        rows = np.flatnonzero(key == key[first[dup[0]]])
        i = int(rows[1])
        raise FormatError(
            table.path, int(table.line[i]),
            f"id {int(table.ids[i])} occurs twice in frame {int(table.frame[i])} "
            f"(first at line {int(table.line[rows[0]])})",
        )  # fmt: skip


def load_kitti_sequence(
    gt_path: str | Path,
    pred_path: str | Path,
    *,
    cls: str,
    num_frames: int | None = None,
    similarity: str = "iou2d",
    threshold: float = 0.5,
    max_frames: int = MAX_FRAMES,
) -> SequenceData:
    """Read and preprocess one KITTI tracking sequence for one class.

    ``num_frames`` defaults to the last frame in either file plus one (KITTI counts from 0).
    An empty ground truth, predictions that share no frame with it, a negative box size or
    a frame beyond ``max_frames`` are refused (:mod:`metrics.track_files`).
    """
    gt = read_kitti_labels(gt_path)
    pred = read_kitti_labels(pred_path)
    check_kitti_labels(gt, truth=True, max_frames=max_frames)
    check_kitti_labels(pred, truth=False, max_frames=max_frames)
    check_nonempty(gt.path, gt.frame.size)
    check_overlap(gt.path, gt.frame, pred.path, pred.frame, length_known=num_frames is not None)
    if num_frames is None:
        last = [int(t.frame.max()) for t in (gt, pred) if t.frame.size]
        num_frames = max(last) + 1 if last else 0
    if not 0 <= num_frames <= max_frames:
        raise MetricsError(f"{gt.path}: invalid number of frames {num_frames} (0..{max_frames})")
    return preprocess_kitti(
        gt, pred, cls=cls, num_frames=num_frames, similarity=similarity, threshold=threshold
    )
