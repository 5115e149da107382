PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_ARGS ?=
# pytest workers for `make test` (pytest-xdist); 0 runs in one process
WORKERS ?= 2
FLOOR := .venv-floor
# numpy/scipy at the floors of pyproject's ranges, the rest resolved by pip within its ranges
FLOOR_PINS := numpy==2.0.2 scipy==1.14.1

.PHONY: install lock browser demo test test-slow test-all check-install reproduce bench clean

# the exact tested set: requirements.lock constrains every package pyproject's ranges admit
$(STAMP): pyproject.toml requirements.lock
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -c requirements.lock -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# re-resolve pyproject's ranges in a fresh environment and write what pip chose as the lock
lock:
	rm -rf .venv-lock && $(PY) -m venv .venv-lock && .venv-lock/bin/pip install -q --upgrade pip
	.venv-lock/bin/pip install -q -e '.[test]'
	{ echo "# the exact set that CI and the stored results use: make lock re-resolves pyproject.toml"; \
	  .venv-lock/bin/pip freeze --exclude-editable | grep -iv '^hireps-jax'; } > requirements.lock
	rm -rf .venv-lock

demo: $(STAMP)
	$(BIN)/hireps run configs/puddle.toml --seeds 10 --out runs/demo $(DEMO_ARGS)

# the rating page's browser test drives Debian's chromium; installed here where apt-get can
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
	  echo "note: no chromium (apt-get install chromium): the rating page's browser test is skipped"

# the unit and engine tests (every test not marked slow)
test: $(STAMP)
	$(BIN)/pytest -q $(if $(filter 0,$(WORKERS)),,-n $(WORKERS))

# the long integration tests: learning curves, the SIGINT and SIGTERM round trips, the browser
# session, the Ray cluster
test-slow: $(STAMP) browser
	$(BIN)/pytest -q -m slow

# everything CI runs
test-all: test test-slow check-install

# hireps-jax installed from scratch beside numpy and scipy at the floors of its ranges, its
# numerics tests run there
check-install:
	rm -rf $(FLOOR) && $(PY) -m venv $(FLOOR) && $(FLOOR)/bin/pip install -q --upgrade pip
	$(FLOOR)/bin/pip install -q . $(FLOOR_PINS) 'pytest>=9.2.0,<10'
	cd tests && ../$(FLOOR)/bin/python -c "import numpy, scipy, jax, hireps_jax; print('floor set:', numpy.__version__, scipy.__version__, jax.__version__, hireps_jax.__file__)"
	cd tests && ../$(FLOOR)/bin/python -m pytest -q -p no:cacheprovider --rootdir=. -c /dev/null \
	  test_numpy_reference.py test_dual.py test_policies.py test_options_hmm.py
	rm -rf $(FLOOR) build

reproduce: $(STAMP)
	$(BIN)/python scripts/reproduce.py

bench: $(STAMP)
	$(BIN)/python scripts/bench_episodic.py

clean:
	rm -rf $(VENV) $(FLOOR) runs .pytest_cache
