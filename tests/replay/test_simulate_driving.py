"""The driving simulator: determinism, topics and rates, ground truth geometry, LiDAR returns,
detector rates against the configured profiles, occlusion, bad arguments."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from recording_helpers import read_topics, tf_buffer

from replay.cli import main
from replay.simulate.driving import START_NS, simulate_driving
from replay.simulate.driving_detectors import (
    CLASSES,
    detector_profile,
    draw_detections,
    score_means,
)
from replay.simulate.driving_traffic import build_world
from replay.simulate.driving_world import box_corners
from replay.simulate.errors import SimulationError

DURATION_S = 12.0
SEED = 3


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, list[Any]]]:
    folder = tmp_path_factory.mktemp("driving")
    return {scene: read_topics(simulate_driving(scene=scene, seed=SEED, duration_s=DURATION_S,
                                                out=folder / f"{scene}.mcap").path)
            for scene in ("day", "night")}


def test_same_arguments_same_bytes(tmp_path: Path) -> None:
    a = simulate_driving(scene="night", seed=5, duration_s=1.0, out=tmp_path / "a.mcap")
    b = simulate_driving(scene="night", seed=5, duration_s=1.0, out=tmp_path / "b.mcap")
    c = simulate_driving(scene="night", seed=6, duration_s=1.0, out=tmp_path / "c.mcap")
    assert a.path.read_bytes() == b.path.read_bytes()
    assert a.path.read_bytes() != c.path.read_bytes()


def test_topics_rates_and_stamps(drives: dict[str, dict[str, list[Any]]]) -> None:
    msgs = drives["day"]
    ticks = round(DURATION_S * 30)
    every = {"/tf": ticks, "/camera/camera_info": ticks, "/detections/camera": ticks,
             "/detections/camera/embeddings": ticks, "/ground_truth/detections": ticks,
             "/ground_truth/objects": ticks, "/lidar/points": ticks // 3,
             "/detections/lidar": ticks // 3, "/detections/lidar/boxes_2d": ticks // 3,
             "/ground_truth/detections_3d": ticks // 3, "/camera/image/compressed": ticks // 6,
             "/tf_static": 1}
    assert {t: len(v) for t, v in msgs.items()} == every
    camera = [m.log_time_ns for m in msgs["/detections/camera"]]
    assert camera == [START_NS + round(k * 1e9 / 30) for k in range(ticks)]
    lidar = [m.log_time_ns for m in msgs["/lidar/points"]]
    assert lidar == [START_NS + k * 100_000_000 for k in range(ticks // 3)]
    for topic, items in msgs.items():
        if topic not in ("/tf", "/tf_static", "/detections/camera/embeddings"):
            assert all(m.stamp_ns == m.log_time_ns for m in items), topic
    cloud = msgs["/lidar/points"][0].data
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "intensity"]
    assert cloud.header.frame_id == "lidar" and 8_000 < cloud.width <= 16 * 900
    image = msgs["/camera/image/compressed"][0].data
    assert image.format == "jpeg" and bytes(image.data[:2]) == b"\xff\xd8"
    info = msgs["/camera/camera_info"][0].data
    assert (info.width, info.height) == (1242, 375)
    emb = msgs["/detections/camera/embeddings"][5].data
    n = len(msgs["/detections/camera"][5].data.detections)
    assert [d.label for d in emb.layout.dim] == ["detections", "embedding"]
    assert [d.size for d in emb.layout.dim] == [n, 128]
    hyp = msgs["/detections/camera"][5].data.detections[0].results
    assert [h.hypothesis.class_id for h in hyp] == list(CLASSES)
    assert sum(h.hypothesis.score for h in hyp) < 1.0  # the rest is the uncertainty


def _project(p: np.ndarray, pts: np.ndarray) -> np.ndarray:
    uvw = np.c_[pts, np.ones(len(pts))] @ p.T
    return np.asarray(uvw[:, :2] / uvw[:, 2:])


def _pose(b: Any) -> tuple[np.ndarray, np.ndarray, float]:
    c, s, q = b.bbox.center.position, b.bbox.size, b.bbox.center.orientation
    yaw = float(np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2)))
    return np.array([c.x, c.y, c.z]), np.array([s.x, s.y, s.z]), yaw


def test_ground_truth_image_boxes_are_projections_of_the_3d_boxes(
        drives: dict[str, dict[str, list[Any]]]) -> None:
    msgs = drives["day"]
    buf = tf_buffer(msgs)
    p = np.asarray(msgs["/camera/camera_info"][0].data.p).reshape(3, 4)
    gt2d = {m.stamp_ns: m.data for m in msgs["/ground_truth/detections"]}
    checked = 0
    for m in msgs["/ground_truth/detections_3d"]:
        to_cam = buf.lookup("camera", "lidar", m.stamp_ns)
        boxes = {d.id: d for d in m.data.detections}
        for det in gt2d[m.stamp_ns].detections:
            centre, size, yaw = _pose(boxes[det.id])
            corners = to_cam.apply(box_corners(centre[None], size[None], np.array([yaw]))[0])
            if corners[:, 2].min() < 0.3:
                continue
            uv = _project(p, corners)
            want = [max(uv[:, 0].min(), 0), max(uv[:, 1].min(), 0), min(uv[:, 0].max(), 1242),
                    min(uv[:, 1].max(), 375)]
            cx, cy = det.bbox.center.position.x, det.bbox.center.position.y
            got = [cx - det.bbox.size_x / 2, cy - det.bbox.size_y / 2, cx + det.bbox.size_x / 2,
                   cy + det.bbox.size_y / 2]
            np.testing.assert_allclose(got, want, atol=1e-6)
            # the hypothesis pose is the box centre in the camera frame
            pos = det.results[0].pose.pose.position
            np.testing.assert_allclose([pos.x, pos.y, pos.z], to_cam.apply(centre), atol=1e-9)
            checked += 1
    assert checked > 200


def test_lidar_points_lie_on_actors_ground_and_structures(
        drives: dict[str, dict[str, list[Any]]]) -> None:
    msgs = drives["day"]
    buf = tf_buffer(msgs)
    world = build_world(SEED, duration_s=DURATION_S)
    st = world.layout.structures
    for m in msgs["/lidar/points"][::40]:
        k = round((m.stamp_ns - START_NS) * 30 / 1e9)
        pts = buf.lookup("odom", "lidar", m.stamp_ns).apply(m.data.xyz())
        centres, sizes, yaw = world.boxes_at(k)
        c = np.concatenate([centres, st.centres_m])
        s = np.concatenate([sizes, st.sizes_m])
        y = np.concatenate([yaw, np.zeros(st.kind.size)])
        near = np.hypot(*(c[:, :2] - pts[:, :2].mean(axis=0)).T) < 200
        c, s, y = c[near], s[near], y[near]
        cos, sin = np.cos(y), np.sin(y)
        d = pts[:, None, :] - c[None]
        local = np.stack([cos * d[..., 0] + sin * d[..., 1], -sin * d[..., 0] + cos * d[..., 1],
                          d[..., 2]], axis=-1)
        outside = np.abs(local) - s[None] / 2
        # distance to the box surface: outside the box, or depth inside it
        dist = np.where(np.all(outside <= 0, axis=-1), -outside.max(axis=-1),
                        np.linalg.norm(np.maximum(outside, 0), axis=-1))
        nearest = np.minimum(dist.min(axis=1), np.abs(pts[:, 2]))
        assert np.all(nearest < 0.12), float(nearest.max())  # 6 σ of the 2 cm range noise
        assert np.mean(np.abs(pts[:, 2]) < 0.12) > 0.1  # the road (sidewalks are 15 cm up)


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    return np.asarray(inter / (area_a[:, None] + area_b[None] - inter + 1e-12))


def _camera_stats(msgs: dict[str, list[Any]]) -> dict[str, Any]:
    """Class-agnostic matching (IoU ≥ 0.5, greedy by IoU) of camera detections to the
    ground-truth boxes, split by condition."""
    from scipy.optimize import linear_sum_assignment

    stats: dict[str, Any] = defaultdict(int)
    for gt_m, det_m, obj_m in zip(msgs["/ground_truth/detections"], msgs["/detections/camera"],
                                  msgs["/ground_truth/objects"], strict=True):
        gt, det = gt_m.data, det_m.data
        objects = {o.id: o for o in obj_m.data.objects}
        g = gt.boxes_xyxy()
        d = det.boxes_xyxy()
        scores = np.array([[h.hypothesis.score for h in x.results] for x in det.detections])
        matched_g = np.full(len(g), -1)
        if len(g) and len(d):
            iou = _iou(g, d)
            iou[iou < 0.5] = 0.0  # gate before assigning: a far pair must not pull a near one
            rows, cols = linear_sum_assignment(-iou)
            ok = iou[rows, cols] >= 0.5
            matched_g[rows[ok]] = cols[ok]
        stats["detections"] += len(d)
        stats["unmatched_detections"] += len(d) - int((matched_g >= 0).sum())
        for i, x in enumerate(gt.detections):
            o = objects[x.id]
            cls = x.results[0].hypothesis.class_id
            h = g[i, 3] - g[i, 1]
            ref = h >= 30 and o.visibility * (1 - o.truncation) >= 0.7
            key = "ref" if ref else ("occluded" if o.visibility < 0.5 else "other")
            stats[f"{key}/{cls}/n"] += 1
            if matched_g[i] < 0:
                stats[f"{key}/{cls}/missed"] += 1
            elif ref:
                right = CLASSES[int(np.argmax(scores[matched_g[i]]))] == cls
                stats[f"ref/{cls}/correct"] += int(right)
                if right:
                    stats[f"ref/{cls}/score_sum"] = stats.get(f"ref/{cls}/score_sum", 0) + scores[
                        matched_g[i]]
    return stats


def _within(measured: int, n: int, p: float, z: float = 3.5) -> bool:
    sigma = np.sqrt(p * (1 - p) / n)
    return abs(measured / n - p) <= z * sigma + 1e-9


def test_camera_detector_rates_follow_the_profiles(
        drives: dict[str, dict[str, list[Any]]]) -> None:
    measured = {}
    for scene in ("day", "night"):
        s = _camera_stats(drives[scene])
        prof = detector_profile("camera", scene)
        for cls in ("Car", "Pedestrian"):
            n = s[f"ref/{cls}/n"]
            assert n > 300, (scene, cls, n)
            c = prof.classes[cls]
            assert _within(s[f"ref/{cls}/missed"], n, c.miss_rate), (scene, cls)
            hits = n - s[f"ref/{cls}/missed"]
            assert _within(s[f"ref/{cls}/correct"], hits, c.class_accuracy), (scene, cls)
            # the score vectors of the correctly classified: the study's mass rows
            mean = s[f"ref/{cls}/score_sum"] / s[f"ref/{cls}/correct"]
            np.testing.assert_allclose(mean, score_means("camera", scene, cls)[:3], atol=0.01)
            measured[(scene, cls)] = s[f"ref/{cls}/missed"] / n
        # worse away from the reference conditions (occluded objects are missed more often)
        for cls in ("Car",):
            occ_n = s[f"occluded/{cls}/n"]
            assert occ_n > 50
            assert s[f"occluded/{cls}/missed"] / occ_n > 3 * prof.classes[cls].miss_rate
        share = s["unmatched_detections"] / s["detections"]
        measured[(scene, "fp_share")] = share
        assert share >= min(c.fp_rate for c in prof.classes.values())
    assert measured[("night", "Car")] > measured[("day", "Car")]
    assert measured[("night", "fp_share")] > measured[("day", "fp_share")]


def test_detector_model_rates_at_reference_conditions() -> None:
    """The model itself, many draws at q = 1: misses, spurious share and class accuracy are
    the profile's within sampling error."""
    rng = np.random.default_rng(0)
    for sensor in ("camera", "lidar"):
        for scene in ("day", "night"):
            prof = detector_profile(sensor, scene)
            classes = ["Car"] * 30_000 + ["Pedestrian"] * 30_000
            drawn = draw_detections(rng, prof, classes=classes, quality=np.ones(len(classes)))
            for k, cls in enumerate(("Car", "Pedestrian")):
                c = prof.classes[cls]
                mine = (drawn.source >= 30_000 * k) & (drawn.source < 30_000 * (k + 1))
                hits = int(mine.sum())
                assert _within(30_000 - hits, 30_000, c.miss_rate)
                correct = int(np.sum(np.argmax(drawn.scores[mine], axis=1)
                                     == CLASSES.index(cls)))
                assert _within(correct, hits, c.class_accuracy)
                fp = int(np.sum(drawn.source == -1 - CLASSES.index(cls)))
                assert _within(fp, fp + hits, c.fp_rate)
            # lower quality: more misses
            low = draw_detections(rng, prof, classes=classes, quality=np.full(len(classes), 0.5))
            assert np.sum(low.source >= 0) < 0.55 * len(classes)


