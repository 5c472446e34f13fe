"""KITTI raw drives → MCAP (ROS2 CDR): the cameras present, the Velodyne, the OXTS GPS/IMU.

A drive folder as the raw data download unpacks it (the devkit's ``readme.txt``)::

    2011_09_26/
        calib_cam_to_cam.txt  calib_velo_to_cam.txt  calib_imu_to_velo.txt
        2011_09_26_drive_0001_sync/
            image_00/ … image_03/   data/0000000000.png …   timestamps.txt
            velodyne_points/        data/0000000000.bin …   timestamps.txt
            oxts/                   data/0000000000.txt …   timestamps.txt

Topics (frames in brackets): ``/lidar/points`` (``lidar``; the .bin as it is: float32 x, y, z,
reflectance); image_02 (the left colour camera) as the driving contract's ``/camera/image/
compressed`` + ``/camera/camera_info`` (``camera``) and every camera present as
``/kitti/image_0N/compressed`` + ``/kitti/image_0N/camera_info`` (``camera_0N``): the PNG bytes as
they are, CameraInfo from ``P_rect_0N`` / ``S_rect_0N`` (the ``_sync`` images are rectified:
``D`` zeros, ``R`` identity; ``P`` = ``K_rect [I | 0]`` in the camera's own frame, the offset
``P_rect_0N[:, 3]`` being in the TF below, so projecting a point of that frame with ``P`` gives the
devkit's pixel); OXTS as ``/oxts/fix`` (sensor_msgs/NavSatFix: latitude,
longitude, altitude, the position accuracy as a diagonal covariance), ``/oxts/imu``
(sensor_msgs/Imu in ``base_link``: orientation from roll, pitch, yaw; angular rates wf, wl, wu;
accelerations af, al, au) and ``/oxts/pose`` (geometry_msgs/PoseStamped in ``odom``: the devkit's
``convertOxtsToPose``, the Mercator position relative to the first fix) with the same pose on
``/tf`` (``odom → base_link``). ``/tf_static``: ``base_link`` (the OXTS unit) → ``lidar`` from
``calib_imu_to_velo.txt``, ``lidar → camera_00`` from ``calib_velo_to_cam.txt`` and
``R_rect_00`` (the rectified camera 0), ``camera_00 → camera_0N`` (each rectified camera's offset,
``K⁻¹ · P_rect_0N[:, 3]``), and ``camera_00 → camera`` (= ``camera_02``).

Stamps are each sensor's own ``timestamps.txt`` (``YYYY-MM-DD HH:MM:SS.fffffffff``, UTC). A sensor
without one is stamped at 10 Hz from its frame numbers (from the drive's first stamp), and a
drive without ``oxts/`` has no GPS, IMU or pose: both said in one warning line.
"""

from __future__ import annotations

import datetime as _dt
import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from replay.convert import driving_topics as dt
from replay.convert.errors import ConversionError
from replay.convert.kitti_files import KittiFormatError, png_size, read_velodyne
from replay.errors import RecordingError

if TYPE_CHECKING:
    from replay.sources.writer import McapWriter

__all__ = [
    "OXTS_FIELDS",
    "KittiRawSummary",
    "is_raw_drive",
    "kitti_raw_to_mcap",
    "oxts_poses",
    "raw_command",
    "read_oxts",
    "read_raw_calib",
    "read_timestamps",
]

F64 = npt.NDArray[np.float64]
PERIOD_NS = 100_000_000
OXTS_FIELDS = ("lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu",
               "ax", "ay", "az", "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu",
               "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode",
               "orimode")
"""The 30 values of an OXTS line, in the devkit's order (``oxts/dataformat.txt``)."""
EARTH_RADIUS_M = 6378137.0
CAMERAS = ("image_00", "image_01", "image_02", "image_03")
MAIN_CAMERA = "image_02"
SENSORS = (*CAMERAS, "velodyne_points", "oxts")
_STAMP = re.compile(r"^(\d{4})-(\d{2})-(\d{2}) (\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?$")


@dataclass(frozen=True, slots=True, kw_only=True)
class KittiRawSummary:
    path: Path
    frames: int
    cameras: tuple[str, ...]
    images: int
    clouds: int
    points: int
    oxts: int
    warnings: tuple[str, ...] = ()


def is_raw_drive(root: Path) -> bool:
    """A folder with the raw layout's sensor folders (``image_0N``, ``velodyne_points``,
    ``oxts``) and no ``label_02``/``label_2``."""
    return any((root / s / "data").is_dir() for s in SENSORS) and not (
        (root / "label_02").is_dir() or (root / "label_2").is_dir())


