"""Dempster–Shafer class fusion of matched camera and LiDAR boxes (``ds_fusion``).

For every pair of :class:`~replay.products.BoxMatches` each sensor's class score vector
becomes a mass function over the frame ``classes`` (default KITTI's Car, Pedestrian,
Cyclist) with the rest of the mass on Θ (:func:`class_masses`), is discounted by the sensor's
``*_reliability``, and the two are combined by ``rule`` (``dempster``, ``yager``, ``murphy`` or
``pcr5``; :mod:`fusion.evidence`). A fused box takes the pignistic class; it carries the belief
and plausibility of that class, Dempster's conflict K of the pair, and the fused score (the
pignistic probability of the class). Unmatched boxes pass through with their own (discounted)
evidence, marked single-sensor (``sources`` ``"camera"`` or ``"lidar"``).

Scores are probabilities, or one logit per box (``camera_scores`` / ``lidar_scores = "logit"``:
the best class's score through the logistic function; PointRCNN's KITTI scores are logits).
Class names match case-insensitively; a score column named ``theta_class`` (default
``uncertainty``) is an explicit Θ mass, and columns of classes outside the frame add to Θ. A
box that carries only its best class and score gets that score on the class and the rest on Θ.
Mass functions off 1 by more than ``tolerance`` are an error naming the sensor and the box;
within it they are renormalised and counted (``stats/renormalised``). Under Dempster's rule a
pair in total conflict (K = 1) takes the ``fallback`` (``average``: the mean of the two mass
functions; ``vacuous``: all on Θ), is counted in ``stats/total_conflict`` and raises a ``warning``
product (a :class:`~replay.products.Text` at level WARN), which the run summary counts.

The fused image boxes are the pairs, then the camera-only, then the LiDAR-only boxes in view,
so their order is not the camera detections'; ``Boxes2D.camera_index`` gives each box's row in
the camera detections (``-1`` for a LiDAR-only box), which a tracker uses to take the matching
recorded appearance embedding.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from fusion import evidence as ev
from fusion.errors import FusionError, ModuleConfigError
from replay.module import ModuleFrame
from replay.products import (
    Boxes2D,
    Boxes3D,
    BoxMatches,
    ClassEvidence,
    Product,
    Scalars,
    Text,
)

__all__ = ["DSFusionModule", "DSFusionParams", "class_masses"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


SCORE_KINDS = ("probability", "logit")


def class_masses(boxes: Boxes2D | Boxes3D, classes: Sequence[str], *,
                 theta_class: str = "uncertainty", tolerance: float = ev.MASS_TOLERANCE,
                 source: str = "boxes", scores_are: str = "probability") -> tuple[F64, int]:
    """Mass functions ``(N, C + 1)`` over ``classes`` + Θ of every box, and how many were
    renormalised (see the module docstring for the rules). ``scores_are = "logit"``: each box
    has one logit, its best class's score (PointRCNN's), which the logistic function turns into
    that class's mass (the rest on Θ)."""
    if scores_are not in SCORE_KINDS:
        raise FusionError(f"{source}: scores_are must be one of {SCORE_KINDS}, got "
                          f"{scores_are!r}")
    if scores_are == "logit":
        def sigmoid(a: F64) -> F64:
            out: F64 = 1.0 / (1.0 + np.exp(-np.asarray(a, dtype=np.float64)))
            return out

        boxes = dataclasses.replace(boxes, scores=sigmoid(boxes.scores),
                                    class_scores=np.zeros((0, 0)), class_names=())
    n = (boxes.xyxy.reshape(-1, 4).shape[0] if isinstance(boxes, Boxes2D)
         else boxes.centers_m.reshape(-1, 3).shape[0])
    index = {c.lower(): i for i, c in enumerate(classes)}
    c = len(classes)
    scores = boxes.class_scores
    if scores.ndim == 2 and scores.shape[0] == n and scores.shape[1] == len(boxes.class_names) \
            and scores.shape[1] > 0:
        cols = np.zeros((n, c))
        theta = np.zeros(n)
        explicit = False
        for j, name in enumerate(boxes.class_names):
            key = name.lower()
            if key == theta_class.lower():
                theta += scores[:, j]
                explicit = True
            elif key in index:
                cols[:, index[key]] += scores[:, j]
            else:
                theta += scores[:, j]
        if not explicit:  # the mass the scores leave over goes to Θ too
            theta = theta + np.clip(1.0 - cols.sum(axis=1) - theta, 0.0, None)
        return ev.masses_from_scores(cols, theta=theta, tolerance=tolerance, source=source)
    cols = np.zeros((n, c))
    best = np.asarray(boxes.scores, dtype=np.float64)
    for i, label in enumerate(boxes.labels):
        col = index.get(label.lower())
        if col is not None:
            s = float(best[i]) if i < best.size and math.isfinite(best[i]) else 1.0
            cols[i, col] = s
    return ev.masses_from_scores(cols, tolerance=tolerance, source=source)


