"""The runner: drives a pipeline's modules frame by frame and collects every product.

From Python::

    from replay.config import load_pipeline
    from replay.runner import Runner

    with Runner(load_pipeline("examples/pipelines/scan_clip.toml")) as runner:
        for result in runner.frames():
            print(result.index, result.products["clip.scan"].ranges_m[:5])

The runner feeds a :class:`~replay.tf.TransformBuffer` from the pipeline's TF topics (static
transforms once, dynamic ones up to a little past each frame), hands it to the modules, and
logs raw messages and products to a :class:`~replay.rerun_sink.RerunSink` when given one
(products at ``<prefix>modules/<module>/<output>``).
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from replay import registry
from replay.config import PipelineConfig
from replay.errors import FusionReplayError, ReplayError
from replay.module import Module, ModuleFrame
from replay.products import Scalars
from replay.progress import show_bar
from replay.sources import Message, Recording, open_recording
from replay.sync import Frame, Scheduler, SyncStats
from replay.tf import TransformBuffer
from replay.viewing import wait_for_ctrl_c

if TYPE_CHECKING:
    from replay.products import Product
    from replay.rerun_sink import RerunSink

__all__ = ["FrameResult", "RunSummary", "Runner", "run_pipeline_cli"]



@dataclass(frozen=True, slots=True, kw_only=True)
class FrameResult:
    """One frame and what every module made of it (keys ``<module>.<output>``)."""

    index: int
    stamp_ns: int
    frame: Frame
    products: Mapping[str, Product]
    tf: TransformBuffer | None = None
    """The runner's transform buffer at this frame (fed up to the frame plus the lookahead), for
    whoever scores the frame; it keeps filling as the run goes on."""


@dataclass(frozen=True, slots=True, kw_only=True)
class RunSummary:
    pipeline: str
    frames: int
    products: Mapping[str, int]
    sync: SyncStats
    tf_messages: int
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "pipeline": self.pipeline,
            "frames": self.frames,
            "products": dict(self.products),
            "tf_messages": self.tf_messages,
            "wall_s": round(self.wall_s, 3),
            "sync": {
                name: {
                    "received": s.received, "used": s.used, "unmatched": s.unmatched,
                    "late": s.late, "preroll": s.preroll, "out_of_order": s.out_of_order,
                }
                for name, s in self.sync.streams.items()
            },
        }


class Runner:
    """Runs one pipeline over its recordings."""

    def __init__(
        self,
        config: PipelineConfig,
        *,
        sink: RerunSink | None = None,
        salvage: bool = False,
        start_ns: int | None = None,
        end_ns: int | None = None,
        prefix: str = "",
        recording: Recording | None = None,
        modules: Mapping[str, Module] | None = None,
    ) -> None:
        self.config = config
        self._own_recording = recording is None
        self.recording = recording or open_recording(list(config.recordings), salvage=salvage)
        try:
            for spec in (*config.streams, *config.every_streams):
                self.recording.topic(spec.topic)
            self._stream_names = {s.name for s in config.streams}
            self._every_names = {s.name for s in config.every_streams}
            given = dict(modules or {})
            self.modules: dict[str, Module] = {
                m.name: given.pop(m.name) if m.name in given
                else registry.create(m.type, m.params, instance=m.name)
                for m in config.modules
            }
            present = {t.name for t in self.recording.topics}
            self._tf_static = [t for t in config.tf_topics if t in present and "static" in t]
            self._tf_dynamic = [t for t in config.tf_topics if t in present and "static" not in t]
            self.tf = TransformBuffer(static=config.static_transforms)
            self.tf_messages = 0
            self._static_msgs: list[Message] = []
            if self._tf_static:
                self._static_msgs = list(self.recording.messages(topics=self._tf_static))
            self.scheduler = Scheduler(
                self.recording, config.streams, driver=config.driver, policy=config.policy,
                window_ns=config.window_ns, end_ns=end_ns,
            )
        except BaseException:
            if self._own_recording:
                self.recording.close()
            raise
        self.sink = sink.scoped(prefix) if sink is not None and prefix else sink
        self._raw_sink = sink
        self._products = Counter[str]()
        self._start_ns = start_ns
        self._reset_state(start_ns)

    # -- state ---------------------------------------------------------------------------------

    def _reset_state(self, start_ns: int | None) -> None:
        self.tf = TransformBuffer(static=self.config.static_transforms)
        for msg in self._static_msgs:
            self.tf.feed(msg, static=True)
        for st in self.config.calibration_transforms:  # a calibration folder wins
            self.tf.add(st.parent, st.child, 0, st.translation_m, st.rotation_xyzw, static=True)
        self._tf_iter: Iterator[Message] | None = None
        self._tf_next: Message | None = None
        # Streams handed over whole: an iterator each and the message read ahead of a frame.
        self._every: dict[str, tuple[Iterator[Message], list[Message]]] = {}
        for spec in self.config.every_streams:
            begin = None if start_ns is None else start_ns - self.config.window_ns
            iterator = self.recording.messages(topics=[spec.topic], start=begin)
            self._every[spec.name] = (iterator, [])
        if self._tf_dynamic:
            begin = None if start_ns is None else start_ns - self.tf.cache_ns // 2
            self._tf_iter = self.recording.messages(topics=self._tf_dynamic, start=begin)
            self._tf_next = next(self._tf_iter, None)
        for module in self.modules.values():
            module.reset()
        if start_ns is not None:
            self.scheduler.seek(start_ns)
        if self._raw_sink is not None and self.config.outputs.log_raw:
            for msg in self._static_msgs:
                self._raw_sink.log_message(msg)

    def _feed_tf(self, until_ns: int) -> None:
        sink = self._raw_sink if self.config.outputs.log_raw else None
        while self._tf_next is not None and self._tf_next.log_time_ns <= until_ns:
            msg = self._tf_next
            self.tf.feed(msg)
            self.tf_messages += 1
            if sink is not None:
                sink.log_message(msg)
            self._tf_next = next(self._tf_iter, None) if self._tf_iter is not None else None

    def _collect(self, until_ns: int) -> dict[str, tuple[Message, ...]]:
        """Every message of each ``every`` stream up to ``until_ns`` on its own clock."""
        out: dict[str, tuple[Message, ...]] = {}
        for spec in self.config.every_streams:
            iterator, ahead = self._every[spec.name]
            got: list[Message] = []
            if ahead:
                if spec.time_ns(ahead[0]) > until_ns:
                    out[spec.name] = ()
                    continue
                got.append(ahead.pop())
            for msg in iterator:
                if spec.time_ns(msg) > until_ns:
                    ahead.append(msg)
                    break
                got.append(msg)
            out[spec.name] = tuple(got)
        return out

    def seek(self, time_ns: int) -> None:
        """Continue from the first frame at or after ``time_ns`` (modules are reset)."""
        self._reset_state(time_ns)

    # -- frames --------------------------------------------------------------------------------

    def _process(self, frame: Frame) -> FrameResult:
        self._feed_tf(frame.stamp_ns + self.config.tf_lookahead_ns)
        every = self._collect(frame.stamp_ns) if self._every else {}
        products: dict[str, Product] = {}
        for cfg in self.config.modules:
            inputs: dict[str, Any] = {}
            for logical, bound in cfg.inputs.items():
                value: Any
                if bound in self._stream_names:
                    value = frame.messages.get(bound)
                elif bound in self._every_names:
                    value = every[bound]
                else:
                    value = products.get(bound)
                if value is not None:
                    inputs[logical] = value
            view = ModuleFrame(index=frame.index, stamp_ns=frame.stamp_ns, inputs=inputs,
                               tf=self.tf)
            try:
                out = self.modules[cfg.name].step(view)
            except FusionReplayError as err:
                raise ReplayError(
                    f"module {cfg.name!r} ({cfg.type}) at frame {frame.index} "
                    f"(stamp {frame.stamp_ns}): {err}"
                ) from err
            for output, product in out.items():
                products[f"{cfg.name}.{output}"] = product
        self._products.update(products.keys())
        if self.sink is not None:
            self._log(frame, products, every)
        return FrameResult(index=frame.index, stamp_ns=frame.stamp_ns, frame=frame,
                           products=products, tf=self.tf)

    def _log(
        self, frame: Frame, products: Mapping[str, Product],
        every: Mapping[str, tuple[Message, ...]],
    ) -> None:
        if self.sink is None:
            return
        driver = frame.messages.get(self.config.driver)
        log_ns = driver.log_time_ns if driver is not None else frame.stamp_ns
        self.sink.set_frame(frame.index, stamp_ns=frame.stamp_ns, log_time_ns=log_ns)
        if self._raw_sink is not None and self.config.outputs.log_raw:
            self._raw_sink.log_frame(frame)
            for messages in every.values():
                for msg in messages:
                    self._raw_sink.log_message(msg)
        for key, product in products.items():
            module, _, output = key.partition(".")
            self.sink.log_product(f"modules/{module}/{output}", product,
                                  frame_index=frame.index, stamp_ns=frame.stamp_ns)

    def frames(self) -> Iterator[FrameResult]:
        """Frames from the current position to the end."""
        for frame in self.scheduler.frames():
            yield self._process(frame)

    def step(self) -> FrameResult | None:
        frame = self.scheduler.step()
        return None if frame is None else self._process(frame)

    def step_back(self) -> FrameResult | None:
        """The previous frame, recomputed (stateful modules restart from a reset)."""
        frame = self.scheduler.step_back()
        if frame is None:
            return None
        for module in self.modules.values():
            module.reset()
        return self._process(frame)

    def run(
        self, *, progress: bool = False, on_frame: Callable[[FrameResult], None] | None = None
    ) -> RunSummary:
        """Every frame to the end; returns the summary."""
        started = time.perf_counter()
        count = 0
        bar = None
        if show_bar(progress):
            from tqdm import tqdm

            total = self.recording.topic(self.config.stream(self.config.driver).topic).count
            bar = tqdm(total=total, unit="frame", desc=self.config.name, leave=False,
                       disable=None)
        try:
            for result in self.frames():
                count += 1
                if bar is not None:
                    bar.update(1)
                if on_frame is not None:
                    on_frame(result)
        finally:
            if bar is not None:
                bar.close()
        return RunSummary(
            pipeline=self.config.name, frames=count, products=dict(self._products),
            sync=self.scheduler.stats, tf_messages=self.tf_messages,
            wall_s=time.perf_counter() - started,
        )

    def close(self) -> None:
        if self._own_recording:
            self.recording.close()

    def __enter__(self) -> Runner:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def scalar_rows(result: FrameResult) -> list[dict[str, Any]]:
    """Long-form rows (frame, stamp_ns, product, key, value) of the frame's Scalars products."""
    rows = []
    for key, product in result.products.items():
        if isinstance(product, Scalars):
            for name, value in product.values.items():
                rows.append({"frame": result.index, "stamp_ns": result.stamp_ns,
                             "product": key, "key": name, "value": value})
    return rows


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
) -> None:
    """What ``fusion-replay run`` does (outputs are written under temporary names first)."""
    import click

    rrd = rrd_path or pipeline.outputs.rrd
    out = out_dir or pipeline.outputs.dir
    from replay.outputs import finish, prepare_dir, prepare_file, write_text_atomic

    if step and not sys.stdin.isatty():
        raise ReplayError("--step needs an interactive terminal (press Enter for each frame)")
    recording = open_recording(list(pipeline.recordings), salvage=salvage)
    sink = None
    partial_rrd = None
    try:
        start_ns, end_ns = parse_time(start, recording), parse_time(end, recording)
        if out is not None:
            prepare_dir(out)
        if rrd is not None or spawn or connect_url or serve_web:
            from replay.rerun_sink import RerunSink

            if rrd is not None:
                partial_rrd = prepare_file(rrd)
            sink = RerunSink(rrd_path=partial_rrd, spawn=spawn, connect_url=connect_url,
                             serve_web=serve_web, recording_id=pipeline.name)
        rows: list[dict[str, Any]] = []

        def on_frame(result: FrameResult) -> None:
            if out is not None:
                rows.extend(scalar_rows(result))
            if step:
                names = ", ".join(sorted(result.products)) or "no products"
                click.echo(f"frame {result.index} @ {result.stamp_ns}: {names}", err=True)
                input("Enter for the next frame (Ctrl-C to stop) ")

        with Runner(pipeline, sink=sink, recording=recording, start_ns=start_ns,
                    end_ns=end_ns) as runner:
            summary = runner.run(progress=not step, on_frame=on_frame)
        if sink is not None:
            sink.send_blueprint()
            if sink.serve_uri:
                wait_for_ctrl_c(sink.serve_uri)
            sink.close()
        if partial_rrd is not None and rrd is not None:
            finish(partial_rrd, rrd)
        if out is not None:
            write_text_atomic(out / "summary.json", json.dumps(summary.as_dict(), indent=2) + "\n")
            header = "frame,stamp_ns,product,key,value\n"
            body = "".join(f"{r['frame']},{r['stamp_ns']},{r['product']},{r['key']},{r['value']}\n"
                           for r in rows)
            write_text_atomic(out / "scalars.csv", header + body)
        click.echo(
            f"{summary.pipeline}: {summary.frames} frames in {summary.wall_s:.2f} s; products: "
            + ", ".join(f"{k} ×{v}" for k, v in sorted(summary.products.items())),
            err=True,
        )
        for name, st in summary.sync.streams.items():
            click.echo(
                f"  {name}: {st.received} received, {st.used} used, {st.unmatched} unmatched, "
                f"{st.late} late, {st.out_of_order} out of order", err=True,
            )
    finally:
        recording.close()
        if partial_rrd is not None:
            partial_rrd.unlink(missing_ok=True)
