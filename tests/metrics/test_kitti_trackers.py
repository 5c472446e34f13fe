"""Every tracker on KITTI 0012 (real PointRCNN detections against label_02), per class:
sAMOTA/AMOTA/AMOTP checked against AB3DMOT's own evaluation script on the same result files,
CLEAR/Identity/HOTA (this project's TrackEval-equal metrics) against TrackEval itself.

AB3DMOT's figures were produced by running its ``scripts/KITTI/evaluate.py`` (xinshuoweng/AB3DMOT
@ 61f3bd72, unmodified; a driver only skips its PDF plots, which fail on an empty recall list)
on the result files this test writes, with ``label_02/0012.txt`` and a seqmap of 0012 alone
(``0012 empty 000000 000078``): ``python scripts/KITTI/evaluate.py <tracker> 1 3D|2D``. It
prints four decimals; hence the tolerance. The same script run on the original AB3DMOT tracker's
output for 0012 (no ego-motion compensation: the shared sequence has no oxts) gives the same
car and cyclist figures as our ``ab3dmot`` (identical 3D boxes to 1e-6); its pedestrian AMOTA is
-0.5656, ours -0.5633, because its result lines carry the detector's image boxes and ours the
projected 3D boxes (the image box only enters the 25 px minimum-height rule).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

from metrics.kitti import load_kitti_sequence, read_kitti_calib
from metrics.mot3d import evaluate_3dmot_files
from metrics.track_results import KittiCamera, write_kitti_tracking
from metrics.tracking import evaluate_sequence
from tests.fusion.tracker_helpers import KITTI_FRAMES, KITTI_TRACKERS, kitti_tracks
from tests.metrics.test_kitti import _trackeval_kitti

# (tracker, class, IoU) -> AB3DMOT script: sAMOTA, AMOTA, AMOTP, MOTA at its best threshold
AB3DMOT_SCRIPT = {
    ("sort", "car", "2D"): (0.4747, 0.3568, 0.4063, 0.8392),
    ("sort", "pedestrian", "2D"): (0.0, -0.0391, 0.1386, -0.1875),
    ("sort", "cyclist", "2D"): (0.0, 0.0, 0.0, 1.0),
    ("bytetrack", "car", "2D"): (0.3999, 0.358, 0.3359, 0.8951),
    ("bytetrack", "pedestrian", "2D"): (0.0, -0.007, 0.1543, -0.0312),
    ("bytetrack", "cyclist", "2D"): (0.0, 0.0, 0.0, 0.9211),
    ("ocsort", "car", "2D"): (0.2753, 0.1809, 0.3282, 0.4825),
    ("ocsort", "pedestrian", "2D"): (0.0, 0.0, 0.0, -0.0625),
    ("ocsort", "cyclist", "2D"): (0.9, 0.8526, 0.8249, 0.9474),
    ("deepsort", "car", "2D"): (0.7775, 0.4343, 0.7862, 0.4825),
    ("deepsort", "pedestrian", "2D"): (0.3721, 0.0996, 0.3969, 0.2031),
    ("deepsort", "cyclist", "2D"): (0.0, 0.0, 0.0, 0.8421),
    ("ukf_deepsort", "car", "2D"): (0.7775, 0.4343, 0.7878, 0.4825),
    ("ukf_deepsort", "pedestrian", "2D"): (0.3721, 0.0996, 0.3973, 0.2031),
    ("ukf_deepsort", "cyclist", "2D"): (0.0, 0.0, 0.0, 0.8421),
    ("ab3dmot", "car", "3D"): (0.7945, 0.4316, 0.7936, 0.9021),
    ("ab3dmot", "car", "2D"): (0.7945, 0.4316, 0.8197, 0.9021),
    ("ab3dmot", "pedestrian", "3D"): (0.0, -0.5633, 0.0242, -0.6875),
    ("ab3dmot", "pedestrian", "2D"): (0.0, -0.5504, 0.0327, -0.75),
    ("ab3dmot", "cyclist", "3D"): (0.9993, 0.9737, 0.8404, 0.9737),
    ("ab3dmot", "cyclist", "2D"): (0.9742, 0.9237, 0.8939, 0.9474),
}


@pytest.fixture(scope="module")
def results(shared_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    kitti = shared_dir / "kitti" / "tracking"
    camera = KittiCamera.z_up_camera(read_kitti_calib(kitti / "training/calib/0012.txt")["P2"])
    out = tmp_path_factory.mktemp("kitti_results")
    return {name: write_kitti_tracking(out / name / "0012.txt", kitti_tracks(shared_dir, name),
                                       camera=camera)
            for name in KITTI_TRACKERS}


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(AB3DMOT_SCRIPT))
def test_samota_equals_ab3dmot_script(shared_dir: Path, results: dict[str, Path],
                                      key: tuple[str, str, str]) -> None:
    name, cls, dim = key
    gt = shared_dir / "kitti/tracking/training/label_02/0012.txt"
    r = evaluate_3dmot_files(gt, results[name], cls=cls, num_frames=KITTI_FRAMES,
                             iou3d=dim == "3D")
    ours = (r.samota, r.amota, r.amotp, r.best.mota)
    assert ours == pytest.approx(AB3DMOT_SCRIPT[key], abs=5.1e-5)


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(KITTI_TRACKERS))
@pytest.mark.parametrize("cls", ["car", "pedestrian"])
def test_clear_identity_hota_equal_trackeval(shared_dir: Path, results: dict[str, Path],
                                             tmp_path: Path, name: str, cls: str) -> None:
    gt = shared_dir / "kitti/tracking/training/label_02/0012.txt"
    pred = tmp_path / "pred.txt"  # TrackEval's 0012 has 78 frames (0..77)
    pred.write_text("".join(line for line in results[name].read_text().splitlines(True)
                            if int(line.split()[0]) < 78))
    ours = evaluate_sequence(load_kitti_sequence(gt, pred, cls=cls, num_frames=78)).summary()
    with contextlib.redirect_stdout(io.StringIO()):
        te = _trackeval_kitti(tmp_path, gt, pred, cls)
    import numpy as np

    expected = {
        "MOTA": te["CLEAR"]["MOTA"], "MOTP": te["CLEAR"]["MOTP"], "IDSW": te["CLEAR"]["IDSW"],
        "IDF1": te["Identity"]["IDF1"], "HOTA": np.mean(te["HOTA"]["HOTA"]),
        "AssA": np.mean(te["HOTA"]["AssA"]), "DetA": np.mean(te["HOTA"]["DetA"]),
    }  # fmt: skip
    for k, v in expected.items():
        assert float(ours[k]) == pytest.approx(float(v), abs=1e-9), k
