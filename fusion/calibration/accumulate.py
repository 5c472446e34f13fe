"""Board locations from a stream of per-message detections: a location is accumulated when the
board has stood still long enough.

Per sensor, consecutive detections whose centres stay within ``still_tolerance_m`` of the first
form a *still run*; a run that lasted ``still_s`` (from its first detection to one sample period
after its last) is a still period, the others are the board moving. Still periods of different
sensors that overlap in time are one board location. Each sensor's detection of a location is
the mean of its run: of the 3D centres (LiDAR, depth camera, radar) or of the image centres
(cameras, then one PnP on the mean). Detections that fail the board test (wrong spacing, not a
square, not planar) and messages without a board are counted by reason.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import DetectionSet, Intrinsics, SensorDetections
from fusion.calibration.errors import DetectionError
from fusion.calibration.geometry import BOARD, Board, board_reason
from fusion.calibration.image import board_pose_pnp
from fusion.errors import ModuleConfigError
from replay.products import BoardDetection

__all__ = ["AccumulateParams", "Accumulated", "Location", "accumulate", "reason_key"]

F64 = npt.NDArray[np.float64]
NS = 1_000_000_000


@dataclass(frozen=True, slots=True, kw_only=True)
class AccumulateParams:
    still_s: float = 1.0
    """How long the board must stand still (as one sensor sees it) to be a location."""
    still_tolerance_m: float = 0.03
    """Largest motion of a centre within a still run (LiDAR noise is ~1 cm per scan)."""
    still_tolerance_px: float = 1.0
    """The same for a camera's image centres (its PnP depth is noisier than its pixels)."""
    max_gap_s: float = 1.5
    """A run breaks where a sensor's detections are further apart than this."""
    min_detections: int = 2
    """Fewest detections in a still run."""
    min_sensors: int = 2
    """Locations seen by fewer sensors are dropped (counted)."""
    tolerance: float = 0.25
    """The board test's relative tolerance on the spacing."""

    def __post_init__(self) -> None:
        for name in ("still_s", "still_tolerance_m", "still_tolerance_px", "max_gap_s",
                     "tolerance"):
            if not getattr(self, name) > 0:
                raise ModuleConfigError("calibration", name, f"must be > 0, got "
                                        f"{getattr(self, name)!r}")
        if self.min_detections < 1 or self.min_sensors < 1:
            raise ModuleConfigError("calibration", "min_detections",
                                    "min_detections and min_sensors must be ≥ 1")


@dataclass(frozen=True, slots=True, kw_only=True)
class Location:
    """One board location: its time span and which sensors saw it (with how many messages)."""

    start_ns: int
    end_ns: int
    sensors: Mapping[str, int]


@dataclass(frozen=True, slots=True, kw_only=True)
class Accumulated:
    detections: DetectionSet
    locations: tuple[Location, ...]
    messages: Mapping[str, int]
    """Per sensor, the messages it detected on."""
    found: Mapping[str, int]
    """Per sensor, the messages with a board."""
    rejected: Mapping[str, int] = field(default_factory=dict)
    """Per reason (``sensor: reason``), messages without a usable board."""


def reason_key(reason: str) -> str:
    """A reason without its numbers, for counting (``"N hole crossings on the plate"``)."""
    head = reason.split(" (", maxsplit=1)[0].split(":", maxsplit=1)[0].strip()
    return re.sub(r"\d+(\.\d+)?", "N", head)


@dataclass(slots=True)
class _Run:
    stamps: list[int] = field(default_factory=list)
    points: list[F64] = field(default_factory=list)
    pixels: list[F64] = field(default_factory=list)


@dataclass(slots=True)
class _Sensor:
    name: str
    kind: str
    frame_id: str
    intrinsics: Intrinsics | None = None
    obs: list[BoardDetection] = field(default_factory=list)


def _intrinsics(det: BoardDetection) -> Intrinsics | None:
    if det.camera_k.shape != (3, 3):
        return None
    dist = np.concatenate([det.camera_d, np.zeros(max(0, 5 - det.camera_d.size))])[:5]
    return Intrinsics(width=det.width_px, height=det.height_px, k=det.camera_k, dist=dist)


def _runs(obs: list[BoardDetection], p: AccumulateParams, rejected: Counter[str],
          sensor: str, board: Board) -> list[_Run]:
    """Still periods of one sensor (its detections in time order)."""
    good = []
    for det in obs:
        if not det.found:
            rejected[f"{sensor}: {reason_key(det.reason)}"] += 1
            continue
        if det.centres_m.shape[0] == 4:
            why = board_reason(det.centres_m, board, tolerance=p.tolerance)
            if why is not None:
                rejected[f"{sensor}: {reason_key(why)}"] += 1
                continue
        good.append(det)
    if not good:
        return []
    stamps = np.array([d.stamp_ns for d in good], dtype=np.int64)
    period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 0.0
    runs: list[_Run] = []
    cur = _Run()
    anchor: F64 | None = None

    def close() -> None:
        if not cur.stamps:
            return
        lasted = (cur.stamps[-1] - cur.stamps[0] + period) / NS
        if lasted >= p.still_s and len(cur.stamps) >= p.min_detections:
            runs.append(cur)
        else:
            rejected[f"{sensor}: board moving or still too briefly"] += len(cur.stamps)

    for det in good:
        pix = det.centres_px.shape == (4, 2)
        c = det.centres_px if pix else det.centres_m
        tol = p.still_tolerance_px if pix else p.still_tolerance_m
        moved = anchor is None or anchor.shape != c.shape or \
            float(np.max(np.linalg.norm(c - anchor, axis=1))) > tol
        gap = bool(cur.stamps) and (det.stamp_ns - cur.stamps[-1]) / NS > p.max_gap_s
        if moved or gap:
            close()
            cur = _Run()
            anchor = c
        cur.stamps.append(det.stamp_ns)
        cur.points.append(det.centres_m)
        if pix:
            cur.pixels.append(det.centres_px)
    close()
    return runs


