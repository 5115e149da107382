"""XLA flags the CPU backend needs; imported before jax by the package.

Deep kinematic chains (MJX, DMP rollouts of multi-link arms) compile to very slow
code with the CPU fusion emitters, and the concurrency-optimised scheduler hung
contact models at batch >= 256 (jax 0.10.2). A user's own XLA_FLAGS win.
Both flags exist in the pinned jaxlib 0.10; newer jaxlib releases reject
unknown flags at start-up, so they are added only for jaxlib 0.10.x, and
HIREPS_XLA_FLAGS=0 turns them off.
"""

import os
from importlib import metadata

_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_enable_concurrency_optimized_scheduler=false",
)


def configure() -> None:
    if os.environ.get("HIREPS_XLA_FLAGS", "1") == "0" or not _jaxlib_0_10():
        return
    current = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in _FLAGS if f.split("=")[0] not in current]
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([current, *missing]).strip()


def _jaxlib_0_10() -> bool:
    try:
        return metadata.version("jaxlib").startswith("0.10.")
    except metadata.PackageNotFoundError:
        return False
