"""A recorded run of every tracker on long random sequences, to keep their outputs fixed while
their code changes (speed work): ``tests/fusion/data/tracker_runs.npz`` holds, per tracker and
frame, a hash of the exact outputs (reported ids, states, hits, frames since the update, birth
frames and the scores' bytes) and two id-weighted sums of the reported boxes and trails.

The file was written by the trackers as they were before the speed work (commit ea2c2ec) with

    .venv/bin/python -m tests.fusion.tracker_recording

Rerun it only for a deliberate change of a tracker's behaviour, and say so in the commit.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.trackers.ab3dmot import Ab3dmotTracker
from fusion.trackers.bytetrack import ByteTracker, ByteTrackParams
from fusion.trackers.core import Detections, Report, TrackTable
from fusion.trackers.deepsort import DeepSortParams, DeepSortTracker
from fusion.trackers.sort import OcSortParams, OcSortTracker, SortTracker

F64 = npt.NDArray[np.float64]
RECORDING = Path(__file__).resolve().parent / "data" / "tracker_runs.npz"
CLASSES_3D = ("Car", "Pedestrian", "Cyclist")


def sequence_2d(frames: int, *, objects: int = 30, dim: int = 128, seed: int = 0
                ) -> Iterator[Detections]:
    """``objects`` boxes a frame at constant velocity (two groups crossing each other), 12 %
    missed, scores 0.02..1 (many below ByteTrack's and OC-SORT's thresholds), one object in
    50 replaced each frame, some boxes left of or above the image origin, one frame in 40 empty;
    128-D appearance vectors with noise, stable per object."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-40, 900, (objects, 2))
    vel = rng.normal(0, 4, (objects, 2))
    vel[: objects // 2, 0] += 3.0
    vel[objects // 2 :, 0] -= 3.0
    size = rng.uniform(20, 100, (objects, 2))
    emb = rng.normal(size=(objects, dim)).astype(np.float32)
    for _ in range(frames):
        renew = rng.uniform(size=objects) < 1 / 50
        pos[renew] = rng.uniform(-40, 900, (int(renew.sum()), 2))
        emb[renew] = rng.normal(size=(int(renew.sum()), dim))
        pos += vel
        vel[(pos < -50) | (pos > 950)] *= -1
        keep = (rng.uniform(size=objects) > 0.12) & (rng.uniform() > 1 / 40)
        b = np.c_[pos, pos + size] + rng.normal(0, 2, (objects, 4))
        e = emb + rng.normal(0, 0.1, emb.shape).astype(np.float32)
        scores = rng.uniform(0.02, 1, objects)
        yield Detections(boxes=b[keep], scores=scores[keep], labels=("Car",) * int(keep.sum()),
                         embeddings=e[keep])


def sequence_3d(frames: int, *, objects: int = 24, seed: int = 0) -> Iterator[Detections]:
    """3D boxes of the three KITTI classes moving on the ground, headings through ±π (and
    detections turned by π now and then: the heading correction), 15 % missed."""
    rng = np.random.default_rng(seed)
    cls = rng.integers(0, 3, objects)
    sizes = np.array([[4.0, 1.7, 1.5], [0.8, 0.6, 1.8], [1.8, 0.6, 1.7]])[cls]
    pos = rng.uniform(-30, 30, (objects, 2))
    yaw = rng.uniform(-np.pi, np.pi, objects)
    speed = np.array([1.0, 0.15, 0.5])[cls] * rng.uniform(0.5, 1.5, objects)
    turn = rng.normal(0, 0.03, objects)
    for _ in range(frames):
        yaw = (yaw + turn + np.pi) % (2 * np.pi) - np.pi
        pos += speed[:, np.newaxis] * np.c_[np.cos(yaw), np.sin(yaw)]
        pos[np.abs(pos) > 40] *= -0.9
        keep = rng.uniform(size=objects) > 0.15
        flip = np.where(rng.uniform(size=objects) < 0.1, np.pi, 0.0)
        b = np.c_[pos + rng.normal(0, 0.1, (objects, 2)), 0.9 + rng.normal(0, 0.05, objects),
                  sizes * rng.uniform(0.95, 1.05, (objects, 3)),
                  yaw + flip + rng.normal(0, 0.05, objects)]
        yield Detections(boxes=b[keep], scores=rng.uniform(0, 10, objects)[keep],
                         labels=tuple(CLASSES_3D[c] for c in cls[keep]))


TRACKERS: dict[str, tuple[Callable[[], Any], str, int]] = {
    "sort": (SortTracker, "2d", 400),
    "ocsort": (lambda: OcSortTracker(OcSortParams()), "2d", 400),
    "ocsort_byte": (lambda: OcSortTracker(OcSortParams(use_byte=True)), "2d", 400),
    "bytetrack": (ByteTracker, "2d", 400),
    "bytetrack_boxmot": (lambda: ByteTracker(ByteTrackParams(
        track_thresh=0.45, track_buffer=25, new_track_thresh=0.45)), "2d", 400),
    "deepsort": (DeepSortTracker, "2d", 400),
    "deepsort_iou": (lambda: DeepSortTracker(DeepSortParams(use_appearance=False)), "2d", 400),
    "ukf_deepsort": (lambda: DeepSortTracker(DeepSortParams(ukf=True, motion_iou=True)),
                     "2d", 36),  # frame 41 of this sequence: a UKF covariance stops being
    # positive definite (scipy.linalg.cholesky raises LinAlgError), a defect of its own
    "ab3dmot": (Ab3dmotTracker, "3d", 300),
}
"""name → (make, sequence, frames)."""


def _frame_signature(parts: list[tuple[TrackTable, Report]]) -> tuple[int, float, float]:
    h = hashlib.sha256()
    box_sum = trail_sum = 0.0
    for table, rep in parts:
        r = rep.rows
        ids = table["ids"][r]
        for arr in (ids, rep.states, table["hits"][r], table["since_update"][r],
                    table["born"][r], table["scores"][r]):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update("|".join(table.labels[i] for i in r.tolist()).encode())
        w = 1.0 + (ids % 97).astype(np.float64) / 97
        box_sum += float(np.sum(w[:, np.newaxis] * rep.boxes))
        trail_sum += sum(float(wi * tr.sum()) for wi, tr in zip(w, table.trails(r), strict=True))
    return int.from_bytes(h.digest()[:8], "little"), box_sum, trail_sum


def run(name: str) -> tuple[npt.NDArray[np.uint64], F64]:
    """Per frame the hash of the exact outputs and the ``(box, trail)`` sums."""
    make, kind, frames = TRACKERS[name]
    tracker = make()
    seq = sequence_2d(frames) if kind == "2d" else sequence_3d(frames)
    hashes, sums = [], []
    for d in seq:
        out = tracker.step(d)
        parts = out if isinstance(out, list) else [(tracker.table, out)]
        digest, box_sum, trail_sum = _frame_signature(parts)
        hashes.append(digest)
        sums.append((box_sum, trail_sum))
    return np.asarray(hashes, np.uint64), np.asarray(sums, np.float64)


def main() -> None:
    data: dict[str, np.ndarray[Any, Any]] = {}
    for name in TRACKERS:
        data[f"{name}_hash"], data[f"{name}_sums"] = run(name)
    RECORDING.parent.mkdir(exist_ok=True)
    np.savez_compressed(RECORDING, **data)
    print(f"wrote {RECORDING} ({RECORDING.stat().st_size:,} bytes)")


if __name__ == "__main__":
    main()
