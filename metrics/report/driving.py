"""The driving slice's report pieces: a table per metric, the distance-error and the per-class
day/night figures, and the per-object distance listing of ``distance`` results.

* :func:`metric_tables` — a summary cut to one metric's columns (the study's tables are one
  metric each; the headline table holds every metric side by side);
* :func:`fig_distance_error` — mean absolute distance error against the true distance (bins of
  ``bin_m``) per strategy, with each bin's coverage, from the ``distance`` kind's samples;
* :func:`fig_scene_classes` — per class, a ``detection`` metric's statistic per strategy and
  scene (day vs night), with intervals;
* :func:`object_distance_lines` — every scored object of a ``distance`` metric with each
  strategy's estimated depth and distance beside the truth (the KITTI low- vs mid-level
  check: label ``z`` against each variant);
* :func:`driving_tables` — what ``report`` adds for experiments with a ``distance`` or
  ``evidence`` metric: each metric's table for the headline role and each of its tags (day,
  night), with the references quoted for that table, and the per-object distance listing.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from metrics.report.groups import Group
from metrics.report.summary import Summary, strategy_order
from metrics.results import SavedResult

__all__ = [
    "DRIVING_KINDS",
    "driving_tables",
    "fig_distance_error",
    "fig_scene_classes",
    "metric_tables",
    "object_distance_lines",
]

DRIVING_KINDS = ("distance", "evidence")
"""Kinds whose experiments get :func:`driving_tables`."""
MAX_LISTED = 40
"""report.md lists the scored objects when there are at most this many (else objects-*.md)."""


def metric_tables(summary: Summary) -> dict[str, Summary]:
    """Per metric (``<metric>/`` prefix of the column keys), the summary with its columns only;
    the references keep the values of those columns."""
    metrics: dict[str, None] = {}
    for c in summary.columns:
        metrics.setdefault(c.key.split("/", 1)[0], None)
    out = {}
    for m in metrics:
        cols = tuple(c for c in summary.columns if c.key.split("/", 1)[0] == m)
        refs = tuple(r for r in summary.references
                     if any(k.split("/", 1)[0] == m for k in r.values))
        titles = {c.title for c in cols}
        out[m] = dataclasses.replace(summary, columns=cols, references=refs, notes={
            k: v for k, v in summary.notes.items() if k in titles})
    return out


def _distance_metrics(results: Sequence[SavedResult]) -> list[str]:
    return sorted({str(v["metric"]) for r in results for v in r.spec.get("metrics", {}).values()
                   if v.get("kind") == "distance"})


def fig_distance_error(results: Sequence[SavedResult], base: Path, *,
                       bin_m: float = 5.0) -> list[Path]:
    """Distance error against true distance per strategy (one figure per distance metric)."""
    import matplotlib.pyplot as plt
    import polars as pl

    from metrics.report.figures import _colors, _save

    out: list[Path] = []
    strategies = strategy_order(results)
    colors = _colors(strategies)
    for metric in _distance_metrics(results):
        fig, (ax, cov) = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1.3]})
        top = 0.0
        for s in strategies:
            dfs = [pl.read_parquet(r.samples_path).filter(pl.col("metric") == metric)
                   for r in results if r.strategy == s and r.samples_path.is_file()]
            if not dfs:
                continue
            df = pl.concat(dfs)
            truth, est = df["truth_m"].to_numpy(), df["pred_m"].to_numpy()
            if truth.size == 0:
                continue
            edges = np.arange(0.0, float(np.nanmax(truth)) + bin_m, bin_m)
            k = np.clip(np.digitize(truth, edges) - 1, 0, edges.size - 2)
            got = np.isfinite(est)
            centres, mae, share = [], [], []
            for b in range(edges.size - 1):
                sel = k == b
                if not sel.any():
                    continue
                centres.append(edges[b] + bin_m / 2)
                ok = sel & got
                mae.append(float(np.mean(np.abs(est[ok] - truth[ok]))) if ok.any() else math.nan)
                share.append(100.0 * float(ok.sum()) / float(sel.sum()))
            label = next((str(r.spec.get("label", s)) for r in results if r.strategy == s), s)
            if np.isfinite(mae).any():
                ax.plot(centres, mae, marker="o", ms=3, lw=1.3, color=colors[s], label=label)
            cov.plot(centres, share, lw=1.0, color=colors[s])
            top = max(top, float(edges[-1]))
        title = next((str(v["title"]) for r in results for v in r.spec.get("metrics", {}).values()
                      if v.get("metric") == metric), metric)
        ax.set_title(f"{title}: error against true distance ({bin_m:g} m bins)", fontsize=10)
        ax.set_ylabel("mean |estimate − truth| (m)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        cov.set_ylabel("coverage (%)", fontsize=8)
        cov.set_xlabel("true distance to the nearest box point (m)", fontsize=8)
        cov.set_ylim(0, 105)
        cov.set_xlim(0, max(top, bin_m))
        cov.grid(alpha=0.3)
        fig.tight_layout()
        out += _save(fig, base.with_name(f"{base.name}-{metric}"))
    return out


def fig_scene_classes(tables: Mapping[str, Mapping[str, Mapping[str, Summary]]],
                      stats: Sequence[tuple[str, str]], base: Path) -> list[Path]:
    """``tables[scene][metric][class]`` per-class summaries (``class_summaries`` over each
    scene's recordings); ``stats`` the (metric, statistic) panels, e.g. precision of the
    class-aware metric and the miss rate of the class-agnostic one. One row of panels per
    statistic, one panel per class: a bar per strategy and scene, with its interval."""
    import matplotlib.pyplot as plt

    from metrics.report.figures import _colors, _save

    scenes = list(tables)
    panels = [(m, st) for m, st in stats if all(m in tables[sc] for sc in scenes)]
    if not scenes or not panels:
        return []
    classes = sorted({c for sc in scenes for m, _ in panels for c in tables[sc][m]})
    first = next(iter(tables[scenes[0]][panels[0][0]].values()))
    strategies = first.strategies
    colors = _colors(strategies)
    fig, axes = plt.subplots(len(panels), len(classes), squeeze=False,
                             figsize=(max(4.0, 0.55 * len(strategies) * len(scenes)) * len(classes),
                                      2.9 * len(panels)))
    width = 0.8 / max(1, len(scenes))
    hatches = ("", "//", "..", "xx")
    x = np.arange(len(strategies))
    for row, (metric, stat) in enumerate(panels):
        for col, cls in enumerate(classes):
            ax = axes[row, col]
            for k, sc in enumerate(scenes):
                summ = tables[sc][metric].get(cls)
                if summ is None:
                    continue
                cells = [summ.cells.get((s, stat)) for s in strategies]
                vals = np.array([c.value if c else math.nan for c in cells])
                lo = np.array([c.low if c else math.nan for c in cells])
                hi = np.array([c.high if c else math.nan for c in cells])
                err = np.vstack([np.nan_to_num(vals - lo), np.nan_to_num(hi - vals)])
                ax.bar(x + (k - (len(scenes) - 1) / 2) * width, np.nan_to_num(vals), width,
                       yerr=err, capsize=2, color=[colors[s] for s in strategies],
                       hatch=hatches[k % len(hatches)], edgecolor="black", linewidth=0.4,
                       label=sc)
            label = next((c.label for c in first.columns if c.key == stat), stat)
            ax.set_title(f"{cls}: {label} (%) — {metric}", fontsize=8)
            ax.set_xticks(x, [first.labels.get(s, s) for s in strategies], rotation=35,
                          ha="right", fontsize=6)
            ax.grid(axis="y", alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7, title="bars: " + " / ".join(
                    f"{sc} {hatches[k] or 'plain'}" for k, sc in enumerate(scenes)),
                    title_fontsize=6)
    fig.suptitle("Per class, day vs night (95 % bootstrap intervals)", fontsize=10)
    fig.tight_layout()
    return _save(fig, base)


def _objects(result: SavedResult, metric: str) -> list[dict[str, str]]:
    path = result.path / f"objects-{metric}.csv"
    if not path.is_file():
        return []
    return list(csv.DictReader(io.StringIO(path.read_text())))


def object_distance_lines(results: Sequence[SavedResult], *, metric: str = "distance",
                          recording: str | None = None) -> list[str]:
    """A Markdown table: per scored object (recording, frame, id, class), the truth's depth
    ``z`` in the camera frame and distance to its nearest point, then each strategy's estimated
    depth ``z`` (and distance), ``–`` where it gave none."""
    chosen = [r for r in results if recording in (None, r.recording)]
    strategies = strategy_order(chosen)
    labels = {r.strategy: str(r.spec.get("label", r.strategy)) for r in chosen}
    table: dict[tuple[str, int, str], dict[str, Any]] = {}
    for r in chosen:
        for row in _objects(r, metric):
            key = (r.recording, int(row["frame"]), row["id"])
            entry = table.setdefault(key, {"class": row["class"], "true_z": row["true_z_m"],
                                           "nearest": row["true_nearest_m"]})
            entry[r.strategy] = (row["est_z_m"], row["est_range_m"])
    head = ["recording", "frame", "id", "class", "true depth z (m)", "true nearest (m)",
            *(f"{labels[s]}: z / distance (m)" for s in strategies)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def num(v: str) -> str:
        x = float(v)
        return f"{x:.2f}" if math.isfinite(x) else "–"

    for (rec, frame, ident), e in sorted(table.items()):
        cells = [rec, str(frame), ident, e["class"], num(e["true_z"]), num(e["nearest"])]
        for s in strategies:
            z, d = e.get(s, ("nan", "nan"))
            cells.append(f"{num(z)} / {num(d)}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def driving_tables(results: Sequence[SavedResult], groups: Sequence[Group], head: Group,
                   tables: Mapping[str, Summary], out_dir: Path,
                   write: Callable[[Path, str], Path]) -> tuple[list[str], list[Path]]:
    """report.md's driving sections and the files behind them (nothing for other
    experiments): per metric, ``metric-<metric>-<group>.md`` for the headline role and each of
    its tags; per ``distance`` metric, ``objects-<metric>.md`` over the headline role."""
    from metrics.report.tables import markdown_table

    kinds = {str(v.get("kind")) for r in results for v in r.spec.get("metrics", {}).values()}
    if not kinds & set(DRIVING_KINDS):
        return [], []
    chosen = [head, *(g for g in groups if g.kind == "tag" and g.role == head.role)]
    md: list[str] = []
    files: list[Path] = []
    per_group = {g.name: metric_tables(tables[g.name]) for g in chosen}
    for metric, summ in per_group[head.name].items():
        title = summ.columns[0].title if summ.columns else metric
        for g in chosen:
            t = per_group[g.name].get(metric)
            if t is None:
                continue
            text = markdown_table(t)
            files.append(write(out_dir / f"metric-{metric}-{g.name}.md", text))
            md += [f"## {title} ({g.name})", "", text, ""]
    for metric in _distance_metrics(results):
        lines = object_distance_lines([r for r in results if r.recording in head.recordings],
                                      metric=metric)
        if len(lines) <= 2:
            continue
        files.append(write(out_dir / f"objects-{metric}.md", "\n".join(lines) + "\n"))
        md += [f"## Objects of {metric}: estimated depth z / distance beside the truth", ""]
        md += (lines if len(lines) - 2 <= MAX_LISTED else
               [f"{len(lines) - 2} objects: [objects-{metric}.md](objects-{metric}.md)"])
        md.append("")
    return md, files
