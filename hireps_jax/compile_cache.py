"""The persistent compilation cache of the CLI, the scripts and the tests.

XLA compiles every program of a run (the iteration chunk of each group, the
initialisation, the evaluation) before the first iteration; for the chapter-4
tasks that is most of a short run. JAX's own persistent cache
(`jax_compilation_cache_dir`) stores each compiled executable under a key of the
program, its shapes, the backend, the XLA flags and the jax/jaxlib versions, so a
second run of a config with the same shapes (another ε, another seed count within
the same block width, a resumed run) loads its executables instead of compiling.
A loaded executable is the one that was compiled: the numbers are bit-identical
with and without the cache (tests/test_compile_cache.py).

Where: `$HIREPS_JAX_CACHE` if set (a folder, or `off` to disable), else
`$XDG_CACHE_HOME/hireps-jax/xla` (`~/.cache/hireps-jax/xla`). A user's own
`JAX_COMPILATION_CACHE_DIR` wins over both. A cache that cannot be created or
written is never an error: jax then warns and compiles as without one.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

ENV = "HIREPS_JAX_CACHE"
OFF = ("off", "0", "false", "no", "none")
MIN_COMPILE_S = 0.1  # programs that compile faster are not worth a file (JAX's default: 1 s)
MAX_BYTES = 2 * 2**30  # least recently used entries go beyond this


def directory() -> Path | None:
    """The cache folder this process uses, or None when disabled."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    value = os.environ.get(ENV, "").strip()
    if value.lower() in OFF:
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hireps-jax" / "xla"


def enable() -> Path | None:
    """Turn the cache on for this process (before its first compilation); returns
    its folder, or None when disabled by `$HIREPS_JAX_CACHE=off` or not creatable."""
    import jax

    path = directory()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        warnings.warn(f"no compilation cache ({err}); set {ENV} to a writable folder or to off", stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    if "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ:
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return path