def test_lidar_detector_misses_more_with_few_points(
        drives: dict[str, dict[str, list[Any]]]) -> None:
    msgs = drives["day"]
    few = many = few_hit = many_hit = 0
    for gt_m, det_m, obj_m in zip(msgs["/ground_truth/detections_3d"], msgs["/detections/lidar"],
                                  msgs["/ground_truth/objects"][::3], strict=True):
        assert gt_m.stamp_ns == det_m.stamp_ns == obj_m.stamp_ns
        objects = {o.id: o for o in obj_m.data.objects}
        dets = np.array([_pose(d)[0] for d in det_m.data.detections]).reshape(-1, 3)
        for g in gt_m.data.detections:
            centre = _pose(g)[0]
            if np.hypot(centre[0], centre[1]) > 60:
                continue
            hit = bool(len(dets)) and float(np.min(np.linalg.norm(dets[:, :2] - centre[:2],
                                                                  axis=1))) < 1.0
            if objects[g.id].lidar_points >= 40:
                many, many_hit = many + 1, many_hit + hit
            elif objects[g.id].lidar_points < 10:
                few, few_hit = few + 1, few_hit + hit
    assert many > 200 and few > 100
    assert many_hit / many > 0.95
    assert few_hit / few < 0.5


def test_occlusion_and_crossings_happen(drives: dict[str, dict[str, list[Any]]]) -> None:
    msgs = drives["day"]
    levels: dict[int, int] = defaultdict(int)
    overlapping_pairs = 0
    for gt_m, obj_m in zip(msgs["/ground_truth/detections"], msgs["/ground_truth/objects"],
                           strict=True):
        for o in obj_m.data.objects:
            if o.in_image:
                levels[o.occlusion] += 1
        g = gt_m.data.boxes_xyxy()
        if len(g) > 1:
            iou = _iou(g, g)
            overlapping_pairs += int(np.sum(np.triu(iou, 1) > 0.3))
    assert all(levels[k] > 100 for k in (0, 1, 2)), dict(levels)
    assert overlapping_pairs > 100  # boxes of different objects overlap: identities at risk
    world = build_world(SEED, duration_s=DURATION_S)
    behaviours = set(world.behaviour)
    assert {"parked", "oncoming", "cross", "walker", "zebra", "cyclist"} <= behaviours
    # somebody turns (a right-turner or a pedestrian at a corner) and somebody stops
    turned = np.abs(np.angle(np.exp(1j * (world.yaw[-1] - world.yaw[0])))) > 1.2
    assert turned.any()
    speed = np.linalg.norm(np.diff(world.xy, axis=0), axis=2) * 30
    assert np.any((speed.max(axis=0) > 1.0) & (speed.min(axis=0) < 0.05))


