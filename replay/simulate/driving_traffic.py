"""Traffic of the driving simulator: who is where at every tick.

Vehicles (the ego, cars in both directions, cross traffic, cyclists in the bike lane) follow
their lanes with the Intelligent Driver Model (Treiber et al. 2000) and stop at red lights;
a right-turning car leaves its cross-street lane on a 5 m arc and joins the ego's lane.
Pedestrians follow scripted paths: sidewalk walkers (both directions, turning the corner at
the block's end), people crossing on the zebra during the walk phase after waiting at the kerb,
jaywalkers stepping out between parked cars when the lanes are clear, and standing groups.
Parked cars line both parking strips. All of it is drawn from ``seed`` (not from the scene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from replay.simulate.driving_world import (
    CROSS_LANE_M,
    CYCLE_S,
    KERB_Y,
    LANE_Y,
    PARK_Y,
    SIDEWALK_Y,
    STOP_OFFSET_M,
    ZEBRA_OFFSET_M,
    DrivingWorld,
    Layout,
    build_layout,
    lights_green,
)

__all__ = ["APPEARANCE_DIM", "TICK_HZ", "build_world"]

F64 = npt.NDArray[np.float64]
TICK_HZ = 30
APPEARANCE_DIM = 128
TURN_RADIUS_M = 5.0

# IDM (a, b, T, s0) per vehicle kind: cars and cyclists.
IDM_CAR = (1.5, 2.0, 1.3, 2.5)
IDM_BIKE = (1.0, 1.5, 1.0, 1.5)
MAX_BRAKE_MPS2 = 5.0

CAR_COLOURS = np.array([[235, 235, 235], [190, 192, 196], [30, 30, 34], [170, 20, 25],
                        [25, 60, 150], [110, 112, 118], [30, 90, 50], [230, 190, 30],
                        [120, 60, 30], [90, 150, 200]], dtype=np.uint8)
CLOTHES = np.array([[200, 40, 40], [40, 80, 180], [240, 240, 240], [30, 30, 30], [220, 200, 60],
                    [60, 140, 70], [150, 80, 150], [230, 120, 40], [100, 100, 110],
                    [60, 40, 30]], dtype=np.uint8)


@dataclass(slots=True)
class _Actors:
    """Actors as they are being made."""

    classes: list[str] = field(default_factory=list)
    sizes: list[tuple[float, float, float]] = field(default_factory=list)
    behaviour: list[str] = field(default_factory=list)
    tracks: list[tuple[F64, F64]] = field(default_factory=list)
    """Per actor ``(T, 2)`` positions and ``(T,)`` yaw."""

    def add(self, cls: str, size: tuple[float, float, float], behaviour: str, xy: F64,
            yaw: F64) -> None:
        self.classes.append(cls)
        self.sizes.append(size)
        self.behaviour.append(behaviour)
        self.tracks.append((xy, yaw))


def _car_size(rng: np.random.Generator) -> tuple[float, float, float]:
    return (float(np.clip(rng.normal(4.3, 0.25), 3.7, 5.0)),
            float(np.clip(rng.normal(1.8, 0.07), 1.6, 2.0)),
            float(np.clip(rng.normal(1.5, 0.08), 1.35, 1.75)))


def _ped_size(rng: np.random.Generator) -> tuple[float, float, float]:
    return (float(np.clip(rng.normal(0.8, 0.08), 0.6, 1.0)),
            float(np.clip(rng.normal(0.6, 0.05), 0.5, 0.75)),
            float(np.clip(rng.normal(1.74, 0.09), 1.5, 1.95)))


def _bike_size(rng: np.random.Generator) -> tuple[float, float, float]:
    return (float(np.clip(rng.normal(1.76, 0.08), 1.6, 1.95)),
            float(np.clip(rng.normal(0.6, 0.04), 0.5, 0.7)),
            float(np.clip(rng.normal(1.74, 0.06), 1.6, 1.9)))


# ---------------------------------------------------------------------------------------------
# Vehicles on lanes (IDM).


@dataclass(frozen=True, slots=True, kw_only=True)
class _Lane:
    origin: tuple[float, float]
    direction: tuple[float, float]
    stops: F64
    """Stop lines (front bumper, lane coordinate) and the intersection of each."""
    stop_int: npt.NDArray[np.int64]
    main: bool


@dataclass(slots=True)
class _Vehicle:
    lane: int
    s: float
    v: float
    v0: float
    idm: tuple[float, float, float, float]
    size: tuple[float, float, float]
    cls: str
    behaviour: str
    turn_at: int = -1
    """For a right-turner: the intersection whose arc takes it into the ego lane."""


def _lanes(layout: Layout) -> list[_Lane]:
    xs = layout.intersections_x_m
    idx = np.arange(xs.size)
    fwd = xs + STOP_OFFSET_M
    lanes = [
        _Lane(origin=(0.0, LANE_Y["ego"]), direction=(1.0, 0.0), stops=fwd, stop_int=idx,
              main=True),
        _Lane(origin=(0.0, LANE_Y["oncoming"]), direction=(-1.0, 0.0),
              stops=np.sort(-(xs - STOP_OFFSET_M)), stop_int=idx[::-1], main=True),
        _Lane(origin=(0.0, LANE_Y["bike"]), direction=(1.0, 0.0), stops=fwd, stop_int=idx,
              main=True),
    ]
    for k, x in enumerate(xs):
        lanes.append(_Lane(origin=(float(x) + CROSS_LANE_M, 0.0), direction=(0.0, 1.0),
                           stops=np.array([SIDEWALK_Y[0][0] - 1.0]), stop_int=np.array([k]),
                           main=False))
        lanes.append(_Lane(origin=(float(x) - CROSS_LANE_M, 0.0), direction=(0.0, -1.0),
                           stops=np.array([-(SIDEWALK_Y[1][1] + 1.0)]), stop_int=np.array([k]),
                           main=False))
    return lanes


def _vehicles(rng: np.random.Generator, layout: Layout) -> list[_Vehicle]:
    length = layout.length_m
    out = [_Vehicle(lane=0, s=0.0, v=8.0, v0=10.0, idm=IDM_CAR, size=(4.5, 1.8, 1.5),
                    cls="ego", behaviour="ego")]
    s = 18.0
    for _ in range(int(rng.integers(2, 4))):
        s += float(rng.uniform(12.0, 50.0))
        out.append(_Vehicle(lane=0, s=s, v=8.0, v0=float(rng.uniform(9.0, 13.0)), idm=IDM_CAR,
                            size=_car_size(rng), cls="Car", behaviour="lane"))
    s = 0.0
    for _ in range(int(rng.integers(0, 3))):
        s -= float(rng.uniform(14.0, 35.0))
        out.append(_Vehicle(lane=0, s=s, v=8.0, v0=float(rng.uniform(9.0, 12.0)), idm=IDM_CAR,
                            size=_car_size(rng), cls="Car", behaviour="lane"))
    x = length + 60.0
    while x > -60.0:
        v0 = float(rng.uniform(8.5, 12.5))
        out.append(_Vehicle(lane=1, s=-x, v=0.8 * v0, v0=v0, idm=IDM_CAR, size=_car_size(rng),
                            cls="Car", behaviour="oncoming"))
        x -= float(rng.uniform(25.0, 80.0))
    x = float(rng.uniform(15.0, 40.0))
    while x < length:
        v0 = float(rng.uniform(3.5, 6.0))
        out.append(_Vehicle(lane=2, s=x, v=v0, v0=v0, idm=IDM_BIKE, size=_bike_size(rng),
                            cls="Cyclist", behaviour="cyclist"))
        x += float(rng.uniform(40.0, 140.0))
    approach_m = 10.0 * (length - 160.0) / 14.0 + 60.0  # what arrives during the drive
    for k in range(layout.intersections_x_m.size):
        if layout.intersections_x_m[k] > length - 100.0:
            break
        for lane, stop in ((3 + 2 * k, SIDEWALK_Y[0][0] - 1.0),
                           (4 + 2 * k, -(SIDEWALK_Y[1][1] + 1.0))):
            # a queue at the stop line, then traffic arriving over the whole drive
            s = stop - float(rng.uniform(3.0, 15.0))
            turner = lane % 2 == 1 and rng.random() < 0.7
            j = 0
            while s > -approach_m:
                size = _car_size(rng)
                queued = j < 2
                out.append(_Vehicle(lane=lane, s=s - size[0] / 2, v=0.0 if queued else 8.0,
                                    v0=float(rng.uniform(8.0, 11.0)), idm=IDM_CAR, size=size,
                                    cls="Car", behaviour="turning" if turner and j == 0
                                    else "cross", turn_at=k if turner and j == 0 else -1))
                s -= size[0] + (float(rng.uniform(6.0, 20.0)) if queued
                                else float(rng.uniform(40.0, 140.0)))
                j += 1
            s = float(rng.uniform(20.0, 60.0))
            for _ in range(int(rng.integers(0, 3))):
                out.append(_Vehicle(lane=lane, s=s, v=8.0, v0=float(rng.uniform(8.0, 11.0)),
                                    idm=IDM_CAR, size=_car_size(rng), cls="Car",
                                    behaviour="cross"))
                s += float(rng.uniform(15.0, 40.0))
    return out


def _drive(vehicles: list[_Vehicle], lanes: list[_Lane], layout: Layout,
           ticks: int) -> tuple[F64, F64, F64]:
    """Integrate every vehicle at the tick rate: ``(T, V, 2)`` positions, ``(T, V)`` yaw and
    ``(T, V)`` speed."""
    n = len(vehicles)
    dt = 1.0 / TICK_HZ
    lane = np.array([v.lane for v in vehicles])
    s = np.array([v.s for v in vehicles])
    vel = np.array([v.v for v in vehicles])
    v0 = np.array([v.v0 for v in vehicles])
    a, b, t_head, s0 = (np.array([v.idm[i] for v in vehicles]) for i in range(4))
    half = np.array([v.size[0] / 2 for v in vehicles])
    origin = np.array([lanes[i].origin for i in range(len(lanes))])
    direction = np.array([lanes[i].direction for i in range(len(lanes))])
    # stop lines of every lane in one sorted key (lane * BIG + s)
    big = 1e5
    keys, line_int, line_main, line_lane = [], [], [], []
    for i, ln in enumerate(lanes):
        keys += list(i * big + ln.stops)
        line_int += list(ln.stop_int)
        line_main += [ln.main] * ln.stops.size
        line_lane += [i] * ln.stops.size
    key_arr = np.array(keys)
    order = np.argsort(key_arr)
    key_arr, int_arr = key_arr[order], np.array(line_int)[order]
    main_arr, lane_arr = np.array(line_main)[order], np.array(line_lane)[order]
    arc = {i: (vehicles[i].turn_at, 0.0) for i in range(n) if vehicles[i].turn_at >= 0}
    in_arc: dict[int, float] = {}
    xy = np.empty((ticks, n, 2))
    yaw = np.empty((ticks, n))
    speed = np.empty((ticks, n))
    lane_yaw = np.arctan2(direction[:, 1], direction[:, 0])
    xs = layout.intersections_x_m
    for k in range(ticks):
        t = k * dt
        pos = origin[lane] + s[:, None] * direction[lane]
        hdg = lane_yaw[lane].copy()
        for i, theta in in_arc.items():
            cx = xs[arc[i][0]] + CROSS_LANE_M + TURN_RADIUS_M
            cy = -TURN_RADIUS_M
            pos[i] = (cx + TURN_RADIUS_M * math.cos(theta), cy + TURN_RADIUS_M * math.sin(theta))
            hdg[i] = theta - math.pi / 2
        xy[k], yaw[k], speed[k] = pos, hdg, vel
        active = np.ones(n, dtype=bool)
        for i in in_arc:
            active[i] = False
        # leaders: the next active vehicle ahead in the same lane
        idx = np.flatnonzero(active)
        srt = idx[np.lexsort((s[idx], lane[idx]))]
        gap = np.full(n, np.inf)
        dv = np.zeros(n)
        same = lane[srt[1:]] == lane[srt[:-1]]
        fol, lead = srt[:-1][same], srt[1:][same]
        gap[fol] = s[lead] - s[fol] - half[lead] - half[fol]
        dv[fol] = vel[fol] - vel[lead]
        # red lights: a stationary leader at the stop line for those that can still stop
        front = lane * big + s + half
        j = np.searchsorted(key_arr, front)
        ok = j < key_arr.size
        jj = np.where(ok, j, 0)
        ok &= lane_arr[jj] == lane
        green_main = lights_green(layout.light_offsets_s, t, main=True)
        green_cross = lights_green(layout.light_offsets_s, t, main=False)
        green = np.where(main_arr[jj], green_main[int_arr[jj]], green_cross[int_arr[jj]])
        d_line = key_arr[jj] - front
        stop = ok & ~green & (d_line < 120.0) & ((d_line > vel**2 / (2 * MAX_BRAKE_MPS2))
                                                 | (vel < 1.0))
        use = stop & (d_line < gap)
        gap = np.where(use, d_line, gap)
        dv = np.where(use, vel, dv)
        s_star = s0 + np.maximum(0.0, vel * t_head + vel * dv / (2 * np.sqrt(a * b)))
        acc = a * (1 - (vel / v0) ** 4 - (s_star / np.maximum(gap, 0.1)) ** 2)
        acc = np.clip(acc, -9.0, a)
        vel = np.maximum(0.0, vel + acc * dt)
        for i in in_arc:
            vel[i] = vehicles[i].v
        s = s + vel * dt * active
        for i, (kk, _) in arc.items():
            if i in in_arc:
                theta = in_arc[i] - vehicles[i].v * dt / TURN_RADIUS_M
                if theta <= math.pi / 2:  # the arc is done: join the ego lane
                    del in_arc[i]
                    lane[i] = 0
                    s[i] = float(xs[kk]) + CROSS_LANE_M + TURN_RADIUS_M
                    vel[i] = vehicles[i].v
                else:
                    in_arc[i] = theta
            elif lane[i] != 0 and s[i] >= -TURN_RADIUS_M:
                merge = float(xs[kk]) + CROSS_LANE_M + TURN_RADIUS_M
                busy = (lane == 0) & active & (np.abs(s - merge + 2.0) < 10.0)
                if busy.any():  # wait at the corner for the ego lane to clear
                    s[i], vel[i] = -TURN_RADIUS_M, 0.0
                else:
                    vehicles[i].v = max(float(vel[i]), 3.0)
                    in_arc[i] = math.pi
    return xy, yaw, speed


# ---------------------------------------------------------------------------------------------
# Pedestrians on scripted paths.


def _path(points: list[tuple[float, float]], *, speed: float, start_s: float,
          holds: dict[int, float], tick_s: F64) -> tuple[F64, F64]:
    """Walk ``points`` at ``speed`` from ``start_s`` (standing at the first point before),
    waiting at point ``i`` until ``holds[i]``; ``(T, 2)`` positions and ``(T,)`` headings."""
    p = np.asarray(points, dtype=np.float64)
    seg = np.diff(p, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    times, arcs = [start_s], [0.0]
    t = start_s
    for i in range(1, len(p)):
        t += seg_len[i - 1] / speed
        times.append(t)
        arcs.append(cum[i])
        if i in holds and holds[i] > t:
            t = holds[i]
            times.append(t)
            arcs.append(cum[i])
    arc = np.interp(tick_s, times, arcs)
    xy = np.stack([np.interp(arc, cum, p[:, 0]), np.interp(arc, cum, p[:, 1])], axis=1)
    heading_seg = np.arctan2(seg[:, 1], seg[:, 0])
    which = np.clip(np.searchsorted(cum, arc, side="right") - 1, 0, len(seg) - 1)
    return xy, heading_seg[which]


def _crossing_clear(xy_walk: F64, tick0: int, veh_xy: F64, veh_yaw: F64,
                    veh_size: F64) -> bool:
    """No vehicle within a safety margin of the walker over the ticks it crosses: the
    vehicle's footprint grown by 1 m and by 1.5 s of its velocity."""
    ticks = veh_xy.shape[0]
    n = min(xy_walk.shape[0], ticks - tick0 - 1)
    if n <= 0:
        return True
    here = veh_xy[tick0:tick0 + n]
    vel = (veh_xy[tick0 + 1:tick0 + n + 1] - here) * TICK_HZ
    c, s = np.abs(np.cos(veh_yaw[tick0:tick0 + n])), np.abs(np.sin(veh_yaw[tick0:tick0 + n]))
    half_l, half_w = veh_size[None, :, 0] / 2, veh_size[None, :, 1] / 2
    reach_x = c * half_l + s * half_w + 1.0 + 1.5 * np.abs(vel[..., 0])
    reach_y = s * half_l + c * half_w + 1.0 + 1.5 * np.abs(vel[..., 1])
    d = np.abs(here - xy_walk[:n, None, :])
    return not bool(((d[..., 0] < reach_x) & (d[..., 1] < reach_y)).any())


