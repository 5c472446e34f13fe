"""The KITTI tracking val split (``metrics.kitti_val``): ``ab3dmot`` with AB3DMOT's 2020 settings
on the PointRCNN detection files, scored by ``metrics.mot3d.evaluate_3dmot_split``, against the
figures of AB3DMOT's own 2020 code.

The reference figures were produced on 2026-12-24 by running xinshuoweng/AB3DMOT @ 84f978c (the
2020 code behind the README's val table) from a scratch folder: ``python main.py
pointrcnn_<Class>_val`` then ``python evaluation/evaluate_kitti3dmot.py pointrcnn_<Class>_val``
(Python 3.11, numpy 1.23.5, scipy 1.10.1, filterpy 1.4.5; shims: numba's ``jit`` as the identity,
``xinshuo_io``'s three file helpers), with ``evaluation/evaluate_tracking.seqmap.val`` replaced by
the shared 5-line ``evaluate_tracking.seqmap.dev``. The script prints four decimals. Its tracker
output and ours agree row by row on all 11 val sequences (every box to 1e-3, the same identity
partition: 14,376 car, 11,647 pedestrian, 3,344 cyclist rows).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from metrics.errors import MetricsError
from metrics.kitti_val import PUBLISHED_2020, find_split, read_seqmap, run_split

# AB3DMOT 2020 (its tracker and its evaluation) on 0001 0006 0008 0010 0012:
# sAMOTA, AMOTA, AMOTP, MOTA, MOTP (fractions, 4 decimals) and IDS, FRAG, FP, FN at the best
# threshold.
REFERENCE_DEV = {
    "Car": (0.8863, 0.4253, 0.7608, 0.8354, 0.7924, 0, 7, 238, 503),
    "Pedestrian": (0.3033, -0.1143, 0.3389, 0.2513, 0.7332, 0, 0, 0, 149),
    "Cyclist": (0.7498, 0.5588, 0.6362, 0.7451, 0.8483, 0, 0, 0, 13),
}
# The same on the full 11-sequence val split (the script's own printout; the README's table
# rounds these to two decimals in percent; its car FN reads 708, the script prints 788, and
# MOTA 86.24 holds only with 788).
REFERENCE_VAL = {
    "Car": (0.9328, 0.4543, 0.7741, 0.8624, 0.7843, 0, 15, 365, 788),
    "Pedestrian": (0.7439, 0.2977, 0.5390, 0.6950, 0.6777, 1, 74, 276, 2708),
    "Cyclist": (0.7294, 0.3795, 0.6303, 0.7982, 0.7655, 0, 4, 55, 217),
}
KEYS = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN")


def _check(values: dict[str, float], ref: tuple[float, ...]) -> None:
    for key, want in zip(KEYS, ref, strict=True):
        got = values[key]
        if key in ("IDS", "FRAG", "FP", "FN"):
            assert got == want, key
        else:
            assert got / 100 == pytest.approx(want, abs=5.1e-5), key


@pytest.mark.shared
def test_dev_split_equals_ab3dmot_2020(shared_dir: Path, tmp_path: Path) -> None:
    kitti = shared_dir / "kitti" / "tracking"
    split = find_split(kitti, seqmap=kitti / "evaluate_tracking.seqmap.dev")
    assert [e.name for e in split.sequences] == ["0001", "0006", "0008", "0010", "0012"]
    run = run_split(split, tmp_path)
    figures = run.figures["ab3dmot-2020-pointrcnn"]
    for cls, ref in REFERENCE_DEV.items():
        _check(dict(figures[cls].values), ref)
    assert (tmp_path / "tracks" / "ab3dmot-2020-pointrcnn" / "Car" / "0012.txt").is_file()


def test_reference_val_rounds_to_the_published_table() -> None:
    for cls, ref in REFERENCE_VAL.items():
        pub = PUBLISHED_2020[cls]
        for key, value in zip(KEYS[:5], ref[:5], strict=True):
            assert round(100 * value, 2) == pytest.approx(pub[key], abs=1e-9), (cls, key)
        assert ref[5:7] == (pub["IDS"], pub["FRAG"])


@pytest.mark.skipif(not os.environ.get("KITTI_VAL_ROOT"),
                    reason="KITTI_VAL_ROOT (a root with all 11 val sequences) not set")
def test_full_val_equals_ab3dmot_2020(tmp_path: Path) -> None:
    """``make kitti-val-check KITTI_ROOT=DIR SEQMAP=FILE`` (minutes)."""
    root = Path(os.environ["KITTI_VAL_ROOT"])
    split = find_split(root, seqmap=os.environ.get("KITTI_VAL_SEQMAP")
                       or root / "evaluate_tracking.seqmap.val")
    run = run_split(split, tmp_path)
    for cls, ref in REFERENCE_VAL.items():
        _check(dict(run.figures["ab3dmot-2020-pointrcnn"][cls].values), ref)


def test_seqmap_and_missing_files_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.seqmap"
    bad.write_text("0001 empty 000000 000447\n0002 empty\n")
    with pytest.raises(MetricsError, match=r"bad.seqmap:2: expected"):
        read_seqmap(bad)
    (tmp_path / "training" / "label_02").mkdir(parents=True)
    (tmp_path / "detections").mkdir()
    good = tmp_path / "val.seqmap"
    good.write_text("0001 empty 000000 000447\n")
    with pytest.raises(MetricsError, match=r"label_02/0001.txt: sequence 0001's label file is "
                       "missing"):
        find_split(tmp_path, seqmap=good)


def test_report_rebuilds_the_tables_from_long_csv(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from replay.cli import main

    rep = tmp_path / "val" / "report"
    rep.mkdir(parents=True)
    rows = ["recording,strategy,metric,value,unit"]
    for cls, ref in REFERENCE_VAL.items():
        for key, v in zip(KEYS, ref, strict=True):
            unit = "count" if key in ("IDS", "FRAG", "FP", "FN") else "fraction"
            rows.append(f"kitti-val,ab3dmot-2020-pointrcnn,{cls.lower()}/{key},{v},{unit}")
    (rep / "long.csv").write_text("\n".join(rows) + "\n")
    assert main(["report", str(tmp_path / "val"), "--out", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "kitti-val.md").read_text()
    assert md in capsys.readouterr().out
    assert "| ab3dmot-2020-pointrcnn | Car | 93.28 | 45.43 | 77.41 | 86.24 | 78.43 | 0 | 15 | " \
        "365 | 788 |" in md
    assert "| *AB3DMOT published (2020, PointRCNN)* | Cyclist | *72.94* |" in md
    tex = (tmp_path / "out" / "kitti-val.tex").read_text()
    assert "ab3dmot-2020-pointrcnn & Pedestrian & 74.39 & 29.77" in tex.replace("\\_", "_")
