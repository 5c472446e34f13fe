# A newcomer needs two commands: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
# Everything installs from the lock in requirements/ (hashes checked): product.txt for the
# product, test.txt for the test tools, the references and Ray, nodeps.txt for the references
# that go in without their dependencies. `make lock` refreshes them on purpose.
LOCK_PRODUCT := requirements/product.txt
LOCK_TEST := requirements/test.txt
LOCK_NODEPS := requirements/nodeps.txt
PIP := $(BIN)/python -m pip install -q --require-hashes
# Extra pip options, e.g. PIP_OPTS="--extra-index-url URL" where the CPU build of torch
# (torch==2.13.0+cpu) is not already on the machine.
PIP_OPTS ?=

.PHONY: install install-test demo test lint lock relock bench clean fuzz driving tracking kitti-tracking kitti-val kitti-val-check wheel-check docs-long cli-docs

# What the product needs (no test tools, no Ray): `make demo` and the CLI.
$(STAMP): pyproject.toml $(LOCK_PRODUCT) Makefile
	@echo "make: creating $(VENV)/ and installing fusion-replay from $(LOCK_PRODUCT) (torch CPU, rerun, ...): a few minutes the first time"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) $(PIP_OPTS) -r $(LOCK_PRODUCT)
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)
	@echo "make: installed; run the CLI as $(BIN)/fusion-replay (or 'source $(BIN)/activate', then fusion-replay)"

# The test suite's tools and reference implementations, and Ray for `compare --executor ray`.
$(TEST_STAMP): $(STAMP) $(LOCK_TEST) $(LOCK_NODEPS)
	@echo "make: installing the test tools and the reference implementations from $(LOCK_TEST) and $(LOCK_NODEPS)"
	$(PIP) $(PIP_OPTS) -r $(LOCK_TEST)
	@# TrackEval, evo and boxmot are test-only references; their metadata asks for opencv-python
	@# (which would overwrite the headless build), seaborn/pandas/natsort for evo's CLI and plots,
	@# torchvision/timm for boxmot's detectors: they go in without dependencies, and what the tests
	@# import of them needs is in $(LOCK_TEST). `pip check` lists exactly these gaps (README).
	$(PIP) --no-deps -r $(LOCK_NODEPS)
	touch $(TEST_STAMP)

# Refresh the lock on purpose: `make lock` takes the newest versions that satisfy pyproject.toml
# and requirements/*.in (uv's resolver); `make relock` keeps every pin that still fits and only
# adds or changes what a changed pyproject.toml or requirements/*.in needs. Then `make test`.
# Nothing else ever changes the pins.
UV_COMPILE = $(BIN)/uv pip compile --quiet --generate-hashes --python-version 3.11 \
	--python-platform x86_64-manylinux_2_28 --no-emit-find-links $(LOCK_FIND_LINKS)
LOCK_FIND_LINKS ?= $(if $(wildcard /opt/wheels),--find-links /opt/wheels)
lock: UPGRADE := --upgrade
lock relock: install-test
	$(UV_COMPILE) $(UPGRADE) pyproject.toml --extra test --extra ray requirements/pins.in \
		requirements/tools.in -c requirements/constraints.in -o $(LOCK_TEST)
	$(UV_COMPILE) pyproject.toml requirements/pins.in -c $(LOCK_TEST) -o $(LOCK_PRODUCT)
	$(UV_COMPILE) $(UPGRADE) --no-deps requirements/nodeps.in -o $(LOCK_NODEPS)
	@echo "make: wrote $(LOCK_TEST), $(LOCK_PRODUCT), $(LOCK_NODEPS); run 'make test' before committing them"

install: $(STAMP)

install-test: $(TEST_STAMP)

demo: install
	$(BIN)/fusion-replay demo --out out/demo

# The driving slice's comparisons (docs/driving_results.md): drives generated into out/, the
# tables, figures and side-by-side .rrd written there. KITTI object frames are used where given.
KITTI_OBJECT ?= $(wildcard ../shared/recordings/kitti/object/training)
KITTI_TRACKING ?= ../shared/recordings/kitti/tracking

driving: install
	nice -n 10 $(BIN)/python examples/run_comparison.py driving --out out/driving \
		$(if $(KITTI_OBJECT),--kitti-root $(KITTI_OBJECT))

tracking: install
	nice -n 10 $(BIN)/python examples/run_comparison.py tracking --out out/tracking

kitti-tracking: install
	nice -n 10 $(BIN)/python examples/run_comparison.py kitti-tracking --out out/kitti-tracking \
		--kitti-root $(KITTI_TRACKING)

