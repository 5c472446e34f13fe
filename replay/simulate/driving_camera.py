"""The driving simulator's camera: a KITTI-like rectified pinhole camera, the projection of boxes
into it (ground-truth image boxes, truncation, visibility through an object-id buffer), and a
simply shaded rendered image.

Camera: 1242 × 375 px, f = 721.54 px, principal point (609.56, 172.85) (KITTI's P2 intrinsics),
no distortion, 0.27 m ahead of and 0.08 m below the LiDAR (KITTI's camera 2 against its
Velodyne), optical axis along the road. ``P = [K | 0]``.

Image boxes: the tight box around the projection of a 3D box's 8 corners (the part in front of
a 0.3 m near plane), clipped to the image. Truncation = share of that silhouette outside the
image (KITTI's field). Visibility = visible share of the silhouette's in-image part, from an
object-id buffer at half resolution in which every actor and structure is painted far to near
(painter's order by distance): occlusion by buildings, trees, parked cars and other actors.

Rendering (painter's algorithm, shaded faces): sky and asphalt, sidewalks, lane markings and
zebra stripes, buildings, trees, lamps, cars (body + cabin), pedestrians (legs, torso, head),
cyclists (bike + rider). Day: sun from the south-west, Gaussian pixel noise σ = 2. Night:
ambient 6 %, the ego's headlights (falling off with distance), cars' head and tail lights,
σ = 8 noise. Encoded as JPEG (quality 85).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "CAMERA",
    "CameraModel",
    "Parts",
    "Silhouettes",
    "paint_order",
    "render",
    "silhouettes",
    "visibility",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]

Z_NEAR_M = 0.3
ID_SCALE = 0.5
EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4],
                  [1, 5], [2, 6], [3, 7]])
FACES = np.array([[1, 3, 7, 5], [0, 4, 6, 2], [2, 6, 7, 3], [0, 1, 5, 4], [4, 5, 7, 6],
                  [0, 2, 3, 1]])
FACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                        dtype=np.float64)
OPTICAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Rows: the optical axes (x right, y down, z forward) in the body frame."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraModel:
    width: int = 1242
    height: int = 375
    fx: float = 721.5377
    fy: float = 721.5377
    cx: float = 609.5593
    cy: float = 172.854
    mount_in_base_m: tuple[float, float, float] = (0.27, 0.0, 1.65)

    @property
    def p(self) -> F64:
        return np.array([[self.fx, 0.0, self.cx, 0.0], [0.0, self.fy, self.cy, 0.0],
                         [0.0, 0.0, 1.0, 0.0]])

    def from_odom(self, pts: F64, ego_xy: F64, ego_yaw: float) -> F64:
        """Points ``(..., 3)`` in ``odom`` → the camera's optical frame."""
        c, s = math.cos(ego_yaw), math.sin(ego_yaw)
        dx, dy = pts[..., 0] - ego_xy[0], pts[..., 1] - ego_xy[1]
        base = np.stack([c * dx + s * dy - self.mount_in_base_m[0],
                         -s * dx + c * dy - self.mount_in_base_m[1],
                         pts[..., 2] - self.mount_in_base_m[2]], axis=-1)
        out: F64 = base @ OPTICAL.T
        return out

    def project(self, pts_cam: F64) -> F64:
        z = pts_cam[..., 2]
        return np.stack([self.fx * pts_cam[..., 0] / z + self.cx,
                         self.fy * pts_cam[..., 1] / z + self.cy], axis=-1)


CAMERA = CameraModel()


@dataclass(frozen=True, slots=True, kw_only=True)
class Silhouettes:
    """Per box: the clipped image box ``(B, 4)`` (NaN when not in the image), truncation,
    in-image, and the projected points of each box in the image (their convex hull, made on
    demand by :meth:`hull`, is the box's silhouette)."""

    xyxy: F64
    truncation: F64
    in_image: npt.NDArray[np.bool_]
    points: dict[int, F64]
    hulls: dict[int, F32]

    def hull(self, i: int) -> F32 | None:
        """The silhouette polygon of box ``i`` in pixels (None when not in the image)."""
        import cv2

        found = self.hulls.get(i)
        if found is None and i in self.points:
            found = np.asarray(cv2.convexHull(self.points[i].astype(np.float32)),
                               dtype=np.float32).reshape(-1, 2)
            self.hulls[i] = found
        return found


