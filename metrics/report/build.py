"""``fusion-replay report``: tables, figures and ``report.md`` from saved results."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import click

from metrics.errors import MetricsError
from metrics.references import Reference, references_for, references_from_list
from metrics.report.driving import driving_tables, fig_distance_error, fig_scene_classes
from metrics.report.figures import (
    fig_bars,
    fig_classes,
    fig_errors,
    fig_maps,
    fig_matrix,
    fig_scatter,
)
from metrics.report.groups import Group, headline, recording_roles, report_groups
from metrics.report.latex import class_latex, latex_compact, latex_table
from metrics.report.options import merge_options
from metrics.report.summary import Summary, class_summaries, long_table, summarise
from metrics.report.tables import (
    by_recording_markdown,
    class_markdown,
    diff_latex,
    diff_markdown,
    diff_rows,
    markdown_table,
    paired_markdown,
    paired_rows,
    seeds_markdown,
)
from metrics.results import SavedResult, find_results, read_listing
from replay.progress import long_step

__all__ = ["ReportResult", "build_report", "report"]


@dataclass(frozen=True, slots=True, kw_only=True)
class ReportResult:
    out_dir: Path
    report_md: Path
    markdown_table: str
    files: tuple[Path, ...]


def _write(path: Path, text: str) -> Path:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def _load(dirs: Sequence[Path]) -> list[SavedResult]:
    out: dict[tuple[str, str, int | None], SavedResult] = {}
    for d in dirs:
        for r in find_results(d):
            key = (r.recording_sha256, r.strategy, r.seed if r.seeded else None)
            if key in out and out[key].config_sha256 != r.config_sha256:
                raise MetricsError(
                    f"strategy {r.strategy!r} on {r.recording} has two configs "
                    f"({out[key].path} and {r.path}); compare them with --baseline")
            out.setdefault(key, r)
    return sorted(out.values(), key=lambda r: (r.recording, r.strategy, r.seed))


def _references(dirs: Sequence[Path]) -> tuple[Reference, ...]:
    """The quoted references the experiments of ``dirs`` declare (once each)."""
    out: list[Reference] = []
    seen: set[str] = set()
    for d in dirs:
        listing = read_listing(d)
        for r in references_from_list(listing.get("references"),
                                      where=f"{d}/experiment.json: references"):
            key = repr(sorted(r.as_dict().items()))
            if key not in seen:
                seen.add(key)
                out.append(r)
    return tuple(out)


def _names(dirs: Sequence[Path]) -> Any:
    """The strategies' labels and short labels as the experiments name them now (a label
    changed after a result was cached is still shown)."""
    labels: dict[str, str] = {}
    short: dict[str, str] = {}
    for d in dirs:
        for s in read_listing(d).get("strategies", []):
            if isinstance(s, dict) and "name" in s:
                labels.setdefault(str(s["name"]), str(s.get("label", s["name"])))
                if s.get("short"):
                    short.setdefault(str(s["name"]), str(s["short"]))

    def apply(summary: Summary) -> Summary:
        mine = set(summary.strategies)
        return replace(summary,
                       labels={**summary.labels, **{k: v for k, v in labels.items() if k in mine}},
                       short_labels={**summary.short_labels,
                                     **{k: v for k, v in short.items() if k in mine}})
    return apply


def _quoting(summary: Summary, refs: Sequence[Reference], *, headline: bool) -> Summary:
    return replace(summary, references=references_for(refs, summary.scope, headline=headline))


def _class_tables(results: Sequence[SavedResult], group: Group, refs: Sequence[Reference],
                  *, headline: bool, **kw: Any) -> dict[str, dict[str, Summary]]:
    """Per detection metric, its per-class tables over the group's recordings."""
    det_metrics = sorted({m for r in results for m in r.spec.get("classes", {})
                          for v in r.spec.get("metrics", {}).values()
                          if v.get("metric") == m and v.get("kind") == "detection"})
    out = {}
    for m in det_metrics:
        t = class_summaries(results, m, recordings=group.recordings, scope=group.name,
                            title=group.title, **kw)
        if not t:
            continue
        quoted = references_for(refs, group.name, headline=headline)
        out[m] = {cls: replace(summ, quoted_prefix=f"{m}/{cls}/", references=tuple(
            r for r in quoted if any(k.startswith(f"{m}/{cls}/") for k in r.values)))
            for cls, summ in t.items()}  # fmt: skip
    return out


