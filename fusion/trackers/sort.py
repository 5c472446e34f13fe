"""SORT (Bewley et al. 2016) and OC-SORT (Cao et al. 2023) on the tracker core.

Both follow the authors' code (``abewley/sort`` ``sort.py``, ``noahcao/OC_SORT``
``trackers/ocsort_tracker``): the same filter (:class:`~fusion.trackers.motion.SortBoxModel`),
the same association (IoU, the Hungarian algorithm with its shortcut for unambiguous frames),
the same counters (``hits``, ``hit_streak``, ``time_since_update``) and the same rule for a
reported track: updated in this frame and ``hit_streak >= min_hits``, or the sequence is still in
its first ``min_hits`` frames. A track dies when ``time_since_update > max_age``.

OC-SORT adds, as its code does: observation-centric momentum (the direction from the
observation ``delta_t`` steps back to each detection, weighted ``inertia`` × detection score, in
the first round's cost), the second round of the remaining high-score detections against the
tracks' last observations (OCR), an optional BYTE round (``use_byte``), the re-update of a
re-found track's filter along a virtual constant-velocity path through the gap (ORU), and the
last observation as the reported box.

One deliberate deviation: the original tells "never observed" by ``last_observation.sum() < 0``
(the placeholder is ``[-1] * 5``), which also hits a real box left of or above the image origin;
here, as in boxmot, the placeholder is told by its score (``-1``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fusion.trackers.core import (
    CONFIRMED,
    TENTATIVE,
    Detections,
    Report,
    TrackTable,
    iou_matrix,
    match_hungarian,
)
from fusion.trackers.motion import SortBoxModel

__all__ = ["OcSortParams", "OcSortTracker", "SortParams", "SortTracker"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True, kw_only=True)
class SortParams:
    """SORT's parameters (defaults: ``sort.py``'s ``Sort.__init__`` and its command line).

    ``max_age``: frames a track lives without a matched detection; ``min_hits``: consecutive
    matches before a track is reported; ``iou_threshold``: least IoU of a match.
    """

    max_age: int = 1
    min_hits: int = 3
    iou_threshold: float = 0.3
    trail_length: int = 30
    """Centres kept per track for the viewer's trail."""
    scores: str = "probability"
    """``probability`` (0..1) or ``logit`` (the module maps each score through the logistic
    function first; PointRCNN's KITTI scores are logits)."""


def _centres(xyxy: F64) -> F64:
    return (xyxy[:, :2] + xyxy[:, 2:]) / 2


class _SortFamily:
    """What SORT and OC-SORT share: the table, prediction with the counters, births, the
    report and the deaths."""

    def __init__(self, *, trail_length: int, first_id: int = 1) -> None:
        self.model = SortBoxModel()
        self.table = TrackTable(trail_length=trail_length, trail_dim=2, first_id=first_id)
        self.table.declare(x=np.zeros((0, 7)), P=np.zeros((0, 7, 7)))
        self.frame = 0

    def _predict(self) -> F64:
        t = self.table
        if len(t) == 0:
            return np.zeros((0, 4))
        self.model.predict_in_place(t["x"], t["P"])
        since = t["since_update"]
        t["streak"][since > 0] = 0
        since += 1
        pred = self.model.to_xyxy(t["x"])
        if not np.isfinite(pred).all():  # SORT drops tracks whose predicted box is invalid
            good = np.asarray(np.isfinite(pred).all(axis=1))  # (negative area)
            t.keep(good)
            pred = pred[good]
        return pred

    def _update(self, rows: I64, dets: Detections, cols: I64, z: F64) -> None:
        t = self.table
        if rows.size == 0:
            return
        t["x"][rows], t["P"][rows] = self.model.update(t["x"][rows], t["P"][rows], z)
        t["since_update"][rows] = 0
        t["hits"][rows] += 1
        t["streak"][rows] += 1
        t["scores"][rows] = dets.scores[cols]
        t.set_labels(rows, dets, cols)

    def _birth(self, dets: Detections, extra: dict[str, np.ndarray]) -> I64:
        x, P = self.model.initiate(self.model.to_z(dets.boxes, eps=self._eps))
        return self.table.add(labels=list(dets.labels), scores=dets.scores, frame=self.frame,
                              state=TENTATIVE, hits=0, extra={"x": x, "P": P, **extra})

    _eps = 0.0

    def _finish(self, min_hits: int, max_age: int, boxes: F64) -> Report:
        """Deaths, then the report (a reported track was updated now, so it is alive)."""
        t = self.table
        alive = t["since_update"] <= max_age
        if not alive.all():
            t.keep(alive)
            boxes = boxes[alive]
        t.push_trail(_centres(boxes))
        reported = t["since_update"] < 1
        if self.frame > min_hits:
            reported &= t["streak"] >= min_hits
        state = t["state"]
        state[:] = np.where(t["hits"] >= min_hits, CONFIRMED, TENTATIVE)
        rows = np.nonzero(reported)[0]
        return Report(rows=rows, boxes=boxes[rows], states=state[rows])


