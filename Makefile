# The two commands of the README: `make demo` and `make test`. Both create .venv with the machine's python3.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test bench clean check-python docs fuzz

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || \
	  { echo "atlascar2-nav needs Python 3.11 or newer; '$(PYTHON)' is $$($(PYTHON) --version 2>&1)." >&2; exit 1; }
	@$(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || \
	  { echo "'$(PYTHON) -m venv' is unavailable: install it with 'sudo apt-get install python3-venv' (Debian/Ubuntu), then run make again." >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $@

# `make demo DEMO=replay`: the sample drive log of tests/data replayed fast (docs/replay.md): its decisions, the
# same again compared (no differences), and what a changed setting would have decided (exit 1 expected).
DEMO   ?= live
SAMPLE := tests/data/sample_drive.mcap
demo: $(STAMP)
ifeq ($(DEMO),replay)
	@tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT && set -e && \
	  $(BIN)/atlascar2 log-info $(SAMPLE) && \
	  $(BIN)/atlascar2 replay $(SAMPLE) --fast -o "$$tmp/replayed.mcap" && \
	  $(BIN)/atlascar2 replay $(SAMPLE) --fast --compare "$$tmp/replayed.mcap" && \
	  echo "== what would a far-right attractor have decided? (planner.attractor.y_m=-6.0)" && \
	  { $(BIN)/atlascar2 replay $(SAMPLE) --fast --compare "$$tmp/replayed.mcap" --set planner.attractor.y_m=-6.0 \
	    --show 12 || [ $$? -eq 1 ]; }
else
	$(BIN)/atlascar2 demo --config config/loopback.yaml --seconds 20
endif

# Static checks first (seconds), then the suite: ruff, mypy and the import contracts of docs/architecture.md.
# tests/run_lanes.py runs the qemu VM tests in a second pytest process beside the rest (2 cores, half the wall
# time); with PYTEST_ARGS it is one plain pytest. Both run under -X faulthandler (and PYTHONFAULTHANDLER for the
# processes tests start): a native crash, even at exit, prints every thread's Python stack.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(BIN)/python tests/run_lanes.py $(PYTEST_ARGS)

bench: $(STAMP)
	@for script in bench/*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

# The fuzz campaign (docs/fuzzing.md): FUZZ_SECONDS (default 600) over every target, then every finding replayed,
# minimized and kept in tests/fuzz_corpus. atheris (coverage-guided) where it installs, else a mutation engine.
FUZZ_STAMP := $(VENV)/.fuzz-stamp
$(FUZZ_STAMP): $(STAMP)
	@$(BIN)/python -m pip install --quiet -e '.[fuzz]' || \
	  echo "make fuzz: atheris does not install on this Python; the campaign runs its mutation engine instead" >&2
	@touch $@

fuzz: $(FUZZ_STAMP)
	PYTHONFAULTHANDLER=1 $(BIN)/python -m fuzz --seconds $${FUZZ_SECONDS:-600}

docs: $(STAMP)
	$(BIN)/python -m daemon.core.config.docgen > docs/configuration.md
	$(BIN)/python -m daemon.runtime.messages docs/zenoh-api

clean:
	rm -rf $(VENV) .cache .pytest_cache build *.egg-info
