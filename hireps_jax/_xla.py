"""XLA flags the CPU backend needs; imported before jax by the package.

Deep kinematic chains (MJX, DMP rollouts of multi-link arms) compile to very slow
code with the CPU fusion emitters, and the concurrency-optimised scheduler hung
contact models at batch >= 256 (jax 0.10.2). A user's own XLA_FLAGS win.
The flags are set per jaxlib release series (`FLAGS`): jaxlib rejects unknown
flags at start-up, so a release series gets only flags checked to exist in it,
and none for other releases; HIREPS_XLA_FLAGS=0 turns them off.

YNNPACK library fusions (`YNN_OFF` turns them off; the flag exists in jaxlib
0.10.2) stay at XLA's default: `scripts/bench_episodic.py --xla-ab` (2-core CPU,
jaxlib 0.10.2, 100 seeds, throughput off/on) found no setting that wins
throughout. REPS (O = 1): 2.4-2.5x faster off at N = 50, D = 10 with all seeds in
one block, but 0.72-0.74x at N = 10 (D = 10 and 50), 1.05x at N = 50, D = 50, and
0.92-1.30x at the CPU's default block of 1. HiREPS (O = 20, N = 50): 0.75x
(D = 10) and 2.3x (D = 50) at block 1, 0.57x and 1.18x in one block.

OpenBLAS runs single-threaded (`BLAS_THREADS`, unless the user set OPENBLAS_NUM_THREADS):
jaxlib's LAPACK kernels (Cholesky, triangular solves of the GP reward model and the
duals) call scipy's OpenBLAS from XLA's own thread pool, which already spreads a batch
over the cores, and OpenBLAS's worker threads busy-wait between calls. On a loaded
machine (2 cores, 6 other busy processes) that spinning took the run phase of a 4-iteration
five-link ARL run (EPD and PI, 2 seeds) from 1 s to over 138 s per group; with one
thread it takes 4-5 s, about the machine's share, with bit-identical numbers. The
variable must be set before numpy or scipy is first imported.
"""

import os
from importlib import metadata

BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1"}
YNN_OFF = "--xla_cpu_experimental_ynn_fusion_type="  # no YNNPACK library fusions

FLAGS = {  # jaxlib release prefix -> flags
    "0.10.": (
        "--xla_cpu_use_fusion_emitters=false",
        "--xla_cpu_enable_concurrency_optimized_scheduler=false",
    ),
}


def flags(version: str | None = None) -> tuple[str, ...]:
    """The flags for jaxlib `version` (default: the installed one)."""
    if version is None:
        try:
            version = metadata.version("jaxlib")
        except metadata.PackageNotFoundError:
            return ()
    return next((f for prefix, f in FLAGS.items() if version.startswith(prefix)), ())


def configure(version: str | None = None) -> None:
    for name, value in BLAS_THREADS.items():
        os.environ.setdefault(name, value)
    if os.environ.get("HIREPS_XLA_FLAGS", "1") == "0":
        return
    current = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in flags(version) if f.split("=")[0] not in current]
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([current, *missing]).strip()
