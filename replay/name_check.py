"""Every name a pipeline gives, checked against a recording before any work starts.

A pipeline binds topics (its streams, ``[inputs.*]`` field-mapped topics, ground-truth topics,
``[tf] topics``) and names frames (``[[tf.static]]`` parents and children,
module parameters that name a recording frame: those a module class lists in its
``frame_params``). :func:`check_pipeline_names` checks them all against one recording and
raises one :class:`~replay.errors.ConfigError` naming the file, the key, the name, the recording
and the closest names the recording has, so that ``run`` and ``compare`` stop before a frame
runs or an output is written.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Iterator

from replay import registry
from replay.config import PipelineConfig
from replay.errors import ConfigError
from replay.sources import Recording
from replay.tf import normalize_frame

__all__ = ["check_pipeline_names", "closest", "frame_names", "topic_names"]

def closest(name: str, candidates: Iterable[str], *, n: int = 3) -> str:
    """``closest: a, b`` (difflib), or a few of the candidates when none is close."""
    pool = sorted(set(candidates))
    if not pool:
        return "it has none"
    near = difflib.get_close_matches(name, pool, n=n, cutoff=0.5)
    if near:
        return "closest: " + ", ".join(near)
    return "it has: " + ", ".join(pool[:6]) + (" …" if len(pool) > 6 else "")


def topic_names(config: PipelineConfig) -> Iterator[tuple[str, str, str]]:
    """(key, topic, what) of every topic ``config`` binds, keys as the pipeline file spells
    them."""
    for spec in (*config.streams, *config.every_streams):
        where = str(config.field_maps.get(spec.name, {}).get("__where__", ""))
        table = "inputs" if where.endswith(f"inputs.{spec.name}") else "streams"
        what = "the driver's topic" if spec.name == config.driver else "topic"
        yield f"{table}.{spec.name}.topic", spec.topic, what
    for name, topic in config.ground_truth.items():
        yield f"ground_truth.{name}", topic, "ground-truth topic"



def frame_names(config: PipelineConfig) -> Iterator[tuple[str, str]]:
    """(key, frame) of every module parameter that names a recording frame."""
    for i, m in enumerate(config.modules):
        cls = registry.get(m.type)
        for param in getattr(cls, "frame_params", ()):
            value = m.params.get(param)
            if isinstance(value, str) and normalize_frame(value):
                yield f"modules[{i}].params.{param}", normalize_frame(value)


def check_pipeline_names(
    config: PipelineConfig,
    recording: Recording,
    *,
    source: str | None = None,
    label: str | None = None,
    key: Callable[[str], str] | None = None,
) -> None:
    """Raise :class:`ConfigError` at the first topic or frame of ``config`` that ``recording``
    lacks. ``source`` names the file in the message (default: the pipeline's), ``label`` the
    recording (default: its paths), ``key`` rewrites the pipeline's keys (an experiment's
    strategy, say).

    A ``[[tf.static]]`` transform names a frame the recording lacks when neither of its frames
    reaches a recording frame through the configured transforms (a configured chain may add
    frames of its own, but it has to hang on the recording's tree)."""
    where = source or config.source
    rec = label or ", ".join(str(p) for p in recording.paths)
    rekey = key or (lambda k: k)
    topics = [t.name for t in recording.topics]
    present = set(topics)
    for k, topic, what in topic_names(config):
        if topic not in present:
            raise ConfigError(where, rekey(k), f"{what} {topic!r} is not in {rec} "
                                               f"({closest(topic, topics)})")
    _check_tf_topics(config, recording, where=where, rec=rec, rekey=rekey)
    statics = [(normalize_frame(t.parent), normalize_frame(t.child))
               for t in (*config.static_transforms, *config.calibration_transforms)]
    wanted = list(frame_names(config))
    if not statics and not wanted:
        return
    from replay.tf_links import recording_frames

    frames = recording_frames(recording)
    known = set(frames)
    grown = True
    while grown:  # frames a configured chain hangs on the recording's tree
        grown = False
        for parent, child in statics:
            if (parent in known) != (child in known):
                known.update((parent, child))
                grown = True
    for i, (parent, child) in enumerate(statics[: len(config.static_transforms)]):
        if parent in known or child in known:
            continue
        for side, frame in (("parent", parent), ("child", child)):
            if frame not in frames:
                raise ConfigError(where, rekey(f"tf.static[{i}].{side}"),
                                  f"frame {frame!r} is not in {rec} ({closest(frame, frames)})")
    for k, frame in wanted:
        if frame not in known:
            raise ConfigError(where, rekey(k), f"frame {frame!r} is not in {rec} "
                                               f"({closest(frame, known)})")


def _check_tf_topics(config: PipelineConfig, recording: Recording, *, where: str, rec: str,
                     rekey: Callable[[str], str]) -> None:
    """``[tf] topics`` are read where the recording has them (files list ``/tf`` and
    ``/tf_static`` for recordings with static TF only), so a listed topic the recording lacks
    is an error only when it looks like a typo: close to a TF topic of the recording that the
    list leaves out."""
    from replay.tf_links import tf_topics_of

    listed = set(config.tf_topics)
    present = {t.name for t in recording.topics}
    unlisted = [t for t in tf_topics_of(recording) if t not in listed]
    for i, topic in enumerate(config.tf_topics):
        if topic not in present and difflib.get_close_matches(topic, unlisted, n=1, cutoff=0.6):
            raise ConfigError(where, rekey(f"tf.topics[{i}]"),
                              f"TF topic {topic!r} is not in {rec} ({closest(topic, unlisted)})")
