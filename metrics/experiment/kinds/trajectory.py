"""The ``trajectory`` metric kind: APE / RPE of a strategy's poses against a reference, as evo.

::

    [metrics.odom]
    kind = "trajectory"
    pred = "pose"                  # Pose products of the strategy (an output alias), or a
                                   # stream of the pipeline (its topic is read from the recording)
    truth = "gt_pose"              # a stream or [ground_truth] name: the reference topic
    metric = "ape"                 # or "rpe"
    pose_relation = "trans_part"   # evo's -r
    align = "se3"                  # none (evo's default), se3, sim3, scale, origin
    max_diff_s = 0.01              # association (evo's --t_max_diff)
    delta = 1.0                    # RPE: the pairs' distance
    delta_unit = "frames"          # frames, metres, degrees or radians

It calls :func:`metrics.trajectory_io.score_recording_trajectory` once per (recording,
strategy): the summary holds evo's ``rmse, mean, median, std, min, max`` (and ``n``), and
``frames.parquet`` one row per error (``frame`` is the pose's stamp in ns, so two strategies'
errors pair by time) for the report's block bootstrap. The alignment is fitted once on all
poses; the bootstrap resamples the errors of that alignment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup
from replay.products import Pose

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "TrajectoryKind", "TrajectoryScorer"]

SETTINGS = ("metric", "pose_relation", "align", "n_to_align", "max_diff_s", "offset_s", "delta",
            "delta_unit", "rel_delta_tol", "all_pairs", "pairs_from_reference")
STATS = ("rmse", "mean", "median", "std", "min", "max")


class TrajectoryScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat], ctx: JobContext) -> None:
        super().__init__(spec, stats)
        self.recording = ctx.recording_path
        self.reference_topic = str(ctx.streams[str(spec["truth"])]["topic"])
        stream = ctx.streams.get(self.pred_key)
        self.estimate_topic = str(stream["topic"]) if stream is not None else None
        self.settings = {k: spec[k] for k in SETTINGS if k in spec}
        self.poses: list[Pose] = []
        self.first_ns: int | None = None
        self.last_ns = 0
        self._unit = "m"

    def update(self, result: FrameResult) -> None:
        stamp = int(result.stamp_ns)
        self.first_ns = stamp if self.first_ns is None else self.first_ns
        self.last_ns = stamp
        if self.estimate_topic is None:
            pose = lookup(result, self.pred_key)
            if isinstance(pose, Pose):
                self.poses.append(pose)

    def _estimate(self) -> Any:
        """The strategy's poses, or the estimate topic's poses within the frames replayed."""
        from metrics.trajectory_io import trajectory_from_recording
        from replay.sources import open_recording

        if self.estimate_topic is None:
            return self.poses
        with open_recording(self.recording) as rec:
            est = trajectory_from_recording(rec, self.estimate_topic)
        if est.stamps_s is None or self.first_ns is None:
            return est
        tol = float(self.settings.get("max_diff_s", 0.01))
        keep = (est.stamps_s >= self.first_ns / 1e9 - tol) & (est.stamps_s <= self.last_ns / 1e9
                                                                + tol)
        return est.subset([i for i, k in enumerate(keep) if k])

    def summary(self) -> dict[str, float]:
        from metrics.trajectory import TrajectorySettings
        from metrics.trajectory_io import RecordingTrajectoryConfig, score_recording_trajectory

        if self.first_ns is None or (self.estimate_topic is None and not self.poses):
            return dict.fromkeys((*STATS, "n"), math.nan)
        try:
            report = score_recording_trajectory(
                self.recording, RecordingTrajectoryConfig(
                    reference_topic=self.reference_topic,
                    settings=TrajectorySettings(**self.settings)),
                estimate=self._estimate())  # fmt: skip
        except MetricsError as err:
            raise MetricsError(f"metric {self.name}: {err}") from err
        e = report.error
        self._unit = e.unit
        stamps = e.stamps_s if e.stamps_s is not None else range(len(e.errors))
        for k, (t, v) in enumerate(zip(stamps, e.errors, strict=True)):
            ns = round(float(t) * 1e9) if e.stamps_s is not None else k
            self.rows.append((int(ns), int(ns), "error", float(v)))
        stats = e.stats.as_dict()
        return {**{k: float(stats[k]) for k in STATS}, "n": float(e.stats.n)}

    def stat_specs(self) -> tuple[Stat, ...]:
        unit = "percent" if self._unit == "%" else self._unit  # evo's % is ×100 already
        name = "APE" if self.settings.get("metric", "ape") == "ape" else "RPE"
        return tuple((s, f"{name} {s.upper() if s == 'rmse' else s}", unit, "lower")
                     for s in ("rmse", "mean", "median", "max"))

    def definitions(self) -> dict[str, str]:
        s = self.settings
        what = (f"{'APE' if s.get('metric', 'ape') == 'ape' else 'RPE'} "
                f"({s.get('pose_relation', 'trans_part')}) of the estimate against "
                f"{self.reference_topic}, associated within {s.get('max_diff_s', 0.01)} s and "
                f"aligned {s.get('align', 'none')} as evo does")
        return {"rmse": f"root mean square of the {what}", "mean": f"mean of the {what}",
                "median": f"median of the {what}", "max": f"largest {what}"}


class TrajectoryKind(MetricKind):
    name = "trajectory"
    keys = ("kind", "pred", "truth", "label", *SETTINGS)
    stats = tuple((s, s, "m", "lower") for s in ("rmse", "mean", "median", "max"))

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        from metrics.trajectory import TrajectorySettings

        if table.get("truth") not in ctx.streams:
            raise ctx.error(f"metrics.{metric}.truth",
                            f"{table.get('truth')!r} is not a stream or ground_truth name")
        try:
            TrajectorySettings(**{k: table[k] for k in SETTINGS if k in table})
        except (MetricsError, TypeError) as err:
            raise ctx.error(f"metrics.{metric}", str(err)) from err

    def column_stats(self, table: Mapping[str, Any]) -> tuple[str, ...]:
        return ("rmse", "mean", "median", "max")

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return TrajectoryScorer(spec, self.stats, ctx)


KIND = TrajectoryKind()
