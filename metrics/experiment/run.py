"""One job: run a strategy over a recording, score every metric, return the result's files."""

from __future__ import annotations

import copy
import io
import json
import math
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from metrics.experiment import kinds
from metrics.experiment.errors import ExperimentError
from metrics.experiment.jobs import Job, JobOutput
from metrics.experiment.kinds.base import JobContext, Scorer
from metrics.results import FRAMES_FILE, RESULT_FILE, SAMPLES_FILE, TRACKS_FILE, package_version
from replay.config import PipelineConfig, pipeline_from_dict
from replay.errors import FusionReplayError
from replay.runner import Runner

__all__ = ["job_pipeline", "run_job"]


def _git_commit(cwd: Path) -> str | None:
    try:
        proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                              text=True, timeout=10, check=False)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    return proc.stdout.strip() or None if proc.returncode == 0 else None


def _parquet(columns: Mapping[str, Sequence[Any]], schema: Mapping[str, Any]) -> bytes:
    import polars as pl

    df = pl.DataFrame(dict(columns), schema=dict(schema))
    buf = io.BytesIO()
    df.write_parquet(buf, statistics=False)
    return buf.getvalue()


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(seed)


def job_pipeline(job: Job) -> PipelineConfig:
    """The strategy's pipeline over the job's recording (raw messages not logged)."""
    doc = copy.deepcopy(dict(job.pipeline))
    doc["pipeline"] = {**doc["pipeline"], "name": job.strategy,
                       "recordings": [job.recording_path]}  # fmt: skip
    doc["outputs"] = {"log_raw": False}
    try:
        return pipeline_from_dict(doc, source=f"strategy {job.strategy}")
    except FusionReplayError as err:
        raise ExperimentError(job.recording, f"strategy {job.strategy}", str(err)) from err


def _run(job: Job, scorers: Sequence[Scorer], files: dict[str, bytes]) -> int:
    """Step the strategy's pipeline over the recording, feeding the scorers; the number of
    frames. Writes the strategy's ``.rrd`` into ``files`` when the job asks for it."""
    config = job_pipeline(job)
    frames = 0
    with tempfile.TemporaryDirectory(prefix="fusion-replay-job-") as tmp:
        sink = None
        rrd_part = Path(tmp) / "strategy.rrd"
        if job.rrd:
            from replay.rerun_sink import RerunSink

            sink = RerunSink(rrd_path=rrd_part, recording_id=job.rrd_recording_id)
        prefix = f"strategies/{job.strategy}"
        try:
            with Runner(config, sink=sink, prefix=prefix) as runner:
                for result in runner.frames():
                    for s in scorers:
                        s.update(result)
                    frames += 1
                    if job.max_frames and frames >= job.max_frames:
                        break
            if sink is not None:
                scoped = sink.scoped(prefix)
                for s in scorers:
                    series = s.series()
                    if series is None:
                        continue
                    stat, points = series
                    scoped.log_series(
                        f"errors/{s.name}/{stat}", [st for _, st, _ in points],
                        [v for *_, v in points], frame_indices=[i for i, _, _ in points],
                        names=[job.label],  # the overlay's legend names strategies
                    )  # fmt: skip
        except FusionReplayError as err:
            raise ExperimentError(job.recording, f"strategy {job.strategy}", str(err)) from err
        finally:
            if sink is not None:
                sink.close()
        if job.rrd:
            files["strategy.rrd"] = rrd_part.read_bytes()
    return frames


