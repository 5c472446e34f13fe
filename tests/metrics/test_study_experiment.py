"""The study protocol's scenes in experiments: train and test roles (a table each, with the
study's figures quoted in the table of their role), intervals that resample whole scenes, the
range metric's materials in study scenes, the refusal of a test scene the networks were trained
on, and the shipped study experiment."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from metrics.experiment import ExperimentError, experiment_from_dict, run_experiment
from metrics.report import build_report, summarise
from metrics.results import find_results
from replay.simulate.study import simulate_study

ROOT = Path(__file__).resolve().parents[2]
STUDY_TOML = ROOT / "examples" / "indoor" / "study.toml"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five test scenes (glass, plain board, insect mesh, glass, plain board) and two training
    scenes (glass, plain board), 1 s (5 frames) each."""
    folder = tmp_path_factory.mktemp("scenes") / "a"
    simulate_study(split="test", out_dir=folder, rooms=1, scenes=5, duration_s=1.0)
    simulate_study(split="train", out_dir=folder, rooms=1, scenes=2, duration_s=1.0,
                   overwrite=True)  # fmt: skip
    return folder


def _doc(folder: Path, references: Any = None) -> dict[str, Any]:
    return {
        "experiment": {"name": "t", "bootstrap": {"resamples": 200},
                       "roles": {"test": [str(folder / "study_test_*.mcap")],
                                 "train": [str(folder / "study_train_*.mcap")]}},
        "pipeline": {"driver": "scan", "sync": {"policy": "nearest", "max_diff_ms": 100},
                     "streams": {"scan": {"topic": "/scan"}},
                     "tf": {"topics": ["/tf", "/tf_static", "/ground_truth/tf"]}},
        "ground_truth": {"truth": "/ground_truth/scan"},
        "masks": {"window": {"fov_rad": [-0.5236, 0.5236]}},
        "metrics": {
            "window": {"kind": "range", "pred": "scan", "truth": "truth", "mask": "window"},
            "glass": {"kind": "range", "pred": "scan", "truth": "truth", "mask": "window",
                      "material": "glass"},
        },
        "strategies": {"lidar": {"label": "LiDAR only", "outputs": {"scan": "scan"}},
                       "truth": {"label": "Truth", "outputs": {"scan": "truth"}}},
        **({"references": references} if references is not None else {}),
    }  # fmt: skip


REFERENCES = [{"source": "Table 7", "strategy": "lidar", "subset": "train",
               "values": {"window/rmse_m": 1.5}},
              {"source": "Table 7", "strategy": "lidar", "values": {"window/rmse_m": 2.12175}}]


