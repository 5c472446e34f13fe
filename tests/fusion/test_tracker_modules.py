"""The trackers as pipeline modules: a recording written with the project's writer (detections,
embeddings, a camera image) run through ``Runner``; bad input; determinism; the Tracks product
written back to an MCAP."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fusion.errors import ModelError
from fusion.trackers.modules import TrackerInputError
from replay import registry
from replay.config import pipeline_from_dict
from replay.errors import ModuleConfigError, ReplayError
from replay.export import ProductWriter
from replay.module import ModuleFrame
from replay.products import Boxes2D, Boxes3D, Tracks
from replay.runner import Runner
from replay.sources.writer import McapWriter
from tests.fusion.tracker_helpers import box

TRACKERS_2D = ("sort", "ocsort", "bytetrack", "deepsort", "ukf_deepsort")
STEP_NS = 100_000_000


def _det_array(store: Any, stamp_ns: int, boxes: list[list[float]], labels: list[str],
               scores: list[float]) -> Any:
    t = store.types
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                      frame_id="camera")
    dets = []
    for (x1, y1, x2, y2), lab, s in zip(boxes, labels, scores, strict=True):
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        hyp = t["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id=lab, score=s),
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)))
        centre = t["vision_msgs/msg/Pose2D"](
            position=t["vision_msgs/msg/Point2D"](x=(x1 + x2) / 2, y=(y1 + y2) / 2), theta=0.0)
        bbox = t["vision_msgs/msg/BoundingBox2D"](center=centre, size_x=x2 - x1, size_y=y2 - y1)
        dets.append(t["vision_msgs/msg/Detection2D"](header=header, results=[hyp], bbox=bbox,
                                                     id=""))
    return t["vision_msgs/msg/Detection2DArray"](header=header, detections=dets)


def _embeddings(store: Any, emb: np.ndarray) -> Any:
    t = store.types
    dims = [t["std_msgs/msg/MultiArrayDimension"](label="detections", size=emb.shape[0],
                                                   stride=emb.size),
            t["std_msgs/msg/MultiArrayDimension"](label="embedding", size=emb.shape[1],
                                                   stride=emb.shape[1])]
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
    return t["std_msgs/msg/Float32MultiArray"](layout=layout,
                                               data=emb.astype(np.float32).reshape(-1))


def _image(store: Any, stamp_ns: int, boxes: list[list[float]], colours: list[tuple[int, ...]]
           ) -> Any:
    import cv2

    img = np.full((240, 640, 3), 40, np.uint8)
    for (x1, y1, x2, y2), c in zip(boxes, colours, strict=True):
        img[int(y1):int(y2), int(x1):int(x2)] = c
    ok, png = cv2.imencode(".png", img[..., ::-1])
    assert ok
    t = store.types
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                      frame_id="camera")
    return t["sensor_msgs/msg/CompressedImage"](header=header, format="png",
                                                data=np.frombuffer(png.tobytes(), np.uint8))


def _bounce_frames() -> list[list[list[float]]]:
    xs = [*range(0, 60, 6), *range(54, -1, -6)]
    return [[box(300 + x, 120), box(420 - x, 120)] for x in xs]


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two objects (a red car, a blue pedestrian) that meet and turn back, with embeddings
    and a PNG camera image per frame."""
    path = tmp_path_factory.mktemp("drive") / "drive.mcap"
    with McapWriter(path) as out:
        store = out.typestore
        out.add_topic("/detections/camera", "vision_msgs/msg/Detection2DArray")
        out.add_topic("/detections/camera/embeddings", "std_msgs/msg/Float32MultiArray")
        out.add_topic("/camera/image/compressed", "sensor_msgs/msg/CompressedImage")
        rng = np.random.default_rng(3)
        for k, boxes in enumerate(_bounce_frames()):
            stamp = 1_000_000_000 + k * STEP_NS
            out.write("/detections/camera", stamp,
                      _det_array(store, stamp, boxes, ["Car", "Pedestrian"], [0.9, 0.8]))
            emb = np.eye(2, 16) + rng.normal(0, 0.05, (2, 16))
            out.write("/detections/camera/embeddings", stamp, _embeddings(store, emb))
            out.write("/camera/image/compressed", stamp,
                      _image(store, stamp, boxes, [(220, 30, 30), (30, 30, 220)]))
    return path


