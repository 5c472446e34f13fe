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
import io
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypeVar

import numpy as np
import numpy.typing as npt

from metrics.errors import FormatError, MetricsError, MetricsWarning
from metrics.track_files import (
    MAX_FRAMES,
    check_frames,
    check_ids,
    check_nonempty,
    check_overlap,
    check_sizes,
)
from metrics.tracking import SequenceData
from replay.lsap import linear_sum_assignment

__all__ = [
    "DISTRACTOR_CLASSES",
    "MotBenchmark",
    "MotTable",
    "check_mot_table",
    "find_seq_length",
    "load_mot_sequence",
    "mot15_layout",
    "preprocess_mot",
    "read_mot_file",
    "resolve_benchmark",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
EPS = float(np.finfo("float").eps)
G = TypeVar("G", bound=np.generic)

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
    extra: F64
    """``(N, num_columns - 7)`` the columns after ``conf`` as read: class and visibility in
    MOT16/17/20 ground truth, world x, y, z in MOT15's (``-1`` where unknown) and in results."""


_LINE_BREAKS = ("\r", "\x0b", "\x0c", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029")
"""Line ends ``str.splitlines`` knows besides ``\\n`` (the reader splits as it does)."""


def _rows_by_line(p: Path, text: str, min_columns: int) -> tuple[F64, I64, int]:
    """The reference reader: one line at a time, the first bad line raises."""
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
    return arr, np.asarray(lines, dtype=np.int64), width


def _rows_at_once(p: Path, text: str, min_columns: int) -> tuple[F64, I64, int] | None:
    """The whole buffer through numpy's C reader (``np.loadtxt``), then the line reader's
    checks on whole columns; ``None`` where the text needs the line reader (anything
    ``loadtxt`` refuses: a bad number, a ragged or trailing-comma line, mixed separators, a line
    of spaces, an unusual line end), which then finds the bad line itself.

    Measured on a 16,000-line ``gt.txt`` (660 kB): ``np.loadtxt`` 20 ms, polars ``read_csv``
    11 ms after a 0.68 s import, pyarrow's CSV reader 14 ms after 0.11 s, the line reader 230 ms.
    """
    if not text.strip() or any(c in text for c in _LINE_BREAKS):
        return None
    try:
        arr = np.loadtxt(
            io.StringIO(text), delimiter="," if "," in text else None, comments=None,
            ndmin=2, dtype=np.float64,
        )  # fmt: skip
    except ValueError:
        return None
    n_rows, width = arr.shape
    if n_rows == text.count("\n") + (not text.endswith("\n")):
        line_no = np.arange(1, n_rows + 1, dtype=np.int64)
    else:  # blank lines, skipped by both readers
        line_no = np.flatnonzero([bool(x.strip()) for x in text.split("\n")]).astype(np.int64) + 1
        if line_no.size != n_rows:
            return None
    if width < min_columns:
        raise FormatError(p, int(line_no[0]), f"expected at least {min_columns} columns, "
                                              f"got {width}")
    not_finite = np.asarray(~np.isfinite(arr[:, :6]).all(axis=1))
    with np.errstate(invalid="ignore"):
        not_int = (arr[:, 0] != np.trunc(arr[:, 0])) | (arr[:, 1] != np.trunc(arr[:, 1]))
    bad = np.flatnonzero(not_finite | not_int)
    if bad.size:
        i = int(bad[0])
        reason = ("frame, id and box must be finite" if not_finite[i]
                  else "frame and id must be integers")
        raise FormatError(p, int(line_no[i]), reason)
    return arr, line_no, width


def read_mot_file(path: str | Path, *, min_columns: int = 6) -> MotTable:
    """Parse a MOTChallenge text file; every bad line raises with its line number."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(p, None, f"cannot read: {err}") from err
    parsed = _rows_at_once(p, text, min_columns)
    arr, line_no, width = parsed if parsed is not None else _rows_by_line(p, text, min_columns)
    n_rows = arr.shape[0]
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
        extra=arr[:, 7:width].copy() if width > 7 else np.zeros((n_rows, 0)),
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


_VALID_CLASSES = np.asarray(sorted(CLASS_IDS.values()), dtype=np.int64)
MOT15_HINT = "give --benchmark MOT15 (benchmark='MOT15')"


def mot15_layout(gt: MotTable) -> str | None:
    """Why ``gt`` reads as MOTChallenge 2015 ground truth (no class column, or world x, y, z in
    columns 8–10 where MOT16/17/20 have class and visibility), or ``None`` if it does not."""
    if gt.num_columns < 8:
        return f"{gt.num_columns} columns, no class column"
    col8 = gt.extra[:, 0]
    if col8.size == 0:
        return None
    if np.all(col8 == -1):
        return "column 8 is -1 on every line (MOT15's unknown world x)"
    frac = np.flatnonzero(col8 != np.trunc(col8))
    if frac.size:
        i = int(frac[0])
        return (f"column 8 holds {col8[i]:g} at line {int(gt.line[i])}, a world coordinate, "
                "not a class id")
    if gt.num_columns >= 10:
        bad = np.flatnonzero(~np.isin(col8.astype(np.int64), _VALID_CLASSES))
        if bad.size:
            i = int(bad[0])
            return (f"{gt.num_columns} columns with {col8[i]:g} in column 8 at line "
                    f"{int(gt.line[i])}: world x, y, z in columns 8–10, not class and visibility")
    return None


def resolve_benchmark(gt: MotTable, benchmark: MotBenchmark) -> Literal[
    "MOT15", "MOT16", "MOT17", "MOT20"
]:
    """The rules ``gt`` is scored by: ``auto`` picks MOT15 for a file in the 2015 layout
    (:func:`mot15_layout`), MOT20 for a path naming it, else MOT17; a file in the 2015 layout
    given another benchmark by name is refused with the flag to give."""
    why = mot15_layout(gt)
    if benchmark == "auto":
        if why is not None:
            return "MOT15"
        return "MOT20" if "MOT20" in gt.path else "MOT17"
    if benchmark != "MOT15" and why is not None:
        raise FormatError(gt.path, None, f"looks like MOTChallenge 2015 ground truth ({why}), "
                                         f"but {benchmark} rules need a class column: "
                                         f"{MOT15_HINT}")
    return benchmark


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


def _pair_iou(
    gt_xywh: F64, pred_xywh: F64, reps: I64, pj: I64
) -> F64:
    """:func:`metrics.similarity.iou_2d` (``xywh``) of every pair, gt row ``i`` repeated
    ``reps[i]`` times against predictions ``pj``: the same operations in the same order (areas
    from the corners, union before the ``eps`` rules), so every value is bit for bit the same."""
    gx1, gy1 = gt_xywh[:, 0], gt_xywh[:, 1]
    gx2, gy2 = gx1 + gt_xywh[:, 2], gy1 + gt_xywh[:, 3]
    px1, py1 = pred_xywh[:, 0], pred_xywh[:, 1]
    px2, py2 = px1 + pred_xywh[:, 2], py1 + pred_xywh[:, 3]
    g_area = (gx2 - gx1) * (gy2 - gy1)
    p_area = (px2 - px1) * (py2 - py1)
    iw = np.minimum(np.repeat(gx2, reps), px2[pj])
    iw -= np.maximum(np.repeat(gx1, reps), px1[pj])
    np.maximum(iw, 0, out=iw)
    ih = np.minimum(np.repeat(gy2, reps), py2[pj])
    ih -= np.maximum(np.repeat(gy1, reps), py1[pj])
    np.maximum(ih, 0, out=ih)
    inter = iw
    inter *= ih
    union = np.repeat(g_area, reps)
    union += p_area[pj]
    union -= inter
    g_bad, p_bad = g_area <= 0 + EPS, p_area <= 0 + EPS
    if g_bad.any() or p_bad.any():
        inter[np.repeat(g_bad, reps) | p_bad[pj]] = 0
    tiny = union <= 0 + EPS
    if tiny.any():
        inter[tiny] = 0
        union[tiny] = 1
    inter /= union
    return inter


def _starts(counts: I64) -> I64:
    return np.cumsum(counts) - counts


def _split(values: npt.NDArray[G], counts: I64) -> list[npt.NDArray[G]]:
    """``values`` cut into ``len(counts)`` consecutive pieces of the given sizes (views)."""
    ends = np.cumsum(counts).tolist()
    return [values[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]


def _sorted_unique(values: I64) -> I64:
    """``np.unique`` for a 1-D int array (which, plain, imports ``numpy.ma``: 35 ms here)."""
    out = np.sort(values)
    return out[np.concatenate([[True], out[1:] != out[:-1]])] if out.size else out


def _relabel(ids: I64) -> tuple[I64, int]:
    unique = _sorted_unique(ids)
    return np.searchsorted(unique, ids).astype(np.int64), int(unique.size)


def preprocess_mot(
    gt: MotTable,
    pred: MotTable,
    *,
    seq_length: int,
    benchmark: MotBenchmark = "auto",
) -> SequenceData:
    """TrackEval's MOTChallenge preprocessing, returning the metric core's input (IoU 2D).

    Vectorised over frames: every (gt, prediction) pair of every frame in one array, row-major
    per frame as TrackEval's matrices; the Hungarian matching that finds predictions on
    distractors runs only in frames where a distractor box has a candidate (IoU ≥ 0.5), the
    only frames where it can remove anything."""
    bench = resolve_benchmark(gt, benchmark)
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
    # Rows by frame (file order within a frame), and every pair of each frame, row-major:
    # gt row i (sorted) pairs with the reps[i] predictions of its frame, pj.
    go = np.argsort(gt.frame, kind="stable")
    po = np.argsort(pred.frame, kind="stable")
    g_t = gt.frame[go] - 1
    p_t = pred.frame[po] - 1
    n_g = np.bincount(g_t, minlength=seq_length).astype(np.int64)
    n_p = np.bincount(p_t, minlength=seq_length).astype(np.int64)
    g_start, p_start = _starts(n_g), _starts(n_p)
    reps = n_p[g_t]
    row_start = _starts(reps)
    pj = np.arange(int(reps.sum()), dtype=np.int64) + np.repeat(p_start[g_t] - row_start, reps)
    classes = gt.classes[go]
    sim = _pair_iou(gt.xywh[go], pred.xywh[po], reps, pj)
    keep_p = np.ones(po.size, dtype=bool)
    if bench != "MOT15":
        invalid = np.flatnonzero(~np.isin(classes, _VALID_CLASSES) & (reps > 0))
        if invalid.size:
            i = int(go[invalid[0]])
            raise FormatError(gt.path, int(gt.line[i]), f"invalid class {int(gt.classes[i])} "
                                                        f"(if this is MOT15 ground truth, with "
                                                        f"world x, y, z in columns 8–10: "
                                                        f"{MOT15_HINT})")
        distractors = (*DISTRACTOR_CLASSES, 6) if bench == "MOT20" else DISTRACTOR_CLASSES
        is_distractor = np.isin(classes, distractors)
        # The pairs TrackEval's matching can use (IoU ≥ 0.5). One that is alone in its row and
        # its column is in every optimal assignment (any assignment without it gains by taking
        # it); only frames where a distractor's pair competes need the Hungarian matching.
        strong = np.flatnonzero((sim >= 0.5 - EPS) & (sim > 0 + EPS))
        s_row = np.searchsorted(row_start, strong, side="right") - 1
        s_col = pj[strong]
        on_distractor = is_distractor[s_row]
        alone = (np.bincount(s_row, minlength=go.size)[s_row] == 1) & (
            np.bincount(s_col, minlength=po.size)[s_col] == 1
        )
        keep_p[s_col[on_distractor & alone]] = False
        for t in _sorted_unique(g_t[s_row[on_distractor & ~alone]]).tolist():
            a, n_rows, n_cols = int(row_start[g_start[t]]), int(n_g[t]), int(n_p[t])
            score = sim[a : a + n_rows * n_cols].reshape(n_rows, n_cols).copy()
            score[score < 0.5 - EPS] = 0
            rows, cols = linear_sum_assignment(-score)
            ok = score[rows, cols] > 0 + EPS
            rows, cols = rows[ok], cols[ok]
            keep_p[int(p_start[t]) + cols[is_distractor[int(g_start[t]) + rows]]] = False
        keep_g = (gt.conf[go].astype(np.int64) != 0) & (classes == CLASS_IDS["pedestrian"])
    else:
        keep_g = gt.conf[go].astype(np.int64) != 0
    kept = np.repeat(keep_g, reps) & keep_p[pj]
    k_g = np.bincount(g_t[keep_g], minlength=seq_length).astype(np.int64)
    k_p = np.bincount(p_t[keep_p], minlength=seq_length).astype(np.int64)
    gt_ids, num_gt_ids = _relabel(gt.ids[go][keep_g])
    pred_ids, num_pred_ids = _relabel(pred.ids[po][keep_p])
    sims = _split(sim[kept], k_g * k_p)
    return SequenceData(
        gt_ids=tuple(_split(gt_ids, k_g)),
        pred_ids=tuple(_split(pred_ids, k_p)),
        similarity=tuple(
            s.reshape(int(a), int(b)) for s, a, b in zip(sims, k_g.tolist(), k_p.tolist(),
                                                         strict=True)
        ),
        num_gt_ids=num_gt_ids,
        num_pred_ids=num_pred_ids,
    )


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