@pytest.fixture(scope="module")
def out(scenes: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("exp")
    config = experiment_from_dict(_doc(scenes, REFERENCES), source="t.toml", base_dir=tmp)
    run_experiment(config, tmp / "out", rrd=False)
    return tmp / "out"


def test_each_role_of_study_scenes_has_its_own_table(out: Path, tmp_path: Path) -> None:
    rep = build_report([out], tmp_path / "r", resamples=200, figures=False)
    results = find_results(out)
    for role, n in (("test", 5), ("train", 2)):
        text = (rep.out_dir / f"summary-{role}.md").read_text()
        mine = [r for r in results if r.recording.startswith(f"study_{role}_")]
        alone = summarise(mine, scope=role, recordings=sorted({r.recording for r in mine}),
                          resamples=200)  # fmt: skip
        c = alone.cells[("lidar", "window/rmse_m")]
        assert f"| LiDAR only | {c.value:.3f}" in text
        assert f"the {n} {role} recordings, pooled" in text
        # the quoted figure sits in the table of the role it names (none: the headline, test)
        quoted = "*2.122*" if role == "test" else "*1.500*"
        other = "*1.500*" if role == "test" else "*2.122*"
        assert quoted in text and other not in text
    assert rep.markdown_table == (rep.out_dir / "summary-test.md").read_text()


def test_intervals_of_a_role_resample_whole_scenes(out: Path) -> None:
    """A stationary capture's frames differ only by sensor noise: with five or more scenes the
    interval is a cluster bootstrap over scenes (what ``bootstrap.unit = "recording"`` was for),
    and it is the pooled RMSE's interval over resampled scenes, never over frames."""
    results = [r for r in find_results(out) if r.recording.startswith("study_test_")]
    recs = sorted({r.recording for r in results})
    s = summarise(results, scope="test", recordings=recs, resamples=200)
    c = s.cells[("lidar", "window/rmse_m")]
    assert (c.n, c.method, c.meaningful) == (5, "5 sequences", True)
    assert s.notes[next(iter(s.notes))].method == "cluster bootstrap over 5 recordings"
    assert c.low < c.value < c.high
    # one scene alone: the frames of one capture are all there is to resample
    one = summarise(results, scope=recs[0], recordings=recs[:1], resamples=200)
    assert "blocks" in one.cells[("lidar", "window/rmse_m")].method


def test_glass_beams_of_a_study_scene(out: Path) -> None:
    by_rec = {(r.recording, r.strategy): r for r in find_results(out)}
    glass = by_rec[("study_test_r0_s00_glass", "lidar")].summary
    board = by_rec[("study_test_r0_s01_plain_wall", "lidar")].summary
    # the LiDAR sees through the glass to the room behind (at least 0.5 m further)
    assert glass["glass/rmse_m"] > 0.5
    assert math.isnan(board["glass/rmse_m"])  # no glass in that scene


def test_a_training_scene_scored_as_test_is_refused(tmp_path: Path) -> None:
    """The shipped study networks' manifests hold the sha256 of every scene they were trained
    on; the simulator is deterministic, so the scene written again is recognised."""
    pytest.importorskip("torch")
    scene = simulate_study(split="train", out_dir=tmp_path, rooms=1, scenes=1)[0].path
    doc = tomllib.loads(STUDY_TOML.read_text())
    doc["experiment"]["roles"] = {"test": [str(scene)]}
    with pytest.raises(ExperimentError, match=(
            r"experiment\.roles\.test: strategy 'lidar_sonar' \(fuse: "
            r"study_protocol_lidar_sonar\.pt\) was trained on "
            rf"sim0/{scene.name} \(sha256 [0-9a-f]{{12}}…\), which this experiment scores as "
            rf"test recording {scene.name}")):  # fmt: skip
        experiment_from_dict(doc, source=str(STUDY_TOML), base_dir=STUDY_TOML.parent)
    doc["experiment"]["roles"] = {"train": [str(scene)]}  # as a train recording it is fine
    experiment_from_dict(doc, source=str(STUDY_TOML), base_dir=STUDY_TOML.parent)


@pytest.mark.slow
def test_the_shipped_study_experiment_gives_the_same_table_twice(scenes: Path,
                                                                  tmp_path: Path) -> None:
    """examples/indoor/study.toml on one test and one training scene (3 frames each): it loads,
    its networks run, and a second run from scratch writes the same tables, byte for byte."""
    doc = tomllib.loads(STUDY_TOML.read_text())
    doc["experiment"]["roles"] = {"test": [str(scenes / "study_test_r0_s00_glass.mcap")],
                                  "train": [str(scenes / "study_train_r0_s01_plain_wall.mcap")]}
    doc["experiment"]["max_frames"] = 3
    config = experiment_from_dict(doc, source=str(STUDY_TOML), base_dir=STUDY_TOML.parent)
    assert [s.name for s in config.strategies] == ["lidar", "rule", "lidar_sonar",
                                                   "lidar_camera_sonar"]  # fmt: skip
    tables = []
    for k in range(2):
        run_experiment(config, tmp_path / f"o{k}", rrd=False)
        rep = build_report([tmp_path / f"o{k}"], tmp_path / f"r{k}", figures=False)
        tables.append({n: (rep.out_dir / n).read_bytes() for n in (
            "summary.md", "summary-test.md", "summary-train.md", "summary-train.tex",
            "summary-compact.tex")})
    assert tables[0] == tables[1]
    test = tables[0]["summary-test.md"].decode()
    assert "| *LiDAR only* [1] | *2.122* |" in test
    assert "*0.036*" in test and "*0.030*" in test and "*0.033*" not in test
    train = tables[0]["summary-train.md"].decode()
    assert "*0.033*" in train and "*0.026*" in train
