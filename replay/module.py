"""The module interface: a small class that turns one frame's inputs into products.

A module declares its ``name``, the logical names of its ``inputs`` (bound to topics or to other
modules' outputs in the pipeline config) and of its ``outputs``; an optional ClassVar
``optional_inputs`` names the inputs it can run without (every other input must be bound: the
pipeline config refuses a module whose input is bound to nothing). Its parameters are a frozen,
keyword-only dataclass (``Params``); its state is created in ``reset()``; ``step()`` never mutates
what it is given.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

from replay.products import Pose, Product

__all__ = ["Module", "ModuleFrame", "TransformLookup"]


class TransformLookup(Protocol):
    """What a module may ask of the TF tree (``replay.tf.TransformBuffer`` implements it)."""

    def lookup_pose(self, target: str, source: str, time_ns: int) -> Pose:
        """Pose of ``source`` in ``target`` at ``time_ns``."""
        ...


@dataclass(frozen=True, slots=True, kw_only=True)
class ModuleFrame:
    """What a module sees of one frame.

    ``inputs`` maps the module's logical input names to the synchronised message
    (:class:`replay.sources.base.Message`) or product bound to them; a name is absent when the
    synchroniser had nothing for it in this frame.
    """

    index: int
    stamp_ns: int
    inputs: Mapping[str, Any]
    tf: TransformLookup | None = None

    def get(self, name: str) -> Any:
        return self.inputs.get(name)


@runtime_checkable
class Module(Protocol):
    """A fusion module. Register it in :mod:`replay.registry` (or via the
    ``fusion_replay.modules`` entry-point group for third-party packages)."""

    name: ClassVar[str]
    inputs: ClassVar[tuple[str, ...]]
    outputs: ClassVar[tuple[str, ...]]

    def reset(self) -> None:
        """Forget all state (called before the first frame and after a seek)."""
        ...

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        """Products of this frame, keyed by output name (an output may be absent)."""
        ...