def _tables(scorers: Sequence[Scorer], job: Job, files: dict[str, bytes]) -> dict[str, Any]:
    """Summaries, units and the report's spec of every metric; the per-frame, per-beam and
    track tables go into ``files``."""
    import polars as pl

    summary: dict[str, float | None] = {}
    units: dict[str, str] = {}
    spec: dict[str, Any] = {"label": job.label, "order": job.order, "metrics": {}}
    if job.short:
        spec["short"] = job.short
    column = 0
    rows: list[tuple[str, int, int, str, float]] = []
    samples: list[tuple[str, int, int, float, float]] = []
    tracks: list[tuple[str, str, int, str, int, int, float]] = []
    for s, m in zip(scorers, job.metrics, strict=True):
        for stat, value in s.summary().items():
            summary[f"{s.name}/{stat}"] = None if math.isnan(value) else value
        for cls, values in sorted(s.by_class().items()):
            for stat, value in values.items():
                summary[f"{s.name}/{cls}/{stat}"] = None if math.isnan(value) else value
        s.spec_extras(spec, m)
        for stat, label, unit, better in s.stat_specs():
            units[f"{s.name}/{stat}"] = unit
            spec["metrics"][f"{s.name}/{stat}"] = {
                "metric": s.name, "kind": s.kind, "stat": stat, "label": label, "unit": unit,
                "better": better, "title": str(m.get("label", s.name)), "column": column,
                **s.stat_extras(),
                **({"definition": d} if (d := s.definitions().get(stat)) else {}),
            }  # fmt: skip
            column += 1
        rows.extend((s.name, i, st, k, v) for i, st, k, v in s.rows)
        samples.extend((s.name, *x) for x in s.samples())
        tracks.extend((s.name, *t) for t in s.tracks())
        files.update(s.files())
    rows.sort()
    samples.sort()
    files[FRAMES_FILE] = _parquet(
        {"metric": [r[0] for r in rows], "frame": [r[1] for r in rows],
         "stamp_ns": [r[2] for r in rows], "key": [r[3] for r in rows],
         "value": [r[4] for r in rows]},
        {"metric": pl.Utf8, "frame": pl.Int64, "stamp_ns": pl.Int64, "key": pl.Utf8,
         "value": pl.Float64},
    )  # fmt: skip
    files[SAMPLES_FILE] = _parquet(
        {"metric": [r[0] for r in samples], "frame": [r[1] for r in samples],
         "beam": [r[2] for r in samples], "pred_m": [r[3] for r in samples],
         "truth_m": [r[4] for r in samples]},
        {"metric": pl.Utf8, "frame": pl.Int64, "beam": pl.Int64, "pred_m": pl.Float64,
         "truth_m": pl.Float64},
    )  # fmt: skip
    if tracks:
        tracks.sort(key=lambda r: r[:6])
        files[TRACKS_FILE] = _parquet(
            {name: [r[k] for r in tracks] for k, name in enumerate(
                ("metric", "group", "frame", "role", "i", "j", "value"))},
            {"metric": pl.Utf8, "group": pl.Utf8, "frame": pl.Int64, "role": pl.Utf8,
             "i": pl.Int64, "j": pl.Int64, "value": pl.Float64},
        )  # fmt: skip
    return {"summary": summary, "units": units, "spec": spec}


def run_job(job: Job) -> JobOutput:
    """Run one strategy over one recording and score it; returns the result folder's files.

    Runs in a worker process (or a Ray task) as well as in-process; writes nothing itself but
    a temporary ``.rrd`` part.
    """
    _seed_everything(job.seed)
    started_at = datetime.now(UTC)
    t0 = time.perf_counter()
    ctx = JobContext(recording=job.recording, recording_path=Path(job.recording_path),
                     streams=job.pipeline["streams"])  # fmt: skip
    scorers = [kinds.get(str(m["kind"])).scorer(m, ctx) for m in job.metrics]
    files: dict[str, bytes] = {}
    frames = _run(job, scorers, files)
    tables = _tables(scorers, job, files)
    wall_s = time.perf_counter() - t0
    manifest = {
        "recording_path": job.recording_path,
        "recording_sha256": job.recording_sha256,
        "strategy": job.strategy,
        "config": job.resolved,
        "config_sha256": job.config_sha256,
        "package_version": package_version(),
        "git_commit": _git_commit(Path(__file__).resolve().parent),
        "seeds": {"experiment": job.seed, "python": job.seed, "numpy": job.seed,
                  "torch": job.seed},
        "started_at": started_at.isoformat(),
        "finished_at": datetime.now(UTC).isoformat(),
        "wall_s": round(wall_s, 3),
        "host": platform.node(),
        "python": platform.python_version(),
        "pid": os.getpid(),
        "frames": frames,
    }  # fmt: skip
    doc_out = {
        "key": {"recording": job.recording, "recording_sha256": job.recording_sha256,
                "strategy": job.strategy, "config_sha256": job.config_sha256,
                **({"seed": job.seed, "seeded": True} if job.seeded else {})},
        **tables, "manifest": manifest,
    }  # fmt: skip
    files[RESULT_FILE] = (json.dumps(doc_out, indent=2, sort_keys=True) + "\n").encode()
    return JobOutput(recording_sha256=job.recording_sha256, strategy=job.strategy,
                     config_sha256=job.config_sha256, files=files, frames=frames,
                     wall_s=wall_s)  # fmt: skip
