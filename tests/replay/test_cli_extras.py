"""``modules``, plots grouped by unit, cloud decimation, and the viewer found beside the CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from rrd_helpers import load_rrd

from replay.cli import main
from replay.rerun_sink import RerunSink
from replay.rerun_sink.blueprints import series_groups, series_unit
from replay.rerun_sink.stream import viewer_executable


def test_modules_lists_inputs_outputs_and_parameters(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["modules", "--json"]) == 0
    infos = {m["name"]: m for m in json.loads(capsys.readouterr().out)}
    grid = infos["grid_mapper"]
    assert grid["class"] == "fusion.grid:GridMapperModule"
    assert grid["inputs"] == ["scan", "pose"] and grid["outputs"] == ["map"]
    params = {p["name"]: p for p in grid["params"]}
    assert params["resolution_m"]["default"] == 0.05
    assert params["origin_xy_m"]["default"] == [-5.0, -5.0]
    assert main(["modules", "range_clip"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("range_clip  (fusion.basic:RangeClipModule)")
    assert "inputs:  scan" in text and "max_range_m:" in text
    assert main(["modules", "kalman9000"]) == 2
    assert "kalman9000" in capsys.readouterr().err


def test_plots_group_series_by_unit() -> None:
    entities = [
        "modules/rate/rate/period_ms", "modules/rate/rate/rate_hz", "modules/rate/rate/gaps",
        "modules/clip/stats/valid_fraction", "topics/imu/angular_velocity_rad_s",
        "topics/odom/twist_angular_rad_s", "topics/odom/twist_linear_m_s",
        "topics/imu/linear_acceleration_m_s2",
    ]
    groups = dict(series_groups(entities))
    assert groups["rad/s"] == ["topics/imu/angular_velocity_rad_s",
                               "topics/odom/twist_angular_rad_s"]
    assert groups["ms"] == ["modules/rate/rate/period_ms"]  # not beside the 0..1 fraction
    assert groups["fraction"] == ["modules/clip/stats/valid_fraction"]
    assert groups["m/s²"] == ["topics/imu/linear_acceleration_m_s2"]
    assert series_unit("modules/rate/rate/gaps") is None and "modules/rate/rate" in groups


def test_clouds_can_be_decimated(tmp_path: Path) -> None:
    import numpy as np

    from replay.products import Points

    pts = np.arange(300, dtype=np.float32).reshape(100, 3)
    for stride, expected in ((1, 100), (4, 25)):
        rrd = tmp_path / f"c{stride}.rrd"
        with RerunSink(rrd_path=rrd, cloud_stride=stride) as sink:
            sink.log_product("cloud", Points(stamp_ns=1, frame_id="", points=pts),
                             frame_index=0, stamp_ns=1)
        got = load_rrd(rrd)["/cloud"].rows("Points3D:positions")[0]
        assert len(got) == expected
        np.testing.assert_array_equal(got[1], pts[stride])


def test_spawn_finds_the_viewer_beside_the_cli() -> None:
    """``--spawn`` hands Rerun the viewer of this environment (``.venv/bin/rerun``), so it
    starts without the environment on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    assert beside.exists() and viewer_executable() == str(beside)


def test_sinks_of_one_recording_id_do_not_share_times(tmp_path: Path) -> None:
    """Rerun keeps the times set on a thread per recording id; a second sink of the same ids
    (the same recording viewed twice in one process) must not inherit the first's stamp."""
    from replay.products import Text

    for mode in ("both", "log"):
        with RerunSink(rrd_path=tmp_path / f"{mode}.rrd", recording_id="same",
                       timelines=mode) as sink:  # fmt: skip
            sink.set_frame(0, stamp_ns=5_000_000_000, log_time_ns=7_000_000_000)
            sink.log_product("t", Text(stamp_ns=5_000_000_000, text="x"), frame_index=0,
                             stamp_ns=5_000_000_000)
    assert load_rrd(tmp_path / "both.rrd")["/t"].timelines == {"stamp", "log_time", "frame"}
    assert load_rrd(tmp_path / "log.rrd")["/t"].timelines == {"log_time", "frame"}
