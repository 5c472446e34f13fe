"""``fusion-replay metrics track`` against TrackEval 1.3.0, both as whole processes.

One run on the same generated MOTChallenge files (MOT17 layout, TrackEval's folder structure):
``--sequences`` sequences of ``--frames`` frames with ``--ids`` ground-truth tracks each (by
default 7 × 760 × 36, about 108,000 ground-truth boxes, 9 columns with classes and distractors),
predictions from a noisy tracker (misses, false positives, id swaps). Each tool runs as a fresh
process, start-up and file reading included, the way a user runs it:

* ours: ``fusion-replay metrics track --gt GT --pred PRED --benchmark MOT17 --json``;
* TrackEval: ``trackeval.Evaluator`` on ``MotChallenge2DBox`` with HOTA, CLEAR and Identity, one
  core, writing no output files (what ``scripts/run_mot_challenge.py`` does, minus the files).

The combined numbers of both are compared (1e-9); the exit status is 1 if they differ. A second
row times the metric core alone on the parsed data (both tools' ``eval_sequence``). Wall time
and CPU time (user + system, of the child process) are both given: on a shared machine the CPU
time is the steadier of the two.

    .venv/bin/python benchmarks/track.py [--repeats 3] [--sequences 7] [--frames 760] [--ids 36]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(_ROOT))
from _common import table  # noqa: E402

# The numbers compared: our --json key, TrackEval's (metric family, key); HOTA family averaged
# over its alphas as TrackEval's summary does.
KEYS = {
    "HOTA": ("HOTA", "HOTA"), "DetA": ("HOTA", "DetA"), "AssA": ("HOTA", "AssA"),
    "LocA": ("HOTA", "LocA"), "MOTA": ("CLEAR", "MOTA"), "MOTP": ("CLEAR", "MOTP"),
    "IDSW": ("CLEAR", "IDSW"), "Frag": ("CLEAR", "Frag"), "FP": ("CLEAR", "CLR_FP"),
    "FN": ("CLEAR", "CLR_FN"), "TP": ("CLEAR", "CLR_TP"), "MT": ("CLEAR", "MT"),
    "ML": ("CLEAR", "ML"), "IDF1": ("Identity", "IDF1"), "IDP": ("Identity", "IDP"),
    "IDR": ("Identity", "IDR"),
}  # fmt: skip

TRACKEVAL_CODE = """
import contextlib, io, json, sys
import numpy as np
with contextlib.redirect_stdout(io.StringIO()):
    import trackeval
    ev = trackeval.Evaluator({"USE_PARALLEL": False, "PRINT_RESULTS": False,
        "PRINT_CONFIG": False, "TIME_PROGRESS": False, "OUTPUT_SUMMARY": False,
        "OUTPUT_DETAILED": False, "PLOT_CURVES": False, "DISPLAY_LESS_PROGRESS": True})
    ds = trackeval.datasets.MotChallenge2DBox({"GT_FOLDER": sys.argv[1],
        "TRACKERS_FOLDER": sys.argv[2], "BENCHMARK": "MOT17", "SPLIT_TO_EVAL": "train",
        "TRACKERS_TO_EVAL": ["trk"], "PRINT_CONFIG": False})
    cfg = {"PRINT_CONFIG": False, "THRESHOLD": 0.5}
    res, _ = ev.evaluate([ds], [trackeval.metrics.HOTA(cfg), trackeval.metrics.CLEAR(cfg),
                                trackeval.metrics.Identity(cfg)])
row = res["MotChallenge2DBox"]["trk"]["COMBINED_SEQ"]["pedestrian"]
print(json.dumps({fam: {k: float(np.mean(v)) for k, v in row[fam].items()
                        if np.ndim(v) <= 1} for fam in ("HOTA", "CLEAR", "Identity")}))
