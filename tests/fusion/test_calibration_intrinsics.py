"""Zhang intrinsics on the rig simulator's checkerboard views (the true camera known), the
CameraInfo YAML, the command and its bad inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.errors import CalibrationError, DetectionError
from fusion.calibration.image import read_intrinsics
from fusion.calibration.intrinsics import (
    Pattern,
    calibrate_intrinsics,
    camera_info_yaml,
    find_pattern,
)
from replay.cli import main
from replay.simulate.rig import Camera
from replay.simulate.rig_render import render_checkerboard


@pytest.fixture(scope="module")
def views() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(11)
    return [(f"view{i}", render_checkerboard(Camera(), rng)) for i in range(8)]


def test_recovers_the_simulated_camera(views: list[tuple[str, np.ndarray]]) -> None:
    # true: f 600 px, centre (319.5, 239.5), k1 -0.12, k2 0.05, p1 5e-4, p2 -3e-4; measured
    # (k3 fixed at 0): f 603.1 ± 1.0 px, centre (320.6, 239.7) ± 0.9 px, k1 -0.121, k2 0.068,
    # RMS 0.09 px. 8 views of a 54 × 36 cm board at 0.8-1.4 m leave f and the distance to the
    # board correlated: other seeds give f 600.4-600.8.
    res = calibrate_intrinsics(views, Pattern())
    k, d = res.intrinsics.k, res.intrinsics.dist
    assert (res.intrinsics.width, res.intrinsics.height) == (640, 480)
    assert k[0, 0] == pytest.approx(600.0, abs=5.0) and k[1, 1] == pytest.approx(600.0, abs=5.0)
    assert k[0, 2] == pytest.approx(319.5, abs=2.0) and k[1, 2] == pytest.approx(239.5, abs=2.0)
    assert d[0] == pytest.approx(-0.12, abs=0.02) and d[4] == 0.0
    assert res.rms_px < 0.2
    assert res.per_view_px.shape == (8,) and res.views == tuple(n for n, _ in views)
    assert np.all(res.std_k > 0) and np.all(res.std_k < 3.0)
    assert res.std_dist.shape == (5,)
    # where the views put the board (the middle of the image) the model maps rays as the true
    # camera to 1.7 px (the focal length's 0.5 %)
    xx, yy = np.meshgrid(np.linspace(-0.2, 0.2, 5), np.linspace(-0.15, 0.15, 5))
    rays = np.stack([xx.ravel(), yy.ravel(), np.ones(xx.size)], axis=1)
    assert np.abs(res.intrinsics.project(rays) - Camera().project(rays)).max() < 2.5


def test_camera_info_yaml_reads_back(views: list[tuple[str, np.ndarray]],
                                     tmp_path: Path) -> None:
    res = calibrate_intrinsics(views, Pattern())
    path = tmp_path / "camera1.yaml"
    path.write_text(camera_info_yaml(res, camera_name="camera1"))
    back = read_intrinsics(path)
    assert np.allclose(back.k, res.intrinsics.k, rtol=1e-8)
    assert np.allclose(back.dist, res.intrinsics.dist, rtol=1e-8)
    text = path.read_text()
    assert "camera_name: camera1" in text and "distortion_model: plumb_bob" in text
    assert "# per view (px): view0 " in text


def test_circle_grid_points() -> None:
    import cv2

    img = np.full((480, 640), 255, np.uint8)
    for j in range(5):
        for i in range(7):
            cv2.circle(img, (100 + 60 * i, 100 + 60 * j), 15, 0, -1, lineType=cv2.LINE_AA)
    found = find_pattern(img, Pattern(kind="circles", cols=7, rows=5, spacing_m=0.05))
    assert found is not None and found.shape == (35, 2)
    assert np.abs(found[0] - [100, 100]).max() < 0.5
    assert find_pattern(img, Pattern(kind="checkerboard")) is None
    pts = Pattern(kind="acircles", cols=4, rows=3, spacing_m=0.1).object_points()
    assert pts[4].tolist() == pytest.approx([0.05, 0.05, 0.0])


def test_the_command_and_its_bad_inputs(views: list[tuple[str, np.ndarray]], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    folder = tmp_path / "views"
    folder.mkdir()
    for name, img in views[:5]:
        cv2.imwrite(str(folder / f"{name}.png"), img)
    cv2.imwrite(str(folder / "blank.png"), np.full((480, 640), 128, np.uint8))
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", "intrinsics", str(folder), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "5 of 6 views" in text and "rejected blank.png: no 9 × 6 checkerboard found" in text
    assert read_intrinsics(out).k[0, 0] == pytest.approx(600.0, abs=5.0)
    few = [str(folder / "view0.png"), str(folder / "view1.png"), str(folder / "blank.png")]
    assert main(["calibrate", "intrinsics", *few, "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert "the 9 × 6 checkerboard is in 2 of 3 images; calibration needs at least 3" in err
    assert not (tmp_path / "x.yaml").exists()
    (tmp_path / "bad.png").write_text("not an image")
    assert main(["calibrate", "intrinsics", str(tmp_path / "bad.png"), "--out",
                 str(tmp_path / "x.yaml")]) == 2
    assert "bad.png: not an image" in capsys.readouterr().err
    assert main(["calibrate", "intrinsics", str(tmp_path / "rig.mcap"), "--out",
                 str(tmp_path / "x.yaml")]) == 2
    assert "a recording needs --topic" in capsys.readouterr().err
    with pytest.raises(CalibrationError, match="needs at least 2 × 2 points"):
        Pattern(cols=1)
    with pytest.raises(DetectionError, match="no images"):
        calibrate_intrinsics([], Pattern())
