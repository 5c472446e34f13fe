"""Reading an .rrd back in tests: every entity's rows, timelines and times; verification."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from replay.rerun_sink import verify_rrd


@dataclass
class EntityData:
    """What the .rrd holds for one entity: rows per component, timelines, values."""

    static: dict[str, list[Any]] = field(default_factory=dict)
    temporal: dict[str, list[Any]] = field(default_factory=dict)
    timelines: set[str] = field(default_factory=set)
    times: dict[str, list[Any]] = field(default_factory=dict)

    def _order(self, component: str) -> list[int]:
        """Row order by (stamp, log_time, frame): chunks come back in no guaranteed order."""
        values = self.temporal.get(component, [])
        keys = [self.times.get(f"{component}@{tl}") for tl in ("stamp", "log_time", "frame")]
        present = [k for k in keys if k is not None and len(k) == len(values)]
        return sorted(range(len(values)), key=lambda i: tuple(k[i] for k in present))

    def rows(self, component: str) -> list[Any]:
        """The component's temporal rows in time order."""
        values = self.temporal.get(component, [])
        return [values[i] for i in self._order(component)]

    def times_of(self, component: str, timeline: str) -> list[int]:
        """The component's times on ``timeline``, in the order of :meth:`rows`."""
        times = self.times[f"{component}@{timeline}"]
        return [times[i] for i in self._order(component)]


def load_rrd(path: Path) -> dict[str, EntityData]:
    """Every entity of the .rrd; times are integers (nanoseconds for timestamp timelines)."""
    import pyarrow as pa  # type: ignore[import-untyped]
    import rerun as rr

    out: dict[str, EntityData] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        ent = out.setdefault(chunk.entity_path, EntityData())
        batch = chunk.to_record_batch()
        timelines = set(chunk.timeline_names)
        ent.timelines |= timelines
        target = ent.static if chunk.is_static else ent.temporal
        for name in batch.schema.names:
            column = batch.column(name).to_pylist()
            if name in timelines:
                # Keep times aligned with the component rows of the same chunk.
                continue
            if name.startswith("rerun."):
                continue
            present = [v for v in column if v is not None]
            target.setdefault(name, []).extend(present)
            for tl in timelines:
                times = batch.column(tl).cast(pa.int64()).to_pylist()
                ent.times.setdefault(f"{name}@{tl}", []).extend(
                    t for t, v in zip(times, column, strict=True) if v is not None
                )
    return out


def rerun_cli() -> str:
    return str(Path(sys.executable).with_name("rerun"))


def assert_verifies(path: Path) -> None:
    proc = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    verify_rrd(path)  # the library helper agrees




def child_frame_owners(entities: dict[str, EntityData]) -> dict[str, set[str]]:
    """Every TF child frame of the .rrd and the entities that define it (static or temporal):
    the viewer reports an error for a frame with two owners."""
    owners: dict[str, set[str]] = {}
    for path, ent in entities.items():
        for store in (ent.static, ent.temporal):
            for row in store.get("Transform3D:child_frame", []):
                for frame in row if isinstance(row, list) else [row]:
                    owners.setdefault(str(frame), set()).add(path)
    return owners


def tf_parents(entities: dict[str, EntityData]) -> dict[str, str]:
    """Child frame → parent frame of every transform in the .rrd (the last one logged)."""
    parents: dict[str, str] = {}
    for ent in entities.values():
        for store in (ent.static, ent.temporal):
            kids = store.get("Transform3D:child_frame", [])
            dads = store.get("Transform3D:parent_frame", [])
            for child, parent in zip(kids, dads, strict=False):
                c = child[0] if isinstance(child, list) else child
                p = parent[0] if isinstance(parent, list) else parent
                parents[str(c)] = str(p)
    return parents


def root_of(frame: str, parents: dict[str, str]) -> str:
    seen = {frame}
    while frame in parents and parents[frame] not in seen:
        frame = parents[frame]
        seen.add(frame)
    return frame
