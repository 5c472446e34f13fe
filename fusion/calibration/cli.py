"""``fusion-replay calibrate detect|solve|check``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import click

__all__ = ["calibrate"]


@click.group(name="calibrate")
def calibrate() -> None:
    """Extrinsic calibration of a rig with the four-hole board (MCPE, FCPE, PSE)."""


FIT_FACTOR = 10.0
"""A pair RMSE above this many times the pair's typical noise is a fit that failed."""


def _check_fit(rmse_m: Mapping[str, float], kinds: Mapping[str, str], *, method: str,
               max_rmse_m: float | None) -> None:
    """A converged solve whose residuals the sensors' noise cannot explain (a spoilt board
    location pulling a pair into a wrong minimum, too few constraints) is refused: one line,
    nothing written."""
    from fusion.calibration.errors import SolveError
    from fusion.calibration.solver import DEFAULT_SIGMA

    if max_rmse_m == 0:
        return
    for pair, value in rmse_m.items():
        if max_rmse_m is not None:
            limit = max_rmse_m
        else:
            names = pair.split("-")
            sigmas = [DEFAULT_SIGMA.get(kinds.get(n, ""), 0.02) for n in names]
            limit = FIT_FACTOR * math.sqrt(sum(s * s for s in sigmas))
        if not value <= limit:
            raise SolveError(method, f"the fit does not explain the detections: RMSE {pair} "
                             f"{value:.3f} m, above {limit:.3f} m (spoilt board locations? "
                             "--ransac-threshold-m 0.1 rejects them; --max-rmse-m sets the "
                             "limit); nothing written")


def _sigmas(values: tuple[str, ...]) -> dict[str, float]:
    out = {}
    for v in values:
        name, sep, num = v.partition("=")
        try:
            sigma = float(num)
        except ValueError:
            sigma = -1.0
        if not sep or not name or not sigma > 0:
            raise click.BadParameter(f"{v!r}: expected NAME=STD with STD > 0", param_hint="--sigma")
        out[name] = sigma
    return out


def _base_pose(text: str) -> tuple[Any, Any]:
    import numpy as np

    from fusion.calibration.geometry import matrix_of_quat

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    q = np.asarray(v[3:], dtype=np.float64)
    if len(v) != 7 or not np.isfinite(v).all() or not np.linalg.norm(q) > 1e-9:
        raise click.BadParameter(f"{text!r}: expected X,Y,Z,QX,QY,QZ,QW (7 numbers, a "
                                 "non-zero quaternion)", param_hint="--base-pose")
    return matrix_of_quat(q / np.linalg.norm(q)), np.asarray(v[:3], dtype=np.float64)


@calibrate.command(name="detect")
@click.argument("recording", type=click.Path(path_type=Path))
@click.option("--config", "config", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="The rig's detection pipeline (TOML with board_* modules; "
              "see examples/calibration/rig.toml).")
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Detections table to write (.parquet or .csv), for 'calibrate solve'.")
@click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Log every detection to this Rerun file.")
@click.option("--still-s", type=float, default=None,
              help="Seconds the board must stand still to make a location (default: the "
              "config's [calibration] still_s, else 1.0).")
def detect(*, recording: Path, config: Path, out: Path, rrd: Path | None,
           still_s: float | None) -> None:
    """Detect the board in every sensor's messages, accumulate the locations where it stood
    still, and write the detections table."""
    from fusion.calibration.detect import detect_recording
    from fusion.calibration.detections import write_detections
    from fusion.calibration.errors import DetectionError

    if out.suffix not in (".csv", ".parquet"):
        raise click.BadParameter(f"{out}: write .parquet or .csv", param_hint="--out")
    overrides = {"still_s": still_s} if still_s is not None else {}
    run = detect_recording(recording, config, rrd=rrd, overrides=overrides)
    acc = run.accumulated
    for s in acc.detections.sensors:
        if s.kind == "camera" and s.intrinsics is None and acc.found.get(s.name, 0) == 0 and \
                any(k.startswith(f"{s.name}: no intrinsics") for k in acc.rejected):
            raise DetectionError(recording, f"{s.name}: missing intrinsics (no CameraInfo on "
                                 "its camera_info input and no intrinsics_file)")
    if not acc.locations:
        raise DetectionError(recording, "no board location seen by two sensors (detections: "
                             + ", ".join(f"{n} {acc.found[n]}/{acc.messages[n]}"
                                         for n in acc.messages) + ")")
    write_detections(out, acc.detections)
    click.echo(f"{recording}: {run.frames} frames in {run.wall_s:.1f} s, "
               f"{len(acc.locations)} board locations")
    for s in acc.detections.sensors:
        click.echo(f"  {s.name:>9} ({s.kind}): board in {acc.found[s.name]} of "
                   f"{acc.messages[s.name]} messages, {int(s.seen.sum())} locations")
    for reason, n in sorted(acc.rejected.items()):
        click.echo(f"  rejected ({reason}): {n}")
    click.echo(f"wrote {out}" + (f" and {rrd}" if rrd is not None else ""))


