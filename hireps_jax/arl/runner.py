"""Active reward learning as an engine setting (Table 4.1, §4.4.2): `setting = "arl"`.

One iteration, for a task with outcomes (`task.outcome(context, action)`, the outcome
features φ(τ) the expert judges, and `task.outcome_reward(outcome)`, the programmed
expert's true reward):

1. N samples from the policy; their outcomes join the history of candidates (a ring of
   the latest `history` outcomes);
2. the reward learner's query loop (`acquisition.query_loop`): a generic acquisition
   function with the rules of §4.3.1, or EPD on the policy learner's weights of these
   samples (`epd.select`); the programmed expert rates R = R_true(o) + N(0, rater_sd²);
3. after new ratings, the GP hyperparameters are refitted to the latest `fit_window`
   ratings (a fit factorises its whole padded matrix at every step; the posterior uses
   all ratings) from the previous ones (`gp.fit`, the first fit once
   `min_ratings` are in; until then the initial θ with the mean rating as m: a zero
   mean under ratings near 1000 would make the one rated outcome the maximiser of every
   acquisition function, and sparse sampling would never ask again);
4. the policy learner updates on the GP's mean rewards μ(o_i) (Table 4.1).

A person rates through `ask` (the web page of `hireps_jax.arl.web`, `hireps rate`): a
host callback (idempotent: a query asked again returns its stored rating) inside the query loop with the iteration, the query's index, the
outcome and the task's `scene(context, action)` of that sample (what the page draws;
empty for a task without one); it returns only once the rating is stored.

Metrics per iteration: `reward` (true reward of the samples), `reward_eval` (true
reward of the mean policy), `queries` (ratings so far), `queries_iteration`,
`model_error` (RMS of μ - R_true over the samples), `gp_noise_sd` (√β), `gp_signal`
(θ0), `gp_length` (mean θ1), `gp_mean` (m), `gp_full` (the GP holds `capacity` ratings
and the loop asks no more; raise [arl] capacity). Seeds vmap as in every setting; every
seed has its own rater noise (its key).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax.arl import acquisition as A
from hireps_jax.arl import epd as E
from hireps_jax.arl import gp
from hireps_jax.experiment.runner import first_nonfinite, init_carry, scan_iterations


def mean_policy_reward(task, learner, state, task_state, key, n: int):
    """`reward_eval`: the true reward R_true(o) of the exploration-free policy on n fresh contexts."""
    contexts = jax.vmap(task.sample_context, (0, None))(jax.random.split(key, n), task_state)
    actions = jax.vmap(task.clip)(learner.mean_action(state, contexts))
    return jnp.mean(jax.vmap(lambda c, a: task.outcome_reward(task.outcome(c, a)))(contexts, actions))


class RewardLearner(NamedTuple):
    """The reward learner's state: the candidates' history and the GP."""

    outcomes: jax.Array  # [H, d] observed outcomes (ring)
    executed: jax.Array  # [H, context + action dims] their samples, kept for a person's page ([H, 0] otherwise)
    observed: jax.Array  # [H] bool
    rated: jax.Array  # [H] bool
    cursor: jax.Array  # () next ring slot
    data: gp.GPData  # the ratings, capacity C
    params: gp.GPParams
    gains: jax.Array  # [3] GP-Hedge
    queries: jax.Array  # () ratings so far


class ArlCarry(NamedTuple):
    learner: object
    task: object
    key: jax.Array
    reward: RewardLearner


@dataclasses.dataclass(frozen=True)
class RewardModel:
    """Static settings of the reward learner."""

    selector: A.Acquisition | E.EPD
    outcome_dim: int
    history: int  # candidates kept (the history limit of §4.3.1 when smaller than all)
    capacity: int  # ratings the GP holds
    rater_sd: float = 20.0
    ard: bool = False
    restarts: int | None = None
    solver: str = "lbfgs"  # gp.SOLVERS
    fit_steps: int | None = None  # the solver's default
    fit_window: int = 50  # the hyperparameters are fitted to the latest ratings only
    mean: str = "constant"
    min_ratings: int = 5
    person: bool = False  # a person rates (ArlExperiment.ask), not the programmed expert
    init_signal: float = 100.0  # initial θ0, √β and θ1 until the first fit
    init_noise_sd: float = 20.0
    init_length: float = 1.0

    def init(self, dtype=jnp.float32, executed_dim: int = 0) -> RewardLearner:
        d = self.outcome_dim
        params = gp.GPParams(jnp.log(jnp.asarray(self.init_signal, dtype)),
                             jnp.log(jnp.full((d if self.ard else 1,), self.init_length, dtype)),
                             jnp.log(jnp.asarray(self.init_noise_sd ** 2, dtype)), jnp.zeros((), dtype))
        return RewardLearner(jnp.zeros((self.history, d), dtype), jnp.zeros((self.history, executed_dim), dtype),
                             jnp.zeros(self.history, bool),
                             jnp.zeros(self.history, bool), jnp.int32(0), gp.empty(self.capacity, d, dtype),
                             params, jnp.zeros(len(A.PORTFOLIO), dtype), jnp.int32(0))


@dataclasses.dataclass(frozen=True)
class ArlExperiment:
    """An episodic task with outcomes, a REPS/HiREPS policy learner and a reward model."""

    task: object
    learner: object
    samples_per_iteration: int
    eval_contexts: int
    model: RewardModel
    ask: Callable | None = None  # a person: ask(iteration, count, asked, outcome, points, marks) -> rating

    def __post_init__(self):
        for attr in ("outcome", "outcome_reward"):
            if not hasattr(self.task, attr):
                raise ValueError(f"setting = \"arl\" needs a task with outcomes; task "
                                 f"{type(self.task).__name__} has no {attr}()")

    @property
    def waits_on_host(self) -> bool:
        """A chunk's host callback waits for a person: the runner calls it from a worker
        thread so that Ctrl-C and SIGTERM reach the main thread while a rating is due."""
        return self.ask is not None

    def init(self, seed, hp) -> ArlCarry:
        if self.model.person and self.ask is None:
            raise ValueError('arl.rater = "person" is rated on a web page: run the config with '
                             '`hireps rate CONFIG` (or set arl.rater = "programmed")')
        shown = self.task.context_dim + self.task.action_dim if self.ask else 0
        return ArlCarry(*init_carry(self.task, self.learner, seed, hp), self.model.init(executed_dim=shown))

    def chunk(self, carry, hp, start, end, length: int):
        return scan_iterations(self, carry, hp, start, end, length)

    def _rater(self, key, o, query):
        del query
        return self.task.outcome_reward(o) + self.model.rater_sd * jax.random.normal(key, (), o.dtype)

    def _person(self, executed, t, key, o, query):
        """The rating of a person (`ask` on the host), shown the queried sample's scene."""
        del key
        task = self.task
        context, action = jnp.split(executed[query.index], [task.context_dim])
        if hasattr(task, "scene"):
            points, marks = task.scene(context, task.clip(action))
        else:
            points, marks = jnp.zeros((0, 0, 2), o.dtype), jnp.zeros((0, 2), o.dtype)
        # a pure callback (io_callback does not vmap through the engine's conds): `ask` is
        # idempotent, a repeated call of a rated query returns the stored rating
        return jax.pure_callback(self.ask, jax.ShapeDtypeStruct((), o.dtype), t, query.count, query.asked, o,
                                 points, marks, vmap_method="sequential")

    def iteration(self, carry: ArlCarry, hp, t):
        task, learner, model, n = self.task, self.learner, self.model, self.samples_per_iteration
        k_ctx, k_ask, k_query, k_fit, k_ectx = jax.random.split(jax.random.fold_in(carry.key, t), 5)
        contexts = jax.vmap(task.sample_context, (0, None))(jax.random.split(k_ctx, n), carry.task)
        actions, aux = learner.ask(k_ask, carry.learner, contexts, hp)
        outcomes = jax.vmap(task.outcome)(contexts, jax.vmap(task.clip)(actions))
        rl = carry.reward
        idx = (rl.cursor + jnp.arange(n)) % model.history
        executed = jnp.concatenate([contexts, actions], -1)[:, :rl.executed.shape[1]]
        rl = rl._replace(outcomes=rl.outcomes.at[idx].set(outcomes), executed=rl.executed.at[idx].set(executed),
                         observed=rl.observed.at[idx].set(True),
                         rated=rl.rated.at[idx].set(False), cursor=(rl.cursor + n) % model.history)
        cands = A.Candidates(rl.outcomes, rl.observed, rl.rated)

        if isinstance(model.selector, E.EPD):
            buffer, _ = learner.buffered(carry.learner, contexts, actions, aux, jnp.zeros(n))
            weights_fn = E.reps_weights(learner, carry.learner.policy, buffer, hp)
            select = E.select(model.selector, outcomes, weights_fn)
        else:
            select = functools.partial(A.select, model.selector)
        rater = self._rater if self.ask is None else functools.partial(self._person, rl.executed, t)
        out = A.query_loop(k_query, select, rl.params, rl.data, cands, rater,
                           model.selector.max_queries, rl.gains)
        params = gp.refit(k_fit, out.data, rl.params, model.min_ratings, model.fit_window, model.ard,
                          model.mean, model.restarts, model.fit_steps, new=out.queries > 0, solver=model.solver)
        rl = rl._replace(rated=out.rated, data=out.data, params=params, gains=out.gains,
                         queries=rl.queries + out.queries)
        post = gp.condition(params, out.data)
        mu, _ = gp.predict(post, outcomes, noise=False)
        state, info = learner.tell(carry.learner, contexts, actions, aux, mu, hp)
        true = jax.vmap(task.outcome_reward)(outcomes)
        metrics = {
            "reward": jnp.mean(true),
            "reward_eval": mean_policy_reward(task, learner, state, carry.task, k_ectx, self.eval_contexts),
            "queries": rl.queries.astype(jnp.float32),
            "queries_iteration": out.queries.astype(jnp.float32),
            "model_error": jnp.sqrt(jnp.mean((mu - true) ** 2)),
            **gp.summary(params),
            "gp_full": jnp.all(out.data.mask),  # capacity reached: no more ratings are asked
            "gp_ok": gp.factor_ok(post),
            "bad_reward": first_nonfinite(mu),
            **info,
        }
        return carry._replace(learner=state, reward=rl), metrics
