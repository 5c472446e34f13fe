"""The :class:`RerunSink`: outputs, frames, scoped views, and dispatch to the converters.

The :class:`RerunSink`: the outputs (file, viewer, web), frames and scoped views, and the
dispatch of messages and products to their converters.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from datetime import timedelta
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Self

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from replay.rerun_sink.blueprints import default_blueprint
from replay.rerun_sink.columns import COLUMN_CONVERTERS
from replay.rerun_sink.generic import show_generic
from replay.rerun_sink.messages import MESSAGE_CONVERTERS, TF_TYPES
from replay.rerun_sink.products import PRODUCT_CONVERTERS
from replay.rerun_sink.stream import (
    LIVE_SERIES_FLUSH_ROWS,
    SERIES_FLUSH_ROWS,
    TIMELINE_FRAME,
    TIMELINE_LOG_TIME,
    TIMELINE_MODES,
    TIMELINE_STAMP,
    RerunSinkError,
    SinkStream,
    Times,
    join_path,
    topic_entity,
    viewer_executable,
)
from replay.sources.base import Message, Undecoded
from replay.sources.columns import Columns
from replay.tf import StaticTransform
from replay.tf_links import unlinked_frames, unlinked_warning

FILE_FLUSH_TICK = timedelta(days=3650)
"""The batcher's time tick when writing only a file: never (chunks are cut by size and by the
sink's own flushes, so they are the same on every run)."""

if TYPE_CHECKING:
    from replay.sync import Frame

__all__ = ["RerunSink"]


