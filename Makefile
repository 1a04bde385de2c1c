# gpcbf-gym: set-up, demo, tests, lint, benchmarks.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# torch is pinned to the CPU build that lies on this machine's disk; unpinned, pip pulls a
# multi-GB CUDA build.
TORCH_PIN ?= torch==2.13.0

.PHONY: venv demo test test-fast lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check "$(TORCH_PIN)"
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gpcbf-eval --out docs/results

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check gpcbf_gym tests benchmarks
	$(VENV)/bin/ruff format --check gpcbf_gym tests benchmarks
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) benchmarks/bench_filter.py

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache
