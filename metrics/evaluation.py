"""Score benchmark files: pair ground truth with predictions, evaluate each sequence and class,
and combine sequences into the dataset row the way TrackEval does.

Import-light: the MOTChallenge path loads only :mod:`metrics.mot` and the metric core; KITTI,
detection scoring and the recording readers load in the functions that use them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from metrics.errors import MetricsError
from metrics.mot import load_mot_sequence
from metrics.tracking import (
    SequenceData,
    TrackingResult,
    combine_results,
    evaluate_sequence,
    sequence_from_frames,
)

if TYPE_CHECKING:
    from metrics.detection import DetectionFrame, DetectionResult

__all__ = [
    "BenchmarkResult",
    "ClassResult",
    "SequencePair",
    "evaluate_benchmark",
    "evaluate_detection_benchmark",
    "evaluate_recording_benchmark",
    "pair_inputs",
    "pair_object_dirs",
]

Format = Literal["mot", "kitti"]


@dataclass(frozen=True, slots=True, kw_only=True)
class SequencePair:
    """One sequence: its name, ground-truth file and prediction file."""

    name: str
    gt_path: Path
    pred_path: Path


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassResult:
    """Per-sequence results of one class and their combination."""

    sequences: dict[str, TrackingResult]
    combined: TrackingResult
    data: dict[str, SequenceData]
    """The preprocessed metric input of each sequence (for bootstrapping)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class BenchmarkResult:
    """Results per evaluated class (``pedestrian`` for MOTChallenge)."""

    classes: dict[str, ClassResult]
    similarity: str
    threshold: float


def _mot_pairs(gt_dir: Path, pred_dir: Path) -> list[SequencePair]:
    pairs = []
    for seq_dir in sorted(p for p in gt_dir.iterdir() if p.is_dir()):
        gt = seq_dir / "gt" / "gt.txt"
        if not gt.is_file():
            gt = seq_dir / "gt.txt"
        if not gt.is_file():
            continue
        pred = pred_dir / f"{seq_dir.name}.txt"
        if not pred.is_file():
            raise MetricsError(f"{pred}: no predictions for sequence {seq_dir.name} (from {gt})")
        pairs.append(SequencePair(name=seq_dir.name, gt_path=gt, pred_path=pred))
    return pairs


def _kitti_pairs(gt_dir: Path, pred_dir: Path) -> list[SequencePair]:
    pairs = []
    for gt in sorted(gt_dir.glob("*.txt")):
        pred = pred_dir / gt.name
        if not pred.is_file():
            raise MetricsError(f"{pred}: no predictions for sequence {gt.stem} (from {gt})")
        pairs.append(SequencePair(name=gt.stem, gt_path=gt, pred_path=pred))
    return pairs


def _name_of(gt: Path) -> str:
    if gt.name == "gt.txt":
        parent = gt.parent.parent if gt.parent.name == "gt" else gt.parent
        return parent.name
    return gt.stem


def pair_inputs(
    gt: Sequence[str | Path], pred: Sequence[str | Path], *, fmt: Format
) -> list[SequencePair]:
    """Pair ``--gt``/``--pred`` arguments in order; a directory pair expands to its sequences."""
    if len(gt) != len(pred):
        raise MetricsError(f"{len(gt)} --gt but {len(pred)} --pred: give them in pairs")
    if not gt:
        raise MetricsError("no --gt/--pred given")
    pairs: list[SequencePair] = []
    for g_raw, p_raw in zip(gt, pred, strict=True):
        g, p = Path(g_raw), Path(p_raw)
        if not g.exists():
            raise MetricsError(f"{g}: no such file or directory")
        if not p.exists():
            raise MetricsError(f"{p}: no such file or directory")
        if g.is_dir() != p.is_dir():
            raise MetricsError(
                f"{g} and {p}: pair a file with a file or a directory with a directory"
            )
        if g.is_dir():
            found = _mot_pairs(g, p) if fmt == "mot" else _kitti_pairs(g, p)
            if not found:
                raise MetricsError(f"{g}: no sequences found")
            pairs += found
        else:
            pairs.append(SequencePair(name=_name_of(g), gt_path=g, pred_path=p))
    names = [q.name for q in pairs]
    seen: dict[str, int] = {}
    out = []
    for q, name in zip(pairs, names, strict=True):
        k = seen.get(name, 0)
        seen[name] = k + 1
        out.append(
            q
            if k == 0
            else SequencePair(name=f"{name}#{k + 1}", gt_path=q.gt_path, pred_path=q.pred_path)
        )
    return out


