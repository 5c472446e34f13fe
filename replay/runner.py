"""The runner: drives a pipeline's modules frame by frame and collects every product.

From Python::

    from replay.config import load_pipeline
    from replay.runner import Runner

    with Runner(load_pipeline("examples/pipelines/scan_clip.toml")) as runner:
        for result in runner:                       # = runner.frames()
            print(result.index, result.products["clip.scan"].ranges_m[:5])
        runner.seek(12.5)                           # seconds from the first frame
        runner.seek(stamp_ns=1_700_000_012_500_000_000)  # or an absolute stamp
        result = runner.step()                      # the frame at or after it
        back = runner.step_back()                   # the one before, recomputed
        tenth = runner.goto(10)                     # frame 10 of the run

The runner feeds a :class:`~replay.tf.TransformBuffer` from the pipeline's TF topics (static
transforms once, dynamic ones up to a little past each frame), hands it to the modules, and
logs raw messages and products to a :class:`~replay.rerun_sink.RerunSink` when given one
(products at ``<prefix>modules/<module>/<output>``).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any

from replay import registry
from replay.config import PipelineConfig
from replay.errors import FusionReplayError, ReplayError
from replay.field_map import FieldMap, FieldMapError, field_map_from_table, shipped_for
from replay.module import Module, ModuleFrame
from replay.progress import long_step
from replay.sources import Message, Recording, open_recording
from replay.sync import Frame, Scheduler, SyncStats
from replay.tf import TransformBuffer
from replay.tf_links import recording_tf_edges

if TYPE_CHECKING:
    from replay.products import Product
    from replay.rerun_sink import RerunSink

__all__ = ["FrameResult", "RunSummary", "Runner", "resolve_field_map"]


def resolve_field_map(recording: Recording, config: PipelineConfig, name: str) -> FieldMap:
    """The stream ``name``'s mapping for the message type its topic holds (a shipped mapping
    of that type under the keys given), every path checked against the type's definition."""
    table = dict(config.field_maps[name])
    where = str(table.pop("__where__", f"{config.source}: inputs.{name}"))
    topic = config.stream(name).topic
    msgtype, store = recording.typestore(topic)
    full = {**(shipped_for(str(table.get("type") or msgtype)) or {}), **table}
    if not set(full) & {"x", "x1", "center", "min"}:
        from replay.field_map import shipped_types

        raise FieldMapError(
            f"{where}: no mapping for {msgtype} on {topic} (shipped for: "
            f"{', '.join(shipped_types())}); give boxes, x, y, w, h, ... "
            f"(fusion-replay echo --fields {msgtype} lists its fields)")
    fmap = field_map_from_table(full, where=where, msgtype=msgtype)
    if store is not None:
        fmap.check(store, msgtype)
    return fmap



