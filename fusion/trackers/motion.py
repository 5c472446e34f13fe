"""Motion models, vectorised over tracks: ``x`` is ``(N, d)``, ``P`` is ``(N, d, d)``.

* :class:`SortBoxModel` — SORT's and OC-SORT's constant-velocity filter on ``(u, v, s, r)``
  (centre, area, aspect ratio; 7-D state with the velocities of ``u, v, s``), with the
  original noise settings (``R[2:, 2:] *= 10``, ``P[4:, 4:] *= 1000``, ``P *= 10``,
  ``Q[-1, -1] *= 0.01``, ``Q[4:, 4:] *= 0.01``) and filterpy's Joseph-form update;
* :class:`XyahModel` — DeepSORT's and ByteTrack's 8-D filter on ``(x, y, a, h)`` and their
  velocities, with noise proportional to the box height (``1/20`` position, ``1/160``
  velocity) and the squared Mahalanobis gating distance;
* :class:`Box3DModel` — AB3DMOT's 10-D filter ``(x, y, z, θ, l, w, h, ẋ, ẏ, ż)``;
* :class:`CtrvModel` — the UKF-DeepSORT motion model: filterpy's
  ``UnscentedKalmanFilter`` per track on a constant-turn-rate-and-velocity state
  ``(x, y, v, ψ, ω, a, h)`` (box centre in pixels, speed in pixels per frame, heading, turn
  rate, aspect ratio, height), measured as DeepSORT's ``(x, y, a, h)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["CHI2INV95", "Box3DModel", "CtrvModel", "SortBoxModel", "XyahModel", "wrap_angle"]

F64 = npt.NDArray[np.float64]

CHI2INV95 = {1: 3.8415, 2: 5.9915, 3: 7.8147, 4: 9.4877, 5: 11.070, 6: 12.592, 7: 14.067,
             8: 15.507, 9: 16.919}
"""0.95 quantile of the chi-square distribution (DeepSORT's table)."""


def wrap_angle(theta: F64) -> F64:
    """Into ``[-π, π)`` (AB3DMOT's ``within_range``)."""
    return np.asarray((theta + np.pi) % (2 * np.pi) - np.pi, dtype=np.float64)


def _predict(x: F64, P: F64, F: F64, Q: F64) -> tuple[F64, F64]:
    return x @ F.T, F @ P @ F.T + Q


def _update_linear(x: F64, P: F64, z: F64, R: F64) -> tuple[F64, F64]:
    """Kalman update with ``H = [I 0]`` (the first ``m`` state components are measured):
    ``K = P H' S⁻¹``, ``x += K (z - H x)``, ``P -= K H P`` (filterpy's Joseph form is the same
    covariance for this optimal gain, up to rounding)."""
    m = z.shape[1]
    S = P[:, :m, :m] + R
    PHT = P[:, :, :m]
    K = PHT @ np.linalg.inv(S)
    x = x + np.einsum("nij,nj->ni", K, z - x[:, :m])
    P = P - K @ P[:, :m, :]
    return x, P


class _ConstantVelocity:
    """A constant-velocity filter whose first ``measured`` state components are measured and
    the next ones are the velocities of the components ``moving`` (constant ``P0``, ``Q``,
    ``R``)."""

    def __init__(self, *, measured: int, moving: tuple[int, ...], R: F64, P0: F64,
                 Q: F64) -> None:
        self.dim = measured + len(moving)
        F = np.eye(self.dim)
        for k, i in enumerate(moving):
            F[i, measured + k] = 1.0
        self.F, self.R, self.P0, self.Q = F, R, P0, Q

    def initiate(self, z: F64) -> tuple[F64, F64]:
        n, m = z.shape
        x = np.zeros((n, self.dim))
        x[:, :m] = z
        return x, np.broadcast_to(self.P0, (n, self.dim, self.dim)).copy()

    def update(self, x: F64, P: F64, z: F64) -> tuple[F64, F64]:
        return _update_linear(x, P, z, self.R)


class SortBoxModel(_ConstantVelocity):
    """SORT's Kalman filter on ``(u, v, s, r)`` (see the module text)."""

    def __init__(self) -> None:
        super().__init__(measured=4, moving=(0, 1, 2), R=np.diag([1.0, 1.0, 10.0, 10.0]),
                         P0=np.diag([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4]),
                         Q=np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 1e-4]))

    @staticmethod
    def to_z(xyxy: F64, *, eps: float = 0.0) -> F64:
        """``(u, v, s, r)``; OC-SORT adds ``1e-6`` to the height in ``r``."""
        w = xyxy[:, 2] - xyxy[:, 0]
        h = xyxy[:, 3] - xyxy[:, 1]
        return np.stack([xyxy[:, 0] + w / 2, xyxy[:, 1] + h / 2, w * h, w / (h + eps)], axis=1)

    @staticmethod
    def to_xyxy(x: F64) -> F64:
        with np.errstate(invalid="ignore"):
            w = np.sqrt(x[:, 2] * x[:, 3])
            h = x[:, 2] / w
        return np.stack([x[:, 0] - w / 2, x[:, 1] - h / 2, x[:, 0] + w / 2, x[:, 1] + h / 2],
                        axis=1)

    def predict(self, x: F64, P: F64) -> tuple[F64, F64]:
        x = x.copy()
        x[x[:, 6] + x[:, 2] <= 0, 6] = 0.0
        return _predict(x, P, self.F, self.Q)


