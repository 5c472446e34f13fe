"""LaTeX tables for papers: the full table and a compact one that fits one column.

Both are complete ``table`` environments (``table*`` for a wide full table) with ``\\caption``,
``\\label`` and booktabs rules, plain ASCII, and notes under the tabular that state N, how the
intervals were drawn and what every column is. They need ``\\usepackage{booktabs}``; with
``siunitx`` the numbers sit in ``S`` columns aligned on the decimal point
(``\\usepackage{siunitx}``). A tabular wider than its line (a column, or the page for
``table*``) is scaled down to it — LaTeX measures it — so both need ``\\usepackage{graphicx}``.

* **full** — every column with its interval, best per column in bold, quoted reference figures
  in italics, the paired difference of the primary statistic to the baseline strategy;
* **compact** — the chosen columns (``[report] compact``; default: each metric's first
  statistic), values only with ``*`` where a strategy differs from the baseline (Holm-adjusted
  p < 0.05); each column head carries a letter that the notes define. Strategies are rows, or
  columns (short labels) when that is narrower.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from metrics.references import Reference
from metrics.report.summary import Column, Summary, display_unit
from metrics.report.tables import (
    _best,
    _cells,
    _class_notes,
    _Col,
    _count_text,
    _digits,
    _layout,
    _mark,
    _primary,
    _quoted_notes,
    _rows_only,
    definitions,
    fmt,
    sig_cell,
    sig_head,
    sig_note,
    table_notes,
    tex_escape,
)

__all__ = ["caption_text", "class_latex", "latex_compact", "latex_table"]

NO_INTERVAL_TEX = r"\textsuperscript{\ddag}"
COLUMN_CHARS = 52
"""What fits one column of a two-column paper at ``\\small`` (characters of a row)."""


def caption_text(summary: Summary, caption: str = "") -> str:
    pct = round(summary.confidence * 100)
    auto = tex_escape(f"Strategies over {summary.over}: each value with its {pct} % "
                      "block-bootstrap interval; best per column in bold.")
    return (tex_escape(caption.rstrip(".")) + ". " if caption else "") + auto.replace(
        f"{pct} \\%", f"{pct}~\\%")


def _stack(text: str) -> str:
    """A value above its interval in one cell (keeps the columns narrow)."""
    value, sep, rest = text.partition(" {\\scriptsize")
    if not sep:
        return text
    return (r"\begin{tabular}[t]{@{}c@{}}" + value + r"\\{\scriptsize" + rest
            + r"\end{tabular}")


def _fit(tabular: str) -> str:
    """The tabular as it is where it fits the line, else scaled down to the line's width
    (LaTeX decides, at its real width: ``\\usepackage{graphicx}``)."""
    return ("{\\sbox2{%\n" + tabular + "}%\n\\ifdim\\wd2>\\linewidth"
            "\\resizebox{\\linewidth}{!}{\\usebox2}\\else\\usebox2\\fi}")


def _notes_block(lines: Sequence[str]) -> str:
    return ("\\par\\smallskip\n\\begin{minipage}{\\linewidth}\\footnotesize\\raggedright\n"
            + "\\par\n".join(lines) + "\n\\end{minipage}")


def _env(body: str, *, caption: str, label: str, star: bool) -> str:
    env = "table*" if star else "table"
    return (f"\\begin{{{env}}}[t]\n\\centering\n\\caption{{{caption}}}\n\\label{{{label}}}\n"
            f"\\small\n{body}\n\\end{{{env}}}\n")


def _label(summary: Summary, label: str, suffix: str = "") -> str:
    base = label or f"summary-{summary.scope}"
    safe = "".join(ch if ch.isalnum() or ch in ":-_." else "-" for ch in base)
    return f"tab:{safe}{suffix}"


def _s_cell(text: str) -> str:
    """A value for an ``S`` column: numbers as they are, anything else in braces."""
    bare = text.replace(r"\textbf{", "").replace("}", "")
    try:
        float(bare)
    except ValueError:
        return "{" + text + "}"
    return rf"\bfseries {bare}" if text.startswith(r"\textbf{") else bare


def latex_table(summary: Summary, *, caption: str | None = None, label: str = "",
                siunitx: bool = False, star: bool | None = None) -> str:
    """The full table (see the module docstring); ``caption`` is put before the automatic
    one, ``star`` forces ``table*`` (default: when more than 5 columns)."""
    rows, cols, numbers = _layout(summary)
    groups: list[tuple[str, int]] = []
    for c in cols:
        if groups and groups[-1][0] == c.column.title:
            groups[-1] = (c.column.title, groups[-1][1] + 1)
        else:
            groups.append((c.column.title, 1))
    sig = _primary(summary) is not None
    per = 2 if siunitx else 1
    spec = "".join(f"S[table-format={_format(summary, c.column)}]@{{\\,}}l"
                   if siunitx and c.ref is None else "c" * per for c in cols)
    out = [r"\begin{tabular}{l" + spec + ("l" if sig else "") + "}", r"\toprule"]
    out.append(" & ".join(["", *(rf"\multicolumn{{{n * per}}}{{c}}{{{tex_escape(t)}}}"
                                 for t, n in groups), *([""] if sig else [])]) + r" \\")
    rules, start = [], 2
    for _, n in groups:
        rules.append(rf"\cmidrule(lr){{{start}-{start + n * per - 1}}}")
        start += n * per
    out.append(" ".join(rules))
    head = ["Strategy"]
    for c in cols:
        text = _head(c.column) if c.ref is None else (
            rf"{tex_escape(c.column.label)} (quoted{_mark(c.ref, numbers, tex=True)})")
        head.append(rf"\multicolumn{{{per}}}{{c}}{{{text}}}" if per > 1 else text)
    head += [sig_head(summary, tex=True)] if sig else []
    out += [" & ".join(head) + r" \\", r"\midrule"]
    for row, cells in zip(rows, _cells(summary, rows, cols, numbers, tex=True), strict=True):
        line = [cells[0]]
        for text in cells[1:]:
            if siunitx:
                value, _, rest = text.partition(" ")
                for mark in (NO_INTERVAL_TEX, r"$\pm$"):
                    if mark in value:
                        value, rest = value.split(mark)[0], mark + value.split(mark)[1] + rest
                line += [_s_cell(value) if value else "{}", rest]
            else:
                line.append(_stack(text))
        if sig:
            first = sig_cell(summary, row.strategy, tex=True, interval=False)
            p = summary.paired.get((row.strategy, summary.primary))
            if row.ref is not None:
                first = ""
            elif p is not None and p.meaningful:
                col = _primary(summary)
                d = _digits(col) if col is not None else 3
                first = _stack(f"{first} {{\\scriptsize[{fmt(p.low, d)}, {fmt(p.high, d)}]}}")
            line.append(first)
        out.append(" & ".join(line) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    notes = (table_notes(summary, tex=True) + sig_note(summary, tex=True)
             + definitions(summary.columns, tex=True) + _quoted_notes(numbers, tex=True))
    body = _fit("\n".join(out)) + "\n" + _notes_block(notes)
    wide = star if star is not None else len(cols) + sig > 5
    return _env(body, caption=caption_text(summary, caption or ""),
                label=_label(summary, label), star=wide)


def _head(c: Column) -> str:
    unit = rf" [{tex_escape(display_unit(c.unit))}]" if display_unit(c.unit) else ""
    arrow = r"$\downarrow$" if c.better == "lower" else r"$\uparrow$"
    return f"{tex_escape(c.label)}{unit} {arrow}"


def _format(summary: Summary, c: Column) -> str:
    """siunitx's ``table-format`` for a column: integer and decimal digits."""
    vals = [abs(summary.cells[(s, c.key)].value) for s in summary.strategies
            if math.isfinite(summary.cells[(s, c.key)].value)]
    whole = max((len(str(int(v))) for v in vals), default=1)
    return f"{whole}.{_digits(c)}" if _digits(c) else f"{whole}"


