"""``fusion-replay report``: tables, figures and ``report.md`` from saved results."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import click

from metrics.errors import MetricsError
from metrics.references import Reference, references_for, references_from_list
from metrics.report.figures import fig_bars, fig_classes, fig_errors, fig_maps, fig_scatter
from metrics.report.summary import Summary, class_summaries, long_table, summarise
from metrics.report.tables import (
    class_latex,
    class_markdown,
    diff_latex,
    diff_markdown,
    diff_rows,
    latex_table,
    markdown_table,
)
from metrics.results import SavedResult, find_results, read_listing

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
    out: dict[tuple[str, str], SavedResult] = {}
    for d in dirs:
        for r in find_results(d):
            key = (r.recording_sha256, r.strategy)
            if key in out and out[key].config_sha256 != r.config_sha256:
                raise MetricsError(
                    f"strategy {r.strategy!r} on {r.recording} has two configs "
                    f"({out[key].path} and {r.path}); compare them with --baseline")
            out.setdefault(key, r)
    return sorted(out.values(), key=lambda r: (r.recording, r.strategy))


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


def _quoting(summary: Summary, refs: Sequence[Reference], *, headline: bool) -> Summary:
    return replace(summary, references=references_for(refs, summary.scope, headline=headline))


def build_report(dirs: Sequence[Path], out_dir: Path, *, baseline: Path | None = None,
                 seed: int = 0, resamples: int = 1000, confidence: float = 0.95,
                 figures: bool = True) -> ReportResult:
    """Tables, figures and ``report.md`` from the saved results in ``dirs``."""
    import matplotlib as mpl

    mpl.use("Agg")
    results = _load(dirs)
    refs = _references(dirs)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    long = long_table(results)
    long.write_parquet(out_dir / "long.parquet", statistics=False)
    files.append(out_dir / "long.parquet")
    files.append(_write(out_dir / "long.csv", long.write_csv(float_precision=6)))
    kw = {"seed": seed, "resamples": resamples, "confidence": confidence}
    overall = summarise(results, **kw)  # type: ignore[arg-type]
    quoted = _quoting(overall, refs, headline=True)
    md_all = markdown_table(quoted)
    recordings = sorted({r.recording for r in results})
    per_rec = {rec: _quoting(summarise(results, scope=rec, **kw), refs, headline=False)  # type: ignore[arg-type]
               for rec in recordings}
    md = ["# Summary", "", "## All recordings", "", md_all]
    for rec, s in per_rec.items():
        md += [f"## {rec}", "", markdown_table(s)]
    files.append(_write(out_dir / "summary.md", "\n".join(md)))
    files.append(_write(out_dir / "summary.tex", latex_table(quoted, caption=None)))
    for rec, s in per_rec.items():
        files.append(_write(out_dir / f"summary-{rec}.tex", latex_table(s)))
        files.append(_write(out_dir / f"summary-{rec}.md", markdown_table(s)))
    det_metrics = sorted({m for r in results for m in r.spec.get("classes", {})
                          for v in r.spec.get("metrics", {}).values()
                          if v.get("metric") == m and v.get("kind") == "detection"})
    class_tables = {m: {cls: replace(summ, references=tuple(
                            r for r in references_for(refs, "all", headline=True)
                            if any(k.startswith(f"{m}/{cls}/") for k in r.values)),
                            quoted_prefix=f"{m}/{cls}/") for cls, summ in t.items()}
                    for m in det_metrics
                    if (t := class_summaries(results, m, **kw))}  # type: ignore[arg-type]
    class_md = []
    for m, t in class_tables.items():
        text = class_markdown(t)
        class_md += [f"## Per class: {m}", "", text]
        files.append(_write(out_dir / f"classes-{m}.md", text))
        files.append(_write(out_dir / f"classes-{m}.tex", class_latex(t)))
    figs: list[Path] = []
    if figures:
        (out_dir / "figures").mkdir(exist_ok=True)
        for m, t in class_tables.items():
            figs += fig_classes(t, out_dir / "figures" / f"classes-{m}")
        fig_dir = out_dir / "figures"
        figs += fig_bars(overall, fig_dir / "bars")
        for rec in recordings:
            figs += fig_errors(results, rec, fig_dir / f"errors-{rec}")
            figs += fig_maps(results, rec, fig_dir / f"maps-{rec}")
        figs += fig_scatter(results, fig_dir / "scatter")
    files += figs
    diff_md = None
    if baseline is not None:
        base_results = _load([baseline])
        rows = diff_rows(summarise(base_results, **kw), overall)  # type: ignore[arg-type]
        diff_md = diff_markdown(rows)
        files.append(_write(out_dir / "diff.md", diff_md))
        files.append(_write(out_dir / "diff.tex", diff_latex(rows)))
        import polars as pl

        files.append(_write(out_dir / "diff.csv", pl.DataFrame(rows).write_csv(
            float_precision=6)))
    # report.md
    rel = [f.relative_to(out_dir) for f in files]
    lines = ["# Experiment report", "",
             f"{len(results)} results: {len(recordings)} recordings × "
             f"{len({r.strategy for r in results})} strategies.", "", md_all, *class_md]
    if diff_md is not None:
        lines += ["## Difference to the baseline", "", f"Baseline: `{baseline}`", "", diff_md,
                  "[diff.md](diff.md) · [diff.tex](diff.tex) · [diff.csv](diff.csv)", ""]
    lines += ["## Tables", "", "- [summary.md](summary.md) (all recordings and each one)",
              "- LaTeX (booktabs, `\\input` them): [summary.tex](summary.tex)"
              + "".join(f", [summary-{r}.tex](summary-{r}.tex)" for r in recordings),
              "- long table: [long.csv](long.csv), [long.parquet](long.parquet)",
              *(f"- per class: [classes-{m}.md](classes-{m}.md), "
                f"[classes-{m}.tex](classes-{m}.tex)" for m in class_tables), ""]
    if figs:
        lines += ["## Figures", ""]
        for p in rel:
            if p.suffix == ".png":
                pdf = p.with_suffix(".pdf")
                lines += [f"### {p.stem}", "", f"![{p.stem}]({p.as_posix()})", "",
                          f"[PDF]({pdf.as_posix()})", ""]
    report_md = _write(out_dir / "report.md", "\n".join(lines))
    return ReportResult(out_dir=out_dir, report_md=report_md, markdown_table=md_all,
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
@click.option("--resamples", type=int, default=1000, show_default=True)
@click.option("--confidence", type=float, default=0.95, show_default=True)
@click.option("--no-figures", is_flag=True, help="Tables only.")
def report(dirs: tuple[Path, ...], out_dir: Path, baseline: Path | None, diff: bool, seed: int,
           resamples: int, confidence: float, no_figures: bool) -> None:
    """Build tables, figures and report.md from saved results in DIRS."""
    chosen = list(dirs)
    if diff:
        if len(chosen) != 2 or baseline is not None:
            raise click.UsageError("--diff takes exactly two DIRs (baseline, new) and no "
                                   "--baseline")
        baseline, chosen = chosen[0], chosen[1:]
    rep = build_report(chosen, out_dir, baseline=baseline, seed=seed, resamples=resamples,
                       confidence=confidence, figures=not no_figures)
    click.echo(rep.markdown_table)
    click.echo(f"report: {rep.report_md}", err=True)