class XyahModel:
    """DeepSORT's / ByteTrack's Kalman filter on ``(x, y, a, h)`` (see the module text)."""

    dim = 8

    def __init__(self, *, std_weight_position: float = 1.0 / 20,
                 std_weight_velocity: float = 1.0 / 160) -> None:
        self.wp = std_weight_position
        self.wv = std_weight_velocity
        F = np.eye(8)
        for i in range(4):
            F[i, 4 + i] = 1.0
        self.F = F

    def initiate(self, z: F64) -> tuple[F64, F64]:
        n = z.shape[0]
        x = np.zeros((n, 8))
        x[:, :4] = z
        h = z[:, 3]
        std = np.stack([2 * self.wp * h, 2 * self.wp * h, np.full(n, 1e-2), 2 * self.wp * h,
                        10 * self.wv * h, 10 * self.wv * h, np.full(n, 1e-5), 10 * self.wv * h],
                       axis=1)
        return x, _diag(std**2)

    def predict(self, x: F64, P: F64) -> tuple[F64, F64]:
        h = x[:, 3]
        n = x.shape[0]
        std = np.stack([self.wp * h, self.wp * h, np.full(n, 1e-2), self.wp * h,
                        self.wv * h, self.wv * h, np.full(n, 1e-5), self.wv * h], axis=1)
        return _predict(x, P, self.F, _diag(std**2))

    def project(self, x: F64, P: F64) -> tuple[F64, F64]:
        h = x[:, 3]
        std = np.stack([self.wp * h, self.wp * h, np.full(x.shape[0], 1e-1), self.wp * h],
                       axis=1)
        return x[:, :4], P[:, :4, :4] + _diag(std**2)

    def update(self, x: F64, P: F64, z: F64) -> tuple[F64, F64]:
        zp, S = self.project(x, P)
        PHT = P[:, :, :4]
        K = np.linalg.solve(S, PHT.transpose(0, 2, 1)).transpose(0, 2, 1)
        x = x + np.einsum("nij,nj->ni", K, z - zp)
        P = P - K @ S @ K.transpose(0, 2, 1)
        return x, P

    def gating_distance(self, x: F64, P: F64, z: F64) -> F64:
        """``(N, M)`` squared Mahalanobis distance of each measurement to each track."""
        zp, S = self.project(x, P)
        return mahalanobis(zp, S, z)

    @staticmethod
    def to_xyxy(x: F64) -> F64:
        w = x[:, 2] * x[:, 3]
        return np.stack([x[:, 0] - w / 2, x[:, 1] - x[:, 3] / 2, x[:, 0] + w / 2,
                         x[:, 1] + x[:, 3] / 2], axis=1)


def mahalanobis(zp: F64, S: F64, z: F64) -> F64:
    d = z[np.newaxis, :, :] - zp[:, np.newaxis, :]
    Si = np.linalg.inv(S)
    return np.asarray(np.einsum("nmi,nij,nmj->nm", d, Si, d), dtype=np.float64)


def _diag(values: F64) -> F64:
    n, d = values.shape
    out = np.zeros((n, d, d))
    idx = np.arange(d)
    out[:, idx, idx] = values
    return out


class Box3DModel(_ConstantVelocity):
    """AB3DMOT's constant-velocity filter ``(x, y, z, θ, l, w, h, ẋ, ẏ, ż)``: ``P0`` 10 on
    the box, 10 000 on the velocities; ``Q`` 1, 0.01 on the velocities; ``R`` 1."""

    def __init__(self) -> None:
        super().__init__(measured=7, moving=(0, 1, 2), R=np.eye(7),
                         P0=np.diag([10.0] * 7 + [1e4] * 3), Q=np.diag([1.0] * 7 + [0.01] * 3))

    def predict(self, x: F64, P: F64) -> tuple[F64, F64]:
        x, P = _predict(x, P, self.F, self.Q)
        x[:, 3] = wrap_angle(x[:, 3])
        return x, P

    def update(self, x: F64, P: F64, z: F64) -> tuple[F64, F64]:
        x = x.copy()
        z = z.copy()
        x[:, 3], z[:, 3] = orientation_correction(x[:, 3], z[:, 3])
        x, P = _update_linear(x, P, z, self.R)
        x[:, 3] = wrap_angle(x[:, 3])
        return x, P


def orientation_correction(pred: F64, obs: F64) -> tuple[F64, F64]:
    """AB3DMOT's heading correction: turn the prediction by π when it is more than 90° from
    the observation, then move it by 2π so the two differ by less than 90°."""
    pred = wrap_angle(pred)
    obs = wrap_angle(obs)
    d = np.abs(obs - pred)
    flip = (d > np.pi / 2) & (d < 3 * np.pi / 2)
    pred = np.where(flip, wrap_angle(pred + np.pi), pred)
    d = np.abs(obs - pred)
    far = d >= 3 * np.pi / 2
    pred = np.where(far & (obs > 0), pred + 2 * np.pi, np.where(far, pred - 2 * np.pi, pred))
    return pred, obs


