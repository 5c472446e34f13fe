"""Time synchronisation: merge streams and cut them into frames, one per driver tick.

A *stream* is a topic under a logical name with a chosen clock (:class:`StreamSpec`): a message's
*time* is its header stamp (``clock="header"``) or its log time (``clock="log"``), plus the
stream's ``offset_ns`` (a latency correction). The :class:`Scheduler` reads a
:class:`MessageSource` (a ``replay.Recording``), merges every stream in time order and emits a
:class:`Frame` per tick of the *driver* stream, with the other streams' messages attached by a
policy:

- :class:`Exact`: a message whose time equals the tick's.
- :class:`Nearest`: the message nearest the tick within ``max_diff_ns``.
- :class:`LatestBefore`: the newest message at or before the tick (no older than ``max_age_ns``).
- :class:`ApproximateTime`: the ROS ``message_filters`` ApproximateTime algorithm: sets of one
  message per stream with minimal spread (optionally at most ``max_interval_ns``); a frame per
  set, stamped with the set's driver message.

Among equally good candidates the later one (in merged order) wins. Merged order is
``(time, stream order, arrival)``, so a run is deterministic.

**Time and memory.** Messages arrive in log-time order; header stamps may run behind (latency) or
out of order. The scheduler assumes a header stamp is within ``window_ns`` of its log time and
buffers only that much: after reading a message logged at ``L`` it releases, in merged order,
every buffered message with time below the watermark ``L + min over streams of (offset_ns -
window_ns for header clocks, offset_ns for log clocks)``. A message that arrives behind the
watermark is *late* (frames that might have used it may be out already): counted, never used.
Memory is bounded by the window (and the policy's ``max_diff_ns`` / ``queue_size``), not by the
length of the recording.

**Accounting.** Nothing is dropped silently. Per stream (:class:`StreamStats`): ``received`` =
``used`` (attached to at least one emitted frame; the driver's message of each frame counts here)
+ ``unmatched`` (never attached) + ``late`` + ``preroll`` (read only to warm up after a seek) +
``pending`` (still buffered; 0 once a pass has ended). ``out_of_order`` counts, on top of that,
messages whose time goes backwards relative to the previous message of the same stream (they are
reordered within the window, or late).

**Seeking.** :meth:`Scheduler.seek` restarts the pass from ``source.messages(start=...)`` a little
before the target (the policy's look-back plus the window), so the recording's index does the
work; frames before the target are suppressed. For :class:`Exact`, :class:`Nearest` and
:class:`LatestBefore` the frames after a seek equal those of a full pass (given the stamp-within-
window assumption); :class:`ApproximateTime` carries state from set to set, so its first sets after
a seek may differ from a full pass until it has resynchronised. :meth:`Scheduler.step_back`
re-seeks to the previous driver tick, found in a small index of the tick times the scheduler has
emitted so far (one ``(stamp, occurrence)`` pair per frame).
"""

from __future__ import annotations

import heapq
from array import array
from bisect import bisect_left
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, Protocol

from replay.errors import ConfigError
from replay.sources.base import Message

__all__ = [
    "ApproximateTime",
    "Clock",
    "Exact",
    "Frame",
    "LatestBefore",
    "Merge",
    "MessageSource",
    "Nearest",
    "Policy",
    "Scheduler",
    "StreamSpec",
    "StreamStats",
    "SyncStats",
    "Timed",
    "merge",
]

Clock = Literal["header", "log"]
DEFAULT_WINDOW_NS = 1_000_000_000


