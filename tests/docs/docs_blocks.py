"""The docs-as-tests runner: find the shell, console and Python blocks of README.md, docs/ and
the examples' headers, and run each in a scratch folder (docs/docs_as_tests.md).

A Markdown block is runnable when its fence's language is ``sh``/``bash``/``shell`` (a script),
``console`` (``$ command`` lines, each followed by the output lines that matter) or
``python``/``py``. Words after the language are the block's marks:

* ``long`` or ``long=TARGET``: not run by ``make test``; ``make docs-long`` runs every ``long``
  block (``long=TARGET`` names another make target that runs it, e.g. ``long=driving``);
* ``skip=REASON``: never run (a viewer window, an interactive session); the reason is required;
* ``tol=X``: numbers in a console block's expected output match within a relative X.

A block whose every command is ``make TARGET`` is that target: it is not run here. An example
file's header (its leading ``#`` comment) holds commands as ``#   command`` lines (a blank
``#`` line or prose ends a block); a ``# docs: long[=TARGET]`` or ``# docs: skip=REASON`` line
just above marks the block as in Markdown.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[2]
SHARED_ROOT = Path(os.environ.get("FUSION_REPLAY_SHARED", PROJECT_ROOT.parent / "shared"))
LANGUAGES = {"sh": "sh", "bash": "sh", "shell": "sh", "console": "console", "python": "python",
             "py": "python"}  # fmt: skip
MARKS = ("long", "skip", "tol", "timeout")
COPIED = ("recordings", "examples", "benchmarks", "fusion/models")
"""What each block's scratch folder gets a copy of (commands name them relative to the root)."""
HEADER_SUFFIXES = (".toml", ".py", ".sh")
COMMAND_START = re.compile(r"^(fusion-replay|make|sed|python|\.venv/bin/|examples/|[A-Z_]+=)")
DEFAULT_TIMEOUT_S = 300.0
LONG_TIMEOUT_S = 3600.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Block:
    """One runnable block: where it is, its language, marks and text."""

    path: str
    line: int
    lang: str
    text: str
    marks: dict[str, str] = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.path}:{self.line}"

    @property
    def long_target(self) -> str | None:
        if "long" not in self.marks:
            return None
        return self.marks["long"] or "docs-long"

    @property
    def make_only(self) -> bool:
        """Every command is ``make TARGET …``: the block is that make target itself."""
        cmds = commands(self)
        return bool(cmds) and all(c.split()[0] == "make" for c in cmds)

    @property
    def needs_shared(self) -> bool:
        return "../shared" in self.text


def _marks(words: list[str], where: str) -> dict[str, str]:
    marks: dict[str, str] = {}
    for word in words:
        key, _, value = word.partition("=")
        if key not in MARKS:
            raise ValueError(f"{where}: unknown docs-test mark {word!r} (expected {MARKS})")
        marks[key] = value
    if "skip" in marks and not marks["skip"]:
        raise ValueError(f"{where}: skip= needs a reason")
    return marks


FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})(?P<info>.*)$")


def parse_markdown(path: str, text: str) -> tuple[list[Block], list[tuple[int, str]]]:
    """The runnable blocks of a Markdown file, and the bare blocks (no language) that hold
    commands (``$ …`` or ``fusion-replay …`` lines): those must say what they are."""
    blocks: list[Block] = []
    bare: list[tuple[int, str]] = []
    lines = text.splitlines()
    k = 0
    while k < len(lines):
        m = FENCE.match(lines[k])
        if not m:
            k += 1
            continue
        fence, indent = m["fence"], len(m["indent"])
        info = m["info"].strip()
        body: list[str] = []
        j = k + 1
        while j < len(lines):
            close = FENCE.match(lines[j])
            if close and close["fence"][0] == fence[0] and len(close["fence"]) >= len(fence) \
                    and not close["info"].strip():  # fmt: skip
                break
            line = lines[j]
            body.append(line[indent:] if line[:indent].strip() == "" else line.lstrip())
            j += 1
        words = shlex.split(info) if info else []
        lang = words[0].lower() if words else ""
        where = f"{path}:{k + 1}"
        if lang in LANGUAGES:
            blocks.append(Block(path=path, line=k + 1, lang=LANGUAGES[lang],
                                text="\n".join(body) + "\n", marks=_marks(words[1:], where)))
        elif not lang and any(b.startswith(("$ ", "fusion-replay ")) for b in body):
            bare.append((k + 1, body[0]))
        k = j + 1
    return blocks, bare


