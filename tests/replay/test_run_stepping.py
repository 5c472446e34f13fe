"""``run``: the Runner's iteration and seeking, the ``--step`` keys, Ctrl-C keeping what was
written, and ``--out`` artefacts (maps as map_server files, scans as MCAP)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rrd_helpers import assert_verifies, child_frame_owners, load_rrd

from replay import open_recording
from replay.config import pipeline_from_dict
from replay.errors import ReplayError
from replay.products import Grid
from replay.rerun_sink import RerunSink
from replay.run_cli import run_pipeline_cli, step_interactively
from replay.runner import FrameResult, Runner


def scan_doc(shipped_dir: Path, **extra: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "pipeline": {"name": "map", "recordings": [str(shipped_dir / "indoor_test.mcap")],
                     "driver": "scan"},
        "sync": {"policy": "nearest", "max_diff_ms": 50},
        "streams": {"scan": {"topic": "/scan"}, "pose": {"topic": "/ground_truth/pose"}},
        "modules": [
            {"name": "clip", "type": "range_clip", "inputs": {"scan": "scan"},
             "params": {"max_range_m": 3.0}},
            {"name": "mapper", "type": "grid_mapper", "inputs": {"scan": "clip.scan",
                                                                  "pose": "pose"},
             "params": {"resolution_m": 0.1, "origin_xy_m": [-1.0, -1.0], "width": 80,
                        "height": 60}},
        ],
    }
    doc.update(extra)
    return doc


def test_runner_is_iterable_and_seeks_in_seconds(shipped_dir: Path) -> None:
    config = pipeline_from_dict(scan_doc(shipped_dir), source="map")
    with Runner(config) as runner:
        stamps = [r.stamp_ns for r in runner]
        assert len(stamps) == 75
        assert runner.origin_ns == stamps[0]
        # 5 Hz scans: 2.0 s after the first frame is frame 10
        runner.seek(2.0)
        result = runner.step()
        assert result is not None and result.stamp_ns == stamps[10]
        runner.seek(stamp_ns=stamps[20])
        result = runner.step()
        assert result is not None and result.stamp_ns == stamps[20]
        again = runner.goto(3)
        assert again is not None and again.stamp_ns == stamps[3]
        ahead = runner.goto(40)
        assert ahead is not None and ahead.stamp_ns == stamps[40]
        with pytest.raises(ReplayError, match="one of them"):
            runner.seek()
        with pytest.raises(ReplayError, match="one of them"):
            runner.seek(1.0, stamp_ns=stamps[0])


def _scripted(lines: list[str]) -> Iterator[str]:
    yield from lines


def test_step_keys_go_forward_back_jump_seek_and_quit(shipped_dir: Path) -> None:
    config = pipeline_from_dict(scan_doc(shipped_dir), source="map")
    keys = _scripted(["", "\x1b[C", "\x1b[D", "b", "b", "12", "s 4.0", "x", "q"])
    said: list[str] = []
    seen: list[int] = []

    def on_frame(result: FrameResult) -> None:
        seen.append(result.index)

    with Runner(config) as runner:
        shown = step_interactively(runner, read=lambda _p: next(keys), say=said.append,
                                   on_frame=on_frame)  # fmt: skip
    # frame 0; Enter → 1; → → 2; ← → 1; b → 0; b: already first; 12; s 4.0 → frame 20;
    # x: unknown (stays); q
    assert seen == [0, 1, 2, 1, 0, 12, 20]
    assert shown == 7
    assert "already at the first frame" in said
    assert any(s.startswith("unknown command 'x'") for s in said)


def test_step_stops_at_end_of_input(shipped_dir: Path) -> None:
    config = pipeline_from_dict(scan_doc(shipped_dir), source="map")

    def read(_prompt: str) -> str:
        raise EOFError

    with Runner(config) as runner:
        assert step_interactively(runner, read=read, say=lambda _s: None,
                                  on_frame=lambda _r: None) == 1  # fmt: skip


def test_out_saves_the_map_as_pgm_yaml_png_and_scans_as_mcap(shipped_dir: Path,
                                                             tmp_path: Path) -> None:
    config = pipeline_from_dict(scan_doc(shipped_dir), source="map")
    out = tmp_path / "out"
    run_pipeline_cli(config, rrd_path=None, out_dir=out, spawn=False, connect_url=None,
                     serve_web=False, start=None, end=None, step=False, salvage=False,
                     parse_time=lambda _t, _r: None, scans_mcap=True)  # fmt: skip
    names = sorted(p.name for p in out.iterdir())
    assert names == ["mapper.map.pgm", "mapper.map.png", "mapper.map.yaml", "products.mcap",
                     "scalars.csv", "summary.json"]
    with Runner(config) as runner:
        results = list(runner)
    last = results[-1].products["mapper.map"]
    assert isinstance(last, Grid)
    pgm = (out / "mapper.map.pgm").read_bytes()
    header, pixels = pgm[: pgm.index(b"255\n") + 4], pgm[pgm.index(b"255\n") + 4:]
    assert header.startswith(b"P5\n") and b"80 60" in header
    image = np.frombuffer(pixels, dtype=np.uint8).reshape(60, 80)[::-1]  # bottom row first
    p = np.asarray(last.probability)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(image == 0, p > 0.65)
        np.testing.assert_array_equal(image == 254, p < 0.196)
    assert "resolution: 0.1" in (out / "mapper.map.yaml").read_text()
    assert (out / "mapper.map.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    with open_recording(out / "products.mcap") as rec:
        topics = {t.name: t.count for t in rec.topics}
        assert topics == {"/clip/scan": 75}
        first = next(rec.messages())
    clipped = results[0].products["clip.scan"]
    np.testing.assert_array_equal(first.data.ranges, clipped.ranges_m)  # NaN where clipped
    assert first.stamp_ns == clipped.stamp_ns
    assert json.loads((out / "summary.json").read_text())["interrupted"] is False


class _Interrupting:
    """Stands in for the keyboard: Ctrl-C after ``n`` frames (raised from the frame hook)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.calls = 0

    def __call__(self, result: FrameResult) -> None:
        self.calls += 1
        if self.calls >= self.n:
            raise KeyboardInterrupt


