"""The driving simulator's 16-line LiDAR: vectorised ray–box intersection against the actors'
boxes, the structures and the ground plane.

Figures of the LiDAR–camera D–S study's sensor: 16 lines over a 30° vertical field of view
(-15° to +15° in 2° steps), 0.4° horizontal resolution (900 azimuths), 10 Hz, 150 m range,
±2 cm range accuracy (taken as σ = 2 cm, Gaussian, along the ray). Mounted like KITTI's
Velodyne, 1.73 m above the ground at ``base_link``. Every ray of a sweep is cast from the pose at
the sweep's stamp (no motion skew). A ray returns nothing beyond 150 m or, with probability
:data:`DROPOUT`, at all; intensity = the surface's reflectivity × √|cos incidence| + noise.

Culling keeps this fast: each box is tested only against the rays inside its azimuth span and
its (conservative) elevation span, so a sweep tests ~50k ray–box pairs instead of 14,400 × B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["LIDAR_HEIGHT_M", "Lidar", "Sweep"]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

ELEVATIONS_DEG = -15.0 + 2.0 * np.arange(16)
AZIMUTH_STEP_DEG = 0.4
N_AZIMUTH = 900
RANGE_M = 150.0
RANGE_SIGMA_M = 0.02
DROPOUT = 0.003
LIDAR_HEIGHT_M = 1.73
GROUND = -1
"""Surface id of the ground plane; box hits carry the box's index, no return ``-2``."""
GROUND_REFLECTIVITY = 0.1


@dataclass(frozen=True, slots=True, kw_only=True)
class Sweep:
    """One sweep in the LiDAR frame: ``points (N, 4) float32`` x, y, z, intensity in Velodyne
    order (azimuth by azimuth, 16 lasers each), ``surface (N,)`` the box index hit or
    :data:`GROUND`, and ``range_m`` the noisy range of each point."""

    points: F32
    surface: I64
    range_m: F64


