"""``fusion-replay localize`` on robot_localization's test1.bag: replay speed against real time.

robot_localization itself runs in real time (``rosbag play`` at 1×), so real time is the
reference: the ratio is the bag's duration over our time. Two rows per filter, each a fresh
process:

* replay: the filter over the bag (reading and decoding included, outputs not written): the
  issue's targets are EKF ≥ 200× and UKF ≥ 50× real time;
* command: the whole ``fusion-replay localize`` (start-up, the MCAP and TUM outputs).

Wall and CPU time (user + system of the child) are both given; on a shared machine CPU time is
the steadier. The final positions are checked against the reference's tolerance (exit 1 if not).

    .venv/bin/python benchmarks/localization.py [--repeats 3] [--shared ../shared]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from _common import table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
IMU_MOUNT = "0 -0.3 0.52 -1.570796327 0 1.570796327 base_link imu_link"
REFERENCE = {"ekf": ((-40.0454, -76.9988, -2.6974), 1.0452),
             "ukf": ((-39.7333, -76.9820, -2.4427), 1.2910)}
TARGET = {"ekf": 200.0, "ukf": 50.0}

REPLAY = """
import json, sys
from pathlib import Path
from fusion.localization.params import read_params_file
from fusion.localization.run import localize_recording, parse_static_tf
from replay.sources import open_recording
params, bag, mount = sys.argv[1], sys.argv[2], sys.argv[3]
cfg = read_params_file(Path(params)).config
with open_recording(Path(bag)) as rec:
    res = localize_recording(rec, cfg, static_transforms=[parse_static_tf(mount)])
print(json.dumps({"duration_s": res.duration_s, "final": list(res.final.position_m)}))
"""


def _child(cmd: list[str]) -> tuple[float, float, str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared")
    args = ap.parse_args()
    bag = args.shared / "recordings" / "ros1" / "robot_localization_test1.bag"
    params_dir = args.shared / "recordings" / "ros1" / "robot_localization"
    exe = Path(sys.executable).with_name("fusion-replay")
    rows = []
    ok = True
    for kind in ("ekf", "ukf"):
        params = params_dir / f"test_{kind}_localization_node_bag1.yaml"
        best: dict[str, tuple[float, float]] = {}
        duration = 0.0
        final: list[float] = []
        for _ in range(args.repeats):
            wall, cpu, out = _child([sys.executable, "-c", REPLAY, str(params), str(bag),
                                     IMU_MOUNT])
            doc = json.loads(out.strip().splitlines()[-1])
            duration, final = float(doc["duration_s"]), doc["final"]
            old = best.get("replay", (float("inf"), float("inf")))
            best["replay"] = (min(old[0], wall), min(old[1], cpu))
            with tempfile.TemporaryDirectory() as tmp:
                wall, cpu, _ = _child([str(exe), "localize", str(bag), "--params", str(params),
                                       "--static-tf", IMU_MOUNT, "--out", tmp])
            old = best.get("command", (float("inf"), float("inf")))
            best["command"] = (min(old[0], wall), min(old[1], cpu))
        expected, tolerance = REFERENCE[kind]
        error = sum((a - b) ** 2 for a, b in zip(final, expected, strict=True)) ** 0.5
        ok = ok and error < tolerance
        for what, (wall, cpu) in best.items():
            rows.append((kind, what, f"{wall:.2f}", f"{cpu:.2f}", f"{duration / wall:.0f}×",
                         f"{duration / cpu:.0f}×",
                         f"{TARGET[kind]:.0f}×" if what == "replay" else "",
                         f"{error:.3f} / {tolerance}"))
    print(f"test1.bag, best wall and best CPU of {args.repeats}; real time = the bag's duration")
    print(table(rows, ("filter", "what", "wall s", "cpu s", "× real (wall)", "× real (cpu)",
                       "target", "final error m / tol")))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
