"""The fuzz corpus: seed recordings, where their messages lie, mutations, and the worker pool.

Seeds are the shared recordings (``../shared/recordings``) and recordings generated here in
every format and compression: ROS1 bags (uncompressed, bz2, lz4), ROS2 bags (sqlite3, MCAP
storage, message- and file-compressed), bare MCAP (ros2 with zstd, lz4 and no chunk
compression, ros1, json, protobuf). For each seed a small independent parser (written for
intact files only, cross-checked against the reader) records where every message's bytes end
and where the structure lies (record headers, length fields, CRCs, chunk data, the index), so
mutations can aim at each part and the salvage oracle knows which messages lie intact before the
damage. Mutations are plain JSON specs, so a failing case can be written out and replayed.

:class:`Worker` runs cases in ``fuzz_worker.py`` (one process, an address-space limit, a
timeout per case, restarted after a hang or a crash).
"""

from __future__ import annotations

import bz2
import contextlib
import hashlib
import json
import os
import random
import select
import shutil
import sqlite3
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ODD_NAMES = ("-run #1", "50% done", "what?", "ünïcödé λ", "two  spaces", "a#b%c?d -e")
"""Names the inputs are given: a leading '-', '#', '%', '?', unicode, spaces."""

WORKER = Path(__file__).with_name("fuzz_worker.py")
Ident = tuple[str, int, str]


def ident(topic: str, log_ns: int, payload: bytes | memoryview) -> Ident:
    return (topic, int(log_ns), hashlib.sha1(bytes(payload)).hexdigest()[:12])


# -- layouts: where messages and structure lie in an intact file --------------------------------


@dataclass
class Layout:
    messages: list[tuple[Ident, int]] = field(default_factory=list)
    """Each message and the offset of the last byte it needs (its record's end, or its
    compressed chunk's end)."""
    regions: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    """(start, size) of: header, length, crc, data (chunk data), index (summary/index)."""

    def add(self, kind: str, start: int, size: int) -> None:
        if size > 0:
            self.regions.setdefault(kind, []).append((start, size))


def _ros1_fields(data: bytes, pos: int, stop: int) -> dict[str, bytes]:
    out = {}
    while pos < stop:
        (n,) = struct.unpack_from("<I", data, pos)
        key, _, value = data[pos + 4 : pos + 4 + n].partition(b"=")
        out[key.decode()] = value
        pos += 4 + n
    return out


def _ros1_records(data: bytes, pos: int, stop: int) -> Iterator[tuple[int, dict[str, bytes],
                                                                       int, int, int]]:
    while pos < stop:
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = _ros1_fields(data, pos + 4, pos + 4 + hlen)
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        body = pos + 8 + hlen
        yield pos, header, hlen, body, body + dlen
        pos = body + dlen


def ros1_layout(data: bytes) -> Layout:
    import lz4.frame

    lay = Layout()
    topics: dict[int, str] = {}
    for pos, header, hlen, body, end in _ros1_records(data, 13, len(data)):
        op = header["op"][0]
        lay.add("length", pos, 4)
        lay.add("header", pos + 4, hlen)
        lay.add("length", body - 4, 4)
        if op == 7:
            topics[struct.unpack("<I", header["conn"])[0]] = header["topic"].decode()
        if op in (4, 6, 7) and pos > 4200:
            lay.add("index", pos, end - pos)
        if op != 5:
            continue
        kind = header["compression"].decode()
        lay.add("data", body, end - body)
        raw = data[body:end]
        content = raw if kind == "none" else bz2.decompress(raw) if kind == "bz2" else \
            lz4.frame.decompress(raw)
        for ipos, ih, ihlen, ibody, iend in _ros1_records(content, 0, len(content)):
            iop = ih["op"][0]
            if kind == "none":
                lay.add("length", body + ipos, 4)
                lay.add("header", body + ipos + 4, ihlen)
            if iop == 7:
                topics[struct.unpack("<I", ih["conn"])[0]] = ih["topic"].decode()
            elif iop == 2:
                cid = struct.unpack("<I", ih["conn"])[0]
                sec, nsec = struct.unpack("<II", ih["time"])
                last = body + iend - 1 if kind == "none" else end - 1
                lay.messages.append((ident(topics[cid], sec * 10**9 + nsec,
                                           content[ibody:iend]), last))
    return lay


