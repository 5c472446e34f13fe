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
        self._guarded: dict[int, tuple[F64, F64]] = {}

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
        # Preparers hand out the same covariance array for every message whose covariance and
        # transform repeat: its guarded form is kept per array (held, so its id stays its own).
        key = id(r)
        found = self._guarded.get(key)
        if found is not None and found[0] is r:
            return idx, z, found[1]
        guarded = r
        d = np.diagonal(r)
        if not (d >= 1e-9).all():
            guarded = r.copy()
            np.fill_diagonal(guarded, np.maximum(np.abs(d), 1e-9))
        if len(self._guarded) > 1024:
            self._guarded.clear()
        self._guarded[key] = (r, guarded)
        return idx, z, guarded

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
    # np.linalg.inv, the public API (calling its private gufunc directly saved about 3 % of a
    # replay, not worth depending on numpy's internals); a singular matrix is a FusionError.
    try:
        out = np.asarray(np.linalg.inv(s), dtype=np.float64)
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


# The Jacobian's entries that depend on the state, in the order Ekf.predict computes them
# (flat indices into 15×15); the others are those of the identity.
_J_POS = np.array([
    0 * 15 + 6, 0 * 15 + 7, 0 * 15 + 8, 1 * 15 + 6, 1 * 15 + 7, 1 * 15 + 8,
    2 * 15 + 6, 2 * 15 + 7, 2 * 15 + 8,
    0 * 15 + 12, 0 * 15 + 13, 0 * 15 + 14, 1 * 15 + 12, 1 * 15 + 13, 1 * 15 + 14,
    2 * 15 + 12, 2 * 15 + 13, 2 * 15 + 14,
    3 * 15 + 9, 3 * 15 + 10, 3 * 15 + 11, 4 * 15 + 10, 4 * 15 + 11, 5 * 15 + 10, 5 * 15 + 11,
    6 * 15 + 12, 7 * 15 + 13, 8 * 15 + 14,
    0 * 15 + 3, 1 * 15 + 3, 2 * 15 + 3, 0 * 15 + 4, 1 * 15 + 4, 2 * 15 + 4, 0 * 15 + 5,
    1 * 15 + 5,
    3 * 15 + 3, 3 * 15 + 4, 4 * 15 + 3, 5 * 15 + 3, 5 * 15 + 4,
], dtype=np.intp)


@dataclass(frozen=True, slots=True)
class _Selection:
    """What a correction needs of its measured indices, computed once per index set."""

    indices: npt.NDArray[np.int64]
    angles: npt.NDArray[np.bool_] | None  # positions of roll, pitch, yaw; None when none