@calibrate.command(name="solve")
@click.argument("detections", required=False,
                type=click.Path(dir_okay=False, path_type=Path))
@click.option("--lidar", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="A LiDAR's detections in Domhof et al.'s CSV layout (lidar1, lidar2, …).")
@click.option("--camera", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="A camera's 3D centres in that layout (camera1, …).")
@click.option("--depth", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="A depth camera's centres in that layout (depth1, …).")
@click.option("--radar", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="A radar's reflector detections in that layout (radar1, …).")
@click.option("--ignore", "ignore_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Domhof et al.'s ignored_measurements.yaml (sensor: [column, …]).")
@click.option("--method", type=click.Choice(["mcpe", "fcpe", "pse", "pse-known"]),
              default="pse", show_default=True,
              help="Domhof et al.'s solvers: pairwise (MCPE), fully connected (FCPE), joint pose "
                   "and structure with estimated (pse) or given (pse-known, --sigma) noise.")
@click.option("--reference", default="lidar1", show_default=True,
              help="The sensor every pose is given in.")
@click.option("--sigma", multiple=True, metavar="NAME=STD",
              help="pse-known: a sensor's standard deviation per axis (m; px for image "
                   "centres). Default per kind: LiDAR 0.02, depth 0.01, camera 0.01 (0.5 px), "
                   "radar 0.02.")
@click.option("--loss", type=click.Choice(["linear", "huber", "soft_l1", "cauchy", "arctan"]),
              default="linear", show_default=True, help="Robust loss of least_squares.")
@click.option("--loss-scale", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Where the robust loss bends: m for mcpe/fcpe (default 0.01), σ for pse "
                   "(default 3).")
@click.option("--ransac-threshold-m", type=float, default=None,
              help="Reject outlier board locations by RANSAC over locations with this "
                   "worst-pair RMS (m).")
@click.option("--radar-fov-deg", type=float, default=9.0, show_default=True,
              help="A 2D radar's elevation field of view (±); 0: no constraint.")
@click.option("--keep-bad-boards", is_flag=True,
              help="Do not drop four-centre detections that fail the spacing/square test.")
@click.option("--no-pixels", is_flag=True,
              help="PSE: use cameras' 3D (PnP) centres instead of their image centres.")
@click.option("--max-evaluations", type=click.IntRange(min=1), default=400, show_default=True,
              help="Per least-squares solve; a solve that needs more is reported as not "
                   "converged and nothing is written.")
@click.option("--max-rmse-m", type=click.FloatRange(min=0), default=None,
              help="Refuse (exit 2, nothing written) a result with a sensor pair's RMSE above "
                   "this (m) [default: 10 × the pair's typical noise, LiDAR and radar 0.02 m, "
                   "camera and depth 0.01 m; 0: no limit].")
@click.option("--base-frame", default=None,
              help="Also give every pose in this frame (base_link): the reference's pose in "
                   "it from --base-pose or --base-from.")
@click.option("--base-pose", default=None, metavar="X,Y,Z,QX,QY,QZ,QW",
              help="The reference's pose in --base-frame (m; quaternion x, y, z, w).")
