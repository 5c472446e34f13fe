"""Similarity matrices between ground-truth and predicted objects, all in 0..1.

* :func:`iou_2d`: axis-aligned image boxes, with TrackEval's exact ``eps`` handling.
* :func:`iou_bev` / :func:`iou_3d`: oriented boxes (yaw about z, z up), by convex polygon
  clipping in the ground plane (and the height overlap for 3D).
* :func:`center_similarity`: centre distance ``d`` turned into ``max(0, 1 - d / (2 d_match))``
  so that TrackEval's similarity threshold 0.5 means "within ``d_match`` metres" (nuScenes
  matches at 2 m).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError

__all__ = ["SIMILARITIES", "box_corners_bev", "center_similarity", "iou_2d", "iou_3d", "iou_bev"]

F64 = npt.NDArray[np.float64]
EPS = float(np.finfo("float").eps)

SIMILARITIES = ("iou2d", "iou3d", "bev", "center")


def _boxes(a: npt.ArrayLike, width: int, name: str) -> F64:
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, width))
    if arr.ndim != 2 or arr.shape[1] != width:
        raise MetricsError(f"{name}: expected shape (N, {width}), got {arr.shape}")
    return arr


def iou_2d(
    boxes_gt: npt.ArrayLike,
    boxes_pred: npt.ArrayLike,
    *,
    box_format: Literal["xywh", "xyxy"] = "xyxy",
) -> F64:
    """``(G, P)`` IoU of axis-aligned boxes (``x, y, w, h`` or ``x1, y1, x2, y2``)."""
    b1 = _boxes(boxes_gt, 4, "boxes_gt").copy()
    b2 = _boxes(boxes_pred, 4, "boxes_pred").copy()
    if box_format == "xywh":
        b1[:, 2:] += b1[:, :2]
        b2[:, 2:] += b2[:, :2]
    elif box_format != "xyxy":
        raise MetricsError(f"unknown box format {box_format!r}")
    mn = np.minimum(b1[:, np.newaxis, :], b2[np.newaxis, :, :])
    mx = np.maximum(b1[:, np.newaxis, :], b2[np.newaxis, :, :])
    inter = np.maximum(mn[..., 2] - mx[..., 0], 0) * np.maximum(mn[..., 3] - mx[..., 1], 0)
    area1 = (b1[:, 2] - b1[:, 0]) * (b1[:, 3] - b1[:, 1])
    area2 = (b2[:, 2] - b2[:, 0]) * (b2[:, 3] - b2[:, 1])
    union = area1[:, np.newaxis] + area2[np.newaxis, :] - inter
    inter[area1 <= 0 + EPS, :] = 0
    inter[:, area2 <= 0 + EPS] = 0
    inter[union <= 0 + EPS] = 0
    union[union <= 0 + EPS] = 1
    return np.asarray(inter / union, dtype=np.float64)


def box_corners_bev(centers_xy: F64, lengths: F64, widths: F64, yaw_rad: F64) -> F64:
    """``(N, 4, 2)`` ground-plane corners, counter-clockwise, of boxes yawed about z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * 0.5
    local = half[np.newaxis] * np.stack([lengths, widths], axis=1)[:, np.newaxis, :]
    x = local[..., 0] * c[:, None] - local[..., 1] * s[:, None] + centers_xy[:, 0:1]
    y = local[..., 0] * s[:, None] + local[..., 1] * c[:, None] + centers_xy[:, 1:2]
    return np.stack([x, y], axis=-1)


def _clip(
    subject: list[tuple[float, float]], a: tuple[float, float], b: tuple[float, float]
) -> list[tuple[float, float]]:
    """Sutherland–Hodgman: the part of polygon ``subject`` left of the directed edge a→b."""
    out: list[tuple[float, float]] = []
    ax, ay = a
    ex, ey = b[0] - ax, b[1] - ay
    n = len(subject)
    for i in range(n):
        px, py = subject[i]
        qx, qy = subject[(i + 1) % n]
        dp = ex * (py - ay) - ey * (px - ax)
        dq = ex * (qy - ay) - ey * (qx - ax)
        if dp >= 0:
            out.append((px, py))
        if (dp >= 0) != (dq >= 0):
            r = dp / (dp - dq)
            out.append((px + r * (qx - px), py + r * (qy - py)))
    return out


def _polygon_area(poly: list[tuple[float, float]]) -> float:
    area = 0.0
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        area += x1 * y2 - x2 * y1
    return abs(area) * 0.5


