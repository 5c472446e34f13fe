"""AB3DMOT's KITTI measures on hand-built sequences (expected values as arithmetic), and the
KITTI / MOTChallenge result writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from metrics.errors import MetricsError
from metrics.kitti import boxes_z_up, read_kitti_labels
from metrics.mot3d import evaluate_3dmot_files, recall_thresholds
from metrics.track_results import (
    KittiCamera,
    kitti_tracking_lines,
    mot_challenge_lines,
    write_kitti_tracking,
)
from replay.products import Boxes2D, Boxes3D, Tracks

CAR = "1.5 1.6 4.0 {x:.2f} 1.7 20.0 0.0"  # h w l, location (camera), rot_y


def _line(frame: int, ident: int, x1: float, *, cls: str = "Car", occ: int = 0,
          score: float | None = None) -> str:
    box = f"{x1:.1f} 150.0 {x1 + 60:.1f} 200.0"
    tail = "" if score is None else f" {score}"
    return f"{frame} {ident} {cls} 0 {occ} 0.0 {box} {CAR.format(x=x1 / 100)}{tail}"


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def test_clear_counts_ignores_and_id_switch(tmp_path: Path) -> None:
    """Ground truth: car 1 in frames 0-3, car 2 (occluded 3: ignored) in frames 0-1. Tracks:
    id 10 on car 1 in frames 0-1, id 11 on car 1 in frames 2-3 (one switch), id 12 on car 2
    (an ignored true positive), id 13 a false positive far away, id 14 a 20 px high box
    (ignored: at most 25 px)."""
    gt = _write(tmp_path / "gt.txt", [
        *[_line(f, 1, 100) for f in range(4)], *[_line(f, 2, 400, occ=3) for f in range(2)]])
    trk = _write(tmp_path / "trk.txt", [
        _line(0, 10, 101, score=0.9), _line(1, 10, 101, score=0.9),
        _line(2, 11, 101, score=0.8), _line(3, 11, 101, score=0.8),
        _line(0, 12, 400, score=0.7), _line(1, 12, 400, score=0.7),
        _line(2, 13, 900, score=0.6),
        "1 14 Car 0 0 0.0 700.0 150.0 760.0 170.0 1.5 1.6 4.0 7.00 1.7 20.0 0.0 0.5",
    ])  # fmt: skip
    r = evaluate_3dmot_files(gt, trk, cls="car", num_frames=4, iou3d=False).all_tracks
    assert (r.tp, r.fp, r.fn, r.id_switches, r.n_gt) == (6, 1, 0, 1, 4)
    assert r.mota == pytest.approx(1 - (0 + 1 + 1) / 4)
    assert r.recall == pytest.approx(6 / 6)
    # IoU of the 1 px shift: 59 * 50 / (2 * 3000 - 59 * 50)
    iou = 59 * 50 / (6000 - 59 * 50)
    assert r.motp == pytest.approx((4 * iou + 2 * 1.0) / 6)
    # AB3DMOT's scripts/KITTI/evaluate.py on these two files (label 0000, seqmap "0000 empty
    # 000000 000003", `evaluate.py clear 1 2D`): sAMOTA 0.1250, AMOTA 0.0875, AMOTP 0.1214,
    # best single-threshold MOTA 0.7500 (threshold 0.8: track 13 and the small 14 gone)
    full = evaluate_3dmot_files(gt, trk, cls="car", num_frames=4, iou3d=False)
    assert (full.samota, full.amota, full.amotp, full.best.mota) == pytest.approx(
        (0.1250, 0.0875, 0.1214, 0.7500), abs=5.1e-5)


def test_recall_thresholds_arithmetic() -> None:
    # 4 true positives of 8 gt: recalls 1/8 .. 4/8; points every 1/40 pick the nearest score
    th, rec = recall_thresholds((0.9, 0.8, 0.7, 0.6), 8)
    assert rec[0] == pytest.approx(1 / 40)
    assert len(th) == len(rec)
    assert th[-1] == 0.6
    assert max(rec) <= 0.5 + 1e-9


def test_samota_of_a_near_perfect_tracker(tmp_path: Path) -> None:
    """40 frames, one car, one track 4 cm off and turned 0.02 rad (exactly collinear box edges
    break AB3DMOT's clipping: its 3D IoU then exceeds 1). The script keeps 39 recall points —
    it drops its first (recall 0) — so a tracker right at every point scores 39/40; its
    figures on these files: sAMOTA 0.9750, AMOTA 0.9750, AMOTP 0.9327."""
    def line(f: int, ident: int, *, dx: float = 0.0, ry: float = 0.0, score: str = "") -> str:
        x1 = 100 + 5 * f
        return (f"{f} {ident} Car 0 0 0.0 {x1:.1f} 150.0 {x1 + 60:.1f} 200.0 1.5 1.6 4.0 "
                f"{x1 / 100 + dx:.3f} 1.7 20.0 {ry}{score}")
    gt = _write(tmp_path / "gt.txt", [line(f, 1) for f in range(40)])
    trk = _write(tmp_path / "trk.txt", [line(f, 7, dx=0.04, ry=0.02, score=" 1.0")
                                        for f in range(40)])
    r = evaluate_3dmot_files(gt, trk, cls="car", num_frames=40)
    assert r.all_tracks.mota == 1.0
    assert r.samota == pytest.approx(39 / 40)
    assert (r.samota, r.amota, r.amotp) == pytest.approx((0.9750, 0.9750, 0.9327), abs=5.1e-5)


def test_3d_evaluation_needs_3d_tracks(tmp_path: Path) -> None:
    gt = _write(tmp_path / "gt.txt", [_line(0, 1, 100)])
    trk = _write(tmp_path / "trk.txt", [
        "0 1 Car 0 0 -10 100 150 160 200 -1 -1 -1 -1000 -1000 -1000 -10 0.9"])
    with pytest.raises(MetricsError, match="without 3D boxes"):
        evaluate_3dmot_files(gt, trk, cls="car", num_frames=1)
    with pytest.raises(MetricsError, match="not 'truck'"):
        evaluate_3dmot_files(gt, trk, cls="truck", num_frames=1, iou3d=False)


def _tracks2d() -> Tracks:
    b = Boxes2D(stamp_ns=0, frame_id="camera", xyxy=np.array([[10.0, 20.0, 50.0, 100.0]]),
                ids=np.array([3]), labels=("Pedestrian",), scores=np.array([0.75]))
    return Tracks(stamp_ns=0, frame_id="camera", boxes=b)


def test_writers_2d() -> None:
    assert kitti_tracking_lines([(4, _tracks2d())]) == [
        "4 3 Pedestrian 0 0 -10.000000 10.000000 20.000000 50.000000 100.000000 -1.000000 "
        "-1.000000 -1.000000 -1000.000000 -1000.000000 -1000.000000 -10.000000 0.750000"]
    assert mot_challenge_lines([(4, _tracks2d())]) == [
        "5,3,10.000,20.000,40.000,80.000,0.750000,-1,-1,-1"]


def test_kitti_writer_3d_round_trip(tmp_path: Path) -> None:
    """Boxes in the camera's z-up axes → KITTI lines → read back: the same boxes."""
    centres = np.array([[20.0, 1.0, -0.9], [12.0, -3.0, -1.0]])
    sizes = np.array([[4.0, 1.6, 1.5], [0.8, 0.6, 1.7]])
    yaw = np.array([0.3, -2.0])
    b = Boxes3D(stamp_ns=0, frame_id="cam_z_up", centers_m=centres, sizes_m=sizes, yaw_rad=yaw,
                ids=np.array([1, 2]), labels=("Car", "Pedestrian"), scores=np.array([3.0, 1.0]))
    p2 = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
    path = write_kitti_tracking(tmp_path / "0000.txt", [(0, Tracks(stamp_ns=0, frame_id="x",
                                                                   boxes=b))],
                                camera=KittiCamera.z_up_camera(p2))
    back = read_kitti_labels(path)
    z = boxes_z_up(back)
    np.testing.assert_allclose(z[:, :6], np.c_[centres, sizes], atol=1e-5)
    np.testing.assert_allclose(np.cos(z[:, 6] - yaw), 1.0, atol=1e-9)
    assert (back.bbox_xyxy[:, 2] > back.bbox_xyxy[:, 0]).all()
    with pytest.raises(MetricsError, match="need a KittiCamera"):
        kitti_tracking_lines([(0, Tracks(stamp_ns=0, frame_id="x", boxes=b))])
