"""A calibration: each sensor's pose in the reference with its uncertainty, the per-pair RMSE of
the mapped centres, the cameras' reprojection errors; and the errors against a known truth.

:func:`calibration_of` turns a solver :class:`~fusion.calibration.solver.Solution` into a
:class:`Calibration`; :mod:`fusion.calibration.output` writes it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import DetectionSet, SensorDetections
from fusion.calibration.errors import CalibrationError
from fusion.calibration.geometry import (
    kabsch,
    matrices_of_rotvecs,
    quat_of_matrix,
    rotation_angle_deg,
    rotvec_of_matrix,
)
from fusion.calibration.model import apply, board_points, observe, predict_pair
from fusion.calibration.solver import Solution, _pairs

__all__ = ["Calibration", "PoseError", "SensorPose", "calibration_of", "pose_errors",
           "reference_in_base_from_recording", "with_base"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorPose:
    """A sensor's pose in the reference frame: ``p_ref = rotation · p_sensor + translation_m``."""

    name: str
    kind: str
    frame_id: str
    rotation: F64
    translation_m: F64
    rotation_std_deg: F64
    """Standard deviation of small rotations about the reference's x, y, z (°)."""
    translation_std_m: F64
    locations: int
    sigma: tuple[float, ...] = ()
    """The per-axis standard deviation the solver weighted this sensor's detections with."""

    @property
    def rotation_xyzw(self) -> tuple[float, float, float, float]:
        x, y, z, w = quat_of_matrix(self.rotation)
        return (float(x), float(y), float(z), float(w))


@dataclass(frozen=True, slots=True, kw_only=True)
class Calibration:
    method: str
    reference: str
    sensors: Mapping[str, SensorPose]
    rmse_m: Mapping[str, float]
    """Per sensor pair (``"a-b"``, names sorted), RMSE of one's centres mapped onto the other's
    (for a radar: of the reflector on its plane)."""
    reprojection_px: Mapping[str, float] = field(default_factory=dict)
    """Per camera with image centres, RMS distance between them and the board centres the
    solution implies (PSE: its boards; MCPE/FCPE: a board fitted to all mapped centres)."""
    locations: tuple[int, ...] = ()
    rejected_locations: tuple[int, ...] = ()
    rejected: Mapping[str, int] = field(default_factory=dict)
    cost: float = math.nan
    nfev: int = 0
    wall_s: float = 0.0
    base_frame: str = ""
    """A frame above the reference (``base_link``): where :attr:`reference_in_base` puts it."""
    reference_in_base: tuple[F64, F64] | None = None
    """The reference's pose ``(R, t)`` in :attr:`base_frame` (``p_base = R p_ref + t``)."""

    @property
    def reference_frame(self) -> str:
        return self.sensors[self.reference].frame_id

    def in_base(self, name: str) -> tuple[F64, F64]:
        """Sensor ``name``'s pose ``(R, t)`` in :attr:`base_frame` (needs one)."""
        if self.reference_in_base is None:
            raise ValueError("this calibration has no base frame")
        rb, tb = self.reference_in_base
        p = self.sensors[name]
        return rb @ p.rotation, rb @ p.translation_m + tb

    def as_dict(self) -> dict[str, Any]:
        """The ``calibration.json`` document."""
        return {
            "reference": self.reference,
            "reference_frame": self.reference_frame,
            "method": self.method,
            "sensors": {
                name: {
                    "kind": p.kind,
                    "frame_id": p.frame_id,
                    "translation_m": [round(float(v), 9) for v in p.translation_m],
                    "rotation_xyzw": [round(v, 12) for v in p.rotation_xyzw],
                    "translation_std_m": [round(float(v), 9) for v in p.translation_std_m],
                    "rotation_std_deg": [round(float(v), 9) for v in p.rotation_std_deg],
                    "locations": p.locations,
                    "sigma": [round(v, 9) for v in p.sigma],
                }
                for name, p in self.sensors.items()
            },
            **self._base_dict(),
            "rmse_m": {k: round(v, 9) for k, v in self.rmse_m.items()},
            "reprojection_px": {k: round(v, 6) for k, v in self.reprojection_px.items()},
            "locations_used": list(self.locations),
            "locations_rejected": list(self.rejected_locations),
            "detections_rejected": dict(self.rejected),
            "cost": self.cost,
            "evaluations": self.nfev,
            "wall_s": round(self.wall_s, 4),
        }

    def _base_dict(self) -> dict[str, Any]:
        if self.reference_in_base is None:
            return {}
        poses = {}
        for name in self.sensors:
            r, t = self.in_base(name)
            x, y, z, w = quat_of_matrix(r)
            poses[name] = {"translation_m": [round(float(v), 9) for v in t],
                           "rotation_xyzw": [round(float(v), 12) for v in (x, y, z, w)]}
        return {"base_frame": self.base_frame, "sensors_in_base": poses}


