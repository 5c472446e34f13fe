"""Tracks as benchmark result files: KITTI tracking (``frame id type truncated occluded alpha x1
y1 x2 y2 h w l x y z rot_y score``, one file per sequence) and MOTChallenge (``frame, id, x, y,
w, h, conf, -1, -1, -1``, frames from 1), so a strategy's tracks can be submitted or scored by
another tool (TrackEval, AB3DMOT's script).

Image tracks (``Boxes2D``) fill KITTI's 3D fields with its "unknown" values (``-1`` sizes,
``-1000`` location, ``-10`` angles). 3D tracks need a :class:`KittiCamera` — the transform from
the boxes' frame into the rectified camera (KITTI: ``R0_rect · Tr_velo_to_cam``) and the
projection ``P2`` — for the camera-frame location (KITTI's bottom centre) and ``rot_y``, and for
the image box (the projected corners, clipped to the image). Files are written as
``<name>.partial`` and renamed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from replay.products import Boxes2D, Boxes3D, Tracks

__all__ = ["KittiCamera", "camera_of_recording", "kitti_tracking_lines", "mot_challenge_lines",
           "write_kitti_tracking", "write_mot_challenge"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class KittiCamera:
    """``camera_from_boxes`` 4×4 (rectified camera ← the boxes' frame), ``P`` 3×4 (P2), the
    image size in pixels."""

    camera_from_boxes: F64
    P: F64
    image_wh: tuple[int, int] = (1242, 375)

    @classmethod
    def z_up_camera(cls, P: F64, image_wh: tuple[int, int] = (1242, 375)) -> KittiCamera:  # noqa: N803
        """For boxes in the z-up axes of the camera itself (x forward = camera z, y left =
        −camera x, z up = −camera y; :func:`metrics.kitti.boxes_z_up`'s frame)."""
        m = np.zeros((4, 4))
        m[0, 1] = -1.0
        m[1, 2] = -1.0
        m[2, 0] = 1.0
        m[3, 3] = 1.0
        return cls(camera_from_boxes=m, P=np.asarray(P, np.float64), image_wh=image_wh)


def camera_of_recording(path: str | Path, *, boxes_frame: str = "lidar",
                        camera_frame: str = "camera",
                        info_topic: str = "/camera/camera_info") -> KittiCamera:
    """The :class:`KittiCamera` of a driving recording: ``camera ← boxes_frame`` from its
    ``/tf_static``, ``P`` and the image size from its first ``CameraInfo``."""
    from replay import open_recording
    from replay.tf import TransformBuffer

    with open_recording(path) as rec:
        info = next(iter(rec.messages([info_topic])), None)
        if info is None:
            raise MetricsError(f"{path}: no {info_topic} message")
        tf = TransformBuffer()
        for msg in rec.messages(["/tf_static"]):
            tf.feed(msg, static=True)
    t = tf.lookup(camera_frame, boxes_frame, info.stamp_ns)
    data = info.data
    return KittiCamera(camera_from_boxes=t.matrix, P=np.asarray(data.p, np.float64).reshape(3, 4),
                       image_wh=(int(data.width), int(data.height)))


def _corners(b: Boxes3D) -> F64:
    """``(N, 8, 3)`` corners in the boxes' frame (z up)."""
    n = b.centers_m.shape[0]
    sx = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=np.float64) * 0.5
    sy = np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float64) * 0.5
    sz = np.array([1, 1, 1, 1, -1, -1, -1, -1], dtype=np.float64) * 0.5
    local = np.stack([sx[None] * b.sizes_m[:, 0:1], sy[None] * b.sizes_m[:, 1:2],
                      sz[None] * b.sizes_m[:, 2:3]], axis=2)
    yaw_rad: F64 = b.yaw_rad[:, None]
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y, local[..., 2]], axis=2) + b.centers_m.reshape(n, 1, 3)