@dataclass(frozen=True, slots=True, kw_only=True)
class DSFusionParams:
    """See the module docstring."""

    classes: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
    rule: str = "dempster"
    camera_reliability: float = 1.0
    lidar_reliability: float = 1.0
    tolerance: float = ev.MASS_TOLERANCE
    fallback: str = "average"
    theta_class: str = "uncertainty"
    passthrough: bool = True
    """Unmatched boxes pass through (single-sensor); ``false`` keeps only fused pairs."""
    camera_scores: str = "probability"
    lidar_scores: str = "probability"
    """``probability`` (0..1) or ``logit`` (passed through the logistic function first)."""

    def __post_init__(self) -> None:
        name = "ds_fusion"
        if len(self.classes) < 1 or len({c.lower() for c in self.classes}) != len(self.classes):
            raise ModuleConfigError(name, "classes", f"needs distinct names, got {self.classes}")
        if self.rule not in ev.RULES:
            raise ModuleConfigError(name, "rule",
                                    f"{self.rule!r} is not one of {', '.join(ev.RULES)}")
        if self.fallback not in ev.FALLBACKS:
            raise ModuleConfigError(name, "fallback",
                                    f"{self.fallback!r} is not one of {', '.join(ev.FALLBACKS)}")
        for key in ("camera_reliability", "lidar_reliability"):
            v = getattr(self, key)
            if not 0.0 <= v <= 1.0:
                raise ModuleConfigError(name, key, f"must be in 0..1, got {v}")
        for key in ("camera_scores", "lidar_scores"):
            if getattr(self, key) not in SCORE_KINDS:
                raise ModuleConfigError(name, key, f"{getattr(self, key)!r} is not one of "
                                        f"{', '.join(SCORE_KINDS)}")
        if not 0.0 <= self.tolerance < 1.0:
            raise ModuleConfigError(name, "tolerance", f"must be in 0..1, got {self.tolerance}")


def _rows(a: F64, idx: I64) -> F64:
    return a[idx] if a.shape[0] else a