def _pose_std(r: F64, t: F64, cov: F64) -> tuple[F64, F64]:
    """Std of the pose ``T⁻¹`` (rotation about the reference axes in °, translation in m) from
    the covariance of ``T``'s (rotvec, t), by a numerical Jacobian."""
    r_p0 = r.T

    def pose(v: F64) -> F64:
        rr = matrices_of_rotvecs(v[None, :3])[0]
        rp, tp = rr.T, -rr.T @ v[3:]
        return np.concatenate([rotvec_of_matrix(rp @ r_p0.T), tp])

    x0 = np.concatenate([rotvec_of_matrix(r), t])
    jac = np.zeros((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = 1e-7
        jac[:, j] = (pose(x0 + d) - pose(x0 - d)) / 2e-7
    c = jac @ cov @ jac.T
    std = np.sqrt(np.clip(np.diag(c), 0, None))
    return np.degrees(std[:3]), std[3:]


def _pair_rmse(a: SensorDetections, b: SensorDetections, r_ab: F64, t_ab: F64,
               dets: DetectionSet, locs: set[int]) -> float | None:
    common = [i for i in sorted(locs) if a.seen[i] and b.seen[i]]
    if not common:
        return None
    pred = predict_pair(r_ab, t_ab, a.points[common], b, dets.board)
    d = pred - b.points[common]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


def _implied_boards(sol: Solution, dets: DetectionSet) -> tuple[F64, F64]:
    if sol.boards is not None:
        return sol.boards
    rs = np.full((dets.n_locations, 3, 3), np.nan)
    ts = np.full((dets.n_locations, 3), np.nan)
    model = dets.board.centres_in_board
    for loc in sol.locations:
        mapped = [(s.points[loc] - sol.transforms[s.name][1]) @ sol.transforms[s.name][0]
                  for s in dets.sensors if not s.is_radar and s.seen[loc]]
        if mapped:
            rs[loc], ts[loc] = kabsch(model, np.mean(mapped, axis=0))
    return rs, ts


def calibration_of(sol: Solution, dets: DetectionSet) -> Calibration:
    """The calibration a solution describes, with its metrics."""
    locs = set(sol.locations)
    sensors = {}
    for s in dets.sensors:
        r, t = sol.transforms[s.name]
        cov = sol.covariance.get(s.name)
        if cov is None:
            rot_std, tr_std = np.zeros(3), np.zeros(3)
        else:
            rot_std, tr_std = _pose_std(r, t, cov)
        sensors[s.name] = SensorPose(
            name=s.name, kind=s.kind, frame_id=s.frame, rotation=r.T, translation_m=-r.T @ t,
            rotation_std_deg=rot_std, translation_std_m=tr_std,
            locations=sum(1 for i in locs if s.seen[i]),
            sigma=tuple(float(v) for v in sol.sigmas.get(s.name, ())))
    rmse: dict[str, float] = {}
    for i, j in _pairs(dets):
        a, b = dets.sensors[i], dets.sensors[j]
        ra, ta = sol.transforms[a.name]
        rb, tb = sol.transforms[b.name]
        r_ab = rb @ ra.T
        value = _pair_rmse(a, b, r_ab, tb - r_ab @ ta, dets, locs)
        if value is not None:
            rmse["-".join(sorted((a.name, b.name)))] = value
    reproj = {}
    boards_r, boards_t = _implied_boards(sol, dets)
    for s in dets.sensors:
        if s.pixels is None or s.intrinsics is None:
            continue
        use = [i for i in sorted(locs) if s.seen[i] and np.isfinite(boards_t[i]).all()]
        if not use:
            continue
        r, t = sol.transforms[s.name]
        centres = apply(r, t, board_points(boards_r[use], boards_t[use], dets.board))
        d = observe(s, centres, pixels=True) - s.pixels[use]
        reproj[s.name] = float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))
    all_seen = {i for s in dets.sensors for i in np.flatnonzero(s.seen)}
    return Calibration(
        method=sol.method, reference=sol.reference, sensors=sensors, rmse_m=rmse,
        reprojection_px=reproj, locations=sol.locations,
        rejected_locations=tuple(sorted(int(i) for i in all_seen - locs)),
        rejected=dict(dets.rejected), cost=sol.cost, nfev=sol.nfev, wall_s=sol.wall_s)


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseError:
    rotation_deg: float
    translation_mm: float


