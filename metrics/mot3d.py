"""The 3D-MOT measures AB3DMOT reports — sAMOTA, AMOTA, AMOTP — and the KITTI CLEAR counts they
are built from, as AB3DMOT's KITTI evaluation script computes them
(``scripts/KITTI/evaluate.py``: ``trackingEvaluation.compute3rdPartyMetrics``,
``getThresholds``, ``stat.output``). Pure functions on parsed label files.

Per class (``car`` with ``van`` as its neighbour, ``pedestrian`` with ``person_sitting``,
``cyclist``): ground truth and tracks of the class (and its neighbour) are matched per frame by
the Hungarian algorithm on ``1 - IoU`` (3D IoU, threshold 0.25; or 2D IoU, 0.5); unmatched
tracks lower than ``min_height`` (25 px), of the neighbour class, or more than half inside a
DontCare region are ignored, and so are ground-truth objects occluded above ``max_occlusion``
(2), truncated above ``max_truncation`` (0) or of the neighbour class. Each track's score is the
mean of its scores over the sequence. ID switches and fragmentations come from the ground-truth
trajectories with ignored frames skipped.

sAMOTA/AMOTA/AMOTP: the true positives' scores give up to 40 score thresholds at recalls
``1/40, 2/40, …`` (41 recall points less the first); at each, tracks whose mean score is below
it are dropped and ``MOTA``, ``MOTP`` and ``sMOTA_r = clip(1 − (FN + FP + IDS − (1 − r)·GT) /
(r·GT), 0, 1)`` computed; the three are summed over the thresholds and divided by 40 (recall
points a tracker never reaches count as 0).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from metrics.kitti import CLASS_IDS, KittiLabels, boxes_z_up, read_kitti_labels
from metrics.similarity import iou_3d
from replay.lsap import linear_sum_assignment

__all__ = [
    "NUM_SAMPLE_POINTS",
    "ClearKitti",
    "Mot3dResult",
    "Mot3dSequence",
    "ScriptState",
    "clear_kitti",
    "clear_kitti_split",
    "evaluate_3dmot",
    "evaluate_3dmot_files",
    "evaluate_3dmot_split",
    "recall_thresholds",
    "script_num_frames",
]

F64 = npt.NDArray[np.float64]
NUM_SAMPLE_POINTS = 41
MAX_COST = 1e9
NEIGHBOURS = {"car": "van", "pedestrian": "person_sitting"}


@dataclass(frozen=True, slots=True, kw_only=True)
class ClearKitti:
    """The script's CLEAR figures at one score threshold (fractions, counts)."""

    mota: float
    motp: float
    smota: float
    moda: float
    recall: float
    precision: float
    tp: int
    fp: int
    fn: int
    id_switches: int
    fragments: int
    mt: float
    ml: float
    n_gt: int
    scores: tuple[float, ...]
    """Mean scores of the tracks of every true positive (for the recall thresholds)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Mot3dResult:
    """sAMOTA, AMOTA, AMOTP (fractions) and the best single-threshold MOTA of one class."""

    samota: float
    amota: float
    amotp: float
    best: ClearKitti
    """The figures at the threshold of the best MOTA (the script's "best results with single
    threshold"; every track when no threshold beats a MOTA of 0)."""
    best_threshold: float
    all_tracks: ClearKitti
    """The figures with every track kept (threshold −10000)."""
    thresholds: tuple[float, ...]
    recalls: tuple[float, ...]
    curve: tuple[tuple[float, float, float, float], ...] = ()
    """``(recall, sMOTA, MOTA, MOTP)`` at each threshold (the script's recall curves)."""


@dataclass(frozen=True, slots=True)
class _Frame:
    gt: KittiLabels
    dc: KittiLabels
    trk: KittiLabels
    sim: F64
    """``(G, T)`` similarity of the frame's ground truth and every track (any threshold keeps a
    subset of the columns)."""
    in_dontcare: npt.NDArray[np.bool_]
    """``(T,)`` tracks more than half inside a DontCare region (2D intersection over area)."""
    assignments: dict[bytes, list[tuple[int, int]]] = field(default_factory=dict)
    """The Hungarian pairs per subset of kept tracks (the same subset, the same pairs)."""


def _similarity(gt: KittiLabels, trk: KittiLabels, iou3d: bool) -> F64:
    if iou3d:
        return iou_3d(boxes_z_up(gt), boxes_z_up(trk)) if gt.ids.size and trk.ids.size else (
            np.zeros((gt.ids.size, trk.ids.size)))
    return _overlap(gt.bbox_xyxy, trk.bbox_xyxy, union=True)


def _overlap(a: F64, b: F64, *, union: bool) -> F64:
    """The script's ``boxoverlap``: IoU, or (``union=False``) intersection over ``a``'s area;
    0 where the intersection has no width or height."""
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - x1
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - y1
    inter = np.where((w > 0) & (h > 0), w * h, 0.0)
    area_a = ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]))[:, None]
    area_b = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))[None, :]
    denom = area_a + area_b - inter if union else np.broadcast_to(area_a, inter.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.where(inter > 0, inter / denom, 0.0), dtype=np.float64)


