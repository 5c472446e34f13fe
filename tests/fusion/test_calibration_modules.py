"""The stereo and radar board modules on single messages built with the writer's typestore (the
rig simulator has neither sensor)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from fusion.calibration.modules import (
    BoardCameraModule,
    BoardCameraParams,
    BoardRadarModule,
    BoardRadarParams,
    BoardStereoModule,
)
from fusion.errors import FusionError
from replay.module import ModuleFrame
from replay.products import BoardDetection
from replay.simulate.rig import OPTICAL, Camera, Mount, RigWorld, rot_rpy
from replay.simulate.rig_messages import RigMessages
from replay.simulate.rig_render import render_image
from replay.sources.base import Message
from replay.sources.typestores import new_ros2_typestore

STAMP = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def msgs() -> RigMessages:
    return RigMessages(new_ros2_typestore())


def _wrap(msg: Any, topic: str, msgtype: str) -> Message:
    return Message(topic=topic, msgtype=msgtype, log_time_ns=STAMP, stamp_ns=STAMP, data=msg)


def test_stereo_centres_are_triangulated(msgs: RigMessages) -> None:
    cam = Camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0))  # a rectified pair
    base = rot_rpy(0.0, 0.0, 0.0) @ OPTICAL
    left = Mount(frame_id="left", rotation=base, translation_m=np.array([0.0, 0.1, 1.4]))
    right = Mount(frame_id="right", rotation=base, translation_m=np.array([0.0, -0.1, 1.4]))
    r_board = np.stack([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]], axis=1)
    board = (r_board @ rot_rpy(*np.radians([10.0, 15.0, 3.0])), np.array([3.5, 0.2, 1.5]))
    world = RigWorld(truth={"left": left, "right": right}, nominal={}, camera=cam,
                     boards=(board,), seed=0)
    rng = np.random.default_rng(0)
    images = {n: render_image(world, n, board, rng) for n in ("left", "right")}
    info_l = msgs.camera_info(STAMP, "left", cam)
    info_r = msgs.camera_info(STAMP, "right", cam)
    p_r = np.asarray(info_r.p, dtype=np.float64).reshape(3, 4).copy()
    p_r[0, 3] = -cam.fx * 0.2  # the right camera 20 cm along the left one's x
    info_r.p = p_r.reshape(-1)
    inputs = {"left": _wrap(msgs.image(STAMP, "left", images["left"]), "/l", "Image"),
              "right": _wrap(msgs.image(STAMP, "right", images["right"]), "/r", "Image"),
              "left_info": _wrap(info_l, "/li", "CameraInfo"),
              "right_info": _wrap(info_r, "/ri", "CameraInfo")}
    module = BoardStereoModule()
    out = module.step(ModuleFrame(index=0, stamp_ns=STAMP, inputs=inputs))
    det = out["board"]
    assert isinstance(det, BoardDetection) and det.found, det.reason
    h = 0.12
    local = np.array([[-h, h, 0.0], [h, h, 0.0], [-h, -h, 0.0], [h, -h, 0.0]])
    true = world.in_sensor("left", local @ board[0].T + board[1])
    # measured: 0.6-5.3 mm at 3.5 m (with a 20 cm baseline, 0.1 px of disparity is 10 mm of
    # depth there; these are ellipse centres, with their perspective bias)
    assert np.linalg.norm(det.centres_m - true, axis=1).max() < 0.012
    assert module.step(ModuleFrame(index=1, stamp_ns=STAMP, inputs=inputs)) == {}  # seen


def _depth_image(msgs: RigMessages, world: RigWorld, name: str, index: int,
                 rng: np.random.Generator, *, noise_m: float) -> Any:
    """A 16UC1 depth image (mm) registered to camera ``name``: the plate ray-cast through the
    camera's own pixel rays, nothing (0) in the holes and off the plate."""
    from replay.simulate.rig_render import _board_mask, _hit_plane, _pixel_rays

    m = world.truth[name]
    r_b, t_b = world.boards[index]
    rays = _pixel_rays(world.camera, 1)
    s, u, v = _hit_plane(m.translation_m, rays @ m.rotation.T, r_b, t_b)
    z = np.where((s > 0) & _board_mask(u, v), s, 0.0)  # rays have z = 1: s is the depth
    z = np.where(z > 0, z + rng.normal(0.0, noise_m, z.shape), 0.0)
    mm = np.rint(z * 1000).astype("<u2")
    h, w = mm.shape
    return msgs.t["sensor_msgs/msg/Image"](
        header=msgs.header(STAMP, m.frame_id), height=h, width=w, encoding="16UC1",
        is_bigendian=0, step=2 * w, data=mm.view(np.uint8).reshape(-1))


