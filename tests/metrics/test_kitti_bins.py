"""CLEAR counts per ground-truth bin (occlusion level, distance) on the real KITTI sequence 0012."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from metrics.errors import MetricsError
from metrics.kitti import load_kitti_sequence, read_kitti_labels
from metrics.kitti_bins import (
    DISTANCE_BINS_M,
    OCCLUSION_BINS,
    bin_of_truth,
    clear_by_bin,
    kept_truth,
    pool_bins,
)
from metrics.tracking import evaluate_clear


@pytest.fixture
def labels_0012(shared_dir: Path) -> Path:
    return shared_dir / "kitti" / "tracking" / "training" / "label_02" / "0012.txt"


def _tracker(gt_file: Path, out: Path, *, seed: int, drop_occluded: int | None = None) -> None:
    """Predictions from the ground truth: jittered boxes, misses, identities that change."""
    rng = np.random.default_rng(seed)
    lines = []
    for raw in gt_file.read_text().splitlines():
        f = raw.split()
        if f[2] == "DontCare" or (drop_occluded is not None and int(f[4]) == drop_occluded):
            continue
        if drop_occluded is None and rng.random() < 0.15:
            continue
        frame, ident = int(f[0]), int(f[1])
        if drop_occluded is None and rng.random() < 0.1:
            ident += 1000 * (frame // 20 + 1)
        jitter = 4.0 if drop_occluded is None else 0.0
        box = np.asarray([float(x) for x in f[6:10]]) + rng.normal(0, jitter, 4)
        box[2:] = np.maximum(box[2:], box[:2] + 1.0)
        lines.append(" ".join([str(frame), str(ident), f[2], *f[3:6],
                               *[f"{b:.2f}" for b in box], *f[10:17], "0.9"]))
    out.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("cls", ["car", "pedestrian"])
@pytest.mark.parametrize("by", ["occlusion", "distance"])
def test_bins_sum_to_the_sequence_clear_counts(labels_0012: Path, tmp_path: Path, cls: str,
                                               by: str) -> None:
    pred = tmp_path / "pred.txt"
    _tracker(labels_0012, pred, seed=3)
    seq = load_kitti_sequence(labels_0012, pred, cls=cls)
    rows = kept_truth(read_kitti_labels(labels_0012), cls=cls, num_frames=seq.num_frames)
    counts, fp = clear_by_bin(seq, [bin_of_truth(r, by=by) for r in rows])
    whole = evaluate_clear(seq)
    total = pool_bins([counts])
    assert set(total) <= set(OCCLUSION_BINS if by == "occlusion" else DISTANCE_BINS_M)
    assert sum(c.tp for c in total.values()) == whole.tp
    assert sum(c.fn for c in total.values()) == whole.fn
    assert sum(c.idsw for c in total.values()) == whole.idsw
    assert fp == whole.fp
    assert sum(c.gt for c in total.values()) == seq.num_gt_dets
    if cls == "car":
        assert whole.idsw > 0 and len(total) > 1  # the check has something to split


def test_a_tracker_blind_to_one_occlusion_level(labels_0012: Path, tmp_path: Path) -> None:
    pred = tmp_path / "pred.txt"
    _tracker(labels_0012, pred, seed=0, drop_occluded=1)
    seq = load_kitti_sequence(labels_0012, pred, cls="car")
    rows = kept_truth(read_kitti_labels(labels_0012), cls="car", num_frames=seq.num_frames)
    counts, fp = clear_by_bin(seq, [bin_of_truth(r, by="occlusion") for r in rows])
    assert counts["occluded=1"].gt > 0 and counts["occluded=1"].recall == 0.0
    assert counts["occluded=0"].recall == 1.0 and counts["occluded=0"].idsw == 0
    assert fp == 0


def test_distance_bins_follow_the_label_location(labels_0012: Path) -> None:
    gt = read_kitti_labels(labels_0012)
    rows = kept_truth(gt, cls="car", num_frames=int(gt.frame.max()) + 1)
    for r in rows:
        dist = np.linalg.norm(r.location_in_camera_m, axis=1)
        for d, b in zip(dist, bin_of_truth(r, by="distance"), strict=True):
            lo, hi = {"0-20m": (0, 20), "20-40m": (20, 40), ">40m": (40, np.inf)}[b]
            assert lo <= d < hi
    with pytest.raises(MetricsError, match="unknown bin kind"):
        bin_of_truth(rows[0], by="height")
