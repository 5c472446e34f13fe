"""``examples/driving/kitti_object.toml`` through ``compare`` on KITTI object frame 000000 (one
pedestrian, label depth z = 8.41 m): each low- and mid-level variant's distance of the label's
box, scored by the ``distance`` kind and listed per object beside the label's depth."""

from __future__ import annotations

import csv
import io
import tomllib
from pathlib import Path

import pytest

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.report.driving import object_distance_lines
from metrics.results import find_results
from replay.convert.kitti import kitti_to_mcap

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "driving" / "kitti_object.toml"
LABEL_Z_M = 8.41  # label_2/000000.txt


@pytest.mark.slow
def test_kitti_object_distances_beside_the_label(tmp_path: Path, shared_dir: Path) -> None:
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    kitti_to_mcap(root=shared_dir / "kitti" / "object" / "training",
                  out_path=recordings / "000000.mcap", frames=["000000"])
    doc = tomllib.loads(EXAMPLE.read_text().replace("@KITTI_RECORDINGS@", str(recordings)))
    config = experiment_from_dict(doc, source=str(EXAMPLE), base_dir=tmp_path)
    run_experiment(config, tmp_path / "out", rrd=False)
    results = find_results(tmp_path / "out")
    depth, summary = {}, {}
    for r in results:
        (row,) = csv.DictReader(io.StringIO((r.path / "objects-distance.csv").read_text()))
        assert row["class"] == "Pedestrian"
        assert float(row["true_z_m"]) == pytest.approx(LABEL_Z_M, abs=0.005)
        depth[r.strategy] = float(row["est_z_m"])
        summary[r.strategy] = r.summary
    print("\n".join(object_distance_lines(results)))
    # the nearest mode and the cluster centre find the pedestrian; the mean and the median are
    # pulled to the buildings behind (about two thirds of the box's points): reported as is
    for name in ("low_nearest_mode", "mid"):
        assert abs(depth[name] - LABEL_Z_M) < 0.5, name
    assert depth["low_mean"] > 12.0 and depth["low_median"] > 12.0
    for s in summary.values():
        assert s["distance/coverage"] == 1.0 and s["distance/n"] == 1
    # the distance to the box's nearest point (8.27 m) is what the MAE is against
    assert summary["low_nearest_mode"]["distance/mae_m"] == pytest.approx(0.33, abs=0.01)
    assert summary["mid"]["distance/centre_mae_m"] < summary["mid"]["distance/mae_m"]
