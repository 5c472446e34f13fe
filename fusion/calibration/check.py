"""``calibrate check``: a calibration put to the test on a recording.

The board is detected again (the rig file's ``board_*`` modules, or, without one, modules built
from the calibration's sensors and the recording's topics, found by frame id); at every
location a camera and another sensor both saw, the other sensor's centres are mapped into the
camera with the calibration and projected with its intrinsics: the distance to the centres the
camera found is the reprojection error (px), per pair and overall. With an ``.rrd``, the LiDARs'
clouds are projected onto every camera's image (``project_points`` with the calibration as TF)
at the middle of every board location, and the detections logged beside them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.calibration.accumulate import AccumulateParams, accumulate
from fusion.calibration.detect import load_rig_config
from fusion.calibration.detections import DetectionSet
from fusion.calibration.errors import CalibrationError, DetectionError
from fusion.calibration.geometry import matrix_of_quat
from replay.calibration import read_calibration_json
from replay.config import PipelineConfig, pipeline_from_dict
from replay.outputs import finish, prepare_file
from replay.products import BoardDetection
from replay.runner import Runner
from replay.sources import open_recording

__all__ = ["CheckResult", "PairError", "check_calibration", "reprojection_errors"]

F64 = npt.NDArray[np.float64]
_KINDS = {"lidar": "board_cloud", "depth": "board_cloud", "camera": "board_camera"}


@dataclass(frozen=True, slots=True, kw_only=True)
class PairError:
    camera: str
    sensor: str
    locations: tuple[int, ...]
    rms_px: F64
    """Per location, the RMS over the four centres (px)."""

    @property
    def overall_px(self) -> float:
        return float(np.sqrt(np.mean(self.rms_px**2))) if self.rms_px.size else math.nan


@dataclass(frozen=True, slots=True, kw_only=True)
class CheckResult:
    pairs: tuple[PairError, ...]
    locations: int
    frames: int
    logged_frames: int

    @property
    def overall_px(self) -> float:
        values = np.concatenate([p.rms_px for p in self.pairs]) if self.pairs else np.zeros(0)
        return float(np.sqrt(np.mean(values**2))) if values.size else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {"locations": self.locations, "overall_px": self.overall_px,
                "pairs": {f"{p.camera}-{p.sensor}": {
                    "overall_px": p.overall_px, "locations": list(p.locations),
                    "rms_px": [round(float(v), 4) for v in p.rms_px]} for p in self.pairs}}


def _poses(doc: Mapping[str, Any]) -> dict[str, tuple[F64, F64]]:
    out = {}
    for name, entry in doc["sensors"].items():
        out[str(name)] = (matrix_of_quat(entry["rotation_xyzw"]),
                          np.asarray(entry["translation_m"], dtype=np.float64))
    return out


def reprojection_errors(dets: DetectionSet, doc: Mapping[str, Any]) -> tuple[PairError, ...]:
    """Every (camera, other sensor) pair's reprojection errors under the calibration ``doc``
    (a ``calibration.json``); sensors are matched by name."""
    poses = _poses(doc)
    out = []
    for cam in dets.sensors:
        if cam.kind != "camera" or cam.pixels is None or cam.intrinsics is None:
            continue
        if cam.name not in poses:
            continue
        r_c, t_c = poses[cam.name]
        for other in dets.sensors:
            if other is cam or other.name not in poses or other.kind in ("radar", "radar3d"):
                continue
            both = np.flatnonzero(cam.seen & other.seen)
            if not both.size:
                continue
            r_o, t_o = poses[other.name]
            in_ref = other.points[both] @ r_o.T + t_o
            in_cam = (in_ref - t_c) @ r_c
            d = cam.intrinsics.project(in_cam) - cam.pixels[both]
            rms = np.sqrt(np.mean(np.sum(d * d, axis=-1), axis=1))
            out.append(PairError(camera=cam.name, sensor=other.name,
                                 locations=tuple(int(i) for i in both), rms_px=rms))
    return tuple(out)


def _read_doc(calib: Path) -> dict[str, Any]:
    file, doc = read_calibration_json(
        calib, error=lambda f, reason: CalibrationError(f"{f}: {reason}"))
    if not isinstance(doc, dict) or not isinstance(doc.get("sensors"), dict):
        raise CalibrationError(f"{file}: sensors: must be an object of sensors")
    return doc


def _discover(recording: Path, doc: Mapping[str, Any]) -> dict[str, Any]:
    """A detection pipeline (as a TOML document) for the calibration's sensors, their topics
    found by frame id in the recording."""
    by_frame: dict[tuple[str, str], str] = {}
    with open_recording(recording) as rec:
        for topic in rec.topics:
            kind = topic.msgtype.rsplit("/", 1)[-1]
            if kind not in ("PointCloud2", "Image", "CompressedImage", "CameraInfo"):
                continue
            first = next(iter(rec.messages(topics=[topic.name])), None)
            frame = str(getattr(getattr(getattr(first, "data", None), "header", None),
                                "frame_id", "") or "").lstrip("/")
            if frame and "checkerboard" not in topic.name:
                by_frame.setdefault((frame, "Image" if kind == "CompressedImage" else kind),
                                    topic.name)
    streams: dict[str, Any] = {}
    modules: list[dict[str, Any]] = []
    driver = ""
    for name, entry in doc["sensors"].items():
        kind, frame = str(entry.get("kind", "")), str(entry.get("frame_id", name))
        if kind not in _KINDS:
            continue
        if kind == "camera":
            image, info = by_frame.get((frame, "Image")), by_frame.get((frame, "CameraInfo"))
            if image is None or info is None:
                raise DetectionError(recording, f"{name}: no Image and CameraInfo topics in "
                                     f"frame {frame!r} (give --config)")
            streams[name] = {"topic": image}
            streams[f"{name}_info"] = {"topic": info}
            modules.append({"name": f"board_{name}", "type": "board_camera",
                            "inputs": {"image": name, "camera_info": f"{name}_info"},
                            "params": {"sensor": name, "with_image": False}})
        else:
            cloud = by_frame.get((frame, "PointCloud2"))
            if cloud is None:
                raise DetectionError(recording, f"{name}: no PointCloud2 topic in frame "
                                     f"{frame!r} (give --config)")
            streams[name] = {"topic": cloud}
            modules.append({"name": f"board_{name}", "type": "board_cloud",
                            "inputs": {"points": name},
                            "params": {"sensor": name, "kind": kind, "with_cloud": False}})
            if kind == "lidar" and not driver:
                driver = name
    if not modules:
        raise DetectionError(recording, "the calibration names no LiDAR, depth camera or camera")
    return {"pipeline": {"name": "calibrate-check", "recordings": [str(recording)],
                         "driver": driver or next(iter(streams))},
            "sync": {"policy": "latest", "max_age_ms": 1000}, "streams": streams,
            "tf": {"topics": []}, "modules": modules, "outputs": {"log_raw": False}}


def _projection_config(det_cfg: PipelineConfig, calib: Path, recording: Path) -> \
        PipelineConfig | None:
    """``project_points`` of every LiDAR/depth cloud onto every camera image, with the
    calibration as TF; ``None`` when there is no such pair."""
    clouds, cameras = [], []
    for m in det_cfg.modules:
        if m.type == "board_cloud":
            clouds.append((str(m.params.get("sensor", m.name)), m.inputs["points"]))
        elif m.type == "board_camera" and "camera_info" in m.inputs:
            cameras.append((str(m.params.get("sensor", m.name)), m.inputs["image"],
                            m.inputs["camera_info"]))
    if not clouds or not cameras:
        return None
    specs = {s.name: s for s in (*det_cfg.streams, *det_cfg.every_streams)}
    used = {c[1] for c in clouds} | {c[1] for c in cameras} | {c[2] for c in cameras}
    modules = [{"name": f"{cloud}_on_{cam}", "type": "project_points",
                "inputs": {"points": cloud_stream, "camera_info": info, "image": image}}
               for cloud, cloud_stream in clouds for cam, image, info in cameras]
    doc = {"pipeline": {"name": "calibrate-check-projection", "recordings": [str(recording)],
                        "driver": clouds[0][1]},
           "sync": {"policy": "latest", "max_age_ms": 1000},
           "streams": {n: {"topic": specs[n].topic} for n in used},
           "tf": {"topics": [], "calibration": str(calib.resolve())},
           "modules": modules, "outputs": {"log_raw": False}}
    return pipeline_from_dict(doc, source="calibrate check")


def check_calibration(recording: str | os.PathLike[str], calib: str | os.PathLike[str], *,
                      config: str | os.PathLike[str] | None = None,
                      rrd: str | os.PathLike[str] | None = None,
                      still_s: float | None = None) -> CheckResult:
    """See the module docstring."""
    rec, folder = Path(recording), Path(calib)
    if not rec.exists():
        raise DetectionError(rec, "no such recording")
    doc = _read_doc(folder)
    if config is not None:
        det_cfg, params = load_rig_config(config, [rec], overrides=(
            {"still_s": still_s} if still_s is not None else None))
    else:
        det_cfg = pipeline_from_dict(_discover(rec, doc), source=f"{rec} (found by frame id)")
        params = AccumulateParams() if still_s is None else AccumulateParams(still_s=still_s)
    sink = None
    partial = None
    if rrd is not None:
        from replay.rerun_sink import RerunSink

        partial = prepare_file(Path(rrd))  # the folder made, the path checked
        sink = RerunSink(rrd_path=partial, recording_id=f"calibrate-check-{rec.stem}")
    try:
        found: list[BoardDetection] = []
        frames = 0
        with Runner(det_cfg, sink=sink, prefix="detections") as runner:
            for result in runner.frames():
                frames += 1
                found.extend(p for p in result.products.values()
                             if isinstance(p, BoardDetection))
        acc = accumulate(found, params, source=str(rec))
        pairs = reprojection_errors(acc.detections, doc)
        logged = 0
        if sink is not None and partial is not None and rrd is not None:
            logged = _log_projections(det_cfg, folder, rec, sink,
                                      [(loc.start_ns + loc.end_ns) // 2 for loc in acc.locations])
            sink.send_blueprint(images_first=_first_views(det_cfg, acc.detections))
            sink.close()
            finish(partial, Path(rrd))
    finally:
        if partial is not None and partial.exists():
            partial.unlink()
    return CheckResult(pairs=pairs, locations=len(acc.locations), frames=frames,
                       logged_frames=logged)


def _first_views(det_cfg: PipelineConfig, dets: DetectionSet) -> list[str]:
    """The views shown first: a LiDAR on the camera that saw most locations, and that
    camera's detections."""
    cams = [s for s in dets.sensors if s.kind == "camera"]
    cloud = next((str(m.params.get("sensor", m.name)) for m in det_cfg.modules
                  if m.type == "board_cloud" and m.params.get("kind", "lidar") == "lidar"), "")
    board = {str(m.params.get("sensor", m.name)): m.name for m in det_cfg.modules}
    if not cams:
        return []
    best = max(cams, key=lambda s: int(s.seen.sum())).name
    return [f"projection/modules/{cloud}_on_{best}/points",
            f"detections/modules/{board.get(best, best)}/board"]


def _log_projections(det_cfg: PipelineConfig, calib: Path, rec: Path, sink: Any,
                     stamps_ns: Sequence[int]) -> int:
    cfg = _projection_config(det_cfg, calib, rec)
    if cfg is None:
        return 0
    logged = 0
    with Runner(cfg, sink=sink, prefix="projection") as runner:
        for stamp in stamps_ns:
            runner.seek(stamp_ns=stamp)
            if runner.step() is not None:
                logged += 1
    return logged

