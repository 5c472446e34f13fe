"""``fusion-replay demo``: the indoor field run end to end, through the experiment machinery.

The demo is the shipped experiment ``metrics/shipped/demo.toml`` (run by :mod:`metrics.experiment`
like any ``compare``) bound to one recording: the shipped test recording, ``--recording PATH``,
or ``--generate`` (a fresh simulated test-layout run). The networks come from ``fusion/models/``
(``--retrain`` trains them from the example configs into ``OUT/models/`` first, never over
the shipped files). It writes into ``--out DIR``
(default ``out/demo``):

* ``demo.rrd`` — the experiment's combined recording: the raw topics, each strategy's products
  under ``strategies/<name>/`` (fused scans, the growing maps) and its per-frame error series,
  with a side-by-side blueprint;
* ``metrics.json`` — ``{"strategies": {name: {"rmse_m", "rmse_all_m", "mae_m", …}}, "maps": …}``
  for the four strategies of :data:`fusion.indoor.STRATEGIES`; ``rmse_single_surface_m`` /
  ``rmse_mixed_m`` split the FoV beams by whether one surface fills their sonar cones
  (:func:`metrics.ranging.cone_surface_masks`); ``"ideal_sonar"`` holds the same scores with the
  recording's ideal sonar (``/ground_truth/sonar/*``) in place of the filtered one, which
  separates what sonar noise costs from what one range per cone costs;
* ``table.md`` — the same table as printed;
* ``maps/<name>.pgm|.yaml|.png`` — each strategy's map (and the ground truth's) built with the
  true poses;
* ``fused.mcap`` — the input recording with ``/scan`` replaced by the best strategy's fused scan
  (every other topic copied byte for byte; the input is untouched).

Every file is written under a temporary name in ``DIR`` and renamed only when the whole run
succeeded, so a file that looks complete is complete.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import click
import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError
from fusion.grid import GridParams, grid_image, load_map_server, write_map_server
from fusion.indoor import (
    PROJECT_ROOT,
    STRATEGIES,
    default_recording,
    load_train_spec,
    train_from_spec,
)
from fusion.rule import as_scan
from fusion.sonar import SonarFilterParams
from metrics.experiment import ExperimentConfig, experiment_from_dict, plan_jobs, run_experiment
from metrics.experiment.run import job_pipeline
from metrics.results import SavedResult, find_results
from replay.products import Grid
from replay.runner import Runner
from replay.simulate.indoor import simulate_indoor
from replay.sources.recording import open_recording
from replay.sources.writer import McapWriter

__all__ = ["DEMO_EXPERIMENT", "DemoResult", "demo", "run_demo"]

F32 = npt.NDArray[np.float32]

DEMO_EXPERIMENT = Path(__file__).resolve().parent / "shipped" / "demo.toml"
"""The demo's experiment: package data, so an installed wheel runs it outside a checkout (its
model paths, ``../../fusion/models/``, resolve in both)."""
TRAIN_CONFIGS = {
    "lidar_sonar.pt": "train_lidar_sonar.toml",
    "lidar_camera_sonar.pt": "train_lidar_camera_sonar.toml",
}
"""The example training config of each shipped model file (``--retrain``)."""
IDEAL = "_ideal"
"""The experiment's strategies fed the ideal sonar: ``<strategy>_ideal``."""
TRUTH = "truth"
"""The experiment's strategy that maps the ground-truth scans."""
IDEAL_SONAR_TOPICS = ("/ground_truth/sonar/left", "/ground_truth/sonar/right")
STUDY_REFERENCE_M = {"lidar": 2.12, "lidar_sonar": 0.036, "lidar_camera_sonar": 0.030}
"""RMSE the study reported on its real TurtleBot3 runs (its own scenes; not this recording)."""

