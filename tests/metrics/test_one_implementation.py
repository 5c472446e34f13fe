"""The demo and compare score the indoor strategies the same way: the same frames, the same
camera handling, the same fusion FoV, so the same numbers."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from metrics.demo import DEMO_EXPERIMENT
from metrics.experiment import experiment_from_dict, run_experiment
from metrics.results import find_results

COMPARE = Path(__file__).resolve().parents[2] / "examples" / "indoor" / "compare.toml"


def _scores(toml: Path, metric: str, shipped: Path, out: Path) -> dict[str, tuple[float, int]]:
    doc = tomllib.loads(toml.read_text())
    doc["experiment"]["roles"] = {"test": [str(shipped / "indoor_test.mcap")]}
    doc["experiment"]["max_frames"] = 12
    config = experiment_from_dict(doc, source=toml.name, base_dir=toml.parent)
    run_experiment(config, out, rrd=False, strategies=["lidar", "rule", "lidar_camera_sonar"])
    return {r.strategy: (r.summary[f"{metric}/rmse_m"], r.manifest["frames"])
            for r in find_results(out)}


def test_demo_and_compare_give_the_same_fov_rmse(shipped_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    compare = _scores(COMPARE, "range", shipped_dir, tmp_path / "compare")
    demo = _scores(DEMO_EXPERIMENT, "fov", shipped_dir, tmp_path / "demo")
    assert set(compare) == set(demo) == {"lidar", "rule", "lidar_camera_sonar"}
    for strategy, (value, frames) in compare.items():
        assert frames == demo[strategy][1] == 12
        assert value == pytest.approx(demo[strategy][0], abs=1e-12), strategy
