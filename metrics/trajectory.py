"""Trajectory error as evo computes it: association in time, Umeyama alignment, APE and RPE.

Each step follows evo 1.38 (``evo.core.sync``, ``evo.core.geometry``, ``evo.core.metrics``)
so that the same inputs and settings give evo's numbers (checked to 1e-9 in the tests):

* **Association** (:func:`associate`): the trajectory with fewer poses keeps its stamps; each
  is paired with the nearest stamp of the other (after adding ``offset_s`` to the estimate's
  stamps) when the difference is at most ``max_diff_s`` (evo's ``--t_max_diff 0.01``).
* **Alignment** (:func:`align`): Umeyama's least-squares fit of the estimate's positions to the
  reference's, SE(3) (``-a``), Sim(3) (``-as``), scale only (``-s``), the first pose onto the
  first pose (``--align_origin``) or none; over the first ``n_to_align`` poses or all.
* **APE** (:func:`ape`): per pose ``E = P_est⁻¹ · P_ref``; **RPE** (:func:`rpe`): per pair
  ``(i, j)`` ``E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)``; both reduced by the *pose relation*: translation
  part ``‖t(E)‖`` (m), rotation part ``‖R(E) − I‖_F``, full ``‖E − I‖_F``, rotation angle
  (rad / deg), point distance, and (RPE) the point distance error ratio (%).
* **Statistics** (:class:`ErrorStatistics`): RMSE, mean, median, std (population), min, max, SSE.

Poses are ``(N, 4, 4)`` matrices built from positions and quaternions the way evo builds them
(quaternions normalised), rotations applied with ``Rᵀ`` as inverse.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError

__all__ = [
    "ALIGNMENTS",
    "DELTA_UNITS",
    "POSE_RELATIONS",
    "ErrorStatistics",
    "Trajectory",
    "TrajectoryError",
    "TrajectorySettings",
    "align",
    "ape",
    "associate",
    "evaluate_trajectory",
    "matching_time_indices",
    "rpe",
    "umeyama",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

Alignment = Literal["se3", "sim3", "scale", "origin", "none"]
PoseRelation = Literal[
    "trans_part",
    "rot_part",
    "full",
    "angle_rad",
    "angle_deg",
    "point_distance",
    "point_distance_error_ratio",
]
DeltaUnit = Literal["frames", "metres", "degrees", "radians"]
ALIGNMENTS: tuple[str, ...] = get_args(Alignment)
POSE_RELATIONS: tuple[str, ...] = get_args(PoseRelation)
DELTA_UNITS: tuple[str, ...] = get_args(DeltaUnit)

_UNITS = {
    "trans_part": "m",
    "point_distance": "m",
    "angle_deg": "deg",
    "angle_rad": "rad",
    "point_distance_error_ratio": "%",
}
_EPS = float(np.finfo(float).eps) * 4.0  # evo's transformations._EPS


def quaternions_to_rotations(quaternions_xyzw: npt.ArrayLike) -> F64:
    """``(N, 3, 3)`` rotation matrices of ``(N, 4)`` quaternions ``x, y, z, w`` (normalised, as
    evo's ``quaternion_matrix``); a zero quaternion is an error, not the identity."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    n = np.einsum("ij,ij->i", q, q)
    bad = np.flatnonzero(~(n >= _EPS))
    if bad.size:
        raise MetricsError(f"pose {int(bad[0])}: quaternion {q[bad[0]].tolist()} has no direction")
    w, x, y, z = (q[:, 3], q[:, 0], q[:, 1], q[:, 2])
    s = np.sqrt(2.0 / n)
    w, x, y, z = w * s, x * s, y * s, z * s
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1.0 - y * y - z * z
    r[:, 0, 1] = x * y - z * w
    r[:, 0, 2] = x * z + y * w
    r[:, 1, 0] = x * y + z * w
    r[:, 1, 1] = 1.0 - x * x - z * z
    r[:, 1, 2] = y * z - x * w
    r[:, 2, 0] = x * z - y * w
    r[:, 2, 1] = y * z + x * w
    r[:, 2, 2] = 1.0 - x * x - y * y
    return r


def rotations_to_quaternions(rotations: npt.ArrayLike) -> F64:
    """``(N, 4)`` unit quaternions ``x, y, z, w`` (``w >= 0``) of ``(N, 3, 3)`` rotations."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(rotations, dtype=np.float64)).as_quat()
    q = np.atleast_2d(q)
    return np.where(q[:, 3:4] < 0, -q, q)


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory:
    """Poses of one body over time: positions ``(N, 3)`` m, rotations ``(N, 3, 3)``, stamps
    ``(N,)`` s (``None`` for a path without time, as KITTI pose files)."""

    positions_m: F64
    rotations: F64
    stamps_s: F64 | None = None
    name: str = ""
    frame_id: str = ""

    def __post_init__(self) -> None:
        n = self.positions_m.shape[0] if self.positions_m.ndim == 2 else -1
        if n < 1 or self.positions_m.shape != (n, 3):
            raise MetricsError(
                f"{self.label}: positions must be (N >= 1, 3), got {self.positions_m.shape}"
            )
        if self.rotations.shape != (n, 3, 3):
            raise MetricsError(
                f"{self.label}: rotations must be ({n}, 3, 3), got {self.rotations.shape}"
            )
        if self.stamps_s is not None and self.stamps_s.shape != (n,):
            raise MetricsError(f"{self.label}: {self.stamps_s.shape[0]} stamps for {n} poses")
        if not (np.isfinite(self.positions_m).all() and np.isfinite(self.rotations).all()):
            raise MetricsError(f"{self.label}: non-finite pose values")

    @classmethod
    def from_quaternions(
        cls,
        positions_m: npt.ArrayLike,
        quaternions_xyzw: npt.ArrayLike,
        stamps_s: npt.ArrayLike | None = None,
        *,
        name: str = "",
        frame_id: str = "",
    ) -> Trajectory:
        pos = np.asarray(positions_m, dtype=np.float64)
        try:
            rot = quaternions_to_rotations(quaternions_xyzw)
        except MetricsError as err:
            raise MetricsError(f"{name or 'trajectory'}: {err}") from None
        stamps = None if stamps_s is None else np.asarray(stamps_s, dtype=np.float64)
        return cls(positions_m=pos, rotations=rot, stamps_s=stamps, name=name, frame_id=frame_id)

    @classmethod
    def from_matrices(
        cls, poses: npt.ArrayLike, stamps_s: npt.ArrayLike | None = None, *, name: str = ""
    ) -> Trajectory:
        """From ``(N, 4, 4)`` or ``(N, 3, 4)`` pose matrices."""
        m = np.asarray(poses, dtype=np.float64)
        if m.ndim != 3 or m.shape[1:] not in ((4, 4), (3, 4)):
            raise MetricsError(f"{name or 'trajectory'}: poses must be (N, 4, 4) or (N, 3, 4)")
        stamps = None if stamps_s is None else np.asarray(stamps_s, dtype=np.float64)
        return cls(
            positions_m=m[:, :3, 3].copy(),
            rotations=m[:, :3, :3].copy(),
            stamps_s=stamps,
            name=name,
        )

    @property
    def label(self) -> str:
        return self.name or "trajectory"

    @property
    def num_poses(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def poses(self) -> F64:
        """``(N, 4, 4)`` homogeneous matrices."""
        out = np.zeros((self.num_poses, 4, 4))
        out[:, :3, :3] = self.rotations
        out[:, :3, 3] = self.positions_m
        out[:, 3, 3] = 1.0
        return out

    @property
    def quaternions_xyzw(self) -> F64:
        return rotations_to_quaternions(self.rotations)

    @property
    def distances_m(self) -> F64:
        """Path length travelled up to each pose (0 at the first)."""
        steps = np.linalg.norm(self.positions_m[:-1] - self.positions_m[1:], axis=1)
        return np.concatenate(([0.0], np.cumsum(steps)))

    @property
    def path_length_m(self) -> float:
        return float(self.distances_m[-1])

    def subset(self, ids: npt.ArrayLike) -> Trajectory:
        idx = np.asarray(ids, dtype=np.int64)
        return Trajectory(
            positions_m=self.positions_m[idx],
            rotations=self.rotations[idx],
            stamps_s=None if self.stamps_s is None else self.stamps_s[idx],
            name=self.name,
            frame_id=self.frame_id,
        )

    def transformed(self, sim3: F64) -> Trajectory:
        """``sim3 · P`` for every pose: rotation ``s R_a``'s rotation part left-multiplies the
        orientation, the positions map through ``s R_a p + t_a``."""
        scale = float(np.cbrt(np.linalg.det(sim3[:3, :3])))
        r_a = sim3[:3, :3] / scale
        return Trajectory(
            positions_m=self.positions_m @ sim3[:3, :3].T + sim3[:3, 3],
            rotations=np.einsum("ij,njk->nik", r_a, self.rotations),
            stamps_s=self.stamps_s,
            name=self.name,
            frame_id=self.frame_id,
        )


# -- association ----------------------------------------------------------------------------


def matching_time_indices(
    stamps_1: npt.ArrayLike,
    stamps_2: npt.ArrayLike,
    *,
    max_diff_s: float = 0.01,
    offset_2_s: float = 0.0,
) -> tuple[I64, I64]:
    """For each stamp of ``stamps_1`` the nearest of ``stamps_2 + offset_2_s`` within
    ``max_diff_s`` (evo's ``matching_time_indices``, ties to the earlier stamp)."""
    s1 = np.asarray(stamps_1, dtype=np.float64)
    s2 = np.asarray(stamps_2, dtype=np.float64) + offset_2_s
    if s1.size == 0 or s2.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if not np.all(np.diff(s2) >= 0):  # evo's linear search for unsorted stamps
        diffs = np.abs(s2[None, :] - s1[:, None])
        best = np.argmin(diffs, axis=1)
        ok = diffs[np.arange(s1.size), best] <= max_diff_s
        return np.flatnonzero(ok).astype(np.int64), best[ok].astype(np.int64)
    inside = ~((s1 < s2[0] - max_diff_s) | (s1 > s2[-1] + max_diff_s))
    idx = np.minimum(np.searchsorted(s2, s1, side="right"), s2.size - 1)
    diff_ub = s2[idx] - s1
    diff_lb = np.where(idx > 0, s1 - s2[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff_s) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff_s) & (diff_lb <= diff_ub)
    ok = inside & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.flatnonzero(ok).astype(np.int64), best[ok].astype(np.int64)


def associate(
    reference: Trajectory,
    estimate: Trajectory,
    *,
    max_diff_s: float = 0.01,
    offset_s: float = 0.0,
) -> tuple[Trajectory, Trajectory]:
    """The poses of both paired in time (evo's ``associate_trajectories``, nearest time):
    every pose of the shorter one that has a partner within ``max_diff_s``."""
    if reference.stamps_s is None or estimate.stamps_s is None:
        raise MetricsError(
            "association needs time stamps on both trajectories (KITTI poses "
            "have none: give them with the same number of poses)"
        )
    if not max_diff_s >= 0:
        raise MetricsError(f"max_diff_s must be >= 0, got {max_diff_s}")
    second_longer = estimate.num_poses > reference.num_poses
    short, long = (reference, estimate) if second_longer else (estimate, reference)
    i_short, i_long = matching_time_indices(
        short.stamps_s,  # type: ignore[arg-type]
        long.stamps_s,  # type: ignore[arg-type]
        max_diff_s=max_diff_s,
        offset_2_s=offset_s if second_longer else -offset_s,
    )
    if i_short.size == 0:
        raise MetricsError(
            f"no matching time stamps between {reference.label} and {estimate.label} with max. "
            f"time difference {max_diff_s} s and offset {offset_s} s (reference "
            f"{_span(reference)}, estimate {_span(estimate)})"
        )
    a, b = short.subset(i_short), long.subset(i_long)
    return (a, b) if second_longer else (b, a)


def _span(t: Trajectory) -> str:
    s = t.stamps_s
    return "no stamps" if s is None else f"{s.min():.6f}..{s.max():.6f} s"


# -- alignment ------------------------------------------------------------------------------


def umeyama(x: F64, y: F64, *, with_scale: bool) -> tuple[F64, F64, float]:
    """Rotation, translation and scale minimising ``Σ ‖y_i − (c R x_i + t)‖²`` (Umeyama 1991);
    ``x``, ``y`` are ``(N, 3)``."""
    if x.shape != y.shape or x.ndim != 2:
        raise MetricsError(f"umeyama: point sets of shapes {x.shape} and {y.shape}")
    m, n = x.shape[1], x.shape[0]
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    sigma_x = float(np.linalg.norm(x - mean_x) ** 2) / n
    cov = (y - mean_y).T @ (x - mean_x) / n
    u, d, v = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise MetricsError(
            f"Umeyama alignment is impossible: the {n} positions are degenerate (covariance "
            f"singular values {np.array2string(d, precision=3)}); use align='origin' or 'none'"
        )
    s = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(v) < 0.0:
        s[m - 1, m - 1] = -1.0
    r = u @ s @ v
    c = float(np.trace(np.diag(d) @ s)) / sigma_x if with_scale else 1.0
    t = mean_y - c * (r @ mean_x)
    return r, t, c


def align(
    estimate: Trajectory,
    reference: Trajectory,
    *,
    method: Alignment = "se3",
    n_to_align: int = -1,
) -> tuple[Trajectory, F64]:
    """``estimate`` aligned onto ``reference`` (same number of poses) and the ``(4, 4)``
    Sim(3) applied (identity for ``none``)."""
    if method not in ALIGNMENTS:
        raise MetricsError(f"unknown alignment {method!r} (one of {', '.join(ALIGNMENTS)})")
    _same_length(reference, estimate)
    sim3 = np.eye(4)
    if method == "none":
        return estimate, sim3
    if method == "origin":
        r0, e0 = reference.poses[0], estimate.poses[0]
        inv = np.eye(4)
        inv[:3, :3] = e0[:3, :3].T
        inv[:3, 3] = -e0[:3, :3].T @ e0[:3, 3]
        sim3 = r0 @ inv
        return estimate.transformed(sim3), sim3
    n = estimate.num_poses if n_to_align == -1 else n_to_align
    if not 1 <= n <= estimate.num_poses:
        raise MetricsError(f"--n-to-align {n_to_align}: the estimate has {estimate.num_poses} "
                           "poses (give 1 to that many, or -1 for all)")
    r, t, c = umeyama(
        estimate.positions_m[:n], reference.positions_m[:n], with_scale=method != "se3"
    )
    scaled = Trajectory(
        positions_m=estimate.positions_m * c,
        rotations=estimate.rotations,
        stamps_s=estimate.stamps_s,
        name=estimate.name,
        frame_id=estimate.frame_id,
    )
    sim3[:3, :3] = c * r
    sim3[:3, 3] = t
    if method == "scale":
        return scaled, np.diag([c, c, c, 1.0])
    rigid = np.eye(4)
    rigid[:3, :3], rigid[:3, 3] = r, t
    return scaled.transformed(rigid), sim3


def _same_length(reference: Trajectory, estimate: Trajectory) -> None:
    if reference.num_poses != estimate.num_poses:
        raise MetricsError(
            f"{reference.label} has {reference.num_poses} poses and {estimate.label} "
            f"{estimate.num_poses}: associate them in time first (or give paths of equal length)"
        )


# -- errors ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class ErrorStatistics:
    """evo's statistics of an error array (std is the population standard deviation)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    n: int

    @classmethod
    def of(cls, errors: F64) -> ErrorStatistics:
        e = np.asarray(errors, dtype=np.float64)
        if e.size == 0:
            raise MetricsError("no errors to summarise")
        sq = e * e
        return cls(
            rmse=float(np.sqrt(np.mean(sq))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            sse=float(np.sum(sq)),
            n=int(e.size),
        )

    def as_dict(self) -> dict[str, float]:
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "sse": self.sse,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class TrajectoryError:
    """Errors of one metric: per pose (APE) or per pair (RPE, at the pair's second pose)."""

    metric: Literal["ape", "rpe"]
    pose_relation: PoseRelation
    unit: str
    """``m``, ``rad``, ``deg``, ``%`` or ``""`` (dimensionless)."""
    errors: F64
    stamps_s: F64 | None
    """Stamp of the estimate's pose of each error (``None`` without time)."""
    distances_m: F64
    """Reference path length up to the pose of each error."""
    stats: ErrorStatistics
    alignment: F64
    """The ``(4, 4)`` Sim(3) applied to the estimate (identity when not aligned)."""
    reference: Trajectory
    estimate: Trajectory
    """The associated reference and the aligned estimate (for plots)."""
    pairs: I64 = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    """RPE: the ``(K, 2)`` index pairs."""


def _inverse(p: F64) -> F64:
    out = np.zeros_like(p)
    rt = np.swapaxes(p[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, p[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _reduce(e: F64, relation: PoseRelation) -> F64:
    """Per-pose error values from ``(K, 4, 4)`` error poses."""
    if relation in ("trans_part", "point_distance"):
        return np.asarray(np.linalg.norm(e[:, :3, 3], axis=1), dtype=np.float64)
    if relation == "rot_part":
        return np.asarray(np.linalg.norm(e[:, :3, :3] - np.eye(3), axis=(1, 2)), np.float64)
    if relation == "full":
        return np.asarray(np.linalg.norm(e - np.eye(4), axis=(1, 2)), dtype=np.float64)
    from scipy.spatial.transform import Rotation

    angle = np.linalg.norm(np.atleast_2d(Rotation.from_matrix(e[:, :3, :3]).as_rotvec()), axis=1)
    return np.asarray(np.rad2deg(angle) if relation == "angle_deg" else angle, np.float64)


def _check_relation(relation: str) -> None:
    if relation not in POSE_RELATIONS:
        raise MetricsError(
            f"unknown pose relation {relation!r} (one of {', '.join(POSE_RELATIONS)})"
        )


def ape(
    reference: Trajectory,
    estimate: Trajectory,
    *,
    pose_relation: PoseRelation = "trans_part",
    align_method: Alignment = "none",
    n_to_align: int = -1,
) -> TrajectoryError:
    """Absolute pose error of associated trajectories (evo's ``ape``)."""
    _check_relation(pose_relation)
    if pose_relation == "point_distance_error_ratio":
        raise MetricsError("point_distance_error_ratio is an RPE relation; APE has none")
    aligned, sim3 = align(estimate, reference, method=align_method, n_to_align=n_to_align)
    if pose_relation in ("trans_part", "point_distance"):
        errors = np.linalg.norm(aligned.positions_m - reference.positions_m, axis=1)
    else:
        errors = _reduce(_inverse(aligned.poses) @ reference.poses, pose_relation)
    return TrajectoryError(
        metric="ape",
        pose_relation=pose_relation,
        unit=_UNITS.get(pose_relation, ""),
        errors=errors,
        stamps_s=aligned.stamps_s,
        distances_m=reference.distances_m,
        stats=ErrorStatistics.of(errors),
        alignment=sim3,
        reference=reference,
        estimate=aligned,
    )


def _pairs_by_path(
    positions: F64, delta: float, tol: float, all_pairs: bool
) -> list[tuple[int, int]]:
    if all_pairs:
        dist = np.concatenate(
            ([0.0], np.cumsum(np.linalg.norm(positions[:-1] - positions[1:], axis=1)))
        )
        out = []
        for i in range(dist.size - 1):
            ahead = dist[i + 1 :] - dist[i]
            k = int(np.argmin(np.abs(ahead - delta)))
            if abs(ahead[k] - delta) <= tol:
                out.append((i, k + i + 1))
        return out
    ids = [0]
    travelled = 0.0
    for i in range(1, positions.shape[0]):
        travelled += float(np.linalg.norm(positions[i] - positions[i - 1]))
        if travelled >= delta:
            ids.append(i)
            travelled = 0.0
    return list(pairwise(ids))


def _pairs_by_angle(
    rotations: F64, delta: float, tol: float, degrees: bool, all_pairs: bool
) -> list[tuple[int, int]]:
    from scipy.spatial.transform import Rotation

    bound = 180.0 if degrees else np.pi
    if not 0.0 <= delta <= bound:
        raise MetricsError(f"delta angle must be within [0, {bound}], got {delta}")
    d = np.deg2rad(delta) if degrees else delta
    t = np.deg2rad(tol) if degrees else tol
    rot = Rotation.from_matrix(rotations)
    if all_pairs:
        out: list[tuple[int, int]] = []
        for i in range(rotations.shape[0] - 1):
            ang = np.linalg.norm((rot[i].inv() * rot[i + 1 :]).as_rotvec().reshape(-1, 3), axis=1)
            out.extend((i, int(j) + i + 1) for j in np.flatnonzero((d - t <= ang) & (ang <= d + t)))
        return out
    steps = np.linalg.norm(
        Rotation.from_matrix(np.swapaxes(rotations[:-1], 1, 2) @ rotations[1:])
        .as_rotvec()
        .reshape(-1, 3),
        axis=1,
    )
    out, acc, start = [], 0.0, 0
    for i, step in enumerate(steps):
        acc += float(step)
        if acc >= d:
            out.append((start, i + 1))
            acc, start = 0.0, i + 1
    return out


def rpe_pairs(
    poses_from: Trajectory,
    *,
    delta: float,
    delta_unit: DeltaUnit,
    rel_delta_tol: float,
    all_pairs: bool,
) -> I64:
    """evo's ``id_pairs_from_delta``: ``(K, 2)`` index pairs ``delta`` apart."""
    if delta < 0:
        raise MetricsError(f"delta must be >= 0, got {delta}")
    n = poses_from.num_poses
    if delta_unit == "frames":
        if float(delta) != int(delta) or int(delta) < 1:
            raise MetricsError(f"delta in frames must be a positive integer, got {delta}")
        k = int(delta)
        if all_pairs:
            pairs = [(i, i + k) for i in range(n) if i + k < n]
        else:
            ids = list(range(0, n, k))
            pairs = list(pairwise(ids))
    elif delta_unit == "metres":
        pairs = _pairs_by_path(poses_from.positions_m, delta, delta * rel_delta_tol, all_pairs)
    elif delta_unit in ("degrees", "radians"):
        pairs = _pairs_by_angle(
            poses_from.rotations, delta, delta * rel_delta_tol, delta_unit == "degrees", all_pairs
        )
    else:
        raise MetricsError(f"unknown delta unit {delta_unit!r} (one of {', '.join(DELTA_UNITS)})")
    if not pairs:
        raise MetricsError(
            f"delta = {delta} ({delta_unit}) gives no pose pairs among {n} poses: use a smaller "
            "delta or a looser tolerance"
        )
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def rpe(
    reference: Trajectory,
    estimate: Trajectory,
    *,
    pose_relation: PoseRelation = "trans_part",
    delta: float = 1.0,
    delta_unit: DeltaUnit = "frames",
    rel_delta_tol: float = 0.1,
    all_pairs: bool = False,
    pairs_from_reference: bool = False,
    align_method: Alignment = "none",
    n_to_align: int = -1,
) -> TrajectoryError:
    """Relative pose error of associated trajectories (evo's ``rpe``; defaults are evo_rpe's)."""
    _check_relation(pose_relation)
    aligned, sim3 = align(estimate, reference, method=align_method, n_to_align=n_to_align)
    pairs = rpe_pairs(
        reference if pairs_from_reference else aligned,
        delta=delta,
        delta_unit=delta_unit,
        rel_delta_tol=rel_delta_tol,
        all_pairs=all_pairs,
    )
    i, j = pairs[:, 0], pairs[:, 1]
    if pose_relation in ("point_distance", "point_distance_error_ratio"):
        d_ref = np.linalg.norm(reference.positions_m[i] - reference.positions_m[j], axis=1)
        d_est = np.linalg.norm(aligned.positions_m[i] - aligned.positions_m[j], axis=1)
        errors = np.abs(d_ref - d_est)
        if pose_relation == "point_distance_error_ratio":
            keep = np.flatnonzero(d_ref)
            pairs, j = pairs[keep], j[keep]
            errors = errors[keep] / d_ref[keep] * 100.0
    else:
        q, p = reference.poses, aligned.poses
        q_rel = _inverse(q[i]) @ q[j]
        p_rel = _inverse(p[i]) @ p[j]
        errors = _reduce(_inverse(q_rel) @ p_rel, pose_relation)
    return TrajectoryError(
        metric="rpe",
        pose_relation=pose_relation,
        unit=_UNITS.get(pose_relation, ""),
        errors=errors,
        stamps_s=None if aligned.stamps_s is None else aligned.stamps_s[j],
        distances_m=reference.distances_m[j],
        stats=ErrorStatistics.of(errors),
        alignment=sim3,
        reference=reference,
        estimate=aligned,
        pairs=pairs,
    )


# -- one call -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class TrajectorySettings:
    """Everything that decides a trajectory score; defaults are evo_ape's / evo_rpe's."""

    metric: Literal["ape", "rpe"] = "ape"
    pose_relation: PoseRelation = "trans_part"
    align: Alignment = "none"
    n_to_align: int = -1
    max_diff_s: float = 0.01
    offset_s: float = 0.0
    delta: float = 1.0
    delta_unit: DeltaUnit = "frames"
    rel_delta_tol: float = 0.1
    all_pairs: bool = False
    pairs_from_reference: bool = False

    def __post_init__(self) -> None:
        if self.metric not in ("ape", "rpe"):
            raise MetricsError(f"unknown trajectory metric {self.metric!r} (ape or rpe)")
        _check_relation(self.pose_relation)
        if self.align not in ALIGNMENTS:
            raise MetricsError(f"unknown alignment {self.align!r} (one of {', '.join(ALIGNMENTS)})")
        if self.delta_unit not in DELTA_UNITS:
            raise MetricsError(f"unknown delta unit {self.delta_unit!r}")

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True, kw_only=True)
class TrajectoryReport:
    """A score with what it was computed from."""

    error: TrajectoryError
    settings: TrajectorySettings
    reference_poses: int
    estimate_poses: int
    matched_poses: int

    def as_dict(self) -> dict[str, Any]:
        """The JSON ``metrics traj --json`` prints."""
        return {
            **self.error.stats.as_dict(),
            "n": self.error.stats.n,
            "unit": self.error.unit,
            "metric": self.error.metric,
            "pose_relation": self.error.pose_relation,
            "reference_poses": self.reference_poses,
            "estimate_poses": self.estimate_poses,
            "matched_poses": self.matched_poses,
            "settings": self.settings.as_dict(),
            "alignment_sim3": self.error.alignment.tolist(),
        }


def evaluate_trajectory(
    reference: Trajectory, estimate: Trajectory, settings: TrajectorySettings | None = None
) -> TrajectoryReport:
    """Associate (when both have stamps), align and score, as ``evo_ape`` / ``evo_rpe`` do."""
    s = settings or TrajectorySettings()
    if reference.stamps_s is not None and estimate.stamps_s is not None:
        ref, est = associate(reference, estimate, max_diff_s=s.max_diff_s, offset_s=s.offset_s)
    else:
        _same_length(reference, estimate)
        ref, est = reference, estimate
    if s.metric == "ape":
        err = ape(
            ref, est, pose_relation=s.pose_relation, align_method=s.align, n_to_align=s.n_to_align
        )
    else:
        err = rpe(
            ref,
            est,
            pose_relation=s.pose_relation,
            delta=s.delta,
            delta_unit=s.delta_unit,
            rel_delta_tol=s.rel_delta_tol,
            all_pairs=s.all_pairs,
            pairs_from_reference=s.pairs_from_reference,
            align_method=s.align,
            n_to_align=s.n_to_align,
        )
    return TrajectoryReport(
        error=err,
        settings=s,
        reference_poses=reference.num_poses,
        estimate_poses=estimate.num_poses,
        matched_poses=ref.num_poses,
    )
