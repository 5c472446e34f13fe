"""Rerun application ids for the recordings the CLI writes."""

from __future__ import annotations

import re

__all__ = ["application_id"]


def application_id(command: str, label: str) -> str:
    """``fusion-replay-<command>-<label>`` with only the characters Rerun takes as they are.

    One application per recording: the viewer keeps one active layout per application, so a
    second recording under a shared id would be shown in the first one's views."""
    clean = re.sub(r"[^A-Za-z0-9_-]+", "-", label).strip("-")[:80] or "recording"
    return f"fusion-replay-{command}-{clean}"
