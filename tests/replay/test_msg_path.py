"""--msg-path: a ROS2 .db3 bag whose custom type it does not define opens with the user's .msg."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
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


AUTOWARE = {  # autoware_perception_msgs (the fields the shipped mapping reads, as published)
    "ObjectClassification": "uint8 UNKNOWN=0\nuint8 CAR=1\nuint8 PEDESTRIAN=7\nuint8 label\n"
                            "float32 probability\n",
    "Shape": "uint8 BOUNDING_BOX=0\nuint8 type\ngeometry_msgs/Polygon footprint\n"
             "geometry_msgs/Vector3 dimensions\n",
    "TrackedObjectKinematics": "geometry_msgs/PoseWithCovariance pose_with_covariance\n"
                               "uint8 orientation_availability\n"
                               "geometry_msgs/TwistWithCovariance twist_with_covariance\n"
                               "geometry_msgs/AccelWithCovariance acceleration_with_covariance\n"
                               "bool is_stationary\n",
    "TrackedObject": "unique_identifier_msgs/UUID object_id\nfloat32 existence_probability\n"
                     "ObjectClassification[] classification\nTrackedObjectKinematics kinematics\n"
                     "Shape shape\n",
    "TrackedObjects": "std_msgs/Header header\nTrackedObject[] objects\n",
}


def test_autoware_tracks_from_a_bag_without_definitions(tmp_path: Path) -> None:
    """A .db3 of autoware_perception_msgs/TrackedObjects without its definitions: opened with
    --msg-path, read through the shipped mapping into Tracks (the mapping's paths checked
    against the real definitions)."""
    import math

    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from replay.config import pipeline_from_dict
    from replay.products import Tracks
    from replay.runner import Runner

    pkg = tmp_path / "defs" / "autoware_perception_msgs" / "msg"
    pkg.mkdir(parents=True)
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, object] = {}
    for name, text in AUTOWARE.items():
        (pkg / f"{name}.msg").write_text(text)
        types.update(get_types_from_msg(text, f"autoware_perception_msgs/msg/{name}"))
    store.register(types)  # type: ignore[arg-type]
    t = store.types
    typ = "autoware_perception_msgs/msg/TrackedObjects"

    def obj(uid: int, label: int, x: float, yaw: float) -> object:
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=1.0, z=0.5),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                          w=math.cos(yaw / 2)))
        cov = np.zeros(36)
        twist = t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                             angular=t["geometry_msgs/msg/Vector3"](x=0, y=0, z=0))
        accel = t["geometry_msgs/msg/Accel"](linear=t["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                             angular=t["geometry_msgs/msg/Vector3"](x=0, y=0, z=0))
        return t["autoware_perception_msgs/msg/TrackedObject"](
            object_id=t["unique_identifier_msgs/msg/UUID"](
                uuid=np.asarray([uid] + [0] * 15, np.uint8)),
            existence_probability=0.9,
            classification=[t["autoware_perception_msgs/msg/ObjectClassification"](
                label=label, probability=0.75)],
            kinematics=t["autoware_perception_msgs/msg/TrackedObjectKinematics"](
                pose_with_covariance=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                                covariance=cov),
                orientation_availability=1,
                twist_with_covariance=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=twist, covariance=cov),
                acceleration_with_covariance=t["geometry_msgs/msg/AccelWithCovariance"](
                    accel=accel, covariance=cov),
                is_stationary=False),
            shape=t["autoware_perception_msgs/msg/Shape"](
                type=0, footprint=t["geometry_msgs/msg/Polygon"](points=[]),
                dimensions=t["geometry_msgs/msg/Vector3"](x=4.5, y=1.8, z=1.5)))

    bag = tmp_path / "aw"
    with Writer(bag, version=8) as writer:
        conn = writer.add_connection("/tracks", typ, typestore=store)
        for k in range(3):
            stamp = t["builtin_interfaces/msg/Time"](sec=10 + k, nanosec=0)
            msg = t[typ](header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="map"),
                         objects=[obj(5, 1, 10.0 + k, 0.2), obj(9, 7, -3.0, -1.0)])
            writer.write(conn, (10 + k) * 10**9, store.serialize_cdr(msg, typ))
    with sqlite3.connect(next(bag.glob("*.db3"))) as con:
        con.execute("UPDATE message_definitions SET encoded_message_definition = ''")
    doc = {"pipeline": {"recordings": [str(bag)], "driver": "objs",
                        "msg_path": str(tmp_path / "defs")},
           "inputs": {"objs": {"topic": "/tracks"}}}
    with Runner(pipeline_from_dict(doc)) as runner:
        got = [r.products["objs"] for r in runner]
    assert len(got) == 3 and all(isinstance(g, Tracks) for g in got)
    last = got[-1]
    assert isinstance(last, Tracks)
    assert last.ids.tolist() == [5, 9] and last.boxes.labels == ("car", "pedestrian")
    np.testing.assert_allclose(last.boxes.centers_m[:, 0], [12.0, -3.0])  # type: ignore[union-attr]
    np.testing.assert_allclose(last.boxes.yaw_rad, [0.2, -1.0])  # type: ignore[union-attr]
