"""Mid-level LiDAR processing: ground removal and DBSCAN clusters with 3D boxes.

``ground_removal`` splits a cloud into ground and the rest, either by a RANSAC plane fit
(``method = "ransac"``: ``iterations`` random 3-point planes, tilted at most ``max_tilt_deg``
from the cloud frame's xy plane, scored on a seeded subsample, the best refit by least squares
on its inliers; points within ``distance_m`` of the plane are ground) or by a height threshold
(``method = "height"``: ``z < height_m`` in the cloud's frame).

``clusters`` runs scikit-learn's DBSCAN (``eps_m``, ``min_samples``) on the non-ground points,
optionally only those the camera sees (``fov_only``, needs ``camera_info`` and TF) and
voxel-downsampled first (``voxel_m`` > 0: one point per occupied voxel, the mean of its
points; each point then takes its voxel's label). Each cluster becomes an oriented box (yaw of
the principal axis of its points in the xy plane, extents along those axes, z from min to max)
and an axis-aligned one; the output boxes' centres are the box centres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError, ModuleConfigError
from fusion.projection import camera_model_of, cloud_columns, sensor_to_camera
from replay.module import ModuleFrame
from replay.products import Boxes3D, Points, Product

__all__ = [
    "ClustersModule",
    "ClustersParams",
    "GroundRemovalModule",
    "GroundRemovalParams",
    "cluster_boxes",
    "fit_ground_plane",
    "label_colors",
    "voxel_downsample",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

GROUND_METHODS = ("ransac", "height")
GROUND_RGB = (150, 120, 90)


def _finite_points(value: Any, source: str) -> tuple[F32, str]:
    x, y, z, frame_id = cloud_columns(value, source=source)
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    xyz = np.empty((int(ok.sum()), 3), dtype=np.float32)
    for i, col in enumerate((x, y, z)):
        xyz[:, i] = col[ok]
    return xyz, frame_id


def fit_ground_plane(points: npt.ArrayLike, *, distance_m: float = 0.2, iterations: int = 100,
                     max_tilt_deg: float = 15.0, sample: int = 5000, seed: int = 0,
                     ) -> tuple[F64, B]:
    """RANSAC ground plane ``(a, b, c, d)`` (``a x + b y + c z + d = 0``, unit normal, ``c > 0``)
    and the inlier mask of ``points``. Raises :class:`FusionError` when no plane within the
    tilt limit has three points."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if p.shape[0] < 3:
        raise FusionError(f"ground plane: {p.shape[0]} points, needs at least 3")
    rng = np.random.default_rng(seed)
    sub = p[rng.integers(0, p.shape[0], size=min(sample, p.shape[0]))]
    tri = sub[rng.integers(0, sub.shape[0], size=(iterations, 3))]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    ok = norm > 1e-9
    normal[ok] /= norm[ok, None]
    normal *= np.where(normal[:, 2:3] < 0, -1.0, 1.0)
    ok &= normal[:, 2] >= math.cos(math.radians(max_tilt_deg))
    if not ok.any():
        raise FusionError(f"ground plane: no candidate plane within {max_tilt_deg} degrees of "
                          "level")
    normal, tri = normal[ok], tri[ok]
    d = -np.einsum("ij,ij->i", normal, tri[:, 0])
    nf, df = normal.astype(np.float32), d.astype(np.float32)
    # elementwise (a (N, 3) @ (3, M) product with so short an inner axis is slow in numpy)
    dist = sub[:, 0:1] * nf[:, 0] + sub[:, 1:2] * nf[:, 1] + sub[:, 2:3] * nf[:, 2] + df
    best = int(np.argmax((np.abs(dist) <= distance_m).sum(axis=0)))
    x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))

    def inliers_of(plane: F64) -> B:
        a, b, c, e = plane.tolist()
        return np.asarray(np.abs(a * x + b * y + c * z + e) <= distance_m)

    plane = np.append(normal[best], d[best])
    inliers = inliers_of(plane)
    if inliers.sum() >= 3:  # refit on the inliers: the normal is the covariance's least axis
        cols = [c[inliers].astype(np.float64) for c in (x, y, z)]
        centre = np.array([c.mean() for c in cols])
        dev = [c - m for c, m in zip(cols, centre, strict=True)]
        cov = np.array([[float((a * b).sum()) for b in dev] for a in dev])  # no BLAS threads
        n = np.linalg.eigh(cov)[1][:, 0]
        n = n if n[2] >= 0 else -n
        if n[2] >= math.cos(math.radians(max_tilt_deg)):
            plane = np.append(n, -float(n @ centre))
            inliers = inliers_of(plane)
    return plane, inliers


