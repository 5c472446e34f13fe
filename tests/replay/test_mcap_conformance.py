"""The official MCAP conformance suite (``../shared/recordings/mcap-conformance``, 416 files):
every message (channel, schema, log/publish time, sequence, bytes), channel, attachment and
metadata record each file holds, read through ``open_recording`` and through the CLI, equals
what the suite's JSON beside the file lists.

The JSON lists the records in file order; the reader yields messages in log-time order (equal
times in file order), so the expected messages are sorted stably by log time. Files whose summary
breaks the spec (a chunk index without the channels or schemas repeated in the summary) are read
front to back with exactly one warning naming the file; every other file without one.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from replay.cli import main
from replay.errors import RecordingWarning
from replay.sources import open_recording
from replay.sources.mcap_backend import McapBackend

SUITE_FILES = 416


@dataclass(frozen=True, slots=True, kw_only=True)
class Expected:
    channels: list[tuple[Any, ...]]
    messages: list[tuple[Any, ...]]
    attachments: list[tuple[Any, ...]]
    metadata: list[tuple[Any, ...]]
    falls_back: bool
    """The summary lacks a channel or schema its chunk index needs (the spec's MUST)."""


def _bytes(values: list[str]) -> bytes:
    return bytes(int(v) for v in values)


def expected(path: Path) -> Expected:
    """What the suite's JSON says ``path`` holds."""
    doc = json.loads(path.with_suffix(".json").read_text())
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, dict[str, Any]] = {}
    summary_channels: set[int] = set()
    summary_schemas: set[int] = set()
    messages: list[tuple[Any, ...]] = []
    attachments: list[tuple[Any, ...]] = []
    metadata: list[tuple[Any, ...]] = []
    raw_messages: list[dict[str, Any]] = []
    in_summary = False
    for record in doc["records"]:
        kind, fields = record["type"], dict(record["fields"])
        if kind == "DataEnd":
            in_summary = True
        elif kind == "Schema":
            schemas[int(fields["id"])] = (fields["name"], fields["encoding"],
                                          _bytes(fields["data"]))
            if in_summary:
                summary_schemas.add(int(fields["id"]))
        elif kind == "Channel":
            channels[int(fields["id"])] = fields
            if in_summary:
                summary_channels.add(int(fields["id"]))
        elif kind == "Message":
            raw_messages.append(fields)
        elif kind == "Attachment":
            attachments.append((fields["name"], fields["media_type"], int(fields["log_time"]),
                                int(fields["create_time"]), _bytes(fields["data"])))
        elif kind == "Metadata":
            metadata.append((fields["name"], fields["metadata"]))

    def channel_key(cid: int) -> tuple[Any, ...]:
        ch = channels[cid]
        name, encoding, data = schemas.get(int(ch["schema_id"]), ("", "", b""))
        return (ch["topic"], ch["message_encoding"], ch["metadata"], name, encoding, data)

    for fields in sorted(raw_messages, key=lambda f: int(f["log_time"])):  # stable
        messages.append((*channel_key(int(fields["channel_id"])), int(fields["log_time"]),
                         int(fields["publish_time"]), int(fields["sequence"]),
                         _bytes(fields["data"])))
    features = set(doc["meta"]["variant"]["features"])
    used_schemas = {int(c["schema_id"]) for c in channels.values()} - {0}
    falls_back = "chx" in features and bool(raw_messages) and (
        not set(channels) <= summary_channels or not used_schemas <= summary_schemas)
    return Expected(channels=sorted(channel_key(cid) for cid in channels), messages=messages,
                    attachments=attachments, metadata=metadata, falls_back=falls_back)


def _suite(shared_dir: Path) -> list[Path]:
    files = sorted((shared_dir / "mcap-conformance").glob("*/*.mcap"))
    if len(files) != SUITE_FILES:
        pytest.fail(f"{shared_dir / 'mcap-conformance'} holds {len(files)} .mcap files, not "
                    f"{SUITE_FILES}")
    return files


