"""Raw ROS messages → Rerun archetypes: one converter per message type.

One converter per message type, in
:data:`MESSAGE_CONVERTERS` (``msgtype → converter``), and the decoders they share.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from replay.rerun_sink.markers import MARKER_CONVERTERS
from replay.rerun_sink.messages_nav import NAV_CONVERTERS
from replay.rerun_sink.stream import (
    GRID_UNKNOWN_GREY,
    RerunSinkError,
    SinkStream,
    normalised_quat,
    xyz,
    xyzw,
)
from replay.sources.base import Message
from replay.sources.view_types import POINTFIELD_DTYPES

__all__ = ["MESSAGE_CONVERTERS", "TF_TYPES", "MessageConverter"]

F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

MessageConverter = Callable[[SinkStream, Message, str], None]
"""``(stream, message, topic entity)``: logs the message's archetypes at the entity."""

# --------------------------------------------------------------------------------------------
# Decoders for raw ROS messages (rosbags classes or the typed views)
# --------------------------------------------------------------------------------------------



def _cloud_array(data: Any) -> np.ndarray[Any, Any]:
    """PointCloud2 → a structured array of its points (every scalar field)."""
    endian = ">" if bool(getattr(data, "is_bigendian", False)) else "<"
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    for f in data.fields:
        code = POINTFIELD_DTYPES.get(int(f.datatype))
        if code is None or f.name in names:
            continue
        count = int(getattr(f, "count", 1) or 1)
        names.append(str(f.name))
        formats.append(f"{count}{endian}{code}" if count > 1 else f"{endian}{code}")
        offsets.append(int(f.offset))
    point_step = int(data.point_step)
    width = int(data.width)
    height = max(int(data.height), 1)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": point_step})
    raw = np.frombuffer(np.asarray(data.data, dtype=np.uint8).tobytes(), dtype=np.uint8)
    row_step = int(getattr(data, "row_step", width * point_step) or width * point_step)
    if height * row_step <= raw.size and row_step > width * point_step:
        raw = raw[: height * row_step].reshape(height, row_step)[:, : width * point_step]
        raw = np.ascontiguousarray(raw).reshape(-1)
    n = min(raw.size // point_step, width * height)
    return raw[: n * point_step].view(dtype)


def _cloud_xyz_rgb(data: Any) -> tuple[F32, U8 | None]:
    """PointCloud2 → finite ``(N, 3) float32`` points and ``(N, 3) uint8`` colours if any."""
    cloud: np.ndarray[Any, Any] | None = None
    xyz_method = getattr(data, "xyz", None)
    if callable(xyz_method):
        xyz = np.asarray(xyz_method(), dtype=np.float32).reshape(-1, 3)
    else:
        cloud = _cloud_array(data)
        missing = {"x", "y", "z"} - set(cloud.dtype.names or ())
        if missing:
            raise RerunSinkError(f"PointCloud2 without fields {sorted(missing)}")
        xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=-1).astype(np.float32)
    colors: U8 | None = None
    field_names = {str(f.name) for f in getattr(data, "fields", ())}
    if field_names & {"rgb", "rgba"} or {"r", "g", "b"} <= field_names:
        if cloud is None:
            cloud = _cloud_array(data)
        names = set(cloud.dtype.names or ())
        packed_name = "rgb" if "rgb" in names else "rgba" if "rgba" in names else None
        if packed_name is not None:
            packed = np.ascontiguousarray(cloud[packed_name])
            word = packed.view(np.uint32) if packed.dtype.itemsize == 4 else packed.astype(
                np.uint32
            )
            colors = np.stack(
                [(word >> 16) & 255, (word >> 8) & 255, word & 255], axis=-1
            ).astype(np.uint8)
        else:
            colors = np.stack(
                [np.asarray(cloud[c]) for c in ("r", "g", "b")], axis=-1
            ).astype(np.uint8)
        if colors.shape[0] != xyz.shape[0]:
            colors = None
    ok = np.isfinite(xyz).all(axis=1)
    if not ok.all():
        xyz = xyz[ok]
        colors = colors[ok] if colors is not None else None
    return xyz, colors


_IMAGE_LAYOUTS: Mapping[str, tuple[str, int, rr.ColorModel | None]] = {
    # encoding: (numpy dtype, channels, rerun colour model or None for depth)
    "rgb8": ("u1", 3, rr.ColorModel.RGB),
    "bgr8": ("u1", 3, rr.ColorModel.BGR),
    "rgba8": ("u1", 4, rr.ColorModel.RGBA),
    "bgra8": ("u1", 4, rr.ColorModel.BGRA),
    "mono8": ("u1", 1, rr.ColorModel.L),
    "8uc1": ("u1", 1, rr.ColorModel.L),
    "8uc3": ("u1", 3, rr.ColorModel.BGR),
    "mono16": ("u2", 1, rr.ColorModel.L),
    "16uc1": ("u2", 1, None),
    "32fc1": ("f4", 1, None),
}


