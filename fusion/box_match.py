"""3D boxes (LiDAR detections or clusters) matched to camera boxes in the image.

Each 3D box's 8 corners are moved into the camera frame (TF), clipped at the camera's near
plane (an edge that crosses it contributes its crossing point, so a box beside the car is not
lost), projected and bounded: that is its image box, clipped to the image (``nan`` when none of
it is in view). The matching score of camera box ``i`` and 3D box ``j`` is

    s_ij = IoU(i, j) · exp(−d_ij² / (2 σ²))

with ``d_ij`` the distance between the boxes' centres in pixels (``sigma_px``), as in the
LiDAR–camera D–S study; the Hungarian assignment (scipy's ``linear_sum_assignment``) maximises
the total score over the pairs scoring at least ``min_score`` (gated before the
assignment). ``rule = "centre_in_box"`` is the KITTI low- vs mid-level study's rule
instead: a 3D box (a cluster) can match a camera box only when its projected centre lies inside
it, scored by the centre probability alone.

Every matched camera box gets the 3D box's position in the camera frame — its centre
(``reference = "centre"``, the mid-level study's rule) or its point nearest the camera
(``"nearest"``: the surface the sensor sees) — and that distance. Output: the matches
(:class:`~replay.products.BoxMatches`: pairs, scores, each side's unmatched boxes) and the
camera boxes with positions.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from fusion.detections import boxes2d_of, boxes3d_of
from fusion.errors import ModuleConfigError
from fusion.projection import CameraModel, camera_model_of, sensor_to_camera
from replay.module import ModuleFrame
from replay.products import BoxMatches, Product

__all__ = [
    "MATCH_RULES",
    "REFERENCES",
    "BoxMatchModule",
    "BoxMatchParams",
    "box_corners",
    "iou_matrix",
    "match_boxes",
    "nearest_box_points",
    "project_boxes",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

MATCH_RULES = ("iou_gauss", "centre_in_box")
REFERENCES = ("centre", "nearest")
_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                   [0, 4], [1, 5], [2, 6], [3, 7]])
_UNIT = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                  [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]], dtype=np.float64) / 2.0


def box_corners(centers_m: npt.ArrayLike, sizes_m: npt.ArrayLike, yaw_rad: npt.ArrayLike) -> F64:
    """The 8 corners ``(M, 8, 3)`` of boxes with sizes ``(l, w, h)`` and yaw about z."""
    c = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(sizes_m, dtype=np.float64).reshape(-1, 3)
    yaw = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    local = _UNIT[None, :, :] * s[:, None, :]
    cy, sy = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = local[..., 0] * cy - local[..., 1] * sy
    y = local[..., 0] * sy + local[..., 1] * cy
    return np.stack([x, y, local[..., 2]], axis=-1) + c[:, None, :]


def nearest_box_points(centers_m: npt.ArrayLike, sizes_m: npt.ArrayLike, yaw_rad: npt.ArrayLike,
                       origin_m: npt.ArrayLike) -> F64:
    """Each box's point nearest ``origin_m`` (``(3,)``, same frame), ``(M, 3)``: the origin
    itself when it is inside a box."""
    c = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(sizes_m, dtype=np.float64).reshape(-1, 3)
    yaw = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    o = np.asarray(origin_m, dtype=np.float64).reshape(3)
    rel = o[None, :] - c
    cy, sy = np.cos(yaw), np.sin(yaw)
    local = np.stack([rel[:, 0] * cy + rel[:, 1] * sy, -rel[:, 0] * sy + rel[:, 1] * cy,
                      rel[:, 2]], axis=1)
    local = np.clip(local, -s / 2.0, s / 2.0)
    return np.stack([local[:, 0] * cy - local[:, 1] * sy, local[:, 0] * sy + local[:, 1] * cy,
                     local[:, 2]], axis=1) + c


def project_boxes(corners_in_camera: npt.ArrayLike, camera: CameraModel, *,
                  min_depth_m: float = 0.1) -> F64:
    """Image boxes ``(M, 4)`` of boxes given by their corners in the camera frame
    ``(M, 8, 3)``: near-plane clipped, projected, bounded and clipped to the image; ``nan``
    rows for boxes entirely behind the camera or outside the image."""
    k = np.asarray(corners_in_camera, dtype=np.float64).reshape(-1, 8, 3)
    m = k.shape[0]
    a, b = k[:, _EDGES[:, 0]], k[:, _EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - min_depth_m) * (zb - min_depth_m) < 0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(crosses, (min_depth_m - za) / (zb - za), np.nan)
    cut = a + t[..., None] * (b - a)
    cut[..., 2] = np.where(crosses, min_depth_m, np.nan)
    pts = np.concatenate([k, cut], axis=1)  # (M, 20, 3)
    flat = pts.reshape(-1, 3).astype(np.float32)
    uv, _, _ = camera.project_columns(np.ascontiguousarray(flat[:, 0]),
                                      np.ascontiguousarray(flat[:, 1]),
                                      np.ascontiguousarray(flat[:, 2]),
                                      min_depth_m=min_depth_m - 1e-6)
    uv = uv.reshape(m, 20, 2).astype(np.float64)
    out = np.full((m, 4), np.nan)
    seen = np.any(np.all(np.isfinite(uv), axis=2), axis=1)
    if seen.any():
        u, v = uv[seen, :, 0], uv[seen, :, 1]
        box = np.stack([np.nanmin(u, axis=1), np.nanmin(v, axis=1),
                        np.nanmax(u, axis=1), np.nanmax(v, axis=1)], axis=1)
        box[:, [0, 2]] = np.clip(box[:, [0, 2]], 0.0, camera.width_px)
        box[:, [1, 3]] = np.clip(box[:, [1, 3]], 0.0, camera.height_px)
        empty = (box[:, 2] <= box[:, 0]) | (box[:, 3] <= box[:, 1])
        box[empty] = np.nan
        out[seen] = box
    return out


def iou_matrix(a_xyxy: npt.ArrayLike, b_xyxy: npt.ArrayLike) -> F64:
    """IoU ``(N, M)`` of two sets of image boxes (``nan`` boxes have IoU 0)."""
    a = np.asarray(a_xyxy, dtype=np.float64).reshape(-1, 4)[:, None, :]
    b = np.asarray(b_xyxy, dtype=np.float64).reshape(-1, 4)[None, :, :]
    w = np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0])
    h = np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1])
    inter = np.clip(w, 0.0, None) * np.clip(h, 0.0, None)
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return np.nan_to_num(iou, nan=0.0)


def _centres(xyxy: F64) -> F64:
    return np.stack([(xyxy[:, 0] + xyxy[:, 2]) / 2, (xyxy[:, 1] + xyxy[:, 3]) / 2], axis=1)


def match_boxes(camera_xyxy: npt.ArrayLike, object_xyxy: npt.ArrayLike, *,
                sigma_px: float = 50.0, min_score: float = 0.1, rule: str = "iou_gauss",
                object_centres_px: npt.ArrayLike | None = None,
                ) -> tuple[I64, F64, F64]:
    """Hungarian matching of camera boxes ``(N, 4)`` to projected 3D boxes ``(M, 4)``.

    Returns pairs ``(K, 2)`` (camera index, object index), their scores and IoUs.
    ``object_centres_px`` (``(M, 2)``, the projected 3D centres) replaces the image-box centres
    in the centre distance where given (``centre_in_box`` needs them)."""
    from replay.lsap import linear_sum_assignment

    cam = np.asarray(camera_xyxy, dtype=np.float64).reshape(-1, 4)
    obj = np.asarray(object_xyxy, dtype=np.float64).reshape(-1, 4)
    iou = iou_matrix(cam, obj)
    oc = (np.asarray(object_centres_px, dtype=np.float64).reshape(-1, 2)
          if object_centres_px is not None else _centres(obj))
    d2 = ((_centres(cam)[:, None, :] - oc[None, :, :]) ** 2).sum(axis=2)
    prob = np.nan_to_num(np.exp(-d2 / (2.0 * sigma_px * sigma_px)), nan=0.0)
    if rule == "iou_gauss":
        score = iou * prob
    else:
        with np.errstate(invalid="ignore"):
            inside = ((oc[None, :, 0] >= cam[:, None, 0]) & (oc[None, :, 0] <= cam[:, None, 2])
                      & (oc[None, :, 1] >= cam[:, None, 1]) & (oc[None, :, 1] <= cam[:, None, 3]))
        score = np.where(inside, prob, 0.0)
    if score.size == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0), np.zeros(0)
    score = np.where(score >= min_score, score, 0.0)  # gate first: no pair below the threshold
    rows, cols = linear_sum_assignment(score, maximize=True)
    keep = (score[rows, cols] >= min_score) & (score[rows, cols] > 0)
    rows, cols = rows[keep], cols[keep]
    return (np.stack([rows, cols], axis=1).astype(np.int64), score[rows, cols], iou[rows, cols])


@dataclass(frozen=True, slots=True, kw_only=True)
class BoxMatchParams:
    """``rule``: ``iou_gauss`` (IoU × centre probability) or ``centre_in_box``; ``sigma_px``
    the centre probability's σ in pixels; ``min_score`` the match threshold; ``reference``:
    ``centre`` or ``nearest`` (which point of a matched 3D box gives the camera box its
    position); ``model`` the camera model (as in ``project_points``)."""

    rule: str = "iou_gauss"
    sigma_px: float = 50.0
    min_score: float = 0.1
    reference: str = "centre"
    min_depth_m: float = 0.1
    model: str = "auto"

    def __post_init__(self) -> None:
        name = "box_match"
        if self.rule not in MATCH_RULES:
            raise ModuleConfigError(name, "rule",
                                    f"{self.rule!r} is not one of {', '.join(MATCH_RULES)}")
        if self.reference not in REFERENCES:
            raise ModuleConfigError(name, "reference",
                                    f"{self.reference!r} is not one of {', '.join(REFERENCES)}")
        if not (self.sigma_px > 0 and math.isfinite(self.sigma_px)):
            raise ModuleConfigError(name, "sigma_px", f"must be > 0, got {self.sigma_px}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ModuleConfigError(name, "min_score", f"must be in 0..1, got {self.min_score}")


class BoxMatchModule:
    """Inputs ``camera`` (Boxes2D or Detection2DArray), ``objects`` (Boxes3D or
    Detection3DArray: LiDAR detections or ``clusters.boxes``) and ``camera_info``; outputs
    ``matches`` (:class:`~replay.products.BoxMatches`) and ``boxes`` (the camera boxes with the
    matched objects' positions and distances)."""

    name: ClassVar[str] = "box_match"
    inputs: ClassVar[tuple[str, ...]] = ("camera", "objects", "camera_info")
    outputs: ClassVar[tuple[str, ...]] = ("matches", "boxes")
    Params = BoxMatchParams

    def __init__(self, params: BoxMatchParams | None = None) -> None:
        self.params = params or BoxMatchParams()

    def reset(self) -> None:
        """Stateless."""

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        camera_boxes = boxes2d_of(frame.get("camera"))
        objects = boxes3d_of(frame.get("objects"))
        info = frame.get("camera_info")
        if camera_boxes is None or objects is None or info is None:
            return {}
        p = self.params
        camera = camera_model_of(info, model=p.model, source=f"{self.name}: camera_info")
        rot, trans = sensor_to_camera(frame, source_frame=objects.frame_id.lstrip("/"),
                                      camera_frame=camera.frame_id, stamp_ns=objects.stamp_ns,
                                      module=self.name)
        centres = np.asarray(objects.centers_m, dtype=np.float64).reshape(-1, 3)
        corners = box_corners(centres, objects.sizes_m, objects.yaw_rad) @ rot.T + trans
        projected = project_boxes(corners, camera, min_depth_m=p.min_depth_m)
        if p.reference == "nearest":
            origin = -rot.T @ trans  # the camera's origin in the objects' frame
            ref = nearest_box_points(centres, objects.sizes_m, objects.yaw_rad, origin)
        else:
            ref = centres
        ref_cam = ref @ rot.T + trans
        centre_uv, _, _ = camera.project((centres @ rot.T + trans).astype(np.float32),
                                         min_depth_m=p.min_depth_m)
        centre_px = centre_uv.astype(np.float64) if p.rule == "centre_in_box" else None
        pairs, scores, ious = match_boxes(camera_boxes.xyxy, projected, sigma_px=p.sigma_px,
                                          min_score=p.min_score, rule=p.rule,
                                          object_centres_px=centre_px)
        n, m = camera_boxes.xyxy.reshape(-1, 4).shape[0], centres.shape[0]
        positions = np.full((n, 3), np.nan)
        positions[pairs[:, 0]] = ref_cam[pairs[:, 1]]
        boxes = dataclasses.replace(camera_boxes, positions_m=positions,
                                    ranges_m=np.linalg.norm(positions, axis=1))
        matches = BoxMatches(
            stamp_ns=camera_boxes.stamp_ns, frame_id=camera.frame_id, camera=boxes,
            objects=objects, projected_xyxy=projected, objects_in_camera_m=ref_cam, pairs=pairs,
            pair_scores=scores, pair_iou=ious,
            unmatched_camera=np.setdiff1d(np.arange(n), pairs[:, 0]).astype(np.int64),
            unmatched_objects=np.setdiff1d(np.arange(m), pairs[:, 1]).astype(np.int64))
        return {"matches": matches, "boxes": boxes}
