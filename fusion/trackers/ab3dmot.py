"""The 3D tracker: AB3DMOT (Weng et al. 2020) on the tracker core, as
``xinshuoweng/AB3DMOT`` ``AB3DMOT_libs/model.py`` does it.

One tracker per class (ids from one counter). Each frame every track is predicted by the 10-D
filter (:class:`~fusion.trackers.motion.Box3DModel`); optionally the predictions are moved by
the ego motion since the previous frame (AB3DMOT moves the positions only); detections and
predictions are associated by 3D GIoU or centre distance (negated), by the Hungarian algorithm
or greedily, and pairs below the class's threshold are dropped; the matched filters are updated
after AB3DMOT's heading correction; unmatched detections start tracks. A track is reported while
``time_since_update < max_age`` and ``hits >= min_hits`` (or during the first ``min_hits``
frames), with the filter's box, and removed at ``time_since_update >= max_age``.

The filter tracks the box's bottom centre, as AB3DMOT tracks KITTI's ``location``; boxes come
and go as centres in the detections' frame (z up).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fusion.trackers.box3d import centre_distance, giou_3d
from fusion.trackers.core import (
    CONFIRMED,
    TENTATIVE,
    Detections,
    Report,
    TrackTable,
    match_greedy,
    match_hungarian,
)
from fusion.trackers.motion import Box3DModel

__all__ = ["POINTRCNN_KITTI", "Ab3dmotParams", "Ab3dmotTracker", "ClassSettings"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

METRICS = ("giou_3d", "dist_3d")
ALGORITHMS = ("hungarian", "greedy")


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassSettings:
    """One class's association and life cycle: ``metric`` ``giou_3d`` (``threshold`` the
    least GIoU) or ``dist_3d`` (``threshold`` the largest centre distance, metres);
    ``algorithm`` ``hungarian`` or ``greedy``; ``min_hits``; ``max_age``."""

    metric: str
    threshold: float
    algorithm: str
    min_hits: int
    max_age: int


POINTRCNN_KITTI: Mapping[str, ClassSettings] = {
    "Car": ClassSettings(metric="giou_3d", threshold=-0.2, algorithm="hungarian", min_hits=3,
                         max_age=2),
    "Pedestrian": ClassSettings(metric="giou_3d", threshold=-0.4, algorithm="greedy",
                                min_hits=1, max_age=4),
    "Cyclist": ClassSettings(metric="dist_3d", threshold=2.0, algorithm="hungarian",
                             min_hits=3, max_age=4),
}
"""AB3DMOT's settings for PointRCNN detections on KITTI (``model.py`` ``get_param``)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Ab3dmotParams:
    """``classes``: the per-class settings (default: AB3DMOT's PointRCNN/KITTI table)."""

    classes: Mapping[str, ClassSettings] = field(default_factory=lambda: dict(POINTRCNN_KITTI))


def to_state(boxes: F64) -> F64:
    """Centre boxes ``x, y, z, l, w, h, yaw`` → AB3DMOT's ``x, y, z_bottom, θ, l, w, h``."""
    return np.stack([boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 5] / 2, boxes[:, 6],
                     boxes[:, 3], boxes[:, 4], boxes[:, 5]], axis=1)


def from_state(x: F64) -> F64:
    return np.stack([x[:, 0], x[:, 1], x[:, 2] + x[:, 6] / 2, x[:, 4], x[:, 5], x[:, 6],
                     x[:, 3]], axis=1)


class _ClassTracker:
    def __init__(self, settings: ClassSettings, counter: list[int], trail_length: int) -> None:
        self.s = settings
        self.model = Box3DModel()
        self.table = TrackTable(trail_length=trail_length, trail_dim=3, counter=counter)
        self.table.declare(x=np.zeros((0, 10)), P=np.zeros((0, 10, 10)))
        self.frame = 0

    def step(self, dets: Detections, ego: F64 | None) -> Report:
        s, t = self.s, self.table
        self.frame += 1
        if len(t):
            self.model.predict_in_place(t["x"], t["P"])
            t["since_update"] = t["since_update"] + 1
            if ego is not None:
                t["x"][:, :3] = t["x"][:, :3] @ ego[:3, :3].T + ego[:3, 3]
        pred = from_state(t["x"]) if len(t) else np.zeros((0, 7))
        if s.metric == "giou_3d":
            aff = giou_3d(dets.boxes, pred)
            thr = s.threshold
        else:
            aff = -centre_distance(dets.boxes, pred)
            thr = -s.threshold
        aff = aff.astype(np.float32).astype(np.float64)  # AB3DMOT's affinity is float32
        if s.algorithm == "hungarian":
            m = match_hungarian(aff, thr, shortcut=False)
        else:
            m = match_greedy(-aff, -thr)
        d, r = m.pairs[:, 0], m.pairs[:, 1]
        if r.size:
            t["x"][r], t["P"][r] = self.model.update(t["x"][r], t["P"][r], to_state(dets.boxes[d]))
            t["since_update"][r] = 0
            t["hits"][r] += 1
            t["scores"][r] = dets.scores[d]
            t.set_labels(r, dets, d)
        born = dets.select(m.rows)
        x0, P0 = self.model.initiate(to_state(born.boxes))
        t.add(labels=list(born.labels), scores=born.scores, frame=self.frame, state=TENTATIVE,
              hits=1, extra={"x": x0, "P": P0})
        boxes = from_state(t["x"]) if len(t) else np.zeros((0, 7))
        t.push_trail(boxes[:, :3])
        hits_ok = (t["hits"] >= s.min_hits) | (self.frame <= s.min_hits)
        t["state"] = np.where(t["hits"] >= s.min_hits, CONFIRMED, TENTATIVE).astype(np.int8)
        reported = (t["since_update"] < s.max_age) & hits_ok
        alive = t["since_update"] < s.max_age
        t.keep(alive)
        boxes = boxes[alive]
        rows = np.flatnonzero(reported[alive]).astype(np.int64)
        return Report(rows=rows, boxes=boxes[rows], states=t["state"][rows].copy())


class Ab3dmotTracker:
    """AB3DMOT-style 3D tracking, one :class:`_ClassTracker` per configured class."""

    def __init__(self, params: Ab3dmotParams | None = None, *, trail_length: int = 30,
                 first_id: int = 1) -> None:
        self.params = params or Ab3dmotParams()
        self.counter = [first_id]
        self.trackers = {name: _ClassTracker(cfg, self.counter, trail_length)
                         for name, cfg in self.params.classes.items()}

    def step(self, dets: Detections, ego: F64 | None = None) -> list[tuple[TrackTable, Report]]:
        """Reports per class (every configured class steps every frame). ``ego``: the 4×4
        transform from the previous frame's detection frame to this one's."""
        out = []
        labels = np.asarray(dets.labels, dtype=object)
        for name, tracker in self.trackers.items():
            idx = np.flatnonzero(labels == name) if len(dets) else np.zeros(0, np.int64)
            out.append((tracker.table, tracker.step(dets.select(idx.astype(np.int64)), ego)))
        return out