# -- files ----------------------------------------------------------------------------------------


def read_raw_calib(path: Path) -> dict[str, F64]:
    """``key: numbers`` lines of a raw calibration file (``calib_time`` and other text kept out)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConversionError(f"{path}: missing calibration file (KITTI raw keeps calib_*.txt "
                              "one level above the drive folder)") from None
    except (OSError, UnicodeDecodeError) as err:
        raise KittiFormatError(path, f"cannot read: {err}") from err
    out: dict[str, F64] = {}
    for n, line in enumerate(text.splitlines(), 1):
        key, colon, rest = line.partition(":")
        if not colon:
            if line.strip():
                raise KittiFormatError(path, f"line {n}: expected 'key: values'")
            continue
        try:
            out[key.strip()] = np.asarray([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            continue  # calib_time: 09-Jan-2012 13:57:47
    return out


def _calib(values: dict[str, F64], path: Path, key: str, n: int) -> F64:
    v = values.get(key)
    if v is None or v.size != n:
        got = "missing" if v is None else f"{v.size} values"
        raise KittiFormatError(path, f"{key}: expected {n} values ({got})")
    return v


def read_timestamps(path: Path) -> list[int]:
    """A ``timestamps.txt``: one ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC) per frame → ns."""
    out = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise KittiFormatError(path, f"cannot read: {err}") from err
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        m = _STAMP.match(line.strip())
        if m is None:
            raise KittiFormatError(path, f"line {n}: {line.strip()!r} is not a time "
                                   "YYYY-MM-DD HH:MM:SS.fffffffff")
        y, mo, d, h, mi, s = (int(g) for g in m.groups()[:6])
        frac = (m.group(7) or "0").ljust(9, "0")
        try:
            epoch = _dt.datetime(y, mo, d, h, mi, s, tzinfo=_dt.UTC).timestamp()
        except ValueError as err:
            raise KittiFormatError(path, f"line {n}: {err}") from None
        out.append(int(epoch) * 1_000_000_000 + int(frac))
    return out


def read_oxts(path: Path) -> F64:
    """One OXTS file: the 30 values of :data:`OXTS_FIELDS`."""
    try:
        parts = path.read_text(encoding="utf-8").split()
    except (OSError, UnicodeDecodeError) as err:
        raise KittiFormatError(path, f"cannot read: {err}") from err
    if len(parts) != len(OXTS_FIELDS):
        raise KittiFormatError(path, f"{len(parts)} values; an OXTS line has "
                               f"{len(OXTS_FIELDS)} ({' '.join(OXTS_FIELDS[:6])} ...)")
    try:
        return np.asarray([float(p) for p in parts], dtype=np.float64)
    except ValueError as err:
        raise KittiFormatError(path, f"not a number: {err}") from None


def _rot_rpy(roll: float, pitch: float, yaw: float) -> F64:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    out: F64 = rz @ ry @ rx
    return out


def oxts_poses(oxts: F64) -> F64:
    """``(N, 4, 4)`` poses of the OXTS unit relative to the first (the devkit's
    ``convertOxtsToPose``: Mercator x/y at the first latitude's scale, altitude as z, rotation
    Rz(yaw)·Ry(pitch)·Rx(roll))."""
    if oxts.shape[0] == 0:
        return np.zeros((0, 4, 4))
    scale = math.cos(math.radians(oxts[0, 0]))
    out = np.zeros((oxts.shape[0], 4, 4))
    for i, row in enumerate(oxts):
        lat, lon, alt, roll, pitch, yaw = row[:6]
        t = (scale * lon * math.pi * EARTH_RADIUS_M / 180.0,
             scale * EARTH_RADIUS_M * math.log(math.tan((90.0 + lat) * math.pi / 360.0)), alt)
        out[i, :3, :3] = _rot_rpy(roll, pitch, yaw)
        out[i, :3, 3] = t
        out[i, 3, 3] = 1.0
    first_inv = np.linalg.inv(out[0])
    poses: F64 = first_inv @ out
    return poses


# -- the drive ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class _Sensor:
    name: str
    files: tuple[Path, ...]
    frames: tuple[int, ...]
    stamps_ns: tuple[int, ...] | None


def _sensor(root: Path, name: str, suffix: str) -> _Sensor | None:
    data = root / name / "data"
    if not data.is_dir():
        return None
    files = sorted(p for p in data.glob(f"*{suffix}") if p.stem.isdigit())
    frames = tuple(int(p.stem) for p in files)
    stamps_file = root / name / "timestamps.txt"
    stamps = None
    if stamps_file.is_file():
        all_stamps = read_timestamps(stamps_file)
        if frames and max(frames) >= len(all_stamps):
            raise KittiFormatError(stamps_file, f"{len(all_stamps)} stamps, but frame "
                                   f"{max(frames)} in {data}")
        stamps = tuple(all_stamps[k] for k in frames)
    return _Sensor(name=name, files=tuple(files), frames=frames, stamps_ns=stamps)


def _inverse(rot: F64, t: F64) -> tuple[F64, F64]:
    """The pose of a frame ``B`` in ``A`` from ``p_B = rot · p_A + t``."""
    return rot.T, -rot.T @ t


def _q(rot: F64) -> tuple[float, ...]:
    return tuple(float(v) for v in dt.quaternions_from_matrices(rot[None])[0])


def _check_out(out: Path, drive: Path) -> None:
    top = drive.resolve().parent
    target = out.resolve().parent
    if target == top or top in target.parents:
        raise ConversionError(f"{out}: write the recording outside the KITTI folder {top} "
                              "(KITTI is non-commercial; keep copies apart)")


def kitti_raw_to_mcap(*, drive: Path, out_path: Path, overwrite: bool = False,
                      frames: Sequence[int] | None = None) -> KittiRawSummary:
    """Convert one raw drive folder (its calibration one level up) into a recording."""
    from replay.sources.writer import McapWriter

    drive, out_path = Path(drive), Path(out_path)
    if not is_raw_drive(drive):
        raise ConversionError(f"{drive}: not a KITTI raw drive (expected image_0N/data, "
                              "velodyne_points/data or oxts/data)")
    _check_out(out_path, drive)
    calib_dir = drive.parent
    sensors = {name: s for name, suffix in [*((c, ".png") for c in CAMERAS),
                                             ("velodyne_points", ".bin"), ("oxts", ".txt")]
               if (s := _sensor(drive, name, suffix)) is not None}
    if frames is not None:
        keep = set(frames)
        sensors = {n: _Sensor(name=n, files=tuple(f for f, k in zip(s.files, s.frames,
                                                                     strict=True) if k in keep),
                              frames=tuple(k for k in s.frames if k in keep),
                              stamps_ns=None if s.stamps_ns is None else tuple(
                                  t for t, k in zip(s.stamps_ns, s.frames, strict=True)
                                  if k in keep))
                   for n, s in sensors.items()}
    cams = tuple(c for c in CAMERAS if c in sensors and sensors[c].files)
    cam_calib = read_raw_calib(calib_dir / "calib_cam_to_cam.txt") if cams else {}
    velo_calib = read_raw_calib(calib_dir / "calib_velo_to_cam.txt")
    imu_calib = read_raw_calib(calib_dir / "calib_imu_to_velo.txt")
    notes = []
    untimed = [n for n, s in sensors.items() if s.stamps_ns is None and s.files]
    known = [t for s in sensors.values() if s.stamps_ns for t in s.stamps_ns[:1]]
    origin = min(known) if known else dt_start(drive)
    if untimed:
        notes.append(f"no timestamps.txt for {', '.join(untimed)}: stamped at 10 Hz from the "
                     "frame numbers")
    if "oxts" not in sensors:
        notes.append("no oxts/: no GPS fix, IMU or pose")
    if notes:
        text = f"{drive.name}: " + "; ".join(notes)
        warnings.warn(text, stacklevel=2)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        writer = McapWriter(out_path, profile="ros2", overwrite=overwrite)
    except RecordingError as err:
        raise ConversionError(str(err)) from err
    counts = {"images": 0, "clouds": 0, "points": 0, "oxts": 0}
    with writer as out:
        _write(out, sensors, cams, cam_calib, velo_calib, imu_calib, calib_dir, origin, counts)
    n = max((len(s.files) for s in sensors.values()), default=0)
    return KittiRawSummary(path=out_path, frames=n, cameras=cams, images=counts["images"],
                           clouds=counts["clouds"], points=counts["points"],
                           oxts=counts["oxts"], warnings=tuple(notes))


def dt_start(drive: Path) -> int:
    """Midnight UTC of the drive's date (``2011_09_26_drive_…``), else 1 s."""
    m = re.match(r"^(\d{4})_(\d{2})_(\d{2})_drive", drive.name)
    if m is None:
        return 1_000_000_000
    y, mo, d = (int(g) for g in m.groups())
    return int(_dt.datetime(y, mo, d, tzinfo=_dt.UTC).timestamp()) * 1_000_000_000


