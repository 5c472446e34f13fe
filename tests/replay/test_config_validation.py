"""Regression tests of issue 16's pipeline configs: each used to run (exit 0, the module silently
producing nothing) or print a traceback; each is now one error naming the key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fuzz_corpus import _gen_ros1_rosbags

from replay import registry
from replay.cli import main
from replay.config import load_pipeline, pipeline_from_dict
from replay.errors import ConfigError, ModuleConfigError


def doc(rec: str = "/nonexistent.bag", **overrides: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "pipeline": {"name": "p", "recordings": [rec], "driver": "scan"},
        "streams": {"scan": {"topic": "/scan"}, "odom": {"topic": "/odom"}},
        "modules": [
            {"name": "clip", "type": "range_clip", "inputs": {"scan": "scan"},
             "params": {"max_range_m": 2.0}},
            {"name": "rate", "type": "rate_monitor", "inputs": {"input": "clip.scan"}},
        ],
    }
    base.update(overrides)
    return base


def refused(d: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        pipeline_from_dict(d, source="p.toml")


def test_module_inputs() -> None:
    pipeline_from_dict(doc(), source="p.toml")
    d = doc()
    d["modules"][0]["inputs"] = {}
    refused(d, r"modules\[0\]\.inputs: input 'scan' of module type 'range_clip' is bound to "
               "nothing")
    d = doc()
    d["modules"][0]["inputs"] = {"scan": "scan", "lidar": "odom"}
    refused(d, r"modules\[0\]\.inputs\.lidar: module type 'range_clip' has no input 'lidar' "
               r"\(inputs: scan\)")
    d = doc()
    d["modules"][1]["inputs"] = {"input": "clip.ranges"}
    refused(d, r"modules\[1\]\.inputs\.input: module 'clip' has no output 'ranges' "
               r"\(outputs: scan, stats\)")
    d = doc()
    d["modules"][0]["type"] = "range_klip"
    refused(d, r"modules\[0\]\.type: unknown module 'range_klip'")
    # Optional inputs may stay unbound (the rule takes sonars and a camera when given).
    d = doc(modules=[{"name": "fuse", "type": "rule_fusion", "inputs": {"lidar": "scan"}}])
    pipeline_from_dict(d, source="p.toml")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_numbers_name_the_key(value: float) -> None:
    refused(doc(streams={"scan": {"topic": "/scan", "offset_ms": value}}),
            r"streams\.scan\.offset_ms: must be a finite number")
    refused(doc(sync={"policy": "nearest", "max_diff_ms": value}),
            r"sync\.max_diff_ms: must be a finite number")
    d = doc()
    d["modules"][0]["params"] = {"max_range_m": value}
    refused(d, r"modules\[0\]\.params\.max_range_m: must be a finite number")
    refused(doc(tf={"static": [{"parent": "a", "child": "b", "translation_m": [0, value, 0]}]}),
            r"tf\.static\[0\]\.translation_m\[1\]: must be a finite number")
    with pytest.raises(ModuleConfigError, match=r"max_range_m: must be a finite number"):
        registry.create("range_clip", {"max_range_m": value})


def test_wrong_element_types_name_the_key() -> None:
    refused(doc(tf={"topics": [1, 2]}), r"tf\.topics\[0\]: must be a string, not an integer")
    d = doc()
    d["modules"][0]["params"] = {"max_range_m": "far"}
    refused(d, r"modules\[0\]\.params\.max_range_m: must be a number, not a string")
    d = doc()
    d["modules"][0]["params"] = {"use_scan_limits": 1}
    refused(d, r"params\.use_scan_limits: must be true or false, not an integer")
    d = doc(modules=[{"name": "map", "type": "grid_mapper", "inputs": {"scan": "scan"},
                      "params": {"origin_xy_m": [0.0, "x"]}}])
    refused(d, r"params\.origin_xy_m: element 1: must be a number, not a string")
    d = doc()
    d["pipeline"]["recordings"] = ["a.bag", 3]
    refused(d, r"pipeline\.recordings: must be a non-empty array of paths")


def test_config_files_that_are_not_text(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    binary = tmp_path / "p.toml"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigError, match=r"p\.toml: <file>: not a TOML text file"):
        load_pipeline(binary)
    assert main(["run", str(binary)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and str(binary) in err[0]


def _pipeline_file(tmp_path: Path, outputs: str) -> Path:
    bag = tmp_path / "in.bag"
    _gen_ros1_rosbags(bag, "none")
    path = tmp_path / "p.toml"
    path.write_text(
        '[pipeline]\nname = "p"\nrecordings = ["in.bag"]\ndriver = "scan"\n'
        '[streams.scan]\ntopic = "/scan"\n'
        '[[modules]]\nname = "clip"\ntype = "range_clip"\ninputs = { scan = "scan" }\n'
        f"[outputs]\n{outputs}\n"
    )
    return path


@pytest.mark.parametrize(
    ("outputs", "match"),
    [
        ('rrd = "in.bag/x.rrd"', r"in\.bag is a file, not a folder"),
        ('rrd = "folder"', r"folder: is a folder, not a file"),
        ('dir = "in.bag"', r"in\.bag is a file, not a folder"),
        ('dir = "in.bag/sub"', r"in\.bag is a file, not a folder"),
    ],
)
def test_unwritable_outputs_are_one_line(tmp_path: Path, outputs: str, match: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """An unwritable ``outputs.rrd`` gave a traceback."""
    (tmp_path / "folder").mkdir()
    path = _pipeline_file(tmp_path, outputs)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("fusion-replay: error: "), err
    assert __import__("re").search(match, err[0]), err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_view_output_faults_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    bag = tmp_path / "in.bag"
    _gen_ros1_rosbags(bag, "none")
    for rrd in (bag / "x.rrd", tmp_path, tmp_path / "in.bag" / "a" / "b.rrd"):
        assert main(["view", "--rrd", str(rrd), str(bag)]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and str(rrd) in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.bag"]
