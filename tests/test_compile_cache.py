"""The persistent compilation cache (hireps_jax.compile_cache): where it lives, and that a
rerun loads every executable without compiling and computes the same bits."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hireps_jax import compile_cache
from hireps_jax.experiment import store
from test_config_cli import BASE as CONFIG  # a 2-option HiREPS run of the bimodal bandit

ROOT = Path(__file__).resolve().parents[1]
# runs the CLI and prints the compilation cache's events (jax.monitoring) on exit
DRIVER = """
import atexit, json, sys
import hireps_jax
import jax.monitoring
events = {}
jax.monitoring.register_event_listener(lambda name, **_: events.__setitem__(name, events.get(name, 0) + 1))
atexit.register(lambda: print("EVENTS " + json.dumps(events), file=sys.stderr))
from hireps_jax.cli import app
sys.argv = ["hireps", *sys.argv[1:]]
app()
"""
HITS, MISSES = "/jax/compilation_cache/cache_hits", "/jax/compilation_cache/cache_misses"


def test_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.directory() == tmp_path / "xdg" / "hireps-jax" / "xla"
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "mine"))
    assert compile_cache.directory() == tmp_path / "mine"
    for off in ("off", "0", "OFF"):
        monkeypatch.setenv(compile_cache.ENV, off)
        assert compile_cache.directory() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))  # the user's own wins
    assert compile_cache.directory() == tmp_path / "jax"


def _run(tmp_path, out, cache, *extra):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update({compile_cache.ENV: str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"})
    path = tmp_path / "c.toml"
    path.write_text(CONFIG)
    proc = subprocess.run([sys.executable, "-c", DRIVER, "run", str(path), "--out", str(out),
                           "--no-progress", *extra], capture_output=True, text=True, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stderr.splitlines() if x.startswith("EVENTS "))
    return json.loads(line.removeprefix("EVENTS ")), store.load_run(out)[0]["metrics"]


@pytest.mark.slow  # four CLI runs
def test_a_rerun_loads_every_executable_and_gives_the_same_bits(tmp_path):
    cache = tmp_path / "cache"
    events, uncached = _run(tmp_path, tmp_path / "off", "off")
    assert events.get(HITS, 0) == events.get(MISSES, 0) == 0
    events, cold = _run(tmp_path, tmp_path / "cold", cache)
    assert events[MISSES] > 0 and any(cache.iterdir())
    events, warm = _run(tmp_path, tmp_path / "warm", cache)
    assert events.get(MISSES, 0) == 0 and events[HITS] > 0
    # another ε is a traced hyperparameter: the same executables
    events, _ = _run(tmp_path, tmp_path / "eps", cache, "--set", "hyperparameters.epsilon=0.5")
    assert events.get(MISSES, 0) == 0 and events[HITS] > 0
    assert set(uncached) == set(cold) == set(warm)
    for name in uncached:
        np.testing.assert_array_equal(cold[name], uncached[name], err_msg=name)
        np.testing.assert_array_equal(warm[name], uncached[name], err_msg=name)


def test_an_unwritable_cache_is_no_error(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv(compile_cache.ENV, str(blocker / "cache"))
    with pytest.warns(UserWarning, match="no compilation cache"):
        assert compile_cache.enable() is None
