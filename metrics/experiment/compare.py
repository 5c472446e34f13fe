"""``fusion-replay compare``: every job of an experiment, cached, combined, reported.

``fusion-replay compare``: every job of an experiment, cached, with one combined ``.rrd`` per
recording (each strategy under ``strategies/<name>/``, a side-by-side blueprint) and the report.
"""

from __future__ import annotations

import copy
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from metrics.errors import MetricsError
from metrics.experiment.config import ExperimentConfig, load_experiment
from metrics.experiment.executors import EXECUTORS, execute
from metrics.experiment.jobs import Job, JobOutput, plan_jobs
from metrics.report import build_report
from metrics.results import (
    EXPERIMENT_FILE,
    RESULT_FILE,
    config_hash,
    package_version,
    remove_partials,
    result_dir,
    write_result_atomic,
)
from replay.config import PipelineConfig, pipeline_from_dict
from replay.errors import OutputError
from replay.outputs import exclusive, output_errors, prepare_dir
from replay.palette import strategy_rgb
from replay.progress import long_step
from replay.runner import Runner

__all__ = ["CompareSummary", "check_names", "compare", "run_experiment"]


@dataclass(frozen=True, slots=True, kw_only=True)
class CompareSummary:
    out_dir: Path
    computed: tuple[tuple[str, str], ...]
    """(recording, strategy) pairs computed by this run."""
    cached: tuple[tuple[str, str], ...]
    result_dirs: tuple[Path, ...]
    rrd_paths: tuple[Path, ...]
    wall_s: float


def _is_cached(final: Path, job: Job) -> bool:
    if not (final / RESULT_FILE).is_file():
        return False
    return not (job.rrd and not (final / "strategy.rrd").is_file())


def _label(job: Job) -> str:
    return f"{job.recording} × {job.strategy}" + (f" (seed {job.seed})" if job.seeded else "")


def run_experiment(
    config: ExperimentConfig,
    out_dir: Path,
    *,
    jobs: int = 1,
    executor: str = "local",
    ray_address: str | None = None,
    force: bool = False,
    rrd: bool = True,
    max_frames: int | None = None,
    strategies: Sequence[str] | None = None,
    on_result: Callable[[Job, Path], None] | None = None,
    progress: Callable[[str], None] | None = None,
    names_checked: bool = False,
) -> CompareSummary:
    """Run every missing (recording, strategy) job, write results and the combined ``.rrd``.

    Every topic and frame of every strategy is checked against every recording first
    (:func:`check_names`; skipped when ``names_checked``): a missing one stops the run before
    anything is written."""
    if executor not in EXECUTORS:
        raise MetricsError(f"unknown executor {executor!r} (allowed: {', '.join(EXECUTORS)})")
    if jobs < 1:
        raise MetricsError("--jobs must be at least 1")
    t0 = time.perf_counter()
    if not names_checked:
        check_names(config, strategies=strategies)
    _prepare(out_dir)
    with exclusive(out_dir, "compare"), output_errors(out_dir):
        return _run_locked(config, out_dir, t0=t0, jobs=jobs, executor=executor,
                           ray_address=ray_address, force=force, rrd=rrd,
                           max_frames=max_frames, strategies=strategies, on_result=on_result,
                           progress=progress)


def check_names(config: ExperimentConfig, *, strategies: Sequence[str] | None = None) -> None:
    """Every topic and frame each strategy's pipeline names, checked against each recording
    (:func:`replay.name_check.check_pipeline_names`) before any job runs: one
    :class:`~replay.errors.ConfigError` naming the experiment file, the strategy's key, the
    name, the recording and its closest names."""
    from replay.errors import FusionReplayError
    from replay.name_check import check_pipeline_names
    from replay.sources import open_recording

    chosen = [config.strategy(s) for s in strategies] if strategies else list(config.strategies)
    for path in config.recordings:
        pipelines = []
        for s in chosen:
            doc = copy.deepcopy(dict(s.pipeline))
            doc["pipeline"] = {**doc["pipeline"], "name": s.name, "recordings": [str(path)]}
            doc["outputs"] = {"log_raw": False}
            try:
                pipelines.append((s.name, pipeline_from_dict(doc, source=config.source)))
            except FusionReplayError as err:
                raise MetricsError(f"{config.source}: strategies.{s.name}: {err}") from err
        rec = open_recording([path], msg_paths=pipelines[0][1].msg_paths if pipelines else ())
        try:
            for name, pipeline in pipelines:
                check_pipeline_names(pipeline, rec, label=str(path),
                                     key=_strategy_key(config, name, pipeline))
        finally:
            rec.close()


