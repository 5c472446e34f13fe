"""The driving simulator's world: a straight urban road with cross streets, traffic lights,
sidewalks, buildings, trees and lamps, and the actors moving on it (their motion is in
:mod:`replay.simulate.driving_traffic`).

Coordinates: ``odom`` (x along the road in the ego's direction, y left, z up; the ego starts at
the origin). Cross sections (y, m): ego lane centre 0 (lanes 3.5 m), oncoming lane 3.5, bike lane
-2.5 (-3.25..-1.75), parking strips -4.25 and 6.25 (2 m), kerbs at -5.25 and 7.25, sidewalks
-9.25..-5.25 and 7.25..11.25, buildings beyond -10.25 / 12.25. Cross streets (11 m wide, two
lanes at ±1.75 m from their axis) every 120-180 m; a zebra crossing across the main road at
``X - 7.5`` (the cross street's sidewalk line), the main road's stop line at ``X - 10.5``.

Traffic lights (one per intersection, seeded phase): main road green 20 s, all red 3 s, cross
street green 14 s (the pedestrians' walk phase on the zebra crossing), all red 3 s.

Everything the sensors see is an oriented box: actors (yaw about z) and structures
(axis-aligned). The layout depends on the seed only, not on day/night, so a day and a night drive
of one seed share their traffic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "CLASSES",
    "DrivingWorld",
    "Layout",
    "Structures",
    "box_corners",
    "build_layout",
    "lights_green",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]

CLASSES = ("Car", "Pedestrian", "Cyclist")

LANE_Y = {"ego": 0.0, "oncoming": 3.5, "bike": -2.5}
PARK_Y = (-4.25, 6.25)
KERB_Y = (-5.25, 7.25)
SIDEWALK_Y = ((-9.25, -5.25), (7.25, 11.25))
BUILDING_Y = (-10.25, 12.25)
CROSS_HALF_M = 5.5
CROSS_LANE_M = 1.75
ZEBRA_OFFSET_M = -7.5
STOP_OFFSET_M = -10.5
SIDEWALK_H_M = 0.15
CYCLE_S = (20.0, 3.0, 14.0, 3.0)
"""Main green, all red, cross green, all red."""

# structure kinds
SIDEWALK, BUILDING, LAMP, TRUNK, CROWN, POLE = range(6)
KIND_NAMES = ("sidewalk", "building", "lamp", "trunk", "crown", "pole")


def lights_green(offset_s: F64, t_s: float, *, main: bool) -> npt.NDArray[np.bool_]:
    """Per intersection: is the main road (or the cross street) green at ``t_s``?"""
    g, r1, c, _r2 = CYCLE_S
    phase = np.mod(t_s + offset_s, sum(CYCLE_S))
    if main:
        return np.asarray(phase < g)
    return np.asarray((phase >= g + r1) & (phase < g + r1 + c))


def box_corners(centres: F64, sizes: F64, yaw: F64) -> F64:
    """``(N, 8, 3)`` corners of boxes (centre, full l/w/h, yaw about z); corner ``i`` has
    x sign of bit 0, y of bit 1, z of bit 2 (``-`` for 0)."""
    signs = np.array([[(i & 1) * 2 - 1, ((i >> 1) & 1) * 2 - 1, ((i >> 2) & 1) * 2 - 1]
                      for i in range(8)], dtype=np.float64)
    local = signs[None, :, :] * (sizes[:, None, :] / 2)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    out = np.empty_like(local)
    out[..., 0] = c * local[..., 0] - s * local[..., 1] + centres[:, None, 0]
    out[..., 1] = s * local[..., 0] + c * local[..., 1] + centres[:, None, 1]
    out[..., 2] = local[..., 2] + centres[:, None, 2]
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class Structures:
    """Static axis-aligned boxes: centres and full sizes (x, y, z extents) in ``odom``."""

    centres_m: F64
    sizes_m: F64
    kind: I64
    reflectivity: F64
    colour: U8
    """``(S, 3)`` RGB."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Layout:
    """The static world of one seed."""

    length_m: float
    intersections_x_m: F64
    light_offsets_s: F64
    structures: Structures
    blocks: tuple[tuple[float, float], ...]
    """x extents of the blocks between cross streets (sidewalks, parking, buildings)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class DrivingWorld:
    """The world and every actor's box at every tick (``T`` ticks at the camera rate)."""

    layout: Layout
    tick_s: F64
    """``(T,)`` tick times from the start (s)."""
    ego_xy: F64
    """``(T, 2)``; the ego's yaw is 0 (the road is straight)."""
    ego_speed_mps: F64
    classes: tuple[str, ...]
    """``(A,)`` class per actor."""
    sizes_m: F64
    """``(A, 3)`` length, width, height."""
    xy: F64
    """``(T, A, 2)`` box centres on the ground plane."""
    yaw: F64
    """``(T, A)``."""
    moving: npt.NDArray[np.bool_]
    """``(A,)`` whether the actor ever moves (parked cars and standing people do not)."""
    colours: U8
    """``(A, 2, 3)`` RGB: main and secondary colour (car body / windows, shirt / trousers)."""
    reflectivity: F64
    appearance: F32
    """``(A, D)`` unit appearance vectors (what an ideal re-identification network sees)."""
    behaviour: tuple[str, ...]
    """Per actor: ``parked``, ``lane``, ``oncoming``, ``cross``, ``turning``, ``cyclist``,
    ``walker``, ``zebra``, ``jaywalker``, ``standing``."""

    def boxes_at(self, tick: int) -> tuple[F64, F64, F64]:
        """Centres ``(A, 3)``, sizes ``(A, 3)``, yaw ``(A,)`` of every actor at ``tick``."""
        centres = np.empty((len(self.classes), 3))
        centres[:, :2] = self.xy[tick]
        centres[:, 2] = self.sizes_m[:, 2] / 2
        return centres, self.sizes_m, self.yaw[tick]


