"""Tables of summaries: Markdown and booktabs LaTeX, per-class detection tables, differences."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from metrics.references import Reference
from metrics.report.summary import DIGITS, Column, Summary, display_unit, is_fraction

__all__ = [
    "arrow",
    "caption",
    "class_latex",
    "class_markdown",
    "diff_latex",
    "diff_markdown",
    "diff_rows",
    "fmt",
    "latex_table",
    "markdown_table",
    "tex_escape",
]


def fmt(v: float, digits: int = DIGITS) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def _digits(col: Column) -> int:
    return 1 if is_fraction(col.unit) else 0 if col.unit == "count" else DIGITS


def _best(summary: Summary, col: Column) -> set[str]:
    d = _digits(col)
    vals = {s: round(summary.cells[(s, col.key)].value, d) for s in summary.strategies
            if math.isfinite(summary.cells[(s, col.key)].value)}
    if not vals:
        return set()
    target = min(vals.values()) if col.better == "lower" else max(vals.values())
    return {s for s, v in vals.items() if v == target}


def arrow(col: Column) -> str:
    return "↓" if col.better == "lower" else "↑"


@dataclass(frozen=True, slots=True)
class _Row:
    """A row of a table: one of our strategies, or a reference's quoted figures."""

    strategy: str
    label: str
    ref: Reference | None = None


@dataclass(frozen=True, slots=True)
class _Col:
    """A column: one of our statistics, or a reference's quoted values of one beside it."""

    column: Column
    ref: Reference | None = None


def _layout(summary: Summary) -> tuple[list[_Row], list[_Col], dict[Reference, int]]:
    """Rows and columns with the quoted references in place (rows beneath ours of the same
    strategy, or at the end; columns beside ours) and each reference's number."""
    refs = list(summary.references)
    numbers: dict[Reference, int] = {}
    by_source: dict[tuple[str, str], int] = {}
    for r in refs:
        numbers[r] = by_source.setdefault((r.source, r.cite), len(by_source) + 1)
    rows: list[_Row] = []
    row_refs = [r for r in refs if r.layout == "row"]
    for s in summary.strategies:
        rows.append(_Row(s, summary.labels.get(s, s)))
        rows += [_Row(s, r.label, r) for r in row_refs if r.strategy == s]
    rows += [_Row(r.strategy, r.label, r) for r in row_refs
             if r.strategy not in summary.strategies]
    cols: list[_Col] = []
    col_refs = [r for r in refs if r.layout == "column"]
    for c in summary.columns:
        cols.append(_Col(c))
        key = summary.quoted_prefix + c.key
        cols += [_Col(c, r) for r in col_refs if key in r.values]
    return rows, cols, numbers


def _quoted_cell(summary: Summary, row: _Row, col: _Col, *, tex: bool) -> str | None:
    """The quoted value of a cell (``None`` where the cell is ours)."""
    ref = row.ref or col.ref
    if ref is None:
        return None
    if col.ref is not None and (row.ref is not None or row.strategy != ref.strategy):
        return ""
    q = ref.display(summary.quoted_prefix + col.column.key,
                    fraction_column=is_fraction(col.column.unit))
    if q is None:
        return "" if not tex else "--"
    d = _digits(col.column)
    text = fmt(q.value, d)
    if q.std is not None:
        text += (r" $\pm$ " if tex else " ± ") + fmt(q.std, d)
    return rf"\textit{{{text}}}" if tex else f"*{text}*"


def _mark(ref: Reference, numbers: Mapping[Reference, int], *, tex: bool) -> str:
    if tex and ref.cite:
        return rf"~\cite{{{tex_escape(ref.cite)}}}"
    return f"~[{numbers[ref]}]" if tex else f" [{numbers[ref]}]"


def _quoted_notes(numbers: Mapping[Reference, int], *, tex: bool) -> list[str]:
    """One line per quoted source."""
    seen: dict[int, Reference] = {}
    for r, n in numbers.items():
        seen.setdefault(n, r)
    out = []
    for n, r in sorted(seen.items()):
        head = (rf"\cite{{{tex_escape(r.cite)}}}" if r.cite else f"[{n}]") if tex else f"[{n}]"
        source = tex_escape(r.source) if tex else r.source
        out.append(f"{head} quoted from {source}" + (
            r" (\textit{italics}: published figures" if tex else " (*italics*: published figures")
            + ", not recomputed here; no intervals, best marks or tests)")
    return out


def _our_cell(summary: Summary, s: str, c: Column, best: set[str], *, tex: bool) -> str:
    cell, d = summary.cells[(s, c.key)], _digits(c)
    v = fmt(cell.value, d) if math.isfinite(cell.value) or not tex else "--"
    if s in best:
        v = rf"\textbf{{{v}}}" if tex else f"**{v}**"
    if math.isfinite(cell.low) and cell.n > 1:
        lo, hi = fmt(cell.low, d), fmt(cell.high, d)
        v += rf" {{\scriptsize[{lo}, {hi}]}}" if tex else f" [{lo}, {hi}]"
    return v


