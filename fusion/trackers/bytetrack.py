"""ByteTrack (Zhang et al. 2022) on the tracker core, as ``ifzhang/ByteTrack``
``yolox/tracker/byte_tracker.py`` does it.

Detections scoring above ``track_thresh`` are matched first to the tracked and lost tracks
(IoU distance times the detection score, "score fusion", lapjv with ``cost_limit =
match_thresh``); the low-score detections (``0.1 < score < track_thresh``) then go to the
remaining tracked tracks at IoU distance 0.5; tracks still unmatched become lost. Unconfirmed
tracks (born in the previous frame) take the remaining high-score detections at fused distance
0.7 or die. A new track needs a score of at least ``track_thresh + 0.1``; a lost track is
removed after ``int(frame_rate / 30 * track_buffer)`` frames; of two tracked/lost tracks whose
IoU exceeds 0.85 the younger goes. The filter is DeepSORT's (``XyahModel``); lost tracks predict
with a zero height velocity; unconfirmed tracks are not predicted (as in the original). Reported
tracks are the tracked, activated ones, with the filter's box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fusion.trackers.core import (
    CONFIRMED,
    LOST,
    TENTATIVE,
    Detections,
    Report,
    TrackTable,
    iou_matrix,
    match_limit,
    xyxy_to_xyah,
)
from fusion.trackers.motion import XyahModel

__all__ = ["ByteTrackParams", "ByteTracker"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True, kw_only=True)
class ByteTrackParams:
    """ByteTrack's parameters (defaults: the authors' ``demo_track.py`` arguments).

    ``track_thresh``: detections above it take the first round (new tracks need
    ``track_thresh + 0.1``); ``match_thresh``: largest fused IoU distance of a first-round match;
    ``track_buffer``: frames a lost track is kept at 30 frames/s; ``frame_rate``: the
    recording's frame rate (the buffer scales with it); ``low_thresh``: the lowest score of a
    second-round detection (0.1 in the original).
    """

    track_thresh: float = 0.5
    match_thresh: float = 0.8
    track_buffer: int = 30
    frame_rate: float = 30.0
    low_thresh: float = 0.1
    new_track_thresh: float | None = None
    """Least score of a new track; ``None``: ``track_thresh + 0.1`` (the original; boxmot
    uses ``track_thresh``)."""
    trail_length: int = 30
    """Centres kept per track for the viewer's trail."""
    scores: str = "probability"
    """``probability`` (0..1) or ``logit`` (the module maps each score through the logistic
    function first; PointRCNN's KITTI scores are logits)."""


