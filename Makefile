# Every target creates the virtual environment on first use, so each works alone on a fresh clone.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test report report-quick bench lint baseline regress clean

$(STAMP): pyproject.toml tests/plugin_example/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	$(PY) -m pip install --quiet -e tests/plugin_example
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest tests
	$(VENV)/bin/slac regress --no-progress

lint: $(STAMP)
	$(VENV)/bin/ruff check slacbench estimators datasets eval tests
	rm -rf .typecheck && mkdir -p .typecheck/slacbench
	cp slacbench/__init__.py .typecheck/slacbench/
	ln -s ../../slacbench/core .typecheck/slacbench/core
	for d in estimators datasets eval; do ln -s ../../$$d .typecheck/slacbench/$$d; done
	$(VENV)/bin/mypy

# The peers of the SIR benchmark (Stone Soup, particles) come with the optional bench extra,
# pinned to versions that leave the project's own dependencies as they are.
bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[bench]'
	$(PY) -m slacbench.eval.bench

report: $(STAMP)
	$(VENV)/bin/slac report reports/default.toml

report-quick: $(STAMP)
	$(VENV)/bin/slac report reports/default.toml --quick

# Deliberately replace the accuracy baseline that `slac regress` (in `make test`) checks.
baseline: $(STAMP)
	$(VENV)/bin/slac baseline reports/regress.toml --baseline reports/baseline.json

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .typecheck
