"""Runners for step tasks: K-stage sequencing (Table 2.2), infinite-horizon
rollouts with random resets (Table 2.3), the same rollouts with options
(§3.3.2) and options on a tabular world (§3.5.2). Same contract as `runner.Experiment` (init / iteration / chunk over an
explicit carry), so `runner.run`, sweeps,
checkpoints and the compiled-run cache apply unchanged.

Actions are clipped to the task's box before they are executed (the learner
keeps the unclipped sample); `clipped` is the fraction of clipped action
entries. `physics_ok` (per decision step) stops a run whose simulator state
became non-finite, naming seed, iteration and step (`runner.PhysicsError`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from hireps_jax.experiment.runner import Carry, first_nonfinite, init_carry, scan_iterations
from hireps_jax.infinite import InfiniteHiREPS, Transitions
from hireps_jax.options import tabular_rl
from hireps_jax.options.learner import OptionREPS, OptionTransitions
from hireps_jax.sequencing import Episodes, SequencingHiREPS
from hireps_jax.step_task import StepTask


def _check_dims(task: StepTask, learner, where: str):
    for mine, theirs, name in (
        (learner.state_dim, task.state_dim, "state_dim"),
        (learner.action_dim, task.action_dim, "action_dim"),
    ):
        if mine != theirs:
            raise ValueError(f"{where}: the learner has {name} = {mine}, task {task.name} has {theirs}")


def _batched_step(task: StepTask, key, task_state, env, actions):
    """Clip and execute one decision for a batch of envs; (env, reward, clipped, ok)."""
    executed = jax.vmap(task.clip)(actions)
    clipped = jnp.mean(executed != actions)
    keys = jax.random.split(key, actions.shape[0])
    env, reward = jax.vmap(task.step, (0, None, 0, 0))(keys, task_state, env, executed)
    return env, reward, clipped, jnp.all(jax.vmap(task.physics_ok)(env))


def _observe(task: StepTask, task_state, env):
    return jax.vmap(task.observe, (None, 0))(task_state, env)


def _reset(task: StepTask, key, task_state, n):
    return jax.vmap(task.reset, (0, None))(jax.random.split(key, n), task_state)


class _Scanned:
    """init and chunk of every runner here: the shared carry, iterations by lax.scan."""

    def init(self, seed, hp) -> Carry:
        return init_carry(self.task, self.learner, seed, hp)

    def chunk(self, carry: Carry, hp, start, end, length: int):
        return scan_iterations(self, carry, hp, start, end, length)


class _StepExperiment(_Scanned):
    """What the sequencing and infinite-horizon runners share: one iteration's
    explore → tell → evaluate with the mean policy (subclasses give `rollout`)."""

    def _learn(self, carry: Carry, hp, t):
        """Returns (carry after the update, exploration batch, evaluation batch, metrics)."""
        k_run, k_eval = jax.random.split(jax.random.fold_in(carry.key, t))
        learner = self.learner

        def explore(key, *states):
            return learner.act(key, carry.learner, *states, hp)

        batch, clipped, ok = self.rollout(k_run, carry, self.samples_per_iteration, explore, True)
        state, info = learner.tell(carry.learner, batch, hp)

        def greedy(key, *states):
            del key
            return learner.mean_action(state, *states), jnp.zeros(states[-1].shape[0], jnp.int32)

        carry = carry._replace(learner=state)
        evald, _, ok_eval = self.rollout(k_eval, carry, self.eval_contexts, greedy, False)
        return carry, batch, evald, {"clipped": clipped, "physics_ok": ok & ok_eval, **info}


@dataclasses.dataclass(frozen=True)
class SequencingExperiment(_StepExperiment):
    """N episodes of K decisions per iteration; `eval_episodes` with the mean policy."""

    task: StepTask
    learner: SequencingHiREPS
    samples_per_iteration: int
    eval_contexts: int = 10

    def __post_init__(self):
        _check_dims(self.task, self.learner, "SequencingExperiment")
        if self.learner.n_stages != self.task.n_stages:
            raise ValueError(
                f"SequencingExperiment: the learner has n_stages = {self.learner.n_stages}, "
                f"task {self.task.name} has {self.task.n_stages}"
            )
        if self.learner.samples_per_iteration != self.samples_per_iteration:
            raise ValueError(
                f"SequencingExperiment: samples_per_iteration = {self.samples_per_iteration} "
                f"but the learner was built for {self.learner.samples_per_iteration}"
            )

    def rollout(self, key, carry: Carry, n: int, policy, resets: bool = False):
        """n episodes; policy(key, stage, states) -> (actions, options). (`resets`:
        unused, episodes always run all K stages.)"""
        task, ts = self.task, carry.task
        k_reset, k_run = jax.random.split(key)
        env = _reset(task, k_reset, ts, n)

        def stage(env, xs):
            k, key = xs
            k_act, k_step = jax.random.split(key)
            s = _observe(task, ts, env)
            a, o = policy(k_act, k, s)
            env, r, clipped, ok = _batched_step(task, k_step, ts, env, a)
            return env, (s, a, o, r, clipped, ok)

        stages = jnp.arange(task.n_stages)
        env, (s, a, o, r, clipped, ok) = jax.lax.scan(
            stage, env, (stages, jax.random.split(k_run, task.n_stages))
        )
        s_last = _observe(task, ts, env)
        final = jax.vmap(task.final_reward, (None, 0))(ts, env)
        episodes = Episodes(
            states=jnp.concatenate([jnp.moveaxis(s, 0, 1), s_last[:, None]], axis=1),
            actions=jnp.moveaxis(a, 0, 1),
            options=jnp.moveaxis(o, 0, 1).astype(jnp.int32),
            rewards=jnp.moveaxis(r, 0, 1),
            final_rewards=final,
        )
        return episodes, jnp.mean(clipped), ok

    def iteration(self, carry: Carry, hp, t):
        carry, episodes, evald, metrics = self._learn(carry, hp, t)
        rewards = jnp.concatenate([episodes.rewards, episodes.final_rewards[:, None]], axis=1)
        return carry, {
            "reward": jnp.mean(_returns(episodes)),
            "reward_eval": jnp.mean(_returns(evald)),
            "bad_reward": first_nonfinite(rewards),  # step K + 1: the final reward
            **metrics,
        }


def _returns(ep: Episodes):
    return jnp.sum(ep.rewards, axis=1) + ep.final_rewards


@dataclasses.dataclass(frozen=True)
class InfiniteExperiment(_StepExperiment):
    """M rollouts per iteration, each ending at a reset (probability ρ per decision)
    or after `max_steps` decisions; evaluation: `eval_contexts` rollouts of the
    mean policy for `max_steps` decisions without resets. Rewards are reported as
    the mean reward per decision; `reward_eval_end` over the evaluation's last
    fifth."""

    task: StepTask
    learner: InfiniteHiREPS
    samples_per_iteration: int  # rollouts M
    eval_contexts: int = 10

    def __post_init__(self):
        _check_dims(self.task, self.learner, "InfiniteExperiment")
        if self.learner.rollouts != self.samples_per_iteration:
            raise ValueError(
                f"InfiniteExperiment: samples_per_iteration (rollouts) = {self.samples_per_iteration} "
                f"but the learner was built for rollouts = {self.learner.rollouts}"
            )

    def rollout(self, key, carry: Carry, n: int, policy, resets: bool):
        """n rollouts of max_steps decisions; policy(key, states) -> (actions, options)."""
        task, ts, rho = self.task, carry.task, self.learner.reset_probability
        k_reset, k_run = jax.random.split(key)
        env = _reset(task, k_reset, ts, n)
        s0 = _observe(task, ts, env)

        def step(c, key):
            env, alive = c
            k_act, k_step, k_coin = jax.random.split(key, 3)
            s = _observe(task, ts, env)
            a, o = policy(k_act, s)
            env, r, clipped, ok = _batched_step(task, k_step, ts, env, a)
            s_next = _observe(task, ts, env)
            reset = jax.random.uniform(k_coin, (n,)) < rho if resets else jnp.zeros((n,), bool)
            return (env, alive & ~reset), (s, a, o, r, s_next, alive, clipped, ok)

        steps = self.learner.max_steps
        _, (s, a, o, r, s_next, alive, clipped, ok) = jax.lax.scan(
            step, (env, jnp.ones((n,), bool)), jax.random.split(k_run, steps)
        )
        tr = Transitions(
            states=jnp.moveaxis(s, 0, 1),
            actions=jnp.moveaxis(a, 0, 1),
            options=jnp.moveaxis(o, 0, 1).astype(jnp.int32),
            rewards=jnp.moveaxis(r, 0, 1),
            next_states=jnp.moveaxis(s_next, 0, 1),
            mask=jnp.moveaxis(alive, 0, 1),
            initial_states=s0,
        )
        return tr, jnp.mean(clipped), ok

    def iteration(self, carry: Carry, hp, t):
        carry, tr, ev, metrics = self._learn(carry, hp, t)
        return carry, {
            "reward": jnp.sum(tr.rewards * tr.mask) / jnp.maximum(jnp.sum(tr.mask), 1),
            "reward_eval": jnp.mean(ev.rewards),
            # the last fifth of the evaluation rollouts: where the mean policy ends up
            "reward_eval_end": jnp.mean(ev.rewards[:, -max(1, self.learner.max_steps // 5) :]),
            "bad_reward": first_nonfinite(jnp.where(tr.mask, tr.rewards, 0.0)),
            **metrics,
        }


@dataclasses.dataclass(frozen=True)
class OptionsExperiment(_Scanned):
    """Reinforcement learning with options (§3.3.2): M rollouts per iteration with the
    option policy, which carries the active option from decision to decision (b_1 = 1,
    then terminations β_{o_{t-1}}(s_t)); each ends at a reset (probability ρ per
    decision) or after `max_steps`; the transitions hold the sampled actions, or the
    executed ones with `learner.fit_executed`. Evaluation: `eval_contexts` rollouts of the greedy
    hierarchical policy (`OptionModel.decide(greedy=True)`) for `max_steps` decisions
    without resets; rewards as in `InfiniteExperiment`."""

    task: StepTask
    learner: OptionREPS
    samples_per_iteration: int  # rollouts M
    eval_contexts: int = 10

    def __post_init__(self):
        _check_dims(self.task, self.learner, "OptionsExperiment")
        if self.learner.rollouts != self.samples_per_iteration:
            raise ValueError(
                f"OptionsExperiment: samples_per_iteration (rollouts) = {self.samples_per_iteration} "
                f"but the learner was built for rollouts = {self.learner.rollouts}"
            )

    def rollout(self, key, carry: Carry, n: int, greedy: bool, resets: bool):
        task, ts, learner = self.task, carry.task, self.learner
        k_reset, k_run = jax.random.split(key)
        env = _reset(task, k_reset, ts, n)
        s0 = _observe(task, ts, env)

        def step(c, xs):
            env, alive, o_prev = c
            key, t = xs
            k_act, k_step, k_coin = jax.random.split(key, 3)
            s = _observe(task, ts, env)
            o, b, a = learner.decide(k_act, carry.learner, s, o_prev, t == 0, greedy)
            env, r, clipped, ok = _batched_step(task, k_step, ts, env, a)
            s_next = _observe(task, ts, env)
            reset = jax.random.uniform(k_coin, (n,)) < learner.reset_probability if resets else jnp.zeros((n,), bool)
            a = jax.vmap(task.clip)(a) if learner.fit_executed else a  # what EM fits
            return (env, alive & ~reset, o), (s, a, o, b, r, s_next, alive, clipped, ok)

        steps = learner.max_steps
        init = (env, jnp.ones((n,), bool), jnp.zeros((n,), jnp.int32))
        _, out = jax.lax.scan(step, init, (jax.random.split(k_run, steps), jnp.arange(steps)))
        s, a, o, b, r, s_next, alive, clipped, ok = (jnp.moveaxis(x, 0, 1) if x.ndim > 1 else x for x in out)
        tr = OptionTransitions(s, a, o, b, r, s_next, alive, s0)
        return tr, jnp.mean(clipped), jnp.all(ok)

    def iteration(self, carry: Carry, hp, t):
        k_run, k_eval = jax.random.split(jax.random.fold_in(carry.key, t))
        tr, clipped, ok = self.rollout(k_run, carry, self.samples_per_iteration, False, True)
        state, info = self.learner.tell(carry.learner, tr, hp)
        carry = carry._replace(learner=state)
        ev, _, ok_eval = self.rollout(k_eval, carry, self.eval_contexts, True, False)
        return carry, {
            "reward": jnp.sum(tr.rewards * tr.mask) / jnp.maximum(jnp.sum(tr.mask), 1),
            "reward_eval": jnp.mean(ev.rewards),
            "reward_eval_end": jnp.mean(ev.rewards[:, -max(1, self.learner.max_steps // 5) :]),
            "bad_reward": first_nonfinite(jnp.where(tr.mask, tr.rewards, 0.0)),
            "clipped": clipped,
            "physics_ok": ok & ok_eval,
            **info,
        }


@dataclasses.dataclass(frozen=True)
class TabularOptionsExperiment(_Scanned):
    """Options on a tabular world (§3.5.2, Table 3.1): each iteration samples
    `samples_per_iteration` episodes with the option policy, estimates Q (LSPI or
    Q-learning), weighs every step by exp((Q - V)/η), fits by weighted EM and mixes with
    rate α (`tabular_rl.iteration`). Evaluation: `eval_contexts` episodes of the updated
    (stochastic) option policy, the policy the thesis' curves sample. Metrics per
    iteration: `steps` and `reward` (steps to the goal, T if not reached, and return of
    the learning episodes), `steps_eval` and `reward_eval` (the evaluation episodes),
    `reached`, `switches` (share of steps whose option changed), `weight_mean`."""

    task: tabular_rl.TabularWorld
    learner: tabular_rl.TabularOptionRL
    samples_per_iteration: int  # episodes M
    eval_contexts: int = 10

    def __post_init__(self):
        if self.learner.config.episodes != self.samples_per_iteration:
            raise ValueError(
                f"TabularOptionsExperiment: samples_per_iteration (episodes) = {self.samples_per_iteration} "
                f"but the learner was built for episodes = {self.learner.config.episodes}"
            )
        if self.learner.n_states != self.task.n_states:
            raise ValueError(f"TabularOptionsExperiment: the learner has {self.learner.n_states} states, "
                             f"the world {self.task.n_states}")

    def iteration(self, carry: Carry, hp, t):
        k_run, k_eval = jax.random.split(jax.random.fold_in(carry.key, t))
        cfg, world = self.learner.config, self.task
        state, info = tabular_rl.iteration(k_run, world, cfg, tabular_rl.Hyper(**hp), carry.learner)
        model = tabular_rl.model_for(world.n_states, cfg.n_options)
        ev = tabular_rl.sample_episodes(k_eval, world, model, state.params, self.eval_contexts)
        return carry._replace(learner=state), {
            "reward": jnp.mean(info.returns),
            "reward_eval": jnp.mean(ev.returns),
            "steps": jnp.mean(info.steps.astype(jnp.float32)),
            "steps_eval": jnp.mean(ev.steps.astype(jnp.float32)),
            "reached": jnp.mean(info.reached),
            "switches": info.switches,
            "weight_mean": info.weight_mean,
            "bad_reward": first_nonfinite(info.returns),
        }