def _pipeline(path: Path, modules: list[dict[str, Any]]) -> Any:
    return pipeline_from_dict({
        "pipeline": {"name": "trk", "recordings": [str(path)], "driver": "dets"},
        "sync": {"policy": "nearest", "max_diff_ms": 10},
        "streams": {"dets": {"topic": "/detections/camera"},
                    "emb": {"topic": "/detections/camera/embeddings"},
                    "img": {"topic": "/camera/image/compressed"}},
        "modules": modules,
    }, source="trk")


def _final_sides(results: list[Any], key: str) -> tuple[int, int]:
    tracks = results[-1].products[key]
    order = np.argsort(tracks.boxes.xyxy[:, 0])
    return int(tracks.ids[order[0]]), int(tracks.ids[order[-1]])


def test_every_tracker_runs_in_a_pipeline_and_appearance_keeps_the_ids(drive: Path) -> None:
    modules = [{"name": n, "type": n, "inputs": {"detections": "dets"}} for n in TRACKERS_2D]
    modules[0]["params"] = {"max_age": 3, "min_hits": 1}
    for m in modules[3:]:
        m["inputs"] = {"detections": "dets", "embeddings": "emb"}
    modules.append({"name": "deep_crop", "type": "deepsort",
                    "inputs": {"detections": "dets", "image": "img"},
                    "params": {"appearance": "crop"}})
    modules.append({"name": "deep_none", "type": "deepsort", "inputs": {"detections": "dets"},
                    "params": {"appearance": "none"}})
    with Runner(_pipeline(drive, modules)) as runner:
        results = list(runner.frames())
    assert len(results) == 20
    for r in results:  # every frame has a Tracks product from every tracker
        assert all(isinstance(r.products[f"{m['name']}.tracks"], Tracks) for m in modules)
    last = results[-1].products["deepsort.tracks"]
    assert last.states == ("confirmed", "confirmed")
    assert sorted(last.boxes.labels) == ["Car", "Pedestrian"]
    assert all(t.shape[1] == 2 and t.shape[0] == 20 for t in last.trails)
    assert list(last.ages) == [19, 19]
    # motion alone follows the constant-velocity guess through the meeting point: ids switch
    assert _final_sides(results, "sort.tracks") == (2, 1)
    assert _final_sides(results, "deep_none.tracks") == (2, 1)
    # appearance (recorded embeddings, or the crop embedding of the image) keeps them
    for key in ("deepsort.tracks", "ukf_deepsort.tracks", "deep_crop.tracks"):
        assert _final_sides(results, key) == (1, 2), key


def test_tracks_written_back_as_a_topic(drive: Path, tmp_path: Path) -> None:
    from metrics.topics import read_recording_frames

    modules = [{"name": "bt", "type": "bytetrack", "inputs": {"detections": "dets"}}]
    out = tmp_path / "tracks.mcap"
    with Runner(_pipeline(drive, modules)) as runner, \
            ProductWriter(out, {"bt.tracks": "/tracks/bytetrack"}) as writer:
        results: list[Any] = []
        runner.run(on_frame=lambda r: (results.append(r), writer.on_frame(r)))
    assert writer.messages == 20
    assert not out.with_name("tracks.mcap.partial").exists()
    gt, _pred = read_recording_frames(out, gt_topic="/tracks/bytetrack",
                                     pred_topic="/tracks/bytetrack")
    assert len(gt) == 20
    last = results[-1].products["bt.tracks"]
    assert gt[-1].ids == tuple(str(i) for i in last.ids)
    np.testing.assert_allclose(gt[-1].boxes, last.boxes.xyxy, atol=1e-9)
    assert gt[-1].classes == last.boxes.labels


