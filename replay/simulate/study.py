"""The indoor study's own protocol (its sections 3.4 and 4): stationary captures of one obstacle
standing in front of the robot, the room behind it.

A *scene* is one capture: the robot stands still at a spot of a room, and in front of it stands
the obstacle under test at a distance drawn in 0.2-1.5 m (measured, as with a tape, from the
robot's front sensors — the sonars at x = 0.085 m in ``base_link`` — to the obstacle along a
bearing within ±15° of the heading; the LiDAR, 0.149 m further back, reads 0.35-1.65 m), its
surface turned up to ±30° from facing the robot, and the room's walls and furniture behind it
(at least :data:`MIN_BEHIND_M` behind the obstacle along the bearing). Obstacles
(:data:`KINDS`):

==============  ==========================================================================
kind            what stands there (materials and visibilities of :mod:`.indoor`)
==============  ==========================================================================
``glass``       a glass panel 0.8-1.6 m wide, 2 m tall (the LiDAR sees through it)
``insect_mesh`` a fly screen: a ``mesh`` panel 0.7-1.2 m wide, 2 m tall, between two 4 cm posts
``curtain_mesh`` a sheer curtain: ``mesh`` in 6-10 folds (3-6 cm deep), 1.0-1.8 m wide, 1.8 m tall
``low_box``     a box 0.25-0.5 m wide, 0.2-0.4 m deep, 0.10 m tall (below the LiDAR plane)
``plain_wall``  a plain board 0.8-1.6 m wide, 2 m tall, seen by every sensor
==============  ==========================================================================

The kinds come in the study's roughly equal thirds, in a fixed cycle of nine per room
(:data:`KIND_CYCLE`): a third glass (the LiDAR misses it), a third obstacles the LiDAR misses
or half-misses but the camera sees (insect mesh, curtain mesh, low box), a third plain boards.
The simulator has one ``mesh`` material, so the insect mesh and the curtain differ in shape
(framed and flat; folded), not in weave.

Rooms (:func:`study_room`): rectangles 5-9 m × 4-7 m with 1-3 cabinets against the walls. The
training rooms and the test rooms are different rooms (drawn from disjoint seeds), as the
study's training and test data came from different places: :data:`SPLITS` gives 8 training
rooms of 18 scenes and 3 test rooms of 9. Rooms and scenes are fixed (a scene's geometry
depends only on its split, room and index); the run's ``seed`` draws the sensor noise, each scene
its own stream.

Sensors, noise models and ground truth are those of every indoor run (:mod:`.indoor`): the
robot simply does not move (:meth:`Trajectory.stationary`). The study's 60 one-degree beams in
the camera's view are :data:`STUDY_WINDOW_RAD`, ±30° about the heading (61 beams); the sonar
cones of this robot cover ±25° of them.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from replay.simulate.errors import SimulationError
from replay.simulate.indoor import (
    LIDAR_MOUNT,
    SONAR_MOUNTS,
    Format,
    SimulationSummary,
    write_run,
)
from replay.simulate.indoor_world import ROBOT_RADIUS_M, IndoorWorld, Material, Segment, Trajectory

__all__ = [
    "CAPTURE_S",
    "KINDS",
    "KIND_CYCLE",
    "SPLITS",
    "STUDY_WINDOW_RAD",
    "StudyRoom",
    "StudyScene",
    "scene_from_name",
    "scene_names",
    "simulate_study",
    "study_room",
    "study_scene",
    "study_scenes",
]

FloatArray = npt.NDArray[np.float64]

KINDS = ("glass", "insect_mesh", "curtain_mesh", "low_box", "plain_wall")
KIND_CYCLE = (
    "glass", "plain_wall", "insect_mesh",
    "glass", "plain_wall", "curtain_mesh",
    "glass", "plain_wall", "low_box",
)  # fmt: skip
"""The kind of scene ``k`` of a room is ``KIND_CYCLE[k % 9]``: thirds of glass, of obstacles the
LiDAR misses but the camera sees, and of plain boards."""
SPLITS: dict[str, tuple[int, int]] = {"train": (8, 18), "test": (3, 9)}
"""Split → (rooms, scenes per room) by default."""
SPLIT_CODE = {"train": 0, "test": 1}
STUDY_TAG = 0x57D7
"""Mixed into every seed of this module (rooms, scenes, noise)."""
CAPTURE_S = 3.0
"""Default length of a capture: 15 scans, 45 readings per sonar, 30 depth clouds."""
STUDY_WINDOW_RAD = (-0.5236, 0.5236)
"""The study's ~60 one-degree beams inside the camera's horizontal view, in ``base_scan``: ±30°
(61 beams; the bounds sit just outside ±30° so both edge beams count)."""

DISTANCE_M = (0.2, 1.5)
BEARING_RAD = math.radians(15.0)
TURN_RAD = math.radians(30.0)
MIN_BEHIND_M = 0.5
"""The room surface along the bearing lies at least this far behind the obstacle."""
FRONT_X_M = SONAR_MOUNTS["left"].xyz_m[0]
"""Where distances are measured from: the front sensors (x in ``base_link``)."""
ROBOT_CLEAR_M = 0.02
"""An obstacle keeps this far outside the robot's footprint circle."""


