"""The camera board detector and PnP on the tool's two real images and on rendered ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.image import board_pose_pnp, detect_circles, read_intrinsics
from replay.simulate.rig import CAMERAS, rig_world
from replay.simulate.rig_render import render_image


@pytest.mark.shared
@pytest.mark.parametrize(("index", "max_px", "rim_px"), [(1, 0.3, 0.6), (2, 0.5, 0.9)])
def test_real_images_four_circles_and_pnp(shared_dir: Path, index: int, max_px: float,
                                          rim_px: float) -> None:
    import cv2

    folder = shared_dir / "calibration" / "tudelft_example"
    intr = read_intrinsics(folder / "mono_intrinsics.ini")
    assert (intr.width, intr.height) == (1936, 1216)
    image = cv2.imread(str(folder / f"mono_example_image{index}.png"))
    det = detect_circles(image)
    assert det.centres_px is not None and det.radii_px is not None, det.reason
    c = det.centres_px
    assert c[0, 0] < c[1, 0] and c[2, 0] < c[3, 0]  # left before right
    assert c[0, 1] < c[2, 1] and c[1, 1] < c[3, 1]  # top before bottom
    pnp = board_pose_pnp(c, intr)
    # Measured: 0.18 px (image 1, board 4.2 m away), 0.40 px (image 2, 3.4 m).
    assert pnp.reprojection_px < max_px
    assert 2.5 < float(np.linalg.norm(pnp.translation_m)) < 5.0
    sides = np.linalg.norm(pnp.centres_in_camera[[0, 2, 0, 1]] - pnp.centres_in_camera[[1, 3, 2,
                                                                                        3]],
                           axis=1)
    assert sides == pytest.approx(0.24, abs=1e-6)
    # The hole outlines fitted to the 4 × 64 edge points: measured 0.49 px (image 1) and
    # 0.76 px (image 2) RMS off the projected rims; the pose moves 1 cm, the centres 0.1-0.7 px.
    fit = board_pose_pnp(c, intr, edges_px=det.edges_px)
    assert fit.centres_px is not None
    assert fit.reprojection_px < rim_px
    assert float(np.linalg.norm(fit.translation_m - pnp.translation_m)) < 0.02


def test_rendered_centres_to_a_fraction_of_a_pixel() -> None:
    from fusion.calibration.detections import Intrinsics

    world = rig_world(seed=0, locations=12)
    cam = world.camera
    intr = Intrinsics(width=cam.width, height=cam.height, k=cam.k, dist=np.array(cam.dist))
    rng = np.random.default_rng(0)
    ellipse, fitted = [], []
    for i in range(12):
        for name in CAMERAS:
            if not world.camera_sees(name, i):
                continue
            det = detect_circles(render_image(world, name, world.boards[i], rng))
            assert det.centres_px is not None, (i, name, det.reason)
            true = cam.project(world.in_sensor(name, world.board_centres(i)))
            ellipse.append(np.linalg.norm(det.centres_px - true, axis=1))
            pnp = board_pose_pnp(det.centres_px, intr, edges_px=det.edges_px)
            assert pnp.centres_px is not None
            fitted.append(np.linalg.norm(pnp.centres_px - true, axis=1))
    ell, fit = np.concatenate(ellipse), np.concatenate(fitted)
    assert len(ell) >= 40
    # The centre of a tilted circle's image is not the centre of its ellipse (boards turned
    # 8-25°, 2.3-5 m away: 0.16 px RMS, 0.32 px at worst); the hole outlines fitted with the
    # pose project the true centres: measured 0.035 px RMS, 0.063 px at worst.
    assert 0.08 < float(np.sqrt(np.mean(ell**2))) < 0.25
    assert float(np.sqrt(np.mean(fit**2))) < 0.06
    assert float(fit.max()) < 0.12


def test_a_hole_cut_by_the_image_border_keeps_its_inner_rim() -> None:
    from fusion.calibration.detections import Intrinsics

    # seed 0, location 20 of the sweep in camera3: the top-left hole's centre 15 px from the
    # left border, its rim (20 px radius) past it. The rays that leave the image read
    # replicated border pixels; with them the outline fit was 0.52-0.59 px RMS and the centres
    # 10-19 mm off in 3D (measured over 3 noise draws); without them 0.15 px and 2-3 mm.
    world = rig_world(seed=0, locations=30)
    cam = world.camera
    intr = Intrinsics(width=cam.width, height=cam.height, k=cam.k, dist=np.array(cam.dist))
    true_m = world.in_sensor("camera3", world.board_centres(20))
    true_px = cam.project(true_m)
    assert true_px[0, 0] < 16 and not world.camera_sees("camera3", 20)
    rng = np.random.default_rng(1)
    for _ in range(3):
        det = detect_circles(render_image(world, "camera3", world.boards[20], rng))
        assert det.centres_px is not None, det.reason
        assert 40 <= len(det.edges_px[0]) < 60 and [len(e) for e in det.edges_px[1:]] == [64] * 3
        pnp = board_pose_pnp(det.centres_px, intr, edges_px=det.edges_px)
        assert pnp.centres_px is not None
        assert pnp.reprojection_px < 0.25
        assert float(np.linalg.norm(pnp.centres_px - true_px, axis=1).max()) < 0.1
        assert float(np.linalg.norm(pnp.centres_in_camera - true_m, axis=1).max()) < 0.005


def test_no_board_is_a_reason_not_a_crash() -> None:
    det = detect_circles(np.full((240, 320), 128, dtype=np.uint8))
    assert det.centres_px is None and "round dark blobs" in det.reason
