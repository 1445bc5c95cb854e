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

demo: $(STAMP)
	$(BIN)/atlascar2 demo --config config/loopback.yaml --seconds 20

# Static checks first (seconds), then the suite: ruff, mypy and the import contracts of docs/architecture.md.
# -X faulthandler (and PYTHONFAULTHANDLER for the processes tests start): a native crash, even at exit,
# prints the Python stack of every thread instead of a bare "Segmentation fault".
test: $(STAMP)
	$(BIN)/ruff check daemon drivers planner sim fuzz
	$(BIN)/mypy
	$(BIN)/lint-imports
	PYTHONFAULTHANDLER=1 $(BIN)/python -X faulthandler -m pytest $(PYTEST_ARGS)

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
