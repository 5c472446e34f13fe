"""Tracks products in Rerun: boxes coloured by track id (stable across frames), trails as line
strips, 2D and 3D."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rrd_helpers import assert_verifies, load_rrd

from replay.products import Boxes2D, Boxes3D, Tracks
from replay.rerun_sink import RerunSink
from replay.rerun_sink.products import track_colors


def _tracks2d(stamp: int, ids: list[int], x0: float) -> Tracks:
    n = len(ids)
    xyxy = np.array([[x0 + 50 * i, 10, x0 + 50 * i + 20, 50] for i in range(n)], float)
    trails = tuple(np.array([[x0 + 50 * i - 5, 30.0], [x0 + 50 * i + 10, 30.0]])
                   for i in range(n))
    return Tracks(stamp_ns=stamp, frame_id="camera",
                  boxes=Boxes2D(stamp_ns=stamp, frame_id="camera", xyxy=xyxy,
                                ids=np.array(ids), labels=("Car",) * n, scores=np.full(n, 0.5)),
                  ages=np.zeros(n, np.int64), hits=np.ones(n, np.int64),
                  time_since_update=np.zeros(n, np.int64), states=("confirmed",) * n,
                  trails=trails)


def test_track_colours_are_stable_and_distinct() -> None:
    a = track_colors([1, 2, 3, 1])
    assert a.shape == (4, 3) and a.dtype == np.uint8
    assert (a[0] == a[3]).all()
    assert len({tuple(c) for c in a[:3]}) == 3


def test_tracks_2d_and_3d_in_the_rrd(tmp_path: Path) -> None:
    path = tmp_path / "tracks.rrd"
    with RerunSink(rrd_path=path) as sink:
        for f, ids in enumerate([[1, 2], [2, 3]]):
            stamp = 1_000 + f
            sink.set_frame(f, stamp_ns=stamp, log_time_ns=stamp)
            sink.log_product("trk", _tracks2d(stamp, ids, 10.0 * f), frame_index=f,
                             stamp_ns=stamp)
        b3 = Boxes3D(stamp_ns=5, frame_id="lidar", centers_m=np.array([[1.0, 2.0, 0.5]]),
                     sizes_m=np.array([[4.0, 2.0, 1.5]]), yaw_rad=np.zeros(1), ids=np.array([7]),
                     labels=("Car",), scores=np.ones(1))
        sink.log_product("trk3d", Tracks(stamp_ns=5, frame_id="lidar", boxes=b3,
                                         trails=(np.array([[0.0, 2, 0.5], [1, 2, 0.5]]),)),
                         frame_index=2, stamp_ns=5)
        assert sink.counts["Tracks"] == 3
    assert_verifies(path)
    data = load_rrd(path)
    colours = data["/trk"].rows("Boxes2D:colors")
    packed = [int.from_bytes(bytes([*c, 255]), "big") for c in track_colors([1, 2, 3])]
    assert colours[0] == packed[:2]
    assert colours[1] == packed[1:]  # id 2 keeps its colour from frame 0 to frame 1
    assert data["/trk"].rows("Boxes2D:labels")[1] == ["Car #2 0.50", "Car #3 0.50"]
    strips = data["/trk/trails"].rows("LineStrips2D:strips")
    assert len(strips) == 2 and len(strips[0]) == 2
    assert data["/trk3d"].rows("CoordinateFrame:frame") == [["lidar"]]
    assert len(data["/trk3d/trails"].rows("LineStrips3D:strips")[0]) == 1
