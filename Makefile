PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# test processes (pytest-xdist); each file runs on one worker, in conftest's order (slowest first)
WORKERS ?= 2

.PHONY: app test install bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,export]'
	touch $(STAMP)

install: $(STAMP)

app: $(STAMP)
	$(BIN)/complexndm app

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(WORKERS) --dist loadfile --no-loadscope-reorder

bench: $(STAMP)
	$(BIN)/complexndm bench --out results/bench

clean:
	rm -rf $(VENV) test-output .pytest_cache