@dataclass(frozen=True, slots=True, kw_only=True)
class StudyRoom:
    """A room of the study protocol: walls and cabinets (no obstacle under test)."""

    split: str
    index: int
    bounds_m: tuple[float, float, float, float]
    segments: tuple[Segment, ...]
    filled_boxes_m: tuple[tuple[float, float, float, float], ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class StudyScene:
    """One stationary capture: the room, the obstacle in front, where the robot stands."""

    split: str
    room: int
    index: int
    kind: str
    distance_m: float
    """From the front sensors to the obstacle along ``bearing_rad``."""
    bearing_rad: float
    """Of the obstacle's reference point, from the robot's heading (left positive)."""
    turn_rad: float
    """The obstacle's surface turned from facing the robot."""
    width_m: float
    behind_m: float
    """The room surface along the bearing, measured from the front sensors."""
    robot_xy: tuple[float, float]
    robot_yaw_rad: float
    world: IndoorWorld

    @property
    def name(self) -> str:
        """``study_<split>_r<room>_s<scene>_<kind>`` (the recording's stem)."""
        return f"study_{self.split}_r{self.room}_s{self.index:02d}_{self.kind}"


def _split_code(split: str) -> int:
    code = SPLIT_CODE.get(split)
    if code is None:
        raise SimulationError(f"unknown study split {split!r} (train or test)")
    return code


def _wall(a: tuple[float, float], b: tuple[float, float], material: Material,
          top_m: float) -> Segment:  # fmt: skip
    return Segment(start_xy=a, end_xy=b, material=material, z_max_m=top_m)


def _box_segments(center: FloatArray, along: float, half_w: float, half_d: float,
                  material: Material, top_m: float) -> list[Segment]:  # fmt: skip
    """A box turned by ``along`` (its width along that direction)."""
    u = np.array([math.cos(along), math.sin(along)])
    n = np.array([-u[1], u[0]])
    corners = [center + sx * half_w * u + sy * half_d * n
               for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]  # fmt: skip
    pts = [(float(c[0]), float(c[1])) for c in corners]
    return [_wall(pts[i], pts[(i + 1) % 4], material, top_m) for i in range(4)]


def study_room(split: str, index: int) -> StudyRoom:
    """Room ``index`` of a split (fixed: the same split and index give the same room)."""
    code = _split_code(split)
    if index < 0:
        raise SimulationError(f"room index must be non-negative, got {index}")
    rng = np.random.default_rng(np.random.SeedSequence([STUDY_TAG, code, index]))
    width, height = float(rng.uniform(5.0, 9.0)), float(rng.uniform(4.0, 7.0))
    segments = [
        _wall((0.0, 0.0), (width, 0.0), "wall", 2.0),
        _wall((width, 0.0), (width, height), "wall", 2.0),
        _wall((width, height), (0.0, height), "wall", 2.0),
        _wall((0.0, height), (0.0, 0.0), "wall", 2.0),
    ]
    filled: list[tuple[float, float, float, float]] = []
    for _k in range(int(rng.integers(1, 4))):
        side = int(rng.integers(4))
        length, depth = float(rng.uniform(0.8, 1.8)), float(rng.uniform(0.35, 0.6))
        span = width if side % 2 == 0 else height
        at = float(rng.uniform(0.15, 0.85)) * span
        lo, hi = max(0.05, at - length / 2), min(span - 0.05, at + length / 2)
        if side == 0:
            box = (lo, 0.02, hi, 0.02 + depth)
        elif side == 2:
            box = (lo, height - 0.02 - depth, hi, height - 0.02)
        elif side == 1:
            box = (width - 0.02 - depth, lo, width - 0.02, hi)
        else:
            box = (0.02, lo, 0.02 + depth, hi)
        if any(not (box[2] < f[0] or f[2] < box[0] or box[3] < f[1] or f[3] < box[1])
               for f in filled):  # fmt: skip
            continue
        x0, y0, x1, y1 = box
        filled.append(box)
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        segments += [_wall(corners[i], corners[(i + 1) % 4], "wall", 1.2) for i in range(4)]
    return StudyRoom(split=split, index=index, bounds_m=(0.0, 0.0, width, height),
                     segments=tuple(segments), filled_boxes_m=tuple(filled))  # fmt: skip


def _obstacle(kind: str, rng: np.random.Generator) -> tuple[float, Callable[
        [FloatArray, float], list[Segment]]]:  # fmt: skip
    """The obstacle's width and a builder: (reference point, surface direction) → segments.
    Everything random is drawn here, before the robot's spot is, so rejection of spots does
    not bias the obstacle."""
    if kind in ("glass", "plain_wall"):
        width = float(rng.uniform(0.8, 1.6))
        material: Material = "glass" if kind == "glass" else "wall"

        def panel(p: FloatArray, along: float) -> list[Segment]:
            u = 0.5 * width * np.array([math.cos(along), math.sin(along)])
            return [_wall(_pt(p - u), _pt(p + u), material, 2.0)]

        return width, panel
    if kind == "insect_mesh":
        width = float(rng.uniform(0.7, 1.2))

        def screen(p: FloatArray, along: float) -> list[Segment]:
            u = np.array([math.cos(along), math.sin(along)])
            half = 0.5 * width
            segs = [_wall(_pt(p - half * u), _pt(p + half * u), "mesh", 2.0)]
            for side in (-1.0, 1.0):
                segs += _box_segments(p + side * (half + 0.02) * u, along, 0.02, 0.02,
                                      "wall", 2.0)  # fmt: skip
            return segs

        return width + 0.08, screen
    if kind == "curtain_mesh":
        width = float(rng.uniform(1.0, 1.8))
        folds = int(rng.integers(6, 11))
        depth = float(rng.uniform(0.03, 0.06))

        def curtain(p: FloatArray, along: float) -> list[Segment]:
            u = np.array([math.cos(along), math.sin(along)])
            n = np.array([-u[1], u[0]])
            pts = [p + (-0.5 * width + k * width / folds) * u + (0.5 if k % 2 else -0.5) * depth
                   * n for k in range(folds + 1)]  # fmt: skip
            return [_wall(_pt(a), _pt(b), "mesh", 1.8) for a, b in itertools.pairwise(pts)]

        return width, curtain
    if kind == "low_box":
        width, box_depth = float(rng.uniform(0.25, 0.5)), float(rng.uniform(0.2, 0.4))

        def box(p: FloatArray, along: float) -> list[Segment]:
            # p is the middle of the face towards the robot; the box extends away from it
            n = np.array([math.sin(along), -math.cos(along)])
            return _box_segments(p + 0.5 * box_depth * n, along, 0.5 * width, 0.5 * box_depth,
                                 "low", 0.10)  # fmt: skip

        return width, box
    raise SimulationError(f"unknown obstacle kind {kind!r} (known: {', '.join(KINDS)})")


def _pt(a: FloatArray) -> tuple[float, float]:
    return (float(a[0]), float(a[1]))


def _points(segments: Sequence[Segment]) -> FloatArray:
    """Points every 2 cm along segments (for clearance checks)."""
    out = []
    for s in segments:
        a, b = np.array(s.start_xy), np.array(s.end_xy)
        n = max(2, math.ceil(float(np.linalg.norm(b - a)) / 0.02) + 1)
        out.append(a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :])
    return np.concatenate(out)