def _cells(summary: Summary, rows: Sequence[_Row], cols: Sequence[_Col],
           numbers: Mapping[Reference, int], *, tex: bool) -> list[list[str]]:
    best = {c.key: _best(summary, c) for c in summary.columns}
    out = []
    for row in rows:
        label = tex_escape(row.label) if tex else row.label
        if row.ref is not None:
            label = (rf"\textit{{{label}}}" if tex else f"*{label}*") + _mark(
                row.ref, numbers, tex=tex)
        line = [label]
        for col in cols:
            quoted = _quoted_cell(summary, row, col, tex=tex)
            line.append(quoted if quoted is not None
                        else _our_cell(summary, row.strategy, col.column, best[col.column.key],
                                       tex=tex))
        out.append(line)
    return out


def _md_head(c: Column) -> str:
    return (f"{c.title}: {c.label}" + (f" ({display_unit(c.unit)})" if display_unit(c.unit) else "")
            + f" {arrow(c)}")


def markdown_table(summary: Summary) -> str:
    """The summary as a Markdown table (value [low, high], best per column in bold; quoted
    reference figures in italics, numbered)."""
    rows, cols, numbers = _layout(summary)
    head = ["Strategy"] + [
        _md_head(c.column) if c.ref is None
        else f"{c.column.label} (quoted [{numbers[c.ref]}])" for c in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":---:"] * len(cols)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in _cells(summary, rows, cols, numbers, tex=False)]
    pct = round(summary.confidence * 100)
    lines.append("")
    lines.append(f"Values over {'all recordings' if summary.scope == 'all' else summary.scope}"
                 f"; [{pct} % bootstrap interval]; bold: best per column.")
    lines += _quoted_notes(numbers, tex=False)
    return "\n".join(lines) + "\n"


_TEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                "^": r"\textasciicircum{}",
                # Non-ASCII that labels use: plain pdflatex has no glyphs for them.
                "°": r"\ensuremath{^\circ}", "±": r"\ensuremath{\pm}", "×": r"\ensuremath{\times}",
                "µ": r"\ensuremath{\mu}", "α": r"\ensuremath{\alpha}",
                "≤": r"\ensuremath{\leq}", "≥": r"\ensuremath{\geq}", "–": "--", "—": "---"}


def tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def _tex_head(c: Column) -> str:
    unit = rf" [{tex_escape(display_unit(c.unit))}]" if display_unit(c.unit) else ""
    tex_arrow = r"$\downarrow$" if c.better == "lower" else r"$\uparrow$"
    return f"{tex_escape(c.label)}{unit} {tex_arrow}"


def latex_table(summary: Summary, *, caption: str | None = None) -> str:
    """A booktabs table ready to ``\\input`` (needs ``\\usepackage{booktabs}``)."""
    rows, cols, numbers = _layout(summary)
    groups: list[tuple[str, int]] = []
    for c in cols:
        if groups and groups[-1][0] == c.column.title:
            groups[-1] = (c.column.title, groups[-1][1] + 1)
        else:
            groups.append((c.column.title, 1))
    out = [r"\begin{tabular}{l" + "c" * len(cols) + "}", r"\toprule"]
    out.append(" & ".join(["", *(rf"\multicolumn{{{n}}}{{c}}{{{tex_escape(t)}}}"
                                 for t, n in groups)]) + r" \\")
    rules, start = [], 2
    for _, n in groups:
        rules.append(rf"\cmidrule(lr){{{start}-{start + n - 1}}}")
        start += n
    out.append(" ".join(rules))
    head = ["Strategy"] + [
        _tex_head(c.column) if c.ref is None
        else rf"{tex_escape(c.column.label)} (quoted{_mark(c.ref, numbers, tex=True)})"
        for c in cols]
    out.append(" & ".join(head) + r" \\")
    out.append(r"\midrule")
    out += [" & ".join(r) + r" \\" for r in _cells(summary, rows, cols, numbers, tex=True)]
    out.append(r"\bottomrule")
    out.append(r"\end{tabular}")
    notes = _quoted_notes(numbers, tex=True)
    if notes:
        out.append(r"\par\smallskip{\footnotesize " + r"\\ ".join(notes) + "}")
    body = "\n".join(out) + "\n"
    if caption is None:
        return body
    return ("\\begin{table}[t]\n\\centering\n\\small\n" + body
            + f"\\caption{{{tex_escape(caption)}}}\n\\end{{table}}\n")


def caption(summary: Summary) -> str:
    pct = round(summary.confidence * 100)
    where = "all recordings" if summary.scope == "all" else summary.scope
    return (f"Strategies over {where}: value with its {pct} % bootstrap interval; "
            "best per column in bold.")


