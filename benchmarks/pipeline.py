"""Frames per second of a pipeline, with and without the Rerun sink, against the bare read.

One run, one generated recording (ROS2 MCAP): 20,000 LaserScans of 360 beams at 10 Hz and
20,000 Odometry messages; the pipeline is the trivial one (``range_clip`` + ``rate_monitor``,
odometry attached to each scan by ``nearest``). Peak memory is measured in a fresh process
for this recording and for one ten times longer.

    .venv/bin/python benchmarks/pipeline.py [--scans 20000] [--repeats 2]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import PEAK_SNIPPET, best_of, child_peak_rss_mib, table


def write_recording(path: Path, scans: int) -> None:
    from replay.sources.writer import McapWriter

    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 3.4, 360).astype(np.float32)
    with McapWriter(path, profile="ros2", compression="zstd") as writer:
        t = writer.typestore.types
        writer.add_topic("/scan", "sensor_msgs/msg/LaserScan")
        writer.add_topic("/odom", "nav_msgs/msg/Odometry")

        def header(ns: int, frame: str) -> Any:
            return t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                frame_id=frame,
            )

        start = 1_700_000_000_000_000_000
        for i in range(scans):
            ns = start + i * 100_000_000
            noise = rng.normal(0.0, 0.01, 360).astype(np.float32)
            odom = t["nav_msgs/msg/Odometry"](
                header=header(ns + 20_000_000, "odom"), child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=t["geometry_msgs/msg/Pose"](
                        position=t["geometry_msgs/msg/Point"](x=i * 0.01, y=0.0, z=0.0),
                        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                       w=1.0)),
                    covariance=np.zeros(36)),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](
                        linear=t["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)),
            )
            writer.write("/odom", ns + 21_000_000, odom)
            scan = t["sensor_msgs/msg/LaserScan"](
                header=header(ns, "base_scan"), angle_min=0.0, angle_max=6.2657,
                angle_increment=0.0174533, time_increment=0.0, scan_time=0.1, range_min=0.12,
                range_max=3.5, ranges=base + noise, intensities=np.zeros(0, np.float32),
            )
            writer.write("/scan", ns + 5_000_000, scan)


def pipeline_doc(path: Path) -> dict[str, Any]:
    return {
        "pipeline": {"name": "bench", "recordings": [str(path)], "driver": "scan"},
        "sync": {"policy": "nearest", "max_diff_ms": 60, "window_ms": 500},
        "streams": {"scan": {"topic": "/scan"}, "odom": {"topic": "/odom"}},
        "modules": [
            {"name": "clip", "type": "range_clip", "inputs": {"scan": "scan"},
             "params": {"max_range_m": 3.0}},
            {"name": "rate", "type": "rate_monitor", "inputs": {"input": "scan"}},
        ],
        "outputs": {"log_raw": True},
    }


def bare_read(path: Path) -> int:
    from replay import open_recording

    with open_recording(path) as rec:
        return sum(1 for m in rec.messages() if m.topic == "/scan")


def run_pipeline(path: Path, rrd: Path | None = None) -> int:
    from replay.config import pipeline_from_dict
    from replay.runner import Runner

    config = pipeline_from_dict(pipeline_doc(path), source="bench")
    if rrd is None:
        with Runner(config) as runner:
            return runner.run().frames
    from replay.rerun_sink import RerunSink

    with RerunSink(rrd_path=rrd) as sink, Runner(config, sink=sink) as runner:
        return runner.run().frames


MEMORY_CODE = PEAK_SNIPPET + """
import sys, json
sys.path.insert(0, {bench!r})
from pipeline import run_pipeline
from pathlib import Path
n = run_pipeline(Path({path!r}))
print(json.dumps({{"peak_rss_mib": _peak(), "frames": n}}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scans", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fr-bench-", dir=args.workdir))
    try:
        rec, long_rec = work / "run.mcap", work / "run_x10.mcap"
        t0 = time.perf_counter()
        write_recording(rec, args.scans)
        write_recording(long_rec, args.scans * 10)
        print(f"generated {args.scans} and {args.scans * 10} scans (+ odometry) in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        n = args.scans
        rows = []
        bare_s, frames = best_of(args.repeats, lambda: bare_read(rec))
        if frames != n:
            raise SystemExit(f"bare read saw {frames} scans, expected {n}")
        rows.append(("bare read (decode all, no modules)", f"{n / bare_s:,.0f}", "1.00"))
        run_s, frames = best_of(args.repeats, lambda: run_pipeline(rec))
        if frames != n:
            raise SystemExit(f"pipeline made {frames} frames, expected {n}")
        rows.append(("pipeline, no sink", f"{n / run_s:,.0f}", f"{bare_s / run_s:.2f}"))
        rrd = work / "run.rrd"
        sink_s, frames = best_of(args.repeats, lambda: run_pipeline(rec, rrd))
        rows.append(("pipeline + Rerun sink (.rrd)", f"{n / sink_s:,.0f}",
                     f"{bare_s / sink_s:.2f}"))
        print()
        print(table(rows, ("what", "frames/s", "vs bare read")))
        print(f".rrd size: {rrd.stat().st_size / 2**20:.1f} MiB")

        bench_dir = str(Path(__file__).resolve().parent)
        mem_rows = []
        for label, path in (("x1", rec), ("x10", long_rec)):
            peak, doc = child_peak_rss_mib(MEMORY_CODE.format(bench=bench_dir, path=str(path)))
            mem_rows.append((label, f"{doc['frames']:,}", f"{path.stat().st_size / 2**20:,.0f}",
                             f"{peak:,.0f}"))
        print()
        print(table(mem_rows, ("recording", "frames", "file MiB", "peak RSS MiB (no sink)")))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
