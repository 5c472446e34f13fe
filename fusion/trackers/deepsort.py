"""DeepSORT (Wojke et al. 2017) and the D–S study's UKF-DeepSORT on the tracker core.

DeepSORT as ``nwojke/deep_sort`` (``tracker.py``, ``linear_assignment.py``): every track is
predicted by the 8-D filter; confirmed tracks are matched by the cascade — for ``age = 1 ..
max_age`` frames since their last update, the cosine distance of each detection's appearance
to the nearest of the track's last ``nn_budget`` appearances, infeasible where the squared
Mahalanobis distance exceeds the chi-square 0.95 quantile (4 degrees of freedom), solved by
``min_cost_matching`` at ``max_cosine_distance``; then the unconfirmed tracks and the confirmed
ones missed for one frame take the remaining detections by IoU distance (``max_iou_distance``).
A track is confirmed after ``n_init`` hits, deleted when missed while tentative or after
``max_age`` frames; reported tracks are the confirmed ones updated at most one frame ago, with
the filter's box.

UKF-DeepSORT ("improved DeepSORT") changes two things, each switchable for an ablation:

* ``ukf = true``: filterpy's ``UnscentedKalmanFilter`` on a constant-turn-rate-and-velocity
  state (:class:`~fusion.trackers.motion.CtrvModel`) replaces the linear filter (gating uses its
  predicted measurement and covariance);
* ``motion_iou = true``: the IoU round uses the predicted motion — the box the filter predicts
  and its direction of motion: a detection in the direction the track moves gets a bonus
  ``motion_weight · (π/2 − |Δ|)/π`` (Δ the angle between the track's direction of motion and the
  direction from its last position to the detection; OC-SORT's momentum term) subtracted from
  its IoU distance, for tracks moving faster than ``min_speed_px`` pixels per frame and
  detections that overlap the predicted box.

Without appearance (``appearance = "none"`` in the module) the cascade uses the gated IoU
distance at ``max_iou_distance`` in place of the cosine distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.trackers.core import (
    CONFIRMED,
    TENTATIVE,
    Detections,
    Report,
    TrackTable,
    iou_matrix,
    match_min_cost,
    xyxy_to_xyah,
)
from fusion.trackers.motion import CHI2INV95, CtrvModel, XyahModel, mahalanobis

__all__ = ["DeepSortParams", "DeepSortTracker"]

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
INFTY_COST = 1e5


@dataclass(frozen=True, slots=True, kw_only=True)
class DeepSortParams:
    """DeepSORT's parameters (defaults: ``Tracker.__init__`` and ``deep_sort_app.py``; the
    gallery budget is the paper's 100 — the app's default, no budget, grows without bound).

    ``max_iou_distance``: largest IoU distance of an IoU-round match; ``max_age``: frames a
    confirmed track survives unmatched (and the cascade depth); ``n_init``: hits to confirm;
    ``max_cosine_distance``: largest appearance distance of a cascade match; ``nn_budget``:
    appearances kept per track; ``use_appearance``: false matches the cascade by gated IoU.
    UKF-DeepSORT: ``ukf``, ``motion_iou``, ``motion_weight``, ``min_speed_px`` (see the module
    text).
    """

    max_iou_distance: float = 0.7
    max_age: int = 30
    n_init: int = 3
    max_cosine_distance: float = 0.2
    nn_budget: int = 100
    use_appearance: bool = True
    ukf: bool = False
    motion_iou: bool = False
    motion_weight: float = 0.2
    min_speed_px: float = 1.0
    trail_length: int = 30
    """Centres kept per track for the viewer's trail."""
    scores: str = "probability"
    """``probability`` (0..1) or ``logit`` (the module maps each score through the logistic
    function first; PointRCNN's KITTI scores are logits)."""


