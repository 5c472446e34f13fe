"""The indoor recordings as per-scan aligned arrays (:class:`IndoorFrames`).

The indoor recordings as per-scan aligned arrays: :class:`IndoorFrames` and :func:`load_indoor`
(what each array holds: :mod:`fusion.indoor`).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.depth import beams_in_fov, cloud_in_frame, fill_gaps, points_to_scan, rotation_matrix
from fusion.errors import FusionError
from fusion.sonar import SonarFilter, SonarFilterParams, combine_beams, sonar_to_beams
from fusion.sonar_map import SonarPose, sonar_map_ranges
from replay.errors import TransformError
from replay.sources.recording import open_recording
from replay.tf import TransformBuffer

__all__ = [
    "FUSION_FOV_RAD",
    "INDOOR_SONAR_FILTER",
    "PROJECT_ROOT",
    "SHIPPED_MODELS",
    "SHIPPED_RECORDINGS",
    "SHIPPED_RUN",
    "SHIPPED_SHA256",
    "STRATEGIES",
    "IndoorFrames",
    "SonarMountInScan",
    "cache_dir",
    "default_recording",
    "load_indoor",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]

PROJECT_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_RECORDINGS = PROJECT_ROOT / "recordings"
SHIPPED_MODELS = Path(__file__).resolve().parents[1] / "models"

FUSION_FOV_RAD = (-0.75, 0.75)
"""The fusion FoV in ``base_scan``: the depth camera's horizontal view (87°), both sonar cones."""

STRATEGIES = ("lidar", "rule", "lidar_sonar", "lidar_camera_sonar")

INDOOR_SONAR_FILTER = SonarFilterParams(window=5, q=0.4)
"""The sonar filter of :func:`load_indoor`: a 5-sample median, Kalman process noise 0.4 m²."""

SCAN_TOPIC = "/scan"
TRUTH_SCAN_TOPIC = "/ground_truth/scan"
TRUTH_POSE_TOPIC = "/ground_truth/pose"
SONAR_TOPICS = ("/sonar/left", "/sonar/right")
IDEAL_SONAR_TOPICS = ("/ground_truth/sonar/left", "/ground_truth/sonar/right")
CAMERA_TOPIC = "/camera/depth/points"
TF_TOPICS = ("/tf", "/tf_static")
SCAN_FRAME = "base_scan"
ODOM_FRAME = "odom"
FOOTPRINT_FRAME = "base_footprint"

CAMERA_Z_BAND_M = (-0.08, 0.03)
CAMERA_RANGE_M = (0.1, 10.0)
MAX_CAMERA_AGE_NS = 300_000_000
"""A depth cloud older than this (log time) is not used for a scan."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarMountInScan:
    """A sonar's position and axis in ``base_scan`` (from ``/tf_static``) and its cone width."""

    frame_id: str
    xy_m: tuple[float, float]
    yaw_rad: float
    fov_rad: float