def _class_layouts(tables: Mapping[str, Summary]) -> dict[str, tuple[list[_Row], list[_Col],
                                                                     dict[Reference, int]]]:
    return {cls: _layout(summ) for cls, summ in tables.items()}


def class_markdown(tables: Mapping[str, Summary]) -> str:
    """Classes × strategies as rows, best per class and column in bold."""
    first = next(iter(tables.values()))
    head = ["Class", "Strategy"] + [
        c.label + (f" ({display_unit(c.unit)})" if display_unit(c.unit) else "") + f" {arrow(c)}"
        for c in first.columns]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join(["---", "---"] + [":---:"] * len(first.columns)) + "|"]
    numbers: dict[Reference, int] = {}
    for cls, summ in tables.items():
        rows, _, nums = _layout(_rows_only(summ))
        numbers.update(nums)
        body = _cells(_rows_only(summ), rows, [_Col(c) for c in summ.columns], nums, tex=False)
        for k, cells in enumerate(body):
            lines.append("| " + " | ".join([cls if k == 0 else "", *cells]) + " |")
    pct = round(first.confidence * 100)
    lines += ["", f"{first.columns[0].title}: per class over all recordings; [{pct} % bootstrap "
              "interval] (recordings resampled where there are several, else frames); "
              "bold: best per class and column."]
    lines += _quoted_notes(numbers, tex=False)
    return "\n".join(lines) + "\n"


def _rows_only(summary: Summary) -> Summary:
    """A per-class table quotes in rows only (its columns are fixed)."""
    from dataclasses import replace

    return replace(summary, references=tuple(r for r in summary.references if r.layout == "row"))


def class_latex(tables: Mapping[str, Summary]) -> str:
    """The per-class table as booktabs LaTeX (ASCII only)."""
    first = next(iter(tables.values()))
    cols = first.columns
    out = [r"\begin{tabular}{ll" + "c" * len(cols) + "}", r"\toprule"]
    head = ["Class", "Strategy"] + [_tex_head(c) for c in cols]
    out += [" & ".join(head) + r" \\", r"\midrule"]
    numbers: dict[Reference, int] = {}
    for n, (cls, summ) in enumerate(tables.items()):
        if n:
            out.append(r"\midrule")
        only = _rows_only(summ)
        rows, _, nums = _layout(only)
        numbers.update(nums)
        body = _cells(only, rows, [_Col(c) for c in cols], nums, tex=True)
        for k, cells in enumerate(body):
            out.append(" & ".join([tex_escape(cls) if k == 0 else "", *cells]) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    notes = _quoted_notes(numbers, tex=True)
    if notes:
        out.append(r"\par\smallskip{\footnotesize " + r"\\ ".join(notes) + "}")
    return "\n".join(out) + "\n"


def diff_rows(base: Summary, new: Summary) -> list[dict[str, Any]]:
    rows = []
    for s in sorted(set(base.strategies) & set(new.strategies)):
        for c in new.columns:
            if (s, c.key) not in base.cells:
                continue
            a, b = base.cells[(s, c.key)].value, new.cells[(s, c.key)].value
            delta = b - a
            better = (delta < 0) if c.better == "lower" else (delta > 0)
            rows.append({"strategy": s, "metric": c.key, "unit": c.unit, "baseline": a,
                         "new": b, "delta": delta,
                         "change": "same" if delta == 0 or not math.isfinite(delta)
                         else ("better" if better else "worse")})
    return rows


def diff_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = ["| Strategy | Metric | Baseline | New | Δ | |", "|---|---|---:|---:|---:|---|"]
    for r in rows:
        d = 1 if is_fraction(r["unit"]) else DIGITS
        unit = f" ({r['unit']})" if r["unit"] else ""
        sign = "+" if r["delta"] > 0 else ""
        lines.append(f"| {r['strategy']} | {r['metric']}{unit} | {fmt(r['baseline'], d)} | "
                     f"{fmt(r['new'], d)} | {sign}{fmt(r['delta'], d)} | {r['change']} |")
    return "\n".join(lines) + "\n"


def diff_latex(rows: Sequence[Mapping[str, Any]]) -> str:
    out = [r"\begin{tabular}{llrrr}", r"\toprule",
           r"Strategy & Metric & Baseline & New & $\Delta$ \\", r"\midrule"]
    for r in rows:
        d = 1 if is_fraction(r["unit"]) else DIGITS
        unit = f" [{tex_escape(r['unit'])}]" if r["unit"] else ""
        delta = ("+" if r["delta"] > 0 else "") + fmt(r["delta"], d)
        if r["change"] == "better":
            delta = rf"\textbf{{{delta}}}"
        out.append(f"{tex_escape(r['strategy'])} & {tex_escape(r['metric'])}{unit} & "
                   f"{fmt(r['baseline'], d)} & {fmt(r['new'], d)} & {delta} \\\\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"
