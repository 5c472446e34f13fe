"""Devkit-style text tables of tracking results."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

__all__ = ["TRACK_COLUMNS", "format_track_table"]

# (header, summary key, is a fraction shown as a percentage)
TRACK_COLUMNS: tuple[tuple[str, str, bool] | None, ...] = (
    ("IDF1", "IDF1", True), ("IDP", "IDP", True), ("IDR", "IDR", True), None,
    ("Rcll", "Rcll", True), ("Prcn", "Prcn", True), None,
    ("GT", "GT", False), ("MT", "MT", False), ("PT", "PT", False), ("ML", "ML", False), None,
    ("FP", "FP", False), ("FN", "FN", False), ("IDs", "IDSW", False), ("FM", "Frag", False), None,
    ("MOTA", "MOTA", True), ("MOTP", "MOTP", True), None,
    ("HOTA", "HOTA", True), ("DetA", "DetA", True), ("AssA", "AssA", True), ("LocA", "LocA", True),
)  # fmt: skip


def _cell(value: float | int, percent: bool) -> str:
    return f"{100.0 * float(value):.1f}" if percent else str(int(value))


def format_track_table(rows: Sequence[tuple[str, Mapping[str, float | int]]]) -> str:
    """One line per ``(name, summary)``, columns as the MOTChallenge devkit prints them."""
    cells = [
        [name] + ["|" if c is None else _cell(s[c[1]], c[2]) for c in TRACK_COLUMNS]
        for name, s in rows
    ]
    header = ["Sequence"] + ["|" if c is None else c[0] for c in TRACK_COLUMNS]
    table = [header, *cells]
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines = []
    for r in table:
        first = r[0].ljust(widths[0])
        rest = [v.rjust(w) if v != "|" else v for v, w in zip(r[1:], widths[1:], strict=True)]
        lines.append(" ".join([first, *rest]))
    return "\n".join(lines)
