"""The KITTI tracking validation split end to end: AB3DMOT's per-class detection files through
the ``ab3dmot`` tracker into KITTI result files, scored over the whole split by
:func:`metrics.mot3d.evaluate_3dmot_split` (AB3DMOT's ``evaluate_kitti3dmot.py``), next to
AB3DMOT's published 2020 table.

Layout (what people download): a tracking root holding ``training/label_02/NNNN.txt`` and
``training/calib/NNNN.txt`` (or the ``training/`` folder itself), a seqmap (``NNNN empty 000000
<frames>`` per line, AB3DMOT's ``evaluate_tracking.seqmap.val``) or a list of sequences, and a
detection root holding AB3DMOT's per-class folders ``<detector>_<Class>_val/NNNN.txt``.

Each class runs as AB3DMOT's ``main.py <detector>_<Class>_val`` runs it: one tracker per
sequence over the frames from the class's first to its last detection (its "first frames" rule
counts from the first), each track reported with the filter's 3D box and the image box, score
and observation angle of the detection that last updated it (AB3DMOT's ``info``), written with
its ``%f`` format.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError
from metrics.kitti import KittiLabels, read_kitti_labels
from metrics.mot3d import Mot3dResult, Mot3dSequence, evaluate_3dmot_split, script_num_frames

__all__ = [
    "CLASSES",
    "PUBLISHED_2020",
    "ClassFigures",
    "SeqmapEntry",
    "SplitRun",
    "TrackerRun",
    "ValSplit",
    "figures_of",
    "find_split",
    "latex_table",
    "long_rows",
    "markdown_table",
    "read_seqmap",
    "run_split",
    "track_class_sequence",
]

F64 = npt.NDArray[np.float64]
CLASSES = ("Car", "Pedestrian", "Cyclist")
FIGURES = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN")

PUBLISHED_2020: Mapping[str, Mapping[str, float]] = {
    "Car": {"sAMOTA": 93.28, "AMOTA": 45.43, "AMOTP": 77.41, "MOTA": 86.24, "MOTP": 78.43,
            "IDS": 0, "FRAG": 15, "FP": 365, "FN": 708},
    "Pedestrian": {"sAMOTA": 74.39, "AMOTA": 29.77, "AMOTP": 53.90, "MOTA": 69.50,
                   "MOTP": 67.77, "IDS": 1, "FRAG": 74, "FP": 276, "FN": 2708},
    "Cyclist": {"sAMOTA": 72.94, "AMOTA": 37.95, "AMOTP": 63.03, "MOTA": 79.82, "MOTP": 76.55,
                "IDS": 0, "FRAG": 4, "FP": 55, "FN": 217},
}
"""AB3DMOT's README (2020 code, xinshuoweng/AB3DMOT @ 84f978c): KITTI val, PointRCNN, 3D IoU
0.25 (percent; IDS, FRAG, FP, FN counts)."""
PUBLISHED_FPS = 207.4
"""The README's car FPS (its paper: 214.7 on the test set)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SeqmapEntry:
    name: str
    frames: int


@dataclass(frozen=True, slots=True, kw_only=True)
class ValSplit:
    """A split on disk: label and calibration folders, detection root, sequences."""

    labels_dir: Path
    detections_dir: Path
    sequences: tuple[SeqmapEntry, ...]