def _front_points(corners: F64) -> F64:
    """``(B, 20, 3)``: each box's corners in front of the near plane and its edges' crossings
    of that plane; the other rows NaN."""
    z = corners[:, :, 2]
    kept = np.where((z >= Z_NEAR_M)[:, :, None], corners, np.nan)
    a, b = corners[:, EDGES[:, 0]], corners[:, EDGES[:, 1]]
    za, zb = a[:, :, 2], b[:, :, 2]
    cross = (za - Z_NEAR_M) * (zb - Z_NEAR_M) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((Z_NEAR_M - za) / (zb - za))[:, :, None]
    crossing = np.where(cross[:, :, None], a + t * (b - a), np.nan)
    out: F64 = np.concatenate([kept, crossing], axis=1)
    return out


def silhouettes(cam: CameraModel, corners_cam: F64) -> Silhouettes:
    """Project ``(B, 8, 3)`` box corners (camera frame)."""
    import cv2

    n = corners_cam.shape[0]
    xyxy = np.full((n, 4), np.nan)
    trunc = np.ones(n)
    z = corners_cam[:, :, 2]
    all_front = np.all(z >= Z_NEAR_M, axis=1)
    uv_all = cam.project(np.where(all_front[:, None, None], corners_cam, 1.0))
    lo, hi = uv_all.min(axis=1), uv_all.max(axis=1)
    partial = np.flatnonzero(~all_front & np.any(z >= Z_NEAR_M, axis=1))
    uv_part = np.zeros((0, 20, 2))
    if partial.size:
        with np.errstate(invalid="ignore", divide="ignore"):
            uv_part = cam.project(_front_points(corners_cam[partial]))
        lo[partial] = np.nanmin(uv_part, axis=1)
        hi[partial] = np.nanmax(uv_part, axis=1)
    some = all_front.copy()
    some[partial] = True
    inside = some & (hi[:, 0] > 0) & (hi[:, 1] > 0) & (lo[:, 0] < cam.width) & (
        lo[:, 1] < cam.height)
    uv_of: dict[int, F64] = {int(i): uv_all[i] for i in np.flatnonzero(inside & all_front)}
    for j, i in enumerate(partial.tolist()):
        if inside[i]:
            uv = uv_part[j]
            uv_of[i] = uv[~np.isnan(uv[:, 0])]
    cropped = inside & ((lo[:, 0] < 0) | (lo[:, 1] < 0) | (hi[:, 0] > cam.width)
                        | (hi[:, 1] > cam.height))
    trunc[inside & ~cropped] = 0.0
    sil = Silhouettes(xyxy=xyxy, truncation=trunc, in_image=inside, points=uv_of, hulls={})
    image = np.array([[0, 0], [cam.width, 0], [cam.width, cam.height], [0, cam.height]],
                     dtype=np.float32)
    for b in np.flatnonzero(cropped).tolist():
        hull = sil.hull(b)
        if hull is None:
            continue
        area = float(cv2.contourArea(hull))
        shared, _ = cv2.intersectConvexConvex(hull, image)
        trunc[b] = float(np.clip(1.0 - shared / area, 0.0, 1.0)) if area > 0 else 1.0
    xyxy[inside, 0] = np.maximum(lo[inside, 0], 0.0)
    xyxy[inside, 1] = np.maximum(lo[inside, 1], 0.0)
    xyxy[inside, 2] = np.minimum(hi[inside, 0], cam.width)
    xyxy[inside, 3] = np.minimum(hi[inside, 1], cam.height)
    return sil


def paint_order(kind: I64, centres: F64, sizes: F64, camera_xy: F64) -> I64:
    """Indices far to near for painting boxes (``kind`` -1 for actors, else the structure
    kind): sidewalk slabs first, then buildings together with whatever stands beyond the
    building lines (cross streets), ordered by their nearest point, then everything else
    (actors, trees, lamps) by centre distance. Plain centre order would paint a long building
    over the people on the sidewalk in front of it."""
    from replay.simulate.driving_world import BUILDING, BUILDING_Y, SIDEWALK

    gap = np.maximum(np.abs(centres[:, :2] - camera_xy) - sizes[:, :2] / 2, 0.0)
    nearest = np.hypot(gap[:, 0], gap[:, 1])
    centre = np.hypot(centres[:, 0] - camera_xy[0], centres[:, 1] - camera_xy[1])
    beyond = (kind < 0) & ((centres[:, 1] < BUILDING_Y[0]) | (centres[:, 1] > BUILDING_Y[1]))
    layer = np.where(kind == SIDEWALK, 0, np.where((kind == BUILDING) | beyond, 1, 2))
    key = np.where(layer == 1, nearest, centre)
    out: I64 = np.lexsort((-key, layer))
    return out


