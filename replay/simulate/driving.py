"""The driving simulator: ``fusion-replay simulate driving --scene day|night --seed N
--duration-s T --out X.mcap`` writes a drive with the topics of the driving contract
(:mod:`replay.convert.driving_topics`, ``docs/driving.md``), so every driving strategy runs
unchanged on it and on converted KITTI.

Rates (ticks at 30 Hz, stamps ``1 s + round(k · 1e9 / 30)`` ns; header stamp == log time):

* 30 Hz: ``/tf`` (odom → base_link), ``/camera/camera_info``, ``/detections/camera`` and
  ``/detections/camera/embeddings`` (128-D), ``/ground_truth/detections``,
  ``/ground_truth/objects``;
* 10 Hz (every third tick, on the 100 ms grid): ``/lidar/points``, ``/detections/lidar``,
  ``/detections/lidar/boxes_2d``, ``/ground_truth/detections_3d``;
* ``image_hz`` (default 5, every 6th tick, on LiDAR ticks): ``/camera/image/compressed`` as
  JPEG (quality 85; ``/camera/image`` rgb8 too with ``raw_image``). The images are for looking
  and for image-crop appearance; ``--image-hz 30`` gives one for every camera detection frame
  (rendering costs ~5 ms an image). A 60 s day drive is ~135 MB, most of it the LiDAR clouds.

Ground truth covers every actor within 80 m of the ego (all around it): 3D boxes in ``lidar``,
image boxes of those visible in the image, per-object truncation, occlusion level (from the
visible share v: 0 if v ≥ 0.8, 1 if v ≥ 0.4, 2 if v > 0, 3 if hidden or out of the image),
visibility and the LiDAR returns on it (at LiDAR ticks; -1 between them). Track id = the actor's
index. ``/ground_truth/objects`` lists the objects of its stamp's ground truth: every one at the
LiDAR ticks (with the 3D boxes), those in the image between them. The visible share of partly
occluded objects is painted at the LiDAR ticks and held for the two camera ticks between (their
image boxes, truncation and in-image flags are exact at every tick).

The world (:mod:`replay.simulate.driving_traffic`) depends on the seed only; the sensor and
detector noise on the seed and the scene. Same arguments → byte-identical file.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from replay.convert import driving_topics as dt
from replay.errors import RecordingError
from replay.simulate.driving_camera import CAMERA, OPTICAL, paint_order, silhouettes, visibility
from replay.simulate.driving_detectors import (
    CLASSES,
    detector_profile,
    draw_detections,
    embeddings,
    lidar_quality,
    noisy_boxes_2d,
    noisy_boxes_3d,
)
from replay.simulate.driving_detectors import camera_quality as _camera_quality
from replay.simulate.driving_lidar import GROUND, LIDAR_HEIGHT_M, Lidar
from replay.simulate.driving_render import SceneDrawer
from replay.simulate.driving_traffic import TICK_HZ, build_world
from replay.simulate.driving_world import SIDEWALK, DrivingWorld, box_corners
from replay.simulate.errors import SimulationError

__all__ = ["SCENES", "START_NS", "DrivingSummary", "simulate_driving"]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

SCENES = ("day", "night")
START_NS = 1_000_000_000
GT_RANGE_M = 80.0
CAMERA_RANGE_M = 120.0
LIDAR_EVERY = 3
CAMERA_IN_LIDAR_M = (0.27, 0.0, -0.08)
JPEG_QUALITY = 85
FP_SIZES = {"Car": (4.2, 1.8, 1.5), "Pedestrian": (0.8, 0.6, 1.75), "Cyclist": (1.75, 0.6, 1.7)}


@dataclass(frozen=True, slots=True, kw_only=True)
class DrivingSummary:
    """What :func:`simulate_driving` wrote."""

    path: Path
    scene: str
    seed: int
    duration_s: float
    image_hz: int
    ticks: int
    actors: int
    message_counts: dict[str, int] = field(default_factory=dict)
    size_bytes: int = 0


def _stamp(k: int) -> int:
    return START_NS + round(k * 1_000_000_000 / TICK_HZ)


def _yaw_quats(yaw: F64) -> F64:
    q = np.zeros((yaw.size, 4))
    q[:, 2], q[:, 3] = np.sin(yaw / 2), np.cos(yaw / 2)
    return q


class _Template:
    """A serialised message whose header stamp (and trailing doubles) change per tick."""

    def __init__(self, data: bytes, *, stamp_at: int, tail_doubles: int = 0) -> None:
        self.data = bytearray(data)
        self.stamp_at = stamp_at
        self.tail = tail_doubles

    def at(self, stamp_ns: int, *tail: float) -> bytes:
        struct.pack_into("<iI", self.data, self.stamp_at, *divmod(stamp_ns, 1_000_000_000))
        if self.tail:
            struct.pack_into(f"<{self.tail}d", self.data, len(self.data) - 8 * self.tail, *tail)
        return bytes(self.data)


class _Drive:
    """One simulated drive being written."""

    def __init__(self, world: DrivingWorld, *, scene: str, seed: int, image_every: int,
                 raw_image: bool, points: bool) -> None:
        self.world, self.scene = world, scene
        self.image_every, self.raw_image, self.points = image_every, raw_image, points
        streams = np.random.SeedSequence([seed, SCENES.index(scene), 7]).spawn(6)
        (self.rng_lidar, self.rng_cam_det, self.rng_lidar_det, self.rng_image, self.rng_emb,
         self.rng_fp) = (np.random.default_rng(s) for s in streams)
        self.lidar = Lidar()
        self.cam_profile = detector_profile("camera", scene)
        self.lidar_profile = detector_profile("lidar", scene)
        self.drawer = SceneDrawer(world, night=scene == "night", rng=self.rng_image,
                                  camera=CAMERA)
        st = world.layout.structures
        self.st_radius = np.hypot(st.sizes_m[:, 0], st.sizes_m[:, 1]) / 2
        self.n_actors = len(world.classes)
        self.held_vis = np.ones(self.n_actors)
        self.ids = [str(i) for i in range(self.n_actors)]
        self.names = list(world.classes)
        self.class_index = np.array([CLASSES.index(c) for c in world.classes], dtype=np.int64)
        self.counts: dict[str, int] = {}

    # -------------------------------------------------------------------------- geometry
    def _lidar_frame(self, centres: F64, tick: int) -> F64:
        ego = self.world.ego_xy[tick]
        out: F64 = centres - np.array([ego[0], ego[1], LIDAR_HEIGHT_M])
        return out

    @staticmethod
    def _lidar_to_camera(pts: F64) -> F64:
        out: F64 = (pts - np.asarray(CAMERA_IN_LIDAR_M)) @ OPTICAL.T
        return out

    # -------------------------------------------------------------------------- writing
    def write(self, out: Any) -> None:
        store = out.typestore
        dt.register_driving_types(store)
        topics = [dt.TF_STATIC, dt.TF, dt.CAMERA_INFO]
        topics += [dt.POINTS] if self.points else []
        topics += [dt.IMAGE] if self.image_every else []
        topics += [dt.IMAGE_RAW] if self.image_every and self.raw_image else []
        topics += [dt.CAMERA_DETECTIONS, dt.CAMERA_EMBEDDINGS, dt.LIDAR_DETECTIONS,
                   dt.LIDAR_DETECTIONS_2D, dt.GT_2D, dt.GT_3D, dt.GT_OBJECTS]
        for topic in topics:
            out.add_topic(topic, dt.TOPICS[topic], latched=topic == dt.TF_STATIC)
            self.counts[topic] = 0
        q_cam = dt.quaternions_from_matrices(OPTICAL.T[None])[0]
        self._put(out, dt.TF_STATIC, START_NS, store.serialize_cdr(dt.tf_message(store, START_NS, [
            (dt.BASE_FRAME, dt.LIDAR_FRAME, (0.0, 0.0, LIDAR_HEIGHT_M), (0.0, 0.0, 0.0, 1.0)),
            (dt.LIDAR_FRAME, dt.CAMERA_FRAME, CAMERA_IN_LIDAR_M, tuple(q_cam))]),
            dt.TOPICS[dt.TF_STATIC]))
        info = _Template(store.serialize_cdr(dt.camera_info(
            store, START_NS, dt.CAMERA_FRAME, width=CAMERA.width, height=CAMERA.height,
            p=CAMERA.p), dt.TOPICS[dt.CAMERA_INFO]), stamp_at=4)
        tf = _Template(store.serialize_cdr(dt.tf_message(store, START_NS, [
            (dt.ODOM_FRAME, dt.BASE_FRAME, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]),
            dt.TOPICS[dt.TF]), stamp_at=8, tail_doubles=7)
        from replay.progress import long_step

        with long_step("simulate driving", total=self.world.tick_s.size, unit="tick") as bar:
            for k in range(self.world.tick_s.size):
                stamp = _stamp(k)
                ego = self.world.ego_xy[k]
                self._put(out, dt.TF, stamp,
                          tf.at(stamp, ego[0], ego[1], 0.0, 0.0, 0.0, 0.0, 1.0))
                self._put(out, dt.CAMERA_INFO, stamp, info.at(stamp))
                self._tick(out, store, k, stamp)
                bar.update(1)

    def _put(self, out: Any, topic: str, stamp: int, data: bytes) -> None:
        out.write_raw(topic, stamp, data)
        self.counts[topic] += 1

    def _tick(self, out: Any, store: Any, k: int, stamp: int) -> None:
        w = self.world
        ego = w.ego_xy[k]
        centres, sizes, yaw = w.boxes_at(k)
        dist = np.hypot(centres[:, 0] - ego[0], centres[:, 1] - ego[1])
        gt = np.flatnonzero(dist < GT_RANGE_M)
        st = w.layout.structures
        st_dist = np.hypot(st.centres_m[:, 0] - ego[0], st.centres_m[:, 1] - ego[1])
        st_near = np.flatnonzero(st_dist - self.st_radius < 150.0)
        # camera geometry: the ground-truth actors, then the structures ahead that may occlude
        st_ahead = st_near[(st.centres_m[st_near, 0] + st.sizes_m[st_near, 0] / 2 > ego[0])
                           & (st_dist[st_near] - self.st_radius[st_near] < CAMERA_RANGE_M)]
        st_occ = st_ahead[st.kind[st_ahead] != SIDEWALK]  # kerbs hide nothing
        all_c = np.concatenate([centres[gt], st.centres_m[st_occ]])
        all_s = np.concatenate([sizes[gt], st.sizes_m[st_occ]])
        all_y = np.concatenate([yaw[gt], np.zeros(st_occ.size)])
        corners_cam = CAMERA.from_odom(box_corners(all_c, all_s, all_y), ego, 0.0)
        centre_cam = CAMERA.from_odom(all_c, ego, 0.0)
        sil = silhouettes(CAMERA, corners_cam)
        kinds = np.concatenate([np.full(gt.size, -1), st.kind[st_occ]])
        order = paint_order(kinds, all_c, all_s,
                            ego + np.array([CAMERA.mount_in_base_m[0], 0.0]))
        lidar_tick = k % LIDAR_EVERY == 0
        # partly occluded objects: painted at the LiDAR ticks, held for the two between
        vis, occ = visibility(CAMERA, sil, order, gt.size,
                              held=None if lidar_tick else self.held_vis[gt])
        if lidar_tick:
            self.held_vis[gt] = vis
        n = gt.size
        in_image = sil.in_image[:n] & (vis > 0)
        occluder = np.where((occ >= 0) & (occ < n), gt[np.clip(occ, 0, max(n - 1, 0))], -1) \
            if n else np.zeros(0, dtype=np.int64)
        points = np.full(n, -1, dtype=np.int64)
        sweep = None
        if lidar_tick:
            sweep, on_actor = self._sweep(k, centres, sizes, yaw, dist, st_near)
            points = on_actor[gt]
        self._ground_truth(out, k, stamp, gt, centres, sizes, yaw, sil, vis, in_image, points,
                           with_3d=lidar_tick)
        self._camera(out, stamp, gt, centre_cam, sil, vis, occluder, in_image)
        if lidar_tick and sweep is not None:
            if self.points:
                self._put(out, dt.POINTS, stamp, store.serialize_cdr(
                    dt.point_cloud_xyzi(store, stamp, dt.LIDAR_FRAME, sweep[0]),
                    dt.TOPICS[dt.POINTS]))
            self._lidar_detections(out, k, stamp, gt, centres, sizes, yaw, points, sweep[1],
                                   sweep[0])
        if self.image_every and k % self.image_every == 0:
            self._image(out, store, k, stamp, gt, st_ahead)

    def _sweep(self, k: int, centres: F64, sizes: F64, yaw: F64, dist: F64,
               st_near: I64) -> tuple[tuple[F32, I64], I64]:
        st = self.world.layout.structures
        act = np.flatnonzero(dist < 155.0)
        c = self._lidar_frame(np.concatenate([centres[act], st.centres_m[st_near]]), k)
        s = np.concatenate([sizes[act], st.sizes_m[st_near]])
        y = np.concatenate([yaw[act], np.zeros(st_near.size)])
        refl = np.concatenate([self.world.reflectivity[act], st.reflectivity[st_near]])
        sweep = self.lidar.cast(c, s, y, refl, self.rng_lidar)
        on = np.zeros(self.n_actors, dtype=np.int64)
        hit_actor = sweep.surface[(sweep.surface >= 0) & (sweep.surface < act.size)]
        np.add.at(on, act[hit_actor], 1)
        # surface ids of the sweep as: actor index, -1 ground, -2 structure
        surf = np.where(sweep.surface == GROUND, -1, np.where(
            sweep.surface < act.size, act[np.clip(sweep.surface, 0, max(act.size - 1, 0))], -2))
        return (sweep.points, surf.astype(np.int64)), on

    def _ground_truth(self, out: Any, k: int, stamp: int, gt: I64, centres: F64, sizes: F64,
                      yaw: F64, sil: Any, vis: F64, in_image: npt.NDArray[np.bool_],
                      points: I64, *, with_3d: bool) -> None:
        n = gt.size
        ids = tuple(self.ids[i] for i in gt)
        names = tuple(self.names[i] for i in gt)
        scores = np.full((n, len(CLASSES)), np.nan)
        scores[np.arange(n), self.class_index[gt]] = 1.0
        score_names = CLASSES
        c_lidar = self._lidar_frame(centres[gt], k)
        if with_3d:
            self._put(out, dt.GT_3D, stamp, dt.encode_boxes_3d(
                stamp, dt.LIDAR_FRAME, dt.BoxSet3D(
                    centres_m=c_lidar, sizes_lwh_m=sizes[gt], quats_xyzw=_yaw_quats(yaw[gt]),
                    scores=scores, class_names=score_names, ids=ids)))
        seen = np.flatnonzero(in_image)
        self._put(out, dt.GT_2D, stamp, dt.encode_boxes_2d(stamp, dt.CAMERA_FRAME, dt.BoxSet2D(
            xyxy_px=sil.xyxy[:n][seen], scores=scores[seen], class_names=score_names,
            ids=tuple(ids[i] for i in seen),
            centres_in_camera_m=self._lidar_to_camera(c_lidar[seen]))))
        occlusion = np.where(vis >= 0.8, 0, np.where(vis >= 0.4, 1, np.where(vis > 0, 2, 3)))
        occlusion[~in_image] = 3
        # the objects of this stamp's ground truth: all of them with the 3D boxes, else those
        # in the image
        rows = np.arange(n) if with_3d else seen
        self._put(out, dt.GT_OBJECTS, stamp, dt.encode_objects(stamp, dt.CAMERA_FRAME,
                  dt.ObjectStates(ids=tuple(ids[i] for i in rows),
                                  class_names=tuple(names[i] for i in rows),
                                  truncation=np.where(sil.in_image[:n], sil.truncation[:n],
                                                      1.0)[rows],
                                  occlusion=occlusion[rows],
                                  visibility=np.where(in_image, vis, 0.0)[rows],
                                  lidar_points=points[rows], in_image=in_image[rows])))

    def _camera(self, out: Any, stamp: int, gt: I64, centre_cam: F64, sil: Any, vis: F64,
                occluder: I64, in_image: npt.NDArray[np.bool_]) -> None:
        w = self.world
        cand = np.flatnonzero(in_image)
        xyxy = sil.xyxy[cand]
        classes = [w.classes[int(gt[i])] for i in cand]
        quality = _camera_quality(self.cam_profile, height_px=xyxy[:, 3] - xyxy[:, 1],
                                  visible=vis[cand] * (1 - sil.truncation[cand]))
        drawn = draw_detections(self.rng_cam_det, self.cam_profile, classes=classes,
                                quality=quality)
        real = drawn.source >= 0
        boxes = np.zeros((drawn.source.size, 4))
        boxes[real] = noisy_boxes_2d(self.rng_cam_det, self.cam_profile,
                                     xyxy[drawn.source[real]], drawn.quality[real],
                                     width=CAMERA.width, height=CAMERA.height)
        for j in np.flatnonzero(~real):
            boxes[j] = self._ghost_box(CLASSES[-1 - int(drawn.source[j])])
        actor = np.where(real, gt[cand[np.maximum(drawn.source, 0)]] if cand.size else -1, -1)
        vis_actor = np.zeros(self.n_actors)
        occ_actor = np.full(self.n_actors, -1, dtype=np.int64)
        vis_actor[gt] = vis
        occ_actor[gt] = occluder
        emb = embeddings(self.rng_emb, self.cam_profile, appearance=w.appearance, source=actor,
                         visible=vis_actor, occluder=occ_actor, quality=drawn.quality)
        self._put(out, dt.CAMERA_DETECTIONS, stamp, dt.encode_boxes_2d(
            stamp, dt.CAMERA_FRAME, dt.BoxSet2D(xyxy_px=boxes, scores=drawn.scores,
                                                class_names=CLASSES)))
        self._put(out, dt.CAMERA_EMBEDDINGS, stamp, dt.encode_embeddings(emb))

    def _ghost_box(self, cls: str) -> F64:
        """A false positive's image box: an object of the class's size on the ground 8-60 m
        ahead at a random column."""
        rng = self.rng_fp
        depth = float(rng.uniform(8.0, 60.0))
        length, width, height = FP_SIZES[cls]
        wide = float(rng.uniform(width, length))
        u = float(rng.uniform(0.0, CAMERA.width))
        bottom = CAMERA.cy + CAMERA.fy * CAMERA.mount_in_base_m[2] / depth
        h_px, w_px = CAMERA.fy * height / depth, CAMERA.fx * wide / depth
        box = np.array([u - w_px / 2, bottom - h_px, u + w_px / 2, bottom])
        box[[0, 2]] = np.clip(box[[0, 2]], 0.0, CAMERA.width)
        box[[1, 3]] = np.clip(box[[1, 3]], 0.0, CAMERA.height)
        return box

    def _lidar_detections(self, out: Any, k: int, stamp: int, gt: I64, centres: F64,
                          sizes: F64, yaw: F64, points: I64, surface: I64, cloud: F32) -> None:
        w = self.world
        classes = [w.classes[int(i)] for i in gt]
        c_lidar = self._lidar_frame(centres[gt], k)
        quality = lidar_quality(self.lidar_profile, classes=classes, points=points,
                                range_m=np.hypot(c_lidar[:, 0], c_lidar[:, 1]))
        drawn = draw_detections(self.rng_lidar_det, self.lidar_profile, classes=classes,
                                quality=quality)
        real = drawn.source >= 0
        src = drawn.source[real]
        n = drawn.source.size
        c, s, y = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
        c[real], s[real], y[real] = noisy_boxes_3d(self.rng_lidar_det, self.lidar_profile,
                                                   c_lidar[src], sizes[gt][src], yaw[gt][src],
                                                   drawn.quality[real])
        clutter = np.flatnonzero((surface < 0) & (np.hypot(cloud[:, 0], cloud[:, 1]) > 5.0)
                                 & (np.hypot(cloud[:, 0], cloud[:, 1]) < 40.0))
        for j in np.flatnonzero(~real):
            size = np.array(FP_SIZES[CLASSES[-1 - int(drawn.source[j])]])
            p = cloud[int(self.rng_fp.choice(clutter))] if clutter.size else np.array(
                [15.0, 0.0, 0.0, 0.0], dtype=np.float32)
            c[j] = (float(p[0]), float(p[1]), -LIDAR_HEIGHT_M + size[2] / 2)
            s[j] = size
            y[j] = float(self.rng_fp.uniform(-math.pi, math.pi))
        self._put(out, dt.LIDAR_DETECTIONS, stamp, dt.encode_boxes_3d(
            stamp, dt.LIDAR_FRAME, dt.BoxSet3D(centres_m=c, sizes_lwh_m=s, quats_xyzw=_yaw_quats(y),
                                               scores=drawn.scores, class_names=CLASSES)))
        corners = self._lidar_to_camera(box_corners(c, s, y))
        sil = silhouettes(CAMERA, corners)
        seen = np.flatnonzero(sil.in_image)
        self._put(out, dt.LIDAR_DETECTIONS_2D, stamp, dt.encode_boxes_2d(
            stamp, dt.CAMERA_FRAME, dt.BoxSet2D(
                xyxy_px=sil.xyxy[seen], scores=drawn.scores[seen], class_names=CLASSES,
                centres_in_camera_m=self._lidar_to_camera(c[seen]))))

    def _image(self, out: Any, store: Any, k: int, stamp: int, gt: I64, st_ahead: I64) -> None:
        import cv2

        img = self.drawer.draw(k, gt, st_ahead)
        ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise SimulationError("the JPEG encoder failed")
        self._put(out, dt.IMAGE, stamp, store.serialize_cdr(dt.compressed_image(
            store, stamp, dt.CAMERA_FRAME, "jpeg", jpeg.tobytes()), dt.TOPICS[dt.IMAGE]))
        if self.raw_image:
            self._put(out, dt.IMAGE_RAW, stamp, store.serialize_cdr(dt.raw_image(
                store, stamp, dt.CAMERA_FRAME, img[:, :, ::-1]), dt.TOPICS[dt.IMAGE_RAW]))


def simulate_driving(*, scene: str = "day", seed: int = 0, duration_s: float = 60.0,
                     out: str | os.PathLike[str], image_hz: int = 5, raw_image: bool = False,
                     points: bool = True, overwrite: bool = False) -> DrivingSummary:
    """Simulate one drive and write it (ROS2 MCAP, atomically).

    Args:
        scene: ``day`` or ``night`` (lighting, image noise and the detectors' profiles).
        seed: seeds the world and every noise source; same arguments → same bytes.
        duration_s: simulated seconds (0 < T ≤ 600).
        out: the recording path.
        image_hz: camera image rate, a divisor of 30 (1, 2, 3, 5, 6, 10, 15, 30), or 0 for no
            images.
        raw_image: also write ``/camera/image`` (rgb8).
        points: write ``/lidar/points`` (the detections and ground truth come either way; a
            drive without clouds and images is ~10 MB a minute, for tracking experiments).
        overwrite: replace an existing file.
    """
    from replay.sources.writer import McapWriter

    if scene not in SCENES:
        raise SimulationError(f"unknown scene {scene!r} (day or night)")
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= 600.0):
        raise SimulationError(f"duration must be in (0, 600] s, got {duration_s}")
    if seed < 0:
        raise SimulationError(f"seed must be non-negative, got {seed}")
    if image_hz < 0 or (image_hz and TICK_HZ % image_hz):
        raise SimulationError(f"image rate must divide {TICK_HZ} Hz (or be 0), got {image_hz}")
    world = build_world(seed, duration_s=duration_s)
    path = Path(out)
    try:
        writer = McapWriter(path, profile="ros2", overwrite=overwrite)
    except RecordingError as err:
        raise SimulationError(str(err)) from err
    drive = _Drive(world, scene=scene, seed=seed,
                   image_every=TICK_HZ // image_hz if image_hz else 0, raw_image=raw_image,
                   points=points)
    with writer:
        drive.write(writer)
    return DrivingSummary(path=path, scene=scene, seed=seed, duration_s=duration_s,
                          image_hz=image_hz, ticks=int(world.tick_s.size),
                          actors=len(world.classes), message_counts=dict(drive.counts),
                          size_bytes=path.stat().st_size)