class MessageSource(Protocol):
    """What the scheduler reads: a ``replay.Recording`` or anything with the same method.

    ``messages`` yields :class:`~replay.sources.base.Message` in log-time order, restricted to
    ``topics`` (all when ``None``) and to log times ``start <= t`` (and ``t < end``), and makes
    starting at ``start`` cheap (an index).
    """

    def messages(
        self,
        topics: list[str] | None = None,
        start: int | None = None,
        end: int | None = None,
    ) -> Iterable[Message]: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class StreamSpec:
    """A topic under a logical ``name``; its time is ``stamp or log time + offset_ns``."""

    name: str
    topic: str
    clock: Clock = "header"
    offset_ns: int = 0

    def time_ns(self, message: Message) -> int:
        base = message.stamp_ns if self.clock == "header" else message.log_time_ns
        return base + self.offset_ns


# ---------------------------------------------------------------------------------- policies
@dataclass(frozen=True, slots=True, kw_only=True)
class Exact:
    """Attach a message whose time equals the driver tick's exactly."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Nearest:
    """Attach the message nearest the tick, at most ``max_diff_ns`` away (either side).

    A frame is emitted once the merged stream has passed ``tick + max_diff_ns``.
    """

    max_diff_ns: int


@dataclass(frozen=True, slots=True, kw_only=True)
class LatestBefore:
    """Attach the newest message at or before the tick, at most ``max_age_ns`` older.

    ``max_age_ns=None`` means the scheduler's ``window_ns`` (the look-back must be bounded so
    that memory and seeking stay bounded).
    """

    max_age_ns: int | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class ApproximateTime:
    """ROS ``message_filters`` ``ApproximateTime``: one message per stream, minimal spread.

    ``queue_size`` messages per stream are kept at most (the oldest beyond is dropped and counted
    ``unmatched``); ``max_interval_ns`` bounds a set's spread; ``age_penalty`` biases towards
    publishing earlier sets (0.1 in ROS; 0 gives the minimal-spread set around each pivot).
    Only complete sets make frames; at the end of the recording the pending candidate is
    published (ROS would wait for more messages).
    """

    max_interval_ns: int | None = None
    queue_size: int = 10
    age_penalty: float = 0.1


Policy = Exact | Nearest | LatestBefore | ApproximateTime


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True, slots=True, kw_only=True)
class Frame:
    """One tick of the driver stream with the synchronised messages of the other streams.

    ``messages`` maps logical stream names to messages; the driver's own message is under its
    name; a name is absent when the policy found nothing for it. ``stamp_ns`` is the driver
    message's time (clock plus offset). ``index`` is the frame's ordinal among the frames the
    scheduler knows: the ordinal in the recording whenever every earlier frame has been visited
    (playback from the start, stepping back), a lower bound right after a seek into unvisited
    territory.
    """

    index: int
    stamp_ns: int
    messages: Mapping[str, Message]

    def get(self, name: str) -> Message | None:
        return self.messages.get(name)


@dataclass(frozen=True, slots=True, kw_only=True)
class StreamStats:
    """Counts of one stream over the current pass (see the module docstring)."""

    received: int = 0
    used: int = 0
    unmatched: int = 0
    late: int = 0
    preroll: int = 0
    out_of_order: int = 0

    @property
    def pending(self) -> int:
        """Messages still buffered (0 after a pass has ended)."""
        return self.received - self.used - self.unmatched - self.late - self.preroll


@dataclass(frozen=True, slots=True, kw_only=True)
class SyncStats:
    """Per-stream counts, keyed by logical name, plus the number of frames emitted."""

    streams: Mapping[str, StreamStats]
    frames: int

    def __getitem__(self, name: str) -> StreamStats:
        return self.streams[name]


@dataclass(frozen=True, slots=True, kw_only=True)
class Timed:
    """A message of the merged stream with its logical name and chosen time."""

    name: str
    time_ns: int
    message: Message


# ---------------------------------------------------------------------------------- internals
_NONE, _USED, _PREROLL = 0, 1, 2


class _Entry:
    __slots__ = ("msg", "s", "state", "t")

    def __init__(self, t: int, s: int, msg: Message) -> None:
        self.t = t
        self.s = s
        self.msg = msg
        self.state = _NONE


class _Counters:
    __slots__ = ("late", "out_of_order", "preroll", "received", "unmatched", "used")

    def __init__(self, n: int) -> None:
        self.received = [0] * n
        self.used = [0] * n
        self.unmatched = [0] * n
        self.late = [0] * n
        self.preroll = [0] * n
        self.out_of_order = [0] * n

    def snapshot(self, names: Sequence[str], frames: int) -> SyncStats:
        return SyncStats(
            streams=MappingProxyType(
                {
                    name: StreamStats(
                        received=self.received[i],
                        used=self.used[i],
                        unmatched=self.unmatched[i],
                        late=self.late[i],
                        preroll=self.preroll[i],
                        out_of_order=self.out_of_order[i],
                    )
                    for i, name in enumerate(names)
                }
            ),
            frames=frames,
        )


def _validate_streams(streams: Sequence[StreamSpec], window_ns: int) -> None:
    if not streams:
        raise ConfigError("sync", "streams", "at least one stream is needed")
    names = [s.name for s in streams]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError("sync", "streams", f"duplicate stream names: {', '.join(dup)}")
    for s in streams:
        if s.clock not in ("header", "log"):
            raise ConfigError(
                "sync", f"streams.{s.name}.clock", f"must be 'header' or 'log', got {s.clock!r}"
            )
    if window_ns <= 0:
        raise ConfigError("sync", "window_ns", f"must be positive, got {window_ns}")


def _merged(
    source: MessageSource,
    streams: Sequence[StreamSpec],
    window_ns: int,
    start_ns: int | None,
    end_ns: int | None,
    counters: _Counters,
) -> Iterator[_Entry]:
    """Entries of every stream in ``(time, stream index, arrival)`` order, window-buffered."""
    by_topic: dict[str, list[int]] = {}
    for i, spec in enumerate(streams):
        by_topic.setdefault(spec.topic, []).append(i)
    header = [spec.clock == "header" for spec in streams]
    offsets = [spec.offset_ns for spec in streams]
    # Watermark after reading log time L: no later message has a time below L + lead.
    lead = min(off - (window_ns if hdr else 0) for off, hdr in zip(offsets, header, strict=True))
    last_t: list[int | None] = [None] * len(streams)
    received, late, out_of_order = counters.received, counters.late, counters.out_of_order
    heap: list[tuple[int, int, int, _Entry]] = []
    push, pop = heapq.heappush, heapq.heappop
    seq = 0
    log_prev = start_ns
    topics = sorted(by_topic)
    for msg in source.messages(topics=topics, start=start_ns, end=end_ns):
        idx = by_topic.get(msg.topic)
        if idx is None:
            continue
        log_ns = msg.log_time_ns
        floor = None if log_prev is None else log_prev + lead
        for s in idx:
            t = (msg.stamp_ns if header[s] else log_ns) + offsets[s]
            received[s] += 1
            prev = last_t[s]
            if prev is not None and t < prev:
                out_of_order[s] += 1
            last_t[s] = t
            if floor is not None and t < floor:
                late[s] += 1
                continue
            push(heap, (t, s, seq, _Entry(t, s, msg)))
            seq += 1
        if log_prev is None or log_ns > log_prev:
            log_prev = log_ns
        watermark = log_prev + lead
        while heap and heap[0][0] < watermark:
            yield pop(heap)[3]
    while heap:
        yield pop(heap)[3]


class Merge:
    """The merged stream as :class:`Timed` items; ``stats`` counts received, used (yielded),
    late and out-of-order messages per stream."""

    def __init__(
        self,
        source: MessageSource,
        streams: Sequence[StreamSpec],
        *,
        window_ns: int = DEFAULT_WINDOW_NS,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> None:
        _validate_streams(streams, window_ns)
        self._streams = tuple(streams)
        self._counters = _Counters(len(streams))
        self._entries = _merged(source, self._streams, window_ns, start_ns, end_ns, self._counters)

    def __iter__(self) -> Iterator[Timed]:
        names = [s.name for s in self._streams]
        used = self._counters.used
        for e in self._entries:
            used[e.s] += 1
            yield Timed(name=names[e.s], time_ns=e.t, message=e.msg)

    @property
    def stats(self) -> SyncStats:
        return self._counters.snapshot([s.name for s in self._streams], 0)


def merge(
    source: MessageSource,
    streams: Sequence[StreamSpec],
    *,
    window_ns: int = DEFAULT_WINDOW_NS,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Merge:
    """Every stream's messages in ``(time, stream order, arrival)`` order (see :class:`Merge`)."""
    return Merge(source, streams, window_ns=window_ns, start_ns=start_ns, end_ns=end_ns)


