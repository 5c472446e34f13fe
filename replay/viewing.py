"""``fusion-replay view``: a raw recording in Rerun (no modules)."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from replay.clocks import choose_timelines, clock_report, sample_clocks
from replay.errors import RecordingError
from replay.rerun_ids import application_id
from replay.sources import Message, Recording, TopicInfo
from replay.tf import StaticTransform
from replay.tf_links import check_attach, recording_tf_edges

if TYPE_CHECKING:
    from replay.rerun_sink import RerunSink

__all__ = ["not_shown_line", "view_recording", "wait_for_ctrl_c"]

MAX_NAMES_CHARS = 120
"""The topics named in the not-shown line stop before this many characters."""


def not_shown_line(
    skipped: Mapping[str, int], types: Mapping[str, str], *, limit: int = 3
) -> str | None:
    """One short line: how many topics had nothing to show, their types and the first few."""
    if not skipped:
        return None
    topics = sorted(skipped)
    kinds = sorted({types.get(t, "?") for t in topics})
    kind_text = ", ".join(kinds[:2]) + (f" and {len(kinds) - 2} more types"
                                        if len(kinds) > 2 else "")  # fmt: skip
    picked: list[str] = []
    for t in topics[:limit]:
        if picked and sum(len(p) + 2 for p in (*picked, t)) > MAX_NAMES_CHARS:
            break
        picked.append(t)
    shown = ", ".join(picked) + (", …" if len(topics) > len(picked) else "")
    noun = "topic" if len(topics) == 1 else "topics"
    return (f"not shown: {len(topics)} {noun} with no numbers, text or geometry "
            f"({kind_text}): {shown}")


def view_recording(
    rec: Recording,
    *,
    topics: list[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    rrd_path: Path | None = None,
    spawn: bool = False,
    connect_url: str | None = None,
    serve_web: bool = False,
    progress: bool = True,
    hold: Callable[[str], None] | None = None,
    timeline: str | None = None,
    stamp_tolerance_s: float | None = None,
    attach: Sequence[StaticTransform] = (),
    cloud_stride: int = 1,
    columnar: bool = True,
) -> str:
    """Log every message of ``rec`` (in log-time order); returns what to tell the user: notices
    (clocks, TF, what was not shown), one per line, then a one-line summary.

    The recording's TF tree is read first, so that every frame is logged once (a child where it
    has a parent anywhere, a root only where it has none); ``attach`` adds static transforms for
    frames the tree does not link. ``timeline`` is ``log``, ``stamp`` or ``both``; ``None``
    picks ``log`` when header stamps look like sim time or disagree with the log times by more
    than ``stamp_tolerance_s``, else ``both``.

    Into a file, topics of the types :meth:`RerunSink.log_columns` knows (scans, ranges, IMU,
    odometry, poses, ``/tf``) are read as column batches and sent whole (``columnar=False``:
    every message on its own, the same ``.rrd`` content); the others message by message, on the
    same ``frame`` numbering (each message's position in the recording's log-time order).

    The ``.rrd`` is written under a temporary name and renamed when complete; Ctrl-C stops the
    logging and keeps what was logged (the ``.rrd`` is closed cleanly and says so). With
    ``serve_web`` the data lives in this process: ``hold(uri)`` is called before the sink
    closes (the CLI waits there for Ctrl-C).
    """
    from replay.clocks import DEFAULT_STAMP_TOLERANCE_S
    from replay.outputs import finish, prepare_file
    from replay.progress import long_step
    from replay.rerun_sink import RerunSink, RerunSinkError

    started = time.perf_counter()
    shown: Counter[str] = Counter()
    skipped: Counter[str] = Counter()
    unloggable: Counter[str] = Counter()
    selected = [rec.topic(t) for t in topics] if topics else list(rec.topics)
    check_attach(rec, attach)
    total = sum(t.count for t in selected)
    tolerance = DEFAULT_STAMP_TOLERANCE_S if stamp_tolerance_s is None else stamp_tolerance_s
    report = clock_report(sample_clocks(rec, topics=[t.name for t in selected]),
                          tolerance_s=tolerance)  # fmt: skip
    timelines, clock_notice = choose_timelines(timeline, report)
    label = " + ".join(p.name for p in rec.paths)
    partial = prepare_file(rrd_path) if rrd_path is not None else None
    try:
        sink = RerunSink(rrd_path=partial, spawn=spawn, connect_url=connect_url,
                         serve_web=serve_web, application_id=application_id("view", label),
                         recording_id=label, timelines=timelines, cloud_stride=cloud_stride)
    except BaseException:
        if partial is not None:
            partial.unlink(missing_ok=True)
        raise
    interrupted = False
    columnar_ok = columnar and not rec.salvaging
    try:
        if sink.needs_tf_tree or topics or start_ns is not None or end_ns is not None:
            # A live viewer links roots as it goes, and a part of the recording may lack the
            # transforms that link its frames: read the whole tree first. A whole recording
            # into a file links its roots at the end, from every transform it logged.
            sink.declare_tf((e.parent, e.child) for e in recording_tf_edges(rec))
        sink.log_static_transforms(attach)
        with long_step("view", total=total, unit="msg", wanted=progress) as bar:
            try:
                by_columns, ranks = _columnar_topics(rec, sink, selected, start_ns, end_ns,
                                                     enabled=columnar_ok)
                done: Counter[str] = Counter()
                for batch in rec.topic_batches([t.name for t in by_columns], start_ns, end_ns):
                    first = done[batch.topic]
                    done[batch.topic] += len(batch)
                    try:
                        sink.log_columns(batch, ranks[batch.topic][first : first + len(batch)])
                    except RerunSinkError as err:
                        raise RecordingError(", ".join(str(p) for p in rec.paths),
                                             str(err)) from err
                    shown[batch.topic] += len(batch)
                    bar.update(len(batch))
                rest = [t.name for t in selected if t not in by_columns]
                order: npt.NDArray[np.int64] | None = None
                messages: Iterator[Message] = iter(())
                if not by_columns:
                    messages = rec.messages(topics=topics, start=start_ns, end=end_ns,
                                            undecodable="raw")
                elif rest:
                    order = np.sort(np.concatenate([ranks[t] for t in rest]))
                    messages = rec.messages(topics=rest, start=start_ns, end=end_ns,
                                            undecodable="raw")
                for position, msg in enumerate(messages):
                    index = position if order is None else int(order[position])
                    sink.set_frame(index, stamp_ns=msg.stamp_ns, log_time_ns=msg.log_time_ns)
                    try:
                        logged = sink.log_message(msg)
                    except RerunSinkError as err:
                        # A message the viewer cannot show (a damaged definition that lost a
                        # field of the standard type, say): the recording's fault, named as such.
                        if not rec.salvaging:
                            raise RecordingError(", ".join(str(p) for p in rec.paths),
                                                 str(err)) from err
                        unloggable[msg.topic] += 1
                        continue
                    if logged:
                        shown[msg.topic] += 1
                    else:
                        skipped[msg.topic] += 1
                    bar.update(1)
            except KeyboardInterrupt:
                interrupted = True
        sink.send_blueprint()
        if hold is not None and sink.serve_uri and not interrupted:
            hold(sink.serve_uri)
        tf_notice = sink.tf_warning()
        sink.close()
        if partial is not None and rrd_path is not None:
            finish(partial, rrd_path)
    finally:
        sink.close()
        if partial is not None:
            partial.unlink(missing_ok=True)
    wall = time.perf_counter() - started
    where = f" into {rrd_path}" if rrd_path is not None else ""
    types = {t.name: t.msgtype for t in rec.topics}
    lines = [n for n in (clock_notice, tf_notice, not_shown_line(skipped, types)) if n]
    text = (f"logged {sum(shown.values())} messages of {len(shown)} topics{where} "
            f"in {wall:.2f} s")
    if unloggable:
        text += (f"; skipped {sum(unloggable.values())} messages the viewer cannot show "
                 f"(damaged?): {', '.join(sorted(unloggable))}")
    if interrupted:
        text = f"interrupted: {text} (the file holds what was logged until Ctrl-C)"
    if sink.serve_uri:
        text += f"; serving at {sink.serve_uri}"
    return "\n".join([*lines, text])


def _columnar_topics(
    rec: Recording, sink: RerunSink, selected: Sequence[TopicInfo], start_ns: int | None,
    end_ns: int | None, *, enabled: bool,
) -> tuple[list[TopicInfo], dict[str, npt.NDArray[np.int64]]]:
    """The topics to log as columns, and every selected topic's message positions in the
    log-time order (none where the recording's index cannot give them)."""
    if not enabled:
        return [], {}
    picked = [t for t in selected if t.encoding in {"cdr", "ros1"} and t.count
              and sink.can_log_columns(t.msgtype, t.name) and rec.reads_columns(t.name)]
    if not picked:
        return [], {}
    ranks = rec.message_ranks([t.name for t in selected], start_ns, end_ns)
    if ranks is None:
        return [], {}
    return picked, ranks


def wait_for_ctrl_c(uri: str) -> None:
    """Keep serving (the data lives in this process) until the user presses Ctrl-C."""
    import click

    click.echo(f"serving the recording at {uri}; web viewer on http://localhost:9090; "
               "Ctrl-C to stop",
               err=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        click.echo("stopped serving", err=True)
