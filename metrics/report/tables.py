"""Tables of summaries: Markdown and booktabs LaTeX, per-class detection tables, differences."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from metrics.references import Reference
from metrics.report.summary import DIGITS, Column, Summary, display_unit, is_fraction

__all__ = [
    "arrow",
    "by_recording_markdown",
    "class_markdown",
    "definitions",
    "diff_latex",
    "diff_markdown",
    "diff_rows",
    "fmt",
    "markdown_table",
    "p_text",
    "paired_markdown",
    "paired_rows",
    "seeds_markdown",
    "sig_cell",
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


NO_INTERVAL = "‡"
ON_EDGE = "§"
PARTIAL = "†"


def _our_cell(summary: Summary, s: str, c: Column, best: set[str], *, tex: bool) -> str:
    cell, d = summary.cells[(s, c.key)], _digits(c)
    v = fmt(cell.value, d) if math.isfinite(cell.value) or not tex else "--"
    if s in best:
        v = rf"\textbf{{{v}}}" if tex else f"**{v}**"
    if cell.std is not None:  # over seeds
        pm = r"$\pm$" if tex else "±"
        return f"{v} {pm} {fmt(cell.std, d)}" if math.isfinite(cell.std) else v
    if math.isfinite(cell.low) and cell.meaningful:
        lo, hi = fmt(cell.low, d), fmt(cell.high, d)
        edge = (r"\textsuperscript{\S}" if tex else ON_EDGE) if cell.on_edge else ""
        edge += (r"\textsuperscript{\dag}" if tex else PARTIAL) if cell.partial else ""
        v += rf" {{\scriptsize[{lo}, {hi}]}}{edge}" if tex else f" [{lo}, {hi}]{edge}"
    elif not cell.meaningful and cell.n > 0 and math.isfinite(cell.value):
        v += r"\textsuperscript{\ddag}" if tex else NO_INTERVAL
    return v


def _count_text(counts: Mapping[str, int]) -> str:
    def word(k: str, n: int) -> str:
        return k[:-1] if n == 1 and k.endswith("s") else k

    return ", ".join(f"{n:,} {word(k, n)}".replace(",", " ") if n >= 10_000
                     else f"{n} {word(k, n)}" for k, n in counts.items())


def table_notes(summary: Summary, *, tex: bool) -> list[str]:
    """What a table's values are over, each metric's N and interval, and the marks."""
    pct = round(summary.confidence * 100)
    esc = tex_escape if tex else (lambda x: x)
    lines = [esc(f"Values over {summary.over}; [{pct} % bootstrap interval]; bold: best per "
                 "column.")]
    for title, note in summary.notes.items():
        lines.append(esc(f"{title}: N = {_count_text(note.counts)}; intervals: {note.method}."))
    cells = [summary.cells[(s, c.key)] for s in summary.strategies for c in summary.columns]
    if any(not c.meaningful and c.n > 0 and math.isfinite(c.value) for c in cells):
        mark = r"\ddag{}" if tex else NO_INTERVAL
        lines.append(mark + esc(" no interval: fewer than 5 independent units (blocks of "
                                "frames, or recordings); a bootstrap could only recombine "
                                "these few, so its interval would look narrower than the "
                                "truth."))
    if any(c.on_edge and c.meaningful for c in cells):
        mark = r"\S{}" if tex else ON_EDGE
        lines.append(mark + esc(" the point estimate lies on or outside its interval (a "
                                "statistic at the edge of what resampling reaches): read the "
                                "interval with care."))
    if any(c.partial and c.meaningful for c in cells):
        mark = r"\dag{}" if tex else PARTIAL
        lines.append(mark + esc(" some resamples held none of the units this statistic is "
                                "defined on (e.g. no scene with such beams); the interval is "
                                "over the others, and it conditions on at least one being "
                                "drawn."))
    if any(c.std is not None for c in cells):
        lines.append(esc("±: standard deviation over the strategy's seeds (each seed's value "
                         "in seeds.md)."))
    return lines


def definitions(columns: Sequence[Column], *, tex: bool) -> list[str]:
    """One paragraph that defines every column that has a definition."""
    parts = []
    for c in columns:
        if c.definition:
            unit = display_unit(c.unit)
            parts.append(f"{c.title} {c.label}" + (f" ({unit})" if unit else "") + ": "
                         + c.definition.rstrip(".") + ".")
    if not parts:
        return []
    text = "Columns. " + " ".join(parts)
    return [tex_escape(text) if tex else text]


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


def p_text(p: float) -> str:
    return "–" if not math.isfinite(p) else "< 0.001" if p < 0.001 else f"{p:.3f}"


def _primary(summary: Summary) -> Column | None:
    if summary.baseline is None:
        return None
    return next((c for c in summary.columns if c.key == summary.primary), None)


def sig_head(summary: Summary, *, tex: bool) -> str:
    col = _primary(summary)
    if col is None:
        return ""
    base = summary.labels.get(summary.baseline or "", summary.baseline or "")
    if tex:
        return rf"$\Delta$ {tex_escape(col.label)} vs {tex_escape(base)}"
    return f"Δ {col.label} vs {base}"


def sig_cell(summary: Summary, strategy: str, *, tex: bool, interval: bool = True) -> str:
    """The paired difference of the primary statistic to the baseline, its interval and the
    Holm-adjusted p-value (``*``: below 0.05)."""
    col = _primary(summary)
    if col is None:
        return ""
    if strategy == summary.baseline:
        return r"\textit{baseline}" if tex else "*baseline*"
    p = summary.paired.get((strategy, col.key))
    if p is None:
        return "--" if tex else "–"
    d = _digits(col)
    sign = "+" if p.difference > 0 else ""
    text = f"{sign}{fmt(p.difference, d)}"
    star = "*" if p.significant else ""
    if tex:
        text = text.replace("-", "$-$", 1) if text.startswith("-") else text
    if p.meaningful and interval:
        lo, hi = fmt(p.low, d), fmt(p.high, d)
        text += rf" {{\scriptsize[{lo}, {hi}]}}" if tex else f" [{lo}, {hi}]"
    elif not p.meaningful:
        text += r"\textsuperscript{\ddag}" if tex else NO_INTERVAL
    ptxt = p_text(p.p_holm)
    if tex:
        ptxt = ptxt.replace("<", "$<$")
        return f"{text}, $p$ {'' if ptxt.startswith('$<$') else '= '}{ptxt}{star}"
    return f"{text}, p {'' if ptxt.startswith('<') else '= '}{ptxt}{star}"


def sig_note(summary: Summary, *, tex: bool) -> list[str]:
    col = _primary(summary)
    if col is None:
        return []
    esc = tex_escape if tex else (lambda x: x)
    base = summary.labels.get(summary.baseline or "", summary.baseline or "")
    units = sorted({p.units for (s, k), p in summary.paired.items() if k == col.key})
    methods = sorted({p.method for (s, k), p in summary.paired.items() if k == col.key})
    k = sum(1 for (s, key) in summary.paired if key == col.key)
    pct = round(summary.confidence * 100)
    unit_text = f"{'/'.join(str(u) for u in units)} independent units ({'; '.join(methods)})"
    return [esc(f"Δ: {col.title} {col.label} of each strategy minus {base}'s on the same "
                f"frames, with its {pct} % paired bootstrap interval; p: two-sided sign-flip "
                f"test on the {unit_text}' differences, Holm-adjusted over the {k} strategies "
                f"compared with {base}; * p < 0.05 after Holm. With n units no p-value falls "
                "below 2^(1-n).")]


def markdown_table(summary: Summary) -> str:
    """The summary as a Markdown table (value [low, high], best per column in bold; quoted
    reference figures in italics, numbered)."""
    rows, cols, numbers = _layout(summary)
    head = ["Strategy"] + [
        _md_head(c.column) if c.ref is None
        else f"{c.column.label} (quoted [{numbers[c.ref]}])" for c in cols]
    sig = _primary(summary) is not None
    head += [sig_head(summary, tex=False)] if sig else []
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] + [":---:"] * (len(head) - 1)) + "|"]
    for row, cells in zip(rows, _cells(summary, rows, cols, numbers, tex=False), strict=True):
        extra = [sig_cell(summary, row.strategy, tex=False) if row.ref is None else ""]
        lines.append("| " + " | ".join(cells + (extra if sig else [])) + " |")
    lines.append("")
    notes = table_notes(summary, tex=False) + sig_note(summary, tex=False)
    notes += definitions(summary.columns, tex=False) + _quoted_notes(numbers, tex=False)
    lines.append("\n\n".join(notes))
    return "\n".join(lines) + "\n"


_TEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                "^": r"\textasciicircum{}",
                # Non-ASCII that labels use: plain pdflatex has no glyphs for them.
                "°": r"\ensuremath{^\circ}", "±": r"\ensuremath{\pm}", "×": r"\ensuremath{\times}",
                "µ": r"\ensuremath{\mu}", "α": r"\ensuremath{\alpha}",
                "≤": r"\ensuremath{\leq}", "≥": r"\ensuremath{\geq}", "–": "--", "—": "---",
                "Δ": r"\ensuremath{\Delta}", "−": "-", "‡": r"\ddag{}", "§": r"\S{}",
                "→": r"\ensuremath{\rightarrow}", "↓": r"\ensuremath{\downarrow}",
                "↑": r"\ensuremath{\uparrow}", "’": "'", "|": r"\textbar{}",
                "<": r"\textless{}", ">": r"\textgreater{}"}


def tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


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
    lines += ["", *_class_notes(tables, tex=False), *definitions(first.columns, tex=False),
              *_quoted_notes(numbers, tex=False)]
    return "\n".join(lines) + "\n"


def _class_notes(tables: Mapping[str, Summary], *, tex: bool) -> list[str]:
    first = next(iter(tables.values()))
    esc = tex_escape if tex else (lambda x: x)
    lines = [esc(f"{first.columns[0].title}: per class over {first.over}; bold: best per class "
                 "and column.")]
    for cls, summ in tables.items():
        for note in summ.notes.values():
            lines.append(esc(f"{cls}: N = {_count_text(note.counts)}; intervals: "
                             f"{note.method}."))
    marks = table_notes(replace(first, notes={},
                                cells={k: v for t in tables.values() for k, v in t.cells.items()}),
                        tex=tex)[1:]
    return lines + marks


def _rows_only(summary: Summary) -> Summary:
    """A per-class table quotes in rows only (its columns are fixed)."""
    return replace(summary, references=tuple(r for r in summary.references if r.layout == "row"))


def seeds_markdown(summary: Summary) -> str | None:
    """Each seed's value of the strategies repeated over seeds (``None``: none is)."""
    seeded = [s for s in summary.strategies
              if any(summary.cells[(s, c.key)].seeds for c in summary.columns)]
    if not seeded:
        return None
    head = ["Strategy", "Seed", *(_md_head(c) for c in summary.columns)]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join(["---", "---:"] + [":---:"] * len(summary.columns)) + "|"]
    for s in seeded:
        seeds = sorted({k for c in summary.columns for k, _ in summary.cells[(s, c.key)].seeds})
        for k in seeds:
            vals = [dict(summary.cells[(s, c.key)].seeds).get(k, math.nan)
                    for c in summary.columns]
            lines.append("| " + " | ".join([summary.labels.get(s, s), str(k),
                                            *(fmt(v, _digits(c)) for v, c in
                                              zip(vals, summary.columns, strict=True))]) + " |")
        means = []
        for col in summary.columns:
            c, d = summary.cells[(s, col.key)], _digits(col)
            means.append(f"{fmt(c.value, d)} ± {fmt(math.nan if c.std is None else c.std, d)}")
        lines.append("| " + " | ".join([f"**{summary.labels.get(s, s)}**", "mean ± std",
                                        *means]) + " |")
    lines += ["", f"Values over {summary.over}, one run per seed; std: sample standard "
              "deviation (n − 1) over the seeds."]
    return "\n".join(lines) + "\n"


