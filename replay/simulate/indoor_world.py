"""The indoor simulator's world and the robot's path: segments with materials and heights, the
occupancy map, the train / test / seeded random layouts, the waypoint trajectory and the
drifting wheel odometry (:mod:`replay.simulate.indoor` casts the sensors over them).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from replay.simulate.errors import SimulationError

__all__ = [
    "DEFAULT_TOP_M",
    "LAYOUTS",
    "MAP_RESOLUTION_M",
    "MATERIALS",
    "ROBOT_RADIUS_M",
    "VISIBILITY",
    "IndoorWorld",
    "Material",
    "OccupancyMap",
    "Segment",
    "SensorKind",
    "Trajectory",
    "drifting_odometry",
    "lerp_samples",
    "plan_trajectory",
    "random_world",
]

FloatArray = npt.NDArray[np.float64]

Material = Literal["wall", "glass", "low", "mesh"]

SensorKind = Literal["lidar", "sonar", "camera", "truth"]

MATERIALS: tuple[Material, ...] = ("wall", "glass", "low", "mesh")

VISIBILITY: Mapping[SensorKind, Mapping[Material, float]] = {
    "lidar": {"wall": 1.0, "glass": 0.0, "low": 1.0, "mesh": 0.5},
    "sonar": {"wall": 1.0, "glass": 1.0, "low": 1.0, "mesh": 0.8},
    "camera": {"wall": 1.0, "glass": 0.03, "low": 1.0, "mesh": 0.6},
    "truth": {"wall": 1.0, "glass": 1.0, "low": 1.0, "mesh": 1.0},
}
"""Probability that one ray of a sensor returns from a material (else it passes through)."""

DEFAULT_TOP_M: Mapping[Material, float] = {"wall": 2.0, "glass": 2.0, "low": 0.10, "mesh": 1.8}

ROBOT_RADIUS_M = 0.22

MAP_RESOLUTION_M = 0.05


@dataclass(frozen=True, slots=True, kw_only=True)
class Segment:
    """A vertical surface standing on the floor line from ``start_xy`` to ``end_xy`` (map, m)."""

    start_xy: tuple[float, float]
    end_xy: tuple[float, float]
    material: Material
    z_min_m: float = 0.0
    z_max_m: float = 2.0


@dataclass(frozen=True, slots=True, kw_only=True)
class OccupancyMap:
    """A map_server-style grid: ``cells[row, col]`` with row 0 at ``origin_xy`` (lowest y);
    values 100 occupied, 0 free, -1 unknown."""

    cells: npt.NDArray[np.int8]
    origin_xy: tuple[float, float]
    resolution_m: float

    def cell_of(self, points_xy: FloatArray) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
        """(rows, cols) of map points (N, 2); may fall outside the grid."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        cols = np.floor((pts[:, 0] - self.origin_xy[0]) / self.resolution_m).astype(np.intp)
        rows = np.floor((pts[:, 1] - self.origin_xy[1]) / self.resolution_m).astype(np.intp)
        return rows, cols

    def pgm_bytes(self) -> bytes:
        """The P5 PGM map_server loads (0 occupied, 254 free, 205 unknown; top row = max y)."""
        image: npt.NDArray[np.uint8] = np.full(self.cells.shape, 205, dtype=np.uint8)
        image[self.cells == 0] = 254
        image[self.cells == 100] = 0
        height, width = int(image.shape[0]), int(image.shape[1])
        header = f"P5\n# fusion-replay indoor simulator\n{width} {height}\n255\n".encode()
        return header + np.flipud(image).tobytes()

    def yaml_text(self, image_name: str) -> str:
        """The map_server YAML for the PGM named ``image_name`` (relative to the YAML)."""
        return (
            f"image: {image_name}\n"
            "mode: trinary\n"
            f"resolution: {self.resolution_m}\n"
            f"origin: [{self.origin_xy[0]:.3f}, {self.origin_xy[1]:.3f}, 0.0]\n"
            "negate: 0\n"
            "occupied_thresh: 0.65\n"
            "free_thresh: 0.196\n"
        )


