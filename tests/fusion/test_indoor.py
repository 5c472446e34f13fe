from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fusion.indoor import (
    STRATEGIES,
    beam_materials,
    fuse_all,
    indoor_dataset,
    load_indoor,
    train_spec_from_dict,
)
from fusion.scan_nn import NNConfig, TrainedModel, cone_min_ranges, train
from metrics.ranging import range_errors

torch = pytest.importorskip("torch")
MODELS = Path(__file__).resolve().parents[2] / "fusion" / "models"


@pytest.fixture(scope="module")
def test_frames(shipped_dir: Path):  # type: ignore[no-untyped-def]
    return load_indoor(shipped_dir / "indoor_test.mcap")


def test_extraction_shapes_masks_and_glass(test_frames) -> None:  # type: ignore[no-untyped-def]
    f = test_frames
    assert (f.n_scans, f.n_beams) == (75, 360)
    assert f.camera_m.shape == f.truth_m.shape == f.lidar_m.shape
    assert f.sonar_beams_m.shape == (75, 2, 360) and f.sonar_filtered_m.shape == (75, 2)
    assert np.all(np.diff(f.stamps_ns) > 0)
    assert not np.isnan(f.truth_m).any()
    # the fusion FoV is the two sonar cones: mounts ±0.17 rad, 30° cones → about ±24.7°
    deg = np.rad2deg(np.angle(np.exp(1j * f.angles_rad[f.fov_mask])))
    assert f.fov_mask.sum() == 49 and round(deg.min()) == -24 and round(deg.max()) == 24
    assert (f.fov_mask <= f.camera_fov_mask).all() and f.camera_fov_mask.sum() == 85
    # mounts from /tf_static, in base_scan (base_link → base_scan is (-0.064, 0, 0.122))
    left = f.sonar_mounts[0]
    assert left.xy_m == pytest.approx((0.085 + 0.064, 0.08)) and left.yaw_rad == pytest.approx(0.17)
    # the camera sees only inside its view
    assert np.isnan(f.camera_m[:, ~f.camera_fov_mask]).all()
    assert np.isfinite(f.camera_m[:, f.camera_fov_mask]).mean() > 0.6
    # truth poses follow the README: start (4.5, 1.5) heading east; base_scan is 6.4 cm behind
    assert f.pose_truth_xyyaw[0, 1] == pytest.approx(1.5, abs=1e-3)
    assert abs(f.pose_truth_xyyaw[0, 0] - 4.5) < 0.1
    mat = beam_materials(f, "test")
    glass, wall = mat == 1, mat == 0
    assert glass[:, f.fov_mask].mean() > 0.3
    # glass beams are where the LiDAR misses (sees the wall behind, or nothing); walls it sees
    lidar = np.where(f.lidar_valid, f.lidar_m, np.inf)
    assert np.mean(lidar[glass] > f.truth_m[glass] + 0.3) > 0.95
    wall &= f.truth_m < 3.3  # beyond range_max the LDS reports no return
    assert np.mean(np.abs(lidar[wall] - f.truth_m[wall]) < 0.1) > 0.9
    # the camera sees the low boxes the scan plane misses
    low = (mat == 2) & f.camera_fov_mask
    assert np.mean(np.abs(f.camera_m[low] - f.truth_m[low]) < 0.05) > 0.7
    assert np.mean(np.abs(lidar[low] - f.truth_m[low]) < 0.05) < 0.05
    # the sonar evidence grid (odometry poses, causal) puts the glass where the truth is, which
    # the LiDAR almost never does (measured: 79 % of the glass beams in the FoV within 10 cm)
    assert f.sonar_map_m.shape == f.lidar_m.shape and not np.isnan(f.sonar_map_m).any()
    glass_fov = glass & f.fov_mask
    smap = np.minimum(f.sonar_map_m, 3.5)
    assert np.mean(np.abs(smap[glass_fov] - f.truth_m[glass_fov]) < 0.1) > 0.6
    assert np.mean(np.abs(lidar[glass_fov] - f.truth_m[glass_fov]) < 0.1) < 0.3