# The KITTI tracking val split (docs/kitti_val.md): convert every sequence into an MCAP, track it
# with ab3dmot (AB3DMOT's 2020 settings; PointRCNN, and PV-RCNN where its folders are there) and
# score it with AB3DMOT's evaluation into out/kitti-val/report/ (long.csv, table.md|tex, figure).
# Default: the 5 shared sequences; `make kitti-val KITTI_ROOT=DIR SEQMAP=FILE` for another split.
KITTI_ROOT ?= $(KITTI_TRACKING)
SEQMAP ?= $(KITTI_ROOT)/evaluate_tracking.seqmap.dev
KITTI_DETECTORS ?= $(if $(wildcard $(KITTI_ROOT)/detections/pvrcnn_Car_val),pointrcnn pvrcnn,pointrcnn)

kitti-val: install
	nice -n 10 $(BIN)/fusion-replay convert kitti $(KITTI_ROOT) --seqmap $(SEQMAP) \
		--detections-dir $(KITTI_ROOT)/detections --overwrite \
		$(if $(wildcard $(KITTI_ROOT)/detections/rrc),--camera-detections $(KITTI_ROOT)/detections/rrc) \
		--out out/kitti-val/recordings
	nice -n 10 $(BIN)/fusion-replay metrics kitti-val $(KITTI_ROOT) --seqmap $(SEQMAP) \
		$(foreach d,$(KITTI_DETECTORS),--detector $(d)) --out out/kitti-val

# The full val split against AB3DMOT 2020's own figures (minutes): KITTI_ROOT with all 11.
kitti-val-check: install-test
	KITTI_VAL_ROOT=$(KITTI_ROOT) KITTI_VAL_SEQMAP=$(SEQMAP) nice -n 10 $(BIN)/python -m pytest \
		tests/metrics/test_kitti_val.py -q -k full_val

lint: install-test
	$(BIN)/ruff check replay fusion metrics tests benchmarks examples
	$(BIN)/mypy

test: install-test
	@start=$$(date +%s); \
	$(MAKE) --no-print-directory lint && $(BIN)/python -m pytest -q; rc=$$?; \
	echo "make test: $$(( $$(date +%s) - start )) s (lint and tests), exit $$rc"; exit $$rc

# The docs' long blocks (```sh long, docs/docs_as_tests.md): training, compare, report, the KITTI
# and calibration sessions, each in a scratch folder (about an hour on 2 cores). DOCS_TARGET=NAME
# runs only the blocks marked long=NAME. `make test` runs the others.
DOCS_TARGET ?= 1
docs-long: install-test
	FUSION_REPLAY_DOCS_LONG=$(DOCS_TARGET) $(BIN)/python -m pytest -q tests/docs/test_docs_blocks.py -k test_doc_block

# docs/cli.md from the click app (tests/docs/test_cli_reference.py fails when it is stale).
cli-docs: install
	$(BIN)/python -m replay.cli_reference docs/cli.md

bench: install-test
	$(BIN)/python benchmarks/decode.py

# The product as users install tools: a wheel built from this tree, installed (not editable) into
# a fresh venv from the product lock, and `fusion-replay demo` run from a folder outside the tree
# (the demo's recording is then regenerated into a cache: fusion.indoor.default_recording).
wheel-check: install
	@set -e; tmp=$$(mktemp -d); trap 'rm -rf "$$tmp"' EXIT; start=$$(date +%s); \
	echo "make wheel-check: building the wheel and installing it into $$tmp/venv"; \
	$(BIN)/python -m pip wheel -q --no-deps --no-build-isolation . -w "$$tmp/dist"; \
	rm -rf build; \
	$(PYTHON) -m venv "$$tmp/venv"; \
	"$$tmp/venv/bin/python" -m pip install -q --require-hashes $(PIP_OPTS) -r $(LOCK_PRODUCT); \
	"$$tmp/venv/bin/python" -m pip install -q --no-deps "$$tmp"/dist/*.whl; \
	cd "$$tmp" && FUSION_REPLAY_CACHE="$$tmp/cache" venv/bin/fusion-replay demo --out demo; \
	for f in demo.rrd metrics.json table.md fused.mcap; do test -s "demo/$$f"; done; \
	venv/bin/python -c "import json, sys; m = json.load(open('demo/metrics.json')); \
	sys.exit(0 if m['strategies']['lidar_camera_sonar']['rmse_m'] < m['strategies']['lidar']['rmse_m'] else 1)"; \
	echo "make wheel-check: the installed wheel ran the demo outside the tree in $$(( $$(date +%s) - start )) s"

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

# The fuzz suite for as long as asked (CI runs a few hundred seeded cases in `make test`).
FUZZ_MINUTES ?= 10
FUZZ_OUT ?= fuzz-out
fuzz: install
	$(BIN)/python tests/replay/fuzz_long.py --minutes $(FUZZ_MINUTES) --out $(FUZZ_OUT)
