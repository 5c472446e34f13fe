"""Fusion products → Rerun archetypes: one converter per product type.

Fusion products → Rerun archetypes: one converter per product type, in
:data:`PRODUCT_CONVERTERS` (``product type → converter``).

A new product type is one function ``_log_<product>(out, path, product, times)`` here and one
row in the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from replay.products import (
    BoardDetection,
    Boxes2D,
    Boxes3D,
    BoxMatches,
    Grid,
    ImagePoints,
    Points,
    Pose,
    RangeReading,
    Scalars,
    Scan,
    Text,
    Tracks,
)
from replay.rerun_sink.stream import GRID_UNKNOWN_GREY, SinkStream, Times, escape_path, join_path

__all__ = ["PRODUCT_CONVERTERS", "ProductConverter", "track_colors"]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

ProductConverter = Callable[[SinkStream, str, Any, Times], None]
"""``(stream, entity path, product, times)``: logs the product's archetypes at the path."""


def _grid_grey_from_probability(probability: npt.ArrayLike) -> U8:
    p = np.asarray(probability, dtype=np.float32)
    grey = np.full(p.shape, GRID_UNKNOWN_GREY, dtype=np.uint8)
    known = np.isfinite(p)
    grey[known] = (255.0 * (1.0 - np.clip(p[known], 0.0, 1.0))).astype(np.uint8)
    return grey


def _yaw_quaternions(yaw_rad: npt.ArrayLike) -> F64:
    yaw = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    out = np.zeros((yaw.shape[0], 4), dtype=np.float64)
    out[:, 2] = np.sin(yaw / 2.0)
    out[:, 3] = np.cos(yaw / 2.0)
    return out


def _box_labels(
    n: int,
    labels: Sequence[str],
    ids: npt.ArrayLike,
    scores: npt.ArrayLike,
    ranges_m: npt.ArrayLike | None,
) -> list[str] | None:
    ids_a = np.asarray(ids).reshape(-1)
    scores_a = np.asarray(scores, dtype=np.float64).reshape(-1)
    ranges_a = np.asarray(ranges_m if ranges_m is not None else [], dtype=np.float64).reshape(-1)
    if not labels and ids_a.size == 0 and scores_a.size == 0 and ranges_a.size == 0:
        return None
    out: list[str] = []
    for i in range(n):
        parts: list[str] = []
        if i < len(labels) and labels[i]:
            parts.append(str(labels[i]))
        if i < ids_a.size:
            parts.append(f"#{ids_a[i]}")
        if i < scores_a.size and math.isfinite(scores_a[i]):
            parts.append(f"{scores_a[i]:.2f}")
        if i < ranges_a.size and math.isfinite(ranges_a[i]):
            parts.append(f"{ranges_a[i]:.2f} m")
        out.append(" ".join(parts))
    return out


def _class_ids(class_ids: npt.ArrayLike, ids: npt.ArrayLike, n: int) -> npt.NDArray[np.uint16]:
    """Colour by track id where there is one (stable colours per track), else by class."""
    for source in (ids, class_ids):
        a = np.asarray(source).reshape(-1)
        if a.size == n and n > 0:
            return (np.abs(a.astype(np.int64)) % 65536).astype(np.uint16)
    return np.zeros(0, dtype=np.uint16)


def _log_scan(out: SinkStream, path: str, product: Scan, times: Times) -> None:
    out.scan_points(
        path,
        frame_id=product.frame_id,
        ranges_m=product.ranges_m,
        angle_min_rad=product.angle_min_rad,
        angle_increment_rad=product.angle_increment_rad,
        range_min_m=0.0,
        range_max_m=0.0,
    )


def _log_range_reading(out: SinkStream, path: str, product: RangeReading, times: Times) -> None:
    out.cone(path, frame_id=product.frame_id, range_m=product.range_m,
             field_of_view_rad=product.field_of_view_rad)  # fmt: skip
    out.series(
        f"{path}/range_m", (), [float(product.range_m)], log_time_ns=times.log_time_ns,
        stamp_ns=times.stamp_ns, frame_index=times.frame_index,
    )  # fmt: skip


def _log_points(out: SinkStream, path: str, product: Points, times: Times) -> None:
    pts = np.asarray(product.points, dtype=np.float32).reshape(-1, 3)
    colors = (
        np.asarray(product.colors, dtype=np.uint8).reshape(-1, 3)
        if product.colors is not None
        else None
    )
    out.points(path, product.frame_id, pts, colors)


