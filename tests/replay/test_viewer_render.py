"""What users see: the ``.rrd`` files the tool writes, opened in the Rerun viewer itself
(headless; skipped where no graphics adapter exists), with no error in the viewer's log — no
frame defined by two entities — and a connected TF tree."""

from __future__ import annotations

from pathlib import Path

import pytest
from scenes import write_nav2_scene
from viewer_helpers import TF_DUPLICATE, headless_viewer, render

from replay.cli import main

pytestmark = pytest.mark.slow


def _edges(graph: dict[str, object]) -> dict[str, str]:
    edges = graph.get("edges", [])
    assert isinstance(edges, list)
    return {str(e["child"]): str(e["parent"]) for e in edges}


def test_viewer_shows_the_tool_s_rrds_without_errors(tmp_path: Path, shipped_dir: Path) -> None:
    nav2_mcap = write_nav2_scene(tmp_path / "nav2.mcap")
    nav2 = tmp_path / "nav2.rrd"
    assert main(["view", str(nav2_mcap), "--rrd", str(nav2)]) == 0
    shipped = tmp_path / "indoor.rrd"
    assert main(["view", str(shipped_dir / "indoor_test.mcap"), "--rrd", str(shipped)]) == 0
    clip = tmp_path / "clip.rrd"
    example = Path(__file__).resolve().parents[2] / "examples" / "pipelines" / "scan_clip.toml"
    assert main(["run", str(example), "--rrd", str(clip)]) == 0
    with headless_viewer() as viewer:
        for rrd in (nav2, shipped, clip):
            shown = render(viewer, rrd, tmp_path / f"{rrd.stem}.png")
            assert not [e for e in shown.errors if TF_DUPLICATE in e], rrd.name
            assert shown.errors == [], (rrd.name, shown.errors)
            assert (tmp_path / f"{rrd.stem}.png").stat().st_size > 10_000
            parents = _edges(shown.graph)
            if rrd is nav2:
                # the Nav2-style static tree, child before parent in its message, is connected
                for child, parent in (("oakd_rgb_camera_frame", "oakd_link"),
                                      ("oakd_link", "base_link"), ("rplidar_link", "shell_link"),
                                      ("base_footprint", "odom"), ("odom", "map")):
                    assert parents[child] == parent
                assert "stamp" not in shown.timelines  # sim-time stamps: on log_time


def test_viewer_projects_a_kitti_raw_drive_s_cloud_on_its_cameras(tmp_path: Path) -> None:
    """``view`` of a converted KITTI raw drive: the cameras' pinholes, the images in 3D and the
    cloud in each camera's 2D view, with no error in the viewer."""
    from test_convert_kitti_raw import make_drive

    from replay.convert.kitti_raw import kitti_raw_to_mcap

    drive = make_drive(tmp_path / "k", image_size=(1242, 375))
    mcap = tmp_path / "drive.mcap"
    kitti_raw_to_mcap(drive=drive, out_path=mcap)
    rrd = tmp_path / "drive.rrd"
    assert main(["view", str(mcap), "--rrd", str(rrd)]) == 0
    with headless_viewer() as viewer:
        shown = render(viewer, rrd, tmp_path / "drive.png")
    assert shown.errors == []
    parents = _edges(shown.graph)
    for camera in ("camera_00", "camera_02", "camera"):
        assert parents[f"{camera}/image"] == camera  # the pinhole, in the transform graph
    assert parents["camera_02"] == "camera_00" and parents["camera_00"] == "lidar"
