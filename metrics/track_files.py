"""Checks every tracking file passes once parsed (MOTChallenge and KITTI alike).

They work on the parsed columns, whichever parser made them, and each failure is one line naming
the file and the line: TrackEval's own checks (frames outside the sequence, an id twice in a
frame) live with each format's preprocessing; these add what TrackEval takes on trust and what
turns into nonsense scores or absurd allocations:

* a frame number beyond :data:`MAX_FRAMES` (the evaluator would allocate per frame up to it);
* an id beyond ±2^53 (floats lose integers there; int64 overflows after);
* a negative box size (in predictions a warning: TrackEval scores them, they overlap nothing);
* an empty ground truth (every score is a division by nothing: MOTA −FP, LocA 100 %);
* predictions whose frames lie entirely outside the ground truth's (a wrong pairing).

Predictions beyond the ground truth's last frame when the sequence length is not known are a
warning (:class:`metrics.errors.MetricsWarning`): they count as false positives.
"""

from __future__ import annotations

import warnings

import numpy as np
import numpy.typing as npt

from metrics.errors import FormatError, MetricsWarning

__all__ = ["MAX_FRAMES", "MAX_ID", "check_frames", "check_ids", "check_nonempty",
           "check_overlap", "check_sizes"]

MAX_FRAMES = 100_000
"""The most frames a sequence may have (55 minutes at 30 Hz; benchmark sequences have a few
thousand at most). The evaluator allocates per frame, so a damaged frame number of 10^12 is
refused instead of tried."""
MAX_ID = 2**53
"""Ids beyond this are not exact in the float columns the files are parsed into."""

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


def _first(mask: npt.NDArray[np.bool_]) -> int:
    return int(np.flatnonzero(mask)[0])


def check_ids(path: str, values: F64, line: I64, what: str = "id") -> None:
    """``values`` (a float column of frames or ids) are exact integers within ±2^53."""
    bad = ~np.isfinite(values) | (np.abs(values) > MAX_ID)
    if bad.any():
        i = _first(bad)
        raise FormatError(path, int(line[i]), f"{what} {values[i]:g} is not an integer within "
                                              f"±2^53")


def check_frames(path: str, frame: I64, line: I64, *, first: int,
                 max_frames: int = MAX_FRAMES) -> None:
    """No frame number before ``first`` (the format's first frame) or beyond ``max_frames``."""
    early = frame < first
    if early.any():
        i = _first(early)
        raise FormatError(path, int(line[i]), f"frame {int(frame[i])} is outside {first}.. "
                                              f"(frames count from {first})")
    bad = frame > max_frames
    if bad.any():
        i = _first(bad)
        raise FormatError(path, int(line[i]), f"frame {int(frame[i])} is beyond {max_frames} "
                                              "frames (a damaged file, or not a tracking file)")


def check_sizes(path: str, width: F64, height: F64, line: I64, what: str = "box", *,
                refuse: bool) -> None:
    """No negative (or non-finite) box width or height: refused (``refuse``: ground truth),
    else one warning (predictions: TrackEval scores them, and such a box overlaps nothing)."""
    bad = ~(np.isfinite(width) & np.isfinite(height)) | (width < 0) | (height < 0)
    if not bad.any():
        return
    i = _first(bad)
    text = f"{what} of width {width[i]:g} and height {height[i]:g}"
    if refuse:
        raise FormatError(path, int(line[i]), f"{text}: sizes must be finite and ≥ 0")
    n = int(np.count_nonzero(bad))
    warnings.warn(MetricsWarning(
        f"{path}:{int(line[i])}: {text}" + (f" (and {n - 1} more)" if n > 1 else "")
        + ": a box of negative size overlaps nothing"), stacklevel=3)


def check_nonempty(path: str, rows: int) -> None:
    """The ground truth has at least one row."""
    if rows == 0:
        raise FormatError(path, None, "the ground truth has no boxes: there is nothing to "
                                      "score against (MOTA would be −FP and LocA 100 %)")


def check_overlap(gt_path: str, gt_frame: I64, pred_path: str, pred_frame: I64, *,
                  length_known: bool) -> None:
    """Predictions share frames with the ground truth; beyond its last frame is a warning
    when the sequence length is not known."""
    if gt_frame.size == 0 or pred_frame.size == 0:
        return
    lo, hi = int(gt_frame.min()), int(gt_frame.max())
    plo, phi = int(pred_frame.min()), int(pred_frame.max())
    if phi < lo or plo > hi:
        raise FormatError(pred_path, None, f"its frames {plo}..{phi} lie outside the ground "
                                           f"truth's {lo}..{hi} ({gt_path}): not a pair?")
    beyond = int(np.count_nonzero(pred_frame > hi))
    if beyond and not length_known:
        warnings.warn(MetricsWarning(
            f"{pred_path}: {beyond} predictions in frames after the ground truth's last frame "
            f"{hi} count as false positives (give the sequence length to refuse them)"
        ), stacklevel=3)
