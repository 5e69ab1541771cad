# make setup: system packages (apt-get, only missing ones), .venv with the project editable, model files.
# make test:  setup + ruff + the whole test suite.     make run: setup + the main job.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# TORCH=1 (make setup TORCH=1, make test TORCH=1) adds the optional torch extra: torch==2.13.0 (a CPU build),
# transformers and safetensors, for Hugging Face checkpoints and text queries. Without it nothing of torch is
# installed, and the torch tests (tests/torch_backend/) are not collected.
TORCH ?=
TORCH_STAMP := $(if $(filter 1,$(TORCH)),$(VENV)/.torch-installed)

.PHONY: setup test run lint models bench bench-data
setup: $(STAMP) $(TORCH_STAMP) models

$(VENV)/.torch-installed: $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -e ".[dev,sim,torch]"
	touch $@

$(STAMP): pyproject.toml scripts/system-deps.sh
	bash scripts/system-deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -U pip
	$(PY) -m pip install -q --disable-pip-version-check -e ".[dev,sim]"
	touch $(STAMP)

models: $(STAMP) $(VENV)/.numba-warm
	@bash scripts/system-deps.sh
	$(VENV)/bin/tar-gcs models install

# Compile the numba DTW kernels once (numba caches them on disk) so no test or run pays it.
$(VENV)/.numba-warm: $(STAMP) server/evaluation/dtw_numba.py
	$(PY) -c "from server.evaluation.dtw import warm_up; print(f'numba DTW kernels ready ({warm_up():.1f} s)')"
	touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/pytest

run: setup
	bash scripts/run.sh

bench: setup
	$(VENV)/bin/tar-gcs bench

# The real-footage benchmark's videos and photos (Debian's opencv-doc, into the user cache dir); not in setup.
bench-data: $(STAMP)
	PYTHON=$(PY) bash scripts/bench-data.sh