SCORES = {
    "rmse_m": ("fov", "rmse_m"), "rmse_all_m": ("all", "rmse_m"), "mae_m": ("fov", "mae_m"),
    "detection_rate": ("fov", "detection_rate"),
    "rmse_camera_fov_m": ("camera_fov", "rmse_m"), "rmse_low_obstacles_m": ("low", "rmse_m"),
    "rmse_glass_m": ("glass", "rmse_m"), "rmse_single_surface_m": ("single_surface", "rmse_m"),
    "rmse_mixed_m": ("mixed", "rmse_m"),
}  # fmt: skip
"""``metrics.json`` key → (the experiment's metric, statistic)."""
BEAM_COUNTS = {"n_beams_fov": "fov", "n_beams_single_surface": "single_surface",
               "n_beams_low": "low", "n_beams_glass": "glass"}  # fmt: skip

TABLE_COLUMNS = (
    ("rmse_m", "RMSE FoV (m)"), ("rmse_all_m", "RMSE all (m)"),
    ("rmse_camera_fov_m", "RMSE cam FoV (m)"), ("rmse_low_obstacles_m", "RMSE low (m)"),
    ("rmse_glass_m", "RMSE glass (m)"), ("rmse_single_surface_m", "RMSE 1-surface (m)"),
    ("rmse_mixed_m", "RMSE mixed (m)"), ("mae_m", "MAE FoV (m)"), ("map_iou", "map IoU"),
)  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class DemoResult:
    out_dir: Path
    metrics: Mapping[str, Any]
    table: str
    wall_s: float


# --------------------------------------------------------------------------------------------
# The experiment, bound to one recording
# --------------------------------------------------------------------------------------------


