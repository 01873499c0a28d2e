VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/land plan --scenario scenarios/paper-fig6.toml --out out/paper-fig6.csv --plot out/
	$(VENV)/bin/land fly --dry-run --no-dashboard

# Two workers (one a core): the dry runs keep one lockstep clock each, so a loaded host changes
# their wall time and never their outcome; a test module stays on one worker (its fixtures).
# Then, alone, the tests that load the host on purpose or measure its stalls.
test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile -m "not exclusive"
	$(PY) -m pytest -m exclusive

bench: $(STAMP)
	$(PY) -m bench.run_all

clean:
	rm -rf $(VENV) out