class SortTracker(_SortFamily):
    """SORT on image boxes."""

    def __init__(self, params: SortParams | None = None, *, trail_length: int = 30,
                 first_id: int = 1) -> None:
        super().__init__(trail_length=trail_length, first_id=first_id)
        self.params = params or SortParams()

    def step(self, dets: Detections) -> Report:
        p = self.params
        self.frame += 1
        pred = self._predict()
        m = match_hungarian(iou_matrix(dets.boxes, pred), p.iou_threshold)
        d, r = m.pairs[:, 0], m.pairs[:, 1]
        self._update(r, dets, d, self.model.to_z(dets.boxes[d]))
        if m.rows.size:
            self._birth(dets.select(m.rows), {})
        return self._finish(p.min_hits, p.max_age, self.model.to_xyxy(self.table["x"]))


@dataclass(frozen=True, slots=True, kw_only=True)
class OcSortParams:
    """OC-SORT's parameters (defaults: ``OCSort.__init__``; ``det_thresh`` from the authors'
    ``--track_thresh`` default).

    ``det_thresh``: detections scoring above it are associated and may start tracks;
    ``max_age``, ``min_hits``, ``iou_threshold``: as SORT; ``delta_t``: frames back to the
    observation that gives a track's direction; ``inertia``: weight of the direction term;
    ``use_byte``: also match the low-score detections (0.1 < score < det_thresh) to the
    remaining tracks, ByteTrack's second round.
    """

    det_thresh: float = 0.6
    max_age: int = 30
    min_hits: int = 3
    iou_threshold: float = 0.3
    delta_t: int = 3
    inertia: float = 0.2
    use_byte: bool = False
    trail_length: int = 30
    """Centres kept per track for the viewer's trail."""
    scores: str = "probability"
    """``probability`` (0..1) or ``logit`` (the module maps each score through the logistic
    function first; PointRCNN's KITTI scores are logits)."""


def _directions(from_xyxy: F64, to_xyxy: F64) -> tuple[F64, F64]:
    """Unit direction ``(dy, dx)`` from each ``from`` box centre (rows) to each ``to`` centre."""
    c1 = _centres(from_xyxy)[:, np.newaxis, :]
    c2 = _centres(to_xyxy)[np.newaxis, :, :]
    dx = c2[..., 0] - c1[..., 0]
    dy = c2[..., 1] - c1[..., 1]
    norm = np.sqrt(dx**2 + dy**2) + 1e-6
    return dy / norm, dx / norm