def figure_caption(stem: str, top: Summary) -> str:
    """What a figure of the report shows, in a sentence."""
    pct = round(top.confidence * 100)
    col = next((c for c in top.columns if c.key == top.primary), None)
    what = f"{col.title}: {col.label}" if col is not None else "the primary statistic"
    base = top.labels.get(top.baseline or "", top.baseline or "")
    if stem == "bars":
        return (f"Every statistic per strategy over {top.over}; error bars: {pct} % "
                "block-bootstrap intervals (none where fewer than 5 independent units; ± the "
                "standard deviation over seeds).")
    if stem == "paired":
        return (f"{what} of every pair of strategies, row minus column, on the same frames of "
                f"{top.over}, with Holm-adjusted p-values over all pairs (* below 0.05); blue: "
                "the row strategy is better" + (f"; the {base} column is the table's Δ column."
                                               if base else "."))
    if stem.startswith("errors-"):
        return (f"Per-frame RMSE of each range metric on recording {stem[7:]}, one line per "
                "strategy in the colours of the figures and of the Rerun recording.")
    if stem.startswith("maps-"):
        return (f"Final occupancy map of each strategy on recording {stem[5:]} (black "
                "occupied, white free, grey unknown) beside the ground-truth map; IoU above "
                "each.")
    if stem == "scatter":
        return (f"Fused (predicted) against true range of every scored beam of the first range "
                f"metric over {top.over}; dashed: predicted = true.")
    if stem.startswith("scenes-"):
        return (f"Precision, FP rate and miss rate per class of {stem[7:]}, each tag of the "
                f"{top.scope} role (hatching) beside the others, per strategy, with {pct} % "
                "block-bootstrap intervals.")
    if stem.startswith("distance-"):
        return (f"Mean absolute error of each strategy's object distance ({stem[9:]}) against "
                f"the true distance to the nearest point of the object's 3D box over {top.over}, "
                "in bins of the true distance; beneath, the share of objects that got a "
                "distance.")
    if stem.startswith("classes-"):
        return (f"Precision, FP rate and miss rate per class of {stem[8:]} over {top.over}, "
                f"with {pct} % block-bootstrap intervals.")
    return stem