@dataclass(frozen=True, slots=True, kw_only=True)
class IndoorFrames:
    """One row per ``/scan``: ``S`` scans of ``B`` beams (see the module docstring)."""

    source: str
    stamps_ns: I64
    """``(S,)`` header stamps of the scans."""
    log_times_ns: I64
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    lidar_m: F32
    """``(S, B)`` raw ranges (``0.0`` = no return)."""
    truth_m: F32
    """``(S, B)`` ground-truth ranges (``nan`` where a scan had no truth)."""
    sonar_raw_m: F32
    """``(S, 2)`` last raw reading of the left and right sonar (``nan`` none yet)."""
    sonar_filtered_m: F32
    """``(S, 2)`` last filtered reading (``nan`` unknown, ``inf`` no obstacle)."""
    sonar_beams_m: F32
    """``(S, 2, B)`` each filtered reading on the LiDAR's beams (``nan`` outside its cone)."""
    sonar_ideal_m: F32
    """``(S, 2)`` the last ``/ground_truth/sonar/{left,right}`` reading before each scan: the
    ideal sonar (no noise; ``inf`` no echo; ``nan`` none, or a recording without it)."""
    sonar_map_m: F32
    """``(S, B)`` the causal sonar evidence grid ray-cast along each beam (``inf``: nothing
    within 3.5 m, ``nan``: no odometry pose yet), :func:`fusion.sonar_map.sonar_map_ranges`."""
    camera_m: F32
    """``(S, B)`` the depth camera's per-beam ranges (``nan``: no point in the band)."""
    camera_points_in_scan: tuple[F32, ...]
    """Per scan, the band's camera points ``(N, 3)`` in ``base_scan`` (for viewing)."""
    pose_odom_xyyaw: F64
    """``(S, 3)`` ``base_scan`` in ``odom`` (x, y, yaw)."""
    pose_truth_xyyaw: F64
    """``(S, 3)`` ``base_scan`` in ``map`` from ``/ground_truth/pose`` (``nan`` without it)."""
    sonar_mounts: tuple[SonarMountInScan, ...]
    fov_mask: Bool
    """``(B,)`` the fusion FoV (the sonar cones)."""
    camera_fov_mask: Bool
    """``(B,)`` the camera's horizontal view (a superset of ``fov_mask``)."""
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def n_scans(self) -> int:
        return int(self.lidar_m.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.lidar_m.shape[1])

    @property
    def angles_rad(self) -> F64:
        return self.angle_min_rad + self.angle_increment_rad * np.arange(
            self.n_beams, dtype=np.float64
        )

    @property
    def lidar_valid(self) -> Bool:
        """``(S, B)``: beams with a return inside ``[range_min, range_max]``."""
        r = self.lidar_m
        return np.isfinite(r) & (r >= self.range_min_m) & (r <= self.range_max_m)

    @property
    def sonar_m(self) -> F32:
        """``(S, B)`` both sonars merged per beam (the nearest finite reading, else inf/nan)."""
        return np.stack([combine_beams(list(row)) for row in self.sonar_beams_m])

    def lidar_for_fusion(self) -> F32:
        """``(S, B)`` the LiDAR with no-return beams as ``nan`` (0.0 → missing reading)."""
        return np.where(self.lidar_valid, self.lidar_m, np.nan).astype(np.float32)

    @property
    def has_ideal_sonar(self) -> bool:
        """Whether the recording holds the ideal sonar (``/ground_truth/sonar/*``)."""
        return bool(np.isfinite(self.sonar_ideal_m).any() or np.isinf(self.sonar_ideal_m).any())

    def with_ideal_sonar(self) -> IndoorFrames:
        """These frames with the ideal sonar in place of the filtered one: ``sonar_filtered_m``,
        ``sonar_beams_m`` and ``sonar_map_m`` recomputed from ``sonar_ideal_m`` (unfiltered: it
        has no noise). Every strategy then sees a perfect sonar, so what is left of its error
        is the cost of one range per 30° cone (and of the other sensors)."""
        if not self.has_ideal_sonar:
            raise FusionError(
                f"{self.source}: no /ground_truth/sonar/left|right (the ideal sonar); "
                "recordings made by `fusion-replay simulate indoor` hold it"
            )
        ideal = self.sonar_ideal_m.astype(np.float32)
        beams, smap = _sonar_inputs(
            ideal, self.sonar_mounts, angles_rad=self.angles_rad,
            pose_odom_xyyaw=self.pose_odom_xyyaw, lidar_m=self.lidar_for_fusion(),
        )  # fmt: skip
        return replace(self, sonar_filtered_m=ideal, sonar_beams_m=beams, sonar_map_m=smap)

    def cone_masks(self) -> Bool:
        """``(K, B)`` which beams lie in each sonar's cone."""
        return _cone_rows(self.angles_rad, self.sonar_mounts)

    def take(self, n: int) -> IndoorFrames:
        """The first ``n`` scans."""
        k = max(0, min(int(n), self.n_scans))
        return IndoorFrames(
            source=self.source,
            stamps_ns=self.stamps_ns[:k],
            log_times_ns=self.log_times_ns[:k],
            angle_min_rad=self.angle_min_rad,
            angle_increment_rad=self.angle_increment_rad,
            range_min_m=self.range_min_m,
            range_max_m=self.range_max_m,
            lidar_m=self.lidar_m[:k],
            truth_m=self.truth_m[:k],
            sonar_raw_m=self.sonar_raw_m[:k],
            sonar_filtered_m=self.sonar_filtered_m[:k],
            sonar_beams_m=self.sonar_beams_m[:k],
            sonar_ideal_m=self.sonar_ideal_m[:k],
            sonar_map_m=self.sonar_map_m[:k],
            camera_m=self.camera_m[:k],
            camera_points_in_scan=self.camera_points_in_scan[:k],
            pose_odom_xyyaw=self.pose_odom_xyyaw[:k],
            pose_truth_xyyaw=self.pose_truth_xyyaw[:k],
            sonar_mounts=self.sonar_mounts,
            fov_mask=self.fov_mask,
            camera_fov_mask=self.camera_fov_mask,
            extra=self.extra,
        )


