"""The 3D tracker: AB3DMOT (Weng et al. 2020) on the tracker core, as
``xinshuoweng/AB3DMOT`` ``AB3DMOT_libs/model.py`` does it.

One tracker per class (ids from one counter). Each frame every track is predicted by the 10-D
filter (:class:`~fusion.trackers.motion.Box3DModel`); optionally the predictions are moved by
the ego motion since the previous frame (AB3DMOT moves the positions only); detections and
predictions are associated by 3D IoU, 3D GIoU or centre distance (negated), by the Hungarian
algorithm or greedily, and pairs below the class's threshold are dropped; the matched filters are
updated after AB3DMOT's heading correction; unmatched detections start tracks. A track is
reported while ``time_since_update < max_age`` and ``hits >= min_hits`` (or during the first
``min_hits`` frames), with the filter's box, and removed at ``time_since_update >= max_age``.

The filter tracks the box's bottom centre, as AB3DMOT tracks KITTI's ``location``; boxes come
and go as centres in the detections' frame (z up).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fusion.trackers.box3d import centre_distance, giou_pairs, iou_3d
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

__all__ = ["AB3DMOT_2020", "POINTRCNN_KITTI", "SETTINGS", "Ab3dmotParams", "Ab3dmotTracker",
           "ClassSettings"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

METRICS = ("iou_3d", "giou_3d", "dist_3d")
ALGORITHMS = ("hungarian", "greedy")


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassSettings:
    """One class's association and life cycle: ``metric`` ``iou_3d`` or ``giou_3d``
    (``threshold`` the least IoU / GIoU) or ``dist_3d`` (``threshold`` the largest centre
    distance, metres);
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
"""AB3DMOT's settings for PointRCNN detections on KITTI (``model.py`` ``get_param``, the 2022
code)."""

_IOU_2020 = ClassSettings(metric="iou_3d", threshold=0.01, algorithm="hungarian", min_hits=3,
                          max_age=2)
AB3DMOT_2020: Mapping[str, ClassSettings] = {"Car": _IOU_2020, "Pedestrian": _IOU_2020,
                                             "Cyclist": _IOU_2020}
"""The 2020 code's settings, one for every class (``AB3DMOT_libs/model.py`` @ 84f978c, the
code behind the README's 2020 val table): 3D IoU ≥ 0.01, Hungarian, ``min_hits`` 3,
``max_age`` 2."""

SETTINGS: Mapping[str, Mapping[str, ClassSettings]] = {"2022": POINTRCNN_KITTI,
                                                        "2020": AB3DMOT_2020}
