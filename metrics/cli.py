"""``fusion-replay metrics …``: a click group; each sub-command is one function.

Import-light: only click at import time; the scoring modules load when a command runs. To add a
command, write one ``@metrics.command("name")`` function here (or register one from another
module with ``metrics.add_command``).
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import click

from metrics.errors import MetricsError

if TYPE_CHECKING:
    from metrics.evaluation import BenchmarkResult
    from metrics.report.cells import Cell
    from metrics.tracking import TrackingResult

__all__ = ["metrics"]


@click.group(name="metrics")
def metrics() -> None:
    """Score predictions against ground truth."""


def _no_nan(obj: Any) -> Any:
    """JSON has no NaN: undefined values (e.g. a range error without ranges) become null."""
    if isinstance(obj, dict):
        return {k: _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj


def _json_value(v: float | int) -> float | int:
    return int(v) if isinstance(v, int) else float(v)


def _summary(result: TrackingResult, *, curves: bool) -> dict[str, Any]:
    out: dict[str, Any] = {k: _json_value(v) for k, v in result.summary().items()}
    if curves:
        out["curves"] = result.curves()
    return out


def _class_json(
    sequences: dict[str, TrackingResult], combined: TrackingResult, *, curves: bool
) -> dict[str, Any]:
    if len(sequences) == 1:
        return _summary(combined, curves=curves)
    return {
        "sequences": {name: _summary(r, curves=curves) for name, r in sequences.items()},
        "combined": _summary(combined, curves=curves),
    }


def _bootstrap(
    result: BenchmarkResult, *, n_resamples: int, unit: str | None, seed: int
) -> tuple[str, dict[str, Cell]]:
    """Intervals of the class-combined row. Units: whole sequences (``sequence``, the default
    with at least 5), moving blocks of frames within each sequence (``block``, the default
    with fewer: consecutive frames are correlated), or single frames (``frame``: blocks of one,
    the i.i.d. bootstrap, too narrow for correlated frames). Fewer than 5 independent units:
    no interval; a point on its interval's edge: said so."""
    import numpy as np

    from metrics.bootstrap import HEADLINE_METRICS
    from metrics.report.cells import block_lengths, interval_cell
    from metrics.report.data import Pool, TrackingData

    multi = len(result.classes) > 1
    data = {
        (f"{cls}/{name}" if multi else name): seq
        for cls, c in result.classes.items()
        for name, seq in c.data.items()
    }
    chosen = unit or ("sequence" if len(data) >= 5 else "block")
    pool, kind = Pool(), TrackingData()
    rows, series = {}, {}
    for k, (name, seq) in enumerate(data.items()):
        pool.payload[(0, k)] = {"all": seq}
        n_gt = np.array([len(g) for g in seq.gt_ids], dtype=np.float64)
        n_pred = np.array([len(p) for p in seq.pred_ids], dtype=np.float64)
        t = np.arange(seq.num_frames, dtype=np.float64)
        rows[name] = np.stack([np.zeros_like(t), np.full_like(t, k), t, n_gt, n_pred], axis=1)
        series[name] = [n_gt + n_pred]
    lengths = block_lengths(series) if chosen == "block" else dict.fromkeys(data, 1)
    params = {"core_threshold": 0.5 if result.similarity == "center" else result.threshold}
    cells = {
        m: interval_cell(rows, kind.statistic(m, pool, params), per_frame=chosen != "sequence",
                         lengths=lengths, counts={}, resamples=n_resamples, confidence=0.95,
                         seed=seed)
        for m in HEADLINE_METRICS
    }  # fmt: skip
    method = next(iter(cells.values())).method
    return f"{chosen}: {method}", cells


def _ci_json(unit: str, intervals: dict[str, Cell], n_resamples: int) -> dict[str, Any]:
    out: dict[str, Any] = {"unit": unit.partition(":")[0], "method": unit,
                           "resamples": n_resamples}
    for k, v in intervals.items():
        out[k] = {"value": v.value, "low": v.low if v.meaningful else None,
                  "high": v.high if v.meaningful else None, "confidence": 0.95,
                  "resamples": n_resamples, "units": v.n, "meaningful": v.meaningful,
                  "note": v.note}  # fmt: skip
    return out


