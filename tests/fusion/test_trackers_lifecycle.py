"""Life-cycle rules of each tracker on small hand-built sequences (boxes 40 × 80 px unless
said otherwise; frames count from 1 as the trackers do)."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.trackers.ab3dmot import Ab3dmotTracker
from fusion.trackers.bytetrack import ByteTracker, ByteTrackParams
from fusion.trackers.core import Detections
from fusion.trackers.deepsort import DeepSortParams, DeepSortTracker
from fusion.trackers.sort import OcSortParams, OcSortTracker, SortParams, SortTracker
from tests.fusion.tracker_helpers import box, dets

EMPTY = dets(np.zeros((0, 4)))


def reported(tracker: object, d: Detections) -> list[int]:
    rep = tracker.step(d)  # type: ignore[attr-defined]
    return sorted(tracker.table["ids"][rep.rows].tolist())  # type: ignore[attr-defined]


# -- SORT ---------------------------------------------------------------------------------------


def test_sort_reports_a_track_after_min_hits_consecutive_matches() -> None:
    t = SortTracker()  # min_hits 3
    for _ in range(5):  # past the first min_hits frames, where every match is reported
        reported(t, EMPTY)
    seen = [reported(t, dets([box(100 + 2 * k, 100)])) for k in range(5)]
    # frame 6: born (hits 0); frames 7, 8, 9: hit streak 1, 2, 3 -> reported from frame 9
    assert seen == [[], [], [], [1], [1]]


def test_sort_reports_at_once_during_the_first_min_hits_frames() -> None:
    t = SortTracker()
    assert reported(t, dets([box(100, 100)])) == [1]


def test_sort_death_after_max_age_and_streak_reset() -> None:
    t = SortTracker(SortParams(max_age=1))
    for k in range(6):
        reported(t, dets([box(100 + k, 100)]))
    assert reported(t, EMPTY) == []  # missed once: kept (time_since_update 1 <= max_age 1)
    assert len(t.table) == 1
    # back after one miss: the same id, but the hit streak restarts (reported again at 3 hits)
    assert [reported(t, dets([box(107 + k, 100)])) for k in range(4)] == [[], [], [1], [1]]
    reported(t, EMPTY)
    reported(t, EMPTY)  # second miss: time_since_update 2 > max_age -> removed
    assert len(t.table) == 0
    for k in range(4):
        last = reported(t, dets([box(115 + k, 100)]))
    assert last == [2]


def test_sort_and_iou_threshold() -> None:
    t = SortTracker(SortParams(iou_threshold=0.3))
    reported(t, dets([box(100, 100)]))
    # a box shifted 24 px of 40: IoU (16 * 80) / (2 * 3200 - 1280) = 0.25 < 0.3 -> a new track
    assert reported(t, dets([box(124, 100)])) == [2]


# -- ByteTrack ----------------------------------------------------------------------------------


def test_bytetrack_keeps_the_id_through_an_occlusion_with_low_score_detections() -> None:
    scores = [0.9] * 4 + [0.3] * 3 + [0.9] * 3  # 0.1 < 0.3 < track_thresh 0.5: second round
    t = ByteTracker()
    seen = [reported(t, dets([box(100 + 3 * k, 100)], [s])) for k, s in enumerate(scores)]
    assert seen == [[1]] * 10
    # without the low-score round (low_thresh above the scores) the track is lost while
    # occluded: not reported, then found again from the lost list in round 1
    t = ByteTracker(ByteTrackParams(low_thresh=0.4))
    seen = [reported(t, dets([box(100 + 3 * k, 100)], [s])) for k, s in enumerate(scores)]
    assert seen == [[1]] * 4 + [[]] * 3 + [[1]] * 3


def test_bytetrack_birth_rules() -> None:
    t = ByteTracker()
    assert reported(t, dets([box(100, 100)], [0.9])) == [1]  # frame 1: activated at once
    # later a new track needs track_thresh + 0.1 = 0.6 and a match in the next frame
    assert reported(t, dets([box(100, 100), box(400, 100)], [0.9, 0.55])) == [1]
    assert len(t.table) == 1
    assert reported(t, dets([box(100, 100), box(400, 100)], [0.9, 0.65])) == [1]  # unconfirmed
    assert reported(t, dets([box(100, 100), box(400, 100)], [0.9, 0.65])) == [1, 2]
    # an unconfirmed track missed once is removed
    reported(t, dets([box(100, 100), box(700, 100)], [0.9, 0.7]))
    reported(t, dets([box(100, 100)], [0.9]))
    assert sorted(t.table["ids"].tolist()) == [1, 2]


def test_bytetrack_lost_tracks_expire_after_the_scaled_buffer() -> None:
    t = ByteTracker(ByteTrackParams(track_buffer=30, frame_rate=10.0))  # int(10/30*30) = 10
    reported(t, dets([box(100, 100)], [0.9]))
    for _ in range(10):
        reported(t, EMPTY)
    assert len(t.table) == 1  # lost for 10 frames: kept
    reported(t, EMPTY)
    assert len(t.table) == 0  # 11 > 10


# -- OC-SORT ------------------------------------------------------------------------------------


def _stop_behind_occluder(tracker: object, *, after: int = 4) -> list[list[int]]:
    """Moves right 10 px/frame for 10 frames, stops unseen for 5 frames, reappears where it was
    last seen and stays for ``after`` frames."""
    seen = [reported(tracker, dets([box(100 + 10 * k, 100)], [0.9])) for k in range(10)]
    seen += [reported(tracker, EMPTY) for _ in range(5)]
    seen += [reported(tracker, dets([box(190, 100)], [0.9])) for _ in range(after)]
    return seen


def test_ocsort_keeps_the_id_by_its_last_observation_and_re_update() -> None:
    t = OcSortTracker(OcSortParams(det_thresh=0.6))
    seen = _stop_behind_occluder(t)
    # the prediction has run 5 x 10 px ahead (IoU 0 with the reappeared box); the second round
    # matches the last observation, so the id survives
    assert seen[-1] == [1]
    assert t.table["ids"].tolist() == [1]
    # SORT with the same life span loses the id: a new track starts
    s = SortTracker(SortParams(max_age=30))
    seen = _stop_behind_occluder(s)
    assert seen[-1] == [2]


def test_ocsort_re_update_replays_the_gap() -> None:
    """At the re-find, the filter goes back to the frame of the first miss and is updated along
    the straight path from the last observation to the new one (both at 190 px): it ends nearer
    the object and slower than one plain update after five blind predictions."""
    t = OcSortTracker(OcSortParams(det_thresh=0.6))
    _stop_behind_occluder(t, after=0)
    x, p = t.model.predict(t.table["x"], t.table["P"])
    plain, _ = t.model.update(x, p, t.model.to_z(np.asarray([box(190, 100)]), eps=1e-6))
    assert bool(t.table["frozen"][0])
    t.step(dets([box(190, 100)], [0.9]))
    assert not bool(t.table["frozen"][0])
    oru = t.table["x"][0]
    assert abs(oru[0] - 190) < abs(plain[0, 0] - 190) - 1.0
    assert 0 < oru[4] < plain[0, 4]


def test_ocsort_reports_the_last_observation_and_applies_det_thresh() -> None:
    t = OcSortTracker(OcSortParams(det_thresh=0.6))
    for k in range(4):
        rep = t.step(dets([box(100 + 5 * k, 100), box(400, 100)], [0.9, 0.5]))
    assert len(t.table) == 1  # 0.5 < det_thresh: never associated, never a track
    np.testing.assert_allclose(rep.boxes[0], box(115, 100))


# -- DeepSORT -----------------------------------------------------------------------------------


def _emb(*vec: float) -> np.ndarray:
    return np.asarray([vec], dtype=np.float32)


def test_deepsort_confirms_after_n_init_and_deletes_tentative_on_a_miss() -> None:
    t = DeepSortTracker()  # n_init 3
    e = _emb(1, 0, 0)
    seen = [reported(t, dets([box(100 + 2 * k, 100)], embeddings=e)) for k in range(4)]
    assert seen == [[], [], [1], [1]]  # hits 1 at birth, 3 at the third frame
    t = DeepSortTracker()
    reported(t, dets([box(100, 100)], embeddings=e))
    reported(t, dets([box(100, 100)], embeddings=e))
    reported(t, EMPTY)  # tentative and missed: deleted
    assert len(t.table) == 0


def test_deepsort_death_after_max_age() -> None:
    t = DeepSortTracker(DeepSortParams(max_age=5))
    e = _emb(1, 0, 0)
    for k in range(4):
        reported(t, dets([box(100 + 2 * k, 100)], embeddings=e))
    # reported the first missed frame (time_since_update 1), then no longer
    assert [reported(t, EMPTY) for _ in range(2)] == [[1], []]
    for _ in range(3):
        reported(t, EMPTY)
    assert len(t.table) == 1  # missed 5 = max_age: alive
    reported(t, EMPTY)
    assert len(t.table) == 0  # 6 > max_age
    # within max_age the cascade finds it again by appearance, far from its prediction
    t = DeepSortTracker(DeepSortParams(max_age=30))
    for k in range(4):
        reported(t, dets([box(100 + 2 * k, 100)], embeddings=e))
    for _ in range(10):
        reported(t, EMPTY)
    assert reported(t, dets([box(110, 100)], embeddings=e)) == [1]


def _bounce(tracker: object, *, appearance: bool) -> tuple[int, int]:
    """Two boxes approach along one row, overlap, and turn back (each to where it came from):
    a constant-velocity model expects them to pass. Returns the ids of the left and the right
    box at the end."""
    ea, eb = _emb(1, 0, 0, 0), _emb(0, 1, 0, 0)
    xs = [*range(0, 60, 6), *range(54, -1, -6)]
    for x in xs:
        a, b = box(300 + x, 100), box(420 - x, 100)
        emb = np.concatenate([ea, eb]) if appearance else None
        rep = tracker.step(dets([a, b], embeddings=emb))  # type: ignore[attr-defined]
    table = tracker.table  # type: ignore[attr-defined]
    ids = table["ids"][rep.rows]
    left = int(ids[np.argmin(rep.boxes[:, 0])])
    right = int(ids[np.argmax(rep.boxes[:, 0])])
    return left, right


def test_appearance_prevents_the_id_switch_at_a_crossing() -> None:
    # SORT (and DeepSORT without appearance) follow the motion: the ids switch sides
    assert _bounce(SortTracker(SortParams(max_age=3, min_hits=1)), appearance=False) == (2, 1)
    no_app = DeepSortTracker(DeepSortParams(use_appearance=False))
    assert _bounce(no_app, appearance=False) == (2, 1)
    # DeepSORT's cascade matches by appearance: each box keeps its id
    assert _bounce(DeepSortTracker(), appearance=True) == (1, 2)
    ukf = DeepSortTracker(DeepSortParams(ukf=True, motion_iou=True))
    assert _bounce(ukf, appearance=True) == (1, 2)


def test_ukf_deepsort_life_cycle_and_motion_bonus() -> None:
    t = DeepSortTracker(DeepSortParams(ukf=True, motion_iou=True))
    e = _emb(1, 0, 0)
    seen = [reported(t, dets([box(100 + 5 * k, 100)], embeddings=e)) for k in range(6)]
    assert seen == [[], [], [1], [1], [1], [1]]
    speed, heading = t.ctrv.motion(list(t.table["ukf"]))
    assert speed[0] > 2.0
    assert abs(heading[0]) < 0.3  # moving along +x
    t.step(EMPTY)  # predicted one frame ahead, prev_centre at the last update
    boxes = t._boxes()
    ahead, behind = box(135, 100), box(115, 100)  # IoU with the predicted box about equal
    cost = t._iou_cost(np.array([0]), boxes, np.asarray([ahead, behind]), motion=True)
    plain = t._iou_cost(np.array([0]), boxes, np.asarray([ahead, behind]), motion=False)
    gain = plain - cost
    assert gain[0, 0] > 0.05
    assert gain[0, 1] < gain[0, 0]


# -- 3D (AB3DMOT) -------------------------------------------------------------------------------


def _car(x: float, y: float = 0.0) -> list[float]:
    return [x, y, 0.0, 4.0, 1.8, 1.5, 0.0]


def test_ab3dmot_per_class_life_cycle() -> None:
    t = Ab3dmotTracker()  # Car: min_hits 3, max_age 2; Pedestrian: min_hits 1, max_age 4
    def step(boxes: list[list[float]], labels: tuple[str, ...]) -> dict[str, list[int]]:
        out = t.step(Detections(boxes=np.asarray(boxes).reshape(-1, 7), scores=np.ones(len(boxes)),
                                labels=labels))
        return {name: sorted(tab["ids"][rep.rows].tolist())
                for name, (tab, rep) in zip(t.names, out, strict=True)}
    for _k in range(4):
        step([], ())  # past the first min_hits frames
    seen = [step([_car(10 + 0.5 * k)], ("Car",))["Car"] for k in range(4)]
    assert seen == [[], [], [1], [1]]  # hits 1 at birth, reported at 3
    assert step([], ())["Car"] == [1]  # coasting: time_since_update 1 < max_age 2
    assert step([], ())["Car"] == []
    assert t.rows_of("Car").size == 0  # 2 >= max_age: removed
    ped = [0.0, 5.0, 0.0, 0.8, 0.6, 1.7, 0.0]
    assert step([ped], ("Pedestrian",))["Pedestrian"] == [2]  # min_hits 1


def test_ab3dmot_cyclist_centre_distance_threshold() -> None:
    def ids_after(second_x: float) -> list[int]:
        t = Ab3dmotTracker()
        for x in (0.0, second_x):  # the first prediction stays at 0 (no velocity yet)
            cyc = [x, 0.0, 0.0, 1.8, 0.6, 1.7, 0.0]
            t.step(Detections(boxes=np.asarray([cyc]), scores=np.ones(1), labels=("Cyclist",)))
        return sorted(t.table["ids"][t.rows_of("Cyclist")].tolist())
    assert ids_after(1.9) == [1]  # within 2 m: the same track
    assert ids_after(2.1) == [1, 2]  # beyond 2 m: a new one (the old one coasts)


def test_ab3dmot_heading_correction_ignores_a_flipped_detection() -> None:
    t = Ab3dmotTracker()
    for k in range(4):
        t.step(Detections(boxes=np.asarray([_car(10 + k)]), scores=np.ones(1), labels=("Car",)))
    flipped = _car(14)
    flipped[6] = np.pi  # the same box, heading turned by 180 degrees
    t.step(Detections(boxes=np.asarray([flipped]), scores=np.ones(1), labels=("Car",)))
    theta = float(t.table["x"][t.rows_of("Car")[0], 3])
    assert abs(theta) < 1e-9 or abs(abs(theta) - np.pi) < 1e-9  # no half-way 90 degree blend


@pytest.mark.parametrize("make", [SortTracker, OcSortTracker, ByteTracker, DeepSortTracker])
def test_empty_frames_and_reset_state(make: type) -> None:
    t = make()
    for _ in range(3):
        t.step(EMPTY)
    assert len(t.table) == 0


def test_ukf_sigma_points_survive_a_covariance_that_lost_positive_definiteness() -> None:
    """A CTRV covariance seen on a simulated night drive (position y and heading correlated
    beyond 1: eigenvalue −12.8): filterpy's Cholesky failed; the robust factor repairs it, and
    leaves a positive definite covariance unchanged."""
    from scipy.linalg import cholesky

    from fusion.trackers.motion import robust_sqrt

    cov = np.diag([1.1801, 1.1559, 0.50001, 0.75565, 0.024359, 8.988e-4, 1.0565])
    cov[1, 3] = cov[3, 1] = -13.760
    cov[3, 4] = cov[4, 3] = 0.28038
    with pytest.raises(np.linalg.LinAlgError):
        cholesky(cov)
    upper = robust_sqrt(cov)
    repaired = upper.T @ upper
    assert np.linalg.eigvalsh(repaired).min() > 0
    w, v = np.linalg.eigh(cov)
    np.testing.assert_allclose(repaired, (v * np.maximum(w, 1e-9 * w.max())) @ v.T, atol=1e-9)
    good = np.diag([1.0, 2.0, 3.0, 0.5, 0.1, 1e-3, 1.0]) + 0.01
    np.testing.assert_allclose(robust_sqrt(good), cholesky(good))
