"""What the report resamples: each metric kind's per-frame rows and the statistics over them.

Every kind turns a saved result into **rows**, one per frame in time order, such that each of
its statistics is a function of any subset of rows (the pooled value of the frames they hold):

* ``range`` — the frame's sums ``n, sq_sum, abs_sum, n_obstacles, n_detected``: RMSE is
  ``sqrt(Σ sq_sum / Σ n)``; N counts frames and beams (obstacle beams for *Detected*);
* ``detection`` — the frame's ``tp, fp, fn, …`` (all classes); N counts frames and objects;
* ``scalar`` — the frame's value; the mean;
* ``tracking``, ``ap`` — the frame's position: the statistic rebuilds the sequences of the
  chosen frames and scores them (TrackEval's combination over sequences; AP over frames), so
  association and ranking are scored on the resample itself;
* ``trajectory`` — the pose's error: RMSE, mean, … of the chosen poses;
* ``map`` (one final map per recording) — one row per recording: the mean over recordings;
* ``distance``, ``evidence`` (the driving kinds) — the frame's sums (objects, covered objects,
  absolute and squared errors; per class the objects and their summed masses): every
  statistic is the ratio of pooled sums, as the kind's own summary computes it.

Rows begin with two columns ``owner`` (which result) and ``sequence`` (which recording) so that
a statistic can find the sequences a row points into; a paired comparison stacks two results'
rows frame by frame. The **series** of a result (its per-frame error, or its content for kinds
without one) is what the block length is chosen from (Politis & White, :mod:`metrics.stats`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from metrics.results import DETECTION_FIELDS, RANGE_KEYS, TRACKS_FILE, SavedResult

__all__ = ["KIND_DATA", "Frames", "KindData", "Pool", "det_scores"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
HEAD = 2
"""Leading columns of every row: owner, sequence."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Frames:
    """One result's rows of one metric (after the two head columns are added)."""

    frames: I64
    """``(T,)`` frame indices (what two strategies' rows are paired by)."""
    rows: F64
    """``(T, 2 + k)``."""
    series: F64
    """``(T,)`` what the block length is chosen from."""


@dataclass(slots=True)
class Pool:
    """What statistics of index-kinds (tracking, AP) look their rows up in: per (owner,
    sequence) the kind's payload, and a memo of evaluated resamples (every statistic of a
    metric sees the same resamples, so one evaluation serves them all)."""

    payload: dict[tuple[int, int], Any] = field(default_factory=dict)
    memo: dict[bytes, Mapping[str, float]] = field(default_factory=dict)
    parts: dict[tuple[int, int, str, bytes], Any] = field(default_factory=dict)
    """Per (owner, sequence, group) the evaluation of a whole recording (tracking: a cluster
    bootstrap draws recordings whole, once or k times, in many resamples)."""


Statistic = Callable[[F64], float]
Part = tuple[Any, I64, tuple[int, int]]
"""One sequence of a resample: its payload, the chosen positions (sorted), (owner, sequence)."""


class KindData:
    """How one metric kind's results become rows, statistics and N."""

    #: the kind's statistics are functions of per-frame rows (False: one value per recording)
    per_frame = True

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        raise NotImplementedError

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        raise NotImplementedError

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        """N of a table cell: frames and what was counted (beams, objects, poses …)."""
        return {"frames": int(rows.shape[0])}


def _with_head(values: F64, owner: int, sequence: int) -> F64:
    head = np.empty((values.shape[0], HEAD))
    head[:, 0], head[:, 1] = owner, sequence
    return np.concatenate([head, values.reshape(values.shape[0], -1)], axis=1)


def _wide(frames_df: Any, metric: str, keys: Sequence[str]) -> tuple[I64, F64]:
    import polars as pl

    sub = frames_df.filter(pl.col("metric") == metric)
    if sub.height == 0:
        return np.zeros(0, np.int64), np.zeros((0, len(keys)))
    wide = sub.pivot(on="key", index="frame", values="value").sort("frame")
    cols = [wide[k].fill_null(0.0).to_numpy() if k in wide.columns else np.zeros(wide.height)
            for k in keys]
    return wide["frame"].to_numpy().astype(np.int64), np.stack(cols, axis=1).astype(np.float64)


def _ratio(num: F64, den: F64) -> float:
    d = float(den.sum())
    return float(num.sum()) / d if d else math.nan


