"""Jobs: an experiment's (recording, strategy) pairs with their resolved configs and cache keys.

Jobs: the (recording, strategy) pairs of an experiment, each with its resolved config and cache
key (recording content, strategy config with model files by content, package version).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metrics.experiment import kinds
from metrics.experiment.config import ExperimentConfig, StrategySpec
from metrics.results import config_hash, file_sha256, package_version

__all__ = ["Job", "JobOutput", "plan_jobs", "recording_names"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Job:
    """One (recording, strategy) pair: everything a worker needs, picklable and hashable."""

    recording: str
    """Display name of the recording (unique in the experiment)."""
    recording_path: str
    recording_sha256: str
    strategy: str
    label: str
    pipeline: Mapping[str, Any]
    outputs: Mapping[str, str]
    metrics: tuple[Mapping[str, Any], ...]
    seed: int
    max_frames: int
    rrd: bool
    rrd_recording_id: str
    config_sha256: str
    resolved: Mapping[str, Any]
    order: int = 0
    """The strategy's position in the experiment (tables list strategies in this order)."""
    seeded: bool = False
    """One of several runs of a stochastic strategy (``seed`` tells which)."""
    short: str = ""


@dataclass(frozen=True, slots=True, kw_only=True)
class JobOutput:
    """What a worker returns: the result folder's files (the caller writes them)."""

    recording_sha256: str
    strategy: str
    config_sha256: str
    files: Mapping[str, bytes]
    frames: int
    wall_s: float


def _hash_files_in(value: Any) -> Any:
    """``*_path`` parameters → the sha256 of the file (so a retrained model invalidates)."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            if isinstance(v, str) and k.endswith("_path") and Path(v).exists():
                out[k] = {"sha256": file_sha256(Path(v)), "name": Path(v).name}
            else:
                out[k] = _hash_files_in(v)
        return out
    if isinstance(value, list):
        return [_hash_files_in(v) for v in value]
    return value


def recording_names(paths: Sequence[Path]) -> dict[Path, str]:
    """Display names: the file stem, with the parent folder where stems repeat."""
    stems = [p.stem for p in paths]
    out: dict[Path, str] = {}
    for p in paths:
        out[p] = p.stem if stems.count(p.stem) == 1 else f"{p.parent.name}_{p.stem}"
    return out


def _seeded_pipeline(pipeline: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """The pipeline with every module's ``seed`` parameter (where its Params has one) set."""
    from replay import registry

    doc = copy.deepcopy(dict(pipeline))
    for m in doc.get("modules", []):
        params_cls = registry.params_of(registry.get(str(m["type"])))
        if params_cls is not None and "seed" in params_cls.__dataclass_fields__:
            m.setdefault("params", {})["seed"] = seed
    return doc


def plan_jobs(config: ExperimentConfig, *, rrd: bool = True, max_frames: int | None = None,
              strategies: Sequence[str] | None = None) -> list[Job]:
    """Every (recording, strategy) job of the experiment, sorted by recording then strategy."""
    names = recording_names(config.recordings)
    version = package_version()
    chosen = [config.strategy(s) for s in strategies] if strategies else list(config.strategies)
    frames = config.max_frames if max_frames is None else max_frames
    jobs = []
    for path in config.recordings:
        rec_sha = file_sha256(path)
        for order, s in enumerate(chosen):
            for k, seed in enumerate(s.seeds or (config.seed,)):
                jobs.append(_job(config, s, path, names[path], rec_sha, order=order, seed=seed,
                                 seeded=bool(s.seeds), rrd=rrd and k == 0, frames=frames,
                                 version=version))
    return jobs


def _job(config: ExperimentConfig, s: StrategySpec, path: Path, name: str, rec_sha: str, *,
         order: int, seed: int, seeded: bool, rrd: bool, frames: int, version: str) -> Job:
    """One (recording, strategy, seed) job; only a seeded strategy's first run writes Rerun
    output (the combined recording shows one run of each strategy)."""
    pipeline = _seeded_pipeline(s.pipeline, seed) if seeded else s.pipeline
    metrics = []
    for m in config.metrics:
        d = kinds.get(m.kind).for_recording(m.as_dict(), path, name)
        d["pred_key"] = s.outputs.get(str(d["pred"]), str(d["pred"]))
        metrics.append(d)
    resolved = {
        "strategy": s.name,
        "pipeline": _hash_files_in(copy.deepcopy(dict(pipeline))),
        "outputs": dict(sorted(s.outputs.items())),
        "metrics": [_hash_files_in(kinds.get(str(m["kind"])).hashable(m))
                    for m in metrics],
        "seed": seed,
        "max_frames": frames,
        "version": version,
    }
    chash = config_hash(resolved)
    return Job(
        recording=name, recording_path=str(path), recording_sha256=rec_sha,
        strategy=s.name, label=s.label, pipeline=pipeline, outputs=s.outputs,
        metrics=tuple(metrics), seed=seed, max_frames=frames, rrd=rrd,
        rrd_recording_id=f"{config.name}-{rec_sha[:12]}", config_sha256=chash,
        resolved=resolved, order=order, seeded=seeded, short=s.short,
    )