def _frames(gt: KittiLabels, trk: KittiLabels, cls: str, num_frames: int, iou3d: bool = True
            ) -> list[_Frame]:
    dontcare = CLASS_IDS["dontcare"]
    loaded = (cls, *((NEIGHBOURS[cls],) if cls in NEIGHBOURS else ()), "dontcare")
    out = []

    def keep(t: KittiLabels) -> KittiLabels:
        # the script's loader: a row is read when one of the names is part of its type name
        # (so KITTI's "Person" rows, neither "pedestrian" nor "person_sitting", are not read)
        names = np.unique(t.type_names)
        read = [n for n in names.tolist() if any(w in n.lower() for w in loaded)]
        ok = np.isin(t.type_names, read) & ((t.ids != -1) | (t.classes == dontcare))
        return t.rows(ok)

    g, r = keep(gt), keep(trk)
    for f in range(num_frames):
        gf = g.rows(g.frame == f)
        g_f = gf.rows(gf.classes != dontcare)
        t_f = r.rows((r.frame == f) & (r.classes != dontcare))
        sim = _similarity(g_f, t_f, iou3d) if g_f.ids.size and t_f.ids.size else np.zeros(
            (g_f.ids.size, t_f.ids.size))
        dc = gf.rows(gf.classes == dontcare)
        in_dc = (np.any(_overlap(t_f.bbox_xyxy, dc.bbox_xyxy, union=False) > 0.5, axis=1)
                 if dc.ids.size and t_f.ids.size else np.zeros(t_f.ids.size, bool))
        out.append(_Frame(gt=g_f, dc=dc, trk=t_f, sim=sim, in_dontcare=in_dc))
    return out


@dataclass(slots=True)
class ScriptState:
    """What AB3DMOT's script carries from one ``compute3rdPartyMetrics`` call to the next on
    its loaded track objects: the ``valid`` flags (set when a track object is matched, never
    reset — a track matched at an earlier threshold is not ignored later as small or in a
    DontCare region) and the track scores, replaced in place by each call's per-track mean
    (so call ``k`` compares ``sum([s] * n) / n`` of call ``k - 1``'s means with the threshold,
    which can differ from the first mean in the last bit)."""

    matched: set[tuple[int, int]] = field(default_factory=set)
    scores: dict[int, float] | None = None


@dataclass(slots=True)
class _Counts:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    n_gt: int = 0
    total_cost: float = 0.0
    scores: list[float] = field(default_factory=list)
    id_switches: int = 0
    fragments: int = 0
    mt: int = 0
    ml: int = 0
    n_traj: int = 0


def clear_kitti(frames: list[_Frame], *, cls: str, threshold: float = -10000.0,
                recall: float = 1.0, iou3d: bool = True, min_overlap: float | None = None,
                min_height: float = 25.0, max_occlusion: int = 2, max_truncation: int = 0,
                state: ScriptState | None = None) -> ClearKitti:
    """``compute3rdPartyMetrics(threshold, recall)`` of one sequence's frames; pass the same
    :class:`ScriptState` to successive calls to reproduce the script's figures."""
    return clear_kitti_split([frames], cls=cls, threshold=threshold, recall=recall,
                             iou3d=iou3d, min_overlap=min_overlap, min_height=min_height,
                             max_occlusion=max_occlusion, max_truncation=max_truncation,
                             states=[state if state is not None else ScriptState()])


