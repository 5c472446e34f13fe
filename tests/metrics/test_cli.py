"""``fusion-replay metrics track``: the devkit table, --json, several sequences, KITTI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from replay.cli import main


@pytest.fixture
def tud(shared_dir: Path) -> Path:
    return shared_dir / "mot" / "TUD-Campus"


@pytest.mark.shared
def test_table_prints_the_devkit_numbers(tud: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["metrics", "track", "--gt", str(tud / "gt.txt"), "--pred", str(tud / "test.txt")])
        == 0
    )
    out = capsys.readouterr().out.splitlines()
    header = out[0].split()
    assert header[:4] == ["Sequence", "IDF1", "IDP", "IDR"]
    assert header[-4:] == ["HOTA", "DetA", "AssA", "LocA"]
    row = out[1].split()
    values = dict(zip(header, row, strict=True))
    assert values["Sequence"] == "TUD-Campus"
    expected = {
        "IDF1": "55.8", "IDP": "73.0", "IDR": "45.1", "Rcll": "58.2", "Prcn": "94.1",
        "GT": "8", "MT": "1", "PT": "6", "ML": "1", "FP": "13", "FN": "150", "IDs": "7",
        "FM": "7", "MOTA": "52.6", "MOTP": "72.3",
    }  # fmt: skip
    assert {k: values[k] for k in expected} == expected


@pytest.mark.shared
def test_json_and_several_pairs(
    tud: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gt, pred = str(tud / "gt.txt"), str(tud / "test.txt")
    assert main(["metrics", "track", "--gt", gt, "--pred", pred, "--json"]) == 0
    single = json.loads(capsys.readouterr().out)
    assert single["IDSW"] == 7 and isinstance(single["IDSW"], int)
    assert 0.0 < single["HOTA"] < 1.0
    assert single["MOTA"] == pytest.approx((209 - 13 - 7) / 359)
    # A directory in the MOTChallenge layout: <seq>/gt/gt.txt and <pred>/<seq>.txt.
    gt_dir = tmp_path / "gt"
    pred_dir = tmp_path / "pred"
    for name in ("TUD-A", "TUD-B"):
        (gt_dir / name / "gt").mkdir(parents=True)
        shutil.copy(tud / "gt.txt", gt_dir / name / "gt" / "gt.txt")
        pred_dir.mkdir(exist_ok=True)
        shutil.copy(tud / ("test.txt" if name == "TUD-A" else "gt.txt"), pred_dir / f"{name}.txt")
    assert main(["metrics", "track", "--gt", str(gt_dir), "--pred", str(pred_dir), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"sequences", "combined"}
    assert doc["sequences"]["TUD-A"]["IDF1"] == pytest.approx(single["IDF1"])
    assert doc["sequences"]["TUD-B"]["MOTA"] == 1.0
    # Counts are summed, not ratios averaged.
    assert doc["combined"]["FN"] == 150
    assert doc["combined"]["MOTA"] == pytest.approx((209 + 359 - 13 - 7) / (2 * 359))
    assert main(["metrics", "track", "--gt", gt, "--pred", pred, "--gt", gt, "--pred", gt]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("COMBINED")
    assert len(lines) == 4


@pytest.mark.shared
def test_kitti_per_class(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    label = str(shared_dir / "kitti" / "tracking" / "training" / "label_02" / "0012.txt")
    args = [
        "metrics",
        "track",
        "--format",
        "kitti",
        "--gt",
        label,
        "--pred",
        label,
        "--per-class",
        "--json",
    ]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["classes"]) == {"car", "pedestrian"}
    assert doc["classes"]["car"]["MOTA"] == 1.0
    assert doc["combined"]["HOTA"] == pytest.approx(1.0)


def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt = tmp_path / "gt.txt"
    gt.write_text("1,1,0,0,10,10,1,-1\n1,2,0,0,ten,10,1,-1\n")
    code = main(["metrics", "track", "--gt", str(gt), "--pred", str(gt)])
    assert code == 2
    err = capsys.readouterr().err
    assert f"{gt}:2:" in err
    assert main(["metrics", "track", "--gt", str(gt)]) == 2  # missing --pred
    assert main(["metrics", "track", "--gt", str(gt), "--pred", str(gt), "--format", "mot",
                 "--similarity", "bev"]) == 2  # fmt: skip


def test_cli_module_is_import_light() -> None:
    code = (
        "import sys, metrics.cli; "
        "print(sorted({'numpy', 'polars', 'torch', 'scipy', 'rerun'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.shared
def test_bootstrap_option(tud: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, pred = str(tud / "gt.txt"), str(tud / "test.txt")
    args = [
        "metrics",
        "track",
        "--gt",
        gt,
        "--pred",
        pred,
        "--json",
        "--bootstrap",
        "20",
        "--curves",
    ]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    boot = doc["bootstrap"]
    assert boot["unit"] == "block"  # one sequence: moving blocks of frames are resampled
    assert "blocks of" in boot["method"] and boot["HOTA"]["meaningful"]
    assert boot["HOTA"]["value"] == pytest.approx(doc["HOTA"])
    assert boot["HOTA"]["low"] <= boot["HOTA"]["high"]
    assert boot["MOTA"]["resamples"] == 20
    curves = doc["curves"]
    assert len(curves["alpha"]) == 19 == len(curves["HOTA"])
    assert sum(curves["HOTA"]) / 19 == pytest.approx(doc["HOTA"], abs=1e-12)


@pytest.mark.shared
def test_detect_command(
    shared_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    label = shared_dir / "kitti" / "tracking" / "training" / "label_02" / "0012.txt"
    pred = tmp_path / "0012.txt"
    rows = [r for r in label.read_text().splitlines() if " DontCare " not in r]
    kept = [r for k, r in enumerate(rows) if k % 4]  # every fourth object is missed
    pred.write_text("\n".join(kept) + "\n")
    assert main(["metrics", "detect", "--gt", str(label), "--pred", str(pred), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    total = doc["all"]
    assert total["FP"] == 0
    assert total["TP"] == len(kept)
    assert total["FN"] == len(rows) - len(kept)
    assert total["precision"] == 1.0
    assert total["miss_rate"] == pytest.approx((len(rows) - len(kept)) / len(rows))
    assert total["range_rmse_m"] == 0.0  # the same boxes: no range error
    obj = shared_dir / "kitti" / "object" / "training" / "label_2"
    assert (
        main(
            ["metrics", "detect", "--format", "kitti-object", "--gt", str(obj), "--pred", str(obj)]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "pedestrian" in table and "100.0" in table