def _frame(k: int, boxes: Any, **inputs: Any) -> ModuleFrame:
    return ModuleFrame(index=k, stamp_ns=k * STEP_NS, inputs={"detections": boxes, **inputs})


def _b2(xyxy: list[list[float]], labels: tuple[str, ...] | None = None,
        scores: list[float] | None = None) -> Boxes2D:
    a = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    return Boxes2D(stamp_ns=0, frame_id="camera", xyxy=a, labels=labels or ("Car",) * len(a),
                   scores=np.asarray(scores if scores is not None else [0.9] * len(a)))


@pytest.mark.parametrize("name", TRACKERS_2D)
def test_bad_boxes_name_the_module_frame_and_value(name: str) -> None:
    m = registry.create(name, {"appearance": "none"} if "deep" in name else {})
    m.step(_frame(0, _b2([box(100, 100)])))
    with pytest.raises(TrackerInputError, match=rf"module '{name}' frame 1: detection 1 has "
                       r"size \(w, h\) \[-10.0, 80.0\]"):
        m.step(_frame(1, _b2([box(100, 100), [60, 60, 50, 140]])))
    with pytest.raises(TrackerInputError, match=r"frame 2: detection 0 has size .*nan"):
        m.step(_frame(2, _b2([[math.nan, 0, 10, 10]])))
    with pytest.raises(TrackerInputError, match=r"frame 3: detection 0 has score NaN"):
        m.step(_frame(3, _b2([box(100, 100)], scores=[math.nan])))
    m.step(_frame(5, _b2([box(100, 100)])))
    with pytest.raises(TrackerInputError, match=r"frame 4: stamp 400000000 ns is not after the "
                       r"previous frame's 500000000 ns \(frames out of order"):
        m.step(_frame(4, _b2([box(100, 100)])))


def test_unknown_parameters_and_bad_values_are_refused() -> None:
    with pytest.raises(ModuleConfigError, match=r"module 'sort': max_agee: unknown parameter "
                       r"\(allowed: .*max_age"):
        registry.create("sort", {"max_agee": 3})
    with pytest.raises(ModuleConfigError, match=r"module 'bytetrack': track_buffer: must be >= 0"):
        registry.create("bytetrack", {"track_buffer": -1})
    with pytest.raises(ModuleConfigError, match=r"appearance: unknown source 'colour'"):
        registry.create("deepsort", {"appearance": "colour"})
    with pytest.raises(ModuleConfigError, match=r"classes.Car.max_agge: unknown key"):
        registry.create("ab3dmot", {"classes": {"Car": {"metric": "giou_3d", "threshold": -0.2,
                                                        "algorithm": "hungarian", "min_hits": 3,
                                                        "max_agge": 2}}})
    with pytest.raises(ModuleConfigError, match=r"classes.Car.metric: 'iou' \(allowed"):
        registry.create("ab3dmot", {"classes": {"Car": {"metric": "iou", "threshold": 0.2,
                                                        "algorithm": "greedy", "min_hits": 1,
                                                        "max_age": 2}}})


def test_appearance_sources_and_their_errors(tmp_path: Path) -> None:
    m = registry.create("deepsort")
    with pytest.raises(TrackerInputError, match=r"module 'deepsort' frame 0: no embeddings or "
                       r"image input in this frame: bind 'embeddings' or 'image', or set "
                       r"appearance = 'none'"):
        m.step(_frame(0, _b2([box(100, 100)])))
    m = registry.create("deepsort", {"embedding_dim": 8})
    with pytest.raises(TrackerInputError, match=r"frame 0: 2 embeddings for 1 detections"):
        m.step(_frame(0, _b2([box(100, 100)]), embeddings=np.zeros((2, 8))))
    with pytest.raises(TrackerInputError, match=r"frame 1: embedding length 4, expected 8"):
        m.step(_frame(1, _b2([box(100, 100)]), embeddings=np.ones((1, 4))))
    with pytest.raises(ModuleConfigError, match=r"model_path: appearance = 'model' needs"):
        registry.create("deepsort", {"appearance": "model"})
    with pytest.raises(ModelError, match=r"module 'deepsort': re-identification model .*"
                       r"nope.pt does not exist"):
        registry.create("deepsort", {"appearance": "model",
                                     "model_path": str(tmp_path / "nope.pt")})


