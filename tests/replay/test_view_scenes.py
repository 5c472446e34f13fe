"""``view`` on recordings that reproduce field runs: a Nav2-style TF tree and message mix, sim
time, a JSON MCAP, a scan frame the tree never links — each ``.rrd`` read back."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rrd_helpers import assert_verifies, child_frame_owners, load_rrd, root_of, tf_parents
from scenes import AMCL_COVARIANCE, TF_STATIC_ORDER, write_json_mcap, write_nav2_scene

from replay.cli import main
from replay.sources import open_recording
from replay.viewing import view_recording

OKO = ("indoor", "oko_slam_real_data_lidarandodom1.bag")


@pytest.fixture(scope="module")
def nav2(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    folder = tmp_path_factory.mktemp("nav2")
    mcap = write_nav2_scene(folder / "nav2.mcap")
    rrd = folder / "nav2.rrd"
    with open_recording(mcap) as rec:
        summary = view_recording(rec, rrd_path=rrd, progress=False)
    return mcap, rrd, summary


def test_nav2_each_frame_is_logged_once(nav2: tuple[Path, Path, str]) -> None:
    _mcap, rrd, _summary = nav2
    assert_verifies(rrd)
    entities = load_rrd(rrd)
    owners = child_frame_owners(entities)
    twice = {f: sorted(o) for f, o in owners.items() if len(o) > 1}
    assert twice == {}
    # Only the true root is linked to the entity root; every child of the static message,
    # whichever order it came in, hangs below its parent.
    assert sorted(e for e in entities if e.startswith("/tf_roots/")) == ["/tf_roots/map"]
    parents = tf_parents(entities)
    for parent, child in TF_STATIC_ORDER:
        assert parents[child] == parent
    assert parents["map"] == "tf#/"  # the one root, linked to the entity root
    assert root_of("oakd_rgb_camera_frame", parents) == root_of("rplidar_link", parents) == "tf#/"


def test_nav2_every_frame_used_is_in_the_tree(nav2: tuple[Path, Path, str]) -> None:
    _mcap, rrd, summary = nav2
    entities = load_rrd(rrd)
    parents = tf_parents(entities)
    used = {row[0] for e in entities.values()
            for row in e.temporal.get("CoordinateFrame:frame", [])}
    assert used >= {"map", "odom", "rplidar_link"}  # (image ROIs are 2D: no frame)
    assert {f: root_of(f, parents) for f in used} == dict.fromkeys(used, "tf#/")
    assert "TF:" not in summary  # nothing to warn about


def test_nav2_poses_trajectories_and_covariance(nav2: tuple[Path, Path, str]) -> None:
    _mcap, rrd, _summary = nav2
    e = load_rrd(rrd)
    amcl = e["/topics/amcl_pose"]
    assert len(amcl.rows("Points3D:positions")) == 10
    trail = e["/topics/amcl_pose/trajectory"].rows("LineStrips3D:strips")
    assert len(trail) == 9  # one segment per message after the first
    np.testing.assert_allclose(trail[0][0][1], amcl.rows("Points3D:positions")[1][0], atol=1e-6)
    cov = e["/topics/amcl_pose/covariance"]
    half = cov.rows("Ellipsoids3D:half_sizes")[0][0]
    # 1σ half sizes: the square roots of the variances (the flat axis is kept at 1 mm)
    np.testing.assert_allclose(sorted(half), sorted([math.sqrt(AMCL_COVARIANCE[0]),
                                                     math.sqrt(AMCL_COVARIANCE[1]), 1e-3]),
                               rtol=1e-5)  # fmt: skip
    odom_trail = e["/topics/odom/trajectory"].rows("LineStrips3D:strips")
    assert len(odom_trail) == 49
    plan = e["/topics/plan"].rows("LineStrips3D:strips")
    assert len(plan) == 1 and len(plan[0][0]) == 21


def test_nav2_twists_joints_markers_and_custom_detections(nav2: tuple[Path, Path, str]) -> None:
    _mcap, rrd, _summary = nav2
    e = load_rrd(rrd)
    assert e["/topics/cmd_vel/linear_m_s"].rows("Scalars:scalars")[0] == [0.4, 0.0, 0.0]
    assert e["/topics/cmd_vel/angular_rad_s"].rows("Scalars:scalars")[0] == [0.0, 0.0, 0.2]
    names = e["/topics/joint_states/position"].static["SeriesLines:names"]
    assert names == [["joint_states left_wheel_joint", "joint_states right_wheel_joint"]]
    assert "/topics/joint_states/effort" not in e  # empty arrays are not series
    battery = e["/topics/battery_state/values"]
    labels = battery.static["SeriesLines:names"][0]
    assert "battery_state voltage (V)" in labels and "battery_state percentage (fraction)" in labels
    volts = [row[labels.index("battery_state voltage (V)")]
             for row in battery.rows("Scalars:scalars")]
    np.testing.assert_allclose(volts, [16.2 - 0.01 * k for k in range(0, 50, 5)], rtol=1e-6)
    cube = e["/topics/markers/goal/0"]
    np.testing.assert_allclose(cube.rows("Boxes3D:half_sizes")[0], [[0.2, 0.2, 0.2]])
    assert cube.rows("CoordinateFrame:frame") == [["map"]]
    route = e["/topics/markers/route/1"].rows("LineStrips3D:strips")[0][0]
    np.testing.assert_allclose(route, [[0, 0, 0], [1, 1, 0]])
    assert e["/topics/markers/label/2"].rows("Points3D:labels") == [["goal"]]
    roi = e["/topics/oakd/detections/roi"]
    # x_offset 10 + k, width 50 → centre x = 35 + k for k = 0, 5, …
    centres = [row[0][0] for row in roi.rows("Boxes2D:centers")]
    assert centres == [35.0 + k for k in range(0, 50, 5)]
    assert roi.rows("Boxes2D:labels")[0] == ["person 0.90"]


def test_nav2_sim_time_goes_on_log_time(nav2: tuple[Path, Path, str], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    mcap, rrd, summary = nav2
    assert "sim time" in summary.splitlines()[0] and "log_time" in summary.splitlines()[0]
    scan = load_rrd(rrd)["/topics/scan"]
    assert "stamp" not in scan.timelines and "log_time" in scan.timelines
    both = tmp_path / "both.rrd"
    assert main(["view", str(mcap), "--rrd", str(both), "--timeline", "both"]) == 0
    assert "sim time" not in capsys.readouterr().err
    scan = load_rrd(both)["/topics/scan"]
    stamps = scan.times_of("Points3D:positions", "stamp")
    assert stamps[0] == 900_000_000_000 + 10_000_000 and {"log_time", "stamp"} <= scan.timelines


def test_json_mcap_numbers_and_text(tmp_path: Path) -> None:
    mcap = write_json_mcap(tmp_path / "state.mcap")
    rrd = tmp_path / "state.rrd"
    assert main(["view", str(mcap), "--rrd", str(rrd)]) == 0
    e = load_rrd(rrd)
    values = e["/topics/robot/state/values"]
    assert values.static["SeriesLines:names"] == [[
        "robot/state battery_v", "robot/state pose.x", "robot/state pose.y",
        "robot/state wheels[0].speed (m/s)", "robot/state wheels[1].speed (m/s)"]]
    rows = values.rows("Scalars:scalars")
    assert len(rows) == 20
    np.testing.assert_allclose(rows[3], [12.0 - 0.03, 0.3, 0.0, 1.0, 1.5])
    assert e["/topics/robot/state/text"].rows("TextLog:text") == [["auto"], ["manual"]]


@pytest.mark.shared
def test_unlinked_scan_frame_is_warned_and_attachable(shared_dir: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    bag = shared_dir.joinpath(*OKO)
    rrd = tmp_path / "oko.rrd"
    assert main(["view", str(bag), "--rrd", str(rrd)]) == 0
    err = capsys.readouterr().err.splitlines()
    warning = [line for line in err if line.startswith("fusion-replay: warning: TF:")]
    assert len(warning) == 1
    assert "base_scan (/scan)" in warning[0] and "--attach base_scan=" in warning[0]
    attached = tmp_path / "attached.rrd"
    assert main(["view", str(bag), "--rrd", str(attached), "--attach", "base_scan=base_link"]) == 0
    assert not [line for line in capsys.readouterr().err.splitlines()
                if line.startswith("fusion-replay: warning: TF:")]
    e = load_rrd(attached)
    assert e["/tf/base_scan"].static["Transform3D:parent_frame"] == [["base_link"]]
    assert root_of("base_scan", tf_parents(e)) == "tf#/"
    assert "/tf_roots/base_scan" not in e and child_frame_owners(e)["base_scan"] == {
        "/tf/base_scan"}


def test_attach_needs_two_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mcap = write_json_mcap(tmp_path / "s.mcap")
    code = main(["view", str(mcap), "--rrd", str(tmp_path / "x.rrd"), "--attach", "laser"])
    assert code == 2
    assert "--attach 'laser': expected FRAME=PARENT" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


def test_tf_frames_have_axes_and_moving_frames_a_path(nav2: tuple[Path, Path, str]) -> None:
    _mcap, rrd, _summary = nav2
    e = load_rrd(rrd)
    for frame in ("odom", "base_footprint", "oakd_link", "rplidar_link"):
        axes = e[f"/tf_axes/{frame}"]
        assert axes.static["CoordinateFrame:frame"] == [[frame]]
        np.testing.assert_allclose(axes.static["Arrows3D:vectors"][0], np.eye(3) * 0.2)
    path = e["/tf_paths/base_footprint/trajectory"]
    assert path.rows("CoordinateFrame:frame") == [["odom"]]
    assert len(path.rows("LineStrips3D:strips")) == 49  # 50 poses on /tf, the first is the start
    assert "/tf_paths/oakd_link/trajectory" not in e  # static: no path


@pytest.mark.shared
def test_a_tf_only_bag_shows_its_path(shared_dir: Path, tmp_path: Path) -> None:
    """The evo example bag holds nothing but TF: the robot's path is drawn from it."""
    rrd = tmp_path / "evo.rrd"
    assert main(["view", str(shared_dir / "ros1" / "evo_tf_example.bag"), "--rrd", str(rrd)]) == 0
    e = load_rrd(rrd)
    strips = e["/tf_paths/base_footprint/trajectory"].rows("LineStrips3D:strips")
    assert len(strips) > 400  # of 517 samples (the robot stands still at first)
    with open_recording(shared_dir / "ros1" / "evo_tf_example.bag") as rec:
        last = list(rec.messages(topics=["/tf"]))[-1].data.transforms[0].transform.translation
    np.testing.assert_allclose(strips[-1][0][1], [last.x, last.y, last.z], atol=1e-6)
