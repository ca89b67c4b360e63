# selfprotect: every target creates .venv when it is missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: sim test bench lint venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

## The default scenario: the daemon against the mock vehicle and the mock scanner.
sim: $(STAMP)
	$(BIN)/selfprotect sim --compare

## Every test (unit, property, end-to-end): first everything but the real-time end-to-end
## flights, over TEST_JOBS processes (pytest-xdist); then the flights alone, so no other test
## competes with their real-time deadlines. The kernels are compiled (or loaded) once up front.
TEST_JOBS ?= auto
test: $(STAMP)
	$(BIN)/python -c "from companion.cli.sim_cmd import compile_kernels; compile_kernels()"
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) -m "not e2e"
	$(BIN)/python -m pytest -q -m e2e

## Benchmarks: print figures against the targets in the issues.
bench: $(STAMP)
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/ruff check companion drivers sitl_mock tests bench
	$(BIN)/mypy

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