def _camera_rows(b: Boxes3D, cam: KittiCamera) -> F64:
    """``(N, 12)``: alpha, x1, y1, x2, y2, h, w, l, x, y, z, rot_y (camera frame)."""
    n = b.centers_m.shape[0]
    rot, t = cam.camera_from_boxes[:3, :3], cam.camera_from_boxes[:3, 3]
    bottom = b.centers_m - np.c_[np.zeros((n, 2)), b.sizes_m[:, 2] / 2]
    loc = bottom @ rot.T + t
    heading = np.stack([np.cos(b.yaw_rad), np.sin(b.yaw_rad), np.zeros(n)], axis=1) @ rot.T
    rot_y = -np.arctan2(heading[:, 2], heading[:, 0])
    alpha = rot_y - np.arctan2(loc[:, 0], loc[:, 2])
    alpha = (alpha + np.pi) % (2 * np.pi) - np.pi
    pts = _corners(b) @ rot.T + t
    hom = np.concatenate([pts, np.ones((n, 8, 1))], axis=2) @ cam.P.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = hom[..., :2] / hom[..., 2:3]
    w, h = cam.image_wh
    x1 = np.clip(uv[..., 0].min(axis=1), 0, w - 1)
    x2 = np.clip(uv[..., 0].max(axis=1), 0, w - 1)
    y1 = np.clip(uv[..., 1].min(axis=1), 0, h - 1)
    y2 = np.clip(uv[..., 1].max(axis=1), 0, h - 1)
    return np.stack([alpha, x1, y1, x2, y2, b.sizes_m[:, 2], b.sizes_m[:, 1], b.sizes_m[:, 0],
                     loc[:, 0], loc[:, 1], loc[:, 2], rot_y], axis=1)


def _nonempty(frames: Sequence[tuple[int, Tracks]]
              ) -> list[tuple[int, Boxes2D | Boxes3D, int, F64]]:
    """``(frame, boxes, count, scores)`` of the frames that have tracks (scores 1 if none)."""
    out = []
    for frame, tracks in frames:
        n = len(tracks)
        if n:
            b = tracks.boxes
            out.append((frame, b, n, b.scores if b.scores.size == n else np.ones(n)))
    return out


def kitti_tracking_lines(frames: Sequence[tuple[int, Tracks]], *,
                         camera: KittiCamera | None = None) -> list[str]:
    """KITTI tracking result lines of ``(frame_index, tracks)`` pairs (frames from 0)."""
    out = []
    for frame, b, n, scores in _nonempty(frames):
        if any(not lab for lab in b.labels) or len(b.labels) != n:
            raise MetricsError(f"frame {frame}: KITTI result lines need a class per track")
        if isinstance(b, Boxes2D):
            rows = np.c_[np.full(n, -10.0), b.xyxy, np.full((n, 3), -1.0),
                         np.full((n, 3), -1000.0), np.full(n, -10.0)]
        else:
            if camera is None:
                raise MetricsError("3D tracks need a KittiCamera (camera transform and P2) "
                                   "for KITTI result lines")
            rows = _camera_rows(b, camera)
        for i in range(n):
            v = " ".join(f"{x:.6f}" for x in rows[i])
            out.append(f"{frame} {int(b.ids[i])} {b.labels[i]} 0 0 {v} "
                       f"{float(scores[i]) if math.isfinite(scores[i]) else 0.0:.6f}")
    return out


def mot_challenge_lines(frames: Sequence[tuple[int, Tracks]], *,
                        camera: KittiCamera | None = None) -> list[str]:
    """MOTChallenge result lines (``frame`` is written as ``frame_index + 1``)."""
    out = []
    for frame, b, n, scores in _nonempty(frames):
        if isinstance(b, Boxes2D):
            xyxy = b.xyxy
        elif camera is not None:
            xyxy = _camera_rows(b, camera)[:, 1:5]
        else:
            raise MetricsError("3D tracks need a KittiCamera for MOTChallenge image boxes")
        for i in range(n):
            x1, y1, x2, y2 = (float(v) for v in xyxy[i])
            out.append(f"{frame + 1},{int(b.ids[i])},{x1:.3f},{y1:.3f},{x2 - x1:.3f},"
                       f"{y2 - y1:.3f},{float(scores[i]):.6f},-1,-1,-1")
    return out


def _write(path: str | Path, lines: list[str]) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".partial")
    tmp.write_text("".join(f"{line}\n" for line in lines))
    os.replace(tmp, p)
    return p


def write_kitti_tracking(path: str | Path, frames: Sequence[tuple[int, Tracks]], *,
                         camera: KittiCamera | None = None) -> Path:
    """Write one sequence's KITTI tracking result file."""
    return _write(path, kitti_tracking_lines(frames, camera=camera))


def write_mot_challenge(path: str | Path, frames: Sequence[tuple[int, Tracks]], *,
                        camera: KittiCamera | None = None) -> Path:
    """Write one sequence's MOTChallenge result file."""
    return _write(path, mot_challenge_lines(frames, camera=camera))