HEADER_COMMAND = re.compile(r"^#(?P<pad>\s+)(?P<cmd>\S.*)$")


def parse_header(path: str, text: str) -> list[Block]:
    """The command blocks of an example file's leading comment."""
    blocks: list[Block] = []
    current: list[str] = []
    start = 0
    pending: dict[str, str] = {}
    marks: dict[str, str] = {}
    lines = text.splitlines()

    def flush() -> None:
        nonlocal current, marks
        if current:
            blocks.append(Block(path=path, line=start, lang="sh", text="\n".join(current) + "\n",
                                marks=marks))
        current, marks = [], {}

    for k, line in enumerate(lines, start=1):
        if k == 1 and line.startswith("#!"):
            continue
        if not line.startswith("#"):
            break
        directive = re.match(r"^#\s*docs:\s*(.*)$", line)
        if directive:
            flush()
            pending = _marks(shlex.split(directive[1]), f"{path}:{k}")
            continue
        m = HEADER_COMMAND.match(line)
        continued = bool(current) and current[-1].rstrip().endswith("\\")
        if m and (continued or (COMMAND_START.match(m["cmd"]) and
                  (len(m["pad"]) >= 2 or m["cmd"].startswith("fusion-replay ")))):  # fmt: skip
            if not current:
                start, marks, pending = k, pending, {}
            current.append(m["cmd"])
            continue
        flush()
    flush()
    return blocks


def doc_files(root: Path = PROJECT_ROOT) -> list[Path]:
    """README.md, every Markdown file under docs/ and examples/: whatever exists now."""
    found = [root / "README.md"] if (root / "README.md").exists() else []
    for folder in ("docs", "examples"):
        found += sorted((root / folder).rglob("*.md"))
    return found


def example_files(root: Path = PROJECT_ROOT) -> list[Path]:
    return sorted(p for p in (root / "examples").rglob("*")
                  if p.suffix in HEADER_SUFFIXES and p.is_file())  # fmt: skip


def all_blocks(root: Path = PROJECT_ROOT) -> list[Block]:
    blocks: list[Block] = []
    for p in doc_files(root):
        blocks += parse_markdown(p.relative_to(root).as_posix(), p.read_text(encoding="utf-8"))[0]
    for p in example_files(root):
        blocks += parse_header(p.relative_to(root).as_posix(), p.read_text(encoding="utf-8"))
    return blocks


def commands(block: Block) -> list[str]:
    """The block's shell commands (continuations joined, comments and blank lines dropped)."""
    if block.lang == "python":
        return []
    if block.lang == "console":
        return [cmd for cmd, _ in console_steps(block)]
    out: list[str] = []
    pending = ""
    for raw in block.text.splitlines():
        line = f"{pending} {raw.strip()}".strip() if pending else raw.strip()
        pending = ""
        if line.endswith("\\"):
            pending = line[:-1].rstrip()
            continue
        if line and not line.startswith("#"):
            out.append(line)
    if pending:
        out.append(pending)
    return out