def study_scene(split: str, room: int, index: int) -> StudyScene:
    """Scene ``index`` of room ``room`` of a split (fixed for those three numbers)."""
    code = _split_code(split)
    if index < 0:
        raise SimulationError(f"scene index must be non-negative, got {index}")
    base = study_room(split, room)
    rng = np.random.default_rng(np.random.SeedSequence([STUDY_TAG, code, room, index]))
    kind = KIND_CYCLE[index % len(KIND_CYCLE)]
    distance = float(rng.uniform(*DISTANCE_M))
    bearing = float(rng.uniform(-BEARING_RAD, BEARING_RAD))
    turn = float(rng.uniform(-TURN_RAD, TURN_RAD))
    width, build = _obstacle(kind, rng)
    room_world = IndoorWorld(name=f"study-{split}-room{room}", segments=base.segments,
                             bounds_m=base.bounds_m, waypoints_xy=[(0.0, 0.0)] * 3)  # fmt: skip
    xmin, ymin, xmax, ymax = base.bounds_m
    lidar_x = LIDAR_MOUNT.xyz_m[0]
    for _try in range(500):
        xy = np.array([rng.uniform(xmin + 0.3, xmax - 0.3), rng.uniform(ymin + 0.3, ymax - 0.3)])
        yaw = float(rng.uniform(-math.pi, math.pi))
        if float(room_world.clearance(xy)[0]) < ROBOT_RADIUS_M + 0.1:
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        front = xy + FRONT_X_M * np.array([c, s])
        ray = yaw + bearing
        p = front + distance * np.array([math.cos(ray), math.sin(ray)])
        behind = float(room_world.cast(front, [ray], sensor="truth")[0])
        if not behind >= distance + MIN_BEHIND_M:
            continue
        segs = build(p, ray + math.pi / 2 + turn)
        pts = _points(segs)
        inside = np.all((pts[:, 0] > xmin + 0.05) & (pts[:, 0] < xmax - 0.05)
                        & (pts[:, 1] > ymin + 0.05) & (pts[:, 1] < ymax - 0.05))  # fmt: skip
        if not inside or float(np.min(room_world.clearance(pts))) < 0.05:
            continue
        if float(np.min(np.linalg.norm(pts - xy, axis=1))) < ROBOT_RADIUS_M + ROBOT_CLEAR_M:
            continue
        # nothing of the room stands between the robot and the obstacle
        lidar = xy + lidar_x * np.array([c, s])
        to_p = p - lidar
        if float(room_world.cast(lidar, [math.atan2(to_p[1], to_p[0])], sensor="truth")[0]) \
                <= float(np.linalg.norm(to_p)):  # fmt: skip
            continue
        world = IndoorWorld(
            name=f"study-{split}-r{room}-s{index:02d}",
            segments=[*base.segments, *segs],
            bounds_m=base.bounds_m,
            waypoints_xy=[(float(xy[0]), float(xy[1]))] * 3,
            filled_boxes_m=base.filled_boxes_m,
        )
        return StudyScene(split=split, room=room, index=index, kind=kind, distance_m=distance,
                          bearing_rad=bearing, turn_rad=turn, width_m=width, behind_m=behind,
                          robot_xy=(float(xy[0]), float(xy[1])), robot_yaw_rad=yaw,
                          world=world)  # fmt: skip
    raise SimulationError(
        f"study {split} room {room} scene {index}: no spot fits a {kind} at {distance:.2f} m"
    )


