"""Calibration folders as static transforms: ``calibration.json`` (written by
``fusion-replay calibrate solve``) read into :class:`~replay.tf.StaticTransform` s, which the
runner puts into its TF buffer over the recording's own transforms for those frames.

The document holds ``reference_frame`` and, per sensor, ``frame_id``, ``translation_m`` and
``rotation_xyzw``: the sensor's pose in the reference frame (``p_ref = R p_sensor + t``); with
``base_frame``, ``sensors_in_base`` gives the reference's pose in that frame as well.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from replay.errors import ConfigError
from replay.tf import StaticTransform

__all__ = ["CALIBRATION_FILE", "load_calibration", "read_calibration_json"]

CALIBRATION_FILE = "calibration.json"


def _numbers(source: str, key: str, value: Any, n: int) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
    ):
        raise ConfigError(source, key, f"must be an array of {n} finite numbers")
    return tuple(float(v) for v in value)


def read_calibration_json(folder: str | os.PathLike[str], *, error: Callable[[Path, str], Exception]
                          ) -> tuple[Path, Any]:
    """The parsed ``calibration.json`` of a calibration folder (or the file named directly) and
    the file's path; ``error(file, reason)`` makes the exception raised when it is missing or is
    not JSON (each package raises its own)."""
    path = Path(folder)
    file = path / CALIBRATION_FILE if path.is_dir() else path
    try:
        return file, json.loads(file.read_text())
    except FileNotFoundError:
        raise error(file, "no such file (a folder written by 'fusion-replay calibrate solve' "
                    "holds it)") from None
    except (OSError, json.JSONDecodeError) as err:
        raise error(file, f"cannot read as JSON ({err})") from None


def load_calibration(folder: str | Path) -> tuple[StaticTransform, ...]:
    """The transforms reference frame → each sensor's frame of a calibration folder (or of a
    ``calibration.json`` named directly)."""
    file, doc = read_calibration_json(
        folder, error=lambda f, reason: ConfigError(f, "<file>", reason))
    source = str(file)
    if not isinstance(doc, dict) or not isinstance(doc.get("sensors"), dict):
        raise ConfigError(source, "sensors", "must be an object of sensors")
    parent = doc.get("reference_frame")
    if not isinstance(parent, str) or not parent:
        raise ConfigError(source, "reference_frame", "must be a frame id")
    out = []
    base = doc.get("base_frame")
    if base is not None:  # the reference's pose in a base frame: base → reference first
        if not isinstance(base, str) or not base:
            raise ConfigError(source, "base_frame", "must be a frame id")
        poses = doc.get("sensors_in_base")
        ref = doc.get("reference")
        entry = poses.get(ref) if isinstance(poses, dict) and isinstance(ref, str) else None
        if not isinstance(entry, dict):
            raise ConfigError(source, "sensors_in_base", "must hold the reference's pose")
        key = f"sensors_in_base.{ref}"
        t = _numbers(source, f"{key}.translation_m", entry.get("translation_m"), 3)
        q = _numbers(source, f"{key}.rotation_xyzw", entry.get("rotation_xyzw"), 4)
        out.append(StaticTransform(parent=base, child=parent, translation_m=(t[0], t[1], t[2]),
                                   rotation_xyzw=(q[0], q[1], q[2], q[3])))
    for name, entry in doc["sensors"].items():
        key = f"sensors.{name}"
        if not isinstance(entry, dict):
            raise ConfigError(source, key, "must be an object")
        child = entry.get("frame_id", name)
        if not isinstance(child, str) or not child:
            raise ConfigError(source, f"{key}.frame_id", "must be a frame id")
        if child == parent:
            continue
        t = _numbers(source, f"{key}.translation_m", entry.get("translation_m"), 3)
        q = _numbers(source, f"{key}.rotation_xyzw", entry.get("rotation_xyzw"), 4)
        if math.sqrt(sum(v * v for v in q)) < 1e-9:
            raise ConfigError(source, f"{key}.rotation_xyzw", "is not a rotation (norm 0)")
        out.append(StaticTransform(parent=parent, child=child, translation_m=(t[0], t[1], t[2]),
                                   rotation_xyzw=(q[0], q[1], q[2], q[3])))
    return tuple(out)