def test_sonar_filter_on_the_real_recording(test_frames) -> None:  # type: ignore[no-untyped-def]
    f = test_frames
    cone = ~np.isnan(f.sonar_beams_m[-1, 0])
    # the nearest truth point in the cone, from the sonar (15 cm ahead of the LiDAR)
    sx, sy = f.sonar_mounts[0].xy_m
    t = np.where(np.isfinite(f.truth_m), f.truth_m, np.inf)
    px, py = t * np.cos(f.angles_rad), t * np.sin(f.angles_rad)
    dist = np.hypot(np.nan_to_num(px - sx, nan=np.inf), np.nan_to_num(py - sy, nan=np.inf))
    nearest = np.minimum(np.min(np.where(cone, dist, np.inf), axis=1), 4.0)
    raw, filt = f.sonar_raw_m[10:, 0], f.sonar_filtered_m[10:, 0]
    err_raw = np.abs(np.minimum(raw, 4.0) - nearest[10:])
    err_filt = np.abs(np.minimum(filt, 4.0) - nearest[10:])
    # outliers, misses (4.0) and zeros are rejected: the filtered sonar tracks the nearest echo
    assert np.median(err_filt) < 0.05
    assert np.percentile(err_filt, 90) < np.percentile(err_raw, 90)


def test_cone_min_is_per_sonar() -> None:
    b = 8
    sb = np.full((2, b), np.nan, np.float32)
    sb[0, 0:3] = 1.0  # left cone: beams 0-2
    sb[1, 2:5] = np.inf  # right cone: beams 2-4, no echo
    lidar = np.array([2.0, 0.0, 3.0, 0.5, 4.0, 0.1, 9, 9], np.float32)
    out = cone_min_ranges(sb, lidar)
    # beams 0-2 take the left sonar (finite echo), whose cone minimum is 2.0 (0.0 is invalid)
    assert out[:3].tolist() == [2.0, 2.0, 2.0]
    assert out[3:5].tolist() == [0.5, 0.5]
    assert np.isnan(out[5:]).all()


def test_shipped_networks_beat_the_rule_on_the_test_layout(test_frames) -> None:  # type: ignore[no-untyped-def]
    f = test_frames
    models = {n: TrainedModel.load(MODELS / f"{n}.pt") for n in ("lidar_sonar",
              "lidar_camera_sonar")}  # fmt: skip
    fused = fuse_all(f, models)
    assert tuple(fused) == STRATEGIES
    err = {n: range_errors(p, f.truth_m, mask=f.fov_mask) for n, p in fused.items()}
    rmse = {n: e.rmse_m for n, e in err.items()}
    # inside the fusion FoV: both networks beat the rule-based baseline, which beats the LiDAR,
    # and both are far below LiDAR-only (measured: lidar 0.877, rule 0.630, LS 0.456, LCS 0.357)
    assert rmse["rule"] < 0.8 * rmse["lidar"]
    assert rmse["lidar_sonar"] < 0.8 * rmse["rule"]
    assert rmse["lidar_camera_sonar"] < 0.7 * rmse["rule"]
    assert rmse["lidar_sonar"] < 0.6 * rmse["lidar"]
    assert rmse["lidar_camera_sonar"] < 0.45 * rmse["lidar"]
    # the camera sees low obstacles the scan plane misses: LCS far better than LS there
    low = (beam_materials(f, "test") == 2) & f.camera_fov_mask
    lcs = range_errors(fused["lidar_camera_sonar"], f.truth_m, mask=low).rmse_m
    ls = range_errors(fused["lidar_sonar"], f.truth_m, mask=low).rmse_m
    assert lcs < 0.4 * ls
    # outside the network's beams the LiDAR passes through unchanged
    out = ~f.camera_fov_mask
    lidar = f.lidar_for_fusion()
    np.testing.assert_array_equal(fused["lidar_camera_sonar"][:, out], lidar[:, out])


def test_training_on_the_recording_is_deterministic(shipped_dir: Path) -> None:
    f = load_indoor(shipped_dir / "indoor_train.mcap", max_scans=20, keep_points=False)
    cfg = NNConfig(inputs=("lidar", "sonar", "cone_min"), hidden=(16, 16), epochs=2,
                   batch_size=256, seed=5, residual=True)  # fmt: skip
    ds = indoor_dataset([f], cfg)
    assert len(ds) == 20 * 49 and ds.cone_min_m is not None
    a, b = train(ds, cfg, threads=1), train(ds, cfg, threads=1)
    for va, vb in zip(a.model.state_dict().values(), b.model.state_dict().values(), strict=True):
        assert torch.equal(va, vb)
    assert a.history == b.history and all(math.isfinite(v) for v in a.history["val_loss"])


