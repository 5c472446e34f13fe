"""The driving metric kinds (``distance``, ``evidence``, ``detection`` with a difficulty filter)
through ``compare`` on the hand-built scene of :mod:`driving_scene` (expected values as
arithmetic), and their table checks."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest
from driving_scene import write_scene

from metrics.difficulty import PRESETS, difficulty_from_spec
from metrics.errors import MetricsError
from metrics.experiment import experiment_from_dict, run_experiment
from metrics.experiment.errors import ExperimentError
from metrics.results import find_results

DOC: dict[str, Any] = {
    "experiment": {"name": "scene", "recordings": ["scene.mcap"]},
    "pipeline": {"driver": "truth", "sync": {"policy": "exact"},
                 "tf": {"topics": ["/tf_static"]},
                 "streams": {"camera": {"topic": "/detections/camera"}}},
    "ground_truth": {"truth": "/ground_truth/detections",
                     "truth_3d": "/ground_truth/detections_3d",
                     "objects": "/ground_truth/objects"},
    "metrics": {
        "dist": {"kind": "distance", "pred": "boxes", "truth": "truth", "truth_3d": "truth_3d"},
        "dist_mod": {"kind": "distance", "pred": "boxes", "truth": "truth",
                     "truth_3d": "truth_3d", "difficulty": "moderate", "objects": "objects"},
        "det": {"kind": "detection", "pred": "boxes", "truth": "truth",
                "classes": ["Car", "Pedestrian", "Cyclist"]},
        "det_mod": {"kind": "detection", "pred": "boxes", "truth": "truth",
                    "classes": ["Car", "Pedestrian", "Cyclist"], "difficulty": "moderate",
                    "objects": "objects"},
        "ds": {"kind": "evidence", "pred": "boxes", "truth": "truth",
               "classes": ["Car", "Pedestrian", "Cyclist"]},
    },
    "strategies": {
        "module": {"outputs": {"boxes": "dets.boxes"}, "modules": [
            {"name": "dets", "type": "detections_2d", "inputs": {"detections": "camera"}}]},
        "stream": {"outputs": {"boxes": "camera"}},
    },
}


def _summaries(tmp_path: Path, doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    write_scene(tmp_path / "scene.mcap")
    config = experiment_from_dict(doc, source="scene.toml", base_dir=tmp_path)
    run_experiment(config, tmp_path / "out", rrd=False)
    return {r.strategy: r.summary for r in find_results(tmp_path / "out")}


def test_distance_evidence_and_difficulty_on_the_hand_built_scene(tmp_path: Path) -> None:
    results = _summaries(tmp_path, DOC)
    assert set(results) == {"module", "stream"}
    for s in results.values():
        # all truth: a (8 m, centre 10) at 9 m; b (19.5 m, centre 20) at 19 m; c (29.5 m) and
        # a in frame 2 without a distance
        assert s["dist/n"] == 4 and s["dist/n_covered"] == 2
        assert s["dist/coverage"] == pytest.approx(2 / 4)
        assert s["dist/mae_m"] == pytest.approx((1.0 + 0.5) / 2)
        assert s["dist/rmse_m"] == pytest.approx(math.sqrt((1.0 + 0.25) / 2))
        assert s["dist/centre_mae_m"] == pytest.approx((1.0 + 1.0) / 2)
        assert s["dist/class_accuracy"] == pytest.approx(1 / 3)  # only a's box says Car rightly
        assert s["dist/mae_m@0-10m"] == pytest.approx(1.0)
        assert s["dist/mae_m@10-20m"] == pytest.approx(0.5)
        assert s["dist/coverage@20-30m"] == 0.0
        assert s["dist/Car/coverage"] == pytest.approx(1 / 2)
        assert s["dist/Pedestrian/mae_m"] == pytest.approx(0.5)
        # moderate: b (occlusion 2) and c (10 px) ignored: a twice, one distance
        assert s["dist_mod/n"] == 2 and s["dist_mod/coverage"] == pytest.approx(1 / 2)
        assert s["dist_mod/mae_m"] == pytest.approx(1.0)
        # class-aware detection, all truth: Car TP 1 (a), FP 2 (the Car boxes on b and c),
        # FN 1 (a in frame 2); b and c missed
        assert (s["det/Car/TP"], s["det/Car/FP"], s["det/Car/FN"]) == (1, 2, 1)
        assert s["det/Pedestrian/FN"] == 1 and s["det/Cyclist/FN"] == 1
        # moderate: b, c ignored; the Car box on b still a FP (class-aware: no match), the one
        # on c (10 px) is ignored when unmatched
        assert (s["det_mod/Car/TP"], s["det_mod/Car/FP"], s["det_mod/Car/FN"]) == (1, 1, 1)
        assert s["det_mod/Pedestrian/FN"] == 0 and s["det_mod/Cyclist/FN"] == 0
        # evidence: each matched object's scores as masses, rest on Θ
        assert s["ds/Car/m_car"] == pytest.approx(0.8)
        assert s["ds/Car/m_pedestrian"] == pytest.approx(0.1)
        assert s["ds/Car/m_theta"] == pytest.approx(0.05)
        assert s["ds/Pedestrian/m_pedestrian"] == pytest.approx(0.3)
        assert s["ds/Pedestrian/m_theta"] == pytest.approx(0.05)
        assert s["ds/Cyclist/n"] == 1 and s["ds/Cyclist/m_theta"] == pytest.approx(0.1)


def test_tracking_difficulty_drops_ignored_truth_and_the_tracks_on_it(tmp_path: Path) -> None:
    doc = copy.deepcopy(DOC)
    doc["metrics"] = {
        "mot": {"kind": "tracking", "pred": "boxes", "truth": "truth"},
        "mot_mod": {"kind": "tracking", "pred": "boxes", "truth": "truth",
                    "difficulty": "moderate", "objects": "objects"},
    }
    results = _summaries(tmp_path, doc)
    for s in results.values():
        # all: 4 objects (a, b, c; a again), the three boxes found, a missed in frame 2
        assert (s["mot/FN"], s["mot/FP"]) == (1, 0)
        assert s["mot/MOTA"] == pytest.approx(1 - 1 / 4)
        # moderate: b and c ignored with the boxes on them: a found once, missed once
        assert (s["mot_mod/FN"], s["mot_mod/FP"]) == (1, 0)
        assert s["mot_mod/MOTA"] == pytest.approx(1 - 1 / 2)


def test_driving_kind_tables_are_checked(tmp_path: Path) -> None:
    write_scene(tmp_path / "scene.mcap")
    bad = [
        ("dist", {"truth_3d": "nope"}, "metrics.dist.truth_3d"),
        ("dist", {"bands_m": [0, 20, 10]}, "metrics.dist.bands_m"),
        ("dist", {"difficulty": "medium", "objects": "objects"}, "is not one of"),
        ("dist", {"difficulty": "moderate"}, "metrics.dist.objects"),
        ("dist", {"objects": "objects"}, "is used by difficulty"),
        ("det", {"difficulty": {"max_occlusion": -1}, "objects": "objects"}, "must be a number"),
        ("ds", {"sources": "both"}, "metrics.ds.sources"),
        ("ds", {"masses": []}, "metrics.ds.masses"),
    ]
    for metric, change, message in bad:
        doc = copy.deepcopy(DOC)
        doc["metrics"][metric].update(change)
        with pytest.raises(ExperimentError, match=message):
            experiment_from_dict(doc, source="scene.toml", base_dir=tmp_path)


def test_difficulty_presets() -> None:
    assert difficulty_from_spec("moderate", "d") == PRESETS["moderate"]
    custom = difficulty_from_spec({"preset": "hard", "min_height_px": 40}, "d")
    assert (custom.min_height_px, custom.max_occlusion, custom.name) == (40.0, 2, "hard+custom")
    with pytest.raises(MetricsError, match=r"d.colour: unknown key"):
        difficulty_from_spec({"colour": 1}, "d")


def test_report_pools_the_driving_kinds_per_frame_and_tables_them_per_tag(
        tmp_path: Path) -> None:
    from metrics.report import build_report
    from metrics.report.summary import summarise

    write_scene(tmp_path / "day.mcap")
    write_scene(tmp_path / "night.mcap", shift_ns=1_000_000_000)
    doc = copy.deepcopy(DOC)
    doc["experiment"] = {"name": "scene", "recordings": ["day.mcap", "night.mcap"],
                         "tags": {"day": ["day.mcap"], "night": ["night.mcap"]}}
    doc["references"] = [{"source": "a study", "strategy": "module", "subset": "test-night",
                          "values": {"det/Car/precision": 12.5, "ds/Car/m_car": 0.25}}]
    config = experiment_from_dict(doc, source="scene.toml", base_dir=tmp_path)
    run_experiment(config, tmp_path / "out", rrd=False)
    results = find_results(tmp_path / "out")
    one = next(r.summary for r in results if r.strategy == "module" and r.recording == "day")
    # two copies of one scene: the pooled per-frame sums give each recording's own values
    table = summarise(results, scope="test", recordings=("day", "night"))
    cell = table.cells
    assert cell[("module", "dist/mae_m")].value == pytest.approx(one["dist/mae_m"])
    assert cell[("module", "dist/coverage")].value == pytest.approx(100 * one["dist/coverage"])
    assert cell[("module", "dist/n")].value == 2 * one["dist/n"]
    assert cell[("module", "ds/Car/m_car")].value == pytest.approx(0.8)
    assert cell[("module", "ds/Pedestrian/m_theta")].value == pytest.approx(0.05)
    assert cell[("module", "dist/mae_m")].counts["objects"] == 2 * 4
    rep = build_report([tmp_path / "out"], tmp_path / "report")
    md = rep.report_md.read_text()
    for section in ("## Per class: det (test-day)", "## Per class: det (test-night)",
                    "(test-night)\n", "## Objects of dist: estimated depth z"):
        assert section in md
    night = (tmp_path / "report" / "classes-det-test-night.md").read_text()
    assert "12.5" in night  # the quoted figure, in its tag's per-class table only
    assert "12.5" not in (tmp_path / "report" / "classes-det-test-day.md").read_text()
    assert "0.25" in (tmp_path / "report" / "metric-ds-test-night.md").read_text()
    figures = {p.name for p in (tmp_path / "report" / "figures").iterdir()}
    assert {"scenes-det.png", "distance-dist.png", "distance-dist_mod.png"} <= figures