def _mcap_string(data: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, pos)
    return data[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


def mcap_layout(data: bytes, *, message_zstd: bool = False) -> Layout:
    import lz4.frame
    import zstandard

    lay = Layout()
    topics: dict[int, str] = {}

    def records(buf: bytes, pos: int, stop: int, base: int | None, chunk_end: int) -> None:
        while pos + 9 <= stop:
            op, length = struct.unpack_from("<BQ", buf, pos)
            s, e = pos + 9, pos + 9 + length
            if base is not None:
                lay.add("header", base + pos, 1)
                lay.add("length", base + pos + 1, 8)
            if op == 4:
                cid = struct.unpack_from("<H", buf, s)[0]
                topics[cid] = _mcap_string(buf, s + 4)[0]
            elif op == 5:
                cid, _seq, log_ns, _pub = struct.unpack_from("<HIQQ", buf, s)
                payload = buf[s + 22 : e]
                if message_zstd:
                    payload = zstandard.ZstdDecompressor().decompress(payload)
                last = base + e - 1 if base is not None else chunk_end
                lay.messages.append((ident(topics[cid], log_ns, payload), last))
            elif op == 6 and base == 0:
                _st, _en, _usize, _crc = struct.unpack_from("<QQQI", buf, s)
                lay.add("crc", s + 24, 4)
                kind, q = _mcap_string(buf, s + 28)
                (n,) = struct.unpack_from("<Q", buf, q)
                lay.add("data", q + 8, n)
                raw = buf[q + 8 : q + 8 + n]
                content = raw if kind == "" else zstandard.ZstdDecompressor().decompress(raw) \
                    if kind == "zstd" else lz4.frame.decompress(raw)
                records(content, 0, len(content), q + 8 if kind == "" else None, e - 1)
            elif op in (7, 8, 11, 15) and base == 0:
                lay.add("index", pos, e - pos)
            if op == 15 and base == 0:
                lay.add("index", e, len(buf) - e)
                return
            pos = e

    records(data, 8, len(data), 0, 0)
    return lay


# -- seeds ----------------------------------------------------------------------------------


@dataclass
class Seed:
    name: str
    root: Path
    """The input given to the reader: a file or a bag directory."""
    target: Path
    """The file mutations change (the root itself, or a storage file of the bag)."""
    fmt: str
    layout: Layout | None
    sequence: list[Ident]
    """Every message, in the order the reader returns them from the intact seed."""
    heavy: bool = False

    @property
    def is_bag(self) -> bool:
        return self.root.is_dir()


SHARED_SEEDS = (
    ("ros1/evo_tf_example.bag", False),
    ("indoor/ica_sonar_filter_test.bag", False),
    ("ros1/ros_numpy_test.bag", False),
    ("ros1/rosbagjs_example-lz4.bag", True),
    ("ros2/rosbag2_talker_sqlite3", False),
    ("ros2/evo_tf_example_ros2_sqlite3", False),
    ("ros2/rosbag2_cdr_test_mcap", False),
    ("mcap/keelson_test_protobuf.mcap", True),
)


def _scan(store: Any, i: int, *, ros1: bool) -> Any:
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=i * 1000)
    header = (t["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="laser") if ros1
              else t["std_msgs/msg/Header"](stamp=stamp, frame_id="laser"))
    return t["sensor_msgs/msg/LaserScan"](
        header=header, angle_min=-1.5, angle_max=1.5, angle_increment=0.05,
        time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=10.0,
        ranges=np.linspace(0.5, 5.0, 61, dtype=np.float32) + np.float32(i),
        intensities=np.zeros(0, np.float32),
    )


def _range(store: Any, i: int, *, ros1: bool) -> Any:
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=500)
    header = (t["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="sonar") if ros1
              else t["std_msgs/msg/Header"](stamp=stamp, frame_id="sonar"))
    return t["sensor_msgs/msg/Range"](header=header, radiation_type=0, field_of_view=0.5,
                                      min_range=0.05, max_range=2.0, range=0.1 + i / 100)


N_GEN = 30


def _gen_ros1_rosbags(path: Path, compression: str) -> None:
    from rosbags.rosbag1 import Writer

    from replay.sources.typestores import new_ros1_typestore

    store = new_ros1_typestore()
    writer = Writer(path)
    writer.chunk_threshold = 4096
    if compression != "none":
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    _fill_rosbags(writer, store, ros1=True)


def _fill_rosbags(writer: Any, store: Any, *, ros1: bool) -> None:
    """The generated seeds' messages through a rosbags writer (ROS1 or ROS2)."""
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    with writer:
        scan = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        sonar = writer.add_connection("/sonar", "sensor_msgs/msg/Range", typestore=store)
        for i in range(N_GEN):
            writer.write(scan, 10**9 + i * 10**8,
                         serialize(_scan(store, i, ros1=ros1), scan.msgtype))
            writer.write(sonar, 10**9 + i * 10**8 + 5,
                         serialize(_range(store, i, ros1=ros1), sonar.msgtype))


def _gen_writer(path: Path, writer: Any, ros1: bool) -> None:
    with writer:
        store = writer.typestore
        writer.add_topic("/scan", "sensor_msgs/msg/LaserScan")
        writer.add_topic("/sonar", "sensor_msgs/msg/Range", latched=True)
        for i in range(N_GEN):
            writer.write("/scan", 10**9 + i * 10**8, _scan(store, i, ros1=ros1))
            writer.write("/sonar", 10**9 + i * 10**8 + 5, _range(store, i, ros1=ros1))


def _gen_ros2(path: Path, storage: str, mode: str | None) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    from replay.sources.typestores import new_ros2_typestore

    store = new_ros2_typestore()
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    writer = Writer(path, version=8, storage_plugin=plugin)
    if mode is not None:
        writer.set_compression(getattr(CompressionMode, mode.upper()), CompressionFormat.ZSTD)
    _fill_rosbags(writer, store, ros1=False)


def _gen_json(path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    with path.open("wb") as f:
        writer = Writer(f, chunk_size=1024, compression=CompressionType.LZ4)
        writer.start(profile="", library="fuzz")
        schema = {"type": "object", "properties": {"value": {"type": "number"}}}
        sid = writer.register_schema(name="Sample", encoding="jsonschema",
                                     data=json.dumps(schema).encode())
        cid = writer.register_channel(topic="/json", schema_id=sid, message_encoding="json")
        for i in range(N_GEN):
            body = {"value": i, "header": {"stamp": {"sec": 1, "nanosec": i}}, "tags": [i]}
            writer.add_message(cid, log_time=10**9 + i, publish_time=0,
                               data=json.dumps(body).encode())
        writer.finish()


def _gen_protobuf(path: Path) -> None:
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    with path.open("wb") as f:
        writer = Writer(f, chunk_size=512)
        for i in range(N_GEN):
            writer.write_message("/stamp", Timestamp(seconds=i, nanos=i * 7), log_time=10**9 + i,
                                 publish_time=10**9 + i)
        writer.finish()


def _generate(root: Path) -> list[tuple[str, Path]]:
    from replay.sources.writer import McapWriter, Ros1BagWriter

    made = []
    for compression in ("none", "bz2", "lz4"):
        p = root / f"gen_ros1_{compression}.bag"
        _gen_ros1_rosbags(p, compression)
        made.append((p.stem, p))
    p = root / "gen_ros1_writer.bag"
    _gen_writer(p, Ros1BagWriter(p, compression="lz4"), ros1=True)
    made.append((p.stem, p))
    for compression in ("zstd", "lz4", "none"):
        p = root / f"gen_mcap_ros2_{compression}.mcap"
        _gen_writer(p, McapWriter(p, profile="ros2", compression=compression,  # type: ignore[arg-type]
                                  chunk_size=2048), ros1=False)
        made.append((p.stem, p))
    p = root / "gen_mcap_ros1.mcap"
    _gen_writer(p, McapWriter(p, profile="ros1", chunk_size=2048), ros1=True)
    made.append((p.stem, p))
    for name, gen in (("gen_mcap_json", _gen_json), ("gen_mcap_protobuf", _gen_protobuf)):
        p = root / f"{name}.mcap"
        gen(p)
        made.append((name, p))
    for storage, mode in (("sqlite3", None), ("mcap", None), ("mcap", "message"),
                          ("sqlite3", "file")):
        p = root / f"gen_ros2_{storage}_{mode or 'plain'}"
        _gen_ros2(p, storage, mode)
        made.append((p.name, p))
    return made


def _target(root: Path) -> Path:
    if root.is_file():
        return root
    files = sorted(p for p in root.iterdir() if p.name != "metadata.yaml")
    return files[0]


def _layout_of(seed_root: Path, target: Path) -> Layout | None:
    data = target.read_bytes()
    if data.startswith(b"#ROSBAG V2.0"):
        return ros1_layout(data)
    if data.startswith(b"\x89MCAP0\r\n"):
        message_zstd = False
        meta = seed_root / "metadata.yaml" if seed_root.is_dir() else None
        if meta is not None and meta.is_file():
            message_zstd = "compression_mode: message" in meta.read_text()
        return mcap_layout(data, message_zstd=message_zstd)
    return None


def build_corpus(work: Path, shared: Path | None) -> list[Seed]:
    """Seeds under ``work/seeds`` (generated ones, and copies of the shared recordings)."""
    from replay import open_recording

    root = work / "seeds"
    root.mkdir(parents=True)
    items: list[tuple[str, Path, bool]] = [(n, p, False) for n, p in _generate(root)]
    for rel, heavy in SHARED_SEEDS if shared is not None else ():
        src = shared / rel
        dst = root / ("shared_" + src.name)
        if src.is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copyfile(src, dst)
        items.append((dst.name, dst, heavy))
    seeds = []
    for name, path, heavy in items:
        for p in [path, *path.rglob("*")] if path.is_dir() else [path]:
            p.chmod(0o755 if p.is_dir() else 0o644)
        target = _target(path)
        with open_recording(path) as rec:
            sequence = [ident(r.channel.topic, r.log_time_ns, r.data) for r in rec.raw_messages()]
        layout = _layout_of(path, target)
        if layout is not None and sorted(i for i, _ in layout.messages) != sorted(sequence):
            raise AssertionError(f"{name}: the layout parser and the reader disagree")
        fmt = target.read_bytes()[:8]
        seeds.append(Seed(name, path, target, fmt.decode("latin-1"), layout, sequence, heavy))
    return seeds


# -- mutations --------------------------------------------------------------------------------


def draw_mutation(rng: random.Random, seed: Seed, *, unreadable: bool = True) -> dict[str, Any]:
    """A mutation spec for ``seed`` (JSON-able; :func:`materialize` makes it)."""
    size = seed.target.stat().st_size
    lay = seed.layout
    kinds = ["truncate"] * 5 + ["flip"] * 5 + ["length"] * 2 + ["insert", "delete", "random"]
    if seed.is_bag:
        kinds += ["meta"] * 2 + ["unreadable"]
        if seed.target.suffix == ".db3":
            kinds += ["sqlite"] * 3
    elif rng.random() < 0.3:
        kinds.append("unreadable")
    if not unreadable:
        kinds = [k for k in kinds if k != "unreadable"]
    kind = rng.choice(kinds)
    if kind == "truncate":
        return {"kind": "truncate", "at": rng.randrange(0, size)}
    if kind in ("flip", "insert", "delete"):
        at = rng.randrange(0, size)
        if lay is not None and lay.regions and rng.random() < 0.8:
            region = rng.choice(sorted(lay.regions))
            start, n = rng.choice(lay.regions[region])
            at = start + rng.randrange(n)
        if kind == "flip":
            return {"kind": "flip", "at": at, "bit": rng.randrange(8)}
        if kind == "insert":
            return {"kind": "insert", "at": at, "bytes": rng.randbytes(rng.randint(1, 16)).hex()}
        return {"kind": "delete", "at": at, "n": rng.randint(1, 64)}
    if kind == "length":
        spots = (lay.regions.get("length", []) if lay is not None else [])
        start, width = rng.choice(spots) if spots else (rng.randrange(max(size - 8, 1)), 4)
        value = rng.choice([0, 2**32 - 1, 2**31, 2**56, size, size * 2])
        width = 8 if width == 8 else 4
        return {"kind": "length", "at": start, "width": width,
                "value": value % (2 ** (8 * width))}
    if kind == "random":
        n = rng.choice([0, 1, 7, 8, 64, 4096])
        magic = rng.choice(["", "", "#ROSBAG V2.0\n", "\x89MCAP0\r\n", "SQLite format 3\x00"])
        return {"kind": "random", "n": n, "magic": magic, "seed": rng.randrange(2**32)}
    if kind == "unreadable":
        return {"kind": "unreadable"}
    if kind == "meta":
        return {"kind": "meta", "how": rng.choice(["remove", "garble", "types", "missing_file",
                                                    "empty"])}
    return {"kind": "sqlite", "how": rng.choice(["null_stamp", "text_id", "null_data",
                                                  "text_stamp", "bad_topic", "drop_topics"])}


def damage_offset(spec: dict[str, Any]) -> int | None:
    """The first byte of the target a file mutation changes (``None``: the whole file, or the
    mutation is not of the target's bytes)."""
    if spec["kind"] in ("truncate", "flip", "insert", "delete", "length"):
        return int(spec["at"])
    return None


def _apply_bytes(data: bytes, spec: dict[str, Any]) -> bytes:
    kind = spec["kind"]
    at = spec.get("at", 0)
    if kind == "truncate":
        return data[:at]
    if kind == "flip":
        out = bytearray(data)
        out[at] ^= 1 << spec["bit"]
        return bytes(out)
    if kind == "insert":
        return data[:at] + bytes.fromhex(spec["bytes"]) + data[at:]
    if kind == "delete":
        return data[:at] + data[at + spec["n"] :]
    if kind == "length":
        out = bytearray(data)
        raw = spec["value"].to_bytes(spec["width"], "little")
        out[at : at + spec["width"]] = raw[: max(0, len(out) - at)]
        return bytes(out)
    if kind == "random":
        body = random.Random(spec["seed"]).randbytes(spec["n"])
        return spec["magic"].encode("latin-1") + body
    raise ValueError(kind)


def _apply_meta(bag: Path, how: str) -> None:
    meta = bag / "metadata.yaml"
    if how == "remove":
        meta.unlink(missing_ok=True)
    elif how == "garble":
        text = meta.read_text() if meta.exists() else ""
        meta.write_text(text[: len(text) // 2] + "\n  - : [unclosed {\n\t:bad")
    elif how == "types":
        meta.write_text("rosbag2_bagfile_information:\n  version: 8\n  relative_file_paths: 7\n"
                        "  compression_mode: [1]\n")
    elif how == "missing_file":
        meta.write_text("rosbag2_bagfile_information:\n  relative_file_paths: [nope.db3]\n")
    elif how == "empty":
        meta.write_text("")


_FIRST, _LAST = "(SELECT MIN(id) FROM messages)", "(SELECT MAX(id) FROM messages)"
_SQL = {
    "null_stamp": f"UPDATE messages SET timestamp = NULL WHERE id = {_FIRST} + 1",
    "text_id": f"UPDATE messages SET topic_id = 'one' WHERE id = {_FIRST}",
    "null_data": f"UPDATE messages SET data = NULL WHERE id = {_LAST}",
    "text_stamp": f"UPDATE messages SET timestamp = 'noon' WHERE id = {_LAST}",
    "bad_topic": "UPDATE topics SET name = NULL WHERE id = (SELECT MIN(id) FROM topics)",
    "drop_topics": "DROP TABLE topics",
}


def _loosen(con: sqlite3.Connection, table: str) -> None:
    """Recreate ``table`` without its types and NOT NULL constraints (as a damaged or
    hand-edited storage may be), keeping its rows."""
    cols = [r[1] for r in con.execute(f"PRAGMA table_info({table})")]
    rest = ", ".join(c for c in cols if c != "id")
    con.execute(f"ALTER TABLE {table} RENAME TO {table}_old")
    con.execute(f"CREATE TABLE {table} (id INTEGER PRIMARY KEY, {rest})")
    con.execute(f"INSERT INTO {table} SELECT {', '.join(cols)} FROM {table}_old")
    con.execute(f"DROP TABLE {table}_old")


def _apply_sqlite(db: Path, how: str) -> None:
    con = sqlite3.connect(db)
    try:
        if how != "drop_topics":
            _loosen(con, "topics" if how == "bad_topic" else "messages")
        con.execute(_SQL[how])
        con.commit()
    finally:
        con.close()


def materialize(seed: Seed, spec: dict[str, Any], case_dir: Path, odd: str) -> tuple[Path, str]:
    """Copy the seed under ``case_dir`` with an odd name and apply the mutation; returns the
    folder to run in and the (relative) path to give the reader."""
    cwd = case_dir / "in"
    cwd.mkdir(parents=True)
    if seed.is_bag:
        name = odd
        shutil.copytree(seed.root, cwd / name)
        target = cwd / name / seed.target.name
    else:
        name = odd + seed.root.suffix
        shutil.copyfile(seed.root, cwd / name)
        target = cwd / name
    kind = spec["kind"]
    if kind == "meta":
        _apply_meta(cwd / name, spec["how"])
    elif kind == "sqlite":
        _apply_sqlite(target, spec["how"])
        for extra in target.parent.glob(target.name + "-*"):
            extra.unlink()
    elif kind == "unreadable":
        target.chmod(0)
    else:
        target.write_bytes(_apply_bytes(target.read_bytes(), spec))
    for p in [cwd, *cwd.rglob("*")]:
        if p.is_dir():
            p.chmod(0o755)
    return cwd, name


def expected(seed: Seed, spec: dict[str, Any]) -> tuple[list[Ident], list[Ident] | None]:
    """The messages salvage must return (intact before the damage), and the full sequence
    when every message is intact (then all of it, in order)."""
    at = damage_offset(spec)
    if seed.layout is None or at is None:
        return [], None
    required = [i for i, last in seed.layout.messages if last < at]
    full = seed.sequence if len(required) == len(seed.layout.messages) else None
    return required, full


# -- cases ----------------------------------------------------------------------------------

ACTIONS = ("api", "salvage", "info", "info_salvage", "info_json")


@dataclass
class Case:
    id: int
    seed: Seed
    spec: dict[str, Any]
    odd: str
    view: bool

    def describe(self) -> str:
        return f"#{self.id} {self.seed.name} {json.dumps(self.spec)} as {self.odd!r}"


def draw_cases(seeds: list[Seed], n: int, rng: random.Random, *, view_every: int = 8,
               unreadable: bool = True) -> list[Case]:
    """``n`` cases over the seeds (heavy seeds drawn a quarter as often)."""
    weights = [0.25 if s.heavy else 1.0 for s in seeds]
    cases = []
    for i in range(n):
        seed = rng.choices(seeds, weights)[0]
        spec = draw_mutation(rng, seed, unreadable=unreadable)
        cases.append(Case(i, seed, spec, rng.choice(ODD_NAMES),
                          view=not seed.heavy and i % view_every == 0))
    return cases


# -- the worker ---------------------------------------------------------------------------------


class Worker:
    """``fuzz_worker.py`` in a subprocess: a timeout per case, restarted after a hang or crash."""

    def __init__(self, work: Path, *, timeout_s: float, memory_mb: int = 2048) -> None:
        self.work = work
        self.timeout_s = timeout_s
        self.memory_mb = memory_mb
        self.limit = 0
        self.denies_reads = False
        self._proc: subprocess.Popen[str] | None = None

    def _start(self) -> None:
        tmp = self.work / "tmp"
        tmp.mkdir(exist_ok=True)
        env = {**os.environ, "TMPDIR": str(tmp), "FUZZ_MEMORY_MB": str(self.memory_mb),
               "FUZZ_WARM": str(self.work / "seeds"), "PYTHONDONTWRITEBYTECODE": "1",
               "MALLOC_ARENA_MAX": "2"}
        command = [sys.executable, str(WORKER)]
        setpriv = shutil.which("setpriv")
        if os.geteuid() == 0 and setpriv is not None:
            # Root reads any file; without these capabilities permissions apply to it too.
            command = [setpriv, "--bounding-set", "-dac_override,-dac_read_search", *command]
        self._proc = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
            cwd=self.work,
        )
        line = self._read(120.0)
        if line is None:
            raise RuntimeError("the fuzz worker did not start")
        ready = json.loads(line)
        self.limit = int(ready["limit"])
        self.denies_reads = bool(ready["denies_reads"])

    def start(self) -> Worker:
        """Start the worker now (to learn whether it can be denied reads)."""
        if self._proc is None:
            self._start()
        return self

    def _read(self, timeout_s: float) -> str | None:
        assert self._proc is not None and self._proc.stdout is not None
        ready, _, _ = select.select([self._proc.stdout], [], [], timeout_s)
        if not ready:
            return None
        line = self._proc.stdout.readline()
        return line or None

    def run(self, case: dict[str, Any]) -> dict[str, Any]:
        if self._proc is None or self._proc.poll() is not None:
            self._start()
        assert self._proc is not None and self._proc.stdin is not None
        started = time.monotonic()
        try:
            self._proc.stdin.write(json.dumps(case) + "\n")
            self._proc.stdin.flush()
        except BrokenPipeError:
            pass
        line = self._read(self.timeout_s)
        if line is None:
            code = self._proc.poll()
            self.close()
            what = (f"hang: no answer within {self.timeout_s:.0f} s" if code is None
                    else f"crash: the worker exited with {code}")
            return {"id": case["id"], "failures": [what], "stats": {},
                    "wall_s": time.monotonic() - started}
        result: dict[str, Any] = json.loads(line)
        result["wall_s"] = time.monotonic() - started
        # rerun-sdk 0.41 keeps ~4 MB of address space per recording stream after it closes;
        # a fresh worker before that eats into the headroom the limit leaves.
        if result["stats"].get("vm_mb", 0) << 20 > self.limit - (self.memory_mb << 20) // 2:
            self.close()
        return result

    def close(self) -> None:
        if self._proc is not None:
            with contextlib.suppress(ProcessLookupError):
                self._proc.kill()
            self._proc.wait()
            for stream in (self._proc.stdin, self._proc.stdout):
                if stream is not None:
                    with contextlib.suppress(OSError):
                        stream.close()
            self._proc = None

    def __enter__(self) -> Worker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_case(worker: Worker, case: Case, root: Path, *, keep_failed: bool = False
             ) -> dict[str, Any]:
    """Materialise ``case`` under ``root`` and run it; the worker's result (with ``kept``, the
    case's folder, when it failed and ``keep_failed``)."""
    case_dir = root / f"case{case.id:06d}"
    if case_dir.exists():
        shutil.rmtree(case_dir)
    cwd, name = materialize(case.seed, case.spec, case_dir, case.odd)
    out = case_dir / "out"
    out.mkdir()
    required, full = expected(case.seed, case.spec)
    actions = [*ACTIONS, "view"] if case.view else list(ACTIONS)
    result = worker.run({"id": case.id, "cwd": str(cwd), "path": name, "out": str(out),
                         "actions": actions, "required": required, "full": full})
    if keep_failed and result["failures"]:
        result["kept"] = str(case_dir)
    else:
        shutil.rmtree(case_dir, ignore_errors=True)
    return result


def fuzz_workdir() -> Path:
    """A work folder the unprivileged worker can read (pytest's tmp folders are private)."""
    import tempfile

    work = Path(tempfile.mkdtemp(prefix="fusion-replay-fuzz-"))
    work.chmod(0o755)
    return work


def summarize(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts for the report: cases, clean errors, salvage recovery."""
    stats = [r["stats"] for r in results]
    required = sum(s.get("required", 0) for s in stats)
    recovered = sum(s.get("recovered", 0) for s in stats)
    cli = [v for s in stats for k, v in s.items() if k.startswith(("info", "view"))]
    return {
        "cases": len(results),
        "failed": sum(1 for r in results if r["failures"]),
        "api_errors": sum(1 for s in stats if s.get("api") == "error"),
        "api_ok": sum(1 for s in stats if s.get("api") == "ok"),
        "salvage_errors": sum(1 for s in stats if s.get("salvage") == "error"),
        "cli_runs": len(cli),
        "cli_exit_2": sum(1 for v in cli if v == 2),
        "intact_required": required,
        "intact_recovered": recovered,
        "recovery_ratio": recovered / required if required else 1.0,
        "max_wall_s": max((r.get("wall_s", 0.0) for r in results), default=0.0),
        "max_case_peak_rss_mb": max((s.get("peak_rss_mb", 0) for s in stats), default=0),
    }
