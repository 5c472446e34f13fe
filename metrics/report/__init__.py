"""Reports from saved experiment results only (``fusion-replay report DIR... --out REPORT``).

Writes into ``REPORT`` (see ``docs/reports.md``):

* ``summary.md`` — a table per role (test first: the headline), per (role, tag) and per
  recording, never pooling two roles: the pooled value of each statistic with its block
  bootstrap interval (``‡``: too few units for one; ``§``: the point on its edge), N and the
  resampling per metric, every column defined, quoted reference figures in italics, and the
  paired difference to the baseline strategy; ``summary-<group>.md|tex`` each table alone;
* ``summary.tex`` / ``summary-compact.tex`` — the headline as a full ``table`` (``table*`` when
  wide) and as a one-column ``table``; ``recordings.md`` — the first statistic per recording,
  grouped by role; ``paired.md|csv`` — every column against the baseline; ``seeds.md`` — each
  seed's value of strategies run over seeds; ``classes-<metric>.md|tex`` per class;
* ``long.parquet`` / ``long.csv`` — recording × strategy (× seed) × metric × value × unit, in
  stored units (fractions as ``fraction``);
* ``figures/`` — PNG (150 dpi) and PDF with captions in ``report.md``: ``bars``, ``paired``
  (the pairwise matrix), ``errors-<recording>``, ``scatter``, ``maps-<recording>``,
  ``classes-<metric>``;
* ``diff.md|tex|csv`` with ``--baseline DIR`` (or ``--diff`` with two folders): per role,
  strategy and metric, the baseline folder's value, the new one and the difference;
* ``report.md`` linking all of them.

Tables carry no timestamps or host names (those live in the manifests), rows are sorted and
floats formatted with a fixed number of digits, so the same results give byte-identical tables.
"""

from __future__ import annotations

from metrics.report.build import ReportResult, build_report, report
from metrics.report.latex import class_latex, latex_compact, latex_table
from metrics.report.summary import Cell, Column, Summary, class_summaries, long_table, summarise
from metrics.report.tables import (
    class_markdown,
    diff_latex,
    diff_markdown,
    diff_rows,
    markdown_table,
    tex_escape,
)

__all__ = [
    "Cell",
    "Column",
    "ReportResult",
    "Summary",
    "build_report",
    "class_latex",
    "class_markdown",
    "class_summaries",
    "diff_latex",
    "diff_markdown",
    "diff_rows",
    "latex_compact",
    "latex_table",
    "long_table",
    "markdown_table",
    "report",
    "summarise",
    "tex_escape",
]
