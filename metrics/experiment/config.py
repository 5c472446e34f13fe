"""Experiment files: TOML → a validated :class:`ExperimentConfig` (strategies, metrics, masks).

An experiment file (TOML; paths relative to it)::

    [experiment]
    name = "indoor"
    recordings = ["../../recordings/indoor_*.mcap"]   # files, folders or globs
    roles = { test = ["../../recordings/indoor_test.mcap"],       # see metrics.experiment.roles
              train = ["../../recordings/indoor_train.mcap"] }
    seed = 0
    max_frames = 0            # 0: every frame; >0 the first N frames (quick runs, tests)
    bootstrap = { resamples = 1000, confidence = 0.95 }

    [pipeline]                # shared by every strategy: the tables of a pipeline file
    driver = "scan"
    sync = { policy = "nearest", max_diff_ms = 100 }
    streams.scan = { topic = "/scan" }
    streams.gt_pose = { topic = "/ground_truth/pose" }

    [ground_truth]            # truth streams (added to every strategy's streams)
    truth = "/ground_truth/scan"

    [masks.fov]               # named beam masks for range metrics
    fov_rad = [-0.43, 0.43]
    [masks.cones]             # or several cones (their union; range metrics can split them)
    cones_rad = [[-0.43, 0.09], [-0.09, 0.43]]

    [metrics.range]           # "<strategy output or product>" vs a truth stream
    kind = "range"
    pred = "scan"             # a strategy output alias (see outputs), a product or a stream
    truth = "truth"
    mask = "fov"              # a [masks] name or "all"
    [metrics.map]
    kind = "map"
    pred = "map"
    truth_map = "{dir}/{stem}_map.yaml"   # {dir}, {stem}, {name} of the recording

    [outputs]                 # default output aliases of every strategy
    map = "mapper.map"
    [[shared_modules]]        # appended to every strategy; "$alias" binds a strategy output
    name = "mapper"
    type = "grid_mapper"
    inputs = { scan = "$scan", pose = "gt_pose" }

    [strategies.lidar]
    label = "LiDAR only"
    outputs = { scan = "scan" }          # the raw stream is this strategy's scan

    [strategies.rule]
    outputs = { scan = "fuse.fused" }
    modules = [ { name = "fuse", type = "rule_fusion", inputs = { lidar = "scan" } } ]
    # or: pipeline = "some_pipeline.toml" (its streams, sync, tf and modules)

    [strategies.rule_ideal]   # a strategy's own streams replace the shared ones of those names
    streams = { sonar = { topic = "/ground_truth/sonar/left", every = true } }
    modules = [ ... ]

    [strategies.rule_noisy]   # a variation: same as rule with one parameter changed
    base = "rule"
    set = { "fuse.sonar_margin_m" = 0.3 }

    [strategies.ransac]       # a stochastic strategy: one run per seed (mean ± std, each seed)
    seeds = 5                 # or [0, 7, 42]; sets every module's `seed` parameter
    short = "RANSAC"          # the compact table's column head

    [report]                  # metrics.report.options: paired tests, compact table, LaTeX
    baseline = "lidar"
    primary = "range/rmse_m"

    [[references]]            # published figures quoted beside ours (metrics.references)
    source = "Smith et al. 2021, Table 7"
    strategy = "lidar_sonar"
    values = { "range/rmse_m" = 0.036 }

Each metric kind checks the rest of its table (:mod:`metrics.experiment.kinds`).
"""

from __future__ import annotations

import copy
import glob
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from metrics.errors import MetricsError
from metrics.experiment import kinds
from metrics.experiment.errors import ExperimentError
from metrics.experiment.kinds.base import CheckContext
from metrics.experiment.roles import ROLES, check_training_inputs, parse_roles
from metrics.references import Reference, references_from_list
from metrics.report.options import ReportOptions, options_from_dict
from replay import registry
from replay.config import pipeline_from_dict
from replay.errors import ConfigError
from replay.params import non_finite_key

__all__ = [
    "RECORDING_SUFFIXES",
    "STRATEGY_KEYS",
    "ExperimentConfig",
    "MetricSpec",
    "StrategySpec",
    "experiment_from_dict",
    "load_experiment",
]

RECORDING_SUFFIXES = (".mcap", ".bag", ".db3")


@dataclass(frozen=True, slots=True, kw_only=True)
class MetricSpec:
    """One metric of an experiment (``kind`` in :data:`metrics.experiment.kinds.KINDS`)."""

    name: str
    kind: str
    params: Mapping[str, Any]

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, **dict(self.params)}


@dataclass(frozen=True, slots=True, kw_only=True)
class StrategySpec:
    """A strategy: a pipeline document (no recordings) and its output aliases."""

    name: str
    label: str
    pipeline: Mapping[str, Any]
    outputs: Mapping[str, str]
    base: str | None = None
    seeds: tuple[int, ...] = ()
    """A stochastic strategy runs once per seed (its modules' ``seed`` parameters and the
    random generators set to each); empty: once, with the experiment's seed."""
    short: str = ""
    """A short label for compact tables (default: the label)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ExperimentConfig:
    source: str
    name: str
    base_dir: Path
    recordings: tuple[Path, ...]
    strategies: tuple[StrategySpec, ...]
    metrics: tuple[MetricSpec, ...]
    masks: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    stream_keys: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    """Each shared stream's (key of its topic in the file, topic): ``pipeline.streams.NAME.topic``,
    ``pipeline.inputs.NAME.topic`` or ``ground_truth.NAME``, for messages about it."""
    seed: int = 0
    max_frames: int = 0
    bootstrap_resamples: int = 1000
    confidence: float = 0.95
    references: tuple[Reference, ...] = ()
    """Published figures quoted beside ours (:mod:`metrics.references`)."""
    roles: Mapping[Path, str] = field(default_factory=dict)
    """Each recording's role (:data:`~metrics.experiment.roles.ROLES`; ``test`` by default)."""
    tags: Mapping[Path, tuple[str, ...]] = field(default_factory=dict)
    report: ReportOptions = field(default_factory=ReportOptions)
    """The ``[report]`` table (baseline strategy, headline statistic, compact columns)."""

    def role(self, recording: Path) -> str:
        return self.roles.get(recording, "test")

    def strategy(self, name: str) -> StrategySpec:
        for s in self.strategies:
            if s.name == name:
                return s
        names = ", ".join(s.name for s in self.strategies)
        raise ExperimentError(self.source, "strategies", f"no strategy {name!r} ({names})")