def _clear_from(earliest_s: float, kerb: tuple[float, float], far: tuple[float, float],
                speed: float, veh_xy: F64, veh_yaw: F64, veh_size: F64, *,
                within_s: float = 30.0) -> float | None:
    """The first time from ``earliest_s`` (0.5 s steps, ``within_s`` at most) at which walking
    from ``kerb`` to ``far`` meets no vehicle."""
    length = math.dist(kerb, far)
    steps = np.arange(0.0, length / speed, 1 / TICK_HZ)
    frac = (steps * speed / length)[:, None]
    walk_xy = np.asarray(kerb) + frac * (np.asarray(far) - np.asarray(kerb))
    # only the vehicles that come within 60 m of the crossing in the window can matter
    t0 = round(max(0.0, earliest_s) * TICK_HZ)
    t1 = min(veh_xy.shape[0], t0 + round((within_s + length / speed) * TICK_HZ) + 2)
    if t1 <= t0:
        return max(0.0, earliest_s)
    near = np.any(np.abs(veh_xy[t0:t1, :, 0] - kerb[0]) < 60.0, axis=0)
    veh_xy, veh_yaw, veh_size = veh_xy[:, near], veh_yaw[:, near], veh_size[near]
    for cand in np.arange(max(0.0, earliest_s), max(0.0, earliest_s) + within_s, 0.5):
        if _crossing_clear(walk_xy, round(float(cand) * TICK_HZ), veh_xy, veh_yaw, veh_size):
            return max(float(cand), earliest_s)
    return None