def _ci_text(unit: str, intervals: dict[str, Cell], n_resamples: int) -> str:
    head = f"bootstrap ({n_resamples} resamples; {unit}; 95% interval), combined row:"
    rows = []
    for k, v in intervals.items():
        ci = f"[{100 * v.low:.1f}, {100 * v.high:.1f}]" if v.meaningful else "no interval"
        rows.append(f"  {k:<5} {100 * v.value:5.1f}  {ci}" + (f"  ({v.note})" if v.note else ""))
    return "\n".join([head, *rows])


def _render(
    result: BenchmarkResult,
    *,
    as_json: bool,
    per_class: bool,
    curves: bool,
    ci: tuple[str, dict[str, Cell], int] | None = None,
) -> str:
    from metrics.tables import format_track_table
    from metrics.tracking import combine_results

    classes = result.classes
    names = list(next(iter(classes.values())).sequences)
    overall = combine_results([c.combined for c in classes.values()])
    doc: dict[str, Any]
    if len(classes) == 1 or not per_class:
        # One table: classes combined by summing detections (TrackEval's det-averaged rule).
        seqs = {n: combine_results([c.sequences[n] for c in classes.values()]) for n in names}
        if as_json:
            doc = _class_json(seqs, overall, curves=curves)
            if ci is not None:
                doc["bootstrap"] = _ci_json(*ci)
            return json.dumps(doc, indent=2)
        rows = [(n, r.summary()) for n, r in seqs.items()]
        if len(rows) > 1:
            rows.append(("COMBINED", overall.summary()))
        text = format_track_table(rows)
        return text if ci is None else f"{text}\n\n{_ci_text(*ci)}"
    if as_json:
        doc = {
            "classes": {
                k: _class_json(c.sequences, c.combined, curves=curves) for k, c in classes.items()
            },
            "combined": _summary(overall, curves=curves),
        }
        if ci is not None:
            doc["bootstrap"] = _ci_json(*ci)
        return json.dumps(doc, indent=2)
    blocks = []
    for cls, c in classes.items():
        rows = [(n, r.summary()) for n, r in c.sequences.items()]
        if len(rows) > 1:
            rows.append(("COMBINED", c.combined.summary()))
        blocks.append(f"[{cls}]\n{format_track_table(rows)}")
    blocks.append(f"[all classes]\n{format_track_table([('COMBINED', overall.summary())])}")
    if ci is not None:
        blocks.append(_ci_text(*ci))
    return "\n\n".join(blocks)


