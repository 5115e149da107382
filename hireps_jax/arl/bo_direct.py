"""Bayesian optimisation directly on the policy parameters ω (§4.5.3), the baseline of
§4.6.1 ("BO directly on ω").

Instead of a policy-search learner on a GP over outcomes, the GP models the rating as a
function of ω itself, R̃(ω) = R(ω) + η, and every iteration the expert rates one ω:
1. candidates: ω* (the incumbent, the rated ω of the largest posterior mean; the initial
   mean before any rating) and `candidates` draws ω ~ N(ω*, σ²I) within the task's
   action box, σ = `init_std` (the policy learner's initial exploration);
2. the acquisition function (PI, EI, GP-UCB or GP-Hedge of `arl.acquisition`) picks one;
   BO has no stopping rule, it must be rated (the thesis: "BO would require expert
   ratings for every sample");
3. the expert rates it (the same programmed expert as the ARL loop, R_true + N(0, sd²));
   the GP hyperparameters are refitted once `min_ratings` ratings are in.
The mean policy is ω*; `reward_eval` is its true reward. One rating per iteration, so
`queries` = iterations so far. Our choices where the thesis is silent: the candidate
distribution and the initial length scale σ√dim(ω) (the typical distance of two draws).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax.arl import acquisition as A
from hireps_jax.arl import gp
from hireps_jax.experiment.runner import Carry, first_nonfinite, init_carry, scan_iterations


class BoState(NamedTuple):
    data: gp.GPData  # rated ω
    params: gp.GPParams
    gains: jax.Array  # GP-Hedge
    best: jax.Array  # ω*


@dataclasses.dataclass(frozen=True)
class BoDirect:
    """The learner's static settings: a GP over ω and an acquisition function."""

    acquisition: A.Acquisition
    action_dim: int
    init_mean: tuple[float, ...]
    capacity: int  # ratings the GP holds (the iterations)
    candidates: int = 20
    restarts: int | None = None
    solver: str = "lbfgs"  # gp.SOLVERS
    fit_steps: int | None = None  # the solver's default
    fit_window: int = 50
    mean: str = "constant"
    min_ratings: int = 5
    init_signal: float = 100.0
    init_noise_sd: float = 20.0

    def hyperparameters(self) -> dict[str, float]:
        return {"init_std": 0.3}

    def init(self, key, hp) -> BoState:
        del key
        dtype = jnp.float32
        length = hp["init_std"] * math.sqrt(self.action_dim)
        params = gp.GPParams(jnp.log(jnp.asarray(self.init_signal, dtype)), jnp.log(jnp.reshape(length, (1,))),
                             jnp.log(jnp.asarray(self.init_noise_sd ** 2, dtype)), jnp.zeros((), dtype))
        return BoState(gp.empty(self.capacity, self.action_dim, dtype), params,
                       jnp.zeros(len(A.PORTFOLIO), dtype), jnp.asarray(self.init_mean, dtype))


@dataclasses.dataclass(frozen=True)
class BoDirectExperiment:
    """BO on ω with the programmed expert: one rating per iteration (setting = "arl",
    algorithm.name = "bo-direct")."""

    task: object
    learner: BoDirect
    eval_contexts: int
    rater_sd: float = 20.0

    def __post_init__(self):
        if self.task.context_dim != 0:
            raise ValueError("algorithm.name = \"bo-direct\" optimises one ω: it needs a task without "
                             f"contexts; {type(self.task).__name__} has context_dim {self.task.context_dim}")

    def init(self, seed, hp) -> Carry:
        return init_carry(self.task, self.learner, seed, hp)

    def chunk(self, carry, hp, start, end, length: int):
        return scan_iterations(self, carry, hp, start, end, length)

    def _true(self, w):
        task = self.task
        return task.outcome_reward(task.outcome(jnp.zeros(0, w.dtype), task.clip(w)))

    def iteration(self, carry: Carry, hp, t):
        bo, task = self.learner, self.task
        s = carry.learner
        k_cand, k_sel, k_rate, k_fit = jax.random.split(jax.random.fold_in(carry.key, t), 4)
        draws = s.best + hp["init_std"] * jax.random.normal(k_cand, (bo.candidates, bo.action_dim), s.best.dtype)
        xs = jnp.concatenate([s.best[None], jax.vmap(task.clip)(draws)])
        cands = A.Candidates(xs, jnp.ones(len(xs), bool), jnp.zeros(len(xs), bool))
        post = gp.condition(s.params, s.data)
        acq = dataclasses.replace(bo.acquisition, lam=0.0, sparse=False)  # BO rates every iteration
        i, _, j = A.select(acq, k_sel, post, cands, s.gains)
        w = xs[i]
        predicted, _ = gp.predict(post, w[None], noise=False)
        true = self._true(w)
        rating = true + self.rater_sd * jax.random.normal(k_rate, (), true.dtype)
        data = gp.add(s.data, w, rating)
        mu_w, _ = gp.predict(gp.condition(s.params, data), w[None], noise=False)
        gains = s.gains.at[j].add(mu_w[0] / jnp.exp(s.params.log_signal))
        params = gp.refit(k_fit, data, s.params, bo.min_ratings, bo.fit_window, False, bo.mean, bo.restarts,
                          bo.fit_steps, solver=bo.solver)
        post = gp.condition(params, data)
        mu, _ = gp.predict(post, data.x, noise=False)
        best = data.x[jnp.argmax(jnp.where(data.mask, mu, -jnp.inf))]
        metrics = {
            "reward": true,
            "reward_eval": self._true(best),
            "queries": jnp.sum(data.mask).astype(jnp.float32),
            "queries_iteration": jnp.float32(1.0),
            "model_error": jnp.abs(predicted[0] - true),  # at the queried ω, before its rating
            **gp.summary(params),
            "gp_ok": gp.factor_ok(post),
            "bad_reward": first_nonfinite(mu),
        }
        return carry._replace(learner=BoState(data, params, gains, best)), metrics
