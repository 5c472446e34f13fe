"""Products written back as topics of a new MCAP recording (ROS2 CDR, vision_msgs 4.x).

:class:`ProductWriter` turns :class:`~replay.products.Tracks`, ``Boxes2D`` and ``Boxes3D``
into ``vision_msgs/msg/Detection2DArray`` / ``Detection3DArray`` messages — ``id`` the track id,
one hypothesis (class, score) per box, stamped with the product's stamp — so a replay's tracks
can be scored, viewed or replayed by any tool that reads the driving topics::

    with Runner(config) as runner, ProductWriter("tracks.mcap",
                                                 {"sort.tracks": "/tracks/sort"}) as out:
        runner.run(on_frame=out.on_frame)

The file is written as ``tracks.mcap.partial`` and renamed when it is closed without error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from replay.errors import ReplayError
from replay.products import Boxes2D, Boxes3D, Tracks

__all__ = ["ProductWriter", "detection_array"]


def _header(store: Any, stamp_ns: int, frame_id: str) -> Any:
    t = store.types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


def _hypothesis(store: Any, label: str, score: float) -> Any:
    t = store.types
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](
                                           x=0.0, y=0.0, z=0.0, w=1.0))
    return t["vision_msgs/msg/ObjectHypothesisWithPose"](
        hypothesis=t["vision_msgs/msg/ObjectHypothesis"](
            class_id=label, score=float(score) if math.isfinite(score) else 0.0),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)))


def detection_array(store: Any, product: Tracks | Boxes2D | Boxes3D) -> tuple[str, Any]:
    """``(msgtype, message)`` of a box or track product."""
    boxes = product.boxes if isinstance(product, Tracks) else product
    t = store.types
    header = _header(store, boxes.stamp_ns, boxes.frame_id)
    n = boxes.ids.shape[0] if boxes.ids.size else (
        boxes.xyxy.shape[0] if isinstance(boxes, Boxes2D) else boxes.centers_m.shape[0])
    ids = [str(int(i)) for i in boxes.ids] if boxes.ids.size == n else [""] * n
    labels = list(boxes.labels) if len(boxes.labels) == n else [""] * n
    scores = boxes.scores if boxes.scores.size == n else np.full(n, math.nan)
    dets = []
    if isinstance(boxes, Boxes2D):
        for i, (x1, y1, x2, y2) in enumerate(np.asarray(boxes.xyxy, np.float64).reshape(-1, 4)):
            centre = t["vision_msgs/msg/Pose2D"](
                position=t["vision_msgs/msg/Point2D"](x=(x1 + x2) / 2, y=(y1 + y2) / 2),
                theta=0.0)
            bbox = t["vision_msgs/msg/BoundingBox2D"](center=centre, size_x=x2 - x1,
                                                      size_y=y2 - y1)
            dets.append(t["vision_msgs/msg/Detection2D"](
                header=header, results=[_hypothesis(store, labels[i], float(scores[i]))],
                bbox=bbox, id=ids[i]))
        return "vision_msgs/msg/Detection2DArray", t["vision_msgs/msg/Detection2DArray"](
            header=header, detections=dets)
    for i in range(n):
        x, y, z = (float(v) for v in boxes.centers_m[i])
        yaw = float(boxes.yaw_rad[i])
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                         w=math.cos(yaw / 2)))
        sx, sy, sz = (float(v) for v in boxes.sizes_m[i])
        bbox = t["vision_msgs/msg/BoundingBox3D"](
            center=pose, size=t["geometry_msgs/msg/Vector3"](x=sx, y=sy, z=sz))
        dets.append(t["vision_msgs/msg/Detection3D"](
            header=header, results=[_hypothesis(store, labels[i], float(scores[i]))],
            bbox=bbox, id=ids[i]))
    return "vision_msgs/msg/Detection3DArray", t["vision_msgs/msg/Detection3DArray"](
        header=header, detections=dets)


class ProductWriter:
    """Writes chosen products of each frame to a new MCAP, one topic per product key
    (``<module>.<output>`` → topic)."""

    def __init__(self, path: str | Path, topics: Mapping[str, str], *,
                 overwrite: bool = False) -> None:
        from replay.sources.writer import McapWriter

        if not topics:
            raise ReplayError(f"{path}: no products chosen to write")
        self.topics = dict(topics)
        self._writer = McapWriter(Path(path), profile="ros2", overwrite=overwrite)
        self._added: set[str] = set()
        self.messages = 0

    def write(self, key: str, product: Any) -> None:
        """Write one product (a ``Tracks``, ``Boxes2D`` or ``Boxes3D``) under ``key``'s topic."""
        topic = self.topics.get(key)
        if topic is None:
            return
        if not isinstance(product, Tracks | Boxes2D | Boxes3D):
            raise ReplayError(f"{key}: cannot write a {type(product).__name__} as a topic "
                              "(Tracks, Boxes2D or Boxes3D)")
        msgtype, msg = detection_array(self._writer.typestore, product)
        if topic not in self._added:
            self._writer.add_topic(topic, msgtype)
            self._added.add(topic)
        stamp = product.boxes.stamp_ns if isinstance(product, Tracks) else product.stamp_ns
        self._writer.write(topic, stamp, msg)
        self.messages += 1

    def on_frame(self, result: Any) -> None:
        """For ``Runner.run(on_frame=...)``: write the frame's chosen products."""
        for key, product in result.products.items():
            if key in self.topics:
                self.write(key, product)

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> ProductWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._writer.__exit__(exc_type, exc, tb)
