PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-fast lint sitl sitl-ardupilot bench report clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "installing the project and its test extras into $(VENV) (first time: a few minutes)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# everything, the real ArduCopter SITL tier included (tests/test_ardupilot_sitl.py: needs
# ../shared/sitl/ardupilot and network namespaces; it skips with the reason otherwise)
test: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests
	$(BIN)/python -m pytest

# everything but real SITL
test-fast: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests
	$(BIN)/python -m pytest -q -m "not sitl"

lint: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests

sitl: $(STAMP)
	$(BIN)/sim-harness sitl --scenario configs/scenario_default.yaml --config configs/site_default.yaml

# one mission against real ArduCopter SITL; e.g. make sitl-ardupilot ARGS="--pilot LOITER"
sitl-ardupilot: $(STAMP)
	$(BIN)/sim-harness ardupilot-sitl $(ARGS)

# e.g. make bench ARGS='--out docs/results/bench.json --note "other jobs shared the machine"'
bench: $(STAMP)
	$(BIN)/sim-harness bench $(ARGS)

# the docs' tables of figures against docs/results (ARGS=--write regenerates them)
report: $(STAMP)
	$(BIN)/sim-harness report $(ARGS)

clean:
	rm -rf $(VENV) runs bench_results *.egg-info
