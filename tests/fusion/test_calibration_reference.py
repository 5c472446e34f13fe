"""Our MCPE, FCPE and PSE against Domhof et al.'s optimizer on the tool's real detections.

The reference figures below were produced by running tudelft-iv/multi_sensor_calibration @
232f5c4 (``optimization/src``, GPL, kept out of this project) from a scratch folder with numpy
2.4.6 / scipy 1.17.1 on ``../shared/recordings/calibration/tudelft_example/{lidar,camera,radar}
.csv``: ``get_sensor_setup(...)`` with its defaults (bad-board rejection on, known
correspondences), then ``joint_optimization(sensors, mode, "known", "lidar1")`` with mode 2
(MCPE), 3 (FCPE), 1 (PSE, known covariances = the identity of its config) and 0 (PSE, estimated
covariances). Its ``Tms`` map reference points into each sensor; the figures are their inverses
(each sensor's pose in lidar1: translation m, quaternion x, y, z, w), and the RMSEs it prints.
``DEFAULT`` is its stopping tolerance 1e-6; ``TIGHT`` the same runs with
``optimizer_parameters.stopping_tolerance = 1e-12`` (SLSQP then runs to the minimum).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.detections import DetectionSet, reject_bad_boards, sensors_from_files
from fusion.calibration.geometry import matrix_of_quat, rotation_angle_deg
from fusion.calibration.result import Calibration, SensorPose, calibration_of
from fusion.calibration.solver import SolveOptions, solve_extrinsics

pytestmark = pytest.mark.shared

Pose = tuple[list[float], list[float]]
DEFAULT: dict[str, dict[str, Pose]] = {
    "mcpe": {"camera1": ([-0.143623, 0.984548, -0.356778],
                         [-0.6440262, -0.0041912, 0.0006716, 0.7649916]),
             "radar1": ([0.14404, 2.553426, -0.890092],
                        [-8.73e-05, 0.0025168, 0.7122527, 0.7019186])},
    "fcpe": {"camera1": ([-0.143557, 0.98461, -0.356243],
                         [-0.6440629, -0.0041927, 0.0006797, 0.7649608]),
             "radar1": ([0.145341, 2.551151, -0.893346],
                        [-0.0572533, 0.0533404, 0.7102665, 0.6995701])},
    "pse-known": {"camera1": ([-0.143679, 0.984539, -0.356804],
                              [-0.6440243, -0.004203, 0.0006562, 0.7649932]),
                  "radar1": ([0.145272, 2.550867, -0.886957],
                             [0.0562937, -0.0505762, 0.7103186, 0.6998003])},
    "pse": {"camera1": ([-0.14312, 0.984402, -0.35762],
                        [-0.6439352, -0.0041459, 0.0007784, 0.7650684]),
            "radar1": ([0.151209, 2.567059, -0.657312],
                       [-0.0084688, 0.0165544, 0.7129264, 0.7009923])},
}
TIGHT: dict[str, dict[str, Pose]] = {
    "mcpe": {"camera1": ([-0.143622, 0.984548, -0.356779],
                         [-0.6440261, -0.0041912, 0.0006717, 0.7649918]),
             "radar1": ([0.145448, 2.55122, -0.881248],
                        [0.0577488, -0.0463972, 0.7102137, 0.7000778])},
    "fcpe": {"camera1": ([-0.143542, 0.984613, -0.356214],
                         [-0.6440662, -0.004192, 0.0006825, 0.764958]),
             "radar1": ([0.145325, 2.551149, -0.893346],
                        [-0.0572527, 0.053341, 0.7102636, 0.6995731])},
    "pse-known": {"camera1": ([-0.143646, 0.984552, -0.356755],
                              [-0.6440288, -0.0041935, 0.0006665, 0.7649894]),
                  "radar1": ([0.145423, 2.550863, -0.888587],
                             [0.059071, -0.0482281, 0.7101177, 0.6999411])},
}
# The RMSEs (m) it prints: camera1→lidar1, lidar1→radar1, camera1→radar1.
RMSE_DEFAULT = {"mcpe": (0.01525, 0.01965, 0.02642), "fcpe": (0.01525, 0.01427, 0.02111),
                "pse-known": (0.01525, 0.0142, 0.02079), "pse": (0.01525, 0.01744, 0.02335)}
RMSE_TIGHT = {"mcpe": (0.01525, 0.0142, 0.02081), "fcpe": (0.01525, 0.01427, 0.02111),
              "pse-known": (0.01525, 0.01419, 0.02078)}
ONE_MM, TOL_DEG = 1.0, 0.05
UNIT = {"lidar1": 1.0, "camera1": 1.0, "radar1": 1.0}  # the tool's W = I


def _dets(folder: Path) -> DetectionSet:
    sensors = sensors_from_files(lidar=[folder / "lidar.csv"], camera=[folder / "camera.csv"],
                                 radar=[folder / "radar.csv"])
    return reject_bad_boards(DetectionSet(sensors=tuple(sensors)))


@pytest.fixture(scope="module")
def dets(shared_dir: Path) -> DetectionSet:
    return _dets(shared_dir / "calibration" / "tudelft_example")


def _solve(dets: DetectionSet, method: str, **kw: object) -> Calibration:
    options = SolveOptions(method=method, sigmas=UNIT, **kw)  # type: ignore[arg-type]
    return calibration_of(solve_extrinsics(dets, options), dets)


def _diff(calib: Calibration, name: str, pose: Pose) -> tuple[float, float]:
    p = calib.sensors[name]
    mm = 1000 * float(np.linalg.norm(p.translation_m - np.array(pose[0])))
    return mm, rotation_angle_deg(p.rotation, matrix_of_quat(pose[1]))


def _rmse(calib: Calibration) -> tuple[float, float, float]:
    r = calib.rmse_m
    return (r["camera1-lidar1"], r["lidar1-radar1"], r["camera1-radar1"])


def test_all_29_boards_pass_the_square_test(dets: DetectionSet) -> None:
    assert dets.rejected == {}
    assert all(s.seen.all() for s in dets.sensors)


@pytest.mark.parametrize("method", ["mcpe", "pse-known"])
def test_matches_the_reference_run_to_its_minimum(dets: DetectionSet, method: str) -> None:
    calib = _solve(dets, method)
    for name, pose in TIGHT[method].items():
        mm, deg = _diff(calib, name, pose)
        assert mm < ONE_MM and deg < TOL_DEG, (name, mm, deg)
    assert _rmse(calib) == pytest.approx(RMSE_TIGHT[method], abs=1e-5)


@pytest.mark.parametrize("method", ["mcpe", "fcpe", "pse-known"])
def test_camera_matches_the_reference_at_its_default_tolerance(dets: DetectionSet,
                                                               method: str) -> None:
    mm, deg = _diff(_solve(dets, method), "camera1", DEFAULT[method]["camera1"])
    assert mm < ONE_MM and deg < TOL_DEG


def test_default_tolerance_stops_the_reference_short_on_the_radar(dets: DetectionSet) -> None:
    # At 1e-6 the tool's SLSQP stops near its Kabsch start on the 2D radar's weakly observed
    # height, roll and pitch: its lidar1→radar1 RMSE is 19.65 mm where the minimum (ours, and
    # its own at 1e-12) is 14.20 mm.
    calib = _solve(dets, "mcpe")
    _mm, deg = _diff(calib, "radar1", DEFAULT["mcpe"]["radar1"])
    assert deg > 5.0
    assert calib.rmse_m["lidar1-radar1"] < RMSE_DEFAULT["mcpe"][1] - 0.005


def test_fcpe_radar_sits_in_the_mirror_minimum(dets: DetectionSet) -> None:
    # A 2D radar cannot tell a reflector above its plane from one below: tilting it by ±(roll,
    # pitch) gives two minima. The tool's FCPE lands in one, ours (from Kabsch) in the other,
    # whose cost is slightly lower; started from the tool's poses we stay on them.
    ours = _solve(dets, "fcpe")
    mm, deg = _diff(ours, "radar1", TIGHT["fcpe"]["radar1"])
    assert mm < 5.0 and deg > 10.0
    start = {n: (matrix_of_quat(q), np.array(t)) for n, (t, q) in TIGHT["fcpe"].items()}
    theirs = calibration_of(solve_extrinsics(dets, SolveOptions(method="fcpe"), initial=start),
                            dets)
    for name, pose in TIGHT["fcpe"].items():
        mm, deg = _diff(theirs, name, pose)
        assert mm < ONE_MM and deg < TOL_DEG, (name, mm, deg)
    assert _rmse(theirs) == pytest.approx(RMSE_TIGHT["fcpe"], abs=1e-5)
    assert ours.cost < theirs.cost


@pytest.mark.slow
def test_pse_with_estimated_covariances(dets: DetectionSet) -> None:
    # With variances per sensor axis estimated, PSE trusts the LiDAR's range (its depth axis
    # comes out ~1 mm) and moves the camera ~7 mm from where MCPE puts it; the tool, whose
    # inner solves stop at 1e-4 while it iterates, stays near its first (W = I) solution.
    calib = _solve(dets, "pse", covariance_estimate="ml")
    lidar_sigma = calib.sensors["lidar1"].sigma
    assert lidar_sigma[1] < 0.3 * min(lidar_sigma[0], lidar_sigma[2])
    mm, _deg = _diff(calib, "camera1", DEFAULT["pse"]["camera1"])
    assert 3.0 < mm < 15.0
    assert calib.rmse_m["camera1-lidar1"] < 0.0160


# The tool (same scratch run, tolerance 1e-12) on radar_3D.csv in place of radar.csv — a 3D
# radar's reflector positions (they sit ~1 cm from the camera's frame: the example's 3D radar
# was made from the stereo camera's boards): MCPE (mode 2) and PSE known (mode 1).
RADAR_3D: dict[str, Pose] = {
    "mcpe": ([-0.143232, 0.985878, -0.346251], [-0.6448489, -0.0042492, 0.0006939, 0.764298]),
    "pse-known": ([-0.143933, 0.985269, -0.351745],
                  [-0.6444178, -0.0041985, 0.0006246, 0.7646618]),
}
RMSE_RADAR_3D = {"mcpe": (0.01525, 0.01276, 0.00271), "pse-known": (0.01525, 0.01283, 0.00132)}


def _cli(folder: Path, out: Path, *args: str, radar: str = "radar.csv",
         lidar: str = "lidar.csv") -> int:
    from replay.cli import main

    return main(["calibrate", "solve", "--lidar", str(folder / lidar), "--camera",
                 str(folder / "camera.csv"), "--radar", str(folder / radar), *args,
                 "--out", str(out)])


def _read(out: Path) -> Calibration:
    import json

    doc = json.loads((out / "calibration.json").read_text())
    sensors = {}
    for name, s in doc["sensors"].items():
        sensors[name] = SensorPose(
            name=name, kind=s["kind"], frame_id=s["frame_id"],
            rotation=matrix_of_quat(s["rotation_xyzw"]), translation_m=np.array(
                s["translation_m"]), rotation_std_deg=np.array(s["rotation_std_deg"]),
            translation_std_m=np.array(s["translation_std_m"]), locations=s["locations"])
    return Calibration(method=doc["method"], reference=doc["reference"], sensors=sensors,
                       rmse_m=doc["rmse_m"], locations=tuple(doc["locations_used"]),
                       rejected_locations=tuple(doc["locations_rejected"]))


UNIT_ARGS = ("--sigma", "lidar1=1", "--sigma", "camera1=1", "--sigma", "radar1=1")


@pytest.mark.parametrize("method", ["mcpe", "pse-known"])
def test_the_command_on_the_real_files(shared_dir: Path, tmp_path: Path, method: str) -> None:
    folder = shared_dir / "calibration" / "tudelft_example"
    assert _cli(folder, tmp_path / "c", "--method", method, *UNIT_ARGS) == 0
    calib = _read(tmp_path / "c")
    assert calib.reference == "lidar1" and calib.method == method
    for name, pose in TIGHT[method].items():
        mm, deg = _diff(calib, name, pose)
        assert mm < ONE_MM and deg < TOL_DEG, (name, mm, deg)
    assert _rmse(calib) == pytest.approx(RMSE_TIGHT[method], abs=1e-5)


@pytest.mark.parametrize("method", ["mcpe", "pse-known"])
def test_a_3d_radar_matches_the_reference(shared_dir: Path, tmp_path: Path, method: str) -> None:
    folder = shared_dir / "calibration" / "tudelft_example"
    assert _cli(folder, tmp_path / "c", "--method", method, *UNIT_ARGS,
                radar="radar_3D.csv") == 0
    calib = _read(tmp_path / "c")
    mm, deg = _diff(calib, "radar1", RADAR_3D[method])
    assert mm < ONE_MM and deg < TOL_DEG, (mm, deg)
    assert _rmse(calib) == pytest.approx(RMSE_RADAR_3D[method], abs=1e-5)


def test_outlier_locations_are_found_by_ransac(shared_dir: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    # lidar_with_error.csv spoils locations 0 and 28 (columns 0-3 and 112-115, the tool's
    # ignored_measurements.yaml), radar_with_error.csv locations 5 and 6. The tool's MCPE on
    # the spoilt LiDAR file reports success with camera1 0.61 m from its clean pose and a
    # camera1-lidar1 RMSE of 0.999 m; ours does not converge there and writes nothing.
    folder = shared_dir / "calibration" / "tudelft_example"
    assert _cli(folder, tmp_path / "bad", "--method", "mcpe", lidar="lidar_with_error.csv") == 2
    assert "did not converge" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())
    for lidar, radar, rejected in (("lidar_with_error.csv", "radar.csv", (0, 28)),
                                   ("lidar.csv", "radar_with_error.csv", (5, 6))):
        out = tmp_path / radar
        assert _cli(folder, out, "--method", "mcpe", "--ransac-threshold-m", "0.1",
                    lidar=lidar, radar=radar) == 0
        calib = _read(out)
        assert calib.rejected_locations == rejected
        mm, deg = _diff(calib, "camera1", TIGHT["mcpe"]["camera1"])
        assert mm < 4.0 and deg < 0.05, (mm, deg)
        assert calib.rmse_m["camera1-lidar1"] < 0.016


def test_poses_in_a_base_frame(shared_dir: Path, tmp_path: Path) -> None:
    import json

    from replay.calibration import load_calibration

    folder = shared_dir / "calibration" / "tudelft_example"
    # lidar1 0.5 m ahead of base_link and 1.2 m up, turned 90° about z: q = (0, 0, s, s)
    s = float(np.sqrt(0.5))
    assert _cli(folder, tmp_path / "c", "--method", "mcpe", "--base-frame", "base_link",
                "--base-pose", f"0.5,0,1.2,0,0,{s},{s}") == 0
    doc = json.loads((tmp_path / "c" / "calibration.json").read_text())
    assert doc["base_frame"] == "base_link"
    cam, cam_base = doc["sensors"]["camera1"], doc["sensors_in_base"]["camera1"]
    x, y, z = cam["translation_m"]
    assert cam_base["translation_m"] == pytest.approx([0.5 - y, x, 1.2 + z], abs=1e-9)
    r_base = matrix_of_quat(cam_base["rotation_xyzw"])
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert r_base == pytest.approx(rz @ matrix_of_quat(cam["rotation_xyzw"]), abs=1e-9)
    edges = {(t.parent, t.child) for t in load_calibration(tmp_path / "c")}
    assert edges == {("base_link", "lidar1"), ("lidar1", "camera1"), ("lidar1", "radar1")}
    urdf = (tmp_path / "c" / "calibration.urdf").read_text()
    assert '<joint name="base_link_to_lidar1" type="fixed">' in urdf
    assert "reference_in_base:" in (tmp_path / "c" / "calibration.yaml").read_text()
    # the tf_static.mcap written is a recording holding base_link → lidar1: --base-from it
    assert _cli(folder, tmp_path / "d", "--method", "mcpe", "--base-frame", "base_link",
                "--base-from", str(tmp_path / "c" / "tf_static.mcap")) == 0
    again = json.loads((tmp_path / "d" / "calibration.json").read_text())["sensors_in_base"]
    assert again["camera1"]["translation_m"] == pytest.approx(cam_base["translation_m"],
                                                              abs=1e-9)


def test_bad_base_frames(shared_dir: Path, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    folder = shared_dir / "calibration" / "tudelft_example"
    assert _cli(folder, tmp_path / "c", "--method", "mcpe", "--base-frame", "base_link") == 2
    assert "--base-frame needs one of --base-pose and --base-from" in capsys.readouterr().err
    assert _cli(folder, tmp_path / "c", "--method", "mcpe", "--base-frame", "b",
                "--base-pose", "1,2,3,0,0,0,0") == 2
    assert "expected X,Y,Z,QX,QY,QZ,QW" in capsys.readouterr().err
    assert _cli(folder, tmp_path / "c", "--method", "mcpe", "--base-frame", "base_link",
                "--base-pose", "0,0,0,0,0,0,1") == 0
    assert _cli(folder, tmp_path / "d", "--method", "mcpe", "--base-frame", "odom",
                "--base-from", str(tmp_path / "c" / "tf_static.mcap")) == 2
    err = capsys.readouterr().err
    assert "tf_static.mcap: cannot look up 'lidar1' in 'odom'" in err and err.count("\n") == 1
    assert not (tmp_path / "d").exists()