SHIPPED_SHA256 = {
    "train": "3af44388a40fdf0c06ae023632915858fe200b0708a23fa02ea9d1984670477b",
    "test": "688713687673a2902f05bf72722f1bc7af65c9e36378f099861970fc65f030e9",
}
"""sha256 of ``recordings/indoor_<layout>.mcap`` (``tests/fusion/test_indoor_shipped.py`` checks
both against the files and against a fresh simulation)."""
SHIPPED_RUN = {"duration_s": 15.0, "seed": 0}
"""How the shipped recordings were simulated (``recordings/README.md``)."""


def cache_dir() -> Path:
    """Where an installed package keeps what it regenerates: ``$FUSION_REPLAY_CACHE``, else
    ``$XDG_CACHE_HOME/fusion-replay``, else ``~/.cache/fusion-replay``."""
    if env := os.environ.get("FUSION_REPLAY_CACHE"):
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fusion-replay"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def default_recording(layout: str = "test") -> Path:
    """The shipped recording of a layout (``train`` or ``test``).

    In a source checkout it is ``recordings/indoor_<layout>.mcap``. An installed wheel does not
    carry ``recordings/``: there the same run is simulated once with the command that made the
    shipped file (:data:`SHIPPED_RUN`; deterministic, a few seconds) into :func:`cache_dir`, its
    map beside it, and reused. Its sha256 is compared with the shipped file's
    (:data:`SHIPPED_SHA256`); a mismatch (another numpy on the user's machine, say) is one
    warning line, and the run goes on with the regenerated recording."""
    if layout not in ("train", "test"):
        raise FusionError(f"unknown layout {layout!r} (train or test)")
    shipped = SHIPPED_RECORDINGS / f"indoor_{layout}.mcap"
    if shipped.is_file():
        return shipped
    cached = cache_dir() / "recordings" / f"indoor_{layout}.mcap"
    if not (cached.is_file() and cached.with_name(cached.stem + "_map.yaml").is_file()):
        import sys
        import warnings

        from replay.simulate.indoor import simulate_indoor

        cached.parent.mkdir(parents=True, exist_ok=True)
        print(f"fusion-replay: {shipped} is not here (an installed package): simulating the same "
              f"run into {cached}", file=sys.stderr)  # fmt: skip
        simulate_indoor(layout=layout, duration_s=SHIPPED_RUN["duration_s"],
                        seed=int(SHIPPED_RUN["seed"]), out=cached, overwrite=True)  # fmt: skip
        if _sha256(cached) != SHIPPED_SHA256[layout]:
            warnings.warn(f"{cached} differs from the shipped indoor_{layout}.mcap (sha256): "
                          "figures may differ from the README's", stacklevel=2)  # fmt: skip
    return cached


def _yaw(rotation_xyzw: tuple[float, float, float, float]) -> float:
    r = rotation_matrix(rotation_xyzw)
    return math.atan2(float(r[1, 0]), float(r[0, 0]))


def _interp_pose(
    stamps_ns: I64, xyyaw: F64, t_ns: int, tolerance_ns: int = 100_000_000
) -> tuple[float, float, float]:
    if stamps_ns.size == 0:
        return (math.nan, math.nan, math.nan)
    i = int(np.searchsorted(stamps_ns, t_ns))
    if i < stamps_ns.size and stamps_ns[i] == t_ns:
        x, y, yaw = xyyaw[i]
        return (float(x), float(y), float(yaw))
    if i in (0, stamps_ns.size):
        j = 0 if i == 0 else stamps_ns.size - 1
        if abs(int(stamps_ns[j]) - t_ns) > tolerance_ns:
            return (math.nan, math.nan, math.nan)
        x, y, yaw = xyyaw[j]
        return (float(x), float(y), float(yaw))
    a = (t_ns - int(stamps_ns[i - 1])) / (int(stamps_ns[i]) - int(stamps_ns[i - 1]))
    p0, p1 = xyyaw[i - 1], xyyaw[i]
    dyaw = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    return (
        float(p0[0] + a * (p1[0] - p0[0])),
        float(p0[1] + a * (p1[1] - p0[1])),
        float(p0[2] + a * dyaw),
    )


