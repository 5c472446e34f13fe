"""The ``map`` metric kind: the final occupancy map of a strategy against the ground-truth map."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fusion.errors import FusionError
from fusion.grid import load_map_server
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import CheckContext, JobContext, MetricKind, Scorer, Stat, lookup
from metrics.maps import compare_maps
from metrics.results import file_sha256

if TYPE_CHECKING:
    from replay.runner import FrameResult

__all__ = ["KIND", "MapKind", "MapScorer"]


class MapScorer(Scorer):
    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat]) -> None:
        super().__init__(spec, stats)
        self.truth_map = str(spec["truth_map"])
        self.tolerance_cells = int(spec["tolerance_cells"])
        self.thresh = float(spec["occupied_thresh"])
        self.last: Any = None

    def update(self, result: FrameResult) -> None:
        grid = lookup(result, self.pred_key)
        if grid is not None:
            self.last = grid

    def summary(self) -> dict[str, float]:
        if self.last is None:
            nan = math.nan
            return {"precision": nan, "recall": nan, "iou": nan}
        try:
            truth = load_map_server(self.truth_map)
        except FusionError as err:
            raise MetricsError(f"metric {self.name}: truth map: {err}") from err
        score = compare_maps(self.last, truth, occupied_thresh=self.thresh,
                             tolerance_cells=self.tolerance_cells)  # fmt: skip
        return {"precision": score.precision, "recall": score.recall, "iou": score.iou}

    def definitions(self) -> dict[str, str]:
        k, t = self.tolerance_cells, self.thresh
        cells = f"cells with occupancy > {t:g} in the final map, compared on the truth map's grid"
        return {
            "precision": (f"share of the occupied {cells} that lie within {k} cell(s) of a "
                          "truly occupied cell (x 100)"),
            "recall": (f"share of the truly occupied cells with an occupied cell of the map "
                       f"within {k} cell(s) (x 100)"),
            "iou": ("recalled / (recalled + false positive + missed) occupied cells, with the "
                    f"same {k}-cell tolerance (x 100)"),
        }

    def spec_extras(self, spec: dict[str, Any], params: Mapping[str, Any]) -> None:
        spec.setdefault("truth_maps", {})[self.name] = str(params["truth_map"])

    def files(self) -> dict[str, bytes]:
        if self.last is None:
            return {}
        buf = io.BytesIO()
        g = self.last
        np.savez_compressed(buf, probability=np.asarray(g.probability, dtype=np.float32),
                            resolution_m=np.float64(g.resolution_m),
                            origin_xy_m=np.asarray(g.origin_xy_m, dtype=np.float64))  # fmt: skip
        return {f"map-{self.name}.npz": buf.getvalue()}


class MapKind(MetricKind):
    """The last ``pred`` grid against ``truth_map`` (a map_server YAML; ``{dir}``, ``{stem}``,
    ``{name}`` of the recording), cells within ``tolerance_cells`` counting as hits."""

    name = "map"
    keys = ("kind", "pred", "truth_map", "tolerance_cells", "occupied_thresh", "label")
    stats = (
        ("precision", "Precision", "fraction", "higher"),
        ("recall", "Recall", "fraction", "higher"),
        ("iou", "IoU", "fraction", "higher"),
    )

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        if not isinstance(table.get("truth_map"), str):
            raise ctx.error(f"metrics.{metric}.truth_map", "is required")
        tm = str(table["truth_map"])
        table["truth_map"] = tm if Path(tm).is_absolute() or tm.startswith("{") else str(
            (ctx.base_dir / tm).resolve())
        table.setdefault("tolerance_cells", 1)
        table.setdefault("occupied_thresh", 0.65)

    def for_recording(self, spec: dict[str, Any], recording: Path, name: str) -> dict[str, Any]:
        template = str(spec["truth_map"])
        path = template.format(dir=str(recording.parent), stem=recording.stem, name=name)
        return {**spec, "truth_map": path}

    def hashable(self, spec: Mapping[str, Any]) -> Mapping[str, Any]:
        path = Path(str(spec["truth_map"]))
        return {**spec, "truth_map": {"sha256": file_sha256(path)}} if path.exists() else spec

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return MapScorer(spec, self.stats)


KIND = MapKind()
