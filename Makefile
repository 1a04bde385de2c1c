# gpcbf-gym: set-up, demo, tests, lint, benchmarks.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Every dependency's version, as the tests were last run with; 'make lock' refreshes it.
CONSTRAINTS ?= constraints.txt
PIP := $(PY) -m pip install --quiet --disable-pip-version-check
# torch is pinned to the CPU build that lies on this machine's disk; unpinned, pip pulls a
# multi-GB CUDA build.
TORCH_PIN ?= torch==2.13.0

.PHONY: venv demo figures test test-fast lint docs bench fuzz sweep lock clean

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(PIP) -c $(CONSTRAINTS) "$(TORCH_PIN)"
	$(PIP) -c $(CONSTRAINTS) -e '.[dev,docs]'
	touch $(STAMP)

# Resolve every dependency afresh in a scratch environment and record the versions. Run it on
# purpose (a new release to adopt), then 'make clean test' before committing constraints.txt.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet --disable-pip-version-check "$(TORCH_PIN)"
	.venv-lock/bin/python -m pip install --quiet --disable-pip-version-check '.[dev,docs]'
	{ sed -n '1,3p' $(CONSTRAINTS); .venv-lock/bin/python -m pip freeze --exclude-editable \
	  | grep -vi '^gpcbf[-_]gym' | sed 's/^torch==\(.*\)+cpu$$/torch==\1/'; } > $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)
	rm -rf .venv-lock

venv: $(STAMP)

# The main job on its default scenario, into an ignored folder (a fresh clone stays clean).
DEMO_OUT ?= results/demo
demo: $(STAMP)
	$(VENV)/bin/gpcbf-eval --out $(DEMO_OUT)

# Refresh the README's table and figures (tracked): the same seeded job, wall-clock values in
# docs/results/timings.json (ignored), so an unchanged tree reproduces the same files.
figures: $(STAMP)
	$(VENV)/bin/gpcbf-eval --out docs/results --timings separate

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check gpcbf_gym tests benchmarks
	$(VENV)/bin/ruff format --check gpcbf_gym tests benchmarks
	$(VENV)/bin/mypy

# The documentation site (mkdocs-material, API pages from the docstrings) into site/ (ignored);
# --strict: a broken link, a missing page or a docstring that does not match its signature fails.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet

bench: $(STAMP)
	$(PY) benchmarks/bench_filter.py

fuzz: $(STAMP)
	$(PY) benchmarks/fuzz_filter.py

# 100 random Track and 50 random Reach scenarios on local Ray (2 workers), resumable; outputs in
# results/sweep (ignored). SWEEP_ARGS adds gpcbf-sweep options (e.g. --smoke).
SWEEP_OUT ?= results/sweep
sweep: $(STAMP)
	$(VENV)/bin/gpcbf-sweep --out $(SWEEP_OUT) $(SWEEP_ARGS)

clean:
	rm -rf $(VENV) results site .pytest_cache .mypy_cache .ruff_cache
