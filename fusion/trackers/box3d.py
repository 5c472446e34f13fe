"""Oriented 3D box geometry for the 3D tracker, vectorised over all pairs: AB3DMOT's 3D IoU and
GIoU (``AB3DMOT_libs/dist_metrics.py``: bird's-eye intersection by Sutherland–Hodgman clipping,
the enclosing convex hull, height overlap) and the centre distance.

Boxes are ``(N, 7)`` ``x, y, z, l, w, h, yaw`` with z up, ``z`` the centre, ``yaw`` about z.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["bev_corners", "centre_distance", "giou_3d", "iou_3d"]

F64 = npt.NDArray[np.float64]
EPS = 1e-9


def bev_corners(boxes: F64) -> F64:
    """``(N, 4, 2)`` bird's-eye corners, counter-clockwise."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    dx = np.array([0.5, -0.5, -0.5, 0.5])[np.newaxis, :] * boxes[:, 3:4]
    dy = np.array([0.5, 0.5, -0.5, -0.5])[np.newaxis, :] * boxes[:, 4:5]
    x = boxes[:, 0:1] + c[:, np.newaxis] * dx - s[:, np.newaxis] * dy
    y = boxes[:, 1:2] + s[:, np.newaxis] * dx + c[:, np.newaxis] * dy
    return np.stack([x, y], axis=2)


def _cross(o: F64, a: F64, b: F64) -> F64:
    return np.asarray((a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1])
                      - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0]), dtype=np.float64)