# A raw frame of an engine: (stamp, driver entry, attached entries other than the driver's).
_Raw = tuple[int, _Entry, list[_Entry]]
_Dispose = Callable[[_Entry], None]


def _driver_engine(
    entries: Iterator[_Entry],
    n: int,
    driver: int,
    policy: Exact | Nearest | LatestBefore,
    window_ns: int,
    dispose: _Dispose,
) -> Iterator[_Raw]:
    """Exact / Nearest / LatestBefore: a frame per driver tick once the match is final."""
    if isinstance(policy, Nearest):
        ahead, back = policy.max_diff_ns, policy.max_diff_ns
    elif isinstance(policy, LatestBefore):
        ahead = 0
        back = window_ns if policy.max_age_ns is None else policy.max_age_ns
    else:
        ahead, back = 0, 0
    exact = isinstance(policy, Exact)
    nearest = isinstance(policy, Nearest)
    bufs: list[deque[_Entry]] = [deque() for _ in range(n)]
    others = [s for s in range(n) if s != driver]
    pending: deque[_Entry] = deque()

    def match(tick: int) -> list[_Entry]:
        out: list[_Entry] = []
        for s in others:
            best: _Entry | None = None
            if exact:
                for e in bufs[s]:
                    if e.t > tick:
                        break
                    if e.t == tick:
                        best = e
            elif nearest:
                best_d = ahead
                for e in bufs[s]:
                    if e.t > tick + ahead:
                        break
                    d = abs(e.t - tick)
                    if d <= best_d:
                        best, best_d = e, d
            else:
                for e in bufs[s]:
                    if e.t > tick:
                        break
                    best = e
                if best is not None and tick - best.t > back:
                    best = None
            if best is not None:
                out.append(best)
        return out

    def prune(buf: deque[_Entry], t_min: int) -> None:
        # No future tick is earlier than t_min; drop what no such tick can match.
        if exact:
            while buf and buf[0].t < t_min:
                dispose(buf.popleft())
            return
        while len(buf) > 1 and buf[1].t <= t_min:
            dispose(buf.popleft())
        floor = t_min - back
        while buf and buf[0].t < floor:
            dispose(buf.popleft())

    for e in entries:
        t = e.t
        while pending and pending[0].t + ahead < t:
            d = pending.popleft()
            yield d.t, d, match(d.t)
            dispose(d)
            t_min = pending[0].t if pending else t
            for s in others:
                prune(bufs[s], t_min)
        if e.s == driver:
            pending.append(e)
        else:
            buf = bufs[e.s]
            buf.append(e)
            prune(buf, pending[0].t if pending else t)
    while pending:
        d = pending.popleft()
        yield d.t, d, match(d.t)
        dispose(d)
        if pending:
            for s in others:
                prune(bufs[s], pending[0].t)
    for buf in bufs:
        while buf:
            dispose(buf.popleft())