def paired_rows(summary: Summary) -> list[dict[str, Any]]:
    """Every column's paired comparison with the baseline (display units)."""
    out = []
    for s in summary.strategies:
        for c in summary.columns:
            p = summary.paired.get((s, c.key))
            if p is not None:
                out.append({"strategy": s, "baseline": summary.baseline, "metric": c.key,
                            "unit": display_unit(c.unit), **p.as_dict(),
                            "significant": p.significant})
    return out


def paired_markdown(summary: Summary) -> str | None:
    """Strategies × columns: each the difference to the baseline, its interval and the
    Holm-adjusted p-value (``None`` without a baseline)."""
    if summary.baseline is None or not summary.paired:
        return None
    cols = [c for c in summary.columns if any((s, c.key) in summary.paired
                                              for s in summary.strategies)]
    head = ["Strategy", *(f"Δ {c.title}: {c.label}" + (f" ({display_unit(c.unit)})"
                                                        if display_unit(c.unit) else "")
                          for c in cols)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":---:"] * len(cols))
             + "|"]
    for s in summary.strategies:
        if s == summary.baseline:
            continue
        row = [summary.labels.get(s, s)]
        for c in cols:
            p = summary.paired.get((s, c.key))
            if p is None:
                row.append("–")
                continue
            d = _digits(c)
            text = ("+" if p.difference > 0 else "") + fmt(p.difference, d)
            text += f" [{fmt(p.low, d)}, {fmt(p.high, d)}]" if p.meaningful else NO_INTERVAL
            row.append(f"{text}, p = {p_text(p.p_value)} (Holm {p_text(p.p_holm)})"
                       + ("*" if p.significant else ""))
        lines.append("| " + " | ".join(row) + " |")
    base = summary.labels.get(summary.baseline, summary.baseline)
    pct = round(summary.confidence * 100)
    lines += ["", f"Each strategy minus {base} on the same frames of {summary.over}: the "
              f"paired difference with its {pct} % paired bootstrap interval, the two-sided "
              "sign-flip p-value on the independent units' differences and the same "
              f"Holm-adjusted over the strategies compared with {base} in that column; "
              f"* Holm p < 0.05; {NO_INTERVAL} fewer than 5 units (no interval)."]
    return "\n".join(lines) + "\n"


