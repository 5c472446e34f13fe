"""What a metric kind is: its table keys and statistics, how it checks its table, its scorer."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from metrics.experiment.errors import ExperimentError

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = [
    "CheckContext",
    "JobContext",
    "MetricKind",
    "Row",
    "Scorer",
    "Stat",
    "lookup",
]

Stat = tuple[str, str, str, str]
"""A statistic a result reports: name, table label, unit, better direction (``lower``/``higher``).
``fraction`` statistics are stored as fractions (tables show them ×100, in %; ``%`` is the old
name of the unit); ``count`` ones are integers."""
Row = tuple[int, int, str, float]
"""A per-frame row of ``frames.parquet``: frame, stamp_ns, key, value."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CheckContext:
    """What a kind may consult while it checks its table of an experiment file."""

    source: str
    base_dir: Path
    streams: Mapping[str, Any]
    """The shared pipeline streams (ground-truth names included)."""
    masks: Mapping[str, Mapping[str, Any]]
    """The ``[masks]`` tables."""

    def error(self, key: str, reason: str) -> ExperimentError:
        return ExperimentError(self.source, key, reason)


@dataclass(frozen=True, slots=True, kw_only=True)
class JobContext:
    """What a scorer may consult about the job it scores."""

    recording: str
    recording_path: Path
    streams: Mapping[str, Any]
    """The strategy's pipeline streams (name → ``{"topic": ...}``)."""


def lookup(result: FrameResult, key: str) -> Any:
    """A product of the frame (``<module>.<output>``), else the stream message of that name."""
    if key in result.products:
        return result.products[key]
    return result.frame.messages.get(key)


class Scorer:
    """Scores one metric over a job's frames. ``rows`` become ``frames.parquet``; the other hooks
    add to the result folder where the kind has something to add."""

    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        self.name = str(spec["name"])
        self.kind = str(spec["kind"])
        self.pred_key = str(spec["pred_key"])
        self.stats = tuple(stats)
        self.rows: list[Row] = []

    def update(self, result: FrameResult) -> None:
        raise NotImplementedError

    def summary(self) -> dict[str, float]:
        """Statistic → value over the whole job (``nan`` where undefined)."""
        raise NotImplementedError

    def stat_specs(self) -> tuple[Stat, ...]:
        """The statistics of the result's table (after :meth:`summary`)."""
        return self.stats

    def stat_extras(self) -> dict[str, Any]:
        """Extra fields of each statistic's entry in the result's spec."""
        return {}

    def definitions(self) -> dict[str, str]:
        """What each statistic is, in a sentence (the tables' footnotes define every column)."""
        return {}

    def series(self) -> tuple[str, list[tuple[int, int, float]]] | None:
        """A per-frame series for the Rerun recording: (statistic, [(frame, stamp, value)])."""
        return None

    def by_class(self) -> Mapping[str, Mapping[str, float]]:
        """Per-class statistics (``<metric>/<class>/<stat>`` in the summary)."""
        return {}

    def samples(self) -> list[tuple[int, int, float, float]]:
        """Per-beam samples for ``samples.parquet``: frame, beam, pred_m, truth_m."""
        return []

    def tracks(self) -> list[tuple[str, int, str, int, int, float]]:
        """Per-frame ids and similarities for ``tracks.parquet`` (without the metric column)."""
        return []

    def spec_extras(self, spec: dict[str, Any], params: Mapping[str, Any]) -> None:
        """Add what the report needs beyond the statistics to the result's spec."""

    def files(self) -> dict[str, bytes]:
        """Extra files of the result folder."""
        return {}


class MetricKind:
    """A kind of metric (``kind = "<name>"`` in an experiment's ``[metrics.*]`` table)."""

    name: ClassVar[str]
    keys: ClassVar[tuple[str, ...]]
    """The keys its table may hold."""
    stats: ClassVar[tuple[Stat, ...]]

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        """Validate the table (``kind``, known keys and ``pred`` are checked already) and fill in
        its defaults, in place."""

    def for_recording(self, spec: dict[str, Any], recording: Path, name: str) -> dict[str, Any]:
        """The metric's parameters for one recording (templates filled in)."""
        return spec

    def hashable(self, spec: Mapping[str, Any]) -> Mapping[str, Any]:
        """What of the parameters goes into the cache key (files by content)."""
        return spec

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        raise NotImplementedError

    def column_stats(self, table: Mapping[str, Any]) -> tuple[str, ...]:
        """The statistics its results may show as table columns (``<class>/<stat>`` patterns
        ``*/<stat>`` for per-class tables): what quoted reference figures may name."""
        return tuple(s[0] for s in self.stats)