def console_steps(block: Block) -> list[tuple[str, list[str]]]:
    """A console block as (command, expected output lines)."""
    steps: list[tuple[str, list[str]]] = []
    lines = block.text.splitlines()
    k = 0
    while k < len(lines):
        line = lines[k].rstrip()
        if not line.startswith("$ "):
            if steps:
                steps[-1][1].append(line)
            k += 1
            continue
        cmd = line[2:]
        while cmd.endswith("\\") and k + 1 < len(lines):
            k += 1
            cmd = cmd[:-1].rstrip() + " " + lines[k].strip()
        steps.append((cmd, []))
        k += 1
    return [(c, [e for e in exp if e.strip()]) for c, exp in steps]


def scratch_folder(base: Path) -> Path:
    """``base/work`` with copies of the project's inputs and ``base/shared`` (the shared
    recordings, where present) beside it, so ``../shared/recordings`` resolves."""
    work = base / "work"
    work.mkdir(parents=True)
    for name in COPIED:
        src = PROJECT_ROOT / name
        if src.exists():
            shutil.copytree(src, work / name, ignore=shutil.ignore_patterns("__pycache__"))
    venv = PROJECT_ROOT / ".venv"
    if venv.is_dir():
        (work / ".venv").symlink_to(venv)  # `source .venv/bin/activate`, `.venv/bin/…`
    if SHARED_ROOT.is_dir():
        (base / "shared").symlink_to(SHARED_ROOT.resolve())
    return work


UNWATCHED = {".git", ".venv", "__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache",
             ".hypothesis"}


def checkout_snapshot(root: Path = PROJECT_ROOT) -> dict[str, tuple[int, int]]:
    """Every file of the checkout (caches and the environment aside): path → (size, mtime)."""
    found: dict[str, tuple[int, int]] = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d not in UNWATCHED]
        for name in files:
            path = Path(folder) / name
            try:
                st = path.lstat()
            except OSError:
                continue
            found[path.relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return found


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{PROJECT_ROOT / '.venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env.update(MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1", COLUMNS="100", NO_COLOR="1")
    env.pop("VIRTUAL_ENV", None)
    return env


@dataclass(frozen=True, slots=True)
class Outcome:
    command: str
    returncode: int
    output: str


def run_shell(cmd: str, cwd: Path, *, timeout_s: float) -> Outcome:
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", cmd], cwd=cwd, env=environment(),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=timeout_s, check=False, stdin=subprocess.DEVNULL)  # fmt: skip
    return Outcome(cmd, proc.returncode, proc.stdout)


def run_python(code: str, cwd: Path, *, timeout_s: float) -> Outcome:
    python = PROJECT_ROOT / ".venv" / "bin" / "python"
    proc = subprocess.run([str(python), "-c", code], cwd=cwd, env=environment(),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=timeout_s, check=False, stdin=subprocess.DEVNULL)  # fmt: skip
    return Outcome("python", proc.returncode, proc.stdout)


NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def line_matches(expected: str, actual: str, *, rtol: float) -> bool:
    """Whitespace-insensitive equality; numbers within ``rtol`` (relative) when it is > 0."""
    e, a = " ".join(expected.split()), " ".join(actual.split())
    if e == a:
        return True
    if rtol <= 0:
        return False
    e_nums, a_nums = NUMBER.findall(e), NUMBER.findall(a)
    if NUMBER.sub("#", e) != NUMBER.sub("#", a) or len(e_nums) != len(a_nums):
        return False
    for x, y in zip(e_nums, a_nums, strict=True):
        fx, fy = float(x), float(y)
        if abs(fx - fy) > rtol * max(abs(fx), 1e-12):
            return False
    return True


def missing_lines(expected: list[str], output: str, *, rtol: float) -> list[str]:
    """The expected lines not found in ``output`` in order (``...`` matches anything)."""
    actual = output.splitlines()
    k = 0
    missing: list[str] = []
    for line in expected:
        if line.strip() == "...":
            continue
        j = k
        while j < len(actual) and not line_matches(line, actual[j], rtol=rtol):
            j += 1
        if j == len(actual):
            missing.append(line)
        else:
            k = j + 1
    return missing
