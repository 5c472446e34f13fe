"""A table cell's interval, block lengths, and a paired comparison, from the kinds' rows.

Per-frame metrics are resampled in **moving blocks** within each recording (blocks of ``b``
consecutive frames; ``b`` by Politis & White from the per-frame series, the longest any
strategy's series asks for, so every strategy and every paired comparison of a table uses the
same blocks), or, with at least :data:`~metrics.stats.MIN_UNITS` recordings, by resampling
whole recordings (cluster bootstrap). A metric with one value per recording is always resampled
by recording. Fewer than five independent units: the cell says so and shows no interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from metrics.report.data import Statistic
from metrics.stats import (
    MIN_UNITS,
    BlockInterval,
    PairedComparison,
    cluster_bootstrap,
    default_block_length,
    moving_block_bootstrap,
    paired_sequences,
)

__all__ = ["Cell", "block_lengths", "interval_cell", "paired_cell", "seed_of"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class Cell:
    """One summary value (display units): the point estimate and its bootstrap interval."""

    value: float
    low: float
    high: float
    n: int
    """Independent units of the interval (blocks, recordings), or seeds."""
    meaningful: bool = True
    """``False``: too few units for an interval (it is not shown)."""
    note: str = ""
    """Why the interval is not shown or should be read with care."""
    method: str = ""
    """The resampling unit in words (``31 blocks of 10 frames``, ``6 recordings``)."""
    counts: Mapping[str, int] = field(default_factory=dict)
    """N: frames, beams, objects, recordings …"""
    std: float | None = None
    """Over seeds: the sample standard deviation."""
    seeds: tuple[tuple[int, float], ...] = ()
    """Over seeds: each seed's value."""

    @property
    def on_edge(self) -> bool:
        return "edge" in self.note or "outside" in self.note

    @property
    def partial(self) -> bool:
        """Some resamples drew no unit the statistic is defined on (left out of the interval)."""
        return "left out of the interval" in self.note

    def scaled(self, k: float) -> Cell:
        return Cell(value=self.value * k, low=self.low * k, high=self.high * k, n=self.n,
                    meaningful=self.meaningful, note=self.note, method=self.method,
                    counts=self.counts, std=None if self.std is None else self.std * k,
                    seeds=tuple((s, v * k) for s, v in self.seeds))  # fmt: skip


NAN_CELL = Cell(value=math.nan, low=math.nan, high=math.nan, n=0, meaningful=False)


def seed_of(*parts: int) -> int:
    """A stable integer seed from a tuple (one per strategy and metric: every statistic of a
    metric sees the same resamples)."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0])


def block_lengths(series: Mapping[str, Sequence[F64]]) -> dict[str, int]:
    """Per recording, the longest default block length of its strategies' series."""
    out = {}
    for rec, items in series.items():
        lengths = [default_block_length(s) for s in items if s.size]
        out[rec] = max(lengths) if lengths else 1
    return out


def _cell(point: float, bi: BlockInterval, counts: Mapping[str, int]) -> Cell:
    return Cell(value=point, low=bi.low, high=bi.high, n=bi.n_units, meaningful=bi.meaningful,
                note=bi.note, method=bi.unit, counts=counts)  # fmt: skip


def interval_cell(rows: Mapping[str, F64], statistic: Statistic, *, per_frame: bool,
                  lengths: Mapping[str, int], counts: Mapping[str, int], resamples: int,
                  confidence: float, seed: int) -> Cell:
    """The point over all rows and the interval by the table's unit."""
    rows = {k: v for k, v in rows.items() if v.shape[0]}
    if not rows:
        return NAN_CELL
    point = statistic(np.concatenate(list(rows.values())))
    if not math.isfinite(point):
        return Cell(value=point, low=math.nan, high=math.nan, n=0, meaningful=False,
                    counts=counts)  # fmt: skip
    if not per_frame or len(rows) >= MIN_UNITS:
        bi = cluster_bootstrap(rows, statistic=statistic, n_resamples=resamples,
                               confidence=confidence, seed=seed)  # fmt: skip
        return _cell(point, bi, counts)
    bi = moving_block_bootstrap(rows, statistic=statistic, block_length=dict(lengths),
                                n_resamples=resamples, confidence=confidence, seed=seed)
    return _cell(point, bi, counts)


def paired_cell(a: Mapping[str, F64], b: Mapping[str, F64], statistic: Statistic, *,
                per_frame: bool, lengths: Mapping[str, int], resamples: int,
                confidence: float, seed: int) -> PairedComparison | None:
    """``b − a`` on the frames both have (rows paired by position after the caller aligned
    them), or ``None`` where there is nothing to pair."""
    names = sorted(k for k in a if k in b and a[k].shape[0] and a[k].shape == b[k].shape)
    if not names:
        return None
    aa, bb = {k: a[k] for k in names}, {k: b[k] for k in names}
    if not per_frame:  # one value per recording: the recordings are the units
        if len(names) < 2:
            return None
        from metrics.stats import paired_comparison

        return paired_comparison(aa, bb, statistic=statistic, n_resamples=resamples,
                                 confidence=confidence, seed=seed)  # fmt: skip
    return paired_sequences(aa, bb, statistic=statistic, block_length={k: lengths[k]
                                                                       for k in names},
                            n_resamples=resamples, confidence=confidence, seed=seed)
