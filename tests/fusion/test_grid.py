from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fusion.grid import GridParams, OccupancyGridMapper, load_map_server


def test_wall_is_mapped_and_roundtrips(tmp_path: Path) -> None:
    p = GridParams(resolution_m=0.1, width=40, height=40, origin_xy_m=(-2.0, -2.0))
    m = OccupancyGridMapper(p)
    angles = np.deg2rad(np.arange(-20.0, 21.0))
    ranges = (1.0 / np.cos(angles)).astype(np.float32)  # a wall at x = 1 m
    for _ in range(8):
        m.update(ranges, angles, (0.0, 0.0, 0.0))
    prob = m.probability()
    # cell of (1.05, 0.05): col 30, row 20 → occupied; (0.55, 0.05) is free; behind is unknown
    assert prob[20, 30] > 0.9 and prob[20, 25] < 0.1 and math.isnan(prob[20, 35])
    pgm, yaml = m.to_pgm_yaml(tmp_path / "map")
    gt = load_map_server(yaml)
    assert gt.occupied[20, 30] and gt.free[20, 25] and not gt.occupied[20, 35]
    assert gt.resolution_m == 0.1 and gt.origin_xy_m == (-2.0, -2.0)
    assert pgm.read_bytes().startswith(b"P5")
    img = m.to_image()
    assert img.shape == (40, 40) and img[39 - 20, 30] < 30 and img[39 - 20, 35] == 205


def test_pose_rotates_the_scan() -> None:
    m = OccupancyGridMapper(GridParams(resolution_m=0.1, width=40, height=40,
                                       origin_xy_m=(-2.0, -2.0)))  # fmt: skip
    m.update(np.array([1.0], np.float32), np.array([0.0]), (0.5, 0.0, math.pi / 2))
    assert m.probability()[30, 25] > 0.6  # hit at (0.5, 1.0)


def test_real_turtlebot3_map(shared_dir: Path) -> None:
    gt = load_map_server(shared_dir / "indoor" / "maps" / "turtlebot3_world" / "map.yaml")
    assert gt.occupied.shape == (384, 384)
    assert gt.resolution_m == 0.05 and gt.origin_xy_m == (-10.0, -10.0)
    assert 100 < gt.occupied.sum() < gt.free.sum()
    assert (~gt.known).sum() > gt.free.sum()  # most of the image is unknown (205)
