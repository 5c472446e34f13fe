"""KITTI labels, calibration and TrackEval's KITTI preprocessing on the real sequence 0012."""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from metrics.errors import FormatError
from metrics.kitti import load_kitti_sequence, read_kitti_calib, read_kitti_labels
from metrics.tracking import evaluate_sequence

with contextlib.redirect_stdout(io.StringIO()):
    trackeval = pytest.importorskip("trackeval")


@pytest.fixture
def kitti(shared_dir: Path) -> Path:
    return shared_dir / "kitti"


def _perturbed_predictions(gt_file: Path, out: Path, seed: int) -> None:
    """A tracker made from the ground truth: jittered boxes, misses, id swaps, false positives."""
    rng = np.random.default_rng(seed)
    lines = []
    for raw in gt_file.read_text().splitlines():
        f = raw.split()
        if f[2] == "DontCare" or rng.random() < 0.15:
            continue
        frame, ident = int(f[0]), int(f[1])
        if rng.random() < 0.1:
            ident += 1000 * (frame // 20 + 1)  # identity changes over time
        box = np.asarray([float(x) for x in f[6:10]]) + rng.normal(0, 4.0, 4)
        cls = "Car" if f[2] in ("Van", "Car") and rng.random() < 0.9 else f[2]
        if cls in ("Person", "Person_sitting"):
            cls = "Pedestrian"
        lines.append(
            " ".join(
                [str(frame), str(ident), cls, *f[3:6], *[f"{b:.2f}" for b in box], *f[10:17], "0.9"]
            )
        )
    for k in range(20):  # false positives, some inside DontCare regions or small
        frame = int(rng.integers(0, 78))
        x, y = rng.uniform(0, 1100), rng.uniform(100, 300)
        h = rng.choice([15.0, 60.0])
        fp_box = f"{x:.1f} {y:.1f} {x + 50:.1f} {y + h:.1f}"
        lines.append(f"{frame} {5000 + k} Car 0 0 0 {fp_box} 1.5 1.6 4 0 1 10 0 0.5")
    out.write_text("\n".join(lines) + "\n")


def _trackeval_kitti(tmp_path: Path, gt: Path, pred: Path, cls: str) -> dict[str, dict[str, Any]]:
    gt_root = tmp_path / "te_gt"
    (gt_root / "label_02").mkdir(parents=True)
    shutil.copy(gt, gt_root / "label_02" / "0012.txt")
    (gt_root / "evaluate_tracking.seqmap.training").write_text("0012 empty 000000 000078\n")
    trk = tmp_path / "te_tr" / "trk" / "data"
    trk.mkdir(parents=True)
    shutil.copy(pred, trk / "0012.txt")
    cfg = {
        "GT_FOLDER": str(gt_root), "TRACKERS_FOLDER": str(tmp_path / "te_tr"),
        "TRACKERS_TO_EVAL": ["trk"], "PRINT_CONFIG": False, "CLASSES_TO_EVAL": [cls],
    }  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        ds = trackeval.datasets.Kitti2DBox(cfg)
        data = ds.get_preprocessed_seq_data(ds.get_raw_seq_data("trk", "0012"), cls)
    opt = {"PRINT_CONFIG": False}
    return {
        "CLEAR": trackeval.metrics.CLEAR(opt).eval_sequence(data),
        "Identity": trackeval.metrics.Identity(opt).eval_sequence(data),
        "HOTA": trackeval.metrics.HOTA().eval_sequence(data),
    }


@pytest.mark.shared
@pytest.mark.parametrize(("cls", "seed"), [("car", 0), ("car", 1), ("pedestrian", 2)])
def test_kitti_0012_equals_trackeval(kitti: Path, tmp_path: Path, cls: str, seed: int) -> None:
    gt = kitti / "tracking" / "training" / "label_02" / "0012.txt"
    pred = tmp_path / "pred.txt"
    _perturbed_predictions(gt, pred, seed)
    ours = evaluate_sequence(load_kitti_sequence(gt, pred, cls=cls, num_frames=78)).summary()
    te = _trackeval_kitti(tmp_path, gt, pred, cls)
    expected = {
        "MOTA": te["CLEAR"]["MOTA"], "MOTP": te["CLEAR"]["MOTP"], "IDSW": te["CLEAR"]["IDSW"],
        "FP": te["CLEAR"]["CLR_FP"], "FN": te["CLEAR"]["CLR_FN"], "Frag": te["CLEAR"]["Frag"],
        "IDF1": te["Identity"]["IDF1"], "HOTA": np.mean(te["HOTA"]["HOTA"]),
        "AssA": np.mean(te["HOTA"]["AssA"]),
    }  # fmt: skip
    for key, value in expected.items():
        assert float(ours[key]) == pytest.approx(float(value), abs=1e-9), key


@pytest.mark.shared
def test_read_tracking_labels_with_dontcare(kitti: Path) -> None:
    labels = read_kitti_labels(kitti / "tracking" / "training" / "label_02" / "0012.txt")
    assert labels.frame.min() == 0
    assert labels.frame.max() == 77
    assert int(np.sum(labels.classes == 9)) > 0  # DontCare regions are kept for preprocessing
    assert labels.bbox_xyxy.shape[1] == 4


@pytest.mark.shared
def test_read_object_label_and_both_calib_styles(kitti: Path, tmp_path: Path) -> None:
    obj = read_kitti_labels(
        kitti / "object" / "training" / "label_2" / "000000.txt", tracking=False
    )
    assert obj.classes.tolist() == [4]
    assert obj.bbox_xyxy[0].tolist() == [712.40, 143.00, 810.73, 307.92]
    assert obj.location_in_camera_m[0].tolist() == [1.84, 1.47, 8.41]
    object_style = read_kitti_calib(kitti / "object" / "training" / "calib" / "000000.txt")
    tracking_file = kitti / "tracking" / "training" / "calib" / "0012.txt"
    stored = read_kitti_calib(tracking_file)
    # The tracking-format key style: no colons, R_rect / Tr_velo_cam / Tr_imu_velo.
    renamed = tmp_path / "0012.txt"
    text = tracking_file.read_text()
    for old, new in (
        ("R0_rect:", "R_rect"),
        ("Tr_velo_to_cam:", "Tr_velo_cam"),
        ("Tr_imu_to_velo:", "Tr_imu_velo"),
    ):
        text = text.replace(old, new)
    renamed.write_text(text)
    tracking_style = read_kitti_calib(renamed)
    for calib in (object_style, stored, tracking_style):
        assert calib["P2"].shape == (3, 4)
        assert calib["R0_rect"].shape == (3, 3)
        assert calib["Tr_velo_to_cam"].shape == (3, 4)
    for key, value in stored.items():
        np.testing.assert_array_equal(tracking_style[key], value)


def test_malformed_kitti_line(tmp_path: Path) -> None:
    path = tmp_path / "0000.txt"
    path.write_text(
        "0 1 Car 0 0 0 1 2 3 4 1 1 1 0 0 5 0\n0 2 Spaceship 0 0 0 1 2 3 4 1 1 1 0 0 5 0\n"
    )
    with pytest.raises(FormatError, match="unknown object type") as info:
        read_kitti_labels(path)
    assert info.value.line == 2
    path.write_text("0 1 Car 0 0 0 1 2 3 4 1 1 1 0 0 5\n")
    with pytest.raises(FormatError, match="fields") as info:
        read_kitti_labels(path)
    assert info.value.line == 1