def test_embeddings_are_stable_per_actor(drives: dict[str, dict[str, list[Any]]]) -> None:
    msgs = drives["day"]
    by_actor: dict[str, list[np.ndarray]] = defaultdict(list)
    for gt_m, det_m, emb_m in zip(msgs["/ground_truth/detections"], msgs["/detections/camera"],
                                  msgs["/detections/camera/embeddings"], strict=True):
        e = np.asarray(emb_m.data.data, dtype=np.float32).reshape(-1, 128)
        g, d = gt_m.data.boxes_xyxy(), det_m.data.boxes_xyxy()
        if len(g) and len(d):
            iou = _iou(g, d)
            for i, x in enumerate(gt_m.data.detections):
                j = int(np.argmax(iou[i]))
                if iou[i, j] > 0.7:
                    by_actor[x.id].append(e[j])
    ids = [k for k, v in by_actor.items() if len(v) > 20][:10]
    assert len(ids) >= 5
    means = {k: np.mean(by_actor[k], axis=0) for k in ids}
    same = [float(np.median([v @ means[k] / np.linalg.norm(means[k]) for v in by_actor[k]]))
            for k in ids]
    other = [float(means[a] @ means[b] / np.linalg.norm(means[a]) / np.linalg.norm(means[b]))
             for a in ids for b in ids if a < b]
    assert min(same) > 0.85
    assert max(other) < 0.6


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"scene": "dusk"}, "unknown scene"),
    ({"seed": -1}, "seed"),
    ({"duration_s": 0.0}, "duration"),
    ({"duration_s": 601.0}, "duration"),
    ({"image_hz": 7}, "image rate"),
])
def test_bad_arguments(tmp_path: Path, kwargs: dict[str, Any], match: str) -> None:
    args: dict[str, Any] = {"scene": "day", "seed": 0, "duration_s": 1.0,
                            "out": tmp_path / "x.mcap", **kwargs}
    with pytest.raises(SimulationError, match=match):
        simulate_driving(**args)
    assert not (tmp_path / "x.mcap").exists()


