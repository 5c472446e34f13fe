"""Peak memory of ``view`` and a pipeline replay over a large recording (default 4 GB).

The recording is the simulated indoor robot (``simulate indoor``, 60 s) concatenated with
itself, one copy after another in time, plus a 640x480 rgb8 camera at 5 Hz, until the MCAP
(uncompressed chunks) reaches ``--size-gb``; it is written under ``--workdir`` (default
/tmp) and deleted afterwards, with the ``.rrd`` files. Each reader runs in a fresh process and
prints its peak resident set (VmHWM): ``fusion-replay view`` into an ``.rrd``, the column
batches of every topic, and the benchmark pipeline of ``benchmarks/pipeline.py`` (range clip +
rate monitor on ``/scan`` with ``/odom``) with its Rerun sink. Goal: at most 500 MB each.

    .venv/bin/python benchmarks/memory.py [--size-gb 4] [--workdir /tmp]

Generating 4 GB takes minutes and needs twice that much free disk (the recording and the
``.rrd``).
"""

from __future__ import annotations

import argparse
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import PEAK_SNIPPET, child_peak_rss_mib, table

BIN = Path(sys.executable).parent
CAMERA_PERIOD_NS = 200_000_000


def write_big(path: Path, seed: Path, size_bytes: int) -> tuple[int, float]:
    """The concatenated recording; returns its messages and seconds of data."""
    from replay import open_recording
    from replay.sources.writer import McapWriter

    with open_recording(seed) as rec:
        topics = [(t.name, t.msgtype) for t in rec.topics]
        raws = [(r.channel.topic, r.log_time_ns, bytes(r.data)) for r in rec.raw_messages()]
        start, end = rec.start_ns or 0, rec.end_ns or 0
    span = end - start + CAMERA_PERIOD_NS
    with McapWriter(path, profile="ros2", compression="none") as writer:
        t = writer.typestore.types
        for name, msgtype in topics:
            writer.add_topic(name, msgtype, latched=name.endswith("tf_static"))
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        ramp = np.tile(np.arange(640, dtype=np.uint8), (480, 1))
        n = 0
        copy = 0
        next_image = start
        written = 0
        while written < size_bytes:
            shift = copy * span
            for topic, log_ns, data in raws:
                if copy and topic.endswith("tf_static"):
                    continue
                stamp = log_ns + shift
                while next_image <= stamp:
                    pixels = np.stack([ramp + (next_image // CAMERA_PERIOD_NS) % 255] * 3, -1)
                    ns = int(next_image)
                    header = t["std_msgs/msg/Header"](
                        stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                               nanosec=ns % 10**9),
                        frame_id="camera")
                    writer.write("/camera/image_raw", ns, t["sensor_msgs/msg/Image"](
                        header=header, height=480, width=640, encoding="rgb8", is_bigendian=0,
                        step=640 * 3, data=pixels.reshape(-1)))
                    next_image += CAMERA_PERIOD_NS
                    n += 1
                    written += pixels.size
                writer.write_raw(topic, stamp, _shifted(topic, data, shift))
                n += 1
                written += len(data)
            copy += 1
    return n, copy * span / 1e9


def _shifted(topic: str, data: bytes, shift: int) -> bytes:
    """The payload with its header stamp moved by ``shift`` ns (little-endian CDR: the stamp
    is the first field, at byte 4); ``/tf`` keeps its stamps (no module here reads TF)."""
    if not shift or topic.endswith("tf") or topic.endswith("tf_static"):
        return data
    sec, nsec = struct.unpack_from("<iI", data, 4)
    total = sec * 1_000_000_000 + nsec + shift
    return data[:4] + struct.pack("<iI", total // 1_000_000_000, total % 1_000_000_000) + data[12:]


VIEW_CODE = PEAK_SNIPPET + """
import json, sys
from replay.cli import main
code = main(["view", {path!r}, "--rrd", {rrd!r}, "--timeline", "log"])
print(json.dumps({{"peak_rss_mib": _peak(), "code": code}}))
"""

COLUMNS_CODE = PEAK_SNIPPET + """
import json
from replay import open_recording
n = 0
with open_recording({path!r}) as rec:
    for batch in rec.topic_batches([t.name for t in rec.topics]):
        n += len(batch)
print(json.dumps({{"peak_rss_mib": _peak(), "messages": n}}))
"""

PIPELINE_CODE = PEAK_SNIPPET + """
import json, sys
sys.path.insert(0, {bench!r})
from pipeline import run_pipeline
from pathlib import Path
frames = run_pipeline(Path({path!r}), Path({rrd!r}))
print(json.dumps({{"peak_rss_mib": _peak(), "frames": frames}}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size-gb", type=float, default=4.0)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp"))
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fr-bench-memory-", dir=args.workdir))
    try:
        seed = work / "seed.mcap"
        subprocess.run([str(BIN / "fusion-replay"), "simulate", "indoor", "--layout", "test",
                        "--duration-s", "60", "--out", str(seed)], check=True,
                       capture_output=True)
        big = work / "big.mcap"
        t0 = time.perf_counter()
        n, seconds = write_big(big, seed, int(args.size_gb * 1e9))
        size = big.stat().st_size
        print(f"wrote {big.name}: {size / 1e9:.2f} GB, {n:,} messages, {seconds / 60:.0f} min "
              f"of data, in {time.perf_counter() - t0:.0f} s", flush=True)
        bench = str(Path(__file__).resolve().parent)
        rows = []
        for label, code in (
            ("column batches, every topic", COLUMNS_CODE.format(path=str(big))),
            ("fusion-replay view --rrd", VIEW_CODE.format(path=str(big),
                                                          rrd=str(work / "view.rrd"))),
            ("pipeline + Rerun sink", PIPELINE_CODE.format(bench=bench, path=str(big),
                                                          rrd=str(work / "run.rrd"))),
        ):
            t0 = time.perf_counter()
            peak, _doc = child_peak_rss_mib(code)
            wall = time.perf_counter() - t0
            rows.append((label, f"{size / 1e9:.2f}", f"{peak:,.0f}", f"{wall:.0f}"))
            for rrd in work.glob("*.rrd"):
                rrd.unlink()
            print(f"  {label}: peak {peak:,.0f} MiB in {wall:.0f} s", flush=True)
        print()
        print(table(rows, ("reader", "recording GB", "peak RSS MiB", "wall s")))
        print("goal: at most 500 MB peak each")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
