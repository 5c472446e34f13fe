"""Saved results of an experiment: one folder per (recording, strategy), written atomically.

Layout under an experiment's output folder ``DIR``::

    DIR/results/<recording-sha256[:12]>/<strategy>-<config-hash[:12]>/
        result.json      # {"key": ..., "summary": {...}, "manifest": {...}}
        frames.parquet   # long form: frame, stamp_ns, metric, key, value
        samples.parquet  # per-beam (frame, beam, metric, pred_m, truth_m) of range metrics
        tracks.parquet   # per-frame ids and similarities of tracking metrics
        map-<metric>.npz # the final occupancy map of map metrics
        strategy.rrd     # the strategy's products and error series (when Rerun output is on)
    DIR/experiment.json  # the result folders of the last ``compare`` (what a report reads)

A result folder is first written as ``.tmp-*`` beside its final name and renamed when complete,
so a folder with a ``result.json`` is whole; leftovers of an interrupted run are removed on the
next one. The config hash covers the package version, so an upgrade invalidates the cache.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metrics.errors import MetricsError
from replay.hashing import content_sha256

__all__ = [
    "DETECTION_FIELDS",
    "EXPERIMENT_FILE",
    "FRAMES_FILE",
    "RANGE_KEYS",
    "RESULT_FILE",
    "SAMPLES_FILE",
    "TRACKS_FILE",
    "SavedResult",
    "canonical_json",
    "config_hash",
    "file_sha256",
    "find_results",
    "load_result",
    "package_version",
    "range_stats",
    "read_listing",
    "remove_partials",
    "result_dir",
    "write_result_atomic",
]

RESULT_FILE = "result.json"
EXPERIMENT_FILE = "experiment.json"
FRAMES_FILE = "frames.parquet"
"""Per-frame rows of every metric: ``metric, frame, stamp_ns, key, value``."""
SAMPLES_FILE = "samples.parquet"
"""Per-beam samples of range metrics: ``metric, frame, beam, pred_m, truth_m``."""
TRACKS_FILE = "tracks.parquet"
"""Per-frame ids and similarities of ``tracking`` metrics: ``metric, group, frame, role, i, j,
value`` with role ``gt`` (slot i, id j), ``pred`` (slot i, id j) or ``sim`` (gt slot i, pred
slot j, similarity value > 0); ``group`` is ``all`` or a class."""
RANGE_KEYS = ("n", "sq_sum", "abs_sum", "n_obstacles", "n_detected")
"""Per-frame sums of a ``range`` metric in ``frames.parquet`` (key column), the arguments of
:func:`range_stats` in this order."""
DETECTION_FIELDS = ("tp", "fp", "fn", "range_n", "range_error_sum_m", "range_abs_error_sum_m",
                    "range_sq_error_sum_m2")
"""Per-frame, per-class counts of a ``detection`` metric in ``frames.parquet``
(key ``<field>@<class>``), in the order of :attr:`metrics.detection.DetectionResult.per_frame`."""
_TMP_PREFIX = ".tmp-"


def package_version() -> str:
    """The installed fusion-replay version (part of every cache key)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fusion-replay")
    except PackageNotFoundError:
        return "0+unknown"


def range_stats(n: float, sq_sum: float, abs_sum: float, n_obs: float,
                n_det: float) -> dict[str, float]:
    """Pooled RMSE, MAE and detection rate of a range metric from its summed frame rows."""
    nan = math.nan
    return {
        "rmse_m": math.sqrt(sq_sum / n) if n else nan,
        "mae_m": abs_sum / n if n else nan,
        "detection_rate": n_det / n_obs if n_obs else nan,
    }


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace variation (what hashes are taken of)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def config_hash(value: Any) -> str:
    """sha256 hex of the canonical JSON of ``value``."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()


_SHA_CACHE: dict[tuple[str, int, int], str] = {}


def file_sha256(path: Path) -> str:
    """sha256 of a file, or of a folder's files (relative names and contents, sorted)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as err:
        raise MetricsError(f"{p}: cannot read ({err.strerror})") from err
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    cached = _SHA_CACHE.get(key)
    if cached is not None:
        return cached
    try:
        digest = content_sha256(p)
    except OSError as err:
        raise MetricsError(f"{p}: cannot read ({err.strerror})") from err
    _SHA_CACHE[key] = digest
    return digest


def result_dir(out_dir: Path, *, recording_sha256: str, strategy: str, config_sha256: str) -> Path:
    """``DIR/results/<recording-hash[:12]>/<strategy>-<config-hash[:12]>``."""
    return out_dir / "results" / recording_sha256[:12] / f"{strategy}-{config_sha256[:12]}"