def test_ctrl_c_keeps_the_rrd_and_the_tables(shipped_dir: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    config = pipeline_from_dict(scan_doc(shipped_dir), source="map")
    rrd, out = tmp_path / "run.rrd", tmp_path / "out"
    hook = _Interrupting(10)
    original = Runner.run

    def run_with_ctrl_c(self: Runner, **kwargs: Any) -> Any:
        inner = kwargs.get("on_frame")

        def both(result: FrameResult) -> None:
            if inner is not None:
                inner(result)
            hook(result)

        return original(self, progress=False, on_frame=both)

    monkeypatch.setattr(Runner, "run", run_with_ctrl_c)
    run_pipeline_cli(config, rrd_path=rrd, out_dir=out, spawn=False, connect_url=None,
                     serve_web=False, start=None, end=None, step=False, salvage=False,
                     parse_time=lambda _t, _r: None)  # fmt: skip
    assert_verifies(rrd)
    assert not list(tmp_path.glob("*.partial"))
    frames = load_rrd(rrd)["/modules/clip/scan"].times_of("Points3D:positions", "frame")
    assert frames == list(range(10))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["frames"] == 10
    assert (out / "mapper.map.pgm").exists()


def test_run_rrd_has_each_frame_once_with_configured_statics(shipped_dir: Path,
                                                            tmp_path: Path) -> None:
    """A pipeline's [[tf.static]] places a frame in Rerun too; a strategy part that logs no
    raw data (as compare's) still never roots a frame that has a parent."""
    doc = scan_doc(shipped_dir, tf={"static": [{"parent": "base_link", "child": "extra_sensor",
                                                "translation_m": [0.1, 0.0, 0.0]}]})
    config = pipeline_from_dict(doc, source="map")
    rrd = tmp_path / "run.rrd"
    with RerunSink(rrd_path=rrd) as sink, Runner(config, sink=sink) as runner:
        for _ in runner:
            pass
    e = load_rrd(rrd)
    assert e["/tf/extra_sensor"].static["Transform3D:parent_frame"] == [["base_link"]]
    assert all(len(o) == 1 for o in child_frame_owners(e).values())
    part = tmp_path / "part.rrd"
    quiet = pipeline_from_dict({**scan_doc(shipped_dir), "outputs": {"log_raw": False}},
                               source="part")  # fmt: skip
    with RerunSink(rrd_path=part) as sink, Runner(quiet, sink=sink, prefix="strategies/a") as r:
        for _ in r:
            pass
    roots = {p for p in load_rrd(part) if p.startswith("/tf_roots/")}
    scan_frame = e["/modules/clip/scan"].rows("CoordinateFrame:frame")[0][0]
    assert f"/tf_roots/{scan_frame}" not in roots  # it has a parent in the recording