class Lidar:
    """Casts sweeps; boxes are given in the LiDAR frame (centre, full l/w/h, yaw about z)."""

    def __init__(self) -> None:
        el = np.radians(ELEVATIONS_DEG)
        az = np.radians(AZIMUTH_STEP_DEG) * np.arange(N_AZIMUTH)
        # ray r = col * 16 + row (Velodyne order)
        cos_el, sin_el = np.cos(el)[None, :], np.sin(el)[None, :]
        dirs = np.stack([np.cos(az)[:, None] * cos_el, np.sin(az)[:, None] * cos_el,
                         np.broadcast_to(sin_el, (N_AZIMUTH, 16))], axis=2)
        self.directions: F64 = dirs.reshape(-1, 3)
        self._dx, self._dy, self._dz = (np.ascontiguousarray(self.directions[:, k],
                                                             dtype=np.float32)
                                        for k in range(3))
        self.elevations_rad: F64 = el
        self._step = math.radians(AZIMUTH_STEP_DEG)

    @staticmethod
    def _col(a: F32, k: int) -> F32:
        return np.ascontiguousarray(a[:, k])

    def _pairs(self, centres: F64, sizes: F64, yaw: F64) -> tuple[I64, I64]:
        """Candidate (ray, box) pairs from each box's azimuth and elevation span."""
        half = sizes / 2
        c, s = np.cos(yaw), np.sin(yaw)
        fx = np.array([1, 1, -1, -1])[None, :] * half[:, :1]
        fy = np.array([1, -1, 1, -1])[None, :] * half[:, 1:2]
        cx = centres[:, :1] + c[:, None] * fx - s[:, None] * fy
        cy = centres[:, 1:2] + s[:, None] * fx + c[:, None] * fy
        az_c = np.arctan2(centres[:, 1], centres[:, 0])
        rel = np.mod(np.arctan2(cy, cx) - az_c[:, None] + math.pi, 2 * math.pi) - math.pi
        col0 = np.floor((az_c + rel.min(axis=1)) / self._step).astype(np.int64) - 1
        col1 = np.ceil((az_c + rel.max(axis=1)) / self._step).astype(np.int64) + 1
        ncols = np.clip(col1 - col0 + 1, 0, N_AZIMUTH)
        dist = np.hypot(centres[:, 0], centres[:, 1])
        radius = np.hypot(half[:, 0], half[:, 1])
        # nearest and farthest horizontal distance of the footprint: exact for axis-aligned
        # boxes (structures), the enclosing circle's otherwise
        aligned = np.abs(np.sin(yaw)) < 1e-9
        gap = np.maximum(np.abs(centres[:, :2]) - half[:, :2], 0.0)
        reach = np.abs(centres[:, :2]) + half[:, :2]
        d_min = np.maximum(np.where(aligned, np.hypot(gap[:, 0], gap[:, 1]), dist - radius),
                           0.05)
        d_max = np.where(aligned, np.hypot(reach[:, 0], reach[:, 1]), dist + radius)
        top = centres[:, 2] + half[:, 2]
        bot = centres[:, 2] - half[:, 2]
        el_top = np.arctan2(top, np.where(top > 0, d_min, d_max)) + 0.01
        el_bot = np.arctan2(bot, np.where(bot < 0, d_min, d_max)) - 0.01
        el0 = self.elevations_rad[0]
        step_el = self.elevations_rad[1] - el0
        row0 = np.clip(np.ceil((el_bot - el0) / step_el), 0, 16).astype(np.int64)
        row1 = np.clip(np.floor((el_top - el0) / step_el), -1, 15).astype(np.int64)
        nrows = np.maximum(row1 - row0 + 1, 0)
        nrows[d_min > RANGE_M] = 0
        # the box sits inside the sensor's footprint (cannot happen on the road): test all
        inside = radius >= dist
        col0[inside], ncols[inside] = 0, N_AZIMUTH
        count = ncols * nrows
        total = int(count.sum())
        box = np.repeat(np.arange(centres.shape[0]), count)
        start = np.repeat(np.cumsum(count) - count, count)
        k = np.arange(total) - start
        nc = ncols[box]
        row = row0[box] + k // nc
        col = np.mod(col0[box] + k % nc, N_AZIMUTH)
        return col * 16 + row, box

    def cast(self, centres: F64, sizes: F64, yaw: F64, reflectivity: F64,
             rng: np.random.Generator) -> Sweep:
        """One sweep against ``B`` boxes in the LiDAR frame and the ground at
        ``z = -LIDAR_HEIGHT_M``."""
        n_rays = self.directions.shape[0]
        best = np.full(n_rays, np.inf)
        surface = np.full(n_rays, -2, dtype=np.int64)
        cos_inc = np.zeros(n_rays)
        if centres.shape[0]:
            ray, box = self._pairs(centres, sizes, yaw)
            # float32 from here: ranges to 150 m keep ~10 µm, the noise is 2 cm
            cb, sb = np.cos(yaw).astype(np.float32), np.sin(yaw).astype(np.float32)
            c32 = centres.astype(np.float32)
            # the sensor (origin) in each box's frame, per box; directions rotated per pair
            origin = (-(cb * c32[:, 0] + sb * c32[:, 1]), -(-sb * c32[:, 0] + cb * c32[:, 1]),
                      -c32[:, 2])
            half = (sizes / 2).astype(np.float32)
            c, s = cb[box], sb[box]
            rx, ry, rz = self._dx[ray], self._dy[ray], self._dz[ray]
            local = (c * rx + s * ry, c * ry - s * rx, rz)
            near: list[F32] = []
            far = np.full(ray.size, np.inf, dtype=np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                for k in range(3):
                    inv = np.float32(1.0) / local[k]
                    o, h = origin[k][box], self._col(half, k)[box]
                    t1, t2 = (-h - o) * inv, (h - o) * inv
                    near.append(np.minimum(t1, t2))
                    far = np.minimum(far, np.maximum(t1, t2))
            t = np.maximum(np.maximum(near[0], near[1]), near[2])
            hit = (t <= far) & (t > 0) & (t < RANGE_M)
            ray, box, t = ray[hit], box[hit], t[hit].astype(np.float64)
            np.minimum.at(best, ray, t)
            win = t == best[ray]
            rw, tw = ray[win], t[win]
            surface[rw] = box[win]
            # |cos incidence| = the direction's component along the face normal that was hit
            comp = [np.abs(local[k][hit][win]) for k in range(3)]
            face = [near[k][hit][win].astype(np.float64) for k in range(3)]
            cos_inc[rw] = np.where(face[0] == tw, comp[0], np.where(face[1] == tw, comp[1],
                                                                     comp[2]))
        dz_all = self.directions[:, 2]
        with np.errstate(divide="ignore"):
            t_ground = np.where(dz_all < 0, -LIDAR_HEIGHT_M / dz_all, np.inf)
        ground = (t_ground < best) & (t_ground < RANGE_M)
        best[ground] = t_ground[ground]
        surface[ground] = GROUND
        cos_inc[ground] = np.abs(dz_all[ground])
        keep = np.isfinite(best) & (rng.random(n_rays) >= DROPOUT)
        r = best[keep] + rng.normal(0.0, RANGE_SIGMA_M, int(keep.sum()))
        surf = surface[keep]
        refl = np.where(surf >= 0, reflectivity[np.maximum(surf, 0)], GROUND_REFLECTIVITY)
        intensity = np.clip(refl * np.sqrt(cos_inc[keep]) + rng.normal(0.0, 0.01, r.size), 0, 1)
        pts = np.empty((r.size, 4), dtype=np.float32)
        pts[:, :3] = self.directions[keep] * r[:, None]
        pts[:, 3] = intensity
        return Sweep(points=pts, surface=surf, range_m=r)
