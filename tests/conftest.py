"""Test-session settings: fast compilation for the many small programs the tests build.

LLVM optimisation level 0 roughly halves XLA compile time on the CPU at a small
run-time cost (without LLVM's expensive passes, another ~13 % on the slowest tests), and a persistent compilation cache lets identical programs built
by different tests (and by the CLI subprocesses) compile once.
"""

import os
import tempfile

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true").strip()
_CACHE = os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "hireps-jax-test-cache")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import hireps_jax  # noqa: E402,F401  (adds the CPU XLA flags before jax loads)
