"""The KITTI tracking val split end to end, as whole processes: ``convert kitti`` (one MCAP per
sequence), ``metrics kitti-val`` (ab3dmot with AB3DMOT's 2020 settings on the PointRCNN files,
every class, and AB3DMOT's evaluation), wall and CPU seconds each; the tracker's frames per
second beside AB3DMOT's published 207.4 FPS (cars; its README, 2020 code). With ``--reference
DIR`` (a scratch copy of xinshuoweng/AB3DMOT @ 84f978c with its Python environment, see
docs/kitti_val.md) also AB3DMOT's own ``main.py`` on the same detections, in the same run.

    nice -n 10 .venv/bin/python benchmarks/kitti_val.py --root ../shared/recordings/kitti/tracking \
        --seqmap ../shared/recordings/kitti/tracking/evaluate_tracking.seqmap.dev
"""

from __future__ import annotations

import argparse
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import table

BIN = Path(sys.executable).parent


def _run(cmd: list[str], cwd: Path | None = None) -> tuple[float, float, str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=cwd)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout + proc.stderr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--seqmap", type=Path, required=True)
    ap.add_argument("--reference", type=Path, default=None,
                    help="AB3DMOT 2020 scratch folder (main.py, data/KITTI/...)")
    ap.add_argument("--reference-python", default="python3")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        w1, c1, _ = _run([str(BIN / "fusion-replay"), "convert", "kitti", str(args.root),
                          "--seqmap", str(args.seqmap), "--detections-dir",
                          str(args.root / "detections"), "--out", str(out / "rec")])
        rows.append(("convert kitti (MCAP per sequence)", f"{w1:.1f}", f"{c1:.1f}", ""))
        w2, c2, text = _run([str(BIN / "fusion-replay"), "metrics", "kitti-val",
                             str(args.root), "--seqmap", str(args.seqmap), "--out",
                             str(out / "val"), "--no-figure"])
        m = re.search(r"tracking (\d+) class-frames in ([\d.]+) s \((\d+) FPS", text)
        fps = f"{m.group(3)} FPS ({m.group(1)} class-frames)" if m else "?"
        rows.append(("metrics kitti-val (track + score)", f"{w2:.1f}", f"{c2:.1f}",
                     f"ab3dmot {fps}"))
        rows.append(("all", f"{w1 + w2:.1f}", f"{c1 + c2:.1f}", ""))
        if args.reference is not None:
            spent = []
            for cls in ("Car", "Pedestrian", "Cyclist"):
                w, c, t = _run([args.reference_python, "main.py", f"pointrcnn_{cls}_val"],
                               cwd=args.reference)
                r = re.search(r"([\d.]+) FPS", t)
                spent.append(f"{cls} {r.group(1) if r else '?'} FPS")
                rows.append((f"AB3DMOT 2020 main.py {cls} (its folder's sequences)",
                             f"{w:.1f}", f"{c:.1f}", spent[-1]))
    rows.append(("AB3DMOT published (README, cars)", "", "", "207.4 FPS"))
    print(table(rows, ("step", "wall s", "CPU s", "tracker")))


if __name__ == "__main__":
    main()