def _strategy_key(config: ExperimentConfig, strategy: str,
                  pipeline: PipelineConfig) -> Callable[[str], str]:
    """A key of the strategy's resolved pipeline as the experiment file names it: a shared
    stream's (``pipeline.streams.NAME.topic``, ``ground_truth.NAME``) where the strategy keeps
    it, else ``strategies.NAME (pipeline KEY)``."""

    def key(pipeline_key: str) -> str:
        table, _, rest = pipeline_key.partition(".")
        name, _, field_name = rest.rpartition(".")
        shared = config.stream_keys.get(name)
        if (table in ("streams", "inputs") and field_name == "topic" and shared is not None
                and pipeline.stream(name).topic == shared[1]):
            return shared[0]
        return f"strategies.{strategy} (pipeline {pipeline_key})"

    return key


def _prepare(out_dir: Path) -> None:
    """The output folder and its parts are folders this process can write (one line each
    otherwise)."""
    prepare_dir(out_dir)
    for part in ("results", "rrd", "report"):
        if (out_dir / part).exists() and not (out_dir / part).is_dir():
            raise OutputError(out_dir / part, "is a file, not a folder")


def _run_locked(
    config: ExperimentConfig,
    out_dir: Path,
    *,
    t0: float,
    jobs: int,
    executor: str,
    ray_address: str | None,
    force: bool,
    rrd: bool,
    max_frames: int | None,
    strategies: Sequence[str] | None,
    on_result: Callable[[Job, Path], None] | None,
    progress: Callable[[str], None] | None,
) -> CompareSummary:
    remove_partials(out_dir)
    planned = plan_jobs(config, rrd=rrd, max_frames=max_frames, strategies=strategies)
    finals = {
        (j.recording_sha256, j.strategy, j.config_sha256): result_dir(
            out_dir, recording_sha256=j.recording_sha256, strategy=j.strategy,
            config_sha256=j.config_sha256)
        for j in planned
    }
    todo = [j for j in planned
            if force or not _is_cached(finals[(j.recording_sha256, j.strategy,
                                               j.config_sha256)], j)]
    cached = [(j.recording, j.strategy) for j in planned if j not in todo]
    by_key = {(j.recording_sha256, j.strategy, j.config_sha256): j for j in planned}
    say = progress or (lambda _msg: None)
    say(f"{len(planned)} jobs: {len(cached)} cached, {len(todo)} to run"
        + (f" ({executor}, {jobs} at a time)" if todo else ""))

    def on_output(out: JobOutput) -> None:
        key = (out.recording_sha256, out.strategy, out.config_sha256)
        final = finals[key]
        write_result_atomic(final, out.files)
        job = by_key[key]
        say(f"  {_label(job)}: {out.frames} frames in {out.wall_s:.1f} s")
        if on_result is not None:
            on_result(job, final)

    with long_step("compare: strategies", total=len(todo), unit="job",
                   wanted=progress is not None and bool(todo)) as bar:

        def on_job(out: JobOutput) -> None:
            with bar.external():
                on_output(out)
            bar.update(1)

        execute(todo, executor=executor, n_jobs=jobs, ray_address=ray_address,
                on_output=on_job)
    if todo:
        say(f"{len(todo)} jobs finished: results in {out_dir / 'results'}")
    result_dirs = tuple(finals[(j.recording_sha256, j.strategy, j.config_sha256)]
                        for j in planned)
    listing = {
        "experiment": config.name,
        "source": Path(config.source).name,
        "strategies": [{"name": s.name, "label": s.label, **({"short": s.short} if s.short
                                                              else {})}
                       for s in config.strategies if not strategies or s.name in strategies],
        "results": [str(p.relative_to(out_dir)) for p in result_dirs],
        "recordings": _recordings(config, planned),
        "references": [r.as_dict() for r in config.references],
        "report": config.report.as_dict(),
    }
    tmp = out_dir / (EXPERIMENT_FILE + ".partial")
    tmp.write_text(json.dumps(listing, indent=2) + "\n")
    os.replace(tmp, out_dir / EXPERIMENT_FILE)
    rrd_paths: list[Path] = []
    if rrd:
        rrd_paths = _combine_rrds(config, out_dir, planned, finals, force=force, say=say)
    return CompareSummary(
        out_dir=out_dir, computed=tuple((j.recording, j.strategy) for j in todo),
        cached=tuple(cached), result_dirs=result_dirs, rrd_paths=tuple(rrd_paths),
        wall_s=time.perf_counter() - t0,
    )


