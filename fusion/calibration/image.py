"""The board in a camera image: the four holes found as dark, round blobs on the bright plate,
their centres refined to sub-pixel from edge points, the board pose by PnP; camera intrinsics
read from ROS files (``camera_calibration``'s INI and YAML) or CameraInfo messages.

:func:`detect_circles` is the detector; :func:`board_pose_pnp` the pose; both are plain
functions used by the camera module and ``calibrate detect``.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import Intrinsics
from fusion.calibration.errors import DetectionError
from fusion.calibration.geometry import BOARD, Board

__all__ = [
    "CircleDetection",
    "PnPResult",
    "board_pose_pnp",
    "centres_from_depth",
    "detect_circles",
    "intrinsics_from_camera_info",
    "read_intrinsics",
    "triangulate_stereo",
]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True, kw_only=True)
class CircleDetection:
    """Four hole centres ``(4, 2)`` in pixels (TL, TR, BL, BR) and their radii, or the reason
    none were found."""

    centres_px: F64 | None
    radii_px: F64 | None
    reason: str = ""
    candidates: int = 0
    edges_px: tuple[F64, ...] = ()
    """Per hole (TL, TR, BL, BR), the sub-pixel edge points ``(M, 2)`` its centre was fitted
    to; :func:`board_pose_pnp` fits the board pose to them (no perspective bias)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class PnPResult:
    rotation: F64
    """Board in the camera optical frame: ``p_cam = R p_board + t``."""
    translation_m: F64
    centres_in_camera: F64
    """``(4, 3)`` the hole centres in the camera frame."""
    reprojection_px: float
    """RMS distance between the detected and the reprojected centres (with edge points: of the
    edge points from the projected hole outlines)."""
    centres_px: F64 | None = None
    """``(4, 2)`` the hole centres projected with the pose: free of the perspective bias of
    ellipse centres (with edge points; else ``None``)."""


def _gray(image: npt.NDArray[Any]) -> U8:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype != np.uint8:
        scale = 255.0 / max(float(np.nanmax(img)), 1e-9)
        img = np.clip(np.nan_to_num(img.astype(np.float64)) * scale, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _blobs(gray: U8, min_radius_px: float, max_radius_px: float) -> list[tuple[F64, float]]:
    """Dark round blobs: centre and radius of each contour of a locally dark region close to a
    filled circle; radii in ranges of ×3, each against a local mean about 4 hole diameters
    wide, the larger ranges on an image pyramid (the same work on a quarter of the pixels)."""
    import cv2

    out: list[tuple[F64, float]] = []
    lo = min_radius_px
    level = gray
    f = 1.0
    while lo < max_radius_px:
        hi = min(lo * 3.0, max_radius_px)
        if lo / f >= 8.0 and min(level.shape) > 64:  # next octave: same work on 1/4 the pixels
            level = np.asarray(cv2.pyrDown(level), dtype=np.uint8)
            f *= 2.0
        found = _blobs_at(level, lo / f, hi / f)
        for c_level, r_level in found:
            centre, radius = c_level * f + (f - 1) / 2, r_level * f
            if all(np.linalg.norm(centre - o) > 0.5 * radius for o, _r in out):
                out.append((centre, radius))
        lo = hi
    return out


def _blobs_at(gray: U8, lo: float, hi: float) -> list[tuple[F64, float]]:
    import cv2

    out: list[tuple[F64, float]] = []
    block = max(int(8 * hi) | 1, 15)
    mask = cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_MEAN_C,
                                 cv2.THRESH_BINARY_INV, block, 12)
    # CCOMP: a dark island inside a bright plate inside a dark halo is still top level.
    contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    amin, amax = math.pi * lo**2 * 0.5, math.pi * hi**2 * 1.5
    for k, c in enumerate(contours):
        if len(c) < 8 or hier[0][k][3] != -1:
            continue
        area = cv2.contourArea(c)
        if not amin <= area <= amax:
            continue
        perim = cv2.arcLength(c, True)
        circ = 4 * math.pi * area / max(perim * perim, 1e-9)
        (cx, cy), r = cv2.minEnclosingCircle(c)
        if circ < 0.7 or area < 0.6 * math.pi * r * r:
            continue
        out.append((np.array([cx, cy]), float(math.sqrt(area / math.pi))))
    return out