class _ApproximateTime:
    """A port of ``message_filters::sync_policies::ApproximateTime`` (ros_comm) to n streams.

    Without inter-message lower bounds (all 0) and without the sim-time reset. Entries must be
    added in time order per stream (the merger guarantees it).
    """

    def __init__(self, n: int, policy: ApproximateTime, dispose: _Dispose) -> None:
        self.n = n
        self.queue_size = policy.queue_size
        self.max_interval = policy.max_interval_ns
        self.factor = 1.0 + policy.age_penalty
        self.dispose = dispose
        self.deques: list[deque[_Entry]] = [deque() for _ in range(n)]
        self.past: list[list[_Entry]] = [[] for _ in range(n)]
        self.num_non_empty = 0
        self.pivot: int | None = None
        self.candidate: list[_Entry] = []
        self.cand_start = 0
        self.cand_end = 0
        self.pivot_time = 0
        self.has_dropped = [False] * n
        self.out: list[list[_Entry]] = []

    # -- deque helpers
    def _delete_front(self, i: int) -> None:
        q = self.deques[i]
        self.dispose(q.popleft())
        if not q:
            self.num_non_empty -= 1

    def _move_front_to_past(self, i: int) -> None:
        q = self.deques[i]
        self.past[i].append(q.popleft())
        if not q:
            self.num_non_empty -= 1

    def _recover(self, i: int, count: int | None = None) -> None:
        v, q = self.past[i], self.deques[i]
        k = len(v) if count is None else count
        for _ in range(k):
            q.appendleft(v.pop())
        if q:
            self.num_non_empty += 1

    def _make_candidate(self) -> None:
        self.candidate = [q[0] for q in self.deques]
        for v in self.past:
            for e in v:
                self.dispose(e)
            v.clear()

    def _publish(self) -> None:
        self.out.append(self.candidate)
        self.candidate = []
        self.pivot = None
        self.num_non_empty = 0
        for i in range(self.n):
            v, q = self.past[i], self.deques[i]
            while v:
                q.appendleft(v.pop())
            q.popleft()  # the candidate's own message, handed out with the set
            if q:
                self.num_non_empty += 1

    def _boundary(self, times: list[int], end: bool) -> tuple[int, int]:
        index, time = 0, times[0]
        for i in range(1, self.n):
            ti = times[i]
            if (ti >= time) if end else (ti < time):
                index, time = i, ti
        return index, time

    # -- the algorithm
    def add(self, i: int, e: _Entry) -> None:
        q = self.deques[i]
        q.append(e)
        if len(q) == 1:
            self.num_non_empty += 1
            if self.num_non_empty == self.n:
                self._process()
        if len(q) + len(self.past[i]) > self.queue_size:
            self.num_non_empty = 0
            for k in range(self.n):
                self._recover(k)
            self.dispose(q.popleft())
            self.has_dropped[i] = True
            if self.pivot is not None:
                self.candidate = []
                self.pivot = None
                self._process()

    def finish(self) -> None:
        """End of data: no better candidate can come, so publish what is pending."""
        while self.pivot is not None:
            self._publish()
            if self.num_non_empty == self.n:
                self._process()
        for k in range(self.n):
            for e in self.past[k]:
                self.dispose(e)
            self.past[k].clear()
            while self.deques[k]:
                self.dispose(self.deques[k].popleft())

    def _process(self) -> None:
        n, f = self.n, self.factor
        while self.num_non_empty == n:
            heads = [q[0].t for q in self.deques]
            end_index, end_time = self._boundary(heads, True)
            start_index, start_time = self._boundary(heads, False)
            for k in range(n):
                if k != end_index:
                    self.has_dropped[k] = False
            if self.pivot is None:
                if self.max_interval is not None and end_time - start_time > self.max_interval:
                    self._delete_front(start_index)
                    continue
                if self.has_dropped[end_index]:
                    self._delete_front(start_index)
                    continue
                self._make_candidate()
                self.cand_start, self.cand_end = start_time, end_time
                self.pivot, self.pivot_time = end_index, end_time
                self._move_front_to_past(start_index)
            elif (end_time - self.cand_end) * f >= (start_time - self.cand_start):
                self._move_front_to_past(start_index)
            else:
                self._make_candidate()
                self.cand_start, self.cand_end = start_time, end_time
                self._move_front_to_past(start_index)
            # Publish when every candidate for this pivot is exhausted, or when the candidate is
            # provably optimal (any later one contains [pivot_time, end_time], already too big).
            exhausted = start_index == self.pivot
            if exhausted or (end_time - self.cand_end) * f >= (self.pivot_time - self.cand_start):
                self._publish()
            elif self.num_non_empty < n:
                self._virtual_search()

    def _virtual_search(self) -> None:
        n, f = self.n, self.factor
        moves = [0] * n
        while True:
            vt = [
                q[0].t if q else max(self.past[k][-1].t, self.pivot_time)
                for k, q in enumerate(self.deques)
            ]
            _, end_time = self._boundary(vt, True)
            start_index, start_time = self._boundary(vt, False)
            if (end_time - self.cand_end) * f >= (self.pivot_time - self.cand_start):
                self._publish()
                return
            if (end_time - self.cand_end) * f < (start_time - self.cand_start):
                self.num_non_empty = 0
                for k in range(n):
                    self._recover(k, moves[k])
                return
            self._move_front_to_past(start_index)
            moves[start_index] += 1


