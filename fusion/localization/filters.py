"""The 15-state EKF and UKF of robot_localization: the omnidirectional motion model and the
measurement update over any subset of the state.

State (world frame pose, body frame velocities and accelerations), the order robot_localization
uses: ``x y z roll pitch yaw vx vy vz vroll vpitch vyaw ax ay az``. A measurement updates the
state variables it names directly (``H`` selects them), so one update function serves odometry,
IMU, pose and twist inputs alike; its preparation (frames, masks, gravity) is in
:mod:`fusion.localization.measurements`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError
from fusion.localization.geometry import F64, clamp_rotation

__all__ = [
    "ANGLES",
    "STATE_NAMES",
    "STATE_SIZE",
    "Ekf",
    "FilterBase",
    "Measurement",
    "Ukf",
    "motion_model",
]

STATE_NAMES: tuple[str, ...] = (
    "x", "y", "z", "roll", "pitch", "yaw",
    "vx", "vy", "vz", "vroll", "vpitch", "vyaw",
    "ax", "ay", "az",
)
STATE_SIZE = 15
ANGLES = (3, 4, 5)
_PI = math.pi
_TAU = 2.0 * math.pi
_EYE = np.eye(15)


@dataclass(slots=True, kw_only=True)
class Measurement:
    """One prepared measurement: the state variables ``indices`` it measures (in the filter's
    frames), their values and covariance, its time (seconds) and Mahalanobis gate (σ)."""

    topic: str
    time_s: float
    indices: npt.NDArray[np.int64]
    values: F64
    covariance: F64
    rejection_threshold: float = math.inf


def _wrap_array(a: F64) -> F64:
    """Angles wrapped into [-π, π) element-wise."""
    out: F64 = np.mod(a + _PI, _TAU) - _PI
    return out


def motion_model(points: F64, dt: float) -> F64:
    """The omnidirectional model applied to ``(N, 15)`` states over ``dt`` seconds.

    Body-frame velocity and acceleration move the pose through the rotation of each state's own
    roll, pitch and yaw; Euler angle rates follow from the body rates; velocities integrate the
    accelerations; accelerations and body rates stay constant.
    """
    r, p, y = points[:, 3], points[:, 4], points[:, 5]
    sr, cr = np.sin(r), np.cos(r)
    sp, cp = np.sin(p), np.cos(p)
    sy, cy = np.sin(y), np.cos(y)
    cpi = 1.0 / cp
    tp = sp * cpi
    half = 0.5 * dt * dt
    u = points[:, 6:9] * dt + points[:, 12:15] * half
    ux, uy, uz = u[:, 0], u[:, 1], u[:, 2]
    out = points.copy()
    out[:, 0] += cy * cp * ux + (cy * sp * sr - sy * cr) * uy + (cy * sp * cr + sy * sr) * uz
    out[:, 1] += sy * cp * ux + (sy * sp * sr + cy * cr) * uy + (sy * sp * cr - cy * sr) * uz
    out[:, 2] += -sp * ux + cp * sr * uy + cp * cr * uz
    vr, vp, vy = points[:, 9], points[:, 10], points[:, 11]
    out[:, 3] += dt * (vr + sr * tp * vp + cr * tp * vy)
    out[:, 4] += dt * (cr * vp - sr * vy)
    out[:, 5] += dt * (sr * cpi * vp + cr * cpi * vy)
    out[:, 6:9] += points[:, 12:15] * dt
    return out


class FilterBase:
    """What both filters share: initialisation from the first measurement, the time bookkeeping
    of ``processMeasurement`` (predict only forward in time), the Mahalanobis gate."""

    def __init__(self, *, process_noise: F64, initial_covariance: F64,
                 dynamic_process_noise: bool = False) -> None:
        for label, m in (("process_noise_covariance", process_noise),
                         ("initial_estimate_covariance", initial_covariance)):
            if m.shape != (STATE_SIZE, STATE_SIZE) or not np.all(np.isfinite(m)):
                raise FusionError(f"{label} must be a finite 15×15 matrix")
        self.process_noise = np.array(process_noise, dtype=np.float64)
        self.initial_covariance = np.array(initial_covariance, dtype=np.float64)
        self.dynamic_process_noise = dynamic_process_noise
        self.state = np.zeros(STATE_SIZE, dtype=np.float64)
        self.covariance = self.initial_covariance.copy()
        self.initialized = False
        self.last_measurement_time_s = 0.0
        self.rejected = 0

    def reset(self) -> None:
        self.state = np.zeros(STATE_SIZE, dtype=np.float64)
        self.covariance = self.initial_covariance.copy()
        self.initialized = False
        self.last_measurement_time_s = 0.0
        self.rejected = 0

    # -- the filter's two steps, per subclass
    def predict(self, dt: float) -> None:
        raise NotImplementedError

    def correct(self, m: Measurement) -> None:
        raise NotImplementedError

    # -- shared
    def process(self, m: Measurement) -> None:
        """Predict to the measurement's time (when it is newer) and correct with it; the first
        measurement sets the variables it measures and their covariance."""
        if not self.initialized:
            finite = np.isfinite(m.values)
            idx = m.indices[finite]
            self.state[idx] = m.values[finite]
            self.covariance[np.ix_(idx, idx)] = m.covariance[np.ix_(finite, finite)]
            self.initialized = True
            self.last_measurement_time_s = m.time_s
            return
        dt = m.time_s - self.last_measurement_time_s
        if dt > 0.0:
            self.predict(_valid_delta(dt))
        self.correct(m)
        if dt >= 0.0:
            self.last_measurement_time_s = m.time_s

    def predict_to(self, time_s: float) -> None:
        """Project the state to ``time_s`` without a measurement (``sensor_timeout`` passed)."""
        dt = _valid_delta(time_s - self.last_measurement_time_s)
        self.predict(dt)
        self.last_measurement_time_s += dt

    def _process_noise(self) -> F64:
        """Q; with ``dynamic_process_noise_covariance`` its pose block scaled by the squared norm
        of the state's velocity (robot_localization's rule: a robot at rest gains no pose
        uncertainty)."""
        if not self.dynamic_process_noise:
            return self.process_noise
        q = self.process_noise.copy()
        speed2 = float(self.state[6:12] @ self.state[6:12])
        q[0:6, 0:6] *= speed2
        return q

    def _subset(self, m: Measurement) -> tuple[npt.NDArray[np.int64], F64, F64] | None:
        """The finite part of a measurement, with the covariance guarded as the reference does
        (negative variances made positive, variances under 1e-9 raised to 1e-9)."""
        values = m.values
        finite = np.isfinite(values)
        if finite.all():
            idx, z, r = m.indices, values, m.covariance
        elif not finite.any():
            return None
        else:
            idx, z = m.indices[finite], values[finite]
            r = m.covariance[np.ix_(finite, finite)]
        d = np.diagonal(r)
        if not (d >= 1e-9).all():
            r = r.copy()
            np.fill_diagonal(r, np.maximum(np.abs(d), 1e-9))
        return idx, z, r

    def _passes_gate(self, innovation: F64, s_inv: F64, threshold: float) -> bool:
        if math.isinf(threshold) or threshold >= 1e150:
            return True
        sq = float(innovation @ s_inv @ innovation)
        if sq >= threshold * threshold:
            self.rejected += 1
            return False
        return True

    def _wrap_state(self) -> None:
        s = self.state
        s[3] = clamp_rotation(float(s[3]))
        s[4] = clamp_rotation(float(s[4]))
        s[5] = clamp_rotation(float(s[5]))


def _inverse(s: F64, m: Measurement) -> F64:
    try:
        out: F64 = np.linalg.inv(s).astype(np.float64, copy=False)
    except np.linalg.LinAlgError as err:
        raise FusionError(
            f"{m.topic} at {m.time_s:.9f} s: the innovation covariance is singular (the filter "
            "diverged: check process_noise_covariance and the inputs' covariances)"
        ) from err
    return out


def _valid_delta(dt: float) -> float:
    # robot_localization's guard against sim-time jumps when bags start.
    return 0.01 if dt > 100000.0 else dt


def _angle_positions(idx: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    out: npt.NDArray[np.bool_] = (idx >= 3) & (idx <= 5)
    return out


class Ekf(FilterBase):
    """The extended Kalman filter: the motion model's analytic Jacobian, Joseph-form update."""

    def predict(self, dt: float) -> None:
        s = self.state
        roll, pitch, yaw = float(s[3]), float(s[4]), float(s[5])
        vx, vy, vz = float(s[6]), float(s[7]), float(s[8])
        vp, vyaw = float(s[10]), float(s[11])
        ax, ay, az = float(s[12]), float(s[13]), float(s[14])
        sr, cr = math.sin(roll), math.cos(roll)
        sp, cp = math.sin(pitch), math.cos(pitch)
        sy, cy = math.sin(yaw), math.cos(yaw)
        cpi = 1.0 / cp
        tp = sp * cpi
        half = 0.5 * dt * dt
        # u: the body-frame displacement; the pose rows apply the rotation to it.
        ux, uy, uz = vx * dt + ax * half, vy * dt + ay * half, vz * dt + az * half
        r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
        r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
        r20, r21, r22 = -sp, cp * sr, cp * cr
        f = _EYE.copy()
        f[0, 6], f[0, 7], f[0, 8] = r00 * dt, r01 * dt, r02 * dt
        f[1, 6], f[1, 7], f[1, 8] = r10 * dt, r11 * dt, r12 * dt
        f[2, 6], f[2, 7], f[2, 8] = r20 * dt, r21 * dt, r22 * dt
        f[0, 12], f[0, 13], f[0, 14] = r00 * half, r01 * half, r02 * half
        f[1, 12], f[1, 13], f[1, 14] = r10 * half, r11 * half, r12 * half
        f[2, 12], f[2, 13], f[2, 14] = r20 * half, r21 * half, r22 * half
        f[3, 9] = dt
        f[3, 10] = sr * tp * dt
        f[3, 11] = cr * tp * dt
        f[4, 10] = cr * dt
        f[4, 11] = -sr * dt
        f[5, 10] = sr * cpi * dt
        f[5, 11] = cr * cpi * dt
        f[6, 12] = f[7, 13] = f[8, 14] = dt
        j = f.copy()
        # d(R·u)/d(roll, pitch, yaw)
        j[0, 3] = (cy * sp * cr + sy * sr) * uy + (-cy * sp * sr + sy * cr) * uz
        j[1, 3] = (sy * sp * cr - cy * sr) * uy + (-sy * sp * sr - cy * cr) * uz
        j[2, 3] = cp * cr * uy - cp * sr * uz
        j[0, 4] = -cy * sp * ux + cy * cp * sr * uy + cy * cp * cr * uz
        j[1, 4] = -sy * sp * ux + sy * cp * sr * uy + sy * cp * cr * uz
        j[2, 4] = -cp * ux - sp * sr * uy - sp * cr * uz
        j[0, 5] = -sy * cp * ux + (-sy * sp * sr - cy * cr) * uy + (-sy * sp * cr + cy * sr) * uz
        j[1, 5] = cy * cp * ux + (cy * sp * sr - sy * cr) * uy + (cy * sp * cr + sy * sr) * uz
        # d(Euler rates)/d(roll, pitch)
        j[3, 3] = 1.0 + (cr * tp * vp - sr * tp * vyaw) * dt
        j[3, 4] = (cpi * cpi * sr * vp + cpi * cpi * cr * vyaw) * dt
        j[4, 3] = (-sr * vp - cr * vyaw) * dt
        j[5, 3] = (cr * cpi * vp - sr * cpi * vyaw) * dt
        j[5, 4] = (sr * tp * cpi * vp + cr * tp * cpi * vyaw) * dt
        q = self._process_noise()
        self.state = f @ s
        self._wrap_state()
        self.covariance = j @ self.covariance @ j.T + dt * q

    def correct(self, m: Measurement) -> None:
        sub = self._subset(m)
        if sub is None:
            return
        idx, z, r = sub
        p = self.covariance
        pht = p[:, idx]  # P Hᵀ
        s = pht[idx] + r  # H P Hᵀ + R
        s_inv = _inverse(s, m)
        k = pht @ s_inv
        innovation = z - self.state[idx]
        angles = _angle_positions(idx)
        if angles.any():
            innovation[angles] = _wrap_array(innovation[angles])
        if not self._passes_gate(innovation, s_inv, m.rejection_threshold):
            return
        self.state = self.state + k @ innovation
        # Joseph form (I - KH) P (I - KH)' + K R K' (H selects state rows); it keeps P
        # positive definite where the short form P - KHP loses it to rounding.
        # (I - KH) P (I - KH)' in two factor steps without forming I - KH:
        # A = P - K (HP), then A (I - KH)' = A - (A H') K'.
        a = p - k @ p[idx, :]
        self.covariance = a - a[:, idx] @ k.T + k @ r @ k.T
        self._wrap_state()


