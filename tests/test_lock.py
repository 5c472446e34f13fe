"""The lock in requirements/ pins what pyproject.toml asks for: every direct dependency of the
product, the test extra and the ray extra is pinned (with hashes) at a version its specifier
admits, and the product lock is the test lock's subset at the same versions. A pyproject edit
without `make relock` fails here, not on a newcomer's machine next month."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9_.\-]+)==([^\s\\;]+)")


def _lock(name: str) -> dict[str, tuple[Version, int]]:
    """``{package: (version, number of hashes)}`` of a requirements/*.txt lock."""
    pins: dict[str, tuple[Version, int]] = {}
    current = ""
    for line in (ROOT / "requirements" / name).read_text(encoding="utf-8").splitlines():
        if m := PIN.match(line):
            current = canonicalize_name(m.group(1))
            pins[current] = (Version(m.group(2)), 0)
        elif "--hash=sha256:" in line and current:
            version, n = pins[current]
            pins[current] = (version, n + 1)
    return pins


def _project() -> dict[str, list[str]]:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    return {"product": doc["dependencies"], **doc["optional-dependencies"]}


@pytest.mark.parametrize(("group", "lock"), [("product", "product.txt"), ("product", "test.txt"),
                                             ("test", "test.txt"), ("ray", "test.txt")])
def test_every_direct_dependency_is_pinned_within_its_specifier(group: str, lock: str) -> None:
    pins = _lock(lock)
    for text in _project()[group]:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} ({group}) is not in requirements/{lock}: make relock"
        version, hashes = pins[name]
        assert req.specifier.contains(version, prereleases=True), (
            f"requirements/{lock} pins {name}=={version}, outside {req}: make relock")
        assert hashes > 0, f"{name} has no hashes in requirements/{lock}"


def test_product_lock_is_the_test_lock_subset() -> None:
    product, test = _lock("product.txt"), _lock("test.txt")
    assert set(product) <= set(test)
    for name, (version, _) in product.items():
        assert test[name][0] == version, name
    assert product["torch"][0] == Version("2.13.0+cpu")


def test_nodeps_references_are_pinned() -> None:
    pins = _lock("nodeps.txt")
    wanted = [Requirement(line) for line in
              (ROOT / "requirements" / "nodeps.in").read_text(encoding="utf-8").splitlines()
              if line.strip() and not line.startswith("#")]  # fmt: skip
    assert {canonicalize_name(r.name) for r in wanted} == set(pins)
    for req in wanted:
        version, hashes = pins[canonicalize_name(req.name)]
        assert req.specifier.contains(version) and hashes > 0, req
