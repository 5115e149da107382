"""Baselines: the context-free black-box ones of §2.9.2 (CMA-ES, NES (xNES, SNES), PI^BB)
and Bayesian Policy Gradient (§4.6.1) exported here, and the tabular ones of §3.5.2 in their own modules: `qlearning` (Q-learning,
SMDP Q-learning over options) and `subgoals` (Q-Cut, L-Cut, their learning curves)."""

from hireps_jax.baselines.bpg import BPG
from hireps_jax.baselines.evosax_learners import EvosaxLearner
from hireps_jax.baselines.pibb import PIBB

__all__ = ["BPG", "EvosaxLearner", "PIBB"]