class Ukf(FilterBase):
    """The unscented Kalman filter: 2n+1 sigma points (Van der Merwe's α, κ, β), angle means as
    circular means, sigma points carried from prediction to the next correction."""

    def __init__(
        self,
        *,
        process_noise: F64,
        initial_covariance: F64,
        alpha: float = 0.001,
        kappa: float = 0.0,
        beta: float = 2.0,
        dynamic_process_noise: bool = False,
    ) -> None:
        super().__init__(process_noise=process_noise, initial_covariance=initial_covariance,
                         dynamic_process_noise=dynamic_process_noise)
        n = STATE_SIZE
        self.lam = alpha * alpha * (n + kappa) - n
        if n + self.lam <= 0.0:
            raise FusionError(
                f"ukf: alpha={alpha} and kappa={kappa} give n + lambda = {n + self.lam} <= 0"
            )
        count = 2 * n + 1
        self.w_mean = np.full(count, 1.0 / (2.0 * (n + self.lam)))
        self.w_cov = self.w_mean.copy()
        self.w_mean[0] = self.lam / (n + self.lam)
        self.w_cov[0] = self.w_mean[0] + (1.0 - alpha * alpha + beta)
        self.sigma = np.zeros((count, n))
        self.uncorrected = False

    def reset(self) -> None:
        super().reset()
        self.sigma = np.zeros_like(self.sigma)
        self.uncorrected = False

    def _generate(self) -> None:
        scaled = (STATE_SIZE + self.lam) * self.covariance
        try:
            low = np.linalg.cholesky(scaled)
        except np.linalg.LinAlgError:
            sym = 0.5 * (scaled + scaled.T)
            vals, vecs = np.linalg.eigh(sym)
            low = vecs * np.sqrt(np.clip(vals, 0.0, None))
        x = self.state
        self.sigma[0] = x
        self.sigma[1 : STATE_SIZE + 1] = x + low.T
        self.sigma[STATE_SIZE + 1 :] = x - low.T

    def _correct_linear(self, m: Measurement, idx: npt.NDArray[np.int64], z: F64, r: F64) -> None:
        """The update with sigma points drawn afresh from (x, P): for a measurement that
        selects state variables their mean is x[idx], their covariance P[idx, idx] and the
        cross covariance P[:, idx] (the unscented transform is exact for a linear function),
        so the update is written in those terms — the same numbers, without 31 points."""
        p = self.covariance
        pxz = p[:, idx]
        pzz = pxz[idx]
        s_inv = _inverse(pzz + r, m)
        k = pxz @ s_inv
        innovation = z - self.state[idx]
        angle_pos = _angle_positions(idx)
        if angle_pos.any():
            innovation[angle_pos] = _wrap_array(innovation[angle_pos])
        if not self._passes_gate(innovation, s_inv, m.rejection_threshold):
            return
        self.state = self.state + k @ innovation
        self.covariance = p - k @ pzz @ k.T
        self._wrap_state()

    def _circular_mean(self, angles: F64) -> F64:
        out: F64 = np.arctan2(self.w_mean @ np.sin(angles), self.w_mean @ np.cos(angles))
        return out

    def predict(self, dt: float) -> None:
        self._generate()
        pts = motion_model(self.sigma, dt)
        self.sigma = pts
        mean = self.w_mean @ pts
        mean[3:6] = self._circular_mean(pts[:, 3:6])
        diff = pts - mean
        diff[:, 3:6] = _wrap_array(diff[:, 3:6])
        self.state = mean
        self.covariance = (diff.T * self.w_cov) @ diff + dt * self._process_noise()
        self._wrap_state()
        self.uncorrected = True

    def correct(self, m: Measurement) -> None:
        sub = self._subset(m)
        if sub is None:
            return
        idx, z, r = sub
        if not self.uncorrected:
            self._correct_linear(m, idx, z, r)
            return
        zs = self.sigma[:, idx]
        z_hat = self.w_mean @ zs
        angle_pos = _angle_positions(idx)
        has_angles = bool(angle_pos.any())
        if has_angles:
            z_hat[angle_pos] = self._circular_mean(zs[:, angle_pos])
        dz = zs - z_hat
        dx = self.sigma - self.state
        if has_angles:
            dz[:, angle_pos] = _wrap_array(dz[:, angle_pos])
        dx[:, 3:6] = _wrap_array(dx[:, 3:6])
        weighted = dz.T * self.w_cov
        pzz = weighted @ dz
        pxz = (dx.T * self.w_cov) @ dz
        s_inv = _inverse(pzz + r, m)
        k = pxz @ s_inv
        innovation = z - z_hat
        if has_angles:
            innovation[angle_pos] = _wrap_array(innovation[angle_pos])
        if not self._passes_gate(innovation, s_inv, m.rejection_threshold):
            return
        self.state = self.state + k @ innovation
        # As robot_localization: the predicted measurement covariance (without R) in the update.
        self.covariance = self.covariance - k @ pzz @ k.T
        self._wrap_state()
        self.uncorrected = False
