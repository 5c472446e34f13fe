"""docs/cli.md is the click app's reference, current, and every command line in the docs names
commands and flags the app has (docs/docs_as_tests.md)."""

from __future__ import annotations

import re
import shlex

import click
import pytest
from docs_blocks import (
    PROJECT_ROOT,
    all_blocks,
    commands,
    doc_files,
    example_files,
)

from replay.cli import GLOBAL_FLAGS, cli, hoist_global_flags
from replay.cli_reference import iter_commands, option_names, render

REFERENCE = PROJECT_ROOT / "docs" / "cli.md"
STOP = {"|", ">", ">>", ";", "&&", "||", "#", "2>", "2>&1", "&"}


def test_the_checked_in_reference_is_current() -> None:
    assert REFERENCE.read_text(encoding="utf-8") == render(), (
        "docs/cli.md is stale: run `make cli-docs` (python -m replay.cli_reference) and commit it")


def test_every_command_and_flag_is_in_the_reference() -> None:
    text = REFERENCE.read_text(encoding="utf-8")
    docs = list(iter_commands())
    assert len(docs) > 30
    for doc in docs:
        title = " ".join(("fusion-replay", *doc.path))
        section = text.split(f"## `{title}`\n", 1)
        assert len(section) == 2, f"{title}: no section in docs/cli.md"
        body = section[1].split("\n## ", 1)[0]
        for flag in option_names(doc.command) - {"--help", "-h"}:
            assert f"`{flag}`" in body, f"{title} {flag}: not in docs/cli.md"


def test_every_command_and_option_says_what_it_does() -> None:
    missing = []
    for doc in iter_commands():
        title = " ".join(("fusion-replay", *doc.path))
        if doc.path and not (doc.command.help or "").strip():
            missing.append(title)
        ctx = click.Context(doc.command, info_name=title)
        for p in doc.command.get_params(ctx):
            silent = not (getattr(p, "help", None) or "").strip()
            if isinstance(p, click.Option) and "--help" not in p.opts and silent:
                missing.append(f"{title} {p.opts[0]}")
    assert not missing, "commands and options without help text: " + ", ".join(missing)


def test_the_issues_flags_are_documented() -> None:
    """The flags issue 28 found used in the docs but listed nowhere."""
    text = REFERENCE.read_text(encoding="utf-8")
    for title, flags in {
        "convert kitti": ["--labels"],
        "run": ["--decimate-clouds"],
        "view": ["--decimate-clouds"],
        "report": ["--diff", "--no-figures", "--resamples"],
        "metrics track": ["--per-class", "--curves"],
        "calibrate intrinsics": ["--pattern", "--cols", "--rows"],
        "demo": ["--retrain"],
        "metrics detect": [],
    }.items():
        body = text.split(f"## `fusion-replay {title}`\n", 1)[1].split("\n## ", 1)[0]
        for flag in flags:
            assert f"`{flag}`" in body, (title, flag)


def _command_lines() -> list[tuple[str, str]]:
    """(where, command line) for every ``fusion-replay …`` the docs and examples show."""
    found: list[tuple[str, str]] = []
    for block in all_blocks():
        found += [(block.id, c) for c in commands(block) if "fusion-replay" in c]
    for path in [*doc_files(), *example_files()]:
        rel = path.relative_to(PROJECT_ROOT).as_posix()
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"`(fusion-replay [^`\n]+)`", text):
            line = text.count("\n", 0, m.start()) + 1
            found.append((f"{rel}:{line}", m[1]))
        fenced = re.finditer(r"^\s*```text\n(.*?)^\s*```", text, re.M | re.S)
        for block in fenced:  # synopses
            joined = re.sub(r"\\\n\s*", " ", block[1])
            joined = re.sub(r"\n\s+(?=\[|--)", " ", joined)
            line = text.count("\n", 0, block.start()) + 1
            found += [(f"{rel}:{line}", ln.strip()) for ln in joined.splitlines()
                      if ln.strip().startswith("fusion-replay ")]  # fmt: skip
    return found


def _tokens(line: str) -> list[str]:
    try:
        words = shlex.split(line, comments=True)
    except ValueError:
        words = line.split()
    start = next((k for k, w in enumerate(words) if w.endswith("fusion-replay")), None)
    if start is None:
        return []
    out: list[str] = []
    for w in words[start + 1:]:
        if w in STOP or w.startswith(("#", ">", "|")):
            break
        out.append(w)
    return out


def _check(tokens: list[str]) -> str | None:
    """Why the command line is wrong, or None. A synopsis's ``a|b`` alternatives must each
    exist; a flag after them must belong to one of them."""
    cmds: list[tuple[click.Command, click.Context]] = [
        (cli, click.Context(cli, info_name="fusion-replay"))]
    path = ["fusion-replay"]
    for raw in tokens:
        tok = raw.strip("[]()")
        if tok == "--":
            break
        if not tok or tok in ("…", "...") or tok.startswith(("$", "<")) or tok.isupper():
            continue  # a placeholder (COMMAND, PATH, $K, <file>)
        if tok.startswith("-") and len(tok) > 1 and not re.match(r"^-\d", tok):
            flag = tok.split("=", 1)[0].split("|", 1)[0]
            known = set(GLOBAL_FLAGS) | {"-h", "--help"}
            for cmd, _ctx in cmds:
                known |= option_names(cmd)
            if flag not in known:
                return f"{' '.join(path)}: no option {flag}"
            continue
        groups = [(c, x) for c, x in cmds if isinstance(c, click.Group)]
        if not groups:
            continue  # an argument
        names = tok.split("|")
        nxt: list[tuple[click.Command, click.Context]] = []
        for name in names:
            group, ctx = groups[0]
            sub = group.get_command(ctx, name)
            if sub is None:
                return f"{' '.join(path)}: no command {name!r}"
            nxt.append((sub, click.Context(sub, info_name=name, parent=ctx)))
        cmds = nxt
        path.append(tok)
    return None


def test_every_command_line_in_the_docs_exists() -> None:
    lines = _command_lines()
    assert len(lines) > 100
    wrong = []
    for where, line in lines:
        why = _check(_tokens(line))
        if why is not None:
            wrong.append(f"{where}: {why}  [{line}]")
    assert not wrong, "the docs name commands or flags the CLI lacks:\n" + "\n".join(wrong)


@pytest.mark.parametrize(("args", "hoisted"), [
    (["info", "--debug", "x.mcap"], ["--debug", "info", "x.mcap"]),
    (["--debug", "info", "x"], ["--debug", "info", "x"]),
    (["echo", "x", "--", "--debug"], ["echo", "x", "--", "--debug"]),
])
def test_global_flags_after_the_command(args: list[str], hoisted: list[str]) -> None:
    assert hoist_global_flags(args) == hoisted