@pytest.mark.parametrize("name", ["deepsort", "ukf_deepsort"])
def test_fused_boxes_take_their_camera_rows_embedding(name: str) -> None:
    """ds_fusion's boxes are not in the camera detections' order: with ``camera_index`` the
    tracker takes each box's own recorded embedding, so reversing the boxes (and adding a
    LiDAR-only box, index -1, without appearance) gives the tracks of those boxes with their
    embeddings given in that order."""
    rng = np.random.default_rng(3)
    emb = rng.normal(size=(2, 16)).astype(np.float32)
    ref, fused = registry.create(name), registry.create(name)
    for k in range(12):
        # two pedestrians crossing: their boxes swap sides at frame 6
        xs = [100.0 + 20 * k, 340.0 - 20 * k]
        cam = [box(x, 200) for x in xs]
        # the reference: the same boxes in the fused order, each with its own embedding
        want = ref.step(_frame(k, _b2([cam[1], cam[0]]), embeddings=emb[[1, 0]]))["tracks"]
        shuffled = dataclasses.replace(_b2([cam[1], cam[0], box(900, 100)]),
                                       camera_index=np.array([1, 0, -1]))
        got = fused.step(_frame(k, shuffled, embeddings=emb))["tracks"]
        camera_tracks = [(int(i), b.tolist()) for i, b in zip(got.boxes.ids, got.boxes.xyxy,
                                                              strict=True) if b[0] < 800]
        assert sorted(camera_tracks) == sorted(
            (int(i), b.tolist()) for i, b in zip(want.boxes.ids, want.boxes.xyxy, strict=True))
    bad = dataclasses.replace(_b2([box(100, 100)]), camera_index=np.array([2]))
    with pytest.raises(TrackerInputError, match=r"frame 12: detection 0 is camera detection 2, "
                       r"but the embeddings hold 2 rows"):
        fused.step(_frame(12, bad, embeddings=emb))