@click.option("--base-from", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A recording whose tf_static holds the reference's pose in --base-frame.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Folder for calibration.json, .yaml, .urdf, tf_static.mcap.")
def solve(*, detections: Path | None, lidar: tuple[Path, ...], camera: tuple[Path, ...],
          depth: tuple[Path, ...], radar: tuple[Path, ...], ignore_file: Path | None,
          method: str, reference: str, sigma: tuple[str, ...], loss: str,
          loss_scale: float | None, ransac_threshold_m: float | None, radar_fov_deg: float,
          keep_bad_boards: bool, no_pixels: bool, max_evaluations: int,
          max_rmse_m: float | None, base_frame: str | None,
          base_pose: str | None, base_from: Path | None, out_dir: Path) -> None:
    """Solve every sensor's pose in the reference from board detections (a table written by
    'calibrate detect', or CSV files given by kind) and write the calibration folder."""
    from fusion.calibration.detections import (
        DetectionSet,
        apply_ignore_file,
        read_detections,
        reject_bad_boards,
        sensors_from_files,
    )
    from fusion.calibration.output import write_calibration
    from fusion.calibration.result import (
        calibration_of,
        reference_in_base_from_recording,
        with_base,
    )
    from fusion.calibration.robust import ransac_locations
    from fusion.calibration.solver import SolveOptions, solve_extrinsics

    if detections is None and not (lidar or camera or depth or radar):
        raise click.UsageError("give a detections table or --lidar/--camera/--radar files")
    if (base_frame is None) != (base_pose is None and base_from is None) or \
            (base_pose is not None and base_from is not None):
        raise click.UsageError("--base-frame needs one of --base-pose and --base-from")
    base = _base_pose(base_pose) if base_pose is not None else None
    sensors = list(read_detections(detections).sensors) if detections is not None else []
    sensors += sensors_from_files(lidar=lidar, camera=camera, radar=radar, depth=depth)
    dets = DetectionSet(sensors=tuple(sensors))
    if ignore_file is not None:
        dets = apply_ignore_file(ignore_file, dets)
    if not keep_bad_boards:
        dets = reject_bad_boards(dets)
    options = SolveOptions(method=method, reference=reference,  # type: ignore[arg-type]
                           sigmas=_sigmas(sigma), loss=loss,  # type: ignore[arg-type]
                           loss_scale=loss_scale,
                           use_pixels=not no_pixels, max_nfev=max_evaluations,
                           radar_elevation_fov_deg=radar_fov_deg if radar_fov_deg > 0 else None)
    locations = None
    if ransac_threshold_m is not None:
        locations = ransac_locations(dets, options, threshold_m=ransac_threshold_m)
    sol = solve_extrinsics(dets, options, locations)
    calib = calibration_of(sol, dets)
    _check_fit(calib.rmse_m, {s.name: s.kind for s in dets.sensors}, method=method,
               max_rmse_m=max_rmse_m)
    if base_frame is not None:
        if base is None and base_from is not None:
            base = reference_in_base_from_recording(base_from, base_frame, calib.reference_frame)
        if base is not None:
            calib = with_base(calib, base_frame, *base)
    paths = write_calibration(calib, out_dir)
    click.echo(f"{method}: {len(calib.locations)} board locations, {len(dets.sensors)} sensors, "
               f"reference {reference}, {sol.wall_s:.2f} s")
    if calib.rejected_locations:
        click.echo(f"  rejected locations: {', '.join(map(str, calib.rejected_locations))}")
    for reason, n in sorted(calib.rejected.items()):
        click.echo(f"  rejected detections ({reason}): {n}")
    for p in calib.sensors.values():
        t = ", ".join(f"{v:+.4f}" for v in p.translation_m)
        q = ", ".join(f"{v:+.5f}" for v in p.rotation_xyzw)
        ts = max(p.translation_std_m) * 1000
        rs = max(p.rotation_std_deg)
        click.echo(f"  {p.name:>9}: t [{t}] m  q [{q}]  ±{ts:.1f} mm ±{rs:.3f}°  "
                   f"({p.locations} locations)")
    for pair, v in calib.rmse_m.items():
        click.echo(f"  RMSE {pair}: {v:.5f} m")
    for cam, v in calib.reprojection_px.items():
        click.echo(f"  reprojection {cam}: {v:.3f} px")
    click.echo(f"wrote {paths['json'].parent}/ (calibration.json, .yaml, .urdf, tf_static.mcap)")



@calibrate.command(name="check")
@click.argument("recording", type=click.Path(path_type=Path))
@click.argument("calib", type=click.Path(path_type=Path))
@click.option("--config", "config", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="The rig's detection pipeline (default: board modules for the "
              "calibration's sensors on the topics in their frames).")
@click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Log the LiDAR projected onto every image (at each board location) and the "
              "detections to this Rerun file.")
@click.option("--still-s", type=float, default=None,
              help="Seconds the board must stand still to make a location.")
