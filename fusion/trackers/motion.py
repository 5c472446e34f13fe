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


class _ConstantVelocity:
    """A constant-velocity Kalman filter whose first ``measured`` state components are measured
    and the next ``moving`` are the velocities of the first ``moving`` ones, with diagonal
    ``P0``, ``Q`` and ``R``.

    No matrix of the filter couples a coordinate with anything but its own velocity, so ``P``
    keeps that pattern from birth on: the innovation covariance ``S = H P H' + R`` is diagonal
    and each row of the gain ``K = P H' S⁻¹`` has one non-zero entry. :meth:`predict` and
    :meth:`update` compute with those entries only — elementwise over tracks, no matrix
    product or inverse — and give the same numbers as ``F P F' + Q`` and ``P - K H P`` with
    LAPACK's inverse (each of their sums has one non-zero term; ``inv`` of a diagonal matrix
    is ``1 / s``).
    """

    def __init__(self, *, measured: int, moving: int, r_diag: tuple[float, ...],
                 p0_diag: tuple[float, ...], q_diag: tuple[float, ...]) -> None:
        self.measured = measured
        self.moving = moving
        self.dim = measured + moving
        self.F = np.eye(self.dim)
        self.F[np.arange(moving), measured + np.arange(moving)] = 1.0
        self.R, self.P0, self.Q = np.diag(r_diag), np.diag(p0_diag), np.diag(q_diag)
        self._r = np.asarray(r_diag)
        self._q = np.asarray(q_diag)
        self._diag = np.arange(self.dim)
        self._measured_of = np.r_[np.arange(measured), np.arange(moving)]
        """For each state component, the measured component it is (or is the velocity of)."""

    def initiate(self, z: F64) -> tuple[F64, F64]:
        n, m = z.shape
        x = np.zeros((n, self.dim))
        x[:, :m] = z
        return x, np.broadcast_to(self.P0, (n, self.dim, self.dim)).copy()

    def predict(self, x: F64, P: F64) -> tuple[F64, F64]:
        """``F x`` and ``F P F' + Q`` (new arrays)."""
        x, P = x.copy(), P.copy()
        self.predict_in_place(x, P)
        return x, P

    def predict_in_place(self, x: F64, P: F64) -> None:
        """:meth:`predict` into ``x`` and ``P`` (a tracker's table)."""
        _move(x, P, self.measured, self.moving)
        _diagonal(P)[...] += self._q

    def update(self, x: F64, P: F64, z: F64) -> tuple[F64, F64]:
        """The Kalman update with ``H = [I 0]``: ``K = P H' S⁻¹``, ``x + K (z - H x)``,
        ``P - K H P`` (filterpy's Joseph form is the same covariance for this optimal gain, up
        to rounding)."""
        m, b = self.measured, self._measured_of
        inv_s = 1.0 / (_diagonal(P)[:, :m] + self._r)
        k = P[:, self._diag, b] * inv_s[:, b]
        x = x + k * (z - x[:, :m])[:, b]
        P = P - k[:, :, np.newaxis] * P[:, b, :]
        return x, P


def _diagonal(P: F64) -> F64:
    """The diagonals ``(N, d)`` of ``(N, d, d)`` matrices, a view (writes go to ``P``)."""
    return np.asarray(np.einsum("nii->ni", P), dtype=np.float64)


def _move(x: F64, P: F64, measured: int, moving: int) -> None:
    """``x ← F x`` and ``P ← F P F'`` in place for ``F`` = identity plus the velocity
    ``measured + k`` added to component ``k < moving``."""
    vel = slice(measured, measured + moving)
    x[:, :moving] += x[:, vel]
    P[:, :moving, :] += P[:, vel, :]
    P[:, :, :moving] += P[:, :, vel]


class SortBoxModel(_ConstantVelocity):
    """SORT's Kalman filter on ``(u, v, s, r)`` (see the module text)."""

    def __init__(self) -> None:
        super().__init__(measured=4, moving=3, r_diag=(1.0, 1.0, 10.0, 10.0),
                         p0_diag=(10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4),
                         q_diag=(1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 1e-4))

    @staticmethod
    def to_z(xyxy: F64, *, eps: float = 0.0) -> F64:
        """``(u, v, s, r)``; OC-SORT adds ``1e-6`` to the height in ``r``."""
        w = xyxy[:, 2] - xyxy[:, 0]
        h = xyxy[:, 3] - xyxy[:, 1]
        z = np.empty((xyxy.shape[0], 4))
        z[:, 0] = xyxy[:, 0] + w / 2
        z[:, 1] = xyxy[:, 1] + h / 2
        z[:, 2] = w * h
        z[:, 3] = w / (h + eps)
        return z

    @staticmethod
    def to_xyxy(x: F64) -> F64:
        """Corners of the box; NaN where ``s · r < 0`` (SORT drops such tracks)."""
        half = np.empty((x.shape[0], 2))
        with np.errstate(invalid="ignore"):
            np.sqrt(x[:, 2] * x[:, 3], out=half[:, 0])
            np.divide(x[:, 2], half[:, 0], out=half[:, 1])
        half /= 2
        return np.concatenate([x[:, :2] - half, x[:, :2] + half], axis=1)

    def predict_in_place(self, x: F64, P: F64) -> None:
        """An area that would turn negative stops shrinking first."""
        x[x[:, 6] + x[:, 2] <= 0, 6] = 0.0
        super().predict_in_place(x, P)


