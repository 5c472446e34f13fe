"""Honest statistics for per-frame metrics: block and cluster bootstrap intervals that respect
the correlation of consecutive frames, paired comparisons of two strategies on the same frames,
Holm's correction over many comparisons, and mean ± std over seeds.

Consecutive scans of one run are strongly correlated, so resampling single frames (the i.i.d.
bootstrap) makes intervals too narrow. Two resampling units are offered:

* **moving-block bootstrap** (Künsch 1989) within one sequence: ``ceil(n / b)`` blocks of ``b``
  consecutive frames, started uniformly at random, are joined and cut to ``n`` frames;
* **cluster bootstrap** over sequences (recordings): whole sequences are drawn with replacement.

The **default block length** ``b`` (:func:`default_block_length`) is Politis & White's (2004)
automatic choice for the circular / moving-block bootstrap with the 2009 correction,
``b = (2 G² / D)^(1/3) n^(1/3)`` from the data's own autocovariances under a flat-top window,
capped at ``min(3 sqrt(n), n / 3)`` and rounded up (computed as ``arch`` computes it), so a
strongly correlated series gets long blocks and white noise blocks of about one frame. Fewer
than 11 frames make one block. The number of *independent units* is then ``n // b`` blocks, or
the number of sequences.

**Guard**: with fewer than :data:`MIN_UNITS` (5) independent units an interval is marked not
meaningful (``meaningful=False`` and a ``note`` saying why); a point estimate on or outside its
own interval is flagged too (``note``), as happens for maxima and with few units.

Intervals are percentile intervals with the bootstrap standard error, as in
:mod:`metrics.bootstrap` (whose :class:`~metrics.bootstrap.ConfidenceInterval` they carry).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import product
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from metrics.bootstrap import ConfidenceInterval, _check, _interval
from metrics.errors import MetricsError

__all__ = [
    "MIN_UNITS",
    "BlockInterval",
    "PairedComparison",
    "SeedSummary",
    "bootstrap_interval",
    "cluster_bootstrap",
    "compare_to_baseline",
    "default_block_length",
    "holm",
    "moving_block_bootstrap",
    "paired_comparison",
    "paired_sequences",
    "politis_white_block_length",
    "rmse",
    "seed_summary",
    "sign_flip_test",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Statistic = Callable[[F64], float]
MIN_UNITS = 5
_EXACT_MAX_UNITS = 16  # sign-flip tests enumerate all 2^n flips up to this many units


def _mean(x: F64) -> float:
    return float(np.mean(x))


def rmse(errors: F64) -> float:
    """``sqrt(mean(e²))``: the statistic to bootstrap for per-frame errors (APE, range)."""
    return float(np.sqrt(np.mean(np.square(errors))))


# -- block length and resampling ------------------------------------------------------------


def politis_white_block_length(values: npt.ArrayLike) -> float:
    """Politis & White's (2004) optimal block length for the circular / moving-block bootstrap,
    with Patton, Politis & White's (2009) correction, computed as ``arch`` 9.0 computes it
    (``arch.bootstrap.optimal_block_length``, column ``circular``): a real number ≥ 0."""
    x = np.asarray(values, dtype=np.float64)
    x = x.reshape(x.shape[0], -1).mean(axis=1) if x.ndim > 1 else x
    n = x.size
    if n < 2:
        raise MetricsError(f"a block length needs at least 2 values, got {n}")
    eps = x - x.mean()
    b_max = math.ceil(min(3 * math.sqrt(n), n / 3))
    kn = max(5, int(math.log10(n)))
    m_max = min(math.ceil(math.sqrt(n)) + kn, n - 2)
    cv = 2 * math.sqrt(math.log10(n) / n)
    acv = np.zeros(m_max + 1)
    abs_acorr = np.zeros(m_max + 1)
    opt_m: int | None = None
    for i in range(m_max + 1):
        v1 = float(eps[i + 1 :] @ eps[i + 1 :])
        v2 = float(eps[: n - i - 1] @ eps[: n - i - 1])
        cross = float(eps[i:] @ eps[: n - i])
        acv[i] = cross / n
        abs_acorr[i] = abs(cross) / math.sqrt(v1 * v2) if v1 * v2 > 0 else 0.0
        if opt_m is None and i >= kn and np.all(abs_acorr[i - kn : i] < cv):
            opt_m = i - kn
    m = min(2 * max(opt_m, 1) if opt_m is not None else m_max, m_max)
    g, lr_acv = 0.0, float(acv[0])
    for k in range(1, m + 1):
        lam = 1.0 if k / m <= 0.5 else 2.0 * (1.0 - k / m)
        g += 2 * lam * k * float(acv[k])
        lr_acv += 2 * lam * float(acv[k])
    if lr_acv <= 0.0:
        return 1.0
    b = ((2 * g * g) / (4.0 / 3.0 * lr_acv * lr_acv)) ** (1.0 / 3.0) * n ** (1.0 / 3.0)
    return float(min(b, b_max))


def default_block_length(values: npt.ArrayLike) -> int:
    """The default block length: :func:`politis_white_block_length` rounded up, at least 1
    frame (and ``n`` for fewer than 11 frames, where no rule applies: one block)."""
    x = np.asarray(values, dtype=np.float64)
    n = x.shape[0] if x.ndim else 0
    if n == 0:
        raise MetricsError("no values to choose a block length for")
    if n < 11:
        return n
    return max(1, math.ceil(politis_white_block_length(x)))


def _block_indices(n: int, b: int, rng: np.random.Generator, n_resamples: int) -> I64:
    """``(B, n)`` indices of moving-block resamples."""
    k = math.ceil(n / b)
    starts = rng.integers(0, n - b + 1, (n_resamples, k))
    idx = (starts[:, :, None] + np.arange(b)[None, None, :]).reshape(n_resamples, k * b)
    return idx[:, :n].astype(np.int64)


@dataclass(frozen=True, slots=True, kw_only=True)
class BlockInterval:
    """A bootstrap interval with what it rests on."""

    interval: ConfidenceInterval
    method: Literal["moving-block", "cluster"]
    block_length: int | None
    """Frames per block (moving-block; the longest when sequences differ), ``None`` for the
    cluster bootstrap."""
    n: int
    """Frames (all sequences together)."""
    n_units: int
    """Independent units: ``n // block_length`` blocks, or the number of sequences."""
    meaningful: bool
    note: str
    """Empty, or why the interval should not be read as one (few units, point on the edge)."""
    block_lengths: tuple[int, ...] = ()
    """Moving-block: the block length used in each sequence."""

    @property
    def value(self) -> float:
        return self.interval.value

    @property
    def low(self) -> float:
        return self.interval.low

    @property
    def high(self) -> float:
        return self.interval.high

    @property
    def unit(self) -> str:
        if self.method == "cluster":
            return f"{self.n_units} sequences"
        if len(set(self.block_lengths)) > 1:
            lo, hi = min(self.block_lengths), max(self.block_lengths)
            return (
                f"{self.n_units} blocks of {lo}–{hi} frames in {len(self.block_lengths)} sequences"
            )
        return f"{self.n_units} blocks of {self.block_length} frames"

    def __str__(self) -> str:
        ci = self.interval
        text = f"{ci.value:.4f} [{ci.low:.4f}, {ci.high:.4f}] ({self.unit})"
        return text if not self.note else f"{text} — {self.note}"

    def as_dict(self) -> dict[str, Any]:
        ci = self.interval
        return {"value": ci.value, "std": ci.std, "low": ci.low, "high": ci.high,
                "confidence": ci.confidence, "resamples": ci.n_resamples,
                "undefined_resamples": ci.n_undefined, "method": self.method,
                "block_length": self.block_length, "block_lengths": list(self.block_lengths),
                "n": self.n, "n_units": self.n_units,
                "meaningful": self.meaningful, "note": self.note}  # fmt: skip


