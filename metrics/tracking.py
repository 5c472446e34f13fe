"""Tracking metrics on id/similarity data: CLEAR MOT, Identity (IDF1) and HOTA.

The core sees, per frame, the ground-truth ids, the predicted ids and a similarity matrix
``(n_gt, n_pred)`` in 0..1, so it is independent of geometry (TrackEval's design). Ids must be
contiguous ``0..num_gt_ids-1`` / ``0..num_pred_ids-1`` and unique within a frame; use
:func:`sequence_from_frames` to relabel arbitrary ids.

The semantics follow TrackEval 1.3 (``trackeval.metrics.CLEAR/Identity/HOTA``) exactly: the
same thresholds, the same ``eps`` handling, the same Hungarian matrices, and the same rules for
combining sequences (counts are summed; HOTA's association scores are averaged weighted by
``HOTA_TP``; LocA weighted by ``HOTA_TP``). The implementation is vectorised: the per-frame loop
only runs the Hungarian algorithm on frames whose candidate matches conflict, and every α of
HOTA is counted at once from one set of matches.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from replay.lsap import linear_sum_assignment

__all__ = [
    "HOTA_ALPHAS",
    "ClearResult",
    "HotaResult",
    "IdentityResult",
    "SequenceData",
    "TrackingResult",
    "combine_results",
    "evaluate_clear",
    "evaluate_hota",
    "evaluate_identity",
    "evaluate_sequence",
    "sequence_from_frames",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

EPS = float(np.finfo("float").eps)
HOTA_ALPHAS: F64 = np.arange(0.05, 0.99, 0.05)
"""The 19 localisation thresholds α = 0.05 … 0.95 (exactly TrackEval's ``array_labels``)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SequenceData:
    """One sequence in the metric core's form.

    ``gt_ids[t]`` ``(G_t,) int64`` and ``pred_ids[t]`` ``(P_t,) int64`` are contiguous ids;
    ``similarity[t]`` is ``(G_t, P_t) float64``. ``num_gt_ids`` / ``num_pred_ids`` count the ids.
    """

    gt_ids: tuple[I64, ...]
    pred_ids: tuple[I64, ...]
    similarity: tuple[F64, ...]
    num_gt_ids: int
    num_pred_ids: int

    def __post_init__(self) -> None:
        n = len(self.gt_ids)
        if len(self.pred_ids) != n or len(self.similarity) != n:
            raise MetricsError(
                f"gt_ids, pred_ids and similarity must have one entry per frame "
                f"({n}, {len(self.pred_ids)}, {len(self.similarity)})"
            )
        for t, (g, p, s) in enumerate(
            zip(self.gt_ids, self.pred_ids, self.similarity, strict=True)
        ):
            if s.shape != (g.shape[0], p.shape[0]):
                expected = (g.shape[0], p.shape[0])
                raise MetricsError(f"frame {t}: similarity shape {s.shape}, expected {expected}")
        # The id checks on all frames at once; the first frame at fault is named, and within a
        # frame the checks keep their order (gt range, predicted range, gt twice, predicted twice).
        gt_out, gt_twice = _id_faults(self.gt_ids, self.num_gt_ids)
        pr_out, pr_twice = _id_faults(self.pred_ids, self.num_pred_ids)
        faults = [
            (gt_out, f"gt id outside 0..{self.num_gt_ids - 1}"),
            (pr_out, f"predicted id outside 0..{self.num_pred_ids - 1}"),
            (gt_twice, "a ground-truth id occurs twice"),
            (pr_twice, "a predicted id occurs twice"),
        ]
        first = min((f for f, _ in faults), default=n)
        if first < n:
            reason = next(r for f, r in faults if f == first)
            raise MetricsError(f"frame {first}: {reason}")

    @property
    def num_frames(self) -> int:
        return len(self.gt_ids)

    @property
    def num_gt_dets(self) -> int:
        return int(sum(g.shape[0] for g in self.gt_ids))

    @property
    def num_pred_dets(self) -> int:
        return int(sum(p.shape[0] for p in self.pred_ids))

    def to_trackeval(self) -> dict[str, object]:
        """The same data as TrackEval's metric ``data`` dict (for parity checks)."""
        return {
            "num_gt_ids": self.num_gt_ids,
            "num_tracker_ids": self.num_pred_ids,
            "gt_ids": list(self.gt_ids),
            "tracker_ids": list(self.pred_ids),
            "similarity_scores": list(self.similarity),
            "num_timesteps": self.num_frames,
            "num_gt_dets": self.num_gt_dets,
            "num_tracker_dets": self.num_pred_dets,
        }

    def select_frames(self, frames: Sequence[int] | I64) -> SequenceData:
        """The sequence made of the given frames, in the given order (ids are kept)."""
        idx = [int(i) for i in frames]
        return SequenceData(
            gt_ids=tuple(self.gt_ids[i] for i in idx),
            pred_ids=tuple(self.pred_ids[i] for i in idx),
            similarity=tuple(self.similarity[i] for i in idx),
            num_gt_ids=self.num_gt_ids,
            num_pred_ids=self.num_pred_ids,
        )


def _id_faults(ids: tuple[I64, ...], num_ids: int) -> tuple[int, int]:
    """The first frame with an id outside ``0..num_ids - 1`` and the first with an id twice
    (``len(ids)`` where there is none)."""
    n = len(ids)
    counts = np.fromiter((a.shape[0] for a in ids), np.int64, n)
    if not counts.any():
        return n, n
    flat = np.concatenate(ids)
    frame = np.repeat(np.arange(n, dtype=np.int64), counts)
    out = np.flatnonzero((flat < 0) | (flat >= num_ids))
    order = np.lexsort((flat, frame))
    f, v = frame[order], flat[order]
    twice = np.flatnonzero((f[1:] == f[:-1]) & (v[1:] == v[:-1]))
    return (int(frame[out[0]]) if out.size else n), (int(f[twice[0]]) if twice.size else n)


def sequence_from_frames(
    *,
    gt_ids: Sequence[npt.ArrayLike],
    pred_ids: Sequence[npt.ArrayLike],
    similarity: Sequence[npt.ArrayLike],
) -> SequenceData:
    """Build a :class:`SequenceData` from arbitrary (possibly sparse or negative) ids.

    Ids are relabelled to ``0..n-1`` in sorted order of the ids that occur, as TrackEval does.
    """
    g_list = [np.asarray(g, dtype=np.int64).reshape(-1) for g in gt_ids]
    p_list = [np.asarray(p, dtype=np.int64).reshape(-1) for p in pred_ids]
    s_list = [
        np.asarray(s, dtype=np.float64).reshape(g.shape[0], p.shape[0])
        for s, g, p in zip(similarity, g_list, p_list, strict=True)
    ]
    g_unique = np.unique(np.concatenate(g_list)) if g_list else np.zeros(0, np.int64)
    p_unique = np.unique(np.concatenate(p_list)) if p_list else np.zeros(0, np.int64)
    return SequenceData(
        gt_ids=tuple(np.searchsorted(g_unique, g).astype(np.int64) for g in g_list),
        pred_ids=tuple(np.searchsorted(p_unique, p).astype(np.int64) for p in p_list),
        similarity=tuple(s_list),
        num_gt_ids=int(g_unique.size),
        num_pred_ids=int(p_unique.size),
    )


# ---------------------------------------------------------------------------------------------
# Flat view: every similarity entry of every frame in one array.


@dataclass(frozen=True, slots=True)
class _Flat:
    frame: I64  # (E,) frame of each entry
    gt: I64  # (E,) gt id
    pred: I64  # (E,) predicted id
    row: I64  # (E,) global row index (gt detection index over the sequence)
    col: I64  # (E,) global column index (predicted detection index over the sequence)
    sim: F64  # (E,)
    gt_all: I64  # (N_gt,) ids of all gt detections
    pred_all: I64  # (N_pred,) ids of all predicted detections
    gt_frame: I64  # (N_gt,) frame of each gt detection
    pred_frame: I64
    n_gt_t: I64  # (T,) gt detections per frame
    n_pred_t: I64


def _flatten(seq: SequenceData) -> _Flat:
    """The positive similarity entries of every frame (zeros never change any metric)."""
    n_gt_t = np.fromiter((g.shape[0] for g in seq.gt_ids), np.int64, seq.num_frames)
    n_pred_t = np.fromiter((p.shape[0] for p in seq.pred_ids), np.int64, seq.num_frames)
    frames = np.arange(seq.num_frames, dtype=np.int64)
    gt_all = np.concatenate([*seq.gt_ids, np.zeros(0, np.int64)]).astype(np.int64)
    pred_all = np.concatenate([*seq.pred_ids, np.zeros(0, np.int64)]).astype(np.int64)
    sim_all = np.concatenate([s.reshape(-1) for s in seq.similarity] + [np.zeros(0)]).astype(
        np.float64
    )
    nz = np.flatnonzero(sim_all > 0)
    sizes = n_gt_t * n_pred_t
    ends = np.cumsum(sizes)
    frame = np.searchsorted(ends, nz, side="right").astype(np.int64)
    local = nz - (ends - sizes)[frame]
    n_p = n_pred_t[frame]
    row = (np.cumsum(n_gt_t) - n_gt_t)[frame] + local // n_p
    col = (np.cumsum(n_pred_t) - n_pred_t)[frame] + local % n_p
    return _Flat(
        frame=frame,
        gt=gt_all[row],
        pred=pred_all[col],
        row=row,
        col=col,
        sim=sim_all[nz],
        gt_all=gt_all,
        pred_all=pred_all,
        gt_frame=np.repeat(frames, n_gt_t),
        pred_frame=np.repeat(frames, n_pred_t),
        n_gt_t=n_gt_t,
        n_pred_t=n_pred_t,
    )


def _conflict_frames(
    flat: _Flat, mask: npt.NDArray[np.bool_], num_frames: int
) -> npt.NDArray[np.bool_]:
    """Frames where some gt or predicted detection has more than one candidate entry."""
    rows = flat.row[mask]
    cols = flat.col[mask]
    row_count = np.bincount(rows, minlength=flat.gt_all.size)
    col_count = np.bincount(cols, minlength=flat.pred_all.size)
    bad = np.zeros(num_frames, dtype=bool)
    bad[flat.gt_frame[row_count > 1]] = True
    bad[flat.pred_frame[col_count > 1]] = True
    return bad


# ---------------------------------------------------------------------------------------------
# CLEAR MOT


@dataclass(frozen=True, slots=True, kw_only=True)
class ClearResult:
    """CLEAR MOT counts and scores (TrackEval's ``CLEAR`` fields; ratios are fractions)."""

    tp: int
    fn: int
    fp: int
    idsw: int
    mt: int
    pt: int
    ml: int
    frag: int
    frames: int
    motp_sum: float
    mota: float
    motp: float
    moda: float
    motal: float
    smota: float
    recall: float
    precision: float
    f1: float
    mtr: float
    ptr: float
    mlr: float
    fp_per_frame: float

    @classmethod
    def from_counts(
        cls,
        *,
        tp: int,
        fn: int,
        fp: int,
        idsw: int,
        mt: int,
        pt: int,
        ml: int,
        frag: int,
        frames: int,
        motp_sum: float,
    ) -> ClearResult:
        n_ids = max(1.0, mt + pt + ml)
        n_gt = max(1.0, tp + fn)
        log_idsw = float(np.log10(idsw)) if idsw > 0 else float(idsw)
        return cls(
            tp=tp, fn=fn, fp=fp, idsw=idsw, mt=mt, pt=pt, ml=ml, frag=frag, frames=frames,
            motp_sum=motp_sum,
            mota=(tp - fp - idsw) / n_gt,
            motp=motp_sum / max(1.0, tp),
            moda=(tp - fp) / n_gt,
            motal=(tp - fp - log_idsw) / n_gt,
            smota=(motp_sum - fp - idsw) / n_gt,
            recall=tp / n_gt,
            precision=tp / max(1.0, tp + fp),
            f1=tp / max(1.0, tp + 0.5 * fn + 0.5 * fp),
            mtr=mt / n_ids,
            ptr=pt / n_ids,
            mlr=ml / n_ids,
            fp_per_frame=fp / max(1.0, frames),
        )  # fmt: skip

    @classmethod
    def combine(cls, results: Iterable[ClearResult]) -> ClearResult:
        """Sum the counts and recompute the scores (TrackEval's ``combine_sequences``)."""
        items = list(results)
        return cls.from_counts(
            tp=sum(r.tp for r in items),
            fn=sum(r.fn for r in items),
            fp=sum(r.fp for r in items),
            idsw=sum(r.idsw for r in items),
            mt=sum(r.mt for r in items),
            pt=sum(r.pt for r in items),
            ml=sum(r.ml for r in items),
            frag=sum(r.frag for r in items),
            frames=sum(r.frames for r in items),
            motp_sum=float(sum(r.motp_sum for r in items)),
        )

    @classmethod
    def _degenerate(cls, *, fn: int, fp: int, ml: int) -> ClearResult:
        # TrackEval returns early for an empty tracker or empty ground truth: every score 0
        # except MLR = 1 (and no frame count).
        zero: dict[str, float] = {f.name: 0 for f in fields(cls)}
        zero.update(fn=fn, fp=fp, ml=ml, mlr=1.0, motp_sum=0.0)
        return cls(**zero)  # type: ignore[arg-type]


def _lsa_max(score: F64) -> tuple[I64, I64]:
    rows, cols = linear_sum_assignment(-score)
    return rows.astype(np.int64), cols.astype(np.int64)


def _check_threshold(threshold: float) -> None:
    if not EPS < threshold <= 1.0:
        raise MetricsError(f"similarity threshold must be in (0, 1], got {threshold}")


def evaluate_clear(seq: SequenceData, *, threshold: float = 0.5) -> ClearResult:
    """CLEAR MOT of one sequence (TrackEval ``CLEAR.eval_sequence``)."""
    _check_threshold(threshold)
    if seq.num_pred_dets == 0:
        return ClearResult._degenerate(fn=seq.num_gt_dets, fp=0, ml=seq.num_gt_ids)
    if seq.num_gt_dets == 0:
        return ClearResult._degenerate(fn=0, fp=seq.num_pred_dets, ml=0)
    return _clear(seq, _flatten(seq), threshold)


def _clear(seq: SequenceData, flat: _Flat, threshold: float) -> ClearResult:
    n_frames = seq.num_frames
    cand = flat.sim >= threshold - EPS
    conflict = _conflict_frames(flat, cand, n_frames)
    # Frames with both gt and predictions: the only ones that carry "previous timestep" state.
    active = (flat.n_gt_t > 0) & (flat.n_pred_t > 0)
    active_index = np.cumsum(active) - 1
    prev_active = np.full(n_frames, -1, dtype=np.int64)
    active_frames = np.flatnonzero(active)
    prev_active[active_frames[1:]] = active_frames[:-1]

    # Conflict-free frames: every candidate is matched (the optimum is unique).
    easy = cand & ~conflict[flat.frame]
    m_frame = [flat.frame[easy]]
    m_gt = [flat.gt[easy]]
    m_pred = [flat.pred[easy]]
    m_sim = [flat.sim[easy]]

    hard_frames = np.flatnonzero(conflict)
    if hard_frames.size:
        # Matches of each frame, to look up the previous active frame's assignment.
        frame_matches: dict[int, tuple[I64, I64]] = {}
        easy_frames_needed = set((prev_active[hard_frames]).tolist()) - {-1}
        if easy_frames_needed:
            ef = m_frame[0]
            order = np.argsort(ef, kind="stable")
            ef_sorted = ef[order]
            for f in easy_frames_needed:
                lo, hi = np.searchsorted(ef_sorted, [f, f + 1])
                sel = order[lo:hi]
                frame_matches[f] = (m_gt[0][sel], m_pred[0][sel])
        prev_tid = np.full(seq.num_gt_ids, np.nan)
        h_frame, h_gt, h_pred, h_sim = [], [], [], []
        for t in hard_frames.tolist():
            gt_t = seq.gt_ids[t]
            pred_t = seq.pred_ids[t]
            sim = seq.similarity[t]
            prev_tid[:] = np.nan
            pf = int(prev_active[t])
            if pf >= 0 and pf in frame_matches:
                g_prev, p_prev = frame_matches[pf]
                prev_tid[g_prev] = p_prev
            score = pred_t[np.newaxis, :] == prev_tid[gt_t[:, np.newaxis]]
            score = 1000 * score + sim
            score[sim < threshold - EPS] = 0
            rows, cols = _lsa_max(score)
            ok = score[rows, cols] > 0 + EPS
            rows, cols = rows[ok], cols[ok]
            frame_matches[t] = (gt_t[rows], pred_t[cols])
            h_frame.append(np.full(rows.size, t, dtype=np.int64))
            h_gt.append(gt_t[rows])
            h_pred.append(pred_t[cols])
            h_sim.append(sim[rows, cols])
        m_frame += h_frame
        m_gt += h_gt
        m_pred += h_pred
        m_sim += h_sim

    frame_m = np.concatenate(m_frame)
    gt_m = np.concatenate(m_gt)
    pred_m = np.concatenate(m_pred)
    sim_m = np.concatenate(m_sim)
    order = np.lexsort((frame_m, gt_m))
    frame_m, gt_m, pred_m = frame_m[order], gt_m[order], pred_m[order]
    same_gt = gt_m[1:] == gt_m[:-1]
    idsw = int(np.count_nonzero(same_gt & (pred_m[1:] != pred_m[:-1])))
    act = active_index[frame_m]
    new_run = np.ones(gt_m.size, dtype=bool)
    new_run[1:] = ~(same_gt & (act[1:] == act[:-1] + 1))
    runs = np.bincount(gt_m[new_run], minlength=seq.num_gt_ids)
    frag = int(np.sum(runs[runs > 0] - 1))

    gt_count = np.bincount(flat.gt_all, minlength=seq.num_gt_ids)
    matched_count = np.bincount(gt_m, minlength=seq.num_gt_ids)
    present = gt_count > 0
    ratio = matched_count[present] / gt_count[present]
    mt = int(np.sum(ratio > 0.8))
    pt = int(np.sum(ratio >= 0.2)) - mt
    tp = int(gt_m.size)
    return ClearResult.from_counts(
        tp=tp,
        fn=seq.num_gt_dets - tp,
        fp=seq.num_pred_dets - tp,
        idsw=idsw,
        mt=mt,
        pt=pt,
        ml=seq.num_gt_ids - mt - pt,
        frag=frag,
        frames=n_frames,
        motp_sum=float(np.sum(sim_m)),
    )


# ---------------------------------------------------------------------------------------------
# Identity


@dataclass(frozen=True, slots=True, kw_only=True)
class IdentityResult:
    """IDF1 / IDP / IDR from the global min-cost id assignment (TrackEval's ``Identity``)."""

    idtp: int
    idfn: int
    idfp: int
    idf1: float
    idp: float
    idr: float

    @classmethod
    def from_counts(cls, *, idtp: int, idfn: int, idfp: int) -> IdentityResult:
        return cls(
            idtp=idtp,
            idfn=idfn,
            idfp=idfp,
            idr=idtp / max(1.0, idtp + idfn),
            idp=idtp / max(1.0, idtp + idfp),
            idf1=idtp / max(1.0, idtp + 0.5 * idfp + 0.5 * idfn),
        )

    @classmethod
    def combine(cls, results: Iterable[IdentityResult]) -> IdentityResult:
        items = list(results)
        return cls.from_counts(
            idtp=sum(r.idtp for r in items),
            idfn=sum(r.idfn for r in items),
            idfp=sum(r.idfp for r in items),
        )


def evaluate_identity(seq: SequenceData, *, threshold: float = 0.5) -> IdentityResult:
    """Identity metrics of one sequence (TrackEval ``Identity.eval_sequence``).

    TrackEval's ``(G+P) x (G+P)`` cost matrix has total cost ``ΣG + ΣP - 2 Σ matches``, so the
    same optimum comes from the max-weight assignment on the ``G x P`` match counts.
    """
    _check_threshold(threshold)
    n_gt, n_pred = seq.num_gt_dets, seq.num_pred_dets
    if n_pred == 0:
        return IdentityResult(idtp=0, idfn=n_gt, idfp=0, idf1=0.0, idp=0.0, idr=0.0)
    if n_gt == 0:
        return IdentityResult(idtp=0, idfn=0, idfp=n_pred, idf1=0.0, idp=0.0, idr=0.0)
    return _identity(seq, _flatten(seq), threshold)


def _identity(seq: SequenceData, flat: _Flat, threshold: float) -> IdentityResult:
    n_gt, n_pred = seq.num_gt_dets, seq.num_pred_dets
    m = flat.sim >= threshold
    counts = np.bincount(
        flat.gt[m] * seq.num_pred_ids + flat.pred[m], minlength=seq.num_gt_ids * seq.num_pred_ids
    ).reshape(seq.num_gt_ids, seq.num_pred_ids)
    rows, cols = _lsa_max(counts.astype(np.float64))
    idtp = int(counts[rows, cols].sum())
    return IdentityResult.from_counts(idtp=idtp, idfn=n_gt - idtp, idfp=n_pred - idtp)


# ---------------------------------------------------------------------------------------------
# HOTA


@dataclass(frozen=True, slots=True, kw_only=True)
class HotaResult:
    """HOTA per α (arrays ``(19,)`` over :data:`HOTA_ALPHAS`); scalar properties average them."""

    tp: F64
    fn: F64
    fp: F64
    hota_a: F64
    deta_a: F64
    assa_a: F64
    loca_a: F64
    detre_a: F64
    detpr_a: F64
    assre_a: F64
    asspr_a: F64
    owta_a: F64

    @property
    def hota(self) -> float:
        return float(np.mean(self.hota_a))

    @property
    def deta(self) -> float:
        return float(np.mean(self.deta_a))

    @property
    def assa(self) -> float:
        return float(np.mean(self.assa_a))

    @property
    def loca(self) -> float:
        return float(np.mean(self.loca_a))

    @property
    def detre(self) -> float:
        return float(np.mean(self.detre_a))

    @property
    def detpr(self) -> float:
        return float(np.mean(self.detpr_a))

    @property
    def assre(self) -> float:
        return float(np.mean(self.assre_a))

    @property
    def asspr(self) -> float:
        return float(np.mean(self.asspr_a))

    @property
    def owta(self) -> float:
        return float(np.mean(self.owta_a))

    @property
    def hota0(self) -> float:
        return float(self.hota_a[0])

    @property
    def loca0(self) -> float:
        return float(self.loca_a[0])

    @classmethod
    def from_parts(
        cls, *, tp: F64, fn: F64, fp: F64, assa: F64, assre: F64, asspr: F64, loca: F64
    ) -> HotaResult:
        detre = tp / np.maximum(1, tp + fn)
        detpr = tp / np.maximum(1, tp + fp)
        deta = tp / np.maximum(1, tp + fn + fp)
        return cls(
            tp=tp, fn=fn, fp=fp,
            hota_a=np.sqrt(deta * assa), deta_a=deta, assa_a=assa, loca_a=loca,
            detre_a=detre, detpr_a=detpr, assre_a=assre, asspr_a=asspr,
            owta_a=np.sqrt(detre * assa),
        )  # fmt: skip

    @classmethod
    def combine(cls, results: Iterable[HotaResult]) -> HotaResult:
        """TrackEval's HOTA ``combine_sequences``: sums, TP-weighted AssA/AssRe/AssPr/LocA."""
        items = list(results)
        if not items:
            raise MetricsError("no results to combine")
        tp = sum((r.tp for r in items), np.zeros(HOTA_ALPHAS.size))
        fn = sum((r.fn for r in items), np.zeros(HOTA_ALPHAS.size))
        fp = sum((r.fp for r in items), np.zeros(HOTA_ALPHAS.size))

        def weighted(name: str) -> F64:
            total = sum((getattr(r, name) * r.tp for r in items), np.zeros(HOTA_ALPHAS.size))
            return np.asarray(total / np.maximum(1.0, tp), dtype=np.float64)

        loca_sum = sum((r.loca_a * r.tp for r in items), np.zeros(HOTA_ALPHAS.size))
        loca = np.maximum(1e-10, loca_sum) / np.maximum(1e-10, tp)
        return cls.from_parts(
            tp=tp, fn=fn, fp=fp, assa=weighted("assa_a"), assre=weighted("assre_a"),
            asspr=weighted("asspr_a"), loca=loca,
        )  # fmt: skip


def evaluate_hota(seq: SequenceData) -> HotaResult:
    """HOTA of one sequence for all α at once (TrackEval ``HOTA.eval_sequence``)."""
    n_a = HOTA_ALPHAS.size
    zeros = np.zeros(n_a)
    ones = np.ones(n_a)
    if seq.num_pred_dets == 0 or seq.num_gt_dets == 0:
        return HotaResult.from_parts(
            tp=zeros.copy(), fn=ones * seq.num_gt_dets if seq.num_pred_dets == 0 else zeros.copy(),
            fp=ones * seq.num_pred_dets if seq.num_pred_dets else zeros.copy(),
            assa=zeros.copy(), assre=zeros.copy(), asspr=zeros.copy(), loca=ones.copy(),
        )  # fmt: skip
    return _hota(seq, _flatten(seq))


def _hota(seq: SequenceData, flat: _Flat) -> HotaResult:
    n_a = HOTA_ALPHAS.size
    n_g, n_p = seq.num_gt_ids, seq.num_pred_ids
    # Global alignment: per-frame Jaccard-normalised similarity summed per id pair.
    row_sum = np.bincount(flat.row, weights=flat.sim, minlength=flat.gt_all.size)
    col_sum = np.bincount(flat.col, weights=flat.sim, minlength=flat.pred_all.size)
    denom = col_sum[flat.col] + row_sum[flat.row] - flat.sim
    sim_iou = np.zeros_like(flat.sim)
    ok = denom > 0 + EPS
    sim_iou[ok] = flat.sim[ok] / denom[ok]
    pair = flat.gt * n_p + flat.pred
    potential = np.bincount(pair, weights=sim_iou, minlength=n_g * n_p).reshape(n_g, n_p)
    gt_count = np.bincount(flat.gt_all, minlength=n_g).astype(np.float64)[:, np.newaxis]
    pred_count = np.bincount(flat.pred_all, minlength=n_p).astype(np.float64)[np.newaxis, :]
    alignment = potential / (gt_count + pred_count - potential)

    score = alignment.reshape(-1)[pair] * flat.sim
    positive = score > 0
    conflict = _conflict_frames(flat, positive, seq.num_frames)
    easy = positive & ~conflict[flat.frame]
    m_gt = [flat.gt[easy]]
    m_pred = [flat.pred[easy]]
    m_sim = [flat.sim[easy]]
    for t in np.flatnonzero(conflict).tolist():
        gt_t = seq.gt_ids[t]
        pred_t = seq.pred_ids[t]
        sim = seq.similarity[t]
        score_t = alignment[gt_t[:, np.newaxis], pred_t[np.newaxis, :]] * sim
        rows, cols = _lsa_max(score_t)
        m_gt.append(gt_t[rows])
        m_pred.append(pred_t[cols])
        m_sim.append(sim[rows, cols])
    gt_m = np.concatenate(m_gt)
    pred_m = np.concatenate(m_pred)
    sim_m = np.concatenate(m_sim)

    # Number of α each match passes (sim >= α - eps), then per-α counts by reverse cumsum.
    passes = np.searchsorted(HOTA_ALPHAS - EPS, sim_m, side="right")
    ok = passes > 0
    level = passes[ok] - 1
    tp = np.bincount(level, minlength=n_a)[::-1].cumsum()[::-1].astype(np.float64)
    loca_sum = np.bincount(level, weights=sim_m[ok], minlength=n_a)[::-1].cumsum()[::-1]
    fn = seq.num_gt_dets - tp
    fp = seq.num_pred_dets - tp
    uniq, inverse = np.unique(gt_m[ok] * n_p + pred_m[ok], return_inverse=True)
    per_pair = np.bincount(inverse * n_a + level, minlength=uniq.size * n_a).reshape(uniq.size, n_a)
    cnt = per_pair[:, ::-1].cumsum(axis=1)[:, ::-1].astype(np.float64)  # (U, A) matches per α
    g = gt_count.reshape(-1)[uniq // n_p][:, np.newaxis]
    p = pred_count.reshape(-1)[uniq % n_p][:, np.newaxis]
    denom_tp = np.maximum(1.0, tp)
    assa = np.sum(cnt * (cnt / np.maximum(1, g + p - cnt)), axis=0) / denom_tp
    assre = np.sum(cnt * (cnt / np.maximum(1, g)), axis=0) / denom_tp
    asspr = np.sum(cnt * (cnt / np.maximum(1, p)), axis=0) / denom_tp
    loca = np.maximum(1e-10, loca_sum) / np.maximum(1e-10, tp)
    return HotaResult.from_parts(
        tp=tp, fn=fn, fp=fp, assa=assa, assre=assre, asspr=asspr, loca=loca
    )


# ---------------------------------------------------------------------------------------------
# All three together


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackingResult:
    """CLEAR + Identity + HOTA of one sequence (or of a combination of sequences)."""

    clear: ClearResult
    identity: IdentityResult
    hota: HotaResult
    num_gt_ids: int

    def summary(self) -> dict[str, float | int]:
        """Plain keys: fractions in 0..1, counts as ints (the ``--json`` form)."""
        c, i, h = self.clear, self.identity, self.hota
        return {
            "HOTA": h.hota, "DetA": h.deta, "AssA": h.assa, "LocA": h.loca,
            "DetRe": h.detre, "DetPr": h.detpr, "AssRe": h.assre, "AssPr": h.asspr,
            "OWTA": h.owta, "HOTA(0)": h.hota0, "LocA(0)": h.loca0,
            "MOTA": c.mota, "MOTP": c.motp, "MODA": c.moda, "MOTAL": c.motal, "sMOTA": c.smota,
            "Rcll": c.recall, "Prcn": c.precision, "CLR_F1": c.f1, "FP_per_frame": c.fp_per_frame,
            "MTR": c.mtr, "PTR": c.ptr, "MLR": c.mlr,
            "GT": self.num_gt_ids, "MT": c.mt, "PT": c.pt, "ML": c.ml,
            "TP": c.tp, "FP": c.fp, "FN": c.fn, "IDSW": c.idsw, "Frag": c.frag,
            "Frames": c.frames,
            "IDF1": i.idf1, "IDP": i.idp, "IDR": i.idr,
            "IDTP": i.idtp, "IDFP": i.idfp, "IDFN": i.idfn,
        }  # fmt: skip

    def curves(self) -> dict[str, list[float]]:
        """HOTA's per-α curves (``alpha`` first)."""
        h = self.hota
        return {
            "alpha": HOTA_ALPHAS.tolist(),
            "HOTA": h.hota_a.tolist(), "DetA": h.deta_a.tolist(), "AssA": h.assa_a.tolist(),
            "LocA": h.loca_a.tolist(), "DetRe": h.detre_a.tolist(), "DetPr": h.detpr_a.tolist(),
            "AssRe": h.assre_a.tolist(), "AssPr": h.asspr_a.tolist(),
        }  # fmt: skip


def evaluate_sequence(seq: SequenceData, *, threshold: float = 0.5) -> TrackingResult:
    """CLEAR (at ``threshold``), Identity (at ``threshold``) and HOTA (all α) of one sequence."""
    if seq.num_gt_dets == 0 or seq.num_pred_dets == 0:
        return TrackingResult(
            clear=evaluate_clear(seq, threshold=threshold),
            identity=evaluate_identity(seq, threshold=threshold),
            hota=evaluate_hota(seq),
            num_gt_ids=seq.num_gt_ids,
        )
    _check_threshold(threshold)
    flat = _flatten(seq)
    return TrackingResult(
        clear=_clear(seq, flat, threshold),
        identity=_identity(seq, flat, threshold),
        hota=_hota(seq, flat),
        num_gt_ids=seq.num_gt_ids,
    )


def combine_results(
    results: Mapping[str, TrackingResult] | Sequence[TrackingResult],
) -> TrackingResult:
    """Combine sequences into a dataset result as TrackEval does (sums, HOTA's own rule)."""
    items = list(results.values()) if isinstance(results, Mapping) else list(results)
    if not items:
        raise MetricsError("no sequence results to combine")
    return TrackingResult(
        clear=ClearResult.combine(r.clear for r in items),
        identity=IdentityResult.combine(r.identity for r in items),
        hota=HotaResult.combine(r.hota for r in items),
        num_gt_ids=sum(r.num_gt_ids for r in items),
    )
