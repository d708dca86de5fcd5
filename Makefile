PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install browser test test-fast lint sitl sitl-ardupilot bench report clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "installing the project and its test extras into $(VENV) (first time: a few minutes)"
	$(BIN)/python -m pip install --progress-bar on -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# the live map's real-browser test (tests/test_live_browser.py) drives Debian's chromium
# through its chromedriver: installed here with apt-get when /usr/bin/chromium or
# /usr/bin/chromedriver is missing (CI runs as root), nothing to do otherwise
browser:
	@if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then :; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "installing Debian's chromium and chromium-driver (the live map's browser test)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    --no-install-recommends chromium chromium-driver; \
	else \
	  echo "note: no /usr/bin/chromium and not root: sudo apt-get install chromium" \
	    "chromium-driver (else tests/test_live_browser.py skips; under CI it fails)"; \
	fi

# everything, the real ArduCopter SITL tier included (tests/test_ardupilot_sitl.py: needs
# ../shared/sitl/ardupilot and network namespaces; it skips with the reason otherwise)
test: $(STAMP) browser
	$(BIN)/ruff check agent sim_harness tests
	$(BIN)/python -m pytest

# everything but real SITL
test-fast: $(STAMP) browser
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
