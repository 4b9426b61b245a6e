# Two entry points (README): `make demo` and `make test`. Both create .venv on first use and
# install the pinned versions of constraints.txt.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow check lint typecheck bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test,train,ray]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/curation demo --lake demo-lake

# the fast suite, on two worker processes (the Ray tests share one: tests/conftest.py); --durations
# names the slowest tests (budget: tests/conftest.py, README "Development")
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" -n 2 --dist loadgroup --durations=10

# quality gates: lint (pyflakes, bugbear, complexity <= 25), types on the core packages, the entry points
check: lint typecheck
	$(BIN)/python -m curation --help > /dev/null
	$(BIN)/python -c "import importlib.metadata as m, curation; assert curation.__version__ == m.version('curation')"



lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf demo-lake .pytest_cache
