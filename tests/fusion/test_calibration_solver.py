"""The solvers on the simulated rig (truth known) and the bad inputs of the calibration CLI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.detections import DetectionSet, SensorDetections, write_detections
from fusion.calibration.errors import DetectionError, SolveError
from fusion.calibration.geometry import BOARD, matrix_of_rotvec
from fusion.calibration.result import calibration_of, pose_errors
from fusion.calibration.solver import SolveOptions, solve_extrinsics
from fusion.calibration.synthetic import SimulatedRig, simulated_detections
from replay.cli import main
from replay.simulate.rig import rig_world

WEAK_NOISE = {"lidar": 0.01, "lidar_range": 0.003, "depth": 0.002, "depth_range": 0.001,
              "pixels": 0.1}
"""A weaker detector's noise (the first LiDAR detector: 1 cm across the rays), sensors far
apart in quality: where PSE's weighting pays."""
SIGMAS = {"lidar1": 0.001, "depth1": 0.002, **{f"camera{i}": 0.035 for i in range(1, 5)}}
WEAK_SIGMAS = {"lidar1": 0.01, "depth1": 0.003, **{f"camera{i}": 0.1 for i in range(1, 5)}}


@pytest.fixture(scope="module")
def rig() -> SimulatedRig:
    return simulated_detections(rig_world(seed=0, locations=30), seed=1)


def _errors(sim: SimulatedRig, method: str, sigmas: dict[str, float]) -> tuple[float, float]:
    calib = calibration_of(solve_extrinsics(sim.detections,
                                            SolveOptions(method=method,  # type: ignore[arg-type]
                                                         sigmas=sigmas)), sim.detections)
    errs = pose_errors(calib, sim.truth)
    assert set(errs) == {"camera1", "camera2", "camera3", "camera4", "depth1"}
    return (max(e.rotation_deg for e in errs.values()),
            max(e.translation_mm for e in errs.values()))


def test_noise_free_detections_give_the_truth() -> None:
    sim = simulated_detections(rig_world(seed=0, locations=30), seed=0,
                               noise=dict.fromkeys(WEAK_NOISE, 0.0))
    for method in ("mcpe", "fcpe", "pse-known"):
        rot, mm = _errors(sim, method, dict.fromkeys(SIGMAS, 0.01))
        assert rot < 1e-4 and mm < 1e-3, method


@pytest.mark.parametrize(("method", "max_deg", "max_mm"),
                         [("mcpe", 0.1, 5.0), ("fcpe", 0.1, 5.0), ("pse-known", 0.05, 2.0)])
def test_every_method_recovers_the_rig_at_the_default_noise(
        rig: SimulatedRig, method: str, max_deg: float, max_mm: float) -> None:
    # The detectors' accuracy after a still period (DEFAULT_NOISE): worst sensor measured
    # MCPE 0.062° / 3.6 mm, FCPE 0.049° / 2.7 mm, PSE 0.021° / 0.9 mm.
    rot, mm = _errors(rig, method, SIGMAS)
    assert rot < max_deg
    assert mm < max_mm


def test_pse_beats_the_pose_only_methods_when_sensors_differ() -> None:
    # LiDAR 1 cm across its rays, cameras 0.1 px: PSE with known covariances within 0.15° /
    # 10 mm; MCPE and FCPE, which take the LiDAR's centres as exact structure, 0.3-0.5° /
    # 20-30 mm.
    sim = simulated_detections(rig_world(seed=0, locations=30), seed=1, noise=WEAK_NOISE)
    pse = _errors(sim, "pse-known", WEAK_SIGMAS)
    mcpe = _errors(sim, "mcpe", WEAK_SIGMAS)
    fcpe = _errors(sim, "fcpe", WEAK_SIGMAS)
    assert pse[0] < 0.15 and pse[1] < 10.0
    assert pse[0] < min(mcpe[0], fcpe[0])
    assert pse[1] < min(mcpe[1], fcpe[1])


def test_reprojection_error_is_of_the_detector_noise(rig: SimulatedRig) -> None:
    calib = calibration_of(solve_extrinsics(rig.detections,
                                            SolveOptions(method="pse-known", sigmas=SIGMAS)),
                           rig.detections)
    assert set(calib.reprojection_px) == {"camera1", "camera2", "camera3", "camera4"}
    for value in calib.reprojection_px.values():
        # 0.035 px noise per centre: measured 0.033-0.041 px (the study reports 0.26 px)
        assert 0.015 < value < 0.08


