"""Progress bars only on a terminal: a captured stderr gets the one-line summary and no
carriage-return updates; a terminal gets the bar as well."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import pytest

from replay.cli import main
from replay.progress import show_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _simulate(tmp_path: Path, name: str) -> list[str]:
    return ["simulate", "indoor", "--duration-s", "2", "--seed", "1",
            "--out", str(tmp_path / f"{name}.mcap"), "--map-out", str(tmp_path / name)]  # fmt: skip


def test_no_bar_into_a_captured_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert not show_bar()  # pytest captures stderr: not a terminal
    assert main(_simulate(tmp_path, "log")) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.err + captured.out
    summary = [line for line in captured.out.splitlines() if "messages" in line]
    assert len(summary) == 1 and "2 s, seed 1" in summary[0]


def test_bar_on_a_terminal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                           capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert show_bar() and not show_bar(False)
    assert main(_simulate(tmp_path, "tty")) == 0
    assert "\r" in terminal.getvalue() and "indoor train" in terminal.getvalue()
    assert "messages" in capsys.readouterr().out  # the summary either way
