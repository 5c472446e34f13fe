"""Run a driving-slice comparison end to end: generate its drives, fill in the experiment's
placeholders, ``compare`` every strategy, build the report.

    .venv/bin/python examples/run_comparison.py driving  [--out out/driving]  [--seeds 3]
        [--duration-s 6] [--kitti-root ../shared/recordings/kitti/object/training]
    .venv/bin/python examples/run_comparison.py tracking [--out out/tracking] [--seeds 3]
        [--duration-s 10]
    .venv/bin/python examples/run_comparison.py kitti-tracking [--out out/kitti-tracking]
        [--kitti-root ../shared/recordings/kitti/tracking]

(``make driving``, ``make tracking``, ``make kitti-tracking``.) The defaults run in minutes on
two shared cores; the issues' full runs are ``--seeds 5 --duration-s 20`` (driving) and
``--seeds 10 --duration-s 30`` (tracking): 8 and 16 minutes on the shared 2-core machine.
``driving`` simulates full drives (LiDAR clouds, 5 Hz images) for
``examples/driving/compare.toml``, and with ``--kitti-root`` (a KITTI object ``training/``
folder) also converts its frames and runs ``examples/driving/kitti_object.toml``, printing each
box's distance beside the label's. ``tracking`` simulates detection-only drives (``--image-hz 0
--no-points``) for ``examples/tracking/compare.toml``. Both write the side-by-side ``.rrd`` of
every strategy on the first drive of each scene (``--rrd-frames`` frames) into
``OUT/side_by_side/rrd/``. The tracking comparisons run ``compare --no-report`` and write the
test role's table of each metric into ``OUT/results/tables/`` (the report's cells and quoted
figures, 100 / 200 resamples, no pairwise matrix): tracking cells re-score TrackEval on every
resample, so ``fusion-replay report OUT/results --out OUT/report`` (every tag, recording and
pair) takes hours on two cores; ``tracking`` adds ``OUT/results/tables/paired.md``, the paired
differences of the study's orderings and the ablations (:data:`TRACKER_PAIRS`).
``kitti-tracking`` converts KITTI tracking sequence 0012 with its PointRCNN detections for
``examples/tracking/kitti.toml``. Drives already in ``OUT/drives-<T>s`` are kept (same
arguments, same bytes), results are cached by ``compare``; the KITTI recordings go to
``OUT/kitti`` (non-commercial data: keep them out of the project).
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent
SCENES = ("day", "night")


def drives(out: Path, *, seeds: int, duration_s: float, detections_only: bool) -> Path:
    """``out/drives-<T>s/{day,night}_<seed>.mcap`` (kept when present: same arguments, same
    bytes)."""
    from replay.simulate.driving import simulate_driving

    folder = out / f"drives-{duration_s:g}s{'-detections' if detections_only else ''}"
    folder.mkdir(parents=True, exist_ok=True)
    for scene in SCENES:
        for seed in range(seeds):
            path = folder / f"{scene}_{seed:02d}.mcap"
            if path.is_file():
                continue
            s = simulate_driving(scene=scene, seed=seed, duration_s=duration_s, out=path,
                                 image_hz=0 if detections_only else 5,
                                 points=not detections_only)
            print(f"{path}: {s.ticks} ticks, {s.size_bytes / 1e6:.1f} MB", file=sys.stderr)
    return folder


def experiment(template: Path, out: Path, **places: Path) -> Path:
    """The experiment file with ``@NAME@`` placeholders filled in, written into ``out``."""
    text = template.read_text()
    for name, path in places.items():
        text = text.replace(f"@{name}@", str(path.resolve()))
    target = out / template.name
    target.write_text(text)
    return target


def compare(toml: Path, results: Path, *, strategies: list[str] | None = None,
            rrd: bool = True, report: bool = True) -> None:
    """``fusion-replay compare`` (it builds the report in ``results/report`` and prints the
    headline table, unless ``report`` is false)."""
    cmd = [str(Path(sys.executable).with_name("fusion-replay")), "compare", str(toml),
           "--out", str(results)]
    cmd += [a for s in strategies or () for a in ("--strategy", s)]
    if not rrd:
        cmd.append("--no-rrd")
    if not report:
        cmd.append("--no-report")
    print("$ " + " ".join(cmd), file=sys.stderr)
    done = subprocess.run(cmd, check=False)
    if done.returncode:
        sys.exit(done.returncode)


def test_tables(results: Path, out: Path, *, resamples: int) -> None:
    """The test role's table of each metric (``out/<metric>.md``, printed), with the report's
    cells and the quoted references but without its pairwise matrix and the per-tag and
    per-recording intervals: tracking cells re-score TrackEval on every resample, and the full
    ``fusion-replay report`` of a tracking comparison takes hours on two cores."""
    from metrics.references import references_for, references_from_list
    from metrics.report.driving import metric_tables
    from metrics.report.summary import summarise
    from metrics.report.tables import markdown_table
    from metrics.results import find_results, read_listing

    found = find_results(results)
    refs = references_from_list(read_listing(results).get("references"),
                                where=f"{results}/experiment.json: references")
    recordings = sorted({r.recording for r in found})
    table = summarise(found, scope="test", recordings=recordings, resamples=resamples,
                      title=f"the {len(recordings)} test recordings, pooled")
    table = dataclasses.replace(table, references=references_for(refs, "test", headline=True))
    out.mkdir(parents=True, exist_ok=True)
    for metric, t in metric_tables(table).items():
        text = markdown_table(t)
        (out / f"{metric}.md").write_text(text)
        print(f"## {metric}\n\n{text}\n")


TRACKER_PAIRS = (("ds_sort", "ds_bytetrack"), ("cam_sort", "cam_bytetrack"),
                 ("ds_deepsort", "ds_ukf_deepsort"), ("cam_deepsort", "cam_ukf_deepsort"),
                 ("ds_deepsort", "ds_ukf_only"), ("ds_deepsort", "ds_motion_iou_only"))
"""The study's orderings (SORT < ByteTrack, DeepSORT < improved DeepSORT) and the ablations."""


