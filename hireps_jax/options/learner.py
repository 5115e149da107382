"""Reinforcement learning with options (§3.3.2, Table 3.1): EM on the agent's own
rollouts with every M-step weight multiplied by a probabilistic-RL weight w_t.

Each iteration M rollouts of at most T decisions are sampled with the option policy
(the active option is carried from step to step: `OptionModel.decide`). The RL weights
are those of the infinite-horizon REPS dual A.29 on the (s_t, a_t) samples, with value
features φ (5th-order Fourier in the thesis) and the sample-based transition model of
§2.8.3 (`InfiniteHiREPS.successor_features`): w_t ∝ exp((r_t + E[V(s')] - V(s_t)) / η)
within the KL bound ε. The option structure is left to EM, so the dual has a single
"option" and no entropy term. The weights are rescaled to mean 1 over the valid steps
(the MAP M-step's priors then weigh as many pseudo-samples as there are steps), and
`em_iterations` Baum-Welch steps (`em.run` with `sample_weights`) start from the
current parameters.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax import dual
from hireps_jax import features as F
from hireps_jax.options import em
from hireps_jax.options.model import OptionModel, OptionParams, Prior


class OptionTransitions(NamedTuple):
    """M rollouts of at most T decisions; `mask` marks the steps before the reset."""

    states: jax.Array  # (M, T, ds)
    actions: jax.Array  # (M, T, da)
    options: jax.Array  # (M, T) int32, the sampled o_t
    terminations: jax.Array  # (M, T) bool, the sampled b_t
    rewards: jax.Array  # (M, T)
    next_states: jax.Array  # (M, T, ds)
    mask: jax.Array  # (M, T) bool
    initial_states: jax.Array  # (M, ds)


class OptionLearnerState(NamedTuple):
    params: OptionParams
    iteration: jax.Array


@dataclasses.dataclass(frozen=True)
class OptionREPS:
    """Options learned by weighted EM with REPS weights (Table 3.1).

    model: the option model (activation, terminations, sub-policies and their features).
    value_features: φ(s) of the value function V(s) = θᵀφ(s).
    rollouts, max_steps: M rollouts of at most T decisions per iteration.
    reset_probability: ρ of the reset kernel (eq. 2.22), also the per-step chance
      that a rollout ends.
    em_iterations: Baum-Welch steps per policy update.
    fit_executed: EM fits the sub-policies to the executed actions (clipped to the task's
      box by the runner) instead of the sampled ones. Sampled (default, as every engine
      setting): a mean may drift past the box, where all its clipped samples act alike.
    Traced hyperparameters: epsilon (KL bound), init_std (initial action std),
    init_mean_std (std of the initial option means).
    """

    model: OptionModel
    value_features: F.Concat
    rollouts: int
    max_steps: int
    reset_probability: float = 0.02
    em_iterations: int = 5
    fit_executed: bool = False
    prior: Prior = Prior()
    value_l2: float = 1e-3
    solver: str = "newton"
    solver_maxiter: int = 200

    def __post_init__(self):
        if self.model.policy.discrete:
            raise ValueError("OptionREPS needs continuous sub-policies (LinearGaussian)")
        if not 0.0 < self.reset_probability <= 1.0:
            raise ValueError(f"reset_probability must be in (0, 1], got {self.reset_probability}")
        if self.em_iterations < 1:
            raise ValueError(f"em_iterations must be >= 1, got {self.em_iterations}")

    @property
    def state_dim(self) -> int:
        return self.model.state_dim

    @property
    def action_dim(self) -> int:
        return self.model.policy.action_dim

    @property
    def n_options(self) -> int:
        return self.model.n_options

    def hyperparameters(self) -> dict[str, float]:
        return {"epsilon": 1.0, "init_std": 1.0, "init_mean_std": 1.0}

    def init(self, key, hp) -> OptionLearnerState:
        """Uniform activation, terminations 0.1, option means ~ N(0, init_mean_std²),
        zero gains, Σ = init_std² I."""
        params = self.model.init(key, scale=1.0)
        policy = params.policy
        da = self.action_dim
        policy = policy._replace(
            mean=policy.mean * hp["init_mean_std"],
            cov=jnp.broadcast_to(hp["init_std"] ** 2 * jnp.eye(da), policy.cov.shape),
        )
        return OptionLearnerState(params._replace(policy=policy), jnp.zeros((), jnp.int32))

    def decide(self, key, state: OptionLearnerState, states, o_prev, first, greedy: bool = False):
        """(o, b, a) for a batch of states (n, ds) after options o_prev (n,)."""
        keys = jax.random.split(key, states.shape[0])
        one = lambda k, s, o: self.model.decide(k, state.params, s, o, first, greedy)  # noqa: E731
        return jax.vmap(one)(keys, states, o_prev)

    def weights(self, tr: OptionTransitions, hp):
        """REPS weights (A.29) of the valid steps, (M, T) with mean 1 over them, and the
        dual solution."""
        ds = self.state_dim
        phi_of = jax.vmap(self.value_features)
        phi0 = jnp.mean(phi_of(tr.initial_states), axis=0)
        rho = self.reset_probability
        mask = tr.mask.reshape(-1)
        problem = dual.DualProblem(
            rewards=tr.rewards.reshape(-1),
            log_resp=jnp.zeros((mask.shape[0], 1)),
            valid=mask[:, None],
            phi=phi_of(tr.states.reshape(-1, ds)),
            mask=mask,
            epsilon=jnp.asarray(hp["epsilon"], jnp.float32),
            kappa=jnp.asarray(jnp.inf, jnp.float32),
            phi_next=(1.0 - rho) * phi_of(tr.next_states.reshape(-1, ds)) + rho * phi0,
        )
        sol = dual.solve(problem, self.solver, self.solver_maxiter, entropy=False, l2=self.value_l2)
        w = jnp.where(mask, jnp.exp(sol.log_weights[:, 0]), 0.0) * jnp.sum(mask)
        return w.reshape(tr.mask.shape), sol

    def tell(self, state: OptionLearnerState, tr: OptionTransitions, hp):
        w, sol = self.weights(tr, hp)
        fit = em.run(self.model, state.params, tr.states, tr.actions, tr.mask,
                     self.em_iterations, self.prior, sample_weights=w)
        used = jnp.sum(jax.nn.one_hot(tr.options, self.n_options) * tr.mask[..., None], axis=(0, 1))
        info = {
            "eta": sol.eta,
            "kl": sol.kl,
            "dual": sol.value,
            "converged": sol.converged,
            "solver_iterations": sol.iterations,
            "log_likelihood": fit.log_likelihood[-1] / jnp.maximum(jnp.sum(tr.mask), 1),
            "option_share": used / jnp.maximum(jnp.sum(tr.mask), 1),
            "termination_rate": jnp.sum(tr.terminations & tr.mask) / jnp.maximum(jnp.sum(tr.mask), 1),
            "samples": jnp.sum(tr.mask),
        }
        return OptionLearnerState(fit.params, state.iteration + 1), info
