"""Reference figures: quoted beside ours in Markdown and LaTeX, never in our statistics."""

from __future__ import annotations

import copy
import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from metrics.errors import MetricsError
from metrics.experiment import ExperimentError, experiment_from_dict, run_experiment
from metrics.references import reference_from_dict
from metrics.report import build_report
from metrics.results import find_results
from tests.metrics.test_experiment import _doc
from tests.metrics.test_experiment_tracking import _tracking_doc, _tracks_recording

STUDY = "Smith et al., IROS 2021, Table 7"


def _quoting_doc(shipped: Path) -> dict[str, Any]:
    doc = _doc(shipped)
    doc["references"] = [
        # ours: beneath our LiDAR-only row; a value far better than ours (never bold)
        {"source": STUDY, "strategy": "lidar",
         "values": {"range/rmse_m": 0.001, "map/iou": {"value": 99.5, "std": 0.25}}},
        # a published method we did not run: a row after ours, as a fraction
        {"source": "Doe 2020", "cite": "doe2020", "strategy": "published_nn",
         "label": "Doe's network", "unit": "fraction", "values": {"map/iou": 0.42}},
        # a column beside ours
        {"source": STUDY, "strategy": "rule", "layout": "column",
         "values": {"range/rmse_m": 0.5}},
        # only in one recording's table
        {"source": "Per-run note", "strategy": "rule", "subset": "indoor_test",
         "values": {"range/mae_m": 0.123}},
    ]
    return doc


@pytest.fixture(scope="module")
def quoted_report(shipped_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("quoted")
    config = experiment_from_dict(_quoting_doc(shipped_dir), source="q.toml", base_dir=tmp)
    run_experiment(config, tmp / "out", rrd=False)
    build_report([tmp / "out"], tmp / "report", resamples=50, figures=False)
    return tmp


def _row(md: str, start: str) -> list[str]:
    line = next(x for x in md.splitlines() if x.startswith(start))
    return [c.strip() for c in line.strip("|").split("|")]


def test_quoted_rows_and_columns_sit_beside_ours_in_markdown(quoted_report: Path) -> None:
    md = (quoted_report / "report" / "summary.md").read_text()
    head = _row(md, "| Strategy")
    rmse = next(i for i, h in enumerate(head) if h.startswith("range: RMSE"))
    assert head[rmse + 1] == "RMSE (quoted [1])"  # the column reference, beside ours
    lines = md.splitlines()
    ours = next(i for i, x in enumerate(lines) if x.startswith("| LiDAR only |"))
    assert lines[ours + 1].startswith("| *LiDAR only* [1] |")  # beneath our row
    quoted = _row(md, "| *LiDAR only* [1]")
    assert quoted[rmse] == "*0.001*" and quoted[rmse + 1] == ""
    iou = next(i for i, h in enumerate(head) if h.startswith("map: IoU"))
    assert quoted[iou] == "*99.5 ± 0.2*" or quoted[iou] == "*99.5 ± 0.3*"
    doe = _row(md, "| *Doe's network* [2]")
    assert doe[iou] == "*42.0*"  # a fraction quoted as 0.42, shown in percent
    rule = _row(md, "| Rule |")
    assert rule[rmse + 1] == "*0.500*"
    # quoted figures never take the best mark, even where they beat ours
    results = {r.strategy: r.summary for r in find_results(quoted_report / "out")}
    best = min(results, key=lambda s: results[s]["range/rmse_m"])
    label = {"lidar": "LiDAR only", "rule": "Rule"}[best]
    assert _row(md, f"| {label} |")[rmse].startswith("**")
    assert not any(c.startswith("**") for c in quoted + doe)
    assert "[1] quoted from Smith et al., IROS 2021, Table 7" in md
    assert "[2] quoted from Doe 2020" in md
    # the per-run reference appears in that recording's table only
    assert "Per-run note" not in md.split("## indoor_test")[0]
    per_run = (quoted_report / "report" / "summary-indoor_test.md").read_text()
    assert "*0.123*" in per_run and "Per-run note" in per_run and STUDY not in per_run


def test_quoted_figures_stay_out_of_the_long_table_and_our_numbers(quoted_report: Path) -> None:
    import polars as pl

    long = pl.read_csv(quoted_report / "report" / "long.csv")
    assert set(long["strategy"]) == {"lidar", "rule"}
    assert 0.001 not in long["value"].to_list()
    listing = json.loads((quoted_report / "out" / "experiment.json").read_text())
    assert [r["strategy"] for r in listing["references"]] == ["lidar", "published_nn", "rule",
                                                              "rule"]


def test_quoted_figures_in_latex(quoted_report: Path) -> None:
    tex = (quoted_report / "report" / "summary.tex").read_text()
    assert tex.isascii()
    assert r"\textit{LiDAR only}~[1]" in tex
    assert r"\textit{Doe's network}~\cite{doe2020}" in tex
    assert r"\textit{99.5 $\pm$ 0.2}" in tex or r"\textit{99.5 $\pm$ 0.3}" in tex
    assert r"RMSE (quoted~[1])" in tex
    assert r"[1] quoted from Smith et al., IROS 2021, Table 7" in tex
    assert r"\cite{doe2020} quoted from Doe 2020" in tex
    spec = re.search(r"\\begin\{tabular\}\{([lcr]+)\}", tex)
    assert spec is not None
    body = tex[tex.index(r"\midrule"):tex.index(r"\bottomrule")]
    for row in [r for r in body.splitlines()[1:] if r.strip()]:
        assert len(re.findall(r"(?<!\\)&", row)) == len(spec.group(1)) - 1
    if shutil.which("pdflatex") is None:
        return
    doc = quoted_report / "doc.tex"
    doc.write_text("\\documentclass{article}\\usepackage{booktabs}\\usepackage{graphicx}"
                   "\\begin{document}"
                   f"\\input{{{quoted_report / 'report' / 'summary.tex'}}}\\end{{document}}\n")
    proc = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name],
                          cwd=quoted_report, capture_output=True, text=True, timeout=120,
                          check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:]


