"""A K-stage step task learned episodically (the baselines of Figs 2.12b, 2.14).

One action vector holds all K decisions, executed open loop from the initial
state, which is the episode's context; the return is Σ_k r_k + r_{K+1}. E.g.
hockey: 3 strikes × 14 parameters = one 42-dimensional action (§2.9.3).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from hireps_jax.task import EpisodicTask


@functools.lru_cache(maxsize=None)
def _inner(name: str, params: tuple):
    from hireps_jax import registry

    return registry.make(name, **dict(params))


@dataclasses.dataclass(frozen=True)
class SequenceAsEpisode(EpisodicTask):
    """The step task `task` (a registered name, with `task_params`) as one episode."""

    task: str = "hockey"
    task_params: tuple | dict = ()
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=1, init=False)

    def __post_init__(self):
        if isinstance(self.task_params, dict):  # from a config table; keep the task hashable
            object.__setattr__(self, "task_params", tuple(sorted(self.task_params.items())))
        inner = self.inner
        if not hasattr(inner, "from_state") or not hasattr(inner, "n_stages"):
            raise ValueError(f"task {self.task!r} is not a step task")
        object.__setattr__(self, "context_dim", inner.state_dim)
        object.__setattr__(self, "action_dim", inner.n_stages * inner.action_dim)

    @property
    def inner(self):
        return _inner(self.task, tuple(self.task_params))

    @property
    def name(self) -> str:
        return f"{self.inner.name} (episodic)"

    @property
    def action_low(self):
        return self.inner.action_low * self.inner.n_stages

    @property
    def action_high(self):
        return self.inner.action_high * self.inner.n_stages

    @property
    def context_low(self):
        return self.inner.state_low

    @property
    def context_high(self):
        return self.inner.state_high

    def init(self, key):
        return self.inner.init(key)

    def sample_context(self, key, task_state):
        inner = self.inner
        return inner.observe(task_state, inner.reset(key, task_state))

    def reward(self, key, task_state, context, action, iteration):
        del iteration
        inner = self.inner
        env = inner.from_state(task_state, context)
        decisions = action.reshape(inner.n_stages, inner.action_dim)

        def stage(env, xs):
            key, a = xs
            env, r = inner.step(key, task_state, env, inner.clip(a))
            return env, r

        keys = jax.random.split(key, inner.n_stages)
        env, rewards = jax.lax.scan(stage, env, (keys, decisions))
        return jnp.sum(rewards) + inner.final_reward(task_state, env)
