"""hireps-jax: hierarchical relative entropy policy search in JAX."""

from hireps_jax import _xla

_xla.configure()

__all__ = ["EpisodicTask"]
__version__ = "0.1.0"


def __getattr__(name: str):
    """`from hireps_jax import EpisodicTask` imports jax only when it is asked for (the
    `hireps` command starts without it)."""
    if name == "EpisodicTask":
        from hireps_jax.task import EpisodicTask

        globals()[name] = EpisodicTask
        return EpisodicTask
    raise AttributeError(f"module 'hireps_jax' has no attribute {name!r}")