@metrics.command("track")
@click.option("--gt", "gt", multiple=True, help="Ground-truth file or directory (repeatable).")
@click.option("--pred", "pred", multiple=True, help="Prediction file or directory, in order.")
@click.option(
    "--recording",
    "recordings",
    multiple=True,
    help="Score two topics of a recording instead of files (repeatable: one sequence each).",
)
@click.option("--gt-topic", default=None, help="With --recording: the ground-truth topic.")
@click.option("--pred-topic", default=None, help="With --recording: the predictions topic.")
@click.option(
    "--tolerance-ms", type=float, default=0.0, show_default=True,
    help="With --recording: pair prediction and ground-truth stamps this close.",
)  # fmt: skip
@click.option(
    "--format", "fmt", type=click.Choice(["mot", "kitti"]), default="mot", show_default=True,
    help="MOTChallenge (frame, id, box, …) or KITTI tracking files.",
)
@click.option(
    "--similarity",
    type=click.Choice(["iou2d", "iou3d", "bev", "center"]),
    default="iou2d",
    show_default=True,
    help="Image-box IoU, 3D-box IoU, bird's-eye-view IoU or centre distance (--threshold).",
)
@click.option(
    "--threshold", type=float, default=None,
    help="Match threshold: similarity for IoUs (default 0.5); metres for center (default 2).",
)  # fmt: skip
@click.option("--classes", default=None, help="Comma-separated classes (KITTI: car,pedestrian).")
@click.option(
    "--benchmark", "mot_benchmark", type=click.Choice(["auto", "MOT15", "MOT16", "MOT17", "MOT20"]),
    default="auto", show_default=True,
    help="MOTChallenge preprocessing rules (TrackEval's). auto: MOT15 for 2015-layout ground "
    "truth (no class column, or world x, y, z in columns 8-10), MOT20 for a path naming it, "
    "else MOT17.",
)  # fmt: skip
@click.option(
    "--json", "as_json", is_flag=True, help="Print the numbers as JSON (fractions 0..1, counts)."
)
@click.option("--per-class", is_flag=True, help="One table (or JSON block) per class.")
@click.option("--curves", is_flag=True, help="Add HOTA's per-alpha curves to the JSON.")
@click.option(
    "--bootstrap",
    "n_boot",
    type=click.IntRange(min=0),
    default=0,
    help="Bootstrap resamples for confidence intervals of the combined row (0: none).",
)
@click.option(
    "--bootstrap-unit",
    type=click.Choice(["sequence", "block", "frame"]),
    default=None,
    help="Resample whole sequences (default with 5 or more), moving blocks of frames within "
    "each (default with fewer), or single frames (i.i.d., too narrow for correlated frames).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Bootstrap seed.")
def track(
    gt: tuple[str, ...],
    pred: tuple[str, ...],
    recordings: tuple[str, ...],
    gt_topic: str | None,
    pred_topic: str | None,
    tolerance_ms: float,
    fmt: str,
    similarity: str,
    threshold: float | None,
    classes: str | None,
    mot_benchmark: str,
    as_json: bool,
    per_class: bool,
    curves: bool,
    n_boot: int,
    bootstrap_unit: str | None,
    seed: int,
) -> None:
    """CLEAR MOT, IDF1 and HOTA of tracker output against ground truth."""
    from metrics.evaluation import evaluate_benchmark, evaluate_recording_benchmark, pair_inputs

    if recordings:
        if gt or pred:
            raise click.UsageError("give either --recording or --gt/--pred, not both")
        if not gt_topic or not pred_topic:
            raise click.UsageError("--recording needs --gt-topic and --pred-topic")
        result = evaluate_recording_benchmark(
            recordings,
            gt_topic=gt_topic,
            pred_topic=pred_topic,
            similarity=similarity,
            threshold=threshold,
            tolerance_ns=round(tolerance_ms * 1e6),
            per_class=per_class,
        )
    else:
        if not gt or not pred:
            raise click.UsageError("give --gt and --pred (or --recording with topics)")
        pairs = pair_inputs(gt, pred, fmt=fmt)  # type: ignore[arg-type]
        cls_list = [c.strip().lower() for c in classes.split(",") if c.strip()] if classes else None
        result = evaluate_benchmark(
            pairs,
            fmt=fmt,  # type: ignore[arg-type]
            similarity=similarity,
            threshold=threshold,
            classes=cls_list,
            mot_benchmark=mot_benchmark,  # type: ignore[arg-type]
        )
    ci = None
    if n_boot:
        ci = (*_bootstrap(result, n_resamples=n_boot, unit=bootstrap_unit, seed=seed), n_boot)
    click.echo(_render(result, as_json=as_json, per_class=per_class, curves=curves, ci=ci))


