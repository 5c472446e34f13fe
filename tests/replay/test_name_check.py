"""Every topic and frame a pipeline or an experiment names is checked against each recording
before any frame runs or any output is written (issue 28 item 3): one line naming the file, the
key, the name, the recording and the closest names it has; exit 2; nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest

from replay.cli import main

PIPELINE = """
[pipeline]
recordings = ["{rec}"]
driver = "scan"
[streams.scan]
topic = "{scan}"
{extra}
[[modules]]
name = "clip"
type = "range_clip"
inputs = {{ scan = "scan" }}
"""


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = tmp_path_factory.mktemp("rec") / "sim.mcap"
    assert main(["simulate", "indoor", "--duration-s", "0.5", "--out", str(rec)]) == 0
    return rec


def _run(tmp_path: Path, rec: Path, *, scan: str = "/scan", extra: str = "") -> tuple[int, Path]:
    toml = tmp_path / "p.toml"
    toml.write_text(PIPELINE.format(rec=rec, scan=scan, extra=extra))
    out = tmp_path / "out"
    code = main(["run", str(toml), "--out", str(out / "dir"), "--rrd", str(out / "r.rrd")])
    return code, toml


@pytest.mark.parametrize(("scan", "extra", "key", "name", "near"), [
    ("/scna", "", "streams.scan.topic", "/scna", "/scan"),
    ("/scan", '[inputs.dets]\ntopic = "/scann"\nx = "a"\ny = "b"\nw = "c"\nh = "d"',
     "inputs.dets.topic", "/scann", "/scan"),
    ("/scan", '[ground_truth]\nscan = "/ground_truth/scna"', "ground_truth.scan",
     "/ground_truth/scna", "/ground_truth/scan"),
    ("/scan", '[tf]\ntopics = ["/tf", "/tf_statik"]', "tf.topics[1]", "/tf_statik",
     "/tf_static"),
    ("/scan", '[[tf.static]]\nparent = "base_lnik"\nchild = "lasr"', "tf.static[0].parent",
     "base_lnik", "base_link"),
    ("/scan", '[streams.cloud]\ntopic = "/scan"\nevery = true\n[[modules]]\nname = "d"\n'
     'type = "depth_to_scan"\ninputs = { points = "cloud" }\n'
     'params = { target_frame = "base_scna" }', "modules[0].params.target_frame", "base_scna",
     "base_scan"),
])  # fmt: skip
def test_a_missing_name_is_one_line_and_nothing_is_written(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], scan: str, extra: str,
    key: str, name: str, near: str,
) -> None:
    code, toml = _run(tmp_path, recording, scan=scan, extra=extra)
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert f"{toml}: {key}:" in err and repr(name) in err and str(recording) in err
    assert "closest: " in err and near in err.split("closest: ")[1]
    assert not (tmp_path / "out").exists()  # nothing written


def test_a_static_chain_hung_on_the_recording_tree_is_accepted(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    extra = ('[[tf.static]]\nparent = "base_link"\nchild = "mount"\n'
             '[[tf.static]]\nparent = "mount"\nchild = "extra_sensor"')
    code, _ = _run(tmp_path, recording, extra=extra)
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "out" / "dir" / "summary.json").is_file()


EXPERIMENT = """
[experiment]
name = "t"
recordings = ["{rec}"]
max_frames = 2
[pipeline]
driver = "scan"
streams.scan = {{ topic = "/scan" }}
[ground_truth]
truth = "/ground_truth/scan"
[metrics.range]
kind = "range"
pred = "scan"
truth = "truth"
[strategies.lidar]
outputs = {{ scan = "scan" }}
[strategies.sonar]
streams = {{ sonar = {{ topic = "/sonar/lfet", every = true }} }}
outputs = {{ scan = "scan" }}
"""


def test_compare_checks_every_strategy_before_any_job(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    toml = tmp_path / "e.toml"
    toml.write_text(EXPERIMENT.format(rec=recording))
    out = tmp_path / "out"
    assert main(["compare", str(toml), "--out", str(out), "--no-report"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert f"{toml}: strategies.sonar (pipeline streams.sonar.topic):" in err
    assert "'/sonar/lfet'" in err and str(recording) in err and "/sonar/left" in err
    assert not out.exists()  # not even the lidar strategy ran
    bad_truth = EXPERIMENT.format(rec=recording).replace('"/ground_truth/scan"',
                                                         '"/ground_truth/scna"')
    toml.write_text(bad_truth)
    assert main(["compare", str(toml), "--out", str(out), "--no-report"]) == 2
    err = capsys.readouterr().err  # a shared stream: its key in the experiment file
    assert f"{toml}: ground_truth.truth: topic '/ground_truth/scna'" in err
    assert "closest: /ground_truth/scan" in err and not out.exists()


def test_compare_shows_progress_of_its_jobs(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from replay import progress

    monkeypatch.setattr(progress, "STATUS_EVERY_S", 0.0)
    toml = tmp_path / "e.toml"
    toml.write_text(EXPERIMENT.format(rec=recording).replace("/sonar/lfet", "/sonar/left"))
    out = tmp_path / "out"
    assert main(["compare", str(toml), "--out", str(out), "--no-report", "--no-rrd"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert "\r" not in "".join(lines)  # status lines, no bar, when stderr is not a terminal
    status = [ln for ln in lines if ln.startswith("fusion-replay: compare: strategies: ")]
    assert status and status[-1].startswith(
        "fusion-replay: compare: strategies: 2/2 job (100 %)")
    assert f"2 jobs finished: results in {out / 'results'}" in lines
    assert main(["compare", str(toml), "--out", str(out), "--no-report", "--no-rrd"]) == 0
    cached = capsys.readouterr().err  # all cached: no progress to show
    assert "compare: strategies" not in cached and "2 cached" in cached
