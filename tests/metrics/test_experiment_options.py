"""The range kind's beam options (sonar cones split by what fills them, the simulated world's
materials) and strategies with their own streams, checked against the batch path of
:mod:`fusion.indoor` and :func:`metrics.ranging.range_errors`."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from fusion.indoor import beam_materials, load_indoor
from metrics.experiment import ExperimentError, experiment_from_dict, plan_jobs, run_experiment
from metrics.ranging import cone_surface_masks, range_errors
from metrics.results import find_results
from replay.simulate.indoor_world import MATERIALS

FRAMES = 6
CONES = [[-0.432, 0.092], [-0.092, 0.432]]


def _doc(shipped: Path) -> dict[str, Any]:
    def rng(**kw: Any) -> dict[str, Any]:
        return {"kind": "range", "pred": "scan", "truth": "truth", **kw}

    return {
        "experiment": {"name": "o", "recordings": [str(shipped / "indoor_test.mcap")],
                       "max_frames": FRAMES},
        "pipeline": {"driver": "scan", "sync": {"policy": "nearest", "max_diff_ms": 100},
                     "tf": {"topics": ["/tf", "/tf_static", "/ground_truth/tf"]},
                     "streams": {"scan": {"topic": "/scan"},
                                 "sonar_l": {"topic": "/sonar/left", "every": True}}},
        "ground_truth": {"truth": "/ground_truth/scan"},
        "masks": {"cones": {"cones_rad": CONES}, "camera": {"fov_rad": [-0.75, 0.75]}},
        "metrics": {
            "cones": rng(mask="cones"),
            "single": rng(mask="cones", surface="single"),
            "mixed": rng(mask="cones", surface="mixed"),
            "wall": rng(mask="camera", material="wall"),
            "low": rng(mask="camera", material="low", layout="test"),
        },
        "strategies": {
            "lidar": {"outputs": {"scan": "scan"}},
            "ideal": {"outputs": {"scan": "scan"},
                      "streams": {"sonar_l": {"topic": "/ground_truth/sonar/left",
                                              "every": True}},
                      "modules": [{"name": "s", "type": "sonar_filter",
                                   "inputs": {"range": "sonar_l"}}]},
        },
    }  # fmt: skip


def test_cone_and_material_beams_score_as_the_batch_path(
    shipped_dir: Path, tmp_path: Path
) -> None:
    config = experiment_from_dict(_doc(shipped_dir), source="o.toml", base_dir=tmp_path)
    run_experiment(config, tmp_path / "out", rrd=False)
    result = {r.strategy: r for r in find_results(tmp_path / "out")}["lidar"]
    f = load_indoor(shipped_dir / "indoor_test.mcap", max_scans=FRAMES, keep_points=False)
    pred = f.lidar_for_fusion()
    single, mixed = cone_surface_masks(f.truth_m, f.cone_masks())
    mat = beam_materials(f, "test")
    expected = {
        "cones": range_errors(pred, f.truth_m, mask=f.fov_mask),
        "single": range_errors(pred, f.truth_m, mask=single),
        "mixed": range_errors(pred, f.truth_m, mask=mixed),
        "wall": range_errors(pred, f.truth_m,
                             mask=(mat == MATERIALS.index("wall")) & f.camera_fov_mask),
        "low": range_errors(pred, f.truth_m,
                            mask=(mat == MATERIALS.index("low")) & f.camera_fov_mask),
    }  # fmt: skip
    for name, e in expected.items():
        assert e.n_beams > 0
        assert result.summary[f"{name}/rmse_m"] == pytest.approx(e.rmse_m, rel=1e-12), name
        assert result.summary[f"{name}/mae_m"] == pytest.approx(e.mae_m, rel=1e-12), name
    # the split partitions the cones' beams
    assert expected["single"].n_beams + expected["mixed"].n_beams == expected["cones"].n_beams


def test_a_strategy_reads_its_own_streams(shipped_dir: Path, tmp_path: Path) -> None:
    config = experiment_from_dict(_doc(shipped_dir), source="o.toml", base_dir=tmp_path)
    jobs = {j.strategy: j for j in plan_jobs(config, rrd=False)}
    assert jobs["lidar"].pipeline["streams"]["sonar_l"]["topic"] == "/sonar/left"
    ideal = jobs["ideal"].pipeline["streams"]
    assert ideal["sonar_l"]["topic"] == "/ground_truth/sonar/left"
    assert ideal["scan"] == jobs["lidar"].pipeline["streams"]["scan"]  # the rest is shared
    doc = _doc(shipped_dir)
    doc["strategies"]["v"] = {"base": "lidar", "streams": {"scan": {"topic": "/scan"}}}
    with pytest.raises(ExperimentError, match="a variation"):
        experiment_from_dict(doc, source="o.toml", base_dir=tmp_path)
    doc = _doc(shipped_dir)
    doc["strategies"]["ideal"]["streams"]["sonar_l"] = {"topic": "/ground_truth/sonar/left",
                                                       "every": "yes"}  # fmt: skip
    with pytest.raises(ExperimentError, match=r"strategies.ideal.*every"):
        experiment_from_dict(doc, source="o.toml", base_dir=tmp_path)


@pytest.mark.parametrize(("change", "match"), [
    ({"metrics.cones.surface": "some"}, r"metrics.cones.surface: must be one of single, mixed"),
    ({"metrics.wall.surface": "single"}, r"metrics.wall.surface: needs a mask of cones"),
    ({"metrics.low.material": "wood"}, r"metrics.low.material: unknown material 'wood'"),
    ({"metrics.low.layout": "kitchen"}, r"metrics.low.layout: must be one of auto"),
    ({"masks.cones.cones_rad": [[0.1]]}, r"masks.cones.cones_rad: must be \[\[lo, hi\]"),
])  # fmt: skip
def test_option_errors_name_the_key(
    shipped_dir: Path, tmp_path: Path, change: dict[str, Any], match: str
) -> None:
    doc = copy.deepcopy(_doc(shipped_dir))
    for dotted, value in change.items():
        table, name, key = dotted.split(".")
        doc[table][name][key] = value
    with pytest.raises(ExperimentError, match=match):
        experiment_from_dict(doc, source="o.toml", base_dir=tmp_path)


def test_tables_without_the_options_keep_their_cache_keys(
    shipped_dir: Path, tmp_path: Path
) -> None:
    """The options add no defaults to a table that does not use them (old caches stay valid)."""
    doc = _doc(shipped_dir)
    doc["metrics"]["plain"] = {"kind": "range", "pred": "scan", "truth": "truth",
                               "mask": "camera"}  # fmt: skip
    config = experiment_from_dict(doc, source="o.toml", base_dir=tmp_path)
    params = {m.name: dict(m.params) for m in config.metrics}
    assert params["plain"] == {"pred": "scan", "truth": "truth", "mask": "camera",
                               "fov_rad": [-0.75, 0.75], "tolerance_m": 0.05,
                               "range_max_m": 3.5}  # fmt: skip
    assert params["single"]["rel_tol"] == 0.05 and "material" not in params["single"]
    assert params["wall"]["layout"] == "auto" and params["wall"]["world_frame"] == "map"