def _square_score(centres: F64, radii: F64, board: Board) -> float | None:
    """How far four blobs are from the board's square (lower is better); ``None`` when not."""
    r = float(np.mean(radii))
    if np.max(radii) > 1.35 * np.min(radii):
        return None
    i, j = np.triu_indices(4, 1)
    d = np.sort(np.linalg.norm(centres[i] - centres[j], axis=1))
    sides, diags = d[:4], d[4:]
    ratio = board.spacing_m / board.hole_radius_m
    side = float(np.mean(sides))
    if np.max(sides) > 1.4 * np.min(sides) or not 0.6 * ratio < side / r < 1.5 * ratio:
        return None
    if abs(float(np.mean(diags)) / side - math.sqrt(2)) > 0.3:
        return None
    return float(np.std(sides) / side + abs(side / r / ratio - 1) * 0.2)


def _order(centres: F64) -> npt.NDArray[np.intp]:
    """Indices ordering four image points TL, TR, BL, BR."""
    by_v = np.argsort(centres[:, 1], kind="stable")
    top, bottom = by_v[:2], by_v[2:]
    top = top[np.argsort(centres[top, 0])]
    bottom = bottom[np.argsort(centres[bottom, 0])]
    return np.concatenate([top, bottom])


def _refine(gray: U8, centre: F64, radius: float) -> tuple[F64, float, F64]:
    """Sub-pixel centre: the strongest dark-to-bright step along 64 rays (parabolic peak of the
    gradient), then an algebraic circle fit to those edge points."""
    import cv2

    n_rays = 64
    angles = np.linspace(0, 2 * math.pi, n_rays, endpoint=False)
    radii = np.linspace(0.5 * radius, 1.5 * radius, 41)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    pts = centre[None, None, :] + radii[None, :, None] * dirs[:, None, :]
    x0 = max(int(centre[0] - 1.6 * radius) - 2, 0)
    y0 = max(int(centre[1] - 1.6 * radius) - 2, 0)
    x1 = min(int(centre[0] + 1.6 * radius) + 3, gray.shape[1])
    y1 = min(int(centre[1] + 1.6 * radius) + 3, gray.shape[0])
    img = gray[y0:y1, x0:x1].astype(np.float32)
    map_x = (pts[..., 0] - x0).astype(np.float32)
    map_y = (pts[..., 1] - y0).astype(np.float32)
    prof = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    grad = np.diff(prof.astype(np.float64), axis=1)
    k = np.argmax(grad, axis=1)
    ok = (k > 0) & (k < grad.shape[1] - 1) & (grad[np.arange(n_rays), k] > 4.0)
    # a ray that leaves the image before its edge reads replicated border pixels: a hole cut
    # by the image border keeps only the rim inside the image (else its centre moves inwards)
    h, w = gray.shape[:2]
    inside = (pts[..., 0] >= 1) & (pts[..., 0] <= w - 2) & (pts[..., 1] >= 1) & \
        (pts[..., 1] <= h - 2)
    first_out = np.where(inside.all(axis=1), len(radii), np.argmin(inside, axis=1))
    ok &= first_out > k + 1
    if ok.sum() < 12:
        return centre, radius, np.zeros((0, 2))
    rows = np.flatnonzero(ok)
    g0, g1, g2 = grad[rows, k[rows] - 1], grad[rows, k[rows]], grad[rows, k[rows] + 1]
    denom = g0 - 2 * g1 + g2
    offset = np.where(np.abs(denom) > 1e-9, 0.5 * (g0 - g2) / denom, 0.0)
    step = radii[1] - radii[0]
    r_edge = radii[0] + (k[rows] + 0.5 + np.clip(offset, -1, 1)) * step
    edge = centre + r_edge[:, None] * dirs[rows]
    a = np.column_stack([edge, np.ones(len(edge))])
    b = -(edge**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = -sol[:2] / 2
    rr = math.sqrt(max(float(c @ c - sol[2]), 0.0))
    if not np.isfinite(c).all() or np.linalg.norm(c - centre) > 0.5 * radius:
        return centre, radius, np.zeros((0, 2))
    return c, rr, edge


def detect_circles(
    image: npt.NDArray[Any], *, board: Board = BOARD, min_radius_px: float = 4.0,
    max_radius_px: float = 120.0,
) -> CircleDetection:
    """The board's four holes in an image (grey or BGR), centres to sub-pixel, TL, TR, BL, BR."""
    gray = _gray(image)
    blobs = _blobs(gray, min_radius_px, max_radius_px)
    if len(blobs) < 4:
        return CircleDetection(centres_px=None, radii_px=None, candidates=len(blobs),
                               reason=f"{len(blobs)} round dark blobs (the board has 4 holes)")
    blobs = blobs[:60]
    centres = np.array([b[0] for b in blobs])
    radii = np.array([b[1] for b in blobs])
    best: tuple[float, tuple[int, ...]] | None = None
    near = [set(np.flatnonzero(np.linalg.norm(centres - centres[i], axis=1)
                               < 7.0 * radii[i]).tolist()) for i in range(len(blobs))]
    for i in range(len(blobs)):
        for trio in combinations(sorted(x for x in near[i] if x > i), 3):
            idx = (i, *trio)
            if not all(b in near[a] for a, b in combinations(idx, 2)):
                continue
            score = _square_score(centres[list(idx)], radii[list(idx)], board)
            if score is not None and (best is None or score < best[0]):
                best = (score, idx)
    if best is None:
        return CircleDetection(centres_px=None, radii_px=None, candidates=len(blobs),
                               reason=f"no four of {len(blobs)} round blobs form the board's "
                                      "square")
    refined = [_refine(gray, centres[i], radii[i]) for i in best[1]]
    pts = np.array([c for c, _r, _e in refined])
    rad = np.array([r for _c, r, _e in refined])
    order = _order(pts)
    return CircleDetection(centres_px=pts[order], radii_px=rad[order], candidates=len(blobs),
                           edges_px=tuple(refined[i][2] for i in order))


def board_pose_pnp(centres_px: F64, intrinsics: Intrinsics, *, board: Board = BOARD,
                   edges_px: tuple[F64, ...] = ()) -> PnPResult:
    """The board's pose in the camera from its four hole centres (IPPE for a square, then
    Levenberg–Marquardt); with the holes' edge points, refined by fitting the holes' outlines
    to them (the centre of a circle's image is not the centre of its ellipse: fitting the
    outlines removes that perspective bias)."""
    import cv2

    model = board.centres_in_board
    perm = [0, 1, 3, 2]  # IPPE_SQUARE wants TL, TR, BR, BL
    obj = model[perm].astype(np.float64)
    img = centres_px[perm].astype(np.float64).reshape(-1, 1, 2)
    k, dist = intrinsics.k.astype(np.float64), intrinsics.dist.astype(np.float64)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec)
    except cv2.error as exc:
        raise DetectionError("solvePnP", str(exc).strip().splitlines()[-1]) from exc
    if not ok:
        raise DetectionError("solvePnP", "no pose for these four centres")
    r = np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64)
    t = np.asarray(tvec, dtype=np.float64).reshape(3)
    if len(edges_px) == 4 and all(len(e) >= 8 for e in edges_px):
        fitted = _fit_outlines(edges_px, intrinsics, r, t, board)
        if fitted is not None:
            r, t, rms = fitted
            cam = model @ r.T + t
            return PnPResult(rotation=r, translation_m=t, centres_in_camera=cam,
                             reprojection_px=rms, centres_px=intrinsics.project(cam))
    cam = model @ r.T + t
    proj, _jac = cv2.projectPoints(model, rvec, tvec, k, dist)
    err = proj.reshape(-1, 2) - centres_px
    return PnPResult(rotation=r, translation_m=t, centres_in_camera=cam,
                     reprojection_px=float(np.sqrt(np.mean(np.sum(err * err, axis=1)))))


