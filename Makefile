# The two set-up commands of README.md: `make run` (the main job) and `make test`; CI also runs
# `make test-slow` (the long tests, marked slow).
# Both create the virtual environment .venv from pyproject.toml on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-slow fmus clean

# setuptools' "Editable installation ... be careful with folders in your working directory"
# notice (10 lines, for the meta-path finder that package-dir's fmus/ -> nesc_cosim.plants needs)
# says nothing to do here: filtered, the install's output is pip's own
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/pip install -e '.[test]'
	touch $@

# the package's bytecode, compiled once: an editable install leaves nesc_cosim/ uncompiled, and where
# PYTHONDONTWRITEBYTECODE is set (this machine's environment) every process compiled it from source
# again (70 ms for scenario.py alone; make test 3:21 -> 3:00 back to back); only changed files are redone
BYTECODE := $(BIN)/python -m compileall -q nesc_cosim tests benchmarks examples

run: $(VENV)/.installed
	$(BYTECODE)
	$(BIN)/nesc-cosim run scenarios/fixed_demand.toml

test: $(VENV)/.installed
	$(BYTECODE)
	$(BIN)/python -m pytest -m "not slow"

test-slow: $(VENV)/.installed
	$(BYTECODE)
	$(BIN)/python -m pytest -m slow

fmus: $(VENV)/.installed
	$(BIN)/nesc-cosim fmus build

clean:
	rm -rf runs sweeps figures .pytest_cache
