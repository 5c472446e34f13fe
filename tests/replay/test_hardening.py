"""Regression tests of issue 16, one per case it lists: odd paths, salvage, damaged files.

Every damaged input must give the project's own error (file and, where known, offset) from the
API and exactly one stderr line with exit status 2 from the CLI; salvage must return every
message whose bytes are intact and report what it skipped.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import struct
import subprocess
import sys
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import pytest
from fuzz_corpus import (
    _gen_json,
    _gen_protobuf,
    _gen_ros1_rosbags,
    _gen_ros2,
    _loosen,
    ident,
    mcap_layout,
    ros1_layout,
)

from replay import open_recording
from replay.cli import main
from replay.errors import FusionReplayError, RecordingError
from replay.sources.ros1_records import read_record

ODD = ("run#1", "50%", "what?", "two  spaces", "ünï λ", "-lead")


def cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str], str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, err.splitlines(), out


def one_error_line(capsys: pytest.CaptureFixture[str], names: str, *args: str) -> str:
    """Run the CLI; it must exit 2 with exactly one stderr line naming ``names``."""
    rc, lines, _ = cli(capsys, *args)
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith("fusion-replay: error: ") and names in lines[0], lines
    return lines[0]


def snapshot(root: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*"))


def ros1_records(data: bytes) -> list[tuple[int, int, int, int]]:
    """(start, op, data start, end) of each top-level record of an intact bag."""
    out = []
    pos = 13
    while pos < len(data):
        rec = read_record(data, pos, len(data))
        out.append((rec.start, rec.op, rec.data, rec.end))
        pos = rec.end
    return out


# -- paths ------------------------------------------------------------------------------------


@pytest.mark.parametrize("odd", ODD)
def test_odd_paths_read_only(tmp_path: Path, odd: str, capsys: pytest.CaptureFixture[str]
                             ) -> None:
    """'#', '%', '?', spaces, unicode, a leading '-': every format reads, nothing is created.

    The sqlite storage used to be opened through an unescaped URI: 'run#1/bag' dropped the
    read-only mode with everything after '#', created 'run' beside the bag and reported the
    bag as 'not a ROS2 bag'; '%' gave 'corrupted sqlite3 storage'."""
    plain = tmp_path / "plain"
    plain.mkdir()
    # rosbags' own writer builds its sqlite URI unescaped too: write under plain names.
    _gen_ros2(plain / "bag", "sqlite3", None)
    _gen_ros2(plain / "mcapbag", "mcap", None)
    _gen_ros1_rosbags(plain / "x.bag", "bz2")
    _gen_json(plain / "x.mcap")
    root = tmp_path / odd
    root.mkdir()
    for src, name in (("bag", "bag"), ("mcapbag", f"{odd}mcapbag"), ("x.bag", f"{odd}.bag"),
                      ("x.mcap", f"{odd}.mcap")):
        (plain / src).rename(root / name)
    before = snapshot(tmp_path)
    for path in (root / "bag", root / f"{odd}mcapbag", root / f"{odd}.bag", root / f"{odd}.mcap",
                 next((root / "bag").glob("*.db3"))):
        with open_recording(path) as rec:
            assert sum(1 for _ in rec.messages()) == rec.message_count > 0
    os.chdir(root)
    rc, lines, out = cli(capsys, "info", "--json", "--", f"{odd}.bag")
    assert rc == 0 and not lines and json.loads(out)["message_count"] == 60
    rc, lines, out = cli(capsys, "info", "--", "bag")
    assert rc == 0 and "ros2-sqlite3" in out
    assert snapshot(tmp_path) == before


def test_leading_dash_without_double_dash_is_one_line(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    _gen_json(tmp_path / "-x.mcap")
    os.chdir(tmp_path)
    line = one_error_line(capsys, "-x.mcap", "info", "-x.mcap")
    assert "put it after --" in line


# -- salvage ----------------------------------------------------------------------------------


def _salvaged(path: Path) -> tuple[list[tuple[str, int, str]], object]:
    with open_recording(path, salvage=True) as rec:
        got = [ident(r.channel.topic, r.log_time_ns, r.data) for r in rec.raw_messages()]
        assert sum(1 for _ in rec.messages()) == len(got)
        (report,) = rec.salvage_reports
    return got, report


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_salvage_keeps_intact_messages_of_the_cut_chunk(tmp_path: Path, compression: str) -> None:
    """Cut in the middle of a chunk: complete chunks come back whole, and of the cut chunk
    every message whose bytes are intact (uncompressed), or what the decompressor gives before
    the cut. An uncompressed bag cut in half used to return none of the cut chunk's messages
    and report '0 records skipped'."""
    full = tmp_path / "full.bag"
    _gen_ros1_rosbags(full, compression)
    data = full.read_bytes()
    chunk = next(r for r in ros1_records(data)[1:] if r[1] == 5 and r[0] > len(data) // 3)
    lay = ros1_layout(data)
    cut_at = (chunk[2] + chunk[3]) // 2
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:cut_at])
    got, report = _salvaged(cut)
    intact = [i for i, last in lay.messages if last < cut_at]
    assert got[: len(intact)] == intact
    in_cut_chunk = [i for i, last in lay.messages if chunk[2] <= last < cut_at]
    if compression == "none":
        assert in_cut_chunk and set(in_cut_chunk) <= set(got)
    assert report.skipped_records >= 1 and report.skipped_bytes > 0  # type: ignore[attr-defined]
    assert "chunk at byte" in report.reason  # type: ignore[attr-defined]


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_cut_at_the_index_recovers_everything_in_order(tmp_path: Path, fmt: str) -> None:
    full = tmp_path / ("full.bag" if fmt == "ros1" else "full.mcap")
    if fmt == "ros1":
        _gen_ros1_rosbags(full, "lz4")
    else:
        _gen_json(full)
    data = full.read_bytes()
    lay = ros1_layout(data) if fmt == "ros1" else mcap_layout(data)
    last = max(end for _, end in lay.messages)
    with open_recording(full) as rec:
        reference = [ident(r.channel.topic, r.log_time_ns, r.data) for r in rec.raw_messages()]
    for at in (last + 1, (last + len(data)) // 2, len(data) - 3):
        cut = full.with_name("cut" + full.suffix)
        cut.write_bytes(data[:at])
        with pytest.raises(RecordingError, match="salvage"), open_recording(cut) as rec:
            list(rec.messages())
        got, _report = _salvaged(cut)
        assert got == reference, at


def test_mcap_chunk_cut_inside_uncompressed_chunk(tmp_path: Path) -> None:
    from fuzz_corpus import _gen_writer

    from replay.sources.writer import McapWriter

    full = tmp_path / "full.mcap"
    _gen_writer(full, McapWriter(full, compression="none", chunk_size=4096), ros1=False)
    data = full.read_bytes()
    lay = mcap_layout(data)
    for at in range(200, len(data), 997):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:at])
        got, _report = _salvaged(cut)
        need = [i for i, last in lay.messages if last < at]
        assert got[: len(need)] == need, at


# -- damaged files: the API raises only RecordingError, the CLI prints one line -------------


def _bad(path: Path, capsys: pytest.CaptureFixture[str], *, salvage_ok: bool = True) -> None:
    """Strict reading raises a RecordingError naming the file; ``info``/``view`` print one
    line; salvage reads without a raw exception."""
    with pytest.raises(RecordingError) as err, open_recording(path) as rec:
        list(rec.messages())
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    rrd = path.with_name("out.rrd")
    rc, lines, _ = cli(capsys, "view", "--rrd", str(rrd), "--", str(path))
    assert rc == 2 and len(lines) == 1 and str(path) in lines[0], lines
    assert not rrd.exists() and not rrd.with_name("out.rrd.partial").exists()
    if salvage_ok:
        with open_recording(path, salvage=True) as rec:
            list(rec.messages())


def _first_chunk_changed(path: Path, compression: str,
                         change: Callable[[bytearray, int, int], None]) -> Path:
    """A generated bag whose first chunk record (data from ``body`` to ``end``) is changed."""
    _gen_ros1_rosbags(path, compression)
    data = bytearray(path.read_bytes())
    _start, _op, body, end = next(r for r in ros1_records(bytes(data)) if r[1] == 5)
    change(data, body, end)
    path.write_bytes(bytes(data))
    return path


def _set_data_length(value: int) -> Callable[[bytearray, int, int], None]:
    def change(data: bytearray, body: int, _end: int) -> None:
        data[body - 4 : body] = struct.pack("<I", value)

    return change


def test_ros1_chunk_with_data_length_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    """rosbags raised AssertionError."""
    _bad(_first_chunk_changed(tmp_path / "z.bag", "none", _set_data_length(0)), capsys)


def test_ros1_header_bytes_flipped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A non-UTF-8 byte in a record header (UnicodeDecodeError), a field without '=' under
    salvage (ValueError), a connection without its 'type' field (KeyError)."""
    path = tmp_path / "h.bag"
    _gen_ros1_rosbags(path, "none")
    data = path.read_bytes()
    records = ros1_records(data)
    chunk = next(r for r in records if r[1] == 5)
    # A byte of the chunk header's field name 'compression' made non-ASCII.
    pos = data.index(b"compression=", chunk[0])
    flipped = bytearray(data)
    flipped[pos + 2] = 0xE9
    path.write_bytes(bytes(flipped))
    _bad(path, capsys)
    # '=' of a message record's 'conn' field inside the chunk (salvage must skip that record).
    op = data.index(b"op=\x02", chunk[2])
    pos = data.index(b"conn=", op - 24)
    flipped = bytearray(data)
    flipped[pos + 4] = ord("~")
    path.write_bytes(bytes(flipped))
    got, report = _salvaged(path)
    assert len(got) == 59 and report.skipped_records == 1  # type: ignore[attr-defined]
    # The index's connection record loses 'type' (its name flipped to 'typf').
    index_conn = next(r for r in records if r[1] == 7)
    pos = data.index(b"type=", index_conn[2])
    flipped = bytearray(data)
    flipped[pos + 3] = ord("f")
    path.write_bytes(bytes(flipped))
    _bad(path, capsys)


