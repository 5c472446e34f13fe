"""``examples/tracking/kitti.toml`` through ``compare`` on KITTI 0012 (real PointRCNN
detections): the ``tracking`` kind with KITTI preprocessing and the ``mot3d`` kind give
docs/tracking.md's KITTI table, and every strategy's tracks are written beside its results as
KITTI and MOTChallenge result files that score the same with the library directly."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.experiment.errors import ExperimentError
from metrics.kitti import load_kitti_sequence
from metrics.mot3d import evaluate_3dmot_files
from metrics.results import find_results
from metrics.tracking import evaluate_sequence
from replay.convert.kitti import kitti_to_mcap

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "tracking" / "kitti.toml"
# docs/tracking.md's KITTI 0012 table (examples/tracking/kitti_0012_figures.py, the same
# trackers replayed by the Runner and scored from their result files), percent
TABLE = {
    "sort": {"mot/Car/MOTA": 79.7, "mot/Car/MOTP": 85.5, "mot/Car/IDF1": 77.9,
             "mot/Car/HOTA": 62.1, "mot/Pedestrian/MOTA": -20.3, "mot/Pedestrian/HOTA": 8.1,
             "mot3d/car/sAMOTA": 47.5, "mot3d/car/AMOTA": 35.7, "mot3d/car/AMOTP": 40.6},
    "ab3dmot": {"mot/Car/MOTA": 83.9, "mot/Car/MOTP": 86.5, "mot/Car/IDF1": 83.7,
                "mot/Car/HOTA": 70.2, "mot/Pedestrian/MOTA": -79.7, "mot3d/car/sAMOTA": 79.9,
                "mot3d/car/AMOTA": 43.8, "mot3d/car/AMOTP": 79.1,
                "mot3d/cyclist/sAMOTA": 99.9},
}


def _experiment(tmp_path: Path, shared_dir: Path) -> tuple[dict[str, object], Path]:
    kitti = shared_dir / "kitti" / "tracking"
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    kitti_to_mcap(root=kitti / "training", out_path=recordings / "0012.mcap", sequence="0012",
                  detections_paths=sorted((kitti / "detections_pointrcnn").glob("*_0012.txt")))
    text = EXAMPLE.read_text().replace("@KITTI_RECORDINGS@", str(recordings)).replace(
        "@KITTI_LABELS@", str(kitti / "training" / "label_02"))
    return tomllib.loads(text), kitti / "training" / "label_02" / "0012.txt"


@pytest.mark.slow
def test_kitti_example_equals_the_kitti_table(tmp_path: Path, shared_dir: Path) -> None:
    doc, labels = _experiment(tmp_path, shared_dir)
    config = experiment_from_dict(doc, source=str(EXAMPLE), base_dir=tmp_path)
    run_experiment(config, tmp_path / "out", rrd=False, strategies=list(TABLE))
    results = {r.strategy: r for r in find_results(tmp_path / "out")}
    assert set(results) == set(TABLE)
    for strategy, expected in TABLE.items():
        r = results[strategy]
        for key, value in expected.items():
            assert 100 * r.summary[key] == pytest.approx(value, abs=0.05), (strategy, key)
        kitti_file = r.path / "tracks-mot.kitti.txt"
        mot_file = r.path / "tracks-mot.mot.txt"
        assert kitti_file.is_file() and mot_file.is_file()
        assert (r.path / "tracks-mot3d.kitti.txt").read_bytes() == kitti_file.read_bytes()
        # the written files score the same with the library directly
        car = evaluate_sequence(load_kitti_sequence(labels, kitti_file, cls="car",
                                                    num_frames=78)).summary()
        assert car["MOTA"] == pytest.approx(r.summary["mot/Car/MOTA"], abs=1e-12)
        three_d = strategy == "ab3dmot"
        m = evaluate_3dmot_files(labels, kitti_file, cls="car", num_frames=78, iou3d=three_d)
        assert m.samota == pytest.approx(r.summary["mot3d/car/sAMOTA"], abs=1e-12)
        lines = mot_file.read_text().splitlines()
        first = lines[0].split(",")
        assert first[0] == "1" and len(first) == 10  # MOTChallenge frames count from 1


def test_kitti_options_are_checked(tmp_path: Path) -> None:
    doc = tomllib.loads(EXAMPLE.read_text().replace("@KITTI_RECORDINGS@", str(tmp_path)))
    (tmp_path / "0012.mcap").write_bytes(b"")
    doc["metrics"]["mot"]["classes"] = ["Car", "Cyclist"]
    with pytest.raises(ExperimentError, match="car and pedestrian only, not 'Cyclist'"):
        experiment_from_dict(doc, source="kitti.toml", base_dir=tmp_path)
    doc["metrics"]["mot"]["classes"] = ["Car"]
    del doc["metrics"]["mot"]["kitti_labels"]
    with pytest.raises(ExperimentError, match=r"metrics\.mot\.kitti_labels: is required"):
        experiment_from_dict(doc, source="kitti.toml", base_dir=tmp_path)
    doc["metrics"]["mot"]["preprocess"] = "trackeval"
    with pytest.raises(ExperimentError, match=r"metrics\.mot\.preprocess"):
        experiment_from_dict(doc, source="kitti.toml", base_dir=tmp_path)
    doc["metrics"]["mot3d"]["classes"] = ["truck"]
    doc["metrics"]["mot"]["preprocess"] = "none"
    with pytest.raises(ExperimentError, match=r"metrics\.mot3d\.classes"):
        experiment_from_dict(doc, source="kitti.toml", base_dir=tmp_path)
