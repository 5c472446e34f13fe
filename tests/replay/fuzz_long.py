"""``make fuzz``: the fuzz suite for as long as asked, cases drawn (and shrunk) by hypothesis.

    .venv/bin/python tests/replay/fuzz_long.py --minutes 30 --out fuzz-out [--seed N]
    FUZZ_MINUTES=30 FUZZ_OUT=fuzz-out make fuzz

The seeds, mutations and oracles are the CI suite's (:mod:`fuzz_corpus`, :mod:`fuzz_worker`);
hypothesis draws the seed, the mutation (through a shrinkable random source) and the input's
name, in batches until the time is up. A failing case is shrunk, then written to ``--out``:
``<n>/input/`` (the damaged input, under its odd name), ``<n>/case.json`` (seed, mutation,
every oracle failure). Exits 1 when anything failed, 0 otherwise; prints the counts.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fuzz_corpus import (
    ODD_NAMES,
    Case,
    Seed,
    Worker,
    build_corpus,
    draw_mutation,
    fuzz_workdir,
    run_case,
    summarize,
)

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "recordings"


def _save(out: Path, n: int, case: Case, result: dict[str, Any], kept: Path | None) -> Path:
    dest = out / f"{n:03d}"
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    if kept is not None and (kept / "in").exists():
        shutil.copytree(kept / "in", dest / "input", symlinks=True)
        for p in (dest / "input").rglob("*"):
            if p.is_file():
                p.chmod(0o644)
    (dest / "case.json").write_text(json.dumps({
        "seed": case.seed.name, "mutation": case.spec, "name": case.odd, "view": case.view,
        "failures": result["failures"],
    }, indent=2) + "\n")
    return dest


def fuzz(minutes: float, out: Path, seed: int, batch: int) -> int:
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hseed
    from hypothesis import strategies as st

    work = fuzz_workdir()
    deadline = time.monotonic() + minutes * 60
    results: list[dict[str, Any]] = []
    found = 0
    try:
        seeds: list[Seed] = build_corpus(work, SHARED if SHARED.is_dir() else None)
        print(f"fuzz: {len(seeds)} seeds, {minutes:g} minutes, failing inputs to {out}",
              flush=True)
        with Worker(work, timeout_s=60.0) as worker:
            worker.start()
            counter = [0]
            last: dict[str, Any] = {}

            @settings(max_examples=batch, deadline=None, database=None, derandomize=False,
                      phases=(Phase.generate, Phase.shrink),
                      suppress_health_check=list(HealthCheck))
            @given(index=st.integers(0, len(seeds) - 1), rng=st.randoms(use_true_random=False),
                   odd=st.sampled_from(ODD_NAMES), view=st.integers(0, 7))
            def one(index: int, rng: Any, odd: str, view: int) -> None:
                s = seeds[index]
                spec = draw_mutation(rng, s, unreadable=worker.denies_reads)
                if time.monotonic() > deadline:
                    return  # after drawing: hypothesis wants the same draws every time
                counter[0] += 1
                case = Case(counter[0], s, spec, odd, view=view == 0 and not s.heavy)
                result = run_case(worker, case, work / "cases", keep_failed=True)
                results.append(result)
                if result["failures"]:
                    if last.get("kept"):
                        shutil.rmtree(last["kept"], ignore_errors=True)
                    last.update(case=case, result=result, kept=result.get("kept"))
                    raise AssertionError(result["failures"][0])

            batch_no = 0
            while time.monotonic() < deadline:
                batch_no += 1
                last.clear()
                try:
                    hseed(seed * 100_003 + batch_no)(one)()
                except Exception:  # hypothesis raises the failure, or a FlakyFailure group
                    if "case" not in last:
                        if time.monotonic() > deadline:
                            break
                        raise
                    found += 1
                    kept = last.get("kept")
                    dest = _save(out, found, last["case"], last["result"],
                                 Path(kept) if kept else None)
                    print(f"fuzz: FOUND {last['case'].describe()}\n  -> {dest}\n  "
                          + "\n  ".join(last["result"]["failures"][:3]), flush=True)
                shutil.rmtree(work / "cases", ignore_errors=True)
                print(f"fuzz: batch {batch_no}: {len(results)} cases so far", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    summary = summarize(results)
    summary["failing_inputs_written"] = found
    print("fuzz:", json.dumps(summary), flush=True)
    return 1 if found else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--out", type=Path, default=Path("fuzz-out"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=200, help="Cases per hypothesis run.")
    args = parser.parse_args()
    sys.exit(fuzz(args.minutes, args.out, args.seed, args.batch))


if __name__ == "__main__":
    main()