def diff_rows(base: Summary, new: Summary) -> list[dict[str, Any]]:
    rows = []
    for s in sorted(set(base.strategies) & set(new.strategies)):
        for c in new.columns:
            if (s, c.key) not in base.cells:
                continue
            a, b = base.cells[(s, c.key)].value, new.cells[(s, c.key)].value
            delta = b - a
            better = (delta < 0) if c.better == "lower" else (delta > 0)
            rows.append({"strategy": s, "metric": c.key, "unit": display_unit(c.unit),
                         "baseline": a,
                         "new": b, "delta": delta,
                         "change": "same" if delta == 0 or not math.isfinite(delta)
                         else ("better" if better else "worse")})
    return rows


def by_recording_markdown(groups: Sequence[Any], tables: Mapping[str, Summary],
                          column: str | None = None) -> str:
    """One statistic (``column``; default the first) per recording and strategy, recordings
    grouped by role, each role's pooled value in a row of its own labelled as such."""
    roles = [g for g in groups if g.kind == "role"]
    first = tables[roles[0].name]
    key = column or first.columns[0].key
    col = next(c for c in first.columns if c.key == key)
    strategies = first.strategies
    head = ["Role", "Recording", *(first.labels.get(s, s) for s in strategies)]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join(["---", "---"] + [":---:"] * len(strategies)) + "|"]
    d = _digits(col)

    def cells(summ: Summary) -> list[str]:
        return [fmt(summ.cells[(s, key)].value, d) if (s, key) in summ.cells else "–"
                for s in strategies]

    for g in roles:
        for rec in g.recordings:
            if rec in tables:
                lines.append("| " + " | ".join([g.name, rec, *cells(tables[rec])]) + " |")
        if len(g.recordings) > 1:
            label = f"**{g.name}, pooled ({len(g.recordings)} recordings)**"
            lines.append("| " + " | ".join([g.name, label, *cells(tables[g.name])]) + " |")
    unit = f" ({display_unit(col.unit)})" if display_unit(col.unit) else ""
    lines += ["", f"{col.title}: {col.label}{unit} {arrow(col)} per recording; a pooled row "
              "pools the recordings of one role only."]
    return "\n".join(lines) + "\n"