def clear_kitti_split(sequences: Sequence[list[_Frame]], *, cls: str,
                      states: Sequence[ScriptState], threshold: float = -10000.0,
                      recall: float = 1.0, iou3d: bool = True, min_overlap: float | None = None,
                      min_height: float = 25.0, max_occlusion: int = 2, max_truncation: int = 0
                      ) -> ClearKitti:
    """``compute3rdPartyMetrics(threshold, recall)`` over the sequences of a split (counts
    summed over the sequences, each track's mean score within its sequence, trajectories per
    sequence), one :class:`ScriptState` per sequence carried between calls."""
    if len(states) != len(sequences):
        raise MetricsError(f"{len(sequences)} sequences but {len(states)} script states")
    total = _Counts()
    for frames, st in zip(sequences, states, strict=True):
        _sequence_counts(frames, st, total, cls=cls, threshold=threshold,
                         overlap_min=min_overlap if min_overlap is not None else (
                             0.25 if iou3d else 0.5),
                         min_height=min_height, max_occlusion=max_occlusion,
                         max_truncation=max_truncation)
    tp, fp, fn, n_gt, ids_sw = total.tp, total.fp, total.fn, total.n_gt, total.id_switches
    n_eval = total.n_traj
    mota = 1.0 - (fn + fp + ids_sw) / n_gt if n_gt else -np.inf
    smota = (min(1.0, max(0.0, 1.0 - (fn + fp + ids_sw - (1 - recall) * n_gt) / (recall * n_gt)))
             if n_gt else -np.inf)
    return ClearKitti(
        mota=mota, motp=total.total_cost / tp if tp else 0.0, smota=smota,
        moda=1.0 - (fn + fp) / n_gt if n_gt else -np.inf,
        recall=tp / (tp + fn) if tp + fp and tp + fn else 0.0,
        precision=tp / (tp + fp) if tp + fp and tp + fn else 0.0,
        tp=tp, fp=fp, fn=fn, id_switches=ids_sw, fragments=total.fragments,
        mt=total.mt / n_eval if n_eval else 0.0, ml=total.ml / n_eval if n_eval else 0.0,
        n_gt=n_gt, scores=tuple(total.scores),
    )  # fmt: skip


def _sequence_counts(frames: list[_Frame], st: ScriptState, out: _Counts, *, cls: str,
                     threshold: float, overlap_min: float, min_height: float,
                     max_occlusion: int, max_truncation: int) -> None:
    """One sequence's part of ``compute3rdPartyMetrics``, added to ``out``."""
    sticky = st.matched
    neighbour = CLASS_IDS.get(NEIGHBOURS.get(cls, ""), -99)
    # each track's score: its mean over the sequence; tracks below the threshold are dropped
    ids = np.concatenate([fr.trk.ids for fr in frames] + [np.zeros(0, np.int64)])
    sc = np.concatenate([fr.trk.score for fr in frames] + [np.zeros(0)])
    mean: dict[int, float] = {}
    for i in np.unique(ids).tolist():
        v = sc[ids == i].tolist()
        if st.scores is not None and i in st.scores:
            v = [st.scores[i]] * len(v)
        mean[i] = float(sum(v) / float(len(v)))
    st.scores = mean
    tp = fp = fn = n_gt = 0
    total_cost = 0.0
    scores = out.scores
    traj: dict[int, list[int]] = defaultdict(list)
    ign_traj: dict[int, list[bool]] = defaultdict(list)
    for f_index, fr in enumerate(frames):
        track_scores = np.asarray([mean[int(i)] for i in fr.trk.ids], dtype=np.float64)
        kept = track_scores >= threshold
        trk = fr.trk
        t_ids, t_cls, t_box = trk.ids[kept], trk.classes[kept], trk.bbox_xyxy[kept]
        t_scores = track_scores[kept]
        g = fr.gt
        ng, nt = g.ids.size, t_ids.size
        n_gt += ng
        cost = 1.0 - fr.sim[:, kept] if ng and nt else np.zeros((ng, nt))
        cost = np.where(cost <= 1.0 - overlap_min, cost, MAX_COST)
        assigned: list[tuple[int, int]] = []
        if ng and nt:
            key = np.packbits(kept).tobytes()
            cached = fr.assignments.get(key)
            if cached is None:
                rows, cols = linear_sum_assignment(cost)
                cached = list(zip(rows.tolist(), cols.tolist(), strict=True))
                fr.assignments[key] = cached
            assigned = cached
        tracker_of = np.full(ng, -1, np.int64)
        valid = np.zeros(nt, bool)
        overlaps = np.zeros(ng)
        for r, c in assigned:
            if cost[r, c] < MAX_COST:
                tracker_of[r] = t_ids[c]
                valid[c] = True
                total_cost += 1.0 - cost[r, c]
                overlaps[r] = 1.0 - cost[r, c]
                tp += 1
                scores.append(float(t_scores[c]))
            else:
                fn += 1
        for i in g.ids.tolist():
            traj[i].append(-1)
            ign_traj[i].append(False)
        for r in range(ng):
            if tracker_of[r] >= 0:
                traj[int(g.ids[r])][-1] = int(tracker_of[r])
        # ignored tracks: neighbour class, too small, or inside a DontCare region
        t_list = t_ids.tolist()
        sticky.update((f_index, i) for i, v in zip(t_list, valid.tolist(), strict=True) if v)
        flagged = np.asarray([(f_index, i) in sticky for i in t_list], dtype=bool)
        height = np.abs(t_box[:, 1] - t_box[:, 3])
        ignored_trk = ~flagged & ((t_cls == neighbour) | (height <= min_height)
                                  | fr.in_dontcare[kept])
        ignored_ids = set(t_ids[ignored_trk].tolist())
        bad_gt = ((g.occlusion > max_occlusion) | (g.truncation.astype(np.int64) > max_truncation)
                  | (g.classes == neighbour))
        ignored_fn = int(np.sum(bad_gt & (tracker_of < 0)))
        ignored_tp_mask = bad_gt & (tracker_of >= 0)
        ignored_tp = int(ignored_tp_mask.sum())
        pairs = sum(1 for r in np.flatnonzero(ignored_tp_mask).tolist()
                    if int(tracker_of[r]) in ignored_ids)
        for r in np.flatnonzero(bad_gt).tolist():
            ign_traj[int(g.ids[r])][-1] = True
        n_gt -= ignored_fn + ignored_tp
        fn += ng - len(assigned) - ignored_fn
        fp += nt - (int(valid.sum()) - ignored_tp) - int(ignored_trk.sum()) - ignored_tp + pairs
    ids_sw, frag, mt, ml, n_tr = _trajectories(traj, ign_traj)
    out.tp += tp
    out.fp += fp
    out.fn += fn
    out.n_gt += n_gt
    out.total_cost += total_cost
    out.id_switches += ids_sw
    out.fragments += frag
    out.mt += mt
    out.ml += ml
    out.n_traj += n_tr


