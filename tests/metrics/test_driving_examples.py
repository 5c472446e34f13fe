"""The driving slice's example experiments load with their placeholders filled, and every quoted
reference names a strategy of the file and a table the report makes (test, test-day,
test-night)."""

from __future__ import annotations

from pathlib import Path

import pytest

from metrics.experiment import load_experiment

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("name", ["driving/compare.toml", "tracking/compare.toml"])
def test_the_simulated_comparisons_load(name: str, tmp_path: Path) -> None:
    drives = tmp_path / "drives"
    drives.mkdir()
    for scene in ("day", "night"):
        (drives / f"{scene}_00.mcap").write_bytes(b"")  # loading only globs the files
    toml = tmp_path / "x.toml"
    toml.write_text((EXAMPLES / name).read_text().replace("@DRIVES@", str(drives)))
    config = load_experiment(toml)
    strategies = {s.name for s in config.strategies}
    tables = {"test", "test-day", "test-night"}
    assert config.references
    for ref in config.references:
        assert ref.strategy in strategies
        assert ref.subset is None or ref.subset in tables
