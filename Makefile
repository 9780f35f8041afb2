# hubotd developer entry points. `make test` works from a fresh clone with nothing installed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test run lint typecheck pytest bench clean

test: $(STAMP) lint typecheck pytest

# Re-install whenever the project's metadata changes; the stamp keeps re-runs fast.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/python -m pytest

# The daemon against the in-process twin; Ctrl-C parks the arms and stops it.
run: $(STAMP)
	$(BIN)/hubotd run --sim

bench: $(STAMP)
	$(BIN)/python benchmarks/protocol.py
	$(BIN)/python benchmarks/bus_cycle.py
	$(BIN)/python benchmarks/twin.py
	$(BIN)/python benchmarks/control_loop.py
	$(BIN)/python benchmarks/zenoh_state.py
	$(BIN)/python benchmarks/planning.py
	$(BIN)/python benchmarks/perception.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