"""


def _reflect(x: npt.NDArray[np.float64], limit: npt.NDArray[np.float64]
             ) -> npt.NDArray[np.float64]:
    """Positions bouncing between 0 and ``limit`` (a triangle wave)."""
    period = 2 * limit
    r = np.mod(x, period)
    return np.asarray(np.where(r > limit, period - r, r), dtype=np.float64)


def write_benchmark(root: Path, *, sequences: int, frames: int, ids: int, seed: int = 17) -> int:
    """TrackEval's layout under ``root``; returns the number of ground-truth boxes.

    Each track lives 30-85 % of the sequence, moving at constant speed and bouncing off the image
    borders; the tracker misses 20 % of the boxes, adds 6 px noise, changes a track's id now and
    then (fragmentation / switch) and adds false positives (10 % of the boxes)."""
    rng = np.random.default_rng(seed)
    gt_root = root / "gt" / "MOT17-train"
    trk = root / "trackers" / "MOT17-train" / "trk" / "data"
    trk.mkdir(parents=True)
    (root / "gt" / "seqmaps").mkdir(parents=True)
    names = [f"SYN{k:02d}-FRCNN" for k in range(sequences)]
    (root / "gt" / "seqmaps" / "MOT17-train.txt").write_text("name\n" + "\n".join(names) + "\n")
    image = np.array([1920.0, 1080.0])
    n_gt = 0
    for name in names:
        lengths = rng.integers(int(0.3 * frames), int(0.85 * frames) + 1, ids)
        starts = rng.integers(0, frames - lengths + 1)
        size = rng.uniform([30, 60], [120, 240], (ids, 2))
        pos0 = rng.uniform([0, 0], image - size, (ids, 2))
        vel = rng.normal(0.0, 3.0, (ids, 2))
        t = np.arange(frames)
        alive = (t[None, :] >= starts[:, None]) & (t[None, :] < (starts + lengths)[:, None])
        tt, k = np.nonzero(alive.T)  # rows ordered by frame, then id
        xy = _reflect(pos0[k] + vel[k] * tt[:, None], image - size[k])
        boxes = np.concatenate([xy, size[k]], axis=1)
        # Mostly pedestrians; a few distractor and non-pedestrian tracks, a few zero marks.
        classes = rng.choice([1] * 12 + [2, 7, 8, 12, 3, 6], size=ids)
        mark = ((k * 7 + tt) % 53 != 0).astype(int)
        vis = 0.25 + (k % 4) / 4
        gt_lines = [
            f"{f + 1},{i + 1},{b[0]:.2f},{b[1]:.2f},{b[2]:.2f},{b[3]:.2f},{m},{c},{v:.2f}"
            for f, i, b, m, c, v in zip(tt.tolist(), k.tolist(), boxes.tolist(), mark.tolist(),
                                        classes[k].tolist(), vis.tolist(), strict=True)
        ]
        # Predicted ids: a new id for a track from each of its (rare) change frames on.
        segment = np.cumsum(rng.random((ids, frames)) < 0.004, axis=1)
        pid = 1000 + k * 1000 + segment[k, tt]
        seen = rng.random(k.size) >= 0.2
        p_t, p_id = tt[seen], pid[seen]
        p_box = boxes[seen] + rng.normal(0.0, 6.0, (p_t.size, 4))
        p_box[:, 2:] = np.maximum(p_box[:, 2:], 2.0)
        n_fp = int(0.1 * k.size)
        fp_t = rng.integers(0, frames, n_fp)
        fp_box = np.concatenate([rng.uniform([0, 0], image - 240, (n_fp, 2)),
                                 rng.uniform([30, 60], [120, 240], (n_fp, 2))], axis=1)
        p_t = np.concatenate([p_t, fp_t])
        p_id = np.concatenate([p_id, 10**6 + np.arange(n_fp)])
        p_box = np.concatenate([p_box, fp_box])
        order = np.argsort(p_t, kind="stable")
        pr_lines = [
            f"{f + 1},{i},{b[0]:.3f},{b[1]:.3f},{b[2]:.3f},{b[3]:.3f},0.9,-1,-1,-1"
            for f, i, b in zip(p_t[order].tolist(), p_id[order].tolist(),
                               p_box[order].tolist(), strict=True)
        ]
        n_gt += len(gt_lines)
        seq = gt_root / name
        (seq / "gt").mkdir(parents=True)
        (seq / "gt" / "gt.txt").write_text("\n".join(gt_lines) + "\n")
        (seq / "seqinfo.ini").write_text(f"[Sequence]\nname={name}\nseqLength={frames}\n")
        (trk / f"{name}.txt").write_text("\n".join(pr_lines) + "\n")
    return n_gt


def _cpu_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run(cmd: list[str]) -> tuple[float, float, str]:
    """Wall seconds, CPU seconds (user + system) and standard output of one process."""
    c0, t0 = _cpu_children(), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    secs, cpu = time.perf_counter() - t0, _cpu_children() - c0
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd[:3])} failed ({proc.returncode}):\n{proc.stderr}")
    return secs, cpu, proc.stdout


def ours_cmd(root: Path) -> list[str]:
    exe = Path(sys.executable).with_name("fusion-replay")
    return [str(exe), "metrics", "track", "--gt", str(root / "gt" / "MOT17-train"),
            "--pred", str(root / "trackers" / "MOT17-train" / "trk" / "data"),
            "--benchmark", "MOT17", "--json"]  # fmt: skip


def trackeval_cmd(root: Path) -> list[str]:
    return [sys.executable, "-c", TRACKEVAL_CODE, str(root / "gt"), str(root / "trackers")]


def core_only(root: Path) -> tuple[float, float]:
    """Seconds of the metric core alone (files parsed and preprocessed once, by us)."""
    import contextlib
    import io

    from metrics.evaluation import pair_inputs
    from metrics.mot import load_mot_sequence
    from metrics.tracking import combine_results, evaluate_sequence

    with contextlib.redirect_stdout(io.StringIO()):
        import trackeval
    pairs = pair_inputs([root / "gt" / "MOT17-train"],
                        [root / "trackers" / "MOT17-train" / "trk" / "data"], fmt="mot")
    seqs = {q.name: load_mot_sequence(q.gt_path, q.pred_path, benchmark="MOT17") for q in pairs}
    t0 = time.perf_counter()
    combine_results({k: evaluate_sequence(s) for k, s in seqs.items()})
    ours = time.perf_counter() - t0
    cfg = {"PRINT_CONFIG": False}
    metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR(cfg),
               trackeval.metrics.Identity(cfg)]
    datas = {k: s.to_trackeval() for k, s in seqs.items()}
    t0 = time.perf_counter()
    for m in metrics:
        m.combine_sequences({k: m.eval_sequence(d) for k, d in datas.items()})
    return ours, time.perf_counter() - t0


def compare(ours: dict[str, Any], theirs: dict[str, dict[str, float]]) -> float:
    combined = ours.get("combined", ours)
    return max(abs(float(combined[k]) - theirs[fam][key]) for k, (fam, key) in KEYS.items())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="best of N, alternating tools")
    parser.add_argument("--sequences", type=int, default=7)
    parser.add_argument("--frames", type=int, default=760)
    parser.add_argument("--ids", type=int, default=36)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fr-track-", dir=args.workdir))
    try:
        n_gt = write_benchmark(work, sequences=args.sequences, frames=args.frames, ids=args.ids)
        t_ours = t_te = cpu_ours = cpu_te = float("inf")
        ours: dict[str, Any] = {}
        theirs: dict[str, dict[str, float]] = {}
        for _ in range(max(1, args.repeats)):
            secs, cpu, out = _run(ours_cmd(work))
            t_ours, cpu_ours, ours = min(t_ours, secs), min(cpu_ours, cpu), json.loads(out)
            secs, cpu, out = _run(trackeval_cmd(work))
            t_te, cpu_te = min(t_te, secs), min(cpu_te, cpu)
            theirs = json.loads(out.strip().splitlines()[-1])
        worst = compare(ours, theirs)
        c_ours, c_te = core_only(work)
        print(f"{args.sequences} sequences x {args.frames} frames x {args.ids} ids: "
              f"{n_gt:,} ground-truth boxes (best of {args.repeats}, one core)")
        print(table([
            ("whole process, wall", f"{t_ours:.3f}", f"{t_te:.3f}", f"{t_te / t_ours:.1f}x"),
            ("whole process, CPU (user+sys)", f"{cpu_ours:.3f}", f"{cpu_te:.3f}",
             f"{cpu_te / cpu_ours:.1f}x"),
            ("metric core only, wall", f"{c_ours:.3f}", f"{c_te:.3f}", f"{c_te / c_ours:.1f}x"),
        ], ("what", "fusion-replay s", "TrackEval 1.3.0 s", "speed-up")))
        same = worst <= 1e-9
        print(f"largest difference of the combined numbers: {worst:.2e} "
              f"({'identical' if same else 'DIFFERENT'} within 1e-9)")
        return 0 if same else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
