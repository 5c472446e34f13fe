"""``convert kitti`` on a KITTI raw drive: a tiny drive written in tmp_path in the published
formats (the raw devkit's readme: 10-digit frame files, ``timestamps.txt`` with nanoseconds,
30-value OXTS lines, float32 x, y, z, r Velodyne scans, calib_*.txt one level up)."""

# ruff: noqa: E501  (the calibration files keep their published lines whole)
from __future__ import annotations

import math
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest

from replay import open_recording
from replay.cli import main
from replay.convert.errors import ConversionError
from replay.convert.kitti_raw import (
    OXTS_FIELDS,
    kitti_raw_to_mcap,
    oxts_poses,
    read_raw_calib,
    read_timestamps,
)
from replay.tf import TransformBuffer

# The 2011_09_26 calibration (the published calib_*.txt values).
CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_02: 1.392000e+03 5.120000e+02
K_02: 9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_02: -3.691481e-01 1.968681e-01 1.353473e-03 5.677587e-04 -6.770705e-02
R_02: 9.999758e-01 -5.267463e-03 -4.552439e-03 5.251945e-03 9.999804e-01 -3.413835e-03 4.570332e-03 3.389843e-03 9.999838e-01
T_02: 5.956621e-02 2.900141e-04 2.577209e-03
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
"""
VELO_TO_CAM = """calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
"""
IMU_TO_VELO = """calib_time: 25-May-2012 16:47:16
R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 2.024406e-03 1.482454e-02 9.998881e-01
T: -8.086759e-01 3.195559e-01 -7.997231e-01
"""
OXTS0 = ("49.015003823272 8.4342971002335 116.43032836914 0.035752 0.00903 -2.6087069803847 "
         "-3.3118464481503 7.7530564535672 8.4276012736753 0.38404575839108 -0.09154829044664 "
         "-1.8051024636477 0.18130123662437 9.8116664632013 -0.065931009422317 "
         "-0.41722286106226 9.5767631614361 -0.0060000000000001 -0.0074000000000002 "
         "-0.0088000000000001 -0.0051999999999998 -0.0096000000000001 -0.0080000000000001 "
         "0.62324749442249 0.38987219332922 4 10 4 4 0")


def _png(width: int, height: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    rows = b"".join(b"\0" + bytes(3 * width) for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2,
                                                             0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def _stamp_line(second: float) -> str:
    whole = int(second)
    return f"2011-09-26 13:02:{25 + whole:02d}.{round((second - whole) * 1e9):09d}"


def make_drive(root: Path, *, frames: int = 3, cameras: tuple[str, ...] = ("image_00",
               "image_02"), velodyne_stamps: bool = True, oxts: bool = True,
               image_size: tuple[int, int] = (12, 5)) -> Path:
    """A raw drive ``root/2011_09_26/2011_09_26_drive_0001_sync`` of ``frames`` frames."""
    day = root / "2011_09_26"
    drive = day / "2011_09_26_drive_0001_sync"
    day.mkdir(parents=True)
    (day / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    (day / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    (day / "calib_imu_to_velo.txt").write_text(IMU_TO_VELO)
    for cam in cameras:
        (drive / cam / "data").mkdir(parents=True)
        for k in range(frames):
            (drive / cam / "data" / f"{k:010d}.png").write_bytes(_png(*image_size))
        (drive / cam / "timestamps.txt").write_text(
            "".join(_stamp_line(0.1037 * k + 0.01) + "\n" for k in range(frames)))
    velo = drive / "velodyne_points"
    (velo / "data").mkdir(parents=True)
    for k in range(frames):
        pts = np.array([[10.0 + k, 1.0, -0.5, 0.3], [5.0, -2.0, 0.2, 0.9],
                        [-4.0, 0.0, 0.0, 0.1]], dtype="<f4")
        (velo / "data" / f"{k:010d}.bin").write_bytes(pts.tobytes())
    if velodyne_stamps:
        (velo / "timestamps.txt").write_text(
            "".join(_stamp_line(0.1036 * k) + "\n" for k in range(frames)))
    if oxts:
        (drive / "oxts" / "data").mkdir(parents=True)
        base = [float(v) for v in OXTS0.split()]
        for k in range(frames):
            row = list(base)
            row[0] += 1e-5 * k  # north
            row[5] += 0.01 * k  # yaw
            (drive / "oxts" / "data" / f"{k:010d}.txt").write_text(
                " ".join(repr(v) if i < 25 else str(int(v)) for i, v in enumerate(row)) + "\n")
        (drive / "oxts" / "timestamps.txt").write_text(
            "".join(_stamp_line(0.1 * k + 0.005) + "\n" for k in range(frames)))
    return drive


def test_formats(tmp_path: Path) -> None:
    drive = make_drive(tmp_path)
    assert len(OXTS_FIELDS) == 30 and len(OXTS0.split()) == 30
    calib = read_raw_calib(drive.parent / "calib_cam_to_cam.txt")
    assert calib["P_rect_02"].size == 12 and "calib_time" not in calib
    stamps = read_timestamps(drive / "image_02" / "timestamps.txt")
    assert stamps[0] == 1317042145 * 10**9 + 10_000_000  # 2011-09-26 13:02:25.010 UTC
    assert stamps[1] - stamps[0] == 103_700_000
    rows = np.array([[49.0, 8.4, 100.0, 0, 0, 0.0], [49.0 + 1e-5, 8.4, 101.0, 0, 0, 0.5]])
    poses = oxts_poses(np.pad(rows, ((0, 0), (0, 24))))
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    # 1e-5 degree north is about 1.11 m on the Mercator y axis at this scale, 1 m up
    assert poses[1, 1, 3] == pytest.approx(1.113, abs=0.01) and poses[1, 2, 3] == pytest.approx(1)
    assert math.atan2(poses[1, 1, 0], poses[1, 0, 0]) == pytest.approx(0.5)


def test_drive_converts_with_stamps_calibration_and_oxts(tmp_path: Path) -> None:
    drive = make_drive(tmp_path / "kitti")
    out = tmp_path / "out" / "drive.mcap"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete drive warns of nothing
        s = kitti_raw_to_mcap(drive=drive, out_path=out)
    assert (s.frames, s.cameras, s.images, s.clouds, s.points, s.oxts) == (
        3, ("image_00", "image_02"), 6, 3, 9, 3)
    with open_recording(out) as rec:
        topics = {t.name: t for t in rec.topics}
        assert {"/lidar/points", "/camera/image/compressed", "/camera/camera_info",
                "/kitti/image_00/compressed", "/kitti/image_00/camera_info", "/oxts/fix",
                "/oxts/imu", "/oxts/pose", "/tf", "/tf_static"} <= set(topics)
        assert topics["/lidar/points"].count == 3 and topics["/oxts/fix"].count == 3
        msgs = list(rec.messages())
    by = {}
    for m in msgs:
        by.setdefault(m.topic, []).append(m)
    velo_stamps = [m.stamp_ns for m in by["/lidar/points"]]
    assert velo_stamps == read_timestamps(drive / "velodyne_points" / "timestamps.txt")
    fix = by["/oxts/fix"][0].data
    assert fix.latitude == pytest.approx(49.015003823272) and fix.altitude == pytest.approx(
        116.43032836914)
    info = by["/camera/camera_info"][0].data
    p2 = np.asarray(info.p).reshape(3, 4)
    assert (info.width, info.height) == (12, 5) and p2[0, 3] == 0.0  # offset in the TF
    np.testing.assert_allclose(p2[:, :3], read_raw_calib(drive.parent / "calib_cam_to_cam.txt")[
        "P_rect_02"].reshape(3, 4)[:, :3])

    # a Velodyne point through the recording's TF into camera 2 lands where the devkit's
    # P_rect_02 · R_rect_00 · [R|T]_velo_to_cam puts it
    tf = TransformBuffer()
    for m in by["/tf_static"]:
        tf.feed(m, static=True)
    cam = read_raw_calib(drive.parent / "calib_cam_to_cam.txt")
    velo = read_raw_calib(drive.parent / "calib_velo_to_cam.txt")
    rt = np.eye(4)
    rt[:3, :3], rt[:3, 3] = velo["R"].reshape(3, 3), velo["T"]
    r0 = np.eye(4)
    r0[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    point = np.array([10.0, 1.0, -0.5, 1.0])
    uvw = cam["P_rect_02"].reshape(3, 4) @ r0 @ rt @ point
    lidar_to_cam = tf.lookup("camera", "lidar", by["/lidar/points"][0].stamp_ns).matrix
    xyz = (lidar_to_cam @ point)[:3]
    uvw_tf = p2 @ np.append(xyz, 1.0)
    np.testing.assert_allclose(uvw_tf[:2] / uvw_tf[2], uvw[:2] / uvw[2], atol=1e-6)
    # base_link (the OXTS unit) → lidar is calib_imu_to_velo inverted
    imu = read_raw_calib(drive.parent / "calib_imu_to_velo.txt")
    base_to_lidar = tf.lookup("lidar", "base_link", 0).matrix
    np.testing.assert_allclose(base_to_lidar[:3, :3], imu["R"].reshape(3, 3), atol=1e-6)
    np.testing.assert_allclose(base_to_lidar[:3, 3], imu["T"], atol=1e-6)


def test_missing_stamps_and_oxts_warn_once(tmp_path: Path) -> None:
    drive = make_drive(tmp_path / "k", velodyne_stamps=False, oxts=False, cameras=("image_02",))
    out = tmp_path / "o.mcap"
    with pytest.warns(UserWarning, match="10 Hz") as caught:
        s = kitti_raw_to_mcap(drive=drive, out_path=out)
    assert len(caught) == 1
    text = str(caught[0].message)
    assert "velodyne_points" in text and "10 Hz" in text and "no oxts/" in text
    assert s.oxts == 0
    with open_recording(out) as rec:
        assert "/oxts/fix" not in {t.name for t in rec.topics}
        stamps = [m.stamp_ns for m in rec.messages(topics=["/lidar/points"])]
    first = read_timestamps(drive / "image_02" / "timestamps.txt")[0]
    assert stamps == [first, first + 100_000_000, first + 200_000_000]


def test_cli_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    drive = make_drive(tmp_path / "k", frames=2)
    out = tmp_path / "cli.mcap"
    assert main(["convert", "kitti", str(drive), "--out", str(out)]) == 0
    assert "raw drive, 2 frames, cameras image_00, image_02" in capsys.readouterr().out
    bad = tmp_path / "k" / "2011_09_26" / "2011_09_26_drive_0001_sync" / "oxts" / "data"
    (bad / "0000000001.txt").write_text("1 2 3\n")
    assert main(["convert", "kitti", str(drive), "--out", str(tmp_path / "b.mcap")]) == 2
    err = capsys.readouterr().err
    assert "0000000001.txt" in err and "3 values; an OXTS line has 30" in err
    assert not (tmp_path / "b.mcap").exists()
    with pytest.raises(ConversionError, match="outside the KITTI folder"):
        kitti_raw_to_mcap(drive=drive, out_path=drive / "x.mcap")


def test_clouds_projected_on_the_camera(tmp_path: Path) -> None:
    """examples/kitti/raw_view.toml: each sweep's points on the nearest image_02 frame, where
    the devkit's P_rect_02 · R_rect_00 · [R|T] puts them."""
    import tomllib

    from replay.config import pipeline_from_dict
    from replay.products import ImagePoints
    from replay.runner import Runner

    drive = make_drive(tmp_path / "k", cameras=("image_02",), image_size=(1242, 375))
    out = tmp_path / "d.mcap"
    kitti_raw_to_mcap(drive=drive, out_path=out)
    example = Path(__file__).resolve().parents[2] / "examples" / "kitti" / "raw_view.toml"
    doc = tomllib.loads(example.read_text().replace("@DRIVE@", str(out)))
    cam = read_raw_calib(drive.parent / "calib_cam_to_cam.txt")
    velo = read_raw_calib(drive.parent / "calib_velo_to_cam.txt")
    rt = np.eye(4)
    rt[:3, :3], rt[:3, 3] = velo["R"].reshape(3, 3), velo["T"]
    r0 = np.eye(4)
    r0[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    with Runner(pipeline_from_dict(doc, source=str(example))) as runner:
        results = list(runner)
    assert len(results) == 3
    for k, res in enumerate(results):
        pts = res.products["project.points"]
        assert isinstance(pts, ImagePoints) and pts.image is not None
        assert pts.width_px == 1242 and pts.indices.tolist() == [0, 1]  # the third is behind
        for i, x in enumerate(([10.0 + k, 1.0, -0.5, 1.0], [5.0, -2.0, 0.2, 1.0])):
            uvw = cam["P_rect_02"].reshape(3, 4) @ r0 @ rt @ np.asarray(x)
            np.testing.assert_allclose(pts.uv_px[i], uvw[:2] / uvw[2], atol=1e-4)


def _blueprint_views(rrd: Path) -> dict[str, dict[str, object]]:
    """The views of the .rrd's blueprint: view id → its kind, origin, contents (the list of
    rules) and target frame."""
    import rerun as rr

    reader = rr.chunk.RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    views: dict[str, dict[str, object]] = {}
    for chunk in reader.stream(store=blueprint):
        path = chunk.entity_path.strip("/").split("/")
        if path[0] != "view":
            continue
        batch = chunk.to_record_batch()
        for name in ("ViewBlueprint:space_origin", "ViewBlueprint:class_identifier",
                     "ViewContents:query", "SpatialInformation:target_frame"):
            if name in batch.schema.names:
                last = [v for v in batch.column(name).to_pylist() if v is not None][-1]
                field = name.split(":")[1]
                views.setdefault(path[1], {})[field] = last if field == "query" else last[0]
    return views


def test_view_projects_the_clouds_on_each_camera(tmp_path: Path) -> None:
    """``view`` of a converted drive: each camera's CameraInfo is a Pinhole (K, resolution,
    RDF) in its frame, its images sit in that pinhole's image frame, and each camera's 2D view
    (in that frame) holds the Velodyne cloud, which the viewer projects through the TF tree."""
    from rrd_helpers import load_rrd

    drive = make_drive(tmp_path / "k", image_size=(1242, 375))
    mcap = tmp_path / "d.mcap"
    kitti_raw_to_mcap(drive=drive, out_path=mcap)
    rrd = tmp_path / "d.rrd"
    assert main(["view", str(mcap), "--rrd", str(rrd)]) == 0
    data = load_rrd(rrd)
    cam = read_raw_calib(drive.parent / "calib_cam_to_cam.txt")
    for frame, idx in (("camera_00", "00"), ("camera_02", "02"), ("camera", "02")):
        pinhole = data[f"/tf/{frame}/pinhole"].static
        # Rerun stores the 3x3 column-major
        k = np.asarray(pinhole["Pinhole:image_from_camera"][0]).reshape(3, 3).T
        np.testing.assert_allclose(k, cam[f"P_rect_{idx}"].reshape(3, 4)[:, :3], rtol=1e-6)
        assert pinhole["Pinhole:resolution"] == [[[1242.0, 375.0]]]
        assert pinhole["Pinhole:parent_frame"] == [[frame]]
        assert pinhole["Pinhole:child_frame"] == [[f"{frame}/image"]]
        assert pinhole["Pinhole:camera_xyz"] == [[[3, 2, 5]]]  # ViewCoordinates.RDF
    images = {"/topics/kitti/image_00/compressed": "camera_00/image",
              "/topics/kitti/image_02/compressed": "camera_02/image",
              "/topics/camera/image/compressed": "camera/image"}
    for entity, image_frame in images.items():
        assert data[entity].static["CoordinateFrame:frame"] == [[image_frame]]
    views = _blueprint_views(rrd)
    cameras = {v["space_origin"]: v for v in views.values()
               if v.get("class_identifier") == "2D"}
    assert set(cameras) == set(images)
    for entity, image_frame in images.items():
        assert cameras[entity]["target_frame"] == image_frame
        assert cameras[entity]["query"] == ["+ $origin", "+ /topics/lidar/points"]
    (view3d,) = [v for v in views.values() if v.get("class_identifier") == "3D"]
    assert view3d["query"] == ["+ /**", "- /topics/oxts/fix"]  # the images sit in 3D