def test_torchscript_reid_model_by_path(drive: Path, tmp_path: Path) -> None:
    import torch

    class MeanColour(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x.mean(dim=(2, 3))

    path = tmp_path / "reid.pt"
    torch.jit.script(MeanColour()).save(str(path))
    modules = [{"name": "deep", "type": "deepsort",
                "inputs": {"detections": "dets", "image": "img"},
                "params": {"appearance": "model", "model_path": str(path),
                           "model_input_hw": [32, 16]}}]
    with Runner(_pipeline(drive, modules)) as runner:
        results = list(runner.frames())
    assert _final_sides(results, "deep.tracks") == (1, 2)


def _b3(centres: list[list[float]], labels: tuple[str, ...]) -> Boxes3D:
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    n = c.shape[0]
    return Boxes3D(stamp_ns=0, frame_id="lidar", centers_m=c,
                   sizes_m=np.tile([4.0, 1.8, 1.5], (n, 1)),
                   yaw_rad=np.zeros(n), labels=labels, scores=np.ones(n))


def test_ab3dmot_module_bad_input_and_unknown_class() -> None:
    m = registry.create("ab3dmot")
    out = m.step(_frame(0, _b3([[10, 0, 0]], ("Car",))))["tracks"]
    assert isinstance(out, Tracks) and isinstance(out.boxes, Boxes3D)
    with pytest.raises(TrackerInputError, match=r"module 'ab3dmot' frame 1: detection 0 has "
                       r"class 'Truck', which the per-class settings do not know \(Car, "
                       r"Pedestrian, Cyclist\)"):
        m.step(_frame(1, _b3([[10, 0, 0]], ("Truck",))))
    bad = Boxes3D(stamp_ns=0, frame_id="lidar", centers_m=np.zeros((1, 3)),
                  sizes_m=np.array([[4.0, -1.0, 1.5]]), yaw_rad=np.zeros(1), labels=("Car",))
    with pytest.raises(TrackerInputError, match=r"frame 2: detection 0 has size \(l, w, h\) "
                       r"\[4.0, -1.0, 1.5\]"):
        m.step(_frame(2, bad))


def test_ab3dmot_ego_motion_compensation_through_tf() -> None:
    """The ego car drives +1 m per frame in ``odom``; a parked car 20 m ahead comes 1 m nearer
    in the LiDAR frame each frame. With compensation the prediction moves with it, so the
    filter sees a parked car (velocity ~0); without, it learns -1 m/frame."""
    from replay.tf import StaticTransform, TransformBuffer

    def run(ego: str) -> float:
        m = registry.create("ab3dmot", {"ego_frame": ego})
        for k in range(8):
            tf = TransformBuffer(static=(
                StaticTransform(parent="odom", child="lidar", translation_m=(float(k), 0.0, 0.0),
                                rotation_xyzw=(0.0, 0.0, 0.0, 1.0)),))
            m.step(ModuleFrame(index=k, stamp_ns=k * STEP_NS, tf=tf,
                               inputs={"detections": _b3([[20.0 - k, 0, 0]], ("Car",))}))
        return float(m.tracker.table["x"][m.tracker.rows_of("Car")[0], 7])
    assert abs(run("odom")) < 0.05
    assert run("") < -0.5


@pytest.mark.parametrize("name", [*TRACKERS_2D, "ab3dmot"])
def test_determinism_and_reset(name: str) -> None:
    rng = np.random.default_rng(7)
    frames = []
    base3 = np.c_[rng.uniform(5, 40, 6), rng.uniform(-10, 10, 6), np.zeros(6)]
    base2 = rng.uniform(50, 600, (6, 2))
    emb = rng.normal(size=(6, 8))
    for k in range(30):  # six objects drifting with noise, two of them missed at random
        keep = np.sort(rng.permutation(6)[:4])
        if name == "ab3dmot":
            c = base3 + np.array([0.5 * k, 0.0, 0.0]) + rng.normal(0, 0.1, (6, 3))
            labels = ("Car", "Pedestrian", "Cyclist") * 2
            frames.append(_frame(k, _b3(c[keep].tolist(), tuple(labels[i] for i in keep))))
        else:
            xy = base2 + 3 * k + rng.normal(0, 1, (6, 2))
            frames.append(_frame(k, _b2(np.c_[xy, xy + 40][keep].tolist(),
                                        scores=rng.uniform(0.2, 1, 6)[keep].tolist()),
                                 embeddings=emb[keep] + rng.normal(0, 0.1, (4, 8))))
    def run(m: Any) -> list[tuple[Any, ...]]:
        out = []
        for f in frames:
            t = m.step(f)["tracks"]
            b = t.boxes.xyxy if isinstance(t.boxes, Boxes2D) else t.boxes.centers_m
            out.append((t.ids.tolist(), np.round(b, 9).tolist(), t.states))
        return out
    m = registry.create(name)
    first = run(m)
    m.reset()
    assert run(m) == first
    assert run(registry.create(name)) == first
    assert any(ids for ids, _, _ in first)


def test_runner_names_the_module_on_bad_input(drive: Path) -> None:
    modules = [{"name": "trk", "type": "deepsort", "inputs": {"detections": "dets"}}]
    with Runner(_pipeline(drive, modules)) as runner, \
            pytest.raises(ReplayError, match=r"module 'trk' \(deepsort\) at frame 0 .*no "
                          r"embeddings or image input"):
        list(runner.frames())
