PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_ARGS ?=

.PHONY: install demo test test-slow reproduce bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/hireps run configs/puddle.toml --seeds 10 --out runs/demo $(DEMO_ARGS)

test: $(STAMP)
	$(BIN)/pytest -q

test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

reproduce: $(STAMP)
	$(BIN)/python scripts/reproduce.py

bench: $(STAMP)
	$(BIN)/python scripts/bench_episodic.py

clean:
	rm -rf $(VENV) runs .pytest_cache
