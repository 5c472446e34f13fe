from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from fusion.errors import ModuleConfigError
from fusion.sonar import (
    SonarFilter,
    SonarFilterModule,
    SonarFilterParams,
    combine_beams,
    sonar_to_beams,
)
from replay.module import ModuleFrame

TOPICS = [f"/water_uavcan_master/ultrasonic_{s}" for s in ("m", "r1", "l1")]


def reference(values: list[float], window: int, q: float, r: float, p0: float) -> list[float]:
    """Median of the last ``window`` values, then a scalar Kalman filter written out by hand."""
    out: list[float] = []
    x = p = math.nan
    for i in range(len(values)):
        z = float(np.median(values[max(0, i - window + 1) : i + 1]))
        if i == 0:
            x, p = z, p0
        else:
            p = p + q
            k = p / (p + r)
            x = x + k * (z - x)
            p = (1 - k) * p
        out.append(x)
    return out


def read_bag(shared_dir: Path) -> dict[str, list[tuple[int, object]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[int, object]]] = {t: [] for t in TOPICS}
    with AnyReader([shared_dir / "indoor" / "ica_sonar_filter_test.bag"]) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            out[conn.topic].append((stamp, msg))
    return out


def test_matches_hand_written_reference() -> None:
    values = [0.50, 0.52, 0.90, 0.51, 0.49, 0.55, 0.20, 0.53, 0.54, 0.52]
    f = SonarFilter(SonarFilterParams(window=3, q=0.1, r=0.4, p0=0.4, max_age_s=None))
    got = [f.update(v, i, min_range_m=0.02, max_range_m=4.0) for i, v in enumerate(values)]
    assert got == pytest.approx(reference(values, 3, 0.1, 0.4, 0.4), abs=1e-12)


def test_invalid_readings_skip_the_window() -> None:
    f = SonarFilter(SonarFilterParams(window=3, max_age_s=None))
    assert math.isnan(f.update(math.nan, 0, min_range_m=0.05, max_range_m=1.0))
    assert math.isnan(f.update(0.0, 1, min_range_m=0.05, max_range_m=1.0))
    assert math.isnan(f.update(0.01, 2, min_range_m=0.05, max_range_m=1.0))
    assert math.isnan(f.update(-math.inf, 3, min_range_m=0.05, max_range_m=1.0))
    assert f.update(0.5, 4, min_range_m=0.05, max_range_m=1.0) == pytest.approx(0.5)
    # an out-of-range reading leaves the estimate where it was
    assert f.update(7.0, 5, min_range_m=0.05, max_range_m=1.0) == pytest.approx(0.5)


def test_inf_is_no_obstacle_by_median() -> None:
    f = SonarFilter(SonarFilterParams(window=3, max_age_s=None))
    seq = [0.5, 0.5, math.inf, 0.5, math.inf, math.inf]
    got = [f.update(v, i, min_range_m=0.05, max_range_m=1.0) for i, v in enumerate(seq)]
    assert all(math.isfinite(g) for g in got[:4])  # a single no-echo spike is rejected
    assert got[4] == math.inf and got[5] == math.inf
    g = SonarFilter(SonarFilterParams(window=3, inf_policy="invalid"))
    assert math.isnan(g.update(math.inf, 0, min_range_m=0.05, max_range_m=1.0))


def test_samples_expire() -> None:
    f = SonarFilter(SonarFilterParams(window=5, max_age_s=1.0))
    assert f.update(0.5, 0) == pytest.approx(0.5)
    assert math.isnan(f.update(math.nan, 2_000_000_000))


def test_bad_params() -> None:
    with pytest.raises(ModuleConfigError, match="window"):
        SonarFilter(SonarFilterParams(window=0))
    with pytest.raises(ModuleConfigError, match="inf_policy"):
        SonarFilter(SonarFilterParams(inf_policy="zero"))  # type: ignore[arg-type]


