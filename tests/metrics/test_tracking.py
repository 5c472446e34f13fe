"""The metric core against TrackEval (and py-motmetrics) on generated scenarios, and hand cases."""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np
import pytest

from metrics.errors import MetricsError
from metrics.synthetic import random_sequence
from metrics.tracking import (
    HOTA_ALPHAS,
    SequenceData,
    combine_results,
    evaluate_clear,
    evaluate_hota,
    evaluate_identity,
    evaluate_sequence,
    sequence_from_frames,
)

with contextlib.redirect_stdout(io.StringIO()):
    trackeval = pytest.importorskip("trackeval")

TOL = 1e-9
CLEAR_KEYS = {
    "MOTA": "mota", "MOTP": "motp", "MODA": "moda", "MOTAL": "motal", "sMOTA": "smota",
    "CLR_Re": "recall", "CLR_Pr": "precision", "CLR_F1": "f1", "MTR": "mtr", "PTR": "ptr",
    "MLR": "mlr", "FP_per_frame": "fp_per_frame", "CLR_TP": "tp", "CLR_FN": "fn",
    "CLR_FP": "fp", "IDSW": "idsw", "MT": "mt", "PT": "pt", "ML": "ml", "Frag": "frag",
    "CLR_Frames": "frames", "MOTP_sum": "motp_sum",
}  # fmt: skip
ID_KEYS = {
    "IDF1": "idf1",
    "IDP": "idp",
    "IDR": "idr",
    "IDTP": "idtp",
    "IDFN": "idfn",
    "IDFP": "idfp",
}
HOTA_KEYS = {
    "HOTA": "hota_a", "DetA": "deta_a", "AssA": "assa_a", "LocA": "loca_a", "DetRe": "detre_a",
    "DetPr": "detpr_a", "AssRe": "assre_a", "AssPr": "asspr_a", "OWTA": "owta_a",
    "HOTA_TP": "tp", "HOTA_FN": "fn", "HOTA_FP": "fp",
}  # fmt: skip


def _te() -> tuple[Any, Any, Any]:
    cfg = {"PRINT_CONFIG": False}
    return trackeval.metrics.CLEAR(cfg), trackeval.metrics.Identity(cfg), trackeval.metrics.HOTA()


def _assert_same(ours: Any, theirs: dict[str, Any], keys: dict[str, str]) -> None:
    for te_key, attr in keys.items():
        np.testing.assert_allclose(
            np.asarray(getattr(ours, attr), dtype=float), np.asarray(theirs[te_key], dtype=float),
            rtol=0, atol=TOL, err_msg=te_key,
        )  # fmt: skip


def _scenario(seed: int) -> SequenceData:
    rng = np.random.default_rng(seed)
    crowded = seed % 3 == 0
    return random_sequence(
        rng,
        num_frames=int(rng.integers(1, 90)),
        num_tracks=int(rng.integers(0, 30 if crowded else 12)),
        image_wh=(220.0, 200.0) if crowded else (640.0, 480.0),
        miss_rate=float(rng.uniform(0.0, 0.6)),
        fp_rate=float(rng.uniform(0.0, 0.4)),
        swap_rate=float(rng.uniform(0.0, 0.08)),
        frag_rate=float(rng.uniform(0.0, 0.08)),
        noise_px=float(rng.uniform(0.5, 25.0)),
        empty_frame_rate=float(rng.uniform(0.0, 0.25)),
    )


@pytest.mark.parametrize("seed", range(48))
def test_parity_with_trackeval_on_generated_scenarios(seed: int) -> None:
    seq = _scenario(seed)
    clear, ident, hota = _te()
    data = seq.to_trackeval()
    _assert_same(evaluate_clear(seq), clear.eval_sequence(data), CLEAR_KEYS)
    _assert_same(evaluate_identity(seq), ident.eval_sequence(data), ID_KEYS)
    _assert_same(evaluate_hota(seq), hota.eval_sequence(data), HOTA_KEYS)


@pytest.mark.parametrize("threshold", [0.3, 0.7])
def test_parity_at_other_thresholds(threshold: float) -> None:
    seq = _scenario(7)
    cfg = {"PRINT_CONFIG": False, "THRESHOLD": threshold}
    data = seq.to_trackeval()
    _assert_same(
        evaluate_clear(seq, threshold=threshold),
        trackeval.metrics.CLEAR(cfg).eval_sequence(data),
        CLEAR_KEYS,
    )
    _assert_same(
        evaluate_identity(seq, threshold=threshold),
        trackeval.metrics.Identity(cfg).eval_sequence(data),
        ID_KEYS,
    )