def _trajectories(traj: dict[int, list[int]], ign: dict[int, list[bool]]
                  ) -> tuple[int, int, int, int, int]:
    """ID switches, fragmentations, MT, ML and the number of trajectories not wholly
    ignored, from the ground-truth trajectories (the script's second pass)."""
    ids_sw = frag = mt = ml = n = 0
    for key, g in traj.items():
        ig = ign[key]
        if all(ig):
            continue
        n += 1
        if all(x == -1 for x in g):
            ml += 1
            continue
        last = g[0]
        tracked = 1 if g[0] >= 0 else 0
        f = 0
        for f in range(1, len(g)):
            if ig[f]:
                last = -1
                continue
            if last not in (g[f], -1) and g[f] != -1 and g[f - 1] != -1:
                ids_sw += 1
            if (f < len(g) - 1 and g[f - 1] != g[f] and last != -1 and g[f] != -1
                    and g[f + 1] != -1):
                frag += 1
            if g[f] != -1:
                tracked += 1
                last = g[f]
        if len(g) > 1 and g[f - 1] != g[f] and last != -1 and g[f] != -1 and not ig[f]:
            frag += 1
        ratio = tracked / float(len(g) - sum(ig))
        if ratio > 0.8:
            mt += 1
        elif ratio < 0.2:
            ml += 1
    return ids_sw, frag, mt, ml, n


def recall_thresholds(scores: tuple[float, ...], num_gt: int,
                      num_points: int = NUM_SAMPLE_POINTS) -> tuple[list[float], list[float]]:
    """``getThresholds``: the score thresholds nearest to recalls ``k / (num_points - 1)``."""
    s = sorted(scores, reverse=True)
    current = 0.0
    thresholds: list[float] = []
    recalls: list[float] = []
    for i, score in enumerate(s):
        left = (i + 1) / float(num_gt)
        right = (i + 2) / float(num_gt) if i < len(s) - 1 else left
        if (right - current) < (current - left) and i < len(s) - 1:
            continue
        thresholds.append(score)
        recalls.append(current)
        current += 1 / (num_points - 1.0)
    return thresholds[1:], recalls[1:]