def _bev_intersections(gt: F64, pred: F64) -> tuple[F64, F64, F64]:
    """Ground-plane intersection areas ``(G, P)`` and the two footprint areas.

    Rows are ``x, y, z, l, w, h, yaw`` (centre, z up).
    """
    cg = box_corners_bev(gt[:, :2], gt[:, 3], gt[:, 4], gt[:, 6])
    cp = box_corners_bev(pred[:, :2], pred[:, 3], pred[:, 4], pred[:, 6])
    rg = 0.5 * np.hypot(gt[:, 3], gt[:, 4])
    rp = 0.5 * np.hypot(pred[:, 3], pred[:, 4])
    dist = np.hypot(gt[:, None, 0] - pred[None, :, 0], gt[:, None, 1] - pred[None, :, 1])
    inter = np.zeros((gt.shape[0], pred.shape[0]))
    for i, j in zip(*np.nonzero(dist < rg[:, None] + rp[None, :]), strict=True):
        poly: list[tuple[float, float]] = [(float(x), float(y)) for x, y in cp[j]]
        corners = cg[i]
        for k in range(4):
            if not poly:
                break
            a = (float(corners[k, 0]), float(corners[k, 1]))
            b = (float(corners[(k + 1) % 4, 0]), float(corners[(k + 1) % 4, 1]))
            poly = _clip(poly, a, b)
        inter[i, j] = _polygon_area(poly) if len(poly) >= 3 else 0.0
    return inter, gt[:, 3] * gt[:, 4], pred[:, 3] * pred[:, 4]


def _safe_ratio(inter: F64, union: F64) -> F64:
    out = np.zeros_like(inter)
    ok = union > EPS
    out[ok] = inter[ok] / union[ok]
    return np.clip(out, 0.0, 1.0)


def iou_bev(boxes_gt: npt.ArrayLike, boxes_pred: npt.ArrayLike) -> F64:
    """``(G, P)`` bird's-eye-view IoU of oriented boxes ``(N, 7)``: x, y, z, l, w, h, yaw."""
    gt = _boxes(boxes_gt, 7, "boxes_gt")
    pred = _boxes(boxes_pred, 7, "boxes_pred")
    inter, a1, a2 = _bev_intersections(gt, pred)
    return _safe_ratio(inter, a1[:, None] + a2[None, :] - inter)


def iou_3d(boxes_gt: npt.ArrayLike, boxes_pred: npt.ArrayLike) -> F64:
    """``(G, P)`` 3D IoU of boxes ``(N, 7)``: centre x, y, z, size l, w, h, yaw about z."""
    gt = _boxes(boxes_gt, 7, "boxes_gt")
    pred = _boxes(boxes_pred, 7, "boxes_pred")
    inter, a1, a2 = _bev_intersections(gt, pred)
    top = np.minimum(gt[:, None, 2] + gt[:, None, 5] / 2, pred[None, :, 2] + pred[None, :, 5] / 2)
    bottom = np.maximum(
        gt[:, None, 2] - gt[:, None, 5] / 2, pred[None, :, 2] - pred[None, :, 5] / 2
    )
    inter3 = inter * np.maximum(top - bottom, 0.0)
    v1 = a1 * gt[:, 5]
    v2 = a2 * pred[:, 5]
    return _safe_ratio(inter3, v1[:, None] + v2[None, :] - inter3)


def center_similarity(
    centers_gt: npt.ArrayLike, centers_pred: npt.ArrayLike, *, match_distance_m: float = 2.0
) -> F64:
    """``max(0, 1 - d / (2 match_distance_m))``: 0.5 exactly at ``match_distance_m``.

    Centres are ``(N, 2)`` or ``(N, 3)`` metres (TrackEval's euclidean similarity with
    ``zero_distance = 2 match_distance_m``).
    """
    if match_distance_m <= 0:
        raise MetricsError(f"match distance must be positive, got {match_distance_m}")
    g = np.asarray(centers_gt, dtype=np.float64)
    p = np.asarray(centers_pred, dtype=np.float64)
    if g.size == 0 or p.size == 0:
        return np.zeros((g.shape[0] if g.ndim == 2 else 0, p.shape[0] if p.ndim == 2 else 0))
    if g.ndim != 2 or p.ndim != 2 or g.shape[1] != p.shape[1]:
        raise MetricsError(f"centres must be (N, D) with the same D, got {g.shape} and {p.shape}")
    dist = np.linalg.norm(g[:, None, :] - p[None, :, :], axis=2)
    return np.asarray(np.maximum(0.0, 1.0 - dist / (2.0 * match_distance_m)), dtype=np.float64)
