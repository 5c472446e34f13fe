"""Tables for papers: N and column definitions, full and compact LaTeX that compile and fit,
units right in long.csv, figure captions."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.report import build_report, latex_compact, latex_table, summarise
from metrics.results import find_results
from tests.metrics.test_experiment import _doc

PDFLATEX = shutil.which("pdflatex")


@pytest.fixture(scope="module")
def paper(shipped_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("paper")
    doc = _doc(shipped_dir, strategies=("lidar", "rule", "rule_wide"))
    doc["experiment"]["max_frames"] = 30
    doc["metrics"]["range_all"] = {"kind": "range", "pred": "scan", "truth": "truth"}
    doc["strategies"]["lidar"]["short"] = "LiDAR"
    doc["strategies"]["rule_wide"]["label"] = "Rule, sonar margin 0.5 m"
    doc["report"] = {"baseline": "lidar", "label": "indoor", "caption": "Range errors.",
                     "compact": ["range/rmse_m", "range/detection_rate", "range_all/rmse_m",
                                 "map/iou"]}
    run_experiment(experiment_from_dict(doc, source="p.toml", base_dir=tmp), tmp / "out",
                   rrd=False)
    build_report([tmp / "out"], tmp / "report", resamples=100)
    return tmp


def test_long_csv_states_fractions_as_fractions(paper: Path) -> None:
    import polars as pl

    long = pl.read_csv(paper / "report" / "long.csv")
    units = dict(zip(long["metric"].to_list(), long["unit"].to_list(), strict=True))
    assert units["map/iou"] == "fraction" and units["range/detection_rate"] == "fraction"
    assert units["range/rmse_m"] == "m"
    assert "%" not in set(units.values())
    iou = long.filter((pl.col("metric") == "map/iou") & (pl.col("strategy") == "rule"))
    assert 0.0 <= iou["value"][0] <= 1.0


def test_every_table_states_n_and_defines_its_columns(paper: Path) -> None:
    md = (paper / "report" / "summary.md").read_text()
    for section in md.split("\n## ")[1:-1]:  # every group's table (the last: per recording)
        assert "N = 30 frames" in section, section[:80]
        assert "Columns. " in section
        assert ("range Detected (%): share of the scored beams (fov) with an obstacle nearer "
                "than 3.5 m whose predicted range is within 0.05 m of the true range (x 100).") \
            in section
        assert "map IoU (%): recalled / (recalled + false positive + missed)" in section
    tex = (paper / "report" / "summary.tex").read_text()
    assert r"Columns. range RMSE (m): root mean square of \textbar{}predicted - true range" in tex


def test_the_full_latex_table(paper: Path) -> None:
    tex = (paper / "report" / "summary.tex").read_text()
    assert tex.isascii()
    assert tex.startswith("\\begin{table*}[t]\n\\centering\n\\caption{Range errors. Strategies "
                          "over the test recordings (indoor\\_test): each value with its "
                          "95~\\% block-bootstrap interval; best per column in bold.}\n"
                          "\\label{tab:indoor}\n")
    assert tex.rstrip().endswith("\\end{table*}")
    for rule in (r"\toprule", r"\midrule", r"\bottomrule"):
        assert tex.count(rule) == 1
    assert r"\cmidrule(lr){2-4}" in tex and r"$\Delta$ RMSE vs LiDAR only" in tex
    spec = re.search(r"\\begin\{tabular\}\{([lcr]+)\}", tex)
    assert spec is not None and len(spec.group(1)) == 1 + 9 + 1
    assert (paper / "report" / "summary-train.tex").is_file() is False  # one role only


def test_the_compact_table_chooses_columns_and_transposes_when_wide(paper: Path) -> None:
    summary = summarise(find_results(paper / "out"), resamples=50, baseline="lidar")
    compact = latex_compact(summary, columns=["range/rmse_m", "map/iou"], label="x",
                            full_label="tab:x")
    assert compact.startswith("\\begin{table}[t]") and "\\label{tab:x-compact}" in compact
    assert "Table~\\ref{tab:x}" in compact
    heads = re.search(r"Strategy & (.*) \\\\", compact)
    assert heads is not None and heads.group(1).count("&") == 1  # two chosen columns
    assert "(a) range, RMSE (m): root mean square" in compact and "N = 30 frames" in compact
    assert "\\textsuperscript{a}" in compact and "\\textsuperscript{b}" in compact
    # many columns: statistics become rows, the strategies' short labels the columns
    wide = latex_compact(summary, columns=[c.key for c in summary.columns])
    assert re.search(r"\\toprule\n & LiDAR & Rule & Rule, sonar margin 0\.5 m \\\\", wide)
    assert wide.count("\\textsuperscript{") >= len(summary.columns)
    narrow = latex_compact(summary, columns=["range/rmse_m"])
    assert "Strategy & RMSE [m]" in narrow


def _compile(tmp: Path, body: str, *, twocolumn: bool = True) -> str:
    doc = tmp / "paper.tex"
    opts = "[twocolumn]" if twocolumn else ""
    doc.write_text(f"\\documentclass{opts}{{article}}\\usepackage{{booktabs}}"
                   "\\usepackage{graphicx}\\usepackage{siunitx}\\begin{document}\n" + body
                   + "\nSome text.\n\\end{document}\n")
    proc = subprocess.run([str(PDFLATEX), "-interaction=nonstopmode", "-halt-on-error",
                           doc.name], cwd=tmp, capture_output=True, text=True, timeout=120,
                          check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2500:]
    return (tmp / "paper.log").read_text(errors="replace")


@pytest.mark.skipif(PDFLATEX is None, reason="no pdflatex (the structure is checked above)")
def test_full_and_compact_tables_compile_and_fit_a_two_column_paper(paper: Path,
                                                                    tmp_path: Path) -> None:
    rep = paper / "report"
    log = _compile(tmp_path, f"\\input{{{rep / 'summary.tex'}}}\n"
                             f"\\input{{{rep / 'summary-compact.tex'}}}")
    assert "Overfull \\hbox" not in log
    summary = summarise(find_results(paper / "out"), resamples=50, baseline="lidar")
    s_tex = latex_table(summary, siunitx=True, label="si")
    assert "S[table-format=1.3]@{\\,}l" in s_tex
    log = _compile(tmp_path, s_tex + "\n" + latex_compact(summary, label="si"))
    assert "Overfull \\hbox" not in log
