"""--msg-path: a ROS2 .db3 bag whose custom type it does not define opens with the user's .msg."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from replay import open_recording
from replay.cli import main
from replay.errors import RecordingError

THING = "uint32 count\nstring name\ngeometry_msgs/Point where\n"


def _bag(tmp_path: Path) -> Path:
    """A ROS2 sqlite3 bag of ``my_pkg/msg/Thing`` written by rosbags, its definitions removed
    (as bags before Iron store none)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(THING, "my_pkg/msg/Thing"))
    thing = store.types["my_pkg/msg/Thing"]
    point = store.types["geometry_msgs/msg/Point"]
    bag = tmp_path / "bag"
    with Writer(bag, version=8) as writer:
        conn = writer.add_connection("/things", "my_pkg/msg/Thing", typestore=store)
        for i in range(3):
            msg = thing(count=i, name=f"n{i}", where=point(x=float(i), y=0.5, z=-1.0))
            writer.write(conn, 1_000 + i, store.serialize_cdr(msg, "my_pkg/msg/Thing"))
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as con:
        con.execute("UPDATE message_definitions SET encoded_message_definition = ''")
    return bag


def _msgs(tmp_path: Path) -> Path:
    folder = tmp_path / "defs" / "my_pkg" / "msg"
    folder.mkdir(parents=True)
    (folder / "Thing.msg").write_text(THING)
    return tmp_path / "defs"


def test_missing_definition_names_the_type_and_the_flag(tmp_path: Path) -> None:
    bag = _bag(tmp_path)
    with open_recording(bag) as rec, pytest.raises(RecordingError) as err:
        list(rec.messages())
    text = str(err.value)
    assert "my_pkg/msg/Thing" in text and "--msg-path" in text and "\n" not in text


def test_msg_path_decodes_the_custom_type(tmp_path: Path) -> None:
    bag, defs = _bag(tmp_path), _msgs(tmp_path)
    with open_recording(bag, msg_paths=[defs]) as rec:
        got = [(m.data.count, m.data.name, m.data.where.x) for m in rec.messages()]
    assert got == [(0, "n0", 0.0), (1, "n1", 1.0), (2, "n2", 2.0)]
    with open_recording(next(bag.glob("*.db3")), msg_paths=[defs]) as rec:  # the bare file too
        assert len(list(rec.messages())) == 3


@pytest.mark.parametrize("where", ["before", "after"])
def test_cli_msg_path(tmp_path: Path, where: str, capsys: pytest.CaptureFixture[str],
                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FUSION_REPLAY_MSG_PATH", "")  # restored after the test
    bag, defs = _bag(tmp_path), _msgs(tmp_path)
    assert main(["echo", str(bag), "--limit", "1"]) == 2
    assert "--msg-path" in capsys.readouterr().err
    args = ["echo", str(bag), "--limit", "1"]
    args = ["--msg-path", str(defs), *args] if where == "before" else [*args, "--msg-path",
                                                                       str(defs)]
    assert main(args) == 0
    assert 'name: "n0"' in capsys.readouterr().out


def test_bad_definition_is_one_line(tmp_path: Path) -> None:
    from replay.sources.msg_path import user_types

    folder = tmp_path / "bad" / "pkg" / "msg"
    folder.mkdir(parents=True)
    (folder / "Broken.msg").write_text("uint32 ok\nuint32[ broken\n")
    with pytest.raises(RecordingError) as err:
        user_types((tmp_path / "bad",))
    assert "Broken.msg" in str(err.value) and "\n" not in str(err.value)