@dataclass(frozen=True, slots=True, kw_only=True)
class Mot3dSequence:
    """One sequence of a split: its ground truth, the tracks, and the number of frames the
    script evaluates (:func:`script_num_frames`)."""

    name: str
    gt: KittiLabels
    tracks: KittiLabels
    num_frames: int


def script_num_frames(seqmap_frames: int, gt: KittiLabels) -> int:
    """The frames AB3DMOT's script walks for a sequence: the seqmap's count, grown (as its
    loader grows its frame list) by at least 500 whenever a ground-truth row lies beyond it —
    e.g. 0012's labels reach frame 78 while the seqmap says 78 frames."""
    n = seqmap_frames
    for f in gt.frame.tolist():
        if f >= n:
            n += max(500, f - n)
            n = max(n, f + 1)
    return n


def evaluate_3dmot(gt: KittiLabels, tracks: KittiLabels, *, cls: str, num_frames: int,
                   iou3d: bool = True, min_overlap: float | None = None) -> Mot3dResult:
    """sAMOTA, AMOTA, AMOTP of one sequence and class (``car``, ``pedestrian``, ``cyclist``)."""
    seq = Mot3dSequence(name=Path(gt.path).stem, gt=gt, tracks=tracks, num_frames=num_frames)
    return evaluate_3dmot_split([seq], cls=cls, iou3d=iou3d, min_overlap=min_overlap)


def evaluate_3dmot_split(sequences: Sequence[Mot3dSequence], *, cls: str, iou3d: bool = True,
                         min_overlap: float | None = None) -> Mot3dResult:
    """sAMOTA, AMOTA, AMOTP of a split (AB3DMOT's ``evaluate_kitti3dmot.py`` over a seqmap):
    the recall thresholds from the true positives of every sequence, each threshold's counts
    summed over the sequences."""
    if cls not in ("car", "pedestrian", "cyclist"):
        raise MetricsError(f"AB3DMOT evaluates car, pedestrian and cyclist, not {cls!r}")
    for seq in sequences:
        trk = seq.tracks
        if iou3d and trk.ids.size and np.any(trk.location_in_camera_m <= -1000):
            raise MetricsError(f"{trk.path}: tracks without 3D boxes (location -1000) cannot be "
                               "scored by 3D IoU; use iou3d=False")
    frames = [_frames(q.gt, q.tracks, cls, q.num_frames, iou3d) for q in sequences]
    states = [ScriptState() for _ in sequences]
    kw = {"cls": cls, "iou3d": iou3d, "min_overlap": min_overlap, "states": states}
    full = clear_kitti_split(frames, **kw)  # type: ignore[arg-type]
    thresholds, recalls = recall_thresholds(full.scores, full.tp + full.fn)
    s = m = p = 0.0
    best, best_thr = 0.0, -10000.0
    curve: list[tuple[float, float, float, float]] = []
    for thr, rec in zip(thresholds, recalls, strict=True):
        r = clear_kitti_split(frames, threshold=thr, recall=rec, **kw)  # type: ignore[arg-type]
        s, m, p = s + r.smota, m + r.mota, p + r.motp
        curve.append((rec, r.smota, r.mota, r.motp))
        if r.mota > best:
            best, best_thr = r.mota, thr
    n = NUM_SAMPLE_POINTS - 1
    at_best = clear_kitti_split(frames, threshold=best_thr, **kw)  # type: ignore[arg-type]
    return Mot3dResult(samota=s / n, amota=m / n, amotp=p / n, best=at_best,
                       best_threshold=best_thr, all_tracks=full, thresholds=tuple(thresholds),
                       recalls=tuple(recalls), curve=tuple(curve))


def evaluate_3dmot_files(gt_path: str | Path, tracks_path: str | Path, *, cls: str,
                         num_frames: int | None = None, iou3d: bool = True,
                         min_overlap: float | None = None) -> Mot3dResult:
    """:func:`evaluate_3dmot` on a ``label_02`` file and a KITTI tracking result file (with a
    score column); ``num_frames`` defaults to the last ground-truth frame plus one."""
    gt = read_kitti_labels(gt_path)
    trk = read_kitti_labels(tracks_path)
    n = num_frames if num_frames is not None else int(gt.frame.max()) + 1 if gt.frame.size else 0
    return evaluate_3dmot(gt, trk, cls=cls, num_frames=n, iou3d=iou3d, min_overlap=min_overlap)
