"""A job's tracks as benchmark result files, for the ``tracking`` and ``mot3d`` kinds.

:class:`TrackCollector` keeps every frame's :class:`~replay.products.Tracks` and writes them as
KITTI tracking and MOTChallenge result files (:mod:`metrics.track_results`; 3D tracks through
the recording's ``/tf_static`` and ``CameraInfo``). Frame numbers follow KITTI's converted
recordings — frame ``k`` stamped ``1 s + k · 100 ms`` (``convert kitti``; the driving
simulator's LiDAR ticks are on the same grid) — when every frame's stamp is on that grid, and
are the runner's frame index otherwise.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from metrics.errors import MetricsError
from metrics.kitti import KittiLabels, read_kitti_labels
from metrics.track_results import (
    KittiCamera,
    camera_of_recording,
    kitti_tracking_lines,
    mot_challenge_lines,
)
from replay.convert.kitti import FRAME_PERIOD_NS, START_NS
from replay.errors import FusionReplayError
from replay.products import Boxes3D, Tracks

__all__ = ["TrackCollector"]


class TrackCollector:
    """The ``Tracks`` of a job's frames (other products are not collected)."""

    def __init__(self, recording_path: Path, metric: str) -> None:
        self.recording_path = recording_path
        self.metric = metric
        self.frames: list[tuple[int, int, Tracks]] = []
        """(runner index, stamp, tracks)."""
        self._camera: KittiCamera | None = None

    def add(self, index: int, stamp_ns: int, product: object) -> None:
        if isinstance(product, Tracks):
            self.frames.append((index, stamp_ns, product))

    def __bool__(self) -> bool:
        return bool(self.frames)

    def frame_numbers(self) -> dict[int, int]:
        """Runner index → the frame number written (see the module docstring)."""
        offsets = [stamp - START_NS for _, stamp, _ in self.frames]
        kitti = all(o >= 0 and o % FRAME_PERIOD_NS == 0 for o in offsets)
        return {i: (o // FRAME_PERIOD_NS if kitti else i)
                for (i, _, _), o in zip(self.frames, offsets, strict=True)}

    def camera(self) -> KittiCamera | None:
        """The recording's camera, needed for 3D tracks (``None`` for image tracks)."""
        if not any(isinstance(t.boxes, Boxes3D) for _, _, t in self.frames):
            return None
        if self._camera is None:
            try:
                self._camera = camera_of_recording(self.recording_path)
            except FusionReplayError as err:
                raise MetricsError(
                    f"metric {self.metric}: 3D tracks need the recording's /tf_static and "
                    f"/camera/camera_info for KITTI result files ({err}); set result_files = "
                    "false to skip them") from err
        return self._camera

    def _numbered(self) -> list[tuple[int, Tracks]]:
        numbers = self.frame_numbers()
        return [(numbers[i], t) for i, _, t in self.frames]

    def kitti_text(self) -> str:
        try:
            lines = kitti_tracking_lines(self._numbered(), camera=self.camera())
        except MetricsError as err:
            raise MetricsError(f"metric {self.metric}: {err}") from err
        return "".join(f"{line}\n" for line in lines)

    def mot_text(self) -> str:
        try:
            lines = mot_challenge_lines(self._numbered(), camera=self.camera())
        except MetricsError as err:
            raise MetricsError(f"metric {self.metric}: {err}") from err
        return "".join(f"{line}\n" for line in lines)

    def kitti_labels(self) -> KittiLabels:
        """The tracks as a parsed KITTI result table."""
        with tempfile.TemporaryDirectory(prefix="fusion-replay-tracks-") as tmp:
            path = Path(tmp) / "tracks.txt"
            path.write_text(self.kitti_text())
            return read_kitti_labels(path)

    def files(self) -> dict[str, bytes]:
        if not self.frames:
            return {}
        return {f"tracks-{self.metric}.kitti.txt": self.kitti_text().encode(),
                f"tracks-{self.metric}.mot.txt": self.mot_text().encode()}
