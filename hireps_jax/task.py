"""The episodic task protocol (contextual bandit view of §2.5).

An episodic task draws a context s ~ p0(s), takes one action vector a (the
parameters of a movement primitive, an impulse, ...) and returns one scalar
return R(s, a). Tasks are frozen dataclasses: everything on them is static
structure, so they can be closed over by `jax.jit`. Anything random that stays
fixed for a whole learning run of one seed (which path is blocked, say) lives in
the pytree returned by `init`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

TaskState = Any


class TaskBase:
    """What every task has: a name, a box of admissible actions (default [-1, 1]
    per dimension; runners clip to it) and per-seed randomness fixed for a run."""

    action_dim: int

    @property
    def name(self) -> str:
        return type(self).__name__

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-1.0,) * self.action_dim

    @property
    def action_high(self) -> tuple[float, ...]:
        return (1.0,) * self.action_dim

    def init(self, key: jax.Array) -> TaskState:
        """Per-seed task randomness, fixed for a whole run. Default: none."""
        del key
        return ()

    def clip(self, action: jax.Array) -> jax.Array:
        """The action the task executes: `action` clipped to the box."""
        return jnp.clip(action, jnp.asarray(self.action_low), jnp.asarray(self.action_high))


@dataclasses.dataclass(frozen=True)
class EpisodicTask(TaskBase):
    """Base class. Subclasses set the dims and override the methods.

    Attributes:
      context_dim: size of s (0 for tasks without context).
      action_dim: size of a.
      action_low / action_high: the admissible box for a (the runner clips
        sampled actions to it before `reward`; initial policies and mode counts
        use it too); a tuple of floats of length action_dim.
    """

    context_dim: int = 0
    action_dim: int = 1

    @property
    def context_low(self) -> tuple[float, ...]:
        return (0.0,) * self.context_dim

    @property
    def context_high(self) -> tuple[float, ...]:
        return (0.0,) * self.context_dim

    def sample_context(self, key: jax.Array, task_state: TaskState) -> jax.Array:
        """One context s ~ p0(s), shape (context_dim,)."""
        del key, task_state
        return jnp.zeros((self.context_dim,))

    def reward(
        self,
        key: jax.Array,
        task_state: TaskState,
        context: jax.Array,
        action: jax.Array,
        iteration: jax.Array,
    ) -> jax.Array:
        """Return R(s, a) of one episode, a scalar. `iteration` (int32, traced)
        lets a task change during learning (e.g. blocked via points)."""
        raise NotImplementedError
