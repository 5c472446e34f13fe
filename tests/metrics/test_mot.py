"""MOTChallenge files: the devkit's TUD-Campus line, TrackEval parity including MOT16/17/20
preprocessing, line endings, seqinfo.ini, and malformed lines."""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from metrics.errors import FormatError
from metrics.mot import load_mot_sequence, mot15_layout, read_mot_file
from metrics.synthetic import random_box_scenario
from metrics.tracking import evaluate_sequence

with contextlib.redirect_stdout(io.StringIO()):
    trackeval = pytest.importorskip("trackeval")


@pytest.fixture
def tud(shared_dir: Path) -> Path:
    return shared_dir / "mot" / "TUD-Campus"


@pytest.mark.shared
def test_tud_campus_reproduces_the_devkit_line(tud: Path) -> None:
    r = evaluate_sequence(load_mot_sequence(tud / "gt.txt", tud / "test.txt")).summary()
    pct = {
        k: round(100 * float(r[k]), 1)
        for k in ("IDF1", "IDP", "IDR", "Rcll", "Prcn", "MOTA", "MOTP")
    }
    devkit = {"IDF1": 55.8, "IDP": 73.0, "IDR": 45.1, "Rcll": 58.2, "Prcn": 94.1}
    assert pct == {**devkit, "MOTA": 52.6, "MOTP": 72.3}
    counts = {k: r[k] for k in ("GT", "MT", "PT", "ML", "FP", "FN", "IDSW", "Frag")}
    assert counts == {"GT": 8, "MT": 1, "PT": 6, "ML": 1, "FP": 13, "FN": 150, "IDSW": 7, "Frag": 7}
    assert round(float(r["FP"]) / float(r["Frames"]), 2) == 0.18  # the devkit's FAR


def _trackeval_mot(
    tmp_path: Path, gt_file: Path, pred_file: Path, *, benchmark: str, seq_length: int
) -> dict[str, dict[str, Any]]:
    gt_dir = tmp_path / "te_gt" / "SEQ" / "gt"
    gt_dir.mkdir(parents=True)
    shutil.copy(gt_file, gt_dir / "gt.txt")
    tr_dir = tmp_path / "te_tr" / "trk" / "data"
    tr_dir.mkdir(parents=True)
    shutil.copy(pred_file, tr_dir / "SEQ.txt")
    cfg = {
        "GT_FOLDER": str(tmp_path / "te_gt"), "TRACKERS_FOLDER": str(tmp_path / "te_tr"),
        "BENCHMARK": benchmark, "SKIP_SPLIT_FOL": True, "SEQ_INFO": {"SEQ": seq_length},
        "TRACKERS_TO_EVAL": ["trk"], "PRINT_CONFIG": False,
    }  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        ds = trackeval.datasets.MotChallenge2DBox(cfg)
        data = ds.get_preprocessed_seq_data(ds.get_raw_seq_data("trk", "SEQ"), "pedestrian")
    opt = {"PRINT_CONFIG": False}
    return {
        "CLEAR": trackeval.metrics.CLEAR(opt).eval_sequence(data),
        "Identity": trackeval.metrics.Identity(opt).eval_sequence(data),
        "HOTA": trackeval.metrics.HOTA().eval_sequence(data),
    }


def _assert_matches_trackeval(ours: Any, te: dict[str, dict[str, Any]]) -> None:
    s = ours.summary()
    pairs = {
        "MOTA": te["CLEAR"]["MOTA"], "MOTP": te["CLEAR"]["MOTP"], "IDSW": te["CLEAR"]["IDSW"],
        "Frag": te["CLEAR"]["Frag"], "FP": te["CLEAR"]["CLR_FP"], "FN": te["CLEAR"]["CLR_FN"],
        "MT": te["CLEAR"]["MT"], "ML": te["CLEAR"]["ML"], "IDF1": te["Identity"]["IDF1"],
        "HOTA": np.mean(te["HOTA"]["HOTA"]), "DetA": np.mean(te["HOTA"]["DetA"]),
        "AssA": np.mean(te["HOTA"]["AssA"]), "LocA": np.mean(te["HOTA"]["LocA"]),
    }  # fmt: skip
    for key, value in pairs.items():
        assert float(s[key]) == pytest.approx(float(value), abs=1e-9), key


@pytest.mark.shared
def test_tud_campus_equals_trackeval(tud: Path, tmp_path: Path) -> None:
    ours = evaluate_sequence(load_mot_sequence(tud / "gt.txt", tud / "test.txt"))
    te = _trackeval_mot(
        tmp_path, tud / "gt.txt", tud / "test.txt", benchmark="MOT15", seq_length=71
    )
    _assert_matches_trackeval(ours, te)