def _compact_value(summary: Summary, s: str, c: Column, best: set[str]) -> str:
    cell = summary.cells[(s, c.key)]
    v = fmt(cell.value, _digits(c)) if math.isfinite(cell.value) else "--"
    if s in best:
        v = rf"\textbf{{{v}}}"
    p = summary.paired.get((s, c.key))
    if p is not None and p.significant:
        v += r"$^{*}$"
    if cell.std is not None and math.isfinite(cell.std):
        v += rf"$\pm${fmt(cell.std, _digits(c))}"
    return v


def latex_compact(summary: Summary, *, columns: Sequence[str] = (), caption: str = "",
                  label: str = "", full_label: str = "") -> str:
    """The compact table (see the module docstring)."""
    chosen = [c for k in columns for c in summary.columns if c.key == k] or list(
        {c.metric: c for c in reversed(summary.columns)}.values())[::-1]
    letters = "abcdefghijklmnopqrstuvwxyz"
    short = {s: summary.short_labels.get(s) or summary.labels.get(s, s)
             for s in summary.strategies}
    heads = [rf"{_head(c)}\textsuperscript{{{letters[i]}}}" for i, c in enumerate(chosen)]
    best = {c.key: _best(summary, c) for c in chosen}
    values = {(s, c.key): _compact_value(summary, s, c, best[c.key])
              for s in summary.strategies for c in chosen}
    plain = [len(c.label) + len(display_unit(c.unit)) + 6 for c in chosen]
    width_rows = max(len(v) for v in short.values()) + sum(max(w, 7) for w in plain)
    width_cols = max(len(c.label) + 10 for c in chosen) + sum(
        max(len(v), 7) + 1 for v in short.values())
    transpose = width_rows > COLUMN_CHARS and width_cols < width_rows
    if transpose:
        out = [r"\begin{tabular}{l" + "c" * len(summary.strategies) + "}", r"\toprule",
               " & ".join(["", *(tex_escape(short[s]) for s in summary.strategies)]) + r" \\",
               r"\midrule"]
        out += [" & ".join([h, *(values[(s, c.key)] for s in summary.strategies)]) + r" \\"
                for h, c in zip(heads, chosen, strict=True)]
    else:
        out = [r"\begin{tabular}{l" + "c" * len(chosen) + "}", r"\toprule",
               " & ".join(["Strategy", *heads]) + r" \\", r"\midrule"]
        out += [" & ".join([tex_escape(short[s]), *(values[(s, c.key)] for c in chosen)])
                + r" \\" for s in summary.strategies]
    out += [r"\bottomrule", r"\end{tabular}"]
    tabular = _fit("\n".join(out))
    base = summary.labels.get(summary.baseline or "", summary.baseline or "")
    notes = [tex_escape(f"Values over {summary.over}; bold: best per column"
                        + (f"; * differs from {base} (paired, Holm-adjusted p < 0.05)"
                           if summary.baseline else "") + ".")
             + (rf" Intervals and tests: Table~\ref{{{full_label}}}." if full_label else "")]
    for i, c in enumerate(chosen):
        note = summary.notes.get(c.title)
        n = f" N = {_count_text(note.counts)}." if note is not None else ""
        unit = display_unit(c.unit)
        what = c.definition.rstrip(".") if c.definition else c.label
        notes.append(tex_escape(f"({letters[i]}) {c.title}, {c.label}"
                                + (f" ({unit})" if unit else "") + f": {what}.{n}"))
    body = tabular + "\n" + _notes_block(notes)
    cap = tex_escape(caption.rstrip(".")) + ". " if caption else ""
    cap += tex_escape(f"Compact summary over {summary.over}.")
    return _env(body, caption=cap, label=_label(summary, label, "-compact"), star=False)


def class_latex(tables: dict[str, Summary], *, caption: str = "", label: str = "") -> str:
    """The per-class table (classes × strategies as rows) as a full table."""
    first = next(iter(tables.values()))
    cols = first.columns
    out = [r"\begin{tabular}{ll" + "c" * len(cols) + "}", r"\toprule",
           " & ".join(["Class", "Strategy", *(_head(c) for c in cols)]) + r" \\", r"\midrule"]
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
    notes = (_class_notes(tables, tex=True) + definitions(cols, tex=True)
             + _quoted_notes(numbers, tex=True))
    cap = (tex_escape(caption.rstrip(".")) + ". " if caption else "") + tex_escape(
        f"{first.columns[0].title}: per class over {first.over}.")
    return _env(_fit("\n".join(out)) + "\n" + _notes_block(notes), caption=cap,
                label=_label(replace(first, scope=f"classes-{first.scope}"), label),
                star=len(cols) > 6)