class OcSortTracker(_SortFamily):
    """OC-SORT on image boxes."""

    _eps = 1e-6

    def __init__(self, params: OcSortParams | None = None, *, trail_length: int = 30,
                 first_id: int = 1) -> None:
        super().__init__(trail_length=trail_length, first_id=first_id)
        self.params = params or OcSortParams()
        self.table.declare(**self._new_columns(0))

    def _new_columns(self, n: int) -> dict[str, np.ndarray]:
        k = self.params.delta_t
        return {
            "last_obs": np.full((n, 5), -1.0), "obs": np.zeros((n, k, 5)),
            "obs_age": np.full((n, k), -1, np.int64), "vel": np.zeros((n, 2)),
            "observed": np.zeros(n, bool), "frozen": np.zeros(n, bool),
            "frozen_x": np.zeros((n, 7)), "frozen_P": np.zeros((n, 7, 7)),
        }

    def _previous_obs(self, age: I64) -> F64:
        """``k_previous_obs``: the observation ``delta_t`` frames back, else the nearest later
        one within ``delta_t``, else the last one; ``-1`` rows for tracks never observed."""
        t = self.table
        out = t["last_obs"].copy()
        found = np.zeros(len(t), bool)
        for dt in range(self.params.delta_t, 0, -1):
            hit = (t["obs_age"] == (age - dt)[:, np.newaxis]) & ~found[:, np.newaxis]
            rows, slots = np.nonzero(hit)
            out[rows] = t["obs"][rows, slots]
            found[rows] = True
        return out

    def _observe(self, rows: I64, dets: Detections, cols: I64) -> None:
        """``KalmanBoxTracker.update`` with a box: direction, observations, the ORU re-update,
        then the filter update."""
        if rows.size == 0:
            return
        t = self.table
        boxes = np.concatenate([dets.boxes[cols], dets.scores[cols, np.newaxis]], axis=1)
        age = self.frame - t["born"][rows]
        has_prev = t["last_obs"][rows, 4] >= 0
        prev = self._previous_obs(self.frame - t["born"])[rows]
        dy, dx = _directions(prev[:, :4], boxes[:, :4])
        idx = np.arange(rows.size)
        new_vel = np.stack([dy[idx, idx], dx[idx, idx]], axis=1)
        t["vel"][rows] = np.where(has_prev[:, np.newaxis], new_vel, t["vel"][rows])
        z = self.model.to_z(boxes[:, :4], eps=self._eps)
        refound = rows[t["frozen"][rows]]
        for r in refound.tolist():
            self._re_update(r, z[rows.tolist().index(r)], self.frame - int(t["born"][r]))
        slot = age % self.params.delta_t
        t["obs"][rows, slot] = boxes
        t["obs_age"][rows, slot] = age
        t["last_obs"][rows] = boxes
        t["observed"][rows] = True
        self._update(rows, dets, cols, z)

    def _re_update(self, r: int, z_new: F64, age_now: int) -> None:
        """OC-SORT's ``unfreeze``: back to the state saved at the first missed frame, then a
        predict/update loop along the straight path from the last observation to the new one."""
        t = self.table
        last = t["last_obs"][r : r + 1, :4]
        z_old = self.model.to_z(last, eps=self._eps)[0]
        last_age = age_now - int(t["since_update"][r])
        gap = age_now - last_age
        x, P = t["frozen_x"][r : r + 1].copy(), t["frozen_P"][r : r + 1].copy()
        w1, h1 = np.sqrt(z_old[2] * z_old[3]), np.sqrt(z_old[2] / z_old[3])
        w2, h2 = np.sqrt(z_new[2] * z_new[3]), np.sqrt(z_new[2] / z_new[3])
        for i in range(gap):
            f = (i + 1) / gap
            w = w1 + f * (w2 - w1)
            h = h1 + f * (h2 - h1)
            zv = np.array([[z_old[0] + f * (z_new[0] - z_old[0]),
                            z_old[1] + f * (z_new[1] - z_old[1]), w * h, w / h]])
            x, P = self.model.update(x, P, zv)
            if i != gap - 1:
                x, P = x @ self.model.F.T, self.model.F @ P @ self.model.F.T + self.model.Q
        t["x"][r], t["P"][r] = x[0], P[0]
        t["frozen"][r] = False

    def _miss(self, rows: I64) -> None:
        """``update(None)``: save the filter at the first missed frame (for the ORU)."""
        t = self.table
        first = rows[t["observed"][rows]]
        t["frozen_x"][first] = t["x"][first]
        t["frozen_P"][first] = t["P"][first]
        t["frozen"][first] = True
        t["observed"][rows] = False

    def step(self, dets: Detections) -> Report:
        p = self.params
        self.frame += 1
        high = dets.select(np.nonzero(dets.scores > p.det_thresh)[0])
        low = dets.select(np.nonzero((dets.scores > 0.1) & (dets.scores < p.det_thresh))[0])
        pred = self._predict()
        t = self.table
        prev = self._previous_obs(self.frame - t["born"])
        # round 1: IoU plus the direction term
        iou = iou_matrix(high.boxes, pred)
        if len(t) and len(high):
            dy, dx = _directions(prev[:, :4], high.boxes)
            cos = np.clip(t["vel"][:, 1:2] * dx + t["vel"][:, 0:1] * dy, -1, 1)
            angle = (np.pi / 2 - np.abs(np.arccos(cos))) / np.pi
            valid = (prev[:, 4] >= 0)[:, np.newaxis]
            cost = (valid * angle * p.inertia).T * high.scores[:, np.newaxis]
            m = match_hungarian(iou, p.iou_threshold, score=iou + cost)
        else:
            m = match_hungarian(iou, p.iou_threshold)
        self._observe(m.pairs[:, 1], high, m.pairs[:, 0])
        left_dets, left_trks = m.rows, m.cols
        if p.use_byte and len(low) and left_trks.size:
            sim = iou_matrix(low.boxes, pred[left_trks])
            if sim.max() > p.iou_threshold:
                mb = match_hungarian(sim, p.iou_threshold, shortcut=False)
                self._observe(left_trks[mb.pairs[:, 1]], low, mb.pairs[:, 0])
                left_trks = left_trks[mb.cols]
        if left_dets.size and left_trks.size:
            # round 2 (OCR): the remaining detections against the last observations
            sim = iou_matrix(high.boxes[left_dets], t["last_obs"][left_trks, :4])
            if sim.max() > p.iou_threshold:
                mr = match_hungarian(sim, p.iou_threshold, shortcut=False)
                self._observe(left_trks[mr.pairs[:, 1]], high, left_dets[mr.pairs[:, 0]])
                left_dets, left_trks = left_dets[mr.rows], left_trks[mr.cols]
        self._miss(left_trks)
        if left_dets.size:
            self._birth(high.select(left_dets), self._new_columns(left_dets.size))
        boxes = self.model.to_xyxy(t["x"])
        has_obs = t["last_obs"][:, 4] >= 0
        boxes = np.where(has_obs[:, np.newaxis], t["last_obs"][:, :4], boxes)
        return self._finish(p.min_hits, p.max_age, boxes)