class RangeData(KindData):
    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        idx, sums = _wide(frames_df, metric, RANGE_KEYS)
        if idx.size == 0:
            return None
        with np.errstate(invalid="ignore", divide="ignore"):
            mse = np.where(sums[:, 0] > 0, sums[:, 1] / np.maximum(sums[:, 0], 1), 0.0)
        return Frames(frames=idx, rows=_with_head(sums, owner, sequence), series=mse)

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        c = HEAD
        if stat == "rmse_m":
            return lambda r: math.sqrt(v) if math.isfinite(v := _ratio(r[:, c + 1], r[:, c])) \
                else math.nan
        if stat == "mae_m":
            return lambda r: _ratio(r[:, c + 2], r[:, c])
        if stat == "detection_rate":
            return lambda r: _ratio(r[:, c + 4], r[:, c + 3])
        raise MetricsError(f"range metrics have no statistic {stat!r}")

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        col = HEAD + (3 if stat == "detection_rate" else 0)
        what = "obstacle beams" if stat == "detection_rate" else "beams"
        return {"frames": int(rows.shape[0]), what: int(rows[:, col].sum())}


def det_scores(tot: F64) -> dict[str, F64]:
    """Detection scores from summed counts ``(..., 7)`` (fields of DETECTION_FIELDS)."""
    tp, fp, fn, rn = tot[..., 0], tot[..., 1], tot[..., 2], tot[..., 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "precision": tp / np.maximum(1, tp + fp), "fp_rate": fp / np.maximum(1, tp + fp),
            "miss_rate": fn / np.maximum(1, tp + fn),
            "range_mae_m": np.where(rn > 0, tot[..., 5] / rn, np.nan),
            "range_rmse_m": np.where(rn > 0, np.sqrt(tot[..., 6] / np.maximum(rn, 1)), np.nan),
        }  # fmt: skip


def det_counts(df: Any, metric: str, cls: str | None) -> tuple[I64, F64]:
    """Frame indices and ``(frames, 7)`` per-frame counts of one class (``None``: all)."""
    import polars as pl

    mine = df.filter(pl.col("metric") == metric)
    frames = np.unique(mine["frame"].to_numpy()).astype(np.int64)
    out = np.zeros((frames.size, len(DETECTION_FIELDS)))
    sub = mine.filter(pl.col("key").str.contains("@"))
    if sub.height == 0:
        return frames, out
    sub = sub.with_columns(pl.col("key").str.split_exact("@", 1).struct.rename_fields(
        ["field", "cls"]).alias("parts")).unnest("parts")
    if cls is not None:
        sub = sub.filter(pl.col("cls") == cls)
    if sub.height:
        pos = np.searchsorted(frames, sub["frame"].to_numpy())
        col = np.asarray([DETECTION_FIELDS.index(f) for f in sub["field"].to_list()])
        np.add.at(out, (pos, col), sub["value"].to_numpy())
    return frames, out


class DetectionData(KindData):
    def __init__(self, cls: str | None = None) -> None:
        self.cls = cls

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        idx, counts = det_counts(frames_df, metric, self.cls)
        if idx.size == 0:
            return None
        return Frames(frames=idx, rows=_with_head(counts, owner, sequence),
                      series=counts[:, 1] + counts[:, 2])

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        if stat in ("TP", "FP", "FN"):
            k = ("TP", "FP", "FN").index(stat)
            return lambda r: float(r[:, HEAD + k].sum())
        return lambda r: float(det_scores(r[:, HEAD:].sum(axis=0))[stat])

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        tp, fp, fn = (int(rows[:, HEAD + k].sum()) for k in range(3))
        return {"frames": int(rows.shape[0]), "objects": tp + fn, "detections": tp + fp}


class ScalarData(KindData):
    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        import polars as pl

        sub = frames_df.filter(pl.col("metric") == metric).sort("frame")
        if sub.height == 0:
            return None
        v = sub["value"].to_numpy().astype(np.float64)
        return Frames(frames=sub["frame"].to_numpy().astype(np.int64),
                      rows=_with_head(v, owner, sequence), series=v)

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        return lambda r: float(np.mean(r[:, HEAD])) if r.shape[0] else math.nan


class PerRecordingData(KindData):
    """One value per recording (the final map): the mean over recordings."""

    per_frame = False

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        stats = sorted(str(v["stat"]) for v in result.spec.get("metrics", {}).values()
                       if v.get("metric") == metric)
        vals = np.array([[result.summary.get(f"{metric}/{s}", math.nan) for s in stats]])
        pool.payload[(-1, -1)] = stats
        return Frames(frames=np.zeros(1, np.int64), rows=_with_head(vals, owner, sequence),
                      series=np.zeros(1))

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        col = HEAD + list(pool.payload[(-1, -1)]).index(stat)
        return lambda r: float(np.nanmean(r[:, col])) if np.isfinite(r[:, col]).any() \
            else math.nan

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        return {"maps": int(rows.shape[0])}


