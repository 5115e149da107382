PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_ARGS ?=

.PHONY: install browser demo test test-slow reproduce bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/hireps run configs/puddle.toml --seeds 10 --out runs/demo $(DEMO_ARGS)

# the rating page's browser test drives Debian's chromium; installed here where apt-get can
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
	  echo "note: no chromium (apt-get install chromium): the rating page's browser test is skipped"

test: $(STAMP) browser
	$(BIN)/pytest -q

test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

reproduce: $(STAMP)
	$(BIN)/python scripts/reproduce.py

bench: $(STAMP)
	$(BIN)/python scripts/bench_episodic.py

clean:
	rm -rf $(VENV) runs .pytest_cache
