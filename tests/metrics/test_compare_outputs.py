"""Regression tests of issue 16's compare: an exclusive lock on the output folder, one line for
every output-path fault, ``.rrd`` files that hold the same data on every run, and experiment
files validated like pipelines."""

from __future__ import annotations

import copy
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from replay.cli import main
from replay.errors import OutputError
from replay.outputs import exclusive

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "indoor" / "compare.toml"
QUICK = ("--strategy", "lidar", "--max-frames", "2", "--no-rrd", "--no-report")


def one_line(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    rc = main(["compare", str(EXAMPLE), *args, *QUICK])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("fusion-replay: error: "), err
    return err[0]


def test_a_second_compare_on_the_same_folder_is_refused(tmp_path: Path) -> None:
    """Two runs on one --out both computed everything and one died with a FileNotFoundError
    on a .partial file."""
    out = tmp_path / "out"
    out.mkdir()
    with exclusive(out, "compare"):
        run = subprocess.run(
            [sys.executable, "-m", "replay.cli", "compare", str(EXAMPLE), "--out", str(out),
             *QUICK], capture_output=True, text=True, timeout=300, check=False)
        with exclusive(out, "compare"):  # re-entrant within the holder
            pass
    lines = run.stderr.splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert f"{out}: another compare is writing this folder (pid {os.getpid()} on " in lines[0]
    assert not (out / "results").exists()
    # The lock goes with its holder: now the run goes through.
    rc = main(["compare", str(EXAMPLE), "--out", str(out), *QUICK])
    assert rc == 0
    assert (out / "results").is_dir()


def test_the_lock_is_released_when_its_holder_is_killed(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    code = ("import sys, time\nfrom pathlib import Path\nfrom replay.outputs import exclusive\n"
            "with exclusive(Path(sys.argv[1]), 'compare'):\n    print('held', flush=True)\n"
            "    time.sleep(600)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(OutputError, match=rf"pid {holder.pid} on "), \
                exclusive(out, "compare"):
            pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with exclusive(out, "compare"):
        pass


def test_output_path_faults_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    """--out that is a file, a parent that is a file, results/ or rrd/ that is a file each gave
    a traceback."""
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert "is a file" in one_line(capsys, "--out", str(a_file))
    line = one_line(capsys, "--out", str(a_file / "out"))
    assert f"{a_file} is a file, not a folder" in line
    for part in ("results", "rrd", "report"):
        out = tmp_path / f"out_{part}"
        out.mkdir()
        (out / part).write_text("x")
        assert f"{out / part}: is a file, not a folder" in one_line(capsys, "--out", str(out))


def _without_dac(command: list[str], **kwargs: object) -> subprocess.CompletedProcess[str]:
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv: permissions cannot be denied")
        command = [setpriv, "--bounding-set", "-dac_override,-dac_read_search", *command]
    return subprocess.run(command, capture_output=True, text=True, timeout=300, check=False,
                          **kwargs)  # type: ignore[call-overload]


def test_read_only_output_folder_is_one_line(tmp_path: Path) -> None:
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        run = _without_dac([sys.executable, "-m", "replay.cli", "compare", str(EXAMPLE),
                            "--out", str(out), *QUICK])
    finally:
        out.chmod(0o755)
    lines = run.stderr.splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert f"{out}: cannot write into this folder (permission denied)" in lines[0]
    assert list(out.iterdir()) == []


def test_full_output_disk_is_one_line(tmp_path: Path) -> None:
    """A disk that fills half-way (here: a file-size limit, which fails writes the same way):
    one line naming the file that could not be written, no traceback."""
    out = tmp_path / "full"
    code = (
        "import resource, signal, sys\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))\n"
        "from replay.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, "compare", str(EXAMPLE), "--out", str(out), "--strategy",
         "lidar", "--max-frames", "3", "--no-report"],
        capture_output=True, text=True, timeout=300, check=False,
        env={**os.environ, "RUST_LOG": "off"},
    )
    # Progress lines come first; then exactly one error. (Rerun's own file writer logs its
    # failure through Rust's logger too; RUST_LOG=off keeps that out of this check.)
    errors = [ln for ln in run.stderr.splitlines() if ln.startswith("fusion-replay:")]
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    assert len(errors) == 1 and "cannot write" in errors[0], run.stderr
    assert errors[0] == run.stderr.splitlines()[-1]


@pytest.mark.slow
def test_rrd_files_hold_the_same_data_on_every_run(tmp_path: Path) -> None:
    """The .rrd files differed from run to run, even in size. They hold the same data
    (``rerun rrd compare``; each part in the same order, the merged file maybe not); their bytes
    differ only in what Rerun makes per run (chunk and row ids of wall-clock time and chance,
    the recording's start time), see docs/hardening.md."""
    rerun = Path(sys.executable).with_name("rerun")
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        assert main(["compare", str(EXAMPLE), "--out", str(out), "--strategy", "lidar",
                     "--strategy", "rule", "--max-frames", "3", "--no-report"]) == 0
        outs.append(out)
    files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*.rrd"))
    assert Path("rrd/indoor_test.rrd") in files
    for rel in files:
        # The merged file's chunks come in the order `rerun rrd merge` finishes them: the
        # same data, not always the same order. Every part is the same in order too.
        order = ["--unordered"] if rel.parts[0] == "rrd" and rel.parent.name != "parts" else []
        run = subprocess.run([str(rerun), "rrd", "compare", *order, str(outs[0] / rel),
                              str(outs[1] / rel)], capture_output=True, text=True, timeout=120,
                             check=False)
        assert run.returncode == 0, (rel, run.stdout[-500:], run.stderr[-500:])


def test_experiment_files_refuse_what_pipelines_refuse(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Non-finite numbers anywhere, wrong types, a binary file: one line naming the key."""
    import tomllib

    from metrics.experiment import ExperimentError, experiment_from_dict

    doc = tomllib.loads(EXAMPLE.read_text())

    bad = copy.deepcopy(doc)
    bad["metrics"]["range"]["tolerance_m"] = float("inf")
    with pytest.raises(ExperimentError, match=r"metrics\.range\.tolerance_m: must be a finite"):
        experiment_from_dict(bad, source="e.toml", base_dir=EXAMPLE.parent)
    bad = copy.deepcopy(doc)
    bad["metrics"]["range"]["tolerance_m"] = "close"
    with pytest.raises(ExperimentError, match=r"metrics\.range\.tolerance_m: must be a number"):
        experiment_from_dict(bad, source="e.toml", base_dir=EXAMPLE.parent)
    bad = copy.deepcopy(doc)
    bad["experiment"]["bootstrap"] = {"resamples": "many"}
    with pytest.raises(ExperimentError, match=r"experiment\.bootstrap: resamples must be an "
                                              "integer"):
        experiment_from_dict(bad, source="e.toml", base_dir=EXAMPLE.parent)
    bad = copy.deepcopy(doc)
    bad["shared_modules"][0]["inputs"] = {"pose": "gt_pose"}
    with pytest.raises(ExperimentError, match=r"input 'scan' of module type 'grid_mapper' is "
                                              "bound to nothing"):
        experiment_from_dict(bad, source="e.toml", base_dir=EXAMPLE.parent)
    binary = tmp_path / "e.toml"
    binary.write_bytes(bytes(range(256)))
    assert main(["compare", str(binary), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "not a TOML text file" in err[0], err
