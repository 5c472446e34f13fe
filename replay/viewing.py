"""``fusion-replay view``: a raw recording in Rerun (no modules)."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from replay.errors import RecordingError
from replay.sources import Recording

__all__ = ["view_recording", "wait_for_ctrl_c"]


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
) -> str:
    """Log every message of ``rec`` (in log-time order); returns a one-line summary.

    The ``.rrd`` is written under a temporary name and renamed when complete. With
    ``serve_web`` the data lives in this process: ``hold(uri)`` is called before the sink
    closes (the CLI waits there for Ctrl-C).
    """
    from tqdm import tqdm

    from replay.outputs import finish, prepare_file
    from replay.rerun_sink import RerunSink, RerunSinkError

    started = time.perf_counter()
    shown: Counter[str] = Counter()
    skipped: Counter[str] = Counter()
    unloggable: Counter[str] = Counter()
    selected = [rec.topic(t) for t in topics] if topics else list(rec.topics)
    total = sum(t.count for t in selected)
    partial = prepare_file(rrd_path) if rrd_path is not None else None
    try:
        sink = RerunSink(rrd_path=partial, spawn=spawn, connect_url=connect_url,
                         serve_web=serve_web, recording_id=" + ".join(p.name for p in rec.paths))
    except BaseException:
        if partial is not None:
            partial.unlink(missing_ok=True)
        raise
    try:
        with tqdm(total=total, unit="msg", desc="view", leave=False, disable=not progress or None
                  ) as bar:
            for index, msg in enumerate(rec.messages(topics=topics, start=start_ns, end=end_ns)):
                sink.set_frame(index, stamp_ns=msg.stamp_ns, log_time_ns=msg.log_time_ns)
                try:
                    logged = sink.log_message(msg)
                except RerunSinkError as err:
                    # A message the viewer cannot show (a damaged definition that lost a field
                    # of the standard type, say): the recording's fault, named as such.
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
        sink.send_blueprint()
        if hold is not None and sink.serve_uri:
            hold(sink.serve_uri)
        sink.close()
        if partial is not None and rrd_path is not None:
            finish(partial, rrd_path)
    finally:
        sink.close()
        if partial is not None:
            partial.unlink(missing_ok=True)
    wall = time.perf_counter() - started
    where = f" into {rrd_path}" if rrd_path is not None else ""
    text = (f"logged {sum(shown.values())} messages of {len(shown)} topics{where} "
            f"in {wall:.2f} s")
    if skipped:
        text += f"; not shown (no visual form): {', '.join(sorted(skipped))}"
    if unloggable:
        text += (f"; skipped {sum(unloggable.values())} messages the viewer cannot show "
                 f"(damaged?): {', '.join(sorted(unloggable))}")
    if sink.serve_uri:
        text += f"; serving at {sink.serve_uri}"
    return text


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
