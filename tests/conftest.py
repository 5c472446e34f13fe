"""Shared fixtures. Real public recordings live in ``../shared/recordings``: tests that need them
skip when that folder is absent, except in CI (``FUSION_REPLAY_REQUIRE_SHARED=1``), where they fail.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Status lines of long steps come every 10 s when stderr is not a terminal: how many a test sees
# would depend on the machine's load (tests/replay/test_everyday_edges.py checks them directly).
os.environ.setdefault("FUSION_REPLAY_STATUS_S", "1e9")

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_RECORDINGS = Path(
    os.environ.get("FUSION_REPLAY_SHARED", PROJECT_ROOT.parent / "shared")
) / "recordings"
"""``../shared/recordings``, or ``$FUSION_REPLAY_SHARED/recordings`` (a worktree elsewhere)."""
SHIPPED_RECORDINGS = PROJECT_ROOT / "recordings"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared/recordings``; skips when absent (fails when CI requires it)."""
    if not SHARED_RECORDINGS.is_dir():
        if os.environ.get("FUSION_REPLAY_REQUIRE_SHARED") == "1":
            pytest.fail(f"{SHARED_RECORDINGS} is required in CI but absent")
        pytest.skip(f"{SHARED_RECORDINGS} is absent")
    return SHARED_RECORDINGS


@pytest.fixture(scope="session")
def shipped_dir() -> Path:
    """The project's own ``recordings/``."""
    return SHIPPED_RECORDINGS
