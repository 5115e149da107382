"""Maximum-entropy inverse RL (Ziebart et al. 2008) from imperfect demonstrations, the
comparison of §4.6.1, Table 4.2 (`[arl] reward = "maxent-irl"`).

Instead of ratings, the reward learner gets `demonstrations` trajectories that pass
close to the via points (the task's `demonstration_target`: at most 0.1 away) and fits
a reward linear in outcome features, r_w(o) = wᵀφ(o), φ(o) = (o, o²) per outcome
dimension, standardised on the reference samples (a quadratic reward has the via points
among its maximisers). MaxEnt IRL models the demonstrations as P(τ | w) ∝ q(τ)
exp(r_w(τ)) and maximises their log-likelihood,

    L(w) = (1/D) Σ_d r_w(τ_d) - log (1/M) Σ_j exp(r_w(τ_j)) - (l2/2) ‖w‖²,

whose gradient is the feature matching of Ziebart et al., φ̄_demos - E_P[φ] - l2 w.
Trajectory space is continuous, so the partition function Z = ∫ exp(r_w(o)) do over
outcomes is an importance-sampling estimate on M reference trajectories τ_j ~ q,
weighted by 1/q(o_j) (in L above, exp(r_w(τ_j)) stands for exp(r_w(o_j)) / q(o_j)), with
q(o) the Gaussian fitted to the reference outcomes (exact where the outcome is affine in
the parameters). The reference trajectories explore around the demonstrations, as in
Kalakrishnan et al. (2013): the initial policy's exploration centred on the
demonstrations' mean parameters. (From the initial policy itself the two-via-point
demonstrations lie two standard deviations out in four dimensions, the estimate of Z
rests on a handful of samples and the fitted reward's maximiser lands hundreds of reward
units off.) L is concave; jaxopt's L-BFGS maximises it. The policy learner then runs on
r_w of its samples; every seed has its own demonstrations and reference samples.

A demonstration is a trajectory of the task itself: the DMP parameters whose outcome hits
the displaced via points, found by Gauss-Newton steps (minimum-norm, from the initial
mean; exact in one step where the outcome is affine in the parameters, as for the DMP
via-point tasks) and clipped to the action box.

Metrics per iteration: `reward` (true reward of the samples), `reward_eval` (true reward
of the mean policy), `queries` (the demonstrations, the user interactions of Table 4.2),
`demo_error` (the largest |o_demo - target| of the demonstrations: 0 when Gauss-Newton
hit the displaced via points), `irl_gradient` (‖∇L‖ at the fitted w).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax.arl.runner import mean_policy_reward
from hireps_jax.experiment.runner import first_nonfinite, init_carry, scan_iterations


class IrlReward(NamedTuple):
    """A fitted MaxEnt IRL reward r_w(o) = wᵀ (φ(o) - shift) / scale."""

    w: jax.Array  # (2 d,)
    shift: jax.Array
    scale: jax.Array
    gradient: jax.Array  # ‖∇L(w)‖
    demo_error: jax.Array  # max |o_demo - target|


class IrlCarry(NamedTuple):
    learner: object
    task: object
    key: jax.Array
    reward: IrlReward


def features(outcomes):
    """φ(o) = (o, o²), shape (..., 2 d)."""
    return jnp.concatenate([outcomes, outcomes**2], -1)


def log_likelihood(w, demo_phi, ref_phi, ref_logq, l2: float):
    """L(w) of the module docstring (standardised features; reference j weighted by
    1 / q(o_j), the importance weights of the partition function)."""
    m = ref_phi.shape[0]
    return (jnp.mean(demo_phi @ w) - (jax.nn.logsumexp(ref_phi @ w - ref_logq) - jnp.log(m))
            - 0.5 * l2 * jnp.sum(w**2))


def reference_density(outcomes):
    """log q(o_j) of the reference outcomes, q the Gaussian fitted to them."""
    mean = jnp.mean(outcomes, 0)
    dev = outcomes - mean
    cov = dev.T @ dev / outcomes.shape[0]
    cov = cov + 1e-9 * jnp.trace(cov) * jnp.eye(cov.shape[0], dtype=cov.dtype)
    return jax.scipy.stats.multivariate_normal.logpdf(outcomes, mean, cov)


def fit(demo_outcomes, ref_outcomes, l2: float, maxiter: int = 200) -> IrlReward:
    """The MaxEnt IRL reward of demonstrations, Z estimated on reference outcomes."""
    import jaxopt  # only this learner needs it

    ref = features(ref_outcomes)
    shift, scale = jnp.mean(ref, 0), jnp.maximum(jnp.std(ref, 0), 1e-8)
    demo_phi, ref_phi = (features(demo_outcomes) - shift) / scale, (ref - shift) / scale
    ref_logq = reference_density(ref_outcomes)

    def loss(w):
        return -log_likelihood(w, demo_phi, ref_phi, ref_logq, l2)

    w = jaxopt.LBFGS(fun=loss, maxiter=maxiter, tol=1e-6).run(jnp.zeros(ref.shape[1], ref.dtype)).params
    grad = jnp.linalg.norm(jax.grad(loss)(w))
    return IrlReward(w, shift, scale, grad, jnp.zeros((), ref.dtype))


def evaluate(reward: IrlReward, outcomes):
    """r_w(o) for outcomes (..., d)."""
    return ((features(outcomes) - reward.shift) / reward.scale) @ reward.w


def demonstrate(task, target, start, steps: int = 3):
    """DMP parameters whose outcome is `target`: minimum-norm Gauss-Newton steps from
    `start`, clipped to the task's box."""
    context = jnp.zeros(task.context_dim, start.dtype)

    def outcome(a):
        return task.outcome(context, a)

    def step(a, _):
        jac = jax.jacfwd(outcome)(a)
        return a + jnp.linalg.lstsq(jac, target - outcome(a))[0], None

    a, _ = jax.lax.scan(step, start, None, length=steps)
    return task.clip(a)


