"""Fast positional constructors for frozen, slotted dataclasses on hot paths.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``, which costs
about 0.4 µs a field here; the slot descriptors' own setters cost a fifth of that. The built
constructor takes the fields positionally, in declaration order, and does no validation: use it
only where the values come from a parser that already produced the right types.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any, TypeVar

__all__ = ["fast_constructor"]

T = TypeVar("T")


def fast_constructor(cls: type[T]) -> Callable[..., T]:
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    namespace: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    body = ["    obj = _new(_cls)"]
    for i, name in enumerate(names):
        namespace[f"_s{i}"] = cls.__dict__[name].__set__
        body.append(f"    _s{i}(obj, {name})")
    body.append("    return obj")
    source = f"def make({', '.join(names)}):\n" + "\n".join(body) + "\n"
    exec(source, namespace)
    make: Callable[..., T] = namespace["make"]
    return make