def demo_experiment(
    recording: Path,
    *,
    max_frames: int | None = None,
    models_dir: Path | None = None,
    truth_map: Path | None = None,
    ideal_sonar: bool = True,
) -> ExperimentConfig:
    """:data:`DEMO_EXPERIMENT` over ``recording``: the mapper's grid that of ``truth_map`` (no
    map metric without one), the networks' files from ``models_dir``, the ideal-sonar strategies
    only with ``ideal_sonar``."""
    try:
        doc = tomllib.loads(DEMO_EXPERIMENT.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise FusionError(f"{DEMO_EXPERIMENT}: {err}") from err
    doc["experiment"] = {**doc["experiment"], "roles": {"test": [str(recording)]},
                         "max_frames": max_frames or 0}  # fmt: skip
    if truth_map is not None:
        ref = load_map_server(truth_map)
        h, w = ref.occupied.shape
        geometry = {"resolution_m": ref.resolution_m, "width": w, "height": h,
                    "origin_xy_m": list(ref.origin_xy_m)}  # fmt: skip
    else:
        doc["metrics"] = {k: v for k, v in doc["metrics"].items() if v["kind"] != "map"}
        geometry = {"origin_xy_m": [-1.0, -1.0], "width": 240, "height": 200,
                    "resolution_m": GridParams().resolution_m}  # fmt: skip
    for module in doc["shared_modules"]:
        if module["type"] == "grid_mapper":
            module["params"] = {**module.get("params", {}), **geometry}
    strategies = doc["strategies"]
    if not ideal_sonar:
        strategies = {k: v for k, v in strategies.items() if not k.endswith(IDEAL)}
    for s in strategies.values():
        for module in s.get("modules", []):
            params = module.get("params", {})
            if models_dir is not None and "model_path" in params:
                params["model_path"] = str(models_dir / Path(params["model_path"]).name)
    doc["strategies"] = strategies
    return experiment_from_dict(doc, source=str(DEMO_EXPERIMENT), base_dir=DEMO_EXPERIMENT.parent)


def _train_models(models_dir: Path, *, progress: bool) -> None:
    examples = PROJECT_ROOT / "examples" / "indoor"
    if not examples.is_dir():
        raise FusionError(f"--retrain needs the training configs of a source checkout ({examples}"
                          " is not here: an installed package)")  # fmt: skip
    for file, config in TRAIN_CONFIGS.items():
        spec = load_train_spec(examples / config)
        train_from_spec(replace(spec, out=models_dir / file), progress=progress)


def _sonar_filter(config: ExperimentConfig, strategy: str) -> SonarFilterParams:
    """The sonar filter of a strategy of the experiment (its first ``sonar_filter``)."""
    for module in config.strategy(strategy).pipeline["modules"]:
        if module["type"] == "sonar_filter":
            return SonarFilterParams(**module.get("params", {}))
    raise FusionError(f"{config.source}: strategy {strategy!r} has no sonar_filter")


# --------------------------------------------------------------------------------------------
# What the results say
# --------------------------------------------------------------------------------------------


def _beam_counts(result: SavedResult) -> dict[str, int]:
    import polars as pl

    df = pl.read_parquet(result.frames_path).filter(pl.col("key") == "n")
    totals = dict(df.group_by("metric").agg(pl.col("value").sum()).iter_rows())
    return {key: int(totals.get(metric, 0.0)) for key, metric in BEAM_COUNTS.items()}


def _p95_m(result: SavedResult, metric: str) -> float:
    import polars as pl

    df = pl.read_parquet(result.samples_path).filter(pl.col("metric") == metric)
    err = np.abs(df["pred_m"].to_numpy() - df["truth_m"].to_numpy())
    return float(np.percentile(err, 95)) if err.size else math.nan


def _scores(result: SavedResult) -> dict[str, Any]:
    row: dict[str, Any] = {key: result.summary.get(f"{metric}/{stat}", math.nan)
                           for key, (metric, stat) in SCORES.items()}  # fmt: skip
    row["p95_m"] = _p95_m(result, "fov")
    row.update(_beam_counts(result))
    return row


def _rows(metrics: Mapping[str, Mapping[str, Any]], cols: Any) -> list[str]:
    lines = ["| strategy | " + " | ".join(c[1] for c in cols) + " |",
             "|---|" + "---:|" * len(cols)]  # fmt: skip
    for name, row in metrics.items():
        cells = []
        for key, _ in cols:
            v = row.get(key, math.nan)
            cells.append("-" if v is None or not math.isfinite(float(v)) else f"{float(v):.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _table(metrics: Mapping[str, Mapping[str, Any]],
           ideal: Mapping[str, Mapping[str, Any]] | None = None,
           single_share: float = math.nan) -> str:  # fmt: skip
    lines = _rows(metrics, TABLE_COLUMNS)
    ref = ", ".join(f"{n} {v:g} m" for n, v in STUDY_REFERENCE_M.items())
    share = f" ({single_share:.0%} of the FoV beams here)" if math.isfinite(single_share) else ""
    lines += ["", "FoV: the beams inside the two sonar cones. 1-surface: beams whose cones one "
              f"surface fills (true ranges within 5 %){share}; mixed: the other FoV beams, "
              "where one sonar range cannot say where in the cone the echo is. The study "
              "reported (RMSE, its own real runs, not comparable beam for beam): "
              f"{ref}."]  # fmt: skip
    if ideal:
        lines += ["", "The same strategies fed the ideal sonar (/ground_truth/sonar/*: the same "
                  "echo without noise, spikes or dropouts):", ""]  # fmt: skip
        lines += _rows(ideal, TABLE_COLUMNS[:-1])
    return "\n".join(lines)


def _map_grid(result: SavedResult) -> Grid | None:
    npz = result.path / "map-map.npz"
    if not npz.is_file():
        return None
    with np.load(npz) as data:
        return Grid(stamp_ns=0, frame_id="map", resolution_m=float(data["resolution_m"]),
                    origin_xy_m=(float(data["origin_xy_m"][0]), float(data["origin_xy_m"][1])),
                    probability=data["probability"])  # fmt: skip


def _write_maps(results: Mapping[str, SavedResult], names: Sequence[str], out: Path) -> None:
    import cv2

    out.mkdir()
    for name in names:
        grid = _map_grid(results[name])
        if grid is not None:
            write_map_server(grid, out / name)
            cv2.imwrite(str(out / f"{name}.png"), grid_image(grid.probability))


# --------------------------------------------------------------------------------------------
# The fused recording
# --------------------------------------------------------------------------------------------


def _fused_scans(config: ExperimentConfig, strategy: str) -> dict[int, F32]:
    """The strategy's output scan of every frame, by stamp (the strategy run once more)."""
    job = plan_jobs(config, rrd=False, strategies=[strategy])[0]
    key = job.outputs["scan"]
    out: dict[int, F32] = {}
    with Runner(job_pipeline(job)) as runner:
        for n, result in enumerate(runner.frames(), start=1):
            product = result.products.get(key)
            if product is not None:
                scan = as_scan(product, result.stamp_ns)
                out[int(scan.stamp_ns)] = np.asarray(scan.ranges_m, dtype=np.float32)
            if job.max_frames and n >= job.max_frames:
                break
    return out


def _write_fused(src: Path, dst: Path, fused: Mapping[int, F32]) -> None:
    """Copy ``src`` into ``dst`` with ``/scan`` replaced by ``fused`` (the input untouched)."""
    with open_recording(src) as rec, McapWriter(dst, profile="ros2", overwrite=True) as out:
        for t in rec.topics:
            latched = t.name in ("/tf_static", "/ground_truth/map")
            out.add_topic(t.name, t.msgtype, latched=latched)
        store = out.typestore
        types = store.types
        for raw in rec.raw_messages():
            if raw.channel.topic != "/scan":
                out.write_raw(raw.channel.topic, raw.log_time_ns, raw.data)
                continue
            msg = rec.decoder("/scan").decode(raw.data)
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            scan = fused.get(stamp)
            ranges = np.asarray(msg.ranges, dtype=np.float32)
            if scan is not None:
                # no return reads 0.0, as the LDS driver reports it
                ranges = np.nan_to_num(scan, nan=0.0, posinf=0.0).astype(np.float32)
            header = types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](
                    sec=int(msg.header.stamp.sec), nanosec=int(msg.header.stamp.nanosec)
                ),
                frame_id=str(msg.header.frame_id),
            )
            out.write("/scan", raw.log_time_ns, types["sensor_msgs/msg/LaserScan"](
                header=header, angle_min=float(msg.angle_min), angle_max=float(msg.angle_max),
                angle_increment=float(msg.angle_increment),
                time_increment=float(msg.time_increment), scan_time=float(msg.scan_time),
                range_min=float(msg.range_min), range_max=float(msg.range_max), ranges=ranges,
                intensities=np.zeros(0, dtype=np.float32),
            ))  # fmt: skip