class ByteTracker:
    """ByteTrack on image boxes."""

    def __init__(self, params: ByteTrackParams | None = None, *, trail_length: int = 30,
                 first_id: int = 1) -> None:
        self.params = params or ByteTrackParams()
        self.model = XyahModel()
        self.table = TrackTable(trail_length=trail_length, trail_dim=2, first_id=first_id)
        self.table.declare(x=np.zeros((0, 8)), P=np.zeros((0, 8, 8)), last=np.zeros(0, np.int64),
                           order=np.zeros(0, np.int64))
        self.frame = 0
        self.max_time_lost = int(self.params.frame_rate / 30.0 * self.params.track_buffer)
        self._order = 0

    def _enter(self, rows: I64) -> None:
        """Rows join the end of their list (tracked or lost), as list appends do."""
        n = rows.size
        self.table["order"][rows] = np.arange(self._order, self._order + n)
        self._order += n

    def _sorted(self, mask: npt.NDArray[np.bool_]) -> I64:
        rows = np.nonzero(mask)[0]
        return rows[np.argsort(self.table["order"][rows], kind="stable")].astype(np.int64)

    def _update(self, rows: I64, dets: Detections, cols: I64) -> None:
        t = self.table
        if rows.size == 0:
            return
        x, P = self.model.update(t["x"][rows], t["P"][rows], xyxy_to_xyah(dets.boxes[cols]))
        t["x"][rows], t["P"][rows] = x, P
        t["last"][rows] = self.frame
        t["since_update"][rows] = 0
        t["hits"][rows] += 1
        t["scores"][rows] = dets.scores[cols]
        t.set_labels(rows, dets, cols)

    def step(self, dets: Detections) -> Report:
        """One frame. The rounds match against the boxes predicted at the start of the frame
        and take disjoint tracks and detections, so the matched filters are updated together
        at the end (the same numbers as updating after each round)."""
        p = self.params
        self.frame += 1
        t = self.table
        scores, det_boxes = dets.scores, dets.boxes
        high = np.nonzero(scores > p.track_thresh)[0]
        low = np.nonzero((scores > p.low_thresh) & (scores < p.track_thresh))[0]
        t["since_update"] += 1
        state = t["state"]
        perm = np.argsort(t["order"], kind="stable")  # list order (tracked, then lost)
        in_order = state[perm]
        unconfirmed = perm[in_order == TENTATIVE]
        pool = np.concatenate([perm[in_order == CONFIRMED], perm[in_order == LOST]])
        if pool.size:  # in place, the unconfirmed rows put back (each row is its own filter)
            x, P = t["x"], t["P"]
            x[state == LOST, 7] = 0.0
            if unconfirmed.size:
                x_keep, P_keep = x[unconfirmed], P[unconfirmed]
            self.model.predict_in_place(x, P)
            if unconfirmed.size:
                x[unconfirmed], P[unconfirmed] = x_keep, P_keep
        boxes = self.model.to_xyxy(t["x"])
        iou = iou_matrix(boxes, det_boxes)  # every round's IoU (of the same boxes) from one
        # round 1: high-score detections against tracked and lost tracks, score-fused IoU
        cost = 1.0 - iou[pool[:, np.newaxis], high] * scores[high]
        m1 = match_limit(cost, p.match_thresh)
        rows, cols = [pool[m1.pairs[:, 0]]], [high[m1.pairs[:, 1]]]
        refound = rows[0][state[rows[0]] == LOST]
        # round 2: low-score detections against the remaining tracked tracks
        rest = pool[m1.rows]
        rest = rest[state[rest] == CONFIRMED]
        newly_lost = rest
        if low.size and rest.size:
            m2 = match_limit(1.0 - iou[rest[:, np.newaxis], low], 0.5)
            rows.append(rest[m2.pairs[:, 0]])
            cols.append(low[m2.pairs[:, 1]])
            newly_lost = rest[m2.rows]
        # round 3: unconfirmed tracks against the remaining high-score detections
        born = left = high[m1.cols]
        removed = np.zeros(len(t), bool)
        confirmed_now = unconfirmed[:0]
        if unconfirmed.size:
            cost3 = 1.0 - iou[unconfirmed[:, np.newaxis], left] * scores[left]
            m3 = match_limit(cost3, 0.7)
            confirmed_now = unconfirmed[m3.pairs[:, 0]]
            rows.append(confirmed_now)
            cols.append(left[m3.pairs[:, 1]])
            removed[unconfirmed[m3.rows]] = True
            born = left[m3.cols]
        self._update(np.concatenate(rows), dets, np.concatenate(cols))
        state[confirmed_now] = CONFIRMED
        state[refound] = CONFIRMED
        state[newly_lost] = LOST
        # births
        birth = p.track_thresh + 0.1 if p.new_track_thresh is None else p.new_track_thresh
        born = born[scores[born] >= birth]
        if born.size:
            x0, P0 = self.model.initiate(xyxy_to_xyah(det_boxes[born]))
            new = t.add(labels=[dets.labels[i] for i in born.tolist()], scores=scores[born],
                        frame=self.frame, state=CONFIRMED if self.frame == 1 else TENTATIVE,
                        extra={"x": x0, "P": P0, "last": self.frame, "order": 0})
            removed = np.concatenate([removed, np.zeros(born.size, bool)])
            self._enter(new)
        self._enter(refound)
        self._enter(newly_lost)
        state = t["state"]
        removed |= (state == LOST) & (self.frame - t["last"] > self.max_time_lost)
        boxes = self.model.to_xyxy(t["x"])
        removed |= self._duplicates(~removed, boxes)
        if removed.any():
            t.keep(~removed)
            boxes = boxes[~removed]
            state = t["state"]
        out = self._sorted(state == CONFIRMED)
        t.push_trail(t["x"][:, :2])
        return Report(rows=out, boxes=boxes[out], states=state[out])

    def _duplicates(self, alive: npt.NDArray[np.bool_], boxes: F64) -> npt.NDArray[np.bool_]:
        """``remove_duplicate_stracks``: of a tracked and a lost track with IoU distance
        below 0.15, the one tracked for fewer frames goes (the tracked one on a tie)."""
        t = self.table
        lost = t["state"] == LOST
        out = np.zeros(len(t), bool)
        tracked, lost_rows = np.nonzero(alive & ~lost)[0], np.nonzero(alive & lost)[0]
        if tracked.size == 0 or lost_rows.size == 0:
            return out
        a, b = np.nonzero(1.0 - iou_matrix(boxes[tracked], boxes[lost_rows]) < 0.15)
        if a.size == 0:
            return out
        dur = t["last"] - t["born"]
        for i, j in zip(tracked[a].tolist(), lost_rows[b].tolist(), strict=True):
            out[j if dur[i] > dur[j] else i] = True
        return out