class DSFusionModule:
    """Input ``matches`` (``box_match.matches``); outputs ``boxes`` (fused and single-sensor
    image boxes, :class:`~replay.products.Boxes2D` with ``evidence``), ``boxes_3d`` (the pairs
    and LiDAR-only boxes as :class:`~replay.products.Boxes3D`), ``stats`` and, on frames with
    total conflict, ``warning``."""

    name: ClassVar[str] = "ds_fusion"
    inputs: ClassVar[tuple[str, ...]] = ("matches",)
    outputs: ClassVar[tuple[str, ...]] = ("boxes", "boxes_3d", "stats", "warning")
    Params = DSFusionParams

    def __init__(self, params: DSFusionParams | None = None) -> None:
        self.params = params or DSFusionParams()

    def reset(self) -> None:
        """Stateless."""

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        matches = frame.get("matches")
        if matches is None:
            return {}
        if not isinstance(matches, BoxMatches):
            raise FusionError(f"{self.name}: input 'matches' must be the BoxMatches of "
                              f"box_match, got {type(matches).__name__}")
        p = self.params
        cam_m, cam_fix = class_masses(matches.camera, p.classes, theta_class=p.theta_class,
                                      tolerance=p.tolerance, scores_are=p.camera_scores,
                                      source=f"{self.name}: camera box scores")
        obj_m, obj_fix = class_masses(matches.objects, p.classes, theta_class=p.theta_class,
                                      tolerance=p.tolerance, scores_are=p.lidar_scores,
                                      source=f"{self.name}: LiDAR box scores")
        cam_m = ev.discount(cam_m, p.camera_reliability)
        obj_m = ev.discount(obj_m, p.lidar_reliability)
        ci, oi = matches.pairs[:, 0], matches.pairs[:, 1]
        fused = ev.combine(cam_m[ci], obj_m[oi], rule=p.rule, fallback=p.fallback)
        cam_only = matches.unmatched_camera if p.passthrough else np.zeros(0, np.int64)
        lidar_only = matches.unmatched_objects if p.passthrough else np.zeros(0, np.int64)
        in_view = lidar_only[np.isfinite(matches.projected_xyxy[lidar_only]).all(axis=1)]
        k = ci.size
        masses_2d = np.concatenate([fused.masses, cam_m[cam_only], obj_m[in_view]])
        conflict_2d = np.concatenate([fused.conflict, np.zeros(cam_only.size + in_view.size)])
        sources_2d = (("camera+lidar",) * k + ("camera",) * cam_only.size
                      + ("lidar",) * in_view.size)
        cam_xyxy = matches.camera.xyxy.reshape(-1, 4)
        xyxy = np.concatenate([cam_xyxy[ci], cam_xyxy[cam_only], matches.projected_xyxy[in_view]])
        cam_pos = matches.camera.positions_m
        if cam_pos.shape[0] != cam_xyxy.shape[0]:
            cam_pos = np.full((cam_xyxy.shape[0], 3), np.nan)
        positions = np.concatenate([cam_pos[ci], cam_pos[cam_only],
                                    matches.objects_in_camera_m[in_view]])
        boxes_2d = dataclasses.replace(
            self._boxes_2d(matches, xyxy, positions, masses_2d, conflict_2d, sources_2d),
            camera_index=np.concatenate([ci, cam_only, np.full(in_view.size, -1)]).astype(
                np.int64))
        order_3d = np.concatenate([oi, lidar_only]).astype(np.int64)
        masses_3d = np.concatenate([fused.masses, obj_m[lidar_only]])
        conflict_3d = np.concatenate([fused.conflict, np.zeros(lidar_only.size)])
        sources_3d = ("camera+lidar",) * k + ("lidar",) * lidar_only.size
        boxes_3d = self._boxes_3d(matches.objects, order_3d, masses_3d, conflict_3d, sources_3d)
        total = int(fused.total_conflict.sum())
        out: dict[str, Product] = {
            "boxes": boxes_2d, "boxes_3d": boxes_3d,
            "stats": Scalars(stamp_ns=matches.stamp_ns, values={
                "pairs": float(k), "camera_only": float(cam_only.size),
                "lidar_only": float(lidar_only.size), "total_conflict": float(total),
                "renormalised": float(cam_fix + obj_fix),
                "mean_conflict": float(fused.conflict.mean()) if k else math.nan,
            }),
        }
        if total:
            out["warning"] = Text(
                stamp_ns=matches.stamp_ns, level="WARN",
                text=f"{self.name}: {total} pair(s) in total conflict (K = 1) under Dempster's "
                     f"rule, fused by the {p.fallback!r} fallback")
        return out

    def _evidence(self, masses: F64, conflict: F64, sources: tuple[str, ...],
                  ) -> tuple[ClassEvidence, I64, F64, F64]:
        bet = ev.pignistic(masses) if masses.shape[0] else np.zeros((0, len(self.params.classes)))
        cls = np.argmax(bet, axis=1).astype(np.int64) if bet.shape[0] else np.zeros(0, np.int64)
        rows = np.arange(cls.size)
        bel = masses[rows, cls] if cls.size else np.zeros(0)
        evidence = ClassEvidence(class_names=self.params.classes, masses=masses, belief=bel,
                                 plausibility=bel + masses[rows, -1] if cls.size else np.zeros(0),
                                 conflict=conflict, sources=sources)
        return evidence, cls, bet[rows, cls] if cls.size else np.zeros(0), bet

    def _boxes_2d(self, matches: BoxMatches, xyxy: F64, positions: F64, masses: F64,
                  conflict: F64, sources: tuple[str, ...]) -> Boxes2D:
        evidence, cls, score, bet = self._evidence(masses, conflict, sources)
        return Boxes2D(stamp_ns=matches.stamp_ns, frame_id=matches.frame_id, xyxy=xyxy,
                       class_ids=cls, scores=score,
                       labels=tuple(self.params.classes[int(j)] for j in cls),
                       ranges_m=np.linalg.norm(positions, axis=1), positions_m=positions,
                       class_names=self.params.classes, class_scores=bet, evidence=evidence)

    def _boxes_3d(self, objects: Boxes3D, order: I64, masses: F64, conflict: F64,
                  sources: tuple[str, ...]) -> Boxes3D:
        evidence, cls, score, bet = self._evidence(masses, conflict, sources)
        return Boxes3D(stamp_ns=objects.stamp_ns, frame_id=objects.frame_id,
                       centers_m=_rows(objects.centers_m.reshape(-1, 3), order),
                       sizes_m=_rows(objects.sizes_m.reshape(-1, 3), order),
                       yaw_rad=_rows(objects.yaw_rad.reshape(-1), order),
                       ids=objects.ids[order] if objects.ids.size == objects.centers_m.shape[0]
                       else np.zeros(0, np.int64),
                       class_ids=cls, scores=score,
                       labels=tuple(self.params.classes[int(j)] for j in cls),
                       class_names=self.params.classes, class_scores=bet, evidence=evidence)
