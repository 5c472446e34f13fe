"""Report figures: bars, per-frame errors, fused vs true distance, maps, per-class bars.

Report figures (PNG at 150 dpi and PDF): bars, per-frame errors, fused vs true distance,
occupancy maps, per-class detection bars.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fusion.errors import FusionError
from fusion.grid import load_map_server
from metrics.errors import MetricsError
from metrics.maps import resample_to
from metrics.report.summary import (
    Cell,
    Summary,
    display_unit,
    is_fraction,
    read_frames,
    strategy_order,
)
from metrics.report.tables import arrow, fmt
from metrics.results import SavedResult
from replay.palette import strategy_rgb
from replay.products import Grid

__all__ = ["fig_bars", "fig_classes", "fig_errors", "fig_maps", "fig_matrix", "fig_scatter"]


def fig_classes(tables: Mapping[str, Summary], base: Path) -> list[Path]:
    """Per-class bars (precision, FP rate, miss rate) per strategy, with intervals."""
    import matplotlib.pyplot as plt

    first = next(iter(tables.values()))
    keys = [c for c in first.columns if is_fraction(c.unit)]
    classes = list(tables)
    strategies = first.strategies
    colors = _colors(strategies)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.4), squeeze=False)
    width = 0.8 / max(1, len(strategies))
    x = np.arange(len(classes))
    for ax, col in zip(axes[0], keys, strict=True):
        for k, s in enumerate(strategies):
            cells = [tables[c].cells[(s, col.key)] for c in classes]
            vals, err = _errors(cells)
            ax.bar(x + (k - (len(strategies) - 1) / 2) * width, np.nan_to_num(vals), width,
                   yerr=err, capsize=2, color=colors[s], label=first.labels.get(s, s))
        ax.set_xticks(x, classes, fontsize=8)
        ax.set_title(f"{col.label} ({col.unit}) {arrow(col)}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{first.columns[0].title}: per class", fontsize=10)
    fig.tight_layout()
    return _save(fig, base)


def _errors(cells: Sequence[Cell]) -> tuple[Any, Any]:
    """Bar heights and error bars: the interval where it means something, ± std over seeds,
    none where there are too few units."""
    vals = np.array([c.value for c in cells])
    lo = np.array([c.low if c.meaningful else c.value for c in cells])
    hi = np.array([c.high if c.meaningful else c.value for c in cells])
    for k, c in enumerate(cells):
        if c.std is not None and math.isfinite(c.std):
            lo[k], hi[k] = c.value - c.std, c.value + c.std
    # a point outside its interval (flagged § in the tables) gets no bar on that side
    return vals, np.maximum(0.0, np.vstack([np.nan_to_num(vals - lo),
                                            np.nan_to_num(hi - vals)]))


def _save(fig: Any, base: Path) -> list[Path]:
    import matplotlib.pyplot as plt

    out = []
    for ext, kwargs in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        path = base.with_suffix(f".{ext}")
        fig.savefig(path, bbox_inches="tight", **kwargs)
        out.append(path)
    plt.close(fig)
    return out


def _by_order(results: Sequence[SavedResult], recording: str) -> list[SavedResult]:
    order = {s: i for i, s in enumerate(strategy_order(results))}
    return sorted((r for r in results if r.recording == recording),
                  key=lambda r: order[r.strategy])


def _colors(strategies: Sequence[str]) -> dict[str, Any]:
    """Each strategy's colour (its place in the experiment), as in the Rerun blueprint."""
    return {s: tuple(v / 255 for v in strategy_rgb(i)) for i, s in enumerate(strategies)}