class XyahModel:
    """DeepSORT's / ByteTrack's Kalman filter on ``(x, y, a, h)`` (see the module text).

    As in :class:`_ConstantVelocity`, every matrix couples a coordinate only with its own
    velocity (the noise is diagonal, scaled by each track's height), so the projected covariance
    ``S`` is diagonal: the gain, the update and the gating distance are elementwise and equal to
    the matrix forms of the original (``scipy.linalg.cho_solve`` there, LAPACK's solver here, on
    a diagonal ``S``).
    """

    dim = 8

    def __init__(self, *, std_weight_position: float = 1.0 / 20,
                 std_weight_velocity: float = 1.0 / 160) -> None:
        self.wp = std_weight_position
        self.wv = std_weight_velocity
        F = np.eye(8)
        for i in range(4):
            F[i, 4 + i] = 1.0
        self.F = F
        wp, wv = std_weight_position, std_weight_velocity
        self._q_weights = np.array([wp, wp, 0.0, wp, wv, wv, 0.0, wv])
        self._diag = np.arange(8)
        self._block = np.r_[np.arange(4), np.arange(4)]
        self._same_block = (self._block[:, np.newaxis] == self._block[np.newaxis, :]).astype(
            np.float64)

    def initiate(self, z: F64) -> tuple[F64, F64]:
        n = z.shape[0]
        x = np.zeros((n, 8))
        x[:, :4] = z
        h = z[:, 3]
        std = np.empty((n, 8))
        std[:, [0, 1, 3]] = (2 * self.wp * h)[:, np.newaxis]
        std[:, [4, 5, 7]] = (10 * self.wv * h)[:, np.newaxis]
        std[:, 2], std[:, 6] = 1e-2, 1e-5
        P = np.zeros((n, 8, 8))
        P[:, self._diag, self._diag] = std**2
        return x, P

    def predict(self, x: F64, P: F64) -> tuple[F64, F64]:
        """``F x`` and ``F P F' + Q``, ``Q`` from each track's height (new arrays)."""
        x, P = x.copy(), P.copy()
        self.predict_in_place(x, P)
        return x, P

    def predict_in_place(self, x: F64, P: F64) -> None:
        """:meth:`predict` into ``x`` and ``P`` (a tracker's table)."""
        std = x[:, 3:4] * self._q_weights
        std[:, 2], std[:, 6] = 1e-2, 1e-5
        _move(x, P, 4, 4)
        _diagonal(P)[...] += std**2

    def project_diag(self, x: F64, P: F64) -> tuple[F64, F64]:
        """Projected measurement ``(N, 4)`` and the diagonal ``(N, 4)`` of its covariance (its
        other entries are zero)."""
        wh = self.wp * x[:, 3]
        r = np.empty((x.shape[0], 4))
        r[:, 0] = r[:, 1] = r[:, 3] = wh
        r[:, 2] = 1e-1
        return x[:, :4], _diagonal(P)[:, :4] + r**2

    def project(self, x: F64, P: F64) -> tuple[F64, F64]:
        zp, s = self.project_diag(x, P)
        S = P[:, :4, :4].copy()
        _diagonal(S)[...] = s
        return zp, S

    def update(self, x: F64, P: F64, z: F64) -> tuple[F64, F64]:
        zp, s = self.project_diag(x, P)
        b = self._block
        k = P[:, self._diag, b] * (1.0 / s)[:, b]
        x = x + k * (z - zp)[:, b]
        ks = k * s[:, b]
        P = P - (ks[:, :, np.newaxis] * k[:, np.newaxis, :]) * self._same_block
        return x, P

    def gating_distance(self, x: F64, P: F64, z: F64) -> F64:
        """``(N, M)`` squared Mahalanobis distance of each measurement to each track."""
        zp, s = self.project_diag(x, P)
        return mahalanobis_diag(zp, s, z)

    @staticmethod
    def to_xyxy(x: F64) -> F64:
        half = np.empty((x.shape[0], 2))
        np.multiply(x[:, 2], x[:, 3], out=half[:, 0])
        half[:, 1] = x[:, 3]
        half /= 2
        return np.concatenate([x[:, :2] - half, x[:, :2] + half], axis=1)


def mahalanobis(zp: F64, S: F64, z: F64) -> F64:
    d = z[np.newaxis, :, :] - zp[:, np.newaxis, :]
    Si = np.linalg.inv(S)
    return np.asarray(np.einsum("nmi,nij,nmj->nm", d, Si, d), dtype=np.float64)


def mahalanobis_diag(zp: F64, s: F64, z: F64) -> F64:
    """:func:`mahalanobis` for a diagonal covariance given by its diagonal ``s`` (the same
    sum, in the same order, as the einsum with LAPACK's inverse)."""
    d = z[np.newaxis, :, :] - zp[:, np.newaxis, :]
    return np.asarray(((d * (1.0 / s)[:, np.newaxis, :]) * d).sum(axis=2), dtype=np.float64)


class Box3DModel(_ConstantVelocity):
    """AB3DMOT's constant-velocity filter ``(x, y, z, θ, l, w, h, ẋ, ẏ, ż)``: ``P0`` 10 on
    the box, 10 000 on the velocities; ``Q`` 1, 0.01 on the velocities; ``R`` 1."""

    def __init__(self) -> None:
        super().__init__(measured=7, moving=3, r_diag=(1.0,) * 7,
                         p0_diag=(10.0,) * 7 + (1e4,) * 3, q_diag=(1.0,) * 7 + (0.01,) * 3)

    def predict_in_place(self, x: F64, P: F64) -> None:
        super().predict_in_place(x, P)
        x[:, 3] = wrap_angle(x[:, 3])

    def update(self, x: F64, P: F64, z: F64) -> tuple[F64, F64]:
        x = x.copy()
        z = z.copy()
        x[:, 3], z[:, 3] = orientation_correction(x[:, 3], z[:, 3])
        x, P = super().update(x, P, z)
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
