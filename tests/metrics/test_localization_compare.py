"""The shipped localization comparison (examples/localization/compare.toml) on a short
simulated run: one compare + report gives the odometry vs EKF vs UKF table."""

from __future__ import annotations

import tomllib
from pathlib import Path

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.report import build_report
from metrics.results import find_results
from replay.simulate.localization import simulate_localization
from replay.sources import open_recording

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "localization"


def test_simulated_robot_has_what_a_filter_needs(tmp_path: Path) -> None:
    a = simulate_localization(tmp_path / "a.mcap", duration_s=5.0, seed=3)
    b = simulate_localization(tmp_path / "b.mcap", duration_s=5.0, seed=3)
    assert a.message_counts == {"/odom": 251, "/imu/data": 501, "/tf_static": 1,
                                "/ground_truth/pose": 251}
    assert a.odometry_final_error_m == b.odometry_final_error_m > 0.0
    with open_recording(tmp_path / "a.mcap") as rec:
        imu = [m.data for m in rec.messages(["/imu/data"])]
    # at rest for the first samples: gravity along +z of the level IMU
    assert abs(imu[0].linear_acceleration.z - 9.80665) < 0.3
    assert imu[0].header.frame_id == "imu_link"


def test_compare_ranks_ekf_and_ukf_above_odometry(tmp_path: Path) -> None:
    rec = tmp_path / "sim.mcap"
    simulate_localization(rec, duration_s=30.0, seed=0)
    doc = tomllib.loads((EXAMPLES / "compare.toml").read_text())
    doc["experiment"]["recordings"] = [str(rec)]
    doc["experiment"]["bootstrap"] = {"resamples": 200}
    del doc["strategies"]["ekf_odom"]  # the wheels through the EKF: the slowest, least telling
    config = experiment_from_dict(doc, source="compare.toml", base_dir=EXAMPLES)
    run_experiment(config, tmp_path / "out", rrd=False)
    ape = {r.strategy: r.summary["ape/rmse"] for r in find_results(tmp_path / "out")}
    assert set(ape) == {"odometry", "ekf", "ukf"}
    # the IMU's yaw removes the wheels' heading drift
    assert ape["ekf"] < 0.5 * ape["odometry"] and ape["ukf"] < 0.5 * ape["odometry"]
    md = build_report([tmp_path / "out"], tmp_path / "report", resamples=100,
                      figures=False).markdown_table
    for label in ("Wheel odometry", "EKF, wheels + IMU", "UKF, wheels + IMU", "APE RMSE (m)"):
        assert label in md