def _pedestrians(rng: np.random.Generator, layout: Layout, actors: _Actors, tick_s: F64,
                 veh_xy: F64, veh_yaw: F64, veh_size: F64, parked_x: list[list[float]]) -> None:
    xs = layout.intersections_x_m
    for bx0, bx1 in layout.blocks:
        for side in (0, 1):
            sign = -1.0 if side == 0 else 1.0
            # sidewalk walkers in two bands (one per direction); they turn the corner at the
            # block's end; nobody overtakes (a follower keeps at most its leader's pace)
            walkers = []
            for _ in range(int(rng.poisson((bx1 - bx0) / 28.0))):
                direction = 1.0 if rng.random() < 0.5 else -1.0
                walkers.append((direction, float(rng.uniform(bx0 + 2.0, bx1 - 2.0)),
                                float(rng.uniform(1.0, 1.6)), float(rng.uniform(-0.2, 0.2))))
            for direction in (1.0, -1.0):
                group = sorted((w for w in walkers if w[0] == direction),
                               key=lambda w: -direction * w[1])
                pace = math.inf
                band = KERB_Y[side] + sign * (1.4 if direction * sign < 0 else 2.8)
                corner_x = (bx1 + 2.0) if direction > 0 else (bx0 - 2.0)
                ahead = math.inf
                for _d, x0, speed, jitter in group:
                    pace = min(pace, speed)
                    x = min(direction * x0, ahead - 1.6) * direction  # 1.6 m behind the next
                    ahead = direction * x
                    y = band + jitter
                    pts = [(x, y), (corner_x, y), (corner_x, y + sign * 120.0)]
                    xy, hdg = _path(pts, speed=pace, start_s=0.0, holds={}, tick_s=tick_s)
                    actors.add("Pedestrian", _ped_size(rng), "walker", xy, hdg)
            # a standing group by the kerb
            if rng.random() < 0.5:
                x = float(rng.uniform(bx0 + 4.0, bx1 - 4.0))
                y = SIDEWALK_Y[side][0 if side == 0 else 1] - sign * 0.3  # by the buildings
                for j in range(int(rng.integers(2, 4))):
                    px = x + 0.9 * j
                    face = 0.0 if j % 2 == 0 else math.pi
                    xy = np.tile([px, y + float(rng.uniform(-0.2, 0.2))], (tick_s.size, 1))
                    actors.add("Pedestrian", _ped_size(rng), "standing", xy,
                               np.full(tick_s.size, face))
    # zebra crossings during the walk phases: wait at the kerb, cross, walk away
    g, r1, c, _r2 = CYCLE_S
    period = sum(CYCLE_S)
    for k, x in enumerate(xs):
        first = g + r1 - layout.light_offsets_s[k]
        for n in range(-1, int(tick_s[-1] / period) + 2):
            walk = first + n * period
            if walk + c < 0 or walk > tick_s[-1] - 2.0:
                continue
            for side in (0, 1):
                sign = -1.0 if side == 0 else 1.0
                # walking lines 0.75 m apart across the zebra: even ones from the right side,
                # odd ones from the left, so people meet without walking through each other
                slots = (0, 2, 4) if side == 0 else (1, 3)
                count = min(int(rng.poisson(1.2)), len(slots))
                for slot in rng.permutation(slots)[:count]:
                    zx = x + ZEBRA_OFFSET_M - 1.5 + 0.75 * int(slot)
                    kerb = (zx, KERB_Y[side] + sign * 0.4)
                    far = (zx, KERB_Y[1 - side] - sign * 0.4)
                    speed = float(rng.uniform(1.1, 1.6))
                    come = (zx, kerb[1] + sign * float(rng.uniform(10.0, 30.0)))
                    arrive = walk - float(rng.uniform(0.0, 10.0))
                    go = _clear_from(walk + float(rng.uniform(0.5, 2.0)), kerb, far, speed,
                                     veh_xy, veh_yaw, veh_size, within_s=2.0)
                    if go is None:
                        continue
                    start = arrive - math.dist(come, kerb) / speed
                    pts = [come, kerb, far, (zx, far[1] - sign * 100.0)]
                    xy, hdg = _path(pts, speed=speed, start_s=start, holds={1: go},
                                    tick_s=tick_s)
                    actors.add("Pedestrian", _ped_size(rng), "zebra", xy, hdg)
    # jaywalkers: out between the parked cars, across when the lanes are clear
    for bx0, bx1 in layout.blocks:
        if bx1 < 20.0 or rng.random() > 0.6:
            continue
        jx = float(rng.uniform(max(bx0, 20.0) + 8.0, bx1 - 8.0)) if bx1 - max(bx0, 20.0) > 20 \
            else None
        if jx is None:
            continue
        for side in (0, 1):
            parked_x[side] = [p for p in parked_x[side] if abs(p - jx) > 3.6]
        speed = float(rng.uniform(1.2, 1.8))
        kerb = (jx, KERB_Y[0] + 0.3)
        far = (jx + 0.8, KERB_Y[1] + 0.6)
        desired = float(rng.uniform(0.0, max(1.0, tick_s[-1] - 10.0)))
        when = _clear_from(desired, kerb, far, speed, veh_xy, veh_yaw, veh_size)
        if when is None:
            continue
        come = (jx, SIDEWALK_Y[0][1] - 2.5)
        pts = [come, kerb, far, (far[0] + 60.0, SIDEWALK_Y[1][0] + 1.2)]
        xy, hdg = _path(pts, speed=speed, start_s=when - 6.0 - math.dist(come, kerb) / speed,
                        holds={1: when}, tick_s=tick_s)
        actors.add("Pedestrian", _ped_size(rng), "jaywalker", xy, hdg)