def build_report(dirs: Sequence[Path], out_dir: Path, *, baseline: Path | None = None,
                 seed: int = 0, resamples: int = 1000, confidence: float = 0.95,
                 figures: bool = True, against: str | None = None) -> ReportResult:
    """Tables, figures and ``report.md`` from the saved results in ``dirs``.

    The headline table (``summary.tex``, ``report.md``'s first table, ``bars``, what
    ``compare`` prints) is the test role's; every role, tag and recording has its own table,
    and no table pools two roles. Every strategy is compared with the baseline strategy
    (``against``, else the experiment's ``[report] baseline``) on the same frames."""
    import matplotlib as mpl

    mpl.use("Agg")
    results = _load(dirs)
    refs = _references(dirs)
    groups = report_groups(results, recording_roles(dirs))
    head = headline(groups)
    options = merge_options(read_listing(d).get("report", {}) for d in dirs)
    base_strategy = against or options.baseline
    if base_strategy is not None and base_strategy not in {r.strategy for r in results}:
        raise MetricsError(f"baseline strategy {base_strategy!r} has no results (strategies: "
                           f"{', '.join(sorted({r.strategy for r in results}))})")
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    long = long_table(results)
    long.write_parquet(out_dir / "long.parquet", statistics=False)
    files.append(out_dir / "long.parquet")
    files.append(_write(out_dir / "long.csv", long.write_csv(float_precision=6)))
    kw: dict[str, Any] = {"seed": seed, "resamples": resamples, "confidence": confidence}
    named = _names(dirs)
    # The tables' bootstrap dominates (tracking cells re-score every resample): a bar on a
    # terminal, a status line every few seconds otherwise.
    steps = 2 * len(groups) + (1 if figures else 0)
    bar = long_step(f"report {out_dir}", total=steps, unit="table")
    tables = {}
    for g in groups:
        tables[g.name] = named(_quoting(summarise(
            results, scope=g.name, recordings=g.recordings, title=g.title,
            baseline=base_strategy, primary=options.primary, matrix=g is head, **kw),
            refs, headline=g is head))  # fmt: skip
        bar.update(1)
    top = tables[head.name]
    md_head = markdown_table(top)
    md = ["# Summary", ""]
    for g in groups:
        what = {"role": "role", "tag": "tag", "recording": "recording"}[g.kind]
        md += [f"## {g.name} ({what}{', headline' if g is head else ''})", "",
               markdown_table(tables[g.name])]
    by_rec = by_recording_markdown(groups, tables)
    md += ["## Per recording, grouped by role", "", by_rec]
    files.append(_write(out_dir / "summary.md", "\n".join(md)))
    tex: dict[str, Any] = {"caption": options.caption, "siunitx": options.siunitx}
    full_label = f"tab:{options.label}" if options.label else f"tab:summary-{head.name}"
    files.append(_write(out_dir / "summary.tex", latex_table(top, label=options.label, **tex)))
    files.append(_write(out_dir / "summary-compact.tex", latex_compact(
        top, columns=options.compact, caption=options.caption, label=options.label,
        full_label=full_label)))
    files.append(_write(out_dir / "recordings.md", by_rec))
    seeds_md = seeds_markdown(top)
    if seeds_md is not None:
        files.append(_write(out_dir / "seeds.md", seeds_md))
    paired_md = paired_markdown(top)
    if paired_md is not None:
        import polars as pl

        files.append(_write(out_dir / "paired.md", paired_md))
        files.append(_write(out_dir / "paired.csv", pl.DataFrame(paired_rows(top)).write_csv(
            float_precision=6)))
    for g in groups:
        label = f"{options.label}-{g.name}" if options.label else ""
        files.append(_write(out_dir / f"summary-{g.name}.tex",
                            latex_table(tables[g.name], label=label, **tex)))
        files.append(_write(out_dir / f"summary-{g.name}.md", markdown_table(tables[g.name])))
    class_md: list[str] = []
    class_files: list[str] = []
    head_classes: dict[str, dict[str, Summary]] = {}
    tag_classes: dict[str, dict[str, dict[str, Summary]]] = {}
    bar.update(sum(1 for g in groups if g.kind not in ("role", "tag")))
    for g in (x for x in groups if x.kind in ("role", "tag")):
        ct = _class_tables(results, g, refs, headline=g is head, **kw)
        bar.update(1)
        if g is head:
            head_classes = ct
        elif g.kind == "tag" and g.role == head.role and ct:
            tag_classes[str(g.tag)] = ct
        for m, t in ct.items():
            text = class_markdown(t)
            stem = f"classes-{m}" if g is head else f"classes-{m}-{g.name}"
            if g is head or (g.kind == "tag" and g.role == head.role):
                class_md += [f"## Per class: {m} ({g.name})", "", text]
            class_files.append(stem)
            files.append(_write(out_dir / f"{stem}.md", text))
            files.append(_write(out_dir / f"{stem}.tex", class_latex(t, label=(
                f"{options.label}-{stem}" if options.label else ""))))
    figs: list[Path] = []
    if figures:
        fig_dir = out_dir / "figures"
        fig_dir.mkdir(exist_ok=True)
        for m, t in head_classes.items():
            figs += fig_classes(t, fig_dir / f"classes-{m}")
            if len(tag_classes) > 1:  # e.g. day and night
                figs += fig_scene_classes(tag_classes,
                                          [(m, st) for st in ("precision", "fp_rate",
                                                              "miss_rate")],
                                          fig_dir / f"scenes-{m}")
        figs += fig_distance_error([r for r in results if r.recording in head.recordings],
                                   fig_dir / "distance")
        figs += fig_bars(top, fig_dir / "bars")
        figs += fig_matrix(top, fig_dir / "paired")
        for rec in (g.name for g in groups if g.kind == "recording"):
            figs += fig_errors(results, rec, fig_dir / f"errors-{rec}")
            figs += fig_maps(results, rec, fig_dir / f"maps-{rec}")
        figs += fig_scatter([r for r in results if r.recording in head.recordings],
                            fig_dir / "scatter")
        bar.update(1)
    bar.close()
    files += figs
    diff_md = None
    if baseline is not None:
        base_results = _load([baseline])
        base_groups = {g.name: g for g in report_groups(base_results, recording_roles([baseline]))
                       if g.kind == "role"}
        rows = []
        for g in (x for x in groups if x.kind == "role" and x.name in base_groups):
            bg = base_groups[g.name]
            old = summarise(base_results, scope=bg.name, recordings=bg.recordings, **kw)
            rows += [{"role": g.name, **row} for row in diff_rows(old, tables[g.name])]
        diff_md = diff_markdown(rows)
        files.append(_write(out_dir / "diff.md", diff_md))
        files.append(_write(out_dir / "diff.tex", diff_latex(rows)))
        import polars as pl

        files.append(_write(out_dir / "diff.csv", pl.DataFrame(rows).write_csv(
            float_precision=6)))
    driving_md, driving_files = driving_tables(results, groups, head, tables, out_dir,
                                               write=_write)
    files += driving_files
    # report.md
    rel = [f.relative_to(out_dir) for f in files]
    recordings = sorted({r.recording for r in results})
    roles = ", ".join(f"{g.name}: {', '.join(g.recordings)}" for g in groups if g.kind == "role")
    lines = ["# Experiment report", "",
             f"{len(results)} results: {len(recordings)} recordings × "
             f"{len({r.strategy for r in results})} strategies. Roles — {roles}. The first "
             f"table is the {head.name} role's; no table pools two roles.", "", md_head,
             *class_md, *driving_md, "## Per recording", "", by_rec,
             *(["## Seeds", "", seeds_md] if seeds_md is not None else []),
             *([f"## Against {top.labels.get(top.baseline or '', top.baseline)} (paired)", "",
                paired_md, "[paired.csv](paired.csv)", ""] if paired_md is not None else [])]
    if diff_md is not None:
        lines += ["## Difference to the baseline", "", f"Baseline: `{baseline}` (per role)", "",
                  diff_md, "[diff.md](diff.md) · [diff.tex](diff.tex) · [diff.csv](diff.csv)",
                  ""]
    lines += ["## Tables", "", "- [summary.md](summary.md) (each role, tag and recording)",
              "- LaTeX (`table` environments with caption and label; booktabs): "
              "[summary.tex](summary.tex) (headline), [summary-compact.tex](summary-compact.tex) "
              "(one column)"
              + "".join(f", [summary-{g.name}.tex](summary-{g.name}.tex)" for g in groups),
              "- long table: [long.csv](long.csv), [long.parquet](long.parquet)",
              *(f"- per class: [{c}.md]({c}.md), [{c}.tex]({c}.tex)" for c in class_files), ""]
    if figs:
        lines += ["## Figures", ""]
        k = 0
        for p in rel:
            if p.suffix == ".png":
                k += 1
                pdf = p.with_suffix(".pdf")
                lines += [f"### {p.stem}", "", f"![{p.stem}]({p.as_posix()})", "",
                          f"**Figure {k}.** {figure_caption(p.stem, top)} "
                          f"([PDF]({pdf.as_posix()}))", ""]
    report_md = _write(out_dir / "report.md", "\n".join(lines))
    return ReportResult(out_dir=out_dir, report_md=report_md, markdown_table=md_head,
                        files=(*files, report_md))