def read_seqmap(path: str | Path) -> tuple[SeqmapEntry, ...]:
    """``NNNN empty 000000 <frames>`` per line (KITTI's devkit seqmap)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise MetricsError(f"{p}: cannot read the seqmap: {err}") from err
    out = []
    for n, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) != 4 or not parts[3].isdigit():
            raise MetricsError(f"{p}:{n}: expected 'SEQUENCE empty START FRAMES', got {raw!r}")
        out.append(SeqmapEntry(name=parts[0], frames=int(parts[3])))
    if not out:
        raise MetricsError(f"{p}: the seqmap lists no sequence")
    return tuple(out)


def _training(root: Path) -> Path:
    for cand in (root / "training", root):
        if (cand / "label_02").is_dir():
            return cand
    raise MetricsError(f"{root}: no label_02/ folder (expected ROOT/training/label_02 or "
                       "ROOT/label_02)")


def find_split(root: str | Path, *, seqmap: str | Path | None = None,
               sequences: Sequence[str] = (), detections: str | Path | None = None) -> ValSplit:
    """The split under ``root`` (see the module's docstring); ``sequences`` without a seqmap:
    the number of frames from the label file. Every label file must exist."""
    root = Path(root)
    training = _training(root)
    labels_dir = training / "label_02"
    det_dir = Path(detections) if detections is not None else root / "detections"
    if seqmap is not None:
        entries = read_seqmap(seqmap)
        if sequences:
            wanted = set(sequences)
            entries = tuple(e for e in entries if e.name in wanted)
    elif sequences:
        entries = tuple(SeqmapEntry(name=s, frames=-1) for s in sequences)
    else:
        raise MetricsError("give a seqmap or a list of sequences")
    out = []
    for e in entries:
        path = labels_dir / f"{e.name}.txt"
        if not path.is_file():
            raise MetricsError(f"{path}: sequence {e.name}'s label file is missing")
        if e.frames < 0:
            gt = read_kitti_labels(path)
            out.append(SeqmapEntry(name=e.name,
                                   frames=int(gt.frame.max()) + 1 if gt.frame.size else 0))
        else:
            out.append(e)
    if not det_dir.is_dir():
        raise MetricsError(f"{det_dir}: no detection folder (AB3DMOT's "
                           "<detector>_<Class>_val/NNNN.txt)")
    return ValSplit(labels_dir=labels_dir, detections_dir=det_dir, sequences=tuple(out))


def detection_file(split: ValSplit, detector: str, cls: str, seq: str) -> Path:
    for folder in (f"{detector}_{cls}_val", f"{detector}_{cls}"):
        path = split.detections_dir / folder / f"{seq}.txt"
        if path.is_file():
            return path
    raise MetricsError(f"{split.detections_dir / f'{detector}_{cls}_val' / f'{seq}.txt'}: "
                       f"sequence {seq}'s {detector} {cls} detections are missing")


def _wrap(a: F64) -> F64:
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi, dtype=np.float64)


def track_class_sequence(dets: KittiLabels, *, cls: str, settings_name: str = "2020"
                         ) -> list[str]:
    """One class's detections of one sequence through ``ab3dmot`` (settings ``2020`` or
    ``2022``, :data:`fusion.trackers.ab3dmot.SETTINGS`): KITTI tracking result lines in the
    format of AB3DMOT's ``main.py``."""
    from fusion.trackers.ab3dmot import SETTINGS, Ab3dmotParams, Ab3dmotTracker
    from fusion.trackers.core import Detections

    if settings_name not in SETTINGS:
        raise MetricsError(f"unknown settings {settings_name!r} (allowed: "
                           f"{', '.join(SETTINGS)})")
    settings = SETTINGS[settings_name][cls]
    tracker = Ab3dmotTracker(Ab3dmotParams(classes={cls: settings}))
    if dets.frame.size == 0:
        return []
    h, w, length = dets.dims_hwl_m[:, 0], dets.dims_hwl_m[:, 1], dets.dims_hwl_m[:, 2]
    x, y, z = dets.location_in_camera_m.T
    boxes = np.c_[z, -x, -y + h / 2, length, w, h, _wrap(-dets.rot_y_rad - np.pi / 2)]
    order = np.argsort(dets.frame, kind="stable")
    frames = dets.frame[order]
    bounds = np.searchsorted(frames, np.arange(frames[0], frames[-1] + 2))
    info: dict[int, int] = {}
    lines: list[str] = []
    type_name = cls
    for k, f in enumerate(range(int(frames[0]), int(frames[-1]) + 1)):
        rows = order[bounds[k] : bounds[k + 1]]
        d = Detections(boxes=boxes[rows], scores=dets.score[rows],
                       labels=(cls,) * rows.size)
        ((table, report),) = tracker.step(d)
        det_col = table["det"]
        ids = table["ids"]
        for r in np.flatnonzero(det_col >= 0).tolist():
            info[int(ids[r])] = int(rows[det_col[r]])
        for r, b in zip(report.rows.tolist(), report.boxes, strict=True):
            src = info[int(ids[r])]
            bx, by, bz, bl, bw, bh, yaw = b.tolist()
            x1, y1, x2, y2 = dets.bbox_xyxy[src].tolist()
            lines.append(
                f"{f} {int(ids[r])} {type_name} 0 0 {dets.alpha[src]:f} {x1:f} {y1:f} {x2:f} "
                f"{y2:f} {bh:f} {bw:f} {bl:f} {-by:f} {-bz + bh / 2:f} {bx:f} "
                f"{-yaw - np.pi / 2:f} {dets.score[src]:f}")
    return lines


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackerRun:
    """One tracker (detector × settings) over the split: result folders per class, tracking
    time and frames."""

    name: str
    detector: str
    settings: str
    results: Mapping[str, Path]
    track_seconds: Mapping[str, float]
    frames: Mapping[str, int]


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassFigures:
    """One class's figures in percent (IDS, FRAG, FP, FN counts) and its recall curve."""

    values: Mapping[str, float]
    result: Mot3dResult


@dataclass(frozen=True, slots=True, kw_only=True)
class SplitRun:
    trackers: tuple[TrackerRun, ...]
    figures: Mapping[str, Mapping[str, ClassFigures]]
    """tracker name → class → figures."""
    sequences: tuple[str, ...]
    score_seconds: float


