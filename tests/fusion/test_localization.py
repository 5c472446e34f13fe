"""Localization (robot_localization's EKF/UKF): the reference's own bag test, the filters on
hand-built motions, parameter files in their three layouts, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from fusion.localization.filters import Ekf, Measurement, Ukf, motion_model
from fusion.localization.params import (
    LocalizationParamsError,
    config_from_mapping,
    read_params_file,
)
from fusion.localization.run import _column_order, localize_recording, parse_static_tf
from replay.cli import main
from replay.sources import open_recording

# robot_localization's test launch files publish this mounting of the IMU (it is not in the
# bag): static_transform_publisher 0 -0.3 0.52 -1.570796327 0 1.570796327 base_link imu_link.
IMU_MOUNT = "0 -0.3 0.52 -1.570796327 0 1.570796327 base_link imu_link"
# The reference's expected final positions and tolerances (test_*_localization_node_bag1).
EKF_FINAL = ((-40.0454, -76.9988, -2.6974), 1.0452)
UKF_FINAL = ((-39.7333, -76.9820, -2.4427), 1.2910)


@pytest.fixture(scope="module")
def bag1(shared_dir: Path) -> tuple[Path, Path]:
    return (shared_dir / "ros1" / "robot_localization_test1.bag",
            shared_dir / "ros1" / "robot_localization")


def test_ekf_on_test1_bag_ends_inside_the_reference_tolerance(
    bag1: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, params = bag1
    out = tmp_path / "ekf"
    code = main(["localize", str(bag), "--params",
                 str(params / "test_ekf_localization_node_bag1.yaml"),
                 "--static-tf", IMU_MOUNT, "--out", str(out), "--rrd", str(tmp_path / "ekf.rrd")])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    # The .rrd places the IMU under the fused base: imu_link -> base_link (--static-tf) ->
    # odom (the fused /tf; the bag has no TF of its own), one connected tree in the viewer.
    from tests.replay.rrd_helpers import load_rrd, tf_parents

    parents = tf_parents(load_rrd(tmp_path / "ekf.rrd"))
    assert parents["imu_link"] == "base_link" and parents["base_link"] == "odom"
    assert "ignored node(s): test_ekf_localization_node_bag1_pose" in captured.err
    assert "use_sim_time" in captured.err and "debug_out_file" in captured.err
    summary = json.loads((out / "summary.json").read_text())
    final = np.array(summary["final_position_m"])
    expected, tolerance = EKF_FINAL
    assert np.linalg.norm(final - np.array(expected)) < tolerance
    # Raw wheel odometry alone ends ~60 m away: the IMU's orientation is what gets it there.
    lines = (out / "filtered.tum").read_text().splitlines()
    assert len(lines) == summary["estimates"] > 10000
    assert [float(v) for v in lines[-1].split()[1:4]] == pytest.approx(final.tolist(), abs=1e-6)
    with open_recording(out / "filtered.mcap") as rec:
        counts = {t.name: t.count for t in rec.topics}
        assert counts["/odometry/filtered"] == summary["estimates"] == counts["/tf"]
        last = list(rec.messages(["/odometry/filtered"]))[-1].data
        assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
        assert last.pose.pose.position.x == pytest.approx(final[0])


def test_ukf_on_test1_bag_ends_inside_the_reference_tolerance(bag1: tuple[Path, Path]) -> None:
    bag, params = bag1
    read = read_params_file(params / "test_ukf_localization_node_bag1.yaml")
    assert read.config.filter_type == "ukf" and read.config.alpha == 0.001
    with open_recording(bag) as rec:
        result = localize_recording(rec, read.config,
                                    static_transforms=[parse_static_tf(IMU_MOUNT)])
    assert result.final is not None
    expected, tolerance = UKF_FINAL
    assert np.linalg.norm(np.array(result.final.position_m) - np.array(expected)) < tolerance
    assert not result.missing_tf and result.dropped_old == 0


def test_columnar_and_per_message_reading_give_the_same_estimates(
    bag1: tuple[Path, Path],
) -> None:
    bag, params = bag1
    cfg = read_params_file(params / "test_ekf_localization_node_bag1.yaml").config
    statics = [parse_static_tf(IMU_MOUNT)]
    with open_recording(bag) as rec:
        # test1.bag's inputs are read as columns (the default), in messages()' order.
        order = _column_order(rec, [s.topic for s in cfg.sensors], [], None)
        assert order is not None and len(order) == 15817
        by_columns = localize_recording(rec, cfg, static_transforms=statics)
        by_messages = localize_recording(rec, cfg, static_transforms=statics, columns=False)
    assert len(by_columns.states) == len(by_messages.states) > 10000
    for a, b in zip(by_columns.states, by_messages.states, strict=True):
        assert a.stamp_ns == b.stamp_ns
        assert np.array_equal(a.state, b.state) and np.array_equal(a.covariance, b.covariance)
    assert by_columns.raw_odometry == by_messages.raw_odometry
    for name in ("received", "measurements", "dropped_old", "bad_covariance", "rejected",
                 "duration_s", "missing_tf"):
        assert getattr(by_columns, name) == getattr(by_messages, name), name


def test_without_the_imu_mounting_the_imu_is_dropped_and_said(
    bag1: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, params = bag1
    text = (params / "test_ekf_localization_node_bag1.yaml").read_text()
    doc = yaml.safe_load(text)
    node = doc["test_ekf_localization_node_bag1_ekf"]["ros__parameters"]
    flat = {k: v for k, v in node.items() if k not in ("debug", "debug_out_file")}
    path = tmp_path / "flat.yaml"
    path.write_text(yaml.safe_dump(flat))
    with open_recording(bag) as rec:
        cfg = read_params_file(path).config
        assert rec.start_ns is not None
        result = localize_recording(rec, cfg, end_ns=rec.start_ns + 5_000_000_000)
    assert result.missing_tf == {"imu0_pose": "imu_link -> base_link",
                                 "imu0_twist": "imu_link -> base_link",
                                 "imu0_acceleration": "imu_link -> base_link"}


# --------------------------------------------------------------------------- the filters
Q = np.diag(np.full(15, 1e-3))
P0 = np.diag(np.full(15, 1e-6))


def _twist(t: float, vx: float, vyaw: float) -> Measurement:
    # Level (roll and pitch measured 0, as an IMU would), velocities from the wheels.
    return Measurement(topic="odom0_twist", time_s=t, indices=np.array([3, 4, 6, 7, 8, 11]),
                       values=np.array([0.0, 0.0, vx, 0.0, 0.0, vyaw]),
                       covariance=np.diag([1e-4] * 6))


@pytest.mark.parametrize("cls", [Ekf, Ukf])
def test_a_circle_from_body_velocities(cls: type[Ekf] | type[Ukf]) -> None:
    """1 m/s forward turning at 0.5 rad/s: a circle of radius 2 m; after 2π s, half of it."""
    f = cls(process_noise=Q, initial_covariance=P0)
    dt = 0.01
    steps = round(2 * math.pi / dt)
    for k in range(steps + 1):
        f.process(_twist(k * dt, 1.0, 0.5))
    x, y, yaw = f.state[0], f.state[1], f.state[5]
    assert (x, y) == pytest.approx((0.0, 4.0), abs=0.02)
    assert abs(abs(yaw) - math.pi) < 0.01


def test_ekf_jacobian_matches_the_motion_model() -> None:
    rng = np.random.default_rng(3)
    state = rng.normal(size=15) * 0.4
    dt = 0.07
    f = Ekf(process_noise=np.zeros((15, 15)), initial_covariance=np.eye(15))
    f.state = state.copy()
    f.initialized = True
    f.predict(dt)
    assert f.state == pytest.approx(motion_model(state[None, :], dt)[0], abs=1e-12)
    eps = 1e-6
    jac = np.zeros((15, 15))
    for i in range(15):
        d = np.zeros(15)
        d[i] = eps
        jac[:, i] = (motion_model((state + d)[None, :], dt)[0]
                     - motion_model((state - d)[None, :], dt)[0]) / (2 * eps)
    assert f.covariance == pytest.approx(jac @ jac.T, abs=1e-7)


def test_mahalanobis_gate_rejects_an_outlier() -> None:
    f = Ekf(process_noise=Q, initial_covariance=P0)
    pose = np.array([0, 1])
    f.process(Measurement(topic="p", time_s=0.0, indices=pose, values=np.zeros(2),
                          covariance=np.eye(2) * 0.01))
    f.process(Measurement(topic="p", time_s=0.1, indices=pose, values=np.array([5.0, 0.0]),
                          covariance=np.eye(2) * 0.01, rejection_threshold=3.0))
    assert f.rejected == 1 and abs(f.state[0]) < 1e-6
    f.process(Measurement(topic="p", time_s=0.2, indices=pose, values=np.array([0.05, 0.0]),
                          covariance=np.eye(2) * 0.01, rejection_threshold=3.0))
    assert f.rejected == 1 and f.state[0] > 0.01


# --------------------------------------------------------------------------- parameter files
MASK = [False] * 6 + [True, True, False] + [False] * 6
PARAMS = {"frequency": 20.0, "two_d_mode": True, "odom0": "/odom", "odom0_config": MASK,
          "odom0_queue_size": 5, "odom0_twist_rejection_threshold": 4.0}


@pytest.mark.parametrize("layout", ["flat", "node", "ros2"])
def test_three_layouts_read_the_same(layout: str, tmp_path: Path) -> None:
    doc: dict[str, object] = dict(PARAMS)
    if layout == "node":
        doc = {"ekf_se": doc}
    elif layout == "ros2":
        doc = {"ekf_filter_node": {"ros__parameters": doc}, "other": {"ros__parameters":
                                                                      {"x": 1}}}
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(doc))
    read = read_params_file(path)
    cfg = read.config
    assert cfg.frequency_hz == 20.0 and cfg.two_d_mode and cfg.timeout_s == 1 / 20.0
    (odom,) = cfg.sensors
    assert odom.topic == "/odom" and odom.config == tuple(MASK)
    assert odom.twist_rejection_threshold == 4.0 and math.isinf(odom.pose_rejection_threshold)
    assert read.ignored_nodes == (("other",) if layout == "ros2" else ())


@pytest.mark.parametrize(("change", "message"), [
    ({"odom0_confg": MASK}, "unknown key 'odom0_confg'"),
    ({"frequncy": 30.0}, "unknown key 'frequncy'"),
    ({"odom0_config": MASK[:14]}, "odom0_config has 14 entries, expected 15"),
    ({"process_noise_covariance": [0.0] * 224}, "process_noise_covariance has 224 entries"),
    ({"initial_estimate_covariance": [float("nan")] + [0.0] * 224},
     "initial_estimate_covariance[0] (row 0, column 0) is nan"),
    ({"odom0_config": [1, *MASK[1:]]}, "odom0_config[0] must be true or false"),
])
def test_bad_parameters_are_one_clear_line(change: dict[str, object], message: str) -> None:
    with pytest.raises(LocalizationParamsError) as err:
        config_from_mapping({**PARAMS, **change}, source="p.yaml")
    text = str(err.value)
    assert message in text and text.startswith("p.yaml: ") and "\n" not in text


def test_cli_bad_input_exits_2_and_writes_nothing(
    bag1: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, _ = bag1
    out = tmp_path / "out"
    cases = {
        "topic": ({"odom0": "/wheel/odom", "odom0_config": MASK},
                  "odom0: topic '/wheel/odom' is not in robot_localization_test1.bag"),
        "type": ({"odom0": "/imu/data", "odom0_config": MASK},
                 "odom0: topic '/imu/data' in robot_localization_test1.bag is "
                 "sensor_msgs/msg/Imu"),
        "nan": ({"odom0": "/husky_velocity_controller/odom", "odom0_config": MASK,
                 "process_noise_covariance": [0.0] * 16 + [float("nan")] + [0.0] * 208},
                "process_noise_covariance[16] (row 1, column 1) is nan"),
    }
    for name, (params, message) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(params))
        code = main(["localize", str(bag), "--params", str(path), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2, name
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and message in lines[0], (name, err)
        assert not out.exists() or not any(out.iterdir())


def test_modules_are_registered_and_check_their_inputs(tmp_path: Path) -> None:
    from fusion.errors import ModuleConfigError
    from replay import registry
    from replay.module import ModuleFrame

    examples = Path(__file__).resolve().parents[2] / "examples" / "localization"
    module = registry.create("ukf_localization",
                             {"params_path": str(examples / "ekf.yaml")})
    assert module.config.filter_type == "ukf"  # type: ignore[attr-defined]
    assert module.step(ModuleFrame(index=0, stamp_ns=0, inputs={})) == {}
    with pytest.raises(ModuleConfigError, match="configures no pose0"):
        module.step(ModuleFrame(index=1, stamp_ns=1, inputs={"pose0": ()}))
    with pytest.raises(ModuleConfigError, match="params_path"):
        registry.create("ekf_localization", {})


def test_ukf_linear_update_equals_the_sigma_point_update() -> None:
    """Drawn afresh from (x, P), sigma points give the selection measurement exactly; the
    closed form the UKF uses then is the same update."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(15, 15)) * 0.1
    p = a @ a.T + np.eye(15) * 0.01
    x = rng.normal(size=15) * 0.3
    m = Measurement(topic="imu0", time_s=0.0, indices=np.array([3, 5, 9, 11, 12]),
                    values=x[[3, 5, 9, 11, 12]] + 0.05, covariance=np.eye(5) * 0.02)
    closed, sigma = (Ukf(process_noise=Q, initial_covariance=p) for _ in range(2))
    for f in (closed, sigma):
        f.state, f.covariance, f.initialized = x.copy(), p.copy(), True
    closed.correct(m)
    sigma._generate()
    sigma.uncorrected = True  # use the points just drawn: the sigma-point path
    sigma.correct(m)
    assert closed.state == pytest.approx(sigma.state, abs=1e-8)
    assert closed.covariance == pytest.approx(sigma.covariance, abs=1e-8)