@pytest.mark.shared
def test_line_endings_do_not_matter(tud: Path, tmp_path: Path) -> None:
    lf_gt = tmp_path / "gt.txt"
    lf_gt.write_bytes((tud / "gt.txt").read_bytes().replace(b"\r\n", b"\n"))
    assert b"\r" in (tud / "gt.txt").read_bytes()
    a = evaluate_sequence(load_mot_sequence(tud / "gt.txt", tud / "test.txt")).summary()
    b = evaluate_sequence(load_mot_sequence(lf_gt, tud / "test.txt")).summary()
    assert a == b


def _write_mot17(tmp_path: Path, seed: int, *, mot20: bool = False) -> tuple[Path, Path, int]:
    rng = np.random.default_rng(seed)
    sc = random_box_scenario(
        rng, num_frames=40, num_tracks=14, image_wh=(300.0, 260.0), miss_rate=0.2
    )
    classes = rng.choice([1, 1, 1, 1, 2, 7, 8, 12, 3, 6], size=30)
    gt_lines, pr_lines = [], []
    for t, (gi, gb, pi, pb) in enumerate(
        zip(sc.gt_ids, sc.gt_xywh, sc.pred_ids, sc.pred_xywh, strict=True)
    ):
        for i, b in zip(gi, gb, strict=True):
            conf = 0 if (i * 7 + t) % 11 == 0 else 1
            gt_lines.append(
                f"{t + 1},{i},{b[0]:.2f},{b[1]:.2f},{b[2]:.2f},{b[3]:.2f},{conf},{classes[i]},0.8"
            )
        for i, b in zip(pi, pb, strict=True):
            pr_lines.append(f"{t + 1},{i},{b[0]:.3f},{b[1]:.3f},{b[2]:.3f},{b[3]:.3f},0.9,-1,-1,-1")
    folder = tmp_path / ("MOT20-01" if mot20 else "MOT17-02") / "gt"
    folder.mkdir(parents=True)
    gt = folder / "gt.txt"
    gt.write_text("\n".join(gt_lines) + "\n")
    (folder.parent / "seqinfo.ini").write_text("[Sequence]\nname=x\nseqLength=42\n")
    pred = tmp_path / "pred.txt"
    pred.write_text("\r\n".join(pr_lines) + "\r\n")
    return gt, pred, 42


@pytest.mark.parametrize(("seed", "mot20"), [(1, False), (2, False), (3, True), (4, True)])
def test_mot17_and_mot20_preprocessing_equals_trackeval(
    tmp_path: Path, seed: int, mot20: bool
) -> None:
    gt, pred, length = _write_mot17(tmp_path, seed, mot20=mot20)
    seq = load_mot_sequence(gt, pred)
    assert seq.num_frames == length  # from seqinfo.ini, two frames past the last box
    te = _trackeval_mot(
        tmp_path, gt, pred, benchmark="MOT20" if mot20 else "MOT17", seq_length=length
    )
    _assert_matches_trackeval(evaluate_sequence(seq), te)


def test_distractor_matches_and_zero_marked_boxes_are_removed(tmp_path: Path) -> None:
    gt = tmp_path / "gt.txt"
    # Frame 1: a pedestrian, a static person (distractor, 7), a zero-marked pedestrian.
    gt.write_text("1,1,0,0,10,20,1,1,1\n1,2,100,0,10,20,1,7,1\n1,3,200,0,10,20,0,1,1\n")
    pred = tmp_path / "pred.txt"
    pred.write_text(
        "1,5,0,0,10,20,1,-1,-1,-1\n1,6,100,0,10,20,1,-1,-1,-1\n1,7,200,0,10,20,1,-1,-1,-1\n"
    )
    r = evaluate_sequence(load_mot_sequence(gt, pred, benchmark="MOT17"))
    # The prediction on the distractor is dropped; the one on the zero-marked box is an FP.
    assert (r.clear.tp, r.clear.fp, r.clear.fn) == (1, 1, 0)


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("1,1,0,0,10,10,1,-1\n1,2,0,0,x,10,1,-1\n", 2, "not a number"),
        ("1,1,0,0,10,10,1,-1\n\n1,2,0,0\n", 3, "at least"),
        ("1,1,0,0,10,10,1,-1\n1,1,5,0,10,10,1,-1\n", 2, "twice"),
        ("1.5,1,0,0,10,10,1,-1\n", 1, "integers"),
        ("0,1,0,0,10,10,1,-1\n", 1, "outside"),
    ],
)
def test_malformed_lines_name_file_and_line(
    tmp_path: Path, text: str, line: int, match: str
) -> None:
    gt = tmp_path / "gt.txt"
    gt.write_text(text)
    pred = tmp_path / "pred.txt"
    pred.write_text("1,1,0,0,10,10,1,-1,-1,-1\n")
    with pytest.raises(FormatError, match=match) as info:
        load_mot_sequence(gt, pred)
    assert info.value.line == line
    assert info.value.path == str(gt)
    assert f"gt.txt:{line}:" in str(info.value)