def _log_grid(out: SinkStream, path: str, product: Grid, times: Times) -> None:
    out.grid(
        path,
        frame_id=product.frame_id,
        grey_bottom_up=_grid_grey_from_probability(product.probability),
        resolution_m=product.resolution_m,
        origin_xyz_m=(product.origin_xy_m[0], product.origin_xy_m[1], 0.0),
        origin_xyzw=(0.0, 0.0, 0.0, 1.0),
    )


def _log_boxes_2d(out: SinkStream, path: str, product: Boxes2D, times: Times) -> None:
    xyxy = np.asarray(product.xyxy, dtype=np.float64).reshape(-1, 4)
    out.stream.log(
        path,
        rr.Boxes2D(
            array=xyxy,
            array_format=rr.Box2DFormat.XYXY,
            labels=_box_labels(
                xyxy.shape[0], product.labels, product.ids, product.scores, product.ranges_m
            ),
            class_ids=_class_ids(product.class_ids, product.ids, xyxy.shape[0]),
        ),
    )


def _log_boxes_3d(out: SinkStream, path: str, product: Boxes3D, times: Times) -> None:
    centers = np.asarray(product.centers_m, dtype=np.float64).reshape(-1, 3)
    out.ensure_frame(path, product.frame_id)
    out.stream.log(
        path,
        rr.Boxes3D(
            centers=centers,
            half_sizes=np.asarray(product.sizes_m, dtype=np.float64).reshape(-1, 3) / 2.0,
            quaternions=_yaw_quaternions(product.yaw_rad),
            labels=_box_labels(
                centers.shape[0], product.labels, product.ids, product.scores, None
            ),
            class_ids=_class_ids(product.class_ids, product.ids, centers.shape[0]),
        ),
    )


def _log_pose(out: SinkStream, path: str, product: Pose, times: Times) -> None:
    out.pose_marker(path, frame_id=product.frame_id, translation_m=product.translation_m,
                    rotation_xyzw=product.rotation_xyzw)  # fmt: skip


def _log_scalars(out: SinkStream, path: str, product: Scalars, times: Times) -> None:
    for name, value in product.values.items():
        out.series(
            join_path(path, escape_path(name) or "_"), (), [float(value)],
            log_time_ns=times.log_time_ns, stamp_ns=times.stamp_ns,
            frame_index=times.frame_index,
        )  # fmt: skip


def _log_text(out: SinkStream, path: str, product: Text, times: Times) -> None:
    out.stream.log(path, rr.TextLog(product.text, level=product.level))


def _depth_colors(depth_m: npt.ArrayLike, *, near_m: float = 2.0, far_m: float = 60.0) -> U8:
    """Near red → yellow → green → cyan → blue far (log-spaced between ``near_m`` and
    ``far_m``)."""
    d = np.clip(np.asarray(depth_m, dtype=np.float64).reshape(-1), near_m, far_m)
    t = np.log(d / near_m) / math.log(far_m / near_m)
    stops = np.array([[255, 40, 40], [255, 220, 0], [40, 200, 60], [0, 200, 230], [60, 60, 255]],
                     dtype=np.float64)
    x = t * (len(stops) - 1)
    i = np.minimum(np.floor(x).astype(np.int64), len(stops) - 2)
    f = (x - i)[:, None]
    out: U8 = (stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)
    return out


def _log_image_points(out: SinkStream, path: str, product: ImagePoints, times: Times) -> None:
    """The camera image (when the product carries it) and the points on it, coloured by depth,
    on one 2D entity (shown in its own 2D view)."""
    stream = out.stream
    image = product.image
    if image is not None and product.image_format in ("png", "jpeg"):
        stream.log(path, rr.EncodedImage(contents=np.asarray(image, dtype=np.uint8).tobytes(),
                                         media_type=f"image/{product.image_format}"))
    elif image is not None and product.image_format in ("rgb8", "bgr8", "mono8"):
        model = {"rgb8": rr.ColorModel.RGB, "bgr8": rr.ColorModel.BGR,
                 "mono8": rr.ColorModel.L}[product.image_format]
        stream.log(path, rr.Image(np.asarray(image, dtype=np.uint8), color_model=model))
    uv = np.asarray(product.uv_px, dtype=np.float32).reshape(-1, 2)
    stream.log(path, rr.Points2D(uv, colors=_depth_colors(product.depth_m), radii=1.5))
    out.image_entities.add(path)