class Ekf(FilterBase):
    """The extended Kalman filter: the motion model's analytic Jacobian, Joseph-form update.

    Written for speed over the per-message numpy overhead: the Jacobian is one preallocated
    array whose state-dependent entries are set in one assignment, the state is moved by the
    motion model in scalars, and a correction works on the measured columns of ``P`` only (the
    measurement model selects state variables, so ``H`` is never formed).
    """

    def __init__(self, *, process_noise: F64, initial_covariance: F64,
                 dynamic_process_noise: bool = False) -> None:
        super().__init__(process_noise=process_noise, initial_covariance=initial_covariance,
                         dynamic_process_noise=dynamic_process_noise)
        self._jacobian = np.eye(STATE_SIZE)
        self._selections: dict[bytes, _Selection] = {}

    def predict(self, dt: float) -> None:
        s = self.state
        x, y, z, roll, pitch, yaw, vx, vy, vz, vr, vp, vyaw, ax, ay, az = s.tolist()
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
        j = self._jacobian
        j.flat[_J_POS] = (
            r00 * dt, r01 * dt, r02 * dt, r10 * dt, r11 * dt, r12 * dt,
            r20 * dt, r21 * dt, r22 * dt,
            r00 * half, r01 * half, r02 * half, r10 * half, r11 * half, r12 * half,
            r20 * half, r21 * half, r22 * half,
            dt, sr * tp * dt, cr * tp * dt, cr * dt, -sr * dt, sr * cpi * dt, cr * cpi * dt,
            dt, dt, dt,
            # d(R·u)/d(roll, pitch, yaw)
            (cy * sp * cr + sy * sr) * uy + (-cy * sp * sr + sy * cr) * uz,
            (sy * sp * cr - cy * sr) * uy + (-sy * sp * sr - cy * cr) * uz,
            cp * cr * uy - cp * sr * uz,
            -cy * sp * ux + cy * cp * sr * uy + cy * cp * cr * uz,
            -sy * sp * ux + sy * cp * sr * uy + sy * cp * cr * uz,
            -cp * ux - sp * sr * uy - sp * cr * uz,
            -sy * cp * ux + (-sy * sp * sr - cy * cr) * uy + (-sy * sp * cr + cy * sr) * uz,
            cy * cp * ux + (cy * sp * sr - sy * cr) * uy + (cy * sp * cr + sy * sr) * uz,
            # d(Euler rates)/d(roll, pitch)
            1.0 + (cr * tp * vp - sr * tp * vyaw) * dt,
            (cpi * cpi * sr * vp + cpi * cpi * cr * vyaw) * dt,
            (-sr * vp - cr * vyaw) * dt,
            (cr * cpi * vp - sr * cpi * vyaw) * dt,
            (sr * tp * cpi * vp + cr * tp * cpi * vyaw) * dt,
        )
        q = self._process_noise()
        # The motion model (F·x) in scalars.
        out = s.copy()
        out[0:9] = (
            x + r00 * ux + r01 * uy + r02 * uz,
            y + r10 * ux + r11 * uy + r12 * uz,
            z + r20 * ux + r21 * uy + r22 * uz,
            clamp_rotation(roll + dt * (vr + sr * tp * vp + cr * tp * vyaw)),
            clamp_rotation(pitch + dt * (cr * vp - sr * vyaw)),
            clamp_rotation(yaw + dt * (sr * cpi * vp + cr * cpi * vyaw)),
            vx + ax * dt, vy + ay * dt, vz + az * dt,
        )
        self.state = out
        self.covariance = j @ self.covariance @ j.T + dt * q

    def _selection(self, idx: npt.NDArray[np.int64]) -> _Selection:
        key = idx.tobytes()
        found = self._selections.get(key)
        if found is None:
            angles = _angle_positions(idx)
            found = _Selection(indices=idx.copy(), angles=angles if angles.any() else None)
            if len(self._selections) > 4096:
                self._selections.clear()
            self._selections[key] = found
        return found

    def correct(self, m: Measurement) -> None:
        sub = self._subset(m)
        if sub is None:
            return
        idx, z, r = sub
        sel = self._selection(idx)
        p = self.covariance
        pht = p.take(idx, axis=1)  # P Hᵀ
        s = pht.take(idx, axis=0) + r  # H P Hᵀ + R
        s_inv = _inverse(s, m)
        k = pht @ s_inv
        innovation = z - self.state.take(idx)
        if sel.angles is not None:
            innovation[sel.angles] = _wrap_array(innovation[sel.angles])
        if not self._passes_gate(innovation, s_inv, m.rejection_threshold):
            return
        self.state = self.state + k @ innovation
        # Joseph form (I - KH) P (I - KH)' + K R K' (H selects state rows); it keeps P
        # positive definite where the short form P - KHP loses it to rounding.
        # (I - KH) P (I - KH)' in two factor steps without forming I - KH:
        # A = P - K (HP), then A (I - KH)' = A - (A H') K'. (HP = (PHᵀ)ᵀ: P is symmetric.)
        # With K R K' added: A - (A H' - K R) K'.
        a = p - k @ pht.T
        self.covariance = a - (a.take(idx, axis=1) - k @ r) @ k.T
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