class SumsData(KindData):
    """Kinds whose per-frame rows are sums and whose statistics are functions of pooled sums
    (``distance``, ``evidence``). The sums' keys come from the result's statistics, so every
    result of a metric has the same columns (a key absent from a frame is 0); a row is the
    frame's objects, then its sums."""

    def keys(self, stats: Sequence[str]) -> tuple[str, ...]:
        raise NotImplementedError

    def objects(self, keys: Sequence[str], sums: F64) -> F64:
        """``(T,)`` the objects each frame scored (the N of a cell, the block-length series)."""
        raise NotImplementedError

    def pooled(self, stat: str, sums: Mapping[str, float]) -> float:
        raise NotImplementedError

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        stats = [str(v["stat"]) for v in result.spec.get("metrics", {}).values()
                 if v.get("metric") == metric]
        keys = pool.payload.setdefault((-1, -1), self.keys(stats))
        idx, sums = _wide(frames_df, metric, keys)
        if idx.size == 0:
            return None
        n = self.objects(keys, sums)
        return Frames(frames=idx, rows=_with_head(np.column_stack([n, sums]), owner, sequence),
                      series=n)

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        keys = pool.payload.get((-1, -1), ())

        def run(rows: F64) -> float:
            if rows.shape[0] == 0:
                return math.nan
            tot = rows[:, HEAD + 1:].sum(axis=0)
            return self.pooled(stat, dict(zip(keys, tot.tolist(), strict=True)))
        return run

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        return {"frames": int(rows.shape[0]), "objects": int(rows[:, HEAD].sum())}


class DistanceData(SumsData):
    """``distance``: MAE / RMSE over the covered objects, coverage over the objects, class
    accuracy over the matched pairs (:func:`metrics.distance.distance_stats`)."""

    KEYS: ClassVar[tuple[str, ...]] = (
        "n_truth", "n_covered", "abs_sum", "sq_sum", "centre_abs_sum", "centre_sq_sum", "n_class",
        "n_class_correct")
    NAMES: ClassVar[Mapping[str, str]] = {
        "mae_m": "distance/mae_m", "rmse_m": "distance/rmse_m",
        "centre_mae_m": "distance_centre/mae_m", "centre_rmse_m": "distance_centre/rmse_m",
        "coverage": "distance/coverage", "class_accuracy": "class/accuracy"}

    def keys(self, stats: Sequence[str]) -> tuple[str, ...]:
        return self.KEYS

    def objects(self, keys: Sequence[str], sums: F64) -> F64:
        return sums[:, 0]

    def pooled(self, stat: str, sums: Mapping[str, float]) -> float:
        from metrics.distance import distance_stats

        if stat in ("n", "n_covered"):
            return sums["n_truth" if stat == "n" else "n_covered"]
        if stat not in self.NAMES:
            raise MetricsError(f"distance metrics have no statistic {stat!r}")
        return float(distance_stats(sums, ())[self.NAMES[stat]])


class EvidenceData(SumsData):
    """``evidence``: per class, the mean mass over its matched objects (summed masses over the
    summed objects)."""

    def keys(self, stats: Sequence[str]) -> tuple[str, ...]:
        out: dict[str, None] = {}
        for st in stats:
            cls, _, name = st.rpartition("/")
            if name == "n" or name.startswith("m_"):
                out.setdefault(f"{cls}/n", None)
            if name.startswith("m_"):
                out.setdefault(f"{cls}/sum_{name}", None)
        return tuple(out)

    def objects(self, keys: Sequence[str], sums: F64) -> F64:
        cols = [i for i, k in enumerate(keys) if k.endswith("/n")]
        return sums[:, cols].sum(axis=1) if cols else np.zeros(sums.shape[0])

    def pooled(self, stat: str, sums: Mapping[str, float]) -> float:
        cls, _, name = stat.rpartition("/")
        if f"{cls}/n" not in sums or (name != "n" and f"{cls}/sum_{name}" not in sums):
            raise MetricsError(f"evidence metrics have no statistic {stat!r}")
        n = sums[f"{cls}/n"]
        if name == "n":
            return n
        return sums[f"{cls}/sum_{name}"] / n if n else math.nan


