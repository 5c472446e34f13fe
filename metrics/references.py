"""Reference figures: published numbers quoted beside ours, never mixed into our statistics.

An experiment file may quote the figures a paper published, per strategy and column, for the
table of one subset of the recordings (a role such as ``test``, a tag such as ``night``, or one
recording), with the citation they come from::

    [[references]]
    source = "Smith et al., IROS 2021, Table 7"    # required: where the numbers come from
    cite = "smith2021"          # optional: LaTeX tables write \\cite{smith2021}
    strategy = "lidar_sonar"    # a strategy of the experiment, or a published method's name
    label = "LiDAR-Sonar NN"    # optional row label (default: our strategy's label or the name)
    subset = "test"             # optional: the table it belongs to (default: the headline table)
    layout = "row"              # "row" (default): a row of its own beneath ours;
                                # "column": a column beside ours (the strategy must be ours)
    unit = "%"                  # how fractions are quoted: "%" (default) or "fraction"
    values = { "range/rmse_m" = 0.036, "map/iou" = { value = 23.0, std = 1.5 } }

A value's key is the column's ``<metric>/<stat>`` (``<metric>/<class>/<stat>`` for a
per-class table); values are in the column's unit (metres, counts; fractions as ``unit`` says).
Quoted figures are shown in italics, marked with their reference's number, and take no part in
best-value marks, intervals, paired tests, differences or figures.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from metrics.errors import MetricsError

__all__ = [
    "LAYOUTS",
    "QuotedValue",
    "Reference",
    "reference_from_dict",
    "references_for",
    "references_from_list",
]

LAYOUTS = ("row", "column")
REFERENCE_KEYS = ("source", "cite", "strategy", "label", "subset", "layout", "unit", "values")
_FRACTION_UNITS = ("%", "fraction")


@dataclass(frozen=True, slots=True, kw_only=True)
class QuotedValue:
    """A published value in the column's display unit (percent for fraction columns)."""

    value: float
    std: float | None = None
    """The ``±`` the source gives, if any (shown, never used)."""


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Reference:
    """Figures quoted from one source for one strategy (or published method)."""

    source: str
    strategy: str
    label: str
    values: Mapping[str, QuotedValue]
    """Column key (``<metric>/<stat>`` or ``<metric>/<class>/<stat>``) → quoted value."""
    subset: str | None = None
    """The table it belongs to (a role, a tag or a recording); ``None``: the headline table."""
    layout: Literal["row", "column"] = "row"
    cite: str = ""
    fraction_unit: Literal["%", "fraction"] = "%"

    def display(self, key: str, *, fraction_column: bool) -> QuotedValue | None:
        """The value of ``key`` in the table's display unit (fractions shown in percent)."""
        q = self.values.get(key)
        if q is None or not fraction_column or self.fraction_unit == "%":
            return q
        return QuotedValue(value=q.value * 100.0,
                           std=None if q.std is None else q.std * 100.0)  # fmt: skip

    def as_dict(self) -> dict[str, Any]:
        values: dict[str, Any] = {
            k: v.value if v.std is None else {"value": v.value, "std": v.std}
            for k, v in sorted(self.values.items())
        }
        out: dict[str, Any] = {"source": self.source, "strategy": self.strategy,
                               "label": self.label, "layout": self.layout,
                               "unit": self.fraction_unit, "values": values}  # fmt: skip
        if self.subset is not None:
            out["subset"] = self.subset
        if self.cite:
            out["cite"] = self.cite
        return out


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MetricsError(f"{where}: must be a finite number, not {value!r}")
    return float(value)


def _quoted(where: str, value: Any) -> QuotedValue:
    if isinstance(value, Mapping):
        extra = sorted(set(value) - {"value", "std"})
        if extra or "value" not in value:
            raise MetricsError(f"{where}: a number or {{ value = …, std = … }} (got keys "
                               f"{', '.join(sorted(value)) or 'none'})")
        std = value.get("std")
        return QuotedValue(value=_number(f"{where}.value", value["value"]),
                           std=None if std is None else _number(f"{where}.std", std))
    return QuotedValue(value=_number(where, value))


