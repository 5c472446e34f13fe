"""A hand-built two-frame driving recording (the topics of ``docs/driving.md``) whose scores are
simple arithmetic, for the ``distance``, ``detection`` (difficulty) and ``evidence`` kinds.

Frames at 1.0 s and 1.1 s. The camera sits 2 m ahead of the LiDAR (``/tf_static``; rotation
left out: only its origin matters for distances). Ground truth in ``lidar``:

* ``a`` Car, centre (12, 0, 0), 4 × 2 × 1.5 m, yaw 0: nearest point (10, 0, 0) → 8 m from the
  camera, centre 10 m; image box [100, 100, 200, 200]; fully visible. In both frames.
* ``b`` Pedestrian, centre (2, 20, 0), 1 × 1 × 2 m: nearest (2, 19.5, 0) → 19.5 m, centre 20 m;
  image box [400, 100, 450, 200]; occlusion 2 (ignored by ``moderate``). Frame 1 only.
* ``c`` Cyclist, centre (32, 0, 0), 1 m cube: 29.5 m / 30 m; image box [600, 100, 605, 110]
  (10 px: ignored by ``moderate``). Frame 1 only.

Camera detections (frame 1 only; class scores Car, Pedestrian, Cyclist; range = the hypothesis
pose's norm): on ``a`` (same box) Car 0.8 / 0.1 / 0.05 at 9 m; on ``b`` (same box) Car 0.6 /
0.3 / 0.05 at 19 m; on ``c`` (same box) Car 0.5 / 0.2 / 0.2, no range.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

CLASSES = ("Car", "Pedestrian", "Cyclist")
STAMPS = (1_000_000_000, 1_100_000_000)


def write_scene(path: Path, *, shift_ns: int = 0) -> Path:
    """The scene; ``shift_ns`` moves every stamp (a second recording with other bytes)."""
    from replay.convert import driving_topics as dt
    from replay.sources.writer import McapWriter

    with McapWriter(path, profile="ros2", overwrite=True) as out:
        store = out.typestore
        dt.register_driving_types(store)
        for topic in (dt.TF_STATIC, dt.GT_2D, dt.GT_3D, dt.GT_OBJECTS, dt.CAMERA_DETECTIONS):
            out.add_topic(topic, dt.TOPICS[topic], latched=topic == dt.TF_STATIC)
        out.write_raw(dt.TF_STATIC, STAMPS[0] + shift_ns, store.serialize_cdr(dt.tf_message(
            store, STAMPS[0] + shift_ns, [(dt.LIDAR_FRAME, dt.CAMERA_FRAME, (2.0, 0.0, 0.0),
                                (0.0, 0.0, 0.0, 1.0))]), dt.TOPICS[dt.TF_STATIC]))
        ids = ("a", "b", "c")
        names = ("Car", "Pedestrian", "Cyclist")
        centres = np.array([[12.0, 0, 0], [2.0, 20.0, 0], [32.0, 0, 0]])
        sizes = np.array([[4.0, 2.0, 1.5], [1.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
        xyxy = np.array([[100.0, 100, 200, 200], [400, 100, 450, 200], [600, 100, 605, 110]])
        one_hot = np.eye(3)
        for k, stamp in enumerate(t + shift_ns for t in STAMPS):
            rows = [0, 1, 2] if k == 0 else [0]
            out.write_raw(dt.GT_3D, stamp, dt.encode_boxes_3d(stamp, dt.LIDAR_FRAME, dt.BoxSet3D(
                centres_m=centres[rows], sizes_lwh_m=sizes[rows],
                quats_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (len(rows), 1)),
                scores=one_hot[rows], class_names=CLASSES, ids=tuple(ids[i] for i in rows))))
            out.write_raw(dt.GT_2D, stamp, dt.encode_boxes_2d(stamp, dt.CAMERA_FRAME, dt.BoxSet2D(
                xyxy_px=xyxy[rows], scores=one_hot[rows], class_names=CLASSES,
                ids=tuple(ids[i] for i in rows))))
            out.write_raw(dt.GT_OBJECTS, stamp, dt.encode_objects(stamp, dt.CAMERA_FRAME,
                          dt.ObjectStates(ids=tuple(ids[i] for i in rows),
                                          class_names=tuple(names[i] for i in rows),
                                          truncation=np.zeros(len(rows)),
                                          occlusion=np.array([0, 2, 0])[rows],
                                          visibility=np.array([1.0, 0.3, 1.0])[rows],
                                          lidar_points=np.full(len(rows), 50),
                                          in_image=np.ones(len(rows), dtype=bool))))
            scores = np.array([[0.8, 0.1, 0.05], [0.6, 0.3, 0.05], [0.5, 0.2, 0.2]])
            ranges = np.array([[0.0, 0.0, 9.0], [0.0, 0.0, 19.0], [0.0, 0.0, 0.0]])
            n = 3 if k == 0 else 0
            out.write_raw(dt.CAMERA_DETECTIONS, stamp, dt.encode_boxes_2d(
                stamp, dt.CAMERA_FRAME, dt.BoxSet2D(xyxy_px=xyxy[:n], scores=scores[:n],
                                                    class_names=CLASSES,
                                                    centres_in_camera_m=ranges[:n])))
    return path
