"""``fusion-replay export``: a topic as Parquet / CSV, equal to its messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from replay.cli import main
from replay.sources import open_recording


def test_odometry_to_parquet_and_csv(shipped_dir: Path, tmp_path: Path) -> None:
    rec_path = shipped_dir / "indoor_test.mcap"
    for name in ("odom.parquet", "odom.csv"):
        assert main(["export", str(rec_path), "--topic", "/odom",
                     "--out", str(tmp_path / name)]) == 0
    with open_recording(rec_path) as rec:
        msgs = list(rec.messages(["/odom"]))
    table = pl.read_parquet(tmp_path / "odom.parquet")
    flat = pl.read_csv(tmp_path / "odom.csv")
    assert table.height == flat.height == len(msgs)
    x = [m.data.pose.pose.position.x for m in msgs]
    np.testing.assert_array_equal(table["pose.pose.position.x"].to_numpy(), x)
    np.testing.assert_array_equal(flat["pose.pose.position.x"].to_numpy(), x)
    cov = np.stack([np.asarray(m.data.pose.covariance) for m in msgs])
    np.testing.assert_array_equal(np.stack(table["pose.covariance"].to_list()), cov)
    np.testing.assert_array_equal(flat["pose.covariance[35]"].to_numpy(), cov[:, 35])
    assert table["header.frame_id"].to_list() == [m.data.header.frame_id for m in msgs]
    np.testing.assert_array_equal(table["stamp_ns"].to_numpy(), [m.stamp_ns for m in msgs])


def test_lists_and_refusals(shipped_dir: Path, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    rec_path = shipped_dir / "indoor_test.mcap"
    assert main(["export", str(rec_path), "--topic", "/tf",
                 "--out", str(tmp_path / "tf.parquet")]) == 0
    with open_recording(rec_path) as rec:
        msgs = list(rec.messages(["/tf"]))
    table = pl.read_parquet(tmp_path / "tf.parquet")
    assert table["transforms.child_frame_id"].to_list() == [
        [t.child_frame_id for t in m.data.transforms] for m in msgs]
    capsys.readouterr()
    assert main(["export", str(rec_path), "--topic", "/scan",
                 "--out", str(tmp_path / "scan.csv")]) == 0
    assert "left out ranges, intensities" in capsys.readouterr().err
    for args, text in ((["--topic", "/nope", "--out", str(tmp_path / "a.csv")], "/nope"),
                       (["--topic", "/odom", "--out", str(tmp_path / "a.txt")], ".parquet")):
        assert main(["export", str(rec_path), *args]) == 2
        err = capsys.readouterr().err
        assert text in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "a.csv").exists() and not (tmp_path / "a.txt").exists()
