"""Calibrations scored against the truth of a simulated rig: each sensor's rotation (°) and
translation (mm) error, the cameras' reprojection error (px) and the pairs' RMSE, per method,
as a :class:`~metrics.report.summary.Summary` that the report's table writers render
(Markdown, LaTeX).

The truth is the recording's ``/ground_truth/tf_static`` (every sensor frame's pose in
``base_link``, as ``fusion-replay simulate rig`` writes it); a calibration is a folder written
by ``fusion-replay calibrate solve`` (its ``calibration.json``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.calibration.geometry import matrix_of_quat, rotation_angle_deg
from metrics.errors import MetricsError
from metrics.report.summary import Cell, Column, Summary
from replay.calibration import read_calibration_json
from replay.errors import RecordingError
from replay.sources import open_recording

__all__ = [
    "CALIBRATION_COLUMNS",
    "CalibrationScore",
    "SensorError",
    "methods_summary",
    "read_calibration",
    "score_calibration",
    "truth_from_recording",
]

F64 = npt.NDArray[np.float64]
Pose = tuple[F64, F64]


def truth_from_recording(path: str | os.PathLike[str], *,
                         topic: str = "/ground_truth/tf_static") -> dict[str, Pose]:
    """Every child frame's pose ``(R, t)`` in its parent (``p_parent = R p_child + t``), from
    the recording's truth topic (one frame tree below one root)."""
    try:
        with open_recording(path) as rec:
            if topic not in {t.name for t in rec.topics}:
                raise MetricsError(f"{path}: no {topic} topic (the truth a simulated rig "
                                   "writes)")
            edges: dict[str, tuple[str, Pose]] = {}
            for msg in rec.messages(topics=[topic]):
                for tf in msg.data.transforms:
                    tr, q = tf.transform.translation, tf.transform.rotation
                    edges[str(tf.child_frame_id)] = (str(tf.header.frame_id), (
                        matrix_of_quat([q.x, q.y, q.z, q.w]), np.array([tr.x, tr.y, tr.z])))
    except RecordingError as err:
        raise MetricsError(str(err)) from err
    out: dict[str, Pose] = {}
    for child in edges:
        r, t = np.eye(3), np.zeros(3)
        node, hops = child, 0
        while node in edges and hops < 64:
            parent, (rp, tp) = edges[node]
            r, t = rp @ r, rp @ t + tp
            node, hops = parent, hops + 1
        out[child] = (r, t)
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorError:
    name: str
    frame_id: str
    rotation_deg: float
    translation_mm: float


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationScore:
    method: str
    reference: str
    sensors: tuple[SensorError, ...]
    reprojection_px: Mapping[str, float]
    rmse_m: Mapping[str, float]
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "reference": self.reference,
                "sensors": {s.name: {"frame_id": s.frame_id, "rotation_deg": s.rotation_deg,
                                     "translation_mm": s.translation_mm} for s in self.sensors},
                "reprojection_px": dict(self.reprojection_px), "rmse_m": dict(self.rmse_m),
                "wall_s": self.wall_s}


def read_calibration(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """A ``calibrate solve`` folder's ``calibration.json`` (or the file named directly)."""
    file, doc = read_calibration_json(
        folder, error=lambda f, reason: MetricsError(f"{f}: {reason}"))
    if not isinstance(doc, dict):
        raise MetricsError(f"{file}: not a calibration.json (no JSON object)")
    for key in ("method", "reference", "reference_frame", "sensors"):
        if key not in doc:
            raise MetricsError(f"{file}: no {key!r} (not a calibration.json)")
    return dict(doc)


def score_calibration(doc: Mapping[str, Any], truth: Mapping[str, Pose], *,
                      source: str = "calibration") -> CalibrationScore:
    """Each non-reference sensor's error against the truth (poses compared in the
    calibration's reference frame)."""
    ref_frame = str(doc["reference_frame"])
    if ref_frame not in truth:
        raise MetricsError(f"{source}: the reference frame {ref_frame!r} is not in the truth "
                           f"(frames: {', '.join(sorted(truth))})")
    r_ref, t_ref = truth[ref_frame]
    errors = []
    for name, entry in doc["sensors"].items():
        frame = str(entry.get("frame_id", name))
        if frame == ref_frame:
            continue
        if frame not in truth:
            raise MetricsError(f"{source}: sensor {name} (frame {frame!r}) is not in the truth")
        r, t = truth[frame]
        r_true, t_true = r_ref.T @ r, r_ref.T @ (t - t_ref)
        r_est = matrix_of_quat(entry["rotation_xyzw"])
        t_est = np.asarray(entry["translation_m"], dtype=np.float64)
        errors.append(SensorError(name=str(name), frame_id=frame,
                                  rotation_deg=rotation_angle_deg(r_est, r_true),
                                  translation_mm=1000.0 * float(np.linalg.norm(t_est - t_true))))
    return CalibrationScore(method=str(doc["method"]), reference=str(doc["reference"]),
                            sensors=tuple(errors),
                            reprojection_px=dict(doc.get("reprojection_px", {})),
                            rmse_m=dict(doc.get("rmse_m", {})),
                            wall_s=float(doc.get("wall_s", math.nan)))


CALIBRATION_COLUMNS: tuple[Column, ...] = (
    Column(key="rotation/mean", title="Rotation error", label="mean", unit="°", better="lower"),
    Column(key="rotation/max", title="Rotation error", label="max", unit="°", better="lower"),
    Column(key="translation/mean", title="Translation error", label="mean", unit="mm",
           better="lower"),
    Column(key="translation/max", title="Translation error", label="max", unit="mm",
           better="lower"),
    Column(key="reprojection/mean", title="Reprojection", label="mean", unit="px",
           better="lower"),
    Column(key="solve/wall", title="Solve", label="wall", unit="s", better="lower"),
)


def methods_summary(scores: Sequence[CalibrationScore], *, scope: str = "all") -> Summary:
    """One row per calibration (its method; repeated methods get ``#2``, …), the columns of
    :data:`CALIBRATION_COLUMNS` (means and maxima over the non-reference sensors)."""
    cells: dict[tuple[str, str], Cell] = {}
    names: list[str] = []
    for score in scores:
        name = score.method
        k = 2
        while name in names:
            name, k = f"{score.method} #{k}", k + 1
        names.append(name)
        rot = np.array([s.rotation_deg for s in score.sensors])
        tr = np.array([s.translation_mm for s in score.sensors])
        px = np.array(list(score.reprojection_px.values()), dtype=np.float64)
        values = {"rotation/mean": rot.mean() if rot.size else math.nan,
                  "rotation/max": rot.max() if rot.size else math.nan,
                  "translation/mean": tr.mean() if tr.size else math.nan,
                  "translation/max": tr.max() if tr.size else math.nan,
                  "reprojection/mean": px.mean() if px.size else math.nan,
                  "solve/wall": score.wall_s}
        for key, v in values.items():
            cells[(name, key)] = Cell(value=float(v), low=math.nan, high=math.nan, n=1)
    return Summary(scope=scope, strategies=tuple(names), labels={n: n for n in names},
                   columns=CALIBRATION_COLUMNS, cells=cells, confidence=0.95)