def paired_tables(results: Path, out: Path, *, resamples: int) -> None:
    """``out/paired.md``: B − A of each pair of :data:`TRACKER_PAIRS` on the same drives (paired
    bootstrap over the test recordings, sign-flip p-value), MOTA, HOTA, IDF1 and IDSW of both
    classes together — the report's paired cells, for these pairs only (its full pairwise
    matrix of a tracking comparison takes hours)."""
    from metrics.report.summary import summarise
    from metrics.results import find_results

    found = find_results(results)
    recordings = sorted({r.recording for r in found})
    have = {r.strategy for r in found}
    lines = ["| B − A | MOTA | HOTA | IDF1 | IDSW |", "|---|---|---|---|---|"]
    for a, b in TRACKER_PAIRS:
        if not {a, b} <= have:
            continue
        table = summarise([r for r in found if r.strategy in (a, b)], scope="test",
                          recordings=recordings, resamples=resamples, baseline=a)
        cells = []
        for stat in ("MOTA", "HOTA", "IDF1", "IDSW"):
            p = table.paired.get((b, f"mot/{stat}"))
            pv = "p < 0.001" if p is not None and p.p_value < 0.001 else (
                f"p = {p.p_value:.3f}" if p is not None else "")
            cells.append("–" if p is None else
                         f"{p.difference:+.2f} [{p.low:+.2f}, {p.high:+.2f}], {pv}")
        lines.append(f"| {b} − {a} | " + " | ".join(cells) + " |")
    lines += ["", f"Paired cluster bootstrap over the {len(recordings)} test recordings "
              f"({resamples} resamples); p: two-sided sign-flip test on the per-recording "
              "differences (not adjusted across pairs)."]
    text = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "paired.md").write_text(text)
    print(f"## paired\n\n{text}")


