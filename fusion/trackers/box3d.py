"""Oriented 3D box geometry for the 3D tracker, vectorised over all pairs: AB3DMOT's 3D IoU and
GIoU (``AB3DMOT_libs/dist_metrics.py``: bird's-eye intersection by Sutherland–Hodgman clipping,
the enclosing convex hull, height overlap) and the centre distance.

Boxes are ``(N, 7)`` ``x, y, z, l, w, h, yaw`` with z up, ``z`` the centre, ``yaw`` about z.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["bev_corners", "centre_distance", "giou_3d", "giou_pairs", "iou_3d"]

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


_NEXT = np.array([1, 2, 3, 0])
"""Each corner's successor (counter-clockwise)."""


def _clip_area(subject: F64, clip: F64) -> F64:
    """Area of the intersection of convex counter-clockwise quadrilaterals, pair by pair
    (``(P, 4, 2)`` each): the convex hull of the corners of each inside the other and of the
    edges' crossings — the polygon AB3DMOT's ``polygon_clip`` builds, whose hull area it takes."""
    with np.errstate(divide="ignore", invalid="ignore"):
        n = subject.shape[0]
        inside = _inside(np.concatenate([subject, clip]), np.concatenate([clip, subject]))
        in_a, in_b = inside[:n], inside[n:]
        p1 = subject[:, :, np.newaxis, :]
        r = subject[:, _NEXT, np.newaxis, :] - p1
        q = clip[:, np.newaxis, :, :]
        sv = clip[:, np.newaxis, _NEXT, :] - q
        rx, ry, svx, svy = r[..., 0], r[..., 1], sv[..., 0], sv[..., 1]
        denom = rx * svy - ry * svx
        qp = q - p1
        qx, qy = qp[..., 0], qp[..., 1]
        t = (qx * svy - qy * svx) / denom
        u = (qx * ry - qy * rx) / denom
        hit = (np.abs(denom) > EPS) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        cross_pts = (p1 + t[..., np.newaxis] * r).reshape(-1, 16, 2)
    hit = hit.reshape(-1, 16)
    # the crossings that are not points (parallel edges: NaN, inf) weigh 0 in the centroid
    points = np.concatenate([subject, clip, np.where(hit[..., np.newaxis], cross_pts, 0.0)],
                            axis=1)
    valid = np.concatenate([in_a, in_b, hit], axis=1)
    return _convex_area(points, valid)


_ROLL_24 = np.r_[np.arange(1, 24), 0]


def _convex_area(points: F64, valid: npt.NDArray[np.bool_]) -> F64:
    """Area of the convex polygon whose vertices are the valid points (in any order, repeats
    allowed): sorted by angle about their centroid, then the shoelace formula."""
    count = valid.sum(axis=1)
    w = valid / np.maximum(count, 1)[:, np.newaxis]
    centre = np.einsum("pk,pkd->pd", w, points)
    d = points - centre[:, np.newaxis, :]
    angle = np.where(valid, np.arctan2(d[..., 1], d[..., 0]), np.inf)
    order = np.argsort(angle, axis=1)
    rows = np.arange(points.shape[0])[:, np.newaxis]
    pts = points[rows, order]
    ok = valid[rows, order]
    pts = np.where(ok[:, :, np.newaxis], pts, pts[:, :1, :])
    nxt = pts[:, _roll(pts.shape[1]), :]
    area = 0.5 * np.abs(np.sum(pts[..., 0] * nxt[..., 1] - pts[..., 1] * nxt[..., 0], axis=1))
    return np.asarray(np.where(count >= 3, area, 0.0), dtype=np.float64)


def _roll(n: int) -> npt.NDArray[np.int64]:
    return _ROLL_24 if n == 24 else np.asarray(np.r_[np.arange(1, n), 0], np.int64)


def _inside(points: F64, poly: F64) -> npt.NDArray[np.bool_]:
    """Which corners of ``points`` lie in (or on) the convex counter-clockwise ``poly``."""
    a = poly[:, np.newaxis, :, :]
    e = poly[:, np.newaxis, _NEXT, :] - a
    pt = points[:, :, np.newaxis, :] - a
    cr = e[..., 0] * pt[..., 1] - e[..., 1] * pt[..., 0]
    return np.asarray(np.all(cr >= -1e-9, axis=2))


