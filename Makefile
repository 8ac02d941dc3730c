# Two front doors: `make demo` (set up + run the main job) and `make test` (set up + run the tests).
# Each creates .venv if missing. torch is installed first, pinned to the CPU build on this disk,
# so that no dependency resolution pulls a multi-gigabyte CUDA build.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
TORCH   ?= torch==2.13.0
MAVPROXY ?= MAVProxy==1.8.75 pyserial==3.5
STAMP   := $(VENV)/.installed
RAY     ?= ray==2.61.0
CLUSTER_STAMP := $(VENV)/.installed-cluster
# The docs build without the two banners Material 9.7+ and a plugin print on every build
# (MkDocs' future and Material's end of life: not warnings, no bearing on the site).
MKDOCS  := NO_MKDOCS_2_WARNING=1 DISABLE_MKDOCS_2_WARNING=true $(BIN)/mkdocs

.PHONY: setup demo test test-fast lint docs docs-serve bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# MAVProxy (ground-station tests) with --no-deps: run non-interactively it needs only
# pymavlink and pyserial of its requirements, and its GUI ones would pull wxPython.
$(STAMP): $(BIN)/python pyproject.toml Makefile
	$(BIN)/pip install --quiet "$(TORCH)"
	$(BIN)/pip install --quiet -e ".[test,docs]"
	$(BIN)/pip install --quiet --no-deps $(MAVPROXY)
	touch $(STAMP)

setup: $(STAMP)

# The [cluster] extra (Ray), pinned as torch is. Local `make test` stays light (the Ray tests
# skip without it); CI (CI=true) installs it, and there the Ray tests fail if ray is missing.
$(CLUSTER_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e ".[cluster]" "$(RAY)"
	touch $(CLUSTER_STAMP)

ifeq ($(CI),true)
TEST_DEPS := $(STAMP) $(CLUSTER_STAMP)
else
TEST_DEPS := $(STAMP)
endif

demo: $(STAMP)
	mkdir -p figures
	$(BIN)/bee-sitl render --tunnel basic --pose -3,0.4,-1.5,0 --velocity 1.5,0.3,0 \
		--out figures/frame.npz --png figures/frame.png
	mkdir -p runs
	$(BIN)/python scripts/sitl.py --tunnel three --record runs/demo.mcap --out figures
	$(BIN)/bee-sitl analyse runs/demo.mcap --out figures

test: $(TEST_DEPS)
	$(BIN)/ruff check .
	$(MKDOCS) build --strict --quiet
	$(BIN)/python -m pytest -q -n 3

# Skip the long tests locally (CI runs everything) but one end-to-end flight (marker smoke).
# Three workers on two cores: half the tests' time is spent waiting on wall clocks.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 3 -m "not slow or smoke"

lint: $(STAMP)
	$(BIN)/ruff check .

# The documentation site (mkdocs.yml): built with --strict, so a broken link or a page missing
# from the navigation fails; served on loopback only.
docs: $(STAMP)
	$(MKDOCS) build --strict

docs-serve: $(STAMP)
	$(MKDOCS) serve --dev-addr 127.0.0.1:8000

bench: $(STAMP)
	$(BIN)/python benchmarks/camera.py
	$(BIN)/python benchmarks/airframe.py
	$(BIN)/python benchmarks/env.py
	$(BIN)/python benchmarks/train.py
	$(BIN)/python benchmarks/sitl.py
	$(BIN)/python benchmarks/analyse.py
	$(BIN)/python benchmarks/gcs_connect.py
	$(BIN)/python benchmarks/tunnel_validation.py
	$(BIN)/python benchmarks/fuzz.py

clean:
	rm -rf $(VENV) build *.egg-info
