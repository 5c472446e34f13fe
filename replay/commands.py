"""The replay sub-commands of the CLI: ``info``, ``view`` and ``run``.

Each is a thin shell: it parses options, calls a library function and prints its result.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import click

from replay.clocks import DEFAULT_STAMP_TOLERANCE_S, clock_report, describe_span, sample_clocks
from replay.config import load_pipeline
from replay.errors import WARNING_PREFIX
from replay.file_facts import file_facts, merge_notes, recording_files, timeline_gaps
from replay.run_cli import run_pipeline_cli
from replay.sources import Recording, open_recording
from replay.tf_links import parse_attach
from replay.viewing import view_recording, wait_for_ctrl_c

__all__ = ["info", "info_dict", "run", "view"]

TIMELINE_CHOICES = ("log", "stamp", "both")


def _salvage_option(func: Any) -> Any:
    return click.option(
        "--salvage",
        is_flag=True,
        help="Read every intact message of a damaged file and report what was skipped.",
    )(func)


def _timeline_options(func: Any) -> Any:
    func = click.option(
        "--decimate-clouds", "cloud_stride", type=click.IntRange(min=1), default=1,
        metavar="N", help="Log every N-th point of point clouds (smaller .rrd files).",
    )(func)
    func = click.option(
        "--attach", multiple=True, metavar="FRAME=PARENT",
        help="Place a frame the TF tree does not link below PARENT (identity; repeatable).",
    )(func)
    func = click.option(
        "--stamp-tolerance", type=float, default=None, metavar="S",
        help=f"Header stamps further than S seconds from the log time count as on another "
        f"clock [default: {DEFAULT_STAMP_TOLERANCE_S:g}].",
    )(func)
    return click.option(
        "--timeline", type=click.Choice(TIMELINE_CHOICES), default=None,
        help="Timelines to log on: log (log_time), stamp (header stamps) or both [default: "
        "log where stamps look like sim time or disagree with the log time, else both].",
    )(func)


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    secs, frac = divmod(ns, 1_000_000_000)
    when = datetime.fromtimestamp(secs, tz=UTC)
    return f"{when:%Y-%m-%d %H:%M:%S}.{frac:09d} UTC ({secs}.{frac:09d})"


def _duration(ns: int) -> str:
    secs = ns / 1e9
    if secs < 60:
        return f"{secs:.3f} s"
    if secs > 2 * 86400:
        return f"{describe_span(ns)} ({secs:.3f} s)"
    minutes, rest = divmod(secs, 60)
    hours, minutes = divmod(int(minutes), 60)
    text = f"{hours}h {minutes}m {rest:.1f}s" if hours else f"{minutes}m {rest:.1f}s"
    return f"{text} ({secs:.3f} s)"


def _facts(rec: Recording, *, stamp_tolerance_s: float) -> dict[str, Any]:
    """Per file: size, compression, chunks, span, gaps; clocks; notes on merged recordings."""
    files = [file_facts(f, info) for f, info in recording_files(list(rec.paths))]
    report = clock_report(sample_clocks(rec), tolerance_s=stamp_tolerance_s)
    by_path: dict[str, tuple[int | None, int | None]] = {}
    for path in rec.paths:
        inside = [f for f in files if Path(f.path) == path or path in Path(f.path).parents]
        starts = [f.start_ns for f in inside if f.start_ns is not None]
        ends = [f.end_ns for f in inside if f.end_ns is not None]
        by_path[path.name] = (min(starts) if starts else None, max(ends) if ends else None)
    notes = merge_notes([(name, s, e) for name, (s, e) in by_path.items()])
    if report.log_sim_time:
        notes.append("the log times are sim time (recorded with use_sim_time): dates near "
                     "1970 are seconds since the simulator started")
    clocks = report.notice()
    if clocks and report.mixed:
        clocks += " (mixed clocks)"
    gaps = timeline_gaps(rec, files)
    return {
        "files": [f.as_dict() for f in files],
        "gaps": [{"after_ns": g.after_ns, "duration_ns": g.duration_ns} for g in gaps],
        "clocks": {"sim_time": sorted(report.sim_time), "skewed": dict(report.skewed),
                   "log_sim_time": report.log_sim_time, "mixed": report.mixed,
                   "notice": clocks},
        "notes": notes,
    }


def info_dict(rec: Recording, *, facts: bool = True,
              stamp_tolerance_s: float = DEFAULT_STAMP_TOLERANCE_S) -> dict[str, Any]:
    """The summary ``info --json`` prints (``facts``: with the per-file facts, the clocks and
    the notes on merged recordings)."""
    extra = _facts(rec, stamp_tolerance_s=stamp_tolerance_s) if facts else {}
    return {**_summary(rec), **extra}


def _summary(rec: Recording) -> dict[str, Any]:
    return {
        "paths": [str(p) for p in rec.paths],
        "format": rec.format,
        "start_ns": rec.start_ns,
        "end_ns": rec.end_ns,
        "duration_ns": rec.duration_ns,
        "message_count": rec.message_count,
        "topics": [
            {
                "name": t.name,
                "msgtype": t.msgtype,
                "count": t.count,
                "encoding": t.encoding,
                "first_ns": t.first_ns,
                "last_ns": t.last_ns,
                "rate_hz": t.rate_hz,
            }
            for t in rec.topics
        ],
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "log_time_ns": a.log_time_ns,
             "create_time_ns": a.create_time_ns, "size_bytes": len(a.data)}
            for a in rec.attachments
        ],
        "metadata": [{"name": m.name, "entries": dict(m.metadata)} for m in rec.metadata],
        "salvage": [
            {
                "path": r.path,
                "skipped_bytes": r.skipped_bytes,
                "skipped_records": r.skipped_records,
                "reason": r.reason,
            }
            for r in rec.salvage_reports
        ],
    }


def report_salvage(rec: Recording) -> None:
    """One line per salvaged file on stderr."""
    for r in rec.salvage_reports:
        if r.damaged:
            click.echo(
                f"salvaged {r.path}: skipped {r.skipped_bytes} bytes and {r.skipped_records} "
                f"records ({r.reason or 'damaged'})",
                err=True,
            )
        else:
            click.echo(f"salvage {r.path}: nothing to skip, the file is intact", err=True)


def _print_info(summary: dict[str, Any]) -> None:
    lines = []
    paths = summary["paths"]
    lines.append(f"path:        {paths[0]}")
    lines.extend(f"             {p}" for p in paths[1:])
    lines.append(f"format:      {summary['format']}")
    lines.append(f"duration:    {_duration(summary['duration_ns'])}")
    lines.append(f"start:       {_stamp(summary['start_ns'])}")
    lines.append(f"end:         {_stamp(summary['end_ns'])}")
    lines.append(f"messages:    {summary['message_count']}")
    topics = summary["topics"]
    if topics:
        width = max(len(t["name"]) for t in topics)
        cwidth = max(len(str(t["count"])) for t in topics)
        for i, t in enumerate(topics):
            rate = f"{t['rate_hz']:8.2f} Hz" if t["rate_hz"] is not None else " " * 11
            head = "topics:     " if i == 0 else "            "
            lines.append(
                f"{head} {t['name']:<{width}}  {t['count']:>{cwidth}} msgs {rate}  "
                f"{t['msgtype']} [{t['encoding']}]"
            )
    else:
        lines.append("topics:      none")
    for i, a in enumerate(summary.get("attachments", [])):
        head = "attachments:" if i == 0 else "            "
        lines.append(f"{head} {a['name']}  {_size(a['size_bytes'])}  {a['media_type'] or '-'}  "
                     f"log {_stamp(a['log_time_ns']).split(' UTC')[0]}")
    for i, m in enumerate(summary.get("metadata", [])):
        head = "metadata:   " if i == 0 else "            "
        n = len(m["entries"])
        keys = ", ".join(list(m["entries"])[:4]) + (", …" if n > 4 else "")
        lines.append(f"{head} {m['name']}  {n} entr{'y' if n == 1 else 'ies'}"
                     + (f" ({keys})" if keys else ""))
    lines.extend(_facts_lines(summary))
    click.echo("\n".join(lines))


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def _facts_lines(summary: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    files = summary.get("files", [])
    several = len(files) > 1
    for i, f in enumerate(files):
        head = "files:      " if i == 0 else "            "
        comp = ", ".join(f"{k} ×{v}" if f["chunks"] is not None else k
                         for k, v in sorted(f["compression"].items())) or "-"
        n = f["chunks"]
        chunks = "no chunks" if n is None else f"{n} chunk" + ("" if n == 1 else "s")
        if not f["indexed"]:
            chunks = "no index (fusion-replay reindex rebuilds it)"
        span = ""
        if several and f["start_ns"] is not None and f["end_ns"] is not None:
            span = (f"  {_stamp(f['start_ns']).split(' UTC')[0]} → "
                    f"{_stamp(f['end_ns']).split(' UTC')[0]}")
        name = Path(f["path"]).name
        lines.append(f"{head} {name}  {_size(f['size_bytes'])}  {f['format']}  {chunks}  "
                     f"compression: {comp}{span}")
    gaps = summary.get("gaps", [])
    for i, g in enumerate(gaps[:5]):
        head = "gaps:       " if i == 0 else "            "
        lines.append(f"{head} {describe_span(g['duration_ns'])} without messages after "
                     f"{_stamp(g['after_ns']).split(' (')[0]}")
    if len(gaps) > 5:
        lines.append(f"             and {len(gaps) - 5} more")
    clocks = summary.get("clocks", {}).get("notice")
    if clocks:
        lines.append(f"clocks:      {clocks}")
    for i, note in enumerate(summary.get("notes", [])):
        lines.append(("note:        " if i == 0 else "             ") + note)
    return lines


@click.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@_salvage_option
@click.option("--stamp-tolerance", type=float, default=DEFAULT_STAMP_TOLERANCE_S,
              show_default=True, metavar="S",
              help="Header stamps further than S seconds from the log time are flagged.")
@click.option("--types", "show_types", is_flag=True,
              help="List each topic's message type with its field paths instead (to write a "
              "detection mapping; echo --fields TYPE does one type).")
def info(paths: Sequence[Path], as_json: bool, salvage: bool, stamp_tolerance: float,
         show_types: bool) -> None:
    """Summarise recordings (opened together as one timeline): format, duration, topics,
    and per file its size, compression and chunks; flags sim time, mixed clocks, gaps and
    recordings that do not belong together."""
    with open_recording(list(paths), salvage=salvage) as rec:
        if show_types:
            from replay.field_cli import field_lines

            seen: set[str] = set()
            for t in rec.topics:
                if t.msgtype in seen or t.encoding not in ("ros1", "cdr"):
                    continue
                seen.add(t.msgtype)
                click.echo(f"--- {t.name}")
                click.echo("\n".join(field_lines(t.name, rec)))
            return
        summary = info_dict(rec, stamp_tolerance_s=stamp_tolerance)
        if as_json:
            json.dump(summary, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            _print_info(summary)
        if salvage:
            report_salvage(rec)


def _parse_time(text: str | None, rec: Recording) -> int | None:
    """``--start/--end``: seconds from the recording's start, or absolute with a leading ``@``."""
    if text is None:
        return None
    try:
        if text.startswith("@"):
            return round(float(text[1:]) * 1e9)
        offset = round(float(text) * 1e9)
    except ValueError:
        raise click.BadParameter(
            f"{text!r} is not a time (seconds from the start, or @UNIX_SECONDS)"
        ) from None
    return (rec.start_ns or 0) + offset


