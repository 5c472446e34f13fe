"""Module parameters from plain values (a TOML table), checked against the ``Params`` fields.

Each value is checked against its field's annotation before the dataclass is built, so a wrong
type, a wrong element type or a non-finite number is one error naming the module and the key
(``module 'clip': max_range_m: must be a finite number, not nan``) instead of whatever the
module would make of it. Arrays become tuples where the field is a tuple; integers are accepted
for floats. Annotations this does not understand (a nested dataclass, say) are left to the
module's own validation.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

from replay.errors import ModuleConfigError

__all__ = ["check_params", "describe", "non_finite_key"]


def describe(value: Any) -> str:
    """``an integer``, ``an array``, ``nan``: how a value reads in an error message."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return {dict: "a table", list: "an array", tuple: "an array", str: "a string",
            bool: "a boolean", int: "an integer", float: "a number"}.get(
        type(value), type(value).__name__)


class _MismatchError(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _number(value: Any, kind: type) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _MismatchError(f"must be {'an integer' if kind is int else 'a number'}, "
                        f"not {describe(value)}")
    if kind is int:
        if not isinstance(value, int):
            raise _MismatchError(f"must be an integer, not {describe(value)}")
        return value
    if not math.isfinite(value):
        raise _MismatchError(f"must be a finite number, not {value}")
    return float(value)


def _convert(value: Any, hint: Any) -> Any:
    """``value`` checked (and converted) for the annotation ``hint``."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return tuple(value) if isinstance(value, list) else value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        reasons = []
        for option in (a for a in args if a is not type(None)):
            try:
                return _convert(value, option)
            except _MismatchError as err:
                reasons.append(err.reason)
        raise _MismatchError(reasons[0] if len(reasons) == 1 else " or ".join(reasons))
    if origin is typing.Literal:
        if value not in args or isinstance(value, bool) != any(isinstance(a, bool) for a in args):
            choices = ", ".join(repr(a) for a in args)
            raise _MismatchError(f"must be one of {choices}, not {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _MismatchError(f"must be an array, not {describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            kinds = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise _MismatchError(f"must be an array of {len(args)} values, not {len(value)}")
            kinds = list(args)
        out = []
        for i, (item, kind) in enumerate(zip(value, kinds, strict=True)):
            try:
                out.append(_convert(item, kind))
            except _MismatchError as err:
                raise _MismatchError(f"element {i}: {err.reason}") from None
        return tuple(out)
    if hint in (int, float):
        return _number(value, hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise _MismatchError(f"must be true or false, not {describe(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise _MismatchError(f"must be a string, not {describe(value)}")
        return value
    # Anything else (a nested dataclass, a mapping): the module validates it.
    return tuple(value) if isinstance(value, list) else value


def check_params(params_cls: type[Any], given: Mapping[str, Any], label: str) -> dict[str, Any]:
    """The given parameters checked against ``params_cls``'s fields: unknown keys, wrong
    types and non-finite numbers raise :class:`ModuleConfigError` naming ``label`` and the
    key."""
    fields = {f.name: f for f in dataclasses.fields(params_cls)}
    try:
        hints = typing.get_type_hints(params_cls)
    except (NameError, TypeError):
        hints = {}
    out: dict[str, Any] = {}
    for key, value in given.items():
        if key not in fields:
            allowed = ", ".join(sorted(fields)) or "none"
            raise ModuleConfigError(label, key, f"unknown parameter (allowed: {allowed})")
        try:
            out[key] = _convert(value, hints.get(key, Any))
        except _MismatchError as err:
            raise ModuleConfigError(label, key, err.reason) from None
    return out


def non_finite_key(doc: Any, path: str = "") -> str | None:
    """The key path (``a.b[2].c``) of the first NaN or infinite number in a parsed document,
    ``None`` when it holds none (TOML spells them ``nan`` and ``inf``)."""
    if isinstance(doc, float):
        return None if math.isfinite(doc) else path or "<top>"
    if isinstance(doc, Mapping):
        items: Any = ((f"{path}.{k}" if path else str(k), v) for k, v in doc.items())
    elif isinstance(doc, list | tuple):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(doc))
    else:
        return None
    for key, value in items:
        found = non_finite_key(value, key)
        if found is not None:
            return found
    return None
