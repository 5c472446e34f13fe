"""Decode throughput of ``open_recording(...).messages()`` against rosbags, and peak memory.

One run, same generated recordings (ROS2 bags with MCAP storage, written by rosbags):
  * 20,000 LaserScans of 360 beams;
  * 2,000 PointCloud2 of 30,000 points (x, y, z, intensity float32);
and, for memory, a LaserScan recording ten times longer, read in a fresh process each.

    .venv/bin/python benchmarks/decode.py [--scans 20000] [--clouds 2000] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import PEAK_SNIPPET, best_of, child_peak_rss_mib, table


def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def write_scans(path: Path, n: int) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _store()
    t = store.types
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.12, 3.5, 360).astype(np.float32)
    intens = rng.uniform(0, 100, 360).astype(np.float32)
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        for i in range(n):
            stamp_ns = 1_700_000_000_000_000_000 + i * 200_000_000
            msg = t["sensor_msgs/msg/LaserScan"](
                header=t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](
                        sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9
                    ),
                    frame_id="base_scan",
                ),
                angle_min=0.0, angle_max=6.2657, angle_increment=0.0174533,
                time_increment=0.0, scan_time=0.2, range_min=0.12, range_max=3.5,
                ranges=np.roll(ranges, i), intensities=intens,
            )
            writer.write(conn, stamp_ns + 1_000_000, store.serialize_cdr(msg, conn.msgtype))


def write_clouds(path: Path, n: int, points: int) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _store()
    t = store.types
    rng = np.random.default_rng(1)
    data = rng.standard_normal((points, 4)).astype(np.float32).view(np.uint8).reshape(-1)
    fields = [
        t["sensor_msgs/msg/PointField"](name=name, offset=4 * i, datatype=7, count=1)
        for i, name in enumerate(("x", "y", "z", "intensity"))
    ]
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(
            "/points", "sensor_msgs/msg/PointCloud2", typestore=store
        )
        for i in range(n):
            stamp_ns = 1_700_000_000_000_000_000 + i * 100_000_000
            msg = t["sensor_msgs/msg/PointCloud2"](
                header=t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](
                        sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9
                    ),
                    frame_id="lidar",
                ),
                height=1, width=points, fields=fields, is_bigendian=False, point_step=16,
                row_step=16 * points, data=data, is_dense=True,
            )
            writer.write(conn, stamp_ns, store.serialize_cdr(msg, conn.msgtype))


def ours_decoded(path: Path) -> int:
    from replay import open_recording

    n = 0
    with open_recording(path) as rec:
        for msg in rec.messages():
            n += msg.data.header.stamp.sec > 0
    return n


def ours_raw(path: Path) -> int:
    from replay import open_recording

    n = 0
    with open_recording(path) as rec:
        for _raw in rec.raw_messages():
            n += 1
    return n


def ours_columns(path: Path) -> int:
    """Every topic as column batches (a field read from each, as the others read the stamp)."""
    from replay import open_recording

    n = 0
    with open_recording(path) as rec:
        for topic in rec.topics:
            for batch in rec.batches(topic.name):
                n += int((batch.fields["header.stamp.sec"] > 0).sum())
    return n


def ours_columns_copied(path: Path) -> int:
    """The same, and every array of every batch copied out of the chunk (``values``)."""
    from replay import open_recording
    from replay.sources.columns import Ragged

    n = 0
    with open_recording(path) as rec:
        for topic in rec.topics:
            for batch in rec.batches(topic.name):
                for value in batch.fields.values():
                    if isinstance(value, Ragged):
                        n += 0 * len(value.values)
                n += int((batch.fields["header.stamp.sec"] > 0).sum())
    return n


def rosbags_decoded(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            n += msg.header.stamp.sec > 0
    return n


def rosbags_raw(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        for _conn, _t, _raw in reader.messages():
            n += 1
    return n


def open_rows(scans: Path, clouds: Path, repeats: int) -> list[tuple[str, ...]]:
    """Raw read against column batches on a recording opened once (its schemas parsed and
    plans built by a first read), best of ``repeats`` + 2."""
    from replay import open_recording

    rows = []
    for label, path in (("LaserScan", scans), ("PointCloud2", clouds)):
        with open_recording(path) as rec:
            topic = rec.topics[0].name

            def raw(r: Any = rec, t: str = topic) -> int:
                return sum(1 for _ in r.raw_messages([t]))

            def cols(r: Any = rec, t: str = topic) -> int:
                return sum(int((b.fields["header.stamp.sec"] > 0).sum()) for b in r.batches(t))

            raw()
            cols()
            raw_s, _n = best_of(repeats + 2, raw)
            cols_s, _m = best_of(repeats + 2, cols)
        rows.append((label, f"{raw_s:.3f}", f"{cols_s:.3f}", f"{raw_s / cols_s:.0%}"))
    return rows


MEMORY_CODE = PEAK_SNIPPET + """
import sys, json
sys.path.insert(0, {bench!r})
from decode import {func}
from pathlib import Path
n = {func}(Path({path!r}))
print(json.dumps({{"peak_rss_mib": _peak(), "messages": n}}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scans", type=int, default=20_000)
    parser.add_argument("--clouds", type=int, default=2_000)
    parser.add_argument("--points", type=int, default=30_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fr-bench-", dir=args.workdir))
    try:
        scans, clouds, long_scans = work / "scans", work / "clouds", work / "scans_x10"
        print(f"generating recordings in {work} ...", flush=True)
        write_scans(scans, args.scans)
        write_clouds(clouds, args.clouds, args.points)
        write_scans(long_scans, args.scans * 10)

        rows = []
        for label, path, count in (
            (f"LaserScan x{args.scans} (360 beams)", scans, args.scans),
            (f"PointCloud2 x{args.clouds} ({args.points} pts)", clouds, args.clouds),
        ):
            results = {}
            for name, func in (
                ("rosbags AnyReader+deserialize", rosbags_decoded),
                ("rosbags raw read", rosbags_raw),
                ("fusion-replay raw_messages()", ours_raw),
                ("fusion-replay messages()", ours_decoded),
                ("fusion-replay batches() (columns)", ours_columns),
                ("batches(), every array copied out", ours_columns_copied),
            ):
                secs, n = best_of(args.repeats, lambda f=func, p=path: f(p))
                if n != count:
                    raise SystemExit(f"{name} read {n} messages of {count}")
                results[name] = count / secs
            base = results["rosbags AnyReader+deserialize"]
            raw = results["fusion-replay raw_messages()"]
            for name, rate in results.items():
                rows.append((label, name, f"{rate:,.0f}", f"{rate / base:.2f}x",
                             f"{rate / raw:.0%}"))
        print()
        print(table(rows, ("recording", "reader", "msg/s", "vs rosbags deserialize",
                           "of our raw read")))
        print("goals: columns >= 10x rosbags deserialize and >= 70% of our raw read")
        print()
        print(table(open_rows(scans, clouds, args.repeats),
                    ("recording (opened once)", "raw_messages() s", "batches() s",
                     "columns of raw")))
        print("each open_recording + first read parses the file's schemas (rosbags, ~30 ms a "
              "type) for messages() and batches() alike; the table above includes it")

        bench_dir = str(Path(__file__).resolve().parent)
        mem_rows = []
        for label, path in (("x1", scans), ("x10", long_scans)):
            for func in ("ours_decoded", "ours_columns", "rosbags_decoded"):
                code = MEMORY_CODE.format(bench=bench_dir, func=func, path=str(path))
                peak, doc = child_peak_rss_mib(code)
                size_mib = sum(f.stat().st_size for f in path.iterdir()) / 2**20
                mem_rows.append((label, f"{doc['messages']:,}", f"{size_mib:,.0f}", func,
                                 f"{peak:,.0f}"))
        print()
        print(table(mem_rows, ("scans", "messages", "file MiB", "reader", "peak RSS MiB")))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
