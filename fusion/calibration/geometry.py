"""Rigid-body maths and the four-hole board: rotation vectors, quaternions, Kabsch, the board's
circle centres and its radar reflector, and the checks that reject a bad board detection.

Conventions: a pose ``(R, t)`` of frame B in frame A maps ``p_A = R p_B + t``; quaternions are
``x, y, z, w``. The board frame has x to the right and y up as seen from the front, z towards
the viewer, its origin at the centre of the four holes; the centres are ordered top-left,
top-right, bottom-left, bottom-right (the order of Domhof et al.'s tool).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "BOARD",
    "Board",
    "board_reason",
    "kabsch",
    "matrices_of_rotvecs",
    "matrix_of_quat",
    "matrix_of_rotvec",
    "quat_of_matrix",
    "radar_targets",
    "rotation_angle_deg",
    "rotvec_of_matrix",
    "to_homogeneous",
]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class Board:
    """The calibration board: a plate with four circular holes on a square and a trihedral
    corner reflector behind its centre (defaults: the board of Domhof et al., ICRA 2019)."""

    spacing_m: float = 0.24
    """Distance between neighbouring hole centres (the square's side)."""
    hole_radius_m: float = 0.075
    width_m: float = 1.5
    height_m: float = 1.0
    radar_offset_m: float = 0.105
    """How far behind the front face the reflector's phase centre is."""
    pattern_offset_m: tuple[float, float] | None = (0.0, 0.0)
    """Where the holes' centre is on the plate (right, up from the plate's centre; the board
    of Domhof et al. is symmetric). The cloud detector then also fits the plate's outline;
    ``None``: unknown, the holes alone place the pattern."""

    @property
    def centres_in_board(self) -> F64:
        """``(4, 3)`` hole centres in the board frame: TL, TR, BL, BR."""
        h = self.spacing_m / 2
        return np.array([[-h, h, 0.0], [h, h, 0.0], [-h, -h, 0.0], [h, -h, 0.0]])

    @property
    def reflector_in_board(self) -> F64:
        """``(3,)`` the reflector in the board frame (behind the plate: -z)."""
        return np.array([0.0, 0.0, -self.radar_offset_m])


BOARD = Board()


def matrix_of_rotvec(v: npt.ArrayLike) -> F64:
    """Rotation matrix of a rotation vector (axis × angle, radians)."""
    out: F64 = matrices_of_rotvecs(np.asarray(v, dtype=np.float64).reshape(1, 3))[0]
    return out


def matrices_of_rotvecs(v: F64) -> F64:
    """``(N, 3)`` rotation vectors → ``(N, 3, 3)`` matrices (Rodrigues, exact at 0)."""
    theta = np.linalg.norm(v, axis=1)
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    k = v / safe[:, None]
    kx, ky, kz = k[:, 0], k[:, 1], k[:, 2]
    zero = np.zeros_like(kx)
    cross = np.stack(
        [zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], axis=1
    ).reshape(-1, 3, 3)
    s = np.where(small, 0.0, np.sin(theta))[:, None, None]
    c = np.where(small, 0.0, 1.0 - np.cos(theta))[:, None, None]
    eye = np.broadcast_to(np.eye(3), cross.shape)
    return eye + s * cross + c * (cross @ cross)


def rotvec_of_matrix(r: F64) -> F64:
    """Rotation vector of a rotation matrix (stable near 0 and near π)."""
    return _rotvec_of_quat(quat_of_matrix(r))


def _rotvec_of_quat(q: F64) -> F64:
    x, y, z, w = (float(v) for v in q)
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-15:
        return np.zeros(3)
    angle = 2.0 * math.atan2(n, w)
    return np.array([x, y, z], dtype=np.float64) * (angle / n)


def quat_of_matrix(r: F64) -> F64:
    """Unit quaternion ``x, y, z, w`` (w ≥ 0) of a rotation matrix."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    out = np.array(q) / np.linalg.norm(q)
    res: F64 = -out if out[3] < 0 else out
    return res


def matrix_of_quat(q: npt.ArrayLike) -> F64:
    """Rotation matrix of a quaternion ``x, y, z, w`` (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def to_homogeneous(r: F64, t: F64) -> F64:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def rotation_angle_deg(r_a: F64, r_b: F64) -> float:
    """Angle of the rotation between two rotation matrices, in degrees."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def kabsch(src: F64, dst: F64) -> tuple[F64, F64]:
    """The rigid ``(R, t)`` minimising ``Σ |R src_i + t − dst_i|²`` (``(N, 3)`` each)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cd - r @ cs


def radar_targets(centres: F64, offset_m: float) -> F64:
    """``(L, 4, 3)`` hole centres → ``(L, 3)`` reflector positions in the same frame: the mean of
    the centres moved ``offset_m`` along the board normal pointing away from the frame's origin
    (behind the plate as seen by the sensor), as Domhof et al.'s tool places it."""
    mean = centres.mean(axis=1)
    d = centres - mean[:, None, :]
    _u, _s, vt = np.linalg.svd(d)
    normal = vt[:, 2, :]
    flip = np.einsum("ij,ij->i", mean, normal) < 0
    normal = np.where(flip[:, None], -normal, normal)
    out: F64 = mean + offset_m * normal
    return out


def board_reason(centres: F64, board: Board, *, tolerance: float = 0.25) -> str | None:
    """Why four detected centres ``(4, 3)`` are not the board, or ``None`` when they are.

    Checks: finite; the four sides within ``tolerance`` (relative) of the spacing; the ratio of
    the diagonals to the sides √2 ± 0.3 (Domhof et al.'s test); the four points in one plane
    (within a quarter of the spacing).
    """
    if centres.shape != (4, 3):
        return f"{centres.shape[0]} centres (the board has 4)"
    if not np.isfinite(centres).all():
        return "a centre is not finite"
    i, j = np.triu_indices(4, 1)
    dist = np.sort(np.linalg.norm(centres[i] - centres[j], axis=1))
    sides, diagonals = dist[:4], dist[4:]
    worst = float(np.max(np.abs(sides / board.spacing_m - 1.0)))
    if worst > tolerance:
        return (f"wrong spacing: sides {', '.join(f'{s:.3f}' for s in sides)} m, "
                f"expected {board.spacing_m:.3f} m ± {tolerance:.0%}")
    if sides[0] <= 0 or abs(diagonals[-1] / sides[0] - math.sqrt(2.0)) >= 0.3:
        return f"not a square: diagonal/side {diagonals[-1] / max(sides[0], 1e-12):.2f}"
    flat = np.linalg.svd(centres - centres.mean(axis=0), compute_uv=False)[2]
    if flat > board.spacing_m / 4:
        return f"not planar: {flat:.3f} m off the centres' plane"
    return None