def visibility(cam: CameraModel, sil: Silhouettes, order: I64, n_actors: int, *,
               held: F64 | None = None) -> tuple[F64, I64]:
    """The visible share of the in-image silhouettes of the first ``n_actors`` boxes and their
    main occluder (box index, -1 for none: the box painted after it whose image box overlaps
    its image box most), painting the boxes of ``order`` (far to near) into an id buffer.

    Only actors whose image box overlaps a box painted after them, and those boxes, are
    painted; the others are fully visible. A silhouette's pixel count is taken as A + P/2 + 1
    (area and perimeter of its in-image polygon; within 1.3 % of the filled count for 90 % of
    polygons). With ``held`` (per actor), covered actors take that value instead of being
    painted."""
    import cv2

    vis = np.zeros(n_actors)
    occluder = np.full(n_actors, -1, dtype=np.int64)
    actors = np.flatnonzero(sil.in_image[:n_actors])
    if actors.size == 0:
        return vis, occluder
    rank = np.full(sil.xyxy.shape[0], -1, dtype=np.int64)
    rank[order] = np.arange(order.size)
    box = np.nan_to_num(sil.xyxy, nan=-1.0)
    a = box[actors]
    ix = np.minimum(a[:, None, 2], box[None, :, 2]) - np.maximum(a[:, None, 0], box[None, :, 0])
    iy = np.minimum(a[:, None, 3], box[None, :, 3]) - np.maximum(a[:, None, 1], box[None, :, 1])
    later = (rank[None, :] > rank[actors][:, None]) & sil.in_image[None, :]
    inter = np.where((ix > 0) & (iy > 0) & later, ix * iy, 0.0)
    covered = inter.max(axis=1) > 0
    vis[actors[~covered]] = 1.0
    if not covered.any():
        return vis, occluder
    occluder[actors[covered]] = np.argmax(inter[covered], axis=1)
    if held is not None:
        vis[actors[covered]] = held[actors[covered]]
        return vis, occluder
    involved = np.zeros(sil.xyxy.shape[0], dtype=bool)
    involved[actors[covered]] = True
    involved |= inter.max(axis=0) > 0
    h, w = round(cam.height * ID_SCALE), round(cam.width * ID_SCALE)
    buf = np.full((h, w), -1, dtype=np.int32)
    polys: dict[int, npt.NDArray[np.int32]] = {}
    for i in order[involved[order]].tolist():
        hull = sil.hull(i)
        if hull is None:
            continue
        p = np.round(hull * ID_SCALE).astype(np.int32)
        polys[i] = p
        cv2.fillConvexPoly(buf, p, i)
    seen = np.bincount(buf.ravel() + 1, minlength=sil.xyxy.shape[0] + 1)[1:]
    frame = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float32)
    for i in actors[covered].tolist():
        poly = polys.get(i)
        if poly is None:
            continue
        shape = poly.astype(np.float32)
        lo, hi = poly.min(axis=0).tolist(), poly.max(axis=0).tolist()
        if lo[0] < 0 or lo[1] < 0 or hi[0] > w - 1 or hi[1] > h - 1:
            _area, clipped = cv2.intersectConvexConvex(shape, frame)
            if clipped is None or len(clipped) < 3:
                continue
            shape = np.asarray(clipped, dtype=np.float32).reshape(-1, 2)
        full = float(cv2.contourArea(shape)) + float(cv2.arcLength(shape, True)) / 2 + 1.0
        vis[i] = min(float(seen[i]) / full, 1.0)
    return vis, occluder


# ---------------------------------------------------------------------------------------------
# Rendering.


@dataclass(frozen=True, slots=True, kw_only=True)
class Parts:
    """Boxes to draw, in ``odom``: centres, full sizes, yaw, BGR colour, lights (1: a car body
    that shows head and tail lights at night) and ``rank``: parts are drawn by rank, then in
    their given order (an object's lower parts first)."""

    centres: F64
    sizes: F64
    yaw: F64
    colour: U8
    lights: npt.NDArray[np.int8]
    rank: I64