def test_combined_sequences_match_trackeval() -> None:
    clear, ident, hota = _te()
    seqs = {f"s{k}": _scenario(100 + k) for k in range(6)}
    empty_pred = sequence_from_frames(
        gt_ids=[[1, 2], [1]], pred_ids=[[], []], similarity=[np.zeros((2, 0)), np.zeros((1, 0))]
    )
    empty_gt = sequence_from_frames(
        gt_ids=[[], []], pred_ids=[[5], [5, 6]], similarity=[np.zeros((0, 1)), np.zeros((0, 2))]
    )
    seqs["empty_pred"] = empty_pred
    seqs["empty_gt"] = empty_gt
    ours = combine_results({k: evaluate_sequence(s) for k, s in seqs.items()})
    te_c = {k: clear.eval_sequence(s.to_trackeval()) for k, s in seqs.items()}
    te_i = {k: ident.eval_sequence(s.to_trackeval()) for k, s in seqs.items()}
    te_h = {k: hota.eval_sequence(s.to_trackeval()) for k, s in seqs.items()}
    _assert_same(ours.clear, clear.combine_sequences(te_c), CLEAR_KEYS)
    _assert_same(ours.identity, ident.combine_sequences(te_i), ID_KEYS)
    _assert_same(ours.hota, hota.combine_sequences(te_h), HOTA_KEYS)


@pytest.mark.parametrize("which", ["empty_pred", "empty_gt", "no_frames_overlap"])
def test_degenerate_sequences_match_trackeval(which: str) -> None:
    if which == "empty_pred":
        seq = sequence_from_frames(
            gt_ids=[[1, 2], [1]], pred_ids=[[], []], similarity=[np.zeros((2, 0)), np.zeros((1, 0))]
        )
    elif which == "empty_gt":
        seq = sequence_from_frames(
            gt_ids=[[], []], pred_ids=[[5], [5, 6]], similarity=[np.zeros((0, 1)), np.zeros((0, 2))]
        )
    else:
        seq = sequence_from_frames(
            gt_ids=[[1], []], pred_ids=[[], [4]], similarity=[np.zeros((1, 0)), np.zeros((0, 1))]
        )
    clear, ident, hota = _te()
    data = seq.to_trackeval()
    _assert_same(evaluate_clear(seq), clear.eval_sequence(data), CLEAR_KEYS)
    _assert_same(evaluate_identity(seq), ident.eval_sequence(data), ID_KEYS)
    _assert_same(evaluate_hota(seq), hota.eval_sequence(data), HOTA_KEYS)


def test_hand_computed_id_swap() -> None:
    """Two gt tracks over 4 frames; the tracker swaps their ids at frame 2 (TrackEval style)."""
    eye = np.eye(2)
    seq = sequence_from_frames(
        gt_ids=[[1, 2]] * 4,
        pred_ids=[[10, 20], [10, 20], [20, 10], [20, 10]],
        similarity=[eye * 0.8] * 4,
    )
    r = evaluate_sequence(seq)
    assert r.clear.tp == 8
    assert r.clear.idsw == 2
    assert r.clear.mota == pytest.approx(1 - 2 / 8, abs=1e-12)
    assert r.clear.motp == pytest.approx(0.8, abs=1e-12)
    assert r.clear.motal == pytest.approx((8 - np.log10(2)) / 8, abs=1e-12)
    # Each gt keeps one predicted id for 2 of its 4 frames.
    assert r.identity.idf1 == pytest.approx(2 * 4 / 16, abs=1e-12)
    # At α ≤ 0.8 each (gt, pred) pair has 2 matches of 4 + 4 detections: A = 2 / (4 + 4 - 2).
    low = HOTA_ALPHAS <= 0.8 + 1e-9
    np.testing.assert_allclose(r.hota.deta_a[low], 1.0)
    np.testing.assert_allclose(r.hota.assa_a[low], 2 / (4 + 4 - 2))
    np.testing.assert_allclose(r.hota.hota_a[low], np.sqrt(1 * 2 / 6))
    np.testing.assert_allclose(r.hota.hota_a[~low], 0.0)
    assert r.hota.hota == pytest.approx(np.sqrt(2 / 6) * 16 / 19, abs=1e-12)


def test_hand_computed_misses_and_false_positives() -> None:
    """One gt over 5 frames: tracked in frames 0, 1, 3 (a fragmentation), one FP at frame 4."""
    seq = sequence_from_frames(
        gt_ids=[[1]] * 5,
        pred_ids=[[7], [7], [], [7], [8]],
        similarity=[
            np.array([[0.9]]),
            np.array([[0.6]]),
            np.zeros((1, 0)),
            np.array([[0.7]]),
            np.array([[0.1]]),
        ],
    )
    r = evaluate_sequence(seq)
    assert (r.clear.tp, r.clear.fn, r.clear.fp, r.clear.idsw) == (3, 2, 1, 0)
    # Frame 2 has no predictions, so TrackEval does not break the track there: no fragmentation.
    assert r.clear.frag == 0
    assert r.clear.mota == pytest.approx((3 - 1) / 5, abs=1e-12)
    assert r.clear.motp == pytest.approx((0.9 + 0.6 + 0.7) / 3, abs=1e-12)
    assert (r.clear.mt, r.clear.pt, r.clear.ml) == (0, 1, 0)
    # 5 gt detections, 4 predicted; IDTP = 3 (gt 1 with id 7).
    assert r.identity.idf1 == pytest.approx(2 * 3 / (5 + 4), abs=1e-12)


