"""Paired comparisons: each strategy against the baseline strategy on the same frames.

For one statistic, strategy ``B`` against baseline ``A`` is ``stat(B) − stat(A)`` on the frames
both have (paired by frame index within each recording), with a **paired** bootstrap interval
(the same blocks, or the same recordings, for both) and a two-sided p-value of "no difference"
from a sign-flip test on the independent units' differences (non-overlapping blocks of the
table's block length, or recordings), Holm-corrected over the strategies compared with the
baseline in that column. With ``n`` units the smallest p-value a sign-flip test can give is
``2^(1 − n)``: a comparison on few units cannot be significant, and says so.

A strategy repeated over seeds is compared on its first seed's run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from metrics.report.cells import paired_cell, seed_of
from metrics.report.data import Frames, Statistic
from metrics.stats import holm

__all__ = ["ALPHA", "Paired", "aligned", "compare_strategies", "pairwise_matrix"]

F64 = npt.NDArray[np.float64]
ALPHA = 0.05


@dataclass(frozen=True, slots=True, kw_only=True)
class Paired:
    """``B − A`` of one statistic (display units), its interval and p-values."""

    difference: float
    low: float
    high: float
    meaningful: bool
    note: str
    p_value: float
    p_holm: float
    units: int
    method: str

    @property
    def significant(self) -> bool:
        return math.isfinite(self.p_holm) and self.p_holm < ALPHA

    def scaled(self, k: float) -> Paired:
        return Paired(difference=self.difference * k, low=self.low * k, high=self.high * k,
                      meaningful=self.meaningful, note=self.note, p_value=self.p_value,
                      p_holm=self.p_holm, units=self.units, method=self.method)  # fmt: skip

    def as_dict(self) -> dict[str, object]:
        return {"difference": self.difference, "low": self.low, "high": self.high,
                "p_value": self.p_value, "p_holm": self.p_holm, "units": self.units,
                "method": self.method, "meaningful": self.meaningful, "note": self.note}


def aligned(a: Mapping[str, Frames], b: Mapping[str, Frames]) -> tuple[dict[str, F64],
                                                                        dict[str, F64]]:
    """The rows of the frames both results have, per recording, in frame order."""
    out_a, out_b = {}, {}
    for rec in sorted(set(a) & set(b)):
        fa, fb = a[rec], b[rec]
        common, ia, ib = np.intersect1d(fa.frames, fb.frames, return_indices=True)
        if common.size:
            out_a[rec], out_b[rec] = fa.rows[ia], fb.rows[ib]
    return out_a, out_b


def _raw(a: Mapping[str, Frames], b: Mapping[str, Frames], statistic: Statistic, *,
         per_frame: bool, lengths: Mapping[str, int], resamples: int, confidence: float,
         seed: int) -> tuple[float, float, float, bool, str, float, int, str] | None:
    ra, rb = aligned(a, b)
    res = paired_cell(ra, rb, statistic, per_frame=per_frame, lengths=lengths,
                      resamples=resamples, confidence=confidence, seed=seed)
    if res is None:
        return None
    d = res.difference
    return (d.value, d.low, d.high, d.meaningful, d.note, res.p_value,
            int(res.unit_differences.size), d.unit)


def compare_strategies(runs: Mapping[str, Sequence[tuple[int, Mapping[str, Frames]]]],
                       baseline: str, strategies: Sequence[str], statistic: Statistic, *,
                       per_frame: bool, lengths: Mapping[str, int], resamples: int,
                       confidence: float, seed: int, scale: float) -> dict[str, Paired]:
    """Every strategy but the baseline against it, Holm-adjusted over them."""
    if baseline not in runs or not runs[baseline]:
        return {}
    base = runs[baseline][0][1]
    raw = {}
    for si, s in enumerate(strategies):
        if s == baseline or not runs.get(s):
            continue
        r = _raw(base, runs[s][0][1], statistic, per_frame=per_frame, lengths=lengths,
                 resamples=resamples, confidence=confidence, seed=seed_of(seed, si, 7))
        if r is not None and math.isfinite(r[0]):
            raw[s] = r
    adjusted = holm({s: r[5] for s, r in raw.items()}) if raw else {}
    return {s: Paired(difference=r[0], low=r[1], high=r[2], meaningful=r[3], note=r[4],
                      p_value=r[5], p_holm=adjusted[s], units=r[6], method=r[7]).scaled(scale)
            for s, r in raw.items()}  # fmt: skip


def pairwise_matrix(runs: Mapping[str, Sequence[tuple[int, Mapping[str, Frames]]]],
                    strategies: Sequence[str], statistic: Statistic, *, per_frame: bool,
                    lengths: Mapping[str, int], resamples: int, confidence: float, seed: int,
                    scale: float) -> dict[tuple[str, str], Paired]:
    """``(row, column)`` → row − column for every pair, Holm-adjusted over all pairs."""
    raw = {}
    for i, a in enumerate(strategies):
        for j, b in enumerate(strategies):
            if j <= i or not runs.get(a) or not runs.get(b):
                continue
            r = _raw(runs[b][0][1], runs[a][0][1], statistic, per_frame=per_frame,
                     lengths=lengths, resamples=resamples, confidence=confidence,
                     seed=seed_of(seed, i, j, 11))
            if r is not None and math.isfinite(r[0]):
                raw[(a, b)] = r
    adjusted = holm({f"{a}\0{b}": r[5] for (a, b), r in raw.items()}) if raw else {}
    out = {}
    for (a, b), r in raw.items():
        p = Paired(difference=r[0], low=r[1], high=r[2], meaningful=r[3], note=r[4],
                   p_value=r[5], p_holm=adjusted[f"{a}\0{b}"], units=r[6],
                   method=r[7]).scaled(scale)
        out[(a, b)] = p
        out[(b, a)] = Paired(difference=-p.difference, low=-p.high, high=-p.low,
                             meaningful=p.meaningful, note=p.note, p_value=p.p_value,
                             p_holm=p.p_holm, units=p.units, method=p.method)
    return out
