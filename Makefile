# Every target bootstraps .venv itself: on a fresh machine `make demo` or `make test` is the whole set-up.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export OPENBLAS_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
export OMP_NUM_THREADS := 1

.PHONY: demo test lint unit bench reliability reproduce clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check swarm_agents transport sim_server tests examples
	$(BIN)/mypy
	$(BIN)/lint-imports

# The unit and in-memory integration tests are single-threaded and deterministic (virtual clock), so they share
# the two cores as pytest-xdist workers; the system tests (real processes, wall-clock deadlines) run alone after.
TEST_WORKERS ?= 2
test: lint
	$(BIN)/pytest -q -n $(TEST_WORKERS) --dist loadgroup tests/integration tests/unit
	$(BIN)/pytest -q tests/system

unit: $(STAMP)
	$(BIN)/pytest -q -n $(TEST_WORKERS) tests/unit

demo: $(STAMP)
	$(BIN)/swarm demo

bench: $(STAMP)
	$(BIN)/swarm bench core
	$(BIN)/swarm bench admm
	$(BIN)/swarm bench tree

# dec-lct on paper48 under fault plans, in memory (3 seeds x 7 plans: long, about 4 min per run)
reliability: $(STAMP)
	$(BIN)/swarm bench reliability

# the paper's section IV: every method on paper48 and paper48-kf, 5 seeds, in memory, then docs/results/ (figures
# and the claims table); finished runs under runs/reproduce are reused. Long: see README, "Reproducing the paper".
REPRO_JOBS ?= 2
reproduce: $(STAMP)
	$(BIN)/swarm reproduce --jobs $(REPRO_JOBS) --readme README.md

clean:
	rm -rf $(VENV) runs .mypy_cache .ruff_cache