class RerunSink:
    """Logs raw messages, products and series into one Rerun recording.

    Args:
        application_id: Rerun application id (recordings of one id share blueprints).
        recording_id: Rerun recording id; random when ``None``.
        rrd_path: Save the recording to this ``.rrd`` file (headless).
        spawn: Start a local viewer and stream to it.
        connect_url: Stream to a running viewer (``rerun+http://host:9876/proxy``).
        serve_web: Serve the recording over gRPC and host a web viewer for it.
        prefix: Entity prefix of products and series (``strategies/<name>``).
        batch_rows: Rows of one entity (scans, clouds, poses, transforms, cones, paths) sent
            together with ``send_columns``, each row with its own times; at most 1 MiB of
            arrays per send. Default: 4096 when only saving to a file, 1 (each message at
            once) with a live viewer.
        timelines: ``both`` (``log_time`` and ``stamp``), ``log`` or ``stamp``: the timelines
            messages and products are logged on (the ``frame`` sequence in every case).
        cloud_stride: Log every n-th point of point clouds (raw and products), to keep
            ``.rrd`` files of dense depth cameras small; 1 logs every point.
    """

    def __init__(
        self,
        *,
        application_id: str = "fusion-replay",
        recording_id: str | None = None,
        rrd_path: str | Path | None = None,
        spawn: bool = False,
        connect_url: str | None = None,
        serve_web: bool = False,
        prefix: str = "",
        batch_rows: int | None = None,
        timelines: str = "both",
        cloud_stride: int = 1,
    ) -> None:
        if rrd_path is None and not spawn and connect_url is None and not serve_web:
            raise RerunSinkError(
                "the Rerun sink has no output: give rrd_path, spawn, connect_url or serve_web"
            )
        live = spawn or connect_url is not None or serve_web
        rows = batch_rows if batch_rows is not None else (1 if live else SERIES_FLUSH_ROWS)
        if rows < 1:
            raise RerunSinkError(f"batch_rows must be at least 1, not {batch_rows}")
        if cloud_stride < 1:
            raise RerunSinkError(f"cloud_stride must be at least 1, not {cloud_stride}")
        if timelines not in TIMELINE_MODES:
            raise RerunSinkError(
                f"timelines {timelines!r}: expected one of {', '.join(TIMELINE_MODES)}"
            )
        path = Path(rrd_path) if rrd_path is not None else None
        if path is not None and not path.parent.is_dir():
            raise RerunSinkError(f"{path}: folder {path.parent} does not exist")
        # A file alone is batched by size only: Rerun's default 200 ms tick cuts chunks by
        # wall-clock time, so the same data made differently many chunks from run to run.
        batching = None if live else rr.ChunkBatcherConfig(flush_tick=FILE_FLUSH_TICK)
        stream = rr.RecordingStream(
            application_id, recording_id=recording_id, make_default=False,
            make_thread_default=False, batcher_config=batching,
        )
        sinks: list[Any] = []
        self.serve_uri: str | None = None
        """The gRPC address a web viewer connects to (with ``serve_web``); the data is served
        from memory until :meth:`close`, so a CLI waits (e.g. for Ctrl-C) before closing."""
        try:
            if path is not None:
                sinks.append(rr.FileSink(str(path)))
            if spawn:
                rr.spawn(connect=False, recording=stream, executable_path=viewer_executable())
                sinks.append(rr.GrpcSink())
            if connect_url is not None:
                sinks.append(rr.GrpcSink(connect_url))
            if serve_web:
                server = rr.GrpcServerSink()
                sinks.append(server)
            stream.set_sinks(*sinks)
            if serve_web:
                self.serve_uri = str(server.uri)
                rr.serve_web_viewer(connect_to=self.serve_uri, open_browser=False)
        except (OSError, RuntimeError, ValueError) as err:
            raise RerunSinkError(f"cannot open the Rerun output: {err}") from err
        # Rerun keeps the times set on a thread per recording id: an earlier sink of the same
        # ids in this thread would otherwise lend its times (a "stamp" on a log-only sink).
        stream.reset_time()
        # Our own `log_time` (the recording's) replaces Rerun's wall-clock one of that name.
        stream.set_log_time_enabled(False)
        stream.set_log_tick_enabled(False)
        self._out = SinkStream(
            recording=stream,
            rrd_path=path,
            batch_rows=rows,
            series_rows=LIVE_SERIES_FLUSH_ROWS if live else SERIES_FLUSH_ROWS,
            timelines=timelines,
            cloud_stride=cloud_stride,
            defer_roots=not live,
        )
        self._prefix = prefix.strip("/")

    # -- lifecycle -------------------------------------------------------------------------

    @classmethod
    def _view(cls, out: SinkStream, prefix: str) -> RerunSink:
        view = cls.__new__(cls)
        view._out = out
        view._prefix = prefix.strip("/")
        view.serve_uri = None
        return view

    def scoped(self, prefix: str) -> RerunSink:
        """A sink on the same stream whose products go under ``prefix`` (``strategies/ekf``)."""
        return RerunSink._view(self._out, join_path(self._prefix, prefix))

    @property
    def prefix(self) -> str:
        return self._prefix

    @property
    def rrd_path(self) -> Path | None:
        """The ``.rrd`` file being written, if any."""
        return self._out.rrd_path

    @property
    def stream(self) -> rr.RecordingStream:
        """The underlying recording stream (for callers that log something custom)."""
        return self._out.stream

    @property
    def counts(self) -> Mapping[str, int]:
        """Messages logged per ROS type and products per product type (for reports)."""
        return dict(self._out.counts)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def flush(self) -> None:
        """Send every buffered row and flush the stream."""
        try:
            self._out.flush()
        except RuntimeError as err:  # Rerun's file writer failed (a full disk, say)
            raise RerunSinkError(f"{self._out.rrd_path or 'the Rerun output'}: cannot write "
                                 f"({err})") from err

    def close(self) -> None:
        """Flush and close the outputs (the ``.rrd`` is complete after this). Idempotent."""
        out = self._out
        if out.closed:
            return
        out.link_roots()
        warning = self.tf_warning()
        if warning:
            out.stream.log("tf_roots", rr.TextLog(warning, level=rr.TextLogLevel.WARN),
                           static=True)  # fmt: skip
        self.flush()
        out.stream.disconnect()
        out.closed = True

    def tf_warning(self) -> str | None:
        """One line naming the frames data were drawn in that the TF tree does not link to
        its main tree (and their topics), or ``None``."""
        out = self._out
        parents = {**out.declared_parents, **out.tf_parents}
        return unlinked_warning(unlinked_frames(parents, out.frame_users), parents)

    # -- time ------------------------------------------------------------------------------

    def set_frame(self, index: int, *, stamp_ns: int, log_time_ns: int | None = None) -> None:
        """Start replay frame ``index``: later messages and products carry it.

        ``log_time_ns`` is the frame's time on the ``log_time`` timeline for products
        (default ``stamp_ns``).
        """
        out = self._out
        out.frame_index = int(index)
        out.frame_stamp_ns = int(stamp_ns)
        out.frame_log_time_ns = int(stamp_ns if log_time_ns is None else log_time_ns)

    def log_frame(self, frame: Frame) -> int:
        """Start ``frame`` and log its messages (each message once, even when a sync policy
        hands the same message to several frames); returns how many were logged."""
        messages = list(frame.messages.values())
        log_time_ns = max((m.log_time_ns for m in messages), default=frame.stamp_ns)
        self.set_frame(frame.index, stamp_ns=frame.stamp_ns, log_time_ns=log_time_ns)
        last = self._out.last_logged
        logged = 0
        for msg in messages:
            key = (msg.log_time_ns, msg.stamp_ns)
            if last.get(msg.topic) == key:
                continue
            last[msg.topic] = key
            logged += self.log_message(msg)
        return logged

    # -- TF --------------------------------------------------------------------------------

    def log_transform(
        self,
        *,
        parent_frame: str,
        child_frame: str,
        translation_m: Sequence[float],
        rotation_xyzw: Sequence[float],
        stamp_ns: int,
        log_time_ns: int | None = None,
        static: bool = False,
    ) -> None:
        """Log one TF edge ``parent_frame → child_frame`` at ``tf/<child_frame>``."""
        self._out.log_transform(
            parent_frame=parent_frame, child_frame=child_frame, translation_m=translation_m,
            rotation_xyzw=rotation_xyzw, stamp_ns=stamp_ns, log_time_ns=log_time_ns,
            static=static,
        )  # fmt: skip

    def log_tf_message(self, msg: Message) -> None:
        """Log every transform of a ``tf2_msgs/TFMessage`` (``/tf_static`` as static)."""
        self._out.log_tf_message(msg)

    @property
    def needs_tf_tree(self) -> bool:
        """Whether frames are linked as roots while logging (a live viewer), so that the
        whole TF tree should be declared first (:meth:`declare_tf`); a file links them when
        it closes, from every transform it was given."""
        return not self._out.defer_roots

    def declare_tf(self, edges: Iterable[tuple[str, str]]) -> None:
        """Declare the recording's whole TF tree (``(parent, child)`` pairs) before logging:
        a frame with a parent anywhere is then never linked as a root, whatever the order in
        which its transforms arrive."""

        for parent, child in edges:
            p, c = parent.lstrip("/"), child.lstrip("/")
            if p and c and p != c:
                self._out.declared_parents.setdefault(c, p)

    def log_static_transforms(self, transforms: Iterable[StaticTransform]) -> None:
        """Log configured static transforms (``--attach``, a pipeline's ``[[tf.static]]``)."""
        items = list(transforms)
        self.declare_tf((t.parent, t.child) for t in items)
        for t in items:
            self.log_transform(parent_frame=t.parent, child_frame=t.child,
                               translation_m=t.translation_m, rotation_xyzw=t.rotation_xyzw,
                               stamp_ns=0, static=True)  # fmt: skip

    @property
    def tf_frames(self) -> Mapping[str, str]:
        """The TF tree seen so far: child frame → parent frame."""
        return dict(self._out.tf_parents)

    # -- raw messages ----------------------------------------------------------------------

    def log_message(self, msg: Message) -> bool:
        """Log one decoded message; ``False`` when there is nothing in it the sink can show
        (no converter for its type, and no numbers, text or boxes in it)."""
        convert = MESSAGE_CONVERTERS.get(msg.msgtype)
        out = self._out
        out.current_topic = msg.topic
        if msg.msgtype not in TF_TYPES:
            out.set_times(log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns,
                          frame_index=out.frame_index)  # fmt: skip
        entity = out.topic_entities.get(msg.topic)
        if entity is None:
            entity = out.topic_entities[msg.topic] = topic_entity(msg.topic)
        try:
            if isinstance(msg.data, Undecoded):  # an encoding no decoder reads: its bytes
                text = msg.data.text
                if out.text_changed(f"{entity}/text", text):
                    out.stream.log(f"{entity}/text", rr.TextLog(text[:2000]))
            elif convert is not None:
                convert(out, msg, entity)
            elif not show_generic(out, msg, entity):
                return False
        except (AttributeError, TypeError, ValueError, IndexError, KeyError) as err:
            raise RerunSinkError(
                f"{msg.topic} ({msg.msgtype}) at {msg.log_time_ns} ns: cannot log: {err}"
            ) from err
        finally:
            out.current_topic = ""
        out.count(msg.msgtype)
        return True

    def can_log_columns(self, msgtype: str, topic: str) -> bool:
        """Whether :meth:`log_columns` draws ``msgtype`` here: a type with a columnar
        converter, into a file only (a live viewer gets every message as it comes), and not
        ``/tf_static`` (a handful of messages, logged static)."""
        return (self._out.defer_roots and msgtype in COLUMN_CONVERTERS
                and not topic.rstrip("/").endswith("tf_static"))

    def log_columns(self, columns: Columns, frame_indices: npt.ArrayLike) -> int:
        """Log a batch of one topic's messages (see :mod:`replay.rerun_sink.columns`), each at
        its log time, stamp and ``frame_indices`` entry, with ``send_columns``: the same
        entities and values as :meth:`log_message` for each message. Returns how many."""
        if not self.can_log_columns(columns.msgtype, columns.topic):
            raise RerunSinkError(f"{columns.topic} ({columns.msgtype}): no columnar converter "
                                 "here; log its messages one by one")
        out = self._out
        frames = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
        if frames.shape[0] != len(columns):
            raise RerunSinkError(f"{columns.topic}: {len(columns)} messages but "
                                 f"{frames.shape[0]} frame indices")
        if not len(columns):
            return 0
        entity = out.topic_entities.get(columns.topic)
        if entity is None:
            entity = out.topic_entities[columns.topic] = topic_entity(columns.topic)
        out.current_topic = columns.topic
        try:
            COLUMN_CONVERTERS[columns.msgtype](out, columns, entity, frames)
        except (AttributeError, TypeError, ValueError, IndexError, KeyError) as err:
            raise RerunSinkError(f"{columns.topic} ({columns.msgtype}) at "
                                 f"{int(columns.log_time_ns[0])} ns: cannot log: {err}") from err
        finally:
            out.current_topic = ""
        out.counts[columns.msgtype] = out.counts.get(columns.msgtype, 0) + len(columns)
        return len(columns)

    # -- series ----------------------------------------------------------------------------

    def log_series(
        self,
        entity: str,
        times_ns: npt.ArrayLike,
        values: npt.ArrayLike,
        *,
        timeline: str = TIMELINE_STAMP,
        frame_indices: npt.ArrayLike | None = None,
        names: Sequence[str] = (),
    ) -> None:
        """Send a whole scalar series ``(N,)`` or ``(N, K)`` at once with ``send_columns``.

        ``times_ns`` are integer nanoseconds on ``timeline`` (``stamp`` or ``log_time``);
        ``frame_indices`` adds the ``frame`` sequence. The entity is under the sink's prefix.
        """
        t = np.asarray(times_ns, dtype=np.int64).reshape(-1)
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 1:
            v = v[:, None]
        if v.ndim != 2 or v.shape[0] != t.shape[0]:
            raise RerunSinkError(
                f"series {entity!r}: {t.shape[0]} times but values of shape {v.shape}"
            )
        if timeline not in (TIMELINE_STAMP, TIMELINE_LOG_TIME):
            raise RerunSinkError(f"series {entity!r}: timeline must be stamp or log_time")
        indexes = [rr.TimeColumn(timeline, timestamp=t.astype("datetime64[ns]"))]
        if frame_indices is not None:
            f = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
            if f.shape[0] != t.shape[0]:
                raise RerunSinkError(f"series {entity!r}: frame_indices length differs")
            indexes.append(rr.TimeColumn(TIMELINE_FRAME, sequence=f))
        if t.shape[0] == 0:
            return
        self._out.send_scalars(join_path(self._prefix, entity), indexes, v, tuple(names))

    # -- products --------------------------------------------------------------------------

    def log_product(
        self, entity: str, product: object, *, frame_index: int | None, stamp_ns: int
    ) -> None:
        """Log one product of a fusion module at ``<prefix>/<entity>``."""
        out = self._out
        path = join_path(self._prefix, entity)
        if not path:
            raise RerunSinkError("a product needs an entity path")
        convert = next((PRODUCT_CONVERTERS[c] for c in type(product).__mro__
                        if c in PRODUCT_CONVERTERS), None)  # fmt: skip
        log_time_ns = out.frame_log_time_ns if out.frame_log_time_ns is not None else stamp_ns
        out.set_times(log_time_ns=log_time_ns, stamp_ns=stamp_ns, frame_index=frame_index)
        if convert is None:
            raise RerunSinkError(f"{path}: cannot log a product of type {type(product).__name__}")
        convert(out, path, product,
                Times(log_time_ns=log_time_ns, stamp_ns=stamp_ns, frame_index=frame_index))
        out.count(type(product).__name__)

    # -- blueprint -------------------------------------------------------------------------

    def send_blueprint(
        self, blueprint: rrb.BlueprintLike | None = None, *, strategies: Sequence[str] = (),
        images_first: Sequence[str] = (),
    ) -> None:
        """Send ``blueprint`` (default: :func:`default_blueprint` for ``strategies`` and the
        images, series and trajectories logged so far, those named in ``images_first`` first,
        on ``log_time`` unless the sink logs ``stamp`` only). Call it after logging (a live
        viewer gets it at once too)."""
        out = self._out
        if blueprint is None:
            first = [e.strip("/") for e in images_first]
            images = sorted(out.image_entities,
                            key=lambda e: (first.index(e.strip("/")) if e.strip("/") in first
                                           else len(first), e))
            timeline = TIMELINE_STAMP if out.timelines == "stamp" else TIMELINE_LOG_TIME
            blueprint = default_blueprint(
                strategies=strategies, image_entities=images,
                series_entities=sorted(out.series_entities),
                trajectory_entities=sorted(out.trajectory_entities),
                geo_entities=sorted(out.geo_entities), timeline=timeline,
                camera_frames=dict(out.camera_images),
                cloud_entities=sorted(out.cloud_entities),
            )  # fmt: skip
        out.stream.send_blueprint(blueprint)