def test_train_spec_validation(shipped_dir: Path, tmp_path: Path) -> None:
    from fusion.errors import FusionError

    doc = {"recordings": [str(shipped_dir / "indoor_train.mcap")],
           "train": {"preset": "lidar-sonar", "out": "m.pt", "seed": 3,
                     "overrides": {"epochs": 1}}}  # fmt: skip
    spec = train_spec_from_dict(doc, base_dir=tmp_path)
    assert spec.out == (tmp_path / "m.pt").resolve()
    assert spec.config().seed == 3 and spec.config().epochs == 1
    with pytest.raises(FusionError, match="unknown preset"):
        train_spec_from_dict({**doc, "train": {"preset": "nope", "out": "m.pt"}})
    with pytest.raises(FusionError, match="does not exist"):
        train_spec_from_dict({**doc, "recordings": ["absent.mcap"]}, base_dir=tmp_path)
    with pytest.raises(FusionError, match="unknown top-level"):
        train_spec_from_dict({**doc, "extra": 1})
    # [[simulate]] count: consecutive seeds; the test layout stays out of training
    sims = [{"layout": "random", "duration_s": 30, "seed": 100, "count": 3}]
    spec = train_spec_from_dict({**doc, "simulate": sims}, base_dir=tmp_path)
    assert [s["seed"] for s in spec.simulate] == [100, 101, 102]
    assert all(s["layout"] == "random" and "count" not in s for s in spec.simulate)
    with pytest.raises(FusionError, match="held out"):
        train_spec_from_dict({**doc, "simulate": [{"layout": "test"}]}, base_dir=tmp_path)


def test_ideal_sonar_ablation(test_frames) -> None:  # type: ignore[no-untyped-def]
    from dataclasses import replace

    from fusion.errors import FusionError
    from metrics.ranging import cone_surface_masks

    f = test_frames
    assert f.has_ideal_sonar and f.sonar_ideal_m.shape == (f.n_scans, 2)
    perfect = f.with_ideal_sonar()
    np.testing.assert_array_equal(perfect.sonar_filtered_m, f.sonar_ideal_m)
    np.testing.assert_array_equal(perfect.lidar_m, f.lidar_m)
    # the ideal sonar's beams lie where the real one's do, with other ranges
    cones = f.cone_masks()
    assert cones.shape == (2, f.n_beams) and (cones.any(axis=0) == f.fov_mask).all()
    assert not np.allclose(np.nan_to_num(perfect.sonar_beams_m), np.nan_to_num(f.sonar_beams_m))
    models = {n: TrainedModel.load(MODELS / f"{n}.pt") for n in ("lidar_sonar",
              "lidar_camera_sonar")}  # fmt: skip
    real = fuse_all(f, models)
    ideal = fuse_all(perfect, models)
    rmse = {n: range_errors(p, f.truth_m, mask=f.fov_mask).rmse_m for n, p in real.items()}
    rmse_ideal = {n: range_errors(p, f.truth_m, mask=f.fov_mask).rmse_m for n, p in ideal.items()}
    # a perfect sonar helps every sonar strategy a little, the networks by under 10 %: what is
    # left is the cost of one range per 30° cone (measured: LS 0.456 -> 0.440, LCS 0.357 -> 0.341)
    for n in ("rule", "lidar_sonar", "lidar_camera_sonar"):
        assert 0.9 * rmse[n] < rmse_ideal[n] <= rmse[n]
    # ... which the mixed cones show: there the error is far larger than where one surface
    # fills the cone
    single, mixed = cone_surface_masks(f.truth_m, cones)
    assert single.any() and mixed.any() and not (single & mixed).any()
    for n in ("lidar_sonar", "lidar_camera_sonar"):
        one = range_errors(ideal[n], f.truth_m, mask=single).rmse_m
        mix = range_errors(ideal[n], f.truth_m, mask=mixed).rmse_m
        assert one < 0.6 * mix
    with pytest.raises(FusionError, match="ideal sonar"):
        replace(f, sonar_ideal_m=np.full_like(f.sonar_ideal_m, np.nan)).with_ideal_sonar()