def diff_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = ["| Role | Strategy | Metric | Baseline | New | Δ | |",
             "|---|---|---|---:|---:|---:|---|"]
    for r in rows:
        d = 1 if is_fraction(r["unit"]) else DIGITS
        unit = f" ({r['unit']})" if r["unit"] else ""  # display units: fractions in %
        sign = "+" if r["delta"] > 0 else ""
        lines.append(f"| {r.get('role', '')} | {r['strategy']} | {r['metric']}{unit} | "
                     f"{fmt(r['baseline'], d)} | "
                     f"{fmt(r['new'], d)} | {sign}{fmt(r['delta'], d)} | {r['change']} |")
    return "\n".join(lines) + "\n"


def diff_latex(rows: Sequence[Mapping[str, Any]]) -> str:
    out = [r"\begin{tabular}{lllrrr}", r"\toprule",
           r"Role & Strategy & Metric & Baseline & New & $\Delta$ \\", r"\midrule"]
    for r in rows:
        d = 1 if is_fraction(r["unit"]) else DIGITS
        unit = f" [{tex_escape(r['unit'])}]" if r["unit"] else ""
        delta = ("+" if r["delta"] > 0 else "") + fmt(r["delta"], d)
        if r["change"] == "better":
            delta = rf"\textbf{{{delta}}}"
        out.append(f"{tex_escape(str(r.get('role', '')))} & {tex_escape(r['strategy'])} & "
                   f"{tex_escape(r['metric'])}{unit} & "
                   f"{fmt(r['baseline'], d)} & {fmt(r['new'], d)} & {delta} \\\\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"
