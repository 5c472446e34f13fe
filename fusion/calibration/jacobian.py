"""The analytic Jacobian of PSE's residuals (:mod:`fusion.calibration.solver`): every detection
against the board model, with respect to its sensor's pose and its board's pose.

With rotation vectors ``ω`` (``R = exp([ω]×)``), a small change ``δ`` moves ``R p`` by
``−[R p]× J_l(ω) δ``, ``J_l`` the left Jacobian of SO(3). A board centre ``c`` is
``X = R_b c + t_b`` in the reference, ``Y = R_s X + t_s`` in the sensor; a radar's reflector is
``t_b ± d·R_b e_z``. What the sensor reports is ``Y`` (LiDAR, depth camera, a camera's 3D
centres, a 3D radar), its distorted projection (a camera's pixels) or its range and azimuth on
the radar's plane (a 2D radar); their derivatives with respect to ``Y`` close the chain.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import Intrinsics, SensorDetections
from fusion.calibration.geometry import Board, matrices_of_rotvecs

__all__ = ["left_jacobians", "pixel_jacobian", "pse_jacobian", "radar_plane_jacobian"]

F64 = npt.NDArray[np.float64]
Block = tuple[SensorDetections, int, npt.NDArray[np.intp], F64, bool]


def _skew(v: F64) -> F64:
    """``(..., 3)`` → ``(..., 3, 3)`` cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1),
                     np.stack([-y, x, z], -1)], -2)


def left_jacobians(omega: F64) -> F64:
    """``(N, 3)`` rotation vectors → ``(N, 3, 3)`` left Jacobians of SO(3)."""
    theta = np.linalg.norm(omega, axis=1)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(t)) / t**2)
    b = np.where(small, 1 / 6 - theta**2 / 120, (t - np.sin(t)) / t**3)
    w = _skew(omega)
    out: F64 = np.eye(3) + a[:, None, None] * w + b[:, None, None] * (w @ w)
    return out


def pixel_jacobian(intr: Intrinsics, y: F64) -> F64:
    """``(..., 3)`` points in the optical frame → ``(..., 2, 3)`` derivatives of their
    distorted pixels (:meth:`Intrinsics.project`)."""
    z = y[..., 2]
    x, v = y[..., 0] / z, y[..., 1] / z
    k1, k2, p1, p2, k3 = (float(c) for c in intr.dist[:5])
    r2 = x * x + v * v
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = 2 * (k1 + 2 * k2 * r2 + 3 * k3 * r2 * r2)  # d radial / d r2, times 2
    dxd_dx = radial + x * dr * x + 2 * p1 * v + 6 * p2 * x
    dxd_dy = x * dr * v + 2 * p1 * x + 2 * p2 * v
    dyd_dx = v * dr * x + 2 * p1 * x + 2 * p2 * v
    dyd_dy = radial + v * dr * v + 6 * p1 * v + 2 * p2 * x
    k = intr.k
    du_dx = k[0, 0] * dxd_dx + k[0, 1] * dyd_dx
    du_dy = k[0, 0] * dxd_dy + k[0, 1] * dyd_dy
    dv_dx, dv_dy = k[1, 1] * dyd_dx, k[1, 1] * dyd_dy
    # (x, y) = (Y0 / Y2, Y1 / Y2)
    inv = 1.0 / z
    zero = np.zeros_like(z)
    dn = np.stack([np.stack([inv, zero, -x * inv], -1), np.stack([zero, inv, -v * inv], -1)],
                  -2)
    dd = np.stack([np.stack([du_dx, du_dy], -1), np.stack([dv_dx, dv_dy], -1)], -2)
    out: F64 = dd @ dn
    return out


