"""Log-odds occupancy grid mapping of planar scans, and map_server PGM+YAML in and out.

Cell ``(row, col)`` covers ``origin_xy_m + (col, row) * resolution_m`` (lower-left corner) in the
map frame, as in :class:`replay.products.Grid`; row 0 is the *bottom* of the map. map_server's
PGM stores the *top* row first, so images are flipped on the way in and out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.depth import rotation_matrix
from fusion.errors import FusionError, ModuleConfigError
from fusion.rule import as_scan
from replay.module import ModuleFrame
from replay.products import Grid, Pose, Product

__all__ = [
    "GridMapperModule",
    "GridParams",
    "GroundTruthMap",
    "OccupancyGridMapper",
    "grid_image",
    "load_map_server",
    "write_map_server",
    "yaw_from_quaternion",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True, kw_only=True)
class GridParams:
    resolution_m: float = 0.05
    width: int = 200
    height: int = 200
    origin_xy_m: tuple[float, float] = (-5.0, -5.0)
    l_occ: float = 0.85
    l_free: float = -0.4
    l_min: float = -4.0
    l_max: float = 4.0
    max_range_m: float = 3.5
    """Beams at or beyond this (and ``inf``) clear free space to here and mark no hit."""
    frame_id: str = "map"


@dataclass(frozen=True, slots=True, kw_only=True)
class GroundTruthMap:
    """A reference map: ``occupied``/``free`` ``(H, W) bool`` (row 0 at the bottom)."""

    resolution_m: float
    origin_xy_m: tuple[float, float]
    occupied: B
    free: B
    frame_id: str = "map"

    @property
    def known(self) -> B:
        return self.occupied | self.free


def yaw_from_quaternion(rotation_xyzw: tuple[float, float, float, float]) -> float:
    r = rotation_matrix(rotation_xyzw)
    return math.atan2(float(r[1, 0]), float(r[0, 0]))


class OccupancyGridMapper:
    """Accumulates scans into log odds. ``update`` takes the scan frame's pose in the map."""

    def __init__(self, params: GridParams | None = None) -> None:
        self.params = params if params is not None else GridParams()
        p = self.params
        if p.resolution_m <= 0 or p.width <= 0 or p.height <= 0:
            raise ModuleConfigError("grid_mapper", "resolution_m/width/height", "must be > 0")
        if not p.l_min < 0 < p.l_max:
            raise ModuleConfigError("grid_mapper", "l_min/l_max", "need l_min < 0 < l_max")
        self.log_odds = np.zeros((p.height, p.width), dtype=np.float32)
        self.observed = np.zeros((p.height, p.width), dtype=bool)

    def reset(self) -> None:
        self.log_odds[:] = 0.0
        self.observed[:] = False

    def _cells(self, x: F64, y: F64) -> tuple[npt.NDArray[np.int64], B]:
        p = self.params
        col = np.floor((x - p.origin_xy_m[0]) / p.resolution_m).astype(np.int64)
        row = np.floor((y - p.origin_xy_m[1]) / p.resolution_m).astype(np.int64)
        ok = (col >= 0) & (col < p.width) & (row >= 0) & (row < p.height)
        return row * p.width + col, ok

    def update(
        self,
        ranges_m: npt.ArrayLike,
        angles_rad: npt.ArrayLike,
        pose_xy_yaw: tuple[float, float, float],
    ) -> None:
        """Integrate one scan (``nan`` beams are skipped) seen from ``(x, y, yaw)`` in the map."""
        p = self.params
        r = np.asarray(ranges_m, dtype=np.float64)
        a = np.asarray(angles_rad, dtype=np.float64) + pose_xy_yaw[2]
        keep = ~np.isnan(r) & (r > 0)
        r, a = r[keep], a[keep]
        hit = r < p.max_range_m
        length = np.minimum(r, p.max_range_m)
        step = 0.5 * p.resolution_m
        n_samples = np.maximum(np.ceil(length / step).astype(np.int64), 1)
        total = int(n_samples.sum())
        if total == 0:
            return
        beam = np.repeat(np.arange(r.shape[0]), n_samples)
        first = np.repeat(np.cumsum(n_samples) - n_samples, n_samples)
        t = (np.arange(total) - first) * step
        x0, y0 = pose_xy_yaw[0], pose_xy_yaw[1]
        fx = x0 + t * np.cos(a[beam])
        fy = y0 + t * np.sin(a[beam])
        free_idx, ok = self._cells(fx, fy)
        free_set = np.unique(free_idx[ok & (t < length[beam] - 0.5 * p.resolution_m)])
        hx = x0 + r[hit] * np.cos(a[hit])
        hy = y0 + r[hit] * np.sin(a[hit])
        occ_idx, ok_h = self._cells(hx, hy)
        occ_set = np.unique(occ_idx[ok_h])
        free_set = np.setdiff1d(free_set, occ_set, assume_unique=True)
        flat = self.log_odds.reshape(-1)
        flat[free_set] += p.l_free
        flat[occ_set] += p.l_occ
        np.clip(flat, p.l_min, p.l_max, out=flat)
        seen = self.observed.reshape(-1)
        seen[free_set] = True
        seen[occ_set] = True

    def probability(self) -> F32:
        """``(H, W) float32`` occupancy probability, ``nan`` where never observed."""
        prob = 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))
        return np.where(self.observed, prob, np.nan).astype(np.float32)

    def grid(self, stamp_ns: int) -> Grid:
        p = self.params
        return Grid(
            stamp_ns=stamp_ns,
            frame_id=p.frame_id,
            resolution_m=p.resolution_m,
            origin_xy_m=p.origin_xy_m,
            probability=self.probability(),
        )

    def to_image(self) -> npt.NDArray[np.uint8]:
        """map_server-style grey image, top row first (:func:`grid_image`)."""
        return grid_image(self.probability())

    def to_pgm_yaml(
        self,
        prefix: str | Path,
        *,
        occupied_thresh: float = 0.65,
        free_thresh: float = 0.196,
    ) -> tuple[Path, Path]:
        """Write ``prefix.pgm`` and ``prefix.yaml`` (:func:`write_map_server`)."""
        return write_map_server(self.grid(0), prefix, occupied_thresh=occupied_thresh,
                                free_thresh=free_thresh)  # fmt: skip


