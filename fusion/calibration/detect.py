"""``calibrate detect``: a recording through a rig's board-detection modules, the still board
locations accumulated, the detections table written.

The rig file is a pipeline TOML (streams, sync, ``board_*`` modules; see
``examples/calibration/rig.toml``) whose ``[pipeline] recordings`` the command fills with the
recording it is given, plus an optional ``[calibration]`` table of
:class:`~fusion.calibration.accumulate.AccumulateParams` (``still_s``, ``still_tolerance_m``,
…), read here and removed before the pipeline is parsed.
"""

from __future__ import annotations

import dataclasses
import os
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fusion.calibration.accumulate import Accumulated, AccumulateParams, accumulate
from fusion.calibration.errors import DetectionError
from replay.config import PipelineConfig, pipeline_from_dict
from replay.errors import ConfigError, ModuleConfigError
from replay.outputs import finish, prepare_file
from replay.products import BoardDetection
from replay.runner import Runner

__all__ = ["DetectRun", "detect_recording", "load_rig_config"]

BOARD_MODULES = ("board_camera", "board_stereo", "board_cloud", "board_radar")


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectRun:
    accumulated: Accumulated
    frames: int
    wall_s: float
    detections: tuple[BoardDetection, ...]


def load_rig_config(config: str | os.PathLike[str], recordings: Sequence[Path], *,
                    overrides: Mapping[str, Any] | None = None) \
        -> tuple[PipelineConfig, AccumulateParams]:
    """The detection pipeline of a rig file bound to ``recordings``, and its accumulation
    parameters (``overrides`` win over the file's ``[calibration]`` table)."""
    file = Path(config)
    try:
        doc = tomllib.loads(file.read_text())
    except FileNotFoundError:
        raise ConfigError(file, "<file>", "no such file") from None
    except OSError as err:
        raise ConfigError(file, "<file>", f"cannot read ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(file, "<toml>", str(err)) from None
    table = doc.pop("calibration", {})
    if not isinstance(table, dict):
        raise ConfigError(file, "calibration", "must be a table")
    allowed = {f.name: f for f in dataclasses.fields(AccumulateParams)}
    for key, value in table.items():
        if key not in allowed:
            raise ConfigError(file, f"calibration.{key}",
                              f"unknown key (allowed: {', '.join(sorted(allowed))})")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(file, f"calibration.{key}", f"must be a number, not {value!r}")
    values = {**table, **(overrides or {})}
    try:
        params = AccumulateParams(**values)
    except ModuleConfigError as err:
        reason = str(err).split(f"{err.key}: ", 1)[-1]
        raise ConfigError(file, f"calibration.{err.key}", reason) from None
    pipe = doc.setdefault("pipeline", {})
    if not isinstance(pipe, dict):
        raise ConfigError(file, "pipeline", "must be a table")
    pipe["recordings"] = [str(Path(r).resolve()) for r in recordings]
    cfg = pipeline_from_dict(doc, source=str(file), base_dir=file.resolve().parent)
    if not any(m.type in BOARD_MODULES for m in cfg.modules):
        raise ConfigError(file, "modules", f"no board detection module (types: "
                          f"{', '.join(BOARD_MODULES)})")
    return cfg, params


def detect_recording(recording: str | os.PathLike[str], config: str | os.PathLike[str], *,
                     rrd: str | os.PathLike[str] | None = None,
                     overrides: Mapping[str, Any] | None = None) -> DetectRun:
    """Every board detection of the recording and the locations they make (see the module
    docstring); with ``rrd``, each detection logged to Rerun (written atomically)."""
    rec = Path(recording)
    if not rec.exists():
        raise DetectionError(rec, "no such recording")
    cfg, params = load_rig_config(config, [rec], overrides=overrides)
    sink = None
    partial = None
    if rrd is not None:
        from replay.rerun_sink import RerunSink

        partial = prepare_file(Path(rrd))  # the folder made, the path checked
        sink = RerunSink(rrd_path=partial, recording_id=f"calibrate-detect-{rec.stem}")
    started = time.perf_counter()
    found: list[BoardDetection] = []
    frames = 0
    try:
        from replay.progress import long_step

        with Runner(cfg, sink=sink) as runner:
            total = runner.recording.topic(cfg.stream(cfg.driver).topic).count
            with long_step(f"calibrate detect {rec.name}", total=total, unit="frame") as bar:
                for result in runner.frames():
                    frames += 1
                    bar.update(1)
                    found.extend(p for p in result.products.values()
                                 if isinstance(p, BoardDetection))
        if sink is not None and partial is not None and rrd is not None:
            sink.send_blueprint()
            sink.close()
            finish(partial, Path(rrd))
    finally:
        if partial is not None and partial.exists():
            partial.unlink()
    acc = accumulate(found, params, source=str(rec))
    return DetectRun(accumulated=acc, frames=frames, wall_s=time.perf_counter() - started,
                     detections=tuple(found))