@dataclasses.dataclass(frozen=True)
class IrlExperiment:
    """A policy learner on the MaxEnt IRL reward of `demonstrations` imperfect
    demonstrations (setting = "arl", arl.reward = "maxent-irl")."""

    task: object
    learner: object
    samples_per_iteration: int
    eval_contexts: int
    demonstrations: int = 10
    reference_samples: int = 10000
    l2: float = 1e-3

    def __post_init__(self):
        for attr in ("outcome", "outcome_reward", "demonstration_target"):
            if not hasattr(self.task, attr):
                raise ValueError(f"arl.reward = \"maxent-irl\" needs a task with {attr}() (e.g. viapoint-dmp); "
                                 f"task {type(self.task).__name__} has none")
        if self.task.context_dim != 0:
            raise ValueError("arl.reward = \"maxent-irl\" demonstrates one trajectory per target: it needs "
                             f"a task without contexts; {type(self.task).__name__} has context_dim "
                             f"{self.task.context_dim}")

    def init(self, seed, hp) -> IrlCarry:
        learner, state, key = init_carry(self.task, self.learner, seed, hp)
        return IrlCarry(learner, state, key, self.reward(jax.random.fold_in(key, -2 & 0x7FFFFFFF), learner, hp))

    def reward(self, key, policy, hp) -> IrlReward:
        """Demonstrations and reference samples of one seed, and the fitted reward."""
        task = self.task
        k_demo, k_ref = jax.random.split(key)
        targets = jax.vmap(task.demonstration_target)(jax.random.split(k_demo, self.demonstrations))
        none = jnp.zeros((self.reference_samples, 0))
        start = self.learner.mean_action(policy, none[:1])[0]
        demos = jax.vmap(lambda o: demonstrate(task, o, start))(targets)
        demo_outcomes = jax.vmap(task.outcome, (None, 0))(none[0], demos)
        explored, _ = self.learner.ask(k_ref, policy, none, hp)
        refs = explored - start + jnp.mean(demos, 0)
        ref_outcomes = jax.vmap(task.outcome, (None, 0))(none[0], jax.vmap(task.clip)(refs))
        fitted = fit(demo_outcomes, ref_outcomes, self.l2)
        return fitted._replace(demo_error=jnp.max(jnp.abs(demo_outcomes - targets)))

    def chunk(self, carry, hp, start, end, length: int):
        return scan_iterations(self, carry, hp, start, end, length)

    def iteration(self, carry: IrlCarry, hp, t):
        task, learner, n = self.task, self.learner, self.samples_per_iteration
        k_ctx, k_ask, k_ectx = jax.random.split(jax.random.fold_in(carry.key, t), 3)
        contexts = jax.vmap(task.sample_context, (0, None))(jax.random.split(k_ctx, n), carry.task)
        actions, aux = learner.ask(k_ask, carry.learner, contexts, hp)
        outcomes = jax.vmap(task.outcome)(contexts, jax.vmap(task.clip)(actions))
        rewards = evaluate(carry.reward, outcomes)
        state, info = learner.tell(carry.learner, contexts, actions, aux, rewards, hp)
        metrics = {
            "reward": jnp.mean(jax.vmap(task.outcome_reward)(outcomes)),
            "reward_eval": mean_policy_reward(task, learner, state, carry.task, k_ectx, self.eval_contexts),
            "queries": jnp.float32(self.demonstrations),
            "demo_error": carry.reward.demo_error,
            "irl_gradient": carry.reward.gradient,
            "bad_reward": first_nonfinite(rewards),
            **info,
        }
        return carry._replace(learner=state), metrics
