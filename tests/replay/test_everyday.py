"""``convert``, ``filter``, ``reindex`` and ``echo``: every shared recording round-tripped
through MCAP, ROS1 and ROS2 (sqlite3 and MCAP storage), read back with the project's readers,
rosbags and the mcap reader, message by message."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from scenes import SHARED_RECORDINGS

from replay.cli import main
from replay.plain import plain
from replay.sources import open_recording

pytestmark = pytest.mark.shared

RECORDINGS = SHARED_RECORDINGS
TARGETS = [("mcap", "out.mcap", []), ("bag", "out.bag", []), ("ros2", "out_db3", []),
           ("ros2", "out_mcap", ["--storage", "mcap"])]
SAMPLE = 20
"""Messages per topic compared field by field (all are counted)."""


def _strip(value: Any) -> Any:
    """Plain data without what a ROS1 ↔ ROS2 conversion changes by design: header ``seq``."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k != "seq"}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _messages(path: Path) -> tuple[Counter[str], dict[str, list[tuple[int, Any]]]]:
    counts: Counter[str] = Counter()
    sample: dict[str, list[tuple[int, Any]]] = {}
    with open_recording(path) as rec:
        for msg in rec.messages():
            counts[msg.topic] += 1
            got = sample.setdefault(msg.topic, [])
            if len(got) < SAMPLE:
                got.append((msg.log_time_ns, _strip(plain(msg.data))))
    return counts, sample


def _rosbags_counts(path: Path) -> Counter[str]:
    """Every message of a ROS1/ROS2 bag deserialised by rosbags itself."""
    from rosbags.highlevel import AnyReader

    counts: Counter[str] = Counter()
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
    return counts


def _mcap_counts(path: Path) -> Counter[str]:
    """Every message of an MCAP decoded by the mcap reader's own decoders (ROS1, ROS2 CDR from
    the file's schemas, protobuf)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory as PbFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    counts: Counter[str] = Counter()
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[Ros1Factory(), Ros2Factory(), PbFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            assert decoded is not None
            counts[channel.topic] += 1
    return counts


@pytest.fixture(scope="module")
def sources(shared_dir: Path) -> dict[str, tuple[Counter[str], dict[str, list[tuple[int, Any]]]]]:
    return {name: _messages(shared_dir / name) for name in RECORDINGS}


@pytest.mark.slow
@pytest.mark.parametrize("name", RECORDINGS)
def test_convert_round_trips(name: str, shared_dir: Path, tmp_path: Path,
                             sources: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    src = shared_dir / name
    counts, sample = sources[name]
    ros = "keelson" not in name
    for command, out_name, extra in TARGETS:
        out = tmp_path / out_name
        code = main(["convert", command, str(src), "--out", str(out), *extra])
        err = capsys.readouterr().err
        if not ros and command != "mcap":
            # protobuf has no ROS form: one line naming the topic, nothing written
            assert code == 2 and "holds protobuf messages" in err and len(err.splitlines()) == 1
            assert not out.exists() and not list(tmp_path.glob("*.partial"))
            continue
        assert code == 0, err
        got_counts, got_sample = _messages(out)
        assert got_counts == counts, (command, extra)
        for topic, rows in sample.items():
            assert got_sample[topic] == rows, (command, topic)  # same times, same fields
        if command == "mcap":
            assert _mcap_counts(out) == counts
        if "mcap" in extra:  # the bag directory's MCAP storage file, read by the mcap reader
            assert _mcap_counts(next(out.glob("*.mcap"))) == counts
        if command in ("bag", "ros2"):
            assert _rosbags_counts(out) == counts


def test_convert_keeps_the_recordings_schema_text(shared_dir: Path, tmp_path: Path) -> None:
    """ROS1 → MCAP copies the bag's own definitions byte for byte, custom types included."""
    src = shared_dir / "ros1" / "ica_op-office-2017-11-02-14-57-39.bag"
    out = tmp_path / "ica.mcap"
    assert main(["convert", "mcap", str(src), "--out", str(out)]) == 0
    with open_recording(src) as a, open_recording(out) as b:
        before = {c.topic: (c.schema, c.schema_encoding) for c in a.channels}
        after = {c.topic: (c.schema, c.schema_encoding) for c in b.channels}
    assert before == after


def test_convert_mcap_profile_ros2_reserialises(shared_dir: Path, tmp_path: Path) -> None:
    src = shared_dir / "indoor" / "oko_slam_real_data_lidarandodom1.bag"
    out = tmp_path / "oko_cdr.mcap"
    assert main(["convert", "mcap", str(src), "--out", str(out), "--profile", "ros2"]) == 0
    with open_recording(out) as rec:
        assert {t.encoding for t in rec.topics} == {"cdr"}
    assert _mcap_counts(out) == _messages(src)[0]
    assert _messages(out)[1] == _messages(src)[1]