def figures_of(r: Mot3dResult) -> dict[str, float]:
    b = r.best
    return {"sAMOTA": 100 * r.samota, "AMOTA": 100 * r.amota, "AMOTP": 100 * r.amotp,
            "MOTA": 100 * b.mota, "MOTP": 100 * b.motp, "IDS": float(b.id_switches),
            "FRAG": float(b.fragments), "FP": float(b.fp), "FN": float(b.fn)}


def run_split(split: ValSplit, out_dir: Path, *, detectors: Sequence[str] = ("pointrcnn",),
              settings: Sequence[str] = ("2020",), classes: Sequence[str] = CLASSES,
              progress: Callable[[str], None] | None = None) -> SplitRun:
    """Track every (detector, settings) over the split into ``out_dir/tracks/<name>/<Class>/``
    and score it per class."""
    runs = []
    for det in detectors:
        for st in settings:
            name = f"ab3dmot-{st}-{det}"
            results: dict[str, Path] = {}
            seconds: dict[str, float] = {}
            frames: dict[str, int] = {}
            for cls in classes:
                folder = out_dir / "tracks" / name / cls
                folder.mkdir(parents=True, exist_ok=True)
                spent = 0.0
                count = 0
                for e in split.sequences:
                    if progress is not None:
                        progress(f"{name} {cls} {e.name}")
                    dets = _read_dets(detection_file(split, det, cls, e.name))
                    t0 = time.perf_counter()
                    lines = track_class_sequence(dets, cls=cls, settings_name=st)
                    spent += time.perf_counter() - t0
                    if dets.frame.size:
                        count += int(dets.frame.max() - dets.frame.min()) + 1
                    (folder / f"{e.name}.txt").write_text(
                        "".join(f"{line}\n" for line in lines), encoding="utf-8")
                results[cls], seconds[cls], frames[cls] = folder, spent, count
            runs.append(TrackerRun(name=name, detector=det, settings=st, results=results,
                                   track_seconds=seconds, frames=frames))
    t0 = time.perf_counter()
    gts = {e.name: read_kitti_labels(split.labels_dir / f"{e.name}.txt")
           for e in split.sequences}
    figures: dict[str, dict[str, ClassFigures]] = {}
    for run in runs:
        figures[run.name] = {}
        for cls, folder in run.results.items():
            seqs = [Mot3dSequence(name=e.name, gt=gts[e.name],
                                  tracks=read_kitti_labels(folder / f"{e.name}.txt"),
                                  num_frames=script_num_frames(e.frames, gts[e.name]))
                    for e in split.sequences]
            r = evaluate_3dmot_split(seqs, cls=cls.lower())
            figures[run.name][cls] = ClassFigures(values=figures_of(r), result=r)
    return SplitRun(trackers=tuple(runs), figures=figures,
                    sequences=tuple(e.name for e in split.sequences),
                    score_seconds=time.perf_counter() - t0)


def _read_dets(path: Path) -> KittiLabels:
    from replay.convert.kitti_files import KittiFormatError, read_ab3dmot_detections

    try:
        return read_ab3dmot_detections(path)
    except KittiFormatError as err:
        raise MetricsError(str(err)) from err


def long_rows(run: SplitRun, *, recording: str = "kitti-val") -> list[dict[str, object]]:
    """compare's long format: recording, strategy, metric (``<class>/<figure>``), value, unit
    (fractions as fractions, counts as counts)."""
    rows: list[dict[str, object]] = []
    for name, by_class in run.figures.items():
        for cls, f in by_class.items():
            for key in FIGURES:
                v = f.values[key]
                count = key in ("IDS", "FRAG", "FP", "FN")
                rows.append({"recording": recording, "strategy": name,
                             "metric": f"{cls.lower()}/{key}",
                             "value": v if count else v / 100.0,
                             "unit": "count" if count else "fraction"})
    for t in run.trackers:
        total_s = sum(t.track_seconds.values())
        total_f = sum(t.frames.values())
        rows.append({"recording": recording, "strategy": t.name, "metric": "fps",
                     "value": total_f / total_s if total_s > 0 else float("nan"),
                     "unit": "frames/s"})
    rows.sort(key=lambda r: (str(r["recording"]), str(r["strategy"]), str(r["metric"])))
    return rows


def _fmt(key: str, v: float) -> str:
    return f"{v:.0f}" if key in ("IDS", "FRAG", "FP", "FN") else f"{v:.2f}"


Figures = Mapping[str, Mapping[str, Mapping[str, float]]]
"""tracker → class → figure (percent; IDS, FRAG, FP, FN counts)."""


def _values(run: SplitRun) -> Figures:
    return {name: {cls: f.values for cls, f in by_class.items()}
            for name, by_class in run.figures.items()}


