"""The indoor simulator: what each sensor sees, ground truth, frames, rates, map, formats."""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.typesys import Stores, get_typestore

from replay.cli import main
from replay.simulate import IndoorWorld, SimulationError, simulate_indoor
from replay.simulate.indoor import (
    BASE_LINK_Z_M,
    CAMERA_MOUNT,
    LIDAR_MOUNT,
    SONAR_MOUNTS,
    START_NS,
    TOPICS,
)
from replay.simulate.indoor_world import Trajectory, plan_trajectory

DURATION_S = 6.0
STORE = get_typestore(Stores.ROS2_HUMBLE)


def _read(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(log time, decoded message)] in file order."""
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None
            out[channel.topic].append(
                (message.log_time, STORE.deserialize_cdr(message.data, schema.name))
            )
    return dict(out)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("sim")
    return {
        layout: simulate_indoor(
            layout=layout, duration_s=DURATION_S, seed=0, out=folder / f"{layout}.mcap"
        ).path
        for layout in ("train", "test")
    }


@pytest.fixture(scope="module")
def decoded(runs: dict[str, Path]) -> dict[str, dict[str, list[tuple[int, Any]]]]:
    return {layout: _read(path) for layout, path in runs.items()}


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@functools.cache
def _trajectory(layout: str) -> Trajectory:
    return plan_trajectory(IndoorWorld.for_layout(layout), duration_s=DURATION_S)


def _robot(layout: str, stamp_ns: int) -> tuple[np.ndarray, float]:
    traj = _trajectory(layout)
    xy, yaw = traj.at(np.array([(stamp_ns - START_NS) * 1e-9]))
    return xy[0], float(yaw[0])


def _mounted(xy: np.ndarray, yaw: float, offset: tuple[float, float, float]) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    out: np.ndarray = xy + np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
    return out


def test_same_seed_same_bytes_other_seed_differs(tmp_path: Path, runs: dict[str, Path]) -> None:
    again = simulate_indoor(layout="train", duration_s=DURATION_S, seed=0, out=tmp_path / "a.mcap")
    other = simulate_indoor(layout="train", duration_s=DURATION_S, seed=1, out=tmp_path / "b.mcap")
    assert again.path.read_bytes() == runs["train"].read_bytes()
    assert other.path.read_bytes() != runs["train"].read_bytes()


def test_topics_counts_rates_and_delays(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]],
) -> None:
    messages = decoded["test"]
    assert set(messages) == set(TOPICS)
    expected_hz = {
        "/scan": 5.0,
        "/ground_truth/scan": 5.0,
        "/sonar/left": 15.0,
        "/sonar/right": 15.0,
        "/camera/depth/points": 10.0,
        "/odom": 25.0,
        "/ground_truth/pose": 25.0,
        "/ground_truth/sonar/left": 15.0,
        "/ground_truth/sonar/right": 15.0,
    }
    for topic, hz in expected_hz.items():
        stamps = np.array([_stamp_ns(m) for _t, m in messages[topic]])
        assert len(stamps) == round(DURATION_S * hz)
        assert np.median(np.diff(stamps)) * 1e-9 == pytest.approx(1.0 / hz, rel=1e-3)
        delays_s = (np.array([t for t, _m in messages[topic]]) - stamps) * 1e-9
        assert np.all(delays_s > 0.0)
        assert np.all(delays_s < 0.08)
    assert len(messages["/tf_static"]) == 1
    assert len(messages["/ground_truth/map"]) == 1
    assert len(messages["/tf"]) == len(messages["/odom"]) == len(messages["/ground_truth/tf"])
    log_times = [t for topic in messages for t, _m in messages[topic]]
    assert min(log_times) == START_NS


def test_file_is_in_log_time_order(runs: dict[str, Path]) -> None:
    with runs["test"].open("rb") as f:
        times = [m.log_time for _s, _c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)


def _scan_pairs(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]], layout: str
) -> list[tuple[Any, Any]]:
    scans = [m for _t, m in decoded[layout]["/scan"]]
    truths = {_stamp_ns(m): m for _t, m in decoded[layout]["/ground_truth/scan"]}
    return [(scan, truths[_stamp_ns(scan)]) for scan in scans]


@pytest.mark.parametrize("layout", ["train", "test"])
def test_ground_truth_scan_sees_glass_and_low_obstacles_the_lidar_does_not(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]], layout: str
) -> None:
    world = IndoorWorld.for_layout(layout)
    glass, low, wall = world.mask("glass"), world.mask("low"), world.mask("wall")
    mesh = world.mask("mesh")
    counts = dict.fromkeys(
        ["glass", "glass_seen", "low", "low_seen", "mesh", "mesh_seen", "wall", "wall_agree"], 0
    )
    for scan, truth in _scan_pairs(decoded, layout):
        assert scan.header.frame_id == truth.header.frame_id == "base_scan"
        assert len(scan.ranges) == len(truth.ranges) == 360
        assert truth.angle_increment == scan.angle_increment
        xy, yaw = _robot(layout, _stamp_ns(scan))
        origin = _mounted(xy, yaw, LIDAR_MOUNT.xyz_m)
        angles = yaw + scan.angle_min + np.arange(360) * scan.angle_increment
        dist, hit = world.cast_hits(origin, angles, sensor="truth")
        np.testing.assert_allclose(truth.ranges, dist, rtol=1e-5, atol=1e-4)
        ranges = np.asarray(scan.ranges)
        close = np.abs(ranges - dist) < 0.03 + 0.03 * dist  # within the LDS-01 noise band
        for name, mask in (("glass", glass), ("low", low), ("mesh", mesh)):
            beams = (hit >= 0) & mask[np.maximum(hit, 0)] & (dist < scan.range_max)
            counts[name] += int(beams.sum())
            counts[f"{name}_seen"] += int((close & beams).sum())
        walls = (hit >= 0) & wall[np.maximum(hit, 0)] & (dist > 0.2) & (dist < 3.0)
        counts["wall"] += int(walls.sum())
        counts["wall_agree"] += int((close & walls).sum())
        valid = (ranges >= scan.range_min) & (ranges <= scan.range_max)
        assert np.all(valid | (ranges == 0.0))  # invalid beams read 0.0 (LDS-01)
    assert counts["glass"] > 50
    # a beam may still meet a wall just behind a panel by chance: allow a sliver
    assert counts["glass_seen"] <= 0.03 * counts["glass"]
    assert counts["low_seen"] <= 0.03 * max(counts["low"], 1)
    assert counts["wall"] > 500
    assert counts["wall_agree"] / counts["wall"] > 0.9  # a few % dropouts, noise ~1 %
    if layout == "test":
        assert counts["low"] > 0
    if layout == "train":  # the curtain is in range behind the robot: partial returns
        assert counts["mesh"] > 50
        assert 0.25 < counts["mesh_seen"] / counts["mesh"] < 0.65


@pytest.mark.parametrize("layout", ["train", "test"])
def test_camera_and_sonar_see_low_obstacles(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]], layout: str
) -> None:
    world = IndoorWorld.for_layout(layout)
    low_world = IndoorWorld(
        name="low only",
        segments=[s for s in world.segments if s.material == "low"],
        bounds_m=world.bounds_m,
        waypoints_xy=world.waypoints_xy,
    )
    glass_world = IndoorWorld(
        name="glass only",
        segments=[s for s in world.segments if s.material == "glass"],
        bounds_m=world.bounds_m,
        waypoints_xy=world.waypoints_xy,
    )
    on_low = on_glass = total = 0
    for _t, cloud in decoded[layout]["/camera/depth/points"]:
        assert cloud.header.frame_id == "camera_depth_optical_frame"
        assert [f.name for f in cloud.fields] == ["x", "y", "z"]
        pts = np.frombuffer(bytes(cloud.data), dtype="<f4").reshape(-1, 3).astype(np.float64)
        assert np.all(pts[:, 2] >= 0.25)  # optical z is the depth, forward
        xy, yaw = _robot(layout, _stamp_ns(cloud))
        cam = _mounted(xy, yaw, CAMERA_MOUNT.xyz_m)
        fwd, left, up = pts[:, 2], -pts[:, 0], -pts[:, 1]
        c, s = math.cos(yaw), math.sin(yaw)
        in_map = np.stack([cam[0] + c * fwd - s * left, cam[1] + s * fwd + c * left], axis=-1)
        height = BASE_LINK_Z_M + CAMERA_MOUNT.xyz_m[2] + up
        near = fwd < 3.0  # noise grows with depth squared
        on_low += int(np.sum(near & (low_world.clearance(in_map) < 0.03) & (height < 0.13)))
        on_glass += int(np.sum(near & (glass_world.clearance(in_map) < 0.03)))
        total += int(near.sum())
        assert np.all(height[near] > -0.05)  # the floor is not returned
    assert on_low > 50
    assert on_glass < 0.02 * total  # the depth camera mostly sees through glass

    errors: list[float] = []
    for side in ("left", "right"):
        mount = SONAR_MOUNTS[side]
        for _t, sonar in decoded[layout][f"/sonar/{side}"]:
            assert sonar.header.frame_id == mount.child
            xy, yaw = _robot(layout, _stamp_ns(sonar))
            origin = _mounted(xy, yaw, mount.xyz_m)
            angles = yaw + mount.rpy_rad[2] + np.linspace(-math.pi / 12, math.pi / 12, 9)
            expect, hit = world.cast_hits(origin, angles, sensor="truth")
            first = int(np.argmin(expect))
            if world.segments[hit[first]].material == "low":
                errors.append(abs(sonar.range - float(expect[first])))
    assert len(errors) > 10
    assert float(np.median(errors)) < 0.05


def test_sonar_noise_has_spikes_and_limits(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]],
) -> None:
    ranges = np.array(
        [m.range for side in ("left", "right") for _t, m in decoded["test"][f"/sonar/{side}"]]
    )
    first = decoded["test"]["/sonar/left"][0][1]
    assert first.field_of_view == pytest.approx(math.radians(30.0))
    assert (first.min_range, first.max_range) == pytest.approx((0.02, 4.0))
    assert np.all((ranges == 0.0) | ((ranges >= 0.02) & (ranges <= 4.0)))
    assert np.any(np.isclose(ranges, 4.0))  # missed echoes / spikes


def _quat_rotate(q: Any, v: np.ndarray) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    u = np.array([x, y, z])
    out: np.ndarray = 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)
    return out


def test_static_mounts_are_the_studys(decoded: dict[str, dict[str, list[tuple[int, Any]]]]) -> None:
    ((_t, static),) = decoded["test"]["/tf_static"]
    mounts = {t.child_frame_id: t for t in static.transforms}
    expected = {
        "base_link": ("base_footprint", (0.0, 0.0, 0.010), 0.0),
        "base_scan": ("base_link", (-0.064, 0.0, 0.122), 0.0),
        "sonar_left_link": ("base_link", (0.085, 0.08, 0.102), 0.17),
        "sonar_right_link": ("base_link", (0.085, -0.08, 0.102), -0.17),
        "camera_link": ("base_link", (0.06, 0.015, 0.12), 0.0),
    }
    for child, (parent, xyz, yaw) in expected.items():
        tf = mounts[child]
        assert tf.header.frame_id == parent
        tr = tf.transform.translation
        assert (tr.x, tr.y, tr.z) == pytest.approx(xyz)
        forward = _quat_rotate(tf.transform.rotation, np.array([1.0, 0.0, 0.0]))
        np.testing.assert_allclose(forward, [math.cos(yaw), math.sin(yaw), 0.0], atol=1e-9)
    optical = mounts["camera_depth_optical_frame"]
    assert optical.header.frame_id == "camera_link"
    rot = optical.transform.rotation
    # optical z (forward) is camera x, optical x (right) is -y, optical y (down) is -z
    np.testing.assert_allclose(_quat_rotate(rot, np.array([0.0, 0, 1])), [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(_quat_rotate(rot, np.array([1.0, 0, 0])), [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(_quat_rotate(rot, np.array([0.0, 1, 0])), [0, 0, -1], atol=1e-9)
    frames = {
        (t.header.frame_id, t.child_frame_id)
        for _t, msg in decoded["test"]["/tf"]
        for t in msg.transforms
    }
    assert frames == {("odom", "base_footprint")}  # map -> odom is not known to the robot


def test_odometry_drifts_but_stays_close(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]],
) -> None:
    odoms = [m for _t, m in decoded["test"]["/odom"]]
    poses = [m for _t, m in decoded["test"]["/ground_truth/pose"]]
    start, end = poses[0].pose.position, poses[-1].pose.position
    q0 = poses[0].pose.orientation
    yaw0 = 2 * math.atan2(q0.z, q0.w)
    dx, dy = end.x - start.x, end.y - start.y
    truth_in_odom = np.array(
        [math.cos(yaw0) * dx + math.sin(yaw0) * dy, -math.sin(yaw0) * dx + math.cos(yaw0) * dy]
    )
    last = odoms[-1].pose.pose.position
    error_m = float(np.hypot(last.x - truth_in_odom[0], last.y - truth_in_odom[1]))
    assert np.hypot(*truth_in_odom) > 0.8  # the robot moved
    assert 1e-4 < error_m < 0.3
    assert odoms[0].child_frame_id == "base_footprint"
    assert poses[0].header.frame_id == "map"


def _read_pgm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    lines = list(data.split(b"\n", 4))
    assert lines[0] == b"P5"
    body_start = 0
    fields: list[bytes] = []
    for line in data.split(b"\n"):
        body_start += len(line) + 1
        if line.startswith(b"#"):
            continue
        fields += line.split()
        if len(fields) >= 4:
            break
    width, height, maxval = int(fields[1]), int(fields[2]), int(fields[3])
    assert maxval == 255
    return np.frombuffer(data[body_start:], dtype=np.uint8).reshape(height, width)


def test_map_matches_world(
    runs: dict[str, Path], decoded: dict[str, dict[str, list[tuple[int, Any]]]]
) -> None:
    world = IndoorWorld.for_layout("test")
    pgm_path = runs["test"].with_name("test_map.pgm")
    yaml_text = runs["test"].with_name("test_map.yaml").read_text()
    assert "image: test_map.pgm" in yaml_text
    assert "resolution: 0.05" in yaml_text
    assert "occupied_thresh: 0.65" in yaml_text
    assert "free_thresh: 0.196" in yaml_text
    origin = [float(v) for v in yaml_text.split("origin: [")[1].split("]")[0].split(",")]
    image = np.flipud(_read_pgm(pgm_path))  # row 0 = lowest y
    assert set(np.unique(image)) <= {0, 205, 254}

    def cells(points: np.ndarray) -> np.ndarray:
        cols = np.floor((points[:, 0] - origin[0]) / 0.05).astype(int)
        rows = np.floor((points[:, 1] - origin[1]) / 0.05).astype(int)
        found: np.ndarray = image[rows, cols]
        return found

    for seg in world.segments:  # every obstacle, glass and low ones included, is occupied
        a, b = np.array(seg.start_xy), np.array(seg.end_xy)
        pts = a + np.linspace(0, 1, 50)[:, None] * (b - a)
        assert np.all(cells(pts) == 0), seg
    rng = np.random.default_rng(3)
    xmin, ymin, xmax, ymax = world.bounds_m
    samples = rng.uniform([xmin, ymin], [xmax, ymax], size=(2000, 2))
    clear = world.clearance(samples) > 0.1
    inside_boxes = np.zeros(len(samples), dtype=bool)
    for x0, y0, x1, y1 in world.filled_boxes_m:
        inside_boxes |= (
            (samples[:, 0] > x0)
            & (samples[:, 0] < x1)
            & (samples[:, 1] > y0)
            & (samples[:, 1] < y1)
        )
    assert np.all(cells(samples[clear & ~inside_boxes]) == 254)
    assert cells(np.array([[xmin - 0.3, ymin - 0.3]]))[0] == 205

    ((_t, grid),) = decoded["test"]["/ground_truth/map"]
    assert grid.header.frame_id == "map"
    assert (grid.info.width, grid.info.height) == (image.shape[1], image.shape[0])
    assert grid.info.resolution == pytest.approx(0.05)
    occ = np.asarray(grid.data).reshape(image.shape)
    np.testing.assert_array_equal(occ == 100, image == 0)
    np.testing.assert_array_equal(occ == 0, image == 254)
    np.testing.assert_array_equal(occ == -1, image == 205)


def test_test_layout_keeps_glass_in_front() -> None:
    world = IndoorWorld.for_layout("test")
    traj = plan_trajectory(world, duration_s=100.0)  # one loop
    glass = world.mask("glass")
    columns = np.radians(np.linspace(-43.5, 43.5, 40))
    in_view = []
    for k in range(0, traj.yaw_rad.size, 50):
        origin = _mounted(traj.xy[k], float(traj.yaw_rad[k]), CAMERA_MOUNT.xyz_m)
        dist, hit = world.cast_hits(origin, traj.yaw_rad[k] + columns, sensor="truth")
        in_view.append(bool(np.any((hit >= 0) & glass[np.maximum(hit, 0)] & (dist < 3.5))))
    assert np.mean(in_view) > 0.5


@pytest.mark.parametrize("layout", ["train", "test"])
def test_trajectory_is_collision_free(layout: str) -> None:
    world = IndoorWorld.for_layout(layout)
    traj = plan_trajectory(world, duration_s=240.0)  # more than two loops
    assert float(world.clearance(traj.xy).min()) > 0.25  # Waffle Pi radius ~0.22 m
    assert np.max(np.abs(traj.v_mps)) <= 0.26
    assert np.hypot(*(traj.xy[-1] - traj.xy[0])) < 20.0


def test_ros1_bag_output_opens_with_rosbags(tmp_path: Path) -> None:
    summary = simulate_indoor(
        layout="test", duration_s=2.0, seed=0, out=tmp_path / "s.bag", fmt="bag"
    )
    store = get_typestore(Stores.ROS1_NOETIC)
    with Bag1Reader(summary.path) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert set(connections) == set(TOPICS)
        assert {c.topic: c.msgcount for c in reader.connections} == dict(summary.message_counts)
        assert getattr(connections["/tf_static"].ext, "latching", None) == 1
        decoded_types: set[str] = set()
        for conn, _t, raw in reader.messages():
            if conn.msgtype in decoded_types or conn.msgtype == "tf2_msgs/msg/TFMessage":
                continue
            msg: Any = store.deserialize_ros1(raw, conn.msgtype)
            decoded_types.add(conn.msgtype)
            if conn.topic == "/scan":
                assert len(msg.ranges) == 360
                assert msg.header.frame_id == "base_scan"
    assert "sensor_msgs/msg/PointCloud2" in decoded_types
    assert summary.map_pgm.exists()
    assert summary.map_yaml.exists()


def test_cli_writes_and_reports_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.mcap"
    args = ["simulate", "indoor", "--layout", "train", "--duration-s", "1", "--seed", "3"]
    assert main([*args, "--out", str(out), "--map-out", str(tmp_path / "m")]) == 0
    assert out.exists()
    assert (tmp_path / "m.pgm").exists()
    assert (tmp_path / "m.yaml").exists()
    assert main([*args, "--out", str(out)]) == 2  # exists, no --overwrite
    assert "already exists" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.partial"))


def test_bad_arguments_raise_simulation_errors(tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match="unknown layout"):
        simulate_indoor(layout="garage", out=tmp_path / "x.mcap")
    with pytest.raises(SimulationError, match="duration"):
        simulate_indoor(duration_s=0.0, out=tmp_path / "x.mcap")
    assert list(tmp_path.iterdir()) == []


def test_shipped_recordings(shipped_dir: Path) -> None:
    files = sorted(p for p in shipped_dir.rglob("*") if p.is_file())
    assert sum(p.stat().st_size for p in files) < 8_000_000
    for layout in ("train", "test"):
        path = shipped_dir / f"indoor_{layout}.mcap"
        assert (shipped_dir / f"indoor_{layout}_map.pgm").exists()
        assert (shipped_dir / f"indoor_{layout}_map.yaml").exists()
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        assert summary.statistics is not None
        topics = {c.topic for c in summary.channels.values()}
        assert topics == set(TOPICS)
        span_s = (summary.statistics.message_end_time - summary.statistics.message_start_time) / 1e9
        assert 10.0 <= span_s <= 21.0


def test_random_layout_rooms_are_seeded_clear_and_hold_glass_before_walls(tmp_path: Path) -> None:
    from replay.simulate.indoor_world import random_world

    rooms = [random_world(seed) for seed in range(4)]
    again = random_world(0)
    assert again.segments == rooms[0].segments and again.waypoints_xy == rooms[0].waypoints_xy
    assert len({r.segments for r in rooms}) == 4  # every seed is another room
    assert IndoorWorld.for_layout("random", seed=2).segments == rooms[2].segments
    test_world = IndoorWorld.for_layout("test")
    for room in rooms:
        assert room.segments != test_world.segments
        traj = plan_trajectory(room, duration_s=120.0)
        assert float(room.clearance(traj.xy).min()) > 0.25
        assert room.mask("glass").sum() >= 2 and room.mask("low").sum() >= 8  # >= 2 boxes
        xmin, ymin, xmax, ymax = room.bounds_m
        inside = np.array([s.start_xy for s in room.segments] + [s.end_xy for s in room.segments])
        assert (inside[:, 0] >= xmin - 1e-9).all() and (inside[:, 0] <= xmax + 1e-9).all()
        assert (inside[:, 1] >= ymin - 1e-9).all() and (inside[:, 1] <= ymax + 1e-9).all()
    # glass stands before walls: a truth ray through a glass panel goes on to hit a wall within
    # 1.2 m for most panels of the rooms
    behind = []
    for room in rooms:
        for seg in (s for s in room.segments if s.material == "glass"):
            a, b = np.array(seg.start_xy), np.array(seg.end_xy)
            mid = (a + b) / 2
            normal = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
            sides = []
            for sign in (1.0, -1.0):
                origin = mid - sign * 0.05 * normal
                heading = math.atan2(sign * normal[1], sign * normal[0])  # through it
                sides.append(float(room.cast(origin, [heading], sensor="lidar")[0]))
            behind.append(min(sides))
    assert np.mean(np.array(behind) < 1.3) > 0.5
    # the simulator runs it: same seed, same bytes
    one = simulate_indoor(layout="random", duration_s=1.0, seed=5, out=tmp_path / "a.mcap")
    two = simulate_indoor(layout="random", duration_s=1.0, seed=5, out=tmp_path / "b.mcap")
    assert one.path.read_bytes() == two.path.read_bytes() and one.layout == "random"


def test_ideal_sonar_is_the_real_sonar_without_noise(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]],
) -> None:
    messages = decoded["test"]
    for side in ("left", "right"):
        real = messages[f"/sonar/{side}"]
        ideal = messages[f"/ground_truth/sonar/{side}"]
        # one ideal reading per real one: same stamp, frame and log time (no delay drawn)
        assert [(t, _stamp_ns(m), m.header.frame_id) for t, m in real] == [
            (t, _stamp_ns(m), m.header.frame_id) for t, m in ideal
        ]
        r = np.array([m.range for _t, m in real])
        i = np.array([m.range for _t, m in ideal])
        assert np.all(np.isposinf(i) | ((i > 0.0) & (i <= 4.0)))  # no zeros, no spikes
        # the real sonar is the ideal one plus noise (σ = 5 mm + 1 %) except for its spikes,
        # outliers and zeros (about 11 % of the readings)
        close = np.abs(r - i) <= 5 * (0.005 + 0.01 * np.where(np.isfinite(i), i, 4.0))
        assert 0.8 <= close.mean() < 1.0
        assert np.any((r == 4.0) & (i < 3.5))  # a spike the ideal sonar does not have


def test_ground_truth_tf_ties_map_to_odom(
    decoded: dict[str, dict[str, list[tuple[int, Any]]]],
) -> None:
    messages = decoded["test"]
    odom = {_stamp_ns(m.transforms[0]): m.transforms[0] for _t, m in messages["/tf"]}
    truth = {_stamp_ns(m): m.pose for _t, m in messages["/ground_truth/pose"]}
    pairs = [m.transforms[0] for _t, m in messages["/ground_truth/tf"]]
    assert len(pairs) == len(odom) == len(truth)
    worst = 0.0
    for mo in pairs:
        assert (mo.header.frame_id, mo.child_frame_id) == ("map", "odom")
        ob = odom[_stamp_ns(mo)].transform
        # map -> base_footprint = (map -> odom) ∘ (odom -> base_footprint) = the true pose
        t_mo = np.array([mo.transform.translation.x, mo.transform.translation.y, 0.0])
        t_ob = np.array([ob.translation.x, ob.translation.y, 0.0])
        p = t_mo + _quat_rotate(mo.transform.rotation, t_ob)
        gt = truth[_stamp_ns(mo)].position
        worst = max(worst, float(np.hypot(p[0] - gt.x, p[1] - gt.y)))
        yaw = 2 * math.atan2(mo.transform.rotation.z, mo.transform.rotation.w) + 2 * math.atan2(
            ob.rotation.z, ob.rotation.w
        )
        q = truth[_stamp_ns(mo)].orientation
        gt_yaw = 2 * math.atan2(q.z, q.w)
        assert math.remainder(yaw - gt_yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    assert worst < 1e-6
    # odometry drifts, so map -> odom is not constant
    xs = [mo.transform.translation.x for mo in pairs]
    assert max(xs) - min(xs) > 1e-4
