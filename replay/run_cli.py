"""What ``fusion-replay run`` does: outputs, the interactive ``--step`` keys, Ctrl-C.

``--step`` reads one command per line after each frame::

    Enter, n or →      the next frame
    b or ←             the previous frame (recomputed; stateful modules restart from a reset)
    NUMBER             jump to frame NUMBER
    s SECONDS          seek to SECONDS from the first frame (s @UNIX_SECONDS: absolute)
    q                  quit (what was logged is kept)

Ctrl-C, at a prompt or while frames run, stops the run and keeps what was written: the
``.rrd`` is closed cleanly and renamed, ``--out`` gets its tables and artefacts with
``"interrupted": true`` in ``summary.json``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from replay.artefacts import ArtefactCollector
from replay.clocks import DEFAULT_STAMP_TOLERANCE_S, choose_timelines, clock_report, sample_clocks
from replay.config import PipelineConfig
from replay.errors import WARNING_PREFIX, ReplayError
from replay.outputs import finish, prepare_dir, prepare_file, write_text_atomic
from replay.products import Scalars
from replay.rerun_ids import application_id
from replay.runner import FrameResult, Runner
from replay.sources import Recording, open_recording
from replay.tf import StaticTransform
from replay.viewing import wait_for_ctrl_c

if TYPE_CHECKING:
    from replay.rerun_sink import RerunSink

__all__ = ["STEP_HELP", "run_pipeline_cli", "scalar_rows", "step_interactively"]

STEP_HELP = ("Enter/n/→ next · b/← back · NUMBER jump to frame · s SECONDS seek · q quit")
_NEXT = {"", "n", "next", "\x1b[c", "\x1boc", "j", "+"}
_BACK = {"b", "back", "p", "\x1b[d", "\x1bod", "k", "-"}


def scalar_rows(result: FrameResult) -> list[dict[str, Any]]:
    """Long-form rows (frame, stamp_ns, product, key, value) of the frame's Scalars products."""
    rows = []
    for key, product in result.products.items():
        if isinstance(product, Scalars):
            for name, value in product.values.items():
                rows.append({"frame": result.index, "stamp_ns": result.stamp_ns,
                             "product": key, "key": name, "value": value})
    return rows


def _command(runner: Runner, line: str, say: Callable[[str], None]) -> FrameResult | str | None:
    """Run one ``--step`` command; the frame it leads to, ``None`` past the end, or ``"q"``,
    ``"stay"`` (nothing to do), ``"first"`` (already at the first frame)."""
    text = line.strip()
    low = text.lower()
    if low in ("q", "quit", "exit"):
        return "q"
    if low in _NEXT:
        return runner.step()
    if low in _BACK:
        back = runner.step_back()
        return "first" if back is None else back
    if low.isdigit():
        return runner.goto(int(low))
    if low.startswith("s ") or low.startswith("seek "):
        arg = text.split(None, 1)[1].strip()
        try:
            if arg.startswith("@"):
                runner.seek(stamp_ns=round(float(arg[1:]) * 1e9))
            else:
                runner.seek(float(arg))
        except ValueError:
            say(f"not a time: {arg!r} (seconds from the first frame, or @UNIX_SECONDS)")
            return "stay"
        return runner.step()
    say(f"unknown command {text!r}: {STEP_HELP}")
    return "stay"


def step_interactively(
    runner: Runner,
    *,
    read: Callable[[str], str],
    say: Callable[[str], None],
    on_frame: Callable[[FrameResult], None],
) -> int:
    """Drive ``runner`` one command at a time (see the module docstring); returns how many
    frames were shown. Ctrl-C and end of input quit."""
    shown = 0
    result = runner.step()
    say(STEP_HELP)
    while result is not None:
        on_frame(result)
        shown += 1
        names = ", ".join(sorted(result.products)) or "no products"
        say(f"frame {result.index} @ {result.stamp_ns}: {names}")
        while True:
            try:
                line = read("> ")
            except EOFError:
                return shown
            outcome = _command(runner, line, say)
            if outcome == "q":
                return shown
            if outcome == "first":
                say("already at the first frame")
                continue
            if outcome == "stay":
                continue
            break
        result = outcome if not isinstance(outcome, str) else None
        if result is None:
            say("end of the recording")
    return shown


def _timelines(
    recording: Recording, pipeline: PipelineConfig, requested: str | None,
    tolerance_s: float | None,
) -> tuple[str, str | None]:
    topics = [s.topic for s in (*pipeline.streams, *pipeline.every_streams)]
    tolerance = DEFAULT_STAMP_TOLERANCE_S if tolerance_s is None else tolerance_s
    report = clock_report(sample_clocks(recording, topics=topics), tolerance_s=tolerance)
    return choose_timelines(requested, report)