def study_scenes(split: str, *, rooms: int | None = None,
                 scenes: int | None = None) -> list[StudyScene]:  # fmt: skip
    """Every scene of a split: ``rooms`` rooms × ``scenes`` per room (default :data:`SPLITS`),
    rooms first."""
    _split_code(split)
    default_rooms, default_scenes = SPLITS[split]
    n_rooms = default_rooms if rooms is None else rooms
    n_scenes = default_scenes if scenes is None else scenes
    if n_rooms < 1 or n_scenes < 1:
        raise SimulationError(f"rooms and scenes must be >= 1, got {n_rooms} and {n_scenes}")
    return [study_scene(split, r, k) for r in range(n_rooms) for k in range(n_scenes)]


def scene_names(split: str, *, rooms: int | None = None, scenes: int | None = None) -> list[str]:
    """The recording stems :func:`simulate_study` writes (without simulating)."""
    return [s.name for s in study_scenes(split, rooms=rooms, scenes=scenes)]


_NAME = re.compile(r"study_(train|test)_r(\d+)_s(\d+)_([a-z_]+)")


def scene_from_name(name: str) -> StudyScene | None:
    """The scene a recording stem names (``study_test_r0_s03_glass`` …), ``None`` when the name
    is not a study scene's; a name whose kind disagrees with its scene is refused."""
    m = _NAME.fullmatch(name)
    if m is None:
        return None
    scene = study_scene(m.group(1), int(m.group(2)), int(m.group(3)))
    if scene.kind != m.group(4):
        raise SimulationError(f"{name}: scene {m.group(3)} of that room is a {scene.kind}, "
                              f"not a {m.group(4)}")  # fmt: skip
    return scene


