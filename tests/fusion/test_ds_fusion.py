"""ds_fusion on hand-built matches: the study's rows, pass-through, conflict, bad masses."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from fusion.ds_fusion import DSFusionParams, class_masses
from fusion.evidence import EvidenceError
from replay import registry
from replay.errors import ModuleConfigError
from replay.module import ModuleFrame
from replay.products import Boxes2D, Boxes3D, BoxMatches, ClassEvidence, Scalars, Text

NAMES = ("Car", "Pedestrian", "uncertainty")


def _matches(camera_scores: list[list[float]], lidar_scores: list[list[float]],
             pairs: list[list[int]], *, names: tuple[str, ...] = NAMES) -> BoxMatches:
    n, m = len(camera_scores), len(lidar_scores)
    cam = Boxes2D(stamp_ns=7, frame_id="camera",
                  xyxy=np.array([[10.0 * i, 0, 10.0 * i + 5, 5] for i in range(n)]).reshape(-1, 4),
                  class_names=names, class_scores=np.array(camera_scores).reshape(n, -1),
                  positions_m=np.array([[0.0, 0.0, 5.0 + i] for i in range(n)]).reshape(-1, 3))
    obj = Boxes3D(stamp_ns=7, frame_id="lidar", centers_m=np.ones((m, 3)),
                  sizes_m=np.ones((m, 3)), yaw_rad=np.zeros(m), class_names=names,
                  class_scores=np.array(lidar_scores).reshape(m, -1))
    p = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return BoxMatches(
        stamp_ns=7, frame_id="camera", camera=cam, objects=obj,
        projected_xyxy=np.array([[100.0 + j, 0, 104.0 + j, 4] for j in range(m)]).reshape(-1, 4),
        objects_in_camera_m=np.array([[1.0, 0.0, 20.0 + j] for j in range(m)]).reshape(-1, 3),
        pairs=p, pair_scores=np.ones(len(p)), pair_iou=np.ones(len(p)),
        unmatched_camera=np.setdiff1d(np.arange(n), p[:, 0]),
        unmatched_objects=np.setdiff1d(np.arange(m), p[:, 1]))


def _fuse(matches: BoxMatches, **params: Any) -> dict[str, Any]:
    module = registry.create("ds_fusion", {"classes": ["Car", "Pedestrian"], **params})
    return dict(module.step(ModuleFrame(index=0, stamp_ns=7, inputs={"matches": matches})))


def test_the_study_day_car_through_the_module() -> None:
    out = _fuse(_matches([[0.903, 0.061, 0.036]], [[0.925, 0.048, 0.024]], [[0, 0]]))
    boxes = out["boxes"]
    assert isinstance(boxes, Boxes2D) and boxes.labels == ("Car",)
    ev = boxes.evidence
    assert isinstance(ev, ClassEvidence) and ev.sources == ("camera+lidar",)
    # the LiDAR row (sum 0.997) is renormalised and counted; py-dempster-shafer 0.7 gives
    # {car} 0.9922160513847604, {ped} 0.006820985899952186, Θ 0.0009629627152873674
    np.testing.assert_allclose(ev.masses[0], [0.9922160513847604, 0.006820985899952186,
                                              0.0009629627152873674], rtol=1e-12)
    assert ev.belief[0] == pytest.approx(0.9922160513847604)
    assert ev.plausibility[0] == pytest.approx(0.9922160513847604 + 0.0009629627152873674)
    assert ev.conflict[0] == pytest.approx(0.903 * 0.048 / 0.997 + 0.061 * 0.925 / 0.997)
    assert boxes.scores[0] == pytest.approx(0.9922160513847604 + 0.0009629627152873674 / 2)
    np.testing.assert_allclose(boxes.positions_m[0], [0.0, 0.0, 5.0])
    stats = out["stats"]
    assert isinstance(stats, Scalars) and stats.values["renormalised"] == 1.0
    assert stats.values["total_conflict"] == 0.0 and "warning" not in out
    assert out["boxes_3d"].labels == ("Car",)


def test_rules_differ_and_single_sensor_boxes_pass_through() -> None:
    m = _matches([[0.6, 0.3, 0.1], [0.9, 0.0, 0.1]], [[0.2, 0.7, 0.1], [0.1, 0.1, 0.8]],
                 [[0, 0]])
    by_rule = {rule: _fuse(m, rule=rule)["boxes"] for rule in ("dempster", "yager", "murphy",
                                                                 "pcr5")}
    for boxes in by_rule.values():
        assert boxes.evidence.sources == ("camera+lidar", "camera", "lidar")
        np.testing.assert_allclose(boxes.evidence.conflict, [0.6 * 0.7 + 0.3 * 0.2, 0, 0])
        np.testing.assert_allclose(boxes.xyxy[1:], [[10, 0, 15, 5], [101, 0, 105, 4]])
        np.testing.assert_allclose(boxes.positions_m[1:], [[0, 0, 6], [1, 0, 21]])
        np.testing.assert_allclose(boxes.evidence.masses[1], [0.9, 0.0, 0.1])
        assert boxes.evidence.single_sensor.tolist() == [False, True, True]
        assert boxes.camera_index.tolist() == [0, 1, -1]  # pair, camera-only, LiDAR-only
    yager = by_rule["yager"].evidence.masses[0]
    assert yager[-1] == pytest.approx(0.01 + 0.48)  # the conflict went to Θ
    assert by_rule["dempster"].evidence.masses[0, -1] == pytest.approx(0.01 / 0.52)
    fused_only = _fuse(m, passthrough=False)["boxes"]
    assert fused_only.evidence.sources == ("camera+lidar",)
    # discounting the camera by 0.5 moves half its mass to Θ before combining
    half = _fuse(_matches([[0.8, 0.2, 0.0]], [[0.0, 0.0, 1.0]], [[0, 0]]),
                 camera_reliability=0.5)["boxes"]
    np.testing.assert_allclose(half.evidence.masses[0], [0.4, 0.1, 0.5])


def test_total_conflict_is_a_counted_warning() -> None:
    m = _matches([[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]], [[0, 0]])
    with np.errstate(all="raise"):
        out = _fuse(m)
    assert out["stats"].values["total_conflict"] == 1.0
    warning = out["warning"]
    assert isinstance(warning, Text) and warning.level == "WARN"
    assert "1 pair(s) in total conflict (K = 1)" in warning.text
    np.testing.assert_allclose(out["boxes"].evidence.masses[0], [0.5, 0.5, 0.0])
    vacuous = _fuse(m, fallback="vacuous")["boxes"]
    np.testing.assert_allclose(vacuous.evidence.masses[0], [0.0, 0.0, 1.0])


def test_class_mapping_and_bad_masses() -> None:
    # classes outside the frame and the missing mass go to Θ; names match case-insensitively
    boxes = Boxes2D(stamp_ns=0, frame_id="c", xyxy=np.zeros((1, 4)),
                    class_names=("car", "Van", "pedestrian"),
                    class_scores=np.array([[0.5, 0.2, 0.1]]))
    masses, fixed = class_masses(boxes, ("Car", "Pedestrian"))
    np.testing.assert_allclose(masses, [[0.5, 0.1, 0.4]])
    assert fixed == 0
    best_only = Boxes2D(stamp_ns=0, frame_id="c", xyxy=np.zeros((2, 4)),
                        labels=("Pedestrian", "Truck"), scores=np.array([0.7, 0.9]))
    np.testing.assert_allclose(class_masses(best_only, ("Car", "Pedestrian"))[0],
                               [[0.0, 0.7, 0.3], [0.0, 0.0, 1.0]])
    logits = Boxes3D(stamp_ns=0, frame_id="lidar", centers_m=np.zeros((2, 3)),
                     sizes_m=np.ones((2, 3)), yaw_rad=np.zeros(2), labels=("Car", "Pedestrian"),
                     scores=np.array([0.0, 12.7438]), class_names=("Car", "Pedestrian"),
                     class_scores=np.array([[0.0, 0.0], [0.0, 12.7438]]))
    np.testing.assert_allclose(class_masses(logits, ("Car", "Pedestrian"), scores_are="logit")[0],
                               [[0.5, 0.0, 0.5], [0.0, 1 / (1 + np.exp(-12.7438)),
                                                  1 - 1 / (1 + np.exp(-12.7438))]])
    with pytest.raises(EvidenceError, match=r"^ds_fusion: camera box scores: row 0: masses sum "
                                            r"to 1\.3, not 1 within the tolerance 0\.01"):
        _fuse(_matches([[0.9, 0.3, 0.1]], [[0.5, 0.5, 0.0]], [[0, 0]]))
    with pytest.raises(EvidenceError, match=r"^ds_fusion: LiDAR box scores: row 1: mass of "
                                            r"class 0 is -0\.2"):
        _fuse(_matches([[0.5, 0.5, 0.0]], [[0.5, 0.5, 0.0], [-0.2, 0.5, 0.7]], [[0, 0]]))
    with pytest.raises(ModuleConfigError, match=r"rule: 'tbm' is not one of dempster, yager, "
                                                r"murphy, pcr5"):
        DSFusionParams(rule="tbm")
    with pytest.raises(ModuleConfigError, match=r"camera_reliability: must be in 0\.\.1"):
        DSFusionParams(camera_reliability=2.0)
