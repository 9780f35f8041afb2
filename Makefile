# hubotd developer entry points. `make test` works from a fresh clone with nothing installed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# Two stamps: the runtime install (`make run`) and the dev install (`make test`: the runtime
# plus ruff, mypy, pytest and the experiments' extras), so `make run` never pulls in the dev extra.
RUNTIME_STAMP := $(VENV)/.installed-runtime
STAMP         := $(VENV)/.installed-dev

.PHONY: test run lint typecheck wheel pytest browser bench clean

# The four checks side by side (the suite leaves part of the second core idle while its tests
# wait on processes and real-time motion; the wheel check mostly waits on its install), each
# one's output printed whole when it ends. Any failure fails the target.
test: $(STAMP)
	@$(MAKE) --no-print-directory -j 4 --output-sync=target lint typecheck wheel pytest

# Re-install whenever the project's metadata changes; the stamps keep re-runs fast.
$(RUNTIME_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $(RUNTIME_STAMP)

# The dev install includes the runtime one, so it renews that stamp too. It goes through uv
# (from PyPI, into the venv), which installs the same releases as pip does here in half the
# time (from a fresh clone, bytecode included: 22 s against 46 s). `make run` installs with
# pip, as a robot does; the wheel check takes uv from the dev venv (scripts/check-wheel).
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv
	$(BIN)/python -m uv pip install --quiet --compile-bytecode --python $(BIN)/python -e '.[dev]'
	touch $(STAMP) $(RUNTIME_STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

# The wheel as a robot installs it: built, installed non-editable into a fresh venv outside the
# repository, then `hubotd config example`, `hubotd check-config` and `hubotd run --sim` from
# another directory until `hubot status` reports the loop (scripts/check-wheel).
wheel: $(STAMP)
	scripts/check-wheel $(BIN)/python

# In parallel (pytest-xdist), each test file on one worker: a file's module-scoped daemon is
# started once, and the files spread over the workers, the longest first (tests/conftest.py,
# LONGEST_FIRST; --no-loadscope-reorder keeps that order: xdist's own, by number of tests, left
# the 40 s one-test files for last). Two workers more than the 2 cores of the CI machine: many
# tests wait on real-time motion and on processes starting, and the extra workers fill those
# waits (measured here, longest first, make test from a fresh clone with the other checks beside
# it: 3 workers 6.4 min, 4 workers 5.6 min). About 70 % of the suite's CPU is in the processes
# it starts.
PYTEST_WORKERS ?= 4
# Where PYTHONDONTWRITEBYTECODE is set (this machine and CI set it) no process writes the bytecode
# of what it imports, so each of the ~300 processes the suite starts compiled the project anew
# (0.2 s of CPU each): compiled once here instead (only what changed; Python reads a .pyc even
# then, and ignores one older than its source).
pytest: $(STAMP) browser
	$(BIN)/python -m compileall -q -j 0 hubotd protocol drivers knowledge sim_backend >/dev/null
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

# The `browser` tests (tests/test_web.py) drive Debian's headless Chromium through its chromedriver.
# As root (CI) they are installed with apt when missing; this never fails the build: without them
# those tests are skipped with the reason. No browser is fetched any other way.
browser:
	@if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then :; \
	elif [ "$$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then \
	  echo "browser: no chromium/chromedriver and no apt as root: the browser tests will skip"; \
	else \
	  echo "browser: apt-get install chromium chromium-driver"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  apt-get -qq -o DPkg::Lock::Timeout=120 install -y chromium chromium-driver >/dev/null \
	  || { apt-get -qq -o DPkg::Lock::Timeout=120 update \
	       && apt-get -qq -o DPkg::Lock::Timeout=120 install -y chromium chromium-driver >/dev/null; } \
	  || echo "browser: apt could not install them: the browser tests will skip"; \
	fi

# The daemon against the in-process twin; Ctrl-C parks the arms and stops it.
# `make run ARGS="--record rec"` records the session (docs/recording.md); ARGS go to hubotd run.
run: $(RUNTIME_STAMP)
	$(BIN)/hubotd run --sim $(ARGS)

bench: $(STAMP)
	$(BIN)/python benchmarks/protocol.py
	$(BIN)/python benchmarks/bus_cycle.py
	$(BIN)/python benchmarks/feetech_cycle.py
	$(BIN)/python benchmarks/twin.py
	$(BIN)/python benchmarks/experiment.py
	$(BIN)/python benchmarks/study_arms.py
	$(BIN)/python benchmarks/control_loop.py
	$(BIN)/python benchmarks/zenoh_state.py
	$(BIN)/python benchmarks/ros2_face.py
	$(BIN)/python benchmarks/planning.py
	$(BIN)/python benchmarks/perception.py
	$(BIN)/python benchmarks/api_flood.py
	$(BIN)/python benchmarks/recording.py
	$(BIN)/python benchmarks/export.py
	$(BIN)/python benchmarks/eval_latency.py

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache
