"""Roles of recordings (train / validation / test), tags, and the check that no model is scored
on a recording it was trained on.

An experiment says which recordings are for what::

    [experiment]
    recordings = ["../../recordings/*.mcap"]        # optional when roles list them all
    roles = { test = ["../../recordings/indoor_test.mcap"],
              train = ["../../recordings/indoor_train.mcap"] }
    tags = { night = ["../../recordings/run_0[3-5].mcap"] }   # subsets (within a role)

Paths, folders and globs as for ``recordings``. With ``roles`` every recording has exactly one;
without, every recording is a ``test`` recording. The report's headline table is the test role;
each role gets its own pooled table, each (role, tag) its own, and every recording its own —
never a table that pools two roles.

A model file of a strategy (a module parameter ``*_path`` naming a scan-nn model) whose
training manifest lists a recording the experiment scores in any role but ``train`` is refused:
by content (sha256) where the manifest has it, else by file name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metrics.experiment.errors import ExperimentError
from metrics.results import file_sha256

__all__ = ["ROLES", "RecordingRoles", "check_training_inputs", "parse_roles"]

ROLES = ("test", "validation", "train")
"""The roles, in the order of the report's tables."""


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordingRoles:
    role: Mapping[Path, str]
    """Each recording's role."""
    tags: Mapping[Path, tuple[str, ...]]
    declared: bool
    """Whether the experiment declared roles (else every recording is ``test``)."""


def parse_roles(source: str, exp: Mapping[str, Any], recordings: Sequence[Path],
                expand: Callable[[str, Any], tuple[Path, ...]]) -> RecordingRoles:
    """Each recording's role and tags. ``expand(key, items)`` resolves a list of paths, folders
    and globs as ``experiment.recordings`` does."""
    raw = exp.get("roles")
    role: dict[Path, str] = {}
    if raw is not None:
        if not isinstance(raw, dict) or not raw:
            raise ExperimentError(source, "experiment.roles",
                                  f"must be a table of roles ({', '.join(ROLES)}) to recordings")
        for name, items in raw.items():
            if name not in ROLES:
                raise ExperimentError(source, f"experiment.roles.{name}",
                                      f"unknown role (roles: {', '.join(ROLES)})")
            for path in expand(f"experiment.roles.{name}", items):
                if path not in recordings:
                    raise ExperimentError(source, f"experiment.roles.{name}",
                                          f"{path} is not one of experiment.recordings")
                if path in role and role[path] != name:
                    raise ExperimentError(source, f"experiment.roles.{name}",
                                          f"{path.name} is already a {role[path]} recording")
                role[path] = name
        missing = [p.name for p in recordings if p not in role]
        if missing:
            raise ExperimentError(source, "experiment.roles",
                                  f"no role for {', '.join(missing)} (give each recording one "
                                  f"of {', '.join(ROLES)})")
    else:
        role = dict.fromkeys(recordings, "test")
    tags: dict[Path, list[str]] = {p: [] for p in recordings}
    raw_tags = exp.get("tags", {})
    if not isinstance(raw_tags, dict):
        raise ExperimentError(source, "experiment.tags", "must be a table of tags to recordings")
    for tag, items in raw_tags.items():
        if tag in ROLES or not tag.replace("_", "").replace("-", "").isalnum():
            raise ExperimentError(source, f"experiment.tags.{tag}",
                                  "a tag is a word (letters, digits, '_', '-') and not a role")
        for path in expand(f"experiment.tags.{tag}", items):
            if path not in tags:
                raise ExperimentError(source, f"experiment.tags.{tag}",
                                      f"{path} is not one of experiment.recordings")
            tags[path].append(tag)
    return RecordingRoles(role=role, tags={p: tuple(t) for p, t in tags.items()},
                          declared=raw is not None)


def _model_files(pipeline: Mapping[str, Any]) -> list[tuple[str, Path]]:
    """(module instance, file) of every ``*_path`` parameter naming a file."""
    out = []
    for m in pipeline.get("modules", []):
        for k, v in (m.get("params") or {}).items():
            if k.endswith("_path") and isinstance(v, str) and Path(v).is_file():
                out.append((str(m.get("name")), Path(v)))
    return out


_TRAINED_ON: dict[tuple[str, int, int], dict[str, str | None] | None] = {}


def _trained_on(path: Path) -> dict[str, str | None] | None:
    """The training recordings a model's manifest lists (name → sha256 or ``None``), or
    ``None`` for a file that is no model we know."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _TRAINED_ON:
        from fusion.scan_nn import training_recordings  # torch, loaded only for model files

        _TRAINED_ON[key] = training_recordings(path)
    return _TRAINED_ON[key]


def check_training_inputs(source: str, strategies: Sequence[Any],
                          roles: RecordingRoles) -> None:
    """Refuse a strategy whose model was trained on a recording scored as test or validation.

    ``strategies`` are :class:`~metrics.experiment.config.StrategySpec` (name, pipeline)."""
    scored = {p: r for p, r in roles.role.items() if r != "train"}
    if not scored:
        return
    files = [(s.name, inst, f) for s in strategies for inst, f in _model_files(s.pipeline)]
    if not files:
        return
    by_sha: dict[str, Path] = {}
    for path in scored:
        by_sha.setdefault(file_sha256(path), path)
    for strategy, instance, file in files:
        trained = _trained_on(file)
        for name, sha in (trained or {}).items():
            hit = by_sha.get(sha) if sha is not None else next(
                (p for p in scored if p.name == name), None)
            if hit is None:
                continue
            how = f"sha256 {sha[:12]}…" if sha is not None else (
                "by file name: this model's manifest predates input hashes")
            key = f"experiment.roles.{scored[hit]}" if roles.declared else "experiment.roles"
            raise ExperimentError(
                source, key,
                f"strategy {strategy!r} ({instance}: {file.name}) was trained on {name} "
                f"({how}), which this experiment scores as {scored[hit]} recording "
                f"{hit.name}: a model is never scored on its training data; make {hit.name} a "
                "train recording (roles.train) or leave it out")
