"""Track statistics without ground truth, and the iCA run's recorded tracker beside ours in one
experiment (examples/field/ica_compare.toml)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from metrics.experiment import experiment_from_dict, run_experiment
from metrics.results import find_results
from metrics.track_stats import track_stats

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "field" / "ica_compare.toml"


def _box(x: float) -> list[float]:
    return [x, 0.0, x + 10.0, 10.0]


def test_hand_built_tracks() -> None:
    # frames: id 1 on 0,1,3,4 (one gap: a fragmentation); id 2 on 0,1 then the same object
    # (same box) as id 3 on 2,3,4 (one id switch); id 4 once (a short track)
    ids = [np.array([1, 2]), np.array([1, 2]), np.array([3]), np.array([1, 3, 4]),
           np.array([1, 3])]
    boxes = [np.array([_box(0), _box(50)]), np.array([_box(1), _box(50)]),
             np.array([_box(50)]), np.array([_box(2), _box(51), _box(90)]),
             np.array([_box(2), _box(51)])]
    s = track_stats(ids, boxes, min_length=2)
    assert s.tracks == 4
    assert s.mean_length == pytest.approx((4 + 2 + 3 + 1) / 4)
    assert s.short_tracks == 1
    assert s.fragmentations == 1
    assert s.id_switches == 1
    assert s.per_frame == pytest.approx((2 + 2 + 1 + 3 + 2) / 5)
    # boxes apart by more than the IoU threshold are other objects, not switches
    far = [np.array([_box(0)]), np.array([_box(9)])]
    assert track_stats([np.array([1]), np.array([2])], far).id_switches == 0


def test_ica_recorded_tracker_beside_ours(shared_dir: Path, tmp_path: Path) -> None:
    doc = tomllib.loads(EXAMPLE.read_text().replace("@RECORDINGS@", str(shared_dir)))
    doc["experiment"]["bootstrap"] = {"resamples": 10}
    doc["strategies"] = {k: doc["strategies"][k] for k in ("theirs", "sort")}
    config = experiment_from_dict(doc, source=str(EXAMPLE), base_dir=EXAMPLE.parent)
    out = tmp_path / "out"
    run_experiment(config, out, rrd=False, max_frames=120)
    res = {r.strategy: r.summary for r in find_results(out)}
    assert set(res) == {"theirs", "sort"}
    theirs, sort = res["theirs"], res["sort"]
    # the recorded tracker against itself is perfect; ours agree with it only in part
    assert theirs["vs_theirs/MOTA"] == 1.0 and theirs["vs_theirs/IDSW"] == 0
    assert 0.0 < sort["vs_theirs/MOTA"] < 1.0
    for s in (theirs, sort):
        assert s["tracks/tracks"] >= 5 and s["tracks/mean_length"] > 1