def grid_image(probability: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """map_server-style grey image of an occupancy probability grid ``(H, W)`` (row 0 at the
    bottom), top row first: 0 occupied … 254 free, 205 unknown (``nan``)."""
    prob = np.asarray(probability, dtype=np.float32)
    img = np.full(prob.shape, 205, dtype=np.uint8)
    ok = np.isfinite(prob)
    img[ok] = np.round(254.0 * (1.0 - prob[ok])).astype(np.uint8)
    return np.ascontiguousarray(img[::-1])


def write_map_server(
    grid: Grid,
    prefix: str | Path,
    *,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
) -> tuple[Path, Path]:
    """Write ``prefix.pgm`` (P5: 0 occupied, 254 free, 205 unknown) and ``prefix.yaml``."""
    base = Path(prefix)
    base.parent.mkdir(parents=True, exist_ok=True)
    pgm, yaml = base.with_suffix(".pgm"), base.with_suffix(".yaml")
    prob = np.asarray(grid.probability, dtype=np.float32)[::-1]
    img = np.full(prob.shape, 205, dtype=np.uint8)
    ok = np.isfinite(prob)
    img[ok & (prob > occupied_thresh)] = 0
    img[ok & (prob < free_thresh)] = 254
    h, w = prob.shape
    header = f"P5\n# fusion-replay occupancy grid\n{w} {h}\n255\n".encode()
    pgm.write_bytes(header + img.tobytes())
    ox, oy = grid.origin_xy_m
    yaml.write_text(
        f"image: {pgm.name}\nresolution: {grid.resolution_m:.6f}\n"
        f"origin: [{ox:.6f}, {oy:.6f}, 0.000000]\nnegate: 0\n"
        f"occupied_thresh: {occupied_thresh}\nfree_thresh: {free_thresh}\n",
        encoding="utf-8",
    )
    return pgm, yaml


def _read_pgm(path: Path) -> npt.NDArray[np.uint8]:
    data = path.read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] != b"\n":
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace():
            pos += 1
        if start == pos:
            raise FusionError(f"{path}: truncated PGM header")
        tokens.append(data[start:pos])
    pos += 1
    if tokens[0] != b"P5":
        raise FusionError(f"{path}: not a binary PGM (magic {tokens[0]!r})")
    w, h, maxval = (int(t) for t in tokens[1:4])
    if maxval > 255:
        raise FusionError(f"{path}: 16-bit PGM is not supported")
    pixels = np.frombuffer(data, dtype=np.uint8, count=w * h, offset=pos)
    return pixels.reshape(h, w)