class CtrvModel:
    """Constant turn rate and velocity in the image, one filterpy UKF per track.

    Noise follows DeepSORT's height-proportional weights: measurement ``R`` as DeepSORT's
    projection; process noise ``σp·h`` on the position and height, ``√2·σv·h`` on the speed,
    ``heading_std_rad`` on the heading, ``turn_std_rad`` on the turn rate, 0.01 on the aspect
    ratio. Sigma points: Van der Merwe's with ``alpha=1, beta=2, kappa=0``.
    """

    dim = 7

    def __init__(self, *, std_weight_position: float = 1.0 / 20,
                 std_weight_velocity: float = 1.0 / 160, heading_std_rad: float = 0.1,
                 turn_std_rad: float = 0.05) -> None:
        self.wp = std_weight_position
        self.wv = std_weight_velocity
        self.heading_std = heading_std_rad
        self.turn_std = turn_std_rad

    @staticmethod
    def fx(x: F64, dt: float) -> F64:
        px, py, v, yaw, w, a, h = x
        if abs(w) > 1e-4:
            px2 = px + v / w * (math.sin(yaw + w * dt) - math.sin(yaw))
            py2 = py + v / w * (math.cos(yaw) - math.cos(yaw + w * dt))
        else:
            px2 = px + v * math.cos(yaw) * dt
            py2 = py + v * math.sin(yaw) * dt
        return np.array([px2, py2, v, yaw + w * dt, w, a, h])

    @staticmethod
    def hx(x: F64) -> F64:
        return np.array([x[0], x[1], x[5], x[6]])

    @staticmethod
    def _residual_x(a: F64, b: F64) -> F64:
        d = a - b
        d[3] = (d[3] + np.pi) % (2 * np.pi) - np.pi
        return d

    @staticmethod
    def _mean_x(sigmas: F64, wm: F64) -> F64:
        x = np.dot(wm, sigmas)
        x[3] = math.atan2(float(np.dot(wm, np.sin(sigmas[:, 3]))),
                          float(np.dot(wm, np.cos(sigmas[:, 3]))))
        return np.asarray(x, dtype=np.float64)

    def _r_matrix(self, h: float) -> F64:
        s = self.wp * h
        return np.diag([s * s, s * s, 1e-2, s * s])

    def _q_matrix(self, h: float) -> F64:
        sp, sv = self.wp * h, math.sqrt(2.0) * self.wv * h
        return np.diag([sp * sp, sp * sp, sv * sv, self.heading_std**2, self.turn_std**2,
                        1e-4, sp * sp])

    def initiate(self, z: F64) -> list[Any]:
        """One filter per measurement ``(x, y, a, h)``."""
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        out = []
        for row in z:
            points = MerweScaledSigmaPoints(7, alpha=1.0, beta=2.0, kappa=0.0,
                                            subtract=self._residual_x)
            f = UnscentedKalmanFilter(dim_x=7, dim_z=4, dt=1.0, hx=self.hx, fx=self.fx,
                                      points=points, x_mean_fn=self._mean_x,
                                      residual_x=self._residual_x)
            h = float(row[3])
            f.x = np.array([row[0], row[1], 0.0, 0.0, 0.0, row[2], h])
            sp, sv = 2 * self.wp * h, 10 * math.sqrt(2.0) * self.wv * h
            f.P = np.diag([sp * sp, sp * sp, sv * sv, math.pi**2, 0.1**2, 1e-4, sp * sp])
            f.R = self._r_matrix(h)
            out.append(f)
        return out

    def predict(self, filters: list[Any]) -> None:
        for f in filters:
            f.Q = self._q_matrix(float(f.x[6]))
            f.predict()

    def update(self, f: Any, z: F64) -> None:
        f.R = self._r_matrix(float(f.x[6]))
        f.update(z)

    def projected(self, filters: list[Any]) -> tuple[F64, F64]:
        """Predicted measurement ``(N, 4)`` and its covariance ``(N, 4, 4)`` (``hx`` selects
        state components, so the projection is exact)."""
        n = len(filters)
        zp = np.zeros((n, 4))
        S = np.zeros((n, 4, 4))
        idx = np.array([0, 1, 5, 6])
        for i, f in enumerate(filters):
            zp[i] = f.x[idx]
            S[i] = f.P[np.ix_(idx, idx)] + self._r_matrix(float(f.x[6]))
        return zp, S

    @staticmethod
    def motion(filters: list[Any]) -> tuple[F64, F64]:
        """Speed (pixels per frame, ≥ 0) and direction of motion (rad) of each track."""
        v = np.array([float(f.x[2]) for f in filters])
        yaw = np.array([float(f.x[3]) for f in filters])
        return np.abs(v), np.where(v < 0, yaw + np.pi, yaw)
