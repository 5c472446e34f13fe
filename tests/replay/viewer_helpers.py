"""The Rerun viewer itself in tests: a headless viewer (Rerun's offscreen harness, software
Vulkan is enough) that opens ``.rrd`` files, moves the time cursor, saves screenshots and hands
back its own log — so a test sees what a user would, errors included."""

from __future__ import annotations

import os
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

TF_DUPLICATE = "Two entities define the same child frame"


@dataclass
class Rendered:
    timelines: dict[str, tuple[int, int]]
    errors: list[str]
    """ERROR lines the viewer logged for this recording, and error reports of its views."""
    graph: dict[str, Any]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def headless_viewer() -> Iterator[Any]:
    """A headless viewer for the test; skips when this machine cannot run one."""
    try:
        from rerun.experimental import ViewerClient
    except ImportError as err:
        pytest.skip(f"rerun has no ViewerClient: {err}")
    exe = Path(sys.executable).with_name("rerun")
    if not exe.exists():
        pytest.skip("no rerun viewer beside this Python")
    # Without a Vulkan driver (Mesa's lavapipe is enough: mesa-vulkan-drivers) the viewer falls
    # back to software GL, which starts but cannot get a render context headless and panics on
    # the first frame: that says nothing about the recordings, so skip before spawning.
    icd_dirs = [Path(d) / "vulkan" / "icd.d" for d in ("/usr/share", "/etc", "/usr/local/share")]
    if not os.environ.get("VK_ICD_FILENAMES") and not any(
            any(d.glob("*.json")) for d in icd_dirs if d.is_dir()):
        pytest.skip("no Vulkan driver (apt-get install mesa-vulkan-drivers): the viewer cannot "
                    "render headless")
    # The viewer keeps layouts and time cursors per application and recording in its data
    # folder: a fresh one per test, so that nothing from earlier sessions shows up.
    home = tempfile.mkdtemp(prefix="rerun-viewer-")
    saved = {k: os.environ.get(k) for k in ("XDG_DATA_HOME", "XDG_CONFIG_HOME")}
    os.environ["XDG_DATA_HOME"] = os.path.join(home, "data")
    os.environ["XDG_CONFIG_HOME"] = os.path.join(home, "config")
    try:
        viewer = ViewerClient.spawn(headless=True, port=_free_port(), executable_path=str(exe),
                                    hide_welcome_screen=True)  # fmt: skip
        viewer.get_state()
    except (RuntimeError, OSError, TimeoutError) as err:
        shutil.rmtree(home, ignore_errors=True)
        pytest.skip(f"the viewer does not start here (no graphics adapter?): {err}")
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    try:
        yield viewer
    finally:
        viewer.quit()
        shutil.rmtree(home, ignore_errors=True)


def render(viewer: Any, rrd: Path, png: Path, *, timeline: str | None = None,
           wait_s: float = 60.0) -> Rendered:  # fmt: skip
    """Open ``rrd``, wait until it has loaded, put the cursor at the end of ``timeline`` (the
    blueprint's by default), screenshot it to ``png``; what the viewer reported."""
    import numpy as np

    logs = viewer.get_logs()
    after = logs[-1].sequence if logs else None
    before = {r.store_id for r in viewer.get_state().recordings}
    opened = set(viewer.open(str(rrd.resolve())).store_ids)
    deadline = time.monotonic() + wait_s
    while True:
        state = viewer.get_state()
        ours = [r for r in state.recordings
                if (r.store_id in opened if opened else r.store_id not in before)]
        rec = next((r for r in ours if r.timelines), None)
        if rec is not None and not state.loading:
            break
        if time.monotonic() > deadline:
            raise AssertionError(f"{rrd}: the viewer did not finish loading in {wait_s} s")
        time.sleep(0.25)
    name = timeline or rec.current_timeline or rec.timelines[0].name
    tl = next(t for t in rec.timelines if t.name == name)
    if tl.time_type == "sequence":
        viewer.set_time(tl.name, sequence=tl.end, play_state="paused", recording=rec.store_id)
    else:
        viewer.set_time(tl.name, timestamp=np.datetime64(tl.end, "ns"), play_state="paused",
                        recording=rec.store_id)
    time.sleep(1.0)  # a few frames painted at that time
    viewer.save_screenshot(str(png.resolve()))
    state = viewer.get_state()
    errors = [e.message for e in viewer.get_logs(after_sequence=after) if e.level == "ERROR"]
    errors += [f"{v.name}: {r.summary}" for v in state.views for r in v.reports
               if r.severity == "error"]
    graph = viewer.get_transform_graph(rec.store_id, frame_filter="all")
    viewer.close("all")
    return Rendered(timelines={t.name: (t.start, t.end) for t in rec.timelines},
                    errors=errors, graph=graph)
