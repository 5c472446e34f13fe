"""The KITTI 0012 tracker table: every tracker of ``kitti_0012_run.toml`` replayed on a
converted recording, its tracks written as KITTI result files (3D tracks taken into the
camera through the recording's ``/tf_static`` and ``CameraInfo``), scored per class.

Columns: CLEAR MOTA / MOTP, IDF1, HOTA (this project's TrackEval-equal metrics with TrackEval's
KITTI preprocessing: 2D IoU ≥ 0.5, car and pedestrian only) and AB3DMOT's sAMOTA / AMOTA /
AMOTP (its evaluation script's definitions, ``metrics.mot3d``: 3D IoU ≥ 0.25 for 3D tracks,
2D IoU ≥ 0.5 for image tracks; car, pedestrian, cyclist).

    .venv/bin/python examples/tracking/kitti_0012_figures.py /tmp/kitti-recordings/0012.mcap \\
        --labels ../shared/recordings/kitti/tracking/training/label_02/0012.txt --out /tmp/trk
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from metrics.kitti import load_kitti_sequence
from metrics.mot3d import evaluate_3dmot_files
from metrics.track_results import camera_of_recording, write_kitti_tracking, write_mot_challenge
from metrics.tracking import evaluate_sequence
from replay.config import load_pipeline
from replay.products import Boxes3D
from replay.runner import Runner

EXAMPLE = Path(__file__).resolve().with_name("kitti_0012_run.toml")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--labels", type=Path, required=True, help="label_02/0012.txt")
    ap.add_argument("--out", type=Path, default=None, help="result files go here")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="kitti_trk_"))
    toml = out / "run.toml"
    out.mkdir(parents=True, exist_ok=True)
    toml.write_text(EXAMPLE.read_text().replace("@KITTI_RECORDINGS@",
                                                str(args.recording.resolve().parent)))
    with Runner(load_pipeline(toml)) as runner:
        results = list(runner.frames())
    camera = camera_of_recording(args.recording)
    names = sorted({k.split(".")[0] for k in results[0].products})
    print("| tracker | class | MOTA | MOTP | IDF1 | HOTA | sAMOTA | AMOTA | AMOTP |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in names:
        frames = [(r.index, r.products[f"{name}.tracks"]) for r in results]
        kitti = write_kitti_tracking(out / name / "0012.txt", frames, camera=camera)
        write_mot_challenge(out / name / "0012_mot.txt", frames, camera=camera)
        three_d = isinstance(frames[0][1].boxes, Boxes3D)
        for cls in ("car", "pedestrian", "cyclist"):
            m = evaluate_3dmot_files(args.labels, kitti, cls=cls, num_frames=len(frames),
                                     iou3d=three_d)
            clear = ["–"] * 4
            if cls != "cyclist":
                s = evaluate_sequence(load_kitti_sequence(args.labels, kitti, cls=cls,
                                                          num_frames=len(frames))).summary()
                clear = [f"{100 * s[k]:.1f}" for k in ("MOTA", "MOTP", "IDF1", "HOTA")]
            print(f"| {name} | {cls} | " + " | ".join(clear) + " | "
                  + " | ".join(f"{100 * v:.1f}" for v in (m.samota, m.amota, m.amotp)) + " |")
    print(f"\nresult files: {out}")


if __name__ == "__main__":
    main()
