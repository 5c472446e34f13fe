"""The everyday edges of the commands (issue 28): output folders made, no ``.partial`` name in a
finished output, hints that name CLI flags, global flags after the command, progress on a
terminal and off it, shipped files never replaced unless named, degenerate fits refused."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from replay import progress
from replay.cli import main
from replay.sources import open_recording

SHIPPED = Path(__file__).resolve().parents[2] / "recordings" / "indoor_test.mcap"


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_convert_ros2_names_the_storage_file_after_the_bag(tmp_path: Path, storage: str,
                                                           capsys: pytest.CaptureFixture[str],
                                                           ) -> None:  # fmt: skip
    out = tmp_path / "new" / "folder" / "run_ros2"  # a missing folder is made
    assert main(["convert", "ros2", str(SHIPPED), "--topic", "/odom", "--topic", "/tf",
                 "--storage", storage, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"into {out}" in err.splitlines()[-1]  # the last line says what was written where
    suffix = ".db3" if storage == "sqlite3" else ".mcap"
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", f"run_ros2{suffix}"]
    assert "partial" not in (out / "metadata.yaml").read_text()
    assert not list(tmp_path.rglob("*partial*"))
    with open_recording(out) as rec:
        assert {t.name for t in rec.topics} == {"/odom", "/tf"}


def test_global_flags_after_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "--debug", str(SHIPPED)]) == 0
    assert "duration" in capsys.readouterr().out
    assert main(["info", "--no-such-flag", str(SHIPPED)]) == 2
    err = capsys.readouterr().err
    assert "No such option" in err and "fusion-replay info --help" in err


def test_hints_name_the_cli_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a.mcap"
    assert main(["simulate", "indoor", "--duration-s", "0.5", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["simulate", "indoor", "--duration-s", "0.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and "overwrite=True" not in err


def test_status_lines_when_stderr_is_not_a_terminal(monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(progress, "STATUS_EVERY_S", 0.0)
    monkeypatch.setattr(progress, "_enabled", True)
    with progress.long_step("train scan-nn", total=4, unit="epoch") as bar:
        for _ in range(4):
            bar.set_postfix(val_rmse_m="0.5")
            bar.update(1)
    err = capsys.readouterr().err
    assert "\r" not in err  # no bar into a file or pipe
    assert err.splitlines()[-1].startswith("fusion-replay: train scan-nn: 4/4 epoch (100 %), ")
    assert err.splitlines()[-1].endswith("val_rmse_m 0.5")
    monkeypatch.setattr(progress, "_enabled", False)  # library use stays silent
    with progress.long_step("x", total=2) as bar:
        bar.update(2)
    assert capsys.readouterr().err == ""


def test_training_never_replaces_a_model_file_it_was_not_given(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "shipped.pt"
    model.write_bytes(b"the shipped model")
    config = tmp_path / "train.toml"
    config.write_text(f'recordings = ["{SHIPPED.as_posix()}"]\n[train]\n'
                      'preset = "lidar-sonar"\nout = "shipped.pt"\n')  # fmt: skip
    assert main(["train", "scan-nn", str(config), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--out PATH" in err and "--overwrite" in err
    assert model.read_bytes() == b"the shipped model"


def test_demo_retrain_trains_into_the_output_folder(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from metrics import demo

    seen: list[Path] = []

    class StopError(Exception):
        pass

    def fake_train(models_dir: Path, *, progress: bool) -> None:
        seen.append(models_dir)
        raise StopError

    monkeypatch.setattr(demo, "_train_models", fake_train)
    with pytest.raises(StopError):
        demo.run_demo(tmp_path / "out", retrain=True)
    assert seen == [tmp_path / "out" / "models"]


def test_a_fit_the_noise_cannot_explain_writes_nothing(shared_dir: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    # docs/calibration.md: LiDAR + camera with the spoilt LiDAR file converge to camera1 0.64 m
    # off (RMSE 0.999 m); that is refused, and RANSAC over locations recovers it.
    folder = shared_dir / "calibration" / "tudelft_example"
    args = ["calibrate", "solve", "--lidar", str(folder / "lidar_with_error.csv"), "--camera",
            str(folder / "camera.csv"), "--method", "mcpe"]
    out = tmp_path / "calib"
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "does not explain the detections" in err
    assert "--ransac-threshold-m" in err and not out.exists()
    assert main([*args, "--ransac-threshold-m", "0.1", "--out", str(out)]) == 0
    assert (out / "calibration.json").is_file()
    shutil.rmtree(out)
    assert main([*args, "--max-rmse-m", "0", "--out", str(out)]) == 0  # the limit turned off


@pytest.mark.parametrize("command", ["view", "run"])
def test_attach_names_are_checked_before_work(command: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    rrd = tmp_path / "x.rrd"
    target = str(SHIPPED) if command == "view" else str(
        SHIPPED.parents[1] / "examples" / "pipelines" / "scan_clip.toml")
    assert main([command, target, "--attach", "base_scna=base_link", "--rrd", str(rrd)]) == 2
    err = capsys.readouterr().err
    assert "no frame 'base_scna'" in err and "base_scan" in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing written


def test_no_bar_in_a_redirected_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """docs/speed.md: a bar only on a terminal (the study simulator wrote one into files)."""
    out = tmp_path / "study"
    assert main(["simulate", "indoor", "--protocol", "study", "--layout", "test", "--rooms", "1",
                 "--scenes", "1", "--duration-s", "0.5", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.err and "\r" not in captured.out
    assert captured.out.strip().startswith(f"{out}: 1 study test scenes")
