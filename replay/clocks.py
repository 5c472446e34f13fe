"""What the clocks of a recording look like: header stamps against log times, sim time, gaps.

A recording's messages carry two times: the log time (when the recorder wrote it) and, where the
type has a header, the stamp the publisher set. They differ by a little latency, unless the
publisher ran on simulated time (stamps counting from 0 at simulator start) or on another
machine's unsynchronised clock. :func:`sample_clocks` decodes a few messages per stamped topic
and :func:`clock_report` says which topics' stamps cannot share a timeline with the log time;
``view`` and ``run`` then put raw messages on ``log_time`` by default, and ``info`` flags them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from replay.errors import FusionReplayError
from replay.sources import Recording

__all__ = [
    "DEFAULT_STAMP_TOLERANCE_S",
    "SIM_TIME_BEFORE_NS",
    "ClockReport",
    "choose_timelines",
    "clock_report",
    "describe_span",
    "sample_clocks",
]

SIM_TIME_BEFORE_NS = 315_532_800 * 1_000_000_000
"""Stamps before 1980-01-01 are taken for simulated time (seconds since a simulator started)."""
DEFAULT_STAMP_TOLERANCE_S = 60.0
"""Header stamps further than this from their log times do not share a timeline with them."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ClockReport:
    """Per topic, how its header stamps relate to its log times (from a sample)."""

    sim_time: Mapping[str, int] = field(default_factory=dict)
    """Topics whose stamps are simulated time (→ a sampled stamp, ns)."""
    skewed: Mapping[str, int] = field(default_factory=dict)
    """Topics whose stamps are wall-clock but far from their log times (→ median stamp minus
    log time, ns)."""
    agreeing: tuple[str, ...] = ()
    log_sim_time: bool = False
    """The log times themselves are simulated time (a bag recorded with ``use_sim_time``)."""

    @property
    def stamps_suspect(self) -> bool:
        """Whether some stamps cannot share a timeline with the log time."""
        return bool(self.sim_time or self.skewed)

    @property
    def mixed(self) -> bool:
        """Some topics on sim time (or skewed) and others agreeing with the log time, or sim
        and wall-clock stamps side by side."""
        kinds = sum(bool(k) for k in (self.sim_time, self.skewed, self.agreeing))
        return kinds > 1

    def notice(self, *, limit: int = 3) -> str | None:
        """One line describing the suspect stamps, or ``None``."""
        parts = []
        if self.sim_time:
            names = sorted(self.sim_time)
            first = self.sim_time[names[0]]
            parts.append(f"stamps of {_few(names, limit)} are sim time ({first / 1e9:.1f} s)")
        if self.skewed:
            names = sorted(self.skewed)
            skew = self.skewed[names[0]]
            way = "ahead of" if skew > 0 else "behind"
            parts.append(f"stamps of {_few(names, limit)} are {describe_span(abs(skew))} {way} "
                         "the log time")  # fmt: skip
        if not parts:
            return None
        return "; ".join(parts)


def _few(names: Sequence[str], limit: int) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def describe_span(ns: int) -> str:
    """A duration for people: ``12.0 s``, ``4.2 min``, ``3.1 h``, ``238 days``, ``3.5 years``."""
    s = ns / 1e9
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    if s < 2 * 365.25 * 86400:
        return f"{s / 86400:.0f} days"
    return f"{s / (365.25 * 86400):.1f} years"


def sample_clocks(
    rec: Recording,
    *,
    topics: Sequence[str] | None = None,
    per_topic: int = 5,
    max_scanned: int = 50_000,
) -> dict[str, list[tuple[int, int]]]:
    """``(log_time_ns, stamp_ns)`` of the first ``per_topic`` messages of every topic with a
    header stamp (reading at most ``max_scanned`` raw messages; only sampled ones are decoded)."""
    names = [t.name for t in rec.topics if t.count and (topics is None or t.name in topics)]
    decoders = {}
    for name in names:
        try:
            decoder = rec.decoder(name)
        except FusionReplayError:  # a topic we cannot decode has no stamps to sample
            continue
        if decoder.stamp is not None:
            decoders[name] = decoder
    out: dict[str, list[tuple[int, int]]] = {n: [] for n in decoders}
    if not decoders:
        return out
    # A topic of fewer messages than ``per_topic`` (a map, /tf_static) is done after them all,
    # so the scan stops as soon as every topic has its samples.
    left = {t.name: min(per_topic, t.count) for t in rec.topics if t.name in decoders}
    missing = set(decoders)
    for scanned, raw in enumerate(rec.raw_messages(topics=sorted(decoders))):
        if scanned >= max_scanned or not missing:
            break
        topic = raw.channel.topic
        got = out[topic]
        if len(got) >= per_topic:
            continue
        decoder = decoders[topic]
        try:
            stamp = decoder.stamp(decoder.decode(raw.data)) if decoder.stamp else None
        except FusionReplayError:  # undecodable samples say nothing about clocks
            stamp = None
        if stamp is not None:
            got.append((raw.log_time_ns, int(stamp)))
        left[topic] -= 1
        if len(got) >= per_topic or left[topic] <= 0:
            missing.discard(topic)
    return out


def clock_report(
    samples: Mapping[str, Sequence[tuple[int, int]]],
    *,
    tolerance_s: float = DEFAULT_STAMP_TOLERANCE_S,
) -> ClockReport:
    """Classify every sampled topic: sim-time stamps, skewed stamps, or agreeing ones."""
    tolerance_ns = round(tolerance_s * 1e9)
    sim: dict[str, int] = {}
    skewed: dict[str, int] = {}
    agreeing: list[str] = []
    log_sim = False
    for topic, pairs in sorted(samples.items()):
        usable = [(log, st) for log, st in pairs if st > 0]
        if not usable:
            continue
        logs = sorted(log for log, _ in usable)
        if logs[len(logs) // 2] < SIM_TIME_BEFORE_NS:
            log_sim = True
        diffs = sorted(st - log for log, st in usable)
        median = diffs[len(diffs) // 2]
        stamp = sorted(st for _, st in usable)[len(usable) // 2]
        if stamp < SIM_TIME_BEFORE_NS <= logs[len(logs) // 2]:
            sim[topic] = stamp
        elif abs(median) > tolerance_ns:
            skewed[topic] = median
        else:
            agreeing.append(topic)
    return ClockReport(sim_time=sim, skewed=skewed, agreeing=tuple(agreeing),
                       log_sim_time=log_sim)  # fmt: skip


def choose_timelines(requested: str | None, report: ClockReport) -> tuple[str, str | None]:
    """The sink's timelines for ``--timeline`` (``None``: automatic) and a one-line notice.

    Automatic: ``log`` (raw messages on their log time only) when some stamps look like sim
    time or disagree with the log time, else ``both``."""
    if requested is not None:
        return requested, None
    notice = report.notice()
    if notice is None:
        return "both", None
    return "log", (f"{notice}: the timeline is log_time (--timeline stamp or both to keep the "
                   "header stamps)")