def _table(source: str, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ExperimentError(source, key, "must be a table")
    return value


def _check_keys(source: str, key: str, doc: Mapping[str, Any], allowed: Sequence[str]) -> None:
    for k in doc:
        if k not in allowed:
            where = f"{key}.{k}" if key else k
            raise ExperimentError(source, where, f"unknown key (allowed: {', '.join(allowed)})")


def _interval(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(
        isinstance(v, int | float) for v in value)


def _expand_recordings(source: str, base: Path, items: Any,
                       key: str = "experiment.recordings") -> tuple[Path, ...]:
    if not isinstance(items, list) or not items or not all(isinstance(i, str) for i in items):
        raise ExperimentError(source, key, "must be a non-empty array of paths, folders or globs")
    found: list[Path] = []
    for item in items:
        pattern = item if Path(item).is_absolute() else str(base / item)
        matches = sorted(Path(p) for p in glob.glob(pattern, recursive=True))
        if not matches:
            raise ExperimentError(source, key, f"{item!r} matches nothing")
        for m in matches:
            if m.is_dir() and not (m / "metadata.yaml").is_file():
                inner = sorted(p for p in m.iterdir()
                               if p.suffix in RECORDING_SUFFIXES
                               or (p.is_dir() and (p / "metadata.yaml").is_file()))
                if not inner:
                    raise ExperimentError(source, key,
                                          f"folder {m} holds no recording")
                found.extend(inner)
            else:
                found.append(m)
    unique: dict[Path, None] = {}
    for p in found:
        unique.setdefault(p.resolve(), None)
    return tuple(unique)


def _resolve_paths(doc: Any, base: Path) -> Any:
    """Module parameters named ``*_path`` that are relative are made absolute (to ``base``)."""
    if isinstance(doc, dict):
        out: dict[str, Any] = {}
        for k, v in doc.items():
            if isinstance(v, str) and k.endswith("_path") and v and not Path(v).is_absolute():
                out[k] = str((base / v).resolve())
            else:
                out[k] = _resolve_paths(v, base)
        return out
    if isinstance(doc, list):
        return [_resolve_paths(v, base) for v in doc]
    return doc


def _bind_aliases(modules: list[dict[str, Any]], outputs: Mapping[str, str], source: str,
                  strategy: str) -> list[dict[str, Any]]:
    bound = []
    for original in modules:
        m = copy.deepcopy(original)
        inputs = m.get("inputs", {})
        for logical, target in list(inputs.items()):
            if isinstance(target, str) and target.startswith("$"):
                alias = target[1:]
                if alias not in outputs:
                    raise ExperimentError(
                        source, f"shared_modules.{m.get('name')}.inputs.{logical}",
                        f"strategy {strategy!r} has no output {alias!r} "
                        f"(outputs: {', '.join(sorted(outputs)) or 'none'})",
                    )
                inputs[logical] = outputs[alias]
        bound.append(m)
    return bound


def _apply_set(source: str, name: str, pipeline: dict[str, Any], changes: Any) -> None:
    table = _table(source, f"strategies.{name}.set", changes)
    modules = {m["name"]: m for m in pipeline.get("modules", [])}
    for dotted, value in table.items():
        key = f"strategies.{name}.set.{dotted!r}"
        instance, _, param = dotted.partition(".")
        if not param:
            raise ExperimentError(source, key, "must be '<module instance>.<parameter>'")
        if instance not in modules:
            raise ExperimentError(source, key, f"no module instance {instance!r} "
                                  f"(instances: {', '.join(sorted(modules)) or 'none'})")
        mod = modules[instance]
        params_cls = registry.params_of(registry.get(str(mod["type"])))
        allowed = sorted(params_cls.__dataclass_fields__) if params_cls is not None else []
        if param not in allowed:
            raise ExperimentError(source, key, f"{mod['type']} has no parameter {param!r} "
                                  f"(parameters: {', '.join(allowed) or 'none'})")
        mod.setdefault("params", {})[param] = value


def _strategy_pipeline(source: str, base: Path, name: str, doc: dict[str, Any],
                       shared: dict[str, Any]) -> dict[str, Any]:
    pipe_file = doc.get("pipeline")
    if pipe_file is not None:
        if not isinstance(pipe_file, str):
            raise ExperimentError(source, f"strategies.{name}.pipeline", "must be a path")
        path = base / pipe_file
        try:
            loaded = tomllib.loads(path.read_text())
        except OSError as err:
            raise ExperimentError(source, f"strategies.{name}.pipeline",
                                  f"cannot read {path} ({err.strerror})") from err
        except tomllib.TOMLDecodeError as err:
            raise ExperimentError(source, f"strategies.{name}.pipeline", f"{path}: {err}") from err
        pdoc = {k: v for k, v in loaded.items()
                if k in ("sync", "streams", "inputs", "tf", "modules")}
        pdoc["pipeline"] = {"driver": loaded.get("pipeline", {}).get("driver", shared["driver"])}
        pdoc = _resolve_paths(pdoc, path.resolve().parent)
    else:
        pdoc = _resolve_paths({
            "pipeline": {"driver": shared["driver"],
                         **({"msg_path": shared["msg_path"]} if "msg_path" in shared else {})},
            "sync": copy.deepcopy(shared.get("sync", {})),
            "streams": copy.deepcopy(shared["streams"]),
            "tf": copy.deepcopy(shared.get("tf", {})),
            "modules": copy.deepcopy(doc.get("modules", [])),
        }, base)  # fmt: skip
    own = _table(source, f"strategies.{name}.streams", doc.get("streams", {}))
    for sname, spec in own.items():
        _table(source, f"strategies.{name}.streams.{sname}", spec)
    if own:  # the strategy's own streams replace (or add to) the shared ones of those names
        pdoc["streams"] = {**pdoc.get("streams", {}), **copy.deepcopy(own)}
    return pdoc  # type: ignore[no-any-return]


STRATEGY_KEYS = ("label", "short", "outputs", "modules", "pipeline", "streams", "base", "set",
                 "seeds")


def _seeds(source: str, name: str, value: Any, first: int) -> tuple[int, ...]:
    """``seeds = N`` (the experiment's seed and the N - 1 after it) or a list of seeds."""
    key = f"strategies.{name}.seeds"
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= 1000:
            raise ExperimentError(source, key, f"must be 1 … 1000 runs, not {value}")
        return tuple(range(first, first + value))
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
            or len(set(value)) != len(value)):
        raise ExperimentError(source, key, "must be a number of runs or a list of distinct "
                              "seeds ≥ 0")
    return tuple(value)
def experiment_from_dict(doc: Mapping[str, Any], *, source: str = "<dict>",
                         base_dir: Path | None = None) -> ExperimentConfig:
    """A validated experiment from a parsed TOML document (see the module docstring)."""
    base = (base_dir or Path.cwd()).resolve()
    top = dict(doc)
    bad = non_finite_key(top)
    if bad is not None:
        raise ExperimentError(source, bad, "must be a finite number")
    _check_keys(source, "", top, ("experiment", "pipeline", "ground_truth", "masks", "metrics",
                                  "outputs", "shared_modules", "strategies", "references",
                                  "report"))
    exp = _table(source, "experiment", top.get("experiment", {}))
    _check_keys(source, "experiment", exp,
                ("name", "recordings", "roles", "tags", "seed", "max_frames", "bootstrap"))
    name = exp.get("name", Path(source).stem)

    def expand(key: str, items: Any) -> tuple[Path, ...]:
        return _expand_recordings(source, base, items, key=key)

    if "recordings" not in exp and isinstance(exp.get("roles"), dict):
        listed = [p for r in ROLES if r in exp["roles"]
                  for p in expand(f"experiment.roles.{r}", exp["roles"][r])]
        recordings = tuple(dict.fromkeys(listed))
    else:
        recordings = expand("experiment.recordings", exp.get("recordings"))
    roles = parse_roles(source, exp, recordings, expand)
    seed = exp.get("seed", 0)
    max_frames = exp.get("max_frames", 0)
    for key, value in (("seed", seed), ("max_frames", max_frames)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise ExperimentError(source, f"experiment.{key}", "must be an integer ≥ 0")
    boot = _table(source, "experiment.bootstrap", exp.get("bootstrap", {}))
    _check_keys(source, "experiment.bootstrap", boot, ("resamples", "confidence"))
    resamples = boot.get("resamples", 1000)
    confidence = boot.get("confidence", 0.95)
    if not isinstance(resamples, int) or isinstance(resamples, bool) or not isinstance(
            confidence, int | float) or isinstance(confidence, bool):
        raise ExperimentError(source, "experiment.bootstrap",
                              "resamples must be an integer and confidence a number")
    confidence = float(confidence)
    if resamples < 1 or not 0.0 < confidence < 1.0:
        raise ExperimentError(source, "experiment.bootstrap",
                              "resamples must be ≥ 1 and 0 < confidence < 1")

    shared = _table(source, "pipeline", top.get("pipeline", {}))
    _check_keys(source, "pipeline", shared, ("driver", "sync", "streams", "inputs", "tf",
                                            "msg_path"))
    shared = copy.deepcopy(shared)
    stream_keys = {str(k): (f"pipeline.streams.{k}.topic", str(v.get("topic")))
                   for k, v in shared.get("streams", {}).items() if isinstance(v, dict)}
    inputs = _table(source, "pipeline.inputs", shared.pop("inputs", {}))
    for iname, idoc in inputs.items():  # mapped streams (replay.field_map)
        itab = _table(source, f"pipeline.inputs.{iname}", idoc)
        if iname in shared.get("streams", {}):
            raise ExperimentError(source, f"pipeline.inputs.{iname}", "is already a stream name")
        mapped: dict[str, Any] = {
            **{k: itab[k] for k in ("topic", "clock", "offset_ms") if k in itab},
            "map": {k: v for k, v in itab.items() if k not in ("topic", "clock", "offset_ms")}}
        shared.setdefault("streams", {})[iname] = mapped
        stream_keys[iname] = (f"pipeline.inputs.{iname}.topic", str(mapped.get("topic")))
    msg_path = shared.pop("msg_path", None)
    if msg_path is not None:
        items = [msg_path] if isinstance(msg_path, str) else msg_path
        if not isinstance(items, list) or not all(isinstance(m, str) and m for m in items):
            raise ExperimentError(source, "pipeline.msg_path", "must be a folder or an array "
                                                               "of folders")
        shared["msg_path"] = [str((base / m).resolve()) for m in items]
    if "driver" not in shared or "streams" not in shared:
        raise ExperimentError(source, "pipeline", "needs driver and streams (or inputs)")
    gt = _table(source, "ground_truth", top.get("ground_truth", {}))
    for gname, topic in gt.items():
        if not isinstance(topic, str):
            raise ExperimentError(source, f"ground_truth.{gname}", "must be a topic")
        shared["streams"].setdefault(gname, {"topic": topic})
        stream_keys.setdefault(gname, (f"ground_truth.{gname}", topic))

    masks = _table(source, "masks", top.get("masks", {}))
    for mname, mdoc in masks.items():
        m = _table(source, f"masks.{mname}", mdoc)
        _check_keys(source, f"masks.{mname}", m, ("fov_rad", "cones_rad"))
        if "cones_rad" in m:
            cones = m["cones_rad"]
            if "fov_rad" in m or not (isinstance(cones, list) and cones
                                      and all(_interval(c) for c in cones)):
                raise ExperimentError(source, f"masks.{mname}.cones_rad",
                                      "must be [[lo, hi], ...] radians, one per cone, "
                                      "instead of fov_rad")
            continue
        if not _interval(m.get("fov_rad")):
            raise ExperimentError(source, f"masks.{mname}.fov_rad", "must be [lo, hi] radians")

    check = CheckContext(source=source, base_dir=base, streams=shared["streams"], masks=masks)
    metrics: list[MetricSpec] = []
    for mname, mdoc in _table(source, "metrics", top.get("metrics", {})).items():
        m = dict(_table(source, f"metrics.{mname}", mdoc))
        kind = m.get("kind")
        if kind not in kinds.KINDS:
            raise ExperimentError(source, f"metrics.{mname}.kind",
                                  f"unknown kind {kind!r} (allowed: {', '.join(kinds.KINDS)})")
        metric_kind = kinds.get(str(kind))
        _check_keys(source, f"metrics.{mname}", m, metric_kind.keys)
        if "pred" not in m:
            raise ExperimentError(source, f"metrics.{mname}.pred", "is required")
        metric_kind.check(check, mname, m)
        metrics.append(MetricSpec(name=mname, kind=str(kind), params={
            k: v for k, v in m.items() if k != "kind"}))
    if not metrics:
        raise ExperimentError(source, "metrics", "needs at least one metric")

    default_outputs = _table(source, "outputs", top.get("outputs", {}))
    shared_modules = top.get("shared_modules", [])
    if not isinstance(shared_modules, list):
        raise ExperimentError(source, "shared_modules", "must be an array of tables")

    raw_strategies = _table(source, "strategies", top.get("strategies", {}))
    if not raw_strategies:
        raise ExperimentError(source, "strategies", "needs at least one strategy")
    built: dict[str, StrategySpec] = {}
    pending = dict(raw_strategies)
    while pending:
        progressed = False
        for sname in list(pending):
            sdoc = _table(source, f"strategies.{sname}", pending[sname])
            _check_keys(source, f"strategies.{sname}", sdoc, STRATEGY_KEYS)
            if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", sname):
                raise ExperimentError(source, f"strategies.{sname}",
                                      "names use letters, digits, '_', '-' and '.'")
            base_name = sdoc.get("base")
            if base_name is not None:
                if base_name not in raw_strategies:
                    raise ExperimentError(source, f"strategies.{sname}.base",
                                          f"no strategy {base_name!r}")
                if base_name not in built:
                    continue
                parent = built[base_name]
                if "modules" in sdoc or "pipeline" in sdoc or "streams" in sdoc:
                    raise ExperimentError(source, f"strategies.{sname}", "a variation (base) "
                                          "takes set, label, short, outputs, seeds only")
                pipeline = copy.deepcopy(dict(parent.pipeline))
                # the parent's shared modules are already bound; strip them to rebind
                outputs = {**parent.outputs, **_table(source, f"strategies.{sname}.outputs",
                                                      sdoc.get("outputs", {}))}
                _apply_set(source, sname, pipeline, sdoc.get("set", {}))
            else:
                if "set" in sdoc:
                    raise ExperimentError(source, f"strategies.{sname}.set", "needs base")
                outputs = {**default_outputs, **_table(source, f"strategies.{sname}.outputs",
                                                       sdoc.get("outputs", {}))}
                pipeline = _strategy_pipeline(source, base, sname, sdoc, shared)
                own = {m.get("name") for m in pipeline["modules"]}
                pipeline["modules"] = pipeline["modules"] + _bind_aliases(
                    [m for m in shared_modules if m.get("name") not in own], outputs, source,
                    sname)
            for mspec in metrics:
                pred = str(mspec.params["pred"])
                if pred not in outputs:
                    outputs[pred] = pred
            _check_pipeline(source, sname, pipeline)
            seeds = (_seeds(source, sname, sdoc["seeds"], seed) if "seeds" in sdoc
                     else built[base_name].seeds if base_name is not None else ())
            built[sname] = StrategySpec(
                name=sname, label=str(sdoc.get("label", sname)), pipeline=pipeline,
                outputs=dict(outputs), base=base_name, seeds=seeds,
                short=str(sdoc.get("short", "")),
            )
            del pending[sname]
            progressed = True
        if not progressed:
            raise ExperimentError(source, "strategies", "base strategies form a cycle: "
                                  + ", ".join(sorted(pending)))
    order = [s for s in raw_strategies if s in built]
    check_training_inputs(source, [built[s] for s in order], roles)
    columns = [f"{m.name}/{stat}" for m in metrics
               for stat in kinds.get(m.kind).column_stats(m.params)]
    try:
        references = references_from_list(
            top.get("references"), columns=columns,
            strategies={s: built[s].label for s in order})  # fmt: skip
        report = options_from_dict(top.get("report"), strategies=order, columns=[
            f"{m.name}/{stat}" for m in metrics for stat in kinds.get(m.kind).column_stats(
                m.params) if "*" not in stat])  # fmt: skip
    except MetricsError as err:
        raise ExperimentError(source, "", str(err)) from err
    return ExperimentConfig(
        source=source, name=str(name), base_dir=base, recordings=recordings,
        strategies=tuple(built[s] for s in order), metrics=tuple(metrics),
        masks={k: dict(v) for k, v in masks.items()}, stream_keys=stream_keys, seed=seed,
        max_frames=max_frames,
        bootstrap_resamples=resamples, confidence=confidence, references=references,
        roles=dict(roles.role), tags=dict(roles.tags), report=report,
    )


def _check_pipeline(source: str, name: str, pipeline: Mapping[str, Any]) -> None:
    doc = copy.deepcopy(dict(pipeline))
    doc["pipeline"] = {**doc["pipeline"], "name": name, "recordings": ["<recording>"]}
    try:
        pipeline_from_dict(doc, source=f"{source} [strategies.{name}]")
    except ConfigError as err:
        raise ExperimentError(source, f"strategies.{name}", str(err)) from err


def load_experiment(path: Path | str) -> ExperimentConfig:
    """Read and validate an experiment TOML file."""
    file = Path(path)
    try:
        doc = tomllib.loads(file.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ExperimentError(file, "", "no such file") from None
    except UnicodeDecodeError as err:
        raise ExperimentError(file, "<file>", f"not a TOML text file (byte {err.start} is not "
                                              "UTF-8)") from None
    except OSError as err:
        raise ExperimentError(file, "", f"cannot read ({err.strerror})") from err
    except tomllib.TOMLDecodeError as err:
        raise ExperimentError(file, "<toml>", str(err)) from err
    return experiment_from_dict(doc, source=str(file), base_dir=file.resolve().parent)