class IndexData(KindData):
    """Kinds scored on whole sequences (tracking, AP): a row is a frame's position; the
    statistic gathers each (owner, sequence)'s chosen positions and scores them."""

    def score(self, parts: Sequence[Part], params: Mapping[str, Any], pool: Pool) \
            -> Mapping[str, float]:
        """Every statistic over ``(payload, sorted positions, (owner, sequence))`` of several
        sequences."""
        raise NotImplementedError

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        def run(rows: F64) -> float:
            key = rows[:, :3].astype(np.int64).tobytes()
            if key not in pool.memo:
                parts = []
                for owner, seq in sorted({(int(o), int(s)) for o, s in rows[:, :2]}):
                    sel = (rows[:, 0] == owner) & (rows[:, 1] == seq)
                    parts.append((pool.payload[(owner, seq)],
                                  np.sort(rows[sel, 2].astype(np.int64)), (owner, seq)))
                pool.memo[key] = self.score(parts, params, pool)
            return float(pool.memo[key].get(stat, math.nan))
        return run


def tracking_sequences(result: SavedResult, metric: str, frames_df: Any) -> dict[str, Any]:
    """The saved ``tracking`` sequences of a result, by group (``all`` or a class)."""
    import polars as pl

    from metrics.tracking import SequenceData  # scipy.optimize

    frames_of = frames_df.filter(pl.col("metric") == metric).filter(pl.col("key") == "n_gt")
    frames = sorted(int(f) for f in frames_of["frame"].to_list())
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


def _whole_copies(idx: I64, num_frames: int) -> int:
    """``k`` when the sorted positions ``idx`` hold every frame exactly ``k`` times, else 0."""
    if num_frames == 0 or idx.size == 0 or idx.size % num_frames:
        return 0
    k = idx.size // num_frames
    counts = np.bincount(idx, minlength=num_frames)
    return k if counts.size == num_frames and bool(np.all(counts == k)) else 0


class TrackingData(IndexData):
    """Sequences rebuilt from the chosen frames (in time order, repeats adjacent, ids relabelled)
    and combined the TrackEval way; resampling frames nudges association scores (AssA, IDF1)
    upwards, see :mod:`metrics.bootstrap`."""

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        import polars as pl

        seqs = tracking_sequences(result, metric, frames_df)
        n = next(iter(seqs.values())).num_frames if seqs else 0
        if n == 0:
            return None
        pool.payload[(owner, sequence)] = seqs
        counts = frames_df.filter(pl.col("metric") == metric).pivot(
            on="key", index="frame", values="value").sort("frame")
        counts = counts.filter(pl.col("n_gt").is_not_null())  # frames without truth: unscored
        n_gt = counts["n_gt"].to_numpy().astype(np.float64)
        n_pred = counts["n_pred"].to_numpy().astype(np.float64)
        values = np.stack([np.arange(n, dtype=np.float64), n_gt, n_pred], axis=1)
        return Frames(frames=counts["frame"].to_numpy().astype(np.int64),
                      rows=_with_head(values, owner, sequence), series=n_gt + n_pred)

    def score(self, parts: Sequence[Part], params: Mapping[str, Any], pool: Pool) \
            -> Mapping[str, float]:
        from metrics.tracking import combine_results, evaluate_sequence, sequence_from_frames

        threshold = float(params.get("core_threshold", 0.5))
        memo = pool.parts
        results = []
        for seqs, idx, (owner, sequence) in parts:
            for g, q in seqs.items():
                copies = _whole_copies(idx, q.num_frames)
                if copies:
                    # A recording drawn whole k times (a cluster bootstrap) is k recordings:
                    # k copies of its evaluation, combined as TrackEval combines sequences.
                    # (Its frames repeated in place would count each ID switch once.)
                    key = (owner, sequence, g, b"whole")
                    if key not in memo:
                        memo[key] = evaluate_sequence(q, threshold=threshold)
                    results.extend([memo[key]] * copies)
                    continue
                seq = sequence_from_frames(
                    gt_ids=[q.gt_ids[i] for i in idx], pred_ids=[q.pred_ids[i] for i in idx],
                    similarity=[q.similarity[i] for i in idx])
                results.append(evaluate_sequence(seq, threshold=threshold))
        if not results:
            return {}
        return {k: float(v) for k, v in combine_results(results).summary().items()}

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        return {"frames": int(rows.shape[0]), "objects": int(rows[:, HEAD + 1].sum())}