@metrics.command("detect")
@click.option("--gt", "gt", multiple=True, required=True, help="Ground truth (one scene per pair).")
@click.option("--pred", "pred", multiple=True, required=True, help="Predictions, paired in order.")
@click.option(
    "--format", "fmt", type=click.Choice(["kitti", "kitti-object", "mot"]), default="kitti",
    show_default=True, help="kitti: tracking label_02 files; kitti-object: label_2 files or dirs.",
)  # fmt: skip
@click.option(
    "--similarity", type=click.Choice(["iou2d", "iou3d", "bev", "center"]), default="iou2d",
    show_default=True, help="As for 'track': how a detection and a true box are compared.",
)  # fmt: skip
@click.option("--threshold", type=float, default=None, help="As for 'track'.")
@click.option("--class-agnostic", is_flag=True, help="Match across classes.")
@click.option("--json", "as_json", is_flag=True, help="Print the numbers as JSON.")
def detect(
    gt: tuple[str, ...],
    pred: tuple[str, ...],
    fmt: str,
    similarity: str,
    threshold: float | None,
    class_agnostic: bool,
    as_json: bool,
) -> None:
    """Precision / false-positive rate / miss rate per class and scene, and range errors."""
    from pathlib import Path

    from metrics.detection import DetectionResult, format_detection_table
    from metrics.evaluation import SequencePair, evaluate_detection_benchmark, pair_inputs

    if fmt == "kitti-object":
        if len(gt) != len(pred):
            raise MetricsError(f"{len(gt)} --gt but {len(pred)} --pred: give them in pairs")
        pairs = [
            SequencePair(name=Path(g).stem if Path(g).is_file() else Path(g).resolve().parent.name
                         or Path(g).name, gt_path=Path(g), pred_path=Path(p))
            for g, p in zip(gt, pred, strict=True)
        ]  # fmt: skip
    else:
        pairs = pair_inputs(gt, pred, fmt="mot" if fmt == "mot" else "kitti")
    results = evaluate_detection_benchmark(
        pairs,
        fmt=fmt,  # type: ignore[arg-type]
        similarity=similarity,
        threshold=threshold,
        class_aware=not class_agnostic,
    )
    if as_json:
        combined = DetectionResult.combine(results.values())
        doc = {
            "scenes": {
                s: {c: v.summary() for c, v in r.per_class.items()} for s, r in results.items()
            },
            "combined": {c: v.summary() for c, v in combined.per_class.items()},
            "all": combined.total.summary(),
        }
        click.echo(json.dumps(_no_nan(doc), indent=2))
        return
    click.echo(format_detection_table(results))



_DELTA_UNITS = {"f": "frames", "m": "metres", "d": "degrees", "r": "radians"}
_RELATION_TEXT = {
    "trans_part": "translation part",
    "rot_part": "rotation part",
    "full": "full transformation",
    "angle_rad": "rotation angle in radians",
    "angle_deg": "rotation angle in degrees",
    "point_distance": "point distance",
    "point_distance_error_ratio": "point distance error ratio",
}
_ALIGN_TEXT = {
    "se3": "with SE(3) Umeyama alignment",
    "sim3": "with Sim(3) Umeyama alignment",
    "scale": "scale corrected",
    "origin": "with origin alignment",
    "none": "not aligned",
}


def _traj_text(report: Any, gt: str, pred: str) -> str:
    """evo's summary: the title, what was matched, then the statistics."""
    err, s = report.error, report.settings
    unit = f" ({err.unit})" if err.unit else ""
    head = f"{err.metric.upper()} w.r.t. {_RELATION_TEXT[err.pose_relation]}{unit}, "
    head += _ALIGN_TEXT[s.align]
    if err.metric == "rpe":
        pairs = "all pairs" if s.all_pairs else "consecutive pairs"
        head += f"\nfor delta = {s.delta:g} ({s.delta_unit}) using {pairs}"
    scored = "pairs" if err.metric == "rpe" else "poses"
    lines = [
        head,
        f"reference {gt}: {report.reference_poses} poses; estimate {pred}: "
        f"{report.estimate_poses} poses; {report.matched_poses} matched (max. time difference "
        f"{s.max_diff_s} s, offset {s.offset_s} s); {err.stats.n} {scored} scored",
    ]
    lines += [f"{k:>8}  {v:.6f}" for k, v in sorted(err.stats.as_dict().items())]
    return "\n".join(lines)


