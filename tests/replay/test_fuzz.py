"""The fuzz suite at CI size: a seeded mutation corpus through the API and the CLI.

Seeds: the shared recordings and generated ones in every format and compression
(:mod:`fuzz_corpus`). Mutations: truncations, bit flips aimed at record headers, length fields,
chunk data and CRCs and the index, inserted and deleted bytes, length fields set to 0, 2^31,
4 GiB or 2^56, random bytes with and without a valid magic, bag folders whose metadata.yaml is
removed, garbled, empty or of the wrong types, sqlite storages with NULL or text where rosbag2
writes integers and blobs, and unreadable files. Inputs carry odd names (a leading '-', '#',
'%', '?', unicode, two spaces). The oracles are the worker's (:mod:`fuzz_worker`): only the
project's errors from the API, exit 0 or 2 and exactly one stderr line naming the file from the
CLI, nothing created beside the input, no hang (a timeout per case), bounded memory (an
address-space limit), and salvage returning every message whose bytes lie intact before the
damage (all of them, in order, when the damage lies after every message).

``make fuzz`` runs the same cases drawn by hypothesis for as long as asked (``fuzz_long.py``).
"""

from __future__ import annotations

import json
import os
import random
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from fuzz_corpus import Seed, Worker, build_corpus, draw_cases, fuzz_workdir, run_case, summarize

CASES = int(os.environ.get("FUZZ_CASES", "300"))
SEED = int(os.environ.get("FUZZ_SEED", "16"))


@pytest.fixture(scope="module")
def corpus(shared_dir: Path) -> Iterator[tuple[Path, list[Seed]]]:
    work = fuzz_workdir()
    try:
        yield work, build_corpus(work, shared_dir)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@pytest.mark.slow
def test_fuzz_corpus(corpus: tuple[Path, list[Seed]]) -> None:
    work, seeds = corpus
    formats = {s.fmt for s in seeds}
    assert {"#ROSBAG ", "\x89MCAP0\r\n", "SQLite f"} <= formats
    failures = []
    results = []
    with Worker(work, timeout_s=30.0) as worker:
        worker.start()
        assert worker.denies_reads or os.geteuid() == 0, "a chmod 000 file stays readable"
        cases = draw_cases(seeds, CASES, random.Random(SEED), unreadable=worker.denies_reads)
        for case in cases:
            result = run_case(worker, case, work / "cases")
            results.append(result)
            if os.environ.get("FUZZ_TRACE"):
                print(case.describe()[:120], result["stats"].get("vm_mb"), result["failures"][:1])
            failures.extend(f"{case.describe()}: {f}" for f in result["failures"])
    summary = summarize(results)
    print("fuzz:", json.dumps(summary))
    assert not failures, "\n".join(failures[:40])
    # The suite exercises both sides: clean refusals and successful reads, and salvage.
    assert summary["api_errors"] > CASES // 10 and summary["api_ok"] > CASES // 10
    assert summary["intact_required"] > 0 and summary["recovery_ratio"] == 1.0
