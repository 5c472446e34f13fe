"""The fuzz worker: runs cases in one long-lived process and checks the oracles.

Started by :class:`fuzz_corpus.Worker` (never by hand; as root, without the capabilities that
bypass file permissions, so a file made unreadable is unreadable). It limits its own address
space once warmed up (a case that tries to allocate what the file cannot hold fails there),
then reads one case a line (JSON) on stdin and answers one result a line on the protocol
descriptor. The parent kills and restarts it when
a case runs past its time (a hang) or it dies (a crash).

Per case, with the input already materialised by the parent:
  * API, strict: ``open_recording`` and every decoded message; only the project's errors, naming
    the path.
  * API, salvage: the same with ``salvage=True``; every message whose bytes lie intact before
    the damage is returned (``required``), and when every message is, all in order (``full``).
  * CLI in-process (``main([...])``, stderr captured at the descriptor): exit 0 or 2; on 2
    exactly one stderr line naming the path; on 0 no stray output.
  * Nothing is created or changed outside the output folder; the temporary folder is left empty.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import resource
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Any

OK_STDERR = ("fusion-replay: warning:", "salvage ", "salvaged ", "logged ")


def _snapshot(root: Path) -> dict[str, tuple[int, int, int]]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            try:
                st = p.lstat()
            except OSError:
                continue
            out[str(p.relative_to(root))] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return out


def _ident(topic: str, log_ns: int, payload: bytes | memoryview) -> tuple[str, int, str]:
    return (topic, int(log_ns), hashlib.sha1(bytes(payload)).hexdigest()[:12])


def _names_path(text: str, path: str) -> bool:
    return path in text or os.path.abspath(path) in text


def _api(path: str, salvage: bool, case: dict[str, Any], failures: list[str],
         stats: dict[str, Any]) -> None:
    from replay import open_recording
    from replay.errors import FusionReplayError

    label = "salvage" if salvage else "api"
    try:
        with open_recording(path, salvage=salvage) as rec:
            got = []
            if salvage:
                got = [_ident(r.channel.topic, r.log_time_ns, r.data)
                       for r in rec.raw_messages()]
            n = sum(1 for _ in rec.messages())
            for report in rec.salvage_reports:
                if report.skipped_bytes < 0 or report.skipped_records < 0:
                    failures.append(f"{label}: negative salvage counts {report}")
        stats[label] = "ok"
        stats[f"{label}_messages"] = n
    except FusionReplayError as err:
        stats[label] = "error"
        if not _names_path(str(err), path):
            failures.append(f"{label}: error does not name {path!r}: {err}")
        if len(str(err).splitlines()) != 1:
            failures.append(f"{label}: multi-line error: {err!r}")
        if salvage and case.get("required"):
            stats["required"] = len(case["required"])
            stats["recovered"] = 0
            failures.append(f"salvage: raised though {len(case['required'])} messages are "
                            f"intact: {err}")
        return
    except Exception as err:  # the oracle: anything else is a finding
        failures.append(f"{label}: raw {type(err).__name__}: {err} | "
                        + "".join(traceback.format_exc().splitlines(keepends=True)[-6:]))
        return
    if not salvage:
        return
    required = [tuple(r) for r in case.get("required", [])]
    have: dict[tuple[Any, ...], int] = {}
    for item in got:
        have[item] = have.get(item, 0) + 1
    missing = 0
    for item in required:
        if have.get(item, 0):
            have[item] -= 1
        else:
            missing += 1
    stats["required"] = len(required)
    stats["recovered"] = len(required) - missing
    stats["returned"] = len(got)
    if missing:
        failures.append(f"salvage: {missing} of {len(required)} intact messages missing")
    full = case.get("full")
    if full is not None and [list(g) for g in got] != full:
        failures.append("salvage: not every message in order though all are intact")


def _cli(args: list[str], path: str, failures: list[str], stats: dict[str, Any]) -> None:
    from replay.cli import main

    name = " ".join(a for a in args if a.startswith(("info", "view", "--")) and a != "--")
    out = io.StringIO()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as err_file:
        os.dup2(err_file.fileno(), 2)
        try:
            with contextlib.redirect_stdout(out):
                try:
                    rc: Any = main(args)
                except SystemExit as exit_:
                    rc = exit_.code
                except Exception as err:  # the oracle: a traceback is a finding
                    rc = f"raw {type(err).__name__}: {err}"
            sys.stderr.flush()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        err_file.seek(0)
        err_text = err_file.read().decode(errors="replace")
    lines = err_text.splitlines()
    stats[name] = rc
    if rc == 2:
        if len(lines) != 1:
            failures.append(f"cli {name}: exit 2 with {len(lines)} stderr lines: {lines[:4]}")
        elif not lines[0].startswith("fusion-replay: error: ") or not _names_path(lines[0], path):
            failures.append(f"cli {name}: the error line does not name {path!r}: {lines[0]}")
    elif rc == 0:
        stray = [ln for ln in lines if not ln.startswith(OK_STDERR)]
        if stray:
            failures.append(f"cli {name}: exit 0 with stray stderr: {stray[:3]}")
        if "--json" in args:
            try:
                json.loads(out.getvalue())
            except ValueError:
                failures.append(f"cli {name}: --json printed no JSON")
    else:
        failures.append(f"cli {name}: exit {rc!r}; stderr: {lines[-3:]}")


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    failures: list[str] = []
    stats: dict[str, Any] = {}
    cwd = Path(case["cwd"])
    out = Path(case["out"])
    path = case["path"]
    os.chdir(cwd)
    _reset_peak()
    before = _snapshot(cwd)
    for action in case["actions"]:
        if action == "api":
            _api(path, False, case, failures, stats)
        elif action == "salvage":
            _api(path, True, case, failures, stats)
        elif action == "info":
            _cli(["info", "--", path], path, failures, stats)
        elif action == "info_salvage":
            _cli(["info", "--salvage", "--", path], path, failures, stats)
        elif action == "info_json":
            _cli(["info", "--json", "--", path], path, failures, stats)
        elif action == "view":
            _cli(["view", "--salvage", "--rrd", str(out / "view.rrd"), "--", path], path,
                 failures, stats)
    after = _snapshot(cwd)
    if after != before:
        changed = sorted(set(after.items()) ^ set(before.items()))
        failures.append(f"files changed beside the input: {changed[:3]}")
    made = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if [m for m in made if m != "view.rrd"]:
        failures.append(f"unexpected output files: {made}")
    left = sorted(os.listdir(tempfile.gettempdir()))
    if left:
        failures.append(f"left in the temporary folder: {left[:3]}")
        for name in left:
            with contextlib.suppress(OSError):
                p = Path(tempfile.gettempdir()) / name
                if p.is_dir():
                    import shutil

                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink()
    stats["vm_mb"] = _status_kb("VmSize") // 1024
    stats["peak_rss_mb"] = _status_kb("VmHWM") // 1024
    return {"id": case["id"], "failures": failures, "stats": stats}


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith(key + ":"))


def _reset_peak() -> None:
    """Reset the peak resident size (VmHWM), so each case reports its own."""
    with contextlib.suppress(OSError), open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _reads_denied() -> bool:
    """Whether a file without read permission is unreadable here (root started without its
    DAC capabilities, or any other user)."""
    fd, probe = tempfile.mkstemp()
    os.close(fd)
    os.chmod(probe, 0)
    try:
        with open(probe, "rb"):
            return False
    except PermissionError:
        return True
    finally:
        os.unlink(probe)


def _warm_up(seeds: Path) -> None:
    """Import and run everything once (a view too: Rerun's threads take address space), so
    the address-space limit is measured warm."""
    from replay.cli import main

    out = Path(tempfile.mkdtemp())
    sample = next((p for p in sorted(seeds.glob("*.mcap"))), None)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        if sample is not None:
            main(["info", "--", str(sample)])
            main(["view", "--rrd", str(out / "warm.rrd"), "--", str(sample)])
    import shutil

    shutil.rmtree(out, ignore_errors=True)


def _limit_memory(extra_bytes: int) -> int:
    limit = _status_kb("VmSize") * 1024 + extra_bytes
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    return limit


def main() -> None:
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    denied = _reads_denied()
    extra = int(os.environ.get("FUZZ_MEMORY_MB", "2048")) << 20
    _warm_up(Path(os.environ.get("FUZZ_WARM", "/nonexistent")))
    limit = _limit_memory(extra)
    proto.write(json.dumps({"ready": True, "limit": limit, "denies_reads": denied}) + "\n")
    for line in sys.stdin:
        case = json.loads(line)
        try:
            result = run_case(case)
        except MemoryError:
            result = {"id": case["id"], "failures": ["MemoryError in the worker"], "stats": {}}
        proto.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
