"""A ground-truth difficulty filter for driving scores, built on ``/ground_truth/objects``.

The driving simulator's ground truth is exhaustive (every actor within 80 m, tiny far boxes,
people hidden between parked cars), KITTI's labels are not; scoring every object makes miss
rates meaningless next to a study's. A :class:`Difficulty` marks the ground-truth objects a
score **ignores** (KITTI's evaluation does the same): an ignored object is neither a hit nor a
miss, a detection matched to it is neither a true nor a false positive, and an unmatched
detection lower than ``min_height_px`` is ignored too (KITTI's ``clean_data``: a box that
small could be an unlabelled object).

An object is kept when its image box is at least ``min_height_px`` tall, its ``occlusion``
level is at most ``max_occlusion``, its ``truncation`` at most ``max_truncation`` and its
``visibility`` (where known; KITTI's is NaN) at least ``min_visibility``. The fields come from
the ``GroundTruthObject`` of the same id in the frame's ``/ground_truth/objects``
(``docs/driving.md``); an object without an entry there is kept.

Presets (KITTI's object benchmark levels, on our fields): ``easy`` 40 px, occlusion 0,
truncation 0.15; ``moderate`` 25 px, 1, 0.30; ``hard`` 25 px, 2, 0.50; ``all`` keeps everything.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError

__all__ = ["PRESETS", "Difficulty", "ObjectState", "difficulty_from_spec", "objects_by_id"]

B = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True, kw_only=True)
class Difficulty:
    """Which ground-truth objects a score keeps (see the module docstring)."""

    name: str = "custom"
    min_height_px: float = 0.0
    max_occlusion: int = 3
    max_truncation: float = 1.0
    min_visibility: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "min_height_px": self.min_height_px,
                "max_occlusion": self.max_occlusion, "max_truncation": self.max_truncation,
                "min_visibility": self.min_visibility}  # fmt: skip

    def ignored_truth(self, ids: Sequence[str], heights_px: npt.ArrayLike,
                      objects: Mapping[str, ObjectState]) -> B:
        """Per ground-truth object (``ids``, image-box ``heights_px``): True where ignored."""
        h = np.asarray(heights_px, dtype=np.float64).reshape(-1)
        out = h < self.min_height_px
        for k, ident in enumerate(ids):
            o = objects.get(ident)
            if o is None:
                continue
            vis_ok = math.isnan(o.visibility) or o.visibility >= self.min_visibility
            if (o.occlusion > self.max_occlusion or o.truncation > self.max_truncation + 1e-9
                    or not vis_ok):
                out[k] = True
        return np.asarray(out, dtype=bool)

    def ignored_predictions(self, heights_px: npt.ArrayLike) -> B:
        """Per prediction: True where too small to count when unmatched."""
        return np.asarray(np.asarray(heights_px, dtype=np.float64).reshape(-1)
                          < self.min_height_px, dtype=bool)


PRESETS: Mapping[str, Difficulty] = {
    "all": Difficulty(name="all"),
    "easy": Difficulty(name="easy", min_height_px=40.0, max_occlusion=0, max_truncation=0.15),
    "moderate": Difficulty(name="moderate", min_height_px=25.0, max_occlusion=1,
                           max_truncation=0.30),
    "hard": Difficulty(name="hard", min_height_px=25.0, max_occlusion=2, max_truncation=0.50),
}
KEYS = ("preset", "min_height_px", "max_occlusion", "max_truncation", "min_visibility")


@dataclass(frozen=True, slots=True, kw_only=True)
class ObjectState:
    """The difficulty fields of one ``GroundTruthObject``."""

    truncation: float
    occlusion: int
    visibility: float


def objects_by_id(message: Any) -> dict[str, ObjectState]:
    """``id`` → :class:`ObjectState` of a decoded ``GroundTruthObjectArray`` message (a
    recording message or its ``data``)."""
    data = getattr(message, "data", message)
    objects = getattr(data, "objects", None)
    if objects is None:
        raise MetricsError(f"difficulty: {getattr(message, 'topic', 'objects')} is not a "
                           f"GroundTruthObjectArray ({getattr(message, 'msgtype', type(data))})")
    return {str(o.id): ObjectState(truncation=float(o.truncation), occlusion=int(o.occlusion),
                                   visibility=float(o.visibility)) for o in objects}


def difficulty_from_spec(value: Any, where: str) -> Difficulty:
    """A :class:`Difficulty` from a preset name or a table ``{ preset = …, min_height_px = …,
    max_occlusion = …, max_truncation = …, min_visibility = … }`` (the preset's values, then
    the table's)."""
    if isinstance(value, str):
        value = {"preset": value}
    if not isinstance(value, Mapping):
        raise MetricsError(f"{where}: a preset ({', '.join(PRESETS)}) or a table of "
                           f"{', '.join(KEYS)}, not {value!r}")
    unknown = sorted(set(value) - set(KEYS))
    if unknown:
        raise MetricsError(f"{where}.{unknown[0]}: unknown key (allowed: {', '.join(KEYS)})")
    preset = str(value.get("preset", "all"))
    if preset not in PRESETS:
        raise MetricsError(f"{where}.preset: {preset!r} is not one of {', '.join(PRESETS)}")
    base = PRESETS[preset]
    fields = {k: value.get(k, getattr(base, k)) for k in KEYS[1:]}
    for k, v in fields.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise MetricsError(f"{where}.{k}: must be a number ≥ 0, not {v!r}")
    custom = any(k in value for k in KEYS[1:])
    return Difficulty(name=f"{preset}+custom" if custom else preset,
                      min_height_px=float(fields["min_height_px"]),
                      max_occlusion=int(fields["max_occlusion"]),
                      max_truncation=float(fields["max_truncation"]),
                      min_visibility=float(fields["min_visibility"]))