def test_per_class_tables_quote_per_class_keys(tmp_path: Path) -> None:
    rec = tmp_path / "a.mcap"
    _tracks_recording(rec, 3)
    doc = _tracking_doc([rec])
    doc["metrics"] = {"det": {"kind": "detection", "pred": "boxes", "truth": "truth",
                              "similarity": "iou2d", "threshold": 0.5}}
    doc["references"] = [{"source": "D-S study, Table 3", "strategy": "tracker",
                          "values": {"det/person/precision": 91.0, "det/precision": 90.0}}]
    config = experiment_from_dict(doc, source="d.toml", base_dir=tmp_path)
    run_experiment(config, tmp_path / "out", rrd=False)
    build_report([tmp_path / "out"], tmp_path / "r", resamples=20, figures=False)
    classes = (tmp_path / "r" / "classes-det.md").read_text()
    row = _row(classes, "|  | *Tracker* [1]")
    assert row[2] == "*91.0*"
    assert "*90.0*" in (tmp_path / "r" / "summary.md").read_text()
    assert r"\textit{91.0}" in (tmp_path / "r" / "classes-det.tex").read_text()


@pytest.mark.parametrize(("change", "match"), [
    ({"values": {"range/rsme_m": 1.0}}, r"references\[0\]\.values\.'range/rsme_m': no such "
                                        r"column \(columns: .*range/rmse_m"),
    ({"values": {"nope/rmse_m": 1.0}}, "no such column"),
    ({"values": {"range/rmse_m": "0.5"}}, "must be a finite number, not '0.5'"),
    ({"values": {"range/rmse_m": {"value": 1.0, "sd": 0.1}}}, "a number or"),
    ({"values": {}}, "needs at least one"),
    ({"source": ""}, r"references\[0\]\.source: is required"),
    ({"layout": "column", "strategy": "theirs"}, "layout 'column' quotes beside one of our"),
    ({"layout": "side"}, "layout: must be one of row, column"),
    ({"unit": "percent"}, "unit: must be '%' or 'fraction'"),
    ({"year": 2021}, r"references\[0\]\.year: unknown key"),
])
def test_bad_references_name_the_key(shipped_dir: Path, tmp_path: Path, change: dict[str, Any],
                                     match: str) -> None:
    doc = _doc(shipped_dir)
    doc["references"] = [{**copy.deepcopy({"source": STUDY, "strategy": "lidar",
                                           "values": {"range/rmse_m": 1.0}}), **change}]
    with pytest.raises(ExperimentError, match=match):
        experiment_from_dict(doc, source="t.toml", base_dir=tmp_path)
    with pytest.raises(ExperimentError, match="must be an array of tables"):
        experiment_from_dict({**doc, "references": {"source": STUDY}}, source="t.toml",
                             base_dir=tmp_path)


def test_a_reference_round_trips_through_its_dict() -> None:
    ref = reference_from_dict({"source": "S", "strategy": "x", "subset": "night", "cite": "c",
                               "unit": "fraction", "values": {"m/s": {"value": 0.5, "std": 0.1}}})
    again = reference_from_dict(ref.as_dict())
    assert again.as_dict() == ref.as_dict()
    q = again.display("m/s", fraction_column=True)
    assert q is not None and q.value == pytest.approx(50.0) and q.std == pytest.approx(10.0)
    with pytest.raises(MetricsError, match="must be a table"):
        reference_from_dict(["x"])  # type: ignore[arg-type]