# ---------------------------------------------------------------------------------------------
# The static layout.


def _intersections(rng: np.random.Generator, length_m: float) -> F64:
    xs = [float(rng.uniform(55.0, 90.0))]
    while xs[-1] < length_m:
        xs.append(xs[-1] + float(rng.uniform(120.0, 180.0)))
    return np.asarray(xs)


def _blocks(xs: F64, start_m: float, end_m: float) -> list[tuple[float, float]]:
    edges = [start_m]
    for x in xs:
        edges += [x - CROSS_HALF_M - 4.0, x + CROSS_HALF_M + 4.0]
    edges.append(max(end_m, edges[-1] + 40.0))
    return [(edges[i], edges[i + 1]) for i in range(0, len(edges), 2)]


_BUILDING_COLOURS = np.array([[176, 160, 140], [150, 130, 120], [200, 190, 170], [120, 110, 105],
                              [170, 120, 100], [190, 175, 150], [140, 150, 160]], dtype=np.uint8)


def build_layout(seed: int, *, length_m: float) -> Layout:
    """The road, blocks, lights and structures for ``seed`` (x from -80 m to ``length_m``)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    xs = _intersections(rng, length_m)
    offsets = rng.uniform(0.0, sum(CYCLE_S), xs.size)
    blocks = _blocks(xs, -80.0, length_m + 40.0)
    boxes: list[tuple[float, float, float, float, float, float, int, float, tuple[int, ...]]] = []

    def add(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float, kind: int,
            refl: float, colour: tuple[int, ...]) -> None:
        boxes.append(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2, x1 - x0, y1 - y0, z1 - z0,
                      kind, refl, colour))

    for bx0, bx1 in blocks:
        for side, (sy0, sy1) in enumerate(SIDEWALK_Y):
            add(bx0, bx1, sy0, sy1, 0.0, SIDEWALK_H_M, SIDEWALK, 0.25, (168, 166, 160))
            sign = -1.0 if side == 0 else 1.0
            front = BUILDING_Y[side]
            x = bx0 + float(rng.uniform(0.0, 4.0))
            while x < bx1 - 6.0:
                width = min(float(rng.uniform(8.0, 30.0)), bx1 - x)
                setback = float(rng.uniform(0.0, 3.0))
                depth = float(rng.uniform(10.0, 18.0))
                height = float(rng.uniform(5.0, 22.0))
                y_near = front + sign * setback
                y_far = y_near + sign * depth
                colour = tuple(int(c) for c in _BUILDING_COLOURS[rng.integers(len(
                    _BUILDING_COLOURS))])
                add(x, x + width, min(y_near, y_far), max(y_near, y_far), 0.0, height, BUILDING,
                    float(rng.uniform(0.2, 0.45)), colour)
                x += width + (0.0 if rng.random() < 0.3 else float(rng.uniform(1.5, 8.0)))
            kerb = KERB_Y[side] + sign * 0.45
            x = bx0 + float(rng.uniform(2.0, 10.0))
            while x < bx1 - 1.0:
                add(x - 0.1, x + 0.1, kerb - 0.1, kerb + 0.1, SIDEWALK_H_M, 6.5, LAMP, 0.45,
                    (90, 95, 100))
                x += float(rng.uniform(22.0, 32.0))
            tree_y = KERB_Y[side] + sign * 1.4
            x = bx0 + float(rng.uniform(5.0, 15.0))
            while x < bx1 - 2.0:
                if rng.random() < 0.7:
                    add(x - 0.18, x + 0.18, tree_y - 0.18, tree_y + 0.18, SIDEWALK_H_M, 2.8,
                        TRUNK, 0.2, (95, 70, 50))
                    r = float(rng.uniform(1.0, 1.5))
                    add(x - r, x + r, tree_y - r, tree_y + r, 2.8, 2.8 + float(rng.uniform(
                        1.8, 2.8)), CROWN, 0.15, (60, 110, 55))
                x += float(rng.uniform(12.0, 24.0))
    for x in xs:  # light poles on the four corners
        for px in (x - CROSS_HALF_M - 0.8, x + CROSS_HALF_M + 0.8):
            for py in (KERB_Y[0] - 0.6, KERB_Y[1] + 0.6):
                add(px - 0.12, px + 0.12, py - 0.12, py + 0.12, SIDEWALK_H_M, 5.0, POLE, 0.4,
                    (60, 60, 60))
    arr = np.asarray([b[:6] for b in boxes], dtype=np.float64)
    structures = Structures(
        centres_m=arr[:, :3].copy(), sizes_m=arr[:, 3:6].copy(),
        kind=np.asarray([b[6] for b in boxes], dtype=np.int64),
        reflectivity=np.asarray([b[7] for b in boxes], dtype=np.float64),
        colour=np.asarray([b[8] for b in boxes], dtype=np.uint8))
    return Layout(length_m=length_m, intersections_x_m=xs, light_offsets_s=offsets,
                  structures=structures, blocks=tuple(blocks))


def gaps_between(xs: F64, sizes: F64, x: float, half_m: float) -> bool:
    """Whether the interval ``x ± half_m`` is free of the parked boxes at ``xs`` (lengths)."""
    return bool(np.all(np.abs(xs - x) > sizes / 2 + half_m))


def wrap_angle(a: F64 | float) -> F64:
    return np.asarray(np.mod(np.asarray(a) + math.pi, 2 * math.pi) - math.pi)