def _recordings(config: ExperimentConfig, planned: Sequence[Job]) -> list[dict[str, Any]]:
    """Each recording's name, content hash, role and tags (what the report groups by)."""
    out: dict[str, dict[str, Any]] = {}
    for j in planned:
        path = Path(j.recording_path)
        out.setdefault(j.recording, {"name": j.recording, "sha256": j.recording_sha256,
                                     "role": config.role(path),
                                     "tags": list(config.tags.get(path, ()))})
    return list(out.values())


def _raw_streams(jobs: Sequence[Job]) -> dict[str, Any]:
    """Every topic the strategies read, once: the streams of the strategy with the most, then
    the others' streams of other topics (renamed where the name is taken)."""
    first = max(jobs, key=lambda j: len(j.pipeline["streams"]))
    streams = dict(first.pipeline["streams"])
    topics = {str(s["topic"]) for s in streams.values()}
    for j in jobs:
        for name, spec in j.pipeline["streams"].items():
            if str(spec["topic"]) not in topics:
                streams[name if name not in streams else f"{name}_{j.strategy}"] = spec
                topics.add(str(spec["topic"]))
    return streams


def _raw_part(job: Job, streams: Mapping[str, Any], path: Path) -> None:
    """The raw messages of a recording (every stream of the strategies, and TF), logged once."""
    from replay.rerun_sink import RerunSink

    doc = copy.deepcopy(dict(job.pipeline))
    doc["streams"] = copy.deepcopy(dict(streams))
    doc["pipeline"] = {**doc["pipeline"], "name": "raw", "recordings": [job.recording_path]}
    doc["modules"] = []
    doc["outputs"] = {"log_raw": True}
    config = pipeline_from_dict(doc, source="raw")
    tmp = path.with_name(path.name + ".partial")
    sink = RerunSink(rrd_path=tmp, recording_id=job.rrd_recording_id)
    try:
        with Runner(config, sink=sink) as runner:
            for n, _ in enumerate(runner.frames(), start=1):
                if job.max_frames and n >= job.max_frames:
                    break
    finally:
        sink.close()
    os.replace(tmp, path)


def _combine_rrds(config: ExperimentConfig, out_dir: Path, planned: Sequence[Job],
                  finals: Mapping[tuple[str, str, str], Path], *, force: bool,
                  say: Callable[[str], None]) -> list[Path]:
    from replay.rerun_sink import merge_rrds, strategy_blueprint_rrd

    rrd_dir = out_dir / "rrd"
    rrd_dir.mkdir(exist_ok=True)
    by_rec: dict[str, list[Job]] = {}
    for j in planned:
        if j.rrd:  # a seeded strategy's first run only
            by_rec.setdefault(j.recording, []).append(j)
    written = []
    for rec, jobs in sorted(by_rec.items()):
        parts_dir = rrd_dir / "parts"
        parts_dir.mkdir(exist_ok=True)
        streams = _raw_streams(jobs)
        raw_key = config_hash({"streams": streams, "max_frames": jobs[0].max_frames,
                               "version": package_version()})[:12]  # fmt: skip
        raw = parts_dir / f"{jobs[0].recording_sha256[:12]}-raw-{raw_key}.rrd"
        if force or not raw.is_file():
            first = max(jobs, key=lambda j: len(j.pipeline["streams"]))
            _raw_part(first, streams, raw)
        series = [f"errors/{m['name']}/" + ("rmse_m" if m["kind"] == "range" else str(m["key"]))
                  for m in jobs[0].metrics if m["kind"] in ("range", "scalar")]
        truth_topics = sorted({str(jobs[0].pipeline["streams"][m["truth"]]["topic"])
                               for m in jobs[0].metrics if m["kind"] == "range"})
        map_outputs = sorted({str(m["pred_key"]) for m in jobs[0].metrics if m["kind"] == "map"})
        scan_outputs = {j.strategy: str(m["pred_key"]) for j in jobs for m in j.metrics
                        if m["kind"] == "range"}
        blueprint = parts_dir / f"{jobs[0].recording_sha256[:12]}-blueprint.rrd"
        strategy_blueprint_rrd(
            blueprint, recording_id=jobs[0].rrd_recording_id,
            strategies=[j.strategy for j in jobs],
            truth_entities=[_topic_path(t) for t in truth_topics],
            product_entities={
                j.strategy: [_product_path(scan_outputs.get(j.strategy, ""), j)]
                + [_product_path(k, j) for k in map_outputs] for j in jobs
            },
            error_series=series,
            image_entities=[_product_path(k, j) for j in jobs for k in map_outputs],
            labels={j.strategy: j.label for j in jobs},
            colors={j.strategy: strategy_rgb(j.order) for j in jobs},
        )
        parts = [raw] + [finals[(j.recording_sha256, j.strategy, j.config_sha256)]
                         / "strategy.rrd" for j in jobs] + [blueprint]
        target = rrd_dir / f"{rec}.rrd"
        merge_rrds(parts, target)
        say(f"  {target}")
        written.append(target)
    return written