class DeepSortTracker:
    """DeepSORT (``ukf = motion_iou = false``) and UKF-DeepSORT on image boxes."""

    def __init__(self, params: DeepSortParams | None = None, *, trail_length: int = 30,
                 first_id: int = 1) -> None:
        self.params = params or DeepSortParams()
        self.kf = XyahModel()
        self.ctrv = CtrvModel()
        self.table = TrackTable(trail_length=trail_length, trail_dim=2, first_id=first_id)
        self.table.declare(prev_centre=np.zeros((0, 2)), gallery_n=np.zeros(0, np.int64))
        if self.params.ukf:
            self.table.declare(ukf=np.empty(0, dtype=object))
        else:
            self.table.declare(x=np.zeros((0, 8)), P=np.zeros((0, 8, 8)))
        self.frame = 0
        self.dim = 0
        self._last_boxes = np.zeros((0, 4))

    # -- the motion model: linear filter or one UKF per track ---------------------------------

    def _predict(self) -> None:
        t = self.table
        if len(t) == 0:
            return
        b = self._last_boxes if self._last_boxes.shape[0] == len(t) else self._boxes()
        t["prev_centre"] = _centres(b)
        if self.params.ukf:
            self.ctrv.predict(list(t["ukf"]))
        else:
            self.kf.predict_in_place(t["x"], t["P"])

    def _boxes(self) -> F64:
        t = self.table
        if self.params.ukf:
            zp = self.ctrv.projected(list(t["ukf"]))[0] if len(t) else np.zeros((0, 4))
            w = zp[:, 2] * zp[:, 3]
            return np.stack([zp[:, 0] - w / 2, zp[:, 1] - zp[:, 3] / 2, zp[:, 0] + w / 2,
                             zp[:, 1] + zp[:, 3] / 2], axis=1)
        return self.kf.to_xyxy(t["x"])

    def _motion(self, rows: I64) -> tuple[F64, F64]:
        t = self.table
        if self.params.ukf:
            return self.ctrv.motion(list(t["ukf"][rows]))
        v = t["x"][rows, 4:6]
        return np.hypot(v[:, 0], v[:, 1]), np.arctan2(v[:, 1], v[:, 0])

    # -- costs ----------------------------------------------------------------------------------

    def _gated_out(self, rows: I64, z: F64) -> npt.NDArray[np.bool_]:
        """``(rows, detections)``: the squared Mahalanobis distance exceeds the chi-square 0.95
        quantile (4 degrees of freedom)."""
        t = self.table
        if self.params.ukf:
            d2 = mahalanobis(*self.ctrv.projected(list(t["ukf"][rows])), z)
        else:
            d2 = self.kf.gating_distance(t["x"][rows], t["P"][rows], z)
        return np.asarray(d2 > CHI2INV95[4])

    def _appearance(self, rows: I64, emb: F32, pairs: npt.NDArray[np.bool_]) -> F64:
        """Smallest cosine distance of detections to the galleries of tracks ``rows`` (a new
        track's unused slots hold copies of its first appearance, so every slot counts),
        computed for the ``pairs`` only (elsewhere 1).

        Each track's gated detections are stacked as a ``k × D`` probe, one batched product
        with the table's galleries (``N × D × budget``, no copy) gives them all: this reads the
        galleries once and multiplies ``k`` (a few) vectors per track, not every detection."""
        out = np.ones(pairs.shape)
        r, c = np.nonzero(pairs)
        if r.size == 0:
            return out
        slot = np.cumsum(pairs, axis=1)[r, c] - 1  # the k-th gated detection of its track
        gallery = self.table["gallery"]
        probe = np.zeros((gallery.shape[0], int(slot.max()) + 1, gallery.shape[2]), np.float32)
        probe[rows[r], slot] = emb[c]
        best = np.matmul(probe, gallery.transpose(0, 2, 1)).max(axis=2)
        out[r, c] = 1.0 - best[rows[r], slot]
        return out

    def _iou_cost(self, rows: I64, boxes: F64, dets: F64, *, motion: bool) -> F64:
        iou = iou_matrix(boxes[rows], dets)
        cost = 1.0 - iou
        cost[self.table["since_update"][rows] > 1] = INFTY_COST
        if motion and rows.size and dets.shape[0]:
            speed, heading = self._motion(rows)
            start = self.table["prev_centre"][rows]
            d = _centres(dets)[np.newaxis, :, :] - start[:, np.newaxis, :]
            to_det = np.arctan2(d[..., 1], d[..., 0])
            delta = np.abs((to_det - heading[:, np.newaxis] + np.pi) % (2 * np.pi) - np.pi)
            bonus = self.params.motion_weight * (np.pi / 2 - delta) / np.pi
            use = (speed > self.params.min_speed_px)[:, np.newaxis] & (iou > 0)
            cost = np.where(use & (cost < INFTY_COST), cost - bonus, cost)
        return cost

    # -- one frame --------------------------------------------------------------------------------

    def step(self, dets: Detections) -> Report:
        p = self.params
        self.frame += 1
        t = self.table
        self._predict()
        t["since_update"] = t["since_update"] + 1
        boxes = self._boxes()
        z = xyxy_to_xyah(dets.boxes)
        use_emb = p.use_appearance and dets.embeddings is not None
        emb = _unit(dets.embeddings) if use_emb and dets.embeddings is not None else None
        confirmed = np.nonzero(t["state"] == CONFIRMED)[0]
        unmatched = np.arange(len(dets), dtype=np.int64)
        pairs: list[tuple[I64, I64]] = []
        ages = t["since_update"][confirmed]
        if confirmed.size and len(dets):
            # every level's costs are rows and columns of one matrix: compute it once, the
            # appearance distance only where the gate lets a pair through
            gated_out = self._gated_out(confirmed, z)
            if emb is not None:
                full = self._appearance(confirmed, emb, ~gated_out)
                limit = p.max_cosine_distance
            else:
                full = 1.0 - iou_matrix(boxes[confirmed], dets.boxes)
                limit = p.max_iou_distance
            full[gated_out] = INFTY_COST
            # a level whose tracks have no detection within the limit matches nothing
            ages = np.where((full <= limit).any(axis=1), ages, p.max_age + 1)
        for age in np.unique(ages[ages <= p.max_age]).tolist():
            if unmatched.size == 0:
                break
            sel = np.nonzero(ages == age)[0]
            rows = confirmed[sel]
            m = match_min_cost(full[sel[:, np.newaxis], unmatched], limit)
            pairs.append((rows[m.pairs[:, 0]], unmatched[m.pairs[:, 1]]))
            unmatched = unmatched[m.cols]
        matched = np.zeros(len(t), bool)
        for r, _ in pairs:
            matched[r] = True
        rest_a = confirmed[~matched[confirmed]]
        candidates = np.concatenate([np.nonzero(t["state"] == TENTATIVE)[0],
                                     rest_a[t["since_update"][rest_a] == 1]]).astype(np.int64)
        cost = self._iou_cost(candidates, boxes, dets.boxes[unmatched], motion=p.motion_iou)
        m = match_min_cost(cost, p.max_iou_distance)
        pairs.append((candidates[m.pairs[:, 0]], unmatched[m.pairs[:, 1]]))
        unmatched = unmatched[m.cols]
        rows = np.concatenate([r for r, _ in pairs]).astype(np.int64)
        cols = np.concatenate([c for _, c in pairs]).astype(np.int64)
        self._update(rows, dets, cols, z, emb)
        missed = np.ones(len(t), bool)
        missed[rows] = False
        dead = missed & ((t["state"] == TENTATIVE) | (t["since_update"] > p.max_age))
        self._birth(dets.select(unmatched), z[unmatched],
                    None if emb is None else emb[unmatched])
        dead = np.concatenate([dead, np.zeros(len(t) - dead.size, bool)])
        t.keep(~dead)
        boxes = self._boxes()
        self._last_boxes = boxes
        t.push_trail(_centres(boxes))
        out = np.nonzero((t["state"] == CONFIRMED) & (t["since_update"] <= 1))[0]
        return Report(rows=out.astype(np.int64), boxes=boxes[out], states=t["state"][out].copy())

    def _update(self, rows: I64, dets: Detections, cols: I64, z: F64, emb: F32 | None) -> None:
        t = self.table
        if rows.size == 0:
            return
        if self.params.ukf:
            for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                self.ctrv.update(t["ukf"][r], z[c])
        else:
            t["x"][rows], t["P"][rows] = self.kf.update(t["x"][rows], t["P"][rows], z[cols])
        t["since_update"][rows] = 0
        t["hits"][rows] += 1
        t["scores"][rows] = dets.scores[cols]
        t.set_labels(rows, dets, cols)
        t["state"][rows[(t["state"][rows] == TENTATIVE) & (t["hits"][rows] >= self.params.n_init)]
                   ] = CONFIRMED
        if emb is not None:
            slot = t["gallery_n"][rows] % self.params.nn_budget
            t["gallery"][rows, slot] = emb[cols]
            t["gallery_n"][rows] += 1

    def _birth(self, dets: Detections, z: F64, emb: F32 | None) -> None:
        n = len(dets)
        t = self.table
        if n == 0:
            return
        dim = emb.shape[1] if emb is not None else max(self.dim, 1)
        if "gallery" not in t:
            t.declare(gallery=np.zeros((0, self.params.nn_budget, dim), np.float32))
        self.dim = dim
        gallery = np.zeros((n, self.params.nn_budget, dim), np.float32)
        count = np.zeros(n, np.int64)
        if emb is not None:
            gallery[:] = emb[:, np.newaxis, :]
            count[:] = 1
        extra: dict[str, Any] = {"gallery": gallery, "gallery_n": count,
                                 "prev_centre": np.zeros((n, 2))}
        if self.params.ukf:
            filters = np.empty(n, dtype=object)
            for i, f in enumerate(self.ctrv.initiate(z)):
                filters[i] = f
            extra["ukf"] = filters
        else:
            extra["x"], extra["P"] = self.kf.initiate(z)
        t.add(labels=list(dets.labels), scores=dets.scores, frame=self.frame, state=TENTATIVE,
              hits=1, extra=extra)


def _centres(xyxy: F64) -> F64:
    return (xyxy[:, :2] + xyxy[:, 2:]) / 2


def _unit(emb: npt.NDArray[Any]) -> F32:
    e = np.asarray(emb, dtype=np.float32)
    norm = np.linalg.norm(e, axis=1, keepdims=True)
    return np.asarray(e / np.where(norm > 0, norm, 1.0), dtype=np.float32)