def _clip_area(subject: F64, clip: F64) -> F64:
    """Area of the intersection of convex counter-clockwise quadrilaterals, pair by pair
    (``(P, 4, 2)`` each): the convex hull of the corners of each inside the other and of the
    edges' crossings — the polygon AB3DMOT's ``polygon_clip`` builds, whose hull area it takes."""
    with np.errstate(divide="ignore", invalid="ignore"):
        pts_a, in_a = _inside(subject, clip)
        pts_b, in_b = _inside(clip, subject)
        p1 = subject[:, :, np.newaxis, :]
        r = np.roll(subject, -1, axis=1)[:, :, np.newaxis, :] - p1
        q = clip[:, np.newaxis, :, :]
        sv = np.roll(clip, -1, axis=1)[:, np.newaxis, :, :] - q
        denom = r[..., 0] * sv[..., 1] - r[..., 1] * sv[..., 0]
        qp = q - p1
        t = (qp[..., 0] * sv[..., 1] - qp[..., 1] * sv[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
        hit = (np.abs(denom) > EPS) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        cross_pts = (p1 + t[..., np.newaxis] * r).reshape(-1, 16, 2)
    points = np.concatenate([pts_a, pts_b, np.nan_to_num(cross_pts)], axis=1)
    valid = np.concatenate([in_a, in_b, hit.reshape(-1, 16)], axis=1)
    return _convex_area(points, valid)


def _convex_area(points: F64, valid: npt.NDArray[np.bool_]) -> F64:
    """Area of the convex polygon whose vertices are the valid points (in any order, repeats
    allowed): sorted by angle about their centroid, then the shoelace formula."""
    count = valid.sum(axis=1)
    w = valid / np.maximum(count, 1)[:, np.newaxis]
    centre = np.einsum("pk,pkd->pd", w, points)
    d = points - centre[:, np.newaxis, :]
    angle = np.where(valid, np.arctan2(d[..., 1], d[..., 0]), np.inf)
    order = np.argsort(angle, axis=1)
    pts = np.take_along_axis(points, order[:, :, np.newaxis], axis=1)
    ok = np.take_along_axis(valid, order, axis=1)
    pts = np.where(ok[:, :, np.newaxis], pts, pts[:, :1, :])
    nxt = np.roll(pts, -1, axis=1)
    area = 0.5 * np.abs(np.sum(pts[..., 0] * nxt[..., 1] - pts[..., 1] * nxt[..., 0], axis=1))
    return np.asarray(np.where(count >= 3, area, 0.0), dtype=np.float64)


def _inside(points: F64, poly: F64) -> tuple[F64, npt.NDArray[np.bool_]]:
    """Which corners of ``points`` lie in (or on) the convex counter-clockwise ``poly``."""
    a = poly[:, np.newaxis, :, :]
    b = np.roll(poly, -1, axis=1)[:, np.newaxis, :, :]
    pt = points[:, :, np.newaxis, :]
    cr = (b[..., 0] - a[..., 0]) * (pt[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        pt[..., 0] - a[..., 0])
    return points, np.all(cr >= -1e-9, axis=2)


def _hull_area(points: F64, valid: npt.NDArray[np.bool_] | None = None) -> F64:
    """Area of the convex hull of each set of points (``(P, K, 2)``, ``valid`` ``(P, K)``): the
    sum over hull edges ``i → j`` (every other point on their left, none strictly between) of
    ``cross(p_i, p_j) / 2``."""
    n = points.shape[1]
    use = np.ones(points.shape[:2], bool) if valid is None else valid
    diff = points[:, :, np.newaxis, :] - points[:, np.newaxis, :, :]
    dist2 = np.sum(diff**2, axis=-1)
    lower = np.tril(np.ones((n, n), bool), -1)
    # a copy of an earlier valid point, or not a point at all
    dup = np.any((dist2 < EPS) & lower[np.newaxis] & use[:, np.newaxis, :], axis=2) | ~use
    pi = points[:, :, np.newaxis, np.newaxis, :]
    pj = points[:, np.newaxis, :, np.newaxis, :]
    pk = points[:, np.newaxis, np.newaxis, :, :]
    cr = _cross(pi, pj, pk)  # (P, i, j, k)
    e = pj - pi
    dot = np.sum((pk - pi) * e, axis=-1)
    len2 = np.sum(e * e, axis=-1)
    scale = EPS * np.maximum(1.0, len2)
    other = ~dup[:, np.newaxis, np.newaxis, :]
    left = np.all(~other | (cr >= -scale), axis=3)
    between = np.any(other & (np.abs(cr) <= scale) & (dot > scale) & (dot < len2 - scale), axis=3)
    ok = left & ~between & ~dup[:, :, np.newaxis] & ~dup[:, np.newaxis, :]
    ok &= ~np.eye(n, dtype=bool)[np.newaxis]
    crosses = (points[:, :, np.newaxis, 0] * points[:, np.newaxis, :, 1]
               - points[:, :, np.newaxis, 1] * points[:, np.newaxis, :, 0])
    return np.asarray(np.abs(0.5 * np.sum(np.where(ok, crosses, 0.0), axis=(1, 2))),
                      dtype=np.float64)


def _pairs(a: F64, b: F64) -> tuple[F64, F64, F64, F64, F64]:
    """Intersection and union parts of every pair: ``I_2D, C_2D (corners), overlap height,
    union height, volumes``, each ``(N*M,)``."""
    n, m = a.shape[0], b.shape[0]
    ca = np.repeat(bev_corners(a), m, axis=0)
    cb = np.tile(bev_corners(b), (n, 1, 1))
    inter = _clip_area(ca, cb)
    za = np.repeat(a[:, 2], m)
    ha = np.repeat(a[:, 5], m)
    zb = np.tile(b[:, 2], n)
    hb = np.tile(b[:, 5], n)
    top = np.minimum(za + ha / 2, zb + hb / 2)
    bottom = np.maximum(za - ha / 2, zb - hb / 2)
    overlap = np.maximum(0.0, top - bottom)
    span = np.maximum(0.0, np.maximum(za + ha / 2, zb + hb / 2)
                      - np.minimum(za - ha / 2, zb - hb / 2))
    vol = np.repeat(np.prod(a[:, 3:6], axis=1), m) + np.tile(np.prod(b[:, 3:6], axis=1), n)
    return inter, np.concatenate([ca, cb], axis=1), overlap, span, vol


def iou_3d(a: F64, b: F64) -> F64:
    """``(N, M)`` 3D IoU (AB3DMOT ``iou(..., 'iou_3d')``)."""
    n, m = a.shape[0], b.shape[0]
    if n == 0 or m == 0:
        return np.zeros((n, m))
    inter, _, overlap, _, vol = _pairs(a, b)
    i3 = inter * overlap
    return np.asarray((i3 / (vol - i3)).reshape(n, m), dtype=np.float64)


def giou_3d(a: F64, b: F64) -> F64:
    """``(N, M)`` 3D GIoU (AB3DMOT ``iou(..., 'giou_3d')``), in ``[-1, 1]``."""
    n, m = a.shape[0], b.shape[0]
    if n == 0 or m == 0:
        return np.zeros((n, m))
    inter, corners, overlap, span, vol = _pairs(a, b)
    i3 = inter * overlap
    u3 = vol - i3
    c3 = _hull_area(corners) * span
    return np.asarray((i3 / u3 - (c3 - u3) / c3).reshape(n, m), dtype=np.float64)


def centre_distance(a: F64, b: F64) -> F64:
    """``(N, M)`` distance between box centres, metres."""
    d = a[:, np.newaxis, :3] - b[np.newaxis, :, :3]
    return np.asarray(np.sqrt(np.sum(d * d, axis=-1)), dtype=np.float64)
