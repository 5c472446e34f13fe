"""``fusion-replay modules``: the registered modules with their inputs, outputs and parameters."""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

import click

from replay import registry
from replay.errors import FusionReplayError, UnknownModuleError

__all__ = ["module_info", "modules"]


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return None
    if isinstance(value, tuple):
        return list(value)
    return value if isinstance(value, bool | int | float | str | list | type(None)) else repr(value)


def module_info(name: str) -> dict[str, Any]:
    """What ``modules --json`` prints for one registered module."""
    target = registry.BUILTIN.get(name) or registry._entry_points().get(name, "")
    try:
        cls: Any = registry.get(name)
    except FusionReplayError as err:
        return {"name": name, "class": target, "error": str(err)}
    params_cls = registry.params_of(cls)
    params = []
    for f in dataclasses.fields(params_cls) if params_cls is not None else ():
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        params.append({"name": f.name, "type": kind, "default": _default(f)})
    doc = (cls.__doc__ or "").strip().split("\n\n")[0]
    return {
        "name": name, "class": target, "inputs": list(cls.inputs), "outputs": list(cls.outputs),
        "params": params, "doc": " ".join(doc.split()),
    }


@click.command()
@click.argument("names", nargs=-1)
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON.")
def modules(names: tuple[str, ...], as_json: bool) -> None:
    """List the registered modules (built-in and from entry points): inputs, outputs and
    parameters with their defaults, as a pipeline's [[modules]] entry uses them."""
    for n in names:
        if n not in registry.names():
            raise UnknownModuleError(n, registry.names())
    infos = [module_info(n) for n in (names or registry.names())]
    if as_json:
        json.dump(infos, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return
    for info in infos:
        click.echo(f"{info['name']}  ({info['class']})")
        if "error" in info:
            click.echo(f"  unavailable: {info['error']}")
            continue
        if info["doc"]:
            click.echo(f"  {info['doc']}")
        click.echo(f"  inputs:  {', '.join(info['inputs']) or '-'}")
        click.echo(f"  outputs: {', '.join(info['outputs']) or '-'}")
        for p in info["params"]:
            click.echo(f"  {p['name']}: {p['type']} = {json.dumps(p['default'])}")
        click.echo("")