def _approx_engine(
    entries: Iterator[_Entry],
    n: int,
    driver: int,
    policy: ApproximateTime,
    dispose: _Dispose,
) -> Iterator[_Raw]:
    algo = _ApproximateTime(n, policy, dispose)
    out = algo.out

    def emit() -> Iterator[_Raw]:
        sets = out[:]
        out.clear()
        for members in sets:
            d = members[driver]
            attached = [m for k, m in enumerate(members) if k != driver]
            yield d.t, d, attached
            for m in members:
                dispose(m)

    for e in entries:
        algo.add(e.s, e)
        if out:
            yield from emit()
    algo.finish()
    yield from emit()


# ---------------------------------------------------------------------------------- scheduler
_Key = tuple[int, int]  # (stamp_ns, occurrence among frames of that stamp)


class Scheduler:
    """Frames of a recording, one per driver tick, with synchronised inputs attached.

    Args:
        source: what to read (``replay.open_recording(...)`` or any :class:`MessageSource`).
        streams: the streams, by logical name; their order breaks ties in the merged order.
        driver: the logical name of the stream whose ticks make frames.
        policy: how the other streams are attached (:class:`Exact`, :class:`Nearest`,
            :class:`LatestBefore`, :class:`ApproximateTime`).
        window_ns: how far a header stamp may lag its log time; bounds the buffers.
        end_ns: stop reading at this log time (exclusive), ``None`` for the whole recording.

    Playback: :meth:`frames` iterates from the current position (the start, or the last
    :meth:`seek`); :meth:`step` and :meth:`step_back` move one frame. ``stats`` counts the
    current pass (it restarts at every seek, rewind and step back).
    """

    def __init__(
        self,
        source: MessageSource,
        streams: Sequence[StreamSpec],
        *,
        driver: str,
        policy: Policy,
        window_ns: int = DEFAULT_WINDOW_NS,
        end_ns: int | None = None,
    ) -> None:
        _validate_streams(streams, window_ns)
        names = [s.name for s in streams]
        if driver not in names:
            raise ConfigError("sync", "driver", f"{driver!r} is not a stream ({', '.join(names)})")
        _validate_policy(policy)
        self.source = source
        self.streams = tuple(streams)
        self.driver = driver
        self.policy = policy
        self.window_ns = window_ns
        self.end_ns = end_ns
        self._names = names
        self._driver_index = names.index(driver)
        self._counters = _Counters(len(streams))
        self._frames_emitted = 0
        # The step-back index, compact (18 bytes a frame) so that it stays small next to the
        # sync window even over a long recording: stamps, occurrences, "previous is known".
        self._tick_stamps = array("q")
        self._tick_occ = array("L")
        self._linked = bytearray()
        self._live: Iterator[tuple[Frame, _Key]] | None = None
        self._cursor: _Key | None = None
        self._seek_key: _Key | None = None

    # -------------------------------------------------------------- public API
    @property
    def stats(self) -> SyncStats:
        return self._counters.snapshot(self._names, self._frames_emitted)

    @property
    def known_ticks_ns(self) -> tuple[int, ...]:
        """Stamps of every frame emitted so far, in order (the step-back index)."""
        return tuple(self._tick_stamps)

    def frames(self) -> Iterator[Frame]:
        """Frames from the current position to the end of the recording."""
        while (frame := self.step()) is not None:
            yield frame

    def step(self) -> Frame | None:
        """The next frame, ``None`` at the end."""
        if self._live is None:
            self._live = self._pass(None)
        item = next(self._live, None)
        if item is None:
            return None
        frame, self._cursor = item
        return frame

    def step_back(self) -> Frame | None:
        """The frame before the current one (``None`` at the first); the next :meth:`step`
        returns the frame after it again.

        The previous tick comes from the index of ticks emitted so far; when it is not known
        (right after a seek into unvisited territory) passes starting ever further back fill it.
        """
        key = self._cursor if self._cursor is not None else self._seek_key
        if key is None:
            return None
        prev = self._previous_key(key)
        if prev is None:
            return None
        self._position_at(prev)
        return self.step()

    def seek(self, time_ns: int) -> None:
        """Reposition: the next frame is the first driver tick at or after ``time_ns``."""
        self._live = self._pass(time_ns)
        self._cursor = None
        self._seek_key = (time_ns, 0)

    def rewind(self) -> None:
        """Back to the start of the recording."""
        self._live = None
        self._cursor = None
        self._seek_key = None

    # -------------------------------------------------------------- internals
    def _lookback_ns(self) -> int:
        p = self.policy
        if isinstance(p, Nearest):
            return p.max_diff_ns
        if isinstance(p, LatestBefore):
            return self.window_ns if p.max_age_ns is None else p.max_age_ns
        if isinstance(p, ApproximateTime):
            return self.window_ns if p.max_interval_ns is None else p.max_interval_ns
        return 0

    def _start_for(self, target_ns: int) -> int:
        """The log time to read from so that every message that can reach a frame at or after
        ``target_ns`` is read (a header stamp is at most ``window_ns`` ahead of its log time)."""
        skew = max(
            s.offset_ns + (self.window_ns if s.clock == "header" else 0) for s in self.streams
        )
        return target_ns - self._lookback_ns() - skew

    def _pass(self, target_ns: int | None) -> Iterator[tuple[Frame, _Key]]:
        """A new pass (frames with their tick keys) from ``target_ns``; resets ``stats``."""
        counters = _Counters(len(self.streams))
        self._counters = counters
        self._frames_emitted = 0
        return self._run(counters, target_ns)

    def _run(self, counters: _Counters, target_ns: int | None) -> Iterator[tuple[Frame, _Key]]:
        n = len(self.streams)
        used, unmatched, preroll = counters.used, counters.unmatched, counters.preroll
        suppress = target_ns

        def dispose(e: _Entry) -> None:
            if e.state == _USED:
                used[e.s] += 1
            elif e.state == _PREROLL or (suppress is not None and e.t < suppress):
                preroll[e.s] += 1
            else:
                unmatched[e.s] += 1

        start = None if target_ns is None else self._start_for(target_ns)
        entries = _merged(self.source, self.streams, self.window_ns, start, self.end_ns, counters)
        raw: Iterator[_Raw]
        if isinstance(self.policy, ApproximateTime):
            raw = _approx_engine(entries, n, self._driver_index, self.policy, dispose)
        else:
            raw = _driver_engine(
                entries, n, self._driver_index, self.policy, self.window_ns, dispose
            )
        names = self._names
        prev_key: _Key | None = None
        occ = 0
        for stamp, d, attached in raw:
            if suppress is not None and stamp < suppress:
                d.state = _PREROLL
                for m in attached:
                    if m.state != _USED:
                        m.state = _PREROLL
                continue
            d.state = _USED
            messages = {names[d.s]: d.msg}
            for m in attached:
                m.state = _USED
                messages[names[m.s]] = m.msg
            occ = occ + 1 if prev_key is not None and prev_key[0] == stamp else 0
            key = (stamp, occ)
            index = self._record_tick(key, prev_key, first_of_recording=target_ns is None)
            prev_key = key
            self._frames_emitted += 1
            yield Frame(index=index, stamp_ns=stamp, messages=MappingProxyType(messages)), key

    def _tick_pos(self, key: _Key) -> int:
        """Where ``key`` is (or would go) in the tick index."""
        stamps, occ = self._tick_stamps, self._tick_occ
        pos = bisect_left(stamps, key[0])
        while pos < len(stamps) and stamps[pos] == key[0] and occ[pos] < key[1]:
            pos += 1
        return pos

    def _tick_at(self, pos: int) -> _Key:
        return (self._tick_stamps[pos], self._tick_occ[pos])

    def _record_tick(self, key: _Key, prev: _Key | None, *, first_of_recording: bool) -> int:
        stamps, linked = self._tick_stamps, self._linked
        pos = self._tick_pos(key)
        if pos == len(stamps) or self._tick_at(pos) != key:
            stamps.insert(pos, key[0])
            self._tick_occ.insert(pos, key[1])
            linked.insert(pos, 0)
        if prev is not None:
            if pos > 0 and self._tick_at(pos - 1) == prev:
                linked[pos] = 1
        elif first_of_recording and pos == 0:
            linked[pos] = 1
        return pos

    def _previous_key(self, key: _Key) -> _Key | None:
        pos = self._tick_pos(key)
        if pos < len(self._tick_stamps) and self._tick_at(pos) == key and self._linked[pos]:
            return self._tick_at(pos - 1) if pos > 0 else None
        return self._search_previous(key)

    def _search_previous(self, key: _Key) -> _Key | None:
        """Scan passes starting ever further back until a frame before ``key`` shows up."""
        span = self.window_ns
        for attempt in range(4):
            target = None if attempt == 3 else key[0] - span
            found: _Key | None = None
            for _frame, k in self._pass(target):
                if k >= key:
                    break
                found = k
            if found is not None:
                return found
            span *= 8
        return None

    def _position_at(self, key: _Key) -> None:
        """Make the next :meth:`step` return the frame with ``key``."""
        live = self._pass(key[0])
        for _ in range(key[1]):
            next(live, None)
        self._live = live


def _validate_policy(policy: Policy) -> None:
    if isinstance(policy, Nearest) and policy.max_diff_ns < 0:
        raise ConfigError("sync", "policy.max_diff_ns", f"must be >= 0, got {policy.max_diff_ns}")
    if isinstance(policy, LatestBefore) and policy.max_age_ns is not None and policy.max_age_ns < 0:
        raise ConfigError("sync", "policy.max_age_ns", f"must be >= 0, got {policy.max_age_ns}")
    if isinstance(policy, ApproximateTime):
        if policy.queue_size < 1:
            raise ConfigError(
                "sync", "policy.queue_size", f"must be >= 1, got {policy.queue_size}"
            )
        if policy.max_interval_ns is not None and policy.max_interval_ns < 0:
            raise ConfigError(
                "sync", "policy.max_interval_ns", f"must be >= 0, got {policy.max_interval_ns}"
            )
        if policy.age_penalty < 0:
            raise ConfigError(
                "sync", "policy.age_penalty", f"must be >= 0, got {policy.age_penalty}"
            )
    if not isinstance(policy, Exact | Nearest | LatestBefore | ApproximateTime):
        raise ConfigError("sync", "policy", f"unknown policy {policy!r}")