def markdown_table(run: SplitRun | Figures, *, published: bool = True) -> str:
    """Trackers × classes, with AB3DMOT's published 2020 row beside each class."""
    figures = _values(run) if isinstance(run, SplitRun) else run
    head = "| tracker | class | " + " | ".join(FIGURES) + " |"
    lines = [head, "|---|---|" + "---:|" * len(FIGURES)]
    for cls in CLASSES:
        if published:
            p = PUBLISHED_2020[cls]
            lines.append(f"| *AB3DMOT published (2020, PointRCNN)* | {cls} | "
                         + " | ".join(f"*{_fmt(k, p[k])}*" for k in FIGURES) + " |")
        for name, by_class in figures.items():
            if cls in by_class:
                v = by_class[cls]
                lines.append(f"| {name} | {cls} | " + " | ".join(_fmt(k, v[k]) for k in FIGURES)
                             + " |")
    return "\n".join(lines) + "\n"


def latex_table(run: SplitRun | Figures, *, published: bool = True,
                sequences: int | None = None) -> str:
    """The same table as a LaTeX ``table`` (booktabs)."""
    figures = _values(run) if isinstance(run, SplitRun) else run
    n = len(run.sequences) if isinstance(run, SplitRun) else sequences
    cols = "ll" + "r" * len(FIGURES)
    out = ["\\begin{table}[t]", "\\centering", "\\small", f"\\begin{{tabular}}{{{cols}}}",
           "\\toprule", "Tracker & Class & " + " & ".join(FIGURES) + " \\\\", "\\midrule"]
    for cls in CLASSES:
        if published:
            p = PUBLISHED_2020[cls]
            out.append(f"\\textit{{AB3DMOT (published)}} & {cls} & "
                       + " & ".join(_fmt(k, p[k]) for k in FIGURES) + " \\\\")
        for name, by_class in figures.items():
            if cls in by_class:
                v = by_class[cls]
                out.append(f"{name} & {cls} & " + " & ".join(_fmt(k, v[k]) for k in FIGURES)
                           + " \\\\")
        out.append("\\midrule")
    out[-1] = "\\bottomrule"
    where = f" ({n} sequences)" if n is not None else ""
    out += ["\\end{tabular}",
            f"\\caption{{KITTI tracking val{where}, 3D IoU 0.25, "
            "AB3DMOT's evaluation (sAMOTA/AMOTA/AMOTP over 40 recall points; MOTA, MOTP, "
            "IDS, FRAG, FP, FN at the best threshold).}", "\\end{table}"]
    return "\n".join(out).replace("_", "\\_") + "\n"


def figures_from_long(path: str | Path) -> Figures:
    """The figures back from a ``long.csv`` that :func:`long_rows` wrote."""
    import csv

    out: dict[str, dict[str, dict[str, float]]] = {}
    names = {c.lower(): c for c in CLASSES}
    try:
        with Path(path).open(encoding="utf-8", newline="") as fh:
            for row in csv.DictReader(fh):
                cls, _, key = row["metric"].partition("/")
                if cls not in names or key not in FIGURES:
                    continue
                v = float(row["value"])
                out.setdefault(row["strategy"], {}).setdefault(names[cls], {})[key] = (
                    v if row["unit"] == "count" else 100.0 * v)
    except (OSError, KeyError, ValueError) as err:
        raise MetricsError(f"{path}: not a kitti-val long.csv: {err}") from err
    return out


def is_kitti_val_output(folder: Path) -> bool:
    """A folder ``metrics kitti-val --out`` wrote (``report/long.csv`` of recording
    ``kitti-val``)."""
    long = folder / "report" / "long.csv"
    if not long.is_file():
        return False
    with long.open(encoding="utf-8") as fh:
        fh.readline()
        return fh.readline().startswith("kitti-val,")


def recall_figure(run: SplitRun, out_base: Path) -> list[Path]:
    """sMOTA over recall per class, one line per tracker (PNG 150 dpi and PDF)."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CLASSES), figsize=(4 * len(CLASSES), 3.2), sharey=True)
    for ax, cls in zip(axes, CLASSES, strict=True):
        for name, by_class in run.figures.items():
            if cls not in by_class:
                continue
            c = by_class[cls].result.curve
            if c:
                r = [p[0] for p in c]
                ax.plot(r, [p[1] for p in c], label=f"{name} (sAMOTA "
                        f"{by_class[cls].values['sAMOTA']:.1f})")
        ax.set_title(cls)
        ax.set_xlabel("recall")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("sMOTA")
    fig.tight_layout()
    paths = [out_base.with_suffix(".png"), out_base.with_suffix(".pdf")]
    fig.savefig(paths[0], dpi=150)
    fig.savefig(paths[1])
    plt.close(fig)
    return paths