class IndoorWorld:
    """A layout: segments with materials and heights, room bounds, the robot's waypoint loop."""

    def __init__(
        self,
        *,
        name: str,
        segments: Sequence[Segment],
        bounds_m: tuple[float, float, float, float],
        waypoints_xy: Sequence[tuple[float, float]],
        filled_boxes_m: Sequence[tuple[float, float, float, float]] = (),
    ) -> None:
        if not segments:
            raise SimulationError(f"layout {name!r} has no segments")
        if len(waypoints_xy) < 3:
            raise SimulationError(f"layout {name!r} needs at least 3 waypoints")
        self.name = name
        self.segments = tuple(segments)
        self.bounds_m = bounds_m
        self.waypoints_xy = tuple(waypoints_xy)
        self.filled_boxes_m = tuple(filled_boxes_m)
        self._a = np.array([s.start_xy for s in self.segments], dtype=np.float64)
        self._b = np.array([s.end_xy for s in self.segments], dtype=np.float64)
        self._zmin = np.array([s.z_min_m for s in self.segments], dtype=np.float64)
        self._zmax = np.array([s.z_max_m for s in self.segments], dtype=np.float64)
        self.materials = np.array([MATERIALS.index(s.material) for s in self.segments])

    @classmethod
    def for_layout(cls, layout: str, *, seed: int = 0) -> IndoorWorld:
        """The ``train`` or ``test`` layout, or the ``random`` room drawn from ``seed``."""
        factory = LAYOUTS.get(layout)
        if factory is None:
            raise SimulationError(f"unknown layout {layout!r} (choose from {', '.join(LAYOUTS)})")
        return factory(seed)

    def mask(self, material: Material) -> npt.NDArray[np.bool_]:
        """Which segments are of ``material``."""
        return np.asarray(self.materials == MATERIALS.index(material))

    def cast(
        self,
        origins_xy: npt.ArrayLike,
        angles_rad: npt.ArrayLike,
        *,
        sensor: SensorKind,
        z_m: float | npt.ArrayLike = 0.0,
        tan_elevation: npt.ArrayLike | None = None,
        vertical_half_angle_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> FloatArray:
        """Horizontal distance (m) along each ray to the first surface the sensor sees; ``inf``
        where none. See :meth:`cast_hits`."""
        return self.cast_hits(
            origins_xy,
            angles_rad,
            sensor=sensor,
            z_m=z_m,
            tan_elevation=tan_elevation,
            vertical_half_angle_rad=vertical_half_angle_rad,
            rng=rng,
        )[0]

    def cast_hits(
        self,
        origins_xy: npt.ArrayLike,
        angles_rad: npt.ArrayLike,
        *,
        sensor: SensorKind,
        z_m: float | npt.ArrayLike = 0.0,
        tan_elevation: npt.ArrayLike | None = None,
        vertical_half_angle_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> tuple[FloatArray, npt.NDArray[np.intp]]:
        """Cast rays (vectorised over rays × segments).

        Args:
            origins_xy: (R, 2) or (2,) ray origins in the map frame.
            angles_rad: (R,) ray headings in the map frame.
            sensor: whose visibility applies (``truth``: every surface opaque, any height).
            z_m: the sensor height above the floor, scalar or (R,).
            tan_elevation: (R,) slope of 3D rays (camera); a ray whose height at a hit is outside
                the segment's z range misses it, and one that reaches the floor first stops.
            vertical_half_angle_rad: for a cone (sonar): the segment is hit where its z range
                meets the cone's vertical extent at that distance. 0 with no ``tan_elevation``
                means a plane at ``z_m`` (LiDAR).
            rng: draws the partial returns (glass for the camera, mesh); ``None`` uses a fixed
                generator (seed 0).

        Returns:
            (R,) horizontal distance to the hit (``inf`` for none) and (R,) index of the hit
            segment (-1 for none).
        """
        angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        origins = np.broadcast_to(np.asarray(origins_xy, dtype=np.float64), (angles.size, 2))
        dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
        ex, ey = (self._b - self._a)[None, :, 0], (self._b - self._a)[None, :, 1]
        wx = self._a[None, :, 0] - origins[:, 0:1]
        wy = self._a[None, :, 1] - origins[:, 1:2]
        denom = dx * ey - dy * ex
        parallel = np.abs(denom) < 1e-12
        safe = np.where(parallel, 1.0, denom)
        t = (wx * ey - wy * ex) / safe
        u = (wx * dy - wy * dx) / safe
        ok = (~parallel) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
        if sensor != "truth":
            z = np.broadcast_to(np.asarray(z_m, dtype=np.float64).reshape(-1, 1), (angles.size, 1))
            if tan_elevation is not None:
                slope = np.asarray(tan_elevation, dtype=np.float64).reshape(-1, 1)
                z_hit = z + t * slope
                ok &= (z_hit >= self._zmin[None, :]) & (z_hit <= self._zmax[None, :])
                descending = slope < 0.0
                t_floor = np.where(descending, z / np.where(descending, -slope, 1.0), np.inf)
                ok &= t < t_floor
            else:
                spread = t * math.tan(vertical_half_angle_rad)
                ok &= (z + spread >= self._zmin[None, :]) & (z - spread <= self._zmax[None, :])
            chance = np.array([VISIBILITY[sensor][MATERIALS[m]] for m in self.materials])
            if np.any(chance < 1.0):
                gen = rng if rng is not None else np.random.default_rng(0)
                ok &= gen.random(t.shape) < chance[None, :]
        dist = np.where(ok, t, np.inf)
        index = np.argmin(dist, axis=1)
        best = dist[np.arange(angles.size), index]
        return best, np.where(np.isfinite(best), index, -1).astype(np.intp)

    def clearance(self, points_xy: npt.ArrayLike) -> FloatArray:
        """(N,) distance (m) from each point to the nearest segment."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        e = self._b - self._a
        length2 = np.maximum(np.sum(e * e, axis=1), 1e-12)
        w = pts[:, None, :] - self._a[None, :, :]
        u = np.clip(np.sum(w * e[None, :, :], axis=2) / length2[None, :], 0.0, 1.0)
        nearest = self._a[None, :, :] + u[:, :, None] * e[None, :, :]
        return np.asarray(np.min(np.linalg.norm(pts[:, None, :] - nearest, axis=2), axis=1))

    def occupancy(
        self, *, resolution_m: float = MAP_RESOLUTION_M, margin_m: float = 0.5
    ) -> OccupancyMap:
        """Rasterise: inside the room bounds free, every segment (and box footprint) occupied,
        the margin outside unknown."""
        xmin, ymin, xmax, ymax = self.bounds_m
        origin = (xmin - margin_m, ymin - margin_m)
        width = math.ceil((xmax - xmin + 2 * margin_m) / resolution_m)
        height = math.ceil((ymax - ymin + 2 * margin_m) / resolution_m)
        cells = np.full((height, width), -1, dtype=np.int8)
        xs = origin[0] + (np.arange(width) + 0.5) * resolution_m
        ys = origin[1] + (np.arange(height) + 0.5) * resolution_m
        inside_x = (xs > xmin) & (xs < xmax)
        inside_y = (ys > ymin) & (ys < ymax)
        cells[np.ix_(inside_y, inside_x)] = 0
        grid = OccupancyMap(cells=cells, origin_xy=origin, resolution_m=resolution_m)
        for x0, y0, x1, y1 in self.filled_boxes_m:
            fill_x = (xs >= x0) & (xs <= x1)
            fill_y = (ys >= y0) & (ys <= y1)
            cells[np.ix_(fill_y, fill_x)] = 100
        for seg in self.segments:
            a, b = np.array(seg.start_xy), np.array(seg.end_xy)
            steps = max(2, math.ceil(np.linalg.norm(b - a) / (resolution_m / 4)) + 1)
            pts = a[None, :] + np.linspace(0.0, 1.0, steps)[:, None] * (b - a)[None, :]
            rows, cols = grid.cell_of(pts)
            keep = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
            cells[rows[keep], cols[keep]] = 100
        return grid


def _box(
    corners_m: tuple[float, float, float, float], material: Material, *, top_m: float | None = None
) -> list[Segment]:
    x0, y0, x1, y1 = corners_m
    top = DEFAULT_TOP_M[material] if top_m is None else top_m
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return [
        Segment(start_xy=corners[i], end_xy=corners[(i + 1) % 4], material=material, z_max_m=top)
        for i in range(4)
    ]


def _seg(x0: float, y0: float, x1: float, y1: float, material: Material) -> Segment:
    return Segment(
        start_xy=(x0, y0), end_xy=(x1, y1), material=material, z_max_m=DEFAULT_TOP_M[material]
    )


def _train_world() -> IndoorWorld:
    """An 8 m × 6 m room: a pillar in the middle, a glass panel before the east wall and one
    beside the pillar, low boxes at the north and west ends, a mesh curtain at the south."""
    boxes: list[tuple[float, float, float, float, Material]] = [
        (3.6, 2.6, 4.4, 3.4, "wall"),  # pillar
        (6.15, 5.15, 6.45, 5.45, "low"),  # low box ahead of the northward leg
        (0.55, 4.35, 0.85, 4.65, "low"),  # low box ahead of the westward leg
        (5.2, 1.0, 5.5, 1.2, "low"),  # low box just right of the eastward leg
    ]
    segments = [
        _seg(0.0, 0.0, 8.0, 0.0, "wall"),
        _seg(8.0, 0.0, 8.0, 6.0, "wall"),
        _seg(8.0, 6.0, 0.0, 6.0, "wall"),
        _seg(0.0, 6.0, 0.0, 0.0, "wall"),
        _seg(7.3, 0.8, 7.3, 2.4, "glass"),
        _seg(4.4, 3.0, 5.4, 3.0, "glass"),
        _seg(0.5, 0.6, 2.5, 0.6, "mesh"),
    ]
    for x0, y0, x1, y1, material in boxes:
        segments += _box((x0, y0, x1, y1), material)
    return IndoorWorld(
        name="train",
        segments=segments,
        bounds_m=(0.0, 0.0, 8.0, 6.0),
        waypoints_xy=[(4.0, 1.5), (6.3, 1.5), (6.3, 4.5), (1.5, 4.5), (1.5, 1.5)],
        filled_boxes_m=[(x0, y0, x1, y1) for x0, y0, x1, y1, _m in boxes],
    )


def _test_world() -> IndoorWorld:
    """A 9 m × 7 m office: glass panels ahead of the eastward and northward legs, a glass-walled
    meeting box in the middle, low boxes, a mesh curtain ahead of the westward leg."""
    boxes: list[tuple[float, float, float, float, Material]] = [
        (1.3, 0.45, 1.7, 0.75, "low"),  # low box ahead of the southward leg
        (6.0, 0.9, 6.4, 1.15, "low"),  # low box just right of the eastward leg
        (7.9, 3.3, 8.3, 3.7, "low"),  # low box beside the northward leg
        (2.6, 5.95, 2.9, 6.25, "low"),  # low box beside the westward leg
    ]
    segments = [
        _seg(0.0, 0.0, 9.0, 0.0, "wall"),
        _seg(9.0, 0.0, 9.0, 7.0, "wall"),
        _seg(9.0, 7.0, 0.0, 7.0, "wall"),
        _seg(0.0, 7.0, 0.0, 0.0, "wall"),
        _seg(8.3, 0.5, 8.3, 2.5, "glass"),  # ahead of the eastward leg, wall 0.7 m behind
        _seg(6.5, 6.3, 8.5, 6.3, "glass"),  # ahead of the northward leg
        # meeting box: glass on three sides, a wall on the west
        _seg(3.5, 2.7, 5.5, 2.7, "glass"),
        _seg(5.5, 2.7, 5.5, 4.3, "glass"),
        _seg(5.5, 4.3, 3.5, 4.3, "glass"),
        _seg(3.5, 4.3, 3.5, 2.7, "wall"),
        _seg(0.7, 4.5, 0.7, 6.5, "mesh"),  # curtain ahead of the westward leg
    ]
    for x0, y0, x1, y1, material in boxes:
        segments += _box((x0, y0, x1, y1), material)
    return IndoorWorld(
        name="test",
        segments=segments,
        bounds_m=(0.0, 0.0, 9.0, 7.0),
        waypoints_xy=[(4.5, 1.5), (7.5, 1.5), (7.5, 5.5), (1.5, 5.5), (1.5, 1.5)],
        filled_boxes_m=[(x0, y0, x1, y1) for x0, y0, x1, y1, _m in boxes],
    )


def _point_segment_distance(points_xy: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """(N,) distance from each point to the segment ``a``–``b``."""
    e = b - a
    u = np.clip(((points_xy - a) @ e) / max(float(e @ e), 1e-12), 0.0, 1.0)
    return np.asarray(np.linalg.norm(points_xy - (a + u[:, None] * e), axis=1))


def random_world(seed: int) -> IndoorWorld:
    """A randomised training room (layout ``random``; the room is drawn from ``seed``).

    A room of random size (6.5-10 m × 5-8 m) with a rectangular waypoint loop 1.2-1.8 m inside
    its walls (either direction, random start leg), and, drawn at random and kept only where the
    robot's planned path stays clear of them (robot radius + 8 cm):

    * glass panels in front of walls (0.2-1.1 m before them, 60 % parallel, else turned up to
      ±23°), mostly where a leg of the loop heads; most walls get one, some two;
    * a glass box inside the loop (each side glass with probability 0.75, else wall), sometimes
      a free-standing oblique glass panel instead or as well;
    * 2-5 low boxes (10 cm tall) ahead of and beside the legs;
    * 0-2 mesh curtains, 0-1 pillar.

    The ``train`` and ``test`` layouts are fixed rooms, unaffected by this; ``test`` is never
    drawn (it is a different room). Deterministic for a seed.
    """
    rng = np.random.default_rng(np.random.SeedSequence([0x1D00, seed]))
    width = float(rng.uniform(6.5, 10.0))
    height = float(rng.uniform(5.0, 8.0))
    inset = float(rng.uniform(1.2, min(1.8, height / 2 - 1.0)))
    x0, y0, x1, y1 = inset, inset, width - inset, height - inset
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    if rng.random() < 0.5:
        corners = corners[::-1]
    start = int(rng.integers(4))
    corners = corners[start:] + corners[:start]
    first, second = np.array(corners[0]), np.array(corners[1])
    mid = (float(first[0] + second[0]) / 2, float(first[1] + second[1]) / 2)
    waypoints = [mid, *corners[1:], corners[0]]
    probe = IndoorWorld(
        name="random",
        segments=[_seg(0.0, 0.0, 1.0, 0.0, "wall")],
        bounds_m=(0.0, 0.0, width, height),
        waypoints_xy=waypoints,
    )
    perimeter = 2 * (x1 - x0) + 2 * (y1 - y0)
    path = plan_trajectory(probe, duration_s=perimeter / 0.15).xy
    clear_m = ROBOT_RADIUS_M + 0.08

    def free(segs: Sequence[Segment]) -> bool:
        return all(
            float(np.min(_point_segment_distance(path, np.array(s.start_xy), np.array(s.end_xy))))
            > clear_m
            and all(0.02 <= v <= lim - 0.02 for v, lim in zip(
                (*s.start_xy, *s.end_xy), (width, height, width, height), strict=True))
            for s in segs
        )  # fmt: skip

    segments = [
        _seg(0.0, 0.0, width, 0.0, "wall"),
        _seg(width, 0.0, width, height, "wall"),
        _seg(width, height, 0.0, height, "wall"),
        _seg(0.0, height, 0.0, 0.0, "wall"),
    ]
    filled: list[tuple[float, float, float, float]] = []

    def place(segs: Sequence[Segment], box: tuple[float, float, float, float] | None) -> bool:
        if not free(segs):
            return False
        segments.extend(segs)
        if box is not None:
            filled.append(box)
        return True

    def panel(center: FloatArray, direction: float, length: float, material: Material) -> Segment:
        half = 0.5 * length * np.array([math.cos(direction), math.sin(direction)])
        a, b = center - half, center + half
        return _seg(float(a[0]), float(a[1]), float(b[0]), float(b[1]), material)

    # glass in front of the walls: (point on the wall, direction along it, inward normal)
    walls = [  # (start, unit vector along, inward normal, length)
        (np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), width),
        (np.array([width, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), height),
        (np.array([0.0, height]), np.array([1.0, 0.0]), np.array([0.0, -1.0]), width),
        (np.array([0.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]), height),
    ]
    for w_start, w_dir, inward, span in walls:
        along = math.atan2(float(w_dir[1]), float(w_dir[0]))
        for _k in range(int(rng.choice([0, 1, 1, 2]))):
            for _try in range(8):
                offset = float(rng.uniform(0.2, min(1.1, inset - clear_m - 0.05)))
                turn = 0.0 if rng.random() < 0.6 else float(rng.uniform(-0.4, 0.4))
                length = float(rng.uniform(1.0, min(3.0, span - 1.0)))
                if rng.random() < 0.7:  # where a leg heads: the loop's corner ± 0.8 m
                    at = (inset if rng.random() < 0.5 else span - inset) + rng.uniform(-0.8, 0.8)
                else:
                    at = span * rng.uniform(0.15, 0.85)
                center = w_start + w_dir * at + offset * inward
                if place([panel(center, along + turn, length, "glass")], None):
                    break
    # a glass box (or a free-standing oblique panel) inside the loop
    if rng.random() < 0.8:
        for _try in range(12):
            bw = float(rng.uniform(0.8, max(0.9, x1 - x0 - 1.6)))
            bh = float(rng.uniform(0.6, max(0.7, y1 - y0 - 1.6)))
            cx = float(rng.uniform(x0 + 0.5 * bw + 0.5, x1 - 0.5 * bw - 0.5))
            cy = float(rng.uniform(y0 + 0.5 * bh + 0.5, y1 - 0.5 * bh - 0.5))
            box = (cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2)
            sides = _box(box, "glass")
            sides = [
                s if rng.random() < 0.75 else _seg(*s.start_xy, *s.end_xy, "wall") for s in sides
            ]
            if place(sides, None):
                break
    if rng.random() < 0.5:
        for _try in range(12):
            center = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            seg = panel(center, float(rng.uniform(0, math.pi)), float(rng.uniform(0.8, 2.0)),
                        "glass")  # fmt: skip
            if place([seg], None):
                break
    # low boxes ahead of and beside the legs
    for _k in range(int(rng.integers(2, 6))):
        for _try in range(20):
            leg = int(rng.integers(4))
            a, b = np.array(corners[leg]), np.array(corners[(leg + 1) % 4])
            heading = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
            normal = np.array([-heading[1], heading[0]])
            if rng.random() < 0.4:  # ahead, beyond the corner
                c = b + heading * rng.uniform(0.5, 1.0) + normal * rng.uniform(-0.4, 0.4)
            else:  # beside the leg
                c = a + (b - a) * rng.uniform(0.1, 0.9) + normal * rng.choice([-1, 1]) * (
                    clear_m + rng.uniform(0.1, 0.35))  # fmt: skip
            sx, sy = rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.4)
            box = (float(c[0] - sx / 2), float(c[1] - sy / 2), float(c[0] + sx / 2),
                   float(c[1] + sy / 2))  # fmt: skip
            if place(_box(box, "low"), box):
                break
    # mesh curtains before walls, maybe a pillar
    for _k in range(int(rng.integers(0, 3))):
        w_start, w_dir, inward, span = walls[int(rng.integers(4))]
        along = math.atan2(float(w_dir[1]), float(w_dir[0]))
        for _try in range(8):
            center = (
                w_start + w_dir * span * rng.uniform(0.2, 0.8) + rng.uniform(0.15, 0.6) * inward
            )
            if place([panel(center, along, float(rng.uniform(1.0, 2.0)), "mesh")], None):
                break
    if rng.random() < 0.5:
        for _try in range(12):
            c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            r = float(rng.uniform(0.2, 0.45))
            box = (float(c[0] - r), float(c[1] - r), float(c[0] + r), float(c[1] + r))
            if place(_box(box, "wall"), box):
                break
    return IndoorWorld(
        name="random",
        segments=segments,
        bounds_m=(0.0, 0.0, width, height),
        waypoints_xy=waypoints,
        filled_boxes_m=filled,
    )


LAYOUTS: Mapping[str, Callable[[int], IndoorWorld]] = {
    "train": lambda _seed: _train_world(),
    "test": lambda _seed: _test_world(),
    "random": random_world,
}
"""Layout name → factory of the world for a seed (``train`` and ``test`` are fixed rooms; the
seed only draws the ``random`` room, :func:`random_world`)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory:
    """The true motion of ``base_footprint`` in ``map``, sampled every ``dt_s``."""

    dt_s: float
    xy: FloatArray
    """(N, 2) position in the map frame."""
    yaw_rad: FloatArray
    """(N,) heading, unwrapped (continuous)."""
    v_mps: FloatArray
    w_radps: FloatArray

    @classmethod
    def stationary(
        cls, xy: tuple[float, float], yaw_rad: float, *, duration_s: float, dt_s: float = 0.01
    ) -> Trajectory:
        """A robot standing still at ``xy`` facing ``yaw_rad`` (as plan_trajectory samples)."""
        steps = math.ceil(duration_s / dt_s) + 2
        return cls(
            dt_s=dt_s,
            xy=np.tile(np.asarray(xy, dtype=np.float64), (steps, 1)),
            yaw_rad=np.full(steps, float(yaw_rad)),
            v_mps=np.zeros(steps),
            w_radps=np.zeros(steps),
        )

    def at(self, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Interpolated (M, 2) position and (M,) yaw at times ``t_s`` from the start (held at
        the ends)."""
        xy, yaw = lerp_samples(np.asarray(t_s, dtype=np.float64), self.dt_s, self.xy, self.yaw_rad)
        return xy, yaw


def lerp_samples(t_s: FloatArray, dt_s: float, *columns: FloatArray) -> list[FloatArray]:
    """Linear interpolation of regularly sampled arrays (first axis: samples every ``dt_s``)."""
    n = columns[0].shape[0]
    pos = np.clip(t_s.reshape(-1) / dt_s, 0.0, n - 1.0)
    lo = np.minimum(np.floor(pos).astype(np.intp), n - 2)
    frac = pos - lo
    out = []
    for col in columns:
        f = frac.reshape((-1,) + (1,) * (col.ndim - 1))
        out.append(col[lo] * (1.0 - f) + col[lo + 1] * f)
    return out


def plan_trajectory(
    world: IndoorWorld, *, duration_s: float, dt_s: float = 0.01, v_max_mps: float = 0.22
) -> Trajectory:
    """Differential-drive pure pursuit around the layout's waypoint loop (repeated)."""
    loop = np.array([*world.waypoints_xy, world.waypoints_xy[0]], dtype=np.float64)
    dense: list[FloatArray] = []
    for a, b in itertools.pairwise(loop):
        n = max(2, int(np.linalg.norm(b - a) / 0.02))
        dense.append(a[None, :] + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    path = np.concatenate(dense)
    count = path.shape[0]
    lookahead = 15  # points of 2 cm: 0.3 m
    steps = math.ceil(duration_s / dt_s) + 2
    xy = np.empty((steps, 2))
    yaw = np.empty(steps)
    v = np.empty(steps)
    w = np.empty(steps)
    pos = path[0].copy()
    heading = math.atan2(*(path[1] - path[0])[::-1])
    progress = 0
    for k in range(steps):
        window = (progress + np.arange(40)) % count
        progress = int(window[np.argmin(np.linalg.norm(path[window] - pos, axis=1))])
        target = path[(progress + lookahead) % count]
        to_target = target - pos
        alpha = math.atan2(to_target[1], to_target[0]) - heading
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        dist = max(float(np.hypot(*to_target)), 1e-6)
        speed = v_max_mps * max(0.15, math.cos(alpha)) ** 2
        omega = float(np.clip(2.0 * speed * math.sin(alpha) / dist, -1.2, 1.2))
        xy[k], yaw[k], v[k], w[k] = pos, heading, speed, omega
        pos = pos + speed * dt_s * np.array([math.cos(heading), math.sin(heading)])
        heading += omega * dt_s
    return Trajectory(dt_s=dt_s, xy=xy, yaw_rad=yaw, v_mps=v, w_radps=w)


def drifting_odometry(
    traj: Trajectory, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Wheel odometry: scale errors, a gyro-like yaw bias and noise, integrated from (0, 0, 0)."""
    n = traj.yaw_rad.size
    v_meas = traj.v_mps * (1.0 + rng.normal(0.0, 0.01)) + rng.normal(0.0, 0.004, n)
    w_meas = (
        traj.w_radps * (1.0 + rng.normal(0.0, 0.02))
        + rng.normal(0.0, 0.004)
        + rng.normal(0.0, 0.01, n)
    )
    yaw = np.concatenate([[0.0], np.cumsum(w_meas[:-1] * traj.dt_s)])
    x = np.concatenate([[0.0], np.cumsum(v_meas[:-1] * np.cos(yaw[:-1]) * traj.dt_s)])
    y = np.concatenate([[0.0], np.cumsum(v_meas[:-1] * np.sin(yaw[:-1]) * traj.dt_s)])
    return np.stack([x, y], axis=-1), yaw, v_meas, w_meas
