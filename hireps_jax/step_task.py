"""The step-based task protocol: a controlled system that takes one decision at a
time, for time-indexed skill sequencing (§2.6, K decision stages) and for the
infinite-horizon setting (§2.7, stationary policy with random resets).

One *decision* is whatever the learned policy chooses once: a desired angle held
by a PD controller for d control steps, the parameters of one DMP, the goal of one
hockey strike. `step` simulates the whole decision and returns the reward
collected during it.

Like `EpisodicTask`, a step task is a frozen dataclass (static structure only)
with pure, jittable methods over explicit state pytrees:

    task_state = task.init(key)                       # per-seed randomness, fixed for a run
    env        = task.reset(key, task_state)          # s_1 ~ μ0
    s          = task.observe(task_state, env)        # (state_dim,)
    env, r     = task.step(key, task_state, env, a)   # one decision, reward r(s, a)
    r_final    = task.final_reward(task_state, env)   # r_{K+1}(s_{K+1}); 0 by default
    env        = task.from_state(task_state, s)       # optional: the env whose observation is s

`step` receives actions already clipped to [action_low, action_high] by the
runner (which reports the clipped fraction). `n_stages` is K for a sequencing
task; infinite-horizon runs ignore it. `physics_ok(env)` says whether the
simulator state is finite (runs stop naming seed, iteration and step if not).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from hireps_jax.task import TaskBase, TaskState

EnvState = Any


@dataclasses.dataclass(frozen=True)
class StepTask(TaskBase):
    """Base class. Subclasses set the dims and override reset/observe/step."""

    state_dim: int = 1
    action_dim: int = 1
    n_stages: int = 1

    @property
    def state_low(self) -> tuple[float, ...]:
        """A box that typical states lie in (feature scaling, plots)."""
        return (-1.0,) * self.state_dim

    @property
    def state_high(self) -> tuple[float, ...]:
        return (1.0,) * self.state_dim

    def reset(self, key: jax.Array, task_state: TaskState) -> EnvState:
        raise NotImplementedError

    def observe(self, task_state: TaskState, env: EnvState) -> jax.Array:
        raise NotImplementedError

    def step(
        self, key: jax.Array, task_state: TaskState, env: EnvState, action: jax.Array
    ) -> tuple[EnvState, jax.Array]:
        raise NotImplementedError

    def final_reward(self, task_state: TaskState, env: EnvState) -> jax.Array:
        del task_state, env
        return jnp.float32(0.0)

    def from_state(self, task_state: TaskState, state: jax.Array) -> EnvState:
        """The env at decision 1 whose observation is `state` (tasks whose state is
        fully observed implement it; the `sequence-as-episode` task needs it)."""
        raise NotImplementedError(
            f"task {self.name} cannot be rebuilt from an observed state, so it has no "
            "episodic view; implement from_state(task_state, state)"
        )

    def physics_ok(self, env: EnvState) -> jax.Array:
        leaves = jax.tree.leaves(env)
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else True
