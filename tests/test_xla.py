"""`_xla.configure` adds the CPU flags only for the jaxlib series they exist in,
never overrides a user's setting, and leaves YNNPACK fusions at XLA's default."""

import os

import pytest

from hireps_jax import _xla


@pytest.fixture
def env(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv("HIREPS_XLA_FLAGS", raising=False)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    return monkeypatch


def test_flags_only_for_jaxlib_0_10(env):
    _xla.configure("0.10.2")
    set_flags = os.environ["XLA_FLAGS"].split()
    assert set_flags == list(_xla.FLAGS["0.10."])
    assert "--xla_cpu_use_fusion_emitters=false" in set_flags
    for version in ("0.9.2", "0.11.0", "1.10.0"):
        env.delenv("XLA_FLAGS", raising=False)
        _xla.configure(version)
        assert "XLA_FLAGS" not in os.environ, version


def test_ynn_fusions_left_on(env):
    # measured both ways (scripts/bench_episodic.py --xla-ab): no setting won throughout
    assert not any(f.startswith(_xla.YNN_OFF.split("=")[0]) for fs in _xla.FLAGS.values() for f in fs)


def test_user_setting_wins_and_opt_out(env):
    env.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    _xla.configure("0.10.2")
    flags = os.environ["XLA_FLAGS"].split()
    assert flags[0] == "--xla_cpu_use_fusion_emitters=true"
    assert "--xla_cpu_use_fusion_emitters=false" not in flags
    assert "--xla_cpu_enable_concurrency_optimized_scheduler=false" in flags
    env.delenv("XLA_FLAGS")
    env.setenv("HIREPS_XLA_FLAGS", "0")
    _xla.configure("0.10.2")
    assert "XLA_FLAGS" not in os.environ


def test_openblas_single_threaded_unless_the_user_says_otherwise(env):
    _xla.configure("0.10.2")
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
    env.setenv("OPENBLAS_NUM_THREADS", "2")
    _xla.configure("0.10.2")
    assert os.environ["OPENBLAS_NUM_THREADS"] == "2"


def test_the_package_and_the_cli_set_it_on_import():
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    code = "import {0}, os; print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    for module in ("hireps_jax", "hireps_jax.cli"):
        out = subprocess.run([sys.executable, "-c", code.format(module)], env=env, capture_output=True, text=True)
        assert out.returncode == 0 and out.stdout.strip() == "1", (module, out.stderr)
