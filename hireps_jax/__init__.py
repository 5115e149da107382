"""hireps-jax: hierarchical relative entropy policy search in JAX."""

from hireps_jax import _xla

_xla.configure()

from hireps_jax.task import EpisodicTask  # noqa: E402

__all__ = ["EpisodicTask"]
__version__ = "0.1.0"
