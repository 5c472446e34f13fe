"""Field mappings: detections and tracks from any message type (replay.field_map), in a pipeline
and on the CLI, on the real iCA object-pipeline bag and on hand-built messages."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace as Obj
from typing import Any

import numpy as np
import pytest

from replay.cli import main
from replay.config import pipeline_from_dict
from replay.errors import ConfigError, FusionReplayError
from replay.field_map import FieldMapError, field_map_from_table, shipped_for
from replay.products import Boxes2D, Boxes3D, Tracks
from replay.runner import Runner

ICA = "ros1/ica_op-office-2017-11-02-14-57-39.bag"
DET, LOC, TRK = ("/object_pipeline/detection", "/object_pipeline/localization",
                 "/object_pipeline/tracking")


def _pipeline(bag: Path, inputs: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {"pipeline": {"recordings": [str(bag)], "driver": next(iter(inputs))},
            "sync": {"policy": "nearest", "max_diff_ms": 50}, "inputs": inputs, **extra}


def _first(bag: Path, inputs: dict[str, Any], n: int = 30) -> list[Any]:
    with Runner(pipeline_from_dict(_pipeline(bag, inputs))) as runner:
        return [r for _, r in zip(range(n), runner, strict=False)]


def test_ica_detections_as_written_in_the_issue(shared_dir: Path) -> None:
    """The mapping spelled out equals the raw fields of every message; the shipped one agrees."""
    from replay import open_recording

    bag = shared_dir / ICA
    written = {"topic": DET, "type": "ros_yolo_msgs/msg/ObjectsInBoxes",
               "boxes": "objects_vector", "x": "roi.x_offset", "y": "roi.y_offset",
               "w": "roi.width", "h": "roi.height", "label": "object.object_name",
               "score": "object.probability"}
    results = _first(bag, {"dets": written, "auto": {"topic": DET}})
    with open_recording(bag) as rec:
        raw = [m.data for _, m in zip(range(len(results)), rec.messages(topics=[DET]),
                                      strict=False)]
    assert len(results) == 30
    for res, msg in zip(results, raw, strict=True):
        b = res.products["dets"]
        assert isinstance(b, Boxes2D) and b.frame_id == msg.header.frame_id
        want = np.asarray([[o.roi.x_offset, o.roi.y_offset, o.roi.x_offset + o.roi.width,
                            o.roi.y_offset + o.roi.height] for o in msg.objects_vector],
                          dtype=np.float64).reshape(-1, 4)
        np.testing.assert_array_equal(b.xyxy, want)
        assert b.labels == tuple(o.object.object_name for o in msg.objects_vector)
        np.testing.assert_allclose(b.scores, [o.object.probability for o in msg.objects_vector])
        np.testing.assert_array_equal(res.products["auto"].xyxy, b.xyxy)


def test_ica_tracks_and_3d_boxes(shared_dir: Path) -> None:
    results = _first(shared_dir / ICA, {"loc": {"topic": LOC}, "theirs": {"topic": TRK}}, n=20)
    seen_ids: set[int] = set()
    for res in results:
        loc = res.products["loc"]
        assert isinstance(loc, Boxes3D)
        assert np.all(loc.sizes_m >= 0) and np.all(loc.centers_m[:, 2] > 0)  # in front
        trk = res.products.get("theirs")
        if trk is not None:
            assert isinstance(trk, Tracks) and len(trk) == trk.boxes.xyxy.shape[0]
            seen_ids.update(int(i) for i in trk.ids)
    assert len(seen_ids) >= 2


def test_tracker_on_mapped_detections(shared_dir: Path) -> None:
    doc = _pipeline(shared_dir / ICA, {"dets": {"topic": DET}})
    doc["modules"] = [{"name": "trk", "type": "sort", "inputs": {"detections": "dets"}}]
    with Runner(pipeline_from_dict(doc)) as runner:
        tracks = [r.products["trk.tracks"] for _, r in zip(range(40), runner, strict=False)]
    assert any(len(t) for t in tracks)


def test_wrong_field_path_is_one_line_with_the_fields(shared_dir: Path) -> None:
    table = {**dict(shipped_for("ros_yolo_msgs/msg/ObjectsInBoxes") or {}), "topic": DET,
             "x": "roi.x_offse"}
    with pytest.raises(FieldMapError) as err:
        _first(shared_dir / ICA, {"dets": table}, n=1)
    text = str(err.value)
    assert "\n" not in text and "'roi.x_offse'" in text and "inputs.dets.x" in text
    assert "x_offset, y_offset, height, width, do_rectify" in text
    with pytest.raises(FieldMapError, match=r"boxes: field path 'objects': .* no field "
                                            r"'objects' \(fields: header, objects_vector\)"):
        _first(shared_dir / ICA, {"dets": {**table, "x": "roi.x_offset",
                                           "boxes": "objects"}}, n=1)
    with pytest.raises(FieldMapError, match=r"mapping is for vision_msgs/msg/Detection2DArray, "
                                            r"the topic holds ros_yolo_msgs"):
        _first(shared_dir / ICA, {"dets": {"topic": DET,
                                           "type": "vision_msgs/msg/Detection2DArray"}}, n=1)


def test_config_errors_name_the_key(tmp_path: Path) -> None:
    bag = tmp_path / "x.bag"
    with pytest.raises(ConfigError, match=r"inputs\.d\.colour: unknown key"):
        pipeline_from_dict(_pipeline(bag, {"d": {"topic": "/t", "colour": "red"}}))
    with pytest.raises(ConfigError, match=r"inputs\.d: a 2D mapping needs x, y, w, h"):
        pipeline_from_dict(_pipeline(bag, {"d": {"topic": "/t", "x": "a", "y": "b"}}))
    with pytest.raises(ConfigError, match=r"inputs\.d\.x: 'a\.\.b' is not a field path"):
        pipeline_from_dict(_pipeline(bag, {"d": {"topic": "/t", "x": "a..b", "y": "b",
                                                 "w": "c", "h": "d"}}))
    with pytest.raises(ConfigError, match=r"'d' is already a stream name"):
        pipeline_from_dict({**_pipeline(bag, {"d": {"topic": "/t"}}),
                            "streams": {"d": {"topic": "/u"}}})


def test_echo_fields_and_map(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = str(shared_dir / ICA)
    assert main(["echo", "--fields", "object_pipeline_msgs/msg/TrackedObjects", bag]) == 0
    out = capsys.readouterr().out
    assert "tracked_objects[].id  " in out and "tracked_objects[].roi.x_offset" in out
    assert "shipped mapping: boxes='tracked_objects'" in out
    assert main(["info", "--types", bag]) == 0
    out = capsys.readouterr().out
    assert out.count("\n--- /object_pipeline/") == 2 and out.startswith("--- /object_pipeline/")
    assert "objects_in_boxes[].min.x" in out
    assert main(["echo", bag, "--topic", TRK, "--map", "shipped", "--limit", "2"]) == 0
    out = capsys.readouterr().out
    assert out.count("--- /object_pipeline/tracking  Tracks") == 2 and "id 1545" in out
    assert main(["echo", bag, "--topic", DET, "--map", "x=roi.nope", "--limit", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has no field 'nope'" in err


def test_echo_fields_of_a_builtin_type(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["echo", "--fields", "vision_msgs/msg/Detection3DArray"]) == 0
    out = capsys.readouterr().out
    import re

    assert re.search(r"\n  detections\[\]\.bbox\.center\.orientation\.w +float64\n", out)
    assert main(["echo", "--fields", "no_pkg/msg/Nothing"]) == 2
    assert "--msg-path" in capsys.readouterr().err


def _autoware_object(uuid: list[int], label: int, p: float, xyz: tuple[float, float, float],
                     yaw: float) -> Obj:
    q = Obj(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = Obj(position=Obj(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=q)
    return Obj(object_id=Obj(uuid=uuid), existence_probability=0.9,
              classification=[Obj(label=label, probability=p)],
              kinematics=Obj(pose_with_covariance=Obj(pose=pose, covariance=[0.0] * 36)),
              shape=Obj(type=0, dimensions=Obj(x=4.5, y=1.8, z=1.5)))


def test_shipped_autoware_tracked_objects() -> None:
    table = shipped_for("autoware_perception_msgs/msg/TrackedObjects")
    assert table is not None
    fmap = field_map_from_table(table, where="t")
    msg = Obj(header=Obj(stamp=Obj(sec=10, nanosec=5), frame_id="map"), objects=[
        _autoware_object(list(range(16)), 1, 0.8, (10.0, 2.0, 0.5), 0.3),
        _autoware_object([255] * 16, 7, 0.6, (-3.0, 1.0, 0.9), -1.0)])
    tracks = fmap.apply(msg)
    assert isinstance(tracks, Tracks) and tracks.stamp_ns == 10_000_000_005
    b = tracks.boxes
    assert isinstance(b, Boxes3D) and b.frame_id == "map" and b.labels == ("car", "pedestrian")
    assert b.ids.tolist() == [int.from_bytes(bytes(range(8)), "little", signed=True), -1]
    np.testing.assert_allclose(b.yaw_rad, [0.3, -1.0])
    np.testing.assert_allclose(b.sizes_m[0], [4.5, 1.8, 1.5])
    np.testing.assert_allclose(b.scores, [0.8, 0.6])


def test_shipped_derived_object_array() -> None:
    fmap = field_map_from_table(shipped_for("derived_object_msgs/ObjectArray") or {}, where="t")
    obj = Obj(id=42, pose=Obj(position=Obj(x=1.0, y=2.0, z=3.0),
                            orientation=Obj(x=0.0, y=0.0, z=0.0, w=1.0)),
             shape=Obj(type=1, dimensions=[2.0, 1.0, 0.5]), classification=6)
    tracks = fmap.apply(Obj(header=Obj(stamp=Obj(sec=1, nanosec=0), frame_id="base"),
                           objects=[obj]))
    assert isinstance(tracks, Tracks)
    assert tracks.ids.tolist() == [42] and tracks.boxes.labels == ("car",)
    np.testing.assert_allclose(tracks.boxes.sizes_m, [[2.0, 1.0, 0.5]])  # type: ignore[union-attr]


def test_vision_msgs_center_anchor_and_corner_keys() -> None:
    fmap = field_map_from_table(shipped_for("vision_msgs/msg/Detection2DArray") or {}, where="t")
    det = Obj(bbox=Obj(center=Obj(position=Obj(x=50.0, y=40.0), theta=0.0), size_x=20.0,
                     size_y=10.0), results=[Obj(hypothesis=Obj(class_id="car", score=0.7))])
    b = fmap.apply(Obj(header=Obj(stamp=Obj(sec=0, nanosec=7), frame_id="cam"), detections=[det]))
    assert isinstance(b, Boxes2D)
    np.testing.assert_array_equal(b.xyxy, [[40.0, 35.0, 60.0, 45.0]])
    corners = field_map_from_table({"boxes": "d", "x1": "a", "y1": "b", "x2": "c", "y2": "e",
                                    "stamp": "", "frame_id": ""}, where="t")
    got = corners.apply(Obj(d=[Obj(a=1, b=2, c=3, e=4)]), stamp_ns=99)
    assert isinstance(got, Boxes2D) and got.stamp_ns == 99
    np.testing.assert_array_equal(got.xyxy, [[1, 2, 3, 4]])


def test_a_path_missing_at_run_time_is_one_line() -> None:
    fmap = field_map_from_table({"boxes": "objs", "x": "r.x", "y": "r.y", "w": "r.w",
                                 "h": "r.hh", "stamp": "", "frame_id": ""}, where="inputs.d")
    with pytest.raises(FusionReplayError) as err:
        fmap.apply(Obj(objs=[Obj(r=Obj(x=1, y=2, w=3, h=4))]))
    assert str(err.value) == ("inputs.d.h: field path 'r.hh': SimpleNamespace has no field "
                              "'hh' (fields: h, w, x, y)")