def load_indoor(
    path: str | Path | None = None,
    *,
    sonar_params: SonarFilterParams | None = None,
    max_scans: int | None = None,
    keep_points: bool = True,
    camera_fill_beams: int = 1,
) -> IndoorFrames:
    """Per-scan aligned arrays of an indoor recording (default: the shipped test recording).

    ``sonar_params``: the sonar filter (``None``: :data:`INDOOR_SONAR_FILTER`)."""
    src = Path(path) if path is not None else default_recording("test")
    tf = TransformBuffer(cache_ns=10**13, extrapolation_tolerance_ns=60_000_000)
    params = sonar_params if sonar_params is not None else INDOOR_SONAR_FILTER
    filters = [SonarFilter(params), SonarFilter(params)]
    sonar_state = np.full((2, 2), np.nan)  # (sonar, raw/filtered)
    ideal_state = np.full(2, np.nan)  # the ideal sonar's last reading
    ideal_rows: list[F32] = []
    sonar_frame = ["sonar_left_link", "sonar_right_link"]
    sonar_fov = [math.radians(30.0), math.radians(30.0)]
    scans: list[tuple[int, int, F32, F32]] = []  # stamp, log, ranges, sonar state
    scan_geom: tuple[float, float, float, float] | None = None
    truth: dict[int, F32] = {}
    gt_stamps: list[int] = []
    gt_poses: list[tuple[float, float, float]] = []
    clouds: list[tuple[int, int, str, F32]] = []  # log, stamp, frame, xyz
    scan_cloud: list[int] = []
    with open_recording(src) as rec:
        available = {t.name for t in rec.topics} if hasattr(rec, "topics") else set()
        wanted = [SCAN_TOPIC, *SONAR_TOPICS, CAMERA_TOPIC, *TF_TOPICS, TRUTH_SCAN_TOPIC,
                  TRUTH_POSE_TOPIC, *IDEAL_SONAR_TOPICS]  # fmt: skip
        topics = [t for t in wanted if not available or t in available]
        if SCAN_TOPIC not in topics:
            raise FusionError(f"{src}: no {SCAN_TOPIC} topic")
        for msg in rec.messages(topics):
            topic = msg.topic
            data = msg.data
            if topic in TF_TOPICS:
                tf.feed(msg)
            elif topic in SONAR_TOPICS:
                k = SONAR_TOPICS.index(topic)
                sonar_frame[k] = str(data.header.frame_id)
                sonar_fov[k] = float(data.field_of_view)
                value = filters[k].update(
                    float(data.range),
                    msg.stamp_ns,
                    min_range_m=float(data.min_range),
                    max_range_m=float(data.max_range),
                )
                sonar_state[k] = (float(data.range), value)
            elif topic in IDEAL_SONAR_TOPICS:
                ideal_state[IDEAL_SONAR_TOPICS.index(topic)] = float(data.range)
            elif topic == CAMERA_TOPIC:
                xyz = np.asarray(data.xyz(finite_only=True), dtype=np.float32)
                clouds.append((msg.log_time_ns, msg.stamp_ns, str(data.header.frame_id), xyz))
            elif topic == SCAN_TOPIC:
                if max_scans is not None and len(scans) >= max_scans:
                    continue
                if scan_geom is None:
                    scan_geom = (
                        float(data.angle_min),
                        float(data.angle_increment),
                        float(data.range_min),
                        float(data.range_max),
                    )
                ranges = np.array(data.ranges, dtype=np.float32)
                scans.append((msg.stamp_ns, msg.log_time_ns, ranges,
                              sonar_state.astype(np.float32).copy()))  # fmt: skip
                ideal_rows.append(ideal_state.astype(np.float32).copy())
                scan_cloud.append(len(clouds) - 1)
            elif topic == TRUTH_SCAN_TOPIC:
                truth[msg.stamp_ns] = np.array(data.ranges, dtype=np.float32)
            elif topic == TRUTH_POSE_TOPIC:
                p, q = data.pose.position, data.pose.orientation
                gt_stamps.append(msg.stamp_ns)
                gt_poses.append(
                    (float(p.x), float(p.y), _yaw((float(q.x), float(q.y), float(q.z), float(q.w))))
                )
    if not scans or scan_geom is None:
        raise FusionError(f"{src}: the recording holds no {SCAN_TOPIC} message")
    angle_min, inc, rmin, rmax = scan_geom
    n_beams = int(scans[0][2].shape[0])
    angles = angle_min + inc * np.arange(n_beams, dtype=np.float64)
    s = len(scans)
    mounts: list[SonarMountInScan] = []
    t0 = scans[0][0]
    for k in range(2):
        try:
            pose = tf.lookup_pose(SCAN_FRAME, sonar_frame[k], t0)
        except TransformError as err:
            raise FusionError(f"{src}: no mount for {sonar_frame[k]!r} in TF ({err})") from err
        axis = rotation_matrix(pose.rotation_xyzw)[:, 0]
        mounts.append(
            SonarMountInScan(
                frame_id=sonar_frame[k],
                xy_m=(float(pose.translation_m[0]), float(pose.translation_m[1])),
                yaw_rad=math.atan2(float(axis[1]), float(axis[0])),
                fov_rad=sonar_fov[k],
            )
        )
    try:
        foot_in_scan = tf.lookup(SCAN_FRAME, FOOTPRINT_FRAME, t0)
    except TransformError as err:
        raise FusionError(f"{src}: no {FOOTPRINT_FRAME} → {SCAN_FRAME} in TF ({err})") from err
    scan_in_foot = foot_in_scan.inverse()
    gt_t = np.asarray(gt_stamps, dtype=np.int64)
    gt_p = np.asarray(gt_poses, dtype=np.float64).reshape(-1, 3)
    order = np.argsort(gt_t, kind="stable")
    gt_t, gt_p = gt_t[order], gt_p[order]
    mx, my = scan_in_foot.translation_m[0], scan_in_foot.translation_m[1]

    lidar = np.stack([sc[2] for sc in scans]).astype(np.float32)
    truth_m = np.full((s, n_beams), np.nan, dtype=np.float32)
    state = np.stack([sc[3] for sc in scans])
    camera = np.full((s, n_beams), np.nan, dtype=np.float32)
    points: list[F32] = []
    pose_odom = np.full((s, 3), np.nan)
    pose_truth = np.full((s, 3), np.nan)
    empty = np.zeros((0, 3), dtype=np.float32)
    cam_fov = beams_in_fov(angles, FUSION_FOV_RAD)
    for i, (stamp, log_ns, _r, _st) in enumerate(scans):
        t = truth.get(stamp)
        if t is not None and t.shape[0] == n_beams:
            truth_m[i] = t
        try:
            odom = tf.lookup(ODOM_FRAME, SCAN_FRAME, stamp)
        except TransformError:
            odom = None
        if odom is not None:
            pose_odom[i] = (odom.translation_m[0], odom.translation_m[1],
                            _yaw(odom.rotation_xyzw))  # fmt: skip
        fx, fy, fyaw = _interp_pose(gt_t, gt_p, stamp)
        c, sn = math.cos(fyaw), math.sin(fyaw)
        pose_truth[i] = (fx + c * mx - sn * my, fy + sn * mx + c * my, fyaw)
        ci = scan_cloud[i]
        pts_scan = empty
        if ci >= 0 and log_ns - clouds[ci][0] <= MAX_CAMERA_AGE_NS:
            _log, c_stamp, c_frame, xyz = clouds[ci]
            try:
                moved = cloud_in_frame(
                    tf, xyz, cloud_frame=c_frame, cloud_stamp_ns=c_stamp,
                    target_frame=SCAN_FRAME, stamp_ns=stamp, fixed_frame=ODOM_FRAME,
                )  # fmt: skip
            except TransformError:
                moved = None
            if moved is not None:
                band = (moved[:, 2] >= CAMERA_Z_BAND_M[0]) & (moved[:, 2] <= CAMERA_Z_BAND_M[1])
                pts_scan = np.asarray(moved[band], dtype=np.float32)
                camera[i] = points_to_scan(
                    pts_scan, angle_min_rad=angle_min, angle_increment_rad=inc,
                    n_beams=n_beams, z_min_m=CAMERA_Z_BAND_M[0], z_max_m=CAMERA_Z_BAND_M[1],
                    fov_rad=FUSION_FOV_RAD, range_min_m=CAMERA_RANGE_M[0],
                    range_max_m=CAMERA_RANGE_M[1],
                )  # fmt: skip
        if camera_fill_beams > 0:
            camera[i] = np.where(cam_fov, fill_gaps(camera[i], camera_fill_beams), np.nan)
        points.append(pts_scan if keep_points else empty)
    sonar_filtered = state[:, :, 1].astype(np.float32)
    lidar_ok = np.isfinite(lidar) & (lidar >= rmin) & (lidar <= rmax)
    sonar_beams, sonar_map = _sonar_inputs(
        sonar_filtered, mounts, angles_rad=angles, pose_odom_xyyaw=pose_odom,
        lidar_m=np.where(lidar_ok, lidar, np.nan).astype(np.float32),
    )  # fmt: skip
    return IndoorFrames(
        source=str(src),
        stamps_ns=np.array([sc[0] for sc in scans], dtype=np.int64),
        log_times_ns=np.array([sc[1] for sc in scans], dtype=np.int64),
        angle_min_rad=angle_min,
        angle_increment_rad=inc,
        range_min_m=rmin,
        range_max_m=rmax,
        lidar_m=lidar,
        truth_m=truth_m,
        sonar_raw_m=state[:, :, 0].astype(np.float32),
        sonar_filtered_m=sonar_filtered,
        sonar_beams_m=sonar_beams,
        sonar_ideal_m=np.stack(ideal_rows).astype(np.float32),
        sonar_map_m=sonar_map,
        camera_m=camera,
        camera_points_in_scan=tuple(points),
        pose_odom_xyyaw=pose_odom,
        pose_truth_xyyaw=pose_truth,
        sonar_mounts=tuple(mounts),
        fov_mask=np.any(_cone_rows(angles, mounts), axis=0),
        camera_fov_mask=beams_in_fov(angles, FUSION_FOV_RAD),
    )


