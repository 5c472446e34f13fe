"""What the docs say is what happens: every shell, console and Python block of README.md, docs/
and the examples' headers runs here in a scratch folder (docs/docs_as_tests.md).

``make test`` runs the blocks not marked ``long``; ``make docs-long``
(``FUSION_REPLAY_DOCS_LONG=1``) runs the ``long`` ones. A block that needs
``../shared/recordings`` skips where it is absent (and fails in CI, like the other tests on
shared data).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from docs_blocks import (
    DEFAULT_TIMEOUT_S,
    LONG_TIMEOUT_S,
    PROJECT_ROOT,
    SHARED_ROOT,
    Block,
    all_blocks,
    checkout_snapshot,
    commands,
    console_steps,
    doc_files,
    missing_lines,
    parse_header,
    parse_markdown,
    run_python,
    run_shell,
    scratch_folder,
)

BLOCKS = all_blocks()
BEFORE = checkout_snapshot()
"""The checkout's files (size, mtime) when this module is collected, before any block runs."""
LONG = os.environ.get("FUSION_REPLAY_DOCS_LONG", "")
"""``1`` (or a make target's name): run the ``long`` blocks (of that target) instead."""


def _make_targets() -> set[str]:
    text = (PROJECT_ROOT / "Makefile").read_text(encoding="utf-8")
    found: set[str] = set()
    for m in re.finditer(r"^([A-Za-z][\w.-]*(?: +[A-Za-z][\w.-]*)*) *:(?!=)", text, re.M):
        found.update(m[1].split())
    return found


def _wanted(block: Block) -> str | None:
    """Why ``block`` is not run now, or None to run it."""
    if "skip" in block.marks:
        return f"skip={block.marks['skip']}"
    if block.make_only:
        return "the block is a make target itself"
    target = block.long_target
    if target is None:
        return "long blocks only (FUSION_REPLAY_DOCS_LONG)" if LONG else None
    if not LONG:
        return f"long: run by `make {target}`"
    if LONG not in ("1", target):
        return f"long: run by `make {target}`, not {LONG}"
    return None


@pytest.mark.parametrize("block", BLOCKS, ids=[b.id for b in BLOCKS])
def test_doc_block(block: Block, tmp_path: Path) -> None:
    why = _wanted(block)
    if why is not None:
        pytest.skip(why)
    if block.needs_shared and not SHARED_ROOT.is_dir():
        if os.environ.get("FUSION_REPLAY_REQUIRE_SHARED") == "1":
            pytest.fail(f"{SHARED_ROOT} is required in CI but absent")
        pytest.skip(f"{SHARED_ROOT} is absent")
    work = scratch_folder(tmp_path)
    timeout_s = float(block.marks.get("timeout") or
                      (LONG_TIMEOUT_S if block.long_target else DEFAULT_TIMEOUT_S))
    if block.lang == "python":
        out = run_python(block.text, work, timeout_s=timeout_s)
        assert out.returncode == 0, f"{block.id}: the Python block failed:\n{out.output}"
        return
    if block.lang == "sh":
        out = run_shell(block.text, work, timeout_s=timeout_s)
        assert out.returncode == 0, f"{block.id}: exit {out.returncode}:\n{out.output[-4000:]}"
        return
    rtol = float(block.marks.get("tol") or 0.0)
    for cmd, expected in console_steps(block):
        out = run_shell(cmd, work, timeout_s=timeout_s)
        assert out.returncode == 0, f"{block.id}: `{cmd}` exit {out.returncode}:\n{out.output}"
        missing = missing_lines(expected, out.output, rtol=rtol)
        assert not missing, (f"{block.id}: `{cmd}` did not print {missing} "
                             f"(rtol {rtol}); it printed:\n{out.output}")  # fmt: skip


def test_every_block_has_valid_marks() -> None:
    """A long block names a make target that exists; every runnable block has commands."""
    targets = _make_targets()
    for block in BLOCKS:
        target = block.long_target
        assert target is None or target in targets, f"{block.id}: no make target {target!r}"
        if block.lang != "python":
            assert commands(block), f"{block.id}: a {block.lang} block without commands"


def test_bare_blocks_do_not_hide_commands() -> None:
    """A fenced block without a language that holds ``$ command`` or ``fusion-replay …`` lines
    is a shell session nobody runs: give it ``console`` (or ``sh``), marked if it is long."""
    bare = []
    for path in doc_files():
        rel = path.relative_to(PROJECT_ROOT).as_posix()
        bare += [f"{rel}:{line}: {first}" for line, first in
                 parse_markdown(rel, path.read_text(encoding="utf-8"))[1]]  # fmt: skip
    assert not bare, "fenced blocks with commands but no language:\n" + "\n".join(bare)


def test_the_docs_leave_the_checkout_alone() -> None:
    """Blocks run in scratch folders: no file of the checkout appeared, vanished or changed
    while they ran (this runs after the blocks, in file order)."""
    after = checkout_snapshot()
    changed = sorted(p for p in set(BEFORE) | set(after) if BEFORE.get(p) != after.get(p))
    assert not changed, f"the doc blocks wrote into the checkout: {changed[:20]}"


def test_the_parser_on_a_sample(tmp_path: Path) -> None:
    text = (
        "Intro\n\n```sh\nfusion-replay info a.mcap \\\n    --json   # note\n```\n\n"
        "```console long=demo\n$ fusion-replay demo\n| a | 1.0 |\n```\n\n"
        "```\n$ bare command\n```\n\n"
        "  ```python skip=needs-a-viewer\n  print(1)\n  ```\n"
    )
    blocks, bare = parse_markdown("x.md", text)
    assert [b.lang for b in blocks] == ["sh", "console", "python"]
    assert commands(blocks[0]) == ["fusion-replay info a.mcap --json   # note"]
    assert blocks[1].long_target == "demo" and console_steps(blocks[1]) == [
        ("fusion-replay demo", ["| a | 1.0 |"])]
    assert blocks[2].marks == {"skip": "needs-a-viewer"} and blocks[2].text == "print(1)\n"
    assert bare == [(13, "$ bare command")]
    header = ("# An example.\n#\n#   K=/data\n#   fusion-replay convert kitti $K \\\n"
              "#       --out x.mcap\n#\n# docs: long=tracking\n#   make tracking   # = x\n"
              "# prose that ends the header's commands\nkey = 1\n# not the header\n")
    got = parse_header("e.toml", header)
    assert [(b.line, b.text, b.marks) for b in got] == [
        (3, "K=/data\nfusion-replay convert kitti $K \\\n--out x.mcap\n", {}),
        (8, "make tracking   # = x\n", {"long": "tracking"})]
    with pytest.raises(ValueError, match="unknown docs-test mark"):
        parse_markdown("y.md", "```sh lnog\nx\n```\n")
    with pytest.raises(ValueError, match="needs a reason"):
        parse_markdown("y.md", "```sh skip\nx\n```\n")


def test_output_lines_match_within_the_tolerance() -> None:
    out = "header\nrmse  0.008816\n mean 0.007866\n"
    assert missing_lines(["rmse 0.008816", "mean 0.007866"], out, rtol=0) == []
    assert missing_lines(["mean 0.007866", "rmse 0.008816"], out, rtol=0) == ["rmse 0.008816"]
    assert missing_lines(["rmse 0.0088"], out, rtol=0) == ["rmse 0.0088"]
    assert missing_lines(["rmse 0.0088"], out, rtol=0.01) == []
    assert missing_lines(["rmse 0.0080"], out, rtol=0.01) == ["rmse 0.0080"]
    assert missing_lines(["...", "mean 0.007866"], out, rtol=0) == []