@click.option("--json", "as_json", is_flag=True, help="Print the errors as JSON.")
def check(*, recording: Path, calib: Path, config: Path | None, rrd: Path | None,
          still_s: float | None, as_json: bool) -> None:
    """Check a calibration on a recording: detect the board again, map every sensor's centres
    into each camera with the calibration and report the reprojection error (px)."""
    import json

    from fusion.calibration.check import check_calibration

    result = check_calibration(recording, calib, config=config, rrd=rrd, still_s=still_s)
    if as_json:
        click.echo(json.dumps(result.as_dict(), indent=2))
        return
    click.echo(f"{recording}: {result.frames} frames, {result.locations} board locations; "
               f"calibration {calib}")
    for p in result.pairs:
        click.echo(f"  {p.sensor:>9} → {p.camera:<9} {p.overall_px:7.3f} px RMS over "
                   f"{len(p.locations)} locations (worst {float(p.rms_px.max()):.3f} px)")
    if not result.pairs:
        click.echo("  no location seen by a camera and another sensor")
    else:
        click.echo(f"  overall: {result.overall_px:.3f} px RMS")
    if rrd is not None:
        click.echo(f"wrote {rrd} (LiDAR on the images at {result.logged_frames} locations)")


@calibrate.command(name="intrinsics")
@click.argument("source", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--topic", default=None, help="The image topic when SOURCE is a recording.")
@click.option("--pattern", type=click.Choice(["checkerboard", "circles", "acircles"]),
              default="checkerboard", show_default=True,
              help="The target: a checkerboard, a symmetric or an asymmetric circle grid.")
@click.option("--cols", type=click.IntRange(min=2), default=9, show_default=True,
              help="Inner corners (or circles) per row.")
@click.option("--rows", type=click.IntRange(min=2), default=6, show_default=True,
              help="Inner corners (or circles) per column.")
@click.option("--square-m", type=float, default=0.06, show_default=True,
              help="Square size (circle spacing) in metres.")
@click.option("--radial", type=click.IntRange(2, 3), default=2, show_default=True,
              help="Radial distortion coefficients to fit (2: k3 = 0).")
@click.option("--camera-name", default="camera", show_default=True,
              help="camera_name in the CameraInfo YAML.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="CameraInfo YAML to write.")
def intrinsics(*, source: tuple[Path, ...], topic: str | None, pattern: str, cols: int,
               rows: int, square_m: float, radial: int, camera_name: str, out: Path) -> None:
    """Intrinsics by Zhang's method from checkerboard or circle-grid views (an image topic of
    a recording, or image files / folders): camera matrix, distortion, their standard
    deviations and every view's reprojection error, written as a ROS CameraInfo YAML."""
    from fusion.calibration.errors import DetectionError
    from fusion.calibration.intrinsics import (
        Pattern,
        calibrate_intrinsics,
        camera_info_yaml,
        views_from_files,
        views_from_recording,
    )

    spec = Pattern(kind=pattern, cols=cols, rows=rows, spacing_m=square_m)  # type: ignore[arg-type]
    images = {".png", ".jpg", ".jpeg", ".bmp"}
    if topic is not None:
        if len(source) != 1:
            raise click.UsageError("--topic reads one recording")
        views = views_from_recording(source[0], topic)
    elif all(p.is_dir() or p.suffix.lower() in images for p in source):
        views = views_from_files(source)
    else:
        raise DetectionError(source[0], "a recording needs --topic (the image topic)")
    label = f"{source[0]} {topic}" if topic else str(source[0])
    result = calibrate_intrinsics(views, spec, source=label, radial=radial)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(camera_info_yaml(result, camera_name=camera_name))
    tmp.replace(out)
    k, d = result.intrinsics.k, result.intrinsics.dist
    sk, sd = result.std_k, result.std_dist
    click.echo(f"{label}: {len(result.views)} of {len(views)} views, RMS reprojection "
               f"{result.rms_px:.3f} px")
    for name, value, std in (("fx", k[0, 0], sk[0]), ("fy", k[1, 1], sk[1]),
                             ("cx", k[0, 2], sk[2]), ("cy", k[1, 2], sk[3])):
        click.echo(f"  {name} {value:10.3f} ± {std:.3f} px")
    for i, name in enumerate(("k1", "k2", "p1", "p2", "k3")):
        click.echo(f"  {name} {d[i]:+10.5f} ± {sd[i]:.5f}")
    worst = max(range(len(result.views)), key=lambda i: float(result.per_view_px[i]))
    click.echo(f"  per view: {', '.join(f'{e:.3f}' for e in result.per_view_px)} px (worst "
               f"{result.views[worst]})")
    for name, why in result.rejected.items():
        click.echo(f"  rejected {name}: {why}")
    click.echo(f"wrote {out}")
