VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo lint test install-test bench faults clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/land plan --scenario scenarios/paper-fig6.toml --out out/paper-fig6.csv --plot out/
	$(VENV)/bin/land fly --dry-run --no-dashboard

# The gates (docs/layers.md): ruff (line length, pyflakes, complexity) and the import-linter layers
# contract, both configured in pyproject.toml. `make test` runs them first.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports

# TEST_WORKERS workers for the tests marked neither exclusive nor realtime (lockstep dry runs, and
# real-time tests whose bounds hold on a loaded host). Two per core and one: a lockstep flight waits
# on its own clock's round trips much of the time (the host stood 30-60 % idle with 3 dry runs on 2
# cores); at most 16. Tests are handed out one at a time (--maxschedchunk 1), the long ones first
# (tests/conftest.py): xdist's default hands each worker a run of consecutive tests, and one worker
# got every dry run. Then the realtime tests, one per core: MAVSDK's server keeps the host's time,
# and beside the dry runs at a load of 13 on 2 cores 11 of them timed out. Then the tests marked
# exclusive (free-running, or loading the host on purpose) alone. Exit code 5 is pytest's "nothing
# selected" (PYTEST_ARGS picked none of that kind).
TEST_WORKERS ?= $(shell python3 -c 'import os; print(min(16, 2 * len(os.sched_getaffinity(0)) + 1))')
CORES ?= $(shell python3 -c 'import os; print(len(os.sched_getaffinity(0)))')
test: lint
	$(PY) -m pytest -n $(TEST_WORKERS) --dist load --maxschedchunk 1 -m "not exclusive and not realtime" $(PYTEST_ARGS) || [ $$? -eq 5 ]
	$(PY) -m pytest -n $(CORES) --dist load -m "realtime and not exclusive" $(PYTEST_ARGS) || [ $$? -eq 5 ]
	$(PY) -m pytest -m exclusive $(PYTEST_ARGS) || [ $$? -eq 5 ]

# a wheel installed into a fresh venv outside the checkout, its commands run from there (.ci/install-test)
install-test:
	.ci/install-test

bench: $(STAMP)
	$(PY) -m bench.run_all

# every process of a dry run killed or stopped in every phase, observed beside expected, into
# bench/RESULTS.md (a reduced set runs in `make test`: tests/bench/test_fault_matrix.py)
faults: $(STAMP)
	$(PY) -m bench.fault_matrix

clean:
	rm -rf $(VENV) out
