"""The trackers as pipeline modules: detections in, :class:`replay.products.Tracks` out.

Inputs (logical names to bind in the pipeline): ``detections`` — a ``Detection2DArray``
(``Detection3DArray`` for ``ab3dmot``) or a ``Boxes2D``/``Boxes3D`` product; DeepSORT and
UKF-DeepSORT also ``embeddings`` (``Float32MultiArray``, one row per detection) and ``image``
(``CompressedImage``/``Image``). Output ``tracks``. A frame without detections still steps the
tracker (tracks age and die); every frame gets a ``Tracks`` product.

Bad input raises :class:`TrackerInputError` naming the module, the frame and the value: a box
with a NaN or non-positive size, a frame whose stamp is not after the previous one, a class the
per-class settings do not know, embeddings whose count or length does not fit. Unknown
parameters are refused by the registry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.detections import boxes2d_of, boxes3d_of
from fusion.errors import FusionError, ModuleConfigError
from fusion.trackers.ab3dmot import (
    ALGORITHMS,
    METRICS,
    POINTRCNN_KITTI,
    Ab3dmotParams,
    Ab3dmotTracker,
    ClassSettings,
)
from fusion.trackers.bytetrack import ByteTracker, ByteTrackParams
from fusion.trackers.core import STATE_NAMES, Detections, Report, TrackTable
from fusion.trackers.deepsort import DeepSortParams, DeepSortTracker
from fusion.trackers.sort import OcSortParams, OcSortTracker, SortParams, SortTracker
from replay.errors import FusionReplayError
from replay.module import ModuleFrame
from replay.products import Boxes2D, Boxes3D, Product, Tracks

__all__ = [
    "Ab3dmotModule",
    "ByteTrackModule",
    "DeepSortModule",
    "OcSortModule",
    "SortModule",
    "TrackerInputError",
    "UkfDeepSortModule",
]

F64 = npt.NDArray[np.float64]
APPEARANCE = ("auto", "embeddings", "crop", "model", "none")


class TrackerInputError(FusionError):
    """A tracker was given input it cannot use: names the module, the frame and the value."""

    def __init__(self, module: str, frame: int, reason: str) -> None:
        self.module = module
        self.frame = frame
        super().__init__(f"module {module!r} frame {frame}: {reason}")


def _validate(module: str, params: Any) -> None:
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ModuleConfigError(module, f.name, f"must be a finite number, got {v}")
        if isinstance(v, int) and v < 0:
            raise ModuleConfigError(module, f.name, f"must be >= 0, got {v}")


def _cat(parts: list[npt.NDArray[Any]]) -> npt.NDArray[np.int64]:
    return np.concatenate([*parts, np.zeros(0, np.int64)]).astype(np.int64)


def _sizes_ok(module: str, frame: int, sizes: F64, what: str) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(sizes), axis=1) | np.any(sizes <= 0, axis=1))
    if bad.size:
        i = int(bad[0])
        raise TrackerInputError(module, frame, f"detection {i} has {what} {sizes[i].tolist()} "
                                "(NaN or not positive)")


class _TrackerModule:
    """Shared module logic: input checks, the frame order, the ``Tracks`` product."""

    name: ClassVar[str]
    inputs: ClassVar[tuple[str, ...]] = ("detections",)
    outputs: ClassVar[tuple[str, ...]] = ("tracks",)
    three_d: ClassVar[bool] = False
    params: Any

    def __init__(self, params: Any = None) -> None:
        self.params = params if params is not None else self.Params()  # type: ignore[attr-defined]
        _validate(self.name, self.params)
        kind = getattr(self.params, "scores", "probability")
        if kind not in ("probability", "logit"):
            raise ModuleConfigError(self.name, "scores",
                                    f"{kind!r} (allowed: probability, logit)")
        self.reset()

    def reset(self) -> None:
        self._last_stamp: int | None = None
        self._frame_id = ""
        self.tracker: Any = self._make()

    def _make(self) -> Any:
        raise NotImplementedError

    def _detections(self, frame: ModuleFrame) -> Detections:
        value = frame.get("detections")
        boxes = (boxes3d_of(value) if self.three_d else boxes2d_of(value)) if value is not None \
            else None
        if boxes is None:
            return Detections(boxes=np.zeros((0, 7 if self.three_d else 4)), scores=np.zeros(0),
                              labels=())
        self._frame_id = boxes.frame_id or self._frame_id
        if isinstance(boxes, Boxes3D):
            arr = np.concatenate([boxes.centers_m.reshape(-1, 3), boxes.sizes_m.reshape(-1, 3),
                                  boxes.yaw_rad.reshape(-1, 1)], axis=1)
            _sizes_ok(self.name, frame.index, arr[:, 3:6], "size (l, w, h)")
            bad = np.flatnonzero(~np.isfinite(arr[:, [0, 1, 2, 6]]).all(axis=1))
            what = "centre/yaw"
        else:
            arr = np.asarray(boxes.xyxy, np.float64).reshape(-1, 4)
            wh = np.stack([arr[:, 2] - arr[:, 0], arr[:, 3] - arr[:, 1]], axis=1)
            _sizes_ok(self.name, frame.index, wh, "size (w, h)")
            bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
            what = "box"
        if bad.size:
            raise TrackerInputError(self.name, frame.index, f"detection {int(bad[0])} has a "
                                    f"{what} that is not finite")
        n = arr.shape[0]
        scores = boxes.scores if boxes.scores.size == n else np.ones(n)
        if np.isnan(scores).any():
            i = int(np.flatnonzero(np.isnan(scores))[0])
            raise TrackerInputError(self.name, frame.index, f"detection {i} has score NaN")
        if getattr(self.params, "scores", "probability") == "logit":
            scores = 1.0 / (1.0 + np.exp(-np.asarray(scores, np.float64)))
        labels = boxes.labels if len(boxes.labels) == n else ("",) * n
        return Detections(boxes=arr, scores=np.asarray(scores, np.float64), labels=labels)

    def _check_order(self, frame: ModuleFrame) -> None:
        if self._last_stamp is not None and frame.stamp_ns <= self._last_stamp:
            raise TrackerInputError(
                self.name, frame.index,
                f"stamp {frame.stamp_ns} ns is not after the previous frame's "
                f"{self._last_stamp} ns (frames out of order; reset the module to start over)")
        self._last_stamp = frame.stamp_ns

    def _product(self, frame: ModuleFrame, parts: list[tuple[TrackTable, Report]],
                 tracker_frame: int) -> Tracks:
        ids, scores, boxes, ages, hits, since = [], [], [], [], [], []
        labels: list[str] = []
        states: list[str] = []
        trails: list[F64] = []
        for table, rep in parts:
            r = rep.rows
            ids.append(table["ids"][r])
            labels.extend(table.labels[i] for i in r.tolist())
            scores.append(table["scores"][r])
            boxes.append(rep.boxes)
            ages.append(tracker_frame - table["born"][r])
            hits.append(table["hits"][r])
            since.append(table["since_update"][r])
            states.extend(STATE_NAMES[int(s)] for s in rep.states)
            trails.extend(table.trails(r))
        width = 7 if self.three_d else 4
        b = np.concatenate([*boxes, np.zeros((0, width))], axis=0)
        track_ids = _cat(ids)
        track_scores = np.concatenate([*scores, np.zeros(0)]).astype(np.float64)
        product: Boxes2D | Boxes3D
        if self.three_d:
            product = Boxes3D(stamp_ns=frame.stamp_ns, frame_id=self._frame_id,
                              centers_m=b[:, :3], sizes_m=b[:, 3:6], yaw_rad=b[:, 6],
                              ids=track_ids, labels=tuple(labels), scores=track_scores)
        else:
            product = Boxes2D(stamp_ns=frame.stamp_ns, frame_id=self._frame_id, xyxy=b,
                              ids=track_ids, labels=tuple(labels), scores=track_scores)
        cat = _cat
        return Tracks(stamp_ns=frame.stamp_ns, frame_id=self._frame_id, boxes=product,
                      ages=cat(ages), hits=cat(hits), time_since_update=cat(since),
                      states=tuple(states), trails=tuple(trails))

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        self._check_order(frame)
        dets = self._detections(frame)
        report = self.tracker.step(dets)
        return {"tracks": self._product(frame, [(self.tracker.table, report)],
                                        self.tracker.frame)}


class SortModule(_TrackerModule):
    """SORT on image boxes."""

    name: ClassVar[str] = "sort"
    Params = SortParams

    def _make(self) -> Any:
        return SortTracker(self.params, trail_length=self.params.trail_length)


class OcSortModule(_TrackerModule):
    """OC-SORT on image boxes."""

    name: ClassVar[str] = "ocsort"
    Params = OcSortParams

    def _make(self) -> Any:
        return OcSortTracker(self.params, trail_length=self.params.trail_length)


class ByteTrackModule(_TrackerModule):
    """ByteTrack on image boxes."""

    name: ClassVar[str] = "bytetrack"
    Params = ByteTrackParams

    def _make(self) -> Any:
        return ByteTracker(self.params, trail_length=self.params.trail_length)


@dataclass(frozen=True, slots=True, kw_only=True)
class DeepSortModuleParams(DeepSortParams):
    """DeepSORT (see :class:`fusion.trackers.deepsort.DeepSortParams`) and where its
    appearance comes from: ``appearance`` ``auto`` (the ``embeddings`` input when bound, else
    the crop embedding of the ``image`` input), ``embeddings``, ``crop``, ``model`` (the
    TorchScript file ``model_path``, crops resized to ``model_input_hw``) or ``none`` (no
    appearance: the cascade matches by gated IoU); ``embedding_dim``: the expected length
    (0: whatever the first frame has)."""

    appearance: str = "auto"
    model_path: str = ""
    model_input_hw: tuple[int, int] = (256, 128)
    embedding_dim: int = 0


class DeepSortModule(_TrackerModule):
    """DeepSORT on image boxes, appearance from the recording, the image or a model."""

    name: ClassVar[str] = "deepsort"
    inputs: ClassVar[tuple[str, ...]] = ("detections", "embeddings", "image")
    optional_inputs: ClassVar[tuple[str, ...]] = ("embeddings", "image")
    Params: ClassVar[type[Any]] = DeepSortModuleParams

    def __init__(self, params: Any = None) -> None:
        p = params if params is not None else self.Params()
        if p.appearance not in APPEARANCE:
            raise ModuleConfigError(self.name, "appearance", f"unknown source {p.appearance!r} "
                                    f"(allowed: {', '.join(APPEARANCE)})")
        if p.appearance == "model" and not p.model_path:
            raise ModuleConfigError(self.name, "model_path", "appearance = 'model' needs the "
                                    "path of a TorchScript re-identification model")
        if p.nn_budget < 1 or p.n_init < 1:
            raise ModuleConfigError(self.name, "nn_budget" if p.nn_budget < 1 else "n_init",
                                    "must be >= 1")
        self._embedder: Any = None
        if p.appearance == "model":
            from fusion.trackers.appearance import TorchScriptEmbedder

            self._embedder = TorchScriptEmbedder(p.model_path, module=self.name,
                                                 input_hw=tuple(p.model_input_hw))
        super().__init__(p)

    def _make(self) -> Any:
        p = self.params
        self._dim = self.params.embedding_dim
        return DeepSortTracker(dataclasses.replace(
            p, use_appearance=p.use_appearance and p.appearance != "none"),
            trail_length=self.params.trail_length)

    def _appearance(self, frame: ModuleFrame, dets: Detections) -> Detections:
        from fusion.trackers import appearance as app

        mode = self.params.appearance
        if mode == "none" or not self.params.use_appearance:
            return dets
        emb_in, img_in = frame.get("embeddings"), frame.get("image")
        if mode in ("auto", "embeddings") and emb_in is not None:
            try:
                emb = app.embeddings_of(emb_in)
            except FusionError as err:
                raise TrackerInputError(self.name, frame.index, str(err)) from err
            emb = self._by_camera_index(frame, emb, len(dets))
            if emb.shape[0] != len(dets):
                raise TrackerInputError(self.name, frame.index, f"{emb.shape[0]} embeddings "
                                        f"for {len(dets)} detections")
        elif mode == "embeddings" or (mode == "auto" and img_in is None):
            what = "embeddings" if mode == "embeddings" else "embeddings or image"
            raise TrackerInputError(self.name, frame.index, f"no {what} input in this frame: "
                                    "bind 'embeddings' or 'image', or set appearance = 'none'")
        else:
            if img_in is None:
                raise TrackerInputError(self.name, frame.index, f"appearance = {mode!r} needs "
                                        "the 'image' input, which this frame lacks")
            if self._embedder is None:
                self._embedder = app.CropEmbedder()
            try:
                emb = self._embedder(app.image_of(img_in), dets.boxes)
            except FusionError as err:
                raise TrackerInputError(self.name, frame.index, str(err)) from err
        if len(dets) == 0:
            return dets
        if self._dim and emb.shape[1] != self._dim:
            raise TrackerInputError(self.name, frame.index, f"embedding length {emb.shape[1]}, "
                                    f"expected {self._dim}")
        self._dim = emb.shape[1]
        return dataclasses.replace(dets, embeddings=emb)

    def _by_camera_index(self, frame: ModuleFrame, emb: npt.NDArray[np.float32],
                         n: int) -> npt.NDArray[np.float32]:
        """The embeddings in the order of the detections when these carry their camera row
        (``Boxes2D.camera_index``, fused boxes of ``ds_fusion``); a box without one (``-1``, a
        LiDAR-only box) gets a zero vector: no appearance, so it is matched by IoU only."""
        value = frame.get("detections")
        index = value.camera_index if isinstance(value, Boxes2D) else np.zeros(0, np.int64)
        if index.size != n or n == 0:
            return emb
        bad = np.flatnonzero(index >= emb.shape[0])
        if bad.size:
            raise TrackerInputError(self.name, frame.index, f"detection {int(bad[0])} is camera "
                                    f"detection {int(index[bad[0]])}, but the embeddings hold "
                                    f"{emb.shape[0]} rows")
        out = np.zeros((n, emb.shape[1]), dtype=np.float32)
        own = index >= 0
        out[own] = emb[index[own]]
        return out

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        self._check_order(frame)
        dets = self._appearance(frame, self._detections(frame))
        report = self.tracker.step(dets)
        return {"tracks": self._product(frame, [(self.tracker.table, report)],
                                        self.tracker.frame)}


@dataclass(frozen=True, slots=True, kw_only=True)
class UkfDeepSortModuleParams(DeepSortModuleParams):
    """UKF-DeepSORT: DeepSORT's parameters with both of the study's changes on by default
    (``ukf``, ``motion_iou``; switch either off for the ablation)."""

    ukf: bool = True
    motion_iou: bool = True


class UkfDeepSortModule(DeepSortModule):
    """UKF-DeepSORT (the D–S study's improved DeepSORT)."""

    name: ClassVar[str] = "ukf_deepsort"
    Params: ClassVar[type[Any]] = UkfDeepSortModuleParams


def _class_settings(module: str, classes: Any) -> dict[str, ClassSettings]:
    if not isinstance(classes, Mapping) or not classes:
        raise ModuleConfigError(module, "classes", "must be a table of class names")
    keys = [f.name for f in dataclasses.fields(ClassSettings)]
    out = {}
    for name, cfg in classes.items():
        if isinstance(cfg, ClassSettings):
            out[str(name)] = cfg
            continue
        if not isinstance(cfg, Mapping):
            raise ModuleConfigError(module, f"classes.{name}", "must be a table")
        for k in cfg:
            if k not in keys:
                raise ModuleConfigError(module, f"classes.{name}.{k}",
                                        f"unknown key (allowed: {', '.join(keys)})")
        missing = [k for k in keys if k not in cfg]
        if missing:
            raise ModuleConfigError(module, f"classes.{name}", f"needs {', '.join(missing)}")
        s = ClassSettings(metric=str(cfg["metric"]), threshold=float(cfg["threshold"]),
                          algorithm=str(cfg["algorithm"]), min_hits=int(cfg["min_hits"]),
                          max_age=int(cfg["max_age"]))
        if s.metric not in METRICS:
            raise ModuleConfigError(module, f"classes.{name}.metric",
                                    f"{s.metric!r} (allowed: {', '.join(METRICS)})")
        if s.algorithm not in ALGORITHMS:
            raise ModuleConfigError(module, f"classes.{name}.algorithm",
                                    f"{s.algorithm!r} (allowed: {', '.join(ALGORITHMS)})")
        if s.max_age < 1 or s.min_hits < 0:
            raise ModuleConfigError(module, f"classes.{name}", "max_age >= 1, min_hits >= 0")
        out[str(name)] = s
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class Ab3dmotModuleParams:
    """``classes``: per-class settings, a table ``{Car = {metric, threshold, algorithm,
    min_hits, max_age}, ...}`` (default AB3DMOT's PointRCNN/KITTI values); ``ego_frame``: a
    fixed frame (``odom``) to compensate the ego motion through TF ("" = off)."""

    classes: Mapping[str, Any] = field(default_factory=lambda: dict(POINTRCNN_KITTI))
    ego_frame: str = ""
    trail_length: int = 30


class Ab3dmotModule(_TrackerModule):
    """The AB3DMOT-style 3D tracker on 3D boxes."""

    name: ClassVar[str] = "ab3dmot"
    three_d: ClassVar[bool] = True
    Params = Ab3dmotModuleParams

    def __init__(self, params: Ab3dmotModuleParams | None = None) -> None:
        p = params or Ab3dmotModuleParams()
        p = dataclasses.replace(p, classes=_class_settings(self.name, p.classes))
        self._prev_pose: F64 | None = None
        super().__init__(p)

    def _make(self) -> Any:
        self._prev_pose = None
        return Ab3dmotTracker(Ab3dmotParams(classes=dict(self.params.classes)),
                              trail_length=self.params.trail_length)

    def _ego(self, frame: ModuleFrame) -> F64 | None:
        if not self.params.ego_frame or not self._frame_id:
            return None
        if frame.tf is None:
            raise TrackerInputError(self.name, frame.index, "ego_frame is set but the pipeline "
                                    "gives no TF")
        try:
            pose = frame.tf.lookup_pose(self.params.ego_frame, self._frame_id, frame.stamp_ns)
        except FusionReplayError as err:
            raise TrackerInputError(self.name, frame.index, f"ego motion: {err}") from err
        now = _matrix(pose.translation_m, pose.rotation_xyzw)
        prev, self._prev_pose = self._prev_pose, now
        return None if prev is None else np.linalg.inv(now) @ prev

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        self._check_order(frame)
        dets = self._detections(frame)
        known = self.params.classes
        for i, lab in enumerate(dets.labels):
            if lab not in known:
                raise TrackerInputError(self.name, frame.index, f"detection {i} has class "
                                        f"{lab!r}, which the per-class settings do not know "
                                        f"({', '.join(known)})")
        parts = self.tracker.step(dets, self._ego(frame))
        return {"tracks": self._product(frame, parts, self.tracker.frame)}


def _matrix(t: tuple[float, float, float], q: tuple[float, float, float, float]) -> F64:
    x, y, z, w = q
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = t
    return m