SUN = np.array([-0.45, 0.55, 0.70])
SUN /= np.linalg.norm(SUN)


def _shade(colour: F64, normals_odom: F64, normals_cam: F64, centres_cam: F64,
           night: bool) -> F64:
    """Face colours: sun (Lambert) plus ambient by day; at night ambient 6 % plus the ego's
    headlights, strongest straight ahead and falling off over ~22 m."""
    if not night:
        light = 0.55 + 0.45 * np.clip(normals_odom @ SUN, 0.0, None)
    else:
        d = np.maximum(np.linalg.norm(centres_cam, axis=-1), 1e-6)
        facing = np.clip(-np.sum(centres_cam * normals_cam, axis=-1) / d, 0.0, 1.0)
        ahead = np.clip(centres_cam[..., 2] / d, 0.0, 1.0) ** 2
        light = 0.06 + 0.9 * np.exp(-d / 22.0) * ahead * (0.3 + 0.7 * facing)
    out: F64 = colour * light[..., None]
    return out


def render(cam: CameraModel, *, layers: list[Parts], ground: tuple[F64, U8], ego_xy: F64,
           ego_yaw: float, night: bool, noise: U8, noise_offset: int) -> U8:
    """A BGR ``(H, W, 3)`` image: sky and asphalt, the ground quads (``(G, 4, 3)`` odom points
    and ``(G, 3)`` BGR), then each layer's visible faces by rank. ``noise`` is an
    ``(2, H, W + pad, 3)`` uint8 pool (added, subtracted), sliced from column
    ``noise_offset``."""
    import cv2

    h, w = cam.height, cam.width
    horizon = round(cam.cy)
    img = _background(h, w, horizon, night).copy()
    quads, colours = ground
    if quads.shape[0]:
        pts = cam.from_odom(quads, ego_xy, ego_yaw)
        front = np.all(pts[:, :, 2] >= Z_NEAR_M, axis=1)
        some = np.any(pts[:, :, 2] >= Z_NEAR_M, axis=1)
        uv = cam.project(np.where(front[:, None, None], pts, 1.0))
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        shown = ~front | ((hi[:, 0] > 0) & (hi[:, 1] > horizon - 1) & (lo[:, 0] < w)
                          & (lo[:, 1] < h))
        shade = np.ones(quads.shape[0])
        if night:
            d = np.linalg.norm(pts.mean(axis=1), axis=1)
            shade = 0.08 + 0.9 * np.exp(-d / 22.0)
        col = np.round(colours * shade[:, None]).astype(np.int64)
        polys = np.ascontiguousarray(np.round(uv * 16), dtype=np.int32)
        for g in np.flatnonzero(some & shown):
            if front[g]:
                poly = polys[g]
            else:
                clipped = _clip_near(pts[g])
                if clipped is None:
                    continue
                poly = np.round(cam.project(clipped) * 16).astype(np.int32)
            c = col[g]
            cv2.fillConvexPoly(img, poly, (int(c[0]), int(c[1]), int(c[2])), cv2.LINE_8, 4)
    for parts in layers:
        if parts.centres.shape[0]:
            _draw_parts(cam, img, parts, ego_xy, ego_yaw, night)
    off = min(max(noise_offset, 0), noise.shape[2] - w)
    cv2.add(img, noise[0, :, off:off + w], dst=img)
    cv2.subtract(img, noise[1, :, off:off + w], dst=img)
    return img


@functools.cache
def _background(h: int, w: int, horizon: int, night: bool) -> U8:
    """Sky (a vertical gradient) above the horizon, asphalt below."""
    img = np.empty((h, w, 3), dtype=np.uint8)
    sky_top, sky_low = ((230, 190, 130), (245, 225, 200)) if not night else ((30, 12, 8),
                                                                           (45, 25, 20))
    ramp = np.linspace(0.0, 1.0, max(horizon, 1))[:, None]
    img[:horizon] = (np.array(sky_top) * (1 - ramp) + np.array(sky_low) * ramp)[:, None, :]
    img[horizon:] = (70, 70, 72) if not night else (14, 14, 15)
    img.setflags(write=False)
    return img


