"""Small drawing helpers the message converters share: growing trajectories, covariance
ellipsoids, arrows in a frame, pose arrays.

Each is one function of the :class:`~replay.rerun_sink.stream.SinkStream` and plain numbers, so
that converters stay table-driven one-liners and a later batching pass can replace the
``stream.log`` calls by column sends without touching them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import rerun as rr

from replay.rerun_sink.stream import TRAJECTORY, SinkStream, _quat_matrix, _quat_rotate_x

__all__ = [
    "TRAJECTORY",
    "arrow",
    "covariance_ellipsoid",
    "pose_arrows",
    "trajectory",
]

F64 = npt.NDArray[np.float64]

ELLIPSOID_CACHE = 1024
"""Covariances remembered with their ellipsoid (drivers often send the same one)."""
UNKNOWN_VARIANCE_M2 = 1e3
"""Position variances at or above this are read as "not estimated"."""


def trajectory(out: SinkStream, entity: str, *, frame_id: str,
               position_m: Sequence[float]) -> None:  # fmt: skip
    """Extend the growing path of ``entity`` (see :meth:`SinkStream.trajectory`)."""
    out.trajectory(entity, frame_id=frame_id, position_m=position_m)


def covariance_ellipsoid(
    out: SinkStream,
    entity: str,
    *,
    frame_id: str,
    center_m: Sequence[float],
    covariance: npt.ArrayLike,
    sigma: float = 1.0,
) -> None:
    """The position part of a 6×6 (or 3×3) covariance as a ``sigma`` ellipsoid at
    ``<entity>/covariance`` (a flat one where a variance is 0, as for a 2D pose)."""
    cov = np.asarray(covariance, dtype=np.float64).reshape(-1)
    key = (cov.tobytes(), sigma)
    if key in out.ellipsoids:  # drivers often repeat their covariance
        shape = out.ellipsoids[key]
    else:
        shape = ellipsoid_shape(cov, sigma)
        if len(out.ellipsoids) >= ELLIPSOID_CACHE:
            out.ellipsoids.clear()
        out.ellipsoids[key] = shape
    if shape is None:
        return
    half, quaternion = shape
    path = f"{entity}/covariance"
    out.ensure_frame(path, frame_id)
    out.static_once(path, f"ellipsoid {sigma:g}", lambda: rr.Ellipsoids3D.from_fields(
        colors=[(120, 200, 255, 90)], fill_mode=rr.components.FillMode.Solid,
        labels=[f"{sigma:g}σ"], show_labels=False))  # fmt: skip
    out.row(path, rr.Ellipsoids3D,
            centers=np.array([[float(v) for v in center_m]], dtype=np.float64),
            half_sizes=half, quaternions=quaternion)  # fmt: skip


def ellipsoid_shape(cov: F64, sigma: float) -> tuple[F64, F64] | None:
    """Half sizes ``(1, 3)`` and quaternion ``(1, 4)`` of the ``sigma`` ellipsoid of the
    position part of a flat 6×6 or 3×3 covariance; ``None`` when there is nothing to draw."""
    if cov.size == 36:
        m = cov.reshape(6, 6)[:3, :3]
    elif cov.size == 9:
        m = cov.reshape(3, 3)
    else:
        return None
    m = (m + m.T) / 2.0
    if not np.isfinite(m).all():
        return None
    # Variances of 1e3 m² and more are how drivers say "not estimated" (1e6 for z of a 2D
    # robot): that axis is drawn flat rather than as a kilometre-wide shell.
    unknown = np.diag(m) >= UNKNOWN_VARIANCE_M2
    m[unknown, :] = 0.0
    m[:, unknown] = 0.0
    if not np.any(m):
        return None
    values, vectors = np.linalg.eigh(m)
    half = sigma * np.sqrt(np.clip(values, 0.0, None))
    half = np.maximum(half, 1e-3)
    if np.linalg.det(vectors) < 0:
        vectors[:, 2] = -vectors[:, 2]
    return half.reshape(1, 3), np.array([_matrix_quat(vectors)], dtype=np.float64)


def _matrix_quat(r: F64) -> tuple[float, float, float, float]:
    """A rotation matrix as a unit quaternion (x, y, z, w)."""
    t = float(np.trace(r))
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        w, x = 0.25 * s, (r[2, 1] - r[1, 2]) / s
        y, z = (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        w, x = (r[2, 1] - r[1, 2]) / s, 0.25 * s
        y, z = (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        w, x = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s
        y, z = 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        w, x = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s
        y, z = (r[1, 2] + r[2, 1]) / s, 0.25 * s
    return (float(x), float(y), float(z), float(w))


def arrow(
    out: SinkStream,
    entity: str,
    *,
    frame_id: str,
    vector: Sequence[float],
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    color: tuple[int, int, int] = (255, 120, 40),
    label: str | None = None,
) -> None:
    """One arrow in ``frame_id`` (a velocity, a force)."""
    v = [float(c) for c in vector]
    if not all(math.isfinite(c) for c in v):
        return
    out.ensure_frame(entity, frame_id)
    out.static_once(entity, "arrow", lambda: rr.Arrows3D.from_fields(
        colors=[color], labels=[label] if label else None))  # fmt: skip
    out.row(entity, rr.Arrows3D, origins=np.array([[float(c) for c in origin]], np.float64),
            vectors=np.array([v], dtype=np.float64))  # fmt: skip


def pose_arrows(
    out: SinkStream,
    entity: str,
    *,
    frame_id: str,
    positions_m: Sequence[Sequence[float]],
    rotations_xyzw: Sequence[Sequence[float]],
    arrow_m: float = 0.3,
) -> None:
    """Many poses (a PoseArray, a particle cloud) as heading arrows."""
    n = len(positions_m)
    origins = np.asarray(positions_m, dtype=np.float64).reshape(n, 3)
    heads = np.asarray([_quat_rotate_x(q) for q in rotations_xyzw],
                       dtype=np.float64).reshape(n, 3)  # fmt: skip
    out.ensure_frame(entity, frame_id)
    out.static_once(entity, "pose arrows", lambda: rr.Arrows3D.from_fields(
        colors=[(90, 200, 120)]))  # fmt: skip
    out.row(entity, rr.Arrows3D, origins=origins, vectors=heads * arrow_m)


def transform_points(points: F64, translation: Sequence[float],
                     rotation_xyzw: Sequence[float]) -> F64:  # fmt: skip
    """``points`` (N, 3) in a pose's frame → in its parent's."""
    out: F64 = points @ _quat_matrix(rotation_xyzw).T + np.asarray(translation, dtype=np.float64)
    return out
