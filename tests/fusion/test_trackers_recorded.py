"""Every tracker's outputs on long random sequences equal a recorded run of the trackers as they
were before their speed work (``tests/fusion/tracker_recording.py``): per frame the exact ids,
states, counters, birth frames, scores and labels of the reported tracks, and their boxes and
trails to rounding (sums relative 1e-12, i.e. well below 1e-6 px)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fusion.tracker_recording import RECORDING, TRACKERS, run


@pytest.mark.parametrize("name", list(TRACKERS))
def test_tracker_outputs_equal_the_recorded_run(name: str) -> None:
    recorded = np.load(RECORDING)
    hashes, sums = run(name)
    want_hashes, want_sums = recorded[f"{name}_hash"], recorded[f"{name}_sums"]
    assert hashes.shape == want_hashes.shape
    differ = np.flatnonzero(hashes != want_hashes)
    assert differ.size == 0, f"{name}: reported tracks differ first in frame {differ[0]}"
    close = np.isclose(sums, want_sums, rtol=1e-12, atol=1e-9).all(axis=1)
    assert close.all(), f"{name}: boxes or trails differ first in frame {np.argmin(close)}"
