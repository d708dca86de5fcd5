PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint sitl bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests

sitl: $(STAMP)
	$(BIN)/python -m sim_harness.sitl --scenario configs/scenario_default.yaml --config configs/site_default.yaml

bench: $(STAMP)
	$(BIN)/python -m sim_harness.bench

clean:
	rm -rf $(VENV) runs bench_results *.egg-info
