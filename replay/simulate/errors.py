"""Errors of the simulators."""

from __future__ import annotations

from replay.errors import ReplayError

__all__ = ["SimulationError"]


class SimulationError(ReplayError):
    """A simulation cannot be set up or written (unknown layout, bad duration, output path)."""
