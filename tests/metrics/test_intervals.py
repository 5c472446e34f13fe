"""Intervals that respect correlation: moving blocks by default, N stated, few units and edge
points marked, stochastic strategies over seeds."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from metrics.experiment import experiment_from_dict, plan_jobs, run_experiment
from metrics.report import build_report, latex_table, markdown_table, summarise
from metrics.report.cells import Cell, seed_of
from metrics.report.summary import Column, MetricNote, Summary, read_frames
from metrics.results import RANGE_KEYS, find_results
from metrics.stats import default_block_length, moving_block_bootstrap
from tests.metrics.test_experiment import _doc


@pytest.fixture(scope="module")
def forty_frames(shipped_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("forty")
    doc = _doc(shipped_dir)
    doc["experiment"]["max_frames"] = 40
    run_experiment(experiment_from_dict(doc, source="t.toml", base_dir=tmp), tmp / "out",
                   rrd=False)
    return tmp / "out"


def _sums(result: Any) -> tuple[np.ndarray, np.ndarray]:
    import polars as pl

    df = read_frames(result).filter(pl.col("metric") == "range")
    wide = df.pivot(on="key", index="frame", values="value").sort("frame")
    sums = np.stack([wide[k].fill_null(0.0).to_numpy() for k in RANGE_KEYS], axis=1)
    return sums, np.where(sums[:, 0] > 0, sums[:, 1] / np.maximum(sums[:, 0], 1), 0.0)


def test_range_intervals_are_moving_block_intervals_of_the_pooled_rmse(forty_frames: Path) -> None:
    results = {r.strategy: r for r in find_results(forty_frames)}
    summary = summarise(list(results.values()), resamples=300)
    sums = {s: _sums(r) for s, r in results.items()}
    # one block length for the table: the longest either strategy's per-frame error asks for
    b = max(default_block_length(series) for _, series in sums.values())
    for si, s in enumerate(summary.strategies):
        rows = np.concatenate([np.zeros((40, 2)), sums[s][0]], axis=1)
        expected = moving_block_bootstrap(
            {"indoor_test": rows}, block_length={"indoor_test": b}, n_resamples=300,
            statistic=lambda r: math.sqrt(r[:, 3].sum() / r[:, 2].sum()),
            seed=seed_of(0, si, 0))  # fmt: skip
        cell = summary.cells[(s, "range/rmse_m")]
        assert cell.value == pytest.approx(results[s].summary["range/rmse_m"], abs=1e-12)
        assert (cell.low, cell.high) == (expected.low, expected.high)
        assert cell.n == 40 // b and cell.method == f"{40 // b} blocks of {b} frames"
        assert cell.meaningful == (40 // b >= 5)
        assert cell.counts == {"frames": 40, "beams": int(sums[s][0][:, 0].sum()),
                               "recordings": 1}
    note = summary.notes["range"]
    assert note.method == f"moving-block bootstrap, {40 // b} blocks of {b} frames"
    md = markdown_table(summary)
    assert f"range: N = 40 frames, {int(sums['lidar'][0][:, 0].sum())} beams, 1 recording; " \
           f"intervals: moving-block bootstrap, {40 // b} blocks of {b} frames." in md
    # one final map per recording: no interval, and the table says why
    iou = summary.cells[("rule", "map/iou")]
    assert not iou.meaningful and math.isnan(iou.low) is False and iou.n == 1
    assert summary.notes["map"].counts == {"maps": 1, "recordings": 1}
    assert summary.notes["map"].method == "none (one value from one recording)"
    rule_row = next(line for line in md.splitlines() if line.startswith("| Rule |"))
    assert rule_row.rstrip(" |").endswith("‡")
    assert "‡ no interval: fewer than 5 independent units" in md


def test_few_frames_give_no_interval(shipped_dir: Path, tmp_path: Path) -> None:
    run_experiment(experiment_from_dict(_doc(shipped_dir), source="t.toml", base_dir=tmp_path),
                   tmp_path / "out", rrd=False)
    summary = summarise(find_results(tmp_path / "out"), resamples=50)
    cell = summary.cells[("rule", "range/rmse_m")]
    # 4 frames: under 11 frames is one block, one independent unit
    assert cell.n == 1 and not cell.meaningful
    assert "not a confidence interval: only 1 independent" in cell.note
    md = markdown_table(summary)
    row = next(line for line in md.splitlines() if line.startswith("| Rule |"))
    assert "[" not in row and "‡" in row
    tex = latex_table(summary)
    assert r"\textsuperscript{\ddag}" in tex and r"\ddag{} no interval" in tex


def _hand_summary(cell: Cell) -> Summary:
    col = Column(key="m/rmse_m", title="m", label="RMSE", unit="m", better="lower", metric="m",
                 kind="range")
    return Summary(scope="test", strategies=("a",), labels={"a": "A"}, columns=(col,),
                   cells={("a", "m/rmse_m"): cell}, confidence=0.95,
                   notes={"m": MetricNote(title="m", counts={"frames": 300, "beams": 14_700},
                                          method="moving-block bootstrap, 30 blocks of 10 "
                                                 "frames")})


def test_a_point_on_its_interval_edge_is_flagged() -> None:
    edge = Cell(value=0.4, low=0.391, high=0.4, n=30, meaningful=True,
                note="the point estimate lies on the interval's edge")
    md = markdown_table(_hand_summary(edge))
    assert "**0.400** [0.391, 0.400]§" in md
    assert "§ the point estimate lies on or outside its interval" in md
    assert "m: N = 300 frames, 14 700 beams; intervals: moving-block bootstrap" in md
    assert r"[0.391, 0.400]}\textsuperscript{\S}" in latex_table(_hand_summary(edge))
    inside = Cell(value=0.395, low=0.391, high=0.4, n=30)
    assert "§" not in markdown_table(_hand_summary(inside))


def test_seeds_are_planned_and_set_on_the_modules(shipped_dir: Path, tmp_path: Path) -> None:
    doc = _doc(shipped_dir, strategies=("lidar",))
    doc["pipeline"]["streams"]["camera"] = {"topic": "/camera/depth/points"}
    doc["strategies"]["lidar"]["seeds"] = [3, 5, 8]
    doc["strategies"]["lidar"]["modules"] = [
        {"name": "ground", "type": "ground_removal", "inputs": {"points": "camera"}}]
    config = experiment_from_dict(doc, source="t.toml", base_dir=tmp_path)
    jobs = plan_jobs(config)
    assert [j.seed for j in jobs] == [3, 5, 8] and all(j.seeded for j in jobs)
    assert [j.rrd for j in jobs] == [True, False, False]  # one run in the combined recording
    assert [next(m for m in j.pipeline["modules"] if m["name"] == "ground")["params"]["seed"]
            for j in jobs] == [3, 5, 8]
    assert len({j.config_sha256 for j in jobs}) == 3
    run_experiment(config, tmp_path / "out", rrd=False)
    results = find_results(tmp_path / "out")
    assert sorted(r.seed for r in results) == [3, 5, 8] and all(r.seeded for r in results)
    summary = summarise(results, resamples=20)
    cell = summary.cells[("lidar", "range/rmse_m")]
    # the scan does not go through the RANSAC: every seed scores the same
    assert cell.std == 0.0 and [k for k, _ in cell.seeds] == [3, 5, 8]
    assert cell.value == pytest.approx(results[0].summary["range/rmse_m"])
    assert "± 0.000" in markdown_table(summary)
    with pytest.raises(Exception, match="seeds: must be a number of runs or a list"):
        experiment_from_dict({**doc, "strategies": {"lidar": {**doc["strategies"]["lidar"],
                                                                "seeds": [1, 1]}}},
                             source="t.toml", base_dir=tmp_path)


@pytest.mark.slow
def test_a_stochastic_strategy_over_seeds(shared_dir: Path, tmp_path: Path) -> None:
    """RANSAC ground removal (4 iterations) before DBSCAN clusters on KITTI frame 000000: the
    seed changes the ground plane, so the clusters and their detection scores."""
    import polars as pl

    from replay.convert.kitti import kitti_to_mcap

    rec = tmp_path / "000000.mcap"
    kitti_to_mcap(root=shared_dir / "kitti" / "object" / "training", out_path=rec,
                  frames=["000000"])
    doc = {
        "experiment": {"name": "s", "recordings": [str(rec)], "bootstrap": {"resamples": 20}},
        "pipeline": {"driver": "points", "sync": {"policy": "nearest", "max_diff_ms": 50},
                     "streams": {"points": {"topic": "/lidar/points"},
                                 "info": {"topic": "/camera/camera_info"}},
                     "tf": {"topics": ["/tf_static", "/tf"]}},
        "ground_truth": {"truth": "/ground_truth/detections_3d"},
        "metrics": {"det": {"kind": "detection", "pred": "boxes", "truth": "truth",
                            "similarity": "center", "threshold": 2.0, "class_aware": False}},
        "outputs": {"boxes": "clusters.boxes"},
        "strategies": {"ransac": {"seeds": 4, "short": "RANSAC", "modules": [
            {"name": "ground", "type": "ground_removal", "inputs": {"points": "points"},
             "params": {"iterations": 4, "sample": 200, "max_tilt_deg": 40.0}},
            {"name": "clusters", "type": "clusters",
             "inputs": {"points": "ground.points", "camera_info": "info"},
             "params": {"fov_only": True, "voxel_m": 0.3}}]}},
    }
    run_experiment(experiment_from_dict(doc, source="s.toml", base_dir=tmp_path),
                   tmp_path / "out", rrd=False)
    rep = build_report([tmp_path / "out"], tmp_path / "report", resamples=20, figures=False)
    long = pl.read_csv(rep.out_dir / "long.csv").filter(pl.col("metric") == "det/FP")
    per_seed = dict(zip(long["seed"].to_list(), long["value"].to_list(), strict=True))
    assert sorted(per_seed) == [0, 1, 2, 3] and len(set(per_seed.values())) > 1
    summary = summarise(find_results(tmp_path / "out"), resamples=20)
    precision = summary.cells[("ransac", "det/precision")]
    assert precision.std is not None and precision.std > 0
    values = [v for _, v in precision.seeds]
    assert precision.value == pytest.approx(float(np.mean(values)))
    assert precision.std == pytest.approx(float(np.std(values, ddof=1)))
    seeds_md = (rep.out_dir / "seeds.md").read_text()
    assert seeds_md.count("| RANSAC |") == 0 and seeds_md.count("| ransac |") == 4
    assert "mean ± std" in seeds_md and "4 seeds" in rep.markdown_table


def test_tracking_cells_score_a_recording_drawn_k_times_as_k_recordings() -> None:
    """A cluster bootstrap draws whole recordings (some twice): a recording drawn k times counts
    as k recordings (its ID switches k times, as its false positives), each evaluated once
    (Pool.parts); the statistic equals a fresh evaluation of the same rows."""
    from metrics.report.data import Pool, TrackingData
    from metrics.tracking import combine_results, evaluate_sequence, sequence_from_frames

    rng = np.random.default_rng(3)

    def seq(n: int) -> Any:
        gt = [np.arange(2, dtype=np.int64) for _ in range(n)]
        pred = [np.array([0, 1 + (t > n // 2)], dtype=np.int64) for t in range(n)]
        sim = [np.clip(np.eye(2) * 0.9 + rng.normal(0, 0.05, (2, 2)), 0, 1) for _ in range(n)]
        return sequence_from_frames(gt_ids=gt, pred_ids=pred, similarity=sim)

    seqs = [seq(8), seq(6)]
    pool = Pool()
    rows = []
    for k, q in enumerate(seqs):
        pool.payload[(0, k)] = {"all": q}
        t = np.arange(q.num_frames, dtype=np.float64)
        rows.append(np.stack([np.zeros_like(t), np.full_like(t, k), t], axis=1))
    params = {"core_threshold": 0.5}
    stat = TrackingData().statistic("MOTA", pool, params)
    twice = np.concatenate([rows[0], rows[0], rows[1]])  # recording 0 drawn twice
    got = stat(twice)
    assert len(pool.parts) == 2  # recordings 0 and 1, each evaluated once
    one, other = evaluate_sequence(seqs[0]), evaluate_sequence(seqs[1])
    want = combine_results([one, one, other]).summary()
    assert got == pytest.approx(float(want["MOTA"]))
    idsw = TrackingData().statistic("IDSW", Pool(payload=dict(pool.payload)), params)(twice)
    assert one.summary()["IDSW"] > 0
    assert idsw == 2 * one.summary()["IDSW"] + other.summary()["IDSW"]
    assert TrackingData().statistic("MOTA", Pool(payload=dict(pool.payload)), params)(twice) == got
    block = stat(rows[1][:3])  # a block of frames: scored as those frames, not kept
    assert len(pool.parts) == 2
    part = sequence_from_frames(gt_ids=seqs[1].gt_ids[:3], pred_ids=seqs[1].pred_ids[:3],
                                similarity=seqs[1].similarity[:3])
    assert block == pytest.approx(float(evaluate_sequence(part).summary()["MOTA"]))