def write_result_atomic(final: Path, files: Mapping[str, bytes | Path]) -> None:
    """Write ``files`` (name → bytes, or a file to move in) as folder ``final`` atomically.

    ``result.json`` is written last inside the temporary folder; the folder is renamed into
    place only when every file is there. An existing ``final`` is replaced.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + final.name + "-", dir=final.parent))
    try:
        for name, content in sorted(files.items(), key=lambda kv: kv[0] == RESULT_FILE):
            target = tmp / name
            if isinstance(content, Path):
                shutil.move(str(content), target)
            else:
                target.write_bytes(content)
        if final.exists():
            old = final.with_name(_TMP_PREFIX + final.name + "-old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_partials(out_dir: Path) -> int:
    """Remove leftovers of interrupted writes under ``DIR/results``; returns how many."""
    root = out_dir / "results"
    if not root.is_dir():
        return 0
    gone = 0
    for rec in root.iterdir():
        if not rec.is_dir():
            continue
        for child in rec.iterdir():
            if child.name.startswith(_TMP_PREFIX):
                shutil.rmtree(child, ignore_errors=True)
                gone += 1
    return gone


@dataclass(frozen=True, slots=True, kw_only=True)
class SavedResult:
    """One (recording, strategy) result read back from its folder."""

    path: Path
    recording: str
    """The recording's display name (file name without suffix)."""
    recording_sha256: str
    strategy: str
    config_sha256: str
    summary: Mapping[str, float]
    """``<metric>/<stat>`` → value over the whole recording."""
    units: Mapping[str, str]
    manifest: Mapping[str, Any]
    spec: Mapping[str, Any]
    """What the report needs to know of the metrics (kinds, labels, directions, truth maps)."""
    seed: int = 0
    """The run's seed (a strategy repeated over seeds has one result per seed)."""
    seeded: bool = False
    """Whether the strategy is repeated over seeds."""

    @property
    def frames_path(self) -> Path:
        return self.path / FRAMES_FILE

    @property
    def samples_path(self) -> Path:
        return self.path / SAMPLES_FILE


def load_result(path: Path) -> SavedResult:
    """Read a result folder (its ``result.json``)."""
    file = path / RESULT_FILE
    try:
        doc = json.loads(file.read_text())
    except FileNotFoundError:
        raise MetricsError(f"{path}: no {RESULT_FILE} (an unfinished result?)") from None
    except (OSError, json.JSONDecodeError) as err:
        raise MetricsError(f"{file}: unreadable result ({err})") from err
    try:
        key = doc["key"]
        return SavedResult(
            path=path,
            recording=str(key["recording"]),
            recording_sha256=str(key["recording_sha256"]),
            strategy=str(key["strategy"]),
            config_sha256=str(key["config_sha256"]),
            summary={k: float(v) if v is not None else float("nan")
                     for k, v in doc["summary"].items()},
            units=dict(doc.get("units", {})),
            manifest=dict(doc["manifest"]),
            spec=dict(doc.get("spec", {})),
            seed=int(key.get("seed", doc["manifest"].get("seeds", {}).get("experiment", 0))),
            seeded=bool(key.get("seeded", False)),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise MetricsError(f"{file}: not a fusion-replay result ({err})") from err


def _iter_result_dirs(root: Path) -> Iterator[Path]:
    listed = root / EXPERIMENT_FILE
    if listed.is_file():
        try:
            doc = json.loads(listed.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise MetricsError(f"{listed}: unreadable ({err})") from err
        for rel in doc.get("results", []):
            yield root / rel
        return
    results = root / "results"
    if results.is_dir():
        for f in sorted(results.glob(f"*/*/{RESULT_FILE}")):
            if not f.parent.name.startswith(_TMP_PREFIX):
                yield f.parent
    elif (root / RESULT_FILE).is_file():
        yield root


def read_listing(root: Path) -> dict[str, Any]:
    """``DIR/experiment.json`` (what the last ``compare`` ran: strategies, results, quoted
    references), or ``{}`` where a folder has none."""
    listed = root / EXPERIMENT_FILE
    if not listed.is_file():
        return {}
    try:
        doc = json.loads(listed.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise MetricsError(f"{listed}: unreadable ({err})") from err
    if not isinstance(doc, dict):
        raise MetricsError(f"{listed}: not an experiment listing")
    return doc


def find_results(root: Path) -> list[SavedResult]:
    """Every result of an experiment folder (those of its last ``compare`` when it lists them),
    sorted by recording then strategy."""
    if not root.exists():
        raise MetricsError(f"{root}: no such folder")
    found = [load_result(p) for p in _iter_result_dirs(root)]
    if not found:
        raise MetricsError(f"{root}: no saved results (run `fusion-replay compare` first)")
    return sorted(found, key=lambda r: (r.recording, r.recording_sha256, r.strategy, r.seed))