def reference_from_dict(
    doc: Mapping[str, Any],
    *,
    where: str = "references",
    columns: Iterable[str] | None = None,
    strategies: Mapping[str, str] | None = None,
) -> Reference:
    """A validated reference from its table. ``columns`` (column keys, classes written
    ``<metric>/*/<stat>``) and ``strategies`` (name → label) check what it may name."""
    if not isinstance(doc, Mapping):
        raise MetricsError(f"{where}: must be a table")
    unknown = sorted(set(doc) - set(REFERENCE_KEYS))
    if unknown:
        raise MetricsError(f"{where}.{unknown[0]}: unknown key (allowed: "
                           f"{', '.join(REFERENCE_KEYS)})")
    for key in ("source", "strategy"):
        if not isinstance(doc.get(key), str) or not str(doc[key]).strip():
            raise MetricsError(f"{where}.{key}: is required (a non-empty string)")
    for key in ("cite", "label", "subset"):
        if key in doc and not isinstance(doc[key], str):
            raise MetricsError(f"{where}.{key}: must be a string")
    layout = doc.get("layout", "row")
    if layout not in LAYOUTS:
        raise MetricsError(f"{where}.layout: must be one of {', '.join(LAYOUTS)}, not {layout!r}")
    unit = doc.get("unit", "%")
    if unit not in _FRACTION_UNITS:
        raise MetricsError(f"{where}.unit: must be '%' or 'fraction', not {unit!r}")
    strategy = str(doc["strategy"])
    ours = strategies or {}
    if layout == "column" and strategies is not None and strategy not in ours:
        raise MetricsError(f"{where}.strategy: layout 'column' quotes beside one of our "
                           f"strategies ({', '.join(ours)}), not {strategy!r}")
    raw = doc.get("values")
    if not isinstance(raw, Mapping) or not raw:
        raise MetricsError(f"{where}.values: needs at least one '<metric>/<stat>' = value")
    known = set(columns) if columns is not None else None
    values: dict[str, QuotedValue] = {}
    for key, value in raw.items():
        parts = str(key).split("/")
        if len(parts) not in (2, 3) or not all(parts):
            raise MetricsError(f"{where}.values.{key!r}: keys are '<metric>/<stat>' or "
                               "'<metric>/<class>/<stat>'")
        pattern = key if len(parts) == 2 else f"{parts[0]}/*/{parts[2]}"
        if known is not None and pattern not in known:
            shown = ", ".join(sorted(k for k in known if "*" not in k))
            raise MetricsError(f"{where}.values.{key!r}: no such column (columns: {shown})")
        values[str(key)] = _quoted(f"{where}.values.{key!r}", value)
    label = str(doc.get("label") or ours.get(strategy, strategy))
    return Reference(source=str(doc["source"]).strip(), strategy=strategy, label=label,
                     values=values, subset=doc.get("subset"), layout=layout,
                     cite=str(doc.get("cite", "")), fraction_unit=unit)  # fmt: skip


def references_from_list(items: Any, *, where: str = "references",
                         columns: Iterable[str] | None = None,
                         strategies: Mapping[str, str] | None = None) -> tuple[Reference, ...]:
    """The ``[[references]]`` array of tables."""
    if items is None:
        return ()
    if not isinstance(items, Sequence) or isinstance(items, str):
        raise MetricsError(f"{where}: must be an array of tables ([[references]])")
    cols = list(columns) if columns is not None else None
    return tuple(reference_from_dict(d, where=f"{where}[{i}]", columns=cols,
                                     strategies=strategies)
                 for i, d in enumerate(items))  # fmt: skip


def references_for(references: Sequence[Reference], subset: str, *,
                   headline: bool) -> tuple[Reference, ...]:
    """The references of one table: those naming ``subset``, and the unnamed ones where the
    table is the headline."""
    return tuple(r for r in references
                 if r.subset == subset or (r.subset is None and headline))