def evaluate_benchmark(
    pairs: Sequence[SequencePair],
    *,
    fmt: Format = "mot",
    similarity: str = "iou2d",
    threshold: float | None = None,
    classes: Sequence[str] | None = None,
    mot_benchmark: Literal["auto", "MOT15", "MOT16", "MOT17", "MOT20"] = "auto",
) -> BenchmarkResult:
    """Evaluate every sequence and class; ``threshold`` is the CLEAR/Identity similarity
    threshold (default 0.5), or for ``center`` the match distance in metres (default 2)."""
    if similarity == "center":
        match_m = 2.0 if threshold is None else threshold
        core_thr = 0.5
    else:
        match_m = 0.0
        core_thr = 0.5 if threshold is None else threshold
    if not 0.0 < core_thr <= 1.0:
        raise MetricsError(f"similarity threshold must be in (0, 1], got {core_thr}")
    out: dict[str, ClassResult] = {}
    if fmt == "mot":
        if similarity != "iou2d":
            raise MetricsError(f"MOTChallenge boxes are 2D: --similarity iou2d, not {similarity}")
        if classes not in (None, ["pedestrian"], ("pedestrian",)):
            raise MetricsError("MOTChallenge evaluates the 'pedestrian' class only")
        data = {
            q.name: load_mot_sequence(q.gt_path, q.pred_path, benchmark=mot_benchmark)
            for q in pairs
        }
        seqs = {k: evaluate_sequence(d, threshold=core_thr) for k, d in data.items()}
        out["pedestrian"] = ClassResult(sequences=seqs, combined=combine_results(seqs), data=data)
    elif fmt == "kitti":
        from metrics.kitti import load_kitti_sequence

        for cls in classes or ("car", "pedestrian"):
            kdata = {
                q.name: load_kitti_sequence(
                    q.gt_path, q.pred_path, cls=cls, similarity=similarity,
                    threshold=match_m if similarity == "center" else 0.5,
                )
                for q in pairs
            }  # fmt: skip
            kseqs = {k: evaluate_sequence(d, threshold=core_thr) for k, d in kdata.items()}
            out[cls] = ClassResult(sequences=kseqs, combined=combine_results(kseqs), data=kdata)
    else:
        raise MetricsError(f"unknown format {fmt!r}")
    return BenchmarkResult(
        classes=out,
        similarity=similarity,
        threshold=match_m if similarity == "center" else core_thr,
    )


def evaluate_recording_benchmark(
    paths: Sequence[str | Path],
    *,
    gt_topic: str,
    pred_topic: str,
    similarity: str = "iou2d",
    threshold: float | None = None,
    tolerance_ns: int = 0,
    per_class: bool = False,
) -> BenchmarkResult:
    """Each recording is a sequence; its ground truth and predictions are two of its topics."""
    from metrics.topics import recording_sequences  # the recording readers: only here

    core_thr = 0.5 if similarity == "center" or threshold is None else threshold
    match_m = (2.0 if threshold is None else threshold) if similarity == "center" else 2.0
    names = [Path(p).stem or Path(p).name for p in paths]
    if len(set(names)) != len(names):
        names = [f"{n}#{k + 1}" for k, n in enumerate(names)]
    per_rec = {
        name: recording_sequences(
            path, gt_topic=gt_topic, pred_topic=pred_topic, similarity=similarity,
            match_distance_m=match_m, tolerance_ns=tolerance_ns, per_class=per_class,
        )
        for name, path in zip(names, paths, strict=True)
    }  # fmt: skip
    class_names = sorted({c for seqs in per_rec.values() for c in seqs})
    out: dict[str, ClassResult] = {}
    for cls in class_names:
        data = {
            name: seqs.get(cls) or sequence_from_frames(gt_ids=[], pred_ids=[], similarity=[])
            for name, seqs in per_rec.items()
        }
        res = {k: evaluate_sequence(d, threshold=core_thr) for k, d in data.items()}
        out[cls] = ClassResult(sequences=res, combined=combine_results(res), data=data)
    return BenchmarkResult(
        classes=out,
        similarity=similarity,
        threshold=match_m if similarity == "center" else core_thr,
    )


DetectionFormat = Literal["mot", "kitti", "kitti-object"]

_KITTI_NAMES = {
    1: "car", 2: "van", 3: "truck", 4: "pedestrian", 5: "person_sitting", 6: "cyclist",
    7: "tram", 8: "misc",
}  # fmt: skip


