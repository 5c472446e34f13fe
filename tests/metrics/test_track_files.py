"""Regression tests of issue 16's tracking files: each case is refused (one line naming the file
and line) or warned about, as TrackEval's checks are, instead of allocating terabytes or
printing nonsense scores."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from metrics.errors import FormatError, MetricsWarning
from metrics.kitti import load_kitti_sequence
from metrics.mot import load_mot_sequence
from metrics.tracking import evaluate_sequence
from replay.cli import main

GT = "1,1,10,10,20,40,1,1,1\n2,1,12,10,20,40,1,1,1\n3,1,14,10,20,40,1,1,1\n"
PRED = "1,7,10,10,20,40,1,-1,-1,-1\n2,7,12,10,20,40,1,-1,-1,-1\n"


def files(tmp_path: Path, gt: str, pred: str) -> tuple[Path, Path]:
    g, p = tmp_path / "gt.txt", tmp_path / "pred.txt"
    g.write_text(gt)
    p.write_text(pred)
    return g, p


def refused(tmp_path: Path, gt: str, pred: str, match: str, *, line: int | None,
            who: str = "gt") -> None:
    g, p = files(tmp_path, gt, pred)
    with pytest.raises(FormatError, match=match) as err:
        load_mot_sequence(g, p)
    assert err.value.path == str(g if who == "gt" else p)
    assert err.value.line == line


def test_a_sane_pair_scores(tmp_path: Path) -> None:
    g, p = files(tmp_path, GT, PRED)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = evaluate_sequence(load_mot_sequence(g, p))
    assert (r.clear.tp, r.clear.fn, r.clear.fp) == (2, 1, 0)


def test_frame_of_ten_to_the_twelve_is_refused_not_allocated(tmp_path: Path) -> None:
    """The evaluator tried to allocate 7 TiB."""
    refused(tmp_path, GT + "1000000000000,2,0,0,5,5,1,1,1\n", PRED,
            r"gt\.txt:4: frame 1000000000000 is beyond 100000 frames", line=4)
    refused(tmp_path, GT, PRED + "1000000000000,2,0,0,5,5,1,-1,-1,-1\n",
            r"frame 1000000000000 is beyond", line=3, who="pred")


def test_huge_id_is_refused(tmp_path: Path) -> None:
    """An id of 10^30 overflowed int64 silently."""
    refused(tmp_path, GT, PRED + "3,1e30,0,0,5,5,1,-1,-1,-1\n",
            r"pred\.txt:3: id 1e\+30 is not an integer within ±2\^53", line=3, who="pred")
    refused(tmp_path, "1,99999999999999999999,0,0,5,5,1,1,1\n", PRED, r"id 1e\+20", line=1)


def test_negative_sizes(tmp_path: Path) -> None:
    """Accepted silently: ground truth is refused, predictions are a warning (TrackEval scores
    them; they overlap nothing)."""
    refused(tmp_path, GT + "3,2,0,0,-5,5,1,1,1\n", PRED,
            r"gt\.txt:4: box of width -5 and height 5: sizes must be finite and ≥ 0", line=4)
    g, p = files(tmp_path, GT, PRED + "3,9,0,0,5,-5,1,-1,-1,-1\n")
    with pytest.warns(MetricsWarning, match=r"pred\.txt:3: box of width 5 and height -5"):
        load_mot_sequence(g, p)


def test_empty_ground_truth_is_refused(tmp_path: Path) -> None:
    """It gave MOTA −22,200 % and LocA 100 %."""
    refused(tmp_path, "", PRED, r"gt\.txt: the ground truth has no boxes", line=None)
    refused(tmp_path, "\n\n", PRED, r"the ground truth has no boxes", line=None)


def test_predictions_outside_the_ground_truths_frames(tmp_path: Path) -> None:
    """Accepted without a word: refused when no frame is shared, a warning for predictions
    after the ground truth's last frame when the length is unknown."""
    far = "500,7,10,10,20,40,1,-1,-1,-1\n600,7,10,10,20,40,1,-1,-1,-1\n"
    refused(tmp_path, GT, far, r"pred\.txt: its frames 500\.\.600 lie outside the ground "
                               r"truth's 1\.\.3", line=None, who="pred")
    g, p = files(tmp_path, GT, PRED + "9,7,10,10,20,40,1,-1,-1,-1\n")
    with pytest.warns(MetricsWarning, match=r"1 predictions in frames after the ground truth's "
                                            r"last frame 3"):
        load_mot_sequence(g, p)


def test_kitti_files_get_the_same_checks(tmp_path: Path) -> None:
    row = "{f} {i} Car 0 0 -1 {x1} 100 {x2} 150 1.5 1.6 4.0 1 1 10 0"
    gt = tmp_path / "gt.txt"
    pred = tmp_path / "pred.txt"
    gt.write_text("\n".join(row.format(f=f, i=1, x1=100, x2=160) for f in range(3)) + "\n")
    pred.write_text(row.format(f=1000000000000, i=1, x1=100, x2=160) + "\n")
    with pytest.raises(FormatError, match=r"pred\.txt:1: frame 1000000000000 is beyond"):
        load_kitti_sequence(gt, pred, cls="car")
    pred.write_text(row.format(f=0, i=10**30, x1=100, x2=160) + "\n")
    with pytest.raises(FormatError, match=r"pred\.txt:1: frame 0 or id 1000000000000000000"):
        load_kitti_sequence(gt, pred, cls="car")
    gt.write_text(row.format(f=0, i=1, x1=160, x2=100) + "\n")
    pred.write_text(row.format(f=0, i=1, x1=100, x2=160) + "\n")
    with pytest.raises(FormatError, match=r"gt\.txt:1: a 2D box of width -60"):
        load_kitti_sequence(gt, pred, cls="car")
    gt.write_text("")
    with pytest.raises(FormatError, match=r"gt\.txt: the ground truth has no boxes"):
        load_kitti_sequence(gt, pred, cls="car")


def test_cli_prints_one_line_each(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g, p = files(tmp_path, GT + "1000000000000,2,0,0,5,5,1,1,1\n", PRED)
    assert main(["metrics", "track", "--gt", str(g), "--pred", str(p)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "gt.txt:4: frame 1000000000000" in err[0], err
    g, p = files(tmp_path, GT, PRED + "9,7,10,10,20,40,1,-1,-1,-1\n")
    assert main(["metrics", "track", "--gt", str(g), "--pred", str(p)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"fusion-replay: warning: {p}: 1 predictions in frames after the ground "
                   "truth's last frame 3 count as false positives (give the sequence length to "
                   "refuse them)"]
