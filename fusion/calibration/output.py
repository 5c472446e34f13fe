"""Writing a calibration: ``calibration.json`` (read back by pipelines through
:func:`replay.calibration.load_calibration`), a YAML of the transforms, a URDF snippet of fixed
joints, and ``tf_static.mcap`` (one latched ``/tf_static`` message to merge with a recording).

Every file is written under a temporary name and renamed; ``calibration.json`` comes last, so a
folder holding it is complete.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fusion.calibration.errors import CalibrationError
from fusion.calibration.geometry import quat_of_matrix
from fusion.calibration.result import Calibration, SensorPose

__all__ = ["rpy_of_matrix", "urdf_text", "write_calibration", "yaml_text"]

F64 = npt.NDArray[np.float64]


def rpy_of_matrix(r: F64) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (URDF, ROS)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    else:
        roll = math.atan2(-float(r[1, 2]), float(r[1, 1]))
        yaw = 0.0
    return roll, pitch, yaw


def _write(path: Path, text: str | None = None, writer: Callable[[Path], None] | None = None) \
        -> None:
    tmp = path.with_name(path.name + ".partial")
    if writer is not None:
        writer(tmp)
    else:
        tmp.write_text(text or "")
    os.replace(tmp, path)


def _children(calib: Calibration) -> list[SensorPose]:
    return [p for n, p in calib.sensors.items() if n != calib.reference]


def yaml_text(calib: Calibration) -> str:
    """The transforms as YAML: per sensor its parent (the reference's frame), translation,
    quaternion and roll/pitch/yaw."""
    lines = [f"# {calib.method} calibration; p_parent = R p_child + t",
             f"reference: {calib.reference}", f"reference_frame: {calib.reference_frame}",
             f"method: {calib.method}", "sensors:"]
    for p in calib.sensors.values():
        rpy = rpy_of_matrix(p.rotation)
        lines += [
            f"  {p.name}:",
            f"    parent: {calib.reference_frame}",
            f"    child: {p.frame_id}",
            f"    translation_m: [{', '.join(f'{v:.9f}' for v in p.translation_m)}]",
            f"    rotation_xyzw: [{', '.join(f'{v:.12f}' for v in p.rotation_xyzw)}]",
            f"    rpy_rad: [{', '.join(f'{v:.12f}' for v in rpy)}]",
            f"    translation_std_m: [{', '.join(f'{v:.6g}' for v in p.translation_std_m)}]",
            f"    rotation_std_deg: [{', '.join(f'{v:.6g}' for v in p.rotation_std_deg)}]",
        ]
    if calib.reference_in_base is not None:
        rb, tb = calib.reference_in_base
        lines += [f"base_frame: {calib.base_frame}", "reference_in_base:",
                  f"  parent: {calib.base_frame}", f"  child: {calib.reference_frame}",
                  f"  translation_m: [{', '.join(f'{v:.9f}' for v in tb)}]",
                  f"  rotation_xyzw: [{', '.join(f'{v:.12f}' for v in quat_of_matrix(rb))}]",
                  f"  rpy_rad: [{', '.join(f'{v:.12f}' for v in rpy_of_matrix(rb))}]"]
    lines.append("rmse_m:")
    lines += [f"  {k}: {v:.9f}" for k, v in calib.rmse_m.items()]
    return "\n".join(lines) + "\n"


def urdf_text(calib: Calibration) -> str:
    """Fixed joints from the reference's link to each sensor's link, to paste into a URDF."""
    out = [f"<!-- {calib.method} calibration, reference {calib.reference} -->"]
    for parent, child, r, t in _edges(calib):
        xyz = " ".join(f"{v:.9f}" for v in t)
        rpy = " ".join(f"{v:.12f}" for v in rpy_of_matrix(r))
        out += [
            f'<joint name="{parent}_to_{child}" type="fixed">',
            f'  <parent link="{parent}"/>',
            f'  <child link="{child}"/>',
            f'  <origin xyz="{xyz}" rpy="{rpy}"/>',
            "</joint>",
        ]
    return "\n".join(out) + "\n"


def _edges(calib: Calibration) -> list[tuple[str, str, F64, F64]]:
    """(parent, child, R, t) of every transform written: base → reference (with a base
    frame), reference → each other sensor."""
    out = []
    if calib.reference_in_base is not None:
        out.append((calib.base_frame, calib.reference_frame, *calib.reference_in_base))
    out += [(calib.reference_frame, p.frame_id, p.rotation, p.translation_m)
            for p in _children(calib)]
    return out


def _write_tf_static(calib: Calibration, path: Path, stamp_ns: int) -> None:
    from replay.sources.writer import McapWriter

    writer = McapWriter(path, overwrite=True)
    with writer:
        writer.add_topic("/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
        t = writer.typestore.types
        stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                                 nanosec=stamp_ns % 1_000_000_000)
        transforms = []
        for parent, child, r, tr in _edges(calib):
            q = [float(v) for v in quat_of_matrix(r)]
            transforms.append(t["geometry_msgs/msg/TransformStamped"](
                header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=parent),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](
                        x=float(tr[0]), y=float(tr[1]), z=float(tr[2])),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                )))
        writer.write("/tf_static", stamp_ns, t["tf2_msgs/msg/TFMessage"](transforms=transforms))


def write_calibration(calib: Calibration, out_dir: str | os.PathLike[str], *,
                      stamp_ns: int = 0) -> dict[str, Path]:
    """Write ``calibration.json``, ``calibration.yaml``, ``calibration.urdf`` and
    ``tf_static.mcap`` into ``out_dir`` (created); returns the paths."""
    folder = Path(out_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CalibrationError(f"{folder}: cannot create the output folder ({err.strerror})") \
            from None
    frames = [p.frame_id for p in calib.sensors.values()]
    if len(set(frames)) != len(frames):
        raise CalibrationError(f"{folder}: two sensors share a frame id ({', '.join(frames)})")
    if calib.reference_in_base is not None and calib.base_frame in frames:
        raise CalibrationError(f"{folder}: the base frame {calib.base_frame!r} is a sensor's "
                               "frame")
    paths = {
        "yaml": folder / "calibration.yaml",
        "urdf": folder / "calibration.urdf",
        "tf_static": folder / "tf_static.mcap",
        "json": folder / "calibration.json",
    }
    _write(paths["yaml"], yaml_text(calib))
    _write(paths["urdf"], urdf_text(calib))
    paths["tf_static"].unlink(missing_ok=True)
    _write_tf_static(calib, paths["tf_static"], stamp_ns)
    _write(paths["json"], json.dumps(calib.as_dict(), indent=2) + "\n")
    return paths
