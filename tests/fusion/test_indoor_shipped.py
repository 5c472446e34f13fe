"""The shipped indoor recordings are what their documented command makes, so an installed wheel
(which does not carry ``recordings/``) regenerates the same bytes for the demo."""

from __future__ import annotations

from pathlib import Path

import pytest

from fusion.indoor import frames
from fusion.indoor.frames import SHIPPED_SHA256, default_recording


@pytest.mark.parametrize("layout", ["train", "test"])
def test_shipped_digest_is_the_files(layout: str) -> None:
    path = frames.SHIPPED_RECORDINGS / f"indoor_{layout}.mcap"
    assert frames._sha256(path) == SHIPPED_SHA256[layout]
    assert default_recording(layout) == path


def test_outside_a_checkout_the_same_run_is_regenerated(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(frames, "SHIPPED_RECORDINGS", tmp_path / "no-checkout")
    monkeypatch.setenv("FUSION_REPLAY_CACHE", str(tmp_path / "cache"))
    path = default_recording("test")
    assert path == tmp_path / "cache" / "recordings" / "indoor_test.mcap"
    assert frames._sha256(path) == SHIPPED_SHA256["test"]
    assert path.with_name("indoor_test_map.yaml").is_file()
    assert "simulating the same run" in capsys.readouterr().err
    stamp = path.stat().st_mtime_ns
    assert default_recording("test") == path  # reused, not simulated again
    assert path.stat().st_mtime_ns == stamp
    assert capsys.readouterr().err == ""


def test_cache_dir_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("FUSION_REPLAY_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert frames.cache_dir() == tmp_path / "fusion-replay"