def _image_array(data: Any) -> tuple[np.ndarray[Any, Any], rr.ColorModel | None, str]:
    encoding = str(data.encoding).lower()
    layout = _IMAGE_LAYOUTS.get(encoding)
    if layout is None:
        raise RerunSinkError(f"image encoding {data.encoding!r} is not supported")
    code, channels, model = layout
    height, width = int(data.height), int(data.width)
    endian = ">" if bool(getattr(data, "is_bigendian", False)) else "<"
    dtype = np.dtype(code if code == "u1" else endian + code)
    raw = np.asarray(data.data, dtype=np.uint8).reshape(-1)
    row_bytes = width * channels * dtype.itemsize
    step = int(getattr(data, "step", row_bytes) or row_bytes)
    if raw.size < height * step or step < row_bytes:
        raise RerunSinkError(
            f"image {width}x{height} {data.encoding} holds {raw.size} bytes (step {step})"
        )
    rows = raw[: height * step].reshape(height, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    if dtype.byteorder == ">":
        pixels = pixels.astype(dtype.newbyteorder("="))
    if channels == 1:
        pixels = pixels[:, :, 0]
    return pixels, model, encoding


def _compressed_media_type(fmt: str) -> str:
    f = fmt.lower()
    if "png" in f:
        return "image/png"
    if "jpeg" in f or "jpg" in f:
        return "image/jpeg"
    raise RerunSinkError(f"compressed image format {fmt!r} is not supported")


def _grid_grey_from_occupancy(values: npt.ArrayLike, width: int, height: int) -> U8:
    """int8 occupancy (-1 unknown, 0..100) → grey rows bottom-up (row 0 at the origin)."""
    occ = np.asarray(values, dtype=np.int16).reshape(height, width)
    grey = np.full(occ.shape, GRID_UNKNOWN_GREY, dtype=np.uint8)
    known = (occ >= 0) & (occ <= 100)
    grey[known] = (255 - (occ[known].astype(np.float32) * 2.55)).astype(np.uint8)
    return grey




# --------------------------------------------------------------------------------------------
# One converter per message type
# --------------------------------------------------------------------------------------------


def _frame_of(data: Any) -> str:
    header = getattr(data, "header", None)
    return str(getattr(header, "frame_id", "")) if header is not None else ""


def _on_laser_scan(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    out.scan_points(
        entity,
        frame_id=_frame_of(d),
        ranges_m=d.ranges,
        angle_min_rad=float(d.angle_min),
        angle_increment_rad=float(d.angle_increment),
        range_min_m=float(d.range_min),
        range_max_m=float(d.range_max),
    )


def _on_point_cloud2(out: SinkStream, msg: Message, entity: str) -> None:
    pts, colors = _cloud_xyz_rgb(msg.data)
    out.points(entity, _frame_of(msg.data), pts, colors)
    out.cloud_entities.add(entity)


def _on_range(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    r = float(d.range)
    valid = math.isfinite(r) and float(d.min_range) <= r <= float(d.max_range)
    out.cone(
        entity,
        frame_id=_frame_of(d),
        range_m=r if valid else math.nan,
        field_of_view_rad=float(d.field_of_view),
    )
    out.series(
        f"{entity}/range_m", (), [r if valid else math.nan],
        log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns,
        frame_index=out.frame_index,
    )


def _on_image(out: SinkStream, msg: Message, entity: str) -> None:
    pixels, model, encoding = _image_array(msg.data)
    if model is not None:
        out.image(entity, rr.Image(pixels, color_model=model), frame_id=_frame_of(msg.data))
    else:
        out.image(entity, rr.DepthImage(pixels, meter=1000.0 if encoding == "16uc1" else 1.0),
                  frame_id=_frame_of(msg.data))


def _on_compressed_image(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    fmt = str(d.format)
    payload = np.asarray(d.data, dtype=np.uint8).tobytes()
    if "compresseddepth" in fmt.lower():
        payload = payload[12:]  # compressed_depth_image_transport's config header
    out.image(entity, rr.EncodedImage(contents=payload, media_type=_compressed_media_type(fmt)),
              frame_id=_frame_of(d))


def _on_imu(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    frame = out.frame_index
    out.series(
        f"{entity}/angular_velocity_rad_s", ("x", "y", "z"), xyz(d.angular_velocity),
        log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns, frame_index=frame,
    )
    out.series(
        f"{entity}/linear_acceleration_m_s2", ("x", "y", "z"), xyz(d.linear_acceleration),
        log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns, frame_index=frame,
    )


def _on_tf(out: SinkStream, msg: Message, entity: str) -> None:
    del entity
    out.log_tf_message(msg)


def _hypothesis(det: Any) -> tuple[str, float]:
    results = list(getattr(det, "results", ()) or ())
    if not results:
        return "", math.nan
    best = results[0]
    hyp = getattr(best, "hypothesis", best)
    label = getattr(hyp, "class_id", None)
    if label is None:
        label = getattr(hyp, "id", "")
    return str(label), float(getattr(hyp, "score", math.nan))


def _on_detection2d(out: SinkStream, msg: Message, entity: str) -> None:
    centers: list[tuple[float, float]] = []
    sizes: list[tuple[float, float]] = []
    labels: list[str] = []
    for det in msg.data.detections:
        bbox = det.bbox
        c = bbox.center
        pos = getattr(c, "position", c)
        centers.append((float(pos.x), float(pos.y)))
        sizes.append((float(bbox.size_x), float(bbox.size_y)))
        label, score = _hypothesis(det)
        track = str(getattr(det, "id", "") or "")
        text = " ".join(p for p in (label, f"#{track}" if track else "",
                                    f"{score:.2f}" if math.isfinite(score) else "") if p)
        labels.append(text)
    out.stream.log(
        entity,
        rr.Boxes2D(
            centers=np.asarray(centers, dtype=np.float64).reshape(-1, 2),
            sizes=np.asarray(sizes, dtype=np.float64).reshape(-1, 2),
            labels=labels,
        ),
    )
    out.in_camera(entity, _frame_of(msg.data))


def _on_detection3d(out: SinkStream, msg: Message, entity: str) -> None:
    centers: list[tuple[float, float, float]] = []
    half: list[tuple[float, float, float]] = []
    quats: list[tuple[float, float, float, float]] = []
    labels: list[str] = []
    for det in msg.data.detections:
        bbox = det.bbox
        centers.append(xyz(bbox.center.position))
        sx, sy, sz = xyz(bbox.size)
        half.append((sx / 2.0, sy / 2.0, sz / 2.0))
        quats.append(normalised_quat(xyzw(bbox.center.orientation)))
        label, score = _hypothesis(det)
        labels.append(label if not math.isfinite(score) else f"{label} {score:.2f}".strip())
    out.ensure_frame(entity, _frame_of(msg.data))
    out.stream.log(
        entity,
        rr.Boxes3D(
            centers=np.asarray(centers, dtype=np.float64).reshape(-1, 3),
            half_sizes=np.asarray(half, dtype=np.float64).reshape(-1, 3),
            quaternions=np.asarray(quats, dtype=np.float64).reshape(-1, 4),
            labels=labels,
        ),
    )


def _on_occupancy_grid(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    info = d.info
    width, height = int(info.width), int(info.height)
    out.grid(
        entity,
        frame_id=_frame_of(d),
        grey_bottom_up=_grid_grey_from_occupancy(d.data, width, height),
        resolution_m=float(info.resolution),
        origin_xyz_m=xyz(info.origin.position),
        origin_xyzw=xyzw(info.origin.orientation),
    )


def _on_navsatfix(out: SinkStream, msg: Message, entity: str) -> None:
    d = msg.data
    lat, lon, alt = float(d.latitude), float(d.longitude), float(d.altitude)
    if math.isfinite(lat) and math.isfinite(lon):
        out.stream.log(
            entity, rr.GeoPoints(lat_lon=[[lat, lon]], radii=rr.Radius.ui_points(4.0))
        )
        out.geo_entities.add(entity)
    out.series(
        f"{entity}/altitude_m", ("altitude",), (alt,),
        log_time_ns=msg.log_time_ns, stamp_ns=msg.stamp_ns, frame_index=out.frame_index,
    )


def _on_string(out: SinkStream, msg: Message, entity: str) -> None:
    out.stream.log(entity, rr.TextLog(str(msg.data.data)))


TF_TYPES = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})

MESSAGE_CONVERTERS: Mapping[str, MessageConverter] = {
    "sensor_msgs/msg/LaserScan": _on_laser_scan,
    "sensor_msgs/msg/PointCloud2": _on_point_cloud2,
    "sensor_msgs/msg/Range": _on_range,
    "sensor_msgs/msg/Image": _on_image,
    "sensor_msgs/msg/CompressedImage": _on_compressed_image,
    "sensor_msgs/msg/Imu": _on_imu,
    "nav_msgs/msg/OccupancyGrid": _on_occupancy_grid,
    "tf2_msgs/msg/TFMessage": _on_tf,
    "tf/msg/tfMessage": _on_tf,
    "vision_msgs/msg/Detection2DArray": _on_detection2d,
    "vision_msgs/msg/Detection3DArray": _on_detection3d,
    "std_msgs/msg/String": _on_string,
    "sensor_msgs/msg/NavSatFix": _on_navsatfix,
    **NAV_CONVERTERS,
    **MARKER_CONVERTERS,
}
"""ROS2-style type name → converter ``(stream, message, topic entity)``; a type without one is
shown by :func:`~replay.rerun_sink.generic.show_generic` (numbers as series, text, ROIs as
boxes) or reported as not shown."""
