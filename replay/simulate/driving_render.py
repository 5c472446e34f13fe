"""What the driving camera draws: the ground markings of the layout, the structures, and each
actor as a few coloured boxes (car: wheels, body, cabin; pedestrian: legs, torso, head;
cyclist: bike, legs, torso, head), plus the pixel-noise pools (see
:mod:`replay.simulate.driving_camera` for the drawing itself)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from replay.simulate.driving_camera import CameraModel, Parts, paint_order, render
from replay.simulate.driving_world import (
    KERB_Y,
    LANE_Y,
    SIDEWALK_Y,
    STOP_OFFSET_M,
    ZEBRA_OFFSET_M,
    DrivingWorld,
    Layout,
)

__all__ = ["SceneDrawer"]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

WHITE = (225, 225, 225)
BIKE_LANE = (70, 80, 130)
LOT = (95, 110, 105)
SKIN = (140, 170, 215)
WINDOWS = (60, 50, 40)
TYRES = (25, 25, 25)
NOISE_SIGMA = {"day": 2.0, "night": 8.0}
NOISE_PAD = 64


def _quad(x0: float, x1: float, y0: float, y1: float, z: float = 0.01) -> F64:
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])


def ground_polygons(layout: Layout) -> tuple[F64, F64, U8]:
    """The road markings and the building lots: ``(G, 2)`` x extents, ``(G, 4, 3)`` quads and
    ``(G, 3)`` BGR colours."""
    out: list[tuple[float, float, F64, tuple[int, int, int]]] = []
    for bx0, bx1 in layout.blocks:
        for y0, y1 in ((-60.0, SIDEWALK_Y[0][0]), (SIDEWALK_Y[1][1], 60.0)):
            out.append((bx0, bx1, _quad(bx0, bx1, y0, y1, 0.0), LOT))
        out.append((bx0, bx1, _quad(bx0, bx1, LANE_Y["bike"] - 0.75, LANE_Y["bike"] + 0.75),
                    BIKE_LANE))
        out.append((bx0, bx1, _quad(bx0, bx1, -1.82, -1.68), WHITE))
        out.append((bx0, bx1, _quad(bx0, bx1, KERB_Y[1] - 2.07, KERB_Y[1] - 1.93), WHITE))
        x = bx0 + 1.0
        while x < bx1 - 3.0:
            out.append((x, x + 3.0, _quad(x, x + 3.0, 1.67, 1.83), WHITE))
            x += 9.0
    for xk in layout.intersections_x_m:
        zx = xk + ZEBRA_OFFSET_M
        y = KERB_Y[0] + 0.3
        while y < KERB_Y[1] - 0.5:
            out.append((zx - 2.0, zx + 2.0, _quad(zx - 2.0, zx + 2.0, y, y + 0.5), WHITE))
            y += 1.0
        sx = xk + STOP_OFFSET_M
        out.append((sx - 0.2, sx + 0.2, _quad(sx - 0.2, sx + 0.2, -3.25, 1.75), WHITE))
    return (np.array([(o[0], o[1]) for o in out]), np.stack([o[2] for o in out]),
            np.array([o[3] for o in out], dtype=np.uint8))


@dataclass(frozen=True, slots=True, kw_only=True)
class _PartTable:
    """Per class: part boxes as fractions of the actor's box (dx, dy0..: centre offset along the
    heading as a share of l; length, width shares; z from, z to as shares of h) and colours
    (0: main colour, 1: secondary colour, else a fixed BGR)."""

    rows: tuple[tuple[float, float, float, float, float, object], ...]


_PARTS = {
    "Car": _PartTable(rows=((0.0, 0.9, 0.95, 0.0, 0.17, TYRES), (0.0, 1.0, 1.0, 0.17, 0.62, 0),
                            (-0.08, 0.55, 0.86, 0.62, 1.0, WINDOWS))),
    "Pedestrian": _PartTable(rows=((0.0, 0.45, 0.7, 0.0, 0.47, 1), (0.0, 0.6, 1.0, 0.47, 0.84, 0),
                                   (0.0, 0.32, 0.4, 0.85, 1.0, SKIN))),
    "Cyclist": _PartTable(rows=((0.0, 1.0, 0.2, 0.03, 0.43, TYRES), (0.05, 0.3, 0.5, 0.3, 0.55, 1),
                                (-0.05, 0.35, 0.8, 0.55, 0.84, 0), (-0.02, 0.2, 0.4, 0.86, 1.0,
                                                                    SKIN))),
}


_PARTS_FAR = ((0.0, 1.0, 1.0, 0.0, 1.0, 0),)
FAR_M = 50.0


class SceneDrawer:
    """Renders the camera image of a world at a tick."""

    def __init__(self, world: DrivingWorld, *, night: bool, rng: np.random.Generator,
                 camera: CameraModel) -> None:
        self.world, self.night, self.camera = world, night, camera
        self.ground = ground_polygons(world.layout)
        self._st_bgr = world.layout.structures.colour[:, ::-1].copy()
        sigma = NOISE_SIGMA["night" if night else "day"]
        n = rng.normal(0.0, sigma, (camera.height, camera.width + NOISE_PAD, 3))
        self.noise = np.stack([np.clip(n, 0, 255), np.clip(-n, 0, 255)]).astype(np.uint8)
        self._rng = rng
        self._bgr = world.colours[:, :, ::-1]

    def actor_parts(self, actors: npt.NDArray[np.intp], tick: int, rank: npt.NDArray[np.int64]
                    ) -> Parts:
        """Each actor as its class's part boxes (one box beyond :data:`FAR_M`), all with the
        actor's ``rank``; an actor's parts stay in their table order."""
        w = self.world
        far = np.abs(w.xy[tick, actors, 0] - w.ego_xy[tick, 0]) > FAR_M
        chunks: list[Parts] = []
        for cls, table in (*_PARTS.items(), ("far", _PartTable(rows=_PARTS_FAR))):
            pick = far if cls == "far" else ~far & np.array([w.classes[int(i)] == cls
                                                            for i in actors], dtype=bool)
            mine = actors[pick]
            if mine.size == 0:
                continue
            rows = table.rows
            dx, fl, fw, z0, z1 = (np.array([r[k] for r in rows], dtype=np.float64)
                                  for k in range(5))
            length, width, height = (w.sizes_m[mine, k][:, None] for k in range(3))
            yaw = w.yaw[tick, mine][:, None]
            x, y = w.xy[tick, mine, 0][:, None], w.xy[tick, mine, 1][:, None]
            centres = np.stack(np.broadcast_arrays(x + np.cos(yaw) * dx * length,
                                                   y + np.sin(yaw) * dx * length,
                                                   (z0 + z1) / 2 * height), axis=2)
            sizes = np.stack(np.broadcast_arrays(fl * length, fw * width, (z1 - z0) * height),
                             axis=2)
            colours = np.empty((mine.size, len(rows), 3), dtype=np.uint8)
            lights = np.zeros((mine.size, len(rows)), dtype=np.int8)
            for k, r in enumerate(rows):
                col = r[5]
                colours[:, k] = self._bgr[mine, col] if isinstance(col, int) else col
                if col == 0 and cls == "Car":
                    lights[:, k] = w.moving[mine]
            n = mine.size * len(rows)
            chunks.append(Parts(centres=centres.reshape(n, 3), sizes=sizes.reshape(n, 3),
                                yaw=np.repeat(yaw[:, 0], len(rows)),
                                colour=colours.reshape(n, 3), lights=lights.reshape(n),
                                rank=np.repeat(rank[pick], len(rows))))
        if not chunks:
            return Parts(centres=np.zeros((0, 3)), sizes=np.zeros((0, 3)), yaw=np.zeros(0),
                         colour=np.zeros((0, 3), dtype=np.uint8),
                         lights=np.zeros(0, dtype=np.int8), rank=np.zeros(0, dtype=np.int64))
        return Parts(**{f: np.concatenate([getattr(c, f) for c in chunks])
                        for f in ("centres", "sizes", "yaw", "colour", "lights", "rank")})

    def draw(self, tick: int, actors: npt.NDArray[np.intp],
             structures: npt.NDArray[np.intp]) -> U8:
        """The BGR image at ``tick`` showing ``actors`` and ``structures`` (indices)."""
        w = self.world
        st = w.layout.structures
        ego = w.ego_xy[tick]
        extent, quads, colours = self.ground
        near = (extent[:, 1] > ego[0] - 5.0) & (extent[:, 0] < ego[0] + 160.0)
        centres, sizes, _yaw = w.boxes_at(tick)
        kinds = np.concatenate([np.full(actors.size, -1), st.kind[structures]])
        order = paint_order(kinds, np.concatenate([centres[actors], st.centres_m[structures]]),
                            np.concatenate([sizes[actors], st.sizes_m[structures]]),
                            ego + np.array([self.camera.mount_in_base_m[0], 0.0]))
        rank = np.empty(order.size, dtype=np.int64)
        rank[order] = np.arange(order.size)
        a = self.actor_parts(actors, tick, rank[:actors.size])
        parts = Parts(
            centres=np.concatenate([st.centres_m[structures], a.centres]),
            sizes=np.concatenate([st.sizes_m[structures], a.sizes]),
            yaw=np.concatenate([np.zeros(structures.size), a.yaw]),
            colour=np.concatenate([self._st_bgr[structures], a.colour]),
            lights=np.concatenate([np.zeros(structures.size, dtype=np.int8), a.lights]),
            rank=np.concatenate([rank[actors.size:], a.rank]))
        offset = int(self._rng.integers(0, NOISE_PAD + 1))
        return render(self.camera, layers=[parts], ground=(quads[near], colours[near]),
                      ego_xy=ego, ego_yaw=0.0,
                      night=self.night, noise=self.noise, noise_offset=offset)