@click.command(name="report")
@click.argument("dirs", nargs=-1, required=True,
                type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path), help="Report folder.")
@click.option("--baseline", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Show per-metric differences to this result folder.")
@click.option("--diff", is_flag=True,
              help="With two DIRs: the first is the baseline of the second.")
@click.option("--seed", type=int, default=0, show_default=True, help="Bootstrap seed.")
@click.option("--resamples", type=int, default=1000, show_default=True,
              help="Bootstrap resamples of every interval (tracking cells re-score each one).")
@click.option("--confidence", type=float, default=0.95, show_default=True,
              help="Confidence level of the intervals.")
@click.option("--no-figures", is_flag=True, help="Tables only.")
@click.option("--against", default=None, metavar="STRATEGY",
              help="Compare every strategy with this one (default: the experiment's "
                   "[report] baseline).")
def report(dirs: tuple[Path, ...], out_dir: Path, baseline: Path | None, diff: bool, seed: int,
           resamples: int, confidence: float, no_figures: bool, against: str | None) -> None:
    """Build tables, figures and report.md from saved results in DIRS."""
    from metrics.kitti_val import is_kitti_val_output

    if dirs and all(is_kitti_val_output(d) for d in dirs):
        _kitti_val_report(dirs, out_dir)
        return
    chosen = list(dirs)
    if diff:
        if len(chosen) != 2 or baseline is not None:
            raise click.UsageError("--diff takes exactly two DIRs (baseline, new) and no "
                                   "--baseline")
        baseline, chosen = chosen[0], chosen[1:]
    rep = build_report(chosen, out_dir, baseline=baseline, seed=seed, resamples=resamples,
                       confidence=confidence, figures=not no_figures, against=against)
    click.echo(rep.markdown_table)
    click.echo(f"report: {rep.report_md}", err=True)


def _kitti_val_report(dirs: tuple[Path, ...], out_dir: Path) -> None:
    """``metrics kitti-val`` folders: the trackers × classes table (Markdown, LaTeX) beside
    AB3DMOT's published row, and their sMOTA-recall figures copied."""
    import shutil

    from metrics.kitti_val import figures_from_long, latex_table, markdown_table

    figures: dict[str, Any] = {}
    for d in dirs:
        figures.update(figures_from_long(d / "report" / "long.csv"))
    out_dir.mkdir(parents=True, exist_ok=True)
    md = markdown_table(figures)
    _write(out_dir / "kitti-val.md", md)
    _write(out_dir / "kitti-val.tex", latex_table(figures))
    for i, d in enumerate(dirs):
        for ext in (".png", ".pdf"):
            src = d / "report" / f"samota-recall{ext}"
            if src.is_file():
                shutil.copyfile(src, out_dir / f"samota-recall-{i}{ext}")
    click.echo(md)
    click.echo(f"report: {out_dir / 'kitti-val.md'}", err=True)