def _read(path: Path) -> tuple[Expected, list[str]]:
    """What ``open_recording`` reads from ``path``, in the shape of :func:`expected`, and the
    warnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with open_recording(path) as rec:
            channels = sorted(
                (c.topic, c.encoding, dict(c.metadata), c.msgtype, c.schema_encoding, c.schema)
                for c in rec.channels
            )
            messages = [
                (r.channel.topic, r.channel.encoding, dict(r.channel.metadata), r.channel.msgtype,
                 r.channel.schema_encoding, r.channel.schema, r.log_time_ns, r.publish_time_ns,
                 r.sequence, bytes(r.data))
                for r in rec.raw_messages()
            ]
            counted = rec.message_count
            attachments = [(a.name, a.media_type, a.log_time_ns, a.create_time_ns, a.data)
                           for a in rec.attachments]
            metadata = [(m.name, dict(m.metadata)) for m in rec.metadata]
    if counted != len(messages):
        pytest.fail(f"{path.name}: counts {counted} messages, reads {len(messages)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        backend = McapBackend(path)
    try:  # the backend itself, as the recording uses it
        direct = [(c.topic, log_ns, pub_ns, seq, bytes(data))
                  for c, log_ns, data, pub_ns, seq in backend.raw_messages(None, None, None)]
        if direct != [(m[0], *m[6:]) for m in messages] or (
                len(backend.attachments()), len(backend.metadata())) != (
                len(attachments), len(metadata)):
            pytest.fail(f"{path.name}: the backend reads otherwise than the recording")
    finally:
        backend.close()
    said = [str(w.message) for w in caught if issubclass(w.category, RecordingWarning)]
    return Expected(channels=channels, messages=messages, attachments=attachments,
                    metadata=metadata, falls_back=bool(said)), said


def _cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings():
        warnings.simplefilter("always")
        code = main(list(args))
    return code, out.getvalue(), err.getvalue()


@pytest.mark.shared
def test_every_file_reads_as_its_json_says(shared_dir: Path) -> None:
    files = _suite(shared_dir)
    wrong: list[str] = []
    fell_back = 0
    for path in files:
        want = expected(path)
        got, said = _read(path)
        for name in ("channels", "messages", "attachments", "metadata"):
            if getattr(got, name) != getattr(want, name):
                wrong.append(f"{path.name}: {name} {getattr(got, name)!r} != "
                             f"{getattr(want, name)!r}")
        if len(said) > 1 or got.falls_back != want.falls_back:
            wrong.append(f"{path.name}: warnings {said} (expected "
                         f"{'one' if want.falls_back else 'none'})")
        elif said and path.name not in said[0]:
            wrong.append(f"{path.name}: the warning does not name the file: {said[0]}")
        fell_back += want.falls_back
    exact = len(files) - len({w.split(":")[0] for w in wrong})
    print(f"MCAP conformance: {exact}/{len(files)} exact, {fell_back} read front to back")
    assert not wrong, f"{len(wrong)} differences, first: {wrong[:3]}"
    assert exact == SUITE_FILES


@pytest.mark.shared
def test_the_cli_prints_every_record(shared_dir: Path) -> None:
    """``echo --raw --json`` prints every message with its publish time and sequence, ``info
    --json`` the attachments and metadata; a file that holds messages never prints nothing."""
    wrong: list[str] = []
    for path in _suite(shared_dir):
        want = expected(path)
        code, out, err = _cli("echo", "--raw", "--json", str(path))
        lines = [json.loads(line) for line in out.splitlines()]
        got = [(d["topic"], d["encoding"], d["log_time_ns"], d["publish_time_ns"],
                d["sequence"], base64.b64decode(d["data_base64"])) for d in lines]
        wanted = [(m[0], m[1], *m[6:]) for m in want.messages]
        if code != 0 or got != wanted:
            wrong.append(f"{path.name}: echo exit {code}, {got!r} != {wanted!r} ({err.strip()})")
        warned = [line for line in err.splitlines() if "warning" in line]
        if len(warned) != want.falls_back:
            wrong.append(f"{path.name}: echo warned {warned}")
        if not (want.attachments or want.metadata or want.falls_back):
            continue
        code, out, err = _cli("info", "--json", str(path))
        doc = json.loads(out) if code == 0 else {}
        attachments = [(a["name"], a["media_type"], a["log_time_ns"], a["create_time_ns"],
                        a["size_bytes"]) for a in doc.get("attachments", [])]
        metadata = [(m["name"], m["entries"]) for m in doc.get("metadata", [])]
        if attachments != [(*a[:4], len(a[4])) for a in want.attachments] or (
                metadata != want.metadata) or doc.get("message_count") != len(want.messages):
            wrong.append(f"{path.name}: info exit {code}: {attachments} {metadata} ({err})")
    assert not wrong, f"{len(wrong)} differences, first: {wrong[:3]}"


@pytest.mark.shared
def test_unknown_encodings_refuse_decoding_in_one_line(shared_dir: Path) -> None:
    """``echo`` (decoding) refuses the suite's ``a`` encoding in one line naming the topic and
    the encoding; ``info`` and ``echo --raw`` read it."""
    path = shared_dir / "mcap-conformance" / "OneMessage" / "OneMessage.mcap"
    code, out, err = _cli("echo", str(path))
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert "topic example" in err and "'a'" in err and "--raw" in err
    code, out, _ = _cli("echo", "--raw", str(path))
    assert code == 0
    assert "3 bytes: 01 02 03" in out and "publish 0.000000001" in out and "sequence 10" in out
    code, out, _ = _cli("info", str(path))
    assert code == 0
    assert "example" in out and "[a]" in out


@pytest.mark.shared
@pytest.mark.parametrize("name", [
    "OneMessage/OneMessage.mcap",
    "TenMessages/TenMessages-ch-chx-mx-pad-rch-st-sum.mcap",  # read front to back
    "OneSchemalessMessage/OneSchemalessMessage-ch-chx-mx-pad-rch-st-sum.mcap",
    "OneAttachment/OneAttachment-ax-pad-st-sum.mcap",
    "OneMetadata/OneMetadata-mdx-pad-st-sum.mcap",
])
@pytest.mark.parametrize("command", ["convert", "filter"])
def test_convert_and_filter_keep_every_record(shared_dir: Path, tmp_path: Path, name: str,
                                             command: str) -> None:
    """The MCAP written by ``convert mcap`` / ``filter`` holds the same messages (publish time
    and sequence too), channel metadata, attachments and metadata records."""
    path = shared_dir / "mcap-conformance" / name
    out = tmp_path / "out.mcap"
    args = ["convert", "mcap", str(path)] if command == "convert" else ["filter", str(path)]
    code, _out, err = _cli(*args, "--out", str(out))
    assert code == 0, err
    want = expected(path)
    got, said = _read(out)
    assert not said  # the copy's summary is whole
    for field in ("channels", "messages", "attachments", "metadata"):
        assert getattr(got, field) == getattr(want, field), field
    if want.attachments or want.metadata:
        n, m = len(want.attachments), len(want.metadata)
        assert f"kept {n} attachment{'s' * (n != 1)} and {m} metadata record" in err


@pytest.mark.shared
def test_view_logs_an_unknown_encoding_as_text(shared_dir: Path, tmp_path: Path) -> None:
    path = shared_dir / "mcap-conformance" / "OneMessage" / "OneMessage.mcap"
    code, _out, err = _cli("view", str(path), "--rrd", str(tmp_path / "v.rrd"))
    assert code == 0, err
    assert "logged 1 messages of 1 topics" in err
    assert (tmp_path / "v.rrd").stat().st_size > 0


def test_decoded_messages_carry_publish_time_and_sequence(tmp_path: Path) -> None:
    """A decodable (JSON) MCAP written with publish times, sequences, channel metadata, an
    attachment and a metadata record: the API and ``echo --json`` / ``info --json`` give them."""
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        sid = writer.register_schema(name="Point", encoding="jsonschema", data=b"{}")
        cid = writer.register_channel(topic="/p", message_encoding="json", schema_id=sid,
                                      metadata={"qos": "reliable"})
        for i in range(3):
            writer.add_message(channel_id=cid, log_time=100 + i, publish_time=50 + i,
                               sequence=7 + i, data=json.dumps({"x": i}).encode())
        writer.add_attachment(create_time=1, log_time=2, name="calib.yaml",
                              media_type="text/yaml", data=b"k: v\n")
        writer.add_metadata(name="run", data={"robot": "r1", "site": "lab"})
        writer.finish()  # type: ignore[no-untyped-call]
    with open_recording(path) as rec:
        msgs = list(rec.messages())
        assert [(m.log_time_ns, m.publish_time_ns, m.sequence, m.data.x) for m in msgs] == [
            (100, 50, 7, 0), (101, 51, 8, 1), (102, 52, 9, 2)]
        (channel,) = rec.channels
        assert dict(channel.metadata) == {"qos": "reliable"}
        (attachment,) = rec.attachments
        assert (attachment.name, attachment.media_type, attachment.log_time_ns,
                attachment.create_time_ns, attachment.data) == (
            "calib.yaml", "text/yaml", 2, 1, b"k: v\n")
        (meta,) = rec.metadata
        assert (meta.name, dict(meta.metadata)) == ("run", {"robot": "r1", "site": "lab"})
    code, out, _ = _cli("echo", "--json", str(path))
    docs = [json.loads(line) for line in out.splitlines()]
    assert code == 0
    assert [(d["publish_time_ns"], d["sequence"], d["data"]["x"]) for d in docs] == [
        (50, 7, 0), (51, 8, 1), (52, 9, 2)]
    code, out, _ = _cli("info", str(path))
    assert code == 0
    assert "calib.yaml  5 B  text/yaml" in out and "run  2 entries (robot, site)" in out


@pytest.mark.shared
def test_a_bag_output_says_what_it_leaves_out(shared_dir: Path, tmp_path: Path) -> None:
    path = shared_dir / "mcap-conformance" / "OneAttachment" / "OneAttachment.mcap"
    code, _out, err = _cli("convert", "bag", str(path), "--out", str(tmp_path / "o.bag"))
    assert code == 0
    (line,) = [line for line in err.splitlines() if "warning" in line]
    assert "cannot hold attachments" in line and "1 attachment(s)" in line


def test_undecoded_payloads_show_as_text_or_hex() -> None:
    from replay.sources import Undecoded

    assert Undecoded(encoding="text", data=b"ok\nthen").text == "ok\nthen"
    assert Undecoded(encoding="a", data=b"\x01\x02\x03").text == "01 02 03"
    assert Undecoded(encoding="a", data=b"\xff").text == "ff"