@metrics.command("traj")
@click.option("--gt", "gt", required=True, help="Reference: a TUM/KITTI file or a recording.")
@click.option("--pred", "pred", required=True, help="Estimate: a TUM/KITTI file or a recording.")
@click.option(
    "--format", "fmt", type=click.Choice(["tum", "kitti", "recording"]), default=None,
    help="Format of both (default: recording when a topic is given, else the file's own).",
)  # fmt: skip
@click.option(
    "--topic", default=None,
    help="Topic of both recordings: pose, odometry, or a TF chain /tf:PARENT.CHILD.",
)  # fmt: skip
@click.option("--gt-topic", default=None, help="Topic of the reference recording.")
@click.option("--pred-topic", default=None, help="Topic of the estimate recording.")
@click.option("--metric", type=click.Choice(["ape", "rpe"]), default="ape", show_default=True,
              help="Absolute pose error (evo_ape) or relative pose error (evo_rpe).")
@click.option(
    "--pose-relation", default="trans_part", show_default=True,
    type=click.Choice(list(_RELATION_TEXT)), help="What of the error pose is measured (evo -r).",
)  # fmt: skip
@click.option(
    "--align", "align", type=click.Choice(list(_ALIGN_TEXT)), default="none", show_default=True,
    help="Umeyama SE(3) (evo -a), Sim(3) (-as), scale only (-s), first pose (--align_origin).",
)  # fmt: skip
@click.option(
    "--n-to-align", type=int, default=-1, show_default=True,
    help="Align on the first N poses (-1: all).",
)  # fmt: skip
@click.option(
    "--max-diff-s", type=float, default=0.01, show_default=True,
    help="Max. time difference of associated poses (s).",
)  # fmt: skip
@click.option(
    "--offset-s", type=float, default=0.0, show_default=True,
    help="Added to the estimate's stamps before associating (s).",
)  # fmt: skip
@click.option("--delta", type=float, default=1.0, show_default=True, help="RPE: pair distance.")
@click.option(
    "--delta-unit", type=click.Choice(list(_DELTA_UNITS)), default="f", show_default=True,
    help="RPE: frames, metres, degrees, radians.",
)  # fmt: skip
@click.option(
    "--rel-delta-tol", type=float, default=0.1, show_default=True,
    help="RPE with --all-pairs: relative tolerance of the delta.",
)  # fmt: skip
@click.option("--all-pairs", is_flag=True, help="RPE: every pair delta apart, not consecutive.")
@click.option("--pairs-from-reference", is_flag=True, help="RPE: choose pairs on the reference.")
@click.option(
    "--tf-rate-hz", type=float, default=10.0, show_default=True,
    help="TF chains: lookups per second (evo's tf_cache_lookup_frequency).",
)  # fmt: skip
@click.option(
    "--json", "as_json", is_flag=True,
    help="Print rmse, mean, median, std, min, max, sse, N and the settings as JSON.",
)  # fmt: skip
@click.option(
    "--plot", "plot_dir", default=None,
    help="Write trajectories.png, error_path.png and error_time.png into this folder.",
)  # fmt: skip
def traj(
    gt: str, pred: str, fmt: str | None, topic: str | None, gt_topic: str | None,
    pred_topic: str | None, metric: str, pose_relation: str, align: str, n_to_align: int,
    max_diff_s: float, offset_s: float, delta: float, delta_unit: str, rel_delta_tol: float,
    all_pairs: bool, pairs_from_reference: bool, tf_rate_hz: float, as_json: bool,
    plot_dir: str | None,
) -> None:  # fmt: skip
    """Absolute / relative trajectory error (APE / RPE) as evo computes it."""
    from metrics.errors import MetricsError
    from metrics.trajectory import TrajectorySettings, evaluate_trajectory
    from metrics.trajectory_io import read_trajectory

    if topic is not None and (gt_topic or pred_topic):
        raise click.UsageError("give --topic (both) or --gt-topic/--pred-topic, not both")
    gt_topic, pred_topic = gt_topic or topic, pred_topic or topic
    if fmt == "recording" and (gt_topic is None or pred_topic is None):
        raise MetricsError("--format recording needs --topic or both --gt-topic and --pred-topic")
    settings = TrajectorySettings(
        metric=metric, pose_relation=pose_relation, align=align,  # type: ignore[arg-type]
        n_to_align=n_to_align, max_diff_s=max_diff_s, offset_s=offset_s, delta=delta,
        delta_unit=_DELTA_UNITS[delta_unit], rel_delta_tol=rel_delta_tol,  # type: ignore[arg-type]
        all_pairs=all_pairs, pairs_from_reference=pairs_from_reference,
    )  # fmt: skip
    kw: dict[str, Any] = {"fmt": fmt, "tf_rate_hz": tf_rate_hz}
    report = evaluate_trajectory(
        read_trajectory(gt, topic=gt_topic, **kw),
        read_trajectory(pred, topic=pred_topic, **kw),
        settings,
    )
    if plot_dir is not None:
        _traj_plots(report, plot_dir)
    if as_json:
        click.echo(json.dumps(_no_nan(report.as_dict()), indent=2))
        return
    gt_label = f"{gt} {gt_topic}" if gt_topic else gt
    click.echo(_traj_text(report, gt_label, f"{pred} {pred_topic}" if pred_topic else pred))


