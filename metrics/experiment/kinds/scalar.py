"""The ``scalar`` metric kind: the mean of one value of a ``Scalars`` product over the frames."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "ScalarKind", "ScalarScorer"]


class ScalarScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.key = str(spec["key"])
        self.label = str(spec.get("label", self.name))
        self.unit = str(spec.get("unit", ""))
        self.better = str(spec.get("better", "lower"))
        self._series: list[tuple[int, int, float]] = []

    def update(self, result: FrameResult) -> None:
        obj = lookup(result, self.pred_key)
        values = getattr(obj, "values", None)
        if values is None or self.key not in values:
            return
        v = float(values[self.key])
        self.rows.append((int(result.index), int(result.stamp_ns), "value", v))
        self._series.append((int(result.index), int(result.stamp_ns), v))

    def summary(self) -> dict[str, float]:
        vals = [v for *_, v in self.rows]
        return {"mean": float(np.mean(vals)) if vals else math.nan}

    def stat_specs(self) -> tuple[Stat, ...]:
        return (("mean", self.label, self.unit, self.better),)

    def series(self) -> tuple[str, list[tuple[int, int, float]]] | None:
        return (self.key, self._series) if self._series else None

    def definitions(self) -> dict[str, str]:
        return {"mean": f"mean of {self.key} of {self.pred_key} over the frames"}


class ScalarKind(MetricKind):
    """The mean of ``key`` of the ``pred`` Scalars product (``label``, ``unit``, ``better``
    describe it in the tables)."""

    name = "scalar"
    keys = ("kind", "pred", "key", "label", "unit", "better")
    stats = (("mean", "Mean", "", "lower"),)

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        if not isinstance(table.get("key"), str):
            raise ctx.error(f"metrics.{metric}.key", "is required")

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return ScalarScorer(spec, self.stats)


KIND = ScalarKind()
