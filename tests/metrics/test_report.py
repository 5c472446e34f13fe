"""Reports: LaTeX that compiles (or is well formed), best marks, Markdown, figures, diffs."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.report import build_report, latex_table, summarise
from metrics.results import find_results
from tests.metrics.test_experiment import _doc


@pytest.fixture(scope="module")
def results_dir(shipped_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("exp")
    config = experiment_from_dict(_doc(shipped_dir, strategies=("lidar", "rule", "rule_wide")),
                                  source="t.toml", base_dir=tmp)
    run_experiment(config, tmp / "out", rrd=False)
    return tmp / "out"


def _check_latex_structure(tex: str, n_columns: int) -> None:
    # Plain pdflatex has no glyphs for non-ASCII characters such as ° or ±.
    assert tex.isascii(), sorted({ch for ch in tex if not ch.isascii()})
    depth = 0
    for ch in re.sub(r"\\[{}]", "", tex):
        depth += {"{": 1, "}": -1}.get(ch, 0)
        assert depth >= 0
    assert depth == 0
    for rule in (r"\toprule", r"\midrule", r"\bottomrule"):
        assert tex.count(rule) == 1
    assert tex.index(r"\toprule") < tex.index(r"\midrule") < tex.index(r"\bottomrule")
    spec = re.search(r"\\begin\{tabular\}\{([lcr]+)\}", tex)
    assert spec is not None
    assert len(spec.group(1)) == n_columns
    body = tex[tex.index(r"\midrule"):tex.index(r"\bottomrule")]
    rows = [r for r in body.split("\n")[1:] if r.strip()]
    assert rows
    for row in rows:
        assert row.endswith(r"\\")
        assert len(re.findall(r"(?<!\\)&", row)) == n_columns - 1


def test_summary_tables_mark_the_best_in_the_right_direction(results_dir: Path) -> None:
    results = find_results(results_dir)
    summary = summarise(results, resamples=200)
    cols = {c.key: c for c in summary.columns}
    assert cols["range/rmse_m"].better == "lower"
    assert cols["map/iou"].better == "higher"
    tex = latex_table(summary)
    _check_latex_structure(tex, 1 + len(summary.columns))
    rows = {line.split(" & ")[0]: line.split(" & ")[1:] for line in tex.splitlines()
            if " & " in line and not line.startswith((" &", "Strategy"))}
    for i, col in enumerate(summary.columns):
        values = {s: summary.cells[(s, col.key)].value for s in summary.strategies}
        best = (min if col.better == "lower" else max)(values.values())
        for s in summary.strategies:
            label = summary.labels[s].replace("_", r"\_")
            bold = rows[label][i].startswith(r"\textbf{")
            assert bold == (round(values[s], 1 if col.unit == "%" else 3)
                            == round(best, 1 if col.unit == "%" else 3))
    assert r"RMSE [m] $\downarrow$" in tex
    assert r"IoU [\%] $\uparrow$" in tex
    # the interval contains the point estimate
    for cell in summary.cells.values():
        assert cell.low <= cell.value + 1e-12
        assert cell.value <= cell.high + 1e-12


def test_report_writes_every_table_and_figure(results_dir: Path, tmp_path: Path) -> None:
    rep = build_report([results_dir], tmp_path / "report", resamples=200)
    out = rep.out_dir
    for name in ("long.csv", "long.parquet", "summary.md", "summary.tex", "report.md"):
        assert (out / name).is_file()
    for fig in ("bars", "errors-indoor_test", "maps-indoor_test", "scatter"):
        assert (out / "figures" / f"{fig}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / "figures" / f"{fig}.pdf").read_bytes()[:5] == b"%PDF-"
    report_md = (out / "report.md").read_text()
    for link in ("summary.tex", "long.csv", "figures/bars.png", "figures/scatter.pdf"):
        assert link in report_md
    import polars as pl

    long = pl.read_csv(out / "long.csv")
    assert long.columns == ["recording", "strategy", "metric", "value", "unit"]
    assert long.height == 3 * 6  # three strategies × (3 range + 3 map statistics)
    assert long.sort(["recording", "strategy", "metric"]).equals(long)
    md = (out / "summary.md").read_text()
    assert "| LiDAR only |" in md
    assert "**" in md


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="no pdflatex (checked structurally)")
def test_latex_compiles(results_dir: Path, tmp_path: Path) -> None:
    rep = build_report([results_dir], tmp_path / "report", resamples=100, figures=False)
    doc = tmp_path / "doc.tex"
    doc.write_text("\\documentclass{article}\\usepackage{booktabs}\\usepackage{graphicx}"
                   "\\begin{document}"
                   f"\\input{{{rep.out_dir / 'summary.tex'}}}"
                   f"\\input{{{rep.out_dir / 'summary-indoor_test.tex'}}}\\end{{document}}\n")
    proc = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stdout[-2000:]


def test_diff_against_a_baseline(results_dir: Path, shipped_dir: Path, tmp_path: Path) -> None:
    doc = _doc(shipped_dir, strategies=("lidar", "rule"))
    doc["strategies"]["rule"]["modules"][2]["params"] = {"sonar_margin_m": 0.6}
    new = tmp_path / "new"
    run_experiment(experiment_from_dict(doc, source="t.toml", base_dir=tmp_path), new,
                   rrd=False)
    rep = build_report([new], tmp_path / "diff", baseline=results_dir, resamples=100,
                       figures=False)
    import polars as pl

    diff = pl.read_csv(rep.out_dir / "diff.csv")
    base = {r.strategy: r.summary for r in find_results(results_dir)}
    now = {r.strategy: r.summary for r in find_results(new)}
    assert set(diff["strategy"]) == {"lidar", "rule"}
    lidar = diff.filter(pl.col("strategy") == "lidar")
    assert (lidar["delta"].abs() < 1e-12).all()  # unchanged strategy: no difference
    row = diff.filter((pl.col("strategy") == "rule") & (pl.col("metric") == "range/rmse_m"))
    expected = now["rule"]["range/rmse_m"] - base["rule"]["range/rmse_m"]
    assert row["delta"][0] == pytest.approx(expected, abs=1e-6)
    assert set(diff["role"]) == {"test"}  # per role: never train and test pooled
    _check_latex_structure((rep.out_dir / "diff.tex").read_text(), 6)