@click.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), help="Save to an .rrd.")
@click.option("--spawn", is_flag=True, help="Spawn a Rerun viewer.")
@click.option("--connect", "connect_url", default=None, help="Connect to a viewer (gRPC URL).")
@click.option("--serve-web", is_flag=True, help="Serve a web viewer.")
@click.option("--topic", "topics", multiple=True, help="Only these topics (repeatable).")
@click.option("--start", default=None, help="Start: seconds from the beginning, or @UNIX_SECONDS.")
@click.option("--end", default=None, help="End: seconds from the beginning, or @UNIX_SECONDS.")
@_timeline_options
@_salvage_option
def view(
    paths: Sequence[Path],
    rrd: Path | None,
    spawn: bool,
    connect_url: str | None,
    serve_web: bool,
    topics: Sequence[str],
    start: str | None,
    end: str | None,
    timeline: str | None,
    stamp_tolerance: float | None,
    attach: Sequence[str],
    cloud_stride: int,
    salvage: bool,
) -> None:
    """Log a raw recording to Rerun (headless with --rrd, or a live viewer)."""
    if not (rrd or spawn or connect_url or serve_web):
        raise click.UsageError("give --rrd PATH, --spawn, --connect URL or --serve-web")
    _view(paths, rrd=rrd, spawn=spawn, connect_url=connect_url, serve_web=serve_web,
          topics=topics, start=start, end=end, timeline=timeline,
          stamp_tolerance=stamp_tolerance, attach=attach, cloud_stride=cloud_stride,
          salvage=salvage)


