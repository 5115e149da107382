"""Infinite-horizon HiREPS (§2.7, Table 2.3).

A stationary hierarchical policy π(a|s) = Σ_o π(o|s) π(a|s,o) and value
function V(s) = θᵀφ(s). Rollouts end at a random reset (probability ρ per
decision, the reset kernel of eq. 2.22) and come as fixed-length arrays with a
mask. With the sample-based transition model of §2.8.3 the expected successor
value of sample i is

    E[V(s')|s_i, a_i] = θᵀ[(1 - ρ) φ(s'_i) + ρ φ̂_0],    φ̂_0 = mean φ(s_1) of the rollouts,

(eq. 2.25), and the dual is A.29: `dual.solve` with `phi_next`. Everything
after the weights (responsibilities, fits, pruning) is episodic `HiREPS`
(`core`) on the buffered (s, a) samples.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax.hireps import HiREPS, HiREPSState, _diagnostics, _insert


class Transitions(NamedTuple):
    """M rollouts of at most T decisions; `mask` marks the steps before the reset."""

    states: jax.Array  # (M, T, ds)
    actions: jax.Array  # (M, T, da)
    options: jax.Array  # (M, T) int32
    rewards: jax.Array  # (M, T)
    next_states: jax.Array  # (M, T, ds)
    mask: jax.Array  # (M, T) bool
    initial_states: jax.Array  # (M, ds): s_1 of each rollout, samples of μ0


class InfiniteState(NamedTuple):
    core: HiREPSState  # ring buffer of reuse × M × T samples
    phi_next: jax.Array  # (B, dv): (1 - ρ) φ(s') + ρ φ̂_0 per buffered sample


@dataclasses.dataclass(frozen=True)
class InfiniteHiREPS:
    """Infinite-horizon HiREPS (Table 2.3).

    core: episodic HiREPS settings with context_dim = the state dimension and
      samples_per_iteration = rollouts × max_steps (the fixed array size).
    reset_probability: ρ, the per-decision reset probability of eq. 2.22.
    rollouts: M rollouts per iteration.
    Traced hyperparameters: those of `core`.
    """

    core: HiREPS
    rollouts: int
    reset_probability: float = 0.02

    def __post_init__(self):
        if not 0.0 < self.reset_probability <= 1.0:
            raise ValueError("InfiniteHiREPS: reset_probability must be in (0, 1]")
        if self.rollouts < 1 or self.core.samples_per_iteration % self.rollouts:
            raise ValueError(
                f"InfiniteHiREPS: core.samples_per_iteration = {self.core.samples_per_iteration} "
                f"must be rollouts ({self.rollouts}) × max_steps"
            )
        if self.core.min_samples_per_option:
            raise ValueError(
                "InfiniteHiREPS: min_samples_per_option must be 0 (options are drawn per "
                "decision by the gating)"
            )

    @property
    def max_steps(self) -> int:
        return self.core.samples_per_iteration // self.rollouts

    @property
    def state_dim(self) -> int:
        return self.core.context_dim

    @property
    def action_dim(self) -> int:
        return self.core.action_dim

    def hyperparameters(self) -> dict[str, float]:
        return self.core.hyperparameters()

    def init(self, key, hp) -> InfiniteState:
        dv = self.core.value_features.size(self.state_dim)
        return InfiniteState(self.core.init(key, hp), jnp.zeros((self.core.buffer_size, dv)))

    def act(self, key, state: InfiniteState, states, hp):
        """(a, o) ~ π(·|s) for states (n, ds)."""
        return self.core.ask(key, state.core, states, hp)

    def mean_action(self, state: InfiniteState, states):
        return self.core.mean_action(state.core, states)

    def successor_features(self, tr: Transitions):
        """(1 - ρ) φ(s') + ρ φ̂_0 for every step, (M T, dv)."""
        phi = jax.vmap(self.core.value_features)
        phi0 = jnp.mean(phi(tr.initial_states), axis=0)
        ds = self.state_dim
        rho = self.reset_probability
        return (1.0 - rho) * phi(tr.next_states.reshape(-1, ds)) + rho * phi0

    def tell(self, state: InfiniteState, tr: Transitions, hp):
        ds, da = self.state_dim, self.action_dim
        mask = tr.mask.reshape(-1)
        options = tr.options.reshape(-1)
        rewards = tr.rewards.reshape(-1)
        cs = state.core
        buffer, cursor = _insert(
            cs.buffer, cs.cursor, tr.states.reshape(-1, ds), tr.actions.reshape(-1, da),
            rewards, options, mask,
        )
        n, b = mask.shape[0], buffer.valid.shape[0]
        idx = (cs.cursor + jnp.arange(n)) % b
        phi_next = state.phi_next.at[idx].set(self.successor_features(tr))
        policy, sol = self.core.update(cs.policy, buffer, hp, phi_next)
        o = self.core.n_options
        info = _diagnostics(sol, policy, jnp.where(mask, options, o), rewards, o)
        info["samples"] = jnp.sum(mask)
        new = HiREPSState(policy, buffer, cursor, cs.iteration + 1)
        return InfiniteState(new, phi_next), info
