"""A user's own message definitions (``--msg-path DIR``, ``[pipeline] msg_path``): ``.msg`` and
``.idl`` files registered through rosbags' type system for recordings that do not embed a type
(ROS2 ``.db3`` bags store no definitions) or use a custom one.

A ``.msg`` file's type is ``<package>/msg/<Name>``: the package is the folder above ``msg/``
(``DIR/my_pkg/msg/Thing.msg``) or, without a ``msg/`` folder, the folder holding the file
(``DIR/my_pkg/Thing.msg``). An ``.idl`` file names its own modules. Folders are searched
recursively. The folders in force for every recording opened are those given to
:func:`set_msg_paths` (the CLI's ``--msg-path``, kept in ``FUSION_REPLAY_MSG_PATH`` so worker
processes see them too) plus those a caller passes to ``open_recording``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from replay.errors import RecordingError, brief

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["ENV", "active_msg_paths", "set_msg_paths", "store_with", "user_types"]

ENV = "FUSION_REPLAY_MSG_PATH"


def set_msg_paths(paths: Iterable[Path | str]) -> None:
    """Make ``paths`` the process's (and its children's) message definition folders."""
    items = [str(Path(p).resolve()) for p in paths]
    for p in items:
        if not Path(p).is_dir():
            raise RecordingError(p, "--msg-path: not a folder")
    if items:
        os.environ[ENV] = os.pathsep.join(items)
    else:
        os.environ.pop(ENV, None)


def active_msg_paths(extra: Sequence[Path] = ()) -> tuple[Path, ...]:
    """The folders in force: the process's (:func:`set_msg_paths`) and ``extra``."""
    env = [Path(p) for p in os.environ.get(ENV, "").split(os.pathsep) if p]
    return tuple(dict.fromkeys([*env, *(Path(p).resolve() for p in extra)]))


def _msg_name(file: Path) -> str:
    parent = file.parent
    pkg = parent.parent.name if parent.name == "msg" else parent.name
    return f"{pkg}/msg/{file.stem}"


@cache
def user_types(paths: tuple[Path, ...]) -> dict[str, Any]:
    """Every type defined under ``paths`` (rosbags' parsed form, ready to register)."""
    from rosbags.typesys import TypesysError, get_types_from_idl, get_types_from_msg

    types: dict[str, Any] = {}
    for folder in paths:
        if not folder.is_dir():
            raise RecordingError(folder, "--msg-path: not a folder")
        for file in sorted([*folder.rglob("*.msg"), *folder.rglob("*.idl")]):
            try:
                text = file.read_text(encoding="utf-8")
                if file.suffix == ".msg":
                    types.update(get_types_from_msg(text, _msg_name(file)))
                else:
                    types.update(get_types_from_idl(text))
            except (OSError, UnicodeDecodeError, TypesysError, ValueError) as err:
                raise RecordingError(file, f"--msg-path: not a usable definition "
                                           f"({brief(err)})") from None
    return types


@cache
def store_with(ros1: bool, distro: str | None, paths: tuple[Path, ...]) -> Typestore:
    """A fresh store of the distribution's types plus the user's (a type the distribution
    already defines keeps its built-in definition)."""
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

    from replay.sources.typestores import (
        VISION_MSGS_ROS2,
        new_ros1_typestore,
        new_ros2_typestore,
    )

    name = f"ROS2_{(distro or '').upper()}"
    if ros1:
        store = new_ros1_typestore()
    elif distro and hasattr(Stores, name) and name != "ROS2_HUMBLE":
        store = get_typestore(getattr(Stores, name))
        extra: dict[str, Any] = {}
        for typ, text in VISION_MSGS_ROS2.items():
            if typ not in store.fielddefs:
                extra.update(get_types_from_msg(text, typ))
        store.register(extra)
    else:
        store = new_ros2_typestore()
    mine = user_types(paths)
    fresh = {k: v for k, v in mine.items() if k not in store.fielddefs}
    try:
        store.register(fresh)
    except TypesysError as err:
        raise RecordingError(paths[0], f"--msg-path: {brief(err)}") from None
    return store
