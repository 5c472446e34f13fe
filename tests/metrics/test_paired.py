"""Paired comparisons against the baseline strategy: the difference on the same frames, its
paired block interval, sign-flip p-values with Holm's correction, the matrix, the colours."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from metrics.errors import MetricsError
from metrics.experiment import ExperimentError, experiment_from_dict, run_experiment
from metrics.report import build_report, summarise
from metrics.report.cells import seed_of
from metrics.results import find_results
from metrics.stats import default_block_length, holm, paired_sequences
from tests.metrics.test_experiment import _doc
from tests.metrics.test_intervals import _sums


@pytest.fixture(scope="module")
def three(shipped_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("paired")
    doc = _doc(shipped_dir, strategies=("lidar", "rule", "rule_wide"))
    doc["experiment"]["max_frames"] = 60
    doc["report"] = {"baseline": "lidar", "primary": "range/rmse_m"}
    run_experiment(experiment_from_dict(doc, source="t.toml", base_dir=tmp), tmp / "out",
                   rrd=False)
    return tmp / "out"


def test_differences_are_paired_on_the_same_frames(three: Path) -> None:
    results = {r.strategy: r for r in find_results(three)}
    summary = summarise(list(results.values()), resamples=300, baseline="lidar",
                        primary="range/rmse_m", matrix=True)
    sums = {s: _sums(r) for s, r in results.items()}
    b = max(default_block_length(series) for _, series in sums.values())

    def rmse(r: np.ndarray) -> float:
        return math.sqrt(r[:, 3].sum() / r[:, 2].sum())

    rows = {s: {"indoor_test": np.concatenate([np.zeros((60, 2)), v[0]], axis=1)}
            for s, v in sums.items()}
    raw = {}
    for si, s in enumerate(summary.strategies):
        if s == "lidar":
            continue
        p = summary.paired[(s, "range/rmse_m")]
        assert p.difference == pytest.approx(results[s].summary["range/rmse_m"]
                                             - results["lidar"].summary["range/rmse_m"],
                                             abs=1e-12)
        expected = paired_sequences(rows["lidar"], rows[s], statistic=rmse,
                                    block_length={"indoor_test": b}, n_resamples=300,
                                    seed=seed_of(seed_of(0, 0, 1), si, 7))  # fmt: skip
        assert (p.low, p.high) == (expected.difference.low, expected.difference.high)
        assert p.p_value == expected.p_value and p.units == 60 // b
        raw[s] = p.p_value
    adjusted = holm(raw)
    for s, q in adjusted.items():
        assert summary.paired[(s, "range/rmse_m")].p_holm == q
    # the matrix is antisymmetric, its baseline column the paired differences
    for (a, c), p in summary.matrix.items():
        assert summary.matrix[(c, a)].difference == pytest.approx(-p.difference)
    assert summary.matrix[("rule", "lidar")].difference == pytest.approx(
        summary.paired[("rule", "range/rmse_m")].difference)
    assert len(summary.matrix) == 6
    # one final map per recording: nothing to pair on one recording
    assert ("rule", "map/iou") not in summary.paired


def test_tables_carry_a_significance_column(three: Path, tmp_path: Path) -> None:
    rep = build_report([three], tmp_path / "r", resamples=100)
    md = rep.markdown_table
    head = md.splitlines()[0]
    assert head.endswith("| Δ RMSE vs LiDAR only |")
    assert "| *baseline* |" in md.splitlines()[2]
    rule = next(line for line in md.splitlines() if line.startswith("| Rule |"))
    assert ", p = " in rule.rsplit("|", 2)[-2] or ", p < " in rule.rsplit("|", 2)[-2]
    assert "Holm-adjusted over the 2 strategies compared with LiDAR only" in md
    tex = (rep.out_dir / "summary.tex").read_text()
    assert r"$\Delta$ RMSE vs LiDAR only" in tex and tex.isascii()
    paired = (rep.out_dir / "paired.md").read_text()
    assert paired.count("(Holm ") == 2 * 3  # two strategies × three range statistics
    assert (rep.out_dir / "figures" / "paired.png").read_bytes()[:4] == b"\x89PNG"
    assert "![paired](figures/paired.png)" in (rep.out_dir / "report.md").read_text()
    # another baseline from the command line
    again = build_report([three], tmp_path / "r2", resamples=50, figures=False, against="rule")
    assert again.markdown_table.splitlines()[0].endswith("| Δ RMSE vs Rule |")
    with pytest.raises(MetricsError, match="baseline strategy 'nope' has no results"):
        build_report([three], tmp_path / "r3", resamples=50, figures=False, against="nope")


def test_report_options_are_checked(shipped_dir: Path, tmp_path: Path) -> None:
    doc = _doc(shipped_dir)
    for report, match in (({"baseline": "radar"}, r"report\.baseline: 'radar' is not a "
                                                   r"strategy \(lidar, rule\)"),
                          ({"primary": "range/rsme_m"}, r"report\.primary: 'range/rsme_m' is "
                                                        "not a column"),
                          ({"compact": "range/rmse_m"}, r"report\.compact: must be a list"),
                          ({"label": "a b"}, r"report\.label: letters, digits"),
                          ({"colour": 1}, r"report\.colour: unknown key")):
        with pytest.raises(ExperimentError, match=match):
            experiment_from_dict({**doc, "report": report}, source="t.toml", base_dir=tmp_path)


def test_strategy_colours_are_the_same_in_figures_and_blueprint() -> None:
    import rerun as rr

    from metrics.report.figures import _colors
    from replay.palette import strategy_rgb
    from replay.rerun_sink.blueprints import strategy_blueprint

    names = ["lidar", "rule", "net"]
    colors = {s: strategy_rgb(i) for i, s in enumerate(names)}
    bp = strategy_blueprint(strategies=names, error_series=["errors/range/rmse_m"],
                            colors=colors)
    plot = bp.root_container.contents[1].contents[0]  # type: ignore[union-attr]
    figure = _colors(names)
    for s in names:
        override = plot.visualizer_overrides[f"/strategies/{s}/errors/range/rmse_m"]
        assert isinstance(override, rr.SeriesLines)
        rgb = tuple(round(255 * v) for v in figure[s])
        assert rgb == colors[s]
        packed = int(override.colors.as_arrow_array()[0].as_py())  # type: ignore[union-attr]
        assert packed == (rgb[0] << 24 | rgb[1] << 16 | rgb[2] << 8 | 255)