class TrajectoryData(KindData):
    """One row per pose error (APE) or pose pair (RPE); ``frame`` is the pose's stamp (ns), so
    two strategies' errors pair by time. The alignment was fitted once, on all poses."""

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        import polars as pl

        sub = frames_df.filter((pl.col("metric") == metric) & (pl.col("key") == "error"))
        if sub.height == 0:
            return None
        sub = sub.sort("frame")
        e = sub["value"].to_numpy().astype(np.float64)
        return Frames(frames=sub["frame"].to_numpy().astype(np.int64),
                      rows=_with_head(e, owner, sequence), series=e)

    def statistic(self, stat: str, pool: Pool, params: Mapping[str, Any]) -> Statistic:
        fns: dict[str, Callable[[F64], float]] = {
            "rmse": lambda e: float(np.sqrt(np.mean(e * e))), "mean": lambda e: float(np.mean(e)),
            "median": lambda e: float(np.median(e)), "std": lambda e: float(np.std(e)),
            "min": lambda e: float(np.min(e)), "max": lambda e: float(np.max(e)),
        }
        if stat not in fns:
            raise MetricsError(f"trajectory metrics have no statistic {stat!r}")
        fn = fns[stat]
        return lambda r: fn(r[:, HEAD]) if r.shape[0] else math.nan

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        return {"poses": int(rows.shape[0])}


def ap_frames_from(result: SavedResult, metric: str) -> tuple[I64, list[Any]]:
    """The saved AP frames of an ``ap`` metric (``tracks.parquet``): frame indices and one
    :class:`~metrics.ap.APFrame` each."""
    import polars as pl

    from metrics.ap import APFrame

    path = result.path / TRACKS_FILE
    try:
        df = pl.read_parquet(path).filter(pl.col("metric") == metric) if path.is_file() else None
    except (OSError, pl.exceptions.PolarsError) as err:
        raise MetricsError(f"{path}: unreadable ({err})") from err
    frames_df = pl.read_parquet(result.frames_path).filter(
        (pl.col("metric") == metric) & (pl.col("key") == "n_gt"))
    frames = np.sort(frames_df["frame"].to_numpy().astype(np.int64))
    by: dict[int, dict[str, list[Any]]] = {int(f): {"gt": [], "pred": [], "sim": []}
                                          for f in frames}
    if df is not None:
        for g, f, role, i, j, v in df.sort(["frame", "role", "i", "j"]).select(
                ["group", "frame", "role", "i", "j", "value"]).iter_rows():
            by[int(f)][str(role)].append((g, int(i), int(j), v))
    out = []
    for f in frames:
        d = by[int(f)]
        gt = sorted(d["gt"], key=lambda x: x[1])
        pred = sorted(d["pred"], key=lambda x: x[1])
        iou = np.zeros((len(gt), len(pred)))
        for _, i, j, v in d["sim"]:
            iou[i, j] = v
        out.append(APFrame(gt_classes=tuple(g for g, *_ in gt),
                           pred_classes=tuple(g for g, *_ in pred),
                           pred_scores=np.array([v for *_, v in pred], dtype=np.float64),
                           iou=iou))
    return frames, out


class APData(IndexData):
    """AP recomputed on the chosen frames (repeats kept: a frame drawn twice counts twice)."""

    def frames(self, result: SavedResult, metric: str, frames_df: Any, *, owner: int,
               sequence: int, pool: Pool) -> Frames | None:
        idx, ap_frames = ap_frames_from(result, metric)
        if idx.size == 0:
            return None
        pool.payload[(owner, sequence)] = ap_frames
        n_gt = np.array([len(f.gt_classes) for f in ap_frames], dtype=np.float64)
        n_pred = np.array([len(f.pred_classes) for f in ap_frames], dtype=np.float64)
        values = np.stack([np.arange(idx.size, dtype=np.float64), n_gt, n_pred], axis=1)
        return Frames(frames=idx, rows=_with_head(values, owner, sequence), series=n_gt + n_pred)

    def score(self, parts: Sequence[Part], params: Mapping[str, Any], pool: Pool) \
            -> Mapping[str, float]:
        from metrics.experiment.kinds.ap import ap_scores

        frames = [f for payload, idx, _ in parts for f in (payload[i] for i in idx)]
        classes = params.get("classes") or None
        return ap_scores(frames, params, classes)[0] if frames else {}

    def counts(self, rows: F64, stat: str) -> dict[str, int]:
        return {"frames": int(rows.shape[0]), "objects": int(rows[:, HEAD + 1].sum()),
                "detections": int(rows[:, HEAD + 2].sum())}


KIND_DATA: dict[str, KindData] = {
    "range": RangeData(),
    "detection": DetectionData(),
    "scalar": ScalarData(),
    "map": PerRecordingData(),
    "tracking": TrackingData(),
    "trajectory": TrajectoryData(),
    "ap": APData(),
    "distance": DistanceData(),
    "evidence": EvidenceData(),
}
"""The kinds the report knows how to resample (others: one value per recording)."""
