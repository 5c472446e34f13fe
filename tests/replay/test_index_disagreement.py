"""Indexes that are whole but disagree with the data (issue 27): a ROS1 bag whose bag header,
chunk info or connection records disagree with its chunks, and a ROS2 bag whose metadata.yaml
disagrees with its storage, are read by the data with one warning naming the file and what
disagrees, or refused in one line; never read silently wrong.

Each case mutates a copy (in ``tmp_path``) of a shared recording; the original is read first as
the reference.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import warnings
from pathlib import Path

import pytest

from replay.cli import main
from replay.errors import RecordingError, RecordingWarning
from replay.sources import open_recording
from replay.sources.ros1_records import (
    OP_BAGHEADER,
    OP_CHUNK_INFO,
    OP_CONNECTION,
    ROS1_MAGIC,
    read_record,
)

BAG = "ros1/embag_test.bag"
DB3 = "ros2/rosbag2_talker_sqlite3"
Ident = tuple[str, str, int, bytes]


def _read(path: Path) -> tuple[list[Ident], list[str]]:
    """Every raw message (topic, type, log time, bytes) and the warnings opening gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with open_recording(path) as rec:
            got = [(r.channel.topic, r.channel.msgtype, r.log_time_ns, bytes(r.data))
                   for r in rec.raw_messages()]
            assert rec.message_count == len(got)
    return got, [str(w.message) for w in caught if issubclass(w.category, RecordingWarning)]


def _cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings():
        warnings.simplefilter("always")
        code = main(list(args))
    return code, out.getvalue(), err.getvalue()


def _index_records(data: bytes) -> list[tuple[int, int, int]]:
    """(op, start, end) of the records of a bag's index section."""
    header = read_record(data, len(ROS1_MAGIC), len(data))
    assert header.op == OP_BAGHEADER
    pos = header.u64("index_pos")
    out = []
    while pos < len(data):
        rec = read_record(data, pos, len(data))
        out.append((rec.op, rec.start, rec.end))
        pos = rec.end
    return out


def _bag_copy(shared_dir: Path, tmp_path: Path) -> tuple[Path, bytearray]:
    out = tmp_path / "mutated.bag"
    return out, bytearray((shared_dir / BAG).read_bytes())


def _set_u32(data: bytearray, field: bytes, start: int, stop: int, delta: int) -> None:
    at = bytes(data).index(field, start, stop) + len(field)
    value = int.from_bytes(data[at:at + 4], "little") + delta
    data[at:at + 4] = value.to_bytes(4, "little")


@pytest.mark.shared
def test_ros1_header_counts_that_disagree_read_by_the_chunks(shared_dir: Path,
                                                             tmp_path: Path) -> None:
    reference, said = _read(shared_dir / BAG)
    assert reference and not said
    out, data = _bag_copy(shared_dir, tmp_path)
    _set_u32(data, b"conn_count=", len(ROS1_MAGIC), 4096, +1)
    out.write_bytes(bytes(data))
    got, said = _read(out)
    assert got == reference
    assert len(said) == 1 and str(out) in said[0] and "connections" in said[0]


@pytest.mark.shared
def test_ros1_chunk_info_that_disagrees_reads_by_the_chunks(shared_dir: Path,
                                                            tmp_path: Path) -> None:
    reference, _ = _read(shared_dir / BAG)
    out, data = _bag_copy(shared_dir, tmp_path)
    _op, start, end = next(r for r in _index_records(bytes(data)) if r[0] == OP_CHUNK_INFO)
    info = read_record(bytes(data), start, end)
    data[info.data + 4:info.data + 8] = (  # the first connection's message count
        int.from_bytes(data[info.data + 4:info.data + 8], "little") + 3).to_bytes(4, "little")
    out.write_bytes(bytes(data))
    got, said = _read(out)
    assert got == reference
    assert len(said) == 1 and "disagree with its chunk info" in said[0]


@pytest.mark.shared
def test_ros1_connection_renamed_in_the_index_reads_the_chunks_name(shared_dir: Path,
                                                                    tmp_path: Path) -> None:
    """The index's connection record names another topic than the chunk's: the old reader
    showed the index's name; now the chunk's, with one warning."""
    reference, _ = _read(shared_dir / BAG)
    out, data = _bag_copy(shared_dir, tmp_path)
    _op, start, end = next(r for r in _index_records(bytes(data)) if r[0] == OP_CONNECTION)
    at = bytes(data).index(b"topic=/", start, end) + len(b"topic=/")
    data[at] = ord("X") if data[at] != ord("X") else ord("Y")
    out.write_bytes(bytes(data))
    got, said = _read(out)
    assert got == reference
    assert len(said) == 1 and "the index's connection" in said[0] and "/X" in said[0]
    code, text, err = _cli("info", str(out))
    assert code == 0 and "/X" not in text
    assert err.count("warning") == 1


@pytest.mark.shared
def test_ros1_index_entry_that_points_elsewhere_is_refused_in_one_line(shared_dir: Path,
                                                                       tmp_path: Path) -> None:
    out, data = _bag_copy(shared_dir, tmp_path)
    header = read_record(bytes(data), len(ROS1_MAGIC), len(data))
    # The first index data record follows the first chunk: shift its first entry's time.
    chunk = read_record(bytes(data), header.end, len(data))
    idx = read_record(bytes(data), chunk.end, len(data))
    data[idx.data:idx.data + 4] = (int.from_bytes(data[idx.data:idx.data + 4], "little")
                                   + 1).to_bytes(4, "little")
    out.write_bytes(bytes(data))
    with open_recording(out) as rec, pytest.raises(RecordingError, match="does not match"):
        list(rec.raw_messages())
    code, _out, err = _cli("echo", "--raw", str(out))
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and str(out) in err


def _bag_dir(shared_dir: Path, tmp_path: Path) -> Path:
    out = tmp_path / "bag"
    shutil.copytree(shared_dir / DB3, out)
    return out


@pytest.mark.shared
@pytest.mark.parametrize(("old", "new", "phrase"), [
    ("  message_count: 20\n", "  message_count: 25\n", "message_count 25, the storage holds 20"),
    ("      message_count: 10\n", "      message_count: 7\n", "has 7 messages, the storage 10"),
    ("        name: /rosout\n", "        name: /rosout_renamed\n", "lists no topic /rosout"),
    ("        type: std_msgs/msg/String\n", "        type: std_msgs/msg/Int32\n",
     "has type std_msgs/msg/Int32"),
    ("    nanoseconds: 4531096768\n", "    nanoseconds: 9531096768\n", "time range"),
])
def test_ros2_metadata_that_disagrees_reads_the_storage(shared_dir: Path, tmp_path: Path,
                                                        old: str, new: str,
                                                        phrase: str) -> None:
    reference, said = _read(shared_dir / DB3)
    assert reference and not said
    bag = _bag_dir(shared_dir, tmp_path)
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    assert old in text
    meta.write_text(text.replace(old, new, 1))
    got, said = _read(bag)
    assert got == reference
    assert len(said) == 1 and str(bag) in said[0] and phrase in said[0], said
    code, _out, err = _cli("info", str(bag))
    assert code == 0 and err.count("warning:") == 1