def _fit_outlines(edges_px: tuple[F64, ...], intrinsics: Intrinsics, r0: F64, t0: F64,
                  board: Board) -> tuple[F64, F64, float] | None:
    """The pose whose hole outlines pass through the edge points: every edge pixel's ray meets
    the board plane at the hole's radius from its centre (residuals in px at the board's
    distance); ``None`` when it does not converge."""
    import cv2
    from scipy.optimize import least_squares

    from fusion.calibration.geometry import matrix_of_rotvec, rotvec_of_matrix

    pts = np.vstack(edges_px).astype(np.float64)
    owner = np.concatenate([np.full(len(e), i) for i, e in enumerate(edges_px)])
    norm = cv2.undistortPoints(pts.reshape(-1, 1, 2), intrinsics.k, intrinsics.dist)
    rays = np.column_stack([norm.reshape(-1, 2), np.ones(len(pts))])
    centres = board.centres_in_board[owner, :2]
    scale = float(intrinsics.k[0, 0]) / max(float(t0[2]), 1e-6)

    def resid(x: F64) -> F64:
        r = matrix_of_rotvec(x[:3])
        n, t = r[:, 2], x[3:6]
        s = (n @ t) / (rays @ n)
        q = (rays * s[:, None] - t) @ r
        out: F64 = (np.linalg.norm(q[:, :2] - centres, axis=1) - board.hole_radius_m - x[6]) \
            * scale
        return out

    # the apparent radius is free: an edge detector finds a rim a little inside or outside
    # the true one (blur, the hole's wall seen at an angle); the spacing fixes the distance
    x0 = np.concatenate([rotvec_of_matrix(r0), t0, [0.0]])
    res = least_squares(resid, x0, method="lm", xtol=1e-12, ftol=1e-12)
    if not res.success or not np.isfinite(res.x).all() or \
            abs(float(res.x[6])) > 0.3 * board.hole_radius_m:
        return None
    rms = float(np.sqrt(np.mean(res.fun**2)))
    return matrix_of_rotvec(res.x[:3]), np.asarray(res.x[3:6], dtype=np.float64), rms


