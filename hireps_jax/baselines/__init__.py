"""Context-free black-box baselines of §2.9.2: CMA-ES, NES (xNES, SNES), PI^BB."""

from hireps_jax.baselines.evosax_learners import EvosaxLearner
from hireps_jax.baselines.pibb import PIBB

__all__ = ["EvosaxLearner", "PIBB"]