def test_camera_centres_from_a_registered_depth_image(msgs: RigMessages) -> None:
    from replay.simulate.rig import rig_world

    world = rig_world(seed=0, locations=12)
    rng = np.random.default_rng(0)
    errors, pnp_errors = [], []
    for index in range(12):
        if not world.camera_sees("camera2", index):
            continue
        inputs = {"image": _wrap(msgs.image(STAMP, "c2", render_image(
                      world, "camera2", world.boards[index], rng)), "/c2", "Image"),
                  "camera_info": _wrap(msgs.camera_info(STAMP, "c2", world.camera), "/ci",
                                       "CameraInfo")}
        true = world.in_sensor("camera2", world.board_centres(index))
        plain = BoardCameraModule(BoardCameraParams(sensor="camera2")).step(
            ModuleFrame(index=0, stamp_ns=STAMP, inputs=inputs))["board"]
        inputs["depth"] = _wrap(_depth_image(msgs, world, "camera2", index, rng,
                                             noise_m=0.005), "/d", "Image")
        det = BoardCameraModule(BoardCameraParams(sensor="camera2")).step(
            ModuleFrame(index=0, stamp_ns=STAMP, inputs=inputs))["board"]
        assert isinstance(det, BoardDetection) and det.found, det.reason
        assert isinstance(plain, BoardDetection) and plain.found
        assert det.camera_k.shape != (3, 3)  # accumulated as 3D centres, not by PnP
        errors.append(np.linalg.norm(det.centres_m - true, axis=1))
        pnp_errors.append(np.linalg.norm(plain.centres_m - true, axis=1))
    err = np.concatenate(errors)
    assert len(err) >= 16
    # measured with 5 mm of white depth noise per pixel (and mm rounding) over 7 locations ×
    # 4 centres: 0.24 mm RMS, 0.37 mm at worst (a plane from thousands of pixels; a real depth
    # camera's errors are not white); PnP from the same images: 2.6 mm RMS, 5.2 mm at worst
    assert float(np.sqrt(np.mean(err**2))) < 0.001 and float(err.max()) < 0.002
    assert float(np.sqrt(np.mean(err**2))) < 0.5 * float(np.sqrt(np.mean(np.concatenate(
        pnp_errors)**2)))