def side_by_side(toml: Path, out: Path, *, recordings: int, frames: int,
                 strategies: list[str] | None = None) -> None:
    """The strategies side by side in Rerun on the first drive of each scene (the first
    ``frames`` frames): ``out/rrd/<recording>.rrd`` (a whole comparison's would be GBs)."""
    from metrics.experiment import load_experiment, run_experiment

    config = load_experiment(toml)
    chosen = tuple(p for scene in SCENES
                   for p in [q for q in config.recordings if q.name.startswith(scene)][:recordings])
    summary = run_experiment(dataclasses.replace(config, recordings=chosen), out, rrd=True,
                             max_frames=frames, strategies=strategies,
                             progress=lambda msg: print(msg, file=sys.stderr))
    for path in summary.rrd_paths:
        print(f"rrd: {path}")


def kitti_object(root: Path, out: Path) -> Path:
    """Every labelled frame of a KITTI object ``training/`` folder as one recording."""
    from replay.convert.kitti import kitti_to_mcap

    folder = out / "kitti"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "object.mcap"
    if not path.is_file():
        kitti_to_mcap(root=root, out_path=path)
    return folder


def print_kitti_distances(results: Path) -> None:
    """Each object's estimated depth per strategy beside the label's depth z."""
    from metrics.report.driving import object_distance_lines
    from metrics.results import find_results

    print("\n".join(object_distance_lines(find_results(results))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("comparison", choices=("driving", "tracking", "kitti-tracking"))
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--seeds", type=int, default=None, help="drives per scene")
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--kitti-root", type=Path, default=None)
    ap.add_argument("--strategy", action="append", default=None, help="only these strategies")
    ap.add_argument("--no-rrd", action="store_true", help="no side-by-side .rrd")
    ap.add_argument("--rrd-frames", type=int, default=40,
                    help="frames of the side-by-side .rrd (first drive of each scene)")
    args = ap.parse_args()
    out = (args.out or Path("out") / args.comparison).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if args.comparison == "kitti-tracking":
        from replay.convert.kitti import kitti_to_mcap

        root = (args.kitti_root or EXAMPLES.parents[1] / "shared/recordings/kitti/tracking")
        folder = out / "kitti"
        folder.mkdir(exist_ok=True)
        if not (folder / "0012.mcap").is_file():
            kitti_to_mcap(root=root / "training", out_path=folder / "0012.mcap", sequence="0012",
                          detections_paths=sorted((root / "detections_pointrcnn").glob(
                              "*_0012.txt")))
        toml = experiment(EXAMPLES / "tracking" / "kitti.toml", out, KITTI_RECORDINGS=folder,
                          KITTI_LABELS=root / "training" / "label_02")
        compare(toml, out / "results", strategies=args.strategy, rrd=not args.no_rrd,
                report=False)
        test_tables(out / "results", out / "results" / "tables", resamples=200)
        return
    tracking = args.comparison == "tracking"
    folder = drives(out, seeds=args.seeds or 3,
                    duration_s=args.duration_s or (10.0 if tracking else 6.0),
                    detections_only=tracking)
    template = EXAMPLES / ("tracking" if tracking else "driving") / "compare.toml"
    toml = experiment(template, out, DRIVES=folder)
    compare(toml, out / "results", strategies=args.strategy, rrd=False, report=not tracking)
    if tracking:
        test_tables(out / "results", out / "results" / "tables", resamples=100)
        paired_tables(out / "results", out / "results" / "tables", resamples=200)
    if not args.no_rrd:
        side_by_side(toml, out / "side_by_side", recordings=1, frames=args.rrd_frames,
                     strategies=args.strategy)
    if args.comparison == "driving" and args.kitti_root is not None:
        kitti = kitti_object(args.kitti_root, out)
        toml = experiment(EXAMPLES / "driving" / "kitti_object.toml", out,
                          KITTI_RECORDINGS=kitti)
        compare(toml, out / "kitti-results", rrd=not args.no_rrd)
        print_kitti_distances(out / "kitti-results")


if __name__ == "__main__":
    main()