def test_flipped_lz4_checksum_during_view(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    """lz4 raised RuntimeError from view."""

    def flip(data: bytearray, _body: int, end: int) -> None:
        data[end - 2] ^= 0x10  # the frame's content checksum

    _bad(_first_chunk_changed(tmp_path / "l.bag", "lz4", flip), capsys)


def test_bag_claiming_message_compression_it_lacks(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """ZstdError from view."""
    bag = tmp_path / "bag"
    _gen_ros2(bag, "mcap", None)
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace("compression_mode: ''", "compression_mode: message")
    text = text.replace("compression_format: ''", "compression_format: zstd")
    meta.write_text(text)
    _bad(bag, capsys)
    with open_recording(bag, salvage=True) as rec:
        assert list(rec.messages()) == []
        (report,) = rec.salvage_reports
        assert report.skipped_records == 60


def test_mcap_header_schema_and_descriptor_flipped(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """UnicodeDecodeError (the header's profile), KeyError (a schema name), protobuf's
    DecodeError (a FileDescriptorSet)."""
    from fuzz_corpus import _gen_writer

    from replay.sources.writer import McapWriter

    path = tmp_path / "p.mcap"
    _gen_writer(path, McapWriter(path, profile="ros2"), ros1=False)
    bad = bytearray(path.read_bytes())
    assert bad[21:25] == b"ros2"
    bad[21:23] = b"\xff\xfe"  # the header's profile string
    path.write_bytes(bytes(bad))
    _bad(path, capsys)
    with open_recording(path, salvage=True) as rec:
        assert rec.message_count == 60
    path.unlink()
    _gen_protobuf(path)
    data = path.read_bytes()
    bad = bytearray(data)
    at = data.find(b"google.protobuf.Timestamp")
    while at >= 0:
        bad[at + 3] ^= 0x20
        at = data.find(b"google.protobuf.Timestamp", at + 1)
    path.write_bytes(bytes(bad))
    with open_recording(path) as rec, pytest.raises(RecordingError, match="schema"):
        list(rec.messages())  # a name the descriptor set lacks
    bad = bytearray(data)
    name = b"google/protobuf/timestamp.proto"
    at = data.find(name)
    while at >= 0:  # the summary's copy (the chunk's is compressed)
        bad[at - 1] = 0xFF  # the length of the file's name in the FileDescriptorSet
        at = data.find(name, at + 1)
    path.write_bytes(bytes(bad))
    _bad(path, capsys)


def test_file_of_only_the_mcap_magic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """StopIteration."""
    path = tmp_path / "m.mcap"
    path.write_bytes(b"\x89MCAP0\r\n")
    _bad(path, capsys)


@pytest.mark.parametrize("width", [4, 8])
def test_length_field_of_2_56_allocates_nothing(tmp_path: Path, width: int,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """MemoryError: a length field claiming 2^56 bytes (or 4 GiB) must not be allocated."""
    if width == 8:
        path = tmp_path / "big.mcap"
        _gen_json(path)
        data = bytearray(path.read_bytes())
        at = data.index(bytes([6]), 30)  # the first chunk record's opcode
        while struct.unpack_from("<B", data, at)[0] != 6:
            at += 1
        data[at + 1 : at + 9] = struct.pack("<Q", 2**56)
        path.write_bytes(bytes(data))
    else:
        path = _first_chunk_changed(tmp_path / "big.bag", "none", _set_data_length(2**32 - 1))
    tracemalloc.start()
    try:
        for salvage in (False, True):
            try:
                with open_recording(path, salvage=salvage) as rec:
                    list(rec.messages())
            except RecordingError:
                pass
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20
    _bad(path, capsys)


def test_sqlite_null_and_text_where_integers_belong(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """TypeError (NULL timestamps), ValueError (text ids); salvage skips those rows."""
    bag = tmp_path / "bag"
    _gen_ros2(bag, "sqlite3", None)
    db = next(bag.glob("*.db3"))
    con = sqlite3.connect(db)
    _loosen(con, "messages")
    con.execute("UPDATE messages SET timestamp = NULL WHERE id = 3")
    con.execute("UPDATE messages SET topic_id = 'one' WHERE id = 5")
    con.commit()
    con.close()
    line = one_error_line(capsys, str(db), "info", str(bag))
    assert "message row 3: timestamp is null" in line
    with open_recording(bag, salvage=True) as rec:
        assert sum(1 for _ in rec.messages()) == 58
        (report,) = rec.salvage_reports
        assert report.skipped_records == 2
    _bad(bag, capsys)


def test_metadata_yaml_wrong_type_and_garbled(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """TypeError (an integer where the path list belongs); a YAML error used to print 8
    lines."""
    bag = tmp_path / "bag"
    _gen_ros2(bag, "sqlite3", None)
    meta = bag / "metadata.yaml"
    meta.write_text("rosbag2_bagfile_information:\n  relative_file_paths: 7\n")
    line = one_error_line(capsys, str(meta), "info", str(bag))
    assert "relative_file_paths must be a list of file names, not an integer" in line
    meta.write_text("rosbag2_bagfile_information:\n  version: [1,\n  x: {\n")
    line = one_error_line(capsys, str(meta), "info", str(bag))
    assert "invalid metadata.yaml" in line and "line" in line
    meta.unlink()
    with open_recording(bag) as rec:
        assert rec.message_count == 60


def _denied(command: list[str]) -> subprocess.CompletedProcess[str] | None:
    """Run ``command`` where file permissions apply (as root: without its DAC capabilities);
    ``None`` where that cannot be arranged."""
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            return None
        command = [setpriv, "--bounding-set", "-dac_override,-dac_read_search", *command]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)


def test_unreadable_files(tmp_path: Path) -> None:
    """PermissionError from a file inside a bag directory; click's three-line usage text for
    an unreadable bare file."""
    bag = tmp_path / "bag"
    _gen_ros2(bag, "sqlite3", None)
    db = next(bag.glob("*.db3"))
    db.chmod(0)
    bare = tmp_path / "bare.mcap"
    _gen_json(bare)
    bare.chmod(0)
    code = ("import sys\nfrom replay import open_recording\nfrom replay.errors import "
            "RecordingError\ntry:\n    open_recording(sys.argv[1])\nexcept RecordingError as e:"
            "\n    print(e)\n")
    api = _denied([sys.executable, "-c", code, str(bag)])
    if api is None:
        pytest.skip("running as root without setpriv: permissions cannot be denied")
    assert "permission denied" in api.stdout and str(db) in api.stdout, api.stderr
    for target in (bag, bare):
        run = _denied([sys.executable, "-m", "replay.cli", "info", str(target)])
        assert run is not None
        lines = run.stderr.splitlines()
        assert run.returncode == 2 and len(lines) == 1, run.stderr
        assert str(target) in lines[0] or str(db) in lines[0]


def test_random_bytes_with_and_without_magic(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    import random

    rng = random.Random(16)
    for magic in (b"", b"#ROSBAG V2.0\n", b"\x89MCAP0\r\n", b"SQLite format 3\x00"):
        for n in (0, 1, 64, 4096):
            path = tmp_path / f"r{len(magic)}_{n}.bin"
            path.write_bytes(magic + rng.randbytes(n))
            with pytest.raises(FusionReplayError), open_recording(path) as rec:
                list(rec.messages())
            one_error_line(capsys, str(path), "info", str(path))
            # Salvage refuses it too, or finds nothing intact and says what it skipped.
            refusal = ""
            try:
                with open_recording(path, salvage=True) as rec:
                    assert list(rec.messages()) == []
                    assert all(r.damaged for r in rec.salvage_reports)
            except FusionReplayError as err:
                refusal = str(err)
            assert not refusal or str(path) in refusal


def test_flipped_opcodes_are_read_as_the_summary_says(tmp_path: Path, shared_dir: Path) -> None:
    """Found by ``make fuzz``: a flipped opcode turned the message index after a chunk into a
    message (salvage returned a message made of index entries) or into the end of the data
    (salvage stopped there), and a ROS1 chunk whose op field flipped was skipped with its
    messages. Where the index or summary says what a record is, and its content has that
    structure, it is read as that."""
    from fuzz_corpus import _gen_writer

    from replay.sources.writer import McapWriter

    src = shared_dir / "ros2" / "rosbag2_cdr_test_mcap" / "cdr_test_0.mcap"
    data = src.read_bytes()
    lay = mcap_layout(data)
    with open_recording(src) as rec:
        reference = [ident(r.channel.topic, r.log_time_ns, r.data) for r in rec.raw_messages()]
    first_index = 6705  # the message index record right after the only chunk
    assert data[first_index] == 7 and max(last for _, last in lay.messages) < first_index
    for bit in (1, 3):  # opcode 7 -> 5 (a message), 7 -> 15 (data end)
        bad = bytearray(data)
        bad[first_index] ^= 1 << bit
        path = tmp_path / "m.mcap"
        path.write_bytes(bytes(bad))
        got, report = _salvaged(path)
        assert got == reference, bit
        assert "the summary has 7" in report.reason  # type: ignore[attr-defined]
    # A chunk's opcode flipped (6 -> 2, a footer) in a file of several chunks.
    path = tmp_path / "c.mcap"
    _gen_writer(path, McapWriter(path, compression="lz4", chunk_size=1024), ros1=False)
    data = path.read_bytes()
    with open_recording(path) as rec:
        reference = [ident(r.channel.topic, r.log_time_ns, r.data) for r in rec.raw_messages()]
    chunks = [s for s, _n in mcap_layout(data).regions["crc"]]
    at = chunks[len(chunks) // 2] - 9 - 24  # the opcode of a chunk in the middle
    assert data[at] == 6
    bad = bytearray(data)
    bad[at] ^= 4
    path.write_bytes(bytes(bad))
    assert _salvaged(path)[0] == reference
    # ROS1: a chunk's op field flipped (5 -> 4, an index data record).
    bag = tmp_path / "b.bag"
    _gen_ros1_rosbags(bag, "bz2")
    data = bag.read_bytes()
    with open_recording(bag) as rec:
        reference = [ident(r.channel.topic, r.log_time_ns, r.data) for r in rec.raw_messages()]
    chunk = [r for r in ros1_records(data) if r[1] == 5][1]
    at = data.index(b"op=\x05", chunk[0]) + 3
    bad = bytearray(data)
    bad[at] ^= 1
    bag.write_bytes(bytes(bad))
    got, report = _salvaged(bag)
    assert got == reference
    assert "op field is damaged" in report.reason  # type: ignore[attr-defined]


def test_a_definition_that_lost_a_field_is_one_line_in_view(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Found by ``make fuzz``: a flipped byte in a stored message definition renamed a field of
    a standard type; the message decoded (same layout) and the viewer failed on it with an
    error that named no file. Now: one line naming the recording; with --salvage the message is
    skipped and counted."""
    bag = tmp_path / "d.bag"
    _gen_ros1_rosbags(bag, "none")
    data = bag.read_bytes()
    bad = bytearray(data)
    at = data.find(b"float32 range_max")
    while at >= 0:  # every copy (the chunk's connection record and the index's)
        bad[at + len("float32 range_m")] = ord("b")  # range_max -> range_mbx
        at = data.find(b"float32 range_max", at + 1)
    bag.write_bytes(bytes(bad))
    out = tmp_path / "v.rrd"
    line = one_error_line(capsys, str(bag), "view", "--rrd", str(out), str(bag))
    assert "/scan" in line and "range_max" in line
    assert not out.exists()
    rc, lines, _ = cli(capsys, "view", "--salvage", "--rrd", str(out), str(bag))
    assert rc == 0 and out.is_file()
    assert any("skipped 30 messages the viewer cannot show (damaged?): /scan" in ln
               for ln in lines), lines


def test_control_characters_in_a_message_stay_on_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Found by ``make fuzz``: sqlite quoted a damaged schema holding a file-separator
    character (U+001C), which ``splitlines`` and terminals break on: two stderr lines."""
    from fuzz_corpus import _apply_bytes

    from replay.errors import one_line

    assert one_line("a\x1cb\x0bc\u2028d\ne") == "a\\x1cb\\x0bc\\u2028d e"
    err = RecordingError("f.bag", "bad\x1ctoken\u2029here")
    assert len(str(err).splitlines()) == 1
    bag = tmp_path / "bag"
    _gen_ros2(bag, "sqlite3", "file")
    target = next(bag.glob("*.zstd"))
    target.write_bytes(_apply_bytes(target.read_bytes(),
                                    {"kind": "length", "at": 1573, "width": 4, "value": 0}))
    for args in (("info",), ("info", "--salvage")):
        rc, lines, _ = cli(capsys, *args, str(bag))
        assert rc in (0, 2) and (rc == 0 or len(lines) == 1), lines


@pytest.mark.parametrize("profile", ["ros1", "ros2"])
def test_a_header_without_stamp_decodes_without_a_stamp(
        tmp_path: Path, profile: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Found by ``make fuzz`` (30 min, twice: a flipped bit in a stored definition made the
    header's ``stamp`` a ``stamq``): ``info --salvage`` and ``view --salvage`` raised a raw
    AttributeError reading the header stamp. A header without ``stamp.sec/nanosec`` now gives
    its messages no header stamp (``stamp_ns`` is then the log time), and both finish."""
    from fuzz_corpus import _gen_writer

    from replay.sources.writer import McapWriter

    path = tmp_path / f"h_{profile}.mcap"
    _gen_writer(path, McapWriter(path, profile=profile, compression="none"),  # type: ignore[arg-type]
                ros1=profile == "ros1")
    data = path.read_bytes()
    field = b"time stamp" if profile == "ros1" else b"builtin_interfaces/Time stamp"
    assert field in data
    path.write_bytes(data.replace(field, field[:-1] + b"q"))
    rc, lines, out_text = cli(capsys, "info", "--salvage", str(path))
    assert rc == 0 and "/sonar" in out_text, lines
    with open_recording(path, salvage=True) as rec:
        msgs = list(rec.messages(topics=["/sonar"]))
        assert msgs and all(m.stamp_ns == m.log_time_ns for m in msgs)  # no header stamp
    out = tmp_path / "h.rrd"
    rc, lines, _ = cli(capsys, "view", "--salvage", "--rrd", str(out), str(path))
    assert rc == 0 and out.is_file(), lines
