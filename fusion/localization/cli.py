"""``fusion-replay localize``: a recording through robot_localization's EKF or UKF."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path

import click

from replay.errors import WARNING_PREFIX

__all__ = ["localize"]


@click.command(name="localize")
@click.argument("recordings", nargs=-1, required=True,
                type=click.Path(path_type=Path, dir_okay=True))
@click.option("--params", "params_path", required=True,
              type=click.Path(path_type=Path, dir_okay=False),
              help="robot_localization parameter file (ROS1 flat, under a node, or ROS2).")
@click.option("--filter", "filter_type", type=click.Choice(["ekf", "ukf"]), default=None,
              help="Filter to run (default: the file's filter_type, else ekf).")
@click.option("--node", default=None, help="Node of the parameter file to use.")
@click.option("--static-tf", "static_tf", multiple=True, metavar="'X Y Z YAW PITCH ROLL P C'",
              help="A static transform the recording lacks, as static_transform_publisher "
                   "takes it (or 'x y z qx qy qz qw parent child'); repeatable.")
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Folder for filtered.mcap, filtered.tum and summary.json.")
@click.option("--rrd", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write a Rerun .rrd: raw odometry, fused pose, covariance ellipsoids.")
def localize(recordings: Sequence[Path], params_path: Path, filter_type: str | None,
             node: str | None, static_tf: Sequence[str], out_dir: Path,
             rrd: Path | None) -> None:
    """Fuse odometry, IMU, pose and twist inputs as robot_localization's ekf/ukf node would."""
    from fusion.localization.outputs import (
        FILTERED_TOPIC,
        tum_text,
        write_filtered_mcap,
        write_summary,
    )
    from fusion.localization.params import read_params_file
    from fusion.localization.run import check_topics, localize_recording, parse_static_tf
    from replay import progress
    from replay.outputs import prepare_dir, prepare_file, write_text_atomic
    from replay.sources import open_recording

    params = read_params_file(params_path, node=node)
    config = params.config
    if filter_type is not None:
        config = dataclasses.replace(config, filter_type=filter_type)
    statics = [parse_static_tf(s) for s in static_tf]
    if params.ignored_nodes:
        click.echo(f"{WARNING_PREFIX}{params_path}: using node {params.node!r}; ignored "
                   f"node(s): {', '.join(params.ignored_nodes)}", err=True)
    if params.ignored_keys:
        click.echo(f"{WARNING_PREFIX}{params_path}: ignored (not reproduced offline): "
                   f"{', '.join(params.ignored_keys)}", err=True)
    for sensor in config.sensors:
        if not any(sensor.config):
            click.echo(f"{WARNING_PREFIX}{params_path}: {sensor.name} ({sensor.topic}) has every "
                       f"{sensor.name}_config entry false: it is not used", err=True)
    rec = open_recording(list(recordings))
    with rec:
        label = " + ".join(p.name for p in rec.paths)
        input_has_tf = any(t.name == "/tf" for t in rec.topics)
        check_topics(rec, config, label=label)
        prepare_dir(out_dir)
        if rrd is not None:
            prepare_file(rrd).unlink(missing_ok=True)
        started = time.perf_counter()
        total = rec.duration_ns
        first = rec.start_ns or 0
        from tqdm import tqdm

        with tqdm(total=max(total, 1) / 1e9, unit="s", desc=f"localize ({config.filter_type})",
                  leave=False, disable=not progress.show_bar(),
                  bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
                  ) as bar:
            done = [0.0]

            def advance(t_ns: int) -> None:
                now = (t_ns - first) / 1e9
                if now - done[0] >= 1.0:
                    bar.update(now - done[0])
                    done[0] = now

            result = localize_recording(rec, config, static_transforms=statics,
                                        on_progress=advance)
        elapsed = time.perf_counter() - started
    if not result.states:
        raise click.ClickException(
            f"{label}: the filter published nothing ({result.received} messages received, "
            f"{result.measurements} measurements)"
        )
    for topic, frames in sorted(result.missing_tf.items()):
        click.echo(f"{WARNING_PREFIX}{topic}: no transform {frames} in the recording or "
                   "--static-tf; those measurements were dropped", err=True)
    if result.bad_covariance:
        click.echo(f"{WARNING_PREFIX}{result.bad_covariance} message part(s) with a non-finite "
                   "covariance were dropped", err=True)
    if result.dropped_old:
        click.echo(f"{WARNING_PREFIX}{result.dropped_old} message part(s) older than their "
                   "topic's previous one were dropped (as robot_localization does)", err=True)
    write_filtered_mcap(out_dir / "filtered.mcap", result.states, config)
    write_text_atomic(out_dir / "filtered.tum", tum_text(result.states))
    final = result.states[-1]
    x, y, z = final.position_m
    summary = {
        "recordings": [str(p) for p in recordings],
        "params": str(params_path),
        "node": params.node,
        "filter": config.filter_type,
        "ignored_keys": list(params.ignored_keys),
        "ignored_nodes": list(params.ignored_nodes),
        "estimates": len(result.states),
        "messages": result.received,
        "measurements": result.measurements,
        "rejected": result.rejected,
        "duration_s": result.duration_s,
        "elapsed_s": elapsed,
        "final_stamp_ns": final.stamp_ns,
        "final_position_m": [x, y, z],
        "final_rpy_rad": [float(v) for v in final.state[3:6]],
    }
    write_summary(out_dir / "summary.json", summary)
    if rrd is not None:
        from replay.viewing import view_recording

        with open_recording([*recordings, out_dir / "filtered.mcap"]) as both:
            topics = [*result.raw_odometry, FILTERED_TOPIC]
            if not input_has_tf:
                # the fused odom -> base_link places the base (and the sensors under it) in the
                # 3D view; where the input has its own /tf, that tree is the recording's
                topics.append("/tf")
            view_recording(both, topics=topics, rrd_path=rrd, progress=True,
                           attach=statics, timeline="log")
    speed = result.duration_s / elapsed if elapsed > 0 else float("inf")
    click.echo(
        f"{config.filter_type}: {len(result.states)} estimates over {result.duration_s:.1f} s "
        f"({speed:.0f}× real time); final position ({x:.4f}, {y:.4f}, {z:.4f}) m "
        f"→ {out_dir}"
    )
