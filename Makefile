# Two commands a newcomer needs: `make demo` and `make test`. Each creates .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-full lint bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/hrc-auv demo

# two workers (the machine has two cores); a test file's tests stay together, in order, on one worker
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# the heavy sweeps at their full size (make test runs a small size of them)
test-full: $(STAMP)
	$(BIN)/ruff check .
	HRC_AUV_FULL=1 $(BIN)/python -m pytest -q -n 2 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/hrc-auv bench app
	$(BIN)/hrc-auv bench sitl
	$(BIN)/hrc-auv bench sim
	$(BIN)/hrc-auv bench filter
	$(BIN)/hrc-auv bench ks
	$(BIN)/hrc-auv bench em
	$(BIN)/hrc-auv bench xbus
	$(BIN)/hrc-auv bench nmea

clean:
	rm -rf $(VENV) out .pytest_cache