def _hull_candidates() -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64],
                                 npt.NDArray[np.int64]]:
    """The edges ``i → j`` that can bound the hull of two boxes' corners (``0..3`` the first
    box's, ``4..7`` the second's, each counter-clockwise), and the corners each must have on its
    left: a box's own edge, the other box's four corners; an edge from a corner of one box to a
    corner of the other, the two neighbours of each end.

    The other tests of "every point on the left" pass or fail with these: a diagonal or a
    clockwise edge of a box has a corner of that box on its right by the box's area, a box's
    own edge has its other two corners on its left by as much, and a line through a corner with
    both neighbours on its left has the opposite corner (their sum less the corner) there too —
    each by a margin of the box's size, far beyond the test's tolerance (boxes have positive
    sizes)."""
    nxt = [1, 2, 3, 0, 5, 6, 7, 4]
    prv = [3, 0, 1, 2, 7, 4, 5, 6]
    own = [(k, nxt[k]) for k in range(8)]
    edges = own + [(i, j) for i in range(4) for j in range(4, 8)]
    edges += [(j, i) for i in range(4) for j in range(4, 8)]
    checks = [[4, 5, 6, 7] if i < 4 else [0, 1, 2, 3] for i, _ in own]
    checks += [[prv[i], nxt[i], prv[j], nxt[j]] for i, j in edges[8:]]
    i, j = np.array(edges).T
    return i.astype(np.int64), j.astype(np.int64), np.array(checks, np.int64)


_CI, _CJ, _CK = _hull_candidates()
_LOWER = np.tril(np.ones((8, 8), bool), -1)


def _hull_area(points: F64) -> F64:
    """Area of the convex hull of two boxes' corners (``(P, 8, 2)``, see
    :func:`_hull_candidates`): the sum over hull edges ``i → j`` (every other point on their
    left, none strictly between) of ``cross(p_i, p_j) / 2``; a point equal to an earlier one
    counts once. The sum runs over an ``8 × 8`` table of the edges, in its order."""
    n = points.shape[0]
    ci, cj, ck = _CI, _CJ, _CK
    f = points[:, np.newaxis, :, :] - points[:, :, np.newaxis, :]  # (P, 8, 8, 2): p_k - p_i
    fx, fy = f[..., 0], f[..., 1]
    dup = np.any((fx * fx + fy * fy < EPS) & _LOWER, axis=2)
    ex, ey = fx[:, ci, cj], fy[:, ci, cj]  # (P, E): p_j - p_i
    len2 = ex * ex + ey * ey
    scale = EPS * np.maximum(1.0, len2)
    ck_rows = ci[:, np.newaxis]
    cr = ex[..., np.newaxis] * fy[:, ck_rows, ck] - ey[..., np.newaxis] * fx[:, ck_rows, ck]
    left = np.all((cr >= -scale[..., np.newaxis]) | dup[:, ck], axis=2)
    ok = left & ~dup[:, ci] & ~dup[:, cj]
    p, c = np.nonzero(ok)
    if p.size:
        dx, dy = fx[p, ci[c]], fy[p, ci[c]]  # (K, 8): p_k - p_i of the edges that pass
        ux, uy = ex[p, c][:, np.newaxis], ey[p, c][:, np.newaxis]
        s = scale[p, c][:, np.newaxis]
        near = (np.abs(ux * dy - uy * dx) <= s) & ~dup[p]
        near[np.arange(p.size), ci[c]] = False  # the edge's own ends are never between
        near[np.arange(p.size), cj[c]] = False
        if near.any():
            dot = dx * ux + dy * uy
            between = np.any(near & (dot > s) & (dot < len2[p, c][:, np.newaxis] - s), axis=1)
            ok[p[between], c[between]] = False
    x, y = points[:, ci, 0], points[:, ci, 1]
    xj, yj = points[:, cj, 0], points[:, cj, 1]
    table = np.zeros((n, 8, 8))
    table[:, ci, cj] = np.where(ok, x * yj - y * xj, 0.0)
    return np.asarray(np.abs(0.5 * np.sum(table, axis=(1, 2))), dtype=np.float64)


