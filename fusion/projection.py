"""LiDAR points into the camera image: the camera model of a CameraInfo and ``project_points``.

:class:`CameraModel` is built from a ``sensor_msgs/CameraInfo``. With a projection matrix ``P``
(``model = "auto"`` when ``P`` is set, or ``"p"``) a point in the camera's (rectified) frame
projects as ``[u w, v w, w] = P [X, Y, Z, 1]`` — KITTI's ``P2`` has a fourth column (the cam2
offset), which is why ``P`` is used and not ``K`` alone. Without one (or ``model = "kd"``) the
pinhole ``K`` with the plumb-bob distortion ``D = (k1, k2, p1, p2[, k3])`` (OpenCV's model;
``rational_polynomial`` with ``k4..k6`` too) maps the normalised coordinates ``x = X / Z``,
``y = Y / Z``. Distortion polynomials fold back far from the image centre, so points beyond the
radius where the radial map stops increasing are dropped rather than wrapped into the picture.

``project_points`` moves a ``PointCloud2`` into the camera frame through the TF tree (the
frames are the cloud's and the CameraInfo's ``header.frame_id``), drops points closer than
``min_depth_m`` (behind the camera) and outside the image, and outputs
:class:`~replay.products.ImagePoints` (pixel, depth, row in the cloud), optionally with the
camera image for the Rerun view (points on the image coloured by depth).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fusion.depth import rotation_matrix
from fusion.errors import FusionError, ModuleConfigError
from replay.errors import TransformError
from replay.module import ModuleFrame
from replay.products import ImagePoints, Points, Product
from replay.sources.view_types import POINTFIELD_DTYPES

__all__ = [
    "CAMERA_MODELS",
    "CameraModel",
    "ProjectPointsModule",
    "ProjectPointsParams",
    "camera_model_of",
    "cloud_columns",
    "cloud_xyz",
    "image_for_display",
    "points_of",
    "sensor_to_camera",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]

CAMERA_MODELS = ("auto", "p", "kd")


def _field(msg: Any, name: str) -> Any:
    """A CameraInfo field by its ROS2 (``k``) or ROS1 (``K``) name."""
    value = getattr(msg, name, None)
    return value if value is not None else getattr(msg, name.upper(), None)


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraModel:
    """A camera: image size, and either ``P`` (3×4) or ``K`` (3×3) with distortion ``D``."""

    frame_id: str
    width_px: int
    height_px: int
    k: F64
    d: F64
    p: F64 | None
    """Used when set (the image is rectified); ``None``: ``K`` and ``D``."""
    max_r2: float | None = None
    """Largest squared normalised radius where the distortion map still increases (computed
    from ``d`` when not given)."""

    def __post_init__(self) -> None:
        if self.max_r2 is None:
            object.__setattr__(self, "max_r2", math.inf if self.p is not None else _max_r2(self.d))

    @property
    def fx(self) -> float:
        return float(self.p[0, 0] if self.p is not None else self.k[0, 0])

    @property
    def fy(self) -> float:
        return float(self.p[1, 1] if self.p is not None else self.k[1, 1])

    def project(self, points_in_camera: npt.ArrayLike, *, min_depth_m: float = 0.1,
                ) -> tuple[F32, F32, B]:
        """Pixels ``(N, 2)``, depths ``(N,)`` and a mask of the points in front of the camera
        (depth ≥ ``min_depth_m``) that fall inside the image."""
        c = np.asarray(points_in_camera, dtype=np.float32).reshape(-1, 3)
        return self.project_columns(c[:, 0], c[:, 1], c[:, 2], min_depth_m=min_depth_m)

    def project_columns(self, x: F32, y: F32, z: F32, *, min_depth_m: float = 0.1,
                        ) -> tuple[F32, F32, B]:
        """:meth:`project` on coordinate columns (elementwise arithmetic: a ``(N, 3) @ (3, 3)``
        matmul is several times slower in numpy)."""
        with np.errstate(invalid="ignore"):
            front = z >= min_depth_m
        uv = np.full((z.shape[0], 2), np.nan, dtype=np.float32)
        idx = np.flatnonzero(front)
        if idx.size:
            u, v = self._project_front(x[idx], y[idx], z[idx])
            uv[idx, 0], uv[idx, 1] = u, v
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            inside = front & (u >= 0) & (u < self.width_px) & (v >= 0) & (v < self.height_px)
        return uv, np.asarray(z, dtype=np.float32), inside

    def _project_front(self, x: F32, y: F32, z: F32) -> tuple[F32, F32]:
        # Python floats (weak scalars) keep float32 arrays float32 (NEP 50)
        if self.p is not None:
            p = self.p.tolist()
            w = p[2][0] * x + p[2][1] * y + p[2][2] * z + p[2][3]
            u = (p[0][0] * x + p[0][1] * y + p[0][2] * z + p[0][3]) / w
            v = (p[1][0] * x + p[1][1] * y + p[1][2] * z + p[1][3]) / w
            return u.astype(np.float32, copy=False), v.astype(np.float32, copy=False)
        xn, yn = x / z, y / z
        xd, yd, ok = self._distort(xn, yn)
        k = self.k.tolist()
        u = (k[0][0] * xd + k[0][1] * yd + k[0][2]).astype(np.float32)
        v = (k[1][1] * yd + k[1][2]).astype(np.float32)
        u[~ok] = np.nan
        v[~ok] = np.nan
        return u, v

    def _distort(self, x: Any, y: Any) -> tuple[Any, Any, B]:
        d = np.zeros(8)
        d[: min(8, self.d.size)] = self.d[:8]
        k1, k2, p1, p2, k3, k4, k5, k6 = d.tolist()
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy = x * y
        xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy
        limit = self.max_r2 if self.max_r2 is not None else math.inf
        return xd, yd, np.asarray(r2 <= limit)

    def back_project(self, uv_px: npt.ArrayLike, depth_m: npt.ArrayLike) -> F64:
        """The 3D points ``(N, 3)`` in the camera frame at ``depth_m`` along the pixels' rays."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        z = np.asarray(depth_m, dtype=np.float64).reshape(-1)
        if self.p is not None:
            p = self.p
            w = z + p[2, 3]
            y = (uv[:, 1] * w - p[1, 2] * z - p[1, 3]) / p[1, 1]
            x = (uv[:, 0] * w - p[0, 1] * y - p[0, 2] * z - p[0, 3]) / p[0, 0]
            return np.stack([x, y, z], axis=1)
        k = self.k
        yd = (uv[:, 1] - k[1, 2]) / k[1, 1]
        xd = (uv[:, 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        xn, yn = xd.copy(), yd.copy()
        for _ in range(20):  # fixed-point undistortion (OpenCV's cvUndistortPoints iteration)
            dx, dy, _ok = self._distort(xn, yn)
            xn, yn = xn + (xd - dx), yn + (yd - dy)
        return np.stack([xn * z, yn * z, z], axis=1)


def _max_r2(d: F64) -> float:
    """Squared radius where ``r · radial(r²)`` stops increasing (∞ when it never does)."""
    if not np.any(d[:2]) and (d.size < 5 or not np.any(d[4:])):
        return math.inf
    r = np.linspace(1e-3, 4.0, 4000)
    c = np.zeros(8)
    c[: min(8, d.size)] = d[:8]
    r2 = r * r
    radial = ((1 + r2 * (c[0] + r2 * (c[1] + r2 * c[4])))
              / (1 + r2 * (c[5] + r2 * (c[6] + r2 * c[7]))))
    rd = r * radial
    falling = np.flatnonzero(np.diff(rd) <= 0)
    return float(r2[falling[0]]) if falling.size else math.inf


def camera_model_of(info: Any, *, model: str = "auto", source: str = "camera_info") -> CameraModel:
    """The :class:`CameraModel` of a CameraInfo message (``info.data`` or the data itself).

    Raises :class:`FusionError` naming ``source`` for a zero or non-finite focal length, an
    empty image size or an unknown distortion model.
    """
    if model not in CAMERA_MODELS:
        raise FusionError(f"{source}: camera model must be one of {CAMERA_MODELS}, got {model!r}")
    msg = getattr(info, "data", info)
    topic = getattr(info, "topic", "")
    where = f"{source} ({topic})" if topic else source
    try:
        k = np.asarray(_field(msg, "k"), dtype=np.float64).reshape(3, 3)
        raw_p = _field(msg, "p")
        p = np.asarray(raw_p, dtype=np.float64).reshape(3, 4) if raw_p is not None else None
        d = np.asarray(_field(msg, "d") if _field(msg, "d") is not None else [], dtype=np.float64)
        width, height = int(msg.width), int(msg.height)
    except (AttributeError, TypeError, ValueError) as err:
        raise FusionError(f"{where}: not a CameraInfo ({err})") from err
    use_p = p is not None and bool(np.any(p)) and model != "kd"
    if model == "p" and not use_p:
        raise FusionError(f"{where}: camera model 'p' asked for but the CameraInfo has no P")
    if use_p and p is not None:
        fx, fy = p[0, 0], p[1, 1]
    else:
        fx, fy = k[0, 0], k[1, 1]
    if not (math.isfinite(fx) and math.isfinite(fy)) or fx == 0.0 or fy == 0.0:
        which = "P" if use_p else "K"
        raise FusionError(f"{where}: zero or invalid focal length in {which} (fx={fx}, fy={fy})")
    if width <= 0 or height <= 0:
        raise FusionError(f"{where}: image size {width}x{height} is empty")
    dist = str(getattr(msg, "distortion_model", "") or "")
    if not use_p and np.any(d) and dist not in ("plumb_bob", "rational_polynomial", ""):
        raise FusionError(f"{where}: distortion model {dist!r} is not supported (plumb_bob, "
                          "rational_polynomial)")
    frame_id = str(getattr(getattr(msg, "header", None), "frame_id", "") or "")
    return CameraModel(frame_id=frame_id.lstrip("/"), width_px=width, height_px=height, k=k,
                       d=d, p=p if use_p else None)


def cloud_columns(value: Any, *, source: str = "points") -> tuple[F32, F32, F32, str]:
    """The x, y, z columns ``(N,)`` (views of the message bytes where the layout allows;
    non-finite points kept) and the frame of a PointCloud2 message or a Points product."""
    if isinstance(value, Points):
        pts = np.asarray(value.points, dtype=np.float32).reshape(-1, 3)
        return pts[:, 0], pts[:, 1], pts[:, 2], value.frame_id
    cloud = getattr(value, "data", value)
    topic = getattr(value, "topic", "")
    where = f"{source} ({topic})" if topic else source
    fields = getattr(cloud, "fields", None)
    if fields is None:
        raise FusionError(f"{where}: expected a PointCloud2 or Points, got {type(cloud).__name__}")
    by_name = {str(f.name): f for f in fields}
    missing = [k for k in ("x", "y", "z") if k not in by_name]
    if missing:
        raise FusionError(f"{where}: the point cloud has no {'/'.join(missing)} field "
                          f"(fields: {', '.join(sorted(by_name)) or 'none'})")
    order = ">" if bool(cloud.is_bigendian) else "<"
    formats = []
    for key in "xyz":
        code = POINTFIELD_DTYPES.get(int(by_name[key].datatype))
        if code is None:
            raise FusionError(f"{where}: field {key!r} has unknown datatype "
                              f"{by_name[key].datatype}")
        formats.append(order + code)
    n = int(cloud.width) * int(cloud.height)
    step = int(cloud.point_step)
    dtype = np.dtype({"names": list("xyz"), "formats": formats,
                      "offsets": [int(by_name[k].offset) for k in "xyz"], "itemsize": step})
    data = np.frombuffer(cloud.data, dtype=np.uint8)
    if data.size < n * step:
        raise FusionError(f"{where}: the point cloud holds {data.size} bytes, needs {n * step}")
    rows = int(cloud.row_step)
    if int(cloud.height) > 1 and rows != int(cloud.width) * step:
        pts = np.concatenate([np.frombuffer(data, dtype=dtype, count=int(cloud.width),
                                            offset=r * rows) for r in range(int(cloud.height))])
    else:
        pts = np.frombuffer(data, dtype=dtype, count=n)
    rec: Any = pts
    cols = [rec[k] if rec[k].dtype == np.float32 else rec[k].astype(np.float32) for k in "xyz"]
    frame_id = str(getattr(getattr(cloud, "header", None), "frame_id", "") or "")
    return cols[0], cols[1], cols[2], frame_id.lstrip("/")


def cloud_xyz(value: Any, *, source: str = "points") -> tuple[F32, str]:
    """``(N, 3) float32`` coordinates (non-finite rows kept) and the frame of a PointCloud2
    message or a :class:`~replay.products.Points` product."""
    x, y, z, frame_id = cloud_columns(value, source=source)
    return np.stack([x, y, z], axis=1), frame_id


def points_of(value: Any, *, source: str = "points") -> F32:
    """The finite points ``(N, 3) float32`` of a PointCloud2 or Points."""
    xyz, _ = cloud_xyz(value, source=source)
    return xyz[np.isfinite(xyz).all(axis=1)]


def sensor_to_camera(frame: ModuleFrame, *, source_frame: str, camera_frame: str,
                     stamp_ns: int, module: str) -> tuple[F64, F64]:
    """Rotation ``(3, 3)`` and translation ``(3,)`` taking ``source_frame`` points into
    ``camera_frame`` through the frame's TF tree (identity when the frames are the same)."""
    if source_frame == camera_frame or not camera_frame:
        return np.eye(3), np.zeros(3)
    if frame.tf is None:
        raise FusionError(f"{module}: no TF tree to move {source_frame!r} points into the "
                          f"camera frame {camera_frame!r}")
    try:
        pose = frame.tf.lookup_pose(camera_frame, source_frame, stamp_ns)
    except TransformError as err:
        raise FusionError(f"{module}: no transform from the points' frame {source_frame!r} to "
                          f"the camera frame {camera_frame!r}: {err}") from err
    return rotation_matrix(pose.rotation_xyzw), np.asarray(pose.translation_m, dtype=np.float64)


def image_for_display(value: Any) -> tuple[npt.NDArray[np.uint8] | None, str]:
    """A camera image (CompressedImage or Image message) as ``(bytes or pixels, format)``
    without decoding; ``(None, "")`` for anything else."""
    data = getattr(value, "data", None)
    if data is None:
        return None, ""
    fmt = getattr(data, "format", None)
    if fmt is not None:  # CompressedImage
        low = str(fmt).lower()
        kind = "jpeg" if ("jpeg" in low or "jpg" in low) else "png" if "png" in low else ""
        return (np.frombuffer(data.data, dtype=np.uint8), kind) if kind else (None, "")
    encoding = str(getattr(data, "encoding", "")).lower()
    if encoding not in ("rgb8", "bgr8", "mono8"):
        return None, ""
    array = getattr(data, "array", None)
    if callable(array):
        return np.asarray(array(), dtype=np.uint8), encoding
    ch = 1 if encoding == "mono8" else 3
    h, w, step = int(data.height), int(data.width), int(data.step)
    rows = np.frombuffer(data.data, dtype=np.uint8).reshape(h, step)[:, : w * ch]
    return rows.reshape(h, w, ch) if ch > 1 else rows, encoding


@dataclass(frozen=True, slots=True, kw_only=True)
class ProjectPointsParams:
    """``model``: ``auto`` (``P`` when the CameraInfo has one, else ``K`` + ``D``), ``p`` or
    ``kd``; points nearer than ``min_depth_m`` or farther than ``max_depth_m`` are dropped;
    ``with_image`` carries the camera image (input ``image``) for the Rerun view."""

    model: str = "auto"
    min_depth_m: float = 0.1
    max_depth_m: float = math.inf
    with_image: bool = True

    def __post_init__(self) -> None:
        if self.model not in CAMERA_MODELS:
            raise ModuleConfigError("project_points", "model",
                                    f"{self.model!r} is not one of {', '.join(CAMERA_MODELS)}")
        if not self.min_depth_m > 0 or not self.max_depth_m > self.min_depth_m:
            raise ModuleConfigError("project_points", "min_depth_m",
                                    "needs 0 < min_depth_m < max_depth_m")


class ProjectPointsModule:
    """Inputs ``points`` (PointCloud2 or Points), ``camera_info`` (CameraInfo), optional
    ``image``; output ``points`` (:class:`~replay.products.ImagePoints` in the camera frame)."""

    name: ClassVar[str] = "project_points"
    inputs: ClassVar[tuple[str, ...]] = ("points", "camera_info", "image")
    optional_inputs: ClassVar[tuple[str, ...]] = ("image",)
    outputs: ClassVar[tuple[str, ...]] = ("points",)
    Params = ProjectPointsParams

    def __init__(self, params: ProjectPointsParams | None = None) -> None:
        self.params = params or ProjectPointsParams()

    def reset(self) -> None:
        """Stateless."""

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        cloud, info = frame.get("points"), frame.get("camera_info")
        if cloud is None or info is None:
            return {}
        p = self.params
        camera = camera_model_of(info, model=p.model, source=f"{self.name}: camera_info")
        x, y, z, source_frame = cloud_columns(cloud, source=f"{self.name}: points")
        stamp_ns = int(getattr(cloud, "stamp_ns", frame.stamp_ns))
        rot, trans = sensor_to_camera(frame, source_frame=source_frame,
                                      camera_frame=camera.frame_id, stamp_ns=stamp_ns,
                                      module=self.name)
        r, t = rot.tolist(), trans.tolist()
        # contiguous columns: arithmetic on strided views of the message is ~4x slower
        x, y, z = (np.ascontiguousarray(c) for c in (x, y, z))
        # depth first: only the points in front of the camera are transformed and projected
        zc = r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2]
        with np.errstate(invalid="ignore"):
            front = np.flatnonzero((zc >= p.min_depth_m) & (zc <= p.max_depth_m))
        xf, yf, zf = x[front], y[front], z[front]
        xc = r[0][0] * xf + r[0][1] * yf + r[0][2] * zf + t[0]
        yc = r[1][0] * xf + r[1][1] * yf + r[1][2] * zf + t[1]
        uv, depth, inside = camera.project_columns(xc, yc, zc[front], min_depth_m=p.min_depth_m)
        keep = front[inside]
        uv, depth = uv[inside], depth[inside]
        image, fmt = image_for_display(frame.get("image")) if p.with_image else (None, "")
        return {"points": ImagePoints(
            stamp_ns=stamp_ns, frame_id=camera.frame_id, source_frame_id=source_frame,
            width_px=camera.width_px, height_px=camera.height_px,
            uv_px=uv, depth_m=depth,
            indices=keep.astype(np.int64), image=image, image_format=fmt,
        )}
