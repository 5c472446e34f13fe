"""Block / cluster bootstrap, paired comparisons, Holm and seeds: hand-computed cases and
scipy.stats where it has the same test."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from metrics.errors import MetricsError
from metrics.stats import (
    MIN_UNITS,
    bootstrap_interval,
    cluster_bootstrap,
    compare_to_baseline,
    default_block_length,
    holm,
    moving_block_bootstrap,
    paired_comparison,
    politis_white_block_length,
    seed_summary,
    sign_flip_test,
)


def _ar1(n: int, phi: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = rng.normal(0, 1, n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - phi * phi)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


# arch 9.0.0's ``optimal_block_length(x)["circular"]`` on these series, produced in
# /work/scratch/traj with arch (and statsmodels, patsy) installed --no-deps there:
# (phi, n, seed) of ``_ar1`` (phi 0: ``default_rng(seed).normal(size=n)``) -> block length.
ARCH_CIRCULAR = {
    (0.0, 2000, 0): 0.9468269702152442,
    (0.0, 50, 1): 1.2137151627796556,
    (0.5, 2000, 0): 16.31302354586104,
    (0.5, 300, 1): 4.900961821674952,
    (0.9, 2000, 1): 60.99452181756697,
    (0.95, 1000, 1): 57.833800540677174,
    (0.7, 300, 9): 14.373324198022596,
    (0.99, 500, 3): 37.6571645730402,
    (0.3, 11, 4): 0.698791589076777,
}


def _series(phi: float, n: int, seed: int) -> np.ndarray:
    return _ar1(n, phi, seed) if phi else np.random.default_rng(seed).normal(size=n)


def test_block_length_equals_arch_politis_white() -> None:
    for (phi, n, seed), theirs in ARCH_CIRCULAR.items():
        x = _series(phi, n, seed)
        assert politis_white_block_length(x) == pytest.approx(theirs, abs=1e-9), (phi, n)
        assert default_block_length(x) == max(1, math.ceil(theirs))
    assert default_block_length(np.arange(7.0)) == 7  # under 11 frames: one block
    assert default_block_length(np.ones(30)) == 1  # constant: no correlation to span


def test_block_bootstrap_widens_to_the_true_spread_of_correlated_means() -> None:
    n, phi = 2000, 0.9
    x = _ar1(n, phi, 2)
    # Long-run standard error of the mean of an AR(1): sigma_e / (1 - phi) / sqrt(n).
    true_se = 1.0 / (1 - phi) / math.sqrt(n)
    iid = moving_block_bootstrap(x, block_length=1, n_resamples=400)
    block = moving_block_bootstrap(x, n_resamples=400)
    assert block.block_length is not None and block.block_length > 10
    assert block.interval.std == pytest.approx(true_se, rel=0.35)
    assert iid.interval.std < 0.5 * true_se  # frames as if independent: far too narrow
    assert block.meaningful and block.note == ""
    assert block.n_units == n // block.block_length


def test_block_length_one_is_the_iid_bootstrap_of_scipy() -> None:
    x = np.random.default_rng(3).exponential(size=300)
    ours = moving_block_bootstrap(x, block_length=1, n_resamples=2000, seed=1)
    theirs = sps.bootstrap((x,), np.mean, n_resamples=2000, method="percentile",
                           random_state=np.random.default_rng(1))  # fmt: skip
    assert ours.interval.std == pytest.approx(float(theirs.standard_error), rel=0.08)
    assert ours.low == pytest.approx(float(theirs.confidence_interval.low), abs=0.02)
    assert ours.high == pytest.approx(float(theirs.confidence_interval.high), abs=0.02)


def test_few_units_and_edge_points_are_flagged() -> None:
    two = cluster_bootstrap({"a": [0.30, 0.31, 0.32], "b": [0.40, 0.41]}, n_resamples=200)
    assert two.n_units == 2 and not two.meaningful
    assert "only 2 independent sequences (need at least 5)" in two.note
    # Two sequences: resamples are (a,a), (a,b), (b,a), (b,b) -> means 0.31, 0.35, 0.405.
    assert two.low >= 0.31 - 1e-12 and two.high <= 0.405 + 1e-12
    # A maximum's point estimate is the largest any resample can reach: on the edge.
    x = np.random.default_rng(4).normal(size=200)
    mx = moving_block_bootstrap(x, statistic=lambda v: float(np.max(v)), block_length=5)
    assert "on the interval's edge" in mx.note and mx.meaningful
    short = moving_block_bootstrap(np.arange(12.0), block_length=4)
    assert short.n_units == 3 and not short.meaningful
    assert "blocks of 4 frames" in str(short)
    many = cluster_bootstrap([np.full(3, float(k)) for k in range(MIN_UNITS)], n_resamples=300)
    assert many.meaningful and many.value == pytest.approx(2.0)


def test_ratio_statistics_resample_rows() -> None:
    # per-frame [tp, fp]: precision of the pooled counts, not a mean of ratios
    rows = np.array([[1, 0], [0, 1], [3, 1], [2, 2]] * 10, dtype=np.float64)

    def precision(r: np.ndarray) -> float:
        return float(r[:, 0].sum() / r.sum())

    ci = moving_block_bootstrap(rows, statistic=precision, block_length=4, n_resamples=200)
    assert ci.value == pytest.approx(6 / 10)
    assert ci.low < 0.6 < ci.high or ci.low == ci.high == 0.6


def test_resamples_where_a_ratio_is_undefined_are_counted_and_left_out() -> None:
    # Per-beam [squared error, is-glass] rows of 27 scenes, only 3 of which hold glass beams:
    # the glass RMSE is 0/0 in every resample that draws none of the three ((24/27)^27, 4 %).
    rng = np.random.default_rng(7)
    scenes = {f"s{k}": np.column_stack([rng.uniform(0, 4, 20), np.zeros(20)]) for k in range(24)}
    for k in range(3):
        glass = rng.uniform(0, 4, 20)
        scenes[f"g{k}"] = np.column_stack([glass, (np.arange(20) < 10).astype(float)])

    def glass_rmse(r: np.ndarray) -> float:
        n = r[:, 1].sum()
        return math.sqrt(float((r[:, 0] * r[:, 1]).sum() / n)) if n else math.nan

    ci = cluster_bootstrap(scenes, statistic=glass_rmse, n_resamples=400, seed=3)
    undefined = ci.interval.n_undefined
    assert undefined == pytest.approx(400 * (24 / 27) ** 27, rel=0.5)
    assert math.isfinite(ci.low) and math.isfinite(ci.high) and ci.low <= ci.value <= ci.high
    assert f"{undefined} of 400 resamples drew no unit" in ci.note
    assert "outside" not in ci.note and ci.as_dict()["undefined_resamples"] == undefined
    # Defined everywhere: nothing is counted or said.
    whole = cluster_bootstrap(scenes, statistic=lambda r: float(r[:, 0].mean()), n_resamples=100)
    assert whole.interval.n_undefined == 0 and "resamples" not in whole.note
    # Undefined everywhere: no interval, said once.
    none = cluster_bootstrap({k: v for k, v in scenes.items() if k.startswith("s")},
                             statistic=glass_rmse, n_resamples=50)
    assert none.interval.n_undefined == 50 and math.isnan(none.low)
    assert none.note == "undefined in every resample"


def test_sign_flip_test_equals_scipy_permutation_test() -> None:
    rng = np.random.default_rng(5)
    for n in (5, 9, 12):
        d = rng.normal(0.3, 1.0, n)
        theirs = sps.permutation_test((d,), np.mean, permutation_type="samples",
                                      alternative="two-sided", n_resamples=np.inf)  # fmt: skip
        assert sign_flip_test(d) == pytest.approx(theirs.pvalue, abs=1e-12)
    # All six differences positive: only the all-positive and all-negative flips are as
    # extreme, p = 2 / 2^6.
    assert sign_flip_test([1.0, 2.0, 0.5, 3.0, 1.5, 2.5]) == pytest.approx(2 / 64)
    big = rng.normal(0.0, 1.0, 40)
    theirs = sps.permutation_test((big,), np.mean, permutation_type="samples",
                                  n_resamples=20_000, random_state=1)  # fmt: skip
    assert sign_flip_test(big, n_resamples=20_000) == pytest.approx(theirs.pvalue, abs=0.02)


def test_paired_comparison_on_one_sequence() -> None:
    rng = np.random.default_rng(6)
    base = np.abs(_ar1(600, 0.8, 7)) + 1.0
    better = base - 0.2 + 0.05 * rng.normal(size=600)  # B has 0.2 less error, same frames
    c = paired_comparison(base, better, n_resamples=300)
    assert c.difference.value == pytest.approx(float(np.mean(better - base)))
    assert c.difference.high < 0 and c.p_value < 0.01
    assert c.unit_differences.size == 600 // c.difference.block_length  # type: ignore[operator]
    same = paired_comparison(base, base + 0.01 * rng.normal(size=600), test="wilcoxon")
    assert same.p_value > 0.05 and same.difference.low < 0 < same.difference.high


def test_paired_comparison_over_sequences_and_holm() -> None:
    rng = np.random.default_rng(8)
    a = {f"s{k}": rng.uniform(0.5, 1.0, 50) for k in range(6)}
    b = {k: v - 0.1 for k, v in a.items()}
    c = paired_comparison(a, b, n_resamples=300)
    assert c.difference.method == "cluster" and c.difference.n_units == 6
    np.testing.assert_allclose(c.unit_differences, -0.1)
    assert c.p_value == pytest.approx(2 / 64)  # six equal-sign sequences
    out = compare_to_baseline("a", {"a": a, "b": b, "c": {k: v + 0.0 for k, v in a.items()}})
    assert out["b"].p_holm == pytest.approx(min(1.0, 2 * 2 / 64))
    assert out["c"].p_holm == 1.0
    with pytest.raises(MetricsError, match="same names"):
        paired_comparison(a, {"s0": a["s0"]})


def test_holm_by_hand() -> None:
    # sorted 0.005, 0.01, 0.03, 0.04 -> x4, x3, x2, x1 = 0.02, 0.03, 0.06, 0.04 -> monotone
    adj = holm({"w": 0.01, "x": 0.04, "y": 0.03, "z": 0.005})
    assert adj == pytest.approx({"w": 0.03, "x": 0.06, "y": 0.06, "z": 0.02})
    assert holm({"only": 0.7}) == {"only": 0.7}
    assert holm({"a": 0.6, "b": 0.9}) == {"a": 1.0, "b": 1.0}
    with pytest.raises(MetricsError, match="not in"):
        holm({"a": 1.5})


def test_seed_summary() -> None:
    s = seed_summary({0: 0.30, 1: 0.34, 2: 0.32})
    assert s.mean == pytest.approx(0.32) and s.std == pytest.approx(0.02)
    assert str(s) == "0.3200 ± 0.0200 (n=3 seeds: 0.3, 0.34, 0.32)"
    assert math.isnan(seed_summary({7: 1.0}).std)


def test_bad_inputs() -> None:
    with pytest.raises(MetricsError, match=r"block length must be in 1\.\.3"):
        moving_block_bootstrap([1.0, 2.0, 3.0], block_length=4)
    with pytest.raises(MetricsError, match="no frames"):
        moving_block_bootstrap([])
    with pytest.raises(MetricsError, match="equal-length"):
        paired_comparison([1.0, 2.0], [1.0])


def test_blocks_stay_inside_their_sequence_and_the_default_unit() -> None:
    # Each resample keeps 50 frames of each sequence, so a mean of zeros and ones is exactly
    # 0.5 every time: blocks never cross from one sequence into the other.
    two = {"zeros": np.zeros(50), "ones": np.ones(50)}
    ci = moving_block_bootstrap(two, block_length=10, n_resamples=100)
    assert ci.low == ci.high == ci.value == 0.5
    assert ci.n_units == 10 and ci.block_lengths == (10, 10)
    rng = np.random.default_rng(9)
    data = {f"run{k}": _ar1(200, 0.8, k) + rng.normal() for k in range(2)}
    auto = bootstrap_interval(data, n_resamples=200)
    assert auto.method == "moving-block" and len(auto.block_lengths) == 2
    assert auto.n_units == sum(200 // b for b in auto.block_lengths)
    data.update({f"run{k}": _ar1(200, 0.8, k) for k in range(2, MIN_UNITS)})
    assert bootstrap_interval(data, n_resamples=200).method == "cluster"
    with pytest.raises(MetricsError, match=r"sequence b: block length must be in 1\.\.3"):
        moving_block_bootstrap({"a": np.arange(9.0), "b": np.arange(3.0)}, block_length=4)
