# Every target creates the virtual environment on first use, so each works alone on a fresh clone.
# `make test` and `make report` install the exact versions of requirements-lock.txt (every
# transitive dependency pinned; `make lock` rewrites it on purpose); `pip install slacbench`
# keeps the ranges of pyproject.toml, and `make test-latest` runs the suite on the newest
# releases those ranges admit, so a breaking release shows before the lock moves.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LOCK := requirements-lock.txt
LATEST := .venv-latest

.PHONY: test test-latest report report-quick bench lint baseline regress lock clean

$(STAMP): pyproject.toml tests/plugin_example/pyproject.toml $(LOCK)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps -e . -e tests/plugin_example
	$(PY) -m pip check
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest tests
	$(VENV)/bin/slac regress --no-progress

# The suite and the regression gate on the newest releases PyPI serves, in a virtualenv of
# their own (the lock file is not read).
test-latest:
	test -x $(LATEST)/bin/python || $(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[dev]'
	$(LATEST)/bin/python -m pip install --quiet -e tests/plugin_example
	$(LATEST)/bin/python -m pip freeze --exclude-editable > $(LATEST)/versions.txt
	$(LATEST)/bin/python -m pytest tests
	$(LATEST)/bin/slac regress --no-progress

# Rewrite the lock file from a fresh virtualenv with the newest releases the ranges admit.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet --upgrade pip
	.venv-lock/bin/python -m pip install --quiet -e '.[dev]' -e tests/plugin_example
	( echo "# Exact versions for make test / make report; rewritten by make lock."; \
	  echo "# Python $$(.venv-lock/bin/python -c 'import platform; print(platform.python_version())') on $$(uname -m)."; \
	  .venv-lock/bin/python -m pip freeze --all --exclude-editable | grep -v '^pip==' ) > $(LOCK)
	rm -rf .venv-lock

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

# Deliberately replace the accuracy baseline that `slac regress` (in `make test`) checks. The
# tolerances are sized from the spread between this environment and the numeric variants of
# `slac baseline` (numba for a generic CPU, another OpenBLAS kernel) and, when it exists, the
# newest releases of `make test-latest`.
baseline: $(STAMP)
	$(VENV)/bin/slac baseline reports/regress.toml --baseline reports/baseline.json \
	  $(if $(wildcard $(LATEST)/bin/python),--environment numba-generic-cpu=NUMBA_CPU_NAME=generic \
	  --environment openblas-prescott=OPENBLAS_CORETYPE=Prescott \
	  --environment newest-releases=@$(LATEST)/bin/python)

clean:
	rm -rf $(VENV) $(LATEST) .pytest_cache .mypy_cache .typecheck