def _view(paths: Sequence[Path], *, rrd: Path | None, spawn: bool, connect_url: str | None,
          serve_web: bool, topics: Sequence[str], start: str | None, end: str | None,
          timeline: str | None, stamp_tolerance: float | None, attach: Sequence[str],
          cloud_stride: int, salvage: bool) -> None:  # fmt: skip
    with open_recording(list(paths), salvage=salvage) as rec:
        summary = view_recording(
            rec,
            topics=list(topics) or None,
            start_ns=_parse_time(start, rec),
            end_ns=_parse_time(end, rec),
            rrd_path=rrd,
            spawn=spawn,
            connect_url=connect_url,
            serve_web=serve_web,
            hold=wait_for_ctrl_c,
            timeline=timeline,
            stamp_tolerance_s=stamp_tolerance,
            attach=parse_attach(attach),
            cloud_stride=cloud_stride,
        )
        if salvage:
            report_salvage(rec)
    *notices, last = summary.splitlines()
    for notice in notices:  # clocks, TF, what was not shown
        click.echo(f"{WARNING_PREFIX}{notice}", err=True)
    click.echo(last, err=True)



@click.command()
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), help="Save to an .rrd.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write products and results to this folder.")
@click.option("--spawn", is_flag=True, help="Spawn a Rerun viewer.")
@click.option("--connect", "connect_url", default=None, help="Connect to a viewer (gRPC URL).")
@click.option("--serve-web", is_flag=True, help="Serve a web viewer.")
@click.option("--start", default=None, help="Start: seconds from the beginning, or @UNIX_SECONDS.")
@click.option("--end", default=None, help="End: seconds from the beginning, or @UNIX_SECONDS.")
@click.option("--step", is_flag=True,
              help="Step frame by frame, one command a line (each ended by Enter): Enter or n "
              "next, b back, a number jumps to that frame, 's SECONDS' seeks, q quits.")
@click.option("--scans-mcap", is_flag=True,
              help="With --out: also write every Scan product (fused scans) to products.mcap.")
@_timeline_options
@_salvage_option
def run(config: Path, rrd: Path | None, attach: Sequence[str], stamp_tolerance: float | None,
        **options: Any) -> None:
    """Run a pipeline (TOML) over its recordings.

    --out writes summary.json, scalars.csv and the artefacts of the modules (maps as
    map_server PGM/YAML and PNG). Ctrl-C stops and keeps what was written.
    """
    pipeline = load_pipeline(config)
    run_pipeline_cli(pipeline, rrd_path=rrd, parse_time=_parse_time, attach=parse_attach(attach),
                     stamp_tolerance_s=stamp_tolerance, **options)