def _parked(rng: np.random.Generator, layout: Layout) -> list[list[float]]:
    out: list[list[float]] = [[], []]
    for bx0, bx1 in layout.blocks:
        for side in (0, 1):
            x = bx0 + 6.0 + float(rng.uniform(0.0, 4.0))
            while x < bx1 - 8.0:
                out[side].append(x + 2.3)
                x += 4.6 + (float(rng.uniform(8.0, 20.0)) if rng.random() < 0.2
                            else float(rng.uniform(1.0, 5.0)))
    return out


def _with_a_red_light(layout: Layout, duration_s: float) -> Layout:
    """Make the first intersection the ego reaches between 8 s and 12 s before the end turn
    red shortly before it arrives (at ~10 m/s), so every drive of 20 s or more has a stop."""
    arrive = (layout.intersections_x_m + STOP_OFFSET_M - 2.25) / 10.0 + 0.2
    pick = np.flatnonzero((arrive >= 8.0) & (arrive <= duration_s - 12.0))
    if pick.size == 0:
        return layout
    k = int(pick[0])
    offsets = layout.light_offsets_s.copy()
    offsets[k] = (CYCLE_S[0] - (arrive[k] - 2.5)) % sum(CYCLE_S)
    return replace(layout, light_offsets_s=offsets)