def test_depth_images_that_do_not_fit(msgs: RigMessages) -> None:
    from replay.simulate.rig import rig_world

    world = rig_world(seed=0, locations=12)
    index = next(i for i in range(12) if world.camera_sees("camera2", i))
    rng = np.random.default_rng(0)
    image = _wrap(msgs.image(STAMP, "c2", render_image(world, "camera2", world.boards[index],
                                                       rng)), "/c2", "Image")
    info = _wrap(msgs.camera_info(STAMP, "c2", world.camera), "/ci", "CameraInfo")
    depth = _depth_image(msgs, world, "camera2", index, rng, noise_m=0.0)

    def step(d: Any) -> BoardDetection:
        out = BoardCameraModule(BoardCameraParams(sensor="camera2")).step(ModuleFrame(
            index=0, stamp_ns=STAMP,
            inputs={"image": image, "camera_info": info, "depth": _wrap(d, "/d", "Image")}))
        det = out["board"]
        assert isinstance(det, BoardDetection)
        return det

    empty = msgs.t["sensor_msgs/msg/Image"](
        header=depth.header, height=depth.height, width=depth.width, encoding="16UC1",
        is_bigendian=0, step=depth.step, data=np.zeros_like(depth.data))
    assert "0 depth pixels on the plate around the holes" in step(empty).reason
    rough = _depth_image(msgs, world, "camera2", index, rng, noise_m=0.2)
    assert "not planar" in step(rough).reason
    small = msgs.t["sensor_msgs/msg/Image"](
        header=depth.header, height=10, width=10, encoding="16UC1", is_bigendian=0, step=20,
        data=np.zeros(200, dtype=np.uint8))
    with pytest.raises(FusionError, match="the depth image is 10×10, the image 640×480"):
        step(small)
    rgb = msgs.t["sensor_msgs/msg/Image"](
        header=depth.header, height=10, width=10, encoding="rgb8", is_bigendian=0, step=30,
        data=np.zeros(300, dtype=np.uint8))
    with pytest.raises(FusionError, match="depth image encoding 'rgb8'"):
        step(rgb)


def _targets(msgs: RigMessages, points: list[tuple[float, float, float, float]]) -> Message:
    store = msgs.t
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rcs", "<f4")])
    arr = np.array(points, dtype=np.float32).view(dt).reshape(-1)
    fields = [store["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
              for i, n in enumerate(("x", "y", "z", "rcs"))]
    msg = store["sensor_msgs/msg/PointCloud2"](
        header=msgs.header(STAMP, "radar"), height=1, width=len(points), fields=fields,
        is_bigendian=False, point_step=16, row_step=16 * len(points),
        data=arr.view(np.uint8).copy(), is_dense=True)
    return _wrap(msg, "/radar/targets", "sensor_msgs/msg/PointCloud2")


def test_radar_picks_the_strongest_reflector_near_the_board(msgs: RigMessages) -> None:
    # the board 4 m ahead facing the radar: its reflector 10.5 cm behind the centres' mean
    h = 0.12
    centres = np.array([[4.0, h, h], [4.0, -h, h], [4.0, h, -h], [4.0, -h, -h]])
    board = BoardDetection(stamp_ns=STAMP, frame_id="radar", sensor="lidar1", kind="lidar",
                           centres_m=centres)
    targets = _targets(msgs, [(4.1, 0.02, 0.0, 10.0), (7.0, -3.0, 0.0, 30.0),
                              (4.3, 0.4, 0.0, 5.0)])
    module = BoardRadarModule(BoardRadarParams(sensor="radar1", strength_field="rcs"))
    det = module.step(ModuleFrame(index=0, stamp_ns=STAMP,
                                  inputs={"targets": targets, "board": board}))["board"]
    assert isinstance(det, BoardDetection) and det.kind == "radar"
    assert det.centres_m.shape == (1, 3)
    assert det.centres_m[0].tolist() == pytest.approx([4.1, 0.02, 0.0], abs=1e-6)
    module.reset()
    det = module.step(ModuleFrame(index=0, stamp_ns=STAMP, inputs={"targets": targets}))["board"]
    assert isinstance(det, BoardDetection)
    assert det.centres_m[0, :2].tolist() == pytest.approx([7.0, -3.0])  # strongest overall
    module = BoardRadarModule(BoardRadarParams(strength_field="snr"))
    with pytest.raises(FusionError, match="no field 'snr' to rank the targets by"):
        module.step(ModuleFrame(index=0, stamp_ns=STAMP, inputs={"targets": targets}))
    far = _targets(msgs, [(9.0, 3.0, 0.0, 1.0)])
    module = BoardRadarModule()
    det = module.step(ModuleFrame(index=0, stamp_ns=STAMP,
                                  inputs={"targets": far, "board": board}))["board"]
    assert isinstance(det, BoardDetection)
    assert not det.found and det.reason == "no radar target near the board"
    assert math.isclose(module.params.gate_m, 0.5)