SCENES_CSV = "scenes.csv"
CSV_FIELDS = ("name", "split", "room", "scene", "kind", "distance_m", "bearing_deg", "turn_deg",
              "width_m", "behind_m", "robot_x_m", "robot_y_m", "robot_yaw_deg", "seed",
              "duration_s")  # fmt: skip


def simulate_study(
    *,
    split: str,
    out_dir: str | os.PathLike[str],
    seed: int = 0,
    duration_s: float = CAPTURE_S,
    rooms: int | None = None,
    scenes: int | None = None,
    fmt: Format = "mcap",
    overwrite: bool = False,
    progress: bool = False,
) -> list[SimulationSummary]:
    """Write every scene of ``split`` into ``out_dir`` (made if missing): one recording per
    scene, ``<scene name>.mcap`` (or ``.bag``) with its map ``<name>_map.pgm|yaml``, and
    ``scenes.csv`` describing them. ``seed`` seeds the sensor noise (each scene its own stream:
    ``[seed, split, room, scene]``); the scenes themselves are fixed. Nothing is written when a
    file exists and ``overwrite`` is false."""
    if seed < 0:
        raise SimulationError(f"seed must be non-negative, got {seed}")
    if not (0.0 < duration_s <= 600.0) or not math.isfinite(duration_s):
        raise SimulationError(f"a study capture lasts (0, 600] s, got {duration_s}")
    code = _split_code(split)
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise SimulationError(f"{folder}: not a folder")
    all_scenes = study_scenes(split, rooms=rooms, scenes=scenes)
    suffix = ".bag" if fmt == "bag" else ".mcap"
    targets = [folder / f"{s.name}{suffix}" for s in all_scenes]
    if not overwrite:
        clash = [p for p in [*targets, folder / SCENES_CSV] if p.exists()]
        if clash:
            raise SimulationError(f"{clash[0]}: exists (--overwrite replaces it)")
    folder.mkdir(parents=True, exist_ok=True)
    from replay.progress import long_step

    summaries: list[SimulationSummary] = []
    rows: list[dict[str, str]] = []
    bar = long_step(f"simulate study {split}", total=len(targets), unit="scene",
                    wanted=progress)
    for scene, path in zip(all_scenes, targets, strict=True):
        bar.update(1)
        summaries.append(
            write_run(
                scene.world,
                layout=f"study-{split}",
                duration_s=duration_s,
                seed=seed,
                out=path,
                trajectory=Trajectory.stationary(
                    scene.robot_xy, scene.robot_yaw_rad, duration_s=duration_s
                ),
                noise_entropy=[seed, STUDY_TAG, code, scene.room, scene.index],
                fmt=fmt,
                overwrite=overwrite,
            )
        )
        rows.append({
            "name": scene.name, "split": split, "room": str(scene.room),
            "scene": str(scene.index), "kind": scene.kind,
            "distance_m": f"{scene.distance_m:.3f}",
            "bearing_deg": f"{math.degrees(scene.bearing_rad):.1f}",
            "turn_deg": f"{math.degrees(scene.turn_rad):.1f}", "width_m": f"{scene.width_m:.3f}",
            "behind_m": f"{scene.behind_m:.3f}", "robot_x_m": f"{scene.robot_xy[0]:.3f}",
            "robot_y_m": f"{scene.robot_xy[1]:.3f}",
            "robot_yaw_deg": f"{math.degrees(scene.robot_yaw_rad):.1f}", "seed": str(seed),
            "duration_s": f"{duration_s:g}",
        })  # fmt: skip
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    partial = folder / f"{SCENES_CSV}.partial"
    partial.write_text(text.getvalue(), encoding="utf-8")
    os.replace(partial, folder / SCENES_CSV)
    bar.close()
    return summaries
