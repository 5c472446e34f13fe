"""What ``run --out`` saves beside the tables: the products modules mark as artefacts.

A module names its artefact outputs in an optional ``artefacts`` class attribute (a tuple of
output names); without one, every :class:`~replay.products.Grid` output is an artefact (maps).
The last product of each artefact output is written when the run ends:

* a ``Grid`` as map_server ``<module>.<output>.pgm`` + ``.yaml`` (0 occupied, 254 free,
  205 unknown; occupied above 0.65, free below 0.196, the map_server thresholds) and a ``.png``
  of the probabilities (white free, black occupied, grey unknown);
* with ``scans_mcap``, every ``Scan`` product of the run as ``sensor_msgs/LaserScan`` on
  ``/<module>/<output>`` in ``products.mcap`` (ROS2 profile), e.g. fused scans to replay later.

Every file is written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from replay.module import Module
from replay.products import Grid, Product, Scan

__all__ = [
    "FREE_THRESH",
    "OCCUPIED_THRESH",
    "ArtefactCollector",
    "artefact_outputs",
    "grid_pgm",
    "grid_png",
    "grid_yaml",
    "laser_scan",
]

OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196
U8 = npt.NDArray[np.uint8]


def artefact_outputs(name: str, module: Module) -> set[str] | None:
    """The outputs ``module`` marks as artefacts (``None``: decide by product type)."""
    marked: Any = getattr(module, "artefacts", None)
    if marked is None:
        return None
    return {f"{name}.{o}" for o in marked}


def _grey(grid: Grid) -> U8:
    """Probabilities → grey rows, top row = the map's maximum y (image order)."""
    p = np.asarray(grid.probability, dtype=np.float32)
    grey = np.full(p.shape, 205, dtype=np.uint8)
    known = np.isfinite(p)
    grey[known] = (255.0 * (1.0 - np.clip(p[known], 0.0, 1.0))).astype(np.uint8)
    return np.ascontiguousarray(np.flipud(grey))


def grid_pgm(grid: Grid) -> bytes:
    """The trinary P5 PGM map_server loads."""
    p = np.flipud(np.asarray(grid.probability, dtype=np.float32))
    image = np.full(p.shape, 205, dtype=np.uint8)
    with np.errstate(invalid="ignore"):
        image[p > OCCUPIED_THRESH] = 0
        image[p < FREE_THRESH] = 254
    shape: tuple[int, ...] = image.shape
    height, width = int(shape[0]), int(shape[1])
    return f"P5\n# fusion-replay\n{width} {height}\n255\n".encode() + image.tobytes()


def grid_yaml(grid: Grid, image_name: str) -> str:
    """The map_server YAML of the PGM named ``image_name``."""
    x, y = grid.origin_xy_m
    return (f"image: {image_name}\nmode: trinary\nresolution: {grid.resolution_m}\n"
            f"origin: [{x:.3f}, {y:.3f}, 0.0]\nnegate: 0\n"
            f"occupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\n")


def grid_png(grid: Grid) -> bytes:
    """An 8-bit grey PNG of the probabilities (no image library needed)."""
    grey = _grey(grid)
    height, width = int(grey.shape[0]), int(grey.shape[1])
    raw = b"".join(b"\x00" + grey[r].tobytes() for r in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw))
            + chunk(b"IEND", b""))


def _write(path: Path, data: bytes) -> Path:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


class ArtefactCollector:
    """Keeps the last product of every artefact output during a run and writes them into
    ``out_dir`` at the end; with ``scans_mcap`` it streams every Scan product into
    ``out_dir/products.mcap`` as the run goes (closed, and renamed, by :meth:`write`)."""

    def __init__(
        self, modules: Mapping[str, Module], *, out_dir: Path, scans_mcap: bool = False
    ) -> None:
        self.out_dir = out_dir
        self._marked: dict[str, set[str] | None] = {
            name: artefact_outputs(name, m) for name, m in modules.items()
        }
        self._last: dict[str, Grid] = {}
        self._want_scans = scans_mcap
        self._writer: Any = None
        self._topics: set[str] = set()

    def _is_artefact(self, key: str, product: Product) -> bool:
        marked = self._marked.get(key.partition(".")[0])
        return isinstance(product, Grid) if marked is None else key in marked

    def add(self, products: Mapping[str, Product]) -> None:
        for key, product in products.items():
            if isinstance(product, Grid) and self._is_artefact(key, product):
                self._last[key] = product
            if self._want_scans and isinstance(product, Scan):
                self._write_scan(key, product)

    def _write_scan(self, key: str, scan: Scan) -> None:
        if self._writer is None:
            from replay.sources.writer import McapWriter

            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._writer = McapWriter(self.out_dir / "products.mcap", profile="ros2",
                                      overwrite=True)  # fmt: skip
        out = self._writer
        topic = "/" + key.replace(".", "/")
        if topic not in self._topics:
            out.add_topic(topic, "sensor_msgs/msg/LaserScan")
            self._topics.add(topic)
        out.write(topic, max(scan.stamp_ns, 0), laser_scan(out.typestore, scan))

    def write(self) -> list[Path]:
        """Write every artefact (and close the scans' MCAP); the paths written."""
        written: list[Path] = []
        if self._writer is not None:
            self._writer.close()
            written.append(self._writer.path)
            self._writer = None
        if self._last:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        for key, grid in sorted(self._last.items()):
            base = key.replace("/", "_")
            pgm = f"{base}.pgm"
            written.append(_write(self.out_dir / pgm, grid_pgm(grid)))
            written.append(_write(self.out_dir / f"{base}.yaml", grid_yaml(grid, pgm).encode()))
            written.append(_write(self.out_dir / f"{base}.png", grid_png(grid)))
        return written

    def abort(self) -> None:
        """Drop the scans' MCAP (no partial file is left)."""
        if self._writer is not None:
            self._writer.abort()
            self._writer = None


def laser_scan(store: Any, scan: Scan) -> Any:
    """A Scan product as a ROS2 ``sensor_msgs/msg/LaserScan`` of ``store``."""
    t = store.types
    ranges = np.asarray(scan.ranges_m, dtype=np.float32).reshape(-1)
    stamp = t["builtin_interfaces/msg/Time"](sec=scan.stamp_ns // 1_000_000_000,
                                             nanosec=scan.stamp_ns % 1_000_000_000)
    return t["sensor_msgs/msg/LaserScan"](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=scan.frame_id),
        angle_min=float(scan.angle_min_rad),
        angle_max=float(scan.angle_min_rad + scan.angle_increment_rad * max(ranges.size - 1, 0)),
        angle_increment=float(scan.angle_increment_rad), time_increment=0.0, scan_time=0.0,
        range_min=float(scan.range_min_m), range_max=float(scan.range_max_m), ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32))
