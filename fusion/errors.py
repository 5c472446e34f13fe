"""Errors of the ``fusion`` package."""

from __future__ import annotations

from replay.errors import FusionReplayError

__all__ = ["FusionError", "ModelError", "ModuleConfigError", "UnknownModuleError"]


class FusionError(FusionReplayError):
    """An error of a fusion module, the registry or a model."""


class ModuleConfigError(FusionError):
    """A module parameter is invalid: names the module, the key and the allowed values."""

    def __init__(self, module: str, key: str, reason: str) -> None:
        self.module = module
        self.key = key
        super().__init__(f"module {module!r}: {key}: {reason}")


class UnknownModuleError(FusionError):
    """No module of that name is registered."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.name = name
        super().__init__(f"unknown module {name!r} (known: {', '.join(sorted(known))})")


class ModelError(FusionError):
    """A saved model cannot be loaded or does not fit the configuration."""