def centres_from_depth(centres_px: F64, radii_px: F64, depth_m: F64, intrinsics: Intrinsics, *,
                       board: Board = BOARD, max_rms_m: float = 0.02) -> F64 | str:
    """``(4, 3)`` hole centres in the camera frame from a depth image registered to the camera
    (``(H, W)`` z in m, 0 or nan where there is none): the plate's plane fitted to the depth
    pixels in a ring around each hole (1.3-2 hole radii from its centre: on the plate, clear of
    the neighbours), the rays through the centres met with it; a reason when it cannot."""
    import cv2

    h, w = depth_m.shape[:2]
    vv, uu = np.mgrid[0:h, 0:w]
    near = np.zeros((h, w), dtype=bool)
    for (cu, cv), r in zip(centres_px, radii_px, strict=True):
        x0, x1 = max(int(cu - 2.1 * r), 0), min(int(cu + 2.1 * r) + 2, w)
        y0, y1 = max(int(cv - 2.1 * r), 0), min(int(cv + 2.1 * r) + 2, h)
        d2 = (uu[y0:y1, x0:x1] - cu) ** 2 + (vv[y0:y1, x0:x1] - cv) ** 2
        near[y0:y1, x0:x1] |= (d2 > (1.3 * r) ** 2) & (d2 < (2.0 * r) ** 2)
    z = np.where(near, np.nan_to_num(depth_m, nan=0.0), 0.0)
    ok = near & (z > 0)
    if int(ok.sum()) < 30:
        return f"{int(ok.sum())} depth pixels on the plate around the holes (need 30)"
    px = np.column_stack([uu[ok], vv[ok]]).astype(np.float64)
    k, dist = intrinsics.k.astype(np.float64), intrinsics.dist.astype(np.float64)

    def rays(pixels: F64) -> F64:
        norm = cv2.undistortPoints(pixels.reshape(-1, 1, 2), k, dist).reshape(-1, 2)
        return np.column_stack([norm, np.ones(len(norm))])

    pts = rays(px) * z[ok][:, None]
    keep = np.ones(len(pts), dtype=bool)
    normal, mean = np.zeros(3), np.zeros(3)
    for _ in range(3):  # refit without the points off the plane (mixed pixels at the rims)
        mean = pts[keep].mean(axis=0)
        normal = np.linalg.svd(pts[keep] - mean, full_matrices=False)[2][2]
        off = np.abs((pts - mean) @ normal)
        rms = float(np.sqrt(np.mean(off[keep] ** 2)))
        keep = off < max(3.0 * rms, 0.002)
    if rms > max_rms_m or int(keep.sum()) < 30:
        return f"the depth around the holes is not planar ({rms * 1000:.1f} mm RMS)"
    ray = rays(np.asarray(centres_px, dtype=np.float64))
    denom = ray @ normal
    if np.any(np.abs(denom) < 1e-6):
        return "the board's plane is seen edge-on in the depth image"
    out: F64 = ray * ((mean @ normal) / denom)[:, None]
    return out


