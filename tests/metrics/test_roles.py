"""Roles of recordings: tables per role that never pool train with test, and no model scored
on its own training recording."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from metrics.experiment import ExperimentError, experiment_from_dict, run_experiment
from metrics.report import build_report, summarise
from metrics.results import find_results
from tests.metrics.test_experiment import _doc

MODELS = Path(__file__).resolve().parents[2] / "fusion" / "models"


def _two_roles(shipped: Path, **roles: Any) -> dict[str, Any]:
    doc = _doc(shipped)
    doc["experiment"].pop("recordings")
    doc["experiment"]["roles"] = roles or {"test": [str(shipped / "indoor_test.mcap")],
                                           "train": [str(shipped / "indoor_train.mcap")]}
    return doc


@pytest.fixture(scope="module")
def two_roles(shipped_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("roles")
    doc = _two_roles(shipped_dir)
    doc["experiment"]["tags"] = {"short": [str(shipped_dir / "indoor_test.mcap")]}
    config = experiment_from_dict(doc, source="r.toml", base_dir=tmp)
    run_experiment(config, tmp / "out", rrd=False)
    build_report([tmp / "out"], tmp / "report", resamples=50)
    return tmp


def test_roles_are_read_and_listed(two_roles: Path) -> None:
    listing = json.loads((two_roles / "out" / "experiment.json").read_text())
    assert {r["name"]: (r["role"], r["tags"]) for r in listing["recordings"]} == {
        "indoor_test": ("test", ["short"]), "indoor_train": ("train", [])}


def test_the_headline_table_is_the_test_role_and_no_table_pools_roles(two_roles: Path) -> None:
    results = find_results(two_roles / "out")
    test_only = summarise([r for r in results if r.recording == "indoor_test"], resamples=50)
    pooled = summarise(results, resamples=50)  # what the tables used to show
    rep = two_roles / "report"
    report_md = (rep / "report.md").read_text()
    head = report_md.split("| Strategy")[1].split("\n\n")[0]
    rule = next(line for line in head.splitlines() if line.startswith(" | Rule") or
                line.startswith("| Rule"))
    value = f"{test_only.cells[('rule', 'range/rmse_m')].value:.3f}"
    assert value in rule
    assert f"{pooled.cells[('rule', 'range/rmse_m')].value:.3f}" != value  # pooling differs
    assert "Values over the test recordings (indoor_test)" in report_md
    tex = (rep / "summary.tex").read_text()
    assert value in tex and "train" not in tex
    # each role, tag and recording has its own table; none pools both recordings
    md = (rep / "summary.md").read_text()
    for section in ("## test (role, headline)", "## train (role)", "## test-short (tag)",
                    "## indoor_test (recording)", "## indoor_train (recording)"):
        assert section in md
    assert "indoor_test, indoor_train" not in md
    assert "all recordings" not in md
    for name in ("summary-test.tex", "summary-train.md", "summary-indoor_train.tex"):
        assert (rep / name).is_file()
    by_rec = (rep / "recordings.md").read_text()
    assert "| test | indoor_test |" in by_rec and "| train | indoor_train |" in by_rec
    assert "pooled" not in by_rec.split("\n\n")[0]  # one recording a role: nothing to pool


def test_a_pooled_row_pools_one_role_only(shipped_dir: Path, tmp_path: Path) -> None:
    from replay.simulate.indoor import simulate_indoor

    second = tmp_path / "indoor_test_b.mcap"  # another test-layout run (its map beside it)
    simulate_indoor(layout="test", duration_s=2.0, seed=11, out=second)
    doc = _two_roles(shipped_dir, test=[str(shipped_dir / "indoor_test.mcap"), str(second)],
                     train=[str(shipped_dir / "indoor_train.mcap")])
    run_experiment(experiment_from_dict(doc, source="r.toml", base_dir=tmp_path),
                   tmp_path / "out", rrd=False)
    rep = build_report([tmp_path / "out"], tmp_path / "report", resamples=20, figures=False)
    by_rec = (rep.out_dir / "recordings.md").read_text()
    pooled = [line for line in by_rec.splitlines() if "pooled" in line and line.startswith("|")]
    assert pooled == [next(line for line in pooled if line.startswith("| test |"))]
    assert "**test, pooled (2 recordings)**" in pooled[0]
    assert "the 2 test recordings, pooled (indoor_test, indoor_test_b)" in rep.markdown_table


@pytest.mark.parametrize(("roles", "match"), [
    ({"tset": ["indoor_test.mcap"]}, r"experiment\.roles\.tset: unknown role"),
    ({"test": ["indoor_test.mcap"], "train": ["indoor_test.mcap"]},
     "indoor_test.mcap is already a test recording"),
    ({"test": ["nothing*.mcap"]}, r"experiment\.roles\.test: 'nothing\*\.mcap' matches nothing"),
])
def test_bad_roles_name_the_key(shipped_dir: Path, roles: dict[str, list[str]],
                                match: str) -> None:
    doc = _doc(shipped_dir)
    doc["experiment"]["roles"] = roles
    with pytest.raises(ExperimentError, match=match):
        experiment_from_dict(doc, source="r.toml", base_dir=shipped_dir)


def test_every_listed_recording_needs_a_role(shipped_dir: Path) -> None:
    doc = _doc(shipped_dir)
    doc["experiment"]["recordings"] = [str(shipped_dir / "indoor_test.mcap"),
                                       str(shipped_dir / "indoor_train.mcap")]
    doc["experiment"]["roles"] = {"test": [str(shipped_dir / "indoor_test.mcap")]}
    with pytest.raises(ExperimentError, match=r"no role for indoor_train\.mcap"):
        experiment_from_dict(doc, source="r.toml", base_dir=shipped_dir)
    doc["experiment"]["tags"] = {"test": [str(shipped_dir / "indoor_test.mcap")]}
    doc["experiment"]["roles"]["train"] = [str(shipped_dir / "indoor_train.mcap")]
    with pytest.raises(ExperimentError, match=r"experiment\.tags\.test: a tag is a word"):
        experiment_from_dict(doc, source="r.toml", base_dir=shipped_dir)


def _network_strategy(model: Path) -> dict[str, Any]:
    return {"label": "Net", "outputs": {"scan": "fuse.fused"}, "modules": [
        {"name": "sonar_left", "type": "sonar_filter", "inputs": {"range": "sonar_l"}},
        {"name": "sonar_right", "type": "sonar_filter", "inputs": {"range": "sonar_r"}},
        {"name": "fuse", "type": "scan_nn",
         "inputs": {"lidar": "scan", "sonar_left": "sonar_left.filtered",
                    "sonar_right": "sonar_right.filtered"},
         "params": {"model_path": str(model), "fov_rad": [-0.43, 0.43]}}]}


def test_a_shipped_model_is_refused_on_its_training_recording(shipped_dir: Path) -> None:
    pytest.importorskip("torch")
    doc = _two_roles(shipped_dir, test=[str(shipped_dir / "indoor_train.mcap")])
    doc["strategies"]["net"] = _network_strategy(MODELS / "lidar_sonar.pt")
    with pytest.raises(ExperimentError, match=(
            r"r\.toml: experiment\.roles\.test: strategy 'net' \(fuse: lidar_sonar\.pt\) was "
            r"trained on indoor_train\.mcap \(by file name: this model's manifest predates "
            r"input hashes\), which this experiment scores as test recording "
            r"indoor_train\.mcap")):
        experiment_from_dict(doc, source="r.toml", base_dir=shipped_dir)
    # without roles every recording is a test recording: refused as well
    plain = _doc(shipped_dir)
    plain["experiment"]["recordings"] = [str(shipped_dir / "indoor_train.mcap")]
    plain["strategies"]["net"] = _network_strategy(MODELS / "lidar_sonar.pt")
    with pytest.raises(ExperimentError, match=r"experiment\.roles: strategy 'net'"):
        experiment_from_dict(plain, source="r.toml", base_dir=shipped_dir)
    # as a train recording it is scored (a sanity check of its own)
    ok = _two_roles(shipped_dir)
    ok["strategies"]["net"] = _network_strategy(MODELS / "lidar_sonar.pt")
    config = experiment_from_dict(ok, source="r.toml", base_dir=shipped_dir)
    assert {p.name: r for p, r in config.roles.items()} == {"indoor_test.mcap": "test",
                                                           "indoor_train.mcap": "train"}


def test_a_new_model_knows_its_inputs_by_content(shipped_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from fusion.indoor import train_from_spec, train_spec_from_dict
    from fusion.scan_nn import TrainedModel, training_recordings
    from metrics.results import file_sha256
    from replay.simulate.indoor import simulate_indoor

    run = tmp_path / "run.mcap"
    simulate_indoor(layout="train", duration_s=3.0, seed=7, out=run)
    spec = train_spec_from_dict(
        {"recordings": [str(run)], "train": {"preset": "lidar-sonar", "out": "m.pt", "seed": 1,
                                             "overrides": {"epochs": 1, "hidden": [8]}}},
        base_dir=tmp_path)  # fmt: skip
    train_from_spec(spec)
    model = tmp_path / "m.pt"
    assert training_recordings(model) == {"run.mcap": file_sha256(run)}
    assert TrainedModel.load(model).meta["recording_sha256"] == {"run.mcap": file_sha256(run)}
    assert training_recordings(shipped_dir / "indoor_test_map.yaml") is None
    # the same content under another name is still the training run
    renamed = tmp_path / "renamed.mcap"
    shutil.copy(run, renamed)
    doc = _doc(shipped_dir)
    doc["experiment"]["recordings"] = [str(renamed)]
    doc["metrics"].pop("map")
    doc["strategies"]["net"] = _network_strategy(model)
    with pytest.raises(ExperimentError, match=(
            r"trained on run\.mcap \(sha256 [0-9a-f]{12}…\), which this experiment scores as "
            r"test recording renamed\.mcap")):
        experiment_from_dict(doc, source="r.toml", base_dir=tmp_path)
