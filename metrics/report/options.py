"""An experiment's ``[report]`` table: the baseline strategy, the headline statistic, the compact
table's columns and the LaTeX caption and label.

::

    [report]
    baseline = "lidar"                   # paired comparisons against this strategy
    primary = "range/rmse_m"             # the significance column and the matrix figure
    compact = ["range/rmse_m", "range_all/rmse_m", "map/iou"]   # the one-column table
    caption = "Range error of the fusion strategies on the test run."
    label = "indoor"                     # \\label{tab:indoor}, \\label{tab:indoor-compact}
    siunitx = false                      # S columns (needs \\usepackage{siunitx})
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from metrics.errors import MetricsError

__all__ = ["OPTION_KEYS", "ReportOptions", "options_from_dict"]

OPTION_KEYS = ("baseline", "primary", "compact", "caption", "label", "siunitx")


@dataclass(frozen=True, slots=True, kw_only=True)
class ReportOptions:
    baseline: str | None = None
    primary: str | None = None
    """Column key; default: the first column."""
    compact: tuple[str, ...] = ()
    """Column keys of the compact table; default: the first statistic of each metric."""
    caption: str = ""
    label: str = ""
    siunitx: bool = False

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"compact": list(self.compact), "siunitx": self.siunitx}
        for k in ("baseline", "primary", "caption", "label"):
            if getattr(self, k):
                out[k] = getattr(self, k)
        return out


def options_from_dict(doc: Any, *, where: str = "report",
                      strategies: Iterable[str] | None = None,
                      columns: Iterable[str] | None = None) -> ReportOptions:
    """A validated ``[report]`` table (strategies and columns, where given, are checked)."""
    if doc is None:
        return ReportOptions()
    if not isinstance(doc, Mapping):
        raise MetricsError(f"{where}: must be a table")
    for k in doc:
        if k not in OPTION_KEYS:
            raise MetricsError(f"{where}.{k}: unknown key (allowed: {', '.join(OPTION_KEYS)})")
    names = list(strategies) if strategies is not None else None
    cols = list(columns) if columns is not None else None
    baseline = doc.get("baseline")
    if baseline is not None and (not isinstance(baseline, str)
                                 or (names is not None and baseline not in names)):
        raise MetricsError(f"{where}.baseline: {baseline!r} is not a strategy "
                           f"({', '.join(names or [])})")
    primary = doc.get("primary")
    compact = doc.get("compact", [])
    if not isinstance(compact, list) or not all(isinstance(c, str) for c in compact):
        raise MetricsError(f"{where}.compact: must be a list of '<metric>/<stat>' columns")
    for key, value in (("primary", [primary] if primary is not None else []),
                       ("compact", compact)):
        for c in value:
            if not isinstance(c, str) or (cols is not None and c not in cols):
                raise MetricsError(f"{where}.{key}: {c!r} is not a column "
                                   f"({', '.join(cols or [])})")
    label = doc.get("label", "")
    if not isinstance(label, str) or (label and not re.fullmatch(r"[A-Za-z0-9:_.-]+", label)):
        raise MetricsError(f"{where}.label: letters, digits and ':_.-' only, not {label!r}")
    caption = doc.get("caption", "")
    siunitx = doc.get("siunitx", False)
    if not isinstance(caption, str) or not isinstance(siunitx, bool):
        raise MetricsError(f"{where}: caption is a string and siunitx true or false")
    return ReportOptions(baseline=baseline, primary=primary, compact=tuple(compact),
                         caption=caption, label=label, siunitx=siunitx)


def merge_options(items: Iterable[Mapping[str, Any]]) -> ReportOptions:
    """The first listing's options that say something (a report over several folders)."""
    for doc in items:
        if doc:
            return options_from_dict(doc, where="experiment.json: report")
    return ReportOptions()
