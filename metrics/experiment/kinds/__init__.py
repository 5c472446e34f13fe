"""The metric kinds of experiments by name, each a module imported on first use.

The metric kinds of experiments, by name: each a module with a ``KIND`` (a
:class:`~metrics.experiment.kinds.base.MetricKind`) imported on first use.

A new kind is one file here (its table keys, statistics, check and scorer) and one line in
:data:`KINDS`.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from functools import cache

from metrics.errors import MetricsError
from metrics.experiment.kinds.base import MetricKind

__all__ = ["KINDS", "METRIC_KINDS", "get"]

KINDS: Mapping[str, str] = {
    "range": "metrics.experiment.kinds.range",
    "map": "metrics.experiment.kinds.map",
    "scalar": "metrics.experiment.kinds.scalar",
    "tracking": "metrics.experiment.kinds.tracking",
    "detection": "metrics.experiment.kinds.detection",
    "trajectory": "metrics.experiment.kinds.trajectory",
    "ap": "metrics.experiment.kinds.ap",
    "distance": "metrics.experiment.kinds.distance",
    "evidence": "metrics.experiment.kinds.evidence",
    "mot3d": "metrics.experiment.kinds.mot3d",
    "track_stats": "metrics.experiment.kinds.track_stats",
}
METRIC_KINDS = tuple(KINDS)


@cache
def get(name: str) -> MetricKind:
    """The kind registered as ``name``."""
    path = KINDS.get(name)
    if path is None:
        raise MetricsError(f"unknown metric kind {name!r} (allowed: {', '.join(KINDS)})")
    kind = importlib.import_module(path).KIND
    if not isinstance(kind, MetricKind) or kind.name != name:
        raise MetricsError(f"{path}.KIND is not the {name!r} metric kind")
    return kind
