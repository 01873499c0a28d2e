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

# One process: the dry runs keep a lockstep clock each and do not mind a loaded host, but the
# tests marked exclusive (real time, or loading the host on purpose) still do
test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

bench: $(STAMP)
	$(PY) -m bench.run_all

clean:
	rm -rf $(VENV) out