def _stamps(s: _Sensor, origin: int) -> list[int]:
    if s.stamps_ns is not None:
        return list(s.stamps_ns)
    return [origin + k * PERIOD_NS for k in s.frames]


def _write(out: McapWriter, sensors: dict[str, _Sensor], cams: tuple[str, ...],
           cam_calib: dict[str, F64], velo_calib: dict[str, F64], imu_calib: dict[str, F64],
           calib_dir: Path, origin: int, counts: dict[str, int]) -> None:
    store = out.typestore
    t = store.types
    cc, vc, ic = (calib_dir / f"calib_{n}.txt" for n in ("cam_to_cam", "velo_to_cam",
                                                         "imu_to_velo"))
    r_velo = _calib(velo_calib, vc, "R", 9).reshape(3, 3)
    t_velo = _calib(velo_calib, vc, "T", 3)
    r_imu = _calib(imu_calib, ic, "R", 9).reshape(3, 3)
    t_imu = _calib(imu_calib, ic, "T", 3)
    edges: list[tuple[str, str, Sequence[float], Sequence[float]]] = []
    lidar_in_base = _inverse(r_imu, t_imu)
    edges.append((dt.BASE_FRAME, dt.LIDAR_FRAME, tuple(lidar_in_base[1]), _q(lidar_in_base[0])))
    infos: dict[str, tuple[int, int, F64]] = {}
    if cams:
        r_rect = _calib(cam_calib, cc, "R_rect_00", 9).reshape(3, 3)
        cam0 = _inverse(r_rect @ r_velo, r_rect @ t_velo)
        edges.append((dt.LIDAR_FRAME, "camera_00", tuple(cam0[1]), _q(cam0[0])))
        for cam in cams:
            idx = cam[-2:]
            p = _calib(cam_calib, cc, f"P_rect_{idx}", 12).reshape(3, 4)
            size = _calib(cam_calib, cc, f"S_rect_{idx}", 2)
            offset = np.linalg.solve(p[:, :3], p[:, 3])  # p_cam = p_cam00 + offset
            own = p.copy()
            own[:, 3] = 0.0  # P in the camera's own frame: P_rect_0N's offset is in the TF
            infos[cam] = (round(size[0]), round(size[1]), own)
            if idx != "00":
                edges.append(("camera_00", f"camera_{idx}", tuple(-offset), (0.0, 0.0, 0.0, 1.0)))
            if cam == MAIN_CAMERA:
                edges.append(("camera_00", dt.CAMERA_FRAME, tuple(-offset), (0.0, 0.0, 0.0, 1.0)))
    out.add_topic(dt.TF_STATIC, dt.TOPICS[dt.TF_STATIC], latched=True)
    out.write(dt.TF_STATIC, origin, dt.tf_message(store, origin, edges))
    for cam in cams:
        out.add_topic(f"/kitti/{cam}/compressed", "sensor_msgs/msg/CompressedImage")
        out.add_topic(f"/kitti/{cam}/camera_info", "sensor_msgs/msg/CameraInfo")
        if cam == MAIN_CAMERA:
            out.add_topic(dt.IMAGE, dt.TOPICS[dt.IMAGE])
            out.add_topic(dt.CAMERA_INFO, dt.TOPICS[dt.CAMERA_INFO])
    velo = sensors.get("velodyne_points")
    if velo is not None and velo.files:
        out.add_topic(dt.POINTS, dt.TOPICS[dt.POINTS])
    oxts = sensors.get("oxts")
    if oxts is not None and oxts.files:
        for topic, typ in (("/oxts/fix", "sensor_msgs/msg/NavSatFix"),
                           ("/oxts/imu", "sensor_msgs/msg/Imu"),
                           ("/oxts/pose", "geometry_msgs/msg/PoseStamped"),
                           (dt.TF, dt.TOPICS[dt.TF])):
            out.add_topic(topic, typ)
    # messages in time order per sensor (the writer keeps log-time order per file chunk)
    rows: list[tuple[int, int, str, Path]] = []
    for order, name in enumerate(SENSORS):
        s = sensors.get(name)
        if s is None:
            continue
        for stamp, file in zip(_stamps(s, origin), s.files, strict=True):
            rows.append((stamp, order, name, file))
    oxts_values = np.asarray([read_oxts(f) for f in oxts.files]) if oxts and oxts.files else (
        np.zeros((0, 30)))
    poses = oxts_poses(oxts_values)
    oxts_index = {f: i for i, f in enumerate(oxts.files)} if oxts else {}
    for stamp, _order, name, file in sorted(rows, key=lambda r: (r[0], r[1])):
        if name in CAMERAS:
            data = _read(file)
            _w, _h, p = infos[name]
            w, h = png_size(file, data)  # the image as it is (S_rect_0N gives the same)
            idx = name[-2:]
            out.write(f"/kitti/{name}/compressed", stamp, dt.compressed_image(
                store, stamp, f"camera_{idx}", "png", data))
            out.write(f"/kitti/{name}/camera_info", stamp, dt.camera_info(
                store, stamp, f"camera_{idx}", width=w, height=h, p=p))
            if name == MAIN_CAMERA:
                out.write(dt.IMAGE, stamp, dt.compressed_image(store, stamp, dt.CAMERA_FRAME,
                                                                "png", data))
                out.write(dt.CAMERA_INFO, stamp, dt.camera_info(
                    store, stamp, dt.CAMERA_FRAME, width=w, height=h, p=p))
            counts["images"] += 1
        elif name == "velodyne_points":
            cloud = read_velodyne(file)
            out.write(dt.POINTS, stamp, dt.point_cloud_xyzi(store, stamp, dt.LIDAR_FRAME, cloud))
            counts["clouds"] += 1
            counts["points"] += int(cloud.shape[0])
        else:
            i = oxts_index[file]
            _write_oxts(out, t, stamp, oxts_values[i], poses[i])
            counts["oxts"] += 1


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise KittiFormatError(path, f"cannot read: {err}") from err