def accumulate(detections: Iterable[BoardDetection], params: AccumulateParams | None = None,
               *, board: Board = BOARD, source: str = "detections") -> Accumulated:
    """Board locations from every sensor's detections (any order)."""
    p = params or AccumulateParams()
    sensors: dict[str, _Sensor] = {}
    for det in detections:
        s = sensors.get(det.sensor)
        if s is None:
            s = sensors[det.sensor] = _Sensor(name=det.sensor, kind=det.kind,
                                              frame_id=det.frame_id)
        elif s.kind != det.kind:
            raise DetectionError(source, f"sensor {det.sensor!r} is detected as both {s.kind} "
                                 f"and {det.kind} (two modules share the name)")
        intr = _intrinsics(det)
        if intr is not None:
            s.intrinsics = intr
        s.obs.append(det)
    rejected: Counter[str] = Counter()
    periods: list[tuple[int, int, str, _Run]] = []
    for s in sensors.values():
        s.obs.sort(key=lambda d: d.stamp_ns)
        for run in _runs(s.obs, p, rejected, s.name, board):
            periods.append((run.stamps[0], run.stamps[-1], s.name, run))
    periods.sort(key=lambda x: (x[0], x[1]))
    clusters: list[list[tuple[int, int, str, _Run]]] = []
    end = -math.inf
    for item in periods:
        if clusters and item[0] <= end:
            clusters[-1].append(item)
            end = max(end, item[1])
        else:
            clusters.append([item])
            end = item[1]
    kept = []
    for cluster in clusters:
        names = {c[2] for c in cluster}
        if len(names) < p.min_sensors:
            for _s, _e, name, run in cluster:
                rejected[f"{name}: location seen by fewer than {p.min_sensors} sensors"] += \
                    len(run.stamps)
        else:
            kept.append(cluster)
    clusters = kept
    n = len(clusters)
    per_sensor: dict[str, list[_Run | None]] = {name: [None] * n for name in sensors}
    locations = []
    for i, cluster in enumerate(clusters):
        seen: dict[str, int] = {}
        for _s, _e, name, run in cluster:
            have = per_sensor[name][i]
            if have is not None:
                rejected[f"{name}: two still periods in one location"] += min(
                    len(have.stamps), len(run.stamps))
                if len(have.stamps) >= len(run.stamps):
                    continue
            per_sensor[name][i] = run
            seen[name] = len(run.stamps)
        locations.append(Location(start_ns=min(c[0] for c in cluster),
                                  end_ns=max(c[1] for c in cluster), sensors=seen))
    out = []
    for name, s in sensors.items():
        out.append(_sensor_detections(s, per_sensor[name], source))
    dets = DetectionSet(sensors=tuple(out), board=board, rejected=dict(rejected))
    return Accumulated(detections=dets, locations=tuple(locations),
                       messages={n: len(s.obs) for n, s in sensors.items()},
                       found={n: sum(1 for d in s.obs if d.found) for n, s in sensors.items()},
                       rejected=dict(rejected))


def _sensor_detections(s: _Sensor, runs: list[_Run | None], source: str) -> SensorDetections:
    n = len(runs)
    radar = s.kind in ("radar", "radar3d")
    per, dims = (1, 2 if s.kind == "radar" else 3) if radar else (4, 3)
    points = np.full((n, per, dims), np.nan)
    pixels = np.full((n, 4, 2), np.nan) if s.kind == "camera" else None
    for i, run in enumerate(runs):
        if run is None:
            continue
        if pixels is not None and s.intrinsics is not None and len(run.pixels) == len(
                run.points):
            mean_px = np.mean(run.pixels, axis=0)
            pixels[i] = mean_px
            try:
                points[i] = board_pose_pnp(mean_px, s.intrinsics).centres_in_camera
            except DetectionError:
                points[i] = np.mean(run.points, axis=0)
        else:
            points[i] = np.mean(run.points, axis=0)[:, :dims]
    has_px = pixels is not None and bool(np.isfinite(pixels).any())
    return SensorDetections(name=s.name, kind=s.kind,  # type: ignore[arg-type]
                            points=points, source=source, frame_id=s.frame_id,
                            pixels=pixels if has_px else None, intrinsics=s.intrinsics)