@dataclass(frozen=True, slots=True, kw_only=True)
class FrameResult:
    """One frame and what every module made of it (keys ``<module>.<output>``), and each mapped
    stream's boxes or tracks under the stream's name (:mod:`replay.field_map`)."""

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
        self.recording = recording or open_recording(list(config.recordings), salvage=salvage,
                                                      msg_paths=config.msg_paths)
        try:
            for spec in (*config.streams, *config.every_streams):
                self.recording.topic(spec.topic)
            self._stream_names = {s.name for s in config.streams}
            self._field_maps = {name: resolve_field_map(self.recording, config, name)
                                for name in config.field_maps}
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
        self._origin_ns: int | None = None
        if sink is not None:
            self._declare_tf(sink)
        self._reset_state(start_ns)

    def _declare_tf(self, sink: RerunSink) -> None:
        """Tell the sink the whole TF tree (recording and configured) before anything is
        logged, so that no frame is linked as a root and later logged as a child; log the
        configured static transforms with the raw messages."""
        statics = (*self.config.static_transforms, *self.config.calibration_transforms)
        sink.declare_tf((e.parent, e.child) for e in recording_tf_edges(
            self.recording, self.config.tf_topics))
        sink.declare_tf((t.parent, t.child) for t in statics)
        if self.config.outputs.log_raw:
            sink.log_static_transforms(statics)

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

    @property
    def origin_ns(self) -> int:
        """The stamp :meth:`seek` counts seconds from: the first driver message's time on the
        driver stream's clock (its header stamp, or its log time), offset included."""
        if self._origin_ns is None:
            spec = self.config.stream(self.config.driver)
            first = next(iter(self.recording.messages(topics=[spec.topic])), None)
            info = self.recording.topic(spec.topic)
            if first is not None:
                self._origin_ns = spec.time_ns(first)
            else:
                self._origin_ns = (info.first_ns or 0) + spec.offset_ns
        return self._origin_ns

    def seek(self, seconds: float | None = None, *, stamp_ns: int | None = None) -> None:
        """Continue from the first frame at or after ``seconds`` from the first frame
        (:attr:`origin_ns`), or at or after the absolute ``stamp_ns`` (one of the two); the
        modules are reset. The next :meth:`step` returns that frame, numbered as in the whole
        run (frames not seen yet are counted by the synchroniser, without running modules)."""
        if (seconds is None) == (stamp_ns is None):
            raise ReplayError("Runner.seek takes seconds from the start or stamp_ns=, one of them")
        target = int(stamp_ns) if stamp_ns is not None else self.origin_ns + round(
            float(seconds or 0.0) * 1e9)
        found = self._walk(lambda frame: frame.stamp_ns >= target, target_ns=target)
        self._reset_state(target if found is None else found)

    def goto(self, index: int) -> FrameResult | None:
        """Frame ``index`` of the run (``None`` past the end); modules are reset there."""
        if index < 0:
            raise ReplayError(f"frame {index}: frames count from 0")
        known = self.scheduler.known_ticks_ns
        if index >= len(known):
            found = self._walk(lambda frame: frame.index >= index, target_ns=None)
            if found is None:
                return None
            known = self.scheduler.known_ticks_ns
        self._reset_state(known[min(index, len(known) - 1)])
        return self.step()

    def _walk(self, reached: Callable[[Frame], bool], *, target_ns: int | None) -> int | None:
        """Step the synchroniser alone past the frames seen so far until ``reached`` (so that
        frame numbers stay those of the whole run); the stamp of that frame, ``None`` at the
        end. Nothing to do (``target_ns`` returned) when the target is among the frames seen,
        or when the run did not start at the beginning."""
        known = self.scheduler.known_ticks_ns
        if self._start_ns is not None or (
            target_ns is not None and known and target_ns <= known[-1]
        ):
            return target_ns
        if known:
            self.scheduler.seek(known[-1])
        else:
            self.scheduler.rewind()
        while (frame := self.scheduler.step()) is not None:
            if reached(frame):
                return frame.stamp_ns
        return None

    # -- frames --------------------------------------------------------------------------------

    def _process(self, frame: Frame) -> FrameResult:
        self._feed_tf(frame.stamp_ns + self.config.tf_lookahead_ns)
        every = self._collect(frame.stamp_ns) if self._every else {}
        mapped: dict[str, Product] = {}
        for name, fmap in self._field_maps.items():
            msg = frame.messages.get(name)
            if msg is not None:
                mapped[name] = fmap.apply(msg.data, stamp_ns=msg.stamp_ns)
        products: dict[str, Product] = {}
        for cfg in self.config.modules:
            inputs: dict[str, Any] = {}
            for logical, bound in cfg.inputs.items():
                value: Any
                if bound in mapped:
                    value = mapped[bound]
                elif bound in self._stream_names:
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
            for name, product in mapped.items():
                self.sink.log_product(f"inputs/{name}", product, frame_index=frame.index,
                                      stamp_ns=frame.stamp_ns)
        return FrameResult(index=frame.index, stamp_ns=frame.stamp_ns, frame=frame,
                           products={**products, **mapped}, tf=self.tf)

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

    def __iter__(self) -> Iterator[FrameResult]:
        """``for result in runner`` is :meth:`frames`."""
        return self.frames()

    def summary(self, frames: int, wall_s: float) -> RunSummary:
        """The run's summary after ``frames`` frames in ``wall_s`` seconds."""
        return RunSummary(
            pipeline=self.config.name, frames=frames, products=dict(self._products),
            sync=self.scheduler.stats, tf_messages=self.tf_messages, wall_s=wall_s,
        )

    def step(self) -> FrameResult | None:
        """The next frame, ``None`` at the end."""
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
        total = self.recording.topic(self.config.stream(self.config.driver).topic).count
        with long_step(f"run {self.config.name}", total=total, unit="frame",
                       wanted=progress) as bar:
            for result in self.frames():
                count += 1
                bar.update(1)
                if on_frame is not None:
                    on_frame(result)
        return self.summary(count, time.perf_counter() - started)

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