def fig_bars(summary: Summary, base: Path) -> list[Path]:
    import matplotlib.pyplot as plt

    cols = summary.columns
    ncols = min(3, len(cols))
    nrows = math.ceil(len(cols) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
    colors = _colors(summary.strategies)
    x = np.arange(len(summary.strategies))
    for ax, col in zip(axes.flat, cols, strict=False):
        vals, err = _errors([summary.cells[(s, col.key)] for s in summary.strategies])
        ax.bar(x, np.nan_to_num(vals), yerr=err, capsize=3,
               color=[colors[s] for s in summary.strategies])
        ax.set_xticks(x, [summary.labels.get(s, s) for s in summary.strategies],
                      rotation=30, ha="right", fontsize=8)
        unit = f" ({col.unit})" if col.unit else ""
        ax.set_title(f"{col.title}\n{col.label}{unit} {arrow(col)}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(cols):]:
        ax.set_visible(False)
    pct = round(summary.confidence * 100)
    fig.suptitle(f"Strategies over {summary.over}\n(bars: {pct} % bootstrap intervals)",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, base)


def fig_errors(results: Sequence[SavedResult], recording: str, base: Path) -> list[Path]:
    import matplotlib.pyplot as plt
    import polars as pl

    mine = _by_order(results, recording)
    metrics = sorted({str(s["metric"]) for r in mine for s in r.spec.get("metrics", {}).values()
                      if s.get("kind") == "range"})
    if not mine or not metrics:
        return []
    fig, axes = plt.subplots(len(metrics), 1, figsize=(8, 2.6 * len(metrics)), squeeze=False,
                             sharex=True)
    colors = _colors(strategy_order(results))
    t0: int | None = None
    for ax, metric in zip(axes[:, 0], metrics, strict=True):
        for r in mine:
            df = read_frames(r).filter(pl.col("metric") == metric)
            wide = df.pivot(on="key", index=["frame", "stamp_ns"], values="value").sort("frame")
            if "n" not in wide.columns or wide.height == 0:
                continue
            n = wide["n"].to_numpy()
            sq = wide["sq_sum"].to_numpy()
            stamps = wide["stamp_ns"].to_numpy()
            t0 = int(stamps[0]) if t0 is None else t0
            with np.errstate(invalid="ignore", divide="ignore"):
                rmse = np.sqrt(sq / n)
            ax.plot((stamps - t0) / 1e9, rmse, label=str(r.spec.get("label", r.strategy)),
                    color=colors[r.strategy], lw=1.2)
        title = next((str(s["title"]) for s in mine[0].spec.get("metrics", {}).values()
                      if s.get("metric") == metric), metric)
        ax.set_title(f"{recording}: {title}", fontsize=9)
        ax.set_ylabel("RMSE per frame (m)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    return _save(fig, base)


def fig_scatter(results: Sequence[SavedResult], base: Path) -> list[Path]:
    """Fused vs true distance per strategy over the first range metric (the study's Fig. 36)."""
    import matplotlib.pyplot as plt
    import polars as pl

    metric = None
    for r in results:
        for s in r.spec.get("metrics", {}).values():
            if s.get("kind") == "range":
                metric = str(s["metric"])
                break
        if metric:
            break
    if metric is None:
        return []
    strategies = strategy_order(results)
    ncols = min(3, len(strategies))
    nrows = math.ceil(len(strategies) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 3.4 * nrows), squeeze=False)
    colors = _colors(strategies)
    title = metric
    for ax, s in zip(axes.flat, strategies, strict=False):
        mine = [r for r in results if r.strategy == s]
        dfs = [pl.read_parquet(r.samples_path).filter(pl.col("metric") == metric)
               for r in mine if r.samples_path.is_file()]
        if not dfs:
            continue
        df = pl.concat(dfs)
        t, p = df["truth_m"].to_numpy(), df["pred_m"].to_numpy()
        ax.scatter(t, p, s=2, alpha=0.25, color=colors[s], rasterized=True)
        top = max(float(np.nanmax(t)) if t.size else 1.0, 0.5)
        ax.plot([0, top], [0, top], "k--", lw=0.8)
        ax.set_xlim(0, top * 1.02)
        ax.set_ylim(0, top * 1.02)
        ax.set_aspect("equal")
        ax.set_title(str(mine[0].spec.get("label", s)), fontsize=9)
        ax.set_xlabel("true distance (m)", fontsize=8)
        ax.set_ylabel("fused distance (m)", fontsize=8)
        ax.grid(alpha=0.3)
        title = next((str(v["title"]) for v in mine[0].spec.get("metrics", {}).values()
                      if v.get("metric") == metric), metric)
    for ax in list(axes.flat)[len(strategies):]:
        ax.set_visible(False)
    fig.suptitle(f"Fused vs true distance — {title}", fontsize=10)
    fig.tight_layout()
    return _save(fig, base)


def fig_maps(results: Sequence[SavedResult], recording: str, base: Path) -> list[Path]:
    import matplotlib.pyplot as plt

    mine = _by_order(results, recording)
    entries = []
    truth_path = None
    for r in mine:
        for metric, tpath in r.spec.get("truth_maps", {}).items():
            npz = r.path / f"map-{metric}.npz"
            if npz.is_file():
                entries.append((r, npz))
                truth_path = truth_path or tpath
                break
    if not entries or truth_path is None:
        return []
    try:
        truth = load_map_server(truth_path)
    except FusionError as err:
        raise MetricsError(f"truth map of {recording}: {err}") from err
    n = len(entries) + 1
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    h, w = truth.occupied.shape
    ox, oy = truth.origin_xy_m
    extent = (ox, ox + w * truth.resolution_m, oy, oy + h * truth.resolution_m)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.0 * ncols, 3.9 * nrows), squeeze=False)
    grey = np.full(truth.occupied.shape, 0.8)
    grey[truth.free] = 1.0
    grey[truth.occupied] = 0.0
    axes[0, 0].imshow(grey, origin="lower", cmap="gray", vmin=0, vmax=1, extent=extent)
    axes[0, 0].set_title("ground truth", fontsize=9)
    for ax, (r, npz) in zip(list(axes.flat)[1:], entries, strict=False):
        with np.load(npz) as data:
            grid = Grid(stamp_ns=0, frame_id="map", resolution_m=float(data["resolution_m"]),
                        origin_xy_m=(float(data["origin_xy_m"][0]),
                                     float(data["origin_xy_m"][1])),
                        probability=data["probability"])
        prob = resample_to(grid, truth)
        img = 1.0 - np.where(np.isfinite(prob), prob, 0.5)
        ax.imshow(img, origin="lower", cmap="gray", vmin=0, vmax=1, extent=extent)
        iou = next((v for k, v in r.summary.items() if k.endswith("/iou")), math.nan)
        ax.set_title(f"{r.spec.get('label', r.strategy)}\nIoU {fmt(iou * 100, 1)} %",
                     fontsize=9)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(f"Occupancy maps — {recording} (black occupied, white free, grey unknown)",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, base)


