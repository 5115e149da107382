"""Episodic HiREPS (Table 2.1) over an explicit state pytree; REPS is its O = 1,
entropy-off case.

One `tell` is one iteration of Table 2.1 after the rollouts:
  1. the new samples enter a fixed-size ring buffer of the last `reuse`
     iterations (§2.8.4); q(s, a) is the collection of buffered samples;
  2. E-step: responsibilities p̃(o|s,a) under the old policy, or hard one-hot
     assignments to the generating option (Fig 2.10b);
  3. minimise the dual A.15 (`hireps_jax.dual`), weights w_{i,o} of eq. 2.16;
  4. M-step: weighted ML fits of each sub-policy (column o of w) and of the
     gating (the whole weight matrix);
  5. prune options with p(o) = E_s[π(o|s)] < `prune_threshold`, keeping at
     least `min_options` (§2.8.1).
"""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax import dual
from hireps_jax import features as F
from hireps_jax.policies import HierarchicalPolicy, PolicyParams, gating, gaussian


class Buffer(NamedTuple):
    contexts: jax.Array  # (B, ds)
    actions: jax.Array  # (B, da)
    rewards: jax.Array  # (B,)
    options: jax.Array  # (B,) int32, the option that generated the sample
    valid: jax.Array  # (B,) bool


class HiREPSState(NamedTuple):
    policy: PolicyParams
    buffer: Buffer
    cursor: jax.Array  # next ring-buffer slot
    iteration: jax.Array