def _header(t: Any, stamp_ns: int, frame_id: str) -> Any:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


def _write_oxts(out: McapWriter, t: Any, stamp: int, row: F64, pose: F64) -> None:
    v = dict(zip(OXTS_FIELDS, row.tolist(), strict=True))
    hdr = _header(t, stamp, dt.BASE_FRAME)
    status = t["sensor_msgs/msg/NavSatStatus"](status=0 if v["navstat"] > 0 else -1, service=1)
    acc = float(v["pos_accuracy"]) ** 2
    out.write("/oxts/fix", stamp, t["sensor_msgs/msg/NavSatFix"](
        header=hdr, status=status, latitude=v["lat"], longitude=v["lon"], altitude=v["alt"],
        position_covariance=np.asarray([acc, 0, 0, 0, acc, 0, 0, 0, acc], np.float64),
        position_covariance_type=2))
    q = _q(_rot_rpy(v["roll"], v["pitch"], v["yaw"]))
    quat = t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
    vec = t["geometry_msgs/msg/Vector3"]
    out.write("/oxts/imu", stamp, t["sensor_msgs/msg/Imu"](
        header=hdr, orientation=quat, orientation_covariance=np.zeros(9),
        angular_velocity=vec(x=v["wf"], y=v["wl"], z=v["wu"]),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec(x=v["af"], y=v["al"], z=v["au"]),
        linear_acceleration_covariance=np.zeros(9)))
    pq = _q(pose[:3, :3])
    xyz = pose[:3, 3]
    out.write("/oxts/pose", stamp, t["geometry_msgs/msg/PoseStamped"](
        header=_header(t, stamp, dt.ODOM_FRAME), pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
            orientation=t["geometry_msgs/msg/Quaternion"](x=pq[0], y=pq[1], z=pq[2],
                                                          w=pq[3]))))
    out.write(dt.TF, stamp, dt.tf_message(out.typestore, stamp,
                                          [(dt.ODOM_FRAME, dt.BASE_FRAME, tuple(xyz), pq)]))


def raw_command(drive: Path, out_path: Path, *, overwrite: bool, frames: str | None) -> None:
    """``convert kitti DRIVE`` for a raw drive: convert, then one line saying what was written."""
    import click

    numbers = None
    if frames is not None:
        try:
            numbers = [int(f) for f in frames.split(",")]
        except ValueError as err:
            raise ConversionError(f"--frames: not frame numbers: {frames}") from err
    s = kitti_raw_to_mcap(drive=drive, out_path=out_path, overwrite=overwrite, frames=numbers)
    click.echo(f"{s.path}: raw drive, {s.frames} frames, cameras {', '.join(s.cameras) or 'none'}"
               f", {s.images} images, {s.clouds} clouds ({s.points} points), {s.oxts} OXTS "
               "fixes")
