"""``view`` on every shared and shipped recording: each topic is shown or counted in the one
"not shown" line, and no ``.rrd`` defines a TF child frame on two entities."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from rrd_helpers import child_frame_owners, load_rrd
from scenes import SHARED_RECORDINGS

from replay.cli import main
from replay.rerun_sink import topic_entity
from replay.sources import open_recording
from replay.tf_links import TF_TYPES
from replay.viewing import view_recording

SHARED = SHARED_RECORDINGS
NOT_SHOWN = re.compile(r"^not shown: (\d+) topics? ")


def _check(path: Path, tmp_path: Path) -> tuple[set[str], int, str]:
    rrd = tmp_path / (path.name + ".rrd")
    with open_recording(path) as rec:
        summary = view_recording(rec, rrd_path=rrd, progress=False)
        topics = {t.name: t.msgtype for t in rec.topics if t.count}
    entities = load_rrd(rrd)
    owners = child_frame_owners(entities)
    assert {f: o for f, o in owners.items() if len(o) > 1} == {}, path.name
    shown = set()
    for topic, msgtype in topics.items():
        prefix = "/" + topic_entity(topic)
        if msgtype in TF_TYPES:
            if any(e.startswith("/tf/") for e in entities):
                shown.add(topic)
        elif any(e == prefix or e.startswith(prefix + "/") for e in entities):
            shown.add(topic)
    lines = summary.splitlines()
    counted = [int(m.group(1)) for line in lines if (m := NOT_SHOWN.match(line))]
    not_shown = counted[0] if counted else 0
    assert len(shown) + not_shown == len(topics), (path.name, sorted(set(topics) - shown))
    line = next((ln for ln in lines if ln.startswith("not shown")), "")
    assert len(line) < 300  # one short line, however many topics
    return shown, not_shown, line


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("name", SHARED)
def test_every_topic_is_shown_or_named(name: str, shared_dir: Path, tmp_path: Path) -> None:
    shown, not_shown, line = _check(shared_dir / name, tmp_path)
    if "keelson" in name:
        # AIS reports are JSON text inside protobuf bytes: their numbers are shown
        assert len(shown) == 649 and not_shown == 0
    elif "ica_op" in name:
        assert shown == {"/object_pipeline/detection", "/object_pipeline/localization",
                         "/object_pipeline/tracking"}
    else:
        assert not_shown == 0, line


@pytest.mark.parametrize("name", ["indoor_test.mcap", "indoor_train.mcap"])
def test_shipped_recordings(name: str, shipped_dir: Path, tmp_path: Path) -> None:
    shown, not_shown, _line = _check(shipped_dir / name, tmp_path)
    assert not_shown == 0 and "/ground_truth/pose" in shown


def test_cli_view_of_a_shipped_recording_says_only_what_it_logged(
        shipped_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Rerun's own warnings (a batch it could not convert drops that data) reach stderr as
    'fusion-replay: warning:' lines: a clean recording has none, only the summary."""
    rrd = tmp_path / "indoor.rrd"
    assert main(["view", str(shipped_dir / "indoor_test.mcap"), "--rrd", str(rrd)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("logged 2702 messages of 13 topics"), err