def _log_box_matches(out: SinkStream, path: str, product: BoxMatches, times: Times) -> None:
    """Camera boxes (green matched, orange unmatched), the projected 3D boxes (blue matched,
    grey unmatched) as outlines and a line between each pair's centres, on one 2D entity."""
    stream = out.stream
    cam = np.asarray(product.camera.xyxy, dtype=np.float64).reshape(-1, 4)
    obj = np.asarray(product.projected_xyxy, dtype=np.float64).reshape(-1, 4)
    pairs = np.asarray(product.pairs, dtype=np.int64).reshape(-1, 2)
    matched_cam = np.zeros(cam.shape[0], dtype=bool)
    matched_cam[pairs[:, 0]] = True
    cam_colors = np.where(matched_cam[:, None], [[60, 200, 60]], [[255, 150, 0]]).astype(np.uint8)
    labels = [f"{s:.2f}" for s in product.pair_scores]
    cam_labels = [""] * cam.shape[0]
    for (i, _j), text in zip(pairs, labels, strict=True):
        cam_labels[int(i)] = text
    stream.log(path, rr.Boxes2D(array=cam, array_format=rr.Box2DFormat.XYXY, colors=cam_colors,
                                labels=cam_labels))
    matched_obj = np.zeros(obj.shape[0], dtype=bool)
    matched_obj[pairs[:, 1]] = True
    strips: list[F64] = []
    colors: list[tuple[int, int, int]] = []
    for j in np.flatnonzero(np.isfinite(obj).all(axis=1)):
        x1, y1, x2, y2 = obj[j]
        strips.append(np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2], [x1, y1]]))
        colors.append((70, 130, 255) if matched_obj[j] else (150, 150, 150))
    for i, j in pairs:
        a, b = cam[int(i)], obj[int(j)]
        strips.append(np.array([[(a[0] + a[2]) / 2, (a[1] + a[3]) / 2],
                                [(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]]))
        colors.append((255, 255, 255))
    stream.log(path, rr.LineStrips2D(strips, colors=np.asarray(colors, dtype=np.uint8)
                                     .reshape(-1, 3)))
    out.image_entities.add(path)


def track_colors(ids: npt.ArrayLike) -> U8:
    """A stable colour per track id: hues a golden angle apart, so neighbouring ids differ."""
    a = np.asarray(ids, dtype=np.int64).reshape(-1)
    hue = (a * 0.6180339887498949) % 1.0
    h6 = hue * 6.0
    k = np.floor(h6).astype(np.int64) % 6
    f = h6 - np.floor(h6)
    v, s = 0.95, 0.75
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = np.stack([np.stack([np.full_like(f, v), t, np.full_like(f, p)], 1),
                      np.stack([q, np.full_like(f, v), np.full_like(f, p)], 1),
                      np.stack([np.full_like(f, p), np.full_like(f, v), t], 1),
                      np.stack([np.full_like(f, p), q, np.full_like(f, v)], 1),
                      np.stack([t, np.full_like(f, p), np.full_like(f, v)], 1),
                      np.stack([np.full_like(f, v), np.full_like(f, p), q], 1)], axis=0)
    rgb = table[k, np.arange(a.size)] if a.size else np.zeros((0, 3))
    return np.asarray(np.round(rgb * 255), dtype=np.uint8).reshape(-1, 3)


def _log_tracks(out: SinkStream, path: str, product: Tracks, times: Times) -> None:
    """A :class:`Tracks` product: its boxes at ``path`` coloured by track id (labels
    ``class #id score``), each track's trail at ``path/trails`` as a line strip."""
    boxes = product.boxes
    n = len(product)
    colors = track_colors(boxes.ids)
    labels = _box_labels(n, boxes.labels, boxes.ids, boxes.scores, None)
    stream = out.stream
    trails = [np.asarray(t, dtype=np.float64) for t in product.trails]
    keep = [i for i, t in enumerate(trails) if t.shape[0] >= 2]
    if isinstance(boxes, Boxes2D):
        stream.log(path, rr.Boxes2D(array=np.asarray(boxes.xyxy, np.float64).reshape(-1, 4),
                                    array_format=rr.Box2DFormat.XYXY, labels=labels,
                                    colors=colors))
        strips: rr.LineStrips2D | rr.LineStrips3D = rr.LineStrips2D(
            [trails[i][:, :2] for i in keep], colors=colors[keep])
        out.image_entities.add(path)
    else:
        out.ensure_frame(path, product.frame_id)
        out.ensure_frame(f"{path}/trails", product.frame_id)
        centers = np.asarray(boxes.centers_m, np.float64).reshape(-1, 3)
        stream.log(path, rr.Boxes3D(centers=centers,
                                    half_sizes=np.asarray(boxes.sizes_m, np.float64).reshape(-1, 3)
                                    / 2.0, quaternions=_yaw_quaternions(boxes.yaw_rad),
                                    labels=labels, colors=colors))
        strips = rr.LineStrips3D([trails[i][:, :3] for i in keep], colors=colors[keep])
    stream.log(f"{path}/trails", strips)


_CORNER_LABELS = ["TL", "TR", "BL", "BR"]


def _log_board_detection(out: SinkStream, path: str, product: BoardDetection,
                         times: Times) -> None:
    """A board detection over its image (camera: the image, the four centres, the fitted hole
    circles) or in its sensor's frame (LiDAR, depth camera, radar: the plate's points, the hole
    edges, the centres and circles), with the reason on a text entity when not found."""
    stream = out.stream
    found = product.found
    status = join_path(path, "status")
    text = (f"{product.sensor}: board found" if found else
            f"{product.sensor}: no board ({product.reason})")
    stream.log(status, rr.TextLog(text, level="INFO" if found else "WARN"))
    if product.kind == "camera":
        image = product.image
        if image is not None and product.image_format in ("rgb8", "bgr8", "mono8"):
            model = {"rgb8": rr.ColorModel.RGB, "bgr8": rr.ColorModel.BGR,
                     "mono8": rr.ColorModel.L}[product.image_format]
            stream.log(path, rr.Image(np.asarray(image, dtype=np.uint8), color_model=model))
        elif image is not None and product.image_format in ("png", "jpeg"):
            stream.log(path, rr.EncodedImage(
                contents=np.asarray(image, dtype=np.uint8).tobytes(),
                media_type=f"image/{product.image_format}"))
        uv = np.asarray(product.centres_px, dtype=np.float32).reshape(-1, 2)
        stream.log(path, rr.Points2D(uv, colors=[255, 60, 60], radii=2.5,
                                     labels=_CORNER_LABELS[:len(uv)]))
        rings = np.asarray(product.outline_px, dtype=np.float32)
        stream.log(path, rr.LineStrips2D(list(rings.reshape(-1, *rings.shape[-2:]))
                                         if rings.ndim == 3 else [], colors=[60, 255, 60]))
        out.image_entities.add(path)
        return
    parts = (("cloud", product.cloud_m, [110, 110, 130], 0.008),
             ("plate", product.plate_m, [200, 200, 200], 0.012),
             ("edges", product.edges_m, [255, 220, 0], 0.015),
             ("centres", product.centres_m, [255, 60, 60], 0.03))
    for name, pts, color, radius in parts:
        entity = join_path(path, name)
        out.ensure_frame(entity, product.frame_id)
        stream.log(entity, rr.Points3D(np.asarray(pts, dtype=np.float32).reshape(-1, 3),
                                       colors=color, radii=radius))
    entity = join_path(path, "holes")
    out.ensure_frame(entity, product.frame_id)
    rings3 = np.asarray(product.outline_m, dtype=np.float32)
    stream.log(entity, rr.LineStrips3D(list(rings3) if rings3.ndim == 3 else [],
                                       colors=[60, 255, 60]))


PRODUCT_CONVERTERS: Mapping[type, ProductConverter] = {
    Scan: _log_scan,
    RangeReading: _log_range_reading,
    Points: _log_points,
    Grid: _log_grid,
    Boxes2D: _log_boxes_2d,
    Boxes3D: _log_boxes_3d,
    Pose: _log_pose,
    Scalars: _log_scalars,
    Text: _log_text,
    ImagePoints: _log_image_points,
    BoxMatches: _log_box_matches,
    Tracks: _log_tracks,
    BoardDetection: _log_board_detection,
}
"""Product type → converter (a subclass takes its nearest base's)."""
