"""``fusion-replay metrics kitti-val``: the KITTI tracking val split end to end
(:mod:`metrics.kitti_val`): track, score, write ``long.csv`` and the tables, print them."""

from __future__ import annotations

import csv
import io
import sys
import time
from pathlib import Path

import click

__all__ = ["kitti_val"]


@click.command("kitti-val")
@click.argument("root", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--seqmap", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="KITTI seqmap (NNNN empty 000000 FRAMES per line).")
@click.option("--sequence", "sequences", multiple=True,
              help="A sequence (repeatable; with --seqmap: a subset of it).")
@click.option("--detections", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Folder of AB3DMOT's <detector>_<Class>_val/ folders "
              "[default: ROOT/detections].")
@click.option("--detector", "detectors", multiple=True, default=("pointrcnn",),
              show_default=True, help="Detector prefix of the folders (repeatable: pvrcnn).")
@click.option("--settings", "settings", multiple=True, default=("2020",), show_default=True,
              help="ab3dmot settings: 2020 (the published table's code) or 2022 (repeatable).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (tracks/, report/long.csv, report/table.md|tex, figure).")
@click.option("--no-figure", is_flag=True, help="Skip the recall-curve figure.")
def kitti_val(root: Path, seqmap: Path | None, sequences: tuple[str, ...],
              detections: Path | None, detectors: tuple[str, ...], settings: tuple[str, ...],
              out_dir: Path, no_figure: bool) -> None:
    """Track and score a KITTI tracking split with AB3DMOT's evaluation (3D IoU 0.25),
    beside AB3DMOT's published 2020 val table."""
    from tqdm import tqdm

    from metrics.kitti_val import (
        find_split,
        latex_table,
        long_rows,
        markdown_table,
        recall_figure,
        run_split,
    )
    from replay.progress import show_bar

    t0 = time.perf_counter()
    split = find_split(root, seqmap=seqmap, sequences=sequences, detections=detections)
    total = len(split.sequences) * len(detectors) * len(settings) * 3
    with tqdm(total=total, desc="kitti-val", unit="seq", leave=False,
              disable=not show_bar()) as bar:

        def tick(what: str) -> None:
            bar.set_postfix_str(what)
            bar.update(1)

        run = run_split(split, out_dir, detectors=detectors, settings=settings, progress=tick)
    report = out_dir / "report"
    report.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    rows = long_rows(run)
    w = csv.DictWriter(buf, fieldnames=["recording", "strategy", "metric", "value", "unit"],
                       lineterminator="\n")
    w.writeheader()
    for r in rows:
        v = r["value"]
        w.writerow({**r, "value": f"{v:.6f}" if isinstance(v, float) else v})
    (report / "long.csv").write_text(buf.getvalue(), encoding="utf-8")
    md = markdown_table(run)
    (report / "table.md").write_text(md, encoding="utf-8")
    (report / "table.tex").write_text(latex_table(run), encoding="utf-8")
    if not no_figure:
        recall_figure(run, report / "samota-recall")
    click.echo(md)
    for t in run.trackers:
        s = sum(t.track_seconds.values())
        n = sum(t.frames.values())
        click.echo(f"{t.name}: tracking {n} class-frames in {s:.2f} s ({n / s:.0f} FPS; "
                   "AB3DMOT published 207.4 FPS for cars)" if s > 0 else t.name)
    click.echo(f"{len(split.sequences)} sequences; scoring {run.score_seconds:.1f} s; all "
               f"{time.perf_counter() - t0:.1f} s; {report / 'long.csv'}", err=True)
    sys.stdout.flush()
