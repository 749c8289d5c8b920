# Two commands on a fresh machine:  `make demo`  and  `make test`.
# Both create (or reuse) the virtual environment .venv at the repository root.

VENV       ?= .venv
PYTHON     ?= python3
# The CPU build of torch is installed first, so that the package's ordinary
# `torch>=2.2` requirement is already met and pip pulls no CUDA build.
# Elsewhere, set TORCH_SPEC to whatever torch suits your machine.
TORCH_SPEC ?= torch==2.13.0
EXTRAS     ?= dev,ray
BIN        := $(VENV)/bin

.PHONY: setup demo test test-slow lint format bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e ".[$(EXTRAS)]"
	touch $@

demo: setup
	$(BIN)/novelmap run examples/pipelines/default.yaml

# The first pass runs in TEST_WORKERS processes (pytest-xdist), each test
# module whole in one of them, so that a module's shared fixtures are built
# once; `make test TEST_WORKERS=0` runs it in one process. The second pass is
# too short for a second process to pay for its start-up. Bytecode is written
# even where the environment says not to (PYTHONDONTWRITEBYTECODE): pytest then
# rewrites the test modules' asserts once, not again in every process and
# pass, and the command lines that the tests start compile novelmap once.
TEST_WORKERS ?= 2
PYTEST     := PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest

# Every test but the end-to-end ones marked `slow`; then the numerical tests a
# second time on torch's portable kernels (ATEN_CPU_CAPABILITY=default),
# standing in for another CPU (--numerical-only: only their modules are collected).
test: setup
	$(PYTEST) -q -m "not slow" -n $(TEST_WORKERS) --dist loadfile
	ATEN_CPU_CAPABILITY=default $(PYTEST) -q -m "numerical and not slow" --numerical-only -p no:cacheprovider

# The end-to-end tests marked `slow` (kills and resumes, real Ray, the served
# replay, the installed example packages), one at a time: CI runs them after
# `make test`. Each test that starts Ray runs in a process of its own: Ray
# started and shut down twice in one process can crash it at exit
# (ray-project/ray#31145), which a user's `novelmap matrix` never does.
test-slow: setup
	$(PYTEST) -q -m "slow and not ray"
	for test in $$($(PYTEST) -q --collect-only -m "slow and ray" -p no:cacheprovider | grep '::'); do \
	    $(PYTEST) -q -p no:cacheprovider "$$test" || exit 1; \
	done

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: setup
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