def build_world(seed: int, *, duration_s: float) -> DrivingWorld:
    """The layout and every actor's box at every tick of a ``duration_s`` drive."""
    ticks = max(1, round(duration_s * TICK_HZ))
    tick_s = np.arange(ticks) / TICK_HZ
    layout = _with_a_red_light(build_layout(seed, length_m=14.0 * duration_s + 160.0),
                               duration_s)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))
    lanes = _lanes(layout)
    vehicles = _vehicles(rng, layout)
    veh_xy, veh_yaw, veh_speed = _drive(vehicles, lanes, layout, ticks)
    actors = _Actors()
    for i, v in enumerate(vehicles[1:], start=1):
        actors.add(v.cls, v.size, v.behaviour, veh_xy[:, i], veh_yaw[:, i])
    parked_x = _parked(rng, layout)
    veh_size = np.array([v.size for v in vehicles])
    _pedestrians(rng, layout, actors, tick_s, veh_xy, veh_yaw, veh_size, parked_x)
    for side in (0, 1):
        for x in parked_x[side]:
            actors.add("Car", _car_size(rng), "parked", np.tile([x, PARK_Y[side]], (ticks, 1)),
                       np.full(ticks, 0.0 if side == 0 else math.pi))
    n = len(actors.classes)
    xy = np.stack([t[0] for t in actors.tracks], axis=1)
    yaw = np.stack([t[1] for t in actors.tracks], axis=1)
    colours = np.empty((n, 2, 3), dtype=np.uint8)
    refl = np.empty(n)
    for i, cls in enumerate(actors.classes):
        if cls == "Car":
            colours[i, 0] = CAR_COLOURS[rng.integers(len(CAR_COLOURS))]
            colours[i, 1] = (40, 48, 60)
            refl[i] = float(rng.uniform(0.25, 0.6))
        else:
            colours[i] = CLOTHES[rng.choice(len(CLOTHES), 2, replace=False)]
            refl[i] = float(rng.uniform(0.15, 0.3))
    appearance = rng.normal(size=(n, APPEARANCE_DIM))
    appearance /= np.linalg.norm(appearance, axis=1, keepdims=True)
    moving = np.any(np.abs(np.diff(xy, axis=0)).sum(axis=2) > 1e-6, axis=0) if ticks > 1 \
        else np.zeros(n, dtype=bool)
    return DrivingWorld(
        layout=layout, tick_s=tick_s, ego_xy=veh_xy[:, 0], ego_speed_mps=veh_speed[:, 0],
        classes=tuple(actors.classes), sizes_m=np.asarray(actors.sizes, dtype=np.float64),
        xy=xy, yaw=yaw, moving=moving, colours=colours, reflectivity=refl,
        appearance=appearance.astype(np.float32), behaviour=tuple(actors.behaviour))

