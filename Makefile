PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint sitl bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "installing the project and its test extras into $(VENV) (first time: a few minutes)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check agent sim_harness tests

sitl: $(STAMP)
	$(BIN)/sim-harness sitl --scenario configs/scenario_default.yaml --config configs/site_default.yaml

bench: $(STAMP)
	$(BIN)/sim-harness bench

clean:
	rm -rf $(VENV) runs bench_results *.egg-info