def radar_plane_jacobian(y: F64) -> F64:
    """``(..., 3)`` → ``(..., 2, 3)`` derivatives of ``(ρ cos a, ρ sin a)``, ``ρ = |Y|``,
    ``a = atan2(Y1, Y0)`` (:func:`~fusion.calibration.model.radar_plane`)."""
    rho = np.linalg.norm(y, axis=-1)
    h = np.hypot(y[..., 0], y[..., 1])
    c, s = y[..., 0] / h, y[..., 1] / h
    drho = y / rho[..., None]
    # d(cos a)/dY and d(sin a)/dY
    dc = np.stack([s * s / h, -c * s / h, np.zeros_like(h)], -1)
    ds = np.stack([-c * s / h, c * c / h, np.zeros_like(h)], -1)
    out: F64 = np.stack([drho * c[..., None] + rho[..., None] * dc,
                         drho * s[..., None] + rho[..., None] * ds], -2)
    return out


def pse_jacobian(x: F64, blocks: Sequence[Block], sigmas: Mapping[str, F64], *,
                 n_sensors: int, board: Board) -> F64:
    """The Jacobian ``(M, 6·(S + B))`` of PSE's weighted residuals at ``x`` (sensor poses,
    then board poses), rows in the order of the residuals."""
    ns = 6 * n_sensors
    ps, pb = x[:ns].reshape(-1, 6), x[ns:].reshape(-1, 6)
    rs, ts = matrices_of_rotvecs(ps[:, :3]), ps[:, 3:]
    rb, tb = matrices_of_rotvecs(pb[:, :3]), pb[:, 3:]
    jl_s, jl_b = left_jacobians(ps[:, :3]), left_jacobians(pb[:, :3])
    rc = np.matmul(rb, board.centres_in_board.T).transpose(0, 2, 1)  # (B, 4, 3)
    centres = rc + tb[:, None, :]
    d_centres = -_skew(rc) @ jl_b[:, None]  # (B, 4, 3, 3) d X / d ω_b
    normal = rb[:, :, 2]
    sign = np.where(np.einsum("bi,bi->b", tb, normal) < 0, -1.0, 1.0)
    targets = tb + board.radar_offset_m * sign[:, None] * normal
    d_targets = (board.radar_offset_m * sign)[:, None, None] * (-_skew(normal) @ jl_b)
    rows = []
    for s, k, idx, _y, px in blocks:
        radar = s.is_radar
        p = targets[idx][:, None, :] if radar else centres[idx]
        dp = d_targets[idx][:, None] if radar else d_centres[idx]  # (n, K, 3, 3)
        n, kk = p.shape[:2]
        eye = np.broadcast_to(np.eye(3), (n, kk, 3, 3))
        if k >= 0:
            rp = p @ rs[k].T
            yy = rp + ts[k]
            dy_wb, dy_tb = rs[k] @ dp, np.broadcast_to(rs[k], (n, kk, 3, 3))
            dy_ws = -_skew(rp) @ jl_s[k]
        else:
            yy, dy_wb, dy_tb = p, dp, eye
        if s.kind == "radar":
            g = radar_plane_jacobian(yy)
        elif px and s.intrinsics is not None:
            g = pixel_jacobian(s.intrinsics, yy)
        else:
            g = eye
        w = (1.0 / np.asarray(sigmas[s.name], dtype=np.float64))[:, None]
        dim = g.shape[-2]
        block = np.zeros((n, kk, dim, x.size))
        cols_b = ns + 6 * idx
        for j in range(3):
            block[np.arange(n), :, :, cols_b + j] = (g @ dy_wb[..., j:j + 1])[..., 0] * w.T
            block[np.arange(n), :, :, cols_b + 3 + j] = (g @ dy_tb[..., j:j + 1])[..., 0] * w.T
        if k >= 0:
            block[:, :, :, 6 * k:6 * k + 3] = (g @ dy_ws) * w
            block[:, :, :, 6 * k + 3:6 * k + 6] = g * w
        rows.append(block.reshape(-1, x.size))
    return np.vstack(rows) if rows else np.zeros((0, x.size))
