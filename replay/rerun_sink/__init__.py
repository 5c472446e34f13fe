"""The Rerun sink: the only package of fusion-replay that imports ``rerun``.

:class:`RerunSink` owns one :class:`rerun.RecordingStream` (never the global one) and logs raw
messages, fusion products and metric series into it, to an ``.rrd`` file and/or a live viewer.

Timelines
    ``log_time`` and ``stamp`` are timestamps (integer nanoseconds passed as ``np.datetime64``),
    ``frame`` is a sequence (the replay frame index, set by :meth:`RerunSink.set_frame` or
    :meth:`RerunSink.log_frame`). A raw message is logged at its own ``log_time`` and ``stamp``
    and at the current frame; a product at its ``stamp``, the current frame's log time and its
    ``frame_index``. Rerun's own wall-clock ``log_time`` and ``log_tick`` are switched off (ours
    replaces the former). Times are per thread in Rerun: log from one thread.

Typical use::

    with RerunSink(rrd_path="run.rrd") as sink:
        for frame in frames:
            sink.log_frame(frame)                       # raw messages of the frame
            for entity, product in products:
                sink.log_product(entity, product, frame_index=frame.index,
                                 stamp_ns=frame.stamp_ns)
        sink.log_series("error_m", stamps_ns, errors_m)  # one send_columns call
        sink.send_blueprint()
    verify_rrd("run.rrd")

Several strategies in one recording: ``sink.scoped("strategies/ekf").log_product(...)`` per
strategy, then ``sink.send_blueprint(strategies=["ekf", "rule"])``.

Entity layout (``<topic>`` is the topic without its leading ``/``, each part escaped)
    ``tf/<child_frame>``
        One ``Transform3D`` per TF child frame with named frames
        (``parent_frame=<parent>``, ``child_frame=<child>``): Rerun 0.41 resolves the TF tree
        from these itself. ``/tf_static`` transforms are static. A frame that appears only as a
        parent (a tree root such as ``map`` or ``odom``) is linked by a static identity
        transform at ``tf_roots/<frame>`` to ``tf#/``, the frame of the entity root, so that the
        default 3D view shows every tree on every timeline (the link is cleared when that frame
        later gets a parent).
        Frame names lose a leading ``/`` (as tf2 does).
    ``topics/<topic>``
        The raw message, with ``CoordinateFrame(<header.frame_id>)`` so that the viewer places it
        in its sensor frame (logged again whenever the frame id changes):

        * LaserScan → ``Points3D`` (valid returns, z = 0, in the scan frame);
        * PointCloud2 → ``Points3D`` with colours from ``rgb``/``rgba`` or ``r, g, b`` fields;
        * Range → cone ``Mesh3D`` along +x (cleared while the range is invalid) and the scalar
          ``topics/<topic>/range_m``;
        * Image → ``Image`` (``rgb8 bgr8 rgba8 bgra8 mono8 mono16 8UC1 8UC3``) or ``DepthImage``
          (``16UC1`` in mm, ``32FC1`` in m); CompressedImage → ``EncodedImage`` (jpeg/png);
          images are 2D: they get ``CoordinateFrame(<frame>/image)`` (static) once their frame
          has a pinhole, else none;
        * CameraInfo → a static ``Pinhole`` (K, or P's 3x3; resolution; RDF) at
          ``tf/<frame>/pinhole``, ``parent_frame=<frame>``, ``child_frame=<frame>/image``, from
          the frame's first CameraInfo: the camera's images and Detection2DArray boxes are
          placed in that 2D frame, shown in 3D, and the camera's 2D view projects the clouds;
        * Imu → scalars ``topics/<topic>/angular_velocity_rad_s`` and
          ``topics/<topic>/linear_acceleration_m_s2`` (x, y, z);
        * Odometry and PoseStamped → ``Points3D`` (the position, a trail over time) and an
          ``Arrows3D`` heading in ``header.frame_id``; Odometry adds the twist scalars
          ``topics/<topic>/twist`` (vx, vy, vz, wx, wy, wz);
        * TFMessage → the ``tf/`` tree above (nothing under ``topics/``);
        * Detection2DArray → ``Boxes2D``; Detection3DArray → oriented ``Boxes3D``;
        * OccupancyGrid → ``Image`` (free white, occupied black, unknown grey, north up) and a
          textured plane ``topics/<topic>/plane`` in the grid frame;
        * NavSatFix → ``GeoPoints`` (a map view) and the scalar ``topics/<topic>/altitude_m``;
        * String → ``TextLog``.
    ``<prefix><entity>``
        Products (:meth:`RerunSink.log_product`) and series (:meth:`RerunSink.log_series`).
        ``prefix`` is ``""`` for a single run and ``strategies/<name>/`` when strategies are
        compared in one recording (:meth:`RerunSink.scoped` returns a sink that shares the
        stream). Scan/Points/Pose/Boxes3D/Grid plane carry ``CoordinateFrame(<frame_id>)``;
        RangeReading → cone at ``<entity>`` and scalar ``<entity>/range_m``; Scalars → one
        ``Scalars`` entity per key (``<entity>/<key>``); Text → ``TextLog``.

Scalar series (Imu, Odometry twist, Range, Scalars products) are buffered and written with
``send_columns`` every :data:`SERIES_FLUSH_ROWS` rows (:data:`LIVE_SERIES_FLUSH_ROWS` with a
live viewer) and at :meth:`RerunSink.flush`/``close``;
scans and pose markers likewise every ``batch_rows`` rows (64 for a file, 1 with a live viewer).
Every buffered row keeps its own times, so batching changes nothing in the recording's content.

The parts: :mod:`~replay.rerun_sink.stream` (the recording stream, its timelines, TF frames and
row buffers), :mod:`~replay.rerun_sink.messages` (a converter per ROS message type),
:mod:`~replay.rerun_sink.products` (a converter per product type), :mod:`~replay.rerun_sink.sink`
(:class:`RerunSink`), :mod:`~replay.rerun_sink.blueprints` and :mod:`~replay.rerun_sink.rrd`
(verify and merge ``.rrd`` files).
"""

from __future__ import annotations

from replay.rerun_sink.blueprints import (
    default_blueprint,
    strategy_blueprint,
    strategy_blueprint_rrd,
)
from replay.rerun_sink.messages import MESSAGE_CONVERTERS
from replay.rerun_sink.products import PRODUCT_CONVERTERS
from replay.rerun_sink.rrd import merge_rrds, verify_rrd
from replay.rerun_sink.sink import RerunSink
from replay.rerun_sink.stream import (
    LIVE_SERIES_FLUSH_ROWS,
    SERIES_FLUSH_ROWS,
    TIMELINE_FRAME,
    TIMELINE_LOG_TIME,
    TIMELINE_STAMP,
    RerunSinkError,
    frame_entity,
    topic_entity,
)

__all__ = [
    "LIVE_SERIES_FLUSH_ROWS",
    "MESSAGE_CONVERTERS",
    "PRODUCT_CONVERTERS",
    "SERIES_FLUSH_ROWS",
    "TIMELINE_FRAME",
    "TIMELINE_LOG_TIME",
    "TIMELINE_STAMP",
    "RerunSink",
    "RerunSinkError",
    "default_blueprint",
    "frame_entity",
    "merge_rrds",
    "strategy_blueprint",
    "strategy_blueprint_rrd",
    "topic_entity",
    "verify_rrd",
]
