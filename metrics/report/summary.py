"""Summaries of saved results: per strategy and column, the value, its interval and its N.

Each metric kind's results become per-frame rows (:mod:`metrics.report.data`); a cell is the
statistic of all of a group's rows (the pooled value: range RMSE over every beam, detection
ratios over summed counts, tracking combined the TrackEval way), its interval comes from moving
blocks of frames within each recording, or from whole recordings when there are at least five
(:mod:`metrics.report.cells`), and it states N. A strategy run over several seeds shows the mean
± standard deviation over its seeds, with every seed's value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from metrics.errors import MetricsError
from metrics.references import Reference
from metrics.report.cells import NAN_CELL, Cell, block_lengths, interval_cell, seed_of
from metrics.report.data import KIND_DATA, DetectionData, Frames, KindData, PerRecordingData, Pool
from metrics.report.paired import Paired, compare_strategies, pairwise_matrix
from metrics.results import SavedResult
from metrics.stats import seed_summary

if TYPE_CHECKING:
    import polars as pl

__all__ = [
    "DIGITS",
    "Cell",
    "Column",
    "MetricNote",
    "Summary",
    "class_summaries",
    "display_unit",
    "is_fraction",
    "long_table",
    "read_frames",
    "strategy_order",
    "summarise",
]

DIGITS = 3


@dataclass(frozen=True, slots=True, kw_only=True)
class Column:
    key: str
    """``<metric>/<stat>``."""
    title: str
    label: str
    unit: str
    better: str
    metric: str = ""
    kind: str = ""
    definition: str = ""
    """What the column is, in a sentence (the table's footnote)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class MetricNote:
    """What a table says about one metric: its N and how its intervals were drawn."""

    title: str
    counts: Mapping[str, int]
    method: str
    """``moving-block bootstrap, 31 blocks of 10 frames``, ``cluster bootstrap over 6
    recordings``, ``3 seeds`` …"""


@dataclass(frozen=True, slots=True, kw_only=True)
class Summary:
    scope: str
    """The group's name (:class:`~metrics.report.groups.Group`: a role, a role's tag, a
    recording), or ``all``."""
    strategies: tuple[str, ...]
    labels: Mapping[str, str]
    columns: tuple[Column, ...]
    cells: Mapping[tuple[str, str], Cell]
    confidence: float
    references: tuple[Reference, ...] = ()
    """Published figures quoted in this table (never part of its statistics)."""
    quoted_prefix: str = ""
    """Prefix of a quoted value's key for this table's column keys (``<metric>/<class>/`` in a
    per-class table, whose column keys are bare statistics)."""
    title: str = ""
    """What the values are over, in words (``the 2 test recordings, pooled (a, b)``)."""
    recordings: tuple[str, ...] = ()
    notes: Mapping[str, MetricNote] = field(default_factory=dict)
    """Per metric (column title): N and the interval's unit."""
    short_labels: Mapping[str, str] = field(default_factory=dict)
    baseline: str | None = None
    """The strategy every other is compared with (paired, on the same frames)."""
    paired: Mapping[tuple[str, str], Paired] = field(default_factory=dict)
    """(strategy, column key) → the strategy minus the baseline, Holm-adjusted per column."""
    primary: str = ""
    """The column of the significance column and the matrix figure."""
    matrix: Mapping[tuple[str, str], Paired] = field(default_factory=dict)
    """(row, column strategy) → row − column of the primary statistic, Holm over all pairs."""

    @property
    def over(self) -> str:
        if self.title:
            return self.title
        return "all recordings" if self.scope == "all" else f"recording {self.scope}"


def is_fraction(unit: str) -> bool:
    """A statistic stored as a fraction (shown ×100 as a percentage); ``%`` is the old name."""
    return unit in ("fraction", "%")


def display_unit(unit: str) -> str:
    """The unit a table shows: ``%`` for fractions (and ``percent``, already ×100), nothing for
    counts and unitless values."""
    return "%" if is_fraction(unit) or unit == "percent" else "" if unit in ("", "count") \
        else unit


def stored_unit(unit: str) -> str:
    """The unit of a stored value (``long.csv``): fractions are ``fraction``, never ``%``."""
    return "fraction" if is_fraction(unit) else unit


def _scale(unit: str) -> float:
    return 100.0 if is_fraction(unit) else 1.0


def long_table(results: Sequence[SavedResult]) -> pl.DataFrame:
    """recording × strategy × seed × metric × value × unit (stored units: fractions as
    fractions), sorted."""
    import polars as pl

    rows = [
        {"recording": r.recording, "strategy": r.strategy, "seed": r.seed, "metric": k,
         "value": v, "unit": stored_unit(r.units.get(k, ""))}
        for r in results for k, v in r.summary.items()
    ]
    schema = {"recording": pl.Utf8, "strategy": pl.Utf8, "seed": pl.Int64, "metric": pl.Utf8,
              "value": pl.Float64, "unit": pl.Utf8}
    df = pl.DataFrame(rows, schema=schema)
    df = df.with_columns(
        pl.when(pl.col("value").is_nan()).then(None).otherwise(pl.col("value")).alias("value")
    ).sort(["recording", "strategy", "seed", "metric"])
    if df["seed"].n_unique() <= 1 and not any(r.seeded for r in results):
        df = df.drop("seed")
    return df


def _columns(results: Sequence[SavedResult]) -> tuple[Column, ...]:
    seen: dict[str, Column] = {}
    order: dict[str, tuple[int, str]] = {}
    for r in results:
        for key, s in r.spec.get("metrics", {}).items():
            if key not in seen:
                order[key] = (int(s.get("column", 0)), key)
                seen[key] = Column(key=key, title=str(s["title"]), label=str(s["label"]),
                                   unit=str(s["unit"]), better=str(s["better"]),
                                   metric=str(s.get("metric", key.split("/")[0])),
                                   kind=str(s.get("kind", "")),
                                   definition=str(s.get("definition", "")))  # fmt: skip
    return tuple(seen[k] for k in sorted(seen, key=lambda k: order[k]))


def read_frames(result: SavedResult) -> pl.DataFrame:
    import polars as pl

    try:
        return pl.read_parquet(result.frames_path)
    except (OSError, pl.exceptions.PolarsError) as err:
        raise MetricsError(f"{result.frames_path}: unreadable ({err})") from err


def strategy_order(results: Sequence[SavedResult]) -> list[str]:
    """Strategies in experiment order (as in the tables), so every figure agrees."""
    rank = {r.strategy: (int(r.spec.get("order", 0)), r.strategy) for r in results}
    return sorted(rank, key=lambda s: rank[s])


class _Frames:
    """Each result's frames table, read once."""

    def __init__(self) -> None:
        self._cache: dict[Path, pl.DataFrame] = {}

    def __call__(self, r: SavedResult) -> pl.DataFrame:
        if r.path not in self._cache:
            self._cache[r.path] = read_frames(r)
        return self._cache[r.path]


@dataclass(slots=True)
class MetricRows:
    """One metric of a group: every (strategy, seed) run's rows per recording."""

    data: KindData
    pool: Pool
    runs: dict[str, list[tuple[int, dict[str, Frames]]]]
    """strategy → [(seed, recording → frames)]."""
    lengths: dict[str, int]
    params: Mapping[str, Any]


def metric_rows(runs: Mapping[str, Sequence[Sequence[SavedResult]]], metric: str, kind: str,
                frames: _Frames, recordings: Sequence[str],
                data: KindData | None = None) -> MetricRows:
    """The rows of ``metric`` for every strategy's runs (``runs[strategy]``: per seed, the
    results of the group's recordings)."""
    kd = data or KIND_DATA.get(kind, PerRecordingData())
    pool = Pool()
    out: dict[str, list[tuple[int, dict[str, Frames]]]] = {}
    series: dict[str, list[Any]] = {rec: [] for rec in recordings}
    owner = 0
    params: Mapping[str, Any] = {}
    for s, seeds in runs.items():
        for results in seeds:
            per_rec = {}
            for r in results:
                f = kd.frames(r, metric, frames(r), owner=owner,
                              sequence=recordings.index(r.recording), pool=pool)  # fmt: skip
                if not params:
                    params = next((v for v in r.spec.get("metrics", {}).values()
                                   if v.get("metric") == metric), {})
                if f is not None:
                    per_rec[r.recording] = f
                    series[r.recording].append(f.series)
            out.setdefault(s, []).append((results[0].seed if results else 0, per_rec))
            owner += 1
    return MetricRows(data=kd, pool=pool, runs=out, lengths=block_lengths(series),
                      params=params)


def _rows(per_rec: Mapping[str, Frames]) -> dict[str, Any]:
    return {rec: f.rows for rec, f in per_rec.items()}


def metric_cell(m: MetricRows, strategy: str, stat: str, *, seed: int, resamples: int,
                confidence: float) -> Cell:
    """The cell of one strategy and statistic: the interval of its one run, or the mean ±
    std over its seeds."""
    runs = m.runs.get(strategy, [])
    if not runs:
        return NAN_CELL
    fn = m.data.statistic(stat, m.pool, m.params)
    if len(runs) == 1:
        rows = _rows(runs[0][1])
        if not rows:
            return NAN_CELL
        counts = {**m.data.counts(np.concatenate(list(rows.values())), stat),
                  "recordings": len(rows)}
        return interval_cell(rows, fn, per_frame=m.data.per_frame, lengths=m.lengths,
                             counts=counts, resamples=resamples, confidence=confidence,
                             seed=seed)  # fmt: skip
    per_seed = {}
    for s, per_rec in runs:
        rows = _rows(per_rec)
        per_seed[s] = fn(np.concatenate(list(rows.values()))) if rows else math.nan
    summ = seed_summary(per_seed)
    rows0 = _rows(runs[0][1])
    counts = {**(m.data.counts(np.concatenate(list(rows0.values())), stat) if rows0 else {}),
              "recordings": len(rows0), "seeds": len(runs)}
    return Cell(value=summ.mean, low=math.nan, high=math.nan, n=summ.n, meaningful=True,
                method=f"{summ.n} seeds", counts=counts, std=summ.std,
                seeds=tuple(sorted(summ.per_seed.items())))  # fmt: skip


def _runs(chosen: Sequence[SavedResult], strategies: Sequence[str],
          recordings: Sequence[str]) -> dict[str, list[list[SavedResult]]]:
    """strategy → per seed, its results over the recordings."""
    out: dict[str, list[list[SavedResult]]] = {}
    for s in strategies:
        mine = [r for r in chosen if r.strategy == s]
        seeds = sorted({r.seed for r in mine})
        out[s] = [[r for r in mine if r.seed == k and r.recording in recordings] for k in seeds]
    return out


def _note(col: Column, cell: Cell) -> MetricNote:
    if cell.std is not None:
        method = f"none; ± the standard deviation over {cell.method}"
    elif "blocks" in cell.method:
        method = f"moving-block bootstrap, {cell.method}"
    elif cell.method and cell.n == 1:
        method = "none (one value from one recording)"
    elif cell.method:
        method = f"cluster bootstrap over {cell.method.replace('sequences', 'recordings')}"
    else:
        method = "no interval"
    return MetricNote(title=col.title, counts=dict(cell.counts), method=method)


def summarise(results: Sequence[SavedResult], *, scope: str = "all", seed: int = 0,
              resamples: int = 1000, confidence: float = 0.95,
              recordings: Sequence[str] | None = None, title: str = "",
              baseline: str | None = None, primary: str | None = None,
              matrix: bool = False) -> Summary:
    """The summary table of ``results`` over ``recordings`` (a group's; default: one recording
    when ``scope`` names it, else all). With ``baseline`` (a strategy of the table) every other
    strategy is compared with it, column by column; ``matrix`` adds every pair for the
    ``primary`` column (default: the first)."""
    if recordings is None:
        chosen = [r for r in results if scope in ("all", r.recording)]
    else:
        chosen = [r for r in results if r.recording in recordings]
    if not chosen:
        raise MetricsError(f"no results for {scope!r}")
    strategies = strategy_order(chosen)
    labels = {r.strategy: str(r.spec.get("label", r.strategy)) for r in chosen}
    short = {r.strategy: str(r.spec["short"]) for r in chosen if r.spec.get("short")}
    columns = _columns(chosen)
    recs = sorted({r.recording for r in chosen})
    runs = _runs(chosen, strategies, recs)
    frames = _Frames()
    cells: dict[tuple[str, str], Cell] = {}
    notes: dict[str, MetricNote] = {}
    paired: dict[tuple[str, str], Paired] = {}
    pairs: dict[tuple[str, str], Paired] = {}
    base = baseline if baseline in strategies else None
    head = primary if primary in {c.key for c in columns} else (columns[0].key if columns
                                                                  else "")
    kw: dict[str, Any] = {"resamples": resamples, "confidence": confidence}
    metrics = list(dict.fromkeys(c.metric for c in columns))
    for mi, metric in enumerate(metrics):
        cols = [c for c in columns if c.metric == metric]
        m = metric_rows(runs, metric, cols[0].kind, frames, recs)
        for si, s in enumerate(strategies):
            for col in cols:
                stat = col.key.split("/", 1)[1]
                cell = metric_cell(m, s, stat, seed=seed_of(seed, si, mi), **kw)
                cells[(s, col.key)] = cell.scaled(_scale(col.unit))
        first = cells.get((strategies[0], cols[0].key), NAN_CELL)
        notes.setdefault(cols[0].title, _note(cols[0], first))
        for col in cols:
            stat = col.key.split("/", 1)[1]
            fn = m.data.statistic(stat, m.pool, m.params)
            opts: dict[str, Any] = {"per_frame": m.data.per_frame, "lengths": m.lengths,
                                    "scale": _scale(col.unit), **kw}
            if base is not None:
                for s, p in compare_strategies(m.runs, base, strategies, fn,
                                               seed=seed_of(seed, mi, 1), **opts).items():
                    paired[(s, col.key)] = p
            if matrix and col.key == head:
                pairs = pairwise_matrix(m.runs, strategies, fn, seed=seed_of(seed, mi, 2),
                                        **opts)
    return Summary(scope=scope, strategies=tuple(strategies), labels=labels, columns=columns,
                   cells=cells, confidence=confidence, title=title, recordings=tuple(recs),
                   notes=notes, short_labels=short, baseline=base, paired=paired,
                   primary=head, matrix=pairs)  # fmt: skip


_CLASS_COLUMNS = (
    ("precision", "Precision", "fraction", "higher"), ("fp_rate", "FP rate", "fraction", "lower"),
    ("miss_rate", "Miss rate", "fraction", "lower"), ("TP", "TP", "count", "higher"),
    ("FP", "FP", "count", "lower"), ("FN", "FN", "count", "lower"),
)


def class_summaries(results: Sequence[SavedResult], metric: str, *, seed: int = 0,
                    resamples: int = 1000, confidence: float = 0.95,
                    recordings: Sequence[str] | None = None, scope: str = "all",
                    title: str = "") -> dict[str, Summary]:
    """Per class of a ``detection`` metric, a summary (strategies × precision, FP rate, miss
    rate, counts, range MAE where known) over ``recordings`` (default: every recording)."""
    mine_all = [r for r in results if metric in r.spec.get("classes", {})
                and (recordings is None or r.recording in recordings)]
    classes = sorted({c for r in mine_all for c in r.spec["classes"][metric]})
    strategies = strategy_order(mine_all)
    labels = {r.strategy: str(r.spec.get("label", r.strategy)) for r in mine_all}
    ranged = any((r.summary.get(f"{metric}/{c}/range_n") or 0) > 0 for r in mine_all
                 for c in classes)
    cols = [*_CLASS_COLUMNS, *((("range_mae_m", "Range MAE", "m", "lower"),) if ranged else ())]
    metric_title = next((str(v["title"]) for r in mine_all
                         for v in r.spec.get("metrics", {}).values()
                         if v.get("metric") == metric), metric)
    columns = tuple(Column(key=k, title=metric_title, label=lab, unit=u, better=b,
                           metric=metric, kind="detection")
                    for k, lab, u, b in cols)  # fmt: skip
    recs = sorted({r.recording for r in mine_all})
    runs = _runs(mine_all, strategies, recs)
    frames = _Frames()
    out: dict[str, Summary] = {}
    for ki, cls in enumerate(classes):
        m = metric_rows(runs, metric, "detection", frames, recs, data=DetectionData(cls))
        cells: dict[tuple[str, str], Cell] = {}
        for si, s in enumerate(strategies):
            for c in columns:
                cell = metric_cell(m, s, c.key, seed=seed_of(seed, si, 2000 + ki),
                                   resamples=resamples, confidence=confidence)
                if c.unit == "count":  # a count has no interval
                    cell = Cell(value=cell.value, low=math.nan, high=math.nan, n=0,
                                counts=cell.counts, std=cell.std, seeds=cell.seeds)
                cells[(s, c.key)] = cell.scaled(_scale(c.unit))
        first = cells.get((strategies[0], columns[0].key), NAN_CELL)
        out[cls] = Summary(scope=scope, strategies=tuple(strategies), labels=labels,
                           columns=columns, cells=cells, confidence=confidence, title=title,
                           recordings=tuple(recs),
                           notes={metric_title: _note(columns[0], first)})  # fmt: skip
    return out