def triangulate_stereo(left_px: F64, right_px: F64, p_left: F64, p_right: F64) -> F64:
    """``(N, 3)`` points in the left rectified frame from matched pixels of a rectified stereo
    pair and its ``(3, 4)`` projection matrices (ROS CameraInfo ``P``)."""
    import cv2

    h = cv2.triangulatePoints(p_left, p_right, left_px.T.astype(np.float64),
                              right_px.T.astype(np.float64))
    out: F64 = (h[:3] / h[3]).T
    return out


_SECTION = re.compile(r"^\[(.+)\]$")


def read_intrinsics(path: str | os.PathLike[str]) -> Intrinsics:
    """Intrinsics from a ROS ``camera_calibration`` file: the INI format (``oST``) or the YAML
    CameraInfo format (``camera_matrix``, ``distortion_coefficients``)."""
    file = Path(path)
    try:
        text = file.read_text()
    except OSError as err:
        raise DetectionError(file, f"cannot read intrinsics ({err.strerror})") from None
    if file.suffix in (".yaml", ".yml"):
        return _intrinsics_yaml(file, text)
    lines = [ln.strip() for ln in text.splitlines()]
    values: dict[str, list[float]] = {}
    key = ""
    for ln in lines:
        if not ln or ln.startswith("#") or _SECTION.match(ln):
            continue
        try:
            nums = [float(v) for v in ln.split()]
        except ValueError:
            key = ln
            values.setdefault(key, [])
            continue
        if key:
            values[key].extend(nums)
    try:
        k = np.array(values["camera matrix"]).reshape(3, 3)
        width, height = int(values["width"][0]), int(values["height"][0])
        dist = np.array((values.get("distortion") or [0.0] * 5)[:5] + [0.0] * 0)
    except (KeyError, ValueError, IndexError) as err:
        raise DetectionError(file, f"not a camera_calibration INI file (missing {err})") from None
    dist = np.concatenate([dist, np.zeros(5 - dist.size)]) if dist.size < 5 else dist
    return Intrinsics(width=width, height=height, k=k, dist=dist)


def _intrinsics_yaml(file: Path, text: str) -> Intrinsics:
    import yaml

    try:
        doc = yaml.safe_load(text)
        k = np.array(doc["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
        dist = np.array(doc.get("distortion_coefficients", {}).get("data", [0.0] * 5),
                        dtype=np.float64)
        width, height = int(doc["image_width"]), int(doc["image_height"])
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise DetectionError(file, f"not a CameraInfo YAML file ({err})") from None
    dist = np.concatenate([dist, np.zeros(max(0, 5 - dist.size))])[:5]
    return Intrinsics(width=width, height=height, k=k, dist=dist)


def intrinsics_from_camera_info(msg: Any) -> Intrinsics:
    """Intrinsics of a ``sensor_msgs/CameraInfo`` message (ROS1 ``K``/``D`` or ROS2 ``k``/``d``)."""
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, dtype=np.float64)
    d = np.asarray(getattr(msg, "d", None) if hasattr(msg, "d") else msg.D, dtype=np.float64)
    dist = np.concatenate([d, np.zeros(max(0, 5 - d.size))])[:5]
    return Intrinsics(width=int(msg.width), height=int(msg.height), k=k.reshape(3, 3), dist=dist)
