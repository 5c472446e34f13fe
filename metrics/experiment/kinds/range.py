"""The ``range`` metric kind: per-beam range errors of a scan against a ground-truth scan.

The beams scored: those with a truth, inside ``mask`` (a ``[masks]`` name: an angular interval
``fov_rad`` or sonar cones ``cones_rad``; ``all``), and where asked

* ``surface = "single" | "mixed"`` (a cones mask): the beams whose cone one surface fills, or the
  others (:func:`metrics.ranging.cone_surface_masks`, ``rel_tol`` default 0.05);
* ``material = "glass" | "low" | …``: the beams whose truth hits that material in the indoor
  simulator's world (``layout`` ``train``/``test``/``study``; ``auto``: the study scene a
  recording's name gives (``study_test_r0_s03_glass``, :mod:`replay.simulate.study`), else
  ``train`` when the name holds it, else ``test``), cast from the scan frame's pose in
  ``world_frame`` (TF).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from fusion.depth import beams_in_fov
from fusion.grid import yaw_from_quaternion
from fusion.indoor import materials_on_beams
from fusion.rule import as_scan
from metrics.errors import MetricsError
from metrics.experiment.kinds.base import (
    CheckContext,
    JobContext,
    MetricKind,
    Row,
    Scorer,
    Stat,
    lookup,
)
from metrics.ranging import cone_surface_masks
from metrics.results import range_stats
from replay.errors import TransformError
from replay.products import Scan
from replay.simulate.indoor_world import MATERIALS, IndoorWorld
from replay.simulate.study import scene_from_name

if TYPE_CHECKING:
    from replay.runner import FrameResult

SURFACES = ("single", "mixed")
LAYOUTS = ("auto", "train", "test", "study")

__all__ = ["KIND", "RangeKind", "RangeScorer", "range_stats_from_sums"]


def range_stats_from_sums(rows: Sequence[Row]) -> dict[str, float]:
    """Pooled RMSE, MAE and detection rate from per-frame sums."""
    tot: dict[str, float] = {}
    for _, _, k, v in rows:
        tot[k] = tot.get(k, 0.0) + v
    return range_stats(tot.get("n", 0.0), tot.get("sq_sum", 0.0), tot.get("abs_sum", 0.0),
                       tot.get("n_obstacles", 0.0), tot.get("n_detected", 0.0))


class RangeScorer(Scorer):
    """Per-frame sums of a range metric (so pooled values and bootstrap need only sums)."""

    def __init__(self, spec: Mapping[str, Any], stats: Sequence[Stat], ctx: JobContext) -> None:
        super().__init__(spec, stats)
        self.truth_key = str(spec["truth"])
        self.mask = str(spec.get("mask", "all"))
        fov = spec.get("fov_rad")
        self.fov = (float(fov[0]), float(fov[1])) if fov is not None else None
        self.tol = float(spec["tolerance_m"])
        self.rmax = float(spec["range_max_m"])
        cones = spec.get("cones_rad")
        self.cones = [(float(lo), float(hi)) for lo, hi in cones] if cones is not None else None
        self.surface = spec.get("surface")
        self.rel_tol = float(spec.get("rel_tol", 0.05))
        self.material = spec.get("material")
        self.world: IndoorWorld | None = None
        if self.material is not None:
            self.world = _world_for(str(spec.get("layout", "auto")), ctx.recording_path.stem)
            self.world_frame = str(spec.get("world_frame", "map"))
        self._samples: list[tuple[int, int, float, float]] = []
        self._series: list[tuple[int, int, float]] = []

    def update(self, result: FrameResult) -> None:
        pred_obj, truth_obj = lookup(result, self.pred_key), lookup(result, self.truth_key)
        idx, stamp = int(result.index), int(result.stamp_ns)
        if pred_obj is None or truth_obj is None:
            self.rows.append((idx, stamp, "missing", 1.0))
            return
        pred = as_scan(pred_obj, stamp)
        truth = as_scan(truth_obj, stamp)
        p_raw = np.asarray(pred.ranges_m, dtype=np.float64)
        t_raw = np.asarray(truth.ranges_m, dtype=np.float64)
        if p_raw.shape != t_raw.shape:
            raise MetricsError(f"metric {self.name}: {self.pred_key} has {p_raw.size} beams, "
                               f"{self.truth_key} {t_raw.size}")
        p_raw = np.where(p_raw > 0.0, p_raw, np.nan)  # 0.0 is "no return" (LDS-01)
        sel = ~np.isnan(t_raw) & beams_in_fov(pred.angles_rad, self.fov) & self._beams(
            result, pred, truth)
        t = np.minimum(np.nan_to_num(t_raw, posinf=self.rmax), self.rmax)
        p = np.where(np.isfinite(p_raw), np.minimum(p_raw, self.rmax), self.rmax)
        err = np.abs(p - t)[sel]
        obstacles = sel & (t_raw < self.rmax)
        detected = obstacles & (np.abs(p - t) <= self.tol)
        n = int(err.size)
        sums = {
            "n": float(n), "sq_sum": float(np.sum(err * err)), "abs_sum": float(np.sum(err)),
            "n_obstacles": float(obstacles.sum()), "n_detected": float(detected.sum()),
        }  # fmt: skip
        for k, v in sums.items():
            self.rows.append((idx, stamp, k, v))
        rmse = math.sqrt(sums["sq_sum"] / n) if n else math.nan
        self._series.append((idx, stamp, rmse))
        for beam in np.flatnonzero(sel):
            self._samples.append((idx, int(beam), float(p[beam]), float(t[beam])))

    def _beams(self, result: FrameResult, pred: Scan, truth: Scan) -> npt.NDArray[np.bool_]:
        """The cone and material options' beams (all without them)."""
        angles = pred.angles_rad
        sel = np.ones(angles.shape, dtype=bool)
        if self.cones is not None:
            cone = np.stack([beams_in_fov(angles, c) for c in self.cones])
            sel &= cone.any(axis=0)
            if self.surface is not None:
                single, mixed = cone_surface_masks(truth.ranges_m, cone, rel_tol=self.rel_tol,
                                                   range_max_m=self.rmax)  # fmt: skip
                sel &= (single if self.surface == "single" else mixed)[0]
        if self.world is not None:
            pose = (math.nan, math.nan, math.nan)
            if result.tf is not None:
                try:
                    p = result.tf.lookup_pose(self.world_frame, truth.frame_id, truth.stamp_ns)
                    yaw = yaw_from_quaternion(p.rotation_xyzw)
                    pose = (p.translation_m[0], p.translation_m[1], yaw)
                except TransformError:
                    pass
            hits = materials_on_beams(self.world, pose, angles, truth.ranges_m)
            sel &= hits == MATERIALS.index(self.material)
        return sel

    def summary(self) -> dict[str, float]:
        return range_stats_from_sums(self.rows)

    def definitions(self) -> dict[str, str]:
        beams = "the scored beams" + (f" ({self.mask})" if self.mask != "all" else " (all)")
        capped = (f"predicted and true ranges capped at {self.rmax:g} m (no return counts as "
                  f"{self.rmax:g} m)")
        return {
            "rmse_m": f"root mean square of |predicted - true range| over {beams}, {capped}",
            "mae_m": f"mean of |predicted - true range| over {beams}, {capped}",
            "detection_rate": (f"share of {beams} with an obstacle nearer than "
                               f"{self.rmax:g} m whose predicted range is within "
                               f"{self.tol:g} m of the true range (x 100)"),
        }

    def series(self) -> tuple[str, list[tuple[int, int, float]]] | None:
        return ("rmse_m", self._series) if self._series else None

    def samples(self) -> list[tuple[int, int, float, float]]:
        return self._samples


