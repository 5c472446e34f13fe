"""``fusion-replay simulate``: generate recordings with the simulators."""

from __future__ import annotations

from pathlib import Path

import click

from replay.simulate.errors import SimulationError
from replay.simulate.indoor import simulate_indoor
from replay.simulate.indoor_world import LAYOUTS

__all__ = ["simulate"]


@click.group(name="simulate")
def simulate() -> None:
    """Generate recordings (real message types, ground truth in the same file)."""


@simulate.command(name="indoor")
@click.option(
    "--protocol",
    type=click.Choice(["moving", "study"]),
    default="moving",
    show_default=True,
    help="moving: the robot drives a loop through the room (one recording); study: the indoor "
    "study's stationary captures, one obstacle in front of the robot per scene, one recording "
    "per scene written into the folder --out (--layout train or test: the training or test "
    "rooms; docs/indoor_study.md).",
)
@click.option(
    "--layout",
    type=click.Choice(sorted(LAYOUTS)),
    default="train",
    show_default=True,
    help="Room to drive through: train on one, test on the other, or random (a randomised "
    "training room drawn from --seed).",
)
@click.option(
    "--duration-s", type=float, default=None,
    help="Simulated seconds [default: 20; with --protocol study, 3 per scene].",
)
@click.option(
    "--seed", type=int, default=0, show_default=True,
    help="Seeds every noise source (and, with --layout random, the room).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["mcap", "bag"]),
    default="mcap",
    show_default=True,
    help="mcap: ROS2 Humble CDR; bag: ROS1 Noetic (lz4 chunks).",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    required=True,
    help="Recording to write (atomically); with --protocol study, the folder to write into.",
)
@click.option(
    "--map-out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Prefix of the map_server PGM/YAML [default: <out without suffix>_map].",
)
@click.option("--rooms", type=int, default=None,
              help="--protocol study: how many rooms [default: 8 train, 3 test].")
@click.option("--scenes", type=int, default=None,
              help="--protocol study: scenes per room [default: 18 train, 9 test].")
@click.option("--overwrite", is_flag=True, help="Replace existing files.")
def indoor(
    *,
    protocol: str,
    layout: str,
    duration_s: float | None,
    rooms: int | None,
    scenes: int | None,
    seed: int,
    fmt: str,
    out: Path,
    map_out: Path | None,
    overwrite: bool,
) -> None:
    """A TurtleBot3-like robot with LiDAR, two sonars and a depth camera, among glass panels,
    low obstacles and curtains."""
    if protocol == "study":
        _study(layout=layout, duration_s=duration_s, seed=seed, fmt=fmt, out=out,
               map_out=map_out, rooms=rooms, scenes=scenes, overwrite=overwrite)  # fmt: skip
        return
    if rooms is not None or scenes is not None:
        raise SimulationError("--rooms and --scenes need --protocol study")
    if out.is_dir():
        raise SimulationError(f"{out}: is a folder; --out names the recording to write (a "
                              "folder only with --protocol study)")
    summary = simulate_indoor(
        layout=layout,
        duration_s=20.0 if duration_s is None else duration_s,
        seed=seed,
        out=out,
        fmt="bag" if fmt == "bag" else "mcap",
        map_out=map_out,
        overwrite=overwrite,
        progress=True,
    )
    total = sum(summary.message_counts.values())
    click.echo(
        f"{summary.path}: {summary.layout} layout, {summary.duration_s:g} s, seed {summary.seed}, "
        f"{total} messages, {summary.size_bytes / 1e6:.2f} MB"
    )
    click.echo(f"map: {summary.map_pgm} + {summary.map_yaml}")


def _study(*, layout: str, duration_s: float | None, seed: int, fmt: str, out: Path,
           map_out: Path | None, rooms: int | None, scenes: int | None,
           overwrite: bool) -> None:  # fmt: skip
    from replay.simulate.study import CAPTURE_S, simulate_study

    if layout not in ("train", "test"):
        raise SimulationError(f"--protocol study: --layout must be train or test, not {layout!r}")
    if map_out is not None:
        raise SimulationError("--protocol study writes each scene's map beside it: drop --map-out")
    summaries = simulate_study(
        split=layout, out_dir=out, seed=seed,
        duration_s=CAPTURE_S if duration_s is None else duration_s, rooms=rooms, scenes=scenes,
        fmt="bag" if fmt == "bag" else "mcap", overwrite=overwrite, progress=True,
    )  # fmt: skip
    size = sum(s.size_bytes for s in summaries)
    click.echo(
        f"{out}: {len(summaries)} study {layout} scenes, {summaries[0].duration_s:g} s each, "
        f"seed {seed}, {size / 1e6:.2f} MB (scenes.csv describes them)"
    )


@simulate.command(name="rig")
@click.option("--locations", type=click.IntRange(1, 500), default=12, show_default=True,
              help="Board locations (some seen by only some sensors).")