@pytest.mark.shared
def test_real_bag(shared_dir: Path) -> None:
    data = read_bag(shared_dir)
    assert {t: len(v) for t, v in data.items()} == dict.fromkeys(TOPICS, 199)
    for topic in TOPICS[:2]:
        module = SonarFilterModule(SonarFilterParams(max_age_s=None))
        raw, filtered = [], []
        for i, (stamp, msg) in enumerate(data[topic]):
            m = SimpleNamespace(stamp_ns=stamp, data=msg)
            out = module.step(ModuleFrame(index=i, stamp_ns=stamp, inputs={"range": m}))
            raw.append(out["raw"].range_m)
            filtered.append(out["filtered"].range_m)
            assert out["filtered"].frame_id == msg.header.frame_id
        r, y = np.array(raw), np.array(filtered)
        assert np.isfinite(r).all() and np.isfinite(y).all()
        assert y.min() >= r.min() - 1e-9 and y.max() <= r.max() + 1e-9
        if np.var(np.diff(r)) > 0:
            assert np.var(np.diff(y)) < 0.5 * np.var(np.diff(r))
        else:
            assert np.var(np.diff(y)) == 0.0
        # the module equals the hand-written median + Kalman over the whole sequence
        assert y == pytest.approx(reference(list(r), 15, 0.1, 0.4, 0.4), abs=1e-9)
    module = SonarFilterModule(SonarFilterParams())
    for i, (stamp, msg) in enumerate(data[TOPICS[2]]):
        m = SimpleNamespace(stamp_ns=stamp, data=msg)
        out = module.step(ModuleFrame(index=i, stamp_ns=stamp, inputs={"range": m}))
        assert out["raw"].range_m == math.inf
        assert out["filtered"].range_m == math.inf  # "no obstacle", every time


def test_sonar_to_beams_centred() -> None:
    angles = np.deg2rad(np.arange(360.0))
    b = sonar_to_beams(1.0, angles_rad=angles, fov_rad=math.radians(30))
    inside = np.isfinite(b)
    assert inside.sum() == 31  # -15°..+15°
    assert np.allclose(b[inside], 1.0)
    assert inside[0] and inside[15] and not inside[16] and inside[345]


def test_sonar_to_beams_offset() -> None:
    # sonar 0.1 m ahead of the LiDAR facing forward: along the axis the arc is 0.1 + r away
    angles = np.array([0.0, math.radians(10), math.radians(60)])
    b = sonar_to_beams(
        0.5, angles_rad=angles, sonar_xy_in_lidar_m=(0.1, 0.0), fov_rad=math.radians(30)
    )
    assert b[0] == pytest.approx(0.6)
    # beam at 10°: |t u - s| = 0.5 → t = 0.1 cos10 + sqrt(0.25 - 0.01 sin²10)
    t = 0.1 * math.cos(math.radians(10)) + math.sqrt(0.25 - 0.01 * math.sin(math.radians(10)) ** 2)
    assert b[1] == pytest.approx(t, rel=1e-6)
    assert math.isnan(b[2])
    far = sonar_to_beams(math.inf, angles_rad=angles, fov_rad=math.radians(30))
    assert far[0] == math.inf and far[1] == math.inf and math.isnan(far[2])
    assert np.isnan(sonar_to_beams(math.nan, angles_rad=angles, fov_rad=1.0)).all()


def test_combine_beams() -> None:
    a = np.array([1.0, np.nan, np.inf, np.nan])
    b = np.array([0.5, 2.0, np.nan, np.nan])
    out = combine_beams([a, b])
    assert out[0] == 0.5 and out[1] == 2.0 and out[2] == np.inf and np.isnan(out[3])


@pytest.mark.parametrize("seed", range(3))
def test_scalar_kalman_is_filterpys_bit_for_bit(seed: int) -> None:
    from filterpy.kalman import KalmanFilter

    from fusion.sonar import _Kalman1D

    rng = np.random.default_rng(seed)
    q, r, p0 = rng.uniform(0.01, 1.0, 3)
    z = rng.uniform(0.02, 4.0, 300)
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.F, kf.H, kf.Q, kf.R = np.eye(1), np.eye(1), np.array([[q]]), np.array([[r]])
    kf.P, kf.x = np.array([[p0]]), np.array([[z[0]]])
    ours = _Kalman1D(x=float(z[0]), p=float(p0), q=float(q), r=float(r))
    for value in z[1:]:
        kf.predict()
        kf.update(np.array([[value]]))
        assert ours.step(float(value)) == float(kf.x[0, 0])
        assert ours.p == float(kf.P[0, 0])
