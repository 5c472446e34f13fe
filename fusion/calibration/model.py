"""What each sensor would observe of a board, and the residual of one sensor pair.

The solvers (:mod:`fusion.calibration.solver`) build their residuals from these few functions:
a LiDAR, a depth camera or a camera (stereo or PnP) observes the four hole centres in its frame;
a 2D radar observes the reflector's range and azimuth as a point on its plane (the elevation is
lost: ``(r cos a, r sin a)``); a 3D radar observes the reflector's position; a camera with
intrinsics observes the centres in pixels.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import Intrinsics, SensorDetections
from fusion.calibration.geometry import Board, matrices_of_rotvecs, radar_targets

__all__ = [
    "apply",
    "board_points",
    "observe",
    "poses_of",
    "predict_pair",
    "radar_plane",
    "targets_of_poses",
]

F64 = npt.NDArray[np.float64]


def poses_of(params: F64) -> tuple[F64, F64]:
    """``(N·6,)`` rotation vectors and translations → ``(N, 3, 3)`` and ``(N, 3)``."""
    p = params.reshape(-1, 6)
    return matrices_of_rotvecs(p[:, :3]), p[:, 3:]


def apply(r: F64, t: F64, points: F64) -> F64:
    """``R p + t`` for ``(..., 3)`` points (one transform)."""
    return points @ r.T + t


def radar_plane(points: F64) -> F64:
    """``(..., 3)`` points in a 2D radar's frame → ``(..., 2)`` what it reports: range and
    azimuth kept, elevation set to zero."""
    rng = np.linalg.norm(points, axis=-1)
    az = np.arctan2(points[..., 1], points[..., 0])
    return np.stack([rng * np.cos(az), rng * np.sin(az)], axis=-1)


def board_points(r_boards: F64, t_boards: F64, board: Board) -> F64:
    """``(L, 4, 3)`` hole centres of boards at poses ``(L, 3, 3)``, ``(L, 3)``."""
    c = board.centres_in_board
    out: F64 = np.matmul(r_boards, c.T).transpose(0, 2, 1) + t_boards[:, None, :]
    return out


def targets_of_poses(r_boards: F64, t_boards: F64, board: Board) -> F64:
    """``(L, 3)`` reflectors of boards at these poses: behind the plate as seen from the
    frame's origin (the normal is the board's ±z, flipped away from the origin)."""
    normal = r_boards[:, :, 2]
    flip = np.einsum("li,li->l", t_boards, normal) < 0
    normal = np.where(flip[:, None], -normal, normal)
    return t_boards + board.radar_offset_m * normal


def observe(sensor: SensorDetections, points_in_sensor: F64, *, pixels: bool) -> F64:
    """What ``sensor`` reports of board centres ``(L, 4, 3)`` (radar: reflectors ``(L, 1, 3)``)
    given in its own frame; ``pixels`` projects a camera's centres with its intrinsics."""
    if sensor.kind == "radar":
        return radar_plane(points_in_sensor)
    if pixels:
        intr: Intrinsics | None = sensor.intrinsics
        if intr is None:  # checked by the solver before
            raise ValueError(f"{sensor.name} has no intrinsics")
        return intr.project(points_in_sensor)
    return points_in_sensor


def predict_pair(
    r_ab: F64, t_ab: F64, a_points: F64, b: SensorDetections, board: Board
) -> F64:
    """Prediction of mapping sensor a's centres ``(n, 4, 3)`` into sensor b's frame with
    ``p_b = R p_a + t`` against b's detections at the same ``n`` locations (``(n, K, D)``).

    For a radar b, a's centres become reflectors first (in a's frame, as Domhof et al. do)."""
    q = radar_targets(a_points, board.radar_offset_m)[:, None, :] if b.is_radar else a_points
    return observe(b, apply(r_ab, t_ab, q), pixels=False)