def _clip_near(pts: F64) -> F64 | None:
    """Sutherland–Hodgman against ``z >= Z_NEAR_M`` for one convex polygon ``(K, 3)``."""
    z = pts[:, 2]
    if np.all(z >= Z_NEAR_M):
        return pts
    if np.all(z < Z_NEAR_M):
        return None
    out = []
    for k in range(pts.shape[0]):
        a, b = pts[k], pts[(k + 1) % pts.shape[0]]
        if a[2] >= Z_NEAR_M:
            out.append(a)
        if (a[2] - Z_NEAR_M) * (b[2] - Z_NEAR_M) < 0:
            t = (Z_NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out) if len(out) >= 3 else None


def _draw_parts(cam: CameraModel, img: U8, parts: Parts, ego_xy: F64, ego_yaw: float,
                night: bool) -> None:
    import cv2

    from replay.simulate.driving_world import box_corners

    corners = cam.from_odom(box_corners(parts.centres, parts.sizes, parts.yaw), ego_xy, ego_yaw)
    z = corners[:, :, 2]
    all_front = np.all(z >= Z_NEAR_M, axis=1)
    uv = cam.project(np.where(all_front[:, None, None], corners, 1.0))
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    in_view = ~all_front | ((hi[:, 0] > 0) & (hi[:, 1] > 0) & (lo[:, 0] < cam.width)
                            & (lo[:, 1] < cam.height))
    keep = np.flatnonzero(np.any(z >= Z_NEAR_M, axis=1) & in_view)
    if keep.size == 0:
        return
    order = keep[np.lexsort((keep, parts.rank[keep]))]
    c, s = np.cos(parts.yaw[order]), np.sin(parts.yaw[order])
    nx = FACE_NORMALS[None, :, 0] * c[:, None] - FACE_NORMALS[None, :, 1] * s[:, None]
    ny = FACE_NORMALS[None, :, 0] * s[:, None] + FACE_NORMALS[None, :, 1] * c[:, None]
    normals = np.stack([nx, ny, np.broadcast_to(FACE_NORMALS[None, :, 2], nx.shape)], axis=2)
    fc = corners[order][:, FACES].mean(axis=2)
    normals_cam = normals @ _odom_to_cam_rotation(ego_yaw).T
    visible = np.sum(-fc * normals_cam, axis=2) > 1e-6
    polys = np.ascontiguousarray(np.round(uv[order][:, FACES] * 16), dtype=np.int32)
    extent = polys.max(axis=2) - polys.min(axis=2)
    visible &= ~all_front[order][:, None] | (extent.max(axis=2) >= 8)  # under half a pixel
    shade = np.clip(_shade(parts.colour[order][:, None, :].astype(np.float64), normals,
                           normals_cam, fc, night), 0, 255).round().astype(np.int64)
    for j, f in zip(*np.nonzero(visible), strict=True):
        b = order[j]
        if all_front[b]:
            poly = polys[j, f]
        else:
            pts = _clip_near(corners[b, FACES[f]])
            if pts is None:
                continue
            poly = np.round(cam.project(pts) * 16).astype(np.int32)
        col = shade[j, f]
        cv2.fillConvexPoly(img, poly, (int(col[0]), int(col[1]), int(col[2])), cv2.LINE_8, 4)
        if night and parts.lights[b] and f < 2 and all_front[b]:
            _lamps(img, uv[b, FACES[f]], face=int(f))


_LAMP_CORNERS = {0: ((0, 1), (3, 2)), 1: ((0, 3), (1, 2))}
"""Per face (+x front, -x rear): the face's bottom corners and the corners above them."""


def _lamps(img: U8, face_uv: F64, *, face: int) -> None:
    """Two lamps near the lower corners of a car's front (white) or rear (red) face."""
    import cv2

    bottom, top = _LAMP_CORNERS[face]
    colour = (200, 240, 255) if face == 0 else (40, 40, 230)
    for k in (0, 1):
        a = face_uv[bottom[k]]
        e = face_uv[bottom[1 - k]] - a
        v = face_uv[top[k]] - a
        quad = np.array([a + 0.06 * e + 0.30 * v, a + 0.22 * e + 0.30 * v,
                         a + 0.22 * e + 0.45 * v, a + 0.06 * e + 0.45 * v])
        cv2.fillConvexPoly(img, np.round(quad * 16).astype(np.int32), colour, cv2.LINE_8, 4)


def _odom_to_cam_rotation(ego_yaw: float) -> F64:
    c, s = math.cos(ego_yaw), math.sin(ego_yaw)
    yaw_inv = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    out: F64 = OPTICAL @ yaw_inv
    return out
