# Two commands for users: `make demo` and `make test`. Both create the virtual environment if missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= demo_output

.PHONY: venv demo lint test test-all test-navsim-env bench clean

venv: $(STAMP)

# torch is pinned to the CPU build first so that nothing pulls a multi-GB CUDA build. The last step compiles the
# scorer's numba kernels into numba's disk cache (about a minute, once per install), so that the first test run,
# demo or cache build loads them instead of compiling them.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip >/dev/null
	$(PY) -m pip install "torch==2.13.0"
	$(PY) -m pip install -e ".[test,viz,fast]"
	$(PY) -m navsim_drivedpo.caches.preload
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/drivedpo demo --out $(DEMO_OUT)

# ruff linter and formatter, configured in pyproject.toml ([tool.ruff]); a prerequisite of `make test`, so CI
# (.ci/run) fails on lint errors and on unformatted code (`ruff format .` formats it)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# `make test`: the fast lane (every test not marked `slow`, about a minute on 2 cores); `make test-all`: the whole
# suite, slow tests included (training, ablation and demo runs, full-vocabulary parity). CI (.ci/run) runs both.
PYTEST_DURATIONS ?= --durations=25

test: $(STAMP) lint
	$(PY) -m pytest tests -m "not slow" $(PYTEST_DURATIONS)

test-all: $(STAMP) lint
	$(PY) -m pytest tests $(PYTEST_DURATIONS)

# NAVSIM v1.1's official environment (Python 3.9, torch 2.0.1, numpy 1.23.4, its requirements, NAVSIM and
# nuplan-devkit installed from checkouts), built from the package index under NAVSIM_ENV (outside the checkout),
# then the suite there with NAVSIM installed and again with DRIVEDPO_NAVSIM_ROOT / DRIVEDPO_NUPLAN_ROOT set.
# NAVSIM_SRC / NUPLAN_SRC: the checkouts (NAVSIM tag v1.1, nuplan-devkit tag nuplan-devkit-v1.2); see docs/navsim.md.
# SKIP_BUILD=1 reuses the environment. torch 2.0.1 from the index is a CUDA build: a few GB under NAVSIM_ENV.
NAVSIM_SRC ?=
NUPLAN_SRC ?=
PYTHON39 ?= python3.9
NAVSIM_ENV ?= $(or $(TMPDIR),/tmp)/navsim-v1.1-py39

test-navsim-env:
	NAVSIM_SRC="$(NAVSIM_SRC)" NUPLAN_SRC="$(NUPLAN_SRC)" PYTHON39="$(PYTHON39)" NAVSIM_ENV="$(NAVSIM_ENV)" \
		bash dev/navsim_e2e/build_navsim_env.sh

# The benchmarks take their inputs as arguments: the checkout's JSON edge scenes and, when present, the public
# 8192-anchor vocabulary next to the checkout (else the package's default vocabulary).
BENCH_SCENES_JSON ?= tests/fixtures/scenes_json
BENCH_VOCAB ?= $(wildcard ../shared/data/navtrain_vocab_8192.npy)
BENCH_VOCAB_ARG := $(if $(BENCH_VOCAB),--vocabulary $(BENCH_VOCAB))

bench: $(STAMP)
	$(VENV)/bin/drivedpo bench score --scenes-json $(BENCH_SCENES_JSON) $(BENCH_VOCAB_ARG)
	$(VENV)/bin/drivedpo bench epdms --scenes-json tests/fixtures/navsim_v2/scenes --repeat 1 $(BENCH_VOCAB_ARG)
	$(VENV)/bin/drivedpo bench cache $(BENCH_VOCAB_ARG)
	$(VENV)/bin/drivedpo bench api --scenes-json $(BENCH_SCENES_JSON) $(BENCH_VOCAB_ARG)
	$(VENV)/bin/drivedpo bench agent

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