def _topic_path(topic: str) -> str:
    return "topics/" + "/".join(p for p in topic.split("/") if p)


def _product_path(key: str, job: Job) -> str:
    if not key:
        return ""
    if key in job.pipeline["streams"]:
        return _topic_path(str(job.pipeline["streams"][key]["topic"]))
    module, _, output = key.partition(".")
    return f"strategies/{job.strategy}/modules/{module}/{output}"


@click.command(name="compare")
@click.argument("experiment", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Output folder (results cache, .rrd files, report).")
@click.option("--jobs", "-j", type=int, default=1, show_default=True,
              help="(recording, strategy) pairs run at once (local processes or Ray tasks).")
@click.option("--executor", type=click.Choice(EXECUTORS), default="local", show_default=True,
              help="Where the strategies run: local processes (--jobs) or a Ray cluster.")
@click.option("--ray-address", default=None, help="Ray cluster address (default: local Ray).")
@click.option("--force", is_flag=True, help="Recompute cached results.")
@click.option("--max-frames", type=int, default=None,
              help="Only the first N frames of each recording (overrides the file).")
@click.option("--strategy", "strategies", multiple=True, help="Run only these strategies.")
@click.option("--no-rrd", is_flag=True, help="Do not write the combined Rerun recordings.")
@click.option("--no-report", is_flag=True, help="Do not build DIR/report at the end.")
def compare(experiment: Path, out_dir: Path, jobs: int, executor: str, ray_address: str | None,
            force: bool, max_frames: int | None, strategies: tuple[str, ...], no_rrd: bool,
            no_report: bool) -> None:
    """Run every strategy of EXPERIMENT on every recording; cache, combine, report."""
    config = load_experiment(experiment)

    def say(msg: str) -> None:
        click.echo(msg, err=True)

    check_names(config, strategies=strategies or None)  # before anything is written
    _prepare(out_dir)
    # One lock over the run and its report (re-entrant: run_experiment takes it too).
    with exclusive(out_dir, "compare"), output_errors(out_dir):
        summary = run_experiment(config, out_dir, jobs=jobs, executor=executor,
                                 ray_address=ray_address, force=force, rrd=not no_rrd,
                                 max_frames=max_frames, strategies=strategies or None,
                                 progress=say, names_checked=True)
        say(f"{len(summary.computed)} computed, {len(summary.cached)} cached in "
            f"{summary.wall_s:.1f} s")
        if not no_report:
            rep = build_report([out_dir], out_dir / "report", seed=config.seed,
                               resamples=config.bootstrap_resamples,
                               confidence=config.confidence)
            click.echo(rep.markdown_table)
            say(f"report: {rep.report_md}")
        else:
            say(f"results: {out_dir}/ (no report: `fusion-replay report {out_dir} --out DIR` "
                "builds it)")