def _traj_plots(report: Any, plot_dir: str) -> None:
    from pathlib import Path

    from metrics.trajectory_plot import (
        plot_error_along_path,
        plot_error_over_time,
        plot_trajectories,
    )

    out = Path(plot_dir)
    out.mkdir(parents=True, exist_ok=True)
    e = report.error
    name = e.estimate.name or "estimate"
    plot_trajectories(e.reference, {name: e.estimate}, path=out / "trajectories.png")
    plot_error_along_path(e, path=out / "error_path.png")
    plot_error_over_time({name: e}, path=out / "error_time.png")
    click.echo(f"wrote {out}/ (trajectories.png, error_path.png, error_time.png)", err=True)


@metrics.command("calibration")
@click.argument("recording", type=click.Path(dir_okay=False))
@click.argument("calibrations", nargs=-1, required=True, type=click.Path())
@click.option("--truth-topic", default="/ground_truth/tf_static", show_default=True,
              help="The recording's true sensor poses (TFMessage).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the Markdown table here (a .tex beside it: the LaTeX table).")
@click.option("--json", "as_json", is_flag=True, help="Print the errors per sensor as JSON.")
def calibration(recording: str, calibrations: tuple[str, ...], truth_topic: str,
                out: str | None, as_json: bool) -> None:
    """Score calibration folders ('calibrate solve') against a simulated rig's truth: rotation
    and translation error per sensor, reprojection error, one table row per folder."""
    from pathlib import Path

    from metrics.calibration import (
        methods_summary,
        read_calibration,
        score_calibration,
        truth_from_recording,
    )
    from metrics.report.latex import latex_table
    from metrics.report.tables import markdown_table

    truth = truth_from_recording(recording, topic=truth_topic)
    scores = [score_calibration(read_calibration(c), truth, source=c) for c in calibrations]
    summary = methods_summary(scores, scope=Path(recording).name)
    text = markdown_table(summary)
    if out is not None:
        target = Path(out)
        target.parent.mkdir(parents=True, exist_ok=True)
        tex = latex_table(summary, caption="Calibration errors against the truth of "
                          f"{Path(recording).name}")
        for path, body in ((target, text), (target.with_suffix(".tex"), tex)):
            tmp = path.with_name(path.name + ".partial")
            tmp.write_text(body)
            tmp.replace(path)
    if as_json:
        click.echo(json.dumps([s.as_dict() for s in scores], indent=2))
        return
    click.echo(text)
    for s in scores:
        click.echo(f"{s.method}: " + ", ".join(
            f"{e.name} {e.rotation_deg:.3f}° {e.translation_mm:.1f} mm" for e in s.sensors))


def _register() -> None:
    from metrics.kitti_val_cli import kitti_val

    metrics.add_command(kitti_val)


_register()
