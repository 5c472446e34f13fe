"""The board in a LiDAR or depth-camera cloud: the plate found as a planar segment of the board's
size (range-image segmentation, then RANSAC), the hole edges where scan lines (LiDAR rings,
depth-image rows) break inside it, and the four centres fitted in the plane with the known radius
and spacing.

* **Segments.** Points are neighbours along a scan line (consecutive samples) and across lines
  (the nearest sample of the next line up) when their ranges differ by less than
  ``jump_m + jump_ratio · range``; connected components of that graph are the candidate objects.
  A component is kept when it is planar and of the plate's size; RANSAC then fits its plane.
* **Ray projection.** A LiDAR or depth camera measures directions exactly and ranges with noise,
  so every plate point is moved along its ray onto the fitted plane: the in-plane positions keep
  only the (tiny) plane error, not the range noise.
* **Hole crossings.** A hole crossed by a scan line leaves a gap of ``k`` missing samples between
  two plate points; each edge lies half a sample step beyond its last plate point (the unbiased
  estimate of an edge uniformly placed inside the step).
* **Pattern fit.** The four centres (pattern centre and in-plane rotation) minimise the edges'
  distances to the circles of the known radius, with plate points that would fall inside a hole
  pushing it away (one-sided residuals); started from votes of the chords' midpoints, refined by
  iteratively reweighted Gauss–Newton (Huber weights). Everything is vectorised numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fusion.calibration.geometry import BOARD, Board
from fusion.errors import ModuleConfigError

__all__ = ["CloudDetection", "CloudParams", "detect_board_in_cloud", "hole_circles"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True, kw_only=True)
class CloudParams:
    """Parameters of the cloud board detector (metres unless named otherwise)."""

    threshold_m: float = 0.03
    """Plane inlier distance (about 3σ of the sensor's range noise)."""
    min_range_m: float = 0.3
    max_range_m: float = 15.0
    jump_m: float = 0.1
    jump_ratio: float = 0.03
    """Neighbours belong to one segment when their ranges differ by less than
    ``jump_m + jump_ratio · range``."""
    min_points: int = 30
    """Fewest points of a plate segment."""
    gap_steps: float = 1.5
    """A scan line breaks where consecutive plate samples are more than this many steps apart."""
    max_residual_m: float = 0.015
    """Largest median distance of the hole edges to the fitted circles."""
    min_crossings: int = 3
    """Fewest hole crossings (scan-line gaps) for a detection."""
    min_holes: int = 2
    """Fewest distinct holes crossed."""
    ransac_iterations: int = 120
    roi_m: tuple[float, float, float, float, float, float] | None = None
    """``(x_min, x_max, y_min, y_max, z_min, z_max)`` in the sensor frame; ``None``: all."""
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("threshold_m", "max_range_m", "jump_m", "gap_steps", "max_residual_m"):
            if not getattr(self, name) > 0:
                raise ModuleConfigError("board_cloud", name, f"must be > 0, got "
                                        f"{getattr(self, name)!r}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ModuleConfigError("board_cloud", "min_range_m",
                                    "needs 0 ≤ min_range_m < max_range_m")
        if self.roi_m is not None and len(self.roi_m) != 6:
            raise ModuleConfigError("board_cloud", "roi_m", "must be 6 numbers (x_min, x_max, "
                                    "y_min, y_max, z_min, z_max)")


@dataclass(frozen=True, slots=True, kw_only=True)
class CloudDetection:
    centres: F64 | None
    """``(4, 3)`` TL, TR, BL, BR in the cloud's frame, or ``None`` (see ``reason``)."""
    reason: str = ""
    normal: F64 | None = None
    """The plate's unit normal, pointing towards the sensor."""
    edges: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    """``(M, 3)`` the hole-edge points used."""
    plate: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    """``(P, 3)`` the plate's points, moved along their rays onto the plane."""
    residual_m: float = math.nan
    """Median distance of the edges to the fitted circles."""
    crossings: int = 0
    holes: int = 0


def hole_circles(centres: F64, normal: F64, radius_m: float, n: int = 33) -> F64:
    """``(4, n, 3)`` closed polylines of the four holes (for display)."""
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    t = np.linspace(0.0, 2 * math.pi, n)
    ring = radius_m * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    out: F64 = centres[:, None, :] + ring[None]
    return out


# -- segmentation -----------------------------------------------------------------------------


def _segments(pts: F64, rng_m: F64, line_rank: I64, order: F64, step: float,
              params: CloudParams) -> I64:
    """Connected components of the range-image neighbour graph (labels per point)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(pts)
    span = float(order.max() - order.min()) + 10 * step
    key = line_rank * span + (order - order.min())
    srt = np.argsort(key, kind="stable")
    k_sorted = key[srt]
    jump = params.jump_m + params.jump_ratio * rng_m
    # along a line: consecutive samples (a dropped one bridged)
    a, b = srt[:-1], srt[1:]
    ok = ((line_rank[a] == line_rank[b]) & (np.diff(k_sorted) <= 2.5 * step)
          & (np.abs(rng_m[a] - rng_m[b]) < jump[a]))
    rows, cols = [a[ok]], [b[ok]]
    # across lines: the nearest sample of the next line up
    query = key + span
    j = np.clip(np.searchsorted(k_sorted, query), 1, n - 1)
    left, right = srt[j - 1], srt[j]
    pick = np.where(np.abs(key[left] - query) < np.abs(key[right] - query), left, right)
    ok = ((line_rank[pick] == line_rank + 1) & (np.abs(key[pick] - query) <= 1.5 * step)
          & (np.abs(rng_m - rng_m[pick]) < 2 * jump))
    rows.append(np.flatnonzero(ok))
    cols.append(pick[ok])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n))
    _count, labels = connected_components(graph, directed=False)
    return np.asarray(labels, dtype=np.int64)


def _plane(pts: F64, rng: np.random.Generator, threshold: float, iterations: int) \
        -> tuple[F64, float] | None:
    """RANSAC plane ``n·x + d = 0`` (least-squares refit on the inliers)."""
    n = len(pts)
    idx = rng.integers(0, n, (iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-6
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    ds = -np.einsum("ij,ij->i", normals, a[good])
    sample = pts if n <= 800 else pts[rng.choice(n, 800, replace=False)]
    counts = (np.abs(sample @ normals.T + ds) < threshold).sum(axis=0)
    k = int(np.argmax(counts))
    normal, d = normals[k], float(ds[k])
    for _ in range(2):
        inl = pts[np.abs(pts @ normal + d) < threshold]
        if len(inl) < 3:
            return None
        centroid = inl.mean(axis=0)
        normal = np.linalg.svd(inl - centroid, full_matrices=False)[2][2]
        d = -float(normal @ centroid)
    return normal, d


# -- the hole pattern ---------------------------------------------------------------------------


def _offsets(board: Board) -> F64:
    h = board.spacing_m / 2
    return np.array([[-h, h], [h, h], [-h, -h], [h, -h]])


@dataclass(frozen=True, slots=True, kw_only=True)
class _FitData:
    """What the pattern fit sees, in the plate's (right, up) coordinates."""

    edges: F64
    """``(E, 2)`` hole edges (two-sided: on a circle)."""
    plate: F64
    """``(P, 2)`` plate points around the holes (one-sided: outside every hole)."""
    rim: F64
    """``(R, 2)`` points of the top and bottom lines (one-sided: inside the outline)."""
    ends: F64
    """``(Q, 2)`` the plate's left/right edges where scan lines leave it (two-sided)."""
    beyond: F64
    """``(V, 2)`` where the lines just above and below the plate run (one-sided: outside)."""


def _residuals(xs: F64, data: _FitData, board: Board) -> F64:
    """Residuals ``(C, M)`` of pattern hypotheses ``xs`` ``(C, 3)`` (centre u, v; rotation)."""
    r = board.hole_radius_m
    c, s = np.cos(xs[:, 2]), np.sin(xs[:, 2])
    rot = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # row-vector form
    centres = xs[:, None, :2] + np.einsum("kj,cji->cki", _offsets(board), rot)  # (C, 4, 2)
    d = data.edges[None, :, None, :] - centres[:, None]
    d_e = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
    k = np.argmin(np.abs(d_e - r), axis=2)
    parts = [np.take_along_axis(d_e, k[..., None], axis=2)[..., 0] - r]
    d = data.plate[None, :, None, :] - centres[:, None]
    d_p = np.sqrt((d[..., 0] ** 2 + d[..., 1] ** 2).min(axis=2))
    parts.append(np.minimum(d_p - r, 0.0))
    if board.pattern_offset_m is not None:
        off = np.asarray(board.pattern_offset_m, dtype=np.float64)
        plate_centre = xs[:, :2] - off @ rot  # (C, 2)
        hw, hh = board.width_m / 2, board.height_m / 2

        def local(pts: F64) -> tuple[F64, F64]:
            d = pts[None] - plate_centre[:, None]
            return (np.abs(d[..., 0] * c[:, None] + d[..., 1] * s[:, None]),
                    np.abs(-d[..., 0] * s[:, None] + d[..., 1] * c[:, None]))

        qx, qy = local(data.rim)
        parts.append(np.maximum(np.maximum(qx - hw, qy - hh), 0.0))
        qx, qy = local(data.ends)
        parts.append(np.maximum(qx - hw, qy - hh))
        qx, qy = local(data.beyond)
        parts.append(np.maximum(np.minimum(hw - qx, hh - qy), 0.0))
    out: F64 = np.concatenate(parts, axis=1)
    return out


def _cost(xs: F64, data: _FitData, board: Board, tau: float = 0.02) -> F64:
    """Truncated least-squares cost of hypotheses ``(C, 3)``."""
    out: F64 = (np.minimum(np.abs(_residuals(xs, data, board)), tau) ** 2).sum(axis=1)
    return out


def _refine(x: F64, data: _FitData, board: Board, huber: float) -> F64:
    """Iteratively reweighted Gauss–Newton on (u0, v0, θ), the Jacobian by central differences
    (one batched residual call per iteration)."""
    h = 1e-6
    probe = np.vstack([np.zeros(3), np.repeat(np.eye(3), 2, axis=0) * np.tile([h, -h], 3)[:,
                                                                                       None]])
    for _ in range(12):
        res_all = _residuals(x[None] + probe, data, board)
        res = res_all[0]
        jac = ((res_all[1::2] - res_all[2::2]) / (2 * h)).T
        w = np.where(np.abs(res) <= huber, 1.0, huber / np.maximum(np.abs(res), 1e-12))
        jw = jac * w[:, None]
        try:
            delta = np.linalg.solve(jw.T @ jac + 1e-9 * np.eye(3), -(jw.T @ res))
        except np.linalg.LinAlgError:
            break
        x = x + np.clip(delta, -0.05, 0.05)
        if float(np.max(np.abs(delta))) < 1e-7:
            break
    return x


def _gaps(line_rank: I64, order: F64, uv: F64, step: float, gap_steps: float, r: float) \
        -> tuple[F64, F64]:
    """Edge pairs ``(G, 2)`` ×2 of every break of a scan line inside the plate."""
    srt = np.lexsort((order, line_rank))
    a, b = srt[:-1], srt[1:]
    dk = order[b] - order[a]
    sel = (line_rank[a] == line_rank[b]) & (dk > gap_steps * step)
    a, b, dk = a[sel], b[sel], dk[sel]
    steps = np.maximum(np.rint(dk / step), 2.0)
    frac = (0.5 / steps)[:, None]
    e1 = uv[a] + (uv[b] - uv[a]) * frac
    e2 = uv[b] - (uv[b] - uv[a]) * frac
    keep = np.linalg.norm(e2 - e1, axis=1) < 2.3 * r
    return e1[keep], e2[keep]


def _pitch(line_rank: I64, order: F64, uv: F64) -> float:
    """Median distance between consecutive samples of a line on the plate (m)."""
    srt = np.lexsort((order, line_rank))
    same = line_rank[srt[1:]] == line_rank[srt[:-1]]
    d = np.linalg.norm(np.diff(uv[srt], axis=0), axis=1)[same]
    return float(np.median(d)) if d.size else 0.0


def _outline(line_rank: I64, order: F64, uv: F64, step: float, lines_above: bool,
             lines_below: bool) -> tuple[F64, F64, F64]:
    """Where scan lines leave the plate (half a step beyond their end points), where the
    lines just above the top one and below the bottom one run, and (some of) those two lines'
    points."""
    srt = np.lexsort((order, line_rank))
    rk = line_rank[srt]
    first = np.flatnonzero(np.r_[True, rk[1:] != rk[:-1]])
    last = np.flatnonzero(np.r_[rk[1:] != rk[:-1], True])
    ok = last - first >= 1
    first, last = first[ok], last[ok]
    p0, p1 = uv[srt[first]], uv[srt[first + 1]]
    q0, q1 = uv[srt[last]], uv[srt[last - 1]]
    n0 = np.maximum(np.rint((order[srt[first + 1]] - order[srt[first]]) / step), 1.0)[:, None]
    n1 = np.maximum(np.rint((order[srt[last]] - order[srt[last - 1]]) / step), 1.0)[:, None]
    ends = np.vstack([p0 - 0.5 * (p1 - p0) / n0, q0 - 0.5 * (q1 - q0) / n1])
    ranks, inv = np.unique(line_rank, return_inverse=True)
    mean_v = np.bincount(inv, weights=uv[:, 1]) / np.bincount(inv)
    beyond = [np.zeros((0, 2))]
    top, bottom = uv[line_rank == ranks[-1]][::3], uv[line_rank == ranks[0]][::3]
    if len(ranks) >= 2:
        dv = float(np.median(np.diff(mean_v)))
        for flag, pts, sign in ((lines_above, top, 1.0), (lines_below, bottom, -1.0)):
            if flag:
                beyond.append(pts + np.array([0.0, sign * dv]))
    return ends, np.vstack(beyond), np.vstack([top, bottom])


def _fit_holes(uv: F64, line_rank: I64, order: F64, step: float, board: Board,
               params: CloudParams, lines_above: bool, lines_below: bool) \
        -> tuple[F64, F64, float, int, int] | str:
    """Pattern centres ``(4, 2)`` in the plane, the edges used, the median residual, the number
    of crossings and of holes crossed; or the reason it failed."""
    r = board.hole_radius_m
    e1, e2 = _gaps(line_rank, order, uv, step, params.gap_steps, r)
    if len(e1) < params.min_crossings:
        return f"{len(e1)} hole crossings on the plate (need {params.min_crossings})"
    mids = 0.5 * (e1 + e2)
    offsets = _offsets(board)
    ends, beyond, rim = _outline(line_rank, order, uv, step, lines_above, lines_below)
    lo = mids.min(axis=0) - 2 * r - board.spacing_m
    hi = mids.max(axis=0) + 2 * r + board.spacing_m
    near = np.all((uv >= lo) & (uv <= hi), axis=1)
    plate = uv[near]
    data = _FitData(edges=np.vstack([e1, e2]), plate=plate[::max(1, len(plate) // 300)],
                    rim=rim[::max(1, len(rim) // 150)], ends=ends, beyond=beyond)
    # hypotheses: each chord's midpoint lies within r of its hole's centre
    votes = []
    for th in np.radians([-8.0, 0.0, 8.0]):
        c, s = math.cos(th), math.sin(th)
        v = (mids[:, None, :] - (offsets @ np.array([[c, s], [-s, c]]))[None]).reshape(-1, 2)
        close = (np.abs(v[:, None, 0] - v[None, :, 0]) < 0.4 * r) & \
                (np.abs(v[:, None, 1] - v[None, :, 1]) < 1.2 * r)
        for i in np.argsort(-close.sum(axis=1), kind="stable")[:16]:
            centre = v[close[i]].mean(axis=0)
            votes.append([centre[0], centre[1], th])
    cands = np.unique(np.round(np.array(votes, dtype=np.float64), 4), axis=0).astype(np.float64)
    # the best few, and each slid along the board's vertical (where sparse lines leave room)
    best = cands[np.argsort(_cost(cands, data, board), kind="stable")[:8]]
    slid = (best[:, None, :] + np.array([[0.0, dv, 0.0] for dv in (0.0, -0.09, -0.045, 0.045,
                                                                      0.09)])).reshape(-1, 3)
    order_c = np.argsort(_cost(slid, data, board), kind="stable")[:3]
    fits = [_refine(slid[i], data, board, 0.01) for i in order_c]
    costs = _cost(np.array(fits), data, board)
    x = fits[int(np.argmin(costs))]
    # ambiguity: another minimum along the board's vertical (sparse lines can cross the holes
    # symmetrically) that fits about as well: the edges' quantization cannot tell them apart
    pitch = _pitch(line_rank, order, uv)
    sigma2 = max(pitch * pitch / 12.0, 1e-8)
    shifts = np.arange(-0.15, 0.1501, 0.005)
    profile = _cost(x[None] + np.outer(shifts, [0.0, 1.0, 0.0]), data, board)
    far = np.abs(shifts) > 0.02
    if far.any():
        alt = _refine(x + np.array([0.0, shifts[far][np.argmin(profile[far])], 0.0]), data,
                      board, 0.01)
        gap = float(_cost(alt[None], data, board)[0] - np.min(costs))
        if abs(float(alt[1] - x[1])) > 0.015 and gap < 4.0 * sigma2:
            return (f"ambiguous: two placements of the holes {abs(alt[1] - x[1]) * 1000:.0f} mm "
                    "apart fit the scan lines alike")
    cen = x[:2] + offsets @ np.array([[math.cos(x[2]), math.sin(x[2])],
                                      [-math.sin(x[2]), math.cos(x[2])]])
    d = np.linalg.norm(data.edges[:, None, :] - cen[None], axis=2)
    owner = np.argmin(np.abs(d - r), axis=1)
    err = np.abs(d[np.arange(len(d)), owner] - r)
    holes = len(set(owner[err < 0.02].tolist()))
    residual = float(np.median(err))
    if residual > params.max_residual_m:
        return (f"the hole edges do not fit the board's four holes (median residual "
                f"{residual * 1000:.0f} mm > {params.max_residual_m * 1000:.0f} mm)")
    if holes < params.min_holes:
        return f"{holes} hole(s) crossed (need {params.min_holes})"
    return cen, data.edges, residual, len(e1), holes


def _ranks(lines: I64, pts: F64, up: F64) -> I64:
    """Each scan line's rank from the bottom (by its points' mean elevation along ``up``)."""
    ids, inv = np.unique(lines, return_inverse=True)
    el = (pts @ up) / np.linalg.norm(pts, axis=1)
    mean = np.bincount(inv, weights=el, minlength=len(ids)) / np.maximum(
        np.bincount(inv, minlength=len(ids)), 1)
    rank = np.empty(len(ids), np.int64)
    rank[np.argsort(mean, kind="stable")] = np.arange(len(ids))
    out: I64 = rank[inv]
    return out


def detect_board_in_cloud(
    points: F64, *, lines: npt.NDArray[np.integer], order: F64, up: F64,
    board: Board = BOARD, params: CloudParams | None = None,
) -> CloudDetection:
    """The board's four hole centres in a cloud ``(N, 3)`` whose points lie on scan ``lines``
    (LiDAR ring, or depth-image row) at positions ``order`` along them (azimuth in radians, or
    column); ``up`` is the sensor frame's up direction (to name the centres TL, TR, BL, BR as the
    sensor sees them)."""
    p = params or CloudParams()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rng_all = np.linalg.norm(pts, axis=1)
    ok = np.isfinite(pts).all(axis=1) & (rng_all > p.min_range_m) & (rng_all < p.max_range_m)
    if p.roi_m is not None:
        lo, hi = np.array(p.roi_m[0::2]), np.array(p.roi_m[1::2])
        ok &= np.all((pts >= lo) & (pts <= hi), axis=1)
    pts, lines_ok, order = pts[ok], np.asarray(lines)[ok].astype(np.int64), \
        np.asarray(order, dtype=np.float64)[ok]
    rng_m = rng_all[ok]
    if len(pts) < p.min_points:
        return CloudDetection(centres=None, reason=f"{len(pts)} points in range")
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    rank = _ranks(lines_ok, pts, up)
    srt = np.lexsort((order, rank))
    same = rank[srt[1:]] == rank[srt[:-1]]
    diffs = np.diff(order[srt])[same]
    diffs = diffs[diffs > 0]
    if not diffs.size:
        return CloudDetection(centres=None, reason="no scan line holds two points")
    step = float(np.median(diffs))
    labels = _segments(pts, rng_m, rank, order, step, p)
    counts = np.bincount(labels)
    rng = np.random.default_rng(p.seed)
    diag = math.hypot(board.width_m, board.height_m)
    reason = "no planar segment of the board's size"
    for lab in np.argsort(-counts, kind="stable")[:12]:
        if counts[lab] < p.min_points:
            break
        member = np.flatnonzero(labels == lab)
        seg = pts[member]
        centroid = seg.mean(axis=0)
        reach = float(np.max(np.linalg.norm(seg - centroid, axis=1)))
        if reach > 0.75 * diag or reach < 0.25 * min(board.width_m, board.height_m):
            continue
        plane = _plane(seg, rng, p.threshold_m, p.ransac_iterations)
        if plane is None:
            continue
        normal, d = plane
        if normal @ centroid > 0:
            normal, d = -normal, -d
        dist = seg @ normal + d
        sigma = 1.4826 * float(np.median(np.abs(dist)))  # the range noise, robustly
        on = np.abs(dist) < max(2 * p.threshold_m, 4 * sigma)
        if on.sum() < max(p.min_points, 0.8 * len(seg)):
            continue
        member = member[on]
        # along each ray onto the plane: s·p̂ with n·(s·p̂) + d = 0
        dirs = pts[member] / rng_m[member, None]
        plate = dirs * (-d / (dirs @ normal))[:, None]
        e_up = up - (up @ normal) * normal
        if np.linalg.norm(e_up) < 1e-6:
            continue
        e_up /= np.linalg.norm(e_up)
        e_right = np.cross(e_up, normal)
        origin = plate.mean(axis=0)
        uv = np.stack([(plate - origin) @ e_right, (plate - origin) @ e_up], axis=1)
        fit = _fit_holes(uv, rank[member], order[member], step, board, p,
                         lines_above=bool(rank.max() > rank[member].max()),
                         lines_below=bool(rank.min() < rank[member].min()))
        if isinstance(fit, str):
            reason = fit
            continue
        cen, edges, residual, crossings, holes = fit
        c3 = origin + cen[:, :1] * e_right + cen[:, 1:] * e_up
        e3 = origin + edges[:, :1] * e_right + edges[:, 1:] * e_up
        return CloudDetection(centres=c3, normal=normal, edges=e3, plate=plate,
                              residual_m=residual, crossings=crossings, holes=holes)
    return CloudDetection(centres=None, reason=reason)