@click.option("--still-s", type=float, default=1.5, show_default=True,
              help="Seconds the board stands still at each location.")
@click.option("--move-s", type=float, default=1.0, show_default=True,
              help="Seconds it moves between locations.")
@click.option("--checkerboard-views", type=click.IntRange(0, 100), default=8, show_default=True,
              help="Checkerboard images per camera for intrinsics.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seeds the mounts' errors, the board locations and every noise.")
@click.option("--path", "board_path", type=click.Choice(["sweep", "random"]), default="sweep",
              show_default=True, help="The board's path: an operator's passes across the "
              "field of view, or random locations in front.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="MCAP to write (atomically).")
@click.option("--overwrite", is_flag=True, help="Replace an existing file.")
def rig(*, locations: int, still_s: float, move_s: float, checkerboard_views: int, seed: int,
        board_path: str, out: Path, overwrite: bool) -> None:
    """The six-sensor calibration rig (16-line LiDAR, four cameras, a depth camera) and the
    four-hole board; true mounts on /ground_truth/tf_static."""
    from replay.simulate.rig_render import simulate_rig

    summary = simulate_rig(out=out, seed=seed, locations=locations, still_s=still_s,
                           move_s=move_s, overwrite=overwrite,
                           checkerboard_views=checkerboard_views, board_path=board_path)
    total = sum(summary.message_counts.values())
    click.echo(f"{summary.path}: {locations} board locations, seed {seed}, {total} messages, "
               f"{summary.size_bytes / 1e6:.1f} MB")
    for sensor, seen in summary.seen.items():
        click.echo(f"  {sensor}: sees {len(seen)} locations")


@simulate.command(name="driving")
@click.option("--scene", type=click.Choice(["day", "night"]), default="day", show_default=True,
              help="Lighting, image noise and the detectors' day or night profile.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seeds the traffic (the same for day and night) and every noise source.")
@click.option("--duration-s", type=click.FloatRange(min=0.0, min_open=True, max=600.0),
              default=60.0, show_default=True, help="Simulated seconds.")
@click.option("--image-hz", type=click.Choice(["0", "1", "2", "3", "5", "6", "10", "15", "30"]),
              default="5", show_default=True,
              help="Camera image rate (JPEG; 0: none); detections and ground truth stay at 30 Hz.")
@click.option("--raw-image", is_flag=True, help="Also write /camera/image (rgb8).")
@click.option("--no-points", is_flag=True,
              help="Leave out /lidar/points (detections and ground truth stay): with "
              "--image-hz 0 a drive is ~10 MB a minute, for tracking experiments.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Recording to write (atomically).")
@click.option("--overwrite", is_flag=True, help="Replace an existing file.")
def driving(*, scene: str, seed: int, duration_s: float, image_hz: str, raw_image: bool,
            no_points: bool, out: Path, overwrite: bool) -> None:
    """An ego car on an urban road with cars, pedestrians and cyclists: 16-line LiDAR, camera,
    camera and LiDAR detector models, ground truth (the driving topic contract)."""
    from replay.simulate.driving import simulate_driving

    s = simulate_driving(scene=scene, seed=seed, duration_s=duration_s, out=out,
                         image_hz=int(image_hz), raw_image=raw_image, points=not no_points,
                         overwrite=overwrite)
    total = sum(s.message_counts.values())
    click.echo(f"{s.path}: {s.scene} drive, {s.duration_s:g} s, seed {s.seed}, {s.actors} "
               f"actors, {total} messages, {s.size_bytes / 1e6:.1f} MB")


def _register_aliases() -> None:
    # `simulate kitti` converted files; it is `convert kitti` now. The old name stays, hidden,
    # for one release.
    from replay.convert.kitti import kitti

    alias = click.Command(name="kitti", params=kitti.params, callback=kitti.callback,
                          help=kitti.help, hidden=True, deprecated=True)
    simulate.add_command(alias)


_register_aliases()


@simulate.command(name="localization")
@click.option("--duration-s", type=float, default=120.0, show_default=True,
              help="Simulated seconds.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds every noise source.")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Recording to write (MCAP, atomically).")
@click.option("--overwrite", is_flag=True, help="Replace an existing recording.")
def localization(duration_s: float, seed: int, out: Path, overwrite: bool) -> None:
    """A wheeled robot: drifting wheel odometry, an IMU with bias and gravity, ground truth."""
    from replay.simulate.localization import simulate_localization

    summary = simulate_localization(out, duration_s=duration_s, seed=seed, overwrite=overwrite)
    counts = ", ".join(f"{k} {v}" for k, v in summary.message_counts.items())
    click.echo(f"{summary.path}: {summary.duration_s:.0f} s, seed {seed} ({counts}); wheel "
               f"odometry ends {summary.odometry_final_error_m:.2f} m from the truth")
