"""The everyday commands users of ``rosbag``, ``ros2 bag`` and ``mcap`` reach for: ``echo``,
``filter``, ``reindex`` and ``convert bag|mcap|ros2``.

Times (``--start``/``--end``) are seconds from the recording's start, or ``@UNIX_SECONDS``;
``--end`` is exclusive. Outputs are written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import base64
import itertools
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from replay.commands import _parse_time, report_salvage
from replay.convert.recordings import FORMATS, CopyReport, copy_recording, format_for
from replay.plain import plain, to_json, to_text
from replay.sources import RawMessage, Recording, open_recording

__all__ = ["convert_bag", "convert_mcap", "convert_ros2", "echo", "filter_cmd", "reindex"]

_paths = click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
_out = click.option("--out", "out", required=True, type=click.Path(path_type=Path),
                    help="The file (or ROS2 bag directory) to write; must not exist.")
_topics = click.option("--topic", "topics", multiple=True,
                       help="Only this topic (repeatable; default: all).")
_exclude = click.option("--exclude", "exclude", multiple=True,
                        help="Leave this topic out (repeatable).")
_start = click.option("--start", default=None,
                      help="Start: seconds from the beginning, or @UNIX_SECONDS.")
_end = click.option("--end", default=None,
                    help="End (exclusive): seconds from the beginning, or @UNIX_SECONDS.")
_salvage = click.option("--salvage", is_flag=True,
                        help="Read every intact message of a damaged file.")


def _selection(rec: Recording, topics: Sequence[str], exclude: Sequence[str]) -> list[str] | None:
    for t in (*topics, *exclude):
        rec.topic(t)
    if not topics and not exclude:
        return None
    chosen = list(topics) or [t.name for t in rec.topics]
    return [t for t in chosen if t not in set(exclude)]


@click.command()
@click.argument("paths", nargs=-1, type=click.Path(path_type=Path))
@_topics
@_start
@_end
@click.option("--fields", "fields_of", default=None, metavar="TYPE|TOPIC",
              help="List the field paths of a message type (or of a topic's type) instead, "
              "to write a detection mapping with (docs/field_runs.md); no recording needed "
              "for built-in types and --msg-path ones.")
@click.option("--map", "map_options", multiple=True, metavar="KEY=PATH",
              help="Print the --topic's messages as the boxes a field mapping makes (its type's "
              "shipped mapping, these keys over it; repeatable: --map boxes=objects ...; "
              "--map shipped: the shipped mapping alone).")
@click.option("--json", "as_json", is_flag=True,
              help="One JSON object per message and line (topic, msgtype, log_time_ns, "
              "publish_time_ns, sequence, stamp_ns, data); byte arrays in base64.")
@click.option("--raw", is_flag=True,
              help="Do not decode: print each message's bytes (hex; base64 in --json), for "
              "any message encoding.")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="At most N messages.")
@click.option("--full", is_flag=True, help="Print long arrays whole (text output).")
@_salvage
def echo(paths: Sequence[Path], topics: Sequence[str], start: str | None, end: str | None,
         fields_of: str | None, map_options: Sequence[str], as_json: bool, raw: bool,
         limit: int | None, full: bool, salvage: bool) -> None:
    """Print messages (like rostopic/ros2 topic echo), in log-time order."""
    from replay import field_cli

    if fields_of is not None:
        if not paths:
            click.echo("\n".join(field_cli.field_lines(fields_of, None)))
            return
        with open_recording(list(paths), salvage=salvage) as rec:
            click.echo("\n".join(field_cli.field_lines(fields_of, rec)))
        return
    if not paths:
        raise click.UsageError("Missing argument 'PATHS...'")
    if map_options:
        if len(topics) != 1:
            raise click.UsageError("--map needs exactly one --topic")
        with open_recording(list(paths), salvage=salvage) as rec:
            for line in field_cli.mapped_lines(rec, topics[0], map_options, limit):
                click.echo(line)
        return
    with open_recording(list(paths), salvage=salvage) as rec:
        wanted = _selection(rec, topics, ())
        start_ns, end_ns = _parse_time(start, rec), _parse_time(end, rec)
        out = sys.stdout
        if raw:
            raws = rec.raw_messages(topics=wanted, start=start_ns, end=end_ns)
            for item in itertools.islice(raws, limit):
                out.write(_raw_line(item, as_json=as_json, full=full))
            if salvage:
                report_salvage(rec)
            return
        messages = rec.messages(topics=wanted, start=start_ns, end=end_ns)
        for n, msg in enumerate(messages):
            if limit is not None and n >= limit:
                break
            if as_json:
                doc = {"topic": msg.topic, "msgtype": msg.msgtype,
                       "log_time_ns": msg.log_time_ns, "publish_time_ns": msg.publish_time_ns,
                       "sequence": msg.sequence, "stamp_ns": msg.stamp_ns,
                       "data": plain(msg.data, bytes_as="base64")}  # fmt: skip
                out.write(to_json(doc) + "\n")
                continue
            out.write(f"--- {msg.topic}  {msg.msgtype}  log {_secs(msg.log_time_ns)}  "
                      f"stamp {_secs(msg.stamp_ns)}\n")
            body = to_text(plain(msg.data), max_items=1 << 30 if full else 16)
            out.write("\n".join(body) + "\n")
        if salvage:
            report_salvage(rec)


_RAW_BYTES = 64
"""``echo --raw`` prints this many bytes of a message in text (``--full``: all)."""


def _raw_line(item: RawMessage, *, as_json: bool, full: bool) -> str:
    """One undecoded message: a JSON line (payload in base64) or a header and hex line."""
    ch = item.channel
    data = bytes(item.data)
    if as_json:
        doc = {"topic": ch.topic, "msgtype": ch.msgtype, "encoding": ch.encoding,
               "log_time_ns": item.log_time_ns, "publish_time_ns": item.publish_time_ns,
               "sequence": item.sequence, "size": len(data),
               "data_base64": base64.b64encode(data).decode("ascii")}  # fmt: skip
        return to_json(doc) + "\n"
    shown = data if full else data[:_RAW_BYTES]
    more = f" … ({len(data) - len(shown)} more bytes)" if len(shown) < len(data) else ""
    return (f"--- {ch.topic}  {ch.msgtype or '(no schema)'} [{ch.encoding}]  log "
            f"{_secs(item.log_time_ns)}  publish {_secs(item.publish_time_ns)}  sequence "
            f"{item.sequence}\n{len(data)} bytes: {shown.hex(' ')}{more}\n")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'s' * (n != 1)}"


def _secs(ns: int) -> str:
    s, frac = divmod(ns, 1_000_000_000)
    return f"{s}.{frac:09d}"


def _say(report: CopyReport, verb: str) -> None:
    topics = len(report.topics)
    line = (f"{verb} {report.messages} messages of {topics} topic{'s' * (topics != 1)} into "
            f"{report.out} ({report.format})")
    if report.attachments or report.metadata:
        line += (f"; kept {_count(report.attachments, 'attachment')} and "
                 f"{_count(report.metadata, 'metadata record')}")
    if report.converted:
        line += f"; re-serialised: {', '.join(sorted(report.converted))}"
    click.echo(line, err=True)


def _copy(paths: Sequence[Path], out: Path, *, fmt: str, topics: Sequence[str] = (),
          exclude: Sequence[str] = (), start: str | None = None, end: str | None = None,
          salvage: bool = False, **options: Any) -> CopyReport:  # fmt: skip
    from replay.progress import long_step

    resolved = {p.resolve() for p in paths}
    if out.resolve() in resolved:
        raise click.UsageError(f"--out {out} is an input; choose another name")
    with open_recording(list(paths), salvage=salvage) as rec:
        wanted = _selection(rec, topics, exclude)
        total = sum(t.count for t in rec.topics if wanted is None or t.name in wanted)
        with long_step(f"convert to {fmt}", total=total, unit="msg") as bar:
            report = copy_recording(rec, out, fmt=fmt, topics=wanted,
                                    start_ns=_parse_time(start, rec), end_ns=_parse_time(end, rec),
                                    progress=bar.update, **options)  # fmt: skip
        if salvage:
            report_salvage(rec)
    return report


@click.command(name="filter")
@_paths
@_out
@_topics
@_exclude
@_start
@_end
@click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
              help="Output format [default: from --out: .bag ros1, .mcap mcap, a directory "
              "ros2; else the input's].")
@click.option("--storage", type=click.Choice(("sqlite3", "mcap")), default="sqlite3",
              show_default=True, help="Storage of a ROS2 bag output.")
@_salvage
def filter_cmd(paths: Sequence[Path], out: Path, topics: Sequence[str], exclude: Sequence[str],
               start: str | None, end: str | None, fmt: str | None, storage: str,
               salvage: bool) -> None:  # fmt: skip
    """Copy some topics and a time range into a new recording (schemas kept)."""
    with open_recording(list(paths)) as rec:
        source = _source_format(rec)
    fmt = fmt or format_for(out, source)
    _say(_copy(paths, out, fmt=fmt, topics=topics, exclude=exclude, start=start, end=end,
               salvage=salvage, storage=storage), "wrote")


def _source_format(rec: Recording) -> str:
    kinds = set(rec.format.split("+"))
    if kinds == {"ros1"}:
        return "ros1"
    if kinds <= {"ros2-sqlite3", "ros2-mcap"}:
        return "ros2"
    return "mcap"


@click.command()
@click.argument("path", type=click.Path(path_type=Path))
@_out
def reindex(path: Path, out: Path) -> None:
    """Rebuild a damaged or unindexed recording's index (an MCAP without summary, a bag
    whose recording was cut off) into a new file of the same format; the input is untouched."""
    with open_recording(path, salvage=True) as rec:
        fmt = _source_format(rec)
        storage = "mcap" if "ros2-mcap" in rec.format else "sqlite3"
    report = _copy([path], out, fmt=fmt, salvage=True, storage=storage)
    _say(report, "reindexed")


def _convert_command(name: str, fmt: str, doc: str, *extra: Any) -> click.Command:
    def run(paths: Sequence[Path], out: Path, topics: Sequence[str], exclude: Sequence[str],
            start: str | None, end: str | None, salvage: bool, **options: Any) -> None:
        _say(_copy(paths, out, fmt=fmt, topics=topics, exclude=exclude, start=start, end=end,
                   salvage=salvage, **options), "converted")

    command: Any = run
    for decorator in reversed((_paths, _out, _topics, _exclude, _start, _end, *extra, _salvage)):
        command = decorator(command)
    return click.command(name=name, help=doc)(command)


convert_mcap = _convert_command(
    "mcap", "mcap",
    "Any recording into an MCAP file (ROS1 messages stay ROS1 unless --profile ros2).",
    click.option("--profile", "mcap_profile", type=click.Choice(("ros1", "ros2")), default=None,
                 help="Re-serialise every ROS message to ROS1 or to CDR (ros2) [default: keep]."),
    click.option("--compression", type=click.Choice(("zstd", "lz4", "none")), default="zstd",
                 show_default=True, help="Chunk compression."),
)
convert_bag = _convert_command(
    "bag", "ros1", "Any ROS recording into a ROS1 .bag (ROS2 messages re-serialised).",
    click.option("--compression", type=click.Choice(("none", "bz2", "lz4")), default="none",
                 show_default=True, help="Chunk compression."),
)
convert_ros2 = _convert_command(
    "ros2", "ros2", "Any ROS recording into a ROS2 bag directory (ROS1 messages as CDR).",
    click.option("--storage", type=click.Choice(("sqlite3", "mcap")), default="sqlite3",
                 show_default=True, help="Storage plugin of the bag."),
)
