"""The TF forest of a whole recording: which frames have a parent anywhere, which sensor frames
the tree never links, and the user's ``--attach FRAME=PARENT`` fixes.

The Rerun sink needs the forest before it logs anything: a frame logged as a tree root (linked
to the entity root so that the default view shows it) must never also be logged as a child, or
the viewer reports two entities defining one child frame. :func:`recording_tf_edges` reads every
TF message of a recording once (a small fraction of a recording) to know it up front.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from replay.errors import ReplayError
from replay.sources import Recording
from replay.tf import StaticTransform, normalize_frame

__all__ = [
    "TF_TYPES",
    "TfEdge",
    "check_attach",
    "parse_attach",
    "recording_frames",
    "recording_tf_edges",
    "tf_topics_of",
    "unlinked_frames",
    "unlinked_warning",
]

TF_TYPES = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})


@dataclass(frozen=True, slots=True, kw_only=True)
class TfEdge:
    parent: str
    child: str
    static: bool


def tf_topics_of(rec: Recording) -> list[str]:
    """Topics of ``rec`` that carry TF messages (``/tf``, ``/tf_static``, namespaced ones)."""
    return [t.name for t in rec.topics if t.msgtype in TF_TYPES and t.count]


def recording_tf_edges(rec: Recording, topics: Iterable[str] | None = None) -> list[TfEdge]:
    """Every distinct parent → child edge on the TF topics of ``rec`` (all of them when
    ``topics`` is ``None``), in first-seen order; ``/tf_static`` edges are marked static."""
    present = set(tf_topics_of(rec))
    wanted = [t for t in (present if topics is None else topics) if t in present]
    if not wanted:
        return []
    seen: dict[tuple[str, str], TfEdge] = {}
    for msg in rec.messages(topics=sorted(wanted)):
        static = msg.topic.rstrip("/").endswith("tf_static")
        for tr in msg.data.transforms:
            parent = normalize_frame(str(tr.header.frame_id))
            child = normalize_frame(str(tr.child_frame_id))
            if parent and child and parent != child and (parent, child) not in seen:
                seen[(parent, child)] = TfEdge(parent=parent, child=child, static=static)
    return list(seen.values())


def parse_attach(items: Iterable[str]) -> list[StaticTransform]:
    """``--attach FRAME=PARENT`` (repeatable) → identity static transforms ``PARENT → FRAME``."""
    out: list[StaticTransform] = []
    for item in items:
        frame, sep, parent = item.partition("=")
        frame, parent = normalize_frame(frame.strip()), normalize_frame(parent.strip())
        if not sep or not frame or not parent or frame == parent:
            raise ReplayError(f"--attach {item!r}: expected FRAME=PARENT with two frame names")
        out.append(StaticTransform(parent=parent, child=frame, translation_m=(0.0, 0.0, 0.0),
                                   rotation_xyzw=(0.0, 0.0, 0.0, 1.0)))  # fmt: skip
    return out


def recording_frames(rec: Recording) -> set[str]:
    """The frames ``rec`` names: every TF frame and the header frame of each topic's first
    message (one message a topic: cheap next to a whole read)."""
    frames = {f for e in recording_tf_edges(rec) for f in (e.parent, e.child)}
    for topic in rec.topics:
        if topic.msgtype in TF_TYPES or not topic.count:
            continue
        try:
            msg = next(iter(rec.messages(topics=[topic.name])), None)
        except ReplayError:  # a type this process cannot decode names no frame here
            continue
        header = getattr(msg.data, "header", None) if msg is not None else None
        frame = normalize_frame(str(getattr(header, "frame_id", "") or ""))
        if frame:
            frames.add(frame)
    return frames


def check_attach(rec: Recording, attach: Iterable[StaticTransform]) -> None:
    """Every ``--attach FRAME=PARENT`` names frames of ``rec``: checked before any work, so a
    typo is one line, not a recording with the frame still at the origin."""
    wanted = list(attach)
    if not wanted:
        return
    frames = recording_frames(rec)
    for t in wanted:
        for frame in (t.child, t.parent):
            if frame not in frames:
                shown = ", ".join(sorted(frames)[:12]) + (" …" if len(frames) > 12 else "")
                raise ReplayError(f"--attach {t.child}={t.parent}: the recording has no frame "
                                  f"{frame!r} (frames: {shown or 'none'})")


def _root(frame: str, parents: Mapping[str, str]) -> str:
    seen = {frame}
    while frame in parents:
        frame = parents[frame]
        if frame in seen:  # a cycle: call its entry the root
            break
        seen.add(frame)
    return frame


def unlinked_frames(
    parents: Mapping[str, str], used: Mapping[str, Iterable[str]]
) -> list[tuple[str, list[str]]]:
    """Sensor frames (``used``: frame → the topics whose data are in it) that the TF tree does
    not connect to its main tree (the one with most frames), with their topics, sorted.

    Without any transform, every used frame is unlinked when there are several (a single
    frame simply is the world)."""
    frames = set(parents) | set(parents.values())
    names = {normalize_frame(f) for f in used if normalize_frame(f)}
    if not frames:
        if len(names) <= 1:
            return []
        return [(f, sorted(_topics(used, f))) for f in sorted(names)]
    sizes: dict[str, int] = {}
    for f in frames:
        r = _root(f, parents)
        sizes[r] = sizes.get(r, 0) + 1
    main = max(sorted(sizes), key=lambda r: sizes[r])
    out = []
    for f in sorted(names):
        if _root(f, parents) != main:
            out.append((f, sorted(_topics(used, f))))
    return out


def _topics(used: Mapping[str, Iterable[str]], frame: str) -> set[str]:
    return {t for f, ts in used.items() if normalize_frame(f) == frame for t in ts}


def unlinked_warning(
    unlinked: list[tuple[str, list[str]]], parents: Mapping[str, str], *, limit: int = 4
) -> str | None:
    """One line naming the frames the TF tree never links (and their topics), or ``None``."""
    if not unlinked:
        return None
    parts = []
    for frame, topics in unlinked[:limit]:
        shown = ", ".join(topics[:2]) + (", …" if len(topics) > 2 else "")
        parts.append(f"{frame} ({shown})" if shown else frame)
    more = f" and {len(unlinked) - limit} more" if len(unlinked) > limit else ""
    frames = set(parents) | set(parents.values())
    if frames:
        roots = sorted({_root(f, parents) for f in frames})
        where = f"frames not linked to the tree of {', '.join(roots[:3])}"
    else:
        where = "no transforms in the recording; frames"
    example = unlinked[0][0]
    return (f"TF: {where}, shown at the origin: {', '.join(parts)}{more}; place them with "
            f"--attach {example}=PARENT or a [[tf.static]] entry of the pipeline")