# --------------------------------------------------------------------------------------------
# The demo
# --------------------------------------------------------------------------------------------


def run_demo(
    out_dir: str | Path = "out/demo",
    *,
    recording: str | Path | None = None,
    generate: bool = False,
    retrain: bool = False,
    max_frames: int | None = None,
    models_dir: str | Path | None = None,
    rrd: bool = True,
    progress: bool = False,
) -> DemoResult:
    """Run the demo (see the module docstring) and return its metrics and table."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".demo-partial-", dir=out))
    try:
        if generate:
            src = work / "generated" / "generated_test.mcap"
            src.parent.mkdir()
            simulate_indoor(layout="test", duration_s=15.0, seed=7, out=src)
        else:
            src = Path(recording) if recording is not None else default_recording("test")
        if not src.exists():
            raise FusionError(f"{src}: no such recording")
        with open_recording(src) as rec:
            topics = {t.name for t in rec.topics}
        if "/ground_truth/scan" not in topics:
            raise FusionError(f"{src}: the demo needs /ground_truth/scan")
        models = Path(models_dir) if models_dir is not None else None
        if retrain:
            # The networks trained here go beside the demo's other outputs, never over the
            # shipped model files.
            models = models or out / "models"
            models.mkdir(parents=True, exist_ok=True)
            _train_models(models, progress=progress)
        map_yaml = src.with_name(src.stem + "_map.yaml")
        config = demo_experiment(
            src, max_frames=max_frames, models_dir=models,
            truth_map=map_yaml if map_yaml.exists() else None,
            ideal_sonar=all(t in topics for t in IDEAL_SONAR_TOPICS),
        )  # fmt: skip
        run_experiment(config, work / "experiment", rrd=rrd)
        results = {r.strategy: r for r in find_results(work / "experiment")}
        metrics = {name: _scores(results[name]) for name in STRATEGIES}
        ideal = {name: _scores(results[name + IDEAL]) for name in STRATEGIES
                 if name + IDEAL in results}  # fmt: skip
        counts = metrics["lidar"]  # the beams of each mask depend on the truth alone
        n_fov, n_single = counts["n_beams_fov"], counts["n_beams_single_surface"]
        single_share = n_single / n_fov if n_fov else math.nan
        map_scores: dict[str, dict[str, float]] = {}
        if map_yaml.exists():
            for name in (TRUTH, *STRATEGIES):
                s = results[name].summary
                map_scores[name] = {k: s[f"map/{k}"] for k in ("precision", "recall", "iou")}
                if name in metrics:
                    metrics[name]["map_iou"] = s["map/iou"]
        _write_maps(results, (TRUTH, *STRATEGIES), work / "maps")
        best = min((n for n in STRATEGIES if n != "lidar"),
                   key=lambda n: float(metrics[n]["rmse_m"]))  # fmt: skip
        _write_fused(src, work / "fused.mcap", _fused_scans(config, best))
        if rrd:
            (work / "experiment" / "rrd" / f"{src.stem}.rrd").replace(work / "demo.rrd")
        table = _table(metrics, ideal, single_share)
        sonar = _sonar_filter(config, "lidar_sonar")
        doc = {
            "recording": str(src),
            "frames": int(results["lidar"].manifest["frames"]),
            "fov": "sonar cones (rmse_m, mae_m); camera view (rmse_camera_fov_m)",
            "strategies": metrics,
            "ideal_sonar": ideal,
            "single_surface_share": single_share,
            "maps": map_scores,
            "best_strategy": best,
            "study_reference_rmse_m": STUDY_REFERENCE_M,
            "sonar_filter": {"window": sonar.window, "q": sonar.q, "r": sonar.r},
            "fused_mcap": "fused.mcap",
        }
        (work / "metrics.json").write_text(
            json.dumps(doc, indent=2, allow_nan=True) + "\n", encoding="utf-8"
        )
        (work / "table.md").write_text(table + "\n", encoding="utf-8")
        shutil.rmtree(work / "experiment")
        if generate:
            shutil.rmtree(work / "generated")
        # publish: rename every finished file into place (maps folder replaced as a whole)
        if (out / "maps").exists():
            shutil.rmtree(out / "maps")
        for item in sorted(work.iterdir()):
            item.replace(out / item.name)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return DemoResult(out_dir=out, metrics=doc, table=table,
                      wall_s=time.perf_counter() - t0)  # fmt: skip


@click.command(name="demo")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("out/demo"),
    show_default=True,
    help="Output folder.",
)
@click.option(
    "--recording",
    type=click.Path(exists=True, path_type=Path),
    default=None,
    help="A recording with ground truth (default: the shipped test recording).",
)
@click.option("--generate", is_flag=True, help="Simulate a fresh test-layout recording.")
@click.option("--retrain", is_flag=True, help="Train the networks (into OUT/models/) from the "
              "example configs instead of loading the shipped ones.")
@click.option("--max-frames", type=int, default=None, help="Only the first N scans.")
@click.option("--no-rrd", is_flag=True, help="Skip the Rerun recording.")
def demo(out_dir: Path, recording: Path | None, generate: bool, retrain: bool,
         max_frames: int | None, no_rrd: bool) -> None:  # fmt: skip
    """The indoor fusion demo: four strategies, RMSE table, maps, fused MCAP, Rerun."""
    if generate and recording is not None:
        raise click.UsageError("--generate and --recording exclude each other")
    result = run_demo(out_dir, recording=recording, generate=generate, retrain=retrain,
                      max_frames=max_frames, rrd=not no_rrd, progress=True)  # fmt: skip
    click.echo(result.table)
    click.echo(f"\nbest: {result.metrics['best_strategy']}; wrote {result.out_dir}/ "
               f"(demo.rrd, metrics.json, table.md, maps/, fused.mcap) in "
               f"{result.wall_s:.1f} s")  # fmt: skip
