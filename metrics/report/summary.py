"""Summaries of saved results: per strategy and column, the value and its bootstrap interval.

Range metrics pool their frames' sums (frames resampled); detection and tracking combine
counts (recordings resampled, else frames); the rest take the mean over recordings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from metrics.references import Reference
from metrics.results import DETECTION_FIELDS, RANGE_KEYS, TRACKS_FILE, SavedResult, range_stats

if TYPE_CHECKING:
    import polars as pl

__all__ = [
    "DIGITS",
    "Cell",
    "Column",
    "Summary",
    "class_summaries",
    "display_unit",
    "is_fraction",
    "long_table",
    "read_frames",
    "strategy_order",
    "summarise",
]

F64 = npt.NDArray[np.float64]
DIGITS = 3


@dataclass(frozen=True, slots=True, kw_only=True)
class Cell:
    """One summary value: the point estimate and its bootstrap interval (display units)."""

    value: float
    low: float
    high: float
    n: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Column:
    key: str
    """``<metric>/<stat>``."""
    title: str
    label: str
    unit: str
    better: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Summary:
    scope: str
    """``all`` or a recording name."""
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


def is_fraction(unit: str) -> bool:
    """A statistic stored as a fraction (shown ×100 as a percentage); ``%`` is the old name."""
    return unit in ("fraction", "%")


def display_unit(unit: str) -> str:
    """The unit a table shows: ``%`` for fractions, nothing for counts and unitless values."""
    return "%" if is_fraction(unit) else "" if unit in ("", "count") else unit


def _scale(unit: str) -> float:
    return 100.0 if is_fraction(unit) else 1.0


def long_table(results: Sequence[SavedResult]) -> pl.DataFrame:
    """recording × strategy × metric × value × unit (values in stored units), sorted."""
    import polars as pl

    rows = [
        {"recording": r.recording, "strategy": r.strategy, "metric": k,
         "value": v, "unit": r.units.get(k, "")}
        for r in results for k, v in r.summary.items()
    ]
    schema = {"recording": pl.Utf8, "strategy": pl.Utf8, "metric": pl.Utf8,
              "value": pl.Float64, "unit": pl.Utf8}
    df = pl.DataFrame(rows, schema=schema)
    return df.with_columns(
        pl.when(pl.col("value").is_nan()).then(None).otherwise(pl.col("value")).alias("value")
    ).sort(["recording", "strategy", "metric"])


def _columns(results: Sequence[SavedResult]) -> tuple[Column, ...]:
    seen: dict[str, Column] = {}
    order: dict[str, tuple[int, str]] = {}
    for r in results:
        for key, s in r.spec.get("metrics", {}).items():
            if key not in seen:
                order[key] = (int(s.get("column", 0)), key)
                seen[key] = Column(key=key, title=str(s["title"]), label=str(s["label"]),
                                   unit=str(s["unit"]), better=str(s["better"]))
    return tuple(seen[k] for k in sorted(seen, key=lambda k: order[k]))


def read_frames(result: SavedResult) -> pl.DataFrame:
    import polars as pl

    try:
        return pl.read_parquet(result.frames_path)
    except (OSError, pl.exceptions.PolarsError) as err:
        raise MetricsError(f"{result.frames_path}: unreadable ({err})") from err


def _percentile_ci(point: float, samples: F64, confidence: float) -> tuple[float, float]:
    ok = samples[np.isfinite(samples)]
    if not math.isfinite(point) or ok.size == 0:
        return (math.nan, math.nan)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(ok, [alpha, 1.0 - alpha])
    return (float(lo), float(hi))


def _range_cell(frames: Sequence[pl.DataFrame], metric: str, stat: str, *,
                resamples: int, confidence: float, rng: np.random.Generator) -> Cell:
    import polars as pl

    parts = []
    for df in frames:
        sub = df.filter(pl.col("metric") == metric)
        if sub.height == 0:
            continue
        wide = sub.pivot(on="key", index="frame", values="value").sort("frame")
        cols = [wide[k].fill_null(0.0).to_numpy() if k in wide.columns
                else np.zeros(wide.height) for k in RANGE_KEYS]
        parts.append(np.stack(cols, axis=1))
    if not parts:
        return Cell(value=math.nan, low=math.nan, high=math.nan, n=0)
    sums = np.concatenate(parts, axis=0).astype(np.float64)
    n_frames = sums.shape[0]
    point = range_stats(*(float(v) for v in sums.sum(axis=0)))[stat]
    idx = rng.integers(0, n_frames, size=(resamples, n_frames))
    tot = sums[idx].sum(axis=1)  # (R, 5)
    with np.errstate(invalid="ignore", divide="ignore"):
        if stat == "rmse_m":
            boot = np.sqrt(tot[:, 1] / tot[:, 0])
        elif stat == "mae_m":
            boot = tot[:, 2] / tot[:, 0]
        else:
            boot = tot[:, 4] / tot[:, 3]
    lo, hi = _percentile_ci(point, boot, confidence)
    return Cell(value=point, low=lo, high=hi, n=n_frames)


_DET_STATS = ("precision", "fp_rate", "miss_rate", "range_mae_m", "range_rmse_m")


def _det_scores(tot: F64) -> dict[str, F64]:
    """Detection scores from summed counts ``(..., 7)`` (fields of DETECTION_FIELDS)."""
    tp, fp, fn, rn = tot[..., 0], tot[..., 1], tot[..., 2], tot[..., 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "precision": tp / np.maximum(1, tp + fp), "fp_rate": fp / np.maximum(1, tp + fp),
            "miss_rate": fn / np.maximum(1, tp + fn),
            "range_mae_m": np.where(rn > 0, tot[..., 5] / rn, np.nan),
            "range_rmse_m": np.where(rn > 0, np.sqrt(tot[..., 6] / np.maximum(rn, 1)), np.nan),
        }  # fmt: skip


def _det_counts(df: pl.DataFrame, metric: str, cls: str | None) -> F64:
    """``(frames, 7)`` per-frame counts of one class (``None``: every class summed)."""
    import polars as pl

    sub = df.filter(pl.col("metric") == metric).filter(pl.col("key").str.contains("@"))
    if sub.height == 0:
        return np.zeros((0, len(DETECTION_FIELDS)))
    sub = sub.with_columns(pl.col("key").str.split_exact("@", 1).struct.rename_fields(
        ["field", "cls"]).alias("parts")).unnest("parts")
    if cls is not None:
        sub = sub.filter(pl.col("cls") == cls)
    frames = np.unique(df.filter(pl.col("metric") == metric)["frame"].to_numpy())
    out = np.zeros((frames.size, len(DETECTION_FIELDS)))
    if sub.height == 0:
        return out
    pos = np.searchsorted(frames, sub["frame"].to_numpy())
    col = np.asarray([DETECTION_FIELDS.index(f) for f in sub["field"].to_list()])
    np.add.at(out, (pos, col), sub["value"].to_numpy())
    return out


def _det_cells(parts: Sequence[F64], *, resamples: int, confidence: float,
               rng: np.random.Generator) -> dict[str, Cell]:
    """Detection cells from per-recording per-frame counts: the point from the summed counts;
    recordings resampled where there are several, frames otherwise."""
    parts = [p for p in parts if p.shape[0]]
    if not parts:
        nan = math.nan
        return {k: Cell(value=nan, low=nan, high=nan, n=0) for k in _DET_STATS}
    point = _det_scores(sum((p.sum(axis=0) for p in parts), np.zeros(parts[0].shape[1])))
    units = np.stack([p.sum(axis=0) for p in parts]) if len(parts) > 1 else parts[0]
    idx = rng.integers(0, units.shape[0], size=(resamples, units.shape[0]))
    boot = _det_scores(units[idx].sum(axis=1))
    out = {}
    for k in _DET_STATS:
        lo, hi = _percentile_ci(float(point[k]), boot[k], confidence)
        out[k] = Cell(value=float(point[k]), low=lo, high=hi, n=int(units.shape[0]))
    return out


def _sequences(result: SavedResult, metric: str) -> dict[str, Any]:
    """The saved ``tracking`` sequences of a result, by group (``all`` or a class)."""
    import polars as pl

    from metrics.tracking import SequenceData  # scipy.optimize

    frames_df = read_frames(result).filter(pl.col("metric") == metric).filter(
        pl.col("key") == "n_gt")
    frames = sorted(int(f) for f in frames_df["frame"].to_list())
    path = result.path / TRACKS_FILE
    try:
        df = pl.read_parquet(path).filter(pl.col("metric") == metric) if path.is_file() else None
    except (OSError, pl.exceptions.PolarsError) as err:
        raise MetricsError(f"{path}: unreadable ({err})") from err
    groups = sorted(set(df["group"].to_list())) if df is not None and df.height else ["all"]
    classes = result.spec.get("classes", {}).get(metric, [])
    if classes and groups == ["all"] and df is None:
        groups = list(classes)
    pos = {f: t for t, f in enumerate(frames)}
    out: dict[str, Any] = {}
    for g in groups:
        n = len(frames)
        gt_ids: list[list[int]] = [[] for _ in range(n)]
        pred_ids: list[list[int]] = [[] for _ in range(n)]
        pairs: list[list[tuple[int, int, float]]] = [[] for _ in range(n)]
        if df is not None:
            sub = df.filter(pl.col("group") == g).sort(["frame", "role", "i", "j"])
            for f, role, i, j, v in zip(sub["frame"].to_list(), sub["role"].to_list(),
                                         sub["i"].to_list(), sub["j"].to_list(),
                                         sub["value"].to_list(), strict=True):
                t = pos[int(f)]
                if role == "gt":
                    gt_ids[t].append(int(j))
                elif role == "pred":
                    pred_ids[t].append(int(j))
                else:
                    pairs[t].append((int(i), int(j), float(v)))
        sims = []
        for t in range(n):
            m = np.zeros((len(gt_ids[t]), len(pred_ids[t])))
            for i, j, v in pairs[t]:
                m[i, j] = v
            sims.append(m)
        out[g] = SequenceData(
            gt_ids=tuple(np.asarray(x, dtype=np.int64) for x in gt_ids),
            pred_ids=tuple(np.asarray(x, dtype=np.int64) for x in pred_ids),
            similarity=tuple(sims),
            num_gt_ids=max((max(x) + 1 for x in gt_ids if x), default=0),
            num_pred_ids=max((max(x) + 1 for x in pred_ids if x), default=0),
        )
    return out


def _tracking_cells(per_rec: Sequence[Mapping[str, Any]], stats: Sequence[str], *,
                    threshold: float, resamples: int, confidence: float,
                    rng: np.random.Generator) -> dict[str, Cell]:
    """Tracking cells, combined the TrackEval way (summed counts, HOTA's own weighting) over
    recordings and classes; recordings resampled where there are several, else frames (ids
    relabelled; association scores then lean optimistic, see :mod:`metrics.bootstrap`)."""
    from metrics.tracking import (  # scipy.optimize
        combine_results,
        evaluate_sequence,
        sequence_from_frames,
    )

    evaluated = [[evaluate_sequence(seq, threshold=threshold) for seq in rec.values()]
                 for rec in per_rec]
    flat = [r for rec in evaluated for r in rec]
    nan = math.nan
    if not flat:
        return {k: Cell(value=nan, low=nan, high=nan, n=0) for k in stats}
    point = combine_results(flat).summary()
    boot = np.full((resamples, len(stats)), np.nan)
    n_units = len(per_rec)
    if n_units > 1:
        for b in range(resamples):
            pick = rng.integers(0, n_units, n_units)
            s = combine_results([r for i in pick for r in evaluated[i]]).summary()
            boot[b] = [float(s[k]) for k in stats]
    else:
        seqs = list(per_rec[0].values())
        n_frames = seqs[0].num_frames if seqs else 0
        n_units = n_frames
        for b in range(resamples if n_frames else 0):
            idx = np.sort(rng.integers(0, n_frames, n_frames))
            parts = [evaluate_sequence(sequence_from_frames(
                gt_ids=[q.gt_ids[i] for i in idx], pred_ids=[q.pred_ids[i] for i in idx],
                similarity=[q.similarity[i] for i in idx]), threshold=threshold) for q in seqs]
            s = combine_results(parts).summary()
            boot[b] = [float(s[k]) for k in stats]
    out = {}
    for k, stat in enumerate(stats):
        lo, hi = _percentile_ci(float(point[stat]), boot[:, k], confidence)
        out[stat] = Cell(value=float(point[stat]), low=lo, high=hi, n=n_units)
    return out


def _mean_cell(values: F64, *, resamples: int, confidence: float,
               rng: np.random.Generator) -> Cell:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return Cell(value=math.nan, low=math.nan, high=math.nan, n=0)
    point = float(v.mean())
    idx = rng.integers(0, v.size, size=(resamples, v.size))
    lo, hi = _percentile_ci(point, v[idx].mean(axis=1), confidence)
    return Cell(value=point, low=lo, high=hi, n=int(v.size))


def summarise(results: Sequence[SavedResult], *, scope: str = "all", seed: int = 0,
              resamples: int = 1000, confidence: float = 0.95) -> Summary:
    """The summary table of ``results`` (all recordings pooled, or one recording)."""
    import polars as pl

    chosen = [r for r in results if scope in ("all", r.recording)]
    if not chosen:
        raise MetricsError(f"no results for recording {scope!r}")
    rank = {r.strategy: (int(r.spec.get("order", 0)), r.strategy) for r in chosen}
    strategies = sorted(rank, key=lambda s: rank[s])
    labels = {r.strategy: str(r.spec.get("label", r.strategy)) for r in chosen}
    columns = _columns(chosen)
    cells: dict[tuple[str, str], Cell] = {}
    frames_cache: dict[Path, pl.DataFrame] = {}
    for si, s in enumerate(strategies):
        mine = [r for r in chosen if r.strategy == s]
        grouped: dict[str, dict[str, Cell]] = {}
        for mi, metric_name in enumerate(sorted({str(v.get("metric")) for r in mine
                                                 for v in r.spec.get("metrics", {}).values()
                                                 if v.get("kind") in ("tracking",
                                                                      "detection")})):
            specs = [v for v in mine[0].spec.get("metrics", {}).values()
                     if v.get("metric") == metric_name]
            if not specs:
                continue
            # one generator per (strategy, metric): every column of it from the same resamples
            rng = np.random.default_rng([seed, si, 1000 + mi])
            if specs[0]["kind"] == "detection":
                parts = [_det_counts(frames_cache.setdefault(r.path, read_frames(r)), metric_name,
                                     None) for r in mine]
                grouped[metric_name] = _det_cells(parts, resamples=resamples,
                                                  confidence=confidence, rng=rng)
            else:
                stats = [str(v["stat"]) for v in specs]
                grouped[metric_name] = _tracking_cells(
                    [_sequences(r, metric_name) for r in mine], stats,
                    threshold=float(specs[0].get("core_threshold", 0.5)),
                    resamples=resamples, confidence=confidence, rng=rng)
        for ci, col in enumerate(columns):
            # one generator per cell, seeded by position: independent of other cells
            rng = np.random.default_rng([seed, si, ci])
            spec = mine[0].spec.get("metrics", {}).get(col.key, {})
            kind, metric, stat = spec.get("kind"), spec.get("metric"), spec.get("stat")
            scale = _scale(col.unit)
            if kind in ("tracking", "detection"):
                cell = grouped.get(str(metric), {}).get(
                    str(stat), Cell(value=math.nan, low=math.nan, high=math.nan, n=0))
            elif kind == "range":
                dfs = [frames_cache.setdefault(r.path, read_frames(r)) for r in mine]
                cell = _range_cell(dfs, str(metric), str(stat), resamples=resamples,
                                   confidence=confidence, rng=rng)
            elif kind == "scalar":
                vals = []
                for r in mine:
                    df = frames_cache.setdefault(r.path, read_frames(r))
                    vals.append(df.filter(pl.col("metric") == metric)["value"].to_numpy())
                cell = _mean_cell(np.concatenate(vals) if vals else np.zeros(0),
                                  resamples=resamples, confidence=confidence, rng=rng)
            else:
                vals_r = np.array([r.summary.get(col.key, math.nan) for r in mine])
                cell = _mean_cell(vals_r, resamples=resamples, confidence=confidence, rng=rng)
            cells[(s, col.key)] = Cell(value=cell.value * scale, low=cell.low * scale,
                                       high=cell.high * scale, n=cell.n)
    return Summary(scope=scope, strategies=tuple(strategies), labels=labels,
                   columns=columns, cells=cells, confidence=confidence)


_CLASS_COLUMNS = (
    ("precision", "Precision", "%", "higher"), ("fp_rate", "FP rate", "%", "lower"),
    ("miss_rate", "Miss rate", "%", "lower"), ("TP", "TP", "count", "higher"),
    ("FP", "FP", "count", "lower"), ("FN", "FN", "count", "lower"),
)


def class_summaries(results: Sequence[SavedResult], metric: str, *, seed: int = 0,
                    resamples: int = 1000, confidence: float = 0.95) -> dict[str, Summary]:
    """Per class of a ``detection`` metric, a summary (strategies × precision, FP rate, miss
    rate, counts, range MAE where known) over every recording."""
    mine_all = [r for r in results if metric in r.spec.get("classes", {})]
    classes = sorted({c for r in mine_all for c in r.spec["classes"][metric]})
    strategies = strategy_order(mine_all)
    labels = {r.strategy: str(r.spec.get("label", r.strategy)) for r in mine_all}
    ranged = any((r.summary.get(f"{metric}/{c}/range_n") or 0) > 0 for r in mine_all
                 for c in classes)
    cols = [*_CLASS_COLUMNS, *((("range_mae_m", "Range MAE", "m", "lower"),) if ranged else ())]
    title = next((str(v["title"]) for r in mine_all for v in r.spec.get("metrics", {}).values()
                  if v.get("metric") == metric), metric)
    columns = tuple(Column(key=k, title=title, label=lab, unit=u, better=b)
                    for k, lab, u, b in cols)
    out: dict[str, Summary] = {}
    for ki, cls in enumerate(classes):
        cells: dict[tuple[str, str], Cell] = {}
        for si, s in enumerate(strategies):
            mine = [r for r in mine_all if r.strategy == s]
            parts = [_det_counts(read_frames(r), metric, cls) for r in mine]
            rng = np.random.default_rng([seed, si, 2000 + ki])
            ratio = _det_cells(parts, resamples=resamples, confidence=confidence, rng=rng)
            tot = sum((p.sum(axis=0) for p in parts if p.shape[0]), np.zeros(7))
            counts = {"TP": tot[0], "FP": tot[1], "FN": tot[2]}
            for c in columns:
                if c.key in counts:
                    v = float(counts[c.key])
                    cells[(s, c.key)] = Cell(value=v, low=math.nan, high=math.nan, n=1)
                else:
                    r_ = ratio[c.key]
                    k = _scale(c.unit)
                    cells[(s, c.key)] = Cell(value=r_.value * k, low=r_.low * k,
                                             high=r_.high * k, n=r_.n)
        out[cls] = Summary(scope="all", strategies=tuple(strategies), labels=labels,
                           columns=columns, cells=cells, confidence=confidence)
    return out


def strategy_order(results: Sequence[SavedResult]) -> list[str]:
    """Strategies in experiment order (as in the tables), so every figure agrees."""
    rank = {r.strategy: (int(r.spec.get("order", 0)), r.strategy) for r in results}
    return sorted(rank, key=lambda s: rank[s])
