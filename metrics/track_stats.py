"""Track statistics without ground truth: how many tracks a tracker makes, how long they last,
how often they break and how often an object seems to change its id.

For a field run with no annotation these describe a tracker's output on its own, the same way
for our trackers and for a recorded one:

- ``tracks``: distinct track ids; ``mean_length``: frames per track (frames where the id is
  reported); ``short_tracks``: tracks reported on fewer than ``min_length`` frames.
- ``fragmentations``: times a track disappears and comes back with the same id (each gap of one
  or more frames inside its span counts once).
- ``id_switches`` (a proxy): boxes of consecutive frames that are one object by overlap (the
  Hungarian assignment on IoU, pairs at or above ``iou_threshold``) but carry different ids:
  each such pair is one change of identity. A tracker that swaps the ids of two crossing objects
  is not seen (the boxes overlap their own old boxes); only a ground truth tells that.
- ``per_frame``: tracks reported per frame (mean).

With a ground truth the ``tracking`` kind's CLEAR MOT, Identity and HOTA are the measure; these
are what is left without one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from metrics.similarity import iou_2d
from replay.lsap import linear_sum_assignment

__all__ = ["TrackStats", "track_stats"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackStats:
    frames: int
    tracks: int
    mean_length: float
    short_tracks: int
    fragmentations: int
    id_switches: int
    per_frame: float

    def as_dict(self) -> dict[str, float]:
        return {"frames": float(self.frames), "tracks": float(self.tracks),
                "mean_length": self.mean_length, "short_tracks": float(self.short_tracks),
                "fragmentations": float(self.fragmentations),
                "id_switches": float(self.id_switches), "per_frame": self.per_frame}


def _switches(prev_ids: I64, prev_boxes: F64, ids: I64, boxes: F64, threshold: float) -> int:
    if prev_ids.size == 0 or ids.size == 0:
        return 0
    iou = iou_2d(prev_boxes, boxes, box_format="xyxy")
    rows, cols = linear_sum_assignment(iou, maximize=True)
    keep = iou[rows, cols] >= threshold
    return int(np.count_nonzero(prev_ids[rows[keep]] != ids[cols[keep]]))


def track_stats(ids: Sequence[I64], boxes_xyxy: Sequence[F64], *, min_length: int = 3,
                iou_threshold: float = 0.5) -> TrackStats:
    """The statistics of per-frame track ids ``ids[t]`` ``(N_t,)`` and their image boxes
    ``boxes_xyxy[t]`` ``(N_t, 4)`` (an empty ``(0, 4)`` array for 3D tracks skips the id-switch
    proxy)."""
    if len(ids) != len(boxes_xyxy):
        raise ValueError("ids and boxes need one entry per frame")
    seen: dict[int, list[int]] = {}
    switches = 0
    for t, frame_ids in enumerate(ids):
        for i in np.unique(frame_ids).tolist():
            seen.setdefault(int(i), []).append(t)
        if t > 0 and boxes_xyxy[t].shape[0] == frame_ids.shape[0] and (
                boxes_xyxy[t - 1].shape[0] == ids[t - 1].shape[0]):
            switches += _switches(ids[t - 1], boxes_xyxy[t - 1], frame_ids, boxes_xyxy[t],
                                  iou_threshold)
    lengths = [len(v) for v in seen.values()]
    frags = sum(int(np.count_nonzero(np.diff(np.asarray(v)) > 1)) for v in seen.values())
    n = len(ids)
    return TrackStats(
        frames=n, tracks=len(seen), mean_length=float(np.mean(lengths)) if lengths else math.nan,
        short_tracks=sum(1 for v in lengths if v < min_length), fragmentations=frags,
        id_switches=switches,
        per_frame=float(np.mean([f.shape[0] for f in ids])) if n else math.nan)
