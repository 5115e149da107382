"""XLA flags the CPU backend needs; imported before jax by the package.

Deep kinematic chains (MJX, DMP rollouts of multi-link arms) compile to very slow
code with the CPU fusion emitters, and the concurrency-optimised scheduler hung
contact models at batch >= 256 (jax 0.10.2). A user's own XLA_FLAGS win.
"""

import os

_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_enable_concurrency_optimized_scheduler=false",
)


def configure() -> None:
    current = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in _FLAGS if f.split("=")[0] not in current]
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([current, *missing]).strip()
