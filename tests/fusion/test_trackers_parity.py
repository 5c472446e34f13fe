"""Parity with boxmot 25.0.0's ByteTrack and OC-SORT (installed --no-deps, see the Makefile):
the same detection sequences, the reported tracks compared frame by frame — the same number,
the same boxes (1e-3 px; boxmot returns float32) and the same identity partition.

Documented deviations, set equal here:
* boxmot's ByteTrack starts a track at ``track_thresh``; the original (and our default) at
  ``track_thresh + 0.1`` — ``new_track_thresh`` sets ours to boxmot's rule;
* boxmot's ByteTrack defaults are ``track_thresh 0.45, track_buffer 25``, the original's 0.5 and
  30 — both run at 0.45 / 25;
* OC-SORT's original code reads a box left of or above the image origin as "no observation"
  (``last_observation.sum() < 0``); boxmot and we test the score, so the sequences here may
  cross the origin without a difference.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from fusion.trackers.bytetrack import ByteTracker, ByteTrackParams
from fusion.trackers.core import Detections
from fusion.trackers.sort import OcSortParams, OcSortTracker
from tests.fusion.tracker_helpers import kitti_frames, random_sequence

F64 = npt.NDArray[np.float64]
pytestmark = pytest.mark.slow


def _run_both(ours: ByteTracker | OcSortTracker, theirs: object, frames: list[F64]) -> int:
    """Frames compared; fails on the first difference."""
    mapping: dict[int, int] = {}
    for f, rows in enumerate(frames):
        d = Detections(boxes=rows[:, 2:6].astype(np.float64), scores=rows[:, 6].astype(np.float64),
                       labels=("x",) * len(rows))
        rep = ours.step(d)
        mine = dict(zip(ours.table["ids"][rep.rows].tolist(), rep.boxes, strict=True))
        inp = np.c_[rows[:, 2:7], np.zeros(len(rows))].astype(np.float32).reshape(-1, 6)
        out = theirs.update(inp, np.zeros((10, 10, 3), np.uint8))  # type: ignore[attr-defined]
        th = {int(o[4]): np.asarray(o[:4], np.float64) for o in out}
        assert len(mine) == len(th), f"frame {f}: {len(mine)} tracks here, {len(th)} in boxmot"
        for i, b in mine.items():
            j, bb = min(th.items(), key=lambda kv: float(np.abs(kv[1] - b).sum()))
            np.testing.assert_allclose(b, bb, atol=1e-3, err_msg=f"frame {f}, track {i}")
            assert mapping.setdefault(i, j) == j, f"frame {f}: track {i} changed boxmot id"
        assert len(set(mapping.values())) == len(mapping)
    return len(frames)


def _sequences(shared: Path | None) -> list[tuple[str, list[F64]]]:
    out = [(f"random{s}", random_sequence(s)) for s in range(3)]
    if shared is not None:
        out.append(("kitti0012", kitti_frames(shared)))
    return out


@pytest.fixture(scope="module")
def sequences(shared_dir: Path) -> list[tuple[str, list[F64]]]:
    return _sequences(shared_dir)


def test_bytetrack_matches_boxmot_frame_by_frame(
        sequences: list[tuple[str, list[F64]]]) -> None:
    bt = pytest.importorskip("boxmot.trackers.box.bytetrack.tracker")
    for _name, frames in sequences:
        ours = ByteTracker(ByteTrackParams(track_thresh=0.45, track_buffer=25,
                                           new_track_thresh=0.45))
        theirs = bt.ByteTrack(track_thresh=0.45, track_buffer=25, match_thresh=0.8,
                              frame_rate=30)
        assert _run_both(ours, theirs, frames) == len(frames)


@pytest.mark.parametrize("use_byte", [False, True])
def test_ocsort_matches_boxmot_frame_by_frame(
        sequences: list[tuple[str, list[F64]]], use_byte: bool) -> None:
    oc = pytest.importorskip("boxmot.trackers.box.ocsort.tracker")
    for _name, frames in sequences:
        ours = OcSortTracker(OcSortParams(det_thresh=0.6, use_byte=use_byte))
        theirs = oc.OcSort(det_thresh=0.6, max_age=30, min_hits=3, iou_threshold=0.3,
                           delta_t=3, inertia=0.2, use_byte=use_byte)
        assert _run_both(ours, theirs, frames) == len(frames)


def test_the_sequences_exercise_the_second_rounds() -> None:
    """The random sequences hold low-score detections (ByteTrack's second round) and gaps
    (OC-SORT's re-update): the parity above covers both."""
    frames = random_sequence(0)
    scores = np.concatenate([f[:, 6] for f in frames])
    assert np.mean((scores > 0.1) & (scores < 0.45)) > 0.2
    ours = OcSortTracker(OcSortParams(det_thresh=0.6))
    refound = 0
    for rows in frames:
        before = ours.table["frozen"].copy() if len(ours.table) else np.zeros(0, bool)
        ids_before = ours.table["ids"].copy()
        ours.step(Detections(boxes=rows[:, 2:6], scores=rows[:, 6], labels=("x",) * len(rows)))
        still = dict(zip(ours.table["ids"].tolist(), ours.table["frozen"].tolist(), strict=True))
        refound += sum(1 for i, fr in zip(ids_before.tolist(), before.tolist(), strict=True)
                       if fr and still.get(i) is False)
    assert refound > 0