# -- bad input ----------------------------------------------------------------------------------


def _board_cloud(n: int, rng: np.random.Generator, *, planar: bool = False,
                 one_spot: bool = False) -> np.ndarray:
    out = np.zeros((n, 4, 3))
    for i in range(n):
        t = np.array([0.0, 4.0, 0.0]) if one_spot else np.array(
            [rng.uniform(-1.5, 1.5), 4.0 if planar else rng.uniform(3.0, 6.0),
             rng.uniform(-0.5, 0.5)])
        r = matrix_of_rotvec([math.pi / 2, 0.0, 0.0]) if planar or one_spot else \
            matrix_of_rotvec(rng.normal(0, 0.3, 3)) @ matrix_of_rotvec([math.pi / 2, 0, 0])
        out[i] = BOARD.centres_in_board @ r.T + t
    return out


def _write_csv(path: Path, points: np.ndarray) -> Path:
    flat = points.reshape(-1, points.shape[-1]).T
    path.write_text("\n".join(",".join(repr(float(v)) for v in row) for row in flat) + "\n")
    return path


def _two_sensor_files(tmp_path: Path, lidar: np.ndarray) -> tuple[Path, Path]:
    r = matrix_of_rotvec([0.1, -0.2, 0.05])
    cam = lidar @ r.T + np.array([0.2, -0.1, 0.3])
    return _write_csv(tmp_path / "lidar.csv", lidar), _write_csv(tmp_path / "camera.csv", cam)


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    code = main(["calibrate", "solve", *args])
    return code, capsys.readouterr().err


def test_location_seen_by_one_sensor(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pts = _board_cloud(8, np.random.default_rng(0))
    lidar, camera = _two_sensor_files(tmp_path, pts)
    cam = np.loadtxt(camera, delimiter=",")
    cam[:, 12:16] = np.nan
    np.savetxt(camera, cam, delimiter=",")
    code, err = _cli(capsys, "--lidar", str(lidar), "--camera", str(camera), "--out",
                     str(tmp_path / "out"))
    assert code == 2
    assert "location 3: seen by 1 sensor(s) (lidar1)" in err and str(lidar) in err
    assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("kind", "needle"), [("planar", "all board centres lie in one plane"),
                                              ("one_spot", "within 0.000 m of one spot")])
def test_degenerate_locations(tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str,
                              needle: str) -> None:
    pts = _board_cloud(6, np.random.default_rng(1), planar=kind == "planar",
                       one_spot=kind == "one_spot")
    lidar, camera = _two_sensor_files(tmp_path, pts)
    code, err = _cli(capsys, "--lidar", str(lidar), "--camera", str(camera), "--out",
                     str(tmp_path / "out"))
    assert code == 2
    assert needle in err and "location 0–5" in err and "rank-deficient" in err
    assert not (tmp_path / "out" / "calibration.json").exists()


