"""KITTI → MCAP (ROS2 CDR): object frames or a tracking sequence as a driving recording with the
topics of the driving contract (:mod:`replay.convert.driving_topics`, ``docs/driving.md``).

``ROOT`` is a KITTI ``training/`` folder, its layout detected:

* **object** (``label_2/`` present): frames ``velodyne/NAME.bin``, ``image_2/NAME.png``,
  ``calib/NAME.txt``, ``label_2/NAME.txt``, all four required per frame; the frames given
  (default: every label file) become one recording, one frame per 100 ms in the order given.
* **tracking** (``label_02/`` present): ``label_02/SEQ.txt``, ``calib/SEQ.txt``, optional
  ``velodyne/SEQ/NNNNNN.bin`` and ``image_02/SEQ/NNNNNN.png`` (when the folder is there every
  frame needs its file); frame ``k`` is stamped ``start + k * 100 ms``; detections from
  AB3DMOT-format files (PointRCNN, LiDAR detections) given with ``--detections``.

Per frame: ``/lidar/points`` (the .bin as it is: float32 x, y, z, intensity), ``/camera/image/
compressed`` (the PNG bytes as they are; ``/camera/image`` rgb8 too with ``raw_image``),
``/camera/camera_info`` (``P`` = P2), ground truth on ``/ground_truth/detections`` (image boxes,
``id`` = track id, hypothesis pose = box centre in ``camera``), ``/ground_truth/detections_3d``
(boxes in ``lidar``) and ``/ground_truth/objects`` (truncation, occlusion, LiDAR points inside
each box), and with detection files ``/detections/lidar`` (3D, ``lidar``) plus their image boxes
on ``/detections/lidar/boxes_2d`` (same order). ``/tf_static``: ``base_link → lidar`` (the
Velodyne 1.73 m above the ground) and ``lidar → camera`` = (R0_rect · Tr_velo_to_cam)⁻¹ as the
pose of the camera; object frames whose calibrations differ put ``lidar → camera`` on ``/tf`` at
each frame's stamp instead. ``DontCare`` regions are not written.

KITTI is non-commercial (CC BY-NC-SA 3.0): the recording goes where the user says, never inside
the dataset folder or the project's ``recordings/``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import click
import numpy as np
import numpy.typing as npt

from replay.convert import driving_topics as dt
from replay.convert.errors import ConversionError
from replay.convert.kitti_files import (
    KittiCalibration,
    KittiFormatError,
    KittiLabels,
    kitti_calibration,
    png_size,
    read_ab3dmot_detections,
    read_kitti_labels,
    read_velodyne,
)
from replay.errors import RecordingError

if TYPE_CHECKING:
    from replay.sources.writer import McapWriter

__all__ = [
    "DEFAULT_CLASSES",
    "KittiRecordingSummary",
    "detect_layout",
    "kitti",
    "kitti_to_mcap",
    "kitti_tracking_to_mcap",
]

F64 = npt.NDArray[np.float64]
Layout = Literal["object", "tracking"]
FRAME_PERIOD_NS = 100_000_000
START_NS = 1_000_000_000
DEFAULT_CLASSES = ("Car", "Pedestrian", "Cyclist")
VELODYNE_HEIGHT_M = 1.73
"""KITTI's Velodyne above the ground (the setup page): ``base_link`` is on the ground below it."""
DEFAULT_IMAGE_SIZE = (1242, 375)
"""CameraInfo size when a tracking sequence has no images (KITTI's most common size)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class KittiRecordingSummary:
    path: Path
    layout: str
    frames: int
    ground_truth_objects: int
    detections: int
    points: int = 0
    images: int = 0
    static_calibration: bool = True


@dataclass(frozen=True, slots=True, kw_only=True)
class _Frame:
    name: str
    labels: KittiLabels
    detections: KittiLabels | None
    calib: KittiCalibration
    velodyne: Path | None
    image: Path | None
    camera: CameraDetections | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraDetections:
    """Image detections (RRC and the like): ``frame``, ``xyxy_px`` ``(N, 4)``, ``scores``,
    ``class_names`` per row."""

    frame: npt.NDArray[np.int64]
    xyxy_px: F64
    scores: F64
    class_names: tuple[str, ...]

    def rows(self, mask: npt.NDArray[np.bool_]) -> CameraDetections:
        idx = np.flatnonzero(mask)
        return CameraDetections(frame=self.frame[idx], xyxy_px=self.xyxy_px[idx],
                                scores=self.scores[idx],
                                class_names=tuple(self.class_names[i] for i in idx.tolist()))


def read_camera_detections(path: str | Path, class_name: str) -> CameraDetections:
    """A 2D detection file ``frame,x1,y1,x2,y2,score`` per line (RRC's KITTI files)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise KittiFormatError(p, f"cannot read: {err}") from err
    rows: list[list[float]] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        parts = [x.strip() for x in raw.split(",")]
        if len(parts) != 6:
            raise KittiFormatError(p, f"expected 6 comma-separated fields "
                                   f"(frame,x1,y1,x2,y2,score), got {len(parts)}", line=n)
        try:
            vals = [float(x) for x in parts]
        except ValueError as err:
            raise KittiFormatError(p, f"not a number: {err}", line=n) from err
        if not vals[0].is_integer() or vals[0] < 0:
            raise KittiFormatError(p, f"frame {parts[0]} is not a frame number", line=n)
        rows.append(vals)
    a = np.asarray(rows, dtype=np.float64).reshape(len(rows), 6)
    return CameraDetections(frame=a[:, 0].astype(np.int64), xyxy_px=a[:, 1:5].copy(),
                            scores=a[:, 5].copy(), class_names=(class_name,) * len(rows))


def _concat_camera(parts: Sequence[CameraDetections]) -> CameraDetections:
    return CameraDetections(
        frame=np.concatenate([c.frame for c in parts]),
        xyxy_px=np.concatenate([c.xyxy_px for c in parts]).reshape(-1, 4),
        scores=np.concatenate([c.scores for c in parts]),
        class_names=tuple(n for c in parts for n in c.class_names))


def detect_layout(root: Path) -> Layout:
    """``object`` (``label_2/``) or ``tracking`` (``label_02/``)."""
    if (root / "label_02").is_dir():
        return "tracking"
    if (root / "label_2").is_dir():
        return "object"
    raise ConversionError(f"{root}: not a KITTI training folder (expected label_2/ for the "
                          "object layout or label_02/ for tracking)")


def _need(path: Path, what: str) -> Path:
    if not path.is_file():
        raise ConversionError(f"{path}: missing {what}")
    return path


def _object_frames(root: Path, names: Sequence[str] | None,
                   det_files: Sequence[Path]) -> list[_Frame]:
    if names is None:
        names = sorted(p.stem for p in (root / "label_2").glob("*.txt"))
        if not names:
            raise ConversionError(f"{root / 'label_2'}: no label files")
    dets = [read_ab3dmot_detections(p) for p in det_files]
    out = []
    for name in names:
        labels = read_kitti_labels(_need(root / "label_2" / f"{name}.txt", "label file"),
                                   tracking=False)
        mine = [d.rows(d.frame == int(name)) for d in dets] if name.isdigit() else []
        out.append(_Frame(
            name=name, labels=labels, detections=_concat(mine) if dets else None,
            calib=kitti_calibration(_need(root / "calib" / f"{name}.txt", "calibration file")),
            velodyne=_need(root / "velodyne" / f"{name}.bin", "point cloud"),
            image=_need(root / "image_2" / f"{name}.png", "image")))
    return out


def _tracking_frames(root: Path, sequence: str | None, frames: Sequence[str] | None,
                     det_files: Sequence[Path],
                     camera: CameraDetections | None = None) -> list[_Frame]:
    if sequence is None:
        found = sorted(p.stem for p in (root / "label_02").glob("*.txt"))
        if len(found) != 1:
            raise ConversionError(f"{root / 'label_02'}: {len(found)} sequences "
                                  f"({', '.join(found[:5])}...): choose one with --sequence")
        sequence = found[0]
    labels = read_kitti_labels(_need(root / "label_02" / f"{sequence}.txt", "label file"))
    calib = kitti_calibration(_need(root / "calib" / f"{sequence}.txt", "calibration file"))
    dets = [read_ab3dmot_detections(p) for p in det_files]
    last = max([int(labels.frame.max()) if labels.frame.size else -1]
               + [int(d.frame.max()) for d in dets if d.frame.size])
    velo_dir, image_dir = root / "velodyne" / sequence, root / "image_02" / sequence
    if velo_dir.is_dir():
        last = max([last, *(int(p.stem) for p in velo_dir.glob("*.bin") if p.stem.isdigit())])
    if last < 0:
        raise ConversionError(f"{root / 'label_02' / f'{sequence}.txt'}: no frames")
    if frames is None:
        numbers = list(range(last + 1))
    else:
        try:
            numbers = [int(f) for f in frames]
        except ValueError as err:
            raise ConversionError(f"--frames: not frame numbers: {','.join(frames)}") from err
    out = []
    for k in numbers:
        stem = f"{k:06d}"
        out.append(_Frame(
            name=stem, labels=labels.rows(labels.frame == k),
            detections=_concat([d.rows(d.frame == k) for d in dets]) if dets else None,
            calib=calib,
            velodyne=_need(velo_dir / f"{stem}.bin", "point cloud") if velo_dir.is_dir()
            else None,
            image=_need(image_dir / f"{stem}.png", "image") if image_dir.is_dir() else None,
            camera=None if camera is None else camera.rows(camera.frame == k)))
    return out


def _concat(parts: Sequence[KittiLabels]) -> KittiLabels:
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    cols = {name: np.concatenate([getattr(p, name) for p in parts])
            for name in ("frame", "ids", "classes", "type_names", "truncation", "occlusion",
                         "alpha", "bbox_xyxy", "dims_hwl_m", "location_in_camera_m",
                         "rot_y_rad", "score", "line")}
    return KittiLabels(path=first.path, **cols)


def boxes_in_lidar(labels: KittiLabels, calib: KittiCalibration) -> tuple[F64, F64, F64]:
    """Label boxes → ``(N, 3)`` centres and ``(N, 4)`` orientations (xyzw) in the Velodyne
    frame, ``(N, 3)`` sizes l, w, h. The box frame has x along the length (the heading), z up."""
    cam_to_lidar = np.linalg.inv(calib.lidar_to_camera)
    centres = labels.centre_in_camera_m @ cam_to_lidar[:3, :3].T + cam_to_lidar[:3, 3]
    ry = labels.rot_y_rad
    c, s = np.cos(ry), np.sin(ry)
    zeros = np.zeros_like(ry)
    # box axes in the camera frame: x_B = R_y(ry) e_x, z_B = up = -e_y, y_B = z_B × x_B
    box_in_cam = np.stack([np.stack([c, zeros, -s], axis=1),
                           np.stack([s, zeros, c], axis=1),
                           np.stack([zeros, -np.ones_like(ry), zeros], axis=1)], axis=2)
    rot = cam_to_lidar[:3, :3] @ box_in_cam
    quats = dt.quaternions_from_matrices(rot) if ry.size else np.zeros((0, 4))
    sizes = labels.dims_hwl_m[:, [2, 1, 0]]
    return centres, quats, sizes


def points_in_boxes(points: F64, centres: F64, quats: F64, sizes: F64) -> npt.NDArray[np.int64]:
    """How many of ``points (M, 3)`` lie inside each oriented box."""
    from replay.tf import Transform

    counts = np.zeros(centres.shape[0], dtype=np.int64)
    for i in range(centres.shape[0]):
        rot = Transform(rotation_xyzw=tuple(quats[i])).matrix[:3, :3]  # type: ignore[arg-type]
        local = (points - centres[i]) @ rot
        counts[i] = int(np.count_nonzero(np.all(np.abs(local) <= sizes[i] / 2, axis=1)))
    return counts


def _check_out(out_path: Path, dataset: Sequence[Path]) -> None:
    target = out_path.resolve().parent
    roots = [Path(os.path.commonpath([p.resolve() for p in dataset]))]
    project = Path(__file__).resolve().parents[2]
    if (project / "pyproject.toml").is_file():
        roots.append(project / "recordings")
    for root in roots:
        if target == root or root in target.parents:
            raise ConversionError(f"{out_path}: write the recording outside the dataset folder "
                                  f"{root} (KITTI is non-commercial; keep copies apart)")


def _wanted(labels: KittiLabels, classes: Sequence[str]) -> KittiLabels:
    return labels.rows(np.isin(labels.type_names, list(classes)))


def kitti_to_mcap(*, root: Path, out_path: Path, frames: Sequence[str] | None = None,
                  sequence: str | None = None, detections_paths: Sequence[Path] = (),
                  classes: Sequence[str] = DEFAULT_CLASSES, raw_image: bool = False,
                  overwrite: bool = False, start_ns: int = START_NS,
                  camera_paths: Sequence[tuple[Path, str]] = ()) -> KittiRecordingSummary:
    """Convert KITTI object frames or one tracking sequence under ``root`` into a recording;
    ``camera_paths``: image detection files ``(path, class name)`` for ``/detections/camera``
    (tracking layout)."""
    from replay.sources.writer import McapWriter

    root, out_path = Path(root), Path(out_path)
    if not root.is_dir():
        raise ConversionError(f"{root}: no such folder")
    det_files = [Path(p) for p in detections_paths]
    for p in det_files:
        _need(p, "detection file")
    dataset = [root.parent if root.name in ("training", "testing") else root, *det_files]
    _check_out(out_path, dataset)
    layout = detect_layout(root)
    if layout == "object":
        if sequence is not None:
            raise ConversionError(f"{root}: --sequence is for the tracking layout; this is an "
                                  "object folder (label_2/)")
        names = None if frames is None else [f.zfill(6) if f.isdigit() else f for f in frames]
        items = _object_frames(root, names, det_files)
    else:
        cams = [read_camera_detections(_need(Path(cp), "camera detection file"), name)
                for cp, name in camera_paths]
        items = _tracking_frames(root, sequence, frames, det_files,
                                 _concat_camera(cams) if cams else None)
    if not items:
        raise ConversionError(f"{root}: no frames to convert")
    static_calib = all(f.calib.same_as(items[0].calib) for f in items)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        writer = McapWriter(out_path, profile="ros2", overwrite=overwrite)
    except RecordingError as err:
        raise ConversionError(str(err)) from err
    counts = {"gt": 0, "det": 0, "points": 0, "images": 0}
    with writer as out:
        _write(out, items, layout=layout, classes=classes, raw_image=raw_image,
               start_ns=start_ns, static_calib=static_calib, counts=counts)
    return KittiRecordingSummary(
        path=out_path, layout=layout, frames=len(items), ground_truth_objects=counts["gt"],
        detections=counts["det"], points=counts["points"], images=counts["images"],
        static_calibration=static_calib)


def _camera_pose_in_lidar(calib: KittiCalibration) -> tuple[F64, F64]:
    inv = np.asarray(np.linalg.inv(calib.lidar_to_camera), dtype=np.float64)
    return inv[:3, 3], dt.quaternions_from_matrices(inv[None, :3, :3])[0]


def _write(out: McapWriter, items: Sequence[_Frame], *, layout: Layout, classes: Sequence[str],
           raw_image: bool, start_ns: int, static_calib: bool, counts: dict[str, int]) -> None:
    store = out.typestore
    dt.register_driving_types(store)
    has_points = any(f.velodyne is not None for f in items)
    has_images = any(f.image is not None for f in items)
    has_dets = any(f.detections is not None for f in items)
    topics = [dt.TF_STATIC, dt.CAMERA_INFO, dt.GT_2D, dt.GT_3D, dt.GT_OBJECTS]
    topics += [dt.TF] if not static_calib else []
    topics += [dt.POINTS] if has_points else []
    topics += [dt.IMAGE] if has_images else []
    topics += [dt.IMAGE_RAW] if has_images and raw_image else []
    topics += [dt.LIDAR_DETECTIONS, dt.LIDAR_DETECTIONS_2D] if has_dets else []
    has_camera = any(f.camera is not None for f in items)
    topics += [dt.CAMERA_DETECTIONS] if has_camera else []
    for topic in topics:
        out.add_topic(topic, dt.TOPICS[topic], latched=topic == dt.TF_STATIC)
    mount = (dt.BASE_FRAME, dt.LIDAR_FRAME, (0.0, 0.0, VELODYNE_HEIGHT_M), (0.0, 0.0, 0.0, 1.0))
    edges = [mount]
    if static_calib:
        xyz, q = _camera_pose_in_lidar(items[0].calib)
        edges.append((dt.LIDAR_FRAME, dt.CAMERA_FRAME, tuple(xyz), tuple(q)))
    out.write(dt.TF_STATIC, start_ns, dt.tf_message(store, start_ns, edges))
    from replay.progress import long_step

    bar = long_step("convert kitti", total=len(items), unit="frame")
    for k, f in enumerate(items):
        bar.update(1)
        stamp = start_ns + k * FRAME_PERIOD_NS
        if not static_calib:
            xyz, q = _camera_pose_in_lidar(f.calib)
            out.write(dt.TF, stamp, dt.tf_message(
                store, stamp, [(dt.LIDAR_FRAME, dt.CAMERA_FRAME, tuple(xyz), tuple(q))]))
        size = DEFAULT_IMAGE_SIZE
        if f.image is not None:
            png = _read_bytes(f.image)
            size = png_size(f.image, png)
            out.write(dt.IMAGE, stamp, dt.compressed_image(store, stamp, dt.CAMERA_FRAME,
                                                            "png", png))
            if raw_image:
                out.write(dt.IMAGE_RAW, stamp,
                          dt.raw_image(store, stamp, dt.CAMERA_FRAME, _decode_png(f.image, png)))
            counts["images"] += 1
        out.write(dt.CAMERA_INFO, stamp, dt.camera_info(
            store, stamp, dt.CAMERA_FRAME, width=size[0], height=size[1], p=f.calib.p2))
        cloud = None
        if f.velodyne is not None:
            cloud = read_velodyne(f.velodyne)
            out.write(dt.POINTS, stamp,
                      dt.point_cloud_xyzi(store, stamp, dt.LIDAR_FRAME, cloud))
            counts["points"] += cloud.shape[0]
        gt = _wanted(f.labels, classes)
        names = tuple(str(s) for s in gt.type_names)
        ids = tuple(str(int(i)) for i in gt.ids)
        scores, score_names = dt.one_hot(names)
        out.write_raw(dt.GT_2D, stamp, dt.encode_boxes_2d(stamp, dt.CAMERA_FRAME, dt.BoxSet2D(
            xyxy_px=gt.bbox_xyxy, scores=scores, class_names=score_names, ids=ids,
            centres_in_camera_m=gt.centre_in_camera_m)))
        centres, quats, sizes = boxes_in_lidar(gt, f.calib)
        out.write_raw(dt.GT_3D, stamp, dt.encode_boxes_3d(stamp, dt.LIDAR_FRAME, dt.BoxSet3D(
            centres_m=centres, sizes_lwh_m=sizes, quats_xyzw=quats, scores=scores,
            class_names=score_names, ids=ids)))
        inside = (points_in_boxes(cloud[:, :3].astype(np.float64), centres, quats, sizes)
                  if cloud is not None else np.full(len(ids), -1, dtype=np.int64))
        out.write_raw(dt.GT_OBJECTS, stamp, dt.encode_objects(stamp, dt.CAMERA_FRAME,
                      dt.ObjectStates(
                          ids=ids, class_names=names, truncation=gt.truncation,
                          occlusion=gt.occlusion, visibility=np.full(len(ids), np.nan),
                          lidar_points=inside, in_image=np.ones(len(ids), dtype=bool))))
        counts["gt"] += len(ids)
        if has_dets:
            det = _wanted(f.detections, classes) if f.detections is not None else None
            _write_detections(out, stamp, det, f.calib)
            counts["det"] += 0 if det is None else int(det.frame.size)
        if has_camera:
            _write_camera(out, stamp, f.camera)
            counts["det"] += 0 if f.camera is None else int(f.camera.frame.size)
    bar.close()


def _write_camera(out: McapWriter, stamp: int, cam: CameraDetections | None) -> None:
    n = 0 if cam is None else int(cam.frame.size)
    scores = np.full((n, len(dt.CLASSES)), np.nan)
    xyxy = np.zeros((0, 4)) if cam is None else cam.xyxy_px
    if cam is not None:
        for i, name in enumerate(cam.class_names):
            scores[i, dt.CLASSES.index(name)] = cam.scores[i]
    out.write_raw(dt.CAMERA_DETECTIONS, stamp, dt.encode_boxes_2d(
        stamp, dt.CAMERA_FRAME, dt.BoxSet2D(xyxy_px=xyxy, scores=scores,
                                           class_names=dt.CLASSES)))


def _write_detections(out: McapWriter, stamp: int, det: KittiLabels | None,
                      calib: KittiCalibration) -> None:
    if det is None:
        det = _empty()
    names = tuple(str(s) for s in det.type_names)
    scores = np.full((len(names), len(dt.CLASSES)), np.nan)
    for i, name in enumerate(names):
        scores[i, dt.CLASSES.index(name)] = det.score[i]
    centres, quats, sizes = boxes_in_lidar(det, calib)
    out.write_raw(dt.LIDAR_DETECTIONS, stamp, dt.encode_boxes_3d(stamp, dt.LIDAR_FRAME,
                  dt.BoxSet3D(centres_m=centres, sizes_lwh_m=sizes, quats_xyzw=quats,
                              scores=scores, class_names=dt.CLASSES)))
    out.write_raw(dt.LIDAR_DETECTIONS_2D, stamp, dt.encode_boxes_2d(
        stamp, dt.CAMERA_FRAME, dt.BoxSet2D(xyxy_px=det.bbox_xyxy, scores=scores,
                                           class_names=dt.CLASSES,
                                           centres_in_camera_m=det.centre_in_camera_m)))


def _empty() -> KittiLabels:
    z = np.zeros(0)
    zi = np.zeros(0, dtype=np.int64)
    return KittiLabels(path="", frame=zi, ids=zi, classes=zi,
                       type_names=np.zeros(0, dtype=np.str_), truncation=z, occlusion=zi,
                       alpha=z, bbox_xyxy=np.zeros((0, 4)), dims_hwl_m=np.zeros((0, 3)),
                       location_in_camera_m=np.zeros((0, 3)), rot_y_rad=z, score=z, line=zi)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise KittiFormatError(path, f"cannot read: {err}") from err


def _decode_png(path: Path, data: bytes) -> npt.NDArray[np.uint8]:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise KittiFormatError(path, "cannot decode the PNG")
    rgb: npt.NDArray[np.uint8] = np.ascontiguousarray(img[:, :, ::-1])
    return rgb


def kitti_tracking_to_mcap(*, labels_path: Path, detections_paths: Sequence[Path],
                           out_path: Path, classes: Sequence[str] = DEFAULT_CLASSES,
                           start_ns: int = START_NS) -> KittiRecordingSummary:
    """The earlier interface: ``.../training/label_02/SEQ.txt`` plus detection files (the
    calibration ``.../training/calib/SEQ.txt`` is read too)."""
    labels_path = Path(labels_path)
    if labels_path.parent.name != "label_02":
        raise ConversionError(f"{labels_path}: expected a tracking label file "
                              "<training>/label_02/<sequence>.txt")
    return kitti_to_mcap(root=labels_path.parent.parent, sequence=labels_path.stem,
                         detections_paths=detections_paths, out_path=out_path, classes=classes,
                         start_ns=start_ns)


def read_seqmap_names(path: Path) -> list[str]:
    """The sequences of a KITTI seqmap (``NNNN empty 000000 FRAMES`` per line)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConversionError(f"{path}: cannot read the seqmap: {err}") from err
    names = []
    for n, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) != 4:
            raise ConversionError(f"{path}:{n}: expected 'SEQUENCE empty START FRAMES', got "
                                  f"{raw!r}")
        names.append(parts[0])
    if not names:
        raise ConversionError(f"{path}: the seqmap lists no sequence")
    return names


def split_files(*, root: Path, sequence: str, detections_dir: Path | None, detector: str,
                camera_dir: Path | None, classes: Sequence[str]
                ) -> tuple[list[Path], list[tuple[Path, str]]]:
    """One sequence's AB3DMOT per-class detection files (``<detector>_<Class>_val/SEQ.txt``)
    and image detection files (``<camera_dir>/<Class>/SEQ.txt``); every named file must exist
    (a class folder that is absent altogether is skipped: RRC has no cyclists)."""
    dets: list[Path] = []
    cams: list[tuple[Path, str]] = []
    for cls in classes:
        if detections_dir is not None:
            folder = detections_dir / f"{detector}_{cls}_val"
            if folder.is_dir():
                dets.append(_need(folder / f"{sequence}.txt", f"{detector} {cls} detection file"))
        if camera_dir is not None and (camera_dir / cls).is_dir():
            cams.append((_need(camera_dir / cls / f"{sequence}.txt", f"camera {cls} detection "
                               "file"), cls))
    if detections_dir is not None and not dets:
        raise ConversionError(f"{detections_dir}: no {detector}_<Class>_val/ folder for "
                              f"{', '.join(classes)}")
    return dets, cams


def kitti_split_to_mcaps(*, root: Path, out_dir: Path, sequences: Sequence[str],
                         detections_dir: Path | None = None, detector: str = "pointrcnn",
                         camera_dir: Path | None = None, classes: Sequence[str] = DEFAULT_CLASSES,
                         overwrite: bool = False) -> list[KittiRecordingSummary]:
    """Every sequence of a split into ``out_dir/SEQ.mcap`` (a progress bar on a terminal).
    All inputs are checked before the first recording is written."""
    from tqdm import tqdm

    from replay.progress import show_bar

    root = Path(root)
    training = root / "training" if (root / "training" / "label_02").is_dir() else root
    plan = []
    for seq in sequences:
        _need(training / "label_02" / f"{seq}.txt", f"sequence {seq}'s label file")
        _need(training / "calib" / f"{seq}.txt", f"sequence {seq}'s calibration file")
        plan.append((seq, *split_files(root=training, sequence=seq,
                                       detections_dir=detections_dir, detector=detector,
                                       camera_dir=camera_dir, classes=classes)))
    out = []
    for seq, dets, cams in tqdm(plan, desc="convert kitti", unit="seq", leave=False,
                                disable=not show_bar()):
        out.append(kitti_to_mcap(root=training, out_path=Path(out_dir) / f"{seq}.mcap",
                                 sequence=seq, detections_paths=dets, classes=classes,
                                 overwrite=overwrite, camera_paths=cams))
    return out


@click.command(name="kitti")
@click.argument("root", required=False,
                type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Recording to write (outside the dataset folder).")
@click.option("--frames", default=None,
              help="Comma-separated frames: object frame names (one recording, 100 ms apart, in "
              "this order) or tracking frame numbers [default: all].")
@click.option("--sequence", "sequences", multiple=True,
              help="Tracking sequence (e.g. 0012); repeat for several (then --out is a folder).")
@click.option("--seqmap", default=None, type=click.Path(exists=True, dir_okay=False,
                                                        path_type=Path),
              help="KITTI seqmap: every sequence it lists, one recording each in the --out "
              "folder.")
@click.option("--detections-dir", default=None,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder of AB3DMOT's per-class folders <detector>_<Class>_val/SEQ.txt.")
@click.option("--detector", default="pointrcnn", show_default=True,
              help="The detector prefix of those folders (pvrcnn, ...).")
@click.option("--camera-detections", "camera_dir", default=None,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder of image detections <Class>/SEQ.txt (frame,x1,y1,x2,y2,score; "
              "RRC) for /detections/camera.")
@click.option("--detections", "detections_paths", multiple=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="AB3DMOT-format detection file (PointRCNN); repeat for each class file.")
@click.option("--class", "classes", multiple=True, default=DEFAULT_CLASSES, show_default=True,
              help="Object types to keep.")
@click.option("--raw-image", is_flag=True, help="Also write /camera/image (sensor_msgs/Image).")
@click.option("--overwrite", is_flag=True, help="Replace an existing recording.")
@click.option("--labels", "labels_path", default=None,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="A tracking label file, <training>/label_02/<sequence>.txt, in place of ROOT "
              "and --sequence.")
def kitti(root: Path | None, out_path: Path, frames: str | None, sequences: tuple[str, ...],
          seqmap: Path | None, detections_dir: Path | None, detector: str,
          camera_dir: Path | None, detections_paths: tuple[Path, ...], classes: tuple[str, ...],
          raw_image: bool, overwrite: bool, labels_path: Path | None) -> None:
    """Convert a KITTI training/ folder (object frames or a tracking sequence) or a raw drive
    folder (2011_09_26_drive_NNNN_sync/) into an MCAP recording with the driving topics; with
    --seqmap (or several --sequence) a tracking split into one recording per sequence."""
    if seqmap is not None or len(sequences) > 1:
        if root is None:
            raise click.UsageError("missing ROOT (a KITTI tracking root or training/ folder)")
        if detections_paths or frames is not None:
            raise click.UsageError("a split takes --detections-dir, not --detections/--frames")
        names = read_seqmap_names(seqmap) if seqmap is not None else []
        names += [s for s in sequences if s not in names]
        done = kitti_split_to_mcaps(root=root, out_dir=out_path, sequences=names,
                                    detections_dir=detections_dir, detector=detector,
                                    camera_dir=camera_dir, classes=classes, overwrite=overwrite)
        for s in done:
            click.echo(f"{s.path}: {s.frames} frames, {s.ground_truth_objects} ground-truth "
                       f"objects, {s.detections} detections, {s.points} points, {s.images} "
                       "images")
        return
    sequence = sequences[0] if sequences else None
    if detections_dir is not None or camera_dir is not None:
        if root is None or sequence is None:
            raise click.UsageError("--detections-dir/--camera-detections need ROOT and "
                                   "--sequence (or --seqmap)")
        training = root / "training" if (root / "training" / "label_02").is_dir() else root
        extra, cams = split_files(root=training, sequence=sequence,
                                  detections_dir=detections_dir, detector=detector,
                                  camera_dir=camera_dir, classes=classes)
        s = kitti_to_mcap(root=training, out_path=out_path, sequence=sequence,
                          detections_paths=[*detections_paths, *extra], classes=classes,
                          raw_image=raw_image, overwrite=overwrite, camera_paths=cams)
        click.echo(f"{s.path}: {s.layout} layout, {s.frames} frames, {s.ground_truth_objects} "
                   f"ground-truth objects, {s.detections} detections")
        return
    if labels_path is not None:
        if root is not None:
            raise click.UsageError("give ROOT or --labels, not both")
        if labels_path.parent.name != "label_02":
            raise click.UsageError(f"--labels: {labels_path} is not in a label_02/ folder")
        root, sequence = labels_path.parent.parent, labels_path.stem
    if root is None:
        raise click.UsageError("missing ROOT (a KITTI training/ folder)")
    from replay.convert.kitti_raw import is_raw_drive, raw_command

    if is_raw_drive(root):  # a raw drive folder (replay/convert/kitti_raw.py)
        raw_command(root, out_path, overwrite=overwrite, frames=frames)
        return
    s = kitti_to_mcap(root=root, out_path=out_path,
                      frames=None if frames is None else [f.strip() for f in frames.split(",")],
                      sequence=sequence, detections_paths=detections_paths, classes=classes,
                      raw_image=raw_image, overwrite=overwrite)
    note = "" if s.static_calibration else ", per-frame calibrations on /tf"
    click.echo(f"{s.path}: {s.layout} layout, {s.frames} frames, {s.ground_truth_objects} "
               f"ground-truth objects, {s.detections} detections, {s.points} points, "
               f"{s.images} images{note}")


if __name__ == "__main__":
    kitti()
