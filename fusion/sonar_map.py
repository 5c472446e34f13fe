"""A local sonar evidence grid (Moravec/Elfes) and the per-beam ``sonar_map`` range.

A sonar reports one range for its whole cone, so a single reading cannot say *where* in the cone
the echo is. :class:`SonarEvidenceMap` accumulates log-odds evidence in the ``odom`` frame from
the robot's own pose (odometry, never ground truth):

* a sonar reading ``r``: the cells inside the cone closer than ``r - arc_m`` get *free* evidence
  (``l_free``), the cells on the arc ``|d - r| <= arc_m`` get *occupied* evidence (``l_occ``);
  ``+inf`` ("no echo") frees the cone up to ``free_max_m``; ``nan`` (unknown) changes nothing.
  As the robot moves and turns, arcs from different poses intersect on the obstacle while the
  free parts of other cones erase the rest of each arc;
* a LiDAR scan: occupied evidence at each return (``l_lidar_occ``), free evidence before it
  (``l_lidar_free``, weak by default: the LiDAR sees through glass and over low boxes, exactly
  the obstacles the map is for, so its free space must not erase them).

:meth:`SonarEvidenceMap.cast` ray-casts the grid from the LiDAR's origin along each beam: the
distance to the first cell whose log-odds exceeds ``threshold`` (``inf`` when none within
``cast_max_m``). :func:`sonar_map_ranges` runs the whole causal sequence of a recording: for scan
``i`` the grid holds every sonar reading up to scan ``i`` and the LiDAR scans before it.

The grid is square, ``size_m`` wide at ``cell_m``, centred on the first pose it sees; evidence
falling outside it is dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError

__all__ = [
    "SonarEvidenceMap",
    "SonarMapParams",
    "SonarPose",
    "sonar_map_ranges",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarMapParams:
    """Parameters of :class:`SonarEvidenceMap` (log-odds increments per reading)."""

    cell_m: float = 0.05
    size_m: float = 24.0
    l_free: float = -1.0
    l_occ: float = 0.6
    l_lidar_occ: float = 0.6
    l_lidar_free: float = -0.1
    l_clamp: float = 4.0
    arc_m: float = 0.05
    """Half thickness of the occupied arc (and of the LiDAR's hit)."""
    free_max_m: float = 2.5
    """How far a "no echo" (``inf``) reading frees its cone."""
    sonar_max_m: float = 4.0
    """Readings beyond this are not used."""
    cone_rays: int = 25
    threshold: float = 1.0
    cast_max_m: float = 3.5

    def validate(self) -> None:
        if not (self.cell_m > 0 and self.size_m > self.cell_m):
            raise FusionError("sonar map: cell_m > 0 and size_m > cell_m are required")
        if self.cone_rays < 2 or not self.cast_max_m > 0 or not self.arc_m > 0:
            raise FusionError("sonar map: cone_rays >= 2, cast_max_m > 0, arc_m > 0 required")


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarPose:
    """A sonar's position and axis in the LiDAR (scan) frame and its cone width."""

    xy_m: tuple[float, float]
    yaw_rad: float
    fov_rad: float


class SonarEvidenceMap:
    """The log-odds grid in ``odom`` (see the module docstring); :meth:`reset` clears it."""

    def __init__(self, params: SonarMapParams | None = None) -> None:
        self.params = params if params is not None else SonarMapParams()
        self.params.validate()
        p = self.params
        self.n_cells = math.ceil(p.size_m / p.cell_m)
        self._step_m = 0.5 * p.cell_m
        self._radii = np.arange(self._step_m, p.sonar_max_m + p.arc_m, self._step_m)
        self._cast_radii = np.arange(self._step_m, p.cast_max_m + 1e-9, self._step_m)
        self.reset()

    def reset(self) -> None:
        self.log_odds = np.zeros(self.n_cells * self.n_cells, dtype=np.float32)
        self.origin_xy_m: tuple[float, float] | None = None

    def _cells(self, x: F64, y: F64) -> I64:
        """Flat cell indices of points in ``odom`` (``-1`` outside the grid)."""
        if self.origin_xy_m is None:
            return np.full(x.shape, -1, dtype=np.int64)
        n = self.n_cells
        half = 0.5 * n * self.params.cell_m
        ix = np.floor((x - self.origin_xy_m[0] + half) / self.params.cell_m).astype(np.int64)
        iy = np.floor((y - self.origin_xy_m[1] + half) / self.params.cell_m).astype(np.int64)
        inside = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
        return np.where(inside, iy * n + ix, -1)

    def _anchor(self, pose_xyyaw: Sequence[float]) -> bool:
        x, y, yaw = (float(v) for v in pose_xyyaw)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return False
        if self.origin_xy_m is None:
            self.origin_xy_m = (x, y)
        return True

    def _apply(self, free: I64, occ: I64, l_free: float, l_occ: float) -> None:
        occ_u = np.unique(occ[occ >= 0])
        free_u = np.setdiff1d(np.unique(free[free >= 0]), occ_u, assume_unique=True)
        lim = self.params.l_clamp
        g = self.log_odds
        if l_free != 0.0 and free_u.size:
            g[free_u] = np.clip(g[free_u] + l_free, -lim, lim)
        if l_occ != 0.0 and occ_u.size:
            g[occ_u] = np.clip(g[occ_u] + l_occ, -lim, lim)

    def update_sonar(
        self, range_m: float, *, pose_xyyaw: Sequence[float], sonar: SonarPose
    ) -> None:
        """Add one reading of ``sonar`` (mounted in the LiDAR frame) with the LiDAR at
        ``pose_xyyaw`` in ``odom``."""
        p = self.params
        r = float(range_m)
        if math.isnan(r) or r <= 0 or (math.isfinite(r) and r > p.sonar_max_m):
            return
        if not self._anchor(pose_xyyaw):
            return
        x0, y0, yaw0 = (float(v) for v in pose_xyyaw)
        c, s = math.cos(yaw0), math.sin(yaw0)
        sx = x0 + c * sonar.xy_m[0] - s * sonar.xy_m[1]
        sy = y0 + s * sonar.xy_m[0] + c * sonar.xy_m[1]
        half = 0.5 * sonar.fov_rad
        rays = yaw0 + sonar.yaw_rad + np.linspace(-half, half, p.cone_rays)
        if math.isinf(r):
            d = self._radii[self._radii <= p.free_max_m]
            is_free = np.ones(d.shape, dtype=bool)
            is_occ = np.zeros(d.shape, dtype=bool)
        else:
            d = self._radii[self._radii <= r + p.arc_m]
            is_occ = np.abs(d - r) <= p.arc_m
            is_free = d < r - p.arc_m
        px = sx + d[None, :] * np.cos(rays)[:, None]
        py = sy + d[None, :] * np.sin(rays)[:, None]
        cells = self._cells(px, py)
        self._apply(cells[:, is_free].ravel(), cells[:, is_occ].ravel(), p.l_free, p.l_occ)

    def update_lidar(
        self, ranges_m: npt.ArrayLike, *, angles_rad: npt.ArrayLike, pose_xyyaw: Sequence[float]
    ) -> None:
        """Add a LiDAR scan (``nan``/``0``/``inf``: no return, nothing added)."""
        p = self.params
        if not self._anchor(pose_xyyaw):
            return
        r = np.asarray(ranges_m, dtype=np.float64)
        a = np.asarray(angles_rad, dtype=np.float64)
        ok = np.isfinite(r) & (r > 0) & (r <= p.sonar_max_m)
        if not ok.any():
            return
        x0, y0, yaw0 = (float(v) for v in pose_xyyaw)
        r, th = r[ok], a[ok] + yaw0
        hit = self._cells(x0 + r * np.cos(th), y0 + r * np.sin(th))
        free = np.zeros(0, dtype=np.int64)
        if p.l_lidar_free != 0.0:
            d = self._radii[None, :]
            before = d < (r[:, None] - p.arc_m)
            px = x0 + d * np.cos(th)[:, None]
            py = y0 + d * np.sin(th)[:, None]
            free = np.where(before, self._cells(px, py), -1).ravel()
        self._apply(free, hit, p.l_lidar_free, p.l_lidar_occ)

    def cast(self, *, angles_rad: npt.ArrayLike, pose_xyyaw: Sequence[float]) -> F32:
        """``(B,)`` per beam from the LiDAR at ``pose_xyyaw``: the distance to the first cell
        above ``threshold`` (``inf`` none within ``cast_max_m``; ``nan`` unknown pose)."""
        a = np.asarray(angles_rad, dtype=np.float64)
        x0, y0, yaw0 = (float(v) for v in pose_xyyaw)
        if self.origin_xy_m is None or not (
            math.isfinite(x0) and math.isfinite(y0) and math.isfinite(yaw0)
        ):
            return np.full(a.shape, np.nan, dtype=np.float32)
        d = self._cast_radii[None, :]
        th = (a + yaw0)[:, None]
        cells = self._cells(x0 + d * np.cos(th), y0 + d * np.sin(th))
        value = np.where(cells >= 0, self.log_odds[np.maximum(cells, 0)], 0.0)
        above = value > self.params.threshold
        first = np.argmax(above, axis=1)
        hit = above[np.arange(a.shape[0]), first]
        return np.where(hit, self._cast_radii[first], np.inf).astype(np.float32)


def sonar_map_ranges(
    *,
    pose_odom_xyyaw: npt.ArrayLike,
    sonar_m: npt.ArrayLike,
    sonars: Sequence[SonarPose],
    lidar_m: npt.ArrayLike,
    angles_rad: npt.ArrayLike,
    params: SonarMapParams | None = None,
) -> F32:
    """``(S, B)`` the causal ``sonar_map`` range of a sequence of scans.

    ``pose_odom_xyyaw`` ``(S, 3)`` the LiDAR in ``odom``; ``sonar_m`` ``(S, K)`` each sonar's
    (filtered) reading at the scan; ``lidar_m`` ``(S, B)``. Scan ``i`` casts the grid after the
    readings of scans ``0 … i`` and the LiDAR scans ``0 … i-1`` (its own LiDAR comes after)."""
    poses = np.asarray(pose_odom_xyyaw, dtype=np.float64)
    sonar = np.asarray(sonar_m, dtype=np.float64)
    lidar = np.asarray(lidar_m, dtype=np.float64)
    s = lidar.shape[0]
    if poses.shape != (s, 3) or sonar.shape != (s, len(sonars)):
        raise FusionError(
            f"sonar map: poses {poses.shape} / sonar {sonar.shape} do not fit {s} scans "
            f"and {len(sonars)} sonars"
        )
    grid = SonarEvidenceMap(params)
    out = np.full(lidar.shape, np.nan, dtype=np.float32)
    for i in range(s):
        for k, m in enumerate(sonars):
            grid.update_sonar(float(sonar[i, k]), pose_xyyaw=poses[i], sonar=m)
        out[i] = grid.cast(angles_rad=angles_rad, pose_xyyaw=poses[i])
        grid.update_lidar(lidar[i], angles_rad=angles_rad, pose_xyyaw=poses[i])
    return out
