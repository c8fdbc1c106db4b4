# make demo: set up .venv and reproduce the thesis (figures + out/summary.md)
# make test: set up .venv with test extras, lint, run the tests (TEST_WORKERS pytest processes, default one per core;
#   each takes whole files, costliest first: tests/conftest.py's COSTLIEST_FIRST)
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TEST_WORKERS ?= auto

.PHONY: demo test lint bench clean

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.installed: $(BIN)/activate pyproject.toml
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/vadapt reproduce all --out out/

lint: $(VENV)/.installed
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests

test: lint
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

bench: $(VENV)/.installed
	$(BIN)/vadapt bench --out docs/

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