def voxel_downsample(points: npt.ArrayLike, voxel_m: float) -> tuple[F32, I64]:
    """One point per occupied voxel (the mean of its points) and each input point's voxel."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    keys = np.floor(p / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0) if keys.size else 0
    span = keys.max(axis=0) + 1 if keys.size else np.ones(3, dtype=np.int64)
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    sums = np.zeros((counts.size, 3), dtype=np.float64)
    for axis in range(3):
        sums[:, axis] = np.bincount(inverse, weights=p[:, axis], minlength=counts.size)
    return (sums / counts[:, None]).astype(np.float32), inverse.astype(np.int64)


def cluster_boxes(points: npt.ArrayLike, labels: npt.ArrayLike) -> tuple[F64, F64, F64, F64, F64]:
    """Per cluster label ``0..K-1`` (``-1`` is noise): oriented box centres ``(K, 3)``, sizes
    ``(K, 3)`` (l along the yaw, w across, h), yaw ``(K,)``, and axis-aligned centres and sizes.
    Vectorised over clusters (sums with ``bincount``, extents with ``minimum.at``)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    keep = lab >= 0
    p, lab = p[keep], lab[keep]
    k = int(lab.max()) + 1 if lab.size else 0
    if k == 0:
        z3 = np.zeros((0, 3))
        return z3, z3, np.zeros(0), z3, z3
    n = np.bincount(lab, minlength=k).astype(np.float64)

    def sums(values: F64) -> F64:
        return np.bincount(lab, weights=values, minlength=k).astype(np.float64)

    mx, my = sums(p[:, 0]) / n, sums(p[:, 1]) / n
    dx, dy = p[:, 0] - mx[lab], p[:, 1] - my[lab]
    sxx, syy, sxy = sums(dx * dx), sums(dy * dy), sums(dx * dy)
    yaw = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    c, s = np.cos(yaw)[lab], np.sin(yaw)[lab]
    along, across = dx * c + dy * s, -dx * s + dy * c
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    for axis, values in enumerate((along, across, p[:, 2])):
        np.minimum.at(lo[:, axis], lab, values)
        np.maximum.at(hi[:, axis], lab, values)
    mid = (lo + hi) / 2.0
    cy, sy = np.cos(yaw), np.sin(yaw)
    centres = np.stack([mx + mid[:, 0] * cy - mid[:, 1] * sy,
                        my + mid[:, 0] * sy + mid[:, 1] * cy, mid[:, 2]], axis=1)
    sizes = hi - lo
    alo = np.full((k, 3), np.inf)
    ahi = np.full((k, 3), -np.inf)
    for axis in range(3):
        np.minimum.at(alo[:, axis], lab, p[:, axis])
        np.maximum.at(ahi[:, axis], lab, p[:, axis])
    return centres, sizes, yaw, (alo + ahi) / 2.0, ahi - alo


