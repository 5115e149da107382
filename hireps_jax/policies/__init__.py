"""Hierarchical policy π(a|s) = Σ_o π(o|s) π(a|s,o) (eq. 2.9) and its parts."""

from hireps_jax.policies import gating, gaussian
from hireps_jax.policies.hierarchical import HierarchicalPolicy, PolicyParams

__all__ = ["HierarchicalPolicy", "PolicyParams", "gating", "gaussian"]