def test_whitespace_separated_files(tmp_path: Path) -> None:
    path = tmp_path / "res.txt"
    path.write_text("1 1 0 0 10 10 1 -1 -1 -1\n2 1 1 0 10 10 1 -1 -1 -1\n")
    table = read_mot_file(path)
    assert table.frame.tolist() == [1, 2]
    assert table.xywh[1].tolist() == [1.0, 0.0, 10.0, 10.0]


# --- the whole-buffer reader against the line reader ------------------------------------------


def _clean_lines(rng: np.random.Generator, n: int) -> list[str]:
    return [
        f"{t},{i},{x:.2f},{y:.3f},{w:.1f},{h:.1f},1,-1,-1,-1"
        for t, i, x, y, w, h in zip(
            rng.integers(1, 50, n), rng.integers(1, 9, n), *rng.uniform(0, 500, (2, n)),
            *rng.uniform(1, 90, (2, n)), strict=True,
        )
    ]  # fmt: skip


_DAMAGE = (
    lambda s: s.replace(",", ", ", 3),
    lambda s: s + ",",
    lambda s: s.replace(",", ",,", 1),
    lambda s: s.replace("1", "x", 1),
    lambda s: s.rsplit(",", 1)[0],
    lambda s: s.replace(",", " ").replace(".", ".", 1),
    lambda s: s.replace(",", "\t"),
    lambda s: "   ",
    lambda s: "",
    lambda s: s.replace(",-1", ",nan", 1),
    lambda s: "nan," + s.split(",", 1)[1],
    lambda s: "2.5," + s.split(",", 1)[1],
    lambda s: s.split(",", 1)[0] + ",inf," + s.split(",", 2)[2],
    lambda s: s.replace("1", "1_0", 1),
    lambda s: s + "\r",
    lambda s: s + "\x0c1,2,3,4,5,6",
    lambda s: s.replace(".", "e", 1),
    lambda s: " " + s + " ",
    lambda s: "#" + s,
    lambda s: s.replace(",", ";"),
)


def _outcome(func: Any) -> Any:
    try:
        return ("ok", *func())
    except FormatError as err:
        return ("error", str(err))


@pytest.mark.parametrize("seed", range(40))
def test_whole_buffer_reader_equals_the_line_reader(tmp_path: Path, seed: int) -> None:
    from metrics.mot import _rows_at_once, _rows_by_line

    rng = np.random.default_rng(seed)
    lines = _clean_lines(rng, 30)
    path = tmp_path / "gt.txt"
    clean = "\n".join(lines) + "\n"
    assert _rows_at_once(path, clean, 7) is not None  # the fast path takes ordinary files
    for _ in range(int(rng.integers(0, 3))):
        k = int(rng.integers(0, len(lines)))
        lines[k] = _DAMAGE[int(rng.integers(0, len(_DAMAGE)))](lines[k])
    text = ("\r\n" if seed % 5 == 0 else "\n").join(lines) + ("\n" if seed % 3 else "")
    text = text.replace("\r\n", "\n")  # read_text's universal newlines
    min_columns = 6 + seed % 2
    fast = _outcome(lambda: _rows_at_once(path, text, min_columns) or _rows_by_line(
        path, text, min_columns))
    slow = _outcome(lambda: _rows_by_line(path, text, min_columns))
    assert fast[0] == slow[0], (fast, slow)
    if fast[0] == "ok":
        np.testing.assert_array_equal(fast[1], slow[1])
        np.testing.assert_array_equal(fast[2], slow[2])
        assert fast[3] == slow[3]
    else:
        assert fast[1] == slow[1]


# --- MOTChallenge 2015 ground truth --------------------------------------------------------------


