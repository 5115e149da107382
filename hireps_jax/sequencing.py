"""Time-indexed HiREPS for skill sequencing (§2.6, Table 2.2).

K decision stages, one hierarchical policy π_k(a|s) = Σ_o π_k(o|s) π_k(a|s,o)
per stage (eq. 2.18), or sub-policies shared by all stages with a
stage-dependent gating (`shared_options`, the variant after eq. 2.18). One
`tell` is one iteration of Table 2.2 after the rollouts:
  1. the episodes (s_{1:K+1}, a_{1:K}, o_{1:K}, r_{1:K}, r_{K+1}) enter a ring
     buffer of the last `reuse` iterations;
  2. responsibilities p̃_k(o|s_k, a_k) under each stage's old policy;
  3. the joint dual A.26 over all stages (`dual_stages`), with the final reward
     r_{K+1}(s_{K+1}) as stage K+1 (`final_stage`) or added to r_K;
  4. weighted ML fits per stage (pooled over stages for shared sub-policies);
  5. pruning per stage.
The per-stage pieces are those of episodic `HiREPS` (`core`), vmapped over the
stage axis.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax import dual, dual_stages
from hireps_jax.hireps import Buffer, HiREPS, solver_info
from hireps_jax.policies import PolicyParams


class Episodes(NamedTuple):
    """One batch of K-stage episodes; leading axis N (episodes)."""

    states: jax.Array  # (N, K+1, ds): s_1 .. s_{K+1}
    actions: jax.Array  # (N, K, da)
    options: jax.Array  # (N, K) int32
    rewards: jax.Array  # (N, K): r_k(s_k, a_k)
    final_rewards: jax.Array  # (N,): r_{K+1}(s_{K+1})


class SequencingState(NamedTuple):
    policy: PolicyParams  # every field with a leading stage axis (K,)
    buffer: Episodes  # (B, ...) ring buffer
    valid: jax.Array  # (B,) bool
    cursor: jax.Array
    iteration: jax.Array


def _stage(tree, k):
    return jax.tree.map(lambda x: x[k], tree)


@dataclasses.dataclass(frozen=True)
class SequencingHiREPS:
    """Time-indexed HiREPS (Table 2.2).

    core: the per-stage settings (action_dim, context_dim = state dim, options,
      samples_per_iteration = episodes per iteration, reuse, entropy,
      assignment, features, pruning, covariance safeguards, solver, value_l2:
      1e-3 is a good default here, see `dual_stages.solve`).
    n_stages: K.
    shared_options: one set of sub-policies for all stages, gating per stage.
    final_stage: r_{K+1}(s_{K+1}) as its own stage with a KL bound and value
      function V_{K+1} (A.26); if False it is added to r_K and V_{K+1} ≡ 0.
    Traced hyperparameters: those of `core` (epsilon, kappa, init_std,
    init_mean_std), shared by all stages.
    """

    core: HiREPS
    n_stages: int
    shared_options: bool = False
    final_stage: bool = True

    def __post_init__(self):
        if self.n_stages < 1:
            raise ValueError("SequencingHiREPS: n_stages must be >= 1")

    @property
    def action_dim(self) -> int:
        return self.core.action_dim

    @property
    def state_dim(self) -> int:
        return self.core.context_dim

    @property
    def samples_per_iteration(self) -> int:
        return self.core.samples_per_iteration

    def hyperparameters(self) -> dict[str, float]:
        return self.core.hyperparameters()

    def init(self, key, hp) -> SequencingState:
        k = self.n_stages
        keys = jax.random.split(key, k)
        if self.shared_options:
            keys = jnp.broadcast_to(keys[0], keys.shape)
        policy = jax.vmap(lambda kk: self.core.init(kk, hp).policy)(keys)
        b, ds, da = self.core.buffer_size, self.state_dim, self.action_dim
        buffer = Episodes(
            states=jnp.zeros((b, k + 1, ds)),
            actions=jnp.zeros((b, k, da)),
            options=jnp.zeros((b, k), jnp.int32),
            rewards=jnp.zeros((b, k)),
            final_rewards=jnp.zeros((b,)),
        )
        return SequencingState(policy, buffer, jnp.zeros((b,), bool), jnp.int32(0), jnp.int32(0))

    def act(self, key, state: SequencingState, stage, states, hp):
        """(o, a) ~ π_k for the states (N, ds) at stage k (traced int)."""
        # the core's sampling (with its minimum samples per option) reads only .policy
        return self.core.ask(key, state._replace(policy=_stage(state.policy, stage)), states, hp)

    def mean_action(self, state: SequencingState, stage, states):
        return self.core.policy.mean_action(_stage(state.policy, stage), states)

    def tell(self, state: SequencingState, episodes: Episodes, hp):
        n, b = episodes.rewards.shape[0], state.valid.shape[0]
        idx = (state.cursor + jnp.arange(n)) % b
        buffer = jax.tree.map(lambda buf, new: buf.at[idx].set(new), state.buffer, episodes)
        valid = state.valid.at[idx].set(True)
        cursor = (state.cursor + n) % b
        policy, sol = self._update(state.policy, buffer, valid, hp)
        info = self._diagnostics(sol, policy, episodes)
        return SequencingState(policy, buffer, valid, cursor, state.iteration + 1), info

    def _stage_buffers(self, buffer: Episodes, valid) -> Buffer:
        """The stages as episodic buffers with a leading stage axis."""
        k = self.n_stages
        return Buffer(
            contexts=jnp.moveaxis(buffer.states[:, :k], 1, 0),
            actions=jnp.moveaxis(buffer.actions, 1, 0),
            rewards=jnp.moveaxis(buffer.rewards, 1, 0),
            options=jnp.moveaxis(buffer.options, 1, 0),
            valid=jnp.broadcast_to(valid, (k, valid.shape[0])),
        )

    def _update(self, old: PolicyParams, buffer: Episodes, valid, hp):
        core, k = self.core, self.n_stages
        stages = self._stage_buffers(buffer, valid)
        log_resp, resp_valid = jax.vmap(core._responsibilities)(old, stages)
        kappa = jax.vmap(core._kappa, (None, 0, 0, 0))(hp["kappa"], log_resp, resp_valid, stages.valid)
        phi_all = jax.vmap(jax.vmap(core.value_features))(buffer.states)  # (B, K+1, dv)
        phi_all = jnp.moveaxis(phi_all, 1, 0)  # (K+1, B, dv)
        rewards = stages.rewards
        phi_next = phi_all[1:]
        eps = jnp.full((k,), hp["epsilon"], jnp.float32)
        problem = dual.DualProblem(
            rewards=rewards, log_resp=log_resp, valid=resp_valid, phi=phi_all[:k],
            mask=stages.valid, epsilon=eps, kappa=kappa, phi_next=phi_next,
        )
        if self.final_stage:
            o = core.n_options
            one = jnp.zeros((1, valid.shape[0], o), bool).at[:, :, 0].set(valid)
            last = dual.DualProblem(
                rewards=buffer.final_rewards[None], log_resp=jnp.zeros_like(log_resp[:1]),
                valid=one, phi=phi_all[k:], mask=valid[None], epsilon=eps[:1],
                kappa=jnp.full((1,), jnp.inf, jnp.float32), phi_next=jnp.zeros_like(phi_all[k:]),
            )
            problem = jax.tree.map(lambda a, c: jnp.concatenate([a, c]), problem, last)
        else:
            problem = problem._replace(
                rewards=rewards.at[k - 1].add(buffer.final_rewards),
                phi_next=phi_next.at[k - 1].set(0.0),
            )
        n_valid = jnp.maximum(jnp.sum(valid), 1)
        phi_init = jnp.sum(phi_all[0] * valid[:, None], axis=0) / n_valid
        sol = dual_stages.solve(
            dual_stages.StagedProblem(problem, phi_init), core.solver, core.solver_maxiter,
            core.solver_tol, core.entropy != "off", core.value_l2,
        )
        weights = jnp.where(resp_valid, jnp.exp(sol.log_weights[:k]), 0.0)  # (K, B, O)
        new = self._fit(old, stages, weights)
        new = jax.vmap(core.prune)(new, stages)
        return new, sol

    def _fit(self, old: PolicyParams, stages: Buffer, weights):
        core, k = self.core, self.n_stages
        if self.shared_options:
            flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731  (K, B, ...) -> (K B, ...)
            shared = core.fit_subpolicies(
                _stage(old, 0), flat(stages.contexts), flat(stages.actions), flat(weights) / k
            )
            sub = jax.tree.map(lambda x: jnp.broadcast_to(x, (k,) + x.shape), shared)
            fitted = old._replace(mean=sub.mean, gain=sub.gain, cov=sub.cov)
        else:
            fitted = jax.vmap(core.fit_subpolicies)(old, stages.contexts, stages.actions, weights)
        return jax.vmap(core.fit_gating)(fitted, stages.contexts, weights)

    def _diagnostics(self, sol: dual.DualSolution, policy: PolicyParams, episodes: Episodes):
        return {
            **solver_info(sol, policy),  # stage axis (K'...) on eta, xi, kl, entropy, kappa_abs
            "stage_reward": jnp.mean(episodes.rewards, axis=0),
            "final_reward": jnp.mean(episodes.final_rewards),
        }