def _guard(ci: ConfidenceInterval, n_units: int, unit_name: str) -> tuple[bool, str]:
    notes = []
    meaningful = n_units >= MIN_UNITS
    if not meaningful:
        notes.append(
            f"not a confidence interval: only {n_units} independent {unit_name} (need at least "
            f"{MIN_UNITS}); the resamples can only recombine these"
        )
    if ci.n_undefined:
        notes.append(
            f"{ci.n_undefined} of {ci.n_resamples} resamples drew no unit the statistic is "
            "defined on and are left out of the interval"
            if ci.n_undefined < ci.n_resamples else "undefined in every resample"
        )
    span = ci.high - ci.low
    tol = 1e-12 * max(1.0, abs(ci.value))
    if ci.n_undefined == ci.n_resamples:
        pass
    elif not ci.low - tol <= ci.value <= ci.high + tol:
        notes.append("the point estimate lies outside its interval")
    elif span > tol and (ci.value - ci.low <= tol or ci.high - ci.value <= tol):
        notes.append("the point estimate lies on the interval's edge")
    return meaningful, "; ".join(notes)


def moving_block_bootstrap(
    values: npt.ArrayLike | Mapping[str, npt.ArrayLike],
    *,
    statistic: Statistic = _mean,
    block_length: int | Mapping[str, int] | None = None,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> BlockInterval:
    """Interval of ``statistic`` over per-frame ``values`` in time order: ``(T,)`` or ``(T, k)``
    rows (e.g. ``[tp, fp, fn]`` counts for a ratio) of one sequence, or a mapping of sequences,
    each resampled in its own blocks (blocks never cross a sequence's end) and joined.
    ``block_length`` may name one per sequence (a mapping with the same names)."""
    _check(n_resamples, confidence)
    named = dict(values) if isinstance(values, Mapping) else {"": values}
    seqs = [np.asarray(v, dtype=np.float64) for v in named.values()]
    if not seqs or any(x.ndim == 0 or x.shape[0] == 0 for x in seqs):
        raise MetricsError("no frames to bootstrap")
    lengths = []
    for name, x in zip(named, seqs, strict=True):
        given = block_length.get(name) if isinstance(block_length, Mapping) else block_length
        b = default_block_length(x) if given is None else int(given)
        if not 1 <= b <= x.shape[0]:
            where = f"sequence {name}: " if name else ""
            raise MetricsError(
                f"{where}block length must be in 1..{x.shape[0]} frames, got {block_length}"
            )
        lengths.append(b)
    rng = np.random.default_rng(seed)
    offsets = np.cumsum([0] + [x.shape[0] for x in seqs[:-1]])
    idx = np.concatenate(
        [o + _block_indices(x.shape[0], b, rng, n_resamples)
         for o, x, b in zip(offsets, seqs, lengths, strict=True)], axis=1,
    )  # fmt: skip
    data = np.concatenate(seqs)
    samples = np.array([statistic(data[i]) for i in idx], dtype=np.float64)
    ci = _interval(statistic(data), samples, confidence)
    units = sum(x.shape[0] // b for x, b in zip(seqs, lengths, strict=True))
    what = f"blocks of {lengths[0]} frames" if len(set(lengths)) == 1 else "blocks"
    meaningful, note = _guard(ci, units, what)
    return BlockInterval(interval=ci, method="moving-block", block_length=max(lengths),
                         n=int(data.shape[0]), n_units=units, meaningful=meaningful, note=note,
                         block_lengths=tuple(lengths))  # fmt: skip


def bootstrap_interval(
    values: npt.ArrayLike | Mapping[str, npt.ArrayLike],
    *,
    statistic: Statistic = _mean,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> BlockInterval:
    """The default interval of a per-frame metric: over sequences (cluster bootstrap) when a
    mapping holds at least :data:`MIN_UNITS` of them, else moving blocks within each sequence
    (block length by :func:`default_block_length`)."""
    if isinstance(values, Mapping) and len(values) >= MIN_UNITS:
        return cluster_bootstrap(values, statistic=statistic, n_resamples=n_resamples,
                                 confidence=confidence, seed=seed)  # fmt: skip
    return moving_block_bootstrap(values, statistic=statistic, n_resamples=n_resamples,
                                  confidence=confidence, seed=seed)  # fmt: skip


def _sequences(groups: Mapping[str, npt.ArrayLike] | Sequence[npt.ArrayLike]) -> list[F64]:
    items = list(groups.values()) if isinstance(groups, Mapping) else list(groups)
    seqs = [np.asarray(g, dtype=np.float64) for g in items]
    if not seqs or any(s.ndim == 0 or s.shape[0] == 0 for s in seqs):
        raise MetricsError("cluster bootstrap needs at least one sequence, none of them empty")
    return seqs


def cluster_bootstrap(
    groups: Mapping[str, npt.ArrayLike] | Sequence[npt.ArrayLike],
    *,
    statistic: Statistic = _mean,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> BlockInterval:
    """Interval of ``statistic`` over the frames of all sequences, resampling whole sequences."""
    _check(n_resamples, confidence)
    seqs = _sequences(groups)
    rng = np.random.default_rng(seed)
    k = len(seqs)
    samples = np.array(
        [statistic(np.concatenate([seqs[i] for i in rng.integers(0, k, k)]))
         for _ in range(n_resamples)], dtype=np.float64,
    )  # fmt: skip
    ci = _interval(statistic(np.concatenate(seqs)), samples, confidence)
    meaningful, note = _guard(ci, k, "sequences")
    return BlockInterval(interval=ci, method="cluster", block_length=None,
                         n=sum(s.shape[0] for s in seqs), n_units=k, meaningful=meaningful,
                         note=note)  # fmt: skip


# -- paired comparisons ---------------------------------------------------------------------


def sign_flip_test(
    differences: npt.ArrayLike, *, n_resamples: int = 10_000, seed: int = 0
) -> float:
    """Two-sided p-value of "the mean paired difference is 0" by flipping signs of the
    independent units' differences: exact over all ``2^n`` flips up to 16 units, else
    ``(1 + #{|mean*| >= |mean|}) / (1 + n_resamples)`` random flips."""
    d = np.asarray(differences, dtype=np.float64).ravel()
    if d.size == 0:
        raise MetricsError("no differences to test")
    observed = abs(float(d.mean()))
    tol = 1e-12 * max(1.0, observed)
    if d.size <= _EXACT_MAX_UNITS:
        signs = np.array(list(product((1.0, -1.0), repeat=d.size)))
        stats = np.abs(signs @ d) / d.size
        return float(np.mean(stats >= observed - tol))
    rng = np.random.default_rng(seed)
    signs = rng.choice((-1.0, 1.0), size=(n_resamples, d.size))
    stats = np.abs(signs @ d) / d.size
    return float((1 + np.count_nonzero(stats >= observed - tol)) / (1 + n_resamples))


@dataclass(frozen=True, slots=True, kw_only=True)
class PairedComparison:
    """``statistic(b) − statistic(a)`` on the same frames, with its interval and a p-value.

    The p-value tests the units' differences (sequences, or non-overlapping blocks' mean
    differences), so that correlated frames do not count as independent evidence.
    """

    difference: BlockInterval
    p_value: float
    test: Literal["sign-flip", "wilcoxon"]
    unit_differences: F64
    p_holm: float | None = None
    """Holm-adjusted p-value, set by :func:`compare_to_baseline`."""

    @property
    def meaningful(self) -> bool:
        return self.difference.meaningful

    def as_dict(self) -> dict[str, Any]:
        return {**self.difference.as_dict(), "p_value": self.p_value, "test": self.test,
                "p_holm": self.p_holm, "units": int(self.unit_differences.size)}  # fmt: skip


def _unit_differences(a: F64, b: F64, b_len: int, statistic: Statistic) -> F64:
    k = a.shape[0] // b_len
    return np.array(
        [statistic(b[i * b_len : (i + 1) * b_len]) - statistic(a[i * b_len : (i + 1) * b_len])
         for i in range(k)], dtype=np.float64,
    )  # fmt: skip


def _p_value(d: F64, test: str, seed: int) -> float:
    if test == "sign-flip":
        return sign_flip_test(d, seed=seed)
    if test == "wilcoxon":
        from scipy.stats import wilcoxon

        if not np.any(d != 0):
            return 1.0
        return float(wilcoxon(d).pvalue)
    raise MetricsError(f"unknown test {test!r} (sign-flip or wilcoxon)")


def paired_comparison(
    a: npt.ArrayLike | Mapping[str, npt.ArrayLike],
    b: npt.ArrayLike | Mapping[str, npt.ArrayLike],
    *,
    statistic: Statistic = _mean,
    block_length: int | None = None,
    test: Literal["sign-flip", "wilcoxon"] = "sign-flip",
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> PairedComparison:
    """Strategy ``b`` against ``a`` on the same frames (per-frame values, aligned).

    Arrays: one sequence, paired moving-block bootstrap (the same blocks for both) and the
    test on non-overlapping blocks. Mappings of sequence name to per-frame values (the same
    names and lengths): cluster bootstrap and the test on per-sequence differences.
    """
    _check(n_resamples, confidence)
    if isinstance(a, Mapping) or isinstance(b, Mapping):
        if not (isinstance(a, Mapping) and isinstance(b, Mapping)) or set(a) != set(b):
            raise MetricsError("paired sequences: give both as mappings with the same names")
        names = sorted(a)
        pairs = [(np.asarray(a[k], np.float64), np.asarray(b[k], np.float64)) for k in names]
        for k, (x, y) in zip(names, pairs, strict=True):
            if x.shape != y.shape:
                raise MetricsError(f"sequence {k}: {x.shape[0]} frames against {y.shape[0]}")
        stacked = [np.stack([x, y], axis=1) for x, y in pairs]
        diff = cluster_bootstrap(
            stacked, statistic=lambda s: statistic(s[:, 1]) - statistic(s[:, 0]),
            n_resamples=n_resamples, confidence=confidence, seed=seed,
        )  # fmt: skip
        units = np.array([statistic(y) - statistic(x) for x, y in pairs], dtype=np.float64)
    else:
        x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
        if x.shape != y.shape or x.ndim != 1:
            raise MetricsError(f"paired values must be equal-length 1-D, got {x.shape}, {y.shape}")
        bl = default_block_length(y - x) if block_length is None else block_length
        diff = moving_block_bootstrap(
            np.stack([x, y], axis=1), statistic=lambda s: statistic(s[:, 1]) - statistic(s[:, 0]),
            block_length=bl, n_resamples=n_resamples, confidence=confidence, seed=seed,
        )  # fmt: skip
        units = _unit_differences(x, y, bl, statistic)
    return PairedComparison(difference=diff, p_value=_p_value(units, test, seed), test=test,
                            unit_differences=units)  # fmt: skip


def paired_sequences(
    a: Mapping[str, npt.ArrayLike],
    b: Mapping[str, npt.ArrayLike],
    *,
    statistic: Statistic = _mean,
    block_length: int | Mapping[str, int] | None = None,
    test: Literal["sign-flip", "wilcoxon"] = "sign-flip",
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> PairedComparison:
    """Strategy ``b`` against ``a`` on the same sequences, as :func:`bootstrap_interval` picks
    the unit: with at least :data:`MIN_UNITS` sequences the paired cluster bootstrap and the
    test on per-sequence differences (:func:`paired_comparison`); with fewer, the paired
    moving-block bootstrap within each sequence (the same blocks for both) and the test on the
    non-overlapping blocks' differences of every sequence. Values are ``(T,)`` or ``(T, k)``
    rows (the statistic sees the rows of all sequences joined)."""
    if set(a) != set(b) or not a:
        raise MetricsError("paired sequences: give both as mappings with the same names")
    names = sorted(a)
    xs = {k: np.asarray(a[k], np.float64) for k in names}
    ys = {k: np.asarray(b[k], np.float64) for k in names}
    for k in names:
        if xs[k].shape != ys[k].shape or xs[k].ndim == 0 or xs[k].shape[0] == 0:
            raise MetricsError(f"sequence {k}: {xs[k].shape} rows against {ys[k].shape}")
    if len(names) >= MIN_UNITS:
        return paired_comparison(xs, ys, statistic=statistic, test=test,
                                 n_resamples=n_resamples, confidence=confidence, seed=seed)
    lengths = {k: (default_block_length(ys[k] - xs[k]) if block_length is None
                   else int(block_length[k] if isinstance(block_length, Mapping)
                            else block_length)) for k in names}  # fmt: skip
    stacked = {k: np.stack([xs[k], ys[k]], axis=1) for k in names}
    diff = moving_block_bootstrap(
        stacked, statistic=lambda s: statistic(s[:, 1]) - statistic(s[:, 0]),
        block_length=lengths, n_resamples=n_resamples, confidence=confidence, seed=seed,
    )  # fmt: skip
    units = np.concatenate([_unit_differences(xs[k], ys[k], lengths[k], statistic)
                            for k in names])  # fmt: skip
    return PairedComparison(difference=diff, p_value=_p_value(units, test, seed), test=test,
                            unit_differences=units)  # fmt: skip


def holm(p_values: Mapping[str, float]) -> dict[str, float]:
    """Holm–Bonferroni adjusted p-values (step-down, monotone, capped at 1)."""
    items = sorted(p_values.items(), key=lambda kv: kv[1])
    m = len(items)
    out: dict[str, float] = {}
    running = 0.0
    for rank, (name, p) in enumerate(items):
        if not 0.0 <= p <= 1.0:
            raise MetricsError(f"{name}: p-value {p} is not in [0, 1]")
        running = max(running, min(1.0, (m - rank) * p))
        out[name] = running
    return {k: out[k] for k in p_values}


def compare_to_baseline(
    baseline: str,
    series: Mapping[str, npt.ArrayLike | Mapping[str, npt.ArrayLike]],
    **kwargs: Any,
) -> dict[str, PairedComparison]:
    """Every other strategy against ``baseline`` (:func:`paired_comparison`), p-values
    Holm-adjusted over the comparisons (``p_holm``)."""
    if baseline not in series:
        raise MetricsError(f"baseline {baseline!r} is not among {sorted(series)}")
    raw = {k: paired_comparison(series[baseline], v, **kwargs)
           for k, v in series.items() if k != baseline}  # fmt: skip
    adjusted = holm({k: c.p_value for k, c in raw.items()})
    return {k: PairedComparison(difference=c.difference, p_value=c.p_value, test=c.test,
                                unit_differences=c.unit_differences, p_holm=adjusted[k])
            for k, c in raw.items()}  # fmt: skip


# -- seeds ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class SeedSummary:
    """A metric over repeated runs of a stochastic strategy: mean ± sample std (ddof 1)."""

    mean: float
    std: float
    per_seed: dict[int, float]

    @property
    def n(self) -> int:
        return len(self.per_seed)

    def __str__(self) -> str:
        values = ", ".join(f"{v:.4g}" for v in self.per_seed.values())
        return f"{self.mean:.4f} ± {self.std:.4f} (n={self.n} seeds: {values})"


def seed_summary(values: Mapping[int, float]) -> SeedSummary:
    """Mean ± std over seeds (std ``nan`` for one seed), keeping each seed's value."""
    if not values:
        raise MetricsError("no seeds to summarise")
    v = np.array(list(values.values()), dtype=np.float64)
    std = float(np.std(v, ddof=1)) if v.size > 1 else float("nan")
    return SeedSummary(
        mean=float(v.mean()), std=std, per_seed={int(k): float(x) for k, x in values.items()}
    )