def label_colors(labels: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """A distinct colour per cluster label (golden-angle hues), grey for noise (``-1``)."""
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    h = (lab * 0.618033988749895) % 1.0
    i = np.floor(h * 6).astype(np.int64) % 6
    f = h * 6 - np.floor(h * 6)
    v, q, t = np.ones_like(f), 1 - f, f
    table = np.stack([np.stack([v, t, np.zeros_like(f)], 1), np.stack([q, v, np.zeros_like(f)], 1),
                      np.stack([np.zeros_like(f), v, t], 1), np.stack([np.zeros_like(f), q, v], 1),
                      np.stack([t, np.zeros_like(f), v], 1), np.stack([v, np.zeros_like(f), q], 1)])
    rgb = table[i, np.arange(lab.size)] * 0.8 + 0.2
    out: npt.NDArray[np.uint8] = (rgb * 255).astype(np.uint8)
    out[lab < 0] = 110
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class GroundRemovalParams:
    """See the module docstring; ``height_m`` is in the cloud's frame (KITTI's Velodyne sits
    1.73 m above the road)."""

    method: str = "ransac"
    distance_m: float = 0.2
    iterations: int = 100
    max_tilt_deg: float = 15.0
    sample: int = 5000
    seed: int = 0
    height_m: float = -1.5

    def __post_init__(self) -> None:
        name = "ground_removal"
        if self.method not in GROUND_METHODS:
            raise ModuleConfigError(name, "method",
                                    f"{self.method!r} is not one of {', '.join(GROUND_METHODS)}")
        if not self.distance_m > 0:
            raise ModuleConfigError(name, "distance_m", f"must be > 0, got {self.distance_m}")
        if self.iterations < 1 or self.sample < 3:
            raise ModuleConfigError(name, "iterations", "needs iterations >= 1 and sample >= 3")


class GroundRemovalModule:
    """Input ``points`` (PointCloud2 or Points); outputs ``points`` (the non-ground points) and
    ``ground`` (the ground points, brown), both in the cloud's frame."""

    name: ClassVar[str] = "ground_removal"
    inputs: ClassVar[tuple[str, ...]] = ("points",)
    outputs: ClassVar[tuple[str, ...]] = ("points", "ground")
    Params = GroundRemovalParams

    def __init__(self, params: GroundRemovalParams | None = None) -> None:
        self.params = params or GroundRemovalParams()

    def reset(self) -> None:
        """Stateless (the RANSAC seed is fixed per frame, so results do not depend on order)."""

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        value = frame.get("points")
        if value is None:
            return {}
        p = self.params
        xyz, frame_id = _finite_points(value, f"{self.name}: points")
        stamp_ns = int(getattr(value, "stamp_ns", frame.stamp_ns))
        if p.method == "height":
            ground = xyz[:, 2] < p.height_m
        elif xyz.shape[0] < 3:
            ground = np.zeros(xyz.shape[0], dtype=bool)
        else:
            _, ground = fit_ground_plane(xyz, distance_m=p.distance_m, iterations=p.iterations,
                                         max_tilt_deg=p.max_tilt_deg, sample=p.sample,
                                         seed=p.seed)
        g = xyz[ground]
        return {
            "points": Points(stamp_ns=stamp_ns, frame_id=frame_id, points=xyz[~ground]),
            "ground": Points(stamp_ns=stamp_ns, frame_id=frame_id, points=g,
                             colors=np.tile(np.array(GROUND_RGB, dtype=np.uint8), (g.shape[0], 1))),
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class ClustersParams:
    """DBSCAN ``eps_m`` and ``min_samples``; ``voxel_m`` > 0 downsamples first; ``fov_only``
    keeps the points the camera sees (input ``camera_info``); clusters with more than
    ``max_points`` points (buildings, hedges) are dropped when > 0."""

    eps_m: float = 0.5
    min_samples: int = 5
    voxel_m: float = 0.0
    fov_only: bool = False
    min_depth_m: float = 0.5
    max_points: int = 0
    model: str = "auto"
    algorithm: str = "ball_tree"
    """scikit-learn's neighbour search (``auto``, ``ball_tree``, ``kd_tree``, ``brute``); the
    ball tree measured fastest on KITTI's ground-removed clouds."""

    def __post_init__(self) -> None:
        name = "clusters"
        if self.algorithm not in ("auto", "ball_tree", "kd_tree", "brute"):
            raise ModuleConfigError(name, "algorithm", f"{self.algorithm!r} is not one of auto, "
                                    "ball_tree, kd_tree, brute")
        if not self.eps_m > 0:
            raise ModuleConfigError(name, "eps_m", f"must be > 0, got {self.eps_m}")
        if self.min_samples < 1:
            raise ModuleConfigError(name, "min_samples", f"must be >= 1, got {self.min_samples}")
        if self.voxel_m < 0:
            raise ModuleConfigError(name, "voxel_m", f"must be >= 0, got {self.voxel_m}")


class ClustersModule:
    """Inputs ``points`` (Points or PointCloud2, typically ``ground_removal.points``), optional
    ``camera_info``; outputs ``boxes`` (oriented :class:`~replay.products.Boxes3D`, ids = cluster
    labels), ``boxes_aabb`` (axis-aligned) and ``points`` (clustered points coloured per
    cluster)."""

    name: ClassVar[str] = "clusters"
    inputs: ClassVar[tuple[str, ...]] = ("points", "camera_info")
    optional_inputs: ClassVar[tuple[str, ...]] = ("camera_info",)
    outputs: ClassVar[tuple[str, ...]] = ("boxes", "boxes_aabb", "points")
    Params = ClustersParams

    def __init__(self, params: ClustersParams | None = None) -> None:
        self.params = params or ClustersParams()

    def reset(self) -> None:
        """Stateless."""

    def _in_view(self, frame: ModuleFrame, xyz: F32, frame_id: str, stamp_ns: int) -> B:
        info = frame.get("camera_info")
        if info is None:
            raise FusionError(f"{self.name}: fov_only needs the input 'camera_info'")
        camera = camera_model_of(info, model=self.params.model, source=f"{self.name}: camera_info")
        rot, trans = sensor_to_camera(frame, source_frame=frame_id, camera_frame=camera.frame_id,
                                      stamp_ns=stamp_ns, module=self.name)
        x, y, z = (np.ascontiguousarray(xyz[:, i]) for i in range(3))
        r, t = rot.tolist(), trans.tolist()
        cols = [r[i][0] * x + r[i][1] * y + r[i][2] * z + t[i] for i in range(3)]
        _, _, inside = camera.project_columns(*cols, min_depth_m=self.params.min_depth_m)
        return inside

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        from sklearn.cluster import DBSCAN

        value = frame.get("points")
        if value is None:
            return {}
        p = self.params
        xyz, frame_id = _finite_points(value, f"{self.name}: points")
        stamp_ns = int(getattr(value, "stamp_ns", frame.stamp_ns))
        if p.fov_only:
            xyz = xyz[self._in_view(frame, xyz, frame_id, stamp_ns)]
        if p.voxel_m > 0 and xyz.shape[0]:
            seeds, voxel_of = voxel_downsample(xyz, p.voxel_m)
        else:
            seeds, voxel_of = xyz, np.arange(xyz.shape[0])
        if seeds.shape[0]:
            seed_labels = DBSCAN(eps=p.eps_m, min_samples=p.min_samples,
                                 algorithm=p.algorithm).fit_predict(seeds)
        else:
            seed_labels = np.zeros(0, dtype=np.int64)
        labels = np.asarray(seed_labels, dtype=np.int64)[voxel_of]
        if p.max_points > 0 and labels.size:
            sizes = np.bincount(labels[labels >= 0], minlength=int(labels.max()) + 1)
            big = np.flatnonzero(sizes > p.max_points)
            labels[np.isin(labels, big)] = -1
        labels = _compact(labels)
        centres, sizes3, yaw, acentres, asizes = cluster_boxes(xyz, labels)
        ids = np.arange(centres.shape[0], dtype=np.int64)
        return {
            "boxes": Boxes3D(stamp_ns=stamp_ns, frame_id=frame_id, centers_m=centres,
                             sizes_m=sizes3, yaw_rad=yaw, ids=ids),
            "boxes_aabb": Boxes3D(stamp_ns=stamp_ns, frame_id=frame_id, centers_m=acentres,
                                  sizes_m=asizes, yaw_rad=np.zeros(ids.size), ids=ids),
            "points": Points(stamp_ns=stamp_ns, frame_id=frame_id, points=xyz,
                             colors=label_colors(labels)),
        }


def _compact(labels: I64) -> I64:
    """Labels renumbered ``0..K-1`` in order of first appearance, noise kept at ``-1``."""
    out = np.full(labels.shape, -1, dtype=np.int64)
    ok = labels >= 0
    if ok.any():
        _, first, inverse = np.unique(labels[ok], return_index=True, return_inverse=True)
        rank = np.argsort(np.argsort(first))
        out[ok] = rank[inverse]
    return out