def _write_mot15(tmp_path: Path, seed: int, *, integer_world: bool = False) -> tuple[Path, Path]:
    """A 2D MOT 2015 pair: ground truth with world x, y, z in columns 8-10 (-1 where unknown),
    some zero-marked boxes; results with -1 there."""
    rng = np.random.default_rng(seed)
    sc = random_box_scenario(
        rng, num_frames=35, num_tracks=10, image_wh=(320.0, 240.0), miss_rate=0.2
    )
    gt_lines, pr_lines = [], []
    for t, (gi, gb, pi, pb) in enumerate(
        zip(sc.gt_ids, sc.gt_xywh, sc.pred_ids, sc.pred_xywh, strict=True)
    ):
        for i, b in zip(gi, gb, strict=True):
            mark = 0 if (i * 5 + t) % 13 == 0 else 1
            wx, wy = (b[0] / 10, b[1] / 10) if i % 4 else (-1.0, -1.0)
            world = (f"{round(wx)},{round(wy)},0" if integer_world
                     else f"{wx:.3f},{wy:.3f},0")
            gt_lines.append(
                f"{t + 1},{i},{b[0]:.2f},{b[1]:.2f},{b[2]:.2f},{b[3]:.2f},{mark},{world}"
            )
        for i, b in zip(pi, pb, strict=True):
            pr_lines.append(f"{t + 1},{i},{b[0]:.3f},{b[1]:.3f},{b[2]:.3f},{b[3]:.3f},1,-1,-1,-1")
    folder = tmp_path / "PETS09-S2L1" / "gt"
    folder.mkdir(parents=True)
    gt = folder / "gt.txt"
    gt.write_text("\n".join(gt_lines) + "\n")
    pred = tmp_path / "pred.txt"
    pred.write_text("\n".join(pr_lines) + "\n")
    return gt, pred


@pytest.mark.parametrize(("seed", "integer_world"), [(5, False), (6, False), (7, True)])
def test_mot15_world_coordinates_equal_trackeval(
    tmp_path: Path, seed: int, integer_world: bool
) -> None:
    gt, pred = _write_mot15(tmp_path, seed, integer_world=integer_world)
    table = read_mot_file(gt)
    assert mot15_layout(table) is not None
    te = _trackeval_mot(tmp_path, gt, pred, benchmark="MOT15", seq_length=35)
    for benchmark in ("auto", "MOT15"):
        seq = load_mot_sequence(gt, pred, benchmark=benchmark, seq_length=35)  # type: ignore[arg-type]
        _assert_matches_trackeval(evaluate_sequence(seq), te)
    # Zero-marked boxes are gone, nothing else (no class column, no distractors in MOT15).
    kept = int(np.count_nonzero(table.conf != 0))
    assert seq.num_gt_dets == kept < table.frame.size


@pytest.mark.parametrize("benchmark", ["MOT16", "MOT17", "MOT20"])
def test_mot15_file_under_another_benchmark_names_the_flag(
    tmp_path: Path, benchmark: str
) -> None:
    gt, pred = _write_mot15(tmp_path, 5)
    with pytest.raises(FormatError, match="--benchmark MOT15") as info:
        load_mot_sequence(gt, pred, benchmark=benchmark)  # type: ignore[arg-type]
    assert "looks like MOTChallenge 2015" in str(info.value)
    assert "column 8 holds" in str(info.value)


def test_ambiguous_class_column_names_the_flag(tmp_path: Path) -> None:
    # Nine columns with whole numbers in column 8: MOT17 layout with a bad class, or MOT15?
    gt = tmp_path / "gt.txt"
    gt.write_text("1,1,0,0,10,20,1,1,1\n1,2,50,0,10,20,1,16,1\n")
    pred = tmp_path / "pred.txt"
    pred.write_text("1,5,0,0,10,20,1,-1,-1,-1\n")
    with pytest.raises(FormatError, match=r"gt.txt:2: invalid class 16 .*--benchmark MOT15"):
        load_mot_sequence(gt, pred)
    r = evaluate_sequence(load_mot_sequence(gt, pred, benchmark="MOT15"))
    assert (r.clear.tp, r.clear.fp, r.clear.fn) == (1, 0, 1)


def test_cli_mot15_file_as_mot17_exits_2_naming_the_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from replay.cli import main

    gt, pred = _write_mot15(tmp_path, 5)
    args = ["metrics", "track", "--gt", str(gt), "--pred", str(pred), "--json"]
    assert main([*args, "--benchmark", "MOT17"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--benchmark MOT15" in err
    assert main(args) == 0  # auto: read as MOT15
    assert '"HOTA"' in capsys.readouterr().out