def _pairs(a: F64, b: F64) -> tuple[F64, F64, F64, F64, F64]:
    """Intersection and union parts of the pairs ``(a[i], b[i])``: ``I_2D, C_2D (corners),
    overlap height, union height, volumes``, each ``(P,)``."""
    corners = bev_corners(np.concatenate([a, b]))
    ca, cb = corners[: a.shape[0]], corners[a.shape[0] :]
    inter = np.zeros(a.shape[0])
    near = _near(a, b)
    if near.any():  # apart, nothing of one box is in the other: the clip's area is 0 exactly
        inter[near] = _clip_area(ca[near], cb[near])
    za, ha, zb, hb = a[:, 2], a[:, 5], b[:, 2], b[:, 5]
    top_a, top_b, bot_a, bot_b = za + ha / 2, zb + hb / 2, za - ha / 2, zb - hb / 2
    overlap = np.maximum(0.0, np.minimum(top_a, top_b) - np.maximum(bot_a, bot_b))
    span = np.maximum(0.0, np.maximum(top_a, top_b) - np.minimum(bot_a, bot_b))
    vol = np.prod(a[:, 3:6], axis=1) + np.prod(b[:, 3:6], axis=1)
    return inter, np.concatenate([ca, cb], axis=1), overlap, span, vol


def _near(a: F64, b: F64) -> npt.NDArray[np.bool_]:
    """Pairs whose bird's-eye circumcircles meet (with a margin far above rounding)."""
    reach = np.hypot(a[:, 3], a[:, 4]) + np.hypot(b[:, 3], b[:, 4])  # twice the radii
    gap = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
    return np.asarray(gap <= reach * (0.5 + 1e-6) + 1e-6)


def _all_pairs(a: F64, b: F64) -> tuple[F64, F64]:
    """Every pair of a row of ``a`` and a row of ``b``, row-major (``a`` the rows)."""
    n, m = a.shape[0], b.shape[0]
    return np.repeat(a, m, axis=0), np.tile(b, (n, 1))


def iou_3d(a: F64, b: F64) -> F64:
    """``(N, M)`` 3D IoU (AB3DMOT ``iou(..., 'iou_3d')``)."""
    n, m = a.shape[0], b.shape[0]
    if n == 0 or m == 0:
        return np.zeros((n, m))
    inter, _, overlap, _, vol = _pairs(*_all_pairs(a, b))
    i3 = inter * overlap
    return np.asarray((i3 / (vol - i3)).reshape(n, m), dtype=np.float64)


def giou_3d(a: F64, b: F64) -> F64:
    """``(N, M)`` 3D GIoU (AB3DMOT ``iou(..., 'giou_3d')``), in ``[-1, 1]``."""
    n, m = a.shape[0], b.shape[0]
    if n == 0 or m == 0:
        return np.zeros((n, m))
    return giou_pairs(*_all_pairs(a, b)).reshape(n, m)


def giou_pairs(a: F64, b: F64) -> F64:
    """``(P,)`` 3D GIoU of the pairs ``(a[i], b[i])`` (the entries of :func:`giou_3d`, the
    same numbers whichever pairs are computed together)."""
    if a.shape[0] == 0:
        return np.zeros(0)
    inter, corners, overlap, span, vol = _pairs(a, b)
    i3 = inter * overlap
    u3 = vol - i3
    c3 = _hull_area(corners) * span
    return np.asarray(i3 / u3 - (c3 - u3) / c3, dtype=np.float64)


def centre_distance(a: F64, b: F64) -> F64:
    """``(N, M)`` distance between box centres, metres."""
    d = a[:, np.newaxis, :3] - b[np.newaxis, :, :3]
    return np.asarray(np.sqrt(np.sum(d * d, axis=-1)), dtype=np.float64)