"""The named per-class settings (``fusion-replay metrics kitti-val --settings``)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Ab3dmotParams:
    """``classes``: the per-class settings (default: AB3DMOT's PointRCNN/KITTI table)."""

    classes: Mapping[str, ClassSettings] = field(default_factory=lambda: dict(POINTRCNN_KITTI))


_TO_STATE = np.array([0, 1, 2, 6, 3, 4, 5])
_FROM_STATE = np.array([0, 1, 2, 4, 5, 6, 3])


def to_state(boxes: F64) -> F64:
    """Centre boxes ``x, y, z, l, w, h, yaw`` → AB3DMOT's ``x, y, z_bottom, θ, l, w, h``."""
    out = boxes[:, _TO_STATE]
    out[:, 2] -= boxes[:, 5] / 2
    return out


def from_state(x: F64) -> F64:
    out = x[:, _FROM_STATE]
    out[:, 2] += x[:, 6] / 2
    return out


class Ab3dmotTracker:
    """AB3DMOT-style 3D tracking: one track table for every configured class (column ``cls``:
    the class's index in ``params.classes``), each class associated on its own with its own
    settings, ids from one counter. Column ``det``: the index of the detection that updated or
    started each track this frame (-1: none), for callers that carry a detection's other
    fields (its image box) with the track, as AB3DMOT's ``info`` does.

    Every row's filter is independent of the others, so predicting, updating and starting the
    tracks of all classes together gives the numbers of one tracker per class; births are
    added class by class (the classes' order, then the detections'), as one tracker per class
    stepped in that order would number them."""

    def __init__(self, params: Ab3dmotParams | None = None, *, trail_length: int = 30,
                 first_id: int = 1) -> None:
        self.params = params or Ab3dmotParams()
        self.names = tuple(self.params.classes)
        self.settings = tuple(self.params.classes.values())
        self._index = {name: i for i, name in enumerate(self.names)}
        self._min_hits = np.array([s.min_hits for s in self.settings], np.int64)
        self._max_age = np.array([s.max_age for s in self.settings], np.int64)
        self.model = Box3DModel()
        self.table = TrackTable(trail_length=trail_length, trail_dim=3, first_id=first_id)
        self.table.declare(x=np.zeros((0, 10)), P=np.zeros((0, 10, 10)),
                           cls=np.zeros(0, np.int64), det=np.zeros(0, np.int64))
        self.frame = 0

    def rows_of(self, name: str) -> I64:
        """The table rows of the tracks of class ``name``."""
        return np.nonzero(self.table["cls"] == self._index[name])[0].astype(np.int64)

    def step(self, dets: Detections, ego: F64 | None = None) -> list[tuple[TrackTable, Report]]:
        """Reports per class, in the order of ``params.classes`` (each with this tracker's
        table; every configured class steps every frame). ``ego``: the 4×4 transform from the
        previous frame's detection frame to this one's. Detections of other classes are
        ignored."""
        t = self.table
        self.frame += 1
        if len(t):
            self.model.predict_in_place(t["x"], t["P"])
            t["since_update"] += 1
            t["det"][:] = -1
            if ego is not None:
                t["x"][:, :3] = t["x"][:, :3] @ ego[:3, :3].T + ego[:3, 3]
        index = self._index
        det_cls = np.array([index.get(lab, -1) for lab in dets.labels], np.int64)
        d_all, r_all, born = self._associate(dets, det_cls, from_state(t["x"]), t["cls"])
        if r_all.size:
            t["x"][r_all], t["P"][r_all] = self.model.update(t["x"][r_all], t["P"][r_all],
                                                             to_state(dets.boxes[d_all]))
            t["since_update"][r_all] = 0
            t["hits"][r_all] += 1
            t["scores"][r_all] = dets.scores[d_all]
            t["det"][r_all] = d_all
            t.set_labels(r_all, dets, d_all)
        if born.size:
            x0, P0 = self.model.initiate(to_state(dets.boxes[born]))
            t.add(labels=[dets.labels[i] for i in born.tolist()], scores=dets.scores[born],
                  frame=self.frame, state=TENTATIVE, hits=1,
                  extra={"x": x0, "P": P0, "cls": det_cls[born], "det": born})
        boxes = from_state(t["x"])
        t.push_trail(boxes[:, :3])
        cls = t["cls"]
        min_hits = self._min_hits[cls]
        hits = t["hits"]
        t["state"] = np.where(hits >= min_hits, CONFIRMED, TENTATIVE)
        alive = t["since_update"] < self._max_age[cls]
        reported = alive & ((hits >= min_hits) | (self.frame <= min_hits))
        if not alive.all():
            t.keep(alive)
            boxes = boxes[alive]
            reported = reported[alive]
            cls = t["cls"]
        state = t["state"]
        out = []
        for c in range(len(self.names)):
            rows = np.nonzero(reported & (cls == c))[0].astype(np.int64)
            out.append((t, Report(rows=rows, boxes=boxes[rows], states=state[rows])))
        return out

    def _associate(self, dets: Detections, det_cls: I64, pred: F64, trk_cls: I64
                   ) -> tuple[I64, I64, I64]:
        """Each class's matching: ``(detections, rows)`` matched, and the detections that
        start tracks (the classes' order, then the detections'). The GIoU of every class that
        uses it is computed in one go (pairs ``(detection, track)`` of a class, row-major)."""
        blocks = []
        for c, s in enumerate(self.settings):
            d = np.nonzero(det_cls == c)[0]
            r = np.nonzero(trk_cls == c)[0]
            blocks.append((s, d, r))
        giou_d = [np.repeat(d, r.size) for s, d, r in blocks if s.metric == "giou_3d"]
        giou_r = [np.tile(r, d.size) for s, d, r in blocks if s.metric == "giou_3d"]
        giou = np.zeros(0)
        if giou_d:
            gd, gr = np.concatenate(giou_d), np.concatenate(giou_r)
            giou = giou_pairs(dets.boxes[gd], pred[gr]) if gd.size else np.zeros(0)
        start = 0
        d_out, r_out, born = [], [], []
        for s, d, r in blocks:
            if d.size == 0 or r.size == 0:
                born.append(d)
                continue
            if s.metric == "iou_3d":
                aff = iou_3d(dets.boxes[d], pred[r])
                thr = s.threshold
            elif s.metric == "giou_3d":
                aff = giou[start : start + d.size * r.size].reshape(d.size, r.size)
                start += d.size * r.size
                thr = s.threshold
            else:
                aff = -centre_distance(dets.boxes[d], pred[r])
                thr = -s.threshold
            aff = aff.astype(np.float32).astype(np.float64)  # AB3DMOT's affinity is float32
            if s.algorithm == "hungarian":
                m = match_hungarian(aff, thr, shortcut=False)
            else:
                m = match_greedy(-aff, -thr)
            d_out.append(d[m.pairs[:, 0]])
            r_out.append(r[m.pairs[:, 1]])
            born.append(d[m.rows])
        return _cat(d_out), _cat(r_out), _cat(born)


def _cat(parts: list[I64]) -> I64:
    return np.concatenate(parts).astype(np.int64, copy=False) if parts else \
        np.zeros(0, np.int64)
