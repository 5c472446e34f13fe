"""Small detection sequences for the tracker tests (hand-built, or random with a seed) and the
KITTI 0012 PointRCNN detections as rows ``frame, type, x1, y1, x2, y2, score, ...``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from fusion.trackers.core import Detections

F64 = npt.NDArray[np.float64]
KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")


def dets(boxes: list[list[float]] | F64, scores: list[float] | F64 | None = None,
         labels: tuple[str, ...] | None = None,
         embeddings: npt.NDArray[np.float32] | None = None) -> Detections:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4 if np.size(boxes) % 7 else 7)
    n = b.shape[0]
    s = np.ones(n) if scores is None else np.asarray(scores, dtype=np.float64)
    return Detections(boxes=b, scores=s, labels=labels or ("Car",) * n, embeddings=embeddings)


def box(cx: float, cy: float, w: float = 40.0, h: float = 80.0) -> list[float]:
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def random_sequence(seed: int, *, frames: int = 80, objects: int = 12,
                    drop: float = 0.15) -> list[F64]:
    """Rows ``frame, type, x1, y1, x2, y2, score`` of boxes moving at constant velocity in
    positive image coordinates, scores uniform in 0.05..1, each detection missed with
    probability ``drop``."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(300, 900, (objects, 2))
    vel = rng.normal(0, 4, (objects, 2))
    size = rng.uniform(20, 80, (objects, 2))
    out = []
    for f in range(frames):
        p = pos + f * vel
        b = np.c_[p, p + size] + rng.normal(0, 2, (objects, 4))
        s = rng.uniform(0.05, 1, objects)
        keep = rng.uniform(size=objects) > drop
        out.append(np.c_[np.full(objects, f), np.ones(objects), b, s][keep])
    return out


def kitti_rows(shared: Path) -> F64:
    d = shared / "kitti" / "tracking" / "detections_pointrcnn"
    return np.concatenate([np.loadtxt(d / f"pointrcnn_{c}_val_0012.txt", delimiter=",")
                           for c in KITTI_CLASSES])


def kitti_frames(shared: Path) -> list[F64]:
    """Per frame the rows of all three classes, scores mapped to 0..1 by the logistic function
    (PointRCNN's scores are logits; boxmot takes confidences in 0..1)."""
    a = kitti_rows(shared)
    a[:, 6] = 1.0 / (1.0 + np.exp(-a[:, 6]))
    return [a[a[:, 0] == f] for f in range(int(a[:, 0].max()) + 1)]


KITTI_TYPES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
KITTI_FRAMES = 79
"""Sequence 0012: frames 0..78 (AB3DMOT's seqmap ``0012 empty 000000 000078``)."""
KITTI_TRACKERS: dict[str, tuple[str, dict[str, object]]] = {
    "sort": ("sort", {}),
    "bytetrack": ("bytetrack", {"frame_rate": 10}),
    "ocsort": ("ocsort", {}),
    "deepsort": ("deepsort", {"appearance": "none"}),
    "ukf_deepsort": ("ukf_deepsort", {"appearance": "none"}),
    "ab3dmot": ("ab3dmot", {}),
}
"""The strategies on KITTI 0012 (no camera images in the shared sequence: the DeepSORT family
runs without appearance; ByteTrack's buffer at KITTI's 10 Hz)."""


def kitti_tracks(shared: Path, name: str) -> list[tuple[int, object]]:
    """``(frame, Tracks)`` of one strategy on the 0012 PointRCNN detections: image boxes and
    ``logistic(score)`` for the 2D trackers, 3D boxes (z-up axes of the rectified camera) and
    the raw scores for ``ab3dmot``."""
    from replay import registry
    from replay.module import ModuleFrame
    from replay.products import Boxes2D, Boxes3D

    kind, params = KITTI_TRACKERS[name]
    module = registry.create(kind, params)
    rows = kitti_rows(shared)
    out = []
    for f in range(KITTI_FRAMES):
        r = rows[rows[:, 0] == f]
        labels = tuple(KITTI_TYPES[int(t)] for t in r[:, 1])
        b: Boxes2D | Boxes3D
        if kind == "ab3dmot":
            h, w, length = r[:, 7], r[:, 8], r[:, 9]
            x, y, z, ry = r[:, 10], r[:, 11], r[:, 12], r[:, 13]
            b = Boxes3D(stamp_ns=f, frame_id="camera_z_up", centers_m=np.c_[z, -x, -y + h / 2],
                        sizes_m=np.c_[length, w, h], yaw_rad=-ry - np.pi / 2, labels=labels,
                        scores=r[:, 6])
        else:
            b = Boxes2D(stamp_ns=f, frame_id="camera", xyxy=r[:, 2:6], labels=labels,
                        scores=1.0 / (1.0 + np.exp(-r[:, 6])))
        frame = ModuleFrame(index=f, stamp_ns=f + 1, inputs={"detections": b})
        out.append((f, module.step(frame)["tracks"]))
    return out