class RangeKind(MetricKind):
    """``pred`` (a scan) against the ground-truth scan stream ``truth`` over the beams of
    ``mask`` (and the module docstring's options); ``tolerance_m`` makes an obstacle detected,
    ``range_max_m`` caps both ranges (no return, no obstacle)."""

    name = "range"
    keys = ("kind", "pred", "truth", "mask", "tolerance_m", "range_max_m", "label", "surface",
            "rel_tol", "material", "layout", "world_frame")  # fmt: skip
    stats = (
        ("rmse_m", "RMSE", "m", "lower"),
        ("mae_m", "MAE", "m", "lower"),
        ("detection_rate", "Detected", "fraction", "higher"),
    )

    def check(self, ctx: CheckContext, metric: str, table: dict[str, Any]) -> None:
        truth = table.get("truth")
        if truth not in ctx.streams:
            raise ctx.error(f"metrics.{metric}.truth",
                            f"{truth!r} is not a stream or ground_truth name")
        mask = table.setdefault("mask", "all")
        if mask != "all" and mask not in ctx.masks:
            raise ctx.error(f"metrics.{metric}.mask",
                            f"no mask {mask!r} (masks: all, {', '.join(ctx.masks)})")
        if mask != "all" and "fov_rad" in ctx.masks[mask]:
            table["fov_rad"] = [float(v) for v in ctx.masks[mask]["fov_rad"]]
        elif mask != "all":
            table["cones_rad"] = [[float(v) for v in c] for c in ctx.masks[mask]["cones_rad"]]
        for key, default in (("tolerance_m", 0.05), ("range_max_m", 3.5)):
            value = table.setdefault(key, default)
            if not isinstance(value, int | float) or isinstance(value, bool) or value <= 0:
                raise ctx.error(f"metrics.{metric}.{key}", "must be a number > 0")
        if "surface" in table:
            if table["surface"] not in SURFACES:
                raise ctx.error(f"metrics.{metric}.surface",
                                f"must be one of {', '.join(SURFACES)}, not {table['surface']!r}")
            if "cones_rad" not in table:
                raise ctx.error(f"metrics.{metric}.surface", "needs a mask of cones (cones_rad)")
            table.setdefault("rel_tol", 0.05)
        if "material" in table:
            if table["material"] not in MATERIALS:
                raise ctx.error(f"metrics.{metric}.material",
                                f"unknown material {table['material']!r} (allowed: "
                                f"{', '.join(MATERIALS)})")  # fmt: skip
            if table.setdefault("layout", "auto") not in LAYOUTS:
                raise ctx.error(f"metrics.{metric}.layout",
                                f"must be one of {', '.join(LAYOUTS)}, not {table['layout']!r}")
            table.setdefault("world_frame", "map")

    def scorer(self, spec: Mapping[str, Any], ctx: JobContext) -> Scorer:
        return RangeScorer(spec, self.stats, ctx)


@cache
def _world(layout: str) -> IndoorWorld:
    return IndoorWorld.for_layout(layout)


def _world_for(layout: str, stem: str) -> IndoorWorld:
    """The simulated world a recording was made in (see the module docstring)."""
    if layout in ("auto", "study"):
        scene = scene_from_name(stem)
        if scene is not None:
            return scene.world
        if layout == "study":
            raise MetricsError(f"{stem}: not a study scene's name (study_<split>_r<room>_"
                               "s<scene>_<kind>, as `simulate indoor --protocol study` writes)")
        layout = "train" if "train" in stem else "test"
    return _world(layout)


KIND = RangeKind()
