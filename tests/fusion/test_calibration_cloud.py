"""The LiDAR / depth-camera board detector on the rig simulator's ray-cast clouds (truth known)
and on clouds without a board."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.calibration.cloud import CloudParams, detect_board_in_cloud, hole_circles
from replay.simulate.rig import RigWorld, rig_world
from replay.simulate.rig_render import DEPTH_SHAPE, depth_cloud, lidar_scan

UP_LIDAR = np.array([0.0, 0.0, 1.0])
UP_OPTICAL = np.array([0.0, -1.0, 0.0])


@pytest.fixture(scope="module")
def world() -> RigWorld:
    return rig_world(seed=0, locations=16)


def _lidar(world: RigWorld, i: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    pts, _intensity, ring = lidar_scan(world, world.boards[i], rng)
    return pts, ring.astype(np.int64), np.arctan2(pts[:, 1], pts[:, 0])


def test_lidar_centres_to_millimetres_over_a_still_period(world: RigWorld) -> None:
    # VLP-16 (2° rings, 0.4° steps, range σ 8 mm), board 2.3-5 m away: each edge is only known
    # to half a step and a ring crosses a hole once or twice, so one scan is a few mm off; the
    # mean of the 8 scans of a 1.5 s still period (each revolution at its own azimuth phase)
    # less. Measured over these 16 locations: per scan 3.3 mm RMS, means 2.1 mm; 3 of 128 scans
    # rejected (too few crossings, or ambiguous).
    rng = np.random.default_rng(3)
    per_scan, means, failed = [], [], 0
    for i in range(16):
        true = world.in_sensor("lidar", world.board_centres(i))
        found = []
        for _scan in range(8):
            pts, ring, az = _lidar(world, i, rng)
            det = detect_board_in_cloud(pts, lines=ring, order=az, up=UP_LIDAR)
            if det.centres is None:
                failed += 1
                continue
            assert det.crossings >= 3 and det.holes >= 2
            found.append(det.centres)
            per_scan.append(np.linalg.norm(det.centres - true, axis=1))
        if len(found) >= 4:
            means.append(np.linalg.norm(np.mean(found, axis=0) - true, axis=1))
    assert failed <= 8  # of 128 scans
    assert len(means) >= 15
    scan_rms = float(np.sqrt(np.mean(np.concatenate(per_scan) ** 2)))
    mean_rms = float(np.sqrt(np.mean(np.concatenate(means) ** 2)))
    assert scan_rms < 0.006
    assert mean_rms < 0.004
    assert mean_rms < 0.8 * scan_rms


def test_depth_centres_to_millimetres(world: RigWorld) -> None:
    rng = np.random.default_rng(4)
    h, w = DEPTH_SHAPE
    lines = np.repeat(np.arange(h), w)
    cols = np.tile(np.arange(w, dtype=np.float64), h)
    errors, seen = [], 0
    for i in range(16):
        if not world.depth_sees(i):
            continue
        seen += 1
        cloud = depth_cloud(world, world.boards[i], rng).reshape(-1, 3)
        det = detect_board_in_cloud(cloud, lines=lines, order=cols, up=UP_OPTICAL)
        assert det.centres is not None, (i, det.reason)
        errors.append(np.linalg.norm(det.centres - world.in_sensor("depth", world.board_centres(i)),
                                     axis=1))
    assert seen >= 6
    err = np.concatenate(errors)
    assert float(np.sqrt(np.mean(err**2))) < 0.008  # measured 4.8 mm (σ 0.5-2.5 cm along rays)
    assert float(err.max()) < 0.015  # 8.6 mm


def test_centres_are_named_as_the_sensor_sees_them(world: RigWorld) -> None:
    rng = np.random.default_rng(5)
    pts, ring, az = _lidar(world, 3, rng)
    det = detect_board_in_cloud(pts, lines=ring, order=az, up=UP_LIDAR)
    assert det.centres is not None and det.normal is not None
    c = det.centres
    assert c[0, 2] > c[2, 2] and c[1, 2] > c[3, 2]  # top above bottom
    left = np.cross(UP_LIDAR, c.mean(axis=0))  # left of the line of sight
    assert (c[0] - c[1]) @ left > 0 and (c[2] - c[3]) @ left > 0
    assert float(det.normal @ c.mean(axis=0)) < 0  # towards the sensor
    rings = hole_circles(c, det.normal, 0.075)
    assert rings.shape == (4, 33, 3)
    assert np.allclose(np.linalg.norm(rings - c[:, None], axis=2), 0.075)


def test_no_board_gives_a_reason() -> None:
    rng = np.random.default_rng(6)
    # a wall 4 m ahead, no holes: a plate of the wrong size
    az = np.radians(np.arange(-30, 30, 0.4))
    el = np.radians(np.arange(-15, 16, 2.0))
    aa, ee = np.meshgrid(az, el)
    dirs = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], -1)
    wall = dirs * (4.0 / dirs[..., :1]) + rng.normal(0, 0.005, dirs.shape)
    ring = np.repeat(np.arange(el.size), az.size)
    det = detect_board_in_cloud(wall.reshape(-1, 3), lines=ring, order=aa.reshape(-1),
                                up=UP_LIDAR)
    assert det.centres is None and "board's size" in det.reason
    # a plate of the board's size without holes: no crossings
    keep = (np.abs(wall[..., 1]) < 0.7) & (np.abs(wall[..., 2]) < 0.45)
    det = detect_board_in_cloud(wall[keep], lines=np.broadcast_to(
        np.arange(el.size)[:, None], keep.shape)[keep], order=aa[keep], up=UP_LIDAR)
    assert det.centres is None and det.reason.startswith("0 hole crossings")
    det = detect_board_in_cloud(np.zeros((0, 3)), lines=np.zeros(0, np.int64),
                                order=np.zeros(0), up=UP_LIDAR)
    assert det.centres is None and "points in range" in det.reason


def test_region_of_interest_and_bad_parameters(world: RigWorld) -> None:
    from fusion.errors import ModuleConfigError

    rng = np.random.default_rng(7)
    pts, ring, az = _lidar(world, 3, rng)
    centre = world.in_sensor("lidar", world.board_centres(3)).mean(axis=0)
    behind = (-centre[0] - 1, -centre[0] + 1, -1.0, 1.0, -3.0, 3.0)
    det = detect_board_in_cloud(pts, lines=ring, order=az, up=UP_LIDAR,
                                params=CloudParams(roi_m=behind))
    assert det.centres is None
    box = tuple(float(v) for c in centre for v in (c - 1.5, c + 1.5))
    det = detect_board_in_cloud(pts, lines=ring, order=az, up=UP_LIDAR,
                                params=CloudParams(roi_m=box))  # type: ignore[arg-type]
    assert det.centres is not None
    with pytest.raises(ModuleConfigError, match="threshold_m: must be > 0"):
        CloudParams(threshold_m=0.0)