def fig_matrix(summary: Summary, base: Path) -> list[Path]:
    """Every pair of strategies on the primary statistic: row − column on the same frames,
    coloured by the difference (blue: the row is better), with the Holm-adjusted p-value."""
    import matplotlib.pyplot as plt

    col = next((c for c in summary.columns if c.key == summary.primary), None)
    if col is None or not summary.matrix:
        return []
    names = list(summary.strategies)
    n = len(names)
    diff = np.full((n, n), np.nan)
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            p = summary.matrix.get((a, b))
            if p is not None:
                diff[i, j] = p.difference
    # blue where the row strategy is better (lower error, or higher score)
    signed = diff if col.better == "lower" else -diff
    top = float(np.nanmax(np.abs(signed))) if np.isfinite(signed).any() else 1.0
    fig, ax = plt.subplots(figsize=(1.1 * n + 2.4, 1.0 * n + 1.6))
    ax.imshow(signed, cmap="RdBu_r", vmin=-top or -1.0, vmax=top or 1.0)
    d = 1 if is_fraction(col.unit) else 0 if col.unit == "count" else 3
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            p = summary.matrix.get((a, b))
            if p is None:
                continue
            star = "*" if p.significant else ""
            dark = abs(float(signed[i, j])) > 0.6 * top
            ax.text(j, i, f"{p.difference:+.{d}f}{star}\np={p.p_holm:.3f}", ha="center",
                    va="center", fontsize=7, color="white" if dark else "black")
    labels = [summary.labels.get(s, s) for s in names]
    ax.set_xticks(range(n), labels, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(n), labels, fontsize=8)
    colors = _colors(names)
    for ticks in (ax.get_xticklabels(), ax.get_yticklabels()):
        for t, s in zip(ticks, names, strict=True):
            t.set_color(colors[s])
    unit = f" ({display_unit(col.unit)})" if display_unit(col.unit) else ""
    ax.set_title(f"{col.title}: {col.label}{unit}, row − column\n(paired on the same frames; "
                 "p Holm-adjusted over all pairs; * p < 0.05)", fontsize=9)
    fig.tight_layout()
    return _save(fig, base)
