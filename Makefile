# A newcomer needs two commands: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test

.PHONY: install install-test demo test lint bench clean fuzz driving tracking kitti-tracking

# What the product needs (no test tools, no Ray): `make demo` and the CLI.
$(STAMP): pyproject.toml constraints.txt Makefile
	@echo "make: creating $(VENV)/ and installing fusion-replay with its dependencies (torch CPU, rerun, ...): a few minutes the first time"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e .
	touch $(STAMP)
	@echo "make: installed; run the CLI as $(BIN)/fusion-replay (or 'source $(BIN)/activate', then fusion-replay)"

# The test suite's tools and reference implementations, and Ray for `compare --executor ray`.
$(TEST_STAMP): $(STAMP)
	@echo "make: installing the test tools and the reference implementations (pytest, ruff, mypy, motmetrics, pycocotools, TrackEval, evo, boxmot, Ray)"
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test,ray]'
	@# TrackEval is a test-only reference; its PyPI metadata asks for opencv-python, which would
	@# overwrite the headless build, so it goes in without dependencies (numpy, scipy are here).
	$(BIN)/python -m pip install -q --no-deps 'trackeval==1.3.0'
	@# evo is the trajectory-metric reference (test-only); its metadata pulls seaborn, pandas,
	@# natsort… for its CLI and plots, while evo.core and evo.tools.file_interface need only
	@# numpy, scipy and rosbags, which are here.
	$(BIN)/python -m pip install -q --no-deps 'evo==1.38.1'
	@# boxmot (ByteTrack/OC-SORT parity): its metadata pulls opencv-python, torchvision and timm;
	@# the two trackers import with what the test extra already brings (lapx, rich, filterpy).
	$(BIN)/python -m pip install -q --no-deps 'boxmot==25.0.0'
	touch $(TEST_STAMP)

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

lint: install-test
	$(BIN)/ruff check replay fusion metrics tests benchmarks examples
	$(BIN)/mypy

test: install-test lint
	$(BIN)/python -m pytest -q

bench: install-test
	$(BIN)/python benchmarks/decode.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

# The fuzz suite for as long as asked (CI runs a few hundred seeded cases in `make test`).
FUZZ_MINUTES ?= 10
FUZZ_OUT ?= fuzz-out
fuzz: install
	$(BIN)/python tests/replay/fuzz_long.py --minutes $(FUZZ_MINUTES) --out $(FUZZ_OUT)
