"""End to end on a short simulated rig run: ``simulate rig`` → ``calibrate detect`` →
``calibrate solve`` (MCPE, FCPE, PSE) → errors against ``/ground_truth/tf_static`` in the
report's table (``metrics calibration``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.detections import read_detections
from replay.cli import main
from replay.simulate.rig import RigWorld, rig_world

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "calibration" / "rig.toml"
LOCATIONS = 8


@dataclass
class RigRun:
    recording: Path
    detections: Path
    rrd: Path
    world: RigWorld
    out: str


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory: pytest.TempPathFactory) -> RigRun:
    import contextlib
    import io

    root = tmp_path_factory.mktemp("rig")
    rec = root / "rig.mcap"
    assert main(["simulate", "rig", "--locations", str(LOCATIONS), "--still-s", "1.2",
                 "--move-s", "0.6", "--checkerboard-views", "4", "--out", str(rec)]) == 0
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["calibrate", "detect", str(rec), "--config", str(EXAMPLE), "--out",
                     str(root / "dets.parquet"), "--rrd", str(root / "dets.rrd")])
    assert code == 0
    return RigRun(recording=rec, detections=root / "dets.parquet", rrd=root / "dets.rrd",
                  world=rig_world(seed=0, locations=LOCATIONS), out=buf.getvalue())


@pytest.mark.slow
def test_detect_finds_every_location(rig_run: RigRun) -> None:
    assert f"{LOCATIONS} board locations" in rig_run.out
    assert "rejected (lidar1: board moving or still too briefly)" in rig_run.out
    dets = read_detections(rig_run.detections)
    assert dets.n_locations == LOCATIONS
    world = rig_run.world
    lidar = dets.sensor("lidar1")
    assert lidar.seen.all()
    for name, key in (("lidar1", "lidar"), ("depth1", "depth"), ("camera2", "camera2"),
                      ("camera3", "camera3")):
        s = dets.sensor(name)
        seen = np.flatnonzero(s.seen)
        assert seen.size >= 3, name
        err = [np.linalg.norm(s.points[i] - world.in_sensor(key, world.board_centres(int(i))),
                              axis=1).max() for i in seen]
        # measured: LiDAR ≤ 6 mm, depth ≤ 5 mm, cameras (PnP on averaged centres) ≤ 9 mm
        assert max(err) < 0.015, (name, err)
    cam = dets.sensor("camera2")
    assert cam.intrinsics is not None and cam.pixels is not None
    true_px = world.camera.project(world.in_sensor("camera2", world.board_centres(
        int(np.flatnonzero(cam.seen)[0]))))
    assert np.abs(cam.pixels[np.flatnonzero(cam.seen)[0]] - true_px).max() < 0.3


@pytest.mark.slow
def test_detections_are_logged_over_images_and_clouds(rig_run: RigRun) -> None:
    import rerun as rr

    from replay.rerun_sink import verify_rrd

    verify_rrd(rig_run.rrd)
    entities = {chunk.entity_path for chunk in rr.chunk.RrdReader(rig_run.rrd).stream()}
    assert {"/modules/board_camera2/board", "/modules/board_lidar1/board/centres",
            "/modules/board_lidar1/board/holes", "/modules/board_lidar1/board/cloud",
            "/modules/board_depth1/board/edges", "/modules/board_camera2/board/status"} \
        <= entities


@pytest.mark.slow
def test_end_to_end_methods_against_the_truth(rig_run: RigRun, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    import json

    folders = []
    for method in ("mcpe", "fcpe", "pse"):
        out = tmp_path / method
        assert main(["calibrate", "solve", str(rig_run.detections), "--method", method,
                     "--out", str(out)]) == 0
        folders.append(str(out))
    capsys.readouterr()
    table = tmp_path / "table.md"
    assert main(["metrics", "calibration", str(rig_run.recording), *folders, "--out",
                 str(table)]) == 0
    text = table.read_text()
    assert text.splitlines()[0].startswith("| Strategy | Rotation error: mean (°)")
    assert [ln.split("|")[1].strip() for ln in text.splitlines()[2:5]] == ["mcpe", "fcpe", "pse"]
    assert (tmp_path / "table.tex").read_text().count(r"\\") >= 5
    capsys.readouterr()
    assert main(["metrics", "calibration", str(rig_run.recording), *folders, "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    for score in scores:
        errs = score["sensors"]
        assert set(errs) == {"camera1", "camera2", "camera3", "camera4", "depth1"}
        # 8 locations (cameras 1 and 4 see 2 each): measured max 0.26° / 12 mm (FCPE)
        assert max(e["rotation_deg"] for e in errs.values()) < 0.5, score["method"]
        assert max(e["translation_mm"] for e in errs.values()) < 25.0, score["method"]
        assert all(0.0 < v < 0.5 for v in score["reprojection_px"].values())


@pytest.mark.slow
def test_check_reprojects_every_sensor_into_the_cameras(rig_run: RigRun, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) \
        -> None:
    import json

    import rerun as rr

    from replay.rerun_sink import verify_rrd

    calib = tmp_path / "mcpe"
    assert main(["calibrate", "solve", str(rig_run.detections), "--method", "mcpe", "--out",
                 str(calib)]) == 0
    capsys.readouterr()
    rrd = tmp_path / "check.rrd"
    # no --config: the board modules come from the calibration's sensors and the topics in
    # their frames
    assert main(["calibrate", "check", str(rig_run.recording), str(calib), "--rrd", str(rrd),
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["locations"] == LOCATIONS
    pairs = doc["pairs"]
    assert {"camera2-lidar1", "camera3-lidar1", "camera2-depth1"} <= set(pairs)
    # measured: 0.12-0.17 px from the LiDAR, ~0.7 px from the depth camera
    assert pairs["camera2-lidar1"]["overall_px"] < 0.5
    assert 0.0 < doc["overall_px"] < 1.5
    verify_rrd(rrd)
    entities = {chunk.entity_path for chunk in rr.chunk.RrdReader(rrd).stream()}
    assert {"/projection/modules/lidar1_on_camera2/points",
            "/detections/modules/board_lidar1/board/centres"} <= entities
    # a wrong calibration shows: camera2 moved 5 cm sideways (measured 7 px)
    doc_c = json.loads((calib / "calibration.json").read_text())
    doc_c["sensors"]["camera2"]["translation_m"][1] += 0.05
    (calib / "calibration.json").write_text(json.dumps(doc_c))
    assert main(["calibrate", "check", str(rig_run.recording), str(calib), "--json"]) == 0
    worse = json.loads(capsys.readouterr().out)
    assert worse["pairs"]["camera2-lidar1"]["overall_px"] > 5.0


def test_bad_inputs_of_detect_and_check(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "dets.parquet"
    assert main(["calibrate", "detect", str(tmp_path / "none.mcap"), "--config", str(EXAMPLE),
                 "--out", str(out)]) == 2
    assert "none.mcap: no such recording" in capsys.readouterr().err
    assert main(["calibrate", "detect", str(tmp_path / "none.mcap"), "--config", str(EXAMPLE),
                 "--out", str(tmp_path / "dets.txt")]) == 2
    assert "write .parquet or .csv" in capsys.readouterr().err
    assert main(["calibrate", "check", str(tmp_path / "none.mcap"), str(tmp_path)]) == 2
    assert "none.mcap: no such recording" in capsys.readouterr().err
    rec = tmp_path / "rig.mcap"
    rec.write_bytes(b"")
    assert main(["calibrate", "check", str(rec), str(tmp_path / "calib")]) == 2
    assert "calib: no such file (a folder written by" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_a_camera_without_intrinsics(rig_run: RigRun, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    text = EXAMPLE.read_text().replace(
        'inputs = { image = "camera2", camera_info = "camera2_info" }',
        'inputs = { image = "camera2" }')
    config = tmp_path / "rig.toml"
    config.write_text(text)
    out = tmp_path / "dets.parquet"
    assert main(["calibrate", "detect", str(rig_run.recording), "--config", str(config),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{rig_run.recording}: camera2: missing intrinsics (no CameraInfo" in err
    assert err.count("\n") == 1 and not out.exists()