def test_fragmentation_needs_an_active_gap() -> None:
    seq = sequence_from_frames(
        gt_ids=[[1, 2]] * 3,
        pred_ids=[[7, 9], [9], [7, 9]],
        similarity=[np.eye(2), np.array([[0.0], [1.0]]), np.eye(2)],
    )
    r = evaluate_clear(seq)
    assert r.frag == 1
    assert r.idsw == 0


def test_sequence_validation() -> None:
    with pytest.raises(MetricsError, match="shape"):
        SequenceData(
            gt_ids=(np.array([0]),), pred_ids=(np.array([0]),), similarity=(np.zeros((2, 1)),),
            num_gt_ids=1, num_pred_ids=1,
        )  # fmt: skip
    with pytest.raises(MetricsError, match="twice"):
        sequence_from_frames(gt_ids=[[1, 1]], pred_ids=[[2]], similarity=[np.zeros((2, 1))])


@pytest.mark.parametrize(
    ("gt", "pred", "message"),
    [
        # The first frame at fault is named, whichever check finds it (ids 0..1 valid).
        ([[0], [0, 0], [5]], [[0], [0], [0]], "frame 1: a ground-truth id occurs twice"),
        ([[0], [0], [5]], [[0], [0, 0], [0]], "frame 1: a predicted id occurs twice"),
        ([[0], [0], [-1]], [[0], [0], [0, 0]], "frame 2: gt id outside 0..1"),
        # Within one frame: gt range, predicted range, gt twice, predicted twice.
        ([[0, 0]], [[3]], "frame 0: predicted id outside 0..1"),
        ([[0, 0]], [[0, 0]], "frame 0: a ground-truth id occurs twice"),
        # An id out of range in one frame is not mistaken for a repeat in the one before.
        ([[1], [-1]], [[0], [0]], "frame 1: gt id outside 0..1"),
    ],
)
def test_sequence_validation_names_the_first_frame(
    gt: list[list[int]], pred: list[list[int]], message: str
) -> None:
    with pytest.raises(MetricsError) as info:
        SequenceData(
            gt_ids=tuple(np.array(g, dtype=np.int64) for g in gt),
            pred_ids=tuple(np.array(p, dtype=np.int64) for p in pred),
            similarity=tuple(np.zeros((len(g), len(p))) for g, p in zip(gt, pred, strict=True)),
            num_gt_ids=2,
            num_pred_ids=2,
        )
    assert str(info.value) == message


def _motmetrics_acc(seq: SequenceData) -> Any:
    mm = pytest.importorskip("motmetrics")
    acc = mm.MOTAccumulator(auto_id=True)
    for g, p, s in zip(seq.gt_ids, seq.pred_ids, seq.similarity, strict=True):
        dist = 1.0 - s
        dist[s < 0.5] = np.nan
        acc.update(g.tolist(), p.tolist(), dist)
    return mm


@pytest.mark.parametrize("seed", range(12))
def test_parity_with_motmetrics(seed: int) -> None:
    """py-motmetrics shares the Identity metrics exactly, and the detection counts wherever the
    per-frame matching is unambiguous. (In crowded frames its CLEAR matching, which keeps every
    still-valid earlier match before a min-distance assignment, can pick a different set than
    TrackEval's, which maximises 1000 x continuations + similarity; TrackEval is the reference.)
    """
    seq = _scenario(200 + seed)
    if seq.num_gt_dets == 0 or seq.num_pred_dets == 0:
        pytest.skip("motmetrics needs both sides")
    mm = pytest.importorskip("motmetrics")
    acc = mm.MOTAccumulator(auto_id=True)
    for g, p, s in zip(seq.gt_ids, seq.pred_ids, seq.similarity, strict=True):
        dist = 1.0 - s
        dist[s < 0.5] = np.nan
        acc.update(g.tolist(), p.tolist(), dist)
    names = ["idf1", "idp", "idr", "num_false_positives", "num_misses", "num_detections"]
    summary = mm.metrics.create().compute(acc, metrics=names, name="s")
    ours = evaluate_sequence(seq)
    assert ours.identity.idf1 == pytest.approx(float(summary["idf1"].iloc[0]), abs=TOL)
    assert ours.identity.idp == pytest.approx(float(summary["idp"].iloc[0]), abs=TOL)
    assert ours.identity.idr == pytest.approx(float(summary["idr"].iloc[0]), abs=TOL)
    if (200 + seed) % 3:  # not one of the crowded scenarios
        assert ours.clear.fp == int(summary["num_false_positives"].iloc[0])
        assert ours.clear.fn == int(summary["num_misses"].iloc[0])
        assert ours.clear.tp == int(summary["num_detections"].iloc[0])