def test_csv_of_the_wrong_shape(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pts = _board_cloud(4, np.random.default_rng(2))
    lidar, camera = _two_sensor_files(tmp_path, pts)
    data = np.loadtxt(lidar, delimiter=",")
    np.savetxt(lidar, data[:, :-1], delimiter=",")
    code, err = _cli(capsys, "--lidar", str(lidar), "--camera", str(camera), "--out",
                     str(tmp_path / "out"))
    assert code == 2
    assert f"{lidar}: 3 rows × 15 columns: a lidar file needs 3 rows" in err
    np.savetxt(lidar, data[:2], delimiter=",")
    code, err = _cli(capsys, "--lidar", str(lidar), "--camera", str(camera), "--out",
                     str(tmp_path / "out"))
    assert code == 2 and "2 rows × 16 columns" in err
    lidar.write_text("1.0,2.0,x\n")
    code, err = _cli(capsys, "--lidar", str(lidar), "--camera", str(camera), "--out",
                     str(tmp_path / "out"))
    assert code == 2 and "line 1: 'x' is not a number" in err


def _table_sensors(rig: SimulatedRig) -> list[SensorDetections]:
    return [s for s in rig.detections.sensors if s.name in ("lidar1", "camera2")]


def test_wrong_number_of_centres_in_a_table(tmp_path: Path, rig: SimulatedRig,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    table = write_detections(tmp_path / "dets.csv", DetectionSet(sensors=tuple(
        _table_sensors(rig))))
    lines = table.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("lidar1,lidar,velodyne,0,1"))
    table.write_text("\n".join(lines[:first] + lines[first + 1:]) + "\n")
    code, err = _cli(capsys, str(table), "--out", str(tmp_path / "out"))
    assert code == 2
    assert f"{table}: location 0: sensor lidar1: 3 centres (expected 4)" in err


def test_missing_intrinsics(tmp_path: Path, rig: SimulatedRig,
                            capsys: pytest.CaptureFixture[str]) -> None:
    from dataclasses import replace

    lidar, cam = _table_sensors(rig)
    table = write_detections(tmp_path / "dets.parquet", DetectionSet(sensors=(
        lidar, replace(cam, intrinsics=None))))
    code, err = _cli(capsys, str(table), "--method", "pse", "--out", str(tmp_path / "out"))
    assert code == 2
    assert "camera2 has image centres but no intrinsics" in err


def test_non_convergence_writes_nothing(tmp_path: Path, rig: SimulatedRig,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    table = write_detections(tmp_path / "dets.csv", rig.detections)
    code, err = _cli(capsys, str(table), "--method", "pse-known", "--max-evaluations", "1",
                     "--out", str(tmp_path / "out"))
    assert code == 2
    assert "did not converge after" in err and "nothing written" in err
    assert not (tmp_path / "out" / "calibration.json").exists()
    with pytest.raises(SolveError):
        solve_extrinsics(rig.detections, SolveOptions(method="fcpe", max_nfev=1))


def test_table_round_trip_and_outputs(tmp_path: Path, rig: SimulatedRig,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    from replay.calibration import load_calibration

    table = write_detections(tmp_path / "dets.parquet", rig.detections)
    code = main(["calibrate", "solve", str(table), "--method", "mcpe", "--out",
                 str(tmp_path / "calib")])
    assert code == 0
    out = capsys.readouterr().out
    assert "RMSE camera1-lidar1" in out and "reprojection camera1" in out
    names = sorted(p.name for p in (tmp_path / "calib").iterdir())
    assert names == ["calibration.json", "calibration.urdf", "calibration.yaml",
                     "tf_static.mcap"]
    transforms = load_calibration(tmp_path / "calib")
    assert {t.child for t in transforms} == {"camera1_optical", "camera2_optical",
                                             "camera3_optical", "camera4_optical",
                                             "depth_optical"}
    assert all(t.parent == "velodyne" for t in transforms)


def test_reference_must_be_a_sensor(rig: SimulatedRig) -> None:
    with pytest.raises(DetectionError, match="reference sensor 'lidar9' is not among"):
        solve_extrinsics(rig.detections, SolveOptions(method="mcpe", reference="lidar9"))


@pytest.mark.parametrize("method", ["mcpe", "fcpe"])
def test_a_robust_loss_bounds_a_spoilt_location(rig: SimulatedRig, method: str) -> None:
    from dataclasses import replace

    # camera3's PnP centres at its first location pushed 2 cm along its optical axis (what a
    # hole cut by the image border did to a real detection before the detector dropped the
    # rays leaving the image). Measured on camera3: clean 0.043° / 2.2 mm (MCPE), 0.037° /
    # 2.3 mm (FCPE); spoilt 0.114° / 6.2 mm and 0.101° / 5.6 mm; spoilt with the Cauchy loss
    # at its default 1 cm, 0.067° / 3.5 mm and 0.055° / 3.0 mm.
    cam = next(s for s in rig.detections.sensors if s.name == "camera3")
    loc = int(np.flatnonzero(cam.seen)[0])
    points = cam.points.copy()
    points[loc] += [0.0, 0.0, 0.02]
    spoilt = DetectionSet(sensors=tuple(
        replace(s, points=points) if s.name == "camera3" else s for s in rig.detections.sensors))

    def camera3(loss: str) -> tuple[float, float]:
        options = SolveOptions(method=method, loss=loss)  # type: ignore[arg-type]
        e = pose_errors(calibration_of(solve_extrinsics(spoilt, options), spoilt),
                        rig.truth)["camera3"]
        return e.rotation_deg, e.translation_mm

    plain, robust = camera3("linear"), camera3("cauchy")
    assert plain[0] > 0.09 and plain[1] > 5.0
    assert robust[0] < 0.7 * plain[0] and robust[1] < 0.7 * plain[1]
    assert robust[0] < 0.08 and robust[1] < 4.0