def _cone_rows(angles: F64, mounts: Sequence[SonarMountInScan]) -> Bool:
    """``(K, B)`` the beams inside each sonar's cone."""
    rows = [
        np.isposinf(
            sonar_to_beams(
                math.inf, angles_rad=angles, sonar_yaw_in_lidar_rad=m.yaw_rad, fov_rad=m.fov_rad
            )
        )
        for m in mounts
    ]
    return np.asarray(rows, dtype=bool).reshape(len(mounts), angles.shape[0])


def _sonar_inputs(
    readings_m: F32,
    mounts: Sequence[SonarMountInScan],
    *,
    angles_rad: F64,
    pose_odom_xyyaw: F64,
    lidar_m: F32,
) -> tuple[F32, F32]:
    """From each scan's sonar readings ``(S, K)``: the readings on the beams ``(S, K, B)``
    (``nan`` outside each cone) and the causal ``sonar_map`` ranges ``(S, B)``."""
    s = readings_m.shape[0]
    beams = np.full((s, len(mounts), angles_rad.shape[0]), np.nan, dtype=np.float32)
    for i in range(s):
        for k, m in enumerate(mounts):
            beams[i, k] = sonar_to_beams(
                float(readings_m[i, k]), angles_rad=angles_rad, sonar_xy_in_lidar_m=m.xy_m,
                sonar_yaw_in_lidar_rad=m.yaw_rad, fov_rad=m.fov_rad,
            )  # fmt: skip
    smap = sonar_map_ranges(
        pose_odom_xyyaw=pose_odom_xyyaw,
        sonar_m=readings_m,
        sonars=[SonarPose(xy_m=m.xy_m, yaw_rad=m.yaw_rad, fov_rad=m.fov_rad) for m in mounts],
        lidar_m=lidar_m,
        angles_rad=angles_rad,
    )
    return beams, smap
