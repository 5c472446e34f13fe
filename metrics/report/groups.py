"""The report's groups of recordings: each role pooled, each (role, tag), each recording.

A table never pools two roles: the role of every recording comes from the experiment's listing
(``experiment.json``, written by ``compare`` from the experiment's ``roles``). Recordings whose
role no listing gives (results copied without it) form a group of their own, ``unassigned``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metrics.errors import MetricsError
from metrics.results import SavedResult, read_listing

__all__ = ["ROLE_ORDER", "Group", "headline", "recording_roles", "report_groups"]

ROLE_ORDER = ("test", "validation", "train", "unassigned")


@dataclass(frozen=True, slots=True, kw_only=True)
class Group:
    """Recordings summarised together in one table."""

    name: str
    """``test`` (a role), ``test-night`` (a role's tag) or a recording's name."""
    kind: str
    """``role``, ``tag`` or ``recording``."""
    role: str
    recordings: tuple[str, ...]
    tag: str | None = None

    @property
    def title(self) -> str:
        """What the table's values are over, in words."""
        n = len(self.recordings)
        names = ", ".join(self.recordings)
        if self.kind == "recording":
            return f"recording {names} ({self.role})"
        what = f"{self.role} recordings" if self.kind == "role" else (
            f"{self.role} recordings tagged {self.tag}")
        if self.role == "unassigned":
            what = "recordings without a declared role"
        return f"the {what} ({names})" if n == 1 else (
            f"the {n} {what}, pooled ({names})")


def recording_roles(dirs: Sequence[Path]) -> dict[str, tuple[str, tuple[str, ...]]]:
    """Recording name → (role, tags) from the listings of ``dirs``; a recording given two
    roles is refused."""
    out: dict[str, tuple[str, tuple[str, ...]]] = {}
    for d in dirs:
        for rec in read_listing(d).get("recordings", []):
            if not isinstance(rec, Mapping) or "name" not in rec:
                raise MetricsError(f"{d}/experiment.json: recordings: not a list of tables")
            name, role = str(rec["name"]), str(rec.get("role", "unassigned"))
            tags = tuple(str(t) for t in rec.get("tags", []))
            if name in out and out[name][0] != role:
                raise MetricsError(f"recording {name} is {out[name][0]} in one experiment and "
                                   f"{role} in {d}: a report never pools two roles")
            out[name] = (role, tuple(dict.fromkeys((*out.get(name, ("", ()))[1], *tags))))
    return out


def report_groups(results: Sequence[SavedResult],
                  roles: Mapping[str, tuple[str, Sequence[str]]]) -> list[Group]:
    """Role groups (test, validation, train, unassigned), then each role's tags, then each
    recording; only groups with results."""
    recordings = sorted({r.recording for r in results})
    role_of = {rec: roles.get(rec, ("unassigned", ()))[0] for rec in recordings}
    out: list[Group] = []
    for role in ROLE_ORDER:
        mine = tuple(r for r in recordings if role_of[r] == role)
        if mine:
            out.append(Group(name=role, kind="role", role=role, recordings=mine))
    for role in ROLE_ORDER:
        tags = sorted({t for r in recordings if role_of[r] == role
                       for t in roles.get(r, ("", ()))[1]})
        for tag in tags:
            mine = tuple(r for r in recordings if role_of[r] == role and tag in roles[r][1])
            out.append(Group(name=f"{role}-{tag}", kind="tag", role=role, recordings=mine,
                             tag=tag))
    by_role = sorted(recordings, key=lambda r: (ROLE_ORDER.index(role_of[r]), r))
    out += [Group(name=r, kind="recording", role=role_of[r], recordings=(r,)) for r in by_role]
    return out


def headline(groups: Sequence[Group]) -> Group:
    """The headline table's group: the test role, else the first role there is."""
    roles = [g for g in groups if g.kind == "role"]
    if not roles:
        raise MetricsError("no results to report")
    return next((g for g in roles if g.role == "test"), roles[0])


def as_dict(group: Group) -> dict[str, Any]:
    return {"name": group.name, "kind": group.kind, "role": group.role,
            "recordings": list(group.recordings), "tag": group.tag}