def _kitti_detection_frames(
    gt_files: Sequence[Path], pred_files: Sequence[Path], *, tracking: bool, similarity: str,
    match_m: float,
) -> list[DetectionFrame]:  # fmt: skip
    import numpy as np

    from metrics.detection import DetectionFrame
    from metrics.kitti import _ioa, kitti_similarity, read_kitti_labels

    frames: list[DetectionFrame] = []
    files: list[tuple[Path, Path]] = []
    for g_path, p_path in zip(gt_files, pred_files, strict=True):
        if g_path.is_dir():
            g_list, p_list = pair_object_dirs(g_path, p_path)
            files += zip(g_list, p_list, strict=True)
        else:
            files.append((g_path, p_path))
    for g_path, p_path in files:
        gt_all = read_kitti_labels(g_path, tracking=tracking)
        if not p_path.exists() and not tracking:
            pred_all = gt_all.rows(np.zeros(gt_all.frame.size, dtype=bool))  # no detections
        else:
            pred_all = read_kitti_labels(p_path, tracking=tracking)
        last = [int(t.frame.max()) for t in (gt_all, pred_all) if t.frame.size]
        for t in range(max(last) + 1 if last else 0):
            g = gt_all.rows((gt_all.frame == t) & (gt_all.classes != 9))
            dontcare = gt_all.rows((gt_all.frame == t) & (gt_all.classes == 9))
            p = pred_all.rows((pred_all.frame == t) & (pred_all.classes != 9))
            sim = kitti_similarity(g, p, similarity=similarity, threshold=match_m)
            if dontcare.frame.size and p.frame.size:
                # Predictions mostly inside a DontCare region that match no object are ignored.
                inside = np.any(_ioa(p.bbox_xyxy, dontcare.bbox_xyxy) > 0.5, axis=1)
                unmatched = (
                    ~np.any(sim >= 0.5, axis=0) if g.frame.size else np.ones(p.frame.size, bool)
                )
                keep = ~(inside & unmatched)
                p = p.rows(keep)
                sim = sim[:, keep]
            frames.append(
                DetectionFrame(
                    gt_classes=tuple(_KITTI_NAMES[int(c)] for c in g.classes),
                    pred_classes=tuple(_KITTI_NAMES[int(c)] for c in p.classes),
                    similarity=sim,
                    gt_range_m=np.linalg.norm(g.location_in_camera_m, axis=1),
                    pred_range_m=np.linalg.norm(p.location_in_camera_m, axis=1),
                )
            )
    return frames


def evaluate_detection_benchmark(
    pairs: Sequence[SequencePair],
    *,
    fmt: DetectionFormat = "kitti",
    similarity: str = "iou2d",
    threshold: float | None = None,
    class_aware: bool = True,
) -> dict[str, DetectionResult]:
    """Detection-level scores per scene (one per pair; a KITTI object ``label_2`` directory
    pair is one scene of many frames)."""
    import numpy as np

    from metrics.detection import DetectionFrame, evaluate_detections

    match_m = (2.0 if threshold is None else threshold) if similarity == "center" else 2.0
    core_thr = 0.5 if similarity == "center" or threshold is None else threshold
    out: dict[str, DetectionResult] = {}
    for q in pairs:
        if fmt == "mot":
            if similarity != "iou2d":
                raise MetricsError(
                    f"MOTChallenge boxes are 2D: --similarity iou2d, not {similarity}"
                )
            seq = load_mot_sequence(q.gt_path, q.pred_path)
            frames = [
                DetectionFrame(
                    gt_classes=("pedestrian",) * g.size,
                    pred_classes=("pedestrian",) * p.size,
                    similarity=np.asarray(s, dtype=np.float64),
                )
                for g, p, s in zip(seq.gt_ids, seq.pred_ids, seq.similarity, strict=True)
            ]
        elif fmt in ("kitti", "kitti-object"):
            frames = _kitti_detection_frames(
                [q.gt_path], [q.pred_path], tracking=fmt == "kitti", similarity=similarity,
                match_m=match_m,
            )  # fmt: skip
        else:
            raise MetricsError(f"unknown format {fmt!r}")
        out[q.name] = evaluate_detections(frames, threshold=core_thr, class_aware=class_aware)
    return out


def pair_object_dirs(gt_dir: Path, pred_dir: Path) -> tuple[list[Path], list[Path]]:
    """KITTI object ``label_2`` directories: files paired by name (a missing prediction file
    means no detections in that frame)."""
    gts = sorted(gt_dir.glob("*.txt"))
    if not gts:
        raise MetricsError(f"{gt_dir}: no label files")
    return gts, [pred_dir / g.name for g in gts]
