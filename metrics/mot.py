"""MOTChallenge ``gt.txt`` / ``res.txt`` reading and TrackEval's MOT15/16/17/20 preprocessing.

Rows are ``frame, id, x, y, w, h, conf, class, visibility`` (gt) or
``frame, id, x, y, w, h, conf, x, y, z`` (results); commas or whitespace, CRLF or LF. Every
malformed line raises :class:`metrics.errors.FormatError` naming the file and line.

The preprocessing is TrackEval's ``MotChallenge2DBox.get_preprocessed_seq_data``: for MOT16/17/20,
predictions matched (IoU ≥ 0.5, Hungarian) to a distractor gt box (person on vehicle, static
person, distractor, reflection; MOT20 also non-MOT vehicle) are removed, and only pedestrian gt
boxes with a non-zero ``conf`` are kept; for MOT15 only zero-marked gt boxes are removed.
"""

from __future__ import annotations

import configparser
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from metrics.errors import FormatError, MetricsError, MetricsWarning
from metrics.similarity import iou_2d
from metrics.track_files import (
    MAX_FRAMES,
    check_frames,
    check_ids,
    check_nonempty,
    check_overlap,
    check_sizes,
)
from metrics.tracking import SequenceData, sequence_from_frames

__all__ = [
    "DISTRACTOR_CLASSES",
    "MotBenchmark",
    "MotTable",
    "check_mot_table",
    "find_seq_length",
    "load_mot_sequence",
    "preprocess_mot",
    "read_mot_file",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
EPS = float(np.finfo("float").eps)

MotBenchmark = Literal["auto", "MOT15", "MOT16", "MOT17", "MOT20"]

CLASS_IDS = {
    "pedestrian": 1, "person_on_vehicle": 2, "car": 3, "bicycle": 4, "motorbike": 5,
    "non_mot_vehicle": 6, "static_person": 7, "distractor": 8, "occluder": 9,
    "occluder_on_ground": 10, "occluder_full": 11, "reflection": 12, "crowd": 13,
}  # fmt: skip
DISTRACTOR_CLASSES = (2, 7, 8, 12)
"""person_on_vehicle, static_person, distractor, reflection (MOT20 adds 6, non_mot_vehicle)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class MotTable:
    """The rows of one MOTChallenge file, as columns; ``line`` is the 1-based line number."""

    path: str
    frame: I64
    ids: I64
    xywh: F64
    conf: F64
    classes: I64
    """Column 8 where present (``-1`` in MOT15 and in results), else ``1``."""
    line: I64
    num_columns: int


def read_mot_file(path: str | Path, *, min_columns: int = 6) -> MotTable:
    """Parse a MOTChallenge text file; every bad line raises with its line number."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(p, None, f"cannot read: {err}") from err
    rows: list[list[float]] = []
    lines: list[int] = []
    width = 0
    for n, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s:
            continue
        parts = [x.strip() for x in s.split(",")] if "," in s else s.split()
        if parts and not parts[-1]:
            parts = parts[:-1]
        if len(parts) < min_columns:
            raise FormatError(p, n, f"expected at least {min_columns} columns, got {len(parts)}")
        try:
            vals = [float(x) for x in parts]
        except ValueError as err:
            raise FormatError(p, n, f"not a number: {err}") from err
        if not all(np.isfinite(vals[:6])):
            raise FormatError(p, n, "frame, id and box must be finite")
        if vals[0] != int(vals[0]) or vals[1] != int(vals[1]):
            raise FormatError(p, n, "frame and id must be integers")
        if width and len(vals) != width:
            raise FormatError(
                p, n, f"expected {width} columns like the lines before, got {len(vals)}"
            )
        width = len(vals)
        rows.append(vals)
        lines.append(n)
    arr = np.asarray(rows, dtype=np.float64).reshape(len(rows), max(width, min_columns))
    n_rows = arr.shape[0]
    line_no = np.asarray(lines, dtype=np.int64)
    check_ids(str(p), arr[:, 0], line_no, "frame")
    check_ids(str(p), arr[:, 1], line_no, "id")
    return MotTable(
        path=str(p),
        frame=arr[:, 0].astype(np.int64),
        ids=arr[:, 1].astype(np.int64),
        xywh=arr[:, 2:6].copy(),
        conf=arr[:, 6].copy() if width > 6 else np.ones(n_rows),
        classes=arr[:, 7].astype(np.int64) if width > 7 else np.ones(n_rows, dtype=np.int64),
        line=line_no,
        num_columns=width,
    )


def find_seq_length(gt_path: str | Path) -> int | None:
    """``seqLength`` from a ``seqinfo.ini`` beside ``gt.txt`` or one folder up, else ``None``."""
    p = Path(gt_path)
    for ini in (p.parent / "seqinfo.ini", p.parent.parent / "seqinfo.ini"):
        if ini.is_file():
            parser = configparser.ConfigParser()
            try:
                parser.read(ini, encoding="utf-8")
                return int(parser["Sequence"]["seqLength"])
            except (configparser.Error, KeyError, ValueError) as err:
                raise FormatError(ini, None, f"no valid [Sequence] seqLength: {err}") from err
    return None


def _detect_benchmark(gt: MotTable) -> Literal["MOT15", "MOT17", "MOT20"]:
    if "MOT20" in gt.path:
        return "MOT20"
    if gt.num_columns < 8 or gt.classes.size == 0 or np.all(gt.classes == -1):
        return "MOT15"
    return "MOT17"


def _check_frames(table: MotTable, seq_length: int) -> None:
    bad = np.flatnonzero((table.frame < 1) | (table.frame > seq_length))
    if bad.size:
        i = int(bad[0])
        raise FormatError(
            table.path, int(table.line[i]), f"frame {int(table.frame[i])} outside 1..{seq_length}"
        )
    key = (
        table.frame * (int(table.ids.max()) - int(table.ids.min()) + 1)
        + (table.ids - table.ids.min())
        if table.ids.size
        else table.ids
    )
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    dup = np.flatnonzero(counts > 1)
    if dup.size:
        k = int(key[first[dup[0]]])
        rows = np.flatnonzero(key == k)
        i = int(rows[1])
        raise FormatError(
            table.path, int(table.line[i]),
            f"id {int(table.ids[i])} occurs twice in frame {int(table.frame[i])} "
            f"(first at line {int(table.line[rows[0]])})",
        )  # fmt: skip


def _by_frame(table: MotTable, seq_length: int) -> list[npt.NDArray[np.int64]]:
    order = np.argsort(table.frame, kind="stable")
    bounds = np.searchsorted(table.frame[order], np.arange(1, seq_length + 2))
    return [order[bounds[t] : bounds[t + 1]] for t in range(seq_length)]


def preprocess_mot(
    gt: MotTable,
    pred: MotTable,
    *,
    seq_length: int,
    benchmark: MotBenchmark = "auto",
) -> SequenceData:
    """TrackEval's MOTChallenge preprocessing, returning the metric core's input (IoU 2D)."""
    bench = _detect_benchmark(gt) if benchmark == "auto" else benchmark
    if bench != "MOT15" and gt.num_columns < 8:
        raise FormatError(gt.path, None, f"{bench} ground truth needs a class column (8 columns)")
    bad_cls = np.flatnonzero(pred.classes > 1) if pred.num_columns >= 8 else np.zeros(0, np.int64)
    if bad_cls.size:
        i = int(bad_cls[0])
        raise FormatError(
            pred.path,
            int(pred.line[i]),
            f"class {int(pred.classes[i])}: only pedestrians (1) are evaluated",
        )
    _check_frames(gt, seq_length)
    _check_frames(pred, seq_length)
    distractors = (*DISTRACTOR_CLASSES, 6) if bench == "MOT20" else DISTRACTOR_CLASSES
    gt_rows = _by_frame(gt, seq_length)
    pred_rows = _by_frame(pred, seq_length)
    gt_ids: list[I64] = []
    pred_ids: list[I64] = []
    sims: list[F64] = []
    valid_classes = np.asarray(sorted(CLASS_IDS.values()))
    for t in range(seq_length):
        g = gt_rows[t]
        p = pred_rows[t]
        sim = iou_2d(gt.xywh[g], pred.xywh[p], box_format="xywh")
        keep_p = np.ones(p.size, dtype=bool)
        if bench != "MOT15" and g.size and p.size:
            bad = np.setdiff1d(np.unique(gt.classes[g]), valid_classes)
            if bad.size:
                i = int(g[np.flatnonzero(np.isin(gt.classes[g], bad))[0]])
                raise FormatError(gt.path, int(gt.line[i]), f"invalid class {int(gt.classes[i])}")
            score = sim.copy()
            score[score < 0.5 - EPS] = 0
            rows, cols = linear_sum_assignment(-score)
            ok = score[rows, cols] > 0 + EPS
            rows, cols = rows[ok], cols[ok]
            keep_p[cols[np.isin(gt.classes[g][rows], distractors)]] = False
        if bench != "MOT15":
            keep_g = (gt.conf[g].astype(np.int64) != 0) & (gt.classes[g] == CLASS_IDS["pedestrian"])
        else:
            keep_g = gt.conf[g].astype(np.int64) != 0
        gt_ids.append(gt.ids[g][keep_g])
        pred_ids.append(pred.ids[p][keep_p])
        sims.append(sim[keep_g][:, keep_p])
    return sequence_from_frames(gt_ids=gt_ids, pred_ids=pred_ids, similarity=sims)


def check_mot_table(table: MotTable, *, truth: bool, max_frames: int = MAX_FRAMES) -> None:
    """The checks every parsed file passes (:mod:`metrics.track_files`): frames 1 to
    ``max_frames``; no negative box size (``truth``), or a warning for one (predictions)."""
    check_frames(table.path, table.frame, table.line, first=1, max_frames=max_frames)
    check_sizes(table.path, table.xywh[:, 2], table.xywh[:, 3], table.line, refuse=truth)


def load_mot_sequence(
    gt_path: str | Path,
    pred_path: str | Path,
    *,
    benchmark: MotBenchmark = "auto",
    seq_length: int | None = None,
    max_frames: int = MAX_FRAMES,
) -> SequenceData:
    """Read and preprocess one MOTChallenge sequence.

    The sequence length comes from ``seq_length``, else ``seqinfo.ini``, else the last frame
    that occurs in either file. An empty ground truth, predictions that share no frame with
    it, a negative box size or a frame beyond ``max_frames`` are refused; predictions after
    the ground truth's last frame (length unknown) and a sequence left without ground truth
    by the preprocessing are warnings.
    """
    gt = read_mot_file(gt_path, min_columns=7)
    pred = read_mot_file(pred_path, min_columns=6)
    check_mot_table(gt, truth=True, max_frames=max_frames)
    check_mot_table(pred, truth=False, max_frames=max_frames)
    check_nonempty(gt.path, gt.frame.size)
    length = seq_length if seq_length is not None else find_seq_length(gt_path)
    check_overlap(gt.path, gt.frame, pred.path, pred.frame, length_known=length is not None)
    if length is None:
        last = [int(t.frame.max()) for t in (gt, pred) if t.frame.size]
        length = max(last) if last else 0
    if not 0 <= length <= max_frames:
        raise MetricsError(f"{gt.path}: invalid sequence length {length} (0..{max_frames})")
    seq = preprocess_mot(gt, pred, seq_length=length, benchmark=benchmark)
    if seq.num_gt_dets == 0 and seq.num_pred_dets:
        warnings.warn(MetricsWarning(
            f"{gt.path}: no ground-truth box is left to score after the MOTChallenge "
            "preprocessing (none is a pedestrian with a non-zero mark): every prediction is a "
            "false positive"), stacklevel=2)
    return seq