def test_filter_topics_and_time_range(shared_dir: Path, tmp_path: Path) -> None:
    src = shared_dir / "ros1" / "rosbagjs_example-lz4.bag"
    out = tmp_path / "poses.bag"
    assert main(["filter", str(src), "--topic", "/turtle1/pose", "--topic", "/tf",
                 "--start", "2", "--end", "5", "--out", str(out)]) == 0
    with open_recording(src) as rec:
        begin = (rec.start_ns or 0) + 2_000_000_000
        expected = Counter(m.topic for m in rec.messages(
            topics=["/turtle1/pose", "/tf"], start=begin, end=begin + 3_000_000_000))
    assert _rosbags_counts(out) == expected
    with open_recording(out) as back:
        assert back.format == "ros1"
        times = [m.log_time_ns for m in back.messages()]
    assert begin <= times[0] and times[-1] < begin + 3_000_000_000
    excluded = tmp_path / "no_tf.mcap"
    assert main(["filter", str(src), "--exclude", "/tf", "--out", str(excluded)]) == 0
    with open_recording(excluded) as back:
        assert "/tf" not in {t.name for t in back.topics} and back.format == "mcap"


def test_outputs_never_overwrite(shared_dir: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    src = shared_dir / "ros1" / "evo_tf_example.bag"
    out = tmp_path / "x.mcap"
    out.write_bytes(b"mine")
    assert main(["convert", "mcap", str(src), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == b"mine"
    assert main(["filter", str(src), "--out", str(src)]) == 2
    assert "is an input" in capsys.readouterr().err


def test_reindex_a_cut_off_recording(shared_dir: Path, tmp_path: Path) -> None:
    """A bag cut off mid-recording (no index at the end) becomes a complete, indexed bag of
    every message that was intact."""
    whole = shared_dir / "ros1" / "robot_localization_test1.bag"  # 10 bz2 chunks
    data = whole.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) * 2 // 3])
    fixed = tmp_path / "fixed.bag"
    assert main(["reindex", str(cut), "--out", str(fixed)]) == 0
    counts = _rosbags_counts(fixed)
    total = sum(_messages(whole)[0].values())
    assert 0 < sum(counts.values()) < total
    with open_recording(fixed) as rec:  # opens without --salvage: the index is whole
        assert rec.message_count == sum(counts.values())


def test_echo_text_and_json(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = shared_dir / "ros1" / "rosbagjs_example-lz4.bag"
    assert main(["echo", str(bag), "--topic", "/turtle1/pose", "--limit", "2"]) == 0
    text = capsys.readouterr().out
    assert text.count("--- /turtle1/pose  turtlesim/msg/Pose") == 2
    assert "x: 5.544444561004639" in text and "__msgtype__" not in text
    assert main(["echo", str(bag), "--topic", "/turtle1/cmd_vel", "--json", "--start", "1",
                 "--limit", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    docs = [json.loads(line) for line in lines]
    assert len(docs) == 3 and {d["topic"] for d in docs} == {"/turtle1/cmd_vel"}
    with open_recording(bag) as rec:
        first = next(m for m in rec.messages(topics=["/turtle1/cmd_vel"],
                                             start=(rec.start_ns or 0) + 1_000_000_000))
    assert docs[0]["log_time_ns"] == first.log_time_ns
    assert docs[0]["data"]["linear"] == {"x": first.data.linear.x, "y": 0.0, "z": 0.0}


def test_echo_json_scan_keeps_infinities(shared_dir: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    sonar = shared_dir / "indoor" / "ica_sonar_filter_test.bag"
    assert main(["echo", str(sonar), "--topic", "/water_uavcan_master/ultrasonic_l1", "--json",
                 "--limit", "1"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["data"]["range"] == "inf"  # strict JSON: non-finite floats as strings


def test_echo_json_laserscan_has_its_fields(capsys: pytest.CaptureFixture[str]) -> None:
    # LaserScan decodes to a lazy view (not a NamedTuple): echo still prints its ROS fields
    shipped = Path(__file__).resolve().parents[2] / "recordings" / "indoor_test.mcap"
    assert main(["echo", str(shipped), "--topic", "/scan", "--json", "--limit", "1"]) == 0
    doc = json.loads(capsys.readouterr().out)
    with open_recording(shipped) as rec:
        scan = next(m for m in rec.messages(topics=["/scan"])).data
    assert doc["data"]["header"]["frame_id"] == scan.header.frame_id
    assert doc["data"]["angle_increment"] == scan.angle_increment
    assert len(doc["data"]["ranges"]) == len(scan.ranges) == 360
    assert set(doc["data"]) == set(scan._fields)
