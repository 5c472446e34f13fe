"""``convert kitti``: both layouts on the real KITTI files, calibration spellings, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from recording_helpers import read_topics, tf_buffer

from replay.cli import main
from replay.convert import driving_topics as dt
from replay.convert.errors import ConversionError
from replay.convert.kitti import kitti_to_mcap
from replay.convert.kitti_files import (
    kitti_calibration,
    read_ab3dmot_detections,
    read_kitti_labels,
)

CLASSES = ("Car", "Pedestrian", "Cyclist")


@pytest.fixture(scope="module")
def kitti(shared_dir: Path) -> Path:
    return shared_dir / "kitti"


@pytest.fixture(scope="module")
def object_run(kitti: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("kitti") / "000000.mcap"
    kitti_to_mcap(root=kitti / "object" / "training", out_path=out, raw_image=True)
    return out


def _det_files(kitti: Path) -> list[Path]:
    d = kitti / "tracking" / "detections_pointrcnn"
    return [d / f"pointrcnn_{c}_val_0012.txt" for c in CLASSES]


@pytest.mark.shared
def test_object_frame_counts_and_camera(kitti: Path, object_run: Path) -> None:
    msgs = read_topics(object_run)
    assert len(msgs["/lidar/points"]) == 1
    cloud = msgs["/lidar/points"][0].data
    assert cloud.width == 115_384
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "intensity"]
    assert cloud.header.frame_id == "lidar"
    raw = (kitti / "object" / "training" / "velodyne" / "000000.bin").read_bytes()
    assert bytes(cloud.data) == raw  # the scan as it is
    png = (kitti / "object" / "training" / "image_2" / "000000.png").read_bytes()
    image = msgs["/camera/image/compressed"][0].data
    assert image.format == "png"
    assert bytes(image.data) == png
    rgb = msgs["/camera/image"][0].data
    assert (rgb.width, rgb.height, rgb.encoding) == (1224, 370, "rgb8")
    info = msgs["/camera/camera_info"][0].data
    assert (info.width, info.height) == (1224, 370)
    calib = kitti_calibration(kitti / "object" / "training" / "calib" / "000000.txt")
    np.testing.assert_array_equal(np.asarray(info.p).reshape(3, 4), calib.p2)
    np.testing.assert_array_equal(np.asarray(info.k).reshape(3, 3), calib.p2[:, :3])
    gt = msgs["/ground_truth/detections"][0].data
    assert len(gt.detections) == 1
    ped = gt.detections[0]
    assert ped.results[0].hypothesis.class_id == "Pedestrian"
    np.testing.assert_allclose(gt.boxes_xyxy()[0], [712.40, 143.00, 810.73, 307.92])
    # hypothesis pose: the box centre in the camera frame (bottom centre raised by h / 2)
    pos = ped.results[0].pose.pose.position
    np.testing.assert_allclose([pos.x, pos.y, pos.z], [1.84, 1.47 - 1.89 / 2, 8.41])
    objects = msgs["/ground_truth/objects"][0].data.objects
    assert [(o.class_id, o.occlusion, o.truncation) for o in objects] == [("Pedestrian", 0, 0.0)]
    assert objects[0].lidar_points > 100


@pytest.mark.shared
def test_written_tf_is_r0_rect_times_tr_velo_to_cam(kitti: Path, object_run: Path) -> None:
    msgs = read_topics(object_run)
    calib = kitti_calibration(kitti / "object" / "training" / "calib" / "000000.txt")
    buf = tf_buffer(msgs)
    t = msgs["/lidar/points"][0].stamp_ns
    np.testing.assert_allclose(buf.lookup("camera", "lidar", t).matrix, calib.lidar_to_camera,
                               atol=2e-6)
    np.testing.assert_allclose(buf.lookup("base_link", "lidar", t).translation_m,
                               (0, 0, 1.73))


@pytest.mark.shared
def test_points_project_inside_the_image_and_the_box(object_run: Path) -> None:
    msgs = read_topics(object_run)
    buf = tf_buffer(msgs)
    cloud = msgs["/lidar/points"][0]
    info = msgs["/camera/camera_info"][0].data
    p = np.asarray(info.p).reshape(3, 4)
    pts = cloud.data.xyz()
    cam = buf.lookup("camera", "lidar", cloud.stamp_ns).apply(pts)
    front = cam[:, 2] > 0.5
    uvw = np.c_[cam[front], np.ones(int(front.sum()))] @ p.T
    uv = uvw[:, :2] / uvw[:, 2:]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < info.width) & (uv[:, 1] >= 0) & (uv[:, 1] < info.height)
    assert inside.sum() > 15_000  # KITTI's front view holds about a fifth of the 360° scan
    # the points inside the pedestrian's 3D box project inside its 2D box, at its depth
    box = msgs["/ground_truth/detections_3d"][0].data.detections[0]
    assert box.header.frame_id == "lidar"
    c = box.bbox.center
    from replay.tf import Transform

    pose = Transform(translation_m=(c.position.x, c.position.y, c.position.z),
                     rotation_xyzw=(c.orientation.x, c.orientation.y, c.orientation.z,
                                    c.orientation.w))
    local = pose.inverse().apply(pts)
    size = np.array([box.bbox.size.x, box.bbox.size.y, box.bbox.size.z])
    np.testing.assert_allclose(size, [1.20, 0.48, 1.89])
    on = np.all(np.abs(local) <= size / 2, axis=1)
    objects = msgs["/ground_truth/objects"][0].data.objects
    assert int(on.sum()) == objects[0].lidar_points
    ped = np.c_[buf.lookup("camera", "lidar", cloud.stamp_ns).apply(pts[on]), np.ones(on.sum())]
    uvp = ped @ p.T
    uvp = uvp[:, :2] / uvp[:, 2:]
    x1, y1, x2, y2 = msgs["/ground_truth/detections"][0].data.boxes_xyxy()[0]
    assert np.all((uvp[:, 0] > x1 - 3) & (uvp[:, 0] < x2 + 3))
    assert np.all((uvp[:, 1] > y1 - 3) & (uvp[:, 1] < y2 + 3))
    assert abs(float(np.median(ped[:, 2])) - 8.41) < 0.5


@pytest.mark.shared
def test_tracking_sequence_with_pointrcnn(kitti: Path, tmp_path: Path) -> None:
    root = kitti / "tracking" / "training"
    s = kitti_to_mcap(root=root, out_path=tmp_path / "0012.mcap", sequence="0012",
                      detections_paths=_det_files(kitti))
    assert (s.layout, s.frames, s.detections) == ("tracking", 78, 385)
    labels = read_kitti_labels(root / "label_02" / "0012.txt")
    wanted = np.isin(labels.type_names, CLASSES)
    assert s.ground_truth_objects == int(wanted.sum())
    msgs = read_topics(s.path)
    assert "/lidar/points" not in msgs  # the shared sequence has no scans
    for topic in ("/ground_truth/detections", "/ground_truth/detections_3d",
                  "/ground_truth/objects", "/detections/lidar", "/detections/lidar/boxes_2d",
                  "/camera/camera_info"):
        stamps = [m.stamp_ns for m in msgs[topic]]
        assert stamps == [1_000_000_000 + k * 100_000_000 for k in range(78)], topic
    # frame 0: the label's track ids and boxes
    gt0 = msgs["/ground_truth/detections"][0].data
    rows = labels.rows((labels.frame == 0) & wanted)
    assert [d.id for d in gt0.detections] == [str(i) for i in rows.ids]
    np.testing.assert_allclose(gt0.boxes_xyxy(), rows.bbox_xyxy)
    occ = [o.occlusion for o in msgs["/ground_truth/objects"][0].data.objects]
    assert occ == rows.occlusion.tolist()
    # detections: one 3D box in lidar and one image box per detection row, same order
    dets = read_ab3dmot_detections(_det_files(kitti)[0])
    car0 = dets.rows(dets.frame == 0)
    d3 = msgs["/detections/lidar"][0].data
    d2 = msgs["/detections/lidar/boxes_2d"][0].data
    n0 = sum(int(np.sum(read_ab3dmot_detections(p).frame == 0)) for p in _det_files(kitti))
    assert len(d3.detections) == len(d2.detections) == n0
    assert d3.header.frame_id == "lidar" and d2.header.frame_id == "camera"
    np.testing.assert_allclose(d2.boxes_xyxy()[: car0.frame.size], car0.bbox_xyxy)
    hyp = d3.detections[0].results
    assert [(h.hypothesis.class_id, h.hypothesis.score) for h in hyp] == [("Car", 12.7438)]
    # the 3D box centre, back in the camera frame, is the detection's location raised by h / 2
    buf = tf_buffer(msgs)
    c = d3.detections[0].bbox.center.position
    back = buf.lookup("camera", "lidar", d3.header.stamp.sec * 10**9).apply([c.x, c.y, c.z])
    np.testing.assert_allclose(back, car0.centre_in_camera_m[0], atol=1e-9)
    # yaw about the lidar's z: -(rot_y + pi/2) up to the calibration's small tilt
    q = d3.detections[0].bbox.center.orientation
    yaw = np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))
    expected = -(car0.rot_y_rad[0] + np.pi / 2)
    assert abs(np.angle(np.exp(1j * (yaw - expected)))) < 0.02


def _tracking_copy(kitti: Path, tmp_path: Path, *, calib_text: str | None = None,
                   scans: int = 0) -> Path:
    src = kitti / "tracking" / "training"
    root = tmp_path / "kitti" / "training"
    (root / "label_02").mkdir(parents=True)
    (root / "calib").mkdir()
    shutil.copy(src / "label_02" / "0012.txt", root / "label_02")
    text = (src / "calib" / "0012.txt").read_text() if calib_text is None else calib_text
    (root / "calib" / "0012.txt").write_text(text)
    if scans:
        velo = root / "velodyne" / "0012"
        velo.mkdir(parents=True)
        scan = (kitti / "object" / "training" / "velodyne" / "000000.bin").read_bytes()
        for k in range(scans):
            (velo / f"{k:06d}.bin").write_bytes(scan)
    return root


@pytest.mark.shared
def test_both_calibration_spellings_give_the_same_recording(kitti: Path, tmp_path: Path) -> None:
    text = (kitti / "tracking" / "training" / "calib" / "0012.txt").read_text()
    devkit = text.replace("R0_rect:", "R_rect").replace("Tr_velo_to_cam:", "Tr_velo_cam")
    devkit = devkit.replace("Tr_imu_to_velo:", "Tr_imu_velo")
    assert "R_rect " in devkit and "Tr_velo_cam " in devkit
    a = kitti_to_mcap(root=_tracking_copy(kitti, tmp_path / "a"), out_path=tmp_path / "a.mcap",
                      frames=["0", "1"])
    b = kitti_to_mcap(root=_tracking_copy(kitti, tmp_path / "b", calib_text=devkit),
                      out_path=tmp_path / "b.mcap", frames=["0", "1"])
    assert a.path.read_bytes() == b.path.read_bytes()


@pytest.mark.shared
def test_tracking_scans_are_required_per_frame_once_the_folder_exists(kitti: Path,
                                                                      tmp_path: Path) -> None:
    root = _tracking_copy(kitti, tmp_path, scans=2)
    s = kitti_to_mcap(root=root, out_path=tmp_path / "ok.mcap", frames=["0", "1"])
    assert s.points == 2 * 115_384
    with pytest.raises(ConversionError, match=r"0012/000002\.bin: missing point cloud"):
        kitti_to_mcap(root=root, out_path=tmp_path / "bad.mcap", frames=["1", "2"])
    assert not (tmp_path / "bad.mcap").exists()


def _object_copy(kitti: Path, tmp_path: Path) -> Path:
    root = tmp_path / "obj" / "training"
    shutil.copytree(kitti / "object" / "training", root)
    for p in root.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    return root


@pytest.mark.shared
def test_two_object_frames_become_one_recording(kitti: Path, tmp_path: Path) -> None:
    root = _object_copy(kitti, tmp_path)
    for sub, ext in (("velodyne", "bin"), ("image_2", "png"), ("calib", "txt"),
                     ("label_2", "txt")):
        shutil.copy(root / sub / f"000000.{ext}", root / sub / f"000007.{ext}")
    calib = root / "calib" / "000007.txt"
    calib.write_text(calib.read_text().replace("R0_rect: 9.999128", "R0_rect: 9.999129"))
    s = kitti_to_mcap(root=root, out_path=tmp_path / "two.mcap", frames=["000007", "0"])
    assert (s.frames, s.points, s.ground_truth_objects) == (2, 2 * 115_384, 2)
    assert not s.static_calibration
    msgs = read_topics(s.path)
    assert [m.stamp_ns for m in msgs["/lidar/points"]] == [1_000_000_000, 1_100_000_000]
    buf = tf_buffer(msgs)  # the per-frame calibrations ride on /tf at each frame's stamp
    for k, name in enumerate(("000007", "000000")):
        want = kitti_calibration(root / "calib" / f"{name}.txt").lidar_to_camera
        got = buf.lookup("camera", "lidar", 1_000_000_000 + k * 100_000_000).matrix
        np.testing.assert_allclose(got, want, atol=2e-6)


@pytest.mark.shared
@pytest.mark.parametrize("damage", ["calib_key", "truncated_bin", "missing_image"])
def test_bad_input_is_one_line_naming_the_file(kitti: Path, tmp_path: Path, damage: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    root = _object_copy(kitti, tmp_path)
    if damage == "calib_key":
        calib = root / "calib" / "000000.txt"
        calib.write_text("\n".join(line for line in calib.read_text().splitlines()
                                   if not line.startswith("Tr_velo_to_cam")))
        expected = [str(calib), "Tr_velo_to_cam"]
    elif damage == "truncated_bin":
        scan = root / "velodyne" / "000000.bin"
        scan.write_bytes(scan.read_bytes()[:-5])
        expected = [str(scan), "truncated"]
    else:
        image = root / "image_2" / "000000.png"
        image.unlink()
        expected = [str(image), "missing image"]
    out = tmp_path / "out" / "x.mcap"
    out.parent.mkdir()
    code = main(["convert", "kitti", str(root), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1
    for part in expected:
        assert part in err
    assert not out.exists()
    assert list(out.parent.iterdir()) == []  # no partial file left behind


@pytest.mark.shared
def test_refuses_to_write_inside_the_dataset(kitti: Path) -> None:
    for out in (kitti / "object" / "training" / "x.mcap", kitti / "object" / "x.mcap"):
        with pytest.raises(ConversionError, match="outside the dataset folder"):
            kitti_to_mcap(root=kitti / "object" / "training", out_path=out)


@pytest.mark.shared
def test_cli_layouts_and_the_earlier_spellings(kitti: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    t = kitti / "tracking" / "training"
    dets = [a for p in _det_files(kitti) for a in ("--detections", str(p))]
    assert main(["convert", "kitti", str(t), "--sequence", "0012", "--out",
                 str(tmp_path / "a.mcap"), *dets]) == 0
    assert "tracking layout, 78 frames" in capsys.readouterr().out
    # the earlier --labels interface and the hidden `simulate kitti` alias
    assert main(["convert", "kitti", "--labels", str(t / "label_02" / "0012.txt"), "--out",
                 str(tmp_path / "b.mcap"), *dets]) == 0
    assert main(["simulate", "kitti", "--labels", str(t / "label_02" / "0012.txt"), "--out",
                 str(tmp_path / "c.mcap"), *dets]) == 0
    capsys.readouterr()
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
    assert main(["convert", "kitti", str(kitti / "object" / "training"), "--frames", "0",
                 "--out", str(tmp_path / "o.mcap")]) == 0
    assert "object layout, 1 frames, 1 ground-truth objects" in capsys.readouterr().out
    assert main(["convert", "kitti", str(t), "--sequence", "0099", "--out",
                 str(tmp_path / "d.mcap")]) == 2
    assert "label_02/0099.txt: missing label file" in capsys.readouterr().err


def test_driving_encoders_equal_rosbags_serialisation() -> None:
    from replay.sources.typestores import new_ros2_typestore

    store = new_ros2_typestore()
    dt.register_driving_types(store)
    rng = np.random.default_rng(3)
    n = 4
    scores = rng.random((n, 3))
    scores[1, 2] = np.nan
    b2 = dt.BoxSet2D(xyxy_px=rng.random((n, 4)) * 100, scores=scores, class_names=CLASSES,
                     ids=("1", "", "22", "x"), centres_in_camera_m=rng.random((n, 3)))
    b3 = dt.BoxSet3D(centres_m=rng.random((n, 3)), sizes_lwh_m=rng.random((n, 3)),
                     quats_xyzw=rng.random((n, 4)), scores=scores, class_names=CLASSES)
    obj = dt.ObjectStates(ids=("7", "8"), class_names=("Car", "Pedestrian"),
                          truncation=np.array([0.0, 0.25]), occlusion=np.array([0, 3]),
                          visibility=np.array([1.0, np.nan]), lidar_points=np.array([12, -1]),
                          in_image=np.array([True, False]))
    emb = rng.random((3, 5)).astype(np.float32)
    for data, msgtype in (
        (dt.encode_boxes_2d(1_500_000_123, "camera", b2), "vision_msgs/msg/Detection2DArray"),
        (dt.encode_boxes_3d(7, "lidar", b3), "vision_msgs/msg/Detection3DArray"),
        (dt.encode_objects(9, "camera", obj), "fusion_replay_msgs/msg/GroundTruthObjectArray"),
        (dt.encode_embeddings(emb), "std_msgs/msg/Float32MultiArray"),
        (dt.encode_boxes_2d(1, "c", dt.BoxSet2D(xyxy_px=np.zeros((0, 4)),
                                                scores=np.zeros((0, 3)), class_names=CLASSES)),
         "vision_msgs/msg/Detection2DArray"),
    ):
        back = store.deserialize_cdr(data, msgtype)
        assert store.serialize_cdr(back, msgtype) == data, msgtype
    msg: Any = store.deserialize_cdr(dt.encode_boxes_2d(1_500_000_123, "camera", b2),
                                "vision_msgs/msg/Detection2DArray")
    assert [len(d.results) for d in msg.detections] == [3, 2, 3, 3]
    assert msg.detections[2].id == "22"
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 500_000_123
    np.testing.assert_allclose(msg.detections[0].bbox.size_x, b2.xyxy_px[0, 2] - b2.xyxy_px[0, 0])
    m: Any = store.deserialize_cdr(dt.encode_embeddings(emb), "std_msgs/msg/Float32MultiArray")
    assert [d.label for d in m.layout.dim] == ["detections", "embedding"]
    np.testing.assert_array_equal(np.asarray(m.data).reshape(3, 5), emb)
    o: Any = store.deserialize_cdr(dt.encode_objects(9, "camera", obj),
                              "fusion_replay_msgs/msg/GroundTruthObjectArray")
    assert [(x.id, x.occlusion, x.lidar_points, x.in_image) for x in o.objects] == [
        ("7", 0, 12, True), ("8", 3, -1, False)]


@pytest.mark.shared
def test_a_split_is_one_command(kitti: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    """``--seqmap`` + AB3DMOT's per-class folders + RRC image detections: one MCAP per
    sequence, the same LiDAR detections as the files given one by one; a missing sequence file
    is one line and nothing is written."""
    k = kitti / "tracking"
    seqmap = tmp_path / "one.seqmap"
    seqmap.write_text("0012 empty 000000 000078\n")
    out = tmp_path / "split"
    assert main(["convert", "kitti", str(k), "--seqmap", str(seqmap), "--detections-dir",
                 str(k / "detections"), "--camera-detections", str(k / "detections" / "rrc"),
                 "--out", str(out)]) == 0
    assert "0012.mcap: 78 frames" in capsys.readouterr().out
    one = tmp_path / "one.mcap"
    dets = [a for p in _det_files(kitti) for a in ("--detections", str(p))]
    assert main(["convert", "kitti", str(k / "training"), "--sequence", "0012", "--out",
                 str(one), *dets]) == 0
    split_msgs, one_msgs = read_topics(out / "0012.mcap"), read_topics(one)
    for topic in (dt.LIDAR_DETECTIONS, dt.LIDAR_DETECTIONS_2D, dt.GT_3D):
        assert [repr(m.data) for m in split_msgs[topic]] == [
            repr(m.data) for m in one_msgs[topic]]
    cam = split_msgs[dt.CAMERA_DETECTIONS]
    rrc = sum(1 for c in ("Car", "Pedestrian")
              for line in (k / "detections" / "rrc" / c / "0012.txt").read_text().splitlines()
              if line.strip() and int(line.split(",")[0]) < 78)
    assert sum(len(m.data.detections) for m in cam) == rrc
    capsys.readouterr()
    assert main(["convert", "kitti", str(k), "--sequence", "0012", "--sequence", "0002",
                 "--detections-dir", str(k / "detections"), "--out",
                 str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "label_02/0002.txt: missing sequence 0002's label file" in err[0]
    assert not (tmp_path / "bad").exists()