def test_a_drive_without_clouds_and_images_keeps_detections_and_truth(tmp_path: Path) -> None:
    full = read_topics(simulate_driving(scene="day", seed=1, duration_s=1.0,
                                        out=tmp_path / "a.mcap").path)
    lite = read_topics(simulate_driving(scene="day", seed=1, duration_s=1.0, image_hz=0,
                                        points=False, out=tmp_path / "b.mcap").path)
    assert set(full) - set(lite) == {"/lidar/points", "/camera/image/compressed"}
    for topic in ("/detections/camera", "/detections/lidar", "/ground_truth/objects"):
        assert [bytes(m.data.header.frame_id, "utf-8") for m in full[topic]] == [
            bytes(m.data.header.frame_id, "utf-8") for m in lite[topic]]
        assert [len(m.data.detections if hasattr(m.data, "detections") else m.data.objects)
                for m in full[topic]] == [
            len(m.data.detections if hasattr(m.data, "detections") else m.data.objects)
            for m in lite[topic]]


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.mcap"
    assert main(["simulate", "driving", "--scene", "night", "--seed", "2", "--duration-s", "0.5",
                 "--out", str(out)]) == 0
    assert "night drive, 0.5 s, seed 2" in capsys.readouterr().out
    assert main(["simulate", "driving", "--duration-s", "0.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--overwrite" in err and "overwrite=True" not in err
    assert main(["simulate", "driving", "--scene", "dusk", "--out", str(out)]) == 2
    # docs/driving.md's `--out /tmp/drives/day0.mcap`: a missing folder is made (issue 28)
    assert main(["simulate", "driving", "--out", str(tmp_path / "no" / "x.mcap"),
                 "--duration-s", "0.5"]) == 0
    assert (tmp_path / "no" / "x.mcap").is_file()