def pose_errors(calib: Calibration, truth: Mapping[str, tuple[F64, F64]]) -> dict[str, PoseError]:
    """Errors against true poses ``{name: (R, t)}`` given in any common frame (each is
    re-expressed in the calibration's reference first)."""
    if calib.reference not in truth:
        return {}
    r_ref, t_ref = truth[calib.reference]
    out = {}
    for name, p in calib.sensors.items():
        if name == calib.reference or name not in truth:
            continue
        r, t = truth[name]
        r_true = r_ref.T @ r
        t_true = r_ref.T @ (t - t_ref)
        out[name] = PoseError(rotation_deg=rotation_angle_deg(p.rotation, r_true),
                              translation_mm=1000 * float(np.linalg.norm(p.translation_m
                                                                         - t_true)))
    return out



def with_base(calib: Calibration, base_frame: str, rotation: F64, translation_m: F64) \
        -> Calibration:
    """``calib`` with the reference's pose ``(R, t)`` in ``base_frame`` (``p_base = R p_ref +
    t``): every sensor's pose in the base is then written beside its pose in the reference."""
    return replace(calib, base_frame=base_frame,
                   reference_in_base=(np.asarray(rotation, dtype=np.float64),
                                      np.asarray(translation_m, dtype=np.float64)))


def reference_in_base_from_recording(path: str | os.PathLike[str], base_frame: str,
                                     reference_frame: str) -> tuple[F64, F64]:
    """The pose of ``reference_frame`` in ``base_frame`` from a recording's static transforms
    (its ``tf_static`` topics: the rig's nominal mounts)."""
    from fusion.calibration.geometry import matrix_of_quat
    from replay.errors import RecordingError, TransformError
    from replay.sources import open_recording
    from replay.tf import TransformBuffer

    buffer = TransformBuffer()
    try:
        with open_recording(path) as rec:
            topics = [t.name for t in rec.topics if t.name.rstrip("/").endswith("tf_static")
                      and not t.name.startswith("/ground_truth")]
            if not topics:
                raise CalibrationError(f"{path}: no tf_static topic to read the base frame "
                                       f"{base_frame!r} from")
            for msg in rec.messages(topics=topics):
                buffer.feed(msg, static=True)
    except RecordingError as err:
        raise CalibrationError(str(err)) from err
    try:
        tf = buffer.lookup(base_frame, reference_frame, 0)
    except TransformError as err:
        raise CalibrationError(f"{path}: {err}") from err
    return matrix_of_quat(np.asarray(tf.rotation_xyzw)), np.asarray(tf.translation_m)