def run_pipeline_cli(
    pipeline: PipelineConfig,
    *,
    rrd_path: Path | None,
    out_dir: Path | None,
    spawn: bool,
    connect_url: str | None,
    serve_web: bool,
    start: str | None,
    end: str | None,
    step: bool,
    salvage: bool,
    parse_time: Callable[[str | None, Recording], int | None],
    timeline: str | None = None,
    stamp_tolerance_s: float | None = None,
    attach: Sequence[StaticTransform] = (),
    scans_mcap: bool = False,
    cloud_stride: int = 1,
) -> None:
    """What ``fusion-replay run`` does (outputs are written under temporary names first)."""
    import click

    def say(text: str) -> None:
        click.echo(text, err=True)

    rrd = rrd_path or pipeline.outputs.rrd
    out = out_dir or pipeline.outputs.dir
    if step and not sys.stdin.isatty():
        raise ReplayError("--step needs an interactive terminal (it reads a key per frame)")
    recording = open_recording(list(pipeline.recordings), salvage=salvage)
    sink: RerunSink | None = None
    partial_rrd = None
    artefacts: ArtefactCollector | None = None
    try:
        start_ns, end_ns = parse_time(start, recording), parse_time(end, recording)
        from replay.name_check import check_pipeline_names
        from replay.tf_links import check_attach

        # A topic's or a frame name's typo is one line before any output exists.
        check_pipeline_names(pipeline, recording)
        check_attach(recording, attach)
        if out is not None:
            prepare_dir(out)
        if rrd is not None or spawn or connect_url or serve_web:
            from replay.rerun_sink import RerunSink

            if rrd is not None:
                partial_rrd = prepare_file(rrd)
            timelines, notice = _timelines(recording, pipeline, timeline, stamp_tolerance_s)
            if notice:
                say(WARNING_PREFIX + notice)
            sink = RerunSink(rrd_path=partial_rrd, spawn=spawn, connect_url=connect_url,
                             serve_web=serve_web, recording_id=pipeline.name,
                             application_id=application_id("run", pipeline.name),
                             timelines=timelines, cloud_stride=cloud_stride)  # fmt: skip
            sink.log_static_transforms(attach)
        rows: list[dict[str, Any]] = []
        interrupted = False
        started = time.perf_counter()
        with Runner(pipeline, sink=sink, recording=recording, start_ns=start_ns,
                    end_ns=end_ns) as runner:
            if out is not None:
                artefacts = ArtefactCollector(runner.modules, out_dir=out, scans_mcap=scans_mcap)

            def on_frame(result: FrameResult) -> None:
                if out is not None:
                    rows.extend(scalar_rows(result))
                if artefacts is not None:
                    artefacts.add(result.products)

            count = 0
            try:
                if step:
                    count = step_interactively(runner, read=input, say=say, on_frame=on_frame)
                else:
                    count = runner.run(progress=True, on_frame=on_frame).frames
            except KeyboardInterrupt:
                interrupted = True
                count = len(runner.scheduler.known_ticks_ns)
            summary = runner.summary(count, time.perf_counter() - started)
        if sink is not None:
            sink.send_blueprint()
            if sink.serve_uri and not interrupted:
                wait_for_ctrl_c(sink.serve_uri)
            tf_notice = sink.tf_warning()
            sink.close()
            if tf_notice:
                say(WARNING_PREFIX + tf_notice)
        if partial_rrd is not None and rrd is not None:
            finish(partial_rrd, rrd)
        if out is not None:
            doc = {**summary.as_dict(), "interrupted": interrupted}
            write_text_atomic(out / "summary.json", json.dumps(doc, indent=2) + "\n")
            header = "frame,stamp_ns,product,key,value\n"
            body = "".join(f"{r['frame']},{r['stamp_ns']},{r['product']},{r['key']},{r['value']}\n"
                           for r in rows)
            write_text_atomic(out / "scalars.csv", header + body)
            if artefacts is not None:
                for path in artefacts.write():
                    say(f"  wrote {path}")
        if interrupted:
            where = f"; {rrd} holds what was logged" if rrd is not None else ""
            say(f"interrupted after {summary.frames} frames{where}")
        say(f"{summary.pipeline}: {summary.frames} frames in {summary.wall_s:.2f} s; products: "
            + ", ".join(f"{k} ×{v}" for k, v in sorted(summary.products.items())))
        for name, st in summary.sync.streams.items():
            say(f"  {name}: {st.received} received, {st.used} used, {st.unmatched} unmatched, "
                f"{st.late} late, {st.out_of_order} out of order")
    finally:
        if artefacts is not None:
            artefacts.abort()
        if sink is not None:
            sink.close()
        recording.close()
        if partial_rrd is not None:
            partial_rrd.unlink(missing_ok=True)