def _parse_yaml(path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for raw in path.read_text(encoding="utf-8").splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or ":" not in line:
            continue
        key, value = (s.strip() for s in line.split(":", 1))
        if value.startswith("["):
            out[key] = [float(v) for v in value.strip("[]").split(",") if v.strip()]
        else:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value.strip("'\"")
    return out


def load_map_server(yaml_path: str | Path) -> GroundTruthMap:
    """Read a map_server map (YAML + PGM) with its thresholds into a :class:`GroundTruthMap`."""
    ypath = Path(yaml_path)
    try:
        meta = _parse_yaml(ypath)
        for key in ("image", "resolution", "origin"):
            if key not in meta:
                raise FusionError(f"{ypath}: no {key!r} key")
        img = _read_pgm(ypath.parent / str(meta["image"]))
    except OSError as err:
        raise FusionError(f"{ypath}: {err}") from err
    except ValueError as err:
        raise FusionError(f"{ypath}: malformed map ({err})") from err
    value = img.astype(np.float64) / 255.0
    occ_p = value if int(meta.get("negate", 0)) else 1.0 - value
    occupied = occ_p > float(meta.get("occupied_thresh", 0.65))
    free = occ_p < float(meta.get("free_thresh", 0.196))
    origin = meta["origin"]
    return GroundTruthMap(
        resolution_m=float(meta["resolution"]),
        origin_xy_m=(float(origin[0]), float(origin[1])),
        occupied=np.ascontiguousarray(occupied[::-1]),
        free=np.ascontiguousarray(free[::-1]),
    )


class GridMapperModule:
    """Inputs ``scan`` (Scan or LaserScan) and ``pose`` (a :class:`Pose` of the scan frame in the
    map, or an Odometry/PoseStamped message; without it ``frame.tf`` map→scan frame is used);
    output ``map`` (:class:`Grid`)."""

    name: ClassVar[str] = "grid_mapper"
    inputs: ClassVar[tuple[str, ...]] = ("scan", "pose")
    optional_inputs: ClassVar[tuple[str, ...]] = ("pose",)
    outputs: ClassVar[tuple[str, ...]] = ("map",)
    Params = GridParams

    def __init__(self, params: GridParams | None = None) -> None:
        self.params = params if params is not None else GridParams()
        self.mapper = OccupancyGridMapper(self.params)

    def reset(self) -> None:
        self.mapper.reset()

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        raw = frame.get("scan")
        if raw is None:
            return {}
        scan = as_scan(raw, frame.stamp_ns)
        pose = _as_pose(frame.get("pose"))
        if pose is None and frame.tf is not None:
            pose = frame.tf.lookup_pose(self.params.frame_id, scan.frame_id, scan.stamp_ns)
        if pose is None:
            return {}
        xyz = pose.translation_m
        self.mapper.update(
            scan.ranges_m,
            scan.angles_rad,
            (float(xyz[0]), float(xyz[1]), yaw_from_quaternion(pose.rotation_xyzw)),
        )
        return {"map": self.mapper.grid(frame.stamp_ns)}


def _as_pose(obj: Any) -> Pose | None:
    """A Pose product, or an Odometry / PoseStamped message turned into one."""
    if obj is None or isinstance(obj, Pose):
        return obj
    msg = obj.data if hasattr(obj, "topic") else obj
    inner = getattr(msg, "pose", None)
    inner = getattr(inner, "pose", inner)
    if inner is None or not hasattr(inner, "position"):
        raise FusionError(f"not a pose: {type(msg).__name__}")
    p, q = inner.position, inner.orientation
    return Pose(
        stamp_ns=int(getattr(obj, "stamp_ns", 0)),
        frame_id=str(msg.header.frame_id),
        child_frame_id=str(getattr(msg, "child_frame_id", "")),
        translation_m=(float(p.x), float(p.y), float(p.z)),
        rotation_xyzw=(float(q.x), float(q.y), float(q.z), float(q.w)),
    )