@dataclasses.dataclass(frozen=True)
class HiREPS:
    """Episodic HiREPS (Table 2.1) with the design choices of §2.8.

    Static structure (fixes shapes or code paths):
      action_dim, context_dim, n_options, samples_per_iteration (N).
      reuse: keep the samples of the last `reuse` iterations (§2.8.4).
      entropy: "relative" (hp `kappa` is κ of eq. 2.10, κ̃ = κ E_q[H(p̃)]),
        "absolute" (hp `kappa` is κ̃ of eq. 2.11) or "off" (κ = ∞, ξ ≡ 0).
      assignment: "soft" responsibilities or "hard" one-hot (Fig 2.10b).
      value_features: φ(s) for context matching (eq. 2.12-2.13); no constant.
      gating_features: φ_G(s) of the soft-max gating.
      policy_features: φ_P(s), the sub-policies' input (None: s itself).
      fixed_gating: keep the initial gating instead of refitting it.
      init_gating: initial gating parameters (O × gating dim, nested tuples),
        e.g. `policies.kmeans.box_gating` (Fig 2.17); None: uniform.
      prune_threshold, min_options: option pruning (§2.8.1).
      min_samples_per_option: each active option draws at least this many of
        the N samples of an iteration (§2.8.1).
      cov_prior, cov_floor: covariance safeguards of the sub-policy fit.
      init_mean: centre of the initial option means (length action_dim).
      solver, solver_maxiter, solver_tol: the dual minimiser.
      value_l2: ridge on the value parameters θ (`dual.solve`'s l2).
    Traced hyperparameters (`hp`, vmappable): epsilon, kappa, init_std
    (initial sub-policy std), init_mean_std (std of the initial means, Σ_μ).
    """

    action_dim: int
    context_dim: int = 0
    n_options: int = 1
    samples_per_iteration: int = 10
    reuse: int = 1
    entropy: Literal["relative", "absolute", "off"] = "relative"
    assignment: Literal["soft", "hard"] = "soft"
    value_features: F.Concat = F.Concat(())
    gating_features: F.Concat = F.Concat((F.Constant(),))
    policy_features: F.Concat | None = None
    fixed_gating: bool = False
    init_gating: tuple[tuple[float, ...], ...] | None = None
    prune_threshold: float = 1e-4
    min_options: int = 1
    min_samples_per_option: int = 0
    cov_prior: float = 1.0
    cov_floor: float = 1e-8
    gating_l2: float = 1e-4
    gating_iters: int = 30
    init_mean: tuple[float, ...] | None = None
    solver: str = "newton"
    solver_maxiter: int = 200
    solver_tol: float = 1e-5
    value_l2: float = 0.0

    def __post_init__(self):
        checks = [
            (self.action_dim >= 1, "action_dim must be >= 1"),
            (self.context_dim >= 0, "context_dim must be >= 0"),
            (self.n_options >= 1, "n_options must be >= 1"),
            (self.samples_per_iteration >= 1, "samples_per_iteration must be >= 1"),
            (self.reuse >= 1, "reuse must be >= 1"),
            (1 <= self.min_options <= self.n_options, "min_options must be in [1, n_options]"),
            (self.entropy in ("relative", "absolute", "off"), "entropy must be relative|absolute|off"),
            (self.assignment in ("soft", "hard"), "assignment must be soft|hard"),
            (self.solver in dual.SOLVERS, f"solver must be one of {sorted(dual.SOLVERS)}"),
            (
                self.min_samples_per_option * self.n_options <= self.samples_per_iteration,
                f"min_samples_per_option * n_options = "
                f"{self.min_samples_per_option * self.n_options} exceeds "
                f"samples_per_iteration = {self.samples_per_iteration}",
            ),
            (
                self.init_gating is None
                or (len(self.init_gating), len(self.init_gating[0]))
                == (self.n_options, self.policy.gating_dim),
                f"init_gating must be n_options × gating dim = {self.n_options} × "
                f"{self.policy.gating_dim}",
            ),
            (
                self.init_mean is None or len(self.init_mean) == self.action_dim,
                f"init_mean must have action_dim = {self.action_dim} entries",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"HiREPS: {message}")
        if F.Constant() in self.value_features.parts:
            raise ValueError(
                "HiREPS: value_features must not contain a constant feature; the "
                "normalisation constraint already plays its role (A.7)"
            )

    @property
    def policy(self) -> HierarchicalPolicy:
        return HierarchicalPolicy(
            self.n_options, self.action_dim, self.context_dim, self.gating_features,
            self.policy_features,
        )

    @property
    def buffer_size(self) -> int:
        return self.reuse * self.samples_per_iteration

    def hyperparameters(self) -> dict[str, float]:
        return {"epsilon": 1.0, "kappa": 0.9, "init_std": 1.0, "init_mean_std": 0.0}

    def init(self, key, hp) -> HiREPSState:
        mean = self.init_mean if self.init_mean is not None else (0.0,) * self.action_dim
        policy = self.policy.init(key, mean, hp["init_mean_std"], hp["init_std"])
        if self.init_gating is not None:
            policy = policy._replace(gating=jnp.asarray(self.init_gating, jnp.float32))
        b, ds, da = self.buffer_size, self.context_dim, self.action_dim
        buffer = Buffer(
            contexts=jnp.zeros((b, ds)),
            actions=jnp.zeros((b, da)),
            rewards=jnp.zeros((b,)),
            options=jnp.zeros((b,), jnp.int32),
            valid=jnp.zeros((b,), bool),
        )
        return HiREPSState(policy, buffer, jnp.int32(0), jnp.int32(0))

    def ask(self, key, state: HiREPSState, contexts, hp):
        del hp
        n = contexts.shape[0]
        forced = None
        if self.min_samples_per_option > 0:
            slot = jnp.arange(n)
            forced = jnp.where(
                slot < self.min_samples_per_option * self.n_options,
                slot // self.min_samples_per_option,
                -1,
            )
        return self.policy.sample(key, state.policy, contexts, forced)

    def mean_action(self, state: HiREPSState, contexts):
        return self.policy.mean_action(state.policy, contexts)

    def tell(self, state: HiREPSState, contexts, actions, options, rewards, hp):
        """One iteration of Table 2.1 on the new samples. Called eagerly (concrete
        `rewards`), non-finite rewards raise ValueError; traced (jit, vmap, scan, as in
        the runner, which raises TaskError itself) the check is left to the caller."""
        _check_rewards(rewards)
        buffer, cursor = self.buffered(state, contexts, actions, options, rewards)
        new, sol = self.update(state.policy, buffer, hp)
        info = _diagnostics(sol, new, options, rewards, self.n_options)
        return HiREPSState(new, buffer, cursor, state.iteration + 1), info

    def buffered(self, state: HiREPSState, contexts, actions, options, rewards):
        """(buffer, cursor) after the new samples are stored: what `tell` updates on."""
        return _insert(state.buffer, state.cursor, contexts, actions, rewards, options)

    def update(self, old: PolicyParams, buffer: Buffer, hp, phi_next=None):
        """Steps 2-5 on the buffered samples: responsibilities, dual (A.15, or A.29
        with successor features `phi_next`), weighted ML fits, pruning.
        Returns (new policy, dual solution)."""
        weights, sol = self.weights(old, buffer, hp, phi_next)
        new = self.fit(old, buffer, weights)
        return self.prune(new, buffer), sol

    def weights(self, old: PolicyParams, buffer: Buffer, hp, phi_next=None):
        """Steps 2-3: the sample weights p(i, o) of eq. 2.16 (N, O), summing to one over
        the valid (i, o), and the dual solution: what the M-step fits, and what Expected
        Policy Divergence compares (`hireps_jax.arl.epd`, eq. 4.6)."""
        dv = self.value_features.size(self.context_dim)
        if self.samples_per_iteration <= dv + 1:
            # Σ_i w_i = 1 and Σ_i w_i φ_i = φ̂ (A.7, eq. 2.12-2.13) are dv + 1 equations:
            # N ≤ dv + 1 samples leave only w_i = 1/N; θ interpolates R, g has no finite minimiser
            raise ValueError(
                f"HiREPS: samples_per_iteration = {self.samples_per_iteration} is at most "
                f"1 + the {dv} value features (value_features on context_dim = "
                f"{self.context_dim}): the context-matching constraint then fixes every "
                "sample's weight to 1/N, and the dual's fallback would drop it and the "
                f"entropy bound. Use samples_per_iteration >= {dv + 2} or fewer value features."
            )
        problem = self.dual_problem(old, buffer, hp, phi_next)
        sol = dual.solve(
            problem, self.solver, self.solver_maxiter, self.solver_tol, self.entropy != "off",
            self.value_l2,
        )
        return jnp.where(problem.valid, jnp.exp(sol.log_weights), 0.0), sol

    def dual_problem(self, old: PolicyParams, buffer: Buffer, hp, phi_next=None) -> dual.DualProblem:
        """The dual instance of step 3 (A.15, or A.29 with `phi_next`): the E-step's
        responsibilities, the absolute entropy bound κ̃ and the value features."""
        log_resp, valid = self._responsibilities(old, buffer)
        return dual.DualProblem(
            rewards=buffer.rewards,
            log_resp=log_resp,
            valid=valid,
            phi=jax.vmap(self.value_features)(buffer.contexts),
            mask=buffer.valid,
            epsilon=jnp.asarray(hp["epsilon"], jnp.float32),
            kappa=self._kappa(hp["kappa"], log_resp, valid, buffer.valid),
            phi_next=phi_next,
        )

    def _responsibilities(self, policy: PolicyParams, buffer: Buffer):
        if self.n_options == 1:  # a single option is responsible for every sample
            log_resp = jnp.zeros((buffer.valid.shape[0], 1))
        elif self.assignment == "hard":
            onehot = jax.nn.one_hot(buffer.options, self.n_options, dtype=bool)
            log_resp = jnp.where(onehot, 0.0, -jnp.inf)
        else:
            log_resp = self.policy.log_responsibilities(policy, buffer.contexts, buffer.actions)
        valid = buffer.valid[:, None] & policy.active[None, :] & jnp.isfinite(log_resp)
        return jnp.where(valid, log_resp, 0.0), valid

    def _kappa(self, kappa, log_resp, valid, mask):
        """Absolute entropy bound κ̃; +inf when the bound is off."""
        kappa = jnp.asarray(kappa, jnp.float32)
        if self.entropy == "off":
            return jnp.float32(jnp.inf)
        if self.entropy == "absolute":
            return kappa
        # relative: κ̃ = κ E_q[H(q(o|s,a))] (eq. 2.10), E_q the buffer average
        ent = -jnp.sum(jnp.where(valid, jnp.exp(log_resp) * log_resp, 0.0), axis=1)
        mean_ent = jnp.sum(ent * mask) / jnp.maximum(jnp.sum(mask), 1)
        return jnp.where(jnp.isfinite(kappa), kappa * mean_ent, jnp.inf)

    def fit(self, old: PolicyParams, buffer: Buffer, weights):
        """M-step: sub-policies from the columns of w, gating from all of w."""
        policy = self.fit_subpolicies(old, buffer.contexts, buffer.actions, weights)
        return self.fit_gating(policy, buffer.contexts, weights)

    def fit_subpolicies(self, old: PolicyParams, contexts, actions, weights):
        mean, gain, cov = jax.vmap(
            gaussian.weighted_fit, in_axes=(None, None, 1, (0, 0, 0), None, None)
        )(self.policy.policy_inputs(contexts), actions, weights, (old.mean, old.gain, old.cov),
          self.cov_prior, self.cov_floor)
        return old._replace(mean=mean, gain=gain, cov=cov)

    def fit_gating(self, old: PolicyParams, contexts, weights):
        if self.fixed_gating:
            return old
        beta = gating.weighted_fit(
            old.gating, self.policy.gating_phi(contexts), weights, old.active, self.gating_l2,
            self.gating_iters, constant_only=self.policy.constant_gating,
        )
        return old._replace(gating=beta)

    def prune(self, policy: PolicyParams, buffer: Buffer):
        """Deactivate options with prior p(o) = E_s[π(o|s)] below the threshold."""
        if self.n_options == 1:
            return policy
        log_g = self.policy.log_gating(policy, buffer.contexts)
        prior = jnp.sum(jnp.exp(log_g) * buffer.valid[:, None], axis=0) / jnp.maximum(
            jnp.sum(buffer.valid), 1
        )
        prior = jnp.where(policy.active, prior, -1.0)
        rank = jnp.argsort(jnp.argsort(-prior))  # 0 = most probable option
        keep = (prior >= self.prune_threshold) | (rank < self.min_options)
        return policy._replace(active=policy.active & keep)


def _check_rewards(rewards):
    """Raise on non-finite entries of concrete rewards (N,); traced rewards pass."""
    if isinstance(rewards, jax.core.Tracer):
        return
    r = np.asarray(rewards)
    bad = np.flatnonzero(~np.isfinite(r))
    if bad.size:
        raise ValueError(
            f"HiREPS.tell: rewards has {bad.size} non-finite entries, at sample indices "
            f"{bad[:10].tolist()}{' ...' if bad.size > 10 else ''} (values "
            f"{r[bad[:10]].tolist()}); the update would turn the policy into NaN. Fix the "
            "task's reward for these samples, or leave them out of contexts, actions, "
            "options and rewards."
        )


def _insert(buffer: Buffer, cursor, contexts, actions, rewards, options, valid=None):
    """Write one iteration's samples at the ring cursor; `valid` (N,) masks padding."""
    n = rewards.shape[0]
    idx = (cursor + jnp.arange(n)) % buffer.rewards.shape[0]
    new = Buffer(
        buffer.contexts.at[idx].set(contexts),
        buffer.actions.at[idx].set(actions),
        buffer.rewards.at[idx].set(rewards),
        buffer.options.at[idx].set(options.astype(jnp.int32)),
        buffer.valid.at[idx].set(True if valid is None else valid),
    )
    return new, (cursor + n) % buffer.rewards.shape[0]


def solver_info(sol: dual.DualSolution, policy: PolicyParams) -> dict:
    """The dual's and the policy's diagnostics of one update (any leading stage axis)."""
    return {
        "dual": sol.value,
        "eta": sol.eta,
        "xi": sol.xi,
        "kl": sol.kl,
        "entropy": sol.entropy,
        "kappa_abs": sol.kappa,
        "active_options": jnp.sum(policy.active, axis=-1),
        "solver_iterations": sol.iterations,
        "converged": sol.converged,
        "entropy_fallback": jnp.any(sol.entropy_fallback),
        "option_mean": policy.mean,
        "option_active": policy.active,
    }


def _diagnostics(sol: dual.DualSolution, policy: PolicyParams, options, rewards, n_options):
    onehot = jax.nn.one_hot(options, n_options)
    count = jnp.sum(onehot, axis=0)
    option_reward = jnp.sum(onehot * rewards[:, None], axis=0) / jnp.maximum(count, 1)
    return {**solver_info(sol, policy), "option_samples": count, "option_reward": option_reward}


def reps(action_dim: int, context_dim: int = 0, **kwargs) -> HiREPS:
    """REPS (Peters et al. 2010) as the one-option, entropy-off case of HiREPS."""
    return HiREPS(action_dim, context_dim, n_options=1, entropy="off", **kwargs)
